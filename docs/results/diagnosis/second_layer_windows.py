"""First- and second-layer motion correlation over 7-frame windows from a zero state, and streamed.

An experiment script behind RESULTS.md:
``PYTHONPATH=. python docs/results/diagnosis/second_layer_windows.py CKPT [TEST_INDEX]``
(TEST_INDEX 0: synthetic sequence 09, 1: 10). Correlations are of per-frame rotation angles and
translation norms with the ground truth's. Last, the first layer alone over the whole sequence
with its state reset every K frames, from every window to never.
"""

import sys

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from envs.sources import synthetic_split
from ltmvo.agent import StreamingVO
from ltmvo.geometry import se3
from ltmvo.training.checkpoints import load_model

torch.set_num_threads(1)
model, cfg = load_model(sys.argv[1])
model.eval()
stride, n = cfg.data.stride, cfg.data.snippet_length
src = synthetic_split().test[int(sys.argv[2]) if len(sys.argv) > 2 else 0].source(cfg.data.height, cfg.data.width)
P = src.poses
T = (len(P) - 1) // stride
imgs = [torch.from_numpy(src.image(stride * i)).permute(2, 0, 1).float() / 255 for i in range(T + 1)]


def corr(mats):
    g = [np.linalg.inv(P[stride * (i + 1)]) @ P[stride * i] for i in range(len(mats))]
    ya = [np.linalg.norm(Rotation.from_matrix(x[:3, :3]).as_rotvec()) for x in g]
    ye = [np.linalg.norm(Rotation.from_matrix(x[:3, :3]).as_rotvec()) for x in mats]
    ta = [np.linalg.norm(x[:3, 3]) for x in g]
    te = [np.linalg.norm(x[:3, 3]) for x in mats]
    return round(float(np.corrcoef(ya, ye)[0, 1]), 3), round(float(np.corrcoef(ta, te)[0, 1]), 3)


rel1, rel2 = [], []
with torch.inference_mode():
    for s in range(0, T - n + 2, n - 1):
        x = torch.stack(imgs[s : s + n])[None]
        out = model(x).poses
        r = out["rel"][0].double().numpy()
        a = out["abs"][0].double().numpy()
        rel1 += list(r)
        prev = np.eye(4)
        for j in range(n - 1):
            rel2.append(a[j] @ np.linalg.inv(prev))
            prev = a[j]
print("windows from zero state: layer 1 rel", corr(rel1), " layer 2 (abs -> rel)", corr(rel2), flush=True)
agent = StreamingVO.from_model_and_config(model, cfg)
traj = agent.run(torch.stack(imgs))
print("streaming agent:", corr([np.asarray(t) for t in traj]), flush=True)

pose_net = model.pose_net
with torch.inference_mode():
    feats = [pose_net.encoder(imgs[i][None], imgs[i + 1][None]) for i in range(T)]
    for reset in (n - 1, 24, 48, 96, None):
        mats, state = [], None
        for i, feat in enumerate(feats):
            if reset is not None and i % reset == 0:
                state = None
            vec, state = pose_net.first.step(feat, state)
            mats.append(se3.from_vec(vec)[0].double().numpy())
        when = "never" if reset is None else f"every {reset} frames"
        print(f"layer 1, state reset {when}:", corr(mats), flush=True)
