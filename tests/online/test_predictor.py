"""The online predictor learns a synthetic error function and ranks candidates by it."""

import torch

from wcd.online import OnlinePredictor, PredictorConfig, ReplayBuffer
from wcd.scores import Features


def synthetic(n: int, seed: int):
    """Features whose true per-frame error is a known non-linear function of them."""
    g = torch.Generator().manual_seed(seed)
    dyn = torch.randn(n, 10, generator=g)
    mot = torch.randn(n, 8, generator=g)
    base = 0.05 + 0.02 * torch.tanh(dyn[:, :3].sum(1)) + 0.01 * mot[:, 0] ** 2
    errors = torch.stack([base, 1.5 * base], dim=1).double()
    return Features(dynamics=dyn, motion=mot), errors


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra, rb = a.argsort().argsort().double(), b.argsort().argsort().double()
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra * rb).sum() / (ra.norm() * rb.norm()))


def test_predictor_learns_and_ranks_candidates_better_than_chance():
    cfg = PredictorConfig(hidden=64, lr=3e-3, train_steps=0, batch_size=128)
    pred = OnlinePredictor(cfg, dynamics_dim=10, motion_dim=8, frames=2, seed=0)
    buf = ReplayBuffer(4096, 10, 8, 2)
    f, e = synthetic(1500, seed=1)
    buf.add(f, e)
    first = pred.train(buf, steps=1)
    last = pred.train(buf, steps=600)
    assert last < 0.3 * first
    # held-out decision steps of 8 candidates: rank them by predicted error
    correlations = []
    for step in range(40):
        cf, ce = synthetic(8, seed=100 + step)
        correlations.append(spearman(pred.score(cf), ce.mean(1)))
    mean_rho = sum(correlations) / len(correlations)
    assert mean_rho > 0.6, mean_rho
    # and an untrained predictor does not (chance is 0)
    fresh = OnlinePredictor(cfg, 10, 8, 2, seed=0)
    fresh_rho = (
        sum(
            spearman(fresh.score(synthetic(8, 100 + s)[0]), synthetic(8, 100 + s)[1].mean(1))
            for s in range(40)
        )
        / 40
    )
    assert abs(fresh_rho) < 0.35


def test_training_is_deterministic_for_a_seed():
    f, e = synthetic(100, seed=2)
    outs = []
    for _ in range(2):
        pred = OnlinePredictor(PredictorConfig(train_steps=5), 10, 8, 2, seed=3)
        buf = ReplayBuffer(256, 10, 8, 2)
        buf.add(f, e)
        pred.train(buf)
        outs.append(pred.predict(f))
    assert torch.equal(outs[0], outs[1])


def test_masked_targets_do_not_leak_into_the_loss():
    f, e = synthetic(64, seed=4)
    e_masked = e.clone()
    e_masked[:, 1] = float("nan")
    pred = OnlinePredictor(PredictorConfig(), 10, 8, 2, seed=0)
    buf = ReplayBuffer(256, 10, 8, 2)
    buf.add(f, e_masked)
    loss = pred.train(buf, steps=3)
    assert torch.isfinite(torch.tensor(loss))
    assert torch.isfinite(pred.predict(f)).all()


def test_an_inf_error_neither_reaches_the_loss_nor_the_weights():
    f, e = synthetic(64, seed=5)
    e[3, 1] = float("inf")
    pred = OnlinePredictor(PredictorConfig(), 10, 8, 2, seed=0)
    buf = ReplayBuffer(256, 10, 8, 2)
    buf.add(f, e)
    assert torch.isfinite(torch.tensor(pred.train(buf, steps=5)))
    assert all(torch.isfinite(p).all() for p in pred.model.parameters())


def test_a_warm_up_the_buffer_cannot_hold_is_refused():
    import pytest

    with pytest.raises(ValueError, match="exceeds capacity"):
        PredictorConfig(capacity=8, warmup=16)
