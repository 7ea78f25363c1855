"""Single-view depth metrics as the KITTI depth literature reports them.

The seven numbers of Eigen et al. (NIPS 2014) as computed by Monodepth2's ``evaluate_depth.py``,
which LTMVO's supplementary Table 11 and the methods it compares with follow:

- valid pixels: ``min_depth < gt < max_depth`` (gt 0 marks pixels with no lidar return), inside
  the optional Garg or Eigen crop;
- monocular predictions are rescaled per image by ``median(gt) / median(pred)`` over the valid
  pixels (or by one fixed factor, e.g. 5.4 for stereo-trained models), then clamped to
  ``[min_depth, max_depth]``;
- Abs Rel = mean(|gt - pred| / gt), Sq Rel = mean((gt - pred)^2 / gt),
  RMSE = sqrt(mean((gt - pred)^2)), log RMSE = sqrt(mean((log gt - log pred)^2)),
  a_k = fraction of pixels with max(gt / pred, pred / gt) < 1.25^k;
- over a set of images every metric is the plain mean of the per-image values (not pooled pixels).

Depths are camera z in metres (not ray length). Everything runs in float64 numpy; torch tensors
are accepted and detached.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from ltmvo.errors import DataError, ShapeError

__all__ = [
    "EIGEN_CROP",
    "GARG_CROP",
    "DepthEvaluation",
    "DepthMetrics",
    "crop_mask",
    "depth_metrics",
    "evaluate_depth",
    "resize_depth",
]

Crop = Literal["garg", "eigen"]

# (top, bottom, left, right) as fractions of the ground-truth height and width; the pixel bounds
# are int(fraction * size), rows top:bottom and columns left:right (end exclusive), as Monodepth2
# and Godard et al.'s monodepth compute them. On 375x1242 KITTI images the Garg crop keeps rows
# 153:371 and columns 44:1197.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
"""Garg et al. (ECCV 2016): drops the sky and the image borders where the lidar has no returns."""
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)
"""Eigen et al. (NIPS 2014), as monodepth's ``evaluate_kitti.py`` reproduces it ("found by trial
and error to reproduce Eigen NIPS14 results")."""

_CROPS = {"garg": GARG_CROP, "eigen": EIGEN_CROP}


@dataclass(frozen=True)
class DepthMetrics:
    """The standard depth metrics of one image, or their means over a set.

    Attributes:
        abs_rel: mean |gt - pred| / gt.
        sq_rel: mean (gt - pred)^2 / gt, in metres.
        rmse: root mean squared error, metres.
        rmse_log: root mean squared error of natural logs.
        a1: fraction of pixels with max(gt/pred, pred/gt) < 1.25.
        a2: the same below 1.25^2.
        a3: the same below 1.25^3.
        scale: the factor the prediction was multiplied by (median ratio, fixed scale or 1); over a
            set, the median of the per-image factors.
        n_pixels: valid pixels evaluated (summed over a set).
    """

    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    a1: float
    a2: float
    a3: float
    scale: float
    n_pixels: int

    def as_dict(self) -> dict[str, float]:
        """The fields as a plain dict (for metrics.json)."""
        return asdict(self)


@dataclass(frozen=True)
class DepthEvaluation:
    """Depth metrics over a set of images.

    Attributes:
        mean: per-image metrics averaged over the images (``mean.scale`` is the median scale).
        per_image: the metrics of every image, in input order.
        scale_std: std of the per-image scales divided by their median (Monodepth2 prints it as the
            spread of the median-scaling ratios); 0 for a fixed scale.
    """

    mean: DepthMetrics
    per_image: tuple[DepthMetrics, ...]
    scale_std: float

    def as_dict(self) -> dict[str, float]:
        """The mean metrics plus ``scale_std`` and ``n_images`` as a plain dict."""
        return {**self.mean.as_dict(), "scale_std": self.scale_std, "n_images": len(self.per_image)}


def _as_array(x: Any, name: str) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, without importing torch
        x = x.detach().cpu().numpy()
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise DataError(f"{name}: expected a numeric array, got {type(x).__name__}") from err
    return arr


