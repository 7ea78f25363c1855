"""ConvLSTM cell: equals torch's LSTMCell for 1x1 kernels, zero initial state, shape checks, the split gates."""

from __future__ import annotations

import pytest
import torch

from ltmvo.errors import ShapeError
from ltmvo.nn.convlstm import ConvLSTMCell


def test_equals_torch_lstm_cell_at_every_pixel_for_1x1_kernels():
    torch.manual_seed(0)
    cin, hid = 5, 3
    cell = ConvLSTMCell(cin, hid, kernel_size=1)
    ref = torch.nn.LSTMCell(cin, hid)
    w = cell.conv.weight[:, :, 0, 0]
    i, f, o, g = w.split(hid)  # ConvLSTMCell's gate order
    bi, bf, bo, bg = cell.conv.bias.split(hid)
    with torch.no_grad():  # torch's order is (i, f, g, o), input and hidden weights apart
        ref.weight_ih.copy_(torch.cat([i, f, g, o])[:, :cin])
        ref.weight_hh.copy_(torch.cat([i, f, g, o])[:, cin:])
        ref.bias_ih.copy_(torch.cat([bi, bf, bg, bo]))
        ref.bias_hh.zero_()
    x = torch.randn(3, 2, cin, 4, 5)  # [T, B, C, H, W]
    state, ref_state = None, None
    for t in range(3):
        out, state = cell(x[t], state)
        pixels = x[t].permute(0, 2, 3, 1).reshape(-1, cin)
        ref_state = ref(pixels, ref_state)
        for mine, theirs in zip(state, ref_state, strict=True):
            torch.testing.assert_close(mine.permute(0, 2, 3, 1).reshape(-1, hid), theirs)
        assert torch.equal(out, state[0])


def test_none_state_is_zero_state():
    cell = ConvLSTMCell(4, 6)
    x = torch.randn(2, 4, 3, 7)
    zeros = (torch.zeros(2, 6, 3, 7), torch.zeros(2, 6, 3, 7))
    out_none, (h1, c1) = cell(x, None)
    out_zero, (h2, c2) = cell(x, zeros)
    assert out_none.shape == (2, 6, 3, 7)
    assert torch.equal(h1, h2) and torch.equal(c1, c2)
    assert torch.equal(cell.init_state(x)[0], zeros[0])


def test_3x3_kernel_sees_neighbours_only():
    cell = ConvLSTMCell(2, 2, kernel_size=3)
    x = torch.zeros(1, 2, 1, 9)
    base, _ = cell(x, None)
    x[..., 4] = 1.0
    moved, _ = cell(x, None)
    changed = (moved - base).abs().sum(dim=(0, 1, 2)) > 0
    assert changed.tolist() == [False, False, False, True, True, True, False, False, False]


def test_bad_state_and_kernel_are_refused():
    cell = ConvLSTMCell(4, 6)
    with pytest.raises(ShapeError, match="state"):
        cell(torch.randn(2, 4, 3, 3), (torch.zeros(2, 6, 3, 4), torch.zeros(2, 6, 3, 4)))
    with pytest.raises(ShapeError, match="x"):
        cell(torch.randn(2, 5, 3, 3))
    with pytest.raises(ValueError, match="kernel_size"):
        ConvLSTMCell(4, 6, kernel_size=2)


def test_the_input_half_of_the_gates_then_advance_equals_the_full_step():
    torch.manual_seed(0)
    cell = ConvLSTMCell(5, 3)
    x, h, c = torch.randn(2, 5, 2, 3), torch.randn(2, 3, 2, 3), torch.randn(2, 3, 2, 3)
    out, (h1, c1) = cell(x, (h, c))
    split, (h2, c2) = cell.advance(cell.input_gates(x), (h, c))  # the x half once, the h half in the loop
    torch.testing.assert_close(split, out)
    torch.testing.assert_close(c2, c1)
    fresh, _ = cell.advance(cell.input_gates(x), None)  # from a zero state no h convolution runs
    torch.testing.assert_close(fresh, cell(x)[0])
