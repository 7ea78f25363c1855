"""Checkpoints that hold a config and weights, and load without running anybody's code.

A checkpoint is a plain dict saved with :func:`torch.save`::

    {"format": "ltmvo", "version": 1, "stage": 1 | 2, "config": ExperimentConfig.to_dict(),
     "state_dict": VOModel.state_dict(), "extra": {...}}

Loading always goes through :func:`ltmvo.nn.weights.read_weights` (``torch.load(...,
weights_only=True)``), whose unpickler only rebuilds tensors and builtin containers: a file whose
pickle would call any other function (``os.system``, a class's ``__reduce__``) is refused with
:class:`CheckpointError` before anything runs, and so is a file that is no PyTorch checkpoint
(text, an image) or whose weights hold NaN or inf (a diverged run), naming the first such tensor.

:func:`load_checkpoint` also reads the ``.ckpt`` files Lightning writes for ltmvo's training systems
(``ModelCheckpoint``'s ``last.ckpt`` and friends): their ``"state_dict"`` holds the
:class:`~ltmvo.nn.vo_model.VOModel` under the prefix ``"model."``, ``"hyper_parameters"`` holds
``{"config": ExperimentConfig.to_dict()}`` and the top-level key :data:`LIGHTNING_STAGE_KEY` the
training stage (a file without it counts as stage 1).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ltmvo.config import ConfigError, ExperimentConfig, config_from_dict
from ltmvo.errors import CheckpointError
from ltmvo.files import atomic_write
from ltmvo.nn.vo_model import VOModel
from ltmvo.nn.weights import check_finite, read_weights

__all__ = [
    "CheckpointError",
    "LoadedCheckpoint",
    "LIGHTNING_STAGE_KEY",
    "save_checkpoint",
    "load_checkpoint",
    "load_model",
    "state_dict_hash",
]

FORMAT = "ltmvo"
VERSION = 1
#: top-level key of a Lightning checkpoint in which ltmvo's systems record their stage (1 or 2)
LIGHTNING_STAGE_KEY = "ltmvo_stage"
_MODEL_PREFIX = "model."


@dataclass(frozen=True)
class LoadedCheckpoint:
    """What :func:`load_checkpoint` returns.

    Attributes:
        config: the experiment the weights were trained in.
        state_dict: the :class:`VOModel`'s weights (CPU tensors, keys without a prefix).
        stage: 1 (after stage 1) or 2 (after stage 2).
        extra: anything the writer added (plain containers of tensors, numbers and strings).
        path: the file read.
    """

    config: ExperimentConfig
    state_dict: dict[str, torch.Tensor]
    stage: int
    extra: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None


def _check_plain(value: Any, where: str) -> None:
    """Raise unless ``value`` is something ``weights_only`` loading can rebuild."""
    if value is None or isinstance(value, (bool, int, float, str, torch.Tensor)):
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, (str, int)):
                raise CheckpointError(f"{where}: keys must be strings or integers, got {type(key).__name__}")
            _check_plain(item, f"{where}[{key!r}]")
        return
    raise CheckpointError(
        f"{where}: a {type(value).__name__} cannot be stored (only tensors, numbers, strings, None, "
        "lists, tuples and dicts load back with weights_only=True)"
    )


def save_checkpoint(
    path: str | os.PathLike[str],
    model: VOModel,
    config: ExperimentConfig,
    *,
    stage: int,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model``'s weights and ``config`` to ``path`` atomically (temporary file + rename).

    Args:
        path: the file to write (parent folders are created).
        model: the networks; their ``state_dict`` is stored as CPU tensors.
        config: the experiment they were trained in.
        stage: 1 or 2, the training stage the weights come from.
        extra: optional plain data (epochs, metrics, hashes); tensors, numbers, strings, None and
            lists/tuples/dicts of them.

    Returns:
        the path written.

    Raises:
        CheckpointError: a bad ``stage`` or an ``extra`` that could not be loaded back safely.
    """
    if stage not in (1, 2) or isinstance(stage, bool):
        raise CheckpointError(f"stage: expected 1 or 2, got {stage!r}")
    if not isinstance(config, ExperimentConfig):
        raise CheckpointError(f"config: expected an ExperimentConfig, got {type(config).__name__}")
    extra = dict(extra or {})
    _check_plain(extra, "extra")
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "stage": stage,
        "config": config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "extra": extra,
    }
    return atomic_write(path, lambda handle: torch.save(payload, handle))


