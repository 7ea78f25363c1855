"""On-disk format of the stage-2 feature cache, shared by extraction and reading.

:func:`~ltmvo.training.feature_cache.extract` writes a cache and
:class:`~ltmvo.training.cache_reader.FeatureCache` reads it; this module holds what both must agree
on: the format's name and version, a cache's identity, :class:`CacheError` and the file helpers.

Per frame t the cache holds, as arrays over frames (a(t): the second layer's anchor,
:func:`~ltmvo.training.feature_cache.anchor_index`):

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
``first_rel_vec``  float32    ``[6]``               the first layer's T^_{t-1->t} as a 6-vector (only
                                                    for a residual second layer); row 0 zeros
=================  =========  ====================  ===================================================

(h x w: PEnc's grid, H/64 x W/64 rounded up.) Each chunk also stores ``first_cell``, the first
layer's cell state after its last frame, so that an interrupted extraction resumes bit-exactly.

Layout of ``root/<sequence>/``: ``progress.json`` (the extraction's identity, written first),
``c00000.<array>.npy`` ... (chunk k holds frames [k S, (k+1) S), S = chunk_size), ``c00000.json``
(the chunk's sha256s, written after its arrays: its presence marks the chunk complete) and
``manifest.json`` (written last: identity, dtypes, shapes, the chunk list with sha256s). Every file is
written to a temporary name and renamed (atomic on POSIX), so a crash leaves no half-written file
under a final name.

The identity of a cache: the model's ``state_dict_hash`` (:func:`~ltmvo.checkpoints.state_dict_hash`
of the whole stage-1 model), its ``frozen_hash`` (the same over everything but the second layer:
what stage 2 checks, since stage 2 changes the second layer only), the model config, N, the image
size, K and the frame count. :func:`~ltmvo.training.feature_cache.extract` refuses to add to a cache
of another identity and :meth:`~ltmvo.training.cache_reader.FeatureCache.check_model` refuses a
model whose frozen part or config differs.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ltmvo.checkpoints import state_dict_hash
from ltmvo.errors import LtmvoError

if TYPE_CHECKING:
    from ltmvo.nn.vo_model import VOModel

__all__ = [
    "CACHE_FORMAT",
    "CACHE_VERSION",
    "IDENTITY_KEYS",
    "OPTIONAL_ARRAYS",
    "SECOND_LAYER_PREFIX",
    "CacheError",
    "chunk_file",
    "chunk_record_file",
    "differences",
    "frozen_state_dict_hash",
    "read_json",
    "sha256_file",
]

CACHE_FORMAT = "ltmvo-feature-cache"
CACHE_VERSION = 1
SECOND_LAYER_PREFIX = "pose_net.second."
#: The per-frame float32 arrays only some second layers read (the table above), each with the
#: ``SecondLayer`` attribute that asks for it: extraction stores, and the reader returns as the
#: :class:`~ltmvo.training.cache_reader.CachedWindow` field of the same name, those of this list.
OPTIONAL_ARRAYS = {
    "depth_features": "use_depth_features",
    "pose_features": "use_pose_features",
    "first_rel_vec": "residual",
}
# what must agree between a cache and the model / settings that use it
IDENTITY_KEYS = (
    "format",
    "version",
    "sequence",
    "num_frames",
    "state_dict_hash",
    "frozen_hash",
    "model_config",
    "snippet_length",
    "image_size",
    "K",
    "arrays",
)


class CacheError(LtmvoError):
    """A feature cache is incomplete, corrupt, or does not match the model or settings using it."""


def frozen_state_dict_hash(model: VOModel) -> str:
    """:func:`state_dict_hash` of everything but the second layer (what stage 2 must not change)."""
    sd = model.state_dict()
    return state_dict_hash({k: v for k, v in sd.items() if not k.startswith(SECOND_LAYER_PREFIX)})


def chunk_file(seq_dir: Path, k: int, array: str) -> Path:
    """``seq_dir/c<k>.<array>.npy``: array ``array`` of chunk ``k``."""
    return seq_dir / f"c{k:05d}.{array}.npy"


def chunk_record_file(seq_dir: Path, k: int) -> Path:
    """``seq_dir/c<k>.json``: chunk ``k``'s own record (its files' sha256s; its presence marks it complete)."""
    return seq_dir / f"c{k:05d}.json"


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_json(path: Path) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CacheError(f"{path}: unreadable ({err})") from err
    if not isinstance(value, dict):
        raise CacheError(f"{path}: expected a JSON object")
    return value


def differences(expected: Mapping[str, Any], found: Mapping[str, Any], keys: Iterable[str]) -> list[str]:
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
