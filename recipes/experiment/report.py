"""Evaluate methods on the test sources and write what every recipe writes.

    DIR/metrics.json                  per test sequence and method: the scores of
                                      ltmvo.evaluation.score_trajectory (ate_m, t_rel_percent,
                                      r_rel_deg_per_m, snippet_ate, ...; NaN as null), + depth
                                      where depth ground truth exists; beside them the blind
                                      estimates' (ltmvo.evaluation.blind): "straight_line", and
                                      "constant_depth" inside "depth"
    DIR/results.md                    the table in the paper's layout (methods x sequences)
    DIR/trajectories/<seq>.txt        the estimate (KITTI format; TUM format for TUM sources)
    DIR/trajectories/<seq>_gt.txt     the ground truth, when known
    DIR/plots/<seq>.png               top-down trajectories (Sim(3)-aligned) of every method
    DIR/plots/losses.png              training curves of every stage

The KITTI relative errors use the benchmark's 100..800 m segments; a sequence of at most 100 m
uses eight lengths spread over its own path instead (recorded as ``lengths_m``, and the results
table says so): those numbers are not KITTI figures.

In a DDP run (every rank runs the recipe) evaluation and writing happen on rank 0; the other
ranks get empty results and write nothing.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

from envs.evaluate import evaluate_agent, frame_bar
from envs.sources.base import Resized, Source
from envs.sources.kitti import KittiRaw
from envs.sources.tum import TumRgbd
from ltmvo.agent import StreamingVO
from ltmvo.checkpoints import load_model
from ltmvo.config import LossConfig
from ltmvo.evaluation.blind import STRAIGHT_LINE, constant_depth, straight_line
from ltmvo.evaluation.depth import evaluate_depth, resize_depth
from ltmvo.evaluation.geometric_baseline import GeometricVO
from ltmvo.evaluation.metrics import align_trajectory
from ltmvo.evaluation.plots import plot_trajectories
from ltmvo.evaluation.results import ResultRow, write_results_markdown
from ltmvo.evaluation.scoring import SCORE_KEYS, score_trajectory, scores_to_json
from ltmvo.evaluation.trajectory import chain, write_trajectory
from ltmvo.files import atomic_write
from ltmvo.nn.depth_net import disp_to_depth
from recipes.experiment.distributed import is_global_zero, rank_and_world_size

__all__ = [
    "GEOMETRIC",
    "SequenceResult",
    "evaluate_geometric",
    "evaluate_model",
    "plot_losses",
    "write_report",
]

GEOMETRIC = "geometric_baseline"
T = TypeVar("T")


@dataclass
class SequenceResult:
    """One method's estimate of one test sequence and its metrics."""

    method: str
    source: Source
    trajectory: np.ndarray
    gt: np.ndarray | None
    metrics: dict[str, float] = field(default_factory=dict)
    row: ResultRow | None = None


def _score(
    method: str, source: Source, trajectory: np.ndarray, gt: np.ndarray | None, metrics: dict | None = None
) -> SequenceResult:
    """The result of one method on one sequence: its scores (``metrics``, else scored here) and table row."""
    result = SequenceResult(method, source, trajectory, gt)
    if gt is None:
        return result
    scores = score_trajectory(gt, trajectory) if metrics is None else {k: metrics[k] for k in SCORE_KEYS}
    result.metrics = scores
    if math.isfinite(scores["ate_m"]):  # else no Sim(3) alignment exists: nothing to tabulate or draw
        result.row = ResultRow.from_scores(method, source.name, scores)
    return result


