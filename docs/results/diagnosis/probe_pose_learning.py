"""Pose-learning probe behind RESULTS.md's "Diagnosis" tables (an experiment script, not library code).

A plain training loop over ltmvo's networks, ``full_objective`` and ``SnippetDataset`` at the tiny
preset. It prints, every ``--eval-every`` steps, the Pearson correlation of the first layer's
per-frame yaw and translation norm with the ground truth's (``yaw_corr``, ``tmag_corr``) over 7-frame
snippets of test sequence 09 (or training sequence 0 with ``--eval-train 1``).

    --mode sup|ss        regress the true 6-vectors (each normalised by its spread) | self-supervised
    --stride 3           every third frame
    --head-init 1        He init of the pair net's head convs (recurrent: of every pose-net conv)
    --head-init 3        unit-variance (LSUV-style) init of every pose-net layer on one batch
    --bn 1               batch norm after each FlowNet-S conv
    --sanity 1           a plain 5-layer CNN with batch norm as the pair pose net
    --first nolstm       recurrent nets: the first layer without its ConvLSTM cell (reduce -> head)
    --first stateless    recurrent nets: the cell from a zero state at every frame (no recurrence)
    --first-skip 0|1     ModelConfig.first_layer_skip (default: the tiny preset's, on)
    --pose-init FILE     PEnc from a FlowNet-S checkpoint (recipes/pretrain_pose_encoder.py)

The "default init" rows of RESULTS.md ran before ``flownet_init_`` became part of the pose nets;
with the current code every pose-net conv already starts from FlowNet's init. Run from the
repository root, e.g. ``PYTHONPATH=. python docs/results/diagnosis/probe_pose_learning.py --mode ss
--stride 3 --head-init 1 --lr 5e-4 --steps 600 --eval-every 150``.
"""

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch
from scipy.spatial.transform import Rotation

import ltmvo.nn.pose_net as pn
import ltmvo.nn.recurrent_layers as rl
from envs.snippets import SnippetDataset
from envs.sources import synthetic_split
from ltmvo.config import experiment_preset
from ltmvo.geometry import se3
from ltmvo.losses.objectives import full_objective
from ltmvo.nn.vo_model import VOModel

p = argparse.ArgumentParser()
p.add_argument("--steps", type=int, default=300)
p.add_argument("--variant", default="baseline")
p.add_argument("--lr", type=float, default=2e-4)
p.add_argument("--batch", type=int, default=2)
p.add_argument("--mode", default="ss")
p.add_argument("--automask", type=int, default=0)
p.add_argument("--height", type=int, default=64)
p.add_argument("--width", type=int, default=128)
p.add_argument("--net-width", type=float, default=None)
p.add_argument("--pose-scale", type=float, default=0.01)
p.add_argument("--augment", type=int, default=1)
p.add_argument("--threads", type=int, default=1)
p.add_argument("--eval-every", type=int, default=100)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--min-depth", type=float, default=None)
p.add_argument("--scales", type=int, default=None)
p.add_argument("--norm", default=None)
p.add_argument("--bn", type=int, default=0)
p.add_argument("--eval-train", type=int, default=0)
p.add_argument("--head-init", type=int, default=0)
p.add_argument("--stride", type=int, default=1)
p.add_argument("--sanity", type=int, default=0)
p.add_argument("--automask-from", type=int, default=0)
p.add_argument("--first", default="lstm")  # recurrent nets' first layer: lstm | nolstm | stateless
p.add_argument("--first-skip", type=int, default=None)  # ModelConfig.first_layer_skip (default: the preset's)
p.add_argument("--pose-init", default=None)  # a FlowNet-S checkpoint for PEnc (recipes/pretrain_pose_encoder.py)
a = p.parse_args()
torch.set_num_threads(a.threads)
torch.manual_seed(a.seed)
rl.POSE_SCALE = a.pose_scale
pn.POSE_SCALE = a.pose_scale
cfg = experiment_preset(a.variant, "tiny")
if a.net_width:
    cfg = replace(cfg, model=replace(cfg.model, width=a.net_width))
if a.first_skip is not None:
    cfg = replace(cfg, model=replace(cfg.model, first_layer_skip=bool(a.first_skip)))
loss = replace(cfg.loss, automask=bool(a.automask))
if a.min_depth:
    loss = replace(loss, min_depth=a.min_depth)
if a.scales:
    loss = replace(loss, scales=a.scales)
if a.norm:
    loss = replace(loss, norm=a.norm)
split = synthetic_split()
from envs.sources.base import Strided

train = [s.source(a.height, a.width) for s in split.train]
if a.stride > 1:
    train = [Strided(t, a.stride) for t in train]
ds = SnippetDataset(train, 7, height=a.height, width=a.width, augment=bool(a.augment))
model = VOModel.from_config(cfg.model)
if a.pose_init:
    from ltmvo.pretraining.checkpoint import load_pose_init

    load_pose_init(model, a.pose_init)
if a.bn:
    enc = model.pose_net.encoder
    from ltmvo.nn.flownet import _LAYERS

    for name, *_ in _LAYERS:
        seq = getattr(enc, name)
        conv = seq[0]
        setattr(
            enc,
            name,
            torch.nn.Sequential(
                conv,
                torch.nn.BatchNorm2d(conv.out_channels)
                if a.bn == 1
                else torch.nn.GroupNorm(4 if conv.out_channels % 4 == 0 else 1, conv.out_channels),
                torch.nn.LeakyReLU(0.1, inplace=True),
            ),
        )