def _safe_load(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    return read_weights(path)  # its WeightsError is a CheckpointError


def _config(path: Path, data: Any) -> ExperimentConfig:
    if not isinstance(data, Mapping):
        raise CheckpointError(f"{path}: the checkpoint holds no experiment config")
    try:
        return config_from_dict(dict(data))
    except ConfigError as error:
        raise CheckpointError(f"{path}: the stored config is invalid: {error}") from None


def _tensors(path: Path, state: Any, where: str) -> dict[str, torch.Tensor]:
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: {where} is not a dict of tensors")
    return dict(state)


def _weights(path: Path, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The model's weights, refused when any holds NaN or inf (evaluation would die far later)."""
    check_finite(state, path)
    return state


def load_checkpoint(path: str | os.PathLike[str]) -> LoadedCheckpoint:
    """Read a checkpoint written by :func:`save_checkpoint` or by Lightning for an ltmvo system.

    Args:
        path: a ``.pt`` of :func:`save_checkpoint` or a Lightning ``.ckpt``.

    Returns:
        :class:`LoadedCheckpoint` with CPU tensors.

    Raises:
        CheckpointError: a missing or corrupt file, one that is no PyTorch checkpoint (text, an
            image), one whose pickle would run code (refused before anything runs), one that lacks
            the config or the model's weights, or weights holding NaN or inf (the first such
            tensor is named).
    """
    path = Path(path)
    data = _safe_load(path)
    if not isinstance(data, Mapping):
        raise CheckpointError(f"{path}: expected a checkpoint dict, got {type(data).__name__}")
    if data.get("format") == FORMAT:
        if data.get("version") != VERSION:
            raise CheckpointError(
                f"{path}: checkpoint format version {data.get('version')!r}, this ltmvo reads {VERSION}"
            )
        stage = data.get("stage")
        if stage not in (1, 2):
            raise CheckpointError(f"{path}: stage: expected 1 or 2, got {stage!r}")
        extra = data.get("extra") or {}
        if not isinstance(extra, Mapping):
            raise CheckpointError(f"{path}: extra: expected a dict, got {type(extra).__name__}")
        return LoadedCheckpoint(
            _config(path, data.get("config")),
            _weights(path, _tensors(path, data.get("state_dict"), "state_dict")),
            stage,
            dict(extra),
            path,
        )
    if "state_dict" in data and "hyper_parameters" in data:  # Lightning
        hparams = data["hyper_parameters"]
        if not isinstance(hparams, Mapping) or "config" not in hparams:
            raise CheckpointError(
                f"{path}: a Lightning checkpoint without hyper_parameters['config'] (not an ltmvo system)"
            )
        state = _tensors(path, data["state_dict"], "state_dict")
        weights = {k[len(_MODEL_PREFIX) :]: v for k, v in state.items() if k.startswith(_MODEL_PREFIX)}
        if not weights:
            raise CheckpointError(f"{path}: the Lightning state_dict has no {_MODEL_PREFIX!r} entries")
        stage = data.get(LIGHTNING_STAGE_KEY, 1)
        if stage not in (1, 2):
            raise CheckpointError(f"{path}: {LIGHTNING_STAGE_KEY}: expected 1 or 2, got {stage!r}")
        extra = {k: data[k] for k in ("epoch", "global_step") if k in data}
        return LoadedCheckpoint(_config(path, hparams["config"]), _weights(path, weights), stage, extra, path)
    raise CheckpointError(f"{path}: neither an ltmvo checkpoint nor a Lightning checkpoint of an ltmvo system")


def load_model(path: str | os.PathLike[str]) -> tuple[VOModel, ExperimentConfig]:
    """Build the :class:`VOModel` a checkpoint describes and load its weights (strictly).

    Args:
        path: as for :func:`load_checkpoint`.

    Returns:
        ``(model, config)``; the model is on the CPU and in eval mode.

    Raises:
        CheckpointError: as :func:`load_checkpoint`, or weights that do not fit the configured networks.
    """
    loaded = load_checkpoint(path)
    model = VOModel.from_config(loaded.config.model)
    try:
        model.load_state_dict(loaded.state_dict, strict=True)
    except RuntimeError as error:
        raise CheckpointError(f"{loaded.path}: the weights do not fit the configured model: {error}") from None
    return model.eval(), loaded.config


def state_dict_hash(state_dict: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict: its sorted key names, dtypes, shapes and raw bytes.

    Equal for bit-identical weights on any device, different if any value, dtype or shape changes.

    Args:
        state_dict: name -> tensor.

    Returns:
        64 hex digits.
    """
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        value = state_dict[key]
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"state_dict[{key!r}]: expected a tensor, got {type(value).__name__}")
        tensor = value.detach().cpu().contiguous()
        digest.update(key.encode("utf-8") + b"\0")
        digest.update(f"{tensor.dtype}|{tuple(tensor.shape)}".encode() + b"\0")
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def settings_hash(config: ExperimentConfig, stage: int) -> str:
    """SHA-256 of the settings a checkpoint stores beside its weights: its configuration and stage.

    The configuration decides what the weights compute (``model.second_layer_residual`` decides
    what g2's output means, ``data.stride`` sets the frame step), so a record of a checkpoint pins it
    with this hash beside :func:`state_dict_hash`.

    Returns:
        64 hex digits of the canonical JSON (sorted keys) of ``{"config": ..., "stage": ...}``.
    """
    text = json.dumps({"config": config.to_dict(), "stage": stage}, sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
