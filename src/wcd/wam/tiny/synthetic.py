"""Toy demonstrations for tests and smoke runs: a square that moves toward a task-specific goal.

Each episode shows a coloured square on a 64x64 canvas; the state is its position (plus a
constant gripper value), the action moves it, and an expert steers it toward a goal that depends
on the task. Hard scenes change the background colour. It has the fields of a real demonstration
episode (frames [T + 1, H, W, 3] uint8, states [T + 1, 4], actions [T, 4] in [-1, 1]), so the
training code cannot tell the difference, and it costs nothing to make.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from wcd.data.reader import Episode


class ToyDemos:
    """A dataset of `n` toy episodes per task (deterministic for `seed`)."""

    GOALS: ClassVar[dict[str, tuple[float, float]]] = {
        "left": (-0.6, 0.0),
        "right": (0.6, 0.0),
        "up": (0.0, -0.6),
        "down": (0.0, 0.6),
    }

    def __init__(
        self,
        tasks: tuple[str, ...] = ("left", "right"),
        n: int = 4,
        length: int = 24,
        size: int = 64,
        hard_every: int = 3,
        seed: int = 0,
    ) -> None:
        self.tasks = tasks
        self._eps = [
            self._make(
                task, i, length, size, hard=(hard_every > 0 and i % hard_every == 2), seed=seed
            )
            for task in tasks
            for i in range(n)
        ]

    def __len__(self) -> int:
        return len(self._eps)

    def episode(self, i: int) -> Episode:
        return self._eps[i]

    def _make(self, task: str, i: int, length: int, size: int, hard: bool, seed: int) -> Episode:
        rng = np.random.default_rng([seed, i, sum(map(ord, task))])
        goal = np.asarray(self.GOALS.get(task, (0.3, 0.3)))
        pos = rng.uniform(-0.5, 0.5, size=2)
        background = rng.integers(0, 255, size=3) if hard else np.array([200, 200, 200])
        frames, states, actions = [], [], []
        for t in range(length + 1):
            frames.append(_draw(pos, size, background))
            states.append(np.array([pos[0], pos[1], 0.0, 1.0], dtype=np.float32))
            if t == length:
                break
            a = np.clip((goal - pos) * 4.0 + rng.normal(0, 0.2, size=2), -1, 1)
            actions.append(np.array([a[0], a[1], 0.0, 0.0], dtype=np.float32))
            pos = np.clip(pos + 0.05 * a, -1, 1)
        return Episode(
            frames=np.stack(frames).astype(np.uint8),
            states=np.stack(states),
            actions=np.stack(actions),
            task=task,
            instruction=f"Move the square {task}.",
            scene="hard" if hard else "easy",
            seed=i,
        )


def _draw(pos: np.ndarray, size: int, background: np.ndarray) -> np.ndarray:
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = background
    cx, cy = ((pos + 1) / 2 * (size - 1)).astype(int)
    r = max(size // 10, 2)
    img[max(cy - r, 0) : cy + r, max(cx - r, 0) : cx + r] = (200, 30, 30)
    return img
