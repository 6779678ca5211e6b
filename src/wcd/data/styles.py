"""Expert styles: several ways of demonstrating the same task from the same state.

Meta-World's scripted experts are deterministic functions of the state, so every demonstrated
state is followed by one motion and a video model learns a single future per state. A *style*
turns one expert into a family: each episode draws a style, and the expert's label is bent by it

    label_t = clip(speed * expert_xyz(s_t) + exp(-t / decay) * detour, grip(s_t))

- ``detour`` [3]: a push of the hand in one direction that fades over ``decay`` steps, so the
  arm approaches from another side (a different waypoint path) while the state-feedback expert
  still brings it to the goal;
- ``speed``: a factor on the expert's hand motion (slower, more careful demonstrators).

The style is not visible in the state at the moment it starts acting: the same state is followed
by different motions, and only the future (imagined, or seen in the history once it unfolds)
says which. Those are the demonstrations in which choosing a future chooses an action. The style
is part of the label (what the demonstrator meant to do); DART's exploration noise stays apart
(`wcd.data.rollout`), added to the executed action only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StyleConfig:
    """How widely the expert styles of a collection vary (all zero: the plain expert)."""

    detour: float = 0.0
    """Strength of the fading push, in action units ([-1, 1]); 0 disables detours."""
    decay: float = 20.0
    """Time constant of the detour's fade, in environment steps."""
    slowdown: float = 0.0
    """Largest slowdown of the hand's motion: speed is drawn from U(1 - slowdown, 1), in [0, 1)."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.detour) and self.detour >= 0):
            raise ValueError(f"style detour must be finite and non-negative, got {self.detour}")
        if not (np.isfinite(self.decay) and self.decay > 0):
            raise ValueError(f"style decay must be a positive number of steps, got {self.decay}")
        if not 0.0 <= self.slowdown < 1.0:
            raise ValueError(f"style slowdown must be in [0, 1), got {self.slowdown}")

    @property
    def enabled(self) -> bool:
        """Whether any style varies (otherwise every episode gets the plain expert)."""
        return self.detour > 0 or self.slowdown > 0


@dataclass(frozen=True)
class ExpertStyle:
    """One episode's style: how it bends the expert's labels."""

    detour: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The push added to the hand's xyz action at step 0, fading with `decay`."""
    decay: float = 20.0
    """The push's time constant in steps."""
    speed: float = 1.0
    """Factor on the expert's xyz action."""

    def apply(self, label: np.ndarray, step: int) -> np.ndarray:
        """The styled label at environment step `step`: float32 [4] in [-1, 1].

        Args:
            label: the plain expert's action, float [4] (hand xyz, gripper).
            step: steps since the episode's reset (0 for the first action).
        """
        out = np.asarray(label, dtype=np.float64).copy()
        fade = float(np.exp(-step / self.decay))
        out[:3] = self.speed * out[:3] + fade * np.asarray(self.detour)
        return np.clip(out, -1.0, 1.0).astype(np.float32)

    def to_json(self) -> dict[str, object]:
        """The record stored with each episode."""
        return {"detour": list(self.detour), "decay": self.decay, "speed": self.speed}


PLAIN = ExpertStyle()
"""The unstyled expert."""


def draw_style(cfg: StyleConfig, rng: np.random.Generator) -> ExpertStyle:
    """Draw one episode's style from `cfg` (the plain expert when `cfg` varies nothing).

    The detour's direction is uniform on the sphere with its vertical part halved (approaches
    differ mostly across the table, and a hand pushed down hits it); its strength is uniform in
    [0.5, 1] x `cfg.detour`, so no style is nearly the plain one.
    """
    if not cfg.enabled:
        return ExpertStyle(decay=cfg.decay)
    direction = rng.normal(size=3) * np.array([1.0, 1.0, 0.5])
    direction /= max(float(np.linalg.norm(direction)), 1e-9)
    strength = cfg.detour * rng.uniform(0.5, 1.0)
    speed = 1.0 - cfg.slowdown * rng.uniform(0.0, 1.0)
    detour = tuple(float(x) for x in strength * direction)
    return ExpertStyle(detour=(detour[0], detour[1], detour[2]), decay=cfg.decay, speed=speed)
