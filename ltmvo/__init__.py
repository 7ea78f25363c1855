"""ltmvo: components for self-supervised monocular visual odometry with long-term modelling.

Re-implements Zou et al., ECCV 2020, "Learning Monocular Visual Odometry via Self-Supervised
Long-Term Modeling". Conventions (shared by every module):

- images are float tensors in [0, 1], shape [B, 3, H, W];
- ``T_a_b`` / T_{a->b} maps points in camera a to camera b: X_b = T_{a->b} X_a;
- trajectories are camera-to-world poses P_t, with P_t = P_{t-1} T_{t-1->t}^{-1};
- a 6-vector pose is (rx, ry, rz, tx, ty, tz): axis-angle then translation.
"""

from ltmvo.errors import LtmvoError, ShapeError

__all__ = ["LtmvoError", "ShapeError"]
__version__ = "0.1.0"
