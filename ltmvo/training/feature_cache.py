"""Stage-2 feature cache: the frozen stage-1 model's outputs for every training frame, on disk.

In stage 2 only the second layer trains (Zou et al., Sec. 3.3); the depth net, PEnc and the first
layer are frozen, so their outputs are computed once per sequence (:func:`extract`) and stage 2
reads one window at a time from memory-mapped files (:class:`FeatureCache`), so its memory does not
grow with the dataset.

Semantics (shared with the streaming agent and stage 2): the first layer runs continuously over the
whole sequence from frame 0 (its ConvLSTM state is never reset); the second layer's anchor is re-set
every N-1 frames, so frame t >= 1 has the anchor a(t) = (N-1) ceil(t / (N-1)) - (N-1)
(:func:`anchor_index`). Per frame t the cache holds, as arrays over frames:

=================  =========  ====================  ===================================================
array              dtype      per-frame shape       content
=================  =========  ====================  ===================================================
``images``         uint8      ``[H, W, 3]``         I_t as given (the loss warps these)
``disparity``      float16    ``[1, H, W]``         scale-0 sigmoid disparity, which the loss warps
                                                    with (float16: half the bytes of float32, rounding
                                                    error <= 2.5e-4 on (0, 1))
``depth_features`` float32    ``[Cd, H/32, W/32]``  DEnc(I_t) (only if the second layer fuses depth)
``first_hidden``   float32    ``[C1, h, w]``        H_t after frame t; row 0 is the zero initial state
``pose_features``  float32    ``[Cp, h, w]``        PEnc(I_{a(t)}, I_t) (only if fused); row 0 zeros
=================  =========  ====================  ===================================================

(h x w: PEnc's grid, H/64 x W/64 rounded up.) Each chunk also stores ``first_cell``, the first
layer's cell state after its last frame, so that an interrupted extraction resumes bit-exactly.

Layout of ``root/<sequence>/``: ``progress.json`` (the extraction's identity, written first),
``c00000.<array>.npy`` ... (chunk k holds frames [k S, (k+1) S), S = chunk_size), ``c00000.json``
(the chunk's sha256s, written after its arrays: its presence marks the chunk complete) and
``manifest.json`` (written last: identity, dtypes, shapes, the chunk list with sha256s). Every file is
written to a temporary name and renamed (atomic on POSIX), so a crash leaves no half-written file
under a final name.

The identity of a cache: the model's ``state_dict_hash`` (:func:`~ltmvo.training.checkpoints.state_dict_hash`
of the whole stage-1 model), its ``frozen_hash`` (the same over everything but the second layer:
what stage 2 checks, since stage 2 changes the second layer only), the model config, N, the image
size, K and the frame count. :func:`extract` refuses to add to a cache of another identity and
:meth:`FeatureCache.check_model` refuses a model whose frozen part or config differs.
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

from ltmvo.errors import DataError, LtmvoError
from ltmvo.nn.pose_net import RecurrentPoseNet
from ltmvo.nn.vo_model import VOModel
from ltmvo.training.checkpoints import state_dict_hash

__all__ = [
    "CacheError",
    "CacheSequence",
    "CachedWindow",
    "FeatureCache",
    "WindowDataset",
    "anchor_index",
    "extract",
    "frozen_state_dict_hash",
]

CACHE_FORMAT = "ltmvo-feature-cache"
CACHE_VERSION = 1
SECOND_LAYER_PREFIX = "pose_net.second."
# what must agree between a cache and the model / settings that use it
IDENTITY_KEYS = (
    "format", "version", "sequence", "num_frames", "state_dict_hash", "frozen_hash", "model_config",
    "snippet_length", "image_size", "K", "arrays",
)  # fmt: skip
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class CacheError(LtmvoError):
    """A feature cache is incomplete, corrupt, or does not match the model or settings using it."""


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


def frozen_state_dict_hash(model: VOModel) -> str:
    """:func:`state_dict_hash` of everything but the second layer (what stage 2 must not change)."""
    sd = model.state_dict()
    return state_dict_hash({k: v for k, v in sd.items() if not k.startswith(SECOND_LAYER_PREFIX)})


# ----------------------------------------------------------------------------------------------- files


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, value: Mapping[str, Any]) -> None:
    _write_atomic(path, json.dumps(value, indent=1, sort_keys=True).encode())


def _read_json(path: Path) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CacheError(f"{path}: unreadable ({err})") from err
    if not isinstance(value, dict):
        raise CacheError(f"{path}: expected a JSON object")
    return value


def _save_npy(path: Path, array: np.ndarray) -> str:
    """Write ``array`` atomically; return the sha256 of the file's bytes."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    data = buf.getvalue()
    _write_atomic(path, data)
    return hashlib.sha256(data).hexdigest()


