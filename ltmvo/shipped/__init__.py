"""The checkpoint that ships with the package: a tiny two-stage model trained on the synthetic scenes.

``recipes/predict.py`` runs it when no ``--checkpoint`` is given, so that a trajectory from one's
own video takes one command. Its weights are stored in float16 (about half the bytes of float32;
:func:`ltmvo.checkpoints.load_model` loads them into the float32 networks), and beside them
a provenance file records where they come from::

    {"command": the recipe command that trained them, "commit": the tree it ran on,
     "source_sha256": the trained checkpoint's state-dict hash, "sha256": the shipped one's,
     "settings_sha256": the hash of the shipped file's stored configuration and stage,
     "metrics": {sequence: scores of the shipped weights}, "blind": {sequence: blind estimates'},
     "evaluated_with": the commands that scored them,
     "wall_time_s": the training's wall time, "machine": where it ran}

The sequences are the synthetic test sequences (``recipes/evaluate.py``) and the real KITTI clips
at predict's defaults (``recipes/predict.py``, the refined pose, with ``--camera-height``, so
that their scores include the metric path length and per-frame scale error).

:func:`shipped_checkpoint` returns the file (its weights and its settings checked against the
provenance's hashes: a changed ``second_layer_residual`` or ``stride`` is refused as a changed weight), and
:func:`provenance` the record. ``python -m ltmvo.shipped CHECKPOINT ...`` writes both from a trained
checkpoint, and ``python -m ltmvo.shipped --rescore ...`` the record's scores alone
(:mod:`ltmvo.shipped.build`).

The model is a CPU-size model (64 x 128, the ``tiny`` preset) trained on rendered scenes alone; on
real video predict refines its poses through its depth and the input's K (README, "Predicting on
your own video", for what to expect).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ltmvo.errors import CheckpointError

__all__ = ["SHIPPED_CHECKPOINT", "SHIPPED_PROVENANCE", "provenance", "read_provenance", "shipped_checkpoint"]

#: the shipped weights (an ltmvo checkpoint, float16 state dict)
SHIPPED_CHECKPOINT = Path(__file__).with_name("tiny_two_stage.pt")
#: where they come from (JSON)
SHIPPED_PROVENANCE = Path(__file__).with_name("tiny_two_stage.json")


def provenance() -> dict[str, Any]:
    """The shipped checkpoint's provenance record (see the module's docstring).

    Raises:
        CheckpointError: the record is missing or not a JSON object.
    """
    return read_provenance(SHIPPED_PROVENANCE)


def read_provenance(path: Path) -> dict[str, Any]:
    """A provenance record (the JSON object beside a shipped checkpoint) at ``path``.

    Raises:
        CheckpointError: the file is missing or unreadable, or not a JSON object.
    """
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: the shipped checkpoint's provenance is missing") from None
    except OSError as error:
        raise CheckpointError(f"{path}: {error.strerror or error}") from None
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: line {error.lineno}: not valid JSON ({error.msg})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def shipped_checkpoint() -> Path:
    """The shipped checkpoint's path, after checking its weights against the provenance's hash.

    Raises:
        CheckpointError: the file or its provenance is missing, or the weights or the stored
            settings differ from the ones the provenance describes.
    """
    from ltmvo.checkpoints import load_checkpoint, settings_hash, state_dict_hash

    record = provenance()
    if not SHIPPED_CHECKPOINT.is_file():
        raise CheckpointError(f"{SHIPPED_CHECKPOINT}: the shipped checkpoint is missing from this installation")
    loaded = load_checkpoint(SHIPPED_CHECKPOINT)
    hashes = {
        "weights": ("sha256", state_dict_hash(loaded.state_dict)),
        "settings (configuration and stage)": ("settings_sha256", settings_hash(loaded.config, loaded.stage)),
    }
    for what, (key, digest) in hashes.items():
        if digest != record.get(key):
            raise CheckpointError(
                f"{SHIPPED_CHECKPOINT}: its {what} (sha256 {digest[:12]}) are not the ones "
                f"{SHIPPED_PROVENANCE.name} describes ({key} {str(record.get(key))[:12]})"
            )
    return SHIPPED_CHECKPOINT
