"""Run the ltmvo benchmarks and print one table: ratios measured side by side, then absolute figures.

    python bench/run.py [--quick] [--only NAME[,NAME]] [--json out.json] [--threads N] [--against REV]

Benchmarks (in this order, since later ones divide by figures of earlier ones):

- ``streaming``: constant cost per frame of the streaming agent, and its gain over re-running the
  7-frame snippet network for every frame (tiny and paper presets).
- ``memory``: peak memory of a stage-2 training step at 97 .. 769 frames, and of a stage-1 step.
- ``efficiency``: frames/s and training snippets/s, FLOPs against the machine's measured ceiling,
  and the settings tried (channels_last, inference mode, threads, torch.compile).
- ``data``: frames/s of KITTI decoding + resizing and of synthetic rendering against what a training
  step consumes.
- ``export``: the exported streaming step (``python -m ltmvo.export``) on onnxruntime and as
  TorchScript against the eager step, at the tiny preset (``bench/export.py``).
- ``training``: the stage-1 step at the tiny preset and at the paper's size (batch 1), and with
  ``--against REV`` its speed-up over commit REV's step, timed interleaved on the same batch and
  weights (``bench/training.py``).
- ``cache_verify``: verifying a whole stage-2 feature cache once (manifests, chunk records, every
  file's sha256) against extracting it (``bench/cache_verify.py``).
- ``evaluation_cli``: ``python -m ltmvo.evaluation`` against ``evo_ape`` on KITTI 00's 4541 poses,
  whole commands (``bench/evaluation_cli.py``).

A ratio is a quotient of two figures measured in the same process, close together in time, so load
from other processes on a shared machine touches both; absolute figures are only meaningful with
the machine printed above them. Networks run on CUDA when ``torch.cuda.is_available()``, else on
the CPU.

Threads: on a CPU the default is one torch thread. On a machine shared with other jobs, every
parallel region waits for its slowest thread, and a thread whose core another process holds waits
for a scheduler time slice: on the 2-core development machine, under load, two threads made small
elementwise ops ~800x and whole training steps 6-20x slower than one thread, while on an idle
moment they were ~1.3x faster. The efficiency benchmark times the other thread counts side by side
every run; ``--threads N`` or ``--threads auto`` (a short probe) override the default.

``--quick`` is a smoke check (under 3 minutes on a 2-core CPU): fewer frames and repeats,
smaller images where the full size is slow; its ratios are noisier and some are skipped.
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `python bench/run.py` from anywhere

import torch  # noqa: E402

from bench import common  # noqa: E402
from bench.common import ROOT, Options, Section  # noqa: E402

BENCHMARKS = ("streaming", "memory", "efficiency", "data", "export", "training", "cache_verify", "evaluation_cli")


def _module(name: str):  # noqa: ANN202
    if name == "streaming":
        from bench import streaming as module
    elif name == "memory":
        from bench import stage2_memory as module
    elif name == "efficiency":
        from bench import efficiency as module
    elif name == "training":
        from bench import training as module
    elif name == "export":
        from bench import export as module
    elif name == "cache_verify":
        from bench import cache_verify as module
    elif name == "evaluation_cli":
        from bench import evaluation_cli as module
    else:
        from bench import data as module
    return module


def _fmt(value: float) -> str:
    if value != value:  # NaN
        return "n/a"
    if abs(value) >= 100:
        return f"{value:.0f}"
    if abs(value) >= 10:
        return f"{value:.1f}"
    if 0.99 <= abs(value) < 1:
        return f"{value:.4f}"  # R^2 and the like: 0.9996 is not 1
    return f"{value:.3g}" if abs(value) < 1 else f"{value:.2f}"


def render(sections: list[Section], machine: dict[str, object], header: str) -> str:
    """The report: machine, the ratio table, the figures, the notes."""
    lines = [header, "machine: " + ", ".join(f"{k} {v}" for k, v in machine.items()), ""]
    ratios = [(s.title, r) for s in sections for r in s.ratios]
    name_w = max([len(r.name) for _, r in ratios] + [10])
    title_w = max([len(s.title) for s in sections] + [4])
    lines.append("RATIOS (each from one process, measured side by side)")
    lines.append(f"  {'item':<{title_w}}  {'ratio':<{name_w}}  {'value':>8}  {'target':<7}  verdict")
    for title, r in ratios:
        lines.append(f"  {title:<{title_w}}  {r.name:<{name_w}}  {_fmt(r.value):>8}  {r.target:<7}  {r.verdict}")
        if r.note:
            lines.append(f"  {'':<{title_w}}    {r.note}")
    lines.append("")
    lines.append("FIGURES (absolute, on the machine above)")
    figures = [(s.title, f) for s in sections for f in s.figures]
    fig_w = max([len(f.name) for _, f in figures] + [10])
    for title, f in figures:
        note = f"  ({f.note})" if f.note else ""
        lines.append(f"  {title:<{title_w}}  {f.name:<{fig_w}}  {_fmt(f.value):>8} {f.unit}{note}")
    notes = [(s.title, n) for s in sections for n in s.notes]
    if notes:
        lines.append("")
        lines.append("NOTES")
        for title, n in notes:
            lines.append(f"  {title}: {n}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke check: fewer frames and repeats")
    parser.add_argument("--only", default="", help=f"comma-separated subset of {', '.join(BENCHMARKS)}")
    parser.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    parser.add_argument(
        "--threads",
        default=None,
        help="torch threads: a number, or 'auto' to pick the fastest by a short probe now "
        "(default on a CPU: 1, see the module docstring; on CUDA: torch's default)",
    )
    parser.add_argument(
        "--against",
        metavar="REV",
        help="git revision whose training step the training benchmark times beside this tree's",
    )
    args = parser.parse_args()
    only = [n.strip() for n in args.only.split(",") if n.strip()] or list(BENCHMARKS)
    unknown = [n for n in only if n not in BENCHMARKS]
    if unknown:
        parser.error(f"--only: unknown benchmark(s) {unknown}; expected some of {list(BENCHMARKS)}")

    device = common.default_device()
    started = time.perf_counter()
    thread_note = ""
    if args.threads is None:
        threads = 1 if device.type == "cpu" else torch.get_num_threads()
        torch.set_num_threads(threads)
    elif args.threads == "auto":
        threads, probe = common.choose_threads(device)
        thread_note = "threads chosen by a probe (ms): " + ", ".join(f"{k}: {1e3 * t:.0f}" for k, t in probe.items())
    else:
        try:
            threads = int(args.threads)
        except ValueError:
            parser.error(f"--threads: expected a number or 'auto', got {args.threads!r}")
        if threads < 1:
            parser.error(f"--threads: expected >= 1, got {threads}")
        torch.set_num_threads(threads)
    if args.against is not None:
        if "training" not in only:
            parser.error("--against: only the training benchmark compares with a revision (--only training)")
        done = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{args.against}^{{commit}}"],
            capture_output=True,
            text=True,
        )
        if done.returncode != 0:
            parser.error(f"--against: {args.against!r} is not a commit of this repository")
    options = Options(quick=args.quick, device=device, against=args.against)
    machine = common.machine_info(device)

    sections: list[Section] = []
    wall: dict[str, float] = {}
    for name in BENCHMARKS:
        if name not in only:
            continue
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        section = _module(name).run(options)
        wall[name] = time.perf_counter() - start
        section.notes.append(f"took {wall[name]:.0f} s")
        sections.append(section)
        torch.set_num_threads(threads)  # a benchmark that tries thread counts leaves the chosen one behind

    if thread_note:
        sections[0].notes.insert(0, thread_note)
    mode = "--quick" if args.quick else "full"
    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    header = f"ltmvo benchmarks ({mode}, {stamp}, {time.perf_counter() - started:.0f} s)"
    print(render(sections, machine, header))
    if args.json is not None:
        payload = {
            "mode": mode,
            "time": stamp,
            "machine": machine,
            "wall_s": wall,
            "sections": [s.to_dict() for s in sections],
        }
        args.json.write_text(json.dumps(payload, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
