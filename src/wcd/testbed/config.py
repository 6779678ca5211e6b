"""What a testbed holds: which tasks and scenes, how many episodes, where they branch, and what
it records of each branch (its finished episode, or its own chunk's progress)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

from wcd.base.seeds import derive_seed
from wcd.config import LATER
from wcd.planner import PlannerConfig

SPLITS = ("tune", "test")
_DEFAULT_STEPS = (1, 4, 8, 14)
OUTCOMES = ("episode", "chunk")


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
    steps: tuple[int, ...] = _DEFAULT_STEPS
    """outcome "episode": the decision steps (0 = the first decision) at which every candidate
    is executed and finished by the base policy."""
    outcome: Literal["episode", "chunk"] = field(default="episode", metadata=LATER)
    """What a branch records: "episode", whether its episode, finished by the base policy,
    succeeded (eventual success; N episodes a state); "chunk", the progress of the candidate's
    own chunk (the per-step testbed; N chunks a state, at every `every`-th decision step)."""
    every: int = field(default=1, metadata=LATER)
    """outcome "chunk": branch at every this many decision steps (1: at every decision)."""
    then_base: int = field(default=0, metadata=LATER)
    """outcome "chunk": also run this many base-policy chunks after each candidate's chunk and
    record the progress at their end (`lookahead_progress`); 0: the candidate's chunk only."""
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
    """TinyWAM folder, or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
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
        if self.outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {OUTCOMES}, got {self.outcome!r}")
        if self.every < 1 or self.then_base < 0:
            raise ValueError(
                f"every must be >= 1 and then_base >= 0, got {self.every}, {self.then_base}"
            )
        if self.outcome == "episode" and (self.every != 1 or self.then_base):
            raise ValueError('every and then_base are settings of outcome "chunk"')
        if self.outcome == "chunk" and self.steps != _DEFAULT_STEPS:
            raise ValueError(
                'steps is a setting of outcome "episode"; outcome "chunk" branches at every '
                "`every`-th decision step"
            )

    def branches_at(self, step: int) -> bool:
        """Whether the testbed branches at decision step `step`."""
        if self.outcome == "chunk":
            return step % self.every == 0
        return step in self.steps

    def planner_config(self) -> PlannerConfig:
        """The base policy's planner, scoring every candidate: selector First, N = `n`, and no
        exploration (its random picks would make the episodes another policy's than Base's)."""
        return dataclasses.replace(
            self.planner,
            selector="first",
            n_candidates=self.n,
            score_all=True,
            seed=self.seed,
            exploration=0.0,
        )

    def episode_seed(self, task: str, scene: str, index: int) -> int:
        return derive_seed(self.seed, "testbed", self.split, task, scene, index) % (2**31 - 1)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
