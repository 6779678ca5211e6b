"""What a sweep runs: tasks x scenes x variants x N x seed groups, and the episode seeds.

A *group* is one (task, scene, variant, N, seed group): its episodes run in order in one worker,
because the online predictor and its replay buffer carry over between the episodes of a task
(paper Section 3.4). Groups are independent of each other and run in parallel.

Episode seeds depend on (sweep seed, task, scene, seed group, index) and never on the variant or
N, so every variant meets the same initial states and scenes: comparisons are paired by seed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any

from wcd.base.scenes import canonical_scene, scene_strength
from wcd.base.seeds import derive_seed
from wcd.config import LATER, stored_dict
from wcd.eval.protocol import PROTOCOL_SCENE, Protocol, load_protocol
from wcd.planner import PlannerConfig
from wcd.scores.registry import reads_head
from wcd.select import SELECTORS, make_selector

BASE = "base"
"""The base policy: a single sampled candidate (Random-N with N forced to 1)."""

# variant -> (selector, whether N is forced to 1): Base, then one variant per registered selector
VARIANTS: dict[str, tuple[str, bool]] = {
    BASE: ("random", True),
    **{name: (name, False) for name, cls in SELECTORS.items() if cls.variant},
}
"""The paper's Table 4 variants plus Base (N = 1) and the privileged Oracle-N."""

DEFAULT_VARIANTS: tuple[str, ...] = (
    BASE,
    *(name for name, cls in SELECTORS.items() if cls.variant and cls.in_default_sweep),
)
"""What a sweep runs when it names no variants: the paper's, the oracles and Action-magnitude
(the selectors added later run only when named, `Selector.in_default_sweep`)."""

VARIANT_LABELS: dict[str, str] = {
    BASE: "Base (N=1)",
    **{name: cls.label for name, cls in SELECTORS.items() if cls.variant},
}


def variant_key(variant: str) -> tuple[int, str]:
    """Sort key of a variant name: the order of `VARIANTS`, then "all", then others by name."""
    known = [*VARIANTS, "all"]
    return (known.index(variant) if variant in known else len(known), variant)


EXPERT_BUDGET = 500
"""Step budget of the scripted-expert episodes that define the horizon groups."""


