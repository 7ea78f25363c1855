"""L_full and L_long on a rendered synthetic snippet: conventions, variants, settings, overfitting."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from envs.sources.synthetic import SyntheticSource
from ltmvo.config import LossConfig, experiment_preset
from ltmvo.errors import ShapeError
from ltmvo.geometry import se3
from ltmvo.losses.objectives import full_objective, long_term_objective
from ltmvo.nn.vo_model import VOModel


@pytest.fixture(scope="module")
def snippet() -> dict[str, torch.Tensor]:
    """7 frames of a synthetic street at 64 x 64 with exact depth and poses (about 0.6 m per frame)."""
    src = SyntheticSource(seed=1, length=20, height=64, width=64)
    idx = range(10, 17)
    frames = torch.stack([torch.from_numpy(src[i].image).permute(2, 0, 1).float() / 255 for i in idx])[None]
    depth = torch.stack([torch.from_numpy(src.depth(i)).float() for i in idx])[None, :, None]
    P = torch.stack([torch.from_numpy(src[i].pose) for i in idx])  # camera-to-world, float64
    # T_{a->b} maps camera-a points to camera b: X_b = P_b^-1 P_a X_a
    rel = torch.stack([torch.linalg.inv(P[t]) @ P[t - 1] for t in range(1, 7)]).float()[None]
    absolute = torch.stack([torch.linalg.inv(P[t]) @ P[0] for t in range(1, 7)]).float()[None]
    return {
        "frames": frames,
        "depth": depth,
        "P": P,
        "rel": rel,
        "abs": absolute,
        "K": torch.from_numpy(src.K).float()[None],
    }


def _true_disps(depth: torch.Tensor, cfg: LossConfig, scales: int = 4) -> list[torch.Tensor]:
    """The sigmoid disparities that ``disp_to_depth`` maps to the true depth, per scale."""
    lo, hi = 1 / cfg.max_depth, 1 / cfg.min_depth
    disp = (1 / depth.clamp(cfg.min_depth, cfg.max_depth) - lo) / (hi - lo)
    return [disp] + [F.interpolate(disp[0], scale_factor=0.5**s, mode="area")[None] for s in range(1, scales)]


def test_true_depth_and_poses_explain_the_snippet_best(snippet):
    cfg = LossConfig()
    disps = _true_disps(snippet["depth"], cfg)
    frames, K = snippet["frames"], snippet["K"]
    truth = full_objective(frames, disps, {"rel": snippet["rel"], "abs": snippet["abs"]}, K, cfg)
    inverted = full_objective(
        frames, disps, {"rel": se3.inverse(snippet["rel"]), "abs": se3.inverse(snippet["abs"])}, K, cfg
    )
    still = torch.eye(4).expand(1, 6, 4, 4)
    static = full_objective(frames, disps, {"rel": still, "abs": still}, K, cfg)
    # the pose convention of the objective: the true T_{t-1->t} and T_{0->t}, not their inverses
    for wrong in (inverted, static):
        assert truth["appearance"] < 0.3 * wrong["appearance"]
        assert truth["appearance_abs"] < 0.5 * wrong["appearance_abs"]
    assert truth["cycle"] < 1e-9  # true poses satisfy T_{0->t} = T_{t-1->t} T_{0->t-1}
    assert truth["appearance"] < 0.01


def test_terms_and_total_follow_eq8(snippet):
    cfg = LossConfig(smoothness_weight=0.3, cycle_weight=0.7)
    disps = _true_disps(snippet["depth"], cfg)
    noisy_abs = se3.from_vec(se3.to_vec(snippet["abs"]) + 0.01)  # inconsistent with rel: L_P > 0
    terms = full_objective(snippet["frames"], disps, {"rel": snippet["rel"], "abs": noisy_abs}, snippet["K"], cfg)
    assert set(terms) == {"appearance", "smoothness", "appearance_abs", "cycle", "total"}
    assert all(torch.isfinite(v) and v.ndim == 0 for v in terms.values())
    assert terms["cycle"] > 1e-6
    expected = terms["appearance"] + 0.3 * terms["smoothness"] + terms["appearance_abs"] + 0.7 * terms["cycle"]
    assert torch.allclose(terms["total"], expected)


@pytest.mark.parametrize(
    ("cfg", "with_abs", "expected"),
    [
        (LossConfig(), False, {"appearance", "smoothness", "total"}),  # baseline / one-layer: no T_{0->t}
        (LossConfig(use_cycle=False), True, {"appearance", "smoothness", "appearance_abs", "total"}),
        (LossConfig(use_abs_appearance=False), True, {"appearance", "smoothness", "cycle", "total"}),
        (LossConfig(use_abs_appearance=False, use_cycle=False), True, {"appearance", "smoothness", "total"}),
    ],
)
def test_variants_drop_the_second_layer_terms(snippet, cfg, with_abs, expected):
    poses = {"rel": snippet["rel"], **({"abs": snippet["abs"]} if with_abs else {})}
    terms = full_objective(snippet["frames"], _true_disps(snippet["depth"], cfg), poses, snippet["K"], cfg)
    assert set(terms) == expected
    total = terms["appearance"] + cfg.smoothness_weight * terms["smoothness"]
    total = total + terms.get("appearance_abs", 0.0) + cfg.cycle_weight * terms.get("cycle", 0.0)
    assert torch.allclose(terms["total"], total)


def test_scales_setting_uses_the_finest_scales(snippet):
    disps = _true_disps(snippet["depth"], LossConfig())
    poses = {"rel": snippet["rel"], "abs": snippet["abs"]}
    frames, K = snippet["frames"], snippet["K"]

    def run(d, cfg):
        torch.manual_seed(0)  # the same tie-breaking noise of auto-masking
        return full_objective(frames, d, poses, K, cfg)

    one, only_finest, all_four = (
        run(disps, LossConfig(scales=1)),
        run(disps[:1], LossConfig()),
        run(disps, LossConfig()),
    )
    for name in ("appearance", "smoothness", "appearance_abs"):
        assert torch.equal(one[name], only_finest[name])
    assert not torch.equal(one["smoothness"], all_four["smoothness"])


def test_norm_and_automask_settings_change_the_appearance(snippet):
    disps = _true_disps(snippet["depth"], LossConfig())
    poses = {"rel": snippet["rel"]}
    frames, K = snippet["frames"], snippet["K"]
    l2 = full_objective(frames, disps, poses, K, LossConfig(norm="l2"))["appearance"]
    l1 = full_objective(frames, disps, poses, K, LossConfig(norm="l1"))["appearance"]
    unmasked = full_objective(frames, disps, poses, K, LossConfig(automask=False))["appearance"]
    # pixel errors are below 1, so their squares are smaller; auto-masking only ever lowers the minimum
    assert l2 < l1 and l2 <= unmasked


@pytest.mark.parametrize("depth_gradient", [True, False])
def test_the_anchor_depth_gradient_decides_what_l_a_abs_trains(snippet, depth_gradient):
    cfg = LossConfig()
    # frame 0 is never an L_A target, so its disparity reaches L_{A,abs} only (and L_S)
    disps = [d.clone().requires_grad_(True) for d in _true_disps(snippet["depth"] * 1.3, cfg)]
    noisy_abs = se3.from_vec(se3.to_vec(snippet["abs"]) + 0.01).requires_grad_(True)
    poses = {"rel": snippet["rel"], "abs": noisy_abs}
    terms = full_objective(snippet["frames"], disps, poses, snippet["K"], cfg, anchor_depth_gradient=depth_gradient)
    *disp_grad, pose_grad = torch.autograd.grad(terms["appearance_abs"], [*disps, noisy_abs], allow_unused=True)
    frame0 = [g[:, 0].abs().sum() if g is not None else torch.tensor(0.0) for g in disp_grad]
    assert pose_grad.abs().sum() > 0  # the pose net learns from L_{A,abs} either way
    if depth_gradient:
        assert all(g > 0 for g in frame0)
    else:
        assert all(g == 0 for g in frame0)
    assert all(g is None or g[:, 1:].abs().sum() == 0 for g in disp_grad)


def test_long_term_objective_prefers_the_true_anchor_poses(snippet):
    # M = 2 snippets of N = 4 frames sharing frame 3: anchors 0 and 3
    cfg = LossConfig()
    P = snippet["P"]
    T = torch.stack([torch.stack([torch.linalg.inv(P[a + j + 1]) @ P[a] for j in range(3)]) for a in (0, 3)])[
        None
    ].float()
    disp = _true_disps(snippet["depth"], cfg, scales=1)[0][:, [0, 3]]
    frames, K = snippet["frames"], snippet["K"]
    truth = long_term_objective(frames, disp, T, K, cfg)
    assert truth < 0.5 * long_term_objective(frames, disp, se3.inverse(T), K, cfg)
    assert truth < 0.5 * long_term_objective(frames, disp, torch.eye(4).expand(1, 2, 3, 4, 4), K, cfg)
    with pytest.raises(ShapeError, match="frames"):
        long_term_objective(frames[:, :6], disp, T, K, cfg)


def test_bad_shapes_are_named(snippet):
    disps = _true_disps(snippet["depth"], LossConfig())
    poses = {"rel": snippet["rel"]}
    with pytest.raises(ShapeError, match="K"):
        full_objective(snippet["frames"], disps, poses, snippet["K"][0], LossConfig())
    with pytest.raises(ShapeError, match=r"poses\['rel'\]"):
        full_objective(snippet["frames"], disps, {"rel": snippet["rel"][:, :3]}, snippet["K"], LossConfig())
    with pytest.raises(ShapeError, match="at least 3 frames"):
        full_objective(snippet["frames"][:, :2], disps, {"rel": snippet["rel"][:, :1]}, snippet["K"], LossConfig())


def _overfit(snippet, frames: int, steps: int, term: str) -> list[dict[str, float]]:
    """Adam at the smoke preset on one fixed snippet, minimising ``term``; every term per step."""
    cfg = experiment_preset("two_layer", "smoke")
    torch.manual_seed(0)
    model = VOModel.from_config(cfg.model)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr)
    x, K = snippet["frames"][:, :frames], snippet["K"]
    history = []
    for _ in range(steps):
        out = model(x)
        terms = full_objective(x, out.disps, out.poses, K, cfg.loss)
        optimizer.zero_grad()
        terms[term].backward()
        optimizer.step()
        history.append({k: v.item() for k, v in terms.items()})
    return history


def test_overfitting_a_snippet_with_l_full_lowers_the_photometric_terms(snippet):
    history = _overfit(snippet, frames=5, steps=24, term="total")
    assert all(math.isfinite(v) for h in history for v in h.values())
    assert set(history[0]) == {"appearance", "smoothness", "appearance_abs", "cycle", "total"}
    first, last = history[0], history[-1]
    for name in ("total", "appearance", "appearance_abs", "smoothness"):
        assert last[name] < 0.95 * first[name], name


@pytest.mark.parametrize("term", ["appearance", "smoothness", "appearance_abs", "cycle"])
def test_each_term_decreases_when_overfitting_it(snippet, term):
    # under L_full, lambda_2 = 1e-3 leaves L_P free to grow while the poses learn the motion, so
    # each term is also trained on its own: its gradient reaches the networks with the right sign
    history = _overfit(snippet, frames=3, steps=8, term=term)
    values = [h[term] for h in history]
    assert all(math.isfinite(v) for v in values)
    assert values[-1] < 0.95 * values[0]
    assert sum(b < a for a, b in zip(values, values[1:])) >= 5  # mostly monotone, not one lucky step


def per_scale_full_objective(frames, disps, poses, K, cfg):
    """L_A and L_{A,abs} as Monodepth2 writes them: a loop over the scales, one warp call per source
    and scale, one per-pixel minimum per scale. The reference for the batched warps."""
    from ltmvo.losses.objectives import synthesise
    from ltmvo.losses.photometric import identity_errors, min_reprojection

    b, n = frames.shape[:2]

    def flat(x):
        return x.reshape(-1, *x.shape[2:])

    targets, previous, following = flat(frames[:, 1 : n - 1]), flat(frames[:, : n - 2]), flat(frames[:, 2:])
    to_previous, to_following = se3.inverse(flat(poses["rel"][:, : n - 2])), flat(poses["rel"][:, 1:])
    anchor = flat(frames[:, :1].expand(b, n - 1, *frames.shape[2:]))
    later, to_later = flat(frames[:, 1:]), flat(poses["abs"])
    K_inner, K_abs = flat(K[:, None].expand(b, n - 2, 3, 3)), flat(K[:, None].expand(b, n - 1, 3, 3))
    identity_inner = identity_errors(targets, [previous, following], cfg.alpha, cfg.norm) if cfg.automask else None
    identity_abs = identity_errors(anchor, [later], cfg.alpha, cfg.norm) if cfg.automask else None
    inner, absolute = [], []
    for disp in disps[: cfg.scales]:
        warped = [
            synthesise(s, flat(disp[:, 1 : n - 1]), T, K_inner, cfg)
            for s, T in ((previous, to_previous), (following, to_following))
        ]
        inner.append(min_reprojection(targets, warped, identity_inner, cfg.alpha, cfg.norm)[0].mean())
        anchor_disp = flat(disp[:, :1].expand(b, n - 1, *disp.shape[2:]))
        warped = [synthesise(later, anchor_disp, to_later, K_abs, cfg)]
        absolute.append(min_reprojection(anchor, warped, identity_abs, cfg.alpha, cfg.norm)[0].mean())
    return {"appearance": torch.stack(inner).mean(), "appearance_abs": torch.stack(absolute).mean()}


@pytest.mark.parametrize("automask", [True, False])
@pytest.mark.parametrize("norm", ["l1", "l2"])
def test_batched_warps_equal_the_per_scale_loop(snippet, automask, norm):
    """full_objective warps every source at every scale in a few batched calls; the terms and their
    gradients equal the per-scale loop's within 1e-6 (float64)."""
    cfg = LossConfig(automask=automask, norm=norm)
    frames, K = snippet["frames"].double(), snippet["K"].double()
    gen = torch.Generator().manual_seed(0)
    disps = [
        (d.double() * (1 + 0.2 * torch.rand(d.shape, generator=gen, dtype=torch.float64))).requires_grad_()
        for d in _true_disps(snippet["depth"], cfg)
    ]

    def vec(T: torch.Tensor) -> torch.Tensor:
        return se3.to_vec(T.double()) + 0.003 * torch.randn(T.shape[:-2] + (6,), generator=gen, dtype=torch.float64)

    rel, absolute = vec(snippet["rel"]).requires_grad_(), vec(snippet["abs"]).requires_grad_()
    results = []
    for objective in (full_objective, per_scale_full_objective):
        torch.manual_seed(1)  # the auto-mask's tie-breaking noise, drawn in the same order by both
        terms = objective(frames, disps, {"rel": se3.from_vec(rel), "abs": se3.from_vec(absolute)}, K, cfg)
        loss = terms["appearance"] + terms["appearance_abs"]
        results.append((terms, torch.autograd.grad(loss, [*disps, rel, absolute])))
    (ours, our_grads), (loop, loop_grads) = results
    for name in ("appearance", "appearance_abs"):
        torch.testing.assert_close(ours[name], loop[name], atol=1e-6, rtol=1e-6)
    assert ours["appearance"] > 1e-3  # the perturbed depth and poses leave something to compare
    for a, b in zip(our_grads, loop_grads):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)
