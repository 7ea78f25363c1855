"""The named evaluation splits of the paper, shipped as small text files, and their lookup on disk.

A split file (``ltmvo/evaluation/splits/NAME.txt``, or any file given to :func:`read_split_file`)
is a header of ``#`` comment lines (source and notes; they become :attr:`Split.note`), then one
entry per line (no trailing comments)::

    dataset kitti_odometry
    train 00
    test 09
    frame 2011_09_26/2011_09_26_drive_0002_sync 0000000069 l

``dataset`` comes once, before any sequence, and names the layout the names refer to; ``train``
and ``test`` list sequences; ``frame`` lines (kitti_raw and eigen splits only) pick single frames.

Sequence names are folder names: ``00``-``21`` for KITTI odometry (``ROOT/sequences/XX``),
``2011_09_26_drive_0036_sync`` for KITTI raw (``ROOT/2011_09_26/2011_09_26_drive_0036_sync``),
``rgbd_dataset_freiburg1_360`` for TUM RGB-D (``ROOT/rgbd_dataset_freiburg1_360``). ``frame``
lines pick single frames of listed drives (Monodepth2's split-line format after the keyword),
as the Eigen depth split needs. Blank lines and later ``#`` lines are ignored.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from ltmvo.errors import DataError, LtmvoError

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

__all__ = [
    "FrameRef",
    "MissingSequencesError",
    "Split",
    "list_splits",
    "load_split",
    "read_frame_list",
    "read_split_file",
    "resolve_split",
    "sequence_path",
]

Dataset = Literal["kitti_odometry", "kitti_raw", "tum", "eigen"]
Part = Literal["train", "test", "all"]

_SEQUENCE_PATTERNS: dict[str, re.Pattern[str]] = {
    "kitti_odometry": re.compile(r"\d\d"),
    "kitti_raw": re.compile(r"(\d{4}_\d\d_\d\d)_drive_\d{4}_sync"),
    "tum": re.compile(r"rgbd_dataset_freiburg[123]_\w+"),
}
_SEQUENCE_PATTERNS["eigen"] = _SEQUENCE_PATTERNS["kitti_raw"]  # depth split of KITTI raw drives
_SEQUENCE_FORMS = {
    "kitti_odometry": "two digits, e.g. 09",
    "kitti_raw": "DATE_drive_NNNN_sync, e.g. 2011_09_26_drive_0036_sync",
    "eigen": "DATE_drive_NNNN_sync, e.g. 2011_09_26_drive_0002_sync",
    "tum": "rgbd_dataset_freiburgN_NAME, e.g. rgbd_dataset_freiburg1_360",
}


class MissingSequencesError(LtmvoError, FileNotFoundError):
    """Sequences of a split are not under the dataset root; ``missing`` names them all."""

    def __init__(self, message: str, missing: tuple[str, ...]) -> None:
        super().__init__(message)
        self.missing = missing


@dataclass(frozen=True)
class FrameRef:
    """One KITTI raw frame of a per-frame split (Monodepth2's ``folder index side`` line).

    Attributes:
        folder: ``DATE/DRIVE``, e.g. ``2011_09_26/2011_09_26_drive_0002_sync``.
        index: the frame number (file ``{index:010d}``).
        side: ``"l"`` (camera 2, left colour) or ``"r"`` (camera 3).
    """

    folder: str
    index: int
    side: Literal["l", "r"]

    @property
    def date(self) -> str:
        """The date folder, which holds the calibration files."""
        return self.folder.split("/")[0]

    @property
    def drive(self) -> str:
        """The drive's folder name, as a split names the sequence."""
        return self.folder.split("/")[1]

    @property
    def camera(self) -> int:
        """KITTI camera index: 2 for ``l``, 3 for ``r``."""
        return 2 if self.side == "l" else 3

    def image_path(self, root: str | Path, ext: str = "png") -> Path:
        """``ROOT/DATE/DRIVE/image_0K/data/NNNNNNNNNN.ext`` (KITTI ships png; Monodepth2 converts to jpg)."""
        return Path(root) / self.folder / f"image_0{self.camera}" / "data" / f"{self.index:010d}.{ext}"

    def velodyne_path(self, root: str | Path) -> Path:
        """``ROOT/DATE/DRIVE/velodyne_points/data/NNNNNNNNNN.bin``."""
        return Path(root) / self.folder / "velodyne_points" / "data" / f"{self.index:010d}.bin"

    def calib_dir(self, root: str | Path) -> Path:
        """``ROOT/DATE``, the folder with ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt``."""
        return Path(root) / self.date


@dataclass(frozen=True)
class Split:
    """A named set of train and test sequences of one dataset.

    Attributes:
        name: the split's name (its file name without ``.txt``).
        dataset: the layout the sequence names refer to (``eigen`` uses the KITTI raw layout).
        train: training sequences, in file order (may be empty).
        test: test sequences, in file order (may be empty).
        note: the file's header comments: source and caveats.
        frames: single frames of the test/train drives for per-frame (depth) splits, else empty.
    """

    name: str
    dataset: Dataset
    train: tuple[str, ...]
    test: tuple[str, ...]
    note: str
    frames: tuple[FrameRef, ...] = ()

    def sequences(self, part: Part = "all") -> tuple[str, ...]:
        """The train, test or all (train then test) sequences."""
        if part == "train":
            return self.train
        if part == "test":
            return self.test
        if part == "all":
            return self.train + self.test
        raise DataError(f"part: expected 'train', 'test' or 'all', got {part!r}")


def _parse_frame(fields: list[str], where: str) -> FrameRef:
    if len(fields) != 3:
        raise DataError(f"{where}: expected 'DATE/DRIVE INDEX SIDE', got {' '.join(fields)!r}")
    folder, index, side = fields
    date, sep, drive = folder.partition("/")
    match = _SEQUENCE_PATTERNS["kitti_raw"].fullmatch(drive)
    if not sep or match is None or match.group(1) != date:
        raise DataError(f"{where}: expected a folder like 2011_09_26/2011_09_26_drive_0002_sync, got {folder!r}")
    if not index.isdigit():
        raise DataError(f"{where}: expected a frame number, got {index!r}")
    if side not in ("l", "r"):
        raise DataError(f"{where}: expected side 'l' or 'r', got {side!r}")
    return FrameRef(folder, int(index), side)  # type: ignore[arg-type]


def _parse_split(text: str, source: str, name: str) -> Split:
    dataset: str | None = None
    parts: dict[str, list[str]] = {"train": [], "test": []}
    first_line: dict[str, int] = {}
    frames: list[tuple[FrameRef, str]] = []
    header: list[str] = []
    in_header = True
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        where = f"{source}:{lineno}"
        if line.startswith("#"):
            if in_header:
                header.append(line[1:].strip())
            continue
        if not line:
            continue
        in_header = False
        keyword, *fields = line.split()
        if keyword == "dataset":
            if dataset is not None:
                raise DataError(f"{where}: a second 'dataset' line")
            if len(fields) != 1 or fields[0] not in _SEQUENCE_PATTERNS:
                raise DataError(f"{where}: expected 'dataset' and one of {', '.join(_SEQUENCE_PATTERNS)}, got {line!r}")
            dataset = fields[0]
        elif keyword in ("train", "test", "frame"):
            if dataset is None:
                raise DataError(f"{where}: '{keyword}' before the 'dataset' line")
            if keyword == "frame":
                if dataset not in ("kitti_raw", "eigen"):
                    raise DataError(f"{where}: 'frame' lines belong to kitti_raw or eigen splits, not {dataset}")
                frames.append((_parse_frame(fields, where), where))
                continue
            if len(fields) != 1:
                raise DataError(f"{where}: expected '{keyword} SEQUENCE', got {line!r}")
            seq = fields[0]
            if not _SEQUENCE_PATTERNS[dataset].fullmatch(seq):
                raise DataError(f"{where}: {seq!r} is not a {dataset} sequence ({_SEQUENCE_FORMS[dataset]})")
            if seq in first_line:
                raise DataError(f"{where}: {seq} already listed on line {first_line[seq]}")
            first_line[seq] = lineno
            parts[keyword].append(seq)
        else:
            raise DataError(f"{where}: unknown entry {keyword!r} (expected dataset, train, test or frame)")
    if dataset is None:
        raise DataError(f"{source}: no 'dataset' line")
    if not parts["train"] and not parts["test"]:
        raise DataError(f"{source}: no train or test sequence")
    for frame, where in frames:
        if frame.drive not in first_line:
            raise DataError(f"{where}: frame of {frame.drive}, which is not a train or test sequence of this split")
    return Split(
        name=name,
        dataset=dataset,  # type: ignore[arg-type]
        train=tuple(parts["train"]),
        test=tuple(parts["test"]),
        note="\n".join(header).strip(),
        frames=tuple(f for f, _ in frames),
    )


def _split_files() -> dict[str, Traversable]:
    folder = resources.files("ltmvo.evaluation") / "splits"
    return {p.name[: -len(".txt")]: p for p in folder.iterdir() if p.name.endswith(".txt")}


def list_splits() -> tuple[str, ...]:
    """Names of the splits shipped with ltmvo, sorted.

    Example:
        >>> "kitti_odometry" in list_splits()
        True
    """
    return tuple(sorted(_split_files()))


def load_split(name: str) -> Split:
    """Load a shipped split by name.

    Args:
        name: one of :func:`list_splits` (``kitti_odometry``, ``kitti_odometry_11_21``,
            ``kitti_raw_table12``, ``eigen_test``, ``tum_xue2019``).

    Returns:
        The split.

    Raises:
        LtmvoError: unknown name (the message lists the known ones).

    Example:
        >>> load_split("kitti_odometry").test
        ('09', '10')
    """
    files = _split_files()
    if name not in files:
        raise LtmvoError(f"unknown split {name!r}; known splits: {', '.join(sorted(files))}")
    return _parse_split(files[name].read_text(), f"ltmvo/evaluation/splits/{name}.txt", name)


def read_split_file(path: str | Path) -> Split:
    """Read a split file of your own (same format as the shipped ones; name = file stem).

    Raises:
        FileNotFoundError: no such file.
        DataError: malformed content; the message names the file and the 1-based line.
    """
    path = Path(path)
    return _parse_split(path.read_text(), str(path), path.stem)


def read_frame_list(path: str | Path) -> tuple[FrameRef, ...]:
    """Read a Monodepth2-style frame list (``DATE/DRIVE INDEX SIDE`` per line, e.g. a test_files.txt).

    Raises:
        FileNotFoundError: no such file.
        DataError: a malformed line (the message names the file and the 1-based line) or no frame.
    """
    path = Path(path)
    frames = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip() and not line.lstrip().startswith("#"):
            frames.append(_parse_frame(line.split(), f"{path}:{lineno}"))
    if not frames:
        raise DataError(f"{path}: no frame lines")
    return tuple(frames)


def sequence_path(dataset: Dataset, root: str | Path, sequence: str) -> Path:
    """Where a sequence of ``dataset`` lives under ``root`` (the folder's name is the sequence's).

    Args:
        dataset: ``kitti_odometry`` (``ROOT/sequences/XX``), ``kitti_raw`` or ``eigen``
            (``ROOT/DATE/DATE_drive_NNNN_sync``) or ``tum`` (``ROOT/rgbd_dataset_...``).
        root: the dataset root.
        sequence: a sequence name of that dataset.

    Returns:
        The sequence folder (which may not exist).

    Example:
        >>> sequence_path("kitti_raw", "/data/raw", "2011_09_26_drive_0036_sync").as_posix()
        '/data/raw/2011_09_26/2011_09_26_drive_0036_sync'
    """
    if dataset not in _SEQUENCE_PATTERNS:
        raise DataError(f"dataset: expected one of {', '.join(_SEQUENCE_PATTERNS)}, got {dataset!r}")
    match = _SEQUENCE_PATTERNS[dataset].fullmatch(sequence)
    if match is None:
        raise DataError(f"sequence: {sequence!r} is not a {dataset} sequence ({_SEQUENCE_FORMS[dataset]})")
    root = Path(root)
    if dataset == "kitti_odometry":
        return root / "sequences" / sequence
    if dataset == "tum":
        return root / sequence
    return root / match.group(1) / sequence


def resolve_split(
    split: Split | str,
    root: str | Path,
    *,
    part: Part = "all",
    allow_missing: bool = False,
) -> tuple[tuple[Path, ...], tuple[str, ...]]:
    """Find a split's sequences under a dataset root.

    Args:
        split: a :class:`Split` or the name of a shipped one.
        root: the dataset root (layouts in :func:`sequence_path`).
        part: check the ``train``, ``test`` or ``all`` sequences.
        allow_missing: return what is there instead of raising when sequences are missing.

    Returns:
        ``(present, missing)``: the folders found, in split order (``path.name`` is the sequence
        name), and the names of the sequences not found (empty unless ``allow_missing``).

    Raises:
        MissingSequencesError: some sequences are missing and ``allow_missing`` is False; the
            message lists every missing one and where it was looked for.
    """
    if isinstance(split, str):
        split = load_split(split)
    present: list[Path] = []
    missing: list[str] = []
    for seq in split.sequences(part):
        path = sequence_path(split.dataset, root, seq)
        if path.is_dir():
            present.append(path)
        else:
            missing.append(seq)
    if missing and not allow_missing:
        hint = ""
        if split.dataset == "kitti_odometry" and Path(root).name == "sequences":
            hint = " (pass the folder that contains 'sequences', not 'sequences' itself)"
        raise MissingSequencesError(
            f"split {split.name!r} ({part}): {len(missing)} of {len(split.sequences(part))} sequences "
            f"missing under {root}{hint}: {', '.join(missing)} (looked for folders like "
            f"{sequence_path(split.dataset, root, missing[0])}); pass allow_missing to use what is there",
            tuple(missing),
        )
    return tuple(present), tuple(missing)
