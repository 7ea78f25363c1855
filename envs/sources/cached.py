"""A source whose images are kept in memory once read: what training reads many times is decoded once.

Training draws random snippets from the same few thousand frames for many epochs; each draw would
render a synthetic frame again or decode a PNG, on the training loop's own thread (RESULTS.md,
"Measurements behind implementation choices"). :class:`FrameCache` keeps the working-size images
(24 KB each at 64 x 128), least recently used first out beyond ``max_bytes``.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from envs.sources.base import Source
from ltmvo.errors import ArgumentError

__all__ = ["FrameCache"]


class FrameCache(Source):
    """``source`` with its images kept after their first read, up to ``max_bytes`` (LRU).

    Metadata, depth and :meth:`close` are the source's; images come back as new arrays, so a
    caller that writes into one does not change the cache. A pickled cache (a DataLoader worker's
    copy) starts empty.

    Args:
        source: the source to cache.
        max_bytes: the most image bytes kept; 0 keeps none.

    Example:
        >>> from envs.sources import SyntheticSource
        >>> cached = FrameCache(SyntheticSource(0, 10, 32, 64))
        >>> bool((cached.image(3) == cached.image(3)).all()), cached.cached_frames
        (True, 1)
    """

    def __init__(self, source: Source, max_bytes: int = 256 * 2**20) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)) or max_bytes < 0:
            raise ArgumentError(f"max_bytes: expected a non-negative number of bytes, got {max_bytes!r}")
        self.source = source
        self.max_bytes = int(max_bytes)
        self._images: OrderedDict[int, np.ndarray] = OrderedDict()
        self._bytes = 0
        super().__init__(
            name=source.name, K=source.K, timestamps=source.timestamps, poses=source.poses, image_size=source.image_size
        )

    @property
    def cached_frames(self) -> int:
        """How many images are held now."""
        return len(self._images)

    @property
    def has_depth(self) -> bool:
        return self.source.has_depth

    def depth(self, index: int) -> np.ndarray:
        return self.source.depth(index)

    def close(self) -> None:
        self.source.close()

    def _read_image(self, index: int) -> np.ndarray:
        image = self._images.get(index)
        if image is not None:
            self._images.move_to_end(index)
            return image.copy()
        image = self.source.image(index)
        if image.nbytes <= self.max_bytes:
            self._images[index] = image.copy()
            self._bytes += image.nbytes
            while self._bytes > self.max_bytes:
                self._bytes -= self._images.popitem(last=False)[1].nbytes
        return image

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_images"], state["_bytes"] = OrderedDict(), 0
        return state
