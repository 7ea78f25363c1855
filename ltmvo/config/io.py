"""Configuration I/O: :class:`~ltmvo.config.ExperimentConfig` to and from dicts, YAML and JSON.

:func:`config_from_dict` checks a (possibly partial) nested dict against the dataclasses' type hints
and names the dotted key of any bad value; :func:`save_config` / :func:`load_config` write and read
a config file (``.yaml``, ``.yml`` or ``.json``), errors naming the file and its 1-based line. All
three are importable from :mod:`ltmvo.config`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import types
import typing
import warnings
from pathlib import Path
from typing import Any, Literal

from ltmvo.config.schema import ConfigError, ConfigWarning, ExperimentConfig
from ltmvo.files import atomic_write

__all__ = ["config_from_dict", "config_yaml", "save_config", "load_config", "read_config_dict", "merge_config_dicts"]

# Keys of earlier config files that moved: old dotted key -> new dotted key. The value moves with
# the key; both present with different values is an error naming them. A field merged into another
# that always held the same value moves onto it.
_MOVED = {
    "data.stage2_snippets": "stage2.snippets",
    "loss.abs_appearance_depth_gradient": "model.second_layer_input_gradient",
    # the channel multipliers' own word, where ``width`` is the image's in pixels
    "model.width": "model.channel_scale",
    "model.depth_width": "model.depth_channel_scale",
    # the pose net's kind, where a variant is an experiment's (VARIANTS)
    "model.variant": "model.pose_net",
}
# Fields of earlier config files that were retired: old dotted key -> (the one value the code still
# computes, a boolean field of the same file whose False makes any value inert, or None). A file
# that holds one at that value, or inert, loads with a warning; any other value is refused.
_RETIRED: dict[str, tuple[bool | int | float, str | None]] = {
    "loss.automask_from_step": (0, "loss.automask"),
    "model.translation_scale": (0.01, None),
    "model.lstm_forget_bias": (0.0, None),
    "model.lstm_gate_norm": (False, None),
    "loss.second_layer_losses_from_step": (0, None),
}


def _coerce(path: str, hint: Any, value: Any) -> Any:
    """``value`` checked against the type hint of a config field (``path`` names it in errors)."""
    origin = typing.get_origin(hint)
    if origin is typing.Union or origin is types.UnionType:
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        rest = [o for o in options if o is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"config field {path}: unsupported type {hint}")  # a bug in this module
        return _coerce(path, rest[0], value)
    if origin is Literal:
        return value  # checked by __post_init__ with the allowed values in the message
    if dataclasses.is_dataclass(hint):
        return _from_dict(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, str):
            # YAML 1.1 reads "5e-5" (no dot) as a string; accept it as the number it spells
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(f"{path}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}: expected a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"config field {path}: unsupported type {hint}")  # a bug in this module


def _from_dict(cls: type, data: Any, prefix: str = "") -> Any:
    where = prefix or "config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of {cls.__name__} fields, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else str(unknown[0])
        raise ConfigError(f"{key}: unknown {cls.__name__} key; expected one of {names}")
    values = {k: _coerce(f"{prefix}.{k}" if prefix else k, hints[k], v) for k, v in data.items()}
    try:
        return cls(**values)
    except ConfigError as error:
        if prefix:
            raise ConfigError(f"{prefix}.{error}") from None
        raise


def _pop(data: dict[str, Any], dotted: str) -> tuple[bool, Any]:
    """Remove the dotted key ``section.name`` from ``data``: ``(found, value)``."""
    section, name = dotted.split(".")
    part = data.get(section)
    if not isinstance(part, dict) or name not in part:
        return False, None
    return True, part.pop(name)


def _switched_off(data: dict[str, Any], dotted: str | None) -> bool:
    """Whether the boolean field ``section.name`` of ``data`` is False (never for None)."""
    if dotted is None:
        return False
    section, name = dotted.split(".")
    return isinstance(data.get(section), dict) and data[section].get(name) is False


def _moved_keys(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with the keys of earlier config files at their current place (see ``_MOVED``) and
    without their retired fields (``_RETIRED``); one :class:`ConfigWarning` names every such key."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    notes = []
    for old, new in _MOVED.items():
        found, value = _pop(data, old)
        if not found:
            continue
        new_section, new_key = new.split(".")
        target = data.setdefault(new_section, {})
        if not isinstance(target, dict):
            continue  # reported as a bad section by _from_dict
        if new_key in target and target[new_key] != value:
            raise ConfigError(f"{old}: moved to {new}, and the two differ ({value!r} vs {target[new_key]!r})")
        target[new_key] = value
        notes.append(f"{old} is now {new}")
    for key, (only, inert_unless) in _RETIRED.items():
        found, value = _pop(data, key)
        if not found:
            continue
        if not _switched_off(data, inert_unless) and _coerce(key, type(only), value) != only:
            raise ConfigError(
                f"{key}: retired; the code computes only {key.split('.')[1]} = {only!r}, not {value!r} "
                "(RESULTS.md keeps the measurement of the other values)"
            )
        notes.append(f"{key} is retired")
    if notes:
        warnings.warn(f"config written with earlier fields: {'; '.join(notes)}", ConfigWarning, stacklevel=3)
    return data


def config_from_dict(data: dict[str, Any]) -> ExperimentConfig:
    """Build an :class:`ExperimentConfig` from a (possibly partial) nested dict.

    Missing keys take their defaults, so a hand-written file needs only what it changes; unknown
    keys and wrongly typed values raise :class:`ConfigError` naming the dotted key
    (``"loss.alpah: unknown LossConfig key; ..."``). Keys of earlier files that moved
    (``data.stage2_snippets``, now ``stage2.snippets``) are read at their new place, and retired
    fields at the only value the code computes are dropped, each with a :class:`ConfigWarning`; a
    retired field at another value raises :class:`ConfigError` naming it.
    """
    if isinstance(data, dict):
        data = _moved_keys(data)
    return _from_dict(ExperimentConfig, data)


def merge_config_dicts(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``base`` with every key of ``override`` replacing its own, section by section (a new dict).

    Both are nested config dicts (:meth:`ExperimentConfig.to_dict`, or a partial file): a section
    of ``override`` changes only the keys it names. The memory follows the snippet: an override of
    ``data.snippet_length`` sets ``model.memory_capacity`` too, and one that names both refuses
    two different values (:class:`~ltmvo.config.ConfigError`).
    """
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    override = _moved_keys(override)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key].update(value)
        else:
            merged[key] = value
    data, model = override.get("data"), override.get("model")
    length = data.get("snippet_length") if isinstance(data, dict) else None
    if length is not None and isinstance(merged.get("model"), dict):
        named = model.get("memory_capacity", length) if isinstance(model, dict) else length
        if named != length:
            raise ConfigError(
                f"model.memory_capacity: the memory holds one snippet's frames, data.snippet_length = {length}, "
                f"got {named}"
            )
        merged["model"]["memory_capacity"] = length
    return merged


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return "yaml"
    if suffix == ".json":
        return "json"
    raise ConfigError(f"{path}: expected a .yaml, .yml or .json file")


