"""Simulated benchmark environments: Meta-World v3 with easy and hard scenes.

Importing this package chooses a headless OpenGL backend for MuJoCo (EGL, else OSMesa; see
`wcd.envs.gl`) before mujoco is imported, and registers one Gymnasium id per task::

    import gymnasium, wcd.envs
    env = gymnasium.make("wcd/MetaWorld-pick-place-v0", camera="corner2", scene="hard")

The registered environments are made by the book: Gymnasium's passive environment checker is
on, ``max_episode_steps`` is the step budget (300, `EnvConfig.max_steps`; for another budget
pass both, ``max_episode_steps=N, max_steps=N``: the TimeLimit wrapper cannot tell the
environment), ``render_mode`` is None unless ``render_mode="rgb_array"`` is asked for, and
``observation_names="lerobot"`` names the observation ``pixels``/``agent_pos`` as LeRobot does.

Public API: `MetaWorldEnv`, `EnvConfig`, `HardSceneConfig`, `Snapshot`, `ChunkResult`,
`execute_chunk`, the task sets `MT10` and `MT50` (and MT50's `DIFFICULTY_GROUPS`,
`difficulty`), `resolve_tasks`, `instruction`, `make_expert`.
"""

from __future__ import annotations

from wcd.envs.gl import RenderBackendError, select_backend

select_backend()  # must precede every mujoco import below

import gymnasium  # noqa: E402

from wcd.envs.branching import Snapshot  # noqa: E402
from wcd.envs.chunk import ChunkResult, execute_chunk  # noqa: E402
from wcd.envs.experts import make_expert  # noqa: E402
from wcd.envs.metaworld import CAMERAS, OBSERVATION_NAMES, EnvConfig, MetaWorldEnv  # noqa: E402
from wcd.envs.randomize import HardSceneConfig  # noqa: E402
from wcd.envs.tasks import (  # noqa: E402
    DIFFICULTY_GROUPS,
    GOAL_MARKER_TASKS,
    INSTRUCTIONS,
    MT10,
    MT50,
    TASK_SETS,
    UnknownTaskError,
    canonical_task,
    difficulty,
    instruction,
    resolve_tasks,
)

__all__ = [
    "CAMERAS",
    "DIFFICULTY_GROUPS",
    "GOAL_MARKER_TASKS",
    "INSTRUCTIONS",
    "MT10",
    "MT50",
    "OBSERVATION_NAMES",
    "TASK_SETS",
    "ChunkResult",
    "EnvConfig",
    "HardSceneConfig",
    "MetaWorldEnv",
    "RenderBackendError",
    "Snapshot",
    "UnknownTaskError",
    "canonical_task",
    "difficulty",
    "env_id",
    "execute_chunk",
    "instruction",
    "make_expert",
    "resolve_tasks",
]


def env_id(task: str) -> str:
    """The Gymnasium id of a task: ``reach`` -> ``wcd/MetaWorld-reach-v0``."""
    return f"wcd/MetaWorld-{canonical_task(task)}-v0"


for _task in MT50:
    if env_id(_task) not in gymnasium.registry:
        gymnasium.register(
            id=env_id(_task),
            entry_point="wcd.envs.metaworld:MetaWorldEnv",
            # render_mode=None: Gymnasium's default (a directly built MetaWorldEnv renders)
            kwargs={"task": _task, "render_mode": None},
            max_episode_steps=EnvConfig().max_steps,
        )
