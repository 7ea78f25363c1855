"""ltmvo.losses.cycle: the two-layer cycle consistency L_P (eq. 9)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.geometry import se3
from ltmvo.losses.cycle import cycle_consistency

seeds = st.integers(0, 2**31 - 1)


def random_motions(b: int, n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    v = torch.randn(b, n, 6, generator=torch.Generator().manual_seed(seed), dtype=dtype)
    return se3.from_vec(v * torch.tensor([0.1, 0.1, 0.1, 1.0, 1.0, 1.0], dtype=dtype))


def chain(T_rel: torch.Tensor) -> torch.Tensor:
    """T_{0->k+1} = T_{k->k+1} T_{0->k}, starting from T_{0->0} = I."""
    out, current = [], torch.eye(4, dtype=T_rel.dtype).expand(T_rel.shape[0], 4, 4)
    for k in range(T_rel.shape[1]):
        current = T_rel[:, k] @ current
        out.append(current)
    return torch.stack(out, dim=1)


@given(b=st.integers(1, 3), n=st.integers(1, 8), seed=seeds)
def test_zero_on_a_consistent_chain(b, n, seed):
    T_rel = random_motions(b, n, seed)
    loss = cycle_consistency(chain(T_rel), T_rel)
    assert loss.shape == ()
    assert loss < 1e-20


@given(
    b=st.integers(1, 3),
    n=st.integers(2, 8),
    seed=seeds,
    which=st.integers(0, 7),
    delta=st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda d: sum(x * x for x in d) > 1e-6),
)
def test_positive_on_an_inconsistent_chain(b, n, seed, which, delta):
    T_rel = random_motions(b, n, seed)
    T_abs = chain(T_rel)
    T_abs[0, which % n, :3, 3] += torch.tensor(delta, dtype=torch.float64)
    assert cycle_consistency(T_abs, T_rel) > 0


@given(b=st.integers(1, 3), n=st.integers(1, 8), seed=seeds)
def test_hand_worked_value_of_a_translation_error_on_the_last_pose(b, n, seed):
    """Only the last absolute pose is off, by delta: one residual of |delta|^2 among b * n terms."""
    T_rel = random_motions(b, n, seed)
    T_abs = chain(T_rel)
    T_abs[0, -1, :3, 3] += torch.tensor([0.3, -0.4, 1.2], dtype=torch.float64)
    torch.testing.assert_close(cycle_consistency(T_abs, T_rel), torch.tensor(1.69 / (b * n)).double())


def test_first_step_compares_against_the_identity():
    T_rel = random_motions(1, 1, 0)
    torch.testing.assert_close(
        cycle_consistency(torch.eye(4, dtype=torch.float64)[None, None], T_rel),
        ((T_rel[0, 0] - torch.eye(4, dtype=torch.float64))[:3] ** 2).sum(),
    )


def test_bottom_row_is_ignored():
    T_rel = random_motions(2, 4, 1)
    T_abs = chain(T_rel)
    T_abs[..., 3, :] = 7.0
    T_abs_fixed = T_abs.clone()
    T_abs_fixed[..., 3, :] = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    # The bottom row of T_abs still enters the chained product, but not the compared block.
    assert cycle_consistency(T_abs, T_rel) > 0
    assert cycle_consistency(T_abs_fixed, T_rel) < 1e-20


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradients_reach_both_layers_and_are_finite_at_zero_motion(dtype):
    v_abs = torch.zeros(2, 3, 6, dtype=dtype, requires_grad=True)
    v_rel = torch.zeros(2, 3, 6, dtype=dtype, requires_grad=True)
    loss = cycle_consistency(se3.from_vec(v_abs), se3.from_vec(v_rel))
    assert loss == 0
    g_abs, g_rel = torch.autograd.grad(loss, [v_abs, v_rel])
    assert torch.isfinite(g_abs).all() and torch.isfinite(g_rel).all()
    v_rel2 = (0.1 * torch.ones(2, 3, 6, dtype=dtype)).requires_grad_()
    g_abs, g_rel = torch.autograd.grad(cycle_consistency(se3.from_vec(v_abs), se3.from_vec(v_rel2)), [v_abs, v_rel2])
    assert g_abs.abs().sum() > 0 and g_rel.abs().sum() > 0


def test_gradcheck_float64():
    v_abs = (0.1 * torch.randn(1, 3, 6, dtype=torch.float64)).requires_grad_()
    v_rel = (0.1 * torch.randn(1, 3, 6, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, r: cycle_consistency(se3.from_vec(a), se3.from_vec(r)), (v_abs, v_rel))


def test_bad_shapes_name_the_argument():
    with pytest.raises(ShapeError, match="T_abs"):
        cycle_consistency(torch.eye(4).expand(2, 4, 4), torch.eye(4).expand(2, 1, 4, 4))
    with pytest.raises(ShapeError, match="T_rel"):
        cycle_consistency(torch.eye(4).expand(2, 3, 4, 4), torch.eye(4).expand(2, 2, 4, 4))
    with pytest.raises(ShapeError, match="N"):
        cycle_consistency(torch.zeros(2, 0, 4, 4), torch.zeros(2, 0, 4, 4))
