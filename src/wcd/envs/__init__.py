"""Simulated benchmark environments: Meta-World v3 with easy and hard scenes.

Importing this package chooses a headless OpenGL backend for MuJoCo (EGL, else OSMesa; see
`wcd.envs.gl`) before mujoco is imported, and registers one Gymnasium id per task::

    import gymnasium, wcd.envs
    env = gymnasium.make("wcd/MetaWorld-pick-place-v0", camera="corner2", scene="hard")

Public API: `MetaWorldEnv`, `EnvConfig`, `HardSceneConfig`, `Snapshot`, `ChunkResult`,
`execute_chunk`, the task sets `MT10` and `MT50`, `resolve_tasks`,
`instruction`, `make_expert`.
"""

from __future__ import annotations

from wcd.envs.gl import RenderBackendError, select_backend

select_backend()  # must precede every mujoco import below

import gymnasium  # noqa: E402

from wcd.envs.branching import Snapshot  # noqa: E402
from wcd.envs.chunk import ChunkResult, execute_chunk  # noqa: E402
from wcd.envs.experts import make_expert  # noqa: E402
from wcd.envs.metaworld import CAMERAS, EnvConfig, MetaWorldEnv  # noqa: E402
from wcd.envs.randomize import HardSceneConfig  # noqa: E402
from wcd.envs.tasks import (  # noqa: E402
    GOAL_MARKER_TASKS,
    INSTRUCTIONS,
    MT10,
    MT50,
    TASK_SETS,
    UnknownTaskError,
    canonical_task,
    instruction,
    resolve_tasks,
)

__all__ = [
    "CAMERAS",
    "GOAL_MARKER_TASKS",
    "INSTRUCTIONS",
    "MT10",
    "MT50",
    "TASK_SETS",
    "ChunkResult",
    "EnvConfig",
    "HardSceneConfig",
    "MetaWorldEnv",
    "RenderBackendError",
    "Snapshot",
    "UnknownTaskError",
    "canonical_task",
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
            kwargs={"task": _task},
            disable_env_checker=True,
        )
