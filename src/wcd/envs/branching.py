"""The parts of a `MetaWorldEnv` snapshot, and the MuJoCo helpers that take and restore them.

`MetaWorldEnv.snapshot` and `MetaWorldEnv.restore` are the public API (their docstrings state
the contract); this module holds the simulator-level pieces they are made of.

A snapshot holds everything a step depends on:

- MuJoCo's full integration state (``mj_getState(mjSTATE_INTEGRATION)``: time, qpos, qvel, act,
  warm-start accelerations, controls, mocap poses, ...). Meta-World's own ``get_env_state``
  keeps qpos/qvel only; it misses the mocap target that drives the hand, and a replay drifts;
- the model parameters that Meta-World's resets move (body and site positions, equality data),
  and the scene record (lights, textures, camera, distractors), so that a fresh instance of the
  same task renders the same image;
- the plain Python attributes of the bare Meta-World env (target position, previous observation,
  path length, random generator, ...) and of the wrapper (step count, success, episode seed).

Restoring writes the scene and model parameters, sets the state, the attributes, runs
``mj_forward`` (derived quantities such as site and camera poses) and sets the state once more,
because ``mj_forward`` may write warm-start fields. Replaying the same actions then gives bitwise
the same observations, rewards and images. Snapshot and restore each take well under 1 ms.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# model arrays that Meta-World resets write (self.model.body(..).pos, .site(..).pos, eq_data)
_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "eq_data")
# raw-env attributes that are not state: the simulator itself, spaces and the unused renderer
_SKIP_ATTRS = {"model", "data", "mujoco_renderer", "observation_space", "action_space"}
_PLAIN = (np.ndarray, np.generic, int, float, bool, str, bytes, tuple, list, dict, type(None))


@dataclass(frozen=True)
class Snapshot:
    """A restorable copy of an environment's state; see the module docstring."""

    task: str
    """The task of the environment the snapshot was taken in."""
    config_key: str
    """repr of its EnvConfig: restoring needs an environment built the same way."""
    physics: np.ndarray
    """float64 [mj_stateSize(INTEGRATION)]: MuJoCo's integration state."""
    model: dict[str, np.ndarray]
    """Copies of the model arrays Meta-World's resets write (body/site positions, eq_data)."""
    scene: dict[str, Any]
    """The scene record in effect."""
    raw_attrs: dict[str, Any]
    """Deep copies of the bare Meta-World env's plain attributes."""
    wrapper_attrs: dict[str, Any]
    """Deep copies of the wrapper's episode attributes (seed, step count, success, last image)."""
    np_random_state: Mapping[str, Any] | None
    """State of the wrapper's random generator (episode seeds of later resets)."""


def _is_plain(value: Any) -> bool:
    return isinstance(value, (*_PLAIN, np.random.Generator))


def physics_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """MuJoCo's integration state, float64 [mj_stateSize(INTEGRATION)]."""
    physics = np.empty(mujoco.mj_stateSize(model, _STATE_SPEC))
    mujoco.mj_getState(model, data, physics, _STATE_SPEC)
    return physics


def set_physics_state(model: mujoco.MjModel, data: mujoco.MjData, physics: np.ndarray) -> None:
    """Set the integration state, recompute the derived quantities (site and camera poses), and
    set the state once more: ``mj_forward`` may write warm-start fields."""
    mujoco.mj_setState(model, data, physics, _STATE_SPEC)
    mujoco.mj_forward(model, data)
    mujoco.mj_setState(model, data, physics, _STATE_SPEC)


def model_fields(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Copies of the model arrays that Meta-World's resets write."""
    return {k: getattr(model, k).copy() for k in _MODEL_FIELDS}


def set_model_fields(model: mujoco.MjModel, fields: dict[str, np.ndarray]) -> None:
    for k, v in fields.items():
        getattr(model, k)[:] = v


def plain_attributes(obj: Any) -> dict[str, Any]:
    """Deep copies of an object's plain attributes (numbers, arrays, containers, generators),
    leaving out the simulator, spaces and renderer, and the arrays that are views into the
    simulator's own memory: Meta-World keeps its pads' positions (``init_left_pad``) as live
    views of ``data.xpos``, which its rewards read at every step. A copy written back would
    freeze them; left as they are, they follow the restored physics in any environment."""
    return {
        k: copy.deepcopy(v)
        for k, v in vars(obj).items()
        if k not in _SKIP_ATTRS and _is_plain(v) and not _simulator_view(v)
    }


def _simulator_view(value: Any) -> bool:
    """Whether `value` is an array whose memory no numpy array owns (MuJoCo's buffers)."""
    if not isinstance(value, np.ndarray) or value.flags.owndata:
        return False
    base = value.base
    while isinstance(base, np.ndarray):
        if base.flags.owndata:  # a view of a numpy array: the copy is the state
            return False
        base = base.base
    return base is not None


def set_attributes(obj: Any, attrs: dict[str, Any]) -> None:
    """Write deep copies of `attrs` onto `obj` (the snapshot stays reusable)."""
    for k, v in attrs.items():
        setattr(obj, k, copy.deepcopy(v))


def generator_state(rng: np.random.Generator | None) -> Mapping[str, Any] | None:
    return None if rng is None else copy.deepcopy(rng.bit_generator.state)
