"""Rendering speed of the synthetic source (a benchmark, not a test).

    python bench/synthetic_fps.py [--height 128] [--width 416] [--frames 300]

Renders consecutive frames of the first test sequence of the synthetic split (image and depth
come from one ray cast) and prints frames per second. The target is >= 200 frames/s at 128x416
on the 2-core CPU machine; the load average is printed beside the figure, since other processes
on a shared machine slow it down. The first frame of a process is timed apart: it loads the
renderer's compiled kernels from numba's cache, or compiles them (several seconds) after an edit.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from envs.sources import synthetic_split


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=416)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()

    sequence = synthetic_split().test[0]
    source = sequence.source(args.height, args.width)
    frames = min(args.frames, len(source) - 10)
    start = time.perf_counter()
    source.image(0)
    first = time.perf_counter() - start
    for i in range(1, 5):  # warm-up: texture tiles, first cells
        source.image(i)
    start = time.perf_counter()
    for i in range(5, 5 + frames):
        source.image(i)
    elapsed = time.perf_counter() - start
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"synthetic source {source.name}, {args.height}x{args.width}: {frames / elapsed:.1f} frames/s "
        f"({1e3 * elapsed / frames:.2f} ms/frame, {frames} frames; first frame {first:.2f} s)"
    )
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average {load:.2f}")


if __name__ == "__main__":
    main()