def crop_mask(shape: tuple[int, int], crop: Crop | None) -> np.ndarray:
    """Boolean mask of the Garg or Eigen evaluation crop.

    Args:
        shape: (H, W) of the ground-truth depth map.
        crop: ``"garg"``, ``"eigen"`` or None (everything).

    Returns:
        [H, W] bool, True inside the crop.

    Example:
        >>> m = crop_mask((375, 1242), "garg")
        >>> rows, cols = np.nonzero(m)
        >>> int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())
        (153, 370, 44, 1196)
    """
    h, w = shape
    mask = np.zeros((h, w), dtype=bool)
    if crop is None:
        mask[:] = True
        return mask
    if crop not in _CROPS:
        raise DataError(f"crop: expected None, 'garg' or 'eigen', got {crop!r}")
    top, bottom, left, right = _CROPS[crop]
    # int() truncates like numpy's astype(np.int32) in the reference code
    mask[int(top * h) : int(bottom * h), int(left * w) : int(right * w)] = True
    return mask


def _check_options(median_scaling: bool, scale: float | None, min_depth: float, max_depth: float) -> None:
    if scale is not None:
        if median_scaling:
            raise DataError(
                "scale: a fixed scale and median_scaling=True exclude each other "
                "(median scaling would undo the fixed factor); pass median_scaling=False"
            )
        if not np.isfinite(scale) or scale <= 0:
            raise DataError(f"scale: expected a positive finite factor, got {scale}")
    if not 0 < min_depth < max_depth:
        raise DataError(f"min_depth, max_depth: expected 0 < min_depth < max_depth, got {min_depth}, {max_depth}")


def _metrics(
    gt: Any,
    pred: Any,
    *,
    median_scaling: bool,
    scale: float | None,
    min_depth: float,
    max_depth: float,
    crop: Crop | None,
    where: str,
) -> DepthMetrics:
    gt_arr = _as_array(gt, f"{where}gt")
    pred_arr = _as_array(pred, f"{where}pred")
    if gt_arr.ndim != 2:
        raise ShapeError(f"{where}gt: expected shape [H, W], got {list(gt_arr.shape)}")
    if pred_arr.shape != gt_arr.shape:
        raise ShapeError(
            f"{where}pred: expected the shape of gt {list(gt_arr.shape)}, got {list(pred_arr.shape)} "
            "(resize the prediction first, e.g. with resize_depth)"
        )
    # NaN compares False, so NaN ground truth counts as invalid like 0
    valid = (gt_arr > min_depth) & (gt_arr < max_depth) & crop_mask(gt_arr.shape, crop)
    n = int(valid.sum())
    if n == 0:
        raise DataError(f"{where}gt: no valid pixel in ({min_depth}, {max_depth}) m inside crop {crop!r}")
    g = gt_arr[valid]
    p = pred_arr[valid]
    if not np.all(np.isfinite(p)):
        raise DataError(f"{where}pred: NaN or inf at {int((~np.isfinite(p)).sum())} valid pixels")

    if scale is not None:
        factor = float(scale)
    elif median_scaling:
        med = float(np.median(p))
        if med <= 0:
            raise DataError(f"{where}pred: median depth over the valid pixels is {med}, not positive")
        factor = float(np.median(g)) / med
    else:
        factor = 1.0
    p = np.clip(p * factor, min_depth, max_depth)

    ratio = np.maximum(g / p, p / g)
    diff = g - p
    return DepthMetrics(
        abs_rel=float(np.mean(np.abs(diff) / g)),
        sq_rel=float(np.mean(diff**2 / g)),
        rmse=float(np.sqrt(np.mean(diff**2))),
        rmse_log=float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        a1=float(np.mean(ratio < 1.25)),
        a2=float(np.mean(ratio < 1.25**2)),
        a3=float(np.mean(ratio < 1.25**3)),
        scale=factor,
        n_pixels=n,
    )