def _differences(expected: Mapping[str, Any], found: Mapping[str, Any], keys: Iterable[str]) -> list[str]:
    out = []
    for key in keys:
        want, got = expected.get(key), found.get(key)
        if want == got:
            continue
        if isinstance(want, dict) and isinstance(got, dict):
            sub = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
            out.extend(f"{key}.{k}: cache has {got.get(k)!r}, expected {want.get(k)!r}" for k in sub)
        else:
            out.append(f"{key}: cache has {got!r}, expected {want!r}")
    return out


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
    if pose_net.second.use_depth_features:  # type: ignore[union-attr]
        specs["depth_features"] = ("float32", list(feats[-1].shape[1:]))
    if pose_net.second.use_pose_features:  # type: ignore[union-attr]
        specs["pose_features"] = ("float32", list(pose.shape[1:]))
    return {k: {"dtype": d, "shape": s} for k, (d, s) in specs.items()}


def _chunk_path(seq_dir: Path, k: int, array: str) -> Path:
    return seq_dir / f"c{k:05d}.{array}.npy"


def _valid_record(seq_dir: Path, k: int, start: int, stop: int, arrays: Iterable[str]) -> dict[str, Any] | None:
    """The chunk's record if it is complete and every file's sha256 matches, else None."""
    path = seq_dir / f"c{k:05d}.json"
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        files = record["files"]
        if (record["start"], record["stop"]) != (start, stop) or set(files) != {*arrays, "first_cell"}:
            return None
        for entry in files.values():
            file = seq_dir / entry["file"]
            if not file.is_file() or _sha256(file) != entry["sha256"]:
                return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return record


@torch.no_grad()
def _compute_chunk(
    model: VOModel, seq: CacheSequence, seq_dir: Path, header: Mapping[str, Any], k: int, start: int, stop: int,
    batch_size: int, device: torch.device,
) -> dict[str, np.ndarray]:  # fmt: skip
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
        prev_images = np.load(_chunk_path(seq_dir, k - 1, "images"), mmap_mode="r")
        prev_hidden = np.load(_chunk_path(seq_dir, k - 1, "first_hidden"), mmap_mode="r")
        prev_cell = np.load(_chunk_path(seq_dir, k - 1, "first_cell"))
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
    if feats:
        feat = torch.cat(feats)
        for i, t in enumerate(steps):
            _, state = pose_net.first.step(feat[i : i + 1], state)
            hidden[t - start], cell = state[0][0], state[1][0]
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
    if "depth_features" in arrays:
        out["depth_features"] = torch.cat(dfeat).cpu().numpy()
    if use_pose:
        out["pose_features"] = pose.cpu().numpy()
    return out


