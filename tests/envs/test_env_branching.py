"""Branching: restore a snapshot and replay a chunk, bitwise, also in another instance."""

from __future__ import annotations

import numpy as np
import pytest

import wcd.envs as E


def _rollout(env: E.MetaWorldEnv, actions: np.ndarray) -> tuple[np.ndarray, ...]:
    res = env.step_chunk(actions)
    return res.frames, res.states, res.rewards, np.stack([i["privileged_obs"] for i in res.infos])


@pytest.mark.integration
@pytest.mark.parametrize("scene", ["easy", "hard"])
@pytest.mark.parametrize("task", ["pick-place", "drawer-open"])
def test_restore_then_replay_is_bitwise_identical_across_instances(task: str, scene: str) -> None:
    rng = np.random.default_rng(0)
    a = E.MetaWorldEnv(task)
    a.reset(seed=21, options={"scene": scene})
    expert = E.make_expert(task)
    obs = a.privileged_obs
    for _ in range(25):  # get into the middle of a manipulation, contacts included
        obs = a.step(expert(obs))[4]["privileged_obs"]
    snap = a.snapshot()
    chunk = rng.uniform(-1, 1, size=(12, 4)).astype(np.float32)
    ref = _rollout(a, chunk)

    # the same instance, after diverging
    a.step_chunk(rng.uniform(-1, 1, size=(5, 4)))
    a.restore(snap)
    again = _rollout(a, chunk)

    # a fresh instance that has been in another episode and scene
    b = E.MetaWorldEnv(task)
    b.reset(seed=3, options={"scene": "hard" if scene == "easy" else "easy"})
    b.step(np.ones(4))
    b.restore(snap)
    other = _rollout(b, chunk)
    for x, y, z in zip(ref, again, other, strict=True):
        assert np.array_equal(x, y) and np.array_equal(x, z)
    assert ref[0].shape == (12, 64, 64, 3)


def test_qpos_qvel_alone_is_not_enough() -> None:
    """Meta-World's own get/set_env_state misses the mocap target: replays drift."""
    a = E.MetaWorldEnv("reach", image=False)
    a.reset(seed=0)
    for _ in range(10):
        a.step(np.array([1.0, 0.0, 0.0, 0.0]))
    raw = a.unwrapped_metaworld
    qpos, qvel = raw.data.qpos.copy(), raw.data.qvel.copy()
    snap = a.snapshot()
    chunk = np.tile([-1.0, 0.5, 0.0, 0.0], (10, 1))
    ref = a.step_chunk(chunk).states
    raw.data.mocap_pos[:] += 0.05  # state the qpos/qvel copy does not hold
    raw.set_state(qpos, qvel)
    drift = a.step_chunk(chunk).states
    a.restore(snap)
    exact = a.step_chunk(chunk).states
    assert np.array_equal(ref, exact) and not np.array_equal(ref, drift)


def test_restore_into_a_different_task_is_refused() -> None:
    a, b = E.MetaWorldEnv("reach", image=False), E.MetaWorldEnv("push", image=False)
    a.reset(seed=0)
    with pytest.raises(ValueError, match=r"cannot be restored"):
        b.restore(a.snapshot())


@pytest.mark.parametrize("task", ["pick-place", "door-open"])
def test_a_branch_point_changes_nothing_of_the_episode_rewards_included(task: str) -> None:
    """A snapshot restored at once, in the same or another instance, continues the episode
    bitwise as if no branch point had been: rewards too, which read Meta-World's live views of
    the pads' positions (a copy written back froze them)."""
    expert = E.make_expert(task)

    def rewards(branch_at: int | None, into: E.MetaWorldEnv | None = None) -> list[float]:
        env = E.MetaWorldEnv(task, image=False)
        env.reset(seed=2)
        out = []
        for t in range(40):
            if t == branch_at:
                snap = env.snapshot()
                if into is not None:
                    into.restore(snap)
                    env = into
                else:
                    env.restore(snap)
            out.append(env.step(expert(env.privileged_obs))[1])
        return out

    plain = rewards(None)
    other = E.MetaWorldEnv(task, image=False)
    other.reset(seed=7)
    assert rewards(10) == plain
    assert rewards(10, into=other) == plain


def test_an_action_of_the_wrong_shape_or_not_finite_is_refused() -> None:
    env = E.MetaWorldEnv("reach", image=False)
    env.reset(seed=0)
    before = env.privileged_obs.copy()
    for bad in (np.zeros((2, 2)), np.zeros(3), np.array([0.0, np.nan, 0.0, 0.0])):
        with pytest.raises(ValueError, match="an action"):
            env.step(bad)
    np.testing.assert_array_equal(env.privileged_obs, before)  # nothing was stepped
    assert env.steps == 0
    env.step(np.zeros((1, 4)))
    assert env.steps == 1
