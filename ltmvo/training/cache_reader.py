"""Stage-2 feature cache, reading side: windows of a cache written by
:func:`~ltmvo.training.feature_cache.extract`.

:class:`FeatureCache` opens every sequence of a cache, checks that they agree with each other and
(:meth:`FeatureCache.check_model`) with the model stage 2 trains, and reads one window at a time
from memory-mapped chunk files (:class:`CachedWindow`), so stage 2's memory does not grow with the
dataset; :class:`WindowDataset` serves the windows to a DataLoader. The arrays and the layout are
described in :mod:`ltmvo.training.cache_format`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ltmvo.nn.vo_model import VOModel
from ltmvo.training.cache_format import (
    CACHE_FORMAT,
    CACHE_VERSION,
    OPTIONAL_ARRAYS,
    CacheError,
    chunk_record_file,
    differences,
    frozen_state_dict_hash,
    read_json,
    sha256_file,
)

__all__ = ["CachedWindow", "FeatureCache", "WindowDataset", "verify_cache"]


@dataclass(frozen=True)
class CachedWindow:
    """The cached inputs of one stage-2 window: frames s .. s+L-1, L = M(N-1)+1, row j is frame s+j.

    Attributes:
        images: ``[L, 3, H, W]`` uint8 (divide by 255 for the loss).
        anchor_disps: ``[M, 1, H, W]`` float32 disparities of the anchors s + m(N-1), m < M.
        first_hidden: ``[L, C1, h, w]`` H_t (row 0, the state at s, is not read by the second layer).
        pose_features: ``[L, Cp, h, w]`` PEnc(I_{a(t)}, I_t) (row 0 unused), or None.
        depth_features: ``[L, Cd, hd, wd]`` DEnc(I_t), or None.
        first_rel_vec: ``[L, 6]`` the first layer's 6-vector of T^_{t-1->t} (row 0 unused), or None.
        K: ``[3, 3]`` float32 intrinsics.
    """

    images: torch.Tensor
    anchor_disps: torch.Tensor
    first_hidden: torch.Tensor
    pose_features: torch.Tensor | None
    depth_features: torch.Tensor | None
    K: torch.Tensor
    first_rel_vec: torch.Tensor | None = None

    def as_dict(self) -> dict[str, torch.Tensor]:
        """The tensors by field name, without the absent ones (collatable by a DataLoader)."""
        return {k: v for k, v in self.__dict__.items() if v is not None}


class FeatureCache:
    """Read access to a cache written by :func:`~ltmvo.training.feature_cache.extract` (every sequence of ``root``).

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
            manifest = read_json(path)
            if manifest.get("format") != CACHE_FORMAT or manifest.get("version") != CACHE_VERSION:
                raise CacheError(f"{path}: not a version-{CACHE_VERSION} {CACHE_FORMAT} manifest")
            self._manifests[seq_dir.name] = manifest
        if not self._manifests:
            raise CacheError(f"{self.root}: the cache holds no sequence")
        first_name, first = next(iter(self._manifests.items()))
        shared = ("state_dict_hash", "frozen_hash", "model_config", "snippet_length", "image_size", "arrays")
        for name, manifest in self._manifests.items():
            diff = differences(first, manifest, shared)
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
        diff = differences(expected, self._any, keys)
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
            K=torch.tensor(manifest["K"], dtype=torch.float32),
            **{name: read(name, rows) if name in arrays else None for name in OPTIONAL_ARRAYS},
        )

    def verify_all(self) -> None:
        """Check every sequence's manifest against its chunks' own records and every chunk file
        against its sha256 (reads the whole cache once).

        Raises:
            CacheError: naming the first file that is missing, corrupt or disagrees with the
                manifest; :func:`~ltmvo.training.feature_cache.extract` re-creates it.
        """
        for sequence, manifest in self._manifests.items():
            seq_dir = self.root / sequence
            chunks = manifest.get("chunks")
            bounds = [(c.get("start"), c.get("stop")) for c in chunks] if isinstance(chunks, list) else []
            starts = [0] + [stop for _, stop in bounds[:-1]]
            if not bounds or [start for start, _ in bounds] != starts or bounds[-1][1] != manifest["num_frames"]:
                raise CacheError(
                    f"{seq_dir / 'manifest.json'}: its chunks do not cover frames 0 .. {manifest['num_frames'] - 1}; "
                    "run extract to re-create it"
                )
            for k, chunk in enumerate(chunks):
                record_path = chunk_record_file(seq_dir, k)
                record = read_json(record_path) if record_path.is_file() else None
                if record != chunk:
                    what = "missing" if record is None else "disagrees with manifest.json"
                    raise CacheError(f"{record_path}: chunk record {what}; run extract to re-create it")
                if not set(manifest["arrays"]) <= set(chunk["files"]):
                    raise CacheError(f"{record_path}: lacks arrays of the manifest; run extract to re-create it")
                for name in chunk["files"]:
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
            if sha256_file(path) != entry["sha256"]:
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


def verify_cache(cache: FeatureCache | str | os.PathLike[str]) -> FeatureCache:
    """Verify a whole cache once (:meth:`FeatureCache.verify_all`), e.g. before stage 2 resumes on it.

    Args:
        cache: a :class:`FeatureCache` (its sequences are checked) or a cache directory.

    Returns:
        the cache, every file of which has been checked (later reads do not hash them again).

    Raises:
        CacheError: naming the first file that is missing, corrupt or disagrees with its manifest.
    """
    cache = cache if isinstance(cache, FeatureCache) else FeatureCache(cache)
    cache.verify_all()
    return cache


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