def depth_metrics(
    gt: Any,
    pred: Any,
    *,
    median_scaling: bool = True,
    scale: float | None = None,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    crop: Crop | None = None,
) -> DepthMetrics:
    """Depth metrics of one predicted depth map against its ground truth.

    Args:
        gt: [H, W] ground-truth depth in metres; 0 (or anything outside (min_depth, max_depth),
            or NaN) marks pixels without ground truth.
        pred: [H, W] predicted depth, same shape as ``gt``.
        median_scaling: rescale ``pred`` by median(gt) / median(pred) over the valid pixels
            (monocular predictions are only defined up to scale).
        scale: a fixed factor instead (e.g. 5.4 for stereo-trained Monodepth2 models); requires
            ``median_scaling=False``.
        min_depth: valid ground truth lies strictly above; predictions are clamped to it.
        max_depth: valid ground truth lies strictly below; predictions are clamped to it.
        crop: ``"garg"`` (what KITTI Eigen-split tables use, Monodepth2's ``--eval_split eigen``),
            ``"eigen"`` or None.

    Returns:
        The metrics, with the scale that was applied.

    Raises:
        ShapeError: ``gt`` is not 2-D or ``pred`` has another shape.
        DataError: no valid pixel, NaN/inf predictions at valid pixels, a non-positive median
            prediction, or inconsistent options.

    Example:
        >>> gt = np.full((4, 5), 10.0)
        >>> depth_metrics(gt, gt / 3).abs_rel, depth_metrics(gt, gt / 3).scale
        (0.0, 3.0)
    """
    _check_options(median_scaling, scale, min_depth, max_depth)
    return _metrics(
        gt,
        pred,
        median_scaling=median_scaling,
        scale=scale,
        min_depth=min_depth,
        max_depth=max_depth,
        crop=crop,
        where="",
    )


def evaluate_depth(
    gts: Sequence[Any] | np.ndarray,
    preds: Sequence[Any] | np.ndarray,
    *,
    median_scaling: bool = True,
    scale: float | None = None,
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    crop: Crop | None = None,
) -> DepthEvaluation:
    """Depth metrics over a set of images: per-image metrics (and scales), then their means.

    Args:
        gts: N ground-truth maps, each [H_i, W_i] (a list, or an [N, H, W] array).
        preds: N predictions, each the shape of its ground truth.
        median_scaling, scale, min_depth, max_depth, crop: as in :func:`depth_metrics`, applied
            to every image (median scaling is per image, as Monodepth2 does).

    Returns:
        The mean metrics, the per-image metrics and the spread of the scales.

    Raises:
        DataError: the two sets differ in length, are empty, or an image fails as in
            :func:`depth_metrics` (the message names its 0-based index).
    """
    _check_options(median_scaling, scale, min_depth, max_depth)
    if len(gts) != len(preds):
        raise DataError(f"gts, preds: {len(gts)} ground-truth maps but {len(preds)} predictions")
    if len(gts) == 0:
        raise DataError("gts: no images to evaluate")
    per_image = tuple(
        _metrics(
            g,
            p,
            median_scaling=median_scaling,
            scale=scale,
            min_depth=min_depth,
            max_depth=max_depth,
            crop=crop,
            where=f"image {i}: ",
        )
        for i, (g, p) in enumerate(zip(gts, preds))
    )
    scales = np.array([m.scale for m in per_image])
    med = float(np.median(scales))
    fields = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
    mean = DepthMetrics(
        **{f: float(np.mean([getattr(m, f) for m in per_image])) for f in fields},
        scale=med,
        n_pixels=sum(m.n_pixels for m in per_image),
    )
    return DepthEvaluation(mean=mean, per_image=per_image, scale_std=float(np.std(scales / med)))


def resize_depth(depth: Any, shape: tuple[int, int]) -> np.ndarray:
    """Resize a predicted depth map to the ground-truth resolution, interpolating inverse depth.

    Monodepth2 resizes the network's disparity bilinearly (OpenCV, half-pixel centres) and
    inverts it; interpolating 1/depth keeps far structures from smearing into near ones.

    Args:
        depth: [h, w] positive depth.
        shape: (H, W) of the ground truth.

    Returns:
        [H, W] float64 depth.

    Example:
        >>> resize_depth(np.full((2, 3), 4.0), (4, 6)).shape
        (4, 6)
    """
    import cv2  # only this helper needs OpenCV

    d = _as_array(depth, "depth")
    if d.ndim != 2:
        raise ShapeError(f"depth: expected shape [h, w], got {list(d.shape)}")
    if not np.all(d > 0) or not np.all(np.isfinite(d)):
        raise DataError("depth: expected positive finite depths to invert")
    h, w = int(shape[0]), int(shape[1])
    if h <= 0 or w <= 0:
        raise DataError(f"shape: expected a positive (H, W), got {tuple(shape)}")
    disp = cv2.resize(1.0 / d, (w, h), interpolation=cv2.INTER_LINEAR)
    return 1.0 / disp
