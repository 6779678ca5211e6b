"""``--env.type=wcd_metaworld`` against LeRobot's own ``--env.type=metaworld``: with corner4,
multisampled and without the goal sphere, wcd renders LeRobot's view of the same state, so a
backbone collected that way sees in LeRobot's environment what it was trained on. Not every
pixel: wcd's model also holds its hidden distractor bodies (parked below the floor), which widen
the model's extent and with it the shadow map, so shadow edges differ on well under 1 % of the
pixels of these three tasks (drawer-open, peg-insert-side and window-open differ on 8-14 %,
unexplained: docs/lerobot.md). Needs LeRobot 0.6 (Python >= 3.12; `scripts/check_lerobot_eval.sh` runs it); skipped
without it."""

from __future__ import annotations

import numpy as np
import pytest

import wcd.envs  # noqa: F401  (the headless GL backend, before LeRobot imports MuJoCo)

pytest.importorskip("lerobot.envs.metaworld", reason="LeRobot 0.6 with its metaworld extra")


def _copy_state(src, dst) -> None:  # type: ignore[no-untyped-def]
    """The simulator state of Meta-World env `src` into wcd's `dst` (same task; wcd's model has
    more bodies, its hidden distractors), matched by name: joints, mocap, and the positions a
    reset writes into the model (objects, goal site)."""
    import mujoco

    def ids(model, kind: int, count: int):  # type: ignore[no-untyped-def]
        return {mujoco.mj_id2name(model, kind, i): i for i in range(count)}

    for kind, count, fields in (
        (mujoco.mjtObj.mjOBJ_BODY, "nbody", ("body_pos", "body_quat")),
        (mujoco.mjtObj.mjOBJ_SITE, "nsite", ("site_pos",)),
    ):
        theirs = ids(src.model, kind, getattr(src.model, count))
        ours = ids(dst.model, kind, getattr(dst.model, count))
        for name, i in theirs.items():
            for f in fields:
                getattr(dst.model, f)[ours[name]] = getattr(src.model, f)[i]
    for j in range(src.model.njnt):
        name = mujoco.mj_id2name(src.model, mujoco.mjtObj.mjOBJ_JOINT, j)
        k = mujoco.mj_name2id(dst.model, mujoco.mjtObj.mjOBJ_JOINT, name)
        width = {0: 7, 1: 4}.get(int(src.model.jnt_type[j]), 1)  # free, ball, hinge/slide
        qa, qb = src.model.jnt_qposadr[j], dst.model.jnt_qposadr[k]
        dst.data.qpos[qb : qb + width] = src.data.qpos[qa : qa + width]
    dst.data.mocap_pos[:] = src.data.mocap_pos
    dst.data.mocap_quat[:] = src.data.mocap_quat
    mujoco.mj_forward(dst.model, dst.data)


@pytest.mark.parametrize("task", ["reach", "drawer-close", "pick-place"])
def test_corner4_multisampled_without_the_goal_sphere_is_lerobots_view(task: str) -> None:
    from lerobot.envs.metaworld import MetaworldEnv

    from lerobot_policy_wcd.env_wcd import WCDMetaWorldEnv

    ours = WCDMetaWorldEnv(
        task=task, camera="corner4", size=480, fast_render=False, goal_marker=False
    ).create_envs(1)["wcd_metaworld"][0]
    env = ours.envs[0]
    assert (env.config.fast_render, env.config.goal_marker) == (False, False)
    theirs = MetaworldEnv(task=f"{task}-v3", obs_type="pixels_agent_pos")
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        obs, _ = theirs.reset(seed=seed)
        env.reset(seed=seed)
        for step in range(3):
            _copy_state(theirs._env, env)
            diff = np.abs(env._renderer.render(env.data).astype(int) - obs["pixels"])
            where = f"seed {seed} step {step}"
            assert (diff.max(axis=-1) > 0).mean() < 0.01, where  # shadow edges only
            assert diff.mean() < 0.3, where
            obs, *_ = theirs.step(rng.uniform(-1, 1, 4).astype(np.float32))
    # the fast defaults are another view
    fast = WCDMetaWorldEnv(task=task, camera="corner4", size=480).create_envs(1)["wcd_metaworld"]
    fast_env = fast[0].envs[0]
    fast_env.reset(seed=0)
    _copy_state(theirs._env, fast_env)
    frame = fast_env._renderer.render(fast_env.data)
    assert np.abs(frame.astype(int) - obs["pixels"]).mean() > 3.0
    theirs.close()
