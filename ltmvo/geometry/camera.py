"""Pinhole camera: intrinsics scaling, back-projection, projection and depth-based inverse warping.

Conventions (shared by all of ltmvo):

- K is a 3x3 intrinsic matrix in pixels of the image it belongs to.
- Pixel (u, v): u is the column, v the row, pixel centres at integers; (0, 0) is the centre of the
  top-left pixel. ``grid_sample(..., align_corners=True)`` with normalisation by (W - 1), (H - 1)
  is the sampling convention that matches.
- Depth is the camera z coordinate (not the ray length).
- T_{a->b} maps points in camera a to camera b: X_b = T_{a->b} X_a. Synthesising the target t from a
  source s samples I_s at proj(K T_{t->s} D_t K^-1 p_t) (the paper's eq. (1), inverse-warp form).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.depth import depth_to_3d

from ltmvo.errors import ShapeError, check_shape

__all__ = ["backproject", "inverse_warp", "pixel_grid", "project", "reproject", "sample", "scale_intrinsics"]

# Points with camera z at or below this (in depth units) count as behind the camera; small enough
# for scale-free monocular depth, large enough that f x / z stays far from float32 overflow.
DEFAULT_MIN_Z = 1e-6
# How far (in pixels) outside the outermost pixel centres a projection still counts as inside.
_INSIDE_TOLERANCE_PX = 1e-3


def scale_intrinsics(
    K: torch.Tensor, sx: float | torch.Tensor, sy: float | torch.Tensor, *, align_corners: bool = False
) -> torch.Tensor:
    """Intrinsics of the same camera after resizing its image by (sx, sy).

    With ``align_corners=False`` (how ``cv2.resize`` and ``F.interpolate`` resize by default: pixel
    *areas* map onto each other, sx = W_new / W_old) a pixel centre u becomes sx (u + 1/2) - 1/2, so
    fx' = sx fx, cx' = sx (cx + 1/2) - 1/2. With ``align_corners=True`` (corner pixel centres map
    onto each other, sx = (W_new - 1) / (W_old - 1)) the rows are scaled: fx' = sx fx, cx' = sx cx.

    Args:
        K: ``[..., 3, 3]`` intrinsics in pixels of the original image.
        sx: horizontal scale, a float or a tensor broadcastable to ``K.shape[:-2]``.
        sy: vertical scale, like ``sx``.
        align_corners: which resize convention the image was resized with (see above).

    Returns:
        ``[..., 3, 3]`` intrinsics in pixels of the resized image.

    Example:
        >>> K = torch.tensor([[100.0, 0.0, 63.5], [0.0, 100.0, 31.5], [0.0, 0.0, 1.0]])
        >>> scale_intrinsics(K, 0.5, 0.5)  # 128x64 -> 64x32: the centre stays the centre
        tensor([[50.0000,  0.0000, 31.5000],
                [ 0.0000, 50.0000, 15.5000],
                [ 0.0000,  0.0000,  1.0000]])
    """
    check_shape(K, ["*", 3, 3], "K")
    sx_t = torch.as_tensor(sx, dtype=K.dtype, device=K.device)
    sy_t = torch.as_tensor(sy, dtype=K.dtype, device=K.device)
    if (sx_t <= 0).any() or (sy_t <= 0).any():
        raise ValueError(f"sx, sy: scales must be positive, got {sx!r}, {sy!r}")
    sx_t, sy_t = torch.broadcast_tensors(sx_t, sy_t)
    zero, one = torch.zeros_like(sx_t), torch.ones_like(sx_t)
    # K' = A K, A the affine map from old to new pixel coordinates.
    ox, oy = (zero, zero) if align_corners else (0.5 * (sx_t - 1.0), 0.5 * (sy_t - 1.0))
    A = torch.stack(
        [torch.stack([sx_t, zero, ox], -1), torch.stack([zero, sy_t, oy], -1), torch.stack([zero, zero, one], -1)],
        dim=-2,
    )
    return A @ K


def pixel_grid(
    height: int, width: int, *, device: torch.device | str | None = None, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """The pixel-centre coordinates (u, v) of an image.

    Args:
        height: H.
        width: W.
        device: device of the result.
        dtype: dtype of the result (default: torch's default float dtype).

    Returns:
        ``[1, H, W, 2]`` with ``grid[0, v, u] == (u, v)``.

    Example:
        >>> pixel_grid(2, 3)[0, 1, 2]
        tensor([2., 1.])
    """
    dtype = torch.get_default_dtype() if dtype is None else dtype
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v], dim=-1).unsqueeze(0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame 3-D point of every pixel: X = D(p) K^-1 [u, v, 1]^T.

    Args:
        depth: ``[B, 1, H, W]`` camera z of each pixel.
        K: ``[B, 3, 3]`` intrinsics in pixels of this image.

    Returns:
        ``[B, 3, H, W]`` points (x, y, z) in camera coordinates.

    Example:
        >>> K = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 10.0, 1.0], [0.0, 0.0, 1.0]]])
        >>> backproject(torch.full((1, 1, 3, 5), 2.0), K)[0, :, 1, 2]  # the principal point
        tensor([0., 0., 2.])
    """
    check_shape(depth, ["B", 1, "H", "W"], "depth")
    check_shape(K, ["B", 3, 3], "K")
    _check_batch(K, depth, "K", "depth")
    return depth_to_3d(depth, K.expand(depth.shape[0], 3, 3))


def project(
    points: torch.Tensor, K: torch.Tensor, *, min_z: float = DEFAULT_MIN_Z
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole projection of a map of camera-frame points: p = K X / z.

    The divisor is max(z, min_z), so points at or behind the camera give finite (meaningless)
    pixels and finite gradients; callers tell them apart with the returned z.

    Args:
        points: ``[B, 3, H, W]`` camera-frame points.
        K: ``[B, 3, 3]`` intrinsics in pixels.
        min_z: floor of the divisor.

    Returns:
        ``(pixels, z)``: ``[B, H, W, 2]`` pixel coordinates (u, v) and ``[B, 1, H, W]`` the depth of
        each point in this camera.

    Example:
        >>> K = torch.tensor([[[10.0, 0.0, 2.0], [0.0, 10.0, 1.0], [0.0, 0.0, 1.0]]])
        >>> pix, z = project(torch.tensor([1.0, 0.0, 5.0]).view(1, 3, 1, 1), K)
        >>> pix[0, 0, 0]
        tensor([4., 1.])
    """
    check_shape(points, ["B", 3, "H", "W"], "points")
    check_shape(K, ["B", 3, 3], "K")
    _check_batch(K, points, "K", "points")
    b, _, h, w = points.shape
    camera = K.expand(b, 3, 3) @ points.reshape(b, 3, h * w)  # [B, 3, HW]
    z = points[:, 2:3]
    # A clamp (not z + eps) leaves valid points exact and gives a zero gradient below the floor.
    divisor = camera[:, 2:3].clamp(min=min_z)
    pixels = (camera[:, :2] / divisor).transpose(1, 2).reshape(b, h, w, 2)
    return pixels, z


def inverse_warp(
    source: torch.Tensor,
    depth_target: torch.Tensor,
    T_target_to_source: torch.Tensor,
    K: torch.Tensor,
    *,
    min_z: float = DEFAULT_MIN_Z,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthesise the target view from a source image, the target's depth and the relative pose.

    Each target pixel p_t is back-projected with its depth, moved into the source camera and
    projected: p_s = proj(K T_{t->s} D_t(p_t) K^-1 p_t); the source is sampled there bilinearly
    (``grid_sample``, ``align_corners=True``, ``padding_mode="border"``, as Monodepth2 intended).

    Args:
        source: ``[B, C, H, W]`` source image I_s.
        depth_target: ``[B, 1, H, W]`` depth D_t of the target view (positive).
        T_target_to_source: ``[B, 4, 4]`` T_{t->s}, mapping target-camera points to the source camera.
        K: ``[B, 3, 3]`` intrinsics in pixels of these images (shared by both views).
        min_z: points whose source-camera depth is at most this are behind the camera.

    Returns:
        ``(warped, valid)``: ``[B, C, H, W]`` the source resampled into the target view, and
        ``[B, 1, H, W]`` bool, true where p_s lies inside the image (0 <= u <= W-1,
        0 <= v <= H-1, up to 1e-3 px) and in front of the source camera. Where ``valid`` is false the warped
        values are finite but meaningless (border pixels).

    Example:
        >>> K = torch.tensor([[[10.0, 0.0, 3.5], [0.0, 10.0, 2.5], [0.0, 0.0, 1.0]]])
        >>> img = torch.rand(1, 3, 6, 8)
        >>> warped, valid = inverse_warp(img, torch.ones(1, 1, 6, 8), torch.eye(4)[None], K)
        >>> bool(torch.allclose(warped, img, atol=1e-5)), bool(valid.all())
        (True, True)
    """
    check_shape(source, ["B", "C", "H", "W"], "source")
    check_shape(depth_target, ["B", 1, "H", "W"], "depth_target")
    check_shape(T_target_to_source, ["B", 4, 4], "T_target_to_source")
    check_shape(K, ["B", 3, 3], "K")
    if source.shape[-2:] != depth_target.shape[-2:]:
        raise ShapeError(
            f"depth_target: expected the image size of source {list(source.shape[-2:])}, "
            f"got {list(depth_target.shape[-2:])}"
        )
    _check_batch(depth_target, source, "depth_target", "source")
    _check_batch(T_target_to_source, source, "T_target_to_source", "source")
    _check_batch(K, source, "K", "source")
    b, _, h, w = source.shape
    pixels, z = reproject(depth_target.expand(b, 1, h, w), T_target_to_source, K, min_z=min_z)
    u, v = pixels[..., 0], pixels[..., 1]
    # The slack absorbs round-off of K K^-1, so that border pixels of an identity warp stay valid.
    tol = _INSIDE_TOLERANCE_PX
    inside = (u >= -tol) & (u <= w - 1 + tol) & (v >= -tol) & (v <= h - 1 + tol)
    valid = inside.unsqueeze(1) & (z > min_z)
    return sample(source, pixels), valid


def reproject(
    depth_target: torch.Tensor, T_target_to_source: torch.Tensor, K: torch.Tensor, *, min_z: float = DEFAULT_MIN_Z
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each target pixel lands in the source image: p_s = proj(K T_{t->s} D_t(p_t) K^-1 p_t).

    The maths of :func:`backproject`, a rigid transform and :func:`project`, with the matrices
    folded: X_s = D_t (K R K^-1) p_t + K t, one 3x3 product, a scale and a shift per pixel. Written
    by hand since the three kornia calls cost several times more where a loss warps every target
    at every scale.

    Args:
        depth_target: ``[B, 1, H, W]`` depth D_t of the target view (positive).
        T_target_to_source: ``[B, 4, 4]`` T_{t->s} (batch 1 broadcasts).
        K: ``[B, 3, 3]`` intrinsics in pixels (batch 1 broadcasts).
        min_z: floor of the divisor, as in :func:`project`.

    Returns:
        ``(pixels, z)``: ``[B, H, W, 2]`` source-image coordinates (u, v) and ``[B, 1, H, W]`` the
        depth of each point in the source camera.
    """
    check_shape(depth_target, ["B", 1, "H", "W"], "depth_target")
    check_shape(T_target_to_source, ["B", 4, 4], "T_target_to_source")
    check_shape(K, ["B", 3, 3], "K")
    b, _, h, w = depth_target.shape
    # Geometry runs in the depth's dtype (so float64 intrinsics may serve float32 images).
    K = K.to(depth_target.dtype)
    T = T_target_to_source.to(depth_target.dtype)
    rotate = K @ T[:, :3, :3] @ torch.linalg.inv(K)  # [B, 3, 3]
    shift = K @ T[:, :3, 3:]  # [B, 3, 1]
    grid = pixel_grid(h, w, device=depth_target.device, dtype=depth_target.dtype).view(h * w, 2)
    homogeneous = torch.cat([grid, torch.ones_like(grid[:, :1])], dim=1).T  # [3, HW]
    # points as columns, [B, 3, HW]: twice as fast as rows here, the transpose to [B, H, W, 2] included
    camera = depth_target.view(b, 1, h * w) * (rotate @ homogeneous) + shift
    z = camera[:, 2:3]
    # A clamp (not z + eps) leaves valid points exact and gives a zero gradient below the floor.
    pixels = (camera[:, :2] / z.clamp(min=min_z)).transpose(1, 2).reshape(b, h, w, 2)
    return pixels, z.view(b, 1, h, w)


def sample(source: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``source`` at pixel coordinates (the convention of this module).

    Args:
        source: ``[B, C, H, W]`` image.
        pixels: ``[B, h, w, 2]`` coordinates (u, v) in ``source``'s pixels.

    Returns:
        ``[B, C, h, w]``; outside the image, the border pixel (``padding_mode="border"``).
    """
    h, w = source.shape[-2:]
    # (W-1), (H-1) normalisation is the align_corners=True convention; a 1-pixel axis maps to 0.
    scale = pixels.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    grid = (pixels * scale - 1.0).to(source.dtype)
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=True)


def _check_batch(tensor: torch.Tensor, reference: torch.Tensor, name: str, reference_name: str) -> None:
    """``tensor``'s batch size must be 1 (broadcast) or ``reference``'s."""
    if tensor.shape[0] not in (1, reference.shape[0]):
        raise ShapeError(
            f"{name}: batch size {tensor.shape[0]} does not match {reference_name}'s {reference.shape[0]} (or 1)"
        )
