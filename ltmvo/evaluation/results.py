"""Results tables with the paper's columns: RMSE (m), Rel. trans. (%), Rel. rot. (deg/m).

One :class:`ResultRow` per (method, sequence), made from the scores of
:func:`~ltmvo.evaluation.scoring.score_trajectory` (same key names). :func:`results_markdown` lays
rows out as the paper's tables do (a row per method, the three columns repeated per sequence).
:func:`write_results_json` writes ``{sequence: {method: scores}}`` (NaN as ``null``), the layout
of ``metrics.json``'s per-method entries; :func:`read_results_json` reads that and the earlier
``{"columns": ..., "rows": [...]}`` files (``ate_rmse_m``, ``rel_trans_percent``,
``rel_rot_deg_per_m``) into rows.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ltmvo.errors import DataError
from ltmvo.evaluation.metrics import KITTI_LENGTHS, Align
from ltmvo.evaluation.scoring import Lengths, score_trajectory, scores_from_json, scores_to_json
from ltmvo.files import atomic_write

#: The paper's column headers, in order, and the score key behind each.
COLUMNS: tuple[tuple[str, str], ...] = (
    ("RMSE (m)", "ate_m"),
    ("Rel. trans. (%)", "t_rel_percent"),
    ("Rel. rot. (deg/m)", "r_rel_deg_per_m"),
)
_FORMATS = {"ate_m": "{:.3f}", "t_rel_percent": "{:.2f}", "r_rel_deg_per_m": "{:.4f}"}
#: Field names of results files written before the scores had one set of keys.
_OLD_NAMES = {"ate_rmse_m": "ate_m", "rel_trans_percent": "t_rel_percent", "rel_rot_deg_per_m": "r_rel_deg_per_m"}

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
    """The metrics of one method on one sequence (the score keys of the table's columns).

    Attributes:
        method: method name (a table row).
        sequence: sequence name (a column group).
        ate_m: ATE RMSE in metres after ``align`` (NaN: no alignment exists).
        t_rel_percent: KITTI relative translation error (%), NaN when not computed / no segment.
        r_rel_deg_per_m: KITTI relative rotation error (deg/m), NaN likewise.
        align: the alignment used for both.
        num_poses: poses evaluated (matched pairs for time-stamped trajectories).
        lengths: segment lengths (m) of the relative errors; empty when they were not computed.
        num_segments: segments behind the relative errors.
    """

    method: str
    sequence: str
    ate_m: float
    t_rel_percent: float = math.nan
    r_rel_deg_per_m: float = math.nan
    align: str = "sim3"
    num_poses: int = 0
    lengths: tuple[float, ...] = ()
    num_segments: int = 0

    @classmethod
    def from_scores(cls, method: str, sequence: str, scores: Mapping[str, Any]) -> ResultRow:
        """A row from the dict of :func:`~ltmvo.evaluation.scoring.score_trajectory`."""
        return cls(
            method,
            sequence,
            float(scores["ate_m"]),
            float(scores.get("t_rel_percent", math.nan)),
            float(scores.get("r_rel_deg_per_m", math.nan)),
            align=str(scores.get("align", "sim3")),
            num_poses=int(scores.get("num_poses", 0)),
            lengths=tuple(float(v) for v in scores.get("lengths_m", ())),
            num_segments=int(scores.get("num_segments", 0)),
        )


def evaluate_trajectory(
    gt: Any,
    est: Any,
    *,
    method: str,
    sequence: str,
    align: Align = "sim3",
    lengths: Lengths = "auto",
    step: int = 10,
) -> ResultRow:
    """The table row of one estimate: :func:`~ltmvo.evaluation.scoring.score_trajectory` as a row.

    Args:
        gt: ground-truth camera-to-world poses ``[N, 4, 4]``.
        est: estimated poses ``[N, 4, 4]``, matched by index.
        method: row label.
        sequence: column-group label.
        align: alignment for ATE and the relative errors (``"sim3"`` for monocular estimates).
        lengths: relative-error segment lengths (m), ``"auto"``, or ``None`` to skip them (e.g.
            TUM, where the paper reports only the RMSE).
        step: frames between relative-error segment starts.
    """
    return ResultRow.from_scores(method, sequence, score_trajectory(gt, est, align=align, lengths=lengths, step=step))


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


def write_results_json(path: str | os.PathLike, results: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> Path:
    """Write ``{sequence: {method: scores}}`` as JSON (NaN as null, keys sorted) atomically."""
    return atomic_write(path, json.dumps(scores_to_json(results), indent=2, sort_keys=True) + "\n")


def read_results_json(path: str | os.PathLike) -> list[ResultRow]:
    """The rows of a file of :func:`write_results_json`, or of the earlier ``{"rows": [...]}`` layout."""
    path = Path(path)
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not a results file ({exc})") from None
    if not isinstance(payload, dict):
        raise DataError(f"{path}: not a results file (expected a JSON object)")
    if isinstance(payload.get("rows"), list):
        return _read_rows(path, payload["rows"])
    rows = []
    for sequence, methods in payload.items():
        if not isinstance(methods, dict):
            raise DataError(f"{path}: {sequence!r} is not a mapping of methods to scores")
        for method, scores in methods.items():
            if not isinstance(scores, dict) or "ate_m" not in scores:
                raise DataError(f"{path}: {sequence!r} / {method!r} holds no scores (no 'ate_m')")
            rows.append(ResultRow.from_scores(method, sequence, scores_from_json(scores)))
    return rows


def _read_rows(path: Path, raw_rows: list[Any]) -> list[ResultRow]:
    names = {f.name for f in fields(ResultRow)}
    rows = []
    for i, raw in enumerate(raw_rows, start=1):
        values = {_OLD_NAMES.get(k, k): v for k, v in raw.items()} if isinstance(raw, dict) else {}
        if not {"method", "sequence", "ate_m"} <= values.keys() or values.keys() - names:
            raise DataError(f"{path}: row {i} is not a result row: {raw!r}")
        values = {k: (math.nan if v is None else v) for k, v in values.items()}
        if "lengths" in values:
            values["lengths"] = tuple(float(v) for v in values["lengths"])
        rows.append(ResultRow(**values))
    return rows
