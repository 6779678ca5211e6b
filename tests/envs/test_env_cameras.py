"""corner4 on every Meta-World version wcd accepts (3.0.0, LeRobot 0.6's pin, lacks it)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import wcd.envs as E  # chooses the headless GL backend: before mujoco
from wcd.envs.metaworld import LEROBOT_CAMERA_POS, ensure_corner4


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
