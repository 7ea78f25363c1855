"""Write the shipped checkpoint and its provenance from a trained checkpoint.

    python -m ltmvo.shipped RUN/stage2.pt --command "python recipes/two_stage.py ..." --commit REV \\
        --wall-time-s 2400 --machine "2-core AMD EPYC, torch 2.13.0+cpu" [--metrics METRICS.json]

The weights are converted to float16 (the conversion is deterministic: running it again writes the
same file). ``--metrics`` takes the ``metrics.json`` that ``recipes/evaluate.py`` wrote for the
*shipped* file, so that the record scores the weights it ships: write the file first, evaluate it,
then run the command again with ``--metrics``. Each sequence's scores and its blind estimates (the
still camera, the straight line at constant speed, one constant depth) are copied from it.

``--metrics`` may be given more than once, each with the ``--evaluated-with`` command that wrote
it (the synthetic test sequences from ``recipes/evaluate.py``, real clips from ``recipes/predict.py``
with ground truth); the record keeps the union of their sequences and the commands. ``--rescore``
rewrites the scores of the shipped record alone, leaving its weights and its provenance untouched:

    python -m ltmvo.shipped --rescore --metrics synthetic/metrics.json --evaluated-with "..." \\
        --metrics kitti00/metrics.json --evaluated-with "..."
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ltmvo.errors import CheckpointError
from ltmvo.files import atomic_write

__all__ = ["build_shipped", "main", "rescore_shipped"]

# The scores a provenance keeps per sequence (for the model and the blind estimates alike).
_SCORES = ("ate_m", "t_rel_percent", "r_rel_deg_per_m", "motion_correlation")
_DEPTH = ("abs_rel", "a1")
# With --camera-height (recipes/predict.py): the metric trajectory's path length over the truth's
# and the median per-frame scale error.
_METRIC_SCALE = ("path_length_ratio", "per_frame_scale_error")


def _sequence_record(scores: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    kept = {key: scores[key] for key in _SCORES if key in scores}
    blind: dict[str, Any] = {key: scores[key] for key in ("still_camera_ate_m",) if key in scores}
    if isinstance(scores.get("straight_line"), dict):
        blind["straight_line"] = {
            key: scores["straight_line"][key] for key in _SCORES if key in scores["straight_line"]
        }
    metric = scores.get("metric_scale")
    if isinstance(metric, dict):
        kept["metric_scale"] = {key: metric[key] for key in _METRIC_SCALE if key in metric}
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
    evaluated_with: Sequence[str] = (),
    name: str = "tiny_two_stage",
) -> tuple[Path, Path]:
    """Write ``out_dir/<name>.pt`` (float16 weights) and ``out_dir/<name>.json`` (provenance).

    Args:
        source: the trained checkpoint (an ltmvo ``.pt`` or a Lightning ``.ckpt``).
        out_dir: the folder to write into.
        command, commit, wall_time_s, machine: how the source was trained.
        metrics: ``{sequence: scores}`` of the shipped weights (one or more ``metrics.json`` merged),
            or None.
        evaluated_with: the commands that wrote ``metrics``, kept in the record as they are given.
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
        **_scores(metrics, evaluated_with),
    }
    return checkpoint, _write_record(out_dir / f"{name}.json", record)


def rescore_shipped(
    out_dir: str | os.PathLike[str],
    metrics: dict[str, Any],
    evaluated_with: Sequence[str] = (),
    name: str = "tiny_two_stage",
) -> Path:
    """Replace the scores of ``out_dir/<name>.json`` with ``metrics``, the weights untouched.

    The record must describe the checkpoint beside it (its ``sha256``), so that the new scores are
    the shipped weights' own; its provenance (command, commit, hashes) is kept as it is.

    Args:
        out_dir: the folder of the shipped checkpoint and its record.
        metrics: ``{sequence: scores}`` of those weights (one or more ``metrics.json`` merged).
        evaluated_with: the commands that wrote ``metrics``.
        name: the files' stem.

    Returns:
        The record's path.

    Raises:
        CheckpointError: the record is missing or unreadable, or its checkpoint's weights are not
            the ones it describes.
    """
    from ltmvo.checkpoints import load_checkpoint, state_dict_hash
    from ltmvo.shipped import read_provenance

    out_dir = Path(out_dir)
    path = out_dir / f"{name}.json"
    record = read_provenance(path)
    digest = state_dict_hash(load_checkpoint(out_dir / f"{name}.pt").state_dict)
    if record.get("sha256") != digest:
        raise CheckpointError(
            f"{path}: it does not describe the weights of {name}.pt (sha256 {digest[:12]}); build them again"
        )
    for key in ("metrics", "blind", "evaluated_with"):
        record.pop(key, None)
    return _write_record(path, {**record, **_scores(metrics, evaluated_with)})


