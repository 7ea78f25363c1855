"""Frame sources for a recipe, from ``data.source`` and ``data.root`` (``--data``, ``--root``) and
its ``--train``/``--test`` and ``--split``.

Defaults: the built-in synthetic split (train seeds 0-8, test 9-10), and for KITTI odometry the
paper's split (train 00-08, test 09-10). Every source is resized to the preset's working size,
with K scaled to match.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.sources import (
    FrameCache,
    KittiOdometry,
    KittiRaw,
    Resized,
    Source,
    Strided,
    SyntheticSource,
    TumRgbd,
    VideoFile,
    synthetic_split,
)
from ltmvo.config import DataConfig
from ltmvo.errors import DataError, LtmvoError
from ltmvo.evaluation.splits import load_split, resolve_split
from ltmvo.evaluation.trajectory import read_trajectory
from recipes.experiment.args import RecipeArgs

__all__ = ["ExperimentData", "WithGroundTruth", "build_data", "SMOKE_SYNTHETIC"]

# Test sequences of the synthetic benchmark are rendered at KITTI's working resolution and resized,
# as real frames are: the learned methods see the working size, the geometric baseline the native
# frames (feature matching fails on 64-pixel-high images). Training sequences are rendered at the
# working size, or as the test sequences are with DataConfig.native_train_renders.
SYNTHETIC_NATIVE = (192, 640)
# Tiny synthetic sequences for --preset smoke: recipes run end to end in seconds.
SMOKE_SYNTHETIC = {"train": ((0, 100), (1, 100)), "test": ((9, 60),)}  # 100: the 97-frame stage-2 windows
KITTI_ODOMETRY_DEFAULT = {"train": tuple(f"{i:02d}" for i in range(9)), "test": ("09", "10")}


@dataclass
class ExperimentData:
    """The sources a recipe trains and tests on (already at the working size)."""

    train: list[Source]
    test: list[Source]
    skipped: tuple[str, ...] = ()


class WithGroundTruth(Source):
    """``source`` with ground-truth poses taken from elsewhere (e.g. pseudo ground truth files).

    Args:
        source: the frames.
        poses: ``[N, 4, 4]`` camera-to-world poses, one per frame of ``source``.
        origin: where the poses came from, for messages.
    """

    def __init__(self, source: Source, poses: np.ndarray, origin: str) -> None:
        if len(poses) != len(source):
            raise DataError(f"{origin}: {len(poses)} poses for {len(source)} frames of {source.name}")
        self.source = source
        super().__init__(
            name=source.name, K=source.K, timestamps=source.timestamps, poses=poses, image_size=source.image_size
        )

    def close(self) -> None:
        self.source.close()

    def _read_image(self, index: int) -> np.ndarray:
        return self.source.image(index)


def _synthetic(args: RecipeArgs, train_size: tuple[int, int]) -> tuple[list[Source], list[Source]]:
    """Training sequences rendered at ``train_size``, test sequences at :data:`SYNTHETIC_NATIVE`."""
    if args.preset == "smoke" and not (args.train or args.test):
        train = [SyntheticSource(seed, n, *train_size) for seed, n in SMOKE_SYNTHETIC["train"]]
        test = [SyntheticSource(seed, n, *SYNTHETIC_NATIVE) for seed, n in SMOKE_SYNTHETIC["test"]]
        return train, test
    split = synthetic_split()
    lengths = {s.seed: s.length for s in (*split.train, *split.test)}

    def pick(names: tuple[str, ...], default, size: tuple[int, int]) -> list[Source]:
        if not names:
            return [s.source(*size) for s in default]
        return [SyntheticSource(int(n), lengths.get(int(n), 1000), *size) for n in names]

    return pick(args.train, split.train, train_size), pick(args.test, split.test, SYNTHETIC_NATIVE)


def _kitti_raw(root: Path, name: str, camera: int) -> Source:
    """``2011_09_26_drive_0036_sync``, ``2011_09_26/2011_09_26_drive_0036_sync`` or ``2011_09_26/0036``."""
    tail = name.rstrip("/").split("/")[-1]
    if "_drive_" in tail:
        date, drive = tail.split("_drive_", 1)
        drive = drive.removesuffix("_sync")
    elif "/" in name:
        date, drive = name.split("/", 1)
    else:
        raise LtmvoError(f"KITTI raw sequence {name!r}: expected DATE_drive_XXXX_sync or DATE/XXXX")
    return KittiRaw(root, date, int(drive), camera)


def _tum(root: Path, name: str, max_diff: float) -> Source:
    for candidate in (root / name, root / f"rgbd_dataset_{name}", root / f"rgbd_dataset_freiburg{name}"):
        if candidate.is_dir():
            return TumRgbd(candidate, max_diff=max_diff)
    raise LtmvoError(f"TUM sequence {name!r}: no folder {root / name} (nor rgbd_dataset_{name})")


def _one(kind: str, root: Path | None, name: str, args: RecipeArgs) -> Source:
    if root is None:
        raise LtmvoError(f"--data {kind} needs --root (the dataset's location)")
    if kind == "kitti_odometry":
        return KittiOdometry(root, name, args.camera)
    if kind == "kitti_raw":
        return _kitti_raw(root, name, args.camera)
    if kind == "tum":
        return _tum(root, name, args.max_diff)
    raise LtmvoError(f"--data {kind}: unknown kind")


def _with_gt_dir(source: Source, name: str, gt_dir: Path | None) -> Source:
    if gt_dir is None:
        return source
    path = gt_dir / f"{name}.txt"
    if not path.is_file():
        return source
    poses, _ = read_trajectory(path, fmt="kitti")
    return WithGroundTruth(source, poses, str(path))


def build_data(args: RecipeArgs, data: DataConfig) -> ExperimentData:
    """The recipe's train and test sources at ``data``'s working size, every ``data.stride``-th frame.

    The kind and the root come from ``data.source`` and ``data.root``, the sequences from
    ``args``. With a stride N > 1 training snippets and test sequences alike take every N-th frame,
    so the motion between the frames a network sees is the same in training and at test time;
    such a sequence is named ``<name>-every<N>``.

    Raises:
        LtmvoError: a missing root, sequence, calibration or split member (unless
            ``--allow-missing``), named in one line; raised before any training starts.
    """
    try:
        return _build_data(args, data)
    except OSError as error:
        raise DataError(f"{error.filename or data.root}: {error.strerror or error}") from None


def _build_data(args: RecipeArgs, data: DataConfig) -> ExperimentData:
    height, width, stride = data.height, data.width, data.stride
    root = None if data.root is None else Path(data.root)
    skipped: tuple[str, ...] = ()
    if data.source == "synthetic":
        train, test = _synthetic(args, SYNTHETIC_NATIVE if data.native_train_renders else (height, width))
    elif data.source == "video":
        if root is None or not root.is_file():
            raise LtmvoError(f"--root: expected a video file for --data video, got {root}")
        if args.fov_deg is None:
            raise LtmvoError("--data video needs --fov-deg (the camera's horizontal field of view)")
        video = VideoFile(root, fov_deg=args.fov_deg)
        train, test = [video], [video]
    else:
        train_names, test_names = args.train, args.test
        if args.split:
            split = load_split(args.split)
            _, missing = resolve_split(split, root, part="all", allow_missing=args.allow_missing)
            skipped = tuple(missing)
            train_names = tuple(n for n in split.train if n not in missing)
            test_names = tuple(n for n in split.test if n not in missing)
        elif data.source == "kitti_odometry" and not (train_names or test_names):
            train_names, test_names = KITTI_ODOMETRY_DEFAULT["train"], KITTI_ODOMETRY_DEFAULT["test"]
        if not test_names:
            raise LtmvoError(f"--data {data.source}: no test sequences (give --test or --split)")
        train = [_one(data.source, root, n, args) for n in train_names]
        test = [_with_gt_dir(_one(data.source, root, n, args), n, args.gt_dir) for n in test_names]
    if stride > 1:
        # strided before resizing, so the geometric baseline (native frames) sees the same frames
        train, test = ([Strided(s, stride, name=f"{s.name}-every{stride}") for s in group] for group in (train, test))
    resize = [Resized(s, height, width) if s.image_size != (height, width) else s for s in (*train, *test)]
    # training draws the same frames for many epochs: each is rendered or decoded once
    return ExperimentData([FrameCache(s) for s in resize[: len(train)]], resize[len(train) :], skipped)
