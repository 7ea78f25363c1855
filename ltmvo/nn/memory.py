"""Memory buffer of first-layer hidden states and its attention readout.

After each first-layer step the hidden state h_t is written to a FIFO buffer whose capacity is the
snippet length (the oldest slot is dropped first). The second layer reads

    M_t = sum_i w_i h_i,   w = softmax_i(cos(q, h_i) / temperature),

with the cosine taken over the whole C x H x W tensor (Xue et al., CVPR 2019, temporal attention),
and q chosen by the caller: the previous second-layer hidden state or the current h_t.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ltmvo.errors import ShapeError, check_shape

__all__ = ["MemoryBuffer", "memory_readout"]


def memory_readout(
    query: torch.Tensor, slots: torch.Tensor, *, temperature: float = 1.0, eps: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cosine-attention average of memory slots.

    Args:
        query: ``[B, C, H, W]``.
        slots: ``[B, S, C, H, W]``, S >= 1.
        temperature: divides the cosines before the softmax (1.0: the paper's plain softmax).
        eps: floor of the norms, so a zero query (e.g. an initial hidden state) gives cosines 0
            and uniform weights.

    Returns:
        ``(readout, weights)``: ``[B, C, H, W]`` and ``[B, S]`` (non-negative, summing to 1 over S).

    Example:
        >>> slots = torch.rand(1, 3, 4, 2, 2)
        >>> m, w = memory_readout(slots[:, 1], slots)
        >>> m.shape, w.shape, int(w.argmax())
        (torch.Size([1, 4, 2, 2]), torch.Size([1, 3]), 1)
    """
    check_shape(query, ["B", "C", "H", "W"], "query")
    check_shape(slots, ["B", "S", "C", "H", "W"], "slots")
    if slots.shape[0] != query.shape[0] or slots.shape[2:] != query.shape[1:] or slots.shape[1] == 0:
        raise ShapeError(
            f"query and slots: expected slots [B, S >= 1, C, H, W] matching query {list(query.shape)}, "
            f"got {list(slots.shape)}"
        )
    if temperature <= 0:
        raise ValueError(f"temperature: expected > 0, got {temperature}")
    cos = F.cosine_similarity(slots.flatten(2), query.flatten(1).unsqueeze(1), dim=2, eps=eps)
    weights = torch.softmax(cos / temperature, dim=1)
    readout = torch.einsum("bs,bs...->b...", weights, slots)
    return readout, weights


@dataclass(frozen=True)
class MemoryBuffer:
    """FIFO of hidden states (immutable: :meth:`write` returns a new buffer).

    Attributes:
        capacity: the most slots kept (the snippet length).
        slots: the stored states, oldest first, each ``[B, C, H, W]``.
    """

    capacity: int
    slots: tuple[torch.Tensor, ...] = ()

    def __post_init__(self) -> None:
        if self.capacity < 1:
            raise ValueError(f"capacity: expected >= 1, got {self.capacity}")

    def __len__(self) -> int:
        return len(self.slots)

    def write(self, hidden: torch.Tensor) -> MemoryBuffer:
        """A buffer with ``hidden`` (``[B, C, H, W]``) appended, the oldest slot dropped if full."""
        if self.slots and hidden.shape != self.slots[0].shape:
            raise ShapeError(f"hidden: expected shape {list(self.slots[0].shape)}, got {list(hidden.shape)}")
        return MemoryBuffer(self.capacity, (*self.slots, hidden)[-self.capacity :])

    def stacked(self) -> torch.Tensor:
        """The slots as ``[B, S, C, H, W]``."""
        if not self.slots:
            raise ValueError("the memory buffer is empty")
        return torch.stack(self.slots, dim=1)

    def read(self, query: torch.Tensor, *, temperature: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`memory_readout` over the stored slots: ``([B, C, H, W], [B, S])``."""
        return memory_readout(query, self.stacked(), temperature=temperature)
