"""TinyWAM training on toy demonstrations: losses fall, seeds determine runs, resume is exact."""

from __future__ import annotations

import json

import pytest
import torch

from tests.wam.tiny.test_model import small_cfg
from wcd.wam.tiny import load_config, load_model
from wcd.wam.tiny.batches import load_demos
from wcd.wam.tiny.synthetic import ToyDemos
from wcd.wam.tiny.train import TrainConfig, train

pytestmark = pytest.mark.integration  # real simulators, sweeps, trainings

TINY_TRAIN = TrainConfig(
    ae_steps=12,
    wam_steps=16,
    ae_batch=8,
    wam_batch=8,
    ae_lr=3e-3,
    wam_lr=3e-3,
    warmup=2,
    val_every=4,
    checkpoint_every=4,
    val_batches=1,
    threads=1,
)


@pytest.fixture(scope="module")
def demos():
    return load_demos(ToyDemos(n=4, length=20))


def _weights(net) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in net.state_dict().items()}


def test_training_lowers_the_losses_and_is_deterministic(demos, tmp_path) -> None:
    a = train(demos, TINY_TRAIN, tmp_path / "a", small_cfg(demos.tasks), progress=False)
    b = train(demos, TINY_TRAIN, tmp_path / "b", small_cfg(demos.tasks), progress=False)
    wa, wb = _weights(a), _weights(b)
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    log = [json.loads(line) for line in (tmp_path / "a" / "log.jsonl").read_text().splitlines()]
    ae = [r["val_recon"] for r in log if r["stage"] == "ae"]
    video = [r["val_video"] for r in log if r["stage"] == "wam"]
    action = [r["val_action"] for r in log if r["stage"] == "wam"]
    assert ae[-1] < ae[0]
    assert video[-1] < video[0]
    assert action[-1] < action[0]
    # the saved model is what train returned
    loaded = load_model(tmp_path / "a")
    wl = _weights(loaded.net)
    assert all(torch.equal(wa[k], wl[k]) for k in wa)
    # another seed gives other weights
    c = train(
        demos,
        TrainConfig(**{**TINY_TRAIN.__dict__, "seed": 1}),
        tmp_path / "c",
        small_cfg(demos.tasks),
        progress=False,
    )
    assert not torch.equal(_weights(c)["video.in_future.weight"], wa["video.in_future.weight"])


@pytest.mark.parametrize("stop", [6, 12, 20])
def test_resumed_training_equals_uninterrupted(demos, tmp_path, stop) -> None:
    full = train(demos, TINY_TRAIN, tmp_path / "full", small_cfg(demos.tasks), progress=False)
    train(
        demos, TINY_TRAIN, tmp_path / "cut", small_cfg(demos.tasks), progress=False, stop_after=stop
    )
    resumed = train(demos, TINY_TRAIN, tmp_path / "cut", None, resume=True, progress=False)
    wf, wr = _weights(full), _weights(resumed)
    assert all(torch.equal(wf[k], wr[k]) for k in wf)


def test_detail_weights_favour_a_small_object_over_flat_background() -> None:
    from wcd.wam.tiny.losses import detail_weights

    x = torch.zeros(1, 3, 16, 16)
    x[:, :, 7:9, 7:9] = 1.0  # a 2x2 object on a flat table
    w = detail_weights(x, 4.0)
    assert w.shape == (1, 1, 16, 16)
    assert w[0, 0, 8, 8] > 10 * w[0, 0, 0, 0]  # the object outweighs the far background
    assert w[0, 0, 0, 0] == pytest.approx(1.0)  # flat background keeps the plain weight
    assert w.mean().item() == pytest.approx(5.0, rel=1e-5)  # each frame averages 1 + strength
    assert torch.equal(detail_weights(x, 0.0), torch.ones(1, 1, 16, 16))


def test_detail_loss_charges_a_dropped_object_more_than_plain_mse() -> None:
    from wcd.wam.tiny.losses import detail_weights

    x = torch.zeros(1, 3, 32, 32)
    x[:, :, 10:12, 20:22] = 1.0
    dropped = torch.zeros_like(x)  # a reconstruction that erased the object
    blurred = x + 0.08  # one that kept it but is off everywhere by a little
    err_d, err_b = (dropped - x).square(), (blurred - x).square()
    assert err_d.mean() < err_b.mean()  # plain MSE prefers erasing the object
    w = detail_weights(x, 8.0)
    assert (err_d * w).mean() > (err_b * w).mean()  # the detail weighting does not


