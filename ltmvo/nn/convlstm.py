"""Convolutional LSTM cell (Shi et al., NeurIPS 2015), without peephole connections.

One convolution over ``cat([x, h])`` gives the four gates, split as (input, forget, output, cell):

    i, f, o = sigmoid(.), g = tanh(.);  c' = f * c + i * g;  h' = o * tanh(c')

The output O_t of the paper's ConvLSTM is the new hidden state h'.

Over a whole sequence whose inputs are known in advance, the convolution is linear in ``cat([x, h])``,
so its x half runs once for every step (:meth:`ConvLSTMCell.input_gates`) and only the h half runs
inside the loop (:meth:`ConvLSTMCell.advance`): the same gates up to float rounding, in fewer and
larger calls, which is what a small network on a CPU is limited by.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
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
        return self._update(self.conv(torch.cat([x, h], dim=1)), c)

    def input_gates(self, x: torch.Tensor) -> torch.Tensor:
        """The x half of the gate convolution, bias included: ``[B', in_channels, H, W] -> [B', 4 C, H, W]``.

        ``B'`` may hold every step of a sequence at once; :meth:`advance` adds the h half.
        """
        check_shape(x, ["B", self.in_channels, "H", "W"], "x")
        weight = self.conv.weight[:, : self.in_channels]
        return F.conv2d(x, weight, self.conv.bias, padding=self.conv.padding)

    def advance(self, x_gates: torch.Tensor, state: LSTMState | None = None) -> tuple[torch.Tensor, LSTMState]:
        """:meth:`forward` from the x half of the gates (:meth:`input_gates`), ``[B, 4 C, H, W]``.

        From a zero state (None) the h half is zero and no convolution runs.
        """
        check_shape(x_gates, ["B", 4 * self.hidden_channels, "H", "W"], "x_gates")
        if state is None:
            return self._update(x_gates, None)
        h, c = state
        weight = self.conv.weight[:, self.in_channels :]
        return self._update(x_gates + F.conv2d(h, weight, padding=self.conv.padding), c)

    def _update(self, gates: torch.Tensor, c: torch.Tensor | None) -> tuple[torch.Tensor, LSTMState]:
        i, f, o, g = torch.split(gates, self.hidden_channels, dim=1)
        written = torch.sigmoid(i) * torch.tanh(g)
        c = written if c is None else torch.sigmoid(f) * c + written  # a zero state keeps nothing
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, (h, c)
