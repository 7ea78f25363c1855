"""Convolutional LSTM cell (Shi et al., NeurIPS 2015), without peephole connections.

One convolution over ``cat([x, h])`` gives the four gates, split as (input, forget, output, cell):

    i, f, o = sigmoid(.), g = tanh(.);  c' = f * c + i * g;  h' = o * tanh(c')

The output O_t of the paper's ConvLSTM is the new hidden state h'.
"""

from __future__ import annotations

import torch
from torch import nn

from ltmvo.errors import ShapeError, check_shape

__all__ = ["ConvLSTMCell", "LSTMState"]

LSTMState = tuple[torch.Tensor, torch.Tensor]
"""``(h, c)``, each ``[B, hidden_channels, H, W]``."""


class ConvLSTMCell(nn.Module):
    """One ConvLSTM step.

    Args:
        in_channels: channels of the input x.
        hidden_channels: channels of h and c.
        kernel_size: odd kernel of the gate convolution ("same" padding keeps H x W).

    Example:
        >>> cell = ConvLSTMCell(8, 4)
        >>> out, (h, c) = cell(torch.rand(2, 8, 3, 5), None)
        >>> out.shape, torch.equal(out, h)
        (torch.Size([2, 4, 3, 5]), True)
    """

    def __init__(self, in_channels: int, hidden_channels: int, kernel_size: int = 3) -> None:
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: expected an odd positive integer, got {kernel_size}")
        self.in_channels = in_channels
        self.hidden_channels = hidden_channels
        self.conv = nn.Conv2d(in_channels + hidden_channels, 4 * hidden_channels, kernel_size, padding=kernel_size // 2)

    def init_state(self, x: torch.Tensor) -> LSTMState:
        """Zero ``(h, c)`` for an input like ``x`` (``[B, in_channels, H, W]``)."""
        b, _, h, w = x.shape
        zeros = x.new_zeros(b, self.hidden_channels, h, w)
        return zeros, zeros

    def forward(self, x: torch.Tensor, state: LSTMState | None = None) -> tuple[torch.Tensor, LSTMState]:
        """Advance one step.

        Args:
            x: ``[B, in_channels, H, W]``.
            state: ``(h, c)`` from the previous step, each ``[B, hidden_channels, H, W]``; zero
                when None.

        Returns:
            ``(h, (h, c))``: the output (equal to the new hidden state) and the new state.
        """
        check_shape(x, ["B", self.in_channels, "H", "W"], "x")
        if state is None:
            state = self.init_state(x)
        h, c = state
        want = (x.shape[0], self.hidden_channels, *x.shape[-2:])
        if tuple(h.shape) != want or tuple(c.shape) != want:
            raise ShapeError(f"state: expected h and c of shape {list(want)}, got {list(h.shape)} and {list(c.shape)}")
        gates = self.conv(torch.cat([x, h], dim=1))
        i, f, o, g = torch.split(gates, self.hidden_channels, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, (h, c)
