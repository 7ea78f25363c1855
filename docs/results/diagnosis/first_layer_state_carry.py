"""The first layer's motion correlation with its state reset every K frames, from never to every window.

An experiment script behind RESULTS.md:
``PYTHONPATH=. python docs/results/diagnosis/first_layer_state_carry.py CKPT [TEST_INDEX]``.
"""

import sys

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from envs.sources import synthetic_split
from ltmvo.training.checkpoints import load_model

torch.set_num_threads(1)
model, cfg = load_model(sys.argv[1])
model.eval()
stride, n = cfg.data.stride, cfg.data.snippet_length
src = synthetic_split().test[int(sys.argv[2]) if len(sys.argv) > 2 else 0].source(cfg.data.height, cfg.data.width)
P = src.poses
T = (len(P) - 1) // stride
imgs = [torch.from_numpy(src.image(stride * i)).permute(2, 0, 1).float()[None] / 255 for i in range(T + 1)]


def corr(vecs):
    g = [np.linalg.inv(P[stride * (i + 1)]) @ P[stride * i] for i in range(len(vecs))]
    ya = [np.linalg.norm(Rotation.from_matrix(x[:3, :3]).as_rotvec()) for x in g]
    ye = [np.linalg.norm(v[:3]) for v in vecs]
    ta = [np.linalg.norm(x[:3, 3]) for x in g]
    te = [np.linalg.norm(v[3:]) for v in vecs]
    return round(np.corrcoef(ya, ye)[0, 1], 3), round(np.corrcoef(ta, te)[0, 1], 3)


pn = model.pose_net
with torch.inference_mode():
    feats = [pn.encoder(imgs[i], imgs[i + 1]) for i in range(T)]
    for reset in (n - 1, 24, 48, 96, 10**9):
        vecs, state = [], None
        for i, f in enumerate(feats):
            if i % reset == 0:
                state = None
            v, state = pn.first.step(f, state)
            vecs.append(v[0].numpy() / 0.01)
        print(f"layer 1, state reset every {reset} frames: rot/trans corr", corr(vecs), flush=True)
