"""The stride that fits an input to the model: its image motion against the training data's.

A pose net learns the image motion of its training frames. Streamed at the training stride, a real
camera that moves about as fast as the synthetic one still shows larger image motion in its turns,
and those frame pairs are where a model that has not seen the domain fails first. So the stride is
chosen from the input itself, conservatively: the largest stride at which the input's large
motions (the 90th percentile over frame pairs) stay within the training data's small ones (its 10th
percentile over frame pairs at the training stride), so that nearly every streamed pair moves less
than nearly every training pair: on real frames the synthetic model errs less at every frame than
at its training stride, although the median motions match at the latter (RESULTS.md, "Real
frames").

Image motion is the median magnitude of OpenCV's DIS optical flow between two grey frames, in
pixels of the working size; it is measured on evenly spaced frame pairs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from envs.sources import Source
from envs.sources.synthetic import SyntheticSource
from ltmvo.config import DataConfig

__all__ = ["StrideChoice", "choose_stride", "image_motion", "training_motion"]

#: Frame pairs measured per stride (evenly spaced over the source).
PAIRS = 16
#: The largest stride tried.
MAX_STRIDE = 6
#: The synthetic training sequence whose motion is the reference (seed 0 of the training split).
REFERENCE_SEED, REFERENCE_LENGTH = 0, 200


@dataclass(frozen=True)
class StrideChoice:
    """The chosen stride and the motions that chose it.

    Attributes:
        stride: every ``stride``-th frame is streamed.
        reference_px: the training data's 10th percentile of image motion (pixels at the working size).
        input_px: per stride tried (1, 2, ...), the input's 90th percentile of image motion.
    """

    stride: int
    reference_px: float
    input_px: dict[int, float]

    def describe(self) -> str:
        """One line for stderr: the stride and why."""
        tried = ", ".join(f"{s}: {px:.1f}" for s, px in self.input_px.items())
        return (
            f"--stride not given: stride {self.stride} (image motion at the model's working size, px: "
            f"the input's 90th percentile per stride {tried}; the training frames' 10th percentile "
            f"{self.reference_px:.1f})"
        )


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


def image_motion(source: Source, stride: int, pairs: int = PAIRS) -> np.ndarray:
    """``[P]`` median optical-flow magnitudes (pixels) of up to ``pairs`` frame pairs ``(i, i + stride)``.

    Args:
        source: the frames, at the size the motion is measured at.
        stride: the frame gap of each pair.
        pairs: how many evenly spaced pairs to measure.

    Returns:
        one magnitude per pair; empty when the source has fewer than ``stride + 1`` frames.
    """
    if stride < 1:
        raise ValueError(f"stride: expected a positive integer, got {stride}")
    last = len(source) - 1 - stride
    if last < 0:
        return np.zeros(0)
    starts = np.unique(np.linspace(0, last, min(pairs, last + 1)).round().astype(int))
    flow = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    motions = []
    for start in starts:
        field = flow.calc(_grey(source.image(int(start))), _grey(source.image(int(start) + stride)), None)
        motions.append(float(np.median(np.linalg.norm(field, axis=2))))
    return np.asarray(motions)


def training_motion(data: DataConfig) -> float:
    """The 10th percentile of image motion (pixels at ``data``'s working size) of the synthetic
    training frames at ``data.stride``."""
    return _training_motion(data.height, data.width, data.stride)


@functools.lru_cache(maxsize=8)
def _training_motion(height: int, width: int, stride: int) -> float:
    source = SyntheticSource(REFERENCE_SEED, REFERENCE_LENGTH, height, width)
    return float(np.percentile(image_motion(source, stride), 10))


def choose_stride(source: Source, reference_px: float, max_stride: int = MAX_STRIDE) -> StrideChoice:
    """The largest stride (1 to ``max_stride``) whose 90th percentile of image motion in ``source``
    is at most ``reference_px``; 1 where even that exceeds it.

    Args:
        source: the input's frames at the model's working size.
        reference_px: the training data's small image motions (:func:`training_motion`).
        max_stride: the largest stride tried.
    """
    chosen, measured = 1, {}
    for stride in range(1, max_stride + 1):
        motions = image_motion(source, stride)
        if motions.size == 0:
            break
        measured[stride] = float(np.percentile(motions, 90))
        if measured[stride] > reference_px:
            break
        chosen = stride
    return StrideChoice(chosen, reference_px, measured)
