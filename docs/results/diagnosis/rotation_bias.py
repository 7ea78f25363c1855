"""Per-axis fit of the relative rotations and translations of an estimate against the ground truth.

An experiment script behind RESULTS.md: ``python docs/results/diagnosis/rotation_bias.py GT.txt EST.txt``
(KITTI-format trajectory files, as a recipe writes them). Prints, per axis, the correlation of the
per-frame rotation-vector components and their least-squares gain, and the mean of each.
"""

import sys

import numpy as np
from scipy.spatial.transform import Rotation

gt = np.loadtxt(sys.argv[1]).reshape(-1, 3, 4)
est = np.loadtxt(sys.argv[2]).reshape(-1, 3, 4)


def full(P):
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3] = P
    return T


G, E = full(gt), full(est)
rg = [np.linalg.inv(G[i + 1]) @ G[i] for i in range(len(G) - 1)]
re = [np.linalg.inv(E[i + 1]) @ E[i] for i in range(len(E) - 1)]
vg = np.array([Rotation.from_matrix(x[:3, :3]).as_rotvec() for x in rg])
ve = np.array([Rotation.from_matrix(x[:3, :3]).as_rotvec() for x in re])
for k, n in enumerate("xyz"):
    corr, gain = np.corrcoef(vg[:, k], ve[:, k])[0, 1], np.polyfit(vg[:, k], ve[:, k], 1)[0]
    print(f"rot {n}: corr {corr:.3f} gain {gain:.3f} mean gt {vg[:, k].mean():.5f} est {ve[:, k].mean():.5f}")
tg = np.array([x[:3, 3] for x in rg])
te = np.array([x[:3, 3] for x in re])
for k, n in enumerate("xyz"):
    corr = np.corrcoef(tg[:, k], te[:, k])[0, 1]
    print(f"trans {n}: corr {corr:.3f} mean gt {tg[:, k].mean():.4f} est {te[:, k].mean():.4f}")
