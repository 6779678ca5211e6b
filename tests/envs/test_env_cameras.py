"""corner4 on every Meta-World version wcd accepts (3.0.0, LeRobot 0.6's pin, lacks it)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import wcd.envs as E  # chooses the headless GL backend: before mujoco
from wcd.envs.cameras import LEROBOT_CAMERA_POS, ensure_corner4


def _camera(model: Any, name: str) -> tuple[np.ndarray, np.ndarray, float]:
    import mujoco

    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    assert i >= 0, name
    return model.cam_pos[i].copy(), model.cam_quat[i].copy(), float(model.cam_fovy[i])


def _spec(task: str) -> Any:
    import mujoco
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return mujoco.MjSpec.from_file(ALL_V3_ENVIRONMENTS[task]().fullpath)


@pytest.mark.parametrize("task", ["reach-v3", "drawer-open-v3"])
def test_a_model_without_corner4_gets_the_one_metaworld_3_1_1_defines(task: str) -> None:
    spec = _spec(task)
    if spec.camera("corner4") is None:
        pytest.skip("this Meta-World has no corner4 of its own to compare with")
    native = _camera(spec.compile(), "corner4")
    spec.camera("corner4").delete()
    ensure_corner4(spec)
    added = _camera(spec.compile(), "corner4")
    np.testing.assert_allclose(added[0], LEROBOT_CAMERA_POS)
    np.testing.assert_allclose(added[0], native[0])
    np.testing.assert_allclose(added[1], native[1], atol=1e-12)
    assert added[2] == native[2]
    # a model that has it keeps it as it is
    again = _spec(task)
    ensure_corner4(again)
    np.testing.assert_array_equal(_camera(again.compile(), "corner4")[1], native[1])


def test_every_wcd_camera_renders() -> None:
    for camera in E.CAMERAS:
        env = E.MetaWorldEnv("reach", config=E.EnvConfig(camera=camera, width=16, height=16))
        try:
            image = env.reset(seed=0)[0]["image"]
        finally:
            env.close()
        assert image.shape == (16, 16, 3) and image.std() > 1, camera


def test_look_at_points_the_camera_at_its_target_with_world_up_on_top() -> None:
    from wcd.envs.cameras import look_at

    position, target = (0.7, 0.2, 0.8), (-0.05, 0.7, 0.1)
    axes = look_at(position, target)
    right, up = axes[:3], axes[3:]
    forward = np.cross(up, right)  # a MuJoCo camera looks along its -z = y x x
    expected = np.subtract(target, position) / np.linalg.norm(np.subtract(target, position))
    np.testing.assert_allclose(forward, expected, atol=1e-12)
    assert abs(right[2]) < 1e-12 and up[2] > 0  # level horizon, world up at the image top
    with pytest.raises(ValueError, match="stands on"):
        look_at(position, position)
    with pytest.raises(ValueError, match="straight up or down"):
        look_at((0.0, 0.5, 1.5), (0.0, 0.5, 0.0))


def test_the_workspace_camera_looks_at_the_objects_region_and_shows_them_larger() -> None:
    import mujoco

    from wcd.envs.cameras import WORKSPACE_CAMERA_POS, WORKSPACE_CAMERA_TARGET

    covered = {"corner3": 0, "workspace": 0}
    env = E.MetaWorldEnv("pick-place", config=E.EnvConfig(camera="workspace"))
    try:
        env.reset(seed=0)
        model, data = env.model, env.data
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "workspace")
        np.testing.assert_allclose(data.cam_xpos[i], WORKSPACE_CAMERA_POS, atol=1e-9)
        forward = -data.cam_xmat[i].reshape(3, 3)[:, 2]
        to_target = np.subtract(WORKSPACE_CAMERA_TARGET, WORKSPACE_CAMERA_POS)
        np.testing.assert_allclose(forward, to_target / np.linalg.norm(to_target), atol=1e-9)
        # the puck covers about four times the pixels of a workspace frame as of a corner3 one
        for seed in range(4):
            env.reset(seed=seed)
            for camera in covered:
                covered[camera] += _body_pixels(env, camera, "obj")
    finally:
        env.close()
    assert covered["corner3"] > 0 and covered["workspace"] >= 3 * covered["corner3"], covered


def _body_pixels(env: Any, camera: str, body: str) -> int:
    """How many pixels of a 64x64 segmentation render from `camera` show `body`'s geoms."""
    import mujoco

    model, data = env.model, env.data
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    with mujoco.Renderer(model, 64, 64) as renderer:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=camera)
        seg = renderer.render()
    geom_ids = seg[..., 0][seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM]
    return int(np.isin(geom_ids, np.flatnonzero(model.geom_bodyid == body_id)).sum())


@pytest.mark.integration
@pytest.mark.parametrize("camera", ["corner3", "workspace"])
def test_every_mt10_hand_object_and_goal_stays_in_the_frame_along_the_experts_episodes(
    camera: str,
) -> None:
    """The hand, the object and the goal (Meta-World's privileged observation: 0:3, 4:7 and
    36:39) project inside the 64x64 frame at every 10th step of an expert episode."""
    outside: list[tuple[str, int, int, str]] = []
    for task in E.MT10:
        env = E.MetaWorldEnv(task, config=E.EnvConfig(camera=camera))
        expert = E.make_expert(task)
        try:
            for seed in range(3):
                _, info = env.reset(seed=seed)
                for step in range(env.config.max_steps):
                    obs = info["privileged_obs"]
                    if step % 10 == 0:
                        for name, point in (("hand", obs[0:3]), ("object", obs[4:7])):
                            outside += _outside(env, point, (task, seed, step, name))
                        outside += _outside(env, obs[36:39], (task, seed, step, "goal"))
                    _, _, terminated, truncated, info = env.step(expert(obs))
                    if terminated or truncated:
                        break
        finally:
            env.close()
    assert not outside, outside[:10]


def _outside(env: Any, point: np.ndarray, where: tuple[Any, ...]) -> list[tuple[Any, ...]]:
    col, row = env.renderer.project(env.data, point)
    inside = 0 <= col <= env.config.width and 0 <= row <= env.config.height
    return [] if inside else [(*where, round(col), round(row))]