def _write_chunk(seq_dir: Path, k: int, start: int, stop: int, arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    files = {}
    for name, value in arrays.items():
        path = _chunk_path(seq_dir, k, name)
        files[name] = {"file": path.name, "sha256": _save_npy(path, value), "shape": list(value.shape),
                       "dtype": str(value.dtype)}  # fmt: skip
    record = {"index": k, "start": start, "stop": stop, "files": files}
    _write_json(seq_dir / f"c{k:05d}.json", record)
    return record


def _extract_one(
    model: VOModel, seq: CacheSequence, root: Path, *, snippet_length: int, chunk_size: int, batch_size: int,
    overwrite: bool, on_chunk: Callable[[str, int, int], None] | None, device: torch.device,
    weights: Mapping[str, Any],
) -> Path:  # fmt: skip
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
    for existing, keys in ((seq_dir / "manifest.json", IDENTITY_KEYS), (seq_dir / "progress.json", header)):
        if not existing.is_file():
            continue
        diff = _differences(header, _read_json(existing), keys)
        if diff and not overwrite:
            raise CacheError(
                f"{existing}: the cache was made with other settings ({'; '.join(diff)}); remove {seq_dir} "
                "or pass overwrite=True"
            )
        if diff:
            shutil.rmtree(seq_dir)
        break
    seq_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = seq_dir / "manifest.json"
    if manifest_path.is_file():
        header["chunk_size"] = _read_json(manifest_path)["chunk_size"]  # a complete cache keeps its layout
    else:
        _write_json(seq_dir / "progress.json", header)
    size = header["chunk_size"]
    bounds = [(c, min(c + size, n)) for c in range(0, n, size)]
    records, changed = [], not manifest_path.is_file()
    for k, (start, stop) in enumerate(bounds):
        record = _valid_record(seq_dir, k, start, stop, header["arrays"])
        if record is None:
            changed = True
            arrays = _compute_chunk(model, seq, seq_dir, header, k, start, stop, batch_size, device)
            record = _write_chunk(seq_dir, k, start, stop, arrays)
            if on_chunk is not None:
                on_chunk(seq.name, k, len(bounds))
        records.append(record)
    if changed:
        _write_json(manifest_path, {**header, "chunks": records})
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
            _extract_one(model, seq, root, snippet_length=snippet_length, chunk_size=chunk_size,
                         batch_size=batch_size, overwrite=overwrite, on_chunk=on_chunk, device=device,
                         weights=weights)
            for i, seq in enumerate(sequences) if i % world_size == rank
        ]  # fmt: skip
    finally:
        model.train(was_training)


# -------------------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class CachedWindow:
    """The cached inputs of one stage-2 window: frames s .. s+L-1, L = M(N-1)+1, row j is frame s+j.

    Attributes:
        images: ``[L, 3, H, W]`` uint8 (divide by 255 for the loss).
        anchor_disps: ``[M, 1, H, W]`` float32 disparities of the anchors s + m(N-1), m < M.
        first_hidden: ``[L, C1, h, w]`` H_t (row 0, the state at s, is not read by the second layer).
        pose_features: ``[L, Cp, h, w]`` PEnc(I_{a(t)}, I_t) (row 0 unused), or None.
        depth_features: ``[L, Cd, hd, wd]`` DEnc(I_t), or None.
        K: ``[3, 3]`` float32 intrinsics.
    """

    images: torch.Tensor
    anchor_disps: torch.Tensor
    first_hidden: torch.Tensor
    pose_features: torch.Tensor | None
    depth_features: torch.Tensor | None
    K: torch.Tensor

    def as_dict(self) -> dict[str, torch.Tensor]:
        """The tensors by field name, without the absent ones (collatable by a DataLoader)."""
        return {k: v for k, v in self.__dict__.items() if v is not None}