if a.head_init:
    for m in (model.pose_net.head if hasattr(model.pose_net, "head") else model.pose_net).modules():
        if isinstance(m, torch.nn.Conv2d):
            torch.nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            torch.nn.init.zeros_(m.bias)
    if a.head_init == 2:
        torch.nn.init.zeros_(list(model.pose_net.head.modules())[-1].weight)
if a.head_init == 3:
    items = [ds[int(i)] for i in np.random.default_rng(1).integers(0, len(ds), 8)]
    xb = torch.stack([it["frames"] for it in items])
    mods = [m for m in model.pose_net.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    with torch.no_grad():
        for m in mods:
            if m.bias is not None:
                torch.nn.init.zeros_(m.bias)
        for m in mods:
            got = {}
            h = m.register_forward_hook(lambda mod, i, o: got.setdefault("o", o))
            model(xb)
            h.remove()
            sd = float(got["o"].std(0).mean()) if got["o"].dim() > 1 else float(got["o"].std())
            m.weight.mul_(1.0 / max(sd, 1e-8))
            print("lsuv", type(m).__name__, tuple(m.weight.shape), "sd before %.2e" % sd, flush=True)
if a.sanity:

    class San(torch.nn.Module):
        def __init__(s):
            super().__init__()
            L = []
            c = 6
            for o in (32, 64, 96, 128, 128):
                L += [torch.nn.Conv2d(c, o, 3, 2, 1), torch.nn.BatchNorm2d(o), torch.nn.ReLU()]
                c = o
            s.f = torch.nn.Sequential(*L)
            s.fc = torch.nn.Linear(c, 6)

        def pair(s, e, l):
            return s.fc(s.f(torch.cat([e - 0.45, l - 0.45], 1)).mean((2, 3))) * 0.01

    san = San()
    model.pose_net.pair = san.pair
    model.pose_net.add_module("san", san)
if a.first != "lstm":  # what the ConvLSTM cell costs the first layer
    cell = model.pose_net.first.lstm
    cell_forward = cell.forward
    if a.first == "nolstm":  # reduce -> pose head, no cell at all
        cell.forward = lambda x, state=None: (x, (x, x))
    elif a.first == "stateless":  # the cell's gates, but from a zero state at every frame
        cell.forward = lambda x, state=None: cell_forward(x, None)
opt = torch.optim.Adam(model.parameters(), a.lr)
test = (split.train[0] if a.eval_train else split.test[0]).source(a.height, a.width)
P = test.poses
test_imgs = {}


def img(i):
    if i not in test_imgs:
        test_imgs[i] = torch.from_numpy(test.image(a.stride * i)).permute(2, 0, 1).float() / 255
    return test_imgs[i]


def evaluate():
    model.eval()
    rows = []
    with torch.inference_mode():
        for s0 in range(0, 900 if a.stride == 1 else 300, 6):
            x = torch.stack([img(s0 + j) for j in range(7)])[None]
            out = model(x)
            for j in range(6):
                g = np.linalg.inv(P[a.stride * (s0 + j + 1)]) @ P[a.stride * (s0 + j)]
                e = out.poses["rel"][0, j].double().numpy()
                rows.append(
                    np.concatenate(
                        [
                            Rotation.from_matrix(g[:3, :3]).as_rotvec(),
                            g[:3, 3],
                            Rotation.from_matrix(e[:3, :3]).as_rotvec(),
                            e[:3, 3],
                        ]
                    )
                )
    model.train()
    r = np.array(rows)
    yaw = np.corrcoef(r[:, 1], r[:, 7])[0, 1]
    gain = np.polyfit(r[:, 1], r[:, 7], 1)[0]
    tg = np.linalg.norm(r[:, 3:6], axis=1)
    te = np.linalg.norm(r[:, 9:12], axis=1)
    cos = np.mean(np.sum(r[:, 3:6] * r[:, 9:12], 1) / (tg * te + 1e-12))
    return dict(
        yaw_corr=round(yaw, 3),
        yaw_gain=round(gain, 3),
        tmag_corr=round(np.corrcoef(tg, te)[0, 1], 3),
        tcos=round(cos, 3),
        t_scale=round(float(np.median(te / np.maximum(tg, 1e-3))), 4),
    )


rng = np.random.default_rng(a.seed)
t0 = time.time()
log = []
for step in range(1, a.steps + 1):
    items = [ds[int(i)] for i in rng.integers(0, len(ds), a.batch)]
    frames = torch.stack([it["frames"] for it in items])
    inputs = torch.stack([it["frames_aug"] for it in items])
    K = torch.stack([it["K"] for it in items]).float()
    out = model(inputs.contiguous())
    if a.mode == "ss":
        terms = full_objective(
            frames.contiguous(),
            out.disps,
            out.poses,
            K,
            loss if step >= a.automask_from else replace(loss, automask=False),
        )
        L = terms["total"]
    else:  # supervised: poses[t] = T_{t->0}, so T_{t-1->t} = poses[t]^-1 poses[t-1]
        Pt = torch.stack([it["poses"] for it in items]).double()
        gt = torch.linalg.inv(Pt[:, 1:]) @ Pt[:, :-1]
        gt_vec = se3.to_vec(gt.float())
        c = torch.tensor([1, 1, 1, 0.01, 0.01, 0.01])
        sd = torch.tensor([0.001, 0.006, 0.001, 0.0002, 0.0002, 0.008])
        L = (((out.poses["rel_vec"] - gt_vec * c) / sd) ** 2).mean()
    opt.zero_grad()
    L.backward()
    opt.step()
    if step % a.eval_every == 0:
        m = evaluate()
        m.update(step=step, loss=round(float(L.detach()), 5), s=round(time.time() - t0))
        log.append(m)
        print(json.dumps(m), flush=True)
