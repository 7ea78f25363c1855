"""Stage-2 feature cache, extraction side: the frozen stage-1 model's outputs for every training frame, on disk.

In stage 2 only the second layer trains (Zou et al., Sec. 3.3); the depth net, PEnc and the first
layer are frozen, so their outputs are computed once per sequence (:func:`extract`) and stage 2
reads one window at a time from memory-mapped files
(:class:`~ltmvo.training.cache_reader.FeatureCache`), so its memory does not grow with the dataset.

Semantics (shared with the streaming agent and stage 2): the first layer runs continuously over the
whole sequence from frame 0 (its ConvLSTM state is never reset); the second layer's anchor is re-set
every N-1 frames, so frame t >= 1 has the anchor a(t) = (N-1) ceil(t / (N-1)) - (N-1)
(:func:`anchor_index`).

The cached arrays, the files' layout and a cache's identity are described in
:mod:`ltmvo.training.cache_format`; reading is :mod:`ltmvo.training.cache_reader`. The reading
classes (:class:`FeatureCache`, :class:`CachedWindow`, :class:`WindowDataset`), :class:`CacheError`
and :func:`frozen_state_dict_hash` are re-exported here.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from ltmvo.checkpoints import state_dict_hash
from ltmvo.errors import DataError
from ltmvo.files import atomic_write
from ltmvo.nn.pose_net import RecurrentPoseNet
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.cache_format import (
    CACHE_FORMAT,
    CACHE_VERSION,
    IDENTITY_KEYS,
    OPTIONAL_ARRAYS,
    CacheError,
    chunk_file,
    chunk_record_file,
    differences,
    frozen_state_dict_hash,
    read_json,
    sha256_file,
)
from ltmvo.training.cache_reader import CachedWindow, FeatureCache, WindowDataset, verify_cache

__all__ = [
    "CacheError",
    "CacheSequence",
    "CachedWindow",
    "FeatureCache",
    "WindowDataset",
    "anchor_index",
    "extract",
    "frozen_state_dict_hash",
    "verify_cache",
]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class FrameSequence(Protocol):
    """Anything with ``len()`` whose ``[i]`` is an ``[H, W, 3]`` uint8 RGB numpy image."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> np.ndarray: ...


@dataclass(frozen=True)
class CacheSequence:
    """One training sequence for :func:`extract` (recipes adapt ``envs`` sources to it).

    A lazy view of a source keeps only one chunk of frames in memory::

        class Images:
            def __init__(self, source): self.source = source
            def __len__(self): return len(self.source)
            def __getitem__(self, i): return self.source[i].image

        CacheSequence("synthetic-00", Images(source), source.K)

    Attributes:
        name: the sequence's directory name (letters, digits, ``._-``; unique within a cache).
        frames: ``len()`` and ``[i]`` -> ``[H, W, 3]`` uint8 RGB at the model's working size (H and W
            multiples of 32); the model sees ``frame / 255``.
        K: ``[3, 3]`` intrinsics in pixels of these frames.
    """

    name: str
    frames: FrameSequence
    K: np.ndarray


