"""Data: frames/s of the frame sources against the frames/s a training step consumes.

- KITTI: decoding the real clip (odometry sequence 06, camera 0, 51 PNG frames of 1226x370 grey,
  replicated to RGB) and resizing it (``envs.sources.Resized``: area averaging) to 64x128 and
  192x640. The files are read once before timing, so the figure is decode + resize, not disk.
- Synthetic: rendering consecutive frames of a test sequence (``SyntheticSource``, seed 9) at 128x416
  and at the tiny preset's 64x128 (each frame rendered once: no render cache hits).
- The whole training data path at the tiny preset: ``envs.snippets.SnippetDataset`` items (7 frames
  drawn through ``VOSequenceEnv``, with augmentation) in random order, as a shuffled DataLoader asks.
- Flying-shapes pairs (``ltmvo.pretraining.FlyingShapes`` at 64x128, with photometric augmentation),
  against the pairs a FlowNet-S pretraining step of the tiny preset consumes (batch 8, multi-scale
  EPE, Adam). Rendering runs in the training process between steps, so a ratio of 1 would double
  the pretraining's time; the recipe at the default steps measures the sum.

A consumer is a stage-1 training step (batch 2 x 7 frames, L_full, Adam) at the same image size: the
tiny preset at 64x128, the tiny network on 128x416 images, the paper preset at 192x640 (the step
timed by the memory benchmark in the same run, when it ran at that size). Data loading runs in the
training process (``num_workers = 0`` in the presets), so a ratio of 5 means loading takes a sixth of
the time of a training iteration.
"""

from __future__ import annotations

import time

import torch

from bench.common import KITTI_ROOT, RESULTS, Figure, Options, Ratio, Section, median, repeat, train_step_seconds


def frames_per_second(source: object, indices: range) -> float:
    """Frames/s of ``source.image(i)`` over ``indices``."""
    start = time.perf_counter()
    for i in indices:
        source.image(i)  # type: ignore[attr-defined]
    return len(indices) / (time.perf_counter() - start)


def kitti_fps(height: int, width: int, count: int) -> float:
    from envs.sources import KittiOdometry, Resized

    raw = KittiOdometry(KITTI_ROOT, "06", camera=0)
    source = Resized(raw, height, width)
    count = min(count, len(source))
    for i in range(count):  # page cache: time decoding, not the disk
        raw.image(i)
    return frames_per_second(source, range(count))


def synthetic_fps(height: int, width: int, count: int) -> float:
    from envs.sources import SyntheticSource

    source = SyntheticSource(seed=9, length=count + 5, height=height, width=width)
    for i in range(3):  # texture tiles and buffers
        source.image(i)
    return frames_per_second(source, range(5, 5 + count))


def snippet_items_per_second(count: int) -> float:
    from envs.snippets import SnippetDataset
    from envs.sources import SyntheticSource

    source = SyntheticSource(seed=9, length=400, height=64, width=128)
    dataset = SnippetDataset([source], 7, augment=True)
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0))[: count + 1].tolist()
    dataset[order[0]]
    start = time.perf_counter()
    for i in order[1:]:
        dataset[i]
    return count / (time.perf_counter() - start)


def flying_shapes_pairs_per_second(count: int) -> float:
    """Pairs/s of ``FlyingShapes(64, 128).batch`` in batches of 8 (the texture bank built before timing)."""
    from ltmvo.pretraining import FlyingShapes

    data = FlyingShapes(64, 128, seed=0)
    data.batch(range(8))
    start = time.perf_counter()
    for first in range(8, 8 + count, 8):
        data.batch(range(first, first + 8))
    return count / (time.perf_counter() - start)