@dataclass(frozen=True)
class SweepConfig:
    """One evaluation sweep; stored as sweep.json beside its results."""

    tasks: str = "mt10"
    """A task set (mt10, mt50) or comma-separated tasks; each must be one the backbone knows."""
    scenes: tuple[str, ...] = ("hard",)
    """Scenes to evaluate: easy, hard, hard@S (a hard scene at strength S,
    `HardSceneConfig.at_strength`) and protocol (each task at its level in `protocol`)."""
    variants: tuple[str, ...] = DEFAULT_VARIANTS
    """Variants: base, random, action, surprisal, predictor, wcd, oracle, oracle-progress,
    magnitude by default; also demo-progress, wcd-progress and lookahead (with
    planner.progress_head), coherence, motion, consensus-action, consensus-latent,
    lookahead-motion, and verifier (with planner.verifier)."""
    n: tuple[int, ...] = (8,)
    """Candidate counts N for every variant but base (base always samples one); N = 1 of a
    non-base variant is skipped, since it is Base."""
    episodes: int = 20
    """Episodes per group (run in order; the predictor carries over between them)."""
    seed_groups: int = 1
    """Seed groups per (task, scene, variant, N): each runs its own episode seeds with a fresh
    predictor, from the same initial weights and minibatch stream as the other groups (the
    planner's seed is the sweep's), so the groups differ by their episodes only."""
    seed: int = 0
    """Sweep seed: the episode seeds and the predictors' initial weights derive from it."""
    max_steps: int = 300
    """Environment step budget of an episode."""
    checkpoint: str | None = None
    """TinyWAM folder (model.safetensors + config.json), or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
    score_all: bool = True
    """Compute every score (surprisal, effort, predictor) at every step, whatever the variant
    uses, for the selection-quality analysis. Does not change any decision."""
    hindsight_all: bool = True
    """Branch the simulator at every decision step of every variant to measure each
    candidate's hindsight error (Oracle-N always does). Does not change any decision."""
    pilot_seeds: int = 4
    """Pilot: episodes per task and scene branched at each prefix (0: no pilot)."""
    pilot_prefixes: tuple[int, ...] = (1, 3, 6)
    """Pilot: decision steps run by Base before the branch point."""
    pilot_n: int = 8
    """Pilot: candidates executed from each prefix."""
    expert_episodes: int = 10
    """Scripted-expert episodes per task for the horizon groups H1/H2/H3 (easy scenes, a step
    budget of `EXPERT_BUDGET` whatever `max_steps` is)."""
    threads: int = 1
    """Torch threads per worker (workers x threads should not exceed the cores)."""
    protocol: str | None = field(default=None, metadata=LATER)
    """A protocol file (`wcd calibrate`): the scene ``protocol`` runs each task at the scene
    strength calibrated for it, and skips the tasks it leaves out."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """Planner settings shared by all variants (selector, N and score_all are set per variant,
    the seed by `seed`)."""

    def __post_init__(self) -> None:
        bad = [v for v in self.variants if v not in VARIANTS]
        if bad:
            raise ValueError(f"unknown variants {bad}; choose from {', '.join(VARIANTS)}")
        if not self.variants:
            raise ValueError("no variants")
        if self.planner.progress_head is None:
            headless = [
                v
                for v in self.variants
                if reads_head(make_selector(VARIANTS[v][0]).needs(True), "progress")
            ]
            if headless:
                raise ValueError(
                    f"variants {', '.join(headless)} read a demonstration-progress head: pass "
                    "--sweep.planner.progress_head FILE (written by wcd progress-head)"
                )
        if self.planner.verifier is None:
            unverified = [
                v for v in self.variants if "verifier" in make_selector(VARIANTS[v][0]).needs(True)
            ]
            if unverified:
                raise ValueError(
                    f"variants {', '.join(unverified)} read a verifier: pass "
                    "--sweep.planner.verifier FILE (written by wcd testbed probe)"
                )
        if not self.scenes:
            raise ValueError("no scenes")
        for scene in self.scenes:
            if scene != PROTOCOL_SCENE:
                canonical_scene(scene)
        if (PROTOCOL_SCENE in self.scenes) != (self.protocol is not None):
            raise ValueError(
                "the scene 'protocol' and --sweep.protocol FILE go together: pass both "
                "(--sweep.scenes protocol --sweep.protocol FILE) or neither"
            )
        if any(n < 1 for n in self.n) or not self.n:
            raise ValueError(f"candidate counts must be >= 1, got {self.n}")
        for name in ("variants", "scenes", "n"):
            values = getattr(self, name)
            if len(set(values)) != len(values):  # a group run twice under one key
                raise ValueError(f"{name} lists a value twice: {values}")
        selecting = [v for v in self.variants if not VARIANTS[v][1]]
        if selecting and max(self.n) < 2:
            raise ValueError(
                f"variants {', '.join(selecting)} choose among candidates: give an N >= 2 "
                f"(--sweep.n), got {self.n} (N = 1 is Base's)"
            )
        if self.episodes < 1 or self.seed_groups < 1 or self.max_steps < 1:
            raise ValueError("episodes, seed_groups and max_steps must be >= 1")
        if self.pilot_seeds < 0 or self.pilot_n < 1 or any(p < 0 for p in self.pilot_prefixes):
            raise ValueError("pilot_seeds must be >= 0, pilot_n >= 1 and prefixes >= 0")
        if self.threads < 1 or self.expert_episodes < 0:
            raise ValueError("threads must be >= 1 and expert_episodes >= 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def env_scene(self, task: str, scene: str) -> str:
        """The environment's scene for `task` in the sweep's `scene` (the protocol's level)."""
        if scene != PROTOCOL_SCENE:
            return scene
        assert self.protocol is not None  # __post_init__
        return load_protocol_cached(self.protocol).scene_for(task)

    def tasks_in(self, scene: str, tasks: tuple[str, ...]) -> tuple[str, ...]:
        """The tasks that run in `scene`: all, but for the protocol only those it keeps."""
        if scene != PROTOCOL_SCENE:
            return tasks
        assert self.protocol is not None
        kept = load_protocol_cached(self.protocol).tasks
        return tuple(t for t in tasks if t in kept)

    @property
    def strongest(self) -> float:
        """The strongest scene strength any episode of the sweep asks its environment for."""
        levels = [1.0]
        for scene in self.scenes:
            if scene == PROTOCOL_SCENE:
                assert self.protocol is not None
                levels.append(load_protocol_cached(self.protocol).strongest)
            else:
                levels.append(scene_strength(scene))
        return max(levels)

    def fingerprint(self) -> str:
        """A hash of everything that decides the results (threads excluded: same numbers).
        Fields added since the first sweeps count only when they are set (`stored_dict`), so
        a sweep keeps its fingerprint across versions."""
        data = stored_dict(self)
        data.pop("threads")
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True, order=True)
class Group:
    """A (task, scene, variant, N, seed group) whose episodes run in order."""

    task: str
    scene: str
    variant: str
    n: int
    seed_group: int

    @property
    def key(self) -> str:
        return f"{self.task}|{self.scene}|{self.variant}|n{self.n}|g{self.seed_group}"

    @property
    def filename(self) -> str:
        return self.key.replace("|", "__")

    def planner_config(self, sweep: SweepConfig) -> PlannerConfig:
        selector, _ = VARIANTS[self.variant]
        return dataclasses.replace(
            sweep.planner,
            selector=selector,  # type: ignore[arg-type]
            n_candidates=self.n,
            # one candidate has nothing to rank: Base computes no scores
            score_all=sweep.score_all and self.n > 1,
            seed=sweep.seed,
        )

    def branches(self, sweep: SweepConfig) -> bool:
        """Whether every decision step is branched for hindsight errors."""
        selector, _ = VARIANTS[self.variant]
        return SELECTORS[selector].privileged or (sweep.hindsight_all and self.n > 1)


