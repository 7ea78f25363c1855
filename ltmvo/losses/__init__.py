"""Self-supervised losses: photometric (SSIM, rho, min reprojection with auto-masking), edge-aware
smoothness and the two-layer cycle consistency. Functions on plain tensors (torch + kornia only)."""

from ltmvo.losses import cycle, photometric, smoothness

__all__ = ["cycle", "photometric", "smoothness"]