def config_yaml(config: ExperimentConfig) -> str:
    """``config`` as the YAML text :func:`save_config` writes and :func:`load_config` reads."""
    import yaml

    return yaml.safe_dump(config.to_dict(), sort_keys=False)


def save_config(path: str | os.PathLike[str], config: ExperimentConfig) -> Path:
    """Write ``config`` to ``path`` as YAML (``.yaml``/``.yml``) or JSON (``.json``), atomically.

    Returns:
        the path written.
    """
    path = Path(path)
    kind = _format(path)
    text = config_yaml(config) if kind == "yaml" else json.dumps(config.to_dict(), indent=2) + "\n"
    return atomic_write(path, text)


def read_config_dict(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The nested dict of a config file (``.yaml``, ``.yml`` or ``.json``), not yet checked.

    Raises:
        ConfigError: unreadable, not UTF-8, invalid syntax (with the file and 1-based line), or not
            a mapping.
    """
    import yaml

    path = Path(path)
    kind = _format(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {error.start})") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the config ({error.strerror or error})") from None
    try:
        data = yaml.safe_load(text) if kind == "yaml" else json.loads(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = f", line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: invalid YAML ({getattr(error, 'problem', None) or error})") from None
    except json.JSONDecodeError as error:
        raise ConfigError(f"{path}, line {error.lineno}: invalid JSON ({error.msg})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config sections, got {type(data).__name__}")
    return data


def load_config(path: str | os.PathLike[str]) -> ExperimentConfig:
    """Read an :class:`ExperimentConfig` written by :func:`save_config` (or by hand).

    Raises:
        ConfigError: unreadable syntax (with the file and 1-based line), an unknown key or a bad
            value (with the file and the dotted key).
    """
    data = read_config_dict(path)
    try:
        return config_from_dict(data)
    except ConfigError as error:
        raise ConfigError(f"{path}: {error}") from None