def _scores(metrics: dict[str, Any] | None, evaluated_with: Sequence[str]) -> dict[str, Any]:
    """The record's ``"metrics"`` and ``"blind"`` per sequence (and ``"evaluated_with"`` if given)."""
    section: dict[str, Any] = {"metrics": {}, "blind": {}}
    for sequence, scores in sorted((metrics or {}).items()):
        if isinstance(scores, dict) and "ate_m" in scores:
            section["metrics"][sequence], section["blind"][sequence] = _sequence_record(scores)
    if evaluated_with:
        section["evaluated_with"] = list(evaluated_with)
    return section


def _write_record(path: Path, record: dict[str, Any]) -> Path:
    text = json.dumps(record, indent=2) + "\n"
    return atomic_write(path, lambda handle: handle.write(text.encode()))


def _read_metrics(parser: argparse.ArgumentParser, paths: Sequence[str]) -> dict[str, Any] | None:
    """The union of the ``metrics.json`` files' sequences (a sequence in two of them is refused)."""
    if not paths:
        return None
    merged: dict[str, Any] = {}
    for text in paths:
        try:
            data = json.loads(Path(text).read_text())
        except OSError as error:
            parser.error(f"--metrics: {text}: {error.strerror or error}")
        except json.JSONDecodeError as error:
            parser.error(f"--metrics: {text}: line {error.lineno}: not valid JSON ({error.msg})")
        if not isinstance(data, dict):
            parser.error(f"--metrics: {text}: expected a JSON object of sequences, got {type(data).__name__}")
        for sequence in data:
            if sequence in merged:
                parser.error(f"--metrics: {text}: sequence {sequence!r} is in an earlier file too")
        merged.update(data)
    return merged


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ltmvo.shipped", description=__doc__.splitlines()[0])
    parser.add_argument("source", nargs="?", help="the trained checkpoint (not with --rescore)")
    parser.add_argument("--command", help="the command that trained it")
    parser.add_argument("--commit", help="the commit it was trained at")
    parser.add_argument("--wall-time-s", type=float, help="the training's wall time")
    parser.add_argument("--machine", help="where it was trained")
    parser.add_argument(
        "--metrics",
        action="append",
        default=[],
        help="metrics.json of the shipped weights (recipes/evaluate.py, recipes/predict.py); repeatable",
    )
    parser.add_argument(
        "--evaluated-with", action="append", default=[], help="the command that wrote each --metrics, in order"
    )
    parser.add_argument(
        "--rescore", action="store_true", help="replace the shipped record's scores alone (weights untouched)"
    )
    parser.add_argument("--out-dir", default=str(Path(__file__).parent), help="where to write (the package)")
    args = parser.parse_args(argv)
    if args.evaluated_with and len(args.evaluated_with) != len(args.metrics):
        parser.error(
            f"--evaluated-with: expected one per --metrics ({len(args.metrics)}), got {len(args.evaluated_with)}"
        )
    metrics = _read_metrics(parser, args.metrics)
    how = {key: getattr(args, key) for key in ("command", "commit", "wall_time_s", "machine")}
    try:
        if args.rescore:
            if args.source is not None or metrics is None:
                parser.error("--rescore: takes --metrics and no source checkpoint")
            paths = [rescore_shipped(args.out_dir, metrics, args.evaluated_with)]
        else:
            missing = [f"--{key.replace('_', '-')}" for key, value in how.items() if value is None]
            if args.source is None or missing:
                parser.error(f"a build needs the source checkpoint and {', '.join(missing) or 'its flags'}")
            paths = list(
                build_shipped(args.source, args.out_dir, metrics=metrics, evaluated_with=args.evaluated_with, **how)
            )
    except CheckpointError as error:
        parser.exit(2, f"error: {error}\n")
    print("\n".join(str(path) for path in paths))