def anchor_index(t: int, snippet_length: int) -> int:
    """The second layer's anchor of frame ``t >= 1``: (N-1) ceil(t / (N-1)) - (N-1)."""
    if t < 1:
        raise ValueError(f"t: frame 0 has no anchor, expected t >= 1, got {t}")
    step = snippet_length - 1
    return step * ((t - 1) // step)


# ----------------------------------------------------------------------------------------------- files


def _write_json(path: Path, value: Mapping[str, Any]) -> None:
    atomic_write(path, json.dumps(value, indent=1, sort_keys=True))


def _save_npy(path: Path, array: np.ndarray) -> str:
    """Write ``array`` atomically; return the sha256 of the file's bytes."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    data = buf.getvalue()
    atomic_write(path, data)
    return hashlib.sha256(data).hexdigest()


# ------------------------------------------------------------------------------------------ extraction


def _check_model(model: VOModel) -> RecurrentPoseNet:
    if not isinstance(model, VOModel) or not model.has_second_layer:
        raise ValueError("model: expected a two-layer VOModel (stage 2 trains its second layer)")
    return model.pose_net  # type: ignore[return-value]


def _frame(frames: FrameSequence, index: int, name: str, size: tuple[int, int] | None) -> np.ndarray:
    image = frames[index]
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        desc = f"{image.dtype} {list(image.shape)}" if isinstance(image, np.ndarray) else type(image).__name__
        raise DataError(f"sequence {name!r}, frame {index}: expected an [H, W, 3] uint8 image, got {desc}")
    if size is not None and image.shape[:2] != size:
        raise DataError(f"sequence {name!r}, frame {index}: expected size {list(size)}, got {list(image.shape[:2])}")
    return image


def _to_tensor(images: np.ndarray, device: torch.device) -> torch.Tensor:
    """``[T, H, W, 3]`` uint8 -> ``[T, 3, H, W]`` float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float() / 255.0


@torch.no_grad()
def _array_specs(model: VOModel, height: int, width: int, device: torch.device) -> dict[str, dict[str, Any]]:
    """Per-frame dtype and shape of every cached array, found by running the networks once."""
    pose_net = _check_model(model)
    x = torch.zeros(1, 3, height, width, device=device)
    _, feats = model.depth_net(x)
    pose = pose_net.encoder(x, x)
    _, (h, _) = pose_net.first.step(pose, None)
    specs = {
        "images": ("uint8", [height, width, 3]),
        "disparity": ("float16", [1, height, width]),
        "first_hidden": ("float32", list(h.shape[1:])),
    }
    optional = {"depth_features": feats[-1].shape[1:], "pose_features": pose.shape[1:], "first_rel_vec": [6]}
    for name, wanted in OPTIONAL_ARRAYS.items():
        if getattr(pose_net.second, wanted):
            specs[name] = ("float32", list(optional[name]))
    return {k: {"dtype": d, "shape": s} for k, (d, s) in specs.items()}


def _readable(path: Path) -> dict[str, Any] | None:
    """The JSON object in ``path``; None if the file is missing or damaged (it is then re-created)."""
    try:
        return read_json(path) if path.is_file() else None
    except CacheError:
        return None


def _valid_chunk_size(value: Any, snippet_length: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= max(1, snippet_length - 1)


def _valid_record(seq_dir: Path, k: int, start: int, stop: int, arrays: Iterable[str]) -> dict[str, Any] | None:
    """The chunk's record if it is complete and every file's sha256 matches, else None."""
    path = chunk_record_file(seq_dir, k)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        files = record["files"]
        if (record["start"], record["stop"]) != (start, stop) or set(files) != {*arrays, "first_cell"}:
            return None
        for entry in files.values():
            file = seq_dir / entry["file"]
            if not file.is_file() or sha256_file(file) != entry["sha256"]:
                return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return record


@torch.no_grad()
def _compute_chunk(
    model: VOModel,
    seq: CacheSequence,
    seq_dir: Path,
    header: Mapping[str, Any],
    k: int,
    start: int,
    stop: int,
    batch_size: int,
    device: torch.device,
) -> dict[str, np.ndarray]:
    pose_net = _check_model(model)
    n_snip = header["snippet_length"]
    size = tuple(header["image_size"])
    arrays = header["arrays"]
    own = np.stack([_frame(seq.frames, i, seq.name, size) for i in range(start, stop)])
    state = None
    low = start
    if start > 0:
        # the previous chunk (already on disk) supplies I_{t-1}, the anchor image and the first
        # layer's state, so a resumed extraction continues exactly where the interrupted one was
        low = anchor_index(start, n_snip)
        prev_images = np.load(chunk_file(seq_dir, k - 1, "images"), mmap_mode="r")
        prev_hidden = np.load(chunk_file(seq_dir, k - 1, "first_hidden"), mmap_mode="r")
        prev_cell = np.load(chunk_file(seq_dir, k - 1, "first_cell"))
        prev_start = start - prev_images.shape[0]
        own = np.concatenate([prev_images[low - prev_start :], own])
        state = (
            torch.from_numpy(np.array(prev_hidden[-1:])).to(device),
            torch.from_numpy(prev_cell[None]).to(device),
        )
    images = _to_tensor(own, device)  # frames low .. stop-1
    mine = images[start - low :]

    disp, dfeat = [], []
    for i in range(0, mine.shape[0], batch_size):
        d, f = model.depth_net(mine[i : i + batch_size])
        disp.append(d[0])
        dfeat.append(f[-1])

    use_pose = "pose_features" in arrays
    steps = list(range(max(start, 1), stop))
    # PEnc(I_{t-1}, I_t) feeds the first layer and PEnc(I_a(t), I_t) the second: one pair when a(t) = t-1
    anchored = [t for t in steps if anchor_index(t, n_snip) != t - 1] if use_pose else []
    pairs = [(t - 1, t) for t in steps] + [(anchor_index(t, n_snip), t) for t in anchored]
    feats = []
    for i in range(0, len(pairs), batch_size):
        index = torch.tensor(pairs[i : i + batch_size], device=device) - low
        feats.append(pose_net.encoder(images[index[:, 0]], images[index[:, 1]]))

    hidden = torch.zeros(stop - start, *arrays["first_hidden"]["shape"], device=device)
    cell = torch.zeros_like(hidden[0])
    rel = torch.zeros(stop - start, 6, device=device)
    if feats:
        feat = torch.cat(feats)
        for i, t in enumerate(steps):
            rel_vec, state = pose_net.first.step(feat[i : i + 1], state)
            hidden[t - start], cell, rel[t - start] = state[0][0], state[1][0], rel_vec[0]
    if use_pose:
        pose = torch.zeros(stop - start, *arrays["pose_features"]["shape"], device=device)
        if feats:
            pose[[t - start for t in steps]] = feat[: len(steps)]
            pose[[t - start for t in anchored]] = feat[len(steps) :]
    out = {
        "images": own[start - low :],
        "disparity": torch.cat(disp).cpu().numpy().astype(np.float16),
        "first_hidden": hidden.cpu().numpy(),
        "first_cell": cell.cpu().numpy(),
    }
    optional = {
        "depth_features": lambda: torch.cat(dfeat),
        "pose_features": lambda: pose,
        "first_rel_vec": lambda: rel,
    }
    out.update({name: optional[name]().cpu().numpy() for name in OPTIONAL_ARRAYS if name in arrays})
    return out


def _write_chunk(seq_dir: Path, k: int, start: int, stop: int, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    files = {}
    for name, value in arrays.items():
        path = chunk_file(seq_dir, k, name)
        files[name] = {
            "file": path.name,
            "sha256": _save_npy(path, value),
            "shape": list(value.shape),
            "dtype": str(value.dtype),
        }
    record = {"index": k, "start": start, "stop": stop, "files": files}
    _write_json(chunk_record_file(seq_dir, k), record)
    return record


def _extract_one(
    model: VOModel,
    seq: CacheSequence,
    root: Path,
    *,
    snippet_length: int,
    chunk_size: int,
    batch_size: int,
    overwrite: bool,
    on_chunk: Callable[[str, int, int], None] | None,
    device: torch.device,
    weights: Mapping[str, Any],
) -> Path:
    n = len(seq.frames)
    if n < 1:
        raise DataError(f"sequence {seq.name!r}: no frames")
    first = _frame(seq.frames, 0, seq.name, None)
    height, width = first.shape[:2]
    if height % 32 or width % 32:
        raise DataError(f"sequence {seq.name!r}: frames must be a multiple of 32 in size, got {height} x {width}")
    K = np.asarray(seq.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise DataError(f"sequence {seq.name!r}: K must be a finite 3x3 matrix, got shape {list(K.shape)}")
    header = {
        "format": CACHE_FORMAT,
        "version": CACHE_VERSION,
        "sequence": seq.name,
        "num_frames": n,
        **weights,
        "snippet_length": snippet_length,
        "image_size": [height, width],
        "K": K.tolist(),
        "arrays": _array_specs(model, height, width, device),
        "chunk_size": chunk_size,
    }
    seq_dir = root / seq.name
    manifest_path, progress_path = seq_dir / "manifest.json", seq_dir / "progress.json"
    manifest, progress = _readable(manifest_path), _readable(progress_path)
    for existing, found, keys in ((manifest_path, manifest, IDENTITY_KEYS), (progress_path, progress, header)):
        if found is None:
            continue
        diff = differences(header, found, keys)
        if diff and not overwrite:
            raise CacheError(
                f"{existing}: the cache was made with other settings ({'; '.join(diff)}); remove {seq_dir} "
                "or pass overwrite=True"
            )
        if diff:
            shutil.rmtree(seq_dir)
            manifest = progress = None
        break
    else:
        if seq_dir.is_dir():  # chunks of unknown identity (no readable manifest or progress): redo all
            shutil.rmtree(seq_dir)
    seq_dir.mkdir(parents=True, exist_ok=True)
    if manifest is not None and _valid_chunk_size(manifest.get("chunk_size"), snippet_length):
        header["chunk_size"] = manifest["chunk_size"]  # a complete cache keeps its layout
    if progress is None:
        _write_json(progress_path, header)
    size = header["chunk_size"]
    bounds = [(c, min(c + size, n)) for c in range(0, n, size)]
    records = []
    for k, (start, stop) in enumerate(bounds):
        record = _valid_record(seq_dir, k, start, stop, header["arrays"])
        if record is None:
            arrays = _compute_chunk(model, seq, seq_dir, header, k, start, stop, batch_size, device)
            record = _write_chunk(seq_dir, k, start, stop, arrays)
            if on_chunk is not None:
                on_chunk(seq.name, k, len(bounds))
        records.append(record)
    # the chunks' own records, checked against their files, are the truth: a manifest that disagrees
    # with them (another sha256, a chunk missing, a field edited) is written again
    expected = json.loads(json.dumps({**header, "chunks": records}))  # as JSON reads it back
    if manifest != expected:
        _write_json(manifest_path, expected)
    return seq_dir


def extract(
    model: VOModel,
    sequences: Iterable[CacheSequence],
    root: str | os.PathLike[str],
    *,
    snippet_length: int = 7,
    chunk_size: int = 60,
    batch_size: int = 16,
    rank: int = 0,
    world_size: int = 1,
    overwrite: bool = False,
    on_chunk: Callable[[str, int, int], None] | None = None,
) -> list[Path]:
    """Run the frozen stage-1 ``model`` over every sequence and store what stage 2 reads.

    Idempotent and resumable: complete chunks whose files match their sha256 are skipped, missing or
    corrupt ones are (re)computed; a cache made with another model, config, snippet length, image
    size, intrinsics or frame count is refused. The model runs in eval mode on its own device, under
    ``no_grad``; its training flag is restored afterwards.

    Args:
        model: a two-layer :class:`VOModel` (its depth net, PEnc and first layer are cached).
        sequences: the training sequences (names unique).
        root: the cache directory (one sub-directory per sequence).
        snippet_length: N; anchors every N-1 frames.
        chunk_size: frames per chunk file (>= N-1; bounds the extraction's memory).
        batch_size: images per network call within a chunk.
        rank, world_size: sequence i is extracted by rank ``i % world_size`` (multi-GPU extraction).
        overwrite: replace a sequence's cache made with other settings instead of refusing it.
        on_chunk: called as ``on_chunk(sequence, chunk_index, num_chunks)`` after each chunk written.

    Returns:
        the sequence directories this rank wrote or verified.

    Raises:
        CacheError: an existing cache does not match (the message lists what differs).
        DataError: a frame is not an ``[H, W, 3]`` uint8 image of the sequence's size.
    """
    _check_model(model)
    if snippet_length < 2:
        raise ValueError(f"snippet_length: expected >= 2, got {snippet_length}")
    if chunk_size < snippet_length - 1:
        raise ValueError(f"chunk_size: expected >= snippet_length - 1 = {snippet_length - 1}, got {chunk_size}")
    if batch_size < 1:
        raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"rank, world_size: expected 0 <= rank < world_size, got {rank}, {world_size}")
    sequences = list(sequences)
    names = [s.name for s in sequences]
    for name in names:
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"sequences: invalid name {name!r} (letters, digits and ._- only)")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"sequences: duplicate names {dupes}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    device = next(model.parameters()).device
    weights = {
        "state_dict_hash": state_dict_hash(model.state_dict()),
        "frozen_hash": frozen_state_dict_hash(model),
        "model_config": asdict(model.config),
    }
    was_training = model.training
    model.eval()
    try:
        return [
            _extract_one(
                model,
                seq,
                root,
                snippet_length=snippet_length,
                chunk_size=chunk_size,
                batch_size=batch_size,
                overwrite=overwrite,
                on_chunk=on_chunk,
                device=device,
                weights=weights,
            )
            for i, seq in enumerate(sequences)
            if i % world_size == rank
        ]
    finally:
        model.train(was_training)
