"""What a testbed holds: which tasks and scenes, how many episodes, where they branch."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from wcd.base.seeds import derive_seed
from wcd.planner import PlannerConfig

SPLITS = ("tune", "test")


@dataclass(frozen=True)
class TestbedConfig:
    """One testbed; stored as testbed.json beside its states."""

    __test__ = False  # not a pytest test class, whatever its name

    tasks: str = "mt10"
    """A task set (mt10, mt50) or comma-separated tasks the backbone knows."""
    scenes: tuple[str, ...] = ("easy", "hard")
    """Scenes: easy and/or hard."""
    episodes: int = 3
    """Base episodes per task and scene; each is branched at every step of `steps` it reaches."""
    steps: tuple[int, ...] = (1, 4, 8, 14)
    """Decision steps (0 = the first decision) at which every candidate is executed and finished
    by the base policy."""
    n: int = 8
    """Candidates per decision state."""
    split: str = "tune"
    """Seed stream: "tune" to choose rules on, "test" to confirm them. Both are disjoint from
    the evaluation sweeps' episode seeds (another stream of `derive_seed`)."""
    seed: int = 0
    """Seeds the episodes (with `split`) and the planner's predictor."""
    max_steps: int = 300
    """Environment step budget of an episode (branches are finished within it)."""
    checkpoint: str | None = None
    """TinyWAM folder; None: the shipped reference."""
    threads: int = 1
    """Torch threads per worker."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """Planner settings (the predictor's above all); selector, N, score_all and seed are set by
    the testbed."""

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        if not self.scenes or any(s not in ("easy", "hard") for s in self.scenes):
            raise ValueError(f"scenes must be easy and/or hard, got {self.scenes}")
        if self.episodes < 1 or self.n < 2 or self.max_steps < 1 or self.threads < 1:
            raise ValueError("episodes, max_steps and threads must be >= 1 and n >= 2")
        if not self.steps or any(m < 0 for m in self.steps):
            raise ValueError(f"steps must be decision steps >= 0, got {self.steps}")

    def planner_config(self) -> PlannerConfig:
        """The base policy's planner, scoring every candidate: selector First, N = `n`."""
        return dataclasses.replace(
            self.planner, selector="first", n_candidates=self.n, score_all=True, seed=self.seed
        )

    def episode_seed(self, task: str, scene: str, index: int) -> int:
        return derive_seed(self.seed, "testbed", self.split, task, scene, index) % (2**31 - 1)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
