"""Results tables with the paper's columns: RMSE (m), Rel. trans. (%), Rel. rot. (deg/m).

One :class:`ResultRow` per (method, sequence). :func:`results_markdown` lays rows out as the paper's
tables do (a row per method, the three columns repeated per sequence); :func:`write_results_json`
and :func:`read_results_json` keep every field, NaN as ``null``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from ltmvo.errors import DataError
from ltmvo.evaluation.metrics import KITTI_LENGTHS, Align, KittiErrors, ate, kitti_relative_errors
from ltmvo.evaluation.trajectory import check_poses
from ltmvo.files import atomic_write

#: The paper's column headers, in order, and the :class:`ResultRow` field behind each.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("RMSE (m)", "ate_rmse_m"),
    ("Rel. trans. (%)", "rel_trans_percent"),
    ("Rel. rot. (deg/m)", "rel_rot_deg_per_m"),
)
_FORMATS = {"ate_rmse_m": "{:.3f}", "rel_trans_percent": "{:.2f}", "rel_rot_deg_per_m": "{:.4f}"}

__all__ = [
    "COLUMNS",
    "ResultRow",
    "evaluate_trajectory",
    "read_results_json",
    "results_markdown",
    "write_results_json",
    "write_results_markdown",
]


@dataclass(frozen=True)
class ResultRow:
    """The metrics of one method on one sequence.

    Attributes:
        method: method name (a table row).
        sequence: sequence name (a column group).
        ate_rmse_m: ATE RMSE in metres after ``align``.
        rel_trans_percent: KITTI relative translation error (%), NaN when not computed / no segment.
        rel_rot_deg_per_m: KITTI relative rotation error (deg/m), NaN likewise.
        align: the alignment used for both.
        num_poses: poses evaluated (matched pairs for time-stamped trajectories).
        lengths: segment lengths (m) of the relative errors; empty when they were not computed.
        num_segments: segments behind the relative errors.
    """

    method: str
    sequence: str
    ate_rmse_m: float
    rel_trans_percent: float = math.nan
    rel_rot_deg_per_m: float = math.nan
    align: str = "sim3"
    num_poses: int = 0
    lengths: tuple[float, ...] = ()
    num_segments: int = 0

    @classmethod
    def from_metrics(
        cls,
        method: str,
        sequence: str,
        ate_rmse_m: float,
        relative: KittiErrors | None = None,
        *,
        align: str,
        num_poses: int,
    ) -> ResultRow:
        """A row from an ATE value and, optionally, the :class:`KittiErrors` of the same estimate."""
        if relative is None:
            return cls(method, sequence, float(ate_rmse_m), align=align, num_poses=num_poses)
        return cls(
            method,
            sequence,
            float(ate_rmse_m),
            relative.translation_percent,
            relative.rotation_deg_per_m,
            align=align,
            num_poses=num_poses,
            lengths=tuple(float(v) for v in relative.lengths),
            num_segments=relative.num_segments,
        )


def evaluate_trajectory(
    gt: Any,
    est: Any,
    *,
    method: str,
    sequence: str,
    align: Align = "sim3",
    lengths: Sequence[float] | None = KITTI_LENGTHS,
    step: int = 10,
) -> ResultRow:
    """ATE and (unless ``lengths`` is None) the KITTI relative errors of one estimate.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        method: row label.
        sequence: column-group label.
        align: alignment for ATE and the relative errors (``"sim3"`` for monocular estimates).
        lengths: relative-error segment lengths (m); ``None`` skips them (e.g. TUM, where the paper
            reports only the RMSE).
        step: frames between relative-error segment starts.

    Returns:
        A :class:`ResultRow`.
    """
    gt_arr = check_poses(gt, "gt")
    rmse = ate(gt_arr, est, align=align)
    rel = None if lengths is None else kitti_relative_errors(gt_arr, est, align=align, lengths=lengths, step=step)
    return ResultRow.from_metrics(method, sequence, rmse, rel, align=align, num_poses=gt_arr.shape[0])


def _cell(row: ResultRow | None, name: str) -> str:
    if row is None:
        return "–"
    value = getattr(row, name)
    return "–" if not math.isfinite(value) else _FORMATS[name].format(value)


def results_markdown(rows: Iterable[ResultRow]) -> str:
    """A Markdown table: a row per method, (RMSE, Rel. trans., Rel. rot.) per sequence.

    Methods and sequences keep the order of first appearance; a missing or NaN value is "–". When
    relative errors were computed over other lengths than KITTI's 100..800 m, a note says so.
    """
    items = list(rows)
    if not items:
        raise ValueError("rows: no results to tabulate")
    methods = list(dict.fromkeys(r.method for r in items))
    sequences = list(dict.fromkeys(r.sequence for r in items))
    table = {(r.method, r.sequence): r for r in items}
    header = ["Method"] + [f"{seq} {label}" for seq in sequences for label, _ in COLUMNS]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    for method in methods:
        cells = [method] + [_cell(table.get((method, seq)), name) for seq in sequences for _, name in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    kitti = tuple(float(v) for v in KITTI_LENGTHS)
    other = sorted({r.lengths for r in items if r.lengths and r.lengths != kitti})
    aligns = ", ".join(dict.fromkeys(r.align for r in items))
    lines.append("")
    lines.append(f"Alignment: {aligns}.")
    for lengths in other:
        listed = ", ".join(f"{v:g}" for v in lengths)
        lines.append(f"Relative errors over segments of {listed} m: not the KITTI benchmark's 100..800 m.")
    return "\n".join(lines) + "\n"


def write_results_markdown(path: str | os.PathLike, rows: Iterable[ResultRow]) -> Path:
    """Write :func:`results_markdown` atomically; returns the path."""
    return atomic_write(path, results_markdown(rows))


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, tuple):
        return list(value)
    return value


def write_results_json(path: str | os.PathLike, rows: Iterable[ResultRow]) -> Path:
    """Write rows as JSON (``{"columns": ..., "rows": [...]}``, NaN as null) atomically."""
    payload = {
        "columns": {label: name for label, name in COLUMNS},
        "rows": [{k: _json_value(v) for k, v in asdict(r).items()} for r in rows],
    }
    return atomic_write(path, json.dumps(payload, indent=2) + "\n")


def read_results_json(path: str | os.PathLike) -> list[ResultRow]:
    """Rows written by :func:`write_results_json` (null back to NaN)."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
        raw_rows = payload["rows"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DataError(f"{path}: not a results file ({exc})") from None
    names = {f.name for f in fields(ResultRow)}
    rows = []
    for i, raw in enumerate(raw_rows, start=1):
        if not isinstance(raw, dict) or not {"method", "sequence", "ate_rmse_m"} <= raw.keys() or raw.keys() - names:
            raise DataError(f"{path}: row {i} is not a result row: {raw!r}")
        values = {k: (math.nan if v is None else v) for k, v in raw.items()}
        if "lengths" in values:
            values["lengths"] = tuple(float(v) for v in values["lengths"])
        rows.append(ResultRow(**values))
    return rows
