"""Write the shipped checkpoint and its provenance from a trained checkpoint.

    python -m ltmvo.shipped RUN/stage2.pt --command "python recipes/two_stage.py ..." --commit REV \\
        --wall-time-s 2400 --machine "2-core AMD EPYC, torch 2.13.0+cpu" [--metrics METRICS.json]

The weights are converted to float16 (the conversion is deterministic: running it again writes the
same file). ``--metrics`` takes the ``metrics.json`` that ``recipes/evaluate.py`` wrote for the
*shipped* file, so that the record scores the weights it ships: write the file first, evaluate it,
then run the command again with ``--metrics``. Each sequence's scores and its blind estimates (the
still camera, the straight line at constant speed, one constant depth) are copied from it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from ltmvo.errors import CheckpointError
from ltmvo.files import atomic_write

__all__ = ["build_shipped", "main"]

# The scores a provenance keeps per sequence (for the model and the blind estimates alike).
_SCORES = ("ate_m", "t_rel_percent", "r_rel_deg_per_m", "motion_correlation")
_DEPTH = ("abs_rel", "a1")


def _sequence_record(scores: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    kept = {key: scores[key] for key in _SCORES if key in scores}
    blind: dict[str, Any] = {key: scores[key] for key in ("still_camera_ate_m",) if key in scores}
    if isinstance(scores.get("straight_line"), dict):
        blind["straight_line"] = {
            key: scores["straight_line"][key] for key in _SCORES if key in scores["straight_line"]
        }
    depth = scores.get("depth")
    if isinstance(depth, dict):
        kept["depth"] = {key: depth[key] for key in _DEPTH if key in depth}
        if isinstance(depth.get("constant_depth"), dict):
            blind["constant_depth"] = {key: depth["constant_depth"][key] for key in _DEPTH}
    return kept, blind


def build_shipped(
    source: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    command: str,
    commit: str,
    wall_time_s: float,
    machine: str,
    metrics: dict[str, Any] | None = None,
    name: str = "tiny_two_stage",
) -> tuple[Path, Path]:
    """Write ``out_dir/<name>.pt`` (float16 weights) and ``out_dir/<name>.json`` (provenance).

    Args:
        source: the trained checkpoint (an ltmvo ``.pt`` or a Lightning ``.ckpt``).
        out_dir: the folder to write into.
        command, commit, wall_time_s, machine: how the source was trained.
        metrics: a ``metrics.json`` of the shipped weights (``{sequence: scores}``), or None.
        name: the files' stem.

    Returns:
        ``(checkpoint, provenance)`` paths.
    """
    from ltmvo.checkpoints import (
        load_checkpoint,
        load_model,
        save_checkpoint,
        settings_hash,
        state_dict_hash,
    )

    loaded = load_checkpoint(source)
    model, config = load_model(source)
    model.half()
    out_dir = Path(out_dir)
    checkpoint = save_checkpoint(out_dir / f"{name}.pt", model, config, stage=loaded.stage)
    record: dict[str, Any] = {
        "command": command,
        "commit": commit,
        "machine": machine,
        "wall_time_s": round(float(wall_time_s)),
        "preset": f"{config.name}, {config.data.height}x{config.data.width}",
        "stage": loaded.stage,
        "dtype": "float16",
        "source_sha256": state_dict_hash(loaded.state_dict),
        "sha256": state_dict_hash(model.state_dict()),  # what save_checkpoint wrote
        "settings_sha256": settings_hash(config, loaded.stage),
        "metrics": {},
        "blind": {},
    }
    for sequence, scores in sorted((metrics or {}).items()):
        if isinstance(scores, dict) and "ate_m" in scores:
            record["metrics"][sequence], record["blind"][sequence] = _sequence_record(scores)
    text = json.dumps(record, indent=2) + "\n"
    provenance = atomic_write(out_dir / f"{name}.json", lambda handle: handle.write(text.encode()))
    return checkpoint, provenance


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ltmvo.shipped", description=__doc__.splitlines()[0])
    parser.add_argument("source", help="the trained checkpoint")
    parser.add_argument("--command", required=True, help="the command that trained it")
    parser.add_argument("--commit", required=True, help="the commit it was trained at")
    parser.add_argument("--wall-time-s", type=float, required=True, help="the training's wall time")
    parser.add_argument("--machine", required=True, help="where it was trained")
    parser.add_argument("--metrics", default=None, help="metrics.json of the shipped weights (recipes/evaluate.py)")
    parser.add_argument("--out-dir", default=str(Path(__file__).parent), help="where to write (the package)")
    args = parser.parse_args(argv)
    metrics = None
    if args.metrics is not None:
        try:
            metrics = json.loads(Path(args.metrics).read_text())
        except (OSError, json.JSONDecodeError) as error:
            parser.error(f"--metrics: {args.metrics}: {error}")
    how = {key: getattr(args, key) for key in ("command", "commit", "wall_time_s", "machine")}
    try:
        paths = build_shipped(args.source, args.out_dir, metrics=metrics, **how)
    except CheckpointError as error:
        parser.exit(2, f"error: {error}\n")
    print("\n".join(str(path) for path in paths))
