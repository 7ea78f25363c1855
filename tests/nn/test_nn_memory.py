"""Memory buffer (FIFO of hidden states) and its cosine-attention readout."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.errors import ShapeError
from ltmvo.nn.memory import MemoryBuffer, memory_readout


@given(st.integers(1, 3), st.integers(1, 6), st.integers(1, 4), st.integers(0, 2**31 - 1))
def test_weights_are_a_distribution_and_readout_their_average(b, s, c, seed):
    g = torch.Generator().manual_seed(seed)
    slots = torch.randn(b, s, c, 2, 3, generator=g, dtype=torch.float64)
    query = torch.randn(b, c, 2, 3, generator=g, dtype=torch.float64)
    readout, weights = memory_readout(query, slots)
    assert weights.shape == (b, s) and readout.shape == (b, c, 2, 3)
    assert bool((weights >= 0).all())
    torch.testing.assert_close(weights.sum(1), torch.ones(b, dtype=torch.float64))
    expected = sum(weights[:, i, None, None, None] * slots[:, i] for i in range(s))
    torch.testing.assert_close(readout, expected)


@given(st.integers(2, 7), st.data())
def test_weights_concentrate_on_the_slot_equal_to_the_query(s, data):
    k = data.draw(st.integers(0, s - 1))
    g = torch.Generator().manual_seed(data.draw(st.integers(0, 2**31 - 1)))
    slots = torch.randn(1, s, 16, 3, 3, generator=g)
    _, weights = memory_readout(slots[:, k], slots)
    assert int(weights.argmax()) == k
    # the paper's plain softmax of cosines (in [-1, 1]) only tilts the average; a low
    # temperature turns it into a selection
    _, sharp = memory_readout(slots[:, k], slots, temperature=0.05)
    assert float(sharp[0, k]) > 0.99


def test_cosine_weights_ignore_the_query_scale_and_zero_query_is_uniform():
    slots = torch.randn(2, 4, 3, 2, 2)
    query = torch.randn(2, 3, 2, 2)
    torch.testing.assert_close(memory_readout(query, slots)[1], memory_readout(5.0 * query, slots)[1])
    zero = torch.zeros(2, 3, 2, 2, requires_grad=True)
    readout, weights = memory_readout(zero, slots)
    torch.testing.assert_close(weights, torch.full((2, 4), 0.25))
    readout.sum().backward()
    assert torch.isfinite(zero.grad).all()


def test_readout_checks_shapes():
    with pytest.raises(ShapeError, match="query and slots"):
        memory_readout(torch.zeros(1, 3, 2, 2), torch.zeros(1, 4, 3, 2, 3))
    with pytest.raises(ShapeError, match="slots"):
        memory_readout(torch.zeros(1, 3, 2, 2), torch.zeros(1, 3, 2, 2))
    with pytest.raises(ValueError, match="temperature"):
        memory_readout(torch.zeros(1, 3, 2, 2), torch.zeros(1, 1, 3, 2, 2), temperature=0.0)


def test_buffer_is_fifo_with_capacity_and_immutable():
    states = [torch.full((1, 2, 1, 1), float(i)) for i in range(5)]
    buffer = MemoryBuffer(3)
    history = []
    for h in states:
        history.append(buffer)
        buffer = buffer.write(h)
    assert len(buffer) == 3
    assert buffer.stacked()[0, :, 0, 0, 0].tolist() == [2.0, 3.0, 4.0]
    assert [len(b) for b in history] == [0, 1, 2, 3, 3]
    assert history[3].stacked()[0, :, 0, 0, 0].tolist() == [0.0, 1.0, 2.0]
    readout, weights = buffer.read(states[4])
    assert weights.shape == (1, 3)
    with pytest.raises(ShapeError, match="hidden"):
        buffer.write(torch.zeros(1, 3, 1, 1))
    with pytest.raises(ValueError, match="empty"):
        MemoryBuffer(2).stacked()
    with pytest.raises(ValueError, match="capacity"):
        MemoryBuffer(0)
