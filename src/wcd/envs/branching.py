"""Snapshot and restore of a `MetaWorldEnv`, bitwise across instances.

A snapshot holds everything a step depends on:

- MuJoCo's full integration state (``mj_getState(mjSTATE_INTEGRATION)``: time, qpos, qvel, act,
  warm-start accelerations, controls, mocap poses, ...). Meta-World's own ``get_env_state``
  keeps qpos/qvel only; it misses the mocap target that drives the hand, and a replay drifts;
- the model parameters that Meta-World's resets move (body and site positions, equality data),
  and the scene record (lights, textures, camera, distractors), so that a fresh instance of the
  same task renders the same image;
- the plain Python attributes of the bare Meta-World env (target position, previous observation,
  path length, random generator, ...) and of the wrapper (step count, success, episode seed).

`restore` writes the scene and model parameters, sets the state, the attributes, runs
``mj_forward`` (derived quantities such as site and camera poses) and sets the state once more,
because ``mj_forward`` may write warm-start fields. Replaying the same actions then gives bitwise
the same observations, rewards and images. Snapshot and restore each take well under 1 ms.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

if TYPE_CHECKING:
    from wcd.envs.metaworld import MetaWorldEnv

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
# model arrays that Meta-World resets write (self.model.body(..).pos, .site(..).pos, eq_data)
_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "eq_data")
# raw-env attributes that are not state: the simulator itself, spaces and the unused renderer
_SKIP_ATTRS = {"model", "data", "mujoco_renderer", "observation_space", "action_space"}
_PLAIN = (np.ndarray, np.generic, int, float, bool, str, bytes, tuple, list, dict, type(None))
# wrapper attributes that change during an episode
_WRAPPER_ATTRS = ("episode_seed", "steps", "succeeded", "_privileged", "_image", "_done")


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
    np_random_state: dict[str, Any] | None
    """State of the wrapper's random generator (episode seeds of later resets)."""


def _is_plain(value: Any) -> bool:
    return isinstance(value, (*_PLAIN, np.random.Generator))


def snapshot(env: MetaWorldEnv) -> Snapshot:
    """Copy the state of `env` (a `MetaWorldEnv`)."""
    m, d = env.model, env.data
    physics = np.empty(mujoco.mj_stateSize(m, _STATE_SPEC))
    mujoco.mj_getState(m, d, physics, _STATE_SPEC)
    raw = env.unwrapped_metaworld
    raw_attrs = {
        k: copy.deepcopy(v) for k, v in vars(raw).items() if k not in _SKIP_ATTRS and _is_plain(v)
    }
    rng = env._np_random
    return Snapshot(
        task=env.task,
        config_key=repr(env.config),
        physics=physics,
        model={k: getattr(m, k).copy() for k in _MODEL_FIELDS},
        scene=copy.deepcopy(env.scene_record),
        raw_attrs=raw_attrs,
        wrapper_attrs={k: copy.deepcopy(getattr(env, k)) for k in _WRAPPER_ATTRS},
        np_random_state=None if rng is None else copy.deepcopy(rng.bit_generator.state),
    )


def restore(env: MetaWorldEnv, snap: Snapshot) -> dict[str, np.ndarray]:
    """Put `env` into the state of `snap`; returns the observation at that state.

    Raises ValueError if `snap` comes from a different task or environment config.
    """
    if snap.task != env.task or snap.config_key != repr(env.config):
        raise ValueError(
            f"snapshot of {snap.task!r} with a different config cannot be restored into "
            f"{env.task!r}; branch only between environments built the same way"
        )
    m, d = env.model, env.data
    if snap.scene != env.scene_record:
        env._apply_scene(copy.deepcopy(snap.scene))
    for k, v in snap.model.items():
        getattr(m, k)[:] = v
    mujoco.mj_setState(m, d, snap.physics, _STATE_SPEC)
    raw = env.unwrapped_metaworld
    for k, v in snap.raw_attrs.items():
        setattr(raw, k, copy.deepcopy(v))
    for k, v in snap.wrapper_attrs.items():
        setattr(env, k, copy.deepcopy(v))
    if snap.np_random_state is not None:
        env.np_random.bit_generator.state = copy.deepcopy(snap.np_random_state)
    mujoco.mj_forward(m, d)
    mujoco.mj_setState(m, d, snap.physics, _STATE_SPEC)
    return env._obs()
