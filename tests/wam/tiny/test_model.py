"""TinyWAM: protocol conformance and checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wcd.planner import Planner, PlannerConfig
from wcd.testing.tiny import random_tiny_wam
from wcd.wam.protocol import (
    Observation,
    ObservationComposer,
    RobotActionTransform,
    WorldActionModel,
)
from wcd.wam.sampling import candidate_noise, propose
from wcd.wam.tiny import TinyWAM, TinyWAMConfig, load_model, save_model

SMALL = dict(
    ae_widths=(8, 8, 16, 16),
    video_width=16,
    video_blocks=1,
    action_width=32,
    action_blocks=1,
    cond_dim=16,
)


def small_cfg(tasks: tuple[str, ...] = ("left", "right")) -> TinyWAMConfig:
    return TinyWAMConfig(tasks=tasks, **SMALL)


def random_wam(seed: int = 0) -> TinyWAM:
    """A TinyWAM with random weights, its output layers randomized too so flows are not zero."""
    return random_tiny_wam(
        small_cfg().tasks, seed=seed, name="tiny-wam", randomize_outputs=True, **SMALL
    )


def start(wam: TinyWAM, task: str = "left", seed: int = 0):
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, size=(1, 64, 64, 3), dtype=np.uint8)
    cache = wam.reset(task)
    return wam.commit(cache, wam.encode(frames), torch.zeros(1, 4), None)


def test_is_a_world_action_model_with_the_documented_shapes() -> None:
    wam = random_wam()
    assert isinstance(wam, WorldActionModel)
    spec = wam.spec
    assert spec.latent_shape == (2, 4, 8, 8)
    assert spec.action_shape == (8, 4)
    assert spec.frame_shape == (64, 64, 3)
    # declared: uint8 frames, one per latent frame, actions already in robot units
    assert spec.frame_dtype == "uint8" and spec.frame_numpy_dtype == np.uint8
    assert spec.frames_per_latent == 1 and spec.camera is None
    assert not isinstance(wam, RobotActionTransform | ObservationComposer)
    cache = start(wam)
    c = propose(
        wam,
        cache,
        candidate_noise(0, 0, 3, spec.latent_shape, "video"),
        candidate_noise(0, 0, 3, spec.action_shape, "action"),
    )
    assert c.video.shape == (3, 2, 4, 8, 8)
    assert c.actions.shape == (3, 8, 4)
    assert c.video_trace.velocity_norms.shape == (spec.video_schedule.steps, 3)
    img = wam.decode(c.video)
    assert img.shape == (3, 2, 64, 64, 3) and img.dtype == np.uint8


def test_unknown_task_and_bad_frames_are_refused() -> None:
    wam = random_wam()
    with pytest.raises(ValueError, match="does not know task"):
        wam.reset("open-the-fridge")
    with pytest.raises(ValueError, match="uint8"):
        wam.encode(np.zeros((1, 32, 32, 3), dtype=np.uint8))
    with pytest.raises(RuntimeError, match="commit"):
        wam.video_velocity(wam.reset("left"), torch.zeros(1, 2, 4, 8, 8), 0.5)


def test_a_batch_of_candidates_equals_the_candidates_one_by_one() -> None:
    wam = random_wam()
    cache = start(wam)
    spec = wam.spec
    vn = candidate_noise(1, 0, 4, spec.latent_shape, "video")
    an = candidate_noise(1, 0, 4, spec.action_shape, "action")
    batch = propose(wam, cache, vn, an)
    for i in range(4):
        one = propose(wam, cache, vn[i : i + 1], an[i : i + 1])
        torch.testing.assert_close(one.video[0], batch.video[i], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(one.actions[0], batch.actions[i], atol=1e-5, rtol=1e-4)


def test_candidates_share_one_history_encoding() -> None:
    wam = random_wam()
    cache = start(wam)
    assert cache.history_map.shape[0] == 1  # computed once, broadcast to N
    before = cache.history_map.clone()
    spec = wam.spec
    propose(
        wam,
        cache,
        candidate_noise(0, 0, 8, spec.latent_shape, "video"),
        candidate_noise(0, 0, 8, spec.action_shape, "action"),
    )
    assert torch.equal(cache.history_map, before)  # sampling never writes into the cache


def test_video_velocity_vjp_matches_finite_differences() -> None:
    wam = random_wam()
    wam.net.double()  # finite differences need float64
    cache = wam.reset("left")
    frames = np.random.default_rng(0).integers(0, 256, size=(1, 64, 64, 3), dtype=np.uint8)
    cache = wam.commit(cache, wam.encode(frames), torch.zeros(1, 4, dtype=torch.float64), None)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 2, 4, 8, 8, generator=g, dtype=torch.float64)
    u = torch.randn(x.shape, generator=g, dtype=torch.float64)  # cotangent
    d = torch.randn(x.shape, generator=g, dtype=torch.float64)  # direction
    sigma = 0.4
    xr = x.clone().requires_grad_(True)
    v = wam.video_velocity(cache, xr, sigma)
    (vjp,) = torch.autograd.grad(v, xr, u)
    h = 1e-6
    with torch.no_grad():
        fd = (
            wam.video_velocity(cache, x + h * d, sigma)
            - wam.video_velocity(cache, x - h * d, sigma)
        ) / (2 * h)
    # <u, J d> two ways, per candidate (rows never interact)
    lhs = (vjp * d).flatten(1).sum(1)
    rhs = (u * fd).flatten(1).sum(1)
    torch.testing.assert_close(lhs, rhs, rtol=1e-6, atol=1e-8)
    # candidate 1's velocity does not depend on candidate 0's input
    (cross,) = torch.autograd.grad(wam.video_velocity(cache, xr, sigma)[1].sum(), xr)
    assert torch.count_nonzero(cross[0]) == 0


def test_commit_changes_the_next_prediction() -> None:
    wam = random_wam()
    cache = start(wam, seed=0)
    spec = wam.spec
    vn = candidate_noise(0, 0, 2, spec.latent_shape, "video")
    an = candidate_noise(0, 0, 2, spec.action_shape, "action")
    a = propose(wam, cache, vn, an)
    rng = np.random.default_rng(5)
    frames = rng.integers(0, 256, size=(2, 64, 64, 3), dtype=np.uint8)
    later = wam.commit(cache, wam.encode(frames), torch.ones(2, 4), a.actions[0])
    assert len(later.latents) == 3 and len(cache.latents) == 1  # commit returns a new cache
    b = propose(wam, later, vn, an)
    assert not torch.allclose(a.video, b.video)
    assert not torch.allclose(a.actions, b.actions)
    # the executed actions alone matter too
    other = wam.commit(cache, wam.encode(frames), torch.ones(2, 4), -a.actions[0])
    c = propose(wam, other, vn, an)
    assert not torch.allclose(b.video, c.video)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path) -> None:
    wam = random_wam(seed=3)
    wam.net.latent_mean.fill_(0.3)
    save_model(wam.net, tmp_path, extra={"note": "x"})
    again = load_model(tmp_path)
    assert again.cfg == wam.cfg
    spec = wam.spec
    vn = candidate_noise(0, 0, 3, spec.latent_shape, "video")
    an = candidate_noise(0, 0, 3, spec.action_shape, "action")
    a = propose(wam, start(wam), vn, an)
    b = propose(again, start(again), vn, an)
    assert torch.equal(a.video, b.video)
    assert torch.equal(a.actions, b.actions)


def test_the_training_camera_of_a_checkpoint_is_declared_in_the_spec(tmp_path) -> None:
    wam = random_wam(seed=3)
    save_model(wam.net, tmp_path, extra={"dataset": {"camera": "corner2"}})
    assert load_model(tmp_path).spec.camera == "corner2"
    assert TinyWAM(wam.net, camera="topview").spec.camera == "topview"


def test_planner_runs_on_tiny_wam_with_wcd() -> None:
    wam = random_wam()
    planner = Planner(wam, PlannerConfig(n_candidates=4, selector="wcd", seed=0))
    planner.reset("left", seed=1)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, size=(1, 64, 64, 3), dtype=np.uint8)
    decision = planner.act(Observation(frames=frame, state=np.zeros((1, 4), np.float32)))
    assert decision.actions.shape == (8, 4)
    assert decision.record.scores["surprisal"] is not None
    key = rng.integers(0, 256, size=(2, 64, 64, 3), dtype=np.uint8)
    record = planner.observe(Observation(frames=key, state=np.zeros((2, 4), np.float32)))
    assert np.isfinite(record.backward_error)
    planner.act()
