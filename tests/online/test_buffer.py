import pytest
import torch

from wcd.online import ReplayBuffer
from wcd.scores import Features


def feats(n, start=0.0):
    base = torch.arange(n, dtype=torch.float32)[:, None] + start
    return Features(dynamics=base.expand(n, 3).clone(), motion=base.expand(n, 4).clone())


def test_fifo_capacity_keeps_the_newest_rows():
    buf = ReplayBuffer(capacity=5, dynamics_dim=3, motion_dim=4, frames=2)
    buf.add(feats(3), torch.ones(3, 2))
    buf.add(feats(4, start=10), 2 * torch.ones(4, 2))
    assert len(buf) == 5 and buf.added == 7
    assert buf.dynamics[:, 0].tolist() == [2.0, 10.0, 11.0, 12.0, 13.0]
    assert buf.targets[0].tolist() == [1.0, 1.0] and buf.targets[-1].tolist() == [2.0, 2.0]


def test_buffer_validates_rows():
    buf = ReplayBuffer(capacity=5, dynamics_dim=3, motion_dim=4, frames=2)
    with pytest.raises(ValueError, match="targets must be"):
        buf.add(feats(2), torch.ones(2, 3))
    with pytest.raises(ValueError, match="feature sizes"):
        buf.add(Features(dynamics=torch.zeros(1, 5), motion=torch.zeros(1, 4)), torch.ones(1, 2))
    with pytest.raises(ValueError, match="at least one observed"):
        buf.add(feats(1), torch.full((1, 2), float("nan")))
    buf.add(feats(1), torch.tensor([[0.5, float("nan")]]))  # a partially observed chunk is fine
    assert len(buf) == 1
    with pytest.raises(ValueError):
        ReplayBuffer(capacity=0, dynamics_dim=1, motion_dim=1, frames=1)