def evaluate_model(
    checkpoint: Path,
    sources: Sequence[Source],
    method: str,
    *,
    quiet: bool = False,
    depth: bool = False,
    device: str | torch.device = "cpu",
) -> list[SequenceResult]:
    """Stream a trained model through ``VOSequenceEnv`` on every test source and score it (on ``device``).

    Unless ``quiet``, one bar over the frames of all sources (frames/s) is shown on stderr.
    """
    if not is_global_zero():
        return []
    model, config = load_model(checkpoint)
    agent = StreamingVO.from_model_and_config(model, config, device=device)
    results = []
    with frame_bar(sum(len(source) for source in sources), f"evaluate {method}", disable=quiet) as bar:
        for source in sources:
            bar.set_postfix_str(source.name, refresh=False)
            trajectory, gt, metrics = evaluate_agent(agent, source, on_frame=bar.update)
            result = _score(method, source, trajectory, gt, metrics)
            if depth and source.has_depth:
                result.metrics["depth"] = _depth_metrics(agent, source, config.loss)
            results.append(result)
    return results


def _depth_metrics(agent: StreamingVO, source: Source, loss: LossConfig, every: int = 10) -> dict[str, float]:
    """Single-view depth (median scaling, 1e-3..80 m) on every ``every``-th frame with depth ground truth.

    The scores, and under ``"constant_depth"`` those of one depth per image (the blind estimate).

    KITTI raw ground truth (projected velodyne scans) is scored inside the Garg crop, as the KITTI
    depth tables are; the synthetic source's exact depth covers the whole image and is scored there.
    """
    model = agent.model
    native = source.source if isinstance(source, Resized) else source
    crop = "garg" if isinstance(native, KittiRaw) else None
    gts, preds = [], []
    with torch.inference_mode():
        for index in range(0, len(source), every):
            image = torch.from_numpy(source.image(index)).permute(2, 0, 1).float().div(255.0)[None, None]
            disps, _ = model.depth(image.to(agent.device))
            _, depth = disp_to_depth(disps[0][0, 0, 0], loss.min_depth, loss.max_depth)
            gt = native.depth(index)  # full-resolution ground truth; the prediction is upsampled
            gts.append(gt)
            preds.append(resize_depth(depth.cpu().numpy(), gt.shape))
    scores = evaluate_depth(gts, preds, crop=crop).mean.as_dict()
    scores["constant_depth"] = evaluate_depth(gts, constant_depth(gts), crop=crop).mean.as_dict()
    return scores


def evaluate_geometric(sources: Sequence[Source], *, quiet: bool = False) -> list[SequenceResult]:
    """The OpenCV frame-to-frame baseline (essential matrix + RANSAC) on every test source.

    It runs on the source's native resolution where the working size is a resize of it (feature
    matching gains from every pixel; the learned methods are bound to their input size).
    """
    if not is_global_zero():
        return []
    results = []
    with frame_bar(sum(len(source) for source in sources), "evaluate geometric baseline", disable=quiet) as bar:
        for source in sources:
            bar.set_postfix_str(source.name, refresh=False)
            native = source.source if isinstance(source, Resized) else source
            motions = GeometricVO().run(_counted(((frame.image, frame.K) for frame in native), bar.update))
            gt = source.poses
            if gt is not None:
                gt = np.linalg.inv(gt[0]) @ gt  # in the first camera's frame, as the env reports it
            results.append(_score(GEOMETRIC, source, chain(motions), gt))
    return results


def _counted(items: Iterable[T], on_item: Callable[[int], object]) -> Iterator[T]:
    """``items``, calling ``on_item(1)`` as each is taken (a progress bar's ``update``)."""
    for item in items:
        yield item
        on_item(1)