def test_snapshots_are_exported_when_training_time_passes_them(demos, tmp_path) -> None:
    from wcd.wam.tiny.train import snapshot_folder

    # 0 minutes is passed at the first WAM step; a day never is
    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "snapshot_minutes": (0.0, 1440.0)})
    train(demos, cfg, tmp_path / "run", small_cfg(demos.tasks), progress=False)
    first = load_model(snapshot_folder(tmp_path / "run", 0.0))
    final = load_model(tmp_path / "run")
    assert not snapshot_folder(tmp_path / "run", 1440.0).exists()
    assert load_config(snapshot_folder(tmp_path / "run", 0.0))[1]["wam_step"] == 1
    assert load_config(tmp_path / "run")[1]["wam_step"] == cfg.wam_steps
    a, b = _weights(first.net), _weights(final.net)
    assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("video"))
    assert all(torch.equal(a[k], b[k]) for k in a if k.startswith("encoder"))


def test_a_state_saved_before_the_detail_weighting_resumes_with_plain_mse(demos, tmp_path) -> None:
    from wcd.wam.tiny.checkpoint import STATE_META, last_checkpoint, load_state

    cfg = TrainConfig(**{**TINY_TRAIN.__dict__, "ae_detail": 8.0})
    train(demos, cfg, tmp_path / "run", small_cfg(demos.tasks), progress=False, stop_after=4)
    folder = last_checkpoint(tmp_path / "run")
    assert folder is not None
    meta = json.loads((folder / STATE_META).read_text())
    assert load_state(folder)[2].ae_detail == 8.0
    del meta["train"]["ae_detail"]  # as written before the field existed
    (folder / STATE_META).write_text(json.dumps(meta))
    assert load_state(folder)[2].ae_detail == 0.0


def test_a_resume_runs_on_the_saved_threads_not_the_callers(demos, tmp_path) -> None:
    """The message says a changed thread count is ignored: the run then uses the saved one."""
    import dataclasses

    train(demos, TINY_TRAIN, tmp_path / "cut", small_cfg(demos.tasks), progress=False, stop_after=6)
    before = torch.get_num_threads()
    try:
        two = dataclasses.replace(TINY_TRAIN, threads=2)
        train(demos, two, tmp_path / "cut", None, resume=True, progress=False, stop_after=8)
        assert torch.get_num_threads() == TINY_TRAIN.threads == 1
    finally:
        torch.set_num_threads(before)


def test_a_non_finite_loss_stops_the_run_before_it_saves_nan_weights(
    demos, tmp_path, monkeypatch
) -> None:
    import wcd.wam.tiny.train as train_module

    real = train_module.ae_loss
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        loss = real(*args, **kwargs)
        if len(args) < 3:  # a validation batch (no detail weighting)
            return loss
        calls["n"] += 1  # a training step
        return loss * float("nan") if calls["n"] == 5 else loss

    monkeypatch.setattr(train_module, "ae_loss", poisoned)
    with pytest.raises(FloatingPointError, match="the ae loss is nan at step 5"):
        train(demos, TINY_TRAIN, tmp_path / "run", small_cfg(demos.tasks), progress=False)
    from wcd.wam.tiny.checkpoint import last_checkpoint, load_state

    state, _, _ = load_state(last_checkpoint(tmp_path / "run"))
    assert state.step == 4  # the last checkpoint before the NaN, every weight finite
    assert all(torch.isfinite(v).all() for v in state.ema.values())


def test_a_resume_on_other_demonstrations_is_refused(demos, tmp_path) -> None:
    train(demos, TINY_TRAIN, tmp_path / "cut", small_cfg(demos.tasks), progress=False, stop_after=6)
    other = load_demos(ToyDemos(n=4, length=20, seed=5))  # the same tasks, other episodes
    assert other.digest() != demos.digest() == load_demos(ToyDemos(n=4, length=20)).digest()
    with pytest.raises(ValueError, match="trains on other demonstrations"):
        train(other, TINY_TRAIN, tmp_path / "cut", None, resume=True, progress=False)
    train(demos, TINY_TRAIN, tmp_path / "cut", None, resume=True, progress=False, stop_after=8)
