"""Where a checkpoint's depth net sits in its range: the sigmoid disparity and the depth it maps to.

An experiment script behind RESULTS.md:
``PYTHONPATH=. python tools/depth_saturation.py CKPT [CKPT ...]`` (ltmvo ``.pt`` or
Lightning ``.ckpt``). For every 100th frame of synthetic test sequence 09 (every ``stride``-th
frame, as the recipes take it) it prints the quantiles of the sigmoid output and of the depth of
``disp_to_depth`` with the checkpoint's ``min_depth``/``max_depth``, and the fraction of pixels
whose sigmoid is above 0.999, where its gradient has all but vanished (sigma' < 1e-3).
"""

import sys

import numpy as np
import torch

from envs.sources import synthetic_split
from ltmvo.checkpoints import load_model
from ltmvo.nn.depth_net import disp_to_depth

torch.set_num_threads(1)
for path in sys.argv[1:]:
    model, config = load_model(path)
    source = synthetic_split().test[0].source(config.data.height, config.data.width)
    sigmoids, depths = [], []
    with torch.inference_mode():
        for index in range(0, len(source), 100 * config.data.stride):
            image = torch.from_numpy(source.image(index)).permute(2, 0, 1).float().div(255.0)[None, None]
            disps, _ = model.depth(image)
            sigmoid = disps[0][0, 0, 0]
            sigmoids.append(sigmoid.numpy().ravel())
            depths.append(disp_to_depth(sigmoid, config.loss.min_depth, config.loss.max_depth)[1].numpy().ravel())
    s, d = np.concatenate(sigmoids), np.concatenate(depths)
    q = (1, 50, 99)
    print(
        f"{path}: min_depth {config.loss.min_depth:g}; sigmoid p1/p50/p99 "
        + "/".join(f"{v:.4f}" for v in np.percentile(s, q))
        + "; depth p1/p50/p99 "
        + "/".join(f"{v:.4g}" for v in np.percentile(d, q))
        + f"; saturated (sigmoid > 0.999) {np.mean(s > 0.999):.3f}"
    )
