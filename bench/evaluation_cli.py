"""The evaluation CLI's time against evo's on KITTI 00's 4541 poses.

    python bench/run.py --only evaluation_cli [--quick]

Times ``python -m ltmvo.evaluation GT EST`` (ATE, the KITTI relative errors, snippet ATE, and evo's
APE and RPE statistics) and ``evo_ape kitti GT EST -as`` (evo's APE after a Sim(3) alignment) as
whole commands, start-up and imports included, on ``../shared/data/trajectories/KITTI_00_gt.txt``
and ``KITTI_00_ORB.txt``. The two commands alternate, so that load from other processes touches
both alike; the ratio is the quotient of their median times.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from bench.common import ROOT, Figure, Options, Ratio, Section, median

# the KITTI trajectory files where the tests find them (LTMVO_TEST_DATA, else shared/data beside the project)
TRAJECTORIES = Path(os.environ.get("LTMVO_TEST_DATA") or ROOT.parent / "shared" / "data") / "trajectories"
REPEATS = {True: 3, False: 7}


def _seconds(command: list[str]) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    start = time.perf_counter()
    subprocess.run(command, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def commands(gt: Path, est: Path) -> tuple[list[str], list[str]] | None:
    """(ltmvo's command, evo's), or None where ``evo_ape`` is not installed."""
    evo = shutil.which("evo_ape", path=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    if evo is None:
        return None
    return [sys.executable, "-m", "ltmvo.evaluation", str(gt), str(est)], [evo, "kitti", str(gt), str(est), "-as"]


def run(options: Options, *, repeats: int | None = None) -> Section:
    section = Section("evaluation_cli")
    gt, est = TRAJECTORIES / "KITTI_00_gt.txt", TRAJECTORIES / "KITTI_00_ORB.txt"
    pair = commands(gt, est) if gt.is_file() and est.is_file() else None
    target = "<= 1.5"
    if pair is None:
        why = f"{TRAJECTORIES} or evo_ape is missing"
        section.ratios.append(Ratio("python -m ltmvo.evaluation / evo_ape, KITTI 00", float("nan"), target, why))
        return section
    ours, evo = pair
    times: dict[str, list[float]] = {"ltmvo": [], "evo": []}
    _seconds(ours), _seconds(evo)  # warm the page cache and the bytecode caches of both
    for _ in range(repeats or REPEATS[options.quick]):
        times["ltmvo"].append(_seconds(ours))
        times["evo"].append(_seconds(evo))
    ltmvo_s, evo_s = median(times["ltmvo"]), median(times["evo"])
    poses = sum(1 for _ in gt.open())
    section.figures.append(Figure("python -m ltmvo.evaluation", ltmvo_s, "s", f"KITTI 00, {poses} poses, median"))
    section.figures.append(Figure("evo_ape kitti -as", evo_s, "s", "the same files"))
    section.ratios.append(
        Ratio(
            "python -m ltmvo.evaluation / evo_ape, KITTI 00",
            ltmvo_s / evo_s,
            target,
            f"whole commands, alternating, median of {len(times['evo'])}; ours also computes the KITTI errors and RPE",
        )
    )
    return section