def load_protocol_cached(path: str) -> Protocol:
    """`load_protocol`, once per process and version of the file (workers ask for it at every
    group); a file rewritten since is read again, never its old levels."""
    try:
        stat = os.stat(path)
    except OSError:
        return load_protocol(path)  # its own error for a missing file
    return _load_protocol_version(path, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _load_protocol_version(path: str, mtime_ns: int, size: int) -> Protocol:
    return load_protocol(path)


def episode_seed(sweep: SweepConfig, task: str, scene: str, seed_group: int, index: int) -> int:
    """The seed of episode `index` of a seed group: the same for every variant and N."""
    return derive_seed(sweep.seed, "eval-episode", task, scene, seed_group, index) % (2**31 - 1)


def groups(sweep: SweepConfig, tasks: tuple[str, ...]) -> list[Group]:
    """Every group of the sweep, longest first within a task (Oracle branches every step)."""
    out: list[Group] = []
    for task in tasks:
        for scene in sweep.scenes:
            if task not in sweep.tasks_in(scene, tasks):
                continue
            for variant in sweep.variants:
                _, single = VARIANTS[variant]
                counts = (1,) if single else tuple(n for n in sweep.n if n > 1)
                for n in counts:
                    for g in range(sweep.seed_groups):
                        out.append(Group(task, scene, variant, n, g))
    # expensive groups first so that the last worker is not left with the longest group
    cost = {"oracle": 3, "oracle-progress": 3, "wcd": 2, "wcd-progress": 2, "surprisal": 2}
    return sorted(out, key=lambda gr: (-cost.get(gr.variant, 1) * gr.n, gr))