class FeatureCache:
    """Read access to a cache written by :func:`extract` (every sequence of ``root``).

    Windows are read through ``np.load(mmap_mode="r")``, so only the window in hand is in memory. A
    chunk file is checked against its sha256 the first time this object reads it (``verify=True``),
    or all at once by :meth:`verify_all`.

    Args:
        root: the cache directory.
        verify: check each chunk file's sha256 on its first read.

    Raises:
        CacheError: no sequence, an incomplete sequence (no manifest), an unknown format, or
            sequences made with different models or settings.
    """

    def __init__(self, root: str | os.PathLike[str], *, verify: bool = True) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise CacheError(f"{self.root}: no such cache directory")
        self.verify = verify
        self._manifests: dict[str, dict[str, Any]] = {}
        for seq_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            path = seq_dir / "manifest.json"
            if not path.is_file():
                raise CacheError(f"{seq_dir}: no manifest.json, the extraction is incomplete (run extract to resume)")
            manifest = _read_json(path)
            if manifest.get("format") != CACHE_FORMAT or manifest.get("version") != CACHE_VERSION:
                raise CacheError(f"{path}: not a version-{CACHE_VERSION} {CACHE_FORMAT} manifest")
            self._manifests[seq_dir.name] = manifest
        if not self._manifests:
            raise CacheError(f"{self.root}: the cache holds no sequence")
        first_name, first = next(iter(self._manifests.items()))
        shared = ("state_dict_hash", "frozen_hash", "model_config", "snippet_length", "image_size", "arrays")
        for name, manifest in self._manifests.items():
            diff = _differences(first, manifest, shared)
            if diff:
                raise CacheError(f"{self.root / name}: made with other settings than {first_name} ({'; '.join(diff)})")
        self._verified: set[str] = set()

    @property
    def sequences(self) -> list[str]:
        """Names of the cached sequences, sorted."""
        return list(self._manifests)

    def manifest(self, sequence: str) -> dict[str, Any]:
        """The manifest of ``sequence`` (a copy)."""
        return json.loads(json.dumps(self._get(sequence)))

    @property
    def snippet_length(self) -> int:
        """N of the extraction."""
        return int(self._any["snippet_length"])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` of the cached frames."""
        return tuple(self._any["image_size"])  # type: ignore[return-value]

    @property
    def model_config(self) -> dict[str, Any]:
        """The ModelConfig (as a dict) of the model the cache was made with."""
        return dict(self._any["model_config"])

    @property
    def state_dict_hash(self) -> str:
        """:func:`state_dict_hash` of the whole model the cache was made with."""
        return str(self._any["state_dict_hash"])

    def num_frames(self, sequence: str) -> int:
        """Frames of ``sequence``."""
        return int(self._get(sequence)["num_frames"])

    def check_model(self, model: VOModel, *, snippet_length: int | None = None) -> None:
        """Refuse a model whose frozen parts (all but the second layer) or config differ from the cache's.

        Raises:
            CacheError: naming the cache and what differs.
        """
        expected = {"frozen_hash": frozen_state_dict_hash(model), "model_config": asdict(model.config)}
        keys = ["frozen_hash", "model_config"]
        if snippet_length is not None:
            expected["snippet_length"] = snippet_length
            keys.append("snippet_length")
        diff = _differences(expected, self._any, keys)
        if diff:
            raise CacheError(f"{self.root}: the cache does not match this model ({'; '.join(diff)})")

    def windows(self, length: int) -> list[tuple[str, int]]:
        """Every stage-2 window ``(sequence, start)`` of ``length`` = M(N-1)+1 frames, start % (N-1) == 0."""
        step = self.snippet_length - 1
        if length < step + 1 or (length - 1) % step:
            raise ValueError(f"length: expected M * {step} + 1 frames with M >= 1, got {length}")
        return [(name, s) for name in self._manifests for s in range(0, self.num_frames(name) - length + 1, step)]

    def load_window(self, sequence: str, start: int, length: int) -> CachedWindow:
        """Read the frames ``start .. start+length-1`` of ``sequence`` (a window of :meth:`windows`).

        Raises:
            ValueError: ``start`` or ``length`` do not describe a window.
            CacheError: a chunk file is missing, has another shape, or fails its sha256.
        """
        manifest = self._get(sequence)
        step = self.snippet_length - 1
        n = int(manifest["num_frames"])
        if length < step + 1 or (length - 1) % step or start < 0 or start % step or start + length > n:
            raise ValueError(
                f"start, length: expected start % {step} == 0, length = M * {step} + 1 and start + length <= {n}, "
                f"got {start}, {length}"
            )
        rows = np.arange(start, start + length)
        arrays = manifest["arrays"]

        def read(name: str, which: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(self._rows(sequence, name, which))

        images = read("images", rows).permute(0, 3, 1, 2).contiguous()
        disps = read("disparity", rows[:-1:step]).float()
        return CachedWindow(
            images=images,
            anchor_disps=disps,
            first_hidden=read("first_hidden", rows),
            pose_features=read("pose_features", rows) if "pose_features" in arrays else None,
            depth_features=read("depth_features", rows) if "depth_features" in arrays else None,
            K=torch.tensor(manifest["K"], dtype=torch.float32),
        )

    def verify_all(self) -> None:
        """Check every chunk file of every sequence against its sha256 (reads the whole cache once).

        Raises:
            CacheError: naming the first corrupt or missing file.
        """
        for sequence, manifest in self._manifests.items():
            for chunk in manifest["chunks"]:
                for name in manifest["arrays"]:
                    self._open(sequence, chunk, name, force=True)

    @property
    def _any(self) -> dict[str, Any]:
        return next(iter(self._manifests.values()))

    def _get(self, sequence: str) -> dict[str, Any]:
        try:
            return self._manifests[sequence]
        except KeyError:
            raise KeyError(f"sequence: {sequence!r} is not in the cache {self.root} ({self.sequences})") from None

    def _open(self, sequence: str, chunk: Mapping[str, Any], name: str, *, force: bool = False) -> np.ndarray:
        entry = chunk["files"][name]
        path = self.root / sequence / entry["file"]
        if not path.is_file():
            raise CacheError(f"{path}: chunk file missing")
        if (force or self.verify) and str(path) not in self._verified:
            if _sha256(path) != entry["sha256"]:
                raise CacheError(
                    f"{path}: corrupt chunk (sha256 differs from the manifest); run extract to re-create it"
                )
            self._verified.add(str(path))
        try:
            array = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError) as err:
            raise CacheError(f"{path}: unreadable chunk ({err})") from err
        if list(array.shape) != entry["shape"] or str(array.dtype) != entry["dtype"]:
            raise CacheError(
                f"{path}: expected {entry['dtype']} {entry['shape']}, got {array.dtype} {list(array.shape)}"
            )
        return array

    def _rows(self, sequence: str, name: str, rows: np.ndarray) -> np.ndarray:
        manifest = self._manifests[sequence]
        size = int(manifest["chunk_size"])
        parts = []
        for k in np.unique(rows // size):
            chunk = manifest["chunks"][int(k)]
            mine = rows[(rows >= chunk["start"]) & (rows < chunk["stop"])]
            parts.append(np.asarray(self._open(sequence, chunk, name)[mine - chunk["start"]]))
        return np.concatenate(parts)


class WindowDataset(torch.utils.data.Dataset):
    """The stage-2 windows of a cache, M snippets each, as :meth:`CachedWindow.as_dict` items.

    Args:
        cache: a :class:`FeatureCache` (or its root directory).
        snippets: M; windows have M(N-1)+1 frames.
    """

    def __init__(self, cache: FeatureCache | str | os.PathLike[str], snippets: int) -> None:
        self.cache = cache if isinstance(cache, FeatureCache) else FeatureCache(cache)
        if snippets < 1:
            raise ValueError(f"snippets: expected >= 1, got {snippets}")
        self.length = snippets * (self.cache.snippet_length - 1) + 1
        self.index = self.cache.windows(self.length)
        if not self.index:
            raise CacheError(f"{self.cache.root}: no sequence has the {self.length} frames of a window")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        sequence, start = self.index[i]
        return self.cache.load_window(sequence, start, self.length).as_dict()
