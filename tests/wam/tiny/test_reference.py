"""The shipped reference checkpoint: present, small, loadable, and a working backbone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from wcd.envs.tasks import MT50
from wcd.wam.sampling import candidate_noise, propose
from wcd.wam.tiny import REFERENCE_DIR, load_config, load_model
from wcd.wam.tiny.checkpoint import REFERENCES, WEIGHTS_FILE

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / WEIGHTS_FILE).exists(), reason="no reference checkpoint in this checkout"
)


def test_reference_checkpoint_is_small_and_documents_its_training() -> None:
    assert _megabytes(REFERENCE_DIR) <= 25
    cfg, meta = load_config(REFERENCE_DIR)
    assert len(cfg.tasks) == 10
    assert meta["train"]["protocol"] == "limited-randomization"
    assert meta["final_validation"]
    # the reference sees the objects from the workspace camera (docs/model-card.md)
    assert meta["dataset"]["camera"] == "workspace" == load_model().camera


def test_reference_model_imagines_and_acts() -> None:
    wam = load_model()
    spec = wam.spec
    frame = np.full((1, 64, 64, 3), 128, dtype=np.uint8)
    cache = wam.commit(wam.reset(wam.tasks[0]), wam.encode(frame), torch.zeros(1, 4), None)
    c = propose(
        wam,
        cache,
        candidate_noise(0, 0, 2, spec.latent_shape, "video"),
        candidate_noise(0, 0, 2, spec.action_shape, "action"),
    )
    assert torch.isfinite(c.video).all() and torch.isfinite(c.actions).all()
    assert wam.decode(c.video).shape == (2, 2, 64, 64, 3)


@pytest.mark.integration
def test_the_shipped_progress_head_fits_the_reference_and_orders_a_real_demonstration() -> None:
    """The demonstration-progress head beside the weights (wcd demo's default for the
    demo-progress selectors) loads against the reference backbone, and reads a scripted
    expert's episode in the real simulator as moving forward: its progress at the end is
    above its progress at the start."""
    pytest.importorskip("wcd.envs")  # chooses the headless GL backend before mujoco loads
    pytest.importorskip("metaworld")
    from wcd.envs.experts import make_expert
    from wcd.rollout.agents import make_env
    from wcd.scores.demo_progress import BESIDE_CHECKPOINT, load_progress_head

    wam = load_model()
    head = load_progress_head(REFERENCE_DIR / BESIDE_CHECKPOINT, wam)
    env, expert = make_env(wam, "drawer-close"), make_expert("drawer-close")
    obs, info = env.reset(seed=5)
    frames = [obs[env.image_key]]
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = env.step(expert(info["privileged_obs"]))
        frames.append(obs[env.image_key])
    env.close()
    assert info["is_success"]
    latents = wam.encode(np.stack([frames[0], frames[-1]]))
    start, end = head.score(latents, "drawer-close").tolist()
    assert end > start + 0.3, (start, end)


@pytest.mark.skipif(
    not (REFERENCES["mt10"] / WEIGHTS_FILE).exists(), reason="no mt10 checkpoint in this checkout"
)
def test_a_shipped_head_is_refused_by_another_checkpoint_of_the_same_shapes() -> None:
    """v2 (``mt10``) has the reference's latent shape and tasks, so only the weights digest
    each head records tells that they learned two latent spaces."""
    from wcd.scores.demo_progress import BESIDE_CHECKPOINT, load_progress_head

    reference, v2 = load_model(), load_model("mt10")
    assert v2.spec.latent_shape == reference.spec.latent_shape and v2.tasks == reference.tasks
    assert load_progress_head(REFERENCES["mt10"] / BESIDE_CHECKPOINT, v2).tasks == v2.tasks
    with pytest.raises(ValueError, match="learned the latents of the backbone"):
        load_progress_head(REFERENCES["mt10"] / BESIDE_CHECKPOINT, reference)
    with pytest.raises(ValueError, match="learned the latents of the backbone"):
        load_progress_head(REFERENCE_DIR / BESIDE_CHECKPOINT, v2)


@pytest.mark.skipif(
    not (REFERENCES["mt50"] / WEIGHTS_FILE).exists(), reason="no MT50 checkpoint in this checkout"
)
def test_the_mt50_checkpoint_knows_all_fifty_tasks_and_acts_on_one_outside_mt10() -> None:
    folder = REFERENCES["mt50"]
    assert _megabytes(folder) <= 25
    cfg, meta = load_config(folder)
    assert cfg.tasks == MT50 and meta["dataset"]["camera"] == "corner3"
    wam = load_model("mt50")
    assert wam.tasks == MT50 and wam.camera == "corner3"
    frame = np.full((1, 64, 64, 3), 128, dtype=np.uint8)
    cache = wam.commit(wam.reset("stick-pull-v3"), wam.encode(frame), torch.zeros(1, 4), None)
    c = propose(
        wam,
        cache,
        candidate_noise(0, 0, 2, wam.spec.latent_shape, "video"),
        candidate_noise(0, 0, 2, wam.spec.action_shape, "action"),
    )
    assert torch.isfinite(c.video).all() and torch.isfinite(c.actions).all()
    assert c.actions.shape == (2, 8, 4)


@pytest.mark.skipif(
    not (REFERENCES["mt10-workspace"] / WEIGHTS_FILE).exists(),
    reason="no workspace checkpoint in this checkout",
)
def test_the_workspace_checkpoint_is_evaluated_from_its_own_camera_and_solves_a_task() -> None:
    from wcd.envs.tasks import MT10
    from wcd.rollout.agents import BaseAgent, make_env
    from wcd.rollout.loop import run_episode

    folder = REFERENCES["mt10-workspace"]
    assert _megabytes(folder) <= 25
    wam = load_model("mt10-workspace")
    assert sorted(wam.tasks) == sorted(MT10) and wam.camera == "workspace"
    env = make_env(wam, "drawer-close")
    try:
        assert env.config.camera == "workspace"
        # its success table's first Easy drawer-close episode (results/tinywam/
        # base-success-workspace.jsonl): solved in 88 steps there; another CPU's float kernels
        # may move an episode by a few steps, so only the success is exact
        episode = run_episode(BaseAgent(wam), env, 100000, "easy")
    finally:
        env.close()
    assert episode.success and episode.steps < 150


def _megabytes(folder: Path) -> float:
    """The size of a checkpoint folder's files, MiB."""
    return sum(p.stat().st_size for p in folder.iterdir() if p.is_file()) / 2**20