def pretraining_pairs_per_second(device: str, steps: int, warmup: int) -> float:
    """Pairs/s a FlowNet-S pretraining step of the tiny preset consumes (pairs rendered beforehand)."""
    from ltmvo.config import size_preset
    from ltmvo.nn.flownet_decoder import FlowNetS
    from ltmvo.pretraining import FlyingShapes
    from ltmvo.pretraining.train import DEFAULT_BATCH, DEFAULT_LR, pretraining_step

    size = size_preset("tiny")
    torch.manual_seed(0)
    model = FlowNetS.of_width(size.channel_scale).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=DEFAULT_LR)
    pair = FlyingShapes(size.height, size.width, seed=0).batch(range(DEFAULT_BATCH))
    pair = type(pair)(*(x.to(device) for x in pair))
    times = repeat(lambda: pretraining_step(model, optimizer, pair), torch.device(device), repeats=steps, warmup=warmup)
    return DEFAULT_BATCH / median(times)


def run(options: Options) -> Section:
    section = Section("data")
    quick = options.quick
    device = str(options.device)
    steps, warmup = (1, 1) if quick else (5, 2)
    frames_per_step = 14  # batch 2 x 7 frames
    tiny_step = RESULTS.get("tiny_step_s") or train_step_seconds("tiny", device, steps, warmup=warmup)
    mid_step = train_step_seconds("tiny", device, steps, height=128, width=416, warmup=warmup)
    paper_step = RESULTS.get("paper_step_s")
    kept = RESULTS.get("tiny_threads_kept")
    tiny_what = "tiny preset step" + (f" ({kept} thread(s), the efficiency benchmark's fastest)" if kept else "")
    consumers = {
        "64x128": (frames_per_step / tiny_step, tiny_what),
        "128x416": (frames_per_step / mid_step, "tiny network on 128x416"),
    }
    if paper_step:
        what = "paper preset step, batch 2 (the memory benchmark's first step)"
        consumers["192x640"] = (frames_per_step / paper_step, what)
    for size, (rate, what) in consumers.items():
        section.figures.append(
            Figure(f"training consumes, {size}", rate, "frames/s", f"{what}: {frames_per_step} frames per step")
        )

    measured = []
    if (KITTI_ROOT / "sequences" / "06").is_dir():
        measured += [
            ("KITTI 06 decode + resize", 64, 128, lambda: kitti_fps(64, 128, 20 if quick else 51)),
            ("KITTI 06 decode + resize", 192, 640, lambda: kitti_fps(192, 640, 20 if quick else 51)),
        ]
    else:
        section.notes.append(f"KITTI clip not found at {KITTI_ROOT}: its decoding is not timed")
    measured += [
        ("synthetic render", 128, 416, lambda: synthetic_fps(128, 416, 40 if quick else 150)),
        ("synthetic render", 64, 128, lambda: synthetic_fps(64, 128, 80 if quick else 300)),
    ]
    for name, h, w, fn in measured:
        fps = fn()
        size = f"{h}x{w}"
        section.figures.append(Figure(f"{name}, {size}", fps, "frames/s"))
        if size in consumers:
            rate, what = consumers[size]
            section.ratios.append(Ratio(f"{name} {size} / training consumption", fps / rate, ">= 5", what))
        else:
            section.notes.append(
                f"{name} {size}: no consumer timed at this size in this run "
                "(the paper step comes from the full memory benchmark)"
            )
    items = snippet_items_per_second(8 if quick else 30)
    section.figures.append(
        Figure(
            "SnippetDataset items (7 frames, augmented), 64x128",
            items,
            "snippets/s",
            "random order, through VOSequenceEnv",
        )
    )
    section.ratios.append(
        Ratio(
            "SnippetDataset snippets/s / training snippets/s, tiny",
            items / (2 / tiny_step),
            ">= 5",
            "the whole data path of a tiny-preset training step",
        )
    )
    pairs = flying_shapes_pairs_per_second(16 if quick else 96)
    consumed = pretraining_pairs_per_second(device, steps * 2, warmup)
    section.figures.append(Figure("flying-shapes pairs, 64x128", pairs, "pairs/s", "augmented, batches of 8"))
    section.figures.append(
        Figure("FlowNet-S pretraining consumes, tiny", consumed, "pairs/s", "batch 8, multi-scale EPE, Adam")
    )
    section.ratios.append(
        Ratio(
            "flying-shapes pairs/s / pretraining pairs/s, tiny",
            pairs / consumed,
            ">= 1",
            "rendering must outpace the step it feeds (both in the training process)",
        )
    )
    return section