def write_report(out: Path, results: Sequence[SequenceResult], *, primary: str) -> dict:
    """Write metrics.json, results.md, trajectories/ and plots/ for ``results`` (all methods).

    Args:
        out: the run folder.
        results: every method's :class:`SequenceResult` on every test sequence.
        primary: the method whose estimate goes to ``trajectories/<seq>.txt`` (the others are written
            as ``trajectories/<seq>_<method>.txt``).

    Returns:
        the metrics dict that was written to ``metrics.json`` (empty on ranks other than 0).
    """
    if not is_global_zero():
        return {}
    (out / "trajectories").mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    metrics: dict[str, dict] = {}
    by_sequence: dict[str, list[SequenceResult]] = {}
    blind_rows: list[ResultRow | None] = []
    for result in results:
        by_sequence.setdefault(result.source.name, []).append(result)
    for name, seq_results in by_sequence.items():
        source = seq_results[0].source
        tum = isinstance(getattr(source, "source", source), TumRgbd)
        fmt, stamps = ("tum", source.timestamps) if tum else ("kitti", None)
        entry: dict = {}
        gt = seq_results[0].gt
        if gt is not None:
            write_trajectory(out / "trajectories" / f"{name}_gt.txt", gt, fmt, stamps)
        aligned = {}
        for result in seq_results:
            suffix = "" if result.method == primary else f"_{result.method}"
            write_trajectory(out / "trajectories" / f"{name}{suffix}.txt", result.trajectory, fmt, stamps)
            if result.method == primary:
                entry.update(result.metrics)
            else:
                entry[result.method] = result.metrics
            if result.row is not None:  # scored, so a Sim(3) alignment exists
                aligned[result.method] = align_trajectory(gt, result.trajectory, align="sim3")[0]
        if gt is not None:
            plot_trajectories(out / "plots" / f"{name}.png", gt, aligned, title=f"{name} (Sim(3)-aligned)")
            line = _score(STRAIGHT_LINE, source, straight_line(gt), gt)
            entry[STRAIGHT_LINE] = line.metrics
            blind_rows.append(line.row)
        metrics[name] = entry
    metrics = scores_to_json(metrics)
    atomic_write(out / "metrics.json", json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    rows = [r.row for r in results if r.row is not None]
    if rows:
        write_results_markdown(out / "results.md", rows + [row for row in blind_rows if row is not None])
        depth = depth_markdown(results)
        if depth:
            atomic_write(out / "results.md", (out / "results.md").read_text(encoding="utf-8") + "\n" + depth)
    else:
        atomic_write(out / "results.md", "No test sequence has ground truth: trajectories only.\n")
    return metrics


DEPTH_COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def depth_markdown(results: Sequence[SequenceResult]) -> str:
    """Single-view depth per method and sequence (median scaling), where depth ground truth exists."""
    rows = [r for r in results if "depth" in r.metrics]
    if not rows:
        return ""
    header = "| Method | Sequence | Abs Rel | Sq Rel | RMSE | log RMSE | d<1.25 | d<1.25^2 | d<1.25^3 |"
    lines = [
        "Single-view depth (per-image median scaling, depths clamped to [1e-3, 80] m):",
        "",
        header,
        "|:---|:---|" + "---:|" * len(DEPTH_COLUMNS),
    ]
    for r in rows:
        cells = " | ".join(f"{r.metrics['depth'][k]:.3f}" for k in DEPTH_COLUMNS)
        lines.append(f"| {r.method} | {r.source.name} | {cells} |")
    blind = {r.source.name: r for r in rows if "constant_depth" in r.metrics["depth"]}
    for name, r in blind.items():
        cells = " | ".join(f"{r.metrics['depth']['constant_depth'][k]:.3f}" for k in DEPTH_COLUMNS)
        lines.append(f"| constant depth (blind) | {name} | {cells} |")
    return "\n".join(lines) + "\n"


def _read_curves(log_dir: Path) -> dict[str, list[tuple[int, float]]]:
    curves: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(log_dir.glob("**/metrics.csv")):
        with path.open(newline="") as handle:
            for row in csv.DictReader(handle):
                step = int(float(row.get("step") or 0))
                for key, value in row.items():
                    if key.startswith("train/") and value not in ("", None):
                        curves.setdefault(key, []).append((step, float(value)))
    return curves


def plot_losses(
    out: Path, stages: Mapping[str, Path], smooth: Callable[[np.ndarray], np.ndarray] | None = None
) -> Path:
    """``DIR/plots/losses.png``: every logged training term of every stage against the step (rank 0 writes it)."""
    from matplotlib.figure import Figure

    path = out / "plots" / "losses.png"
    if not is_global_zero():
        return path

    fig = Figure(figsize=(10, 4 * max(1, len(stages))), dpi=100)
    for i, (stage, log_dir) in enumerate(stages.items()):
        ax = fig.add_subplot(len(stages), 1, i + 1)
        for key, points in sorted(_read_curves(log_dir).items()):
            steps, values = zip(*points)
            values = np.asarray(values)
            ax.plot(steps, smooth(values) if smooth else values, label=key)
        ax.set_title(stage)
        ax.set_xlabel("step")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.tight_layout()
    (out / "plots").mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda handle: fig.savefig(handle, format="png"))
    return path


