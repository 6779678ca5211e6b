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


def test_an_inf_error_is_unobserved_and_non_finite_features_are_refused():
    buf = ReplayBuffer(capacity=5, dynamics_dim=3, motion_dim=4, frames=2)
    buf.add(feats(1), torch.tensor([[0.5, float("inf")]]))
    assert buf.targets[0, 0] == 0.5 and torch.isnan(buf.targets[0, 1])
    bad = feats(1)
    bad.motion[0, 2] = float("nan")
    with pytest.raises(ValueError, match="finite features"):
        buf.add(bad, torch.ones(1, 2))
    assert len(buf) == 1


def test_the_labels_of_a_candidate_that_imagined_nan_are_dropped_not_learned():
    from wcd.online import PredictorConfig
    from wcd.online.labels import step_labels

    nan = float("nan")
    features, errors = (
        feats(3),
        torch.tensor([[0.1, 0.2], [0.3, nan], [0.5, 0.6]], dtype=torch.float64),
    )
    features.dynamics[2, 0] = float("nan")  # candidate 2 imagined NaN
    rows, labels = step_labels(PredictorConfig(label_all_candidates=True), features, errors, 0)
    assert rows.n == 2 and rows.dynamics[:, 0].tolist() == [0.0, 1.0]
    assert labels[0].tolist() == [0.1, 0.2] and torch.isnan(labels[1, 1])
    chosen, label = step_labels(PredictorConfig(), features, errors, chosen=2)
    assert chosen.n == 0 and label.shape == (0, 2)
