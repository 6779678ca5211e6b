"""TinyWAM training on toy demonstrations: losses fall, seeds determine runs, resume is exact."""

from __future__ import annotations

import json

import pytest
import torch

from tests.wam.tiny.test_model import small_cfg
from wcd.wam.tiny import load_model
from wcd.wam.tiny.batches import load_demos
from wcd.wam.tiny.synthetic import ToyDemos
from wcd.wam.tiny.train import TrainConfig, train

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
