"""One scripted-expert episode with DART-style action noise.

DART (Laskey et al., 2017) injects noise into the executed actions while the supervisor keeps
labelling: the expert is a state-feedback controller, so after a perturbed step it corrects from
wherever the arm ended up. The demonstrations then cover a band of states around the nominal
path and show the corrections, instead of one stereotyped path per task. Both the executed action
(which produced the recorded frames) and the expert's clean action are kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wcd.data.styles import PLAIN, ExpertStyle
from wcd.envs.experts import make_expert
from wcd.envs.metaworld import MetaWorldEnv


@dataclass
class EpisodeData:
    """One recorded episode: T actions, T + 1 observations."""

    task: str
    """Meta-World task name."""
    instruction: str
    """The task's instruction text."""
    scene: str
    """``easy`` or ``hard``."""
    seed: int
    """Episode seed (initial state and scene)."""
    frames: np.ndarray
    """uint8 [T+1, H, W, 3]; frame t observed before action t, frame T after the last action."""
    states: np.ndarray
    """float32 [T+1, 4]: hand xyz and gripper opening, aligned with `frames`."""
    actions: np.ndarray
    """float32 [T, 4] in [-1, 1]: the executed actions."""
    expert_actions: np.ndarray
    """float32 [T, 4]: the expert's clean action at each visited state (the DART label), bent by
    the episode's style."""
    rewards: np.ndarray
    """float32 [T]: Meta-World's reward after each action."""
    successes: np.ndarray
    """bool [T]: success after each action."""
    randomization: dict[str, Any] = field(default_factory=dict)
    """The scene record drawn for the episode."""
    style: ExpertStyle = PLAIN
    """The expert style the labels follow (`wcd.data.styles`)."""

    @property
    def length(self) -> int:
        """Number of actions T."""
        return len(self.actions)

    @property
    def success(self) -> bool:
        """Whether the episode reached the goal."""
        return bool(self.successes.any())


def run_expert_episode(
    env: MetaWorldEnv,
    seed: int,
    scene: str,
    noise_scale: float = 0.0,
    noise_correlation: float = 0.0,
    noise_seed: int | None = None,
    style: ExpertStyle = PLAIN,
) -> EpisodeData:
    """Roll out the task's scripted expert once, perturbed by Gaussian action noise.

    Args:
        env: the environment (its config fixes camera, size and step budget).
        seed: episode seed (initial state and scene).
        scene: ``easy`` or ``hard``.
        noise_scale: standard deviation of the noise added to each action component, in action
            units ([-1, 1]); 0 gives the unperturbed expert.
        noise_correlation: AR(1) coefficient rho of the noise across steps (0: independent
            per step). The noise starts from zero, so its standard deviation is `noise_scale`
            x sqrt(1 - rho^(2 t)) at step t (t = 1, 2, ...): sqrt(1 - rho^2) of it at the
            first action, rising to `noise_scale` within a few steps.
        noise_seed: seed of the noise stream (default: derived from `seed`).
        style: how the episode's demonstrator bends the expert's labels (default: not at all).
    """
    expert = make_expert(env.task)
    rng = np.random.default_rng([int(seed), 0xDA27] if noise_seed is None else int(noise_seed))
    obs, info = env.reset(seed=int(seed), options={"scene": scene})
    has_images = "image" in obs
    frames = [obs["image"]] if has_images else []
    states = [obs["state"]]
    actions: list[np.ndarray] = []
    labels, rewards, successes = [], [], []
    privileged = info["privileged_obs"]
    noise = np.zeros(4)
    rho = float(noise_correlation)
    innovation = np.sqrt(max(0.0, 1.0 - rho**2))
    while True:
        label = style.apply(expert(privileged), len(actions))
        noise = rho * noise + innovation * rng.normal(0.0, 1.0, size=4)
        action = np.clip(label + noise_scale * noise, -1.0, 1.0).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        privileged = info["privileged_obs"]
        if has_images:
            frames.append(obs["image"])
        states.append(obs["state"])
        actions.append(action)
        labels.append(label)
        rewards.append(reward)
        successes.append(info["is_success"])
        if terminated or truncated:
            break
    return EpisodeData(
        task=env.task,
        instruction=env.instruction,
        scene=scene,
        seed=int(seed),
        frames=np.stack(frames) if has_images else np.zeros((len(states), 0, 0, 3), np.uint8),
        states=np.stack(states).astype(np.float32),
        actions=np.stack(actions).astype(np.float32),
        expert_actions=np.stack(labels).astype(np.float32),
        rewards=np.asarray(rewards, dtype=np.float32),
        successes=np.asarray(successes, dtype=bool),
        randomization=env.scene_record,
        style=style,
    )
