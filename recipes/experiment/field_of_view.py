"""The input camera's field of view against the training frames': a warning where they differ.

The pose net reads image motion, and the same camera motion moves the image by an amount that
scales with the focal length: a narrower or wider lens than the training camera's shows the model
motions it has not learnt. The synthetic scenes are rendered with KITTI-like intrinsics
(:func:`envs.sources.synthetic.kitti_like_intrinsics`: about 82 x 29 degrees); frames are resized
to the working size without cropping, so the field of view is the input's own.
"""

from __future__ import annotations

import math

import numpy as np

from envs.sources.synthetic import kitti_like_intrinsics

__all__ = ["FOV_TOLERANCE", "field_of_view_deg", "field_of_view_warning"]

#: The relative difference of either angle beyond which predict warns.
FOV_TOLERANCE = 0.2


def field_of_view_deg(K: np.ndarray, size: tuple[int, int]) -> tuple[float, float]:
    """``(horizontal, vertical)`` field of view in degrees of a ``size = (H, W)`` image with ``K``.

    Example:
        >>> [round(a, 1) for a in field_of_view_deg(kitti_like_intrinsics(64, 128), (64, 128))]
        [81.5, 29.2]
    """
    height, width = size
    return (
        math.degrees(2.0 * math.atan(0.5 * width / float(K[0, 0]))),
        math.degrees(2.0 * math.atan(0.5 * height / float(K[1, 1]))),
    )


def field_of_view_warning(K: np.ndarray, size: tuple[int, int], *, trained_on_synthetic: bool) -> str | None:
    """A line for stderr where the input's field of view differs from the synthetic training
    camera's by more than :data:`FOV_TOLERANCE` in either direction; None where it does not (or the
    model was trained on other frames, whose camera is not known here)."""
    if not trained_on_synthetic:
        return None
    theirs = field_of_view_deg(K, size)
    ours = field_of_view_deg(kitti_like_intrinsics(*size), size)
    if all(abs(a / b - 1.0) <= FOV_TOLERANCE for a, b in zip(theirs, ours, strict=True)):
        return None
    return (
        f"the input's field of view ({theirs[0]:.0f} x {theirs[1]:.0f} degrees, from its K) differs from the "
        f"training camera's ({ours[0]:.0f} x {ours[1]:.0f}): its image motion is not the one the model learnt; "
        "--adapt trains the model on this camera first"
    )
