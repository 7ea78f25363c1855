"""The cost of verifying a whole stage-2 feature cache once, against extracting it.

    python bench/run.py --only cache_verify [--quick]

Extracts the cache of a synthetic sequence with the tiny two-stage model
(:func:`ltmvo.training.feature_cache.extract`), then times
:func:`ltmvo.training.cache_reader.verify_cache` on it: every manifest against its chunk records,
every chunk file's sha256, as stage 2 does once before it resumes on a cache. The ratio is
verification over extraction, both in this process on the same files (the verification reads
them back from the page cache, as it would right after an extraction; from a cold disk it is bound
by the disk's read speed, given as the second figure's MB).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from bench.common import Figure, Options, Ratio, Section, synthetic_frames

FRAMES = {True: 61, False: 241}


def _cache_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def run(options: Options) -> Section:
    from ltmvo.config import experiment_preset
    from ltmvo.nn.vo_model import VOModel
    from ltmvo.training.cache_reader import verify_cache
    from ltmvo.training.feature_cache import CacheSequence, extract

    section = Section("cache_verify")
    config = experiment_preset("two_stage", "tiny")
    height, width = config.data.height, config.data.width
    count = FRAMES[options.quick]
    frames = synthetic_frames(count, height, width)
    K = torch.eye(3).numpy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 0.58 * width, 1.92 * height, 0.5 * (width - 1), 0.5 * (height - 1)
    torch.manual_seed(0)
    model = VOModel.from_config(config.model).to(options.device).eval()
    with tempfile.TemporaryDirectory(prefix="ltmvo-bench-cache-") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        extract(model, [CacheSequence("synthetic-09", frames, K)], root, snippet_length=config.data.snippet_length)
        extraction = time.perf_counter() - start
        start = time.perf_counter()
        verify_cache(root)
        verification = time.perf_counter() - start
        size_mb = _cache_bytes(root) / 1e6
    what = f"tiny two-stage model, {count} frames of {height}x{width}, {size_mb:.1f} MB on disk"
    section.figures.append(Figure("extraction", extraction, "s", what))
    section.figures.append(Figure("verification", verification, "s", f"{size_mb / verification:.0f} MB/s"))
    section.ratios.append(
        Ratio(
            "cache verification / extraction",
            verification / extraction,
            "<= 0.1",
            "what verifying the cache once before a resumed stage 2 adds, as a share of the extraction",
        )
    )
    return section
