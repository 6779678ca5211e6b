"""``--env.type=wcd_metaworld``: wcd's Meta-World scenes (Easy, Hard, hard@S, a calibrated
protocol) behind LeRobot's commands, rendered as wcd renders them (camera and size).

    lerobot-eval --policy.type=wcd --env.type=wcd_metaworld --env.task=mt10 --env.scene=hard \\
        --eval.batch_size=1 --eval.n_episodes=10

One vector environment per task (``--env.task``: a task set or comma-separated tasks), its
episodes seeded by LeRobot (``--seed``). Observations are LeRobot's keys (``pixels``,
``agent_pos``); ``info["is_success"]`` is Meta-World's success.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

SUITE = "wcd_metaworld"


def _features(size: int) -> dict[str, PolicyFeature]:
    return {
        "action": PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
        "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
        "pixels": PolicyFeature(type=FeatureType.VISUAL, shape=(size, size, 3)),
    }


@EnvConfig.register_subclass(SUITE)
@dataclass
class WCDMetaWorldEnv(EnvConfig):
    """wcd's Meta-World environment for LeRobot's evaluation."""

    task: str = "mt10"
    """A task set (mt10, mt50) or comma-separated Meta-World tasks (``reach`` or ``reach-v3``)."""
    scene: str = "easy"
    """easy, hard, hard@S (a hard scene at strength S), or protocol (with ``protocol``)."""
    protocol: str | None = None
    """A protocol file of ``wcd calibrate``: each task at its calibrated scene strength."""
    camera: str = "workspace"
    """The camera: the backbone's (wcd's reference was trained on workspace, the ``mt10``
    checkpoint on corner3; ``config.json``'s ``dataset.camera`` says)."""
    size: int = 64
    """Rendered frame size, pixels (square)."""
    fast_render: bool = True
    """No multisampling, shadows or reflections (wcd's default). A backbone collected with
    ``--collect.env.fast_render false`` (``config.json``'s ``dataset.rendering`` says) wants
    false."""
    goal_marker: bool = True
    """Draw site-only goals as a sphere (wcd's default); false for a backbone collected
    without it, such as one trained for LeRobot's own ``--env.type=metaworld`` view."""
    max_steps: int = 300
    """Step budget of an episode."""
    fps: int = 80
    features: dict[str, PolicyFeature] = field(default_factory=lambda: _features(64))
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            "action": "action",
            "agent_pos": "observation.state",
            "pixels": "observation.image",
        }
    )

    def __post_init__(self) -> None:
        self.features = _features(self.size)
        self.scenes()  # bad tasks, scenes or protocols fail here, before any episode

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {}

    def scenes(self) -> dict[str, str]:
        """task -> the scene its episodes run in."""
        from wcd.base.scenes import canonical_scene
        from wcd.envs.tasks import resolve_tasks

        tasks = resolve_tasks(self.task)
        if self.scene == "protocol":
            if self.protocol is None:
                raise ValueError("--env.scene=protocol needs --env.protocol FILE")
            from wcd.eval.protocol import load_protocol

            protocol = load_protocol(self.protocol)
            left_out = [t for t in tasks if t not in protocol.tasks]
            if left_out:
                raise ValueError(f"the protocol leaves out {', '.join(left_out)}")
            return {t: protocol.scene_for(t) for t in tasks}
        return dict.fromkeys(tasks, canonical_scene(self.scene))

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        from gymnasium.vector import AutoresetMode

        vector = (
            gym.vector.AsyncVectorEnv if use_async_envs and n_envs > 1 else gym.vector.SyncVectorEnv
        )
        envs: dict[int, gym.vector.VectorEnv] = {}
        for index, (task, scene) in enumerate(self.scenes().items()):
            make = _maker(task, scene, self)
            envs[index] = vector([make] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)
        return {SUITE: envs}


def _maker(task: str, scene: str, config: WCDMetaWorldEnv) -> Any:
    def make() -> gym.Env:
        return LeRobotMetaWorldEnv(task, scene, config)

    return make


def LeRobotMetaWorldEnv(task: str, scene: str, config: WCDMetaWorldEnv) -> gym.Env:
    """wcd's `MetaWorldEnv` with what LeRobot's rollout reads: ``_max_episode_steps``,
    ``task_description``, the episode's scene at every reset."""
    from wcd.base.scenes import scene_strength
    from wcd.envs import EnvConfig as WCDEnvConfig
    from wcd.envs import MetaWorldEnv

    class _Env(MetaWorldEnv):
        _max_episode_steps = config.max_steps

        @property
        def task_description(self) -> str:
            return self.instruction

        def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
            return super().reset(seed=seed, options={**(options or {}), "scene": scene})

    env_config = WCDEnvConfig(
        camera=config.camera,
        width=config.size,
        height=config.size,
        max_steps=config.max_steps,
        fast_render=config.fast_render,
        goal_marker=config.goal_marker,
        observation_names="lerobot",
        strongest=max(1.0, scene_strength(scene)),
    )
    return _Env(task, config=env_config, render_mode="rgb_array")
