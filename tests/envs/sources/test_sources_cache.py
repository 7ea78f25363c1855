"""FrameCache: the source's images, each read once, least recently used out beyond the budget."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from envs.sources import FrameCache, Source
from ltmvo.errors import ArgumentError


class CountingSource(Source):
    """Frame i is filled with i; counts the reads that reach it."""

    def __init__(self, n: int = 6) -> None:
        super().__init__(
            name="counting", K=np.eye(3), timestamps=np.arange(n, dtype=float), poses=None, image_size=(4, 5)
        )
        self.reads = 0

    def _read_image(self, index: int) -> np.ndarray:
        self.reads += 1
        return np.full((4, 5, 3), index, np.uint8)


def test_each_image_is_read_once_and_comes_back_as_a_new_array():
    source = CountingSource()
    cached = FrameCache(source)
    assert (cached.name, len(cached), cached.image_size) == (source.name, len(source), source.image_size)
    first = cached.image(2)
    first[:] = 99  # a caller writing into its copy does not change the cache
    for _ in range(3):
        np.testing.assert_array_equal(cached.image(2), np.full((4, 5, 3), 2, np.uint8))
    assert source.reads == 1 and cached.cached_frames == 1


def test_the_least_recently_used_image_leaves_beyond_the_budget():
    source = CountingSource()
    cached = FrameCache(source, max_bytes=2 * 4 * 5 * 3)  # two images
    cached.image(0), cached.image(1), cached.image(0), cached.image(2)  # 1 is the oldest when 2 arrives
    assert cached.cached_frames == 2 and source.reads == 3
    cached.image(0)
    assert source.reads == 3  # still held
    cached.image(1)
    assert source.reads == 4  # read again
    none = FrameCache(CountingSource(), max_bytes=0)
    none.image(1), none.image(1)
    assert none.source.reads == 2 and none.cached_frames == 0


def test_a_pickled_cache_starts_empty_and_a_bad_budget_is_refused():
    cached = FrameCache(CountingSource())
    cached.image(0)
    assert pickle.loads(pickle.dumps(cached)).cached_frames == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(ArgumentError, match="max_bytes"):
            FrameCache(CountingSource(), max_bytes=bad)