def summary(out: Path, results: Sequence[SequenceResult]) -> str:
    """What a recipe prints at the end: the results table and where everything was written."""
    rank, world_size = rank_and_world_size()
    if rank != 0:
        return f"rank {rank} of {world_size}: training done; rank 0 evaluates and writes the results in {out}/"
    rows = [r.row for r in results if r.row is not None]
    from ltmvo.evaluation.results import results_markdown

    table = results_markdown(rows) if rows else "(no ground truth: no metrics)"
    return (
        f"{table}\n"
        f"Results in {out}/: metrics.json, results.md, config.yaml, trajectories/, plots/ "
        f"(trajectories per test sequence and plots/losses.png), checkpoints and CSV logs per stage."
    )


def write_table(path: Path, title: str, results: Sequence[SequenceResult], labels: Mapping[str, str]) -> str:
    """One table of the paper's layout (methods x sequences x RMSE / Rel. trans. / Rel. rot.).

    Args:
        path: the markdown file to write.
        title: its heading.
        results: the rows' results; methods not in ``labels`` are left out.
        labels: method -> row label, in the table's row order.

    Returns:
        the markdown written.
    """
    from dataclasses import replace as replace_row

    from ltmvo.evaluation.results import results_markdown

    if not is_global_zero():
        return ""
    order = list(labels)
    rows = [
        replace_row(r.row, method=labels[r.method])
        for r in sorted(results, key=lambda r: order.index(r.method) if r.method in order else len(order))
        if r.row is not None and r.method in labels
    ]
    text = f"## {title}\n\n{results_markdown(rows) if rows else '(no results with ground truth)'}\n"
    atomic_write(path, text)
    return text


def _mean_std(values: Sequence[float]) -> str:
    """Mean ± sample std of the finite ``values`` as a table cell ("–" where it has no value)."""
    finite = np.array(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if not len(finite):
        return "–"
    std = f"{np.std(finite, ddof=1):.2g}" if len(finite) > 1 else "–"
    return f"{np.mean(finite):.4g} ± {std}"


def seed_summary(path: Path, title: str, per_method: Mapping[str, Mapping[int, Sequence[SequenceResult]]]) -> str:
    """Mean +- std over seeds of each sequence's ATE and relative errors, one table per method
    (markdown, written to ``path``).

    Args:
        path: the markdown file to write.
        title: its heading.
        per_method: row label -> seed -> that seed's results. The std is the sample standard
            deviation (ddof 1); with one seed it is shown as "–".
    """
    if not is_global_zero():
        return ""
    keys = ("ate_m", "t_rel_percent", "r_rel_deg_per_m")
    lines = [f"## {title}", ""]
    for label, per_seed in per_method.items():
        sequences = sorted({r.source.name for results in per_seed.values() for r in results})
        lines += [
            f"### {label}",
            "",
            f"Seeds: {', '.join(str(s) for s in per_seed)}.",
            "",
            "| Sequence | RMSE (m) | Rel. trans. (%) | Rel. rot. (deg/m) |",
            "|:---|---:|---:|---:|",
        ]
        for name in sequences:
            runs = [r for results in per_seed.values() for r in results if r.source.name == name]
            cells = [_mean_std([r.metrics.get(key, math.nan) for r in runs]) for key in keys]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    text = "\n".join(lines)
    atomic_write(path, text)
    return text
