"""Calibrating a protocol: Base's success per task and scene strength, then the rule.

The calibration is an ordinary sweep of the Base variant over the scenes ``hard@S`` of every
level (`wcd.eval.sweep.run_sweep`: parallel, resumable), on a sweep seed of its own, so its
episode seeds are not those of any evaluation sweep or testbed (those derive from other seeds and
streams of `wcd.base.seeds.derive_seed`). `wcd.eval.protocol` then picks each task's level.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wcd.base.scenes import scene_name
from wcd.eval.config import BASE, SweepConfig
from wcd.eval.protocol import Protocol, protocol_from_counts

CALIBRATION_SEED = 7_000_003
"""The default sweep seed of calibrations (evaluation sweeps default to 0)."""


@dataclass(frozen=True)
class CalibrateConfig:
    """What ``wcd calibrate`` measures (``--calibrate.*``)."""

    tasks: str = "mt10"
    """A task set (mt10, mt50) or comma-separated tasks the backbone knows."""
    levels: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
    """Scene strengths to try, increasing (0 easy, 1 the standard hard scene)."""
    episodes: int = 20
    """Base episodes per task and level."""
    seed: int = CALIBRATION_SEED
    """Sweep seed of the calibration episodes (keep it apart from evaluation seeds)."""
    checkpoint: str | None = None
    """TinyWAM folder, or a shipped checkpoint's name
    (`wcd.wam.tiny.checkpoint.REFERENCES`: mt10-workspace, mt10, mt50); None: the reference,
    mt10-workspace."""
    max_steps: int = 300
    """Environment step budget of an episode."""
    threads: int = 1
    """Torch threads per worker."""

    def __post_init__(self) -> None:
        if not self.levels or list(self.levels) != sorted(set(self.levels)):
            raise ValueError(f"levels must be strictly increasing, got {self.levels}")
        if any(lv < 0 for lv in self.levels):
            raise ValueError(f"levels must be >= 0, got {self.levels}")
        if self.episodes < 1:
            raise ValueError("episodes must be >= 1")

    def sweep(self) -> SweepConfig:
        """The calibration as a sweep: Base only, no scores, branching, pilot or horizons."""
        return SweepConfig(
            tasks=self.tasks,
            scenes=tuple(scene_name(lv) for lv in self.levels),
            variants=(BASE,),
            n=(1,),
            episodes=self.episodes,
            seed=self.seed,
            max_steps=self.max_steps,
            checkpoint=self.checkpoint,
            score_all=False,
            hindsight_all=False,
            pilot_seeds=0,
            expert_episodes=0,
            threads=self.threads,
        )


def counts_by_level(
    episodes: list[dict[str, Any]], cfg: CalibrateConfig, tasks: tuple[str, ...]
) -> dict[str, list[tuple[int, int]]]:
    """task -> [(successes, episodes) per level] from a calibration sweep's episode lines."""
    scenes = [scene_name(lv) for lv in cfg.levels]
    counts = {t: {s: [0, 0] for s in scenes} for t in tasks}
    for e in episodes:
        if e["variant"] != BASE or e["task"] not in counts or e["scene"] not in scenes:
            continue
        cell = counts[e["task"]][e["scene"]]
        cell[0] += int(bool(e["success"]))
        cell[1] += 1
    return {t: [(c[s][0], c[s][1]) for s in scenes] for t, c in counts.items()}


def calibrate(
    cfg: CalibrateConfig, runs: str | Path, workers: int = 1, progress: bool = True
) -> Protocol:
    """Run (or finish) the calibration sweep into `runs` and apply the rule."""
    import time

    from wcd.eval.store import ResultsStore
    from wcd.eval.sweep import resolve_sweep_tasks, run_sweep
    from wcd.wam.tiny.checkpoint import REFERENCE, weights_digest

    sweep = cfg.sweep()
    t0 = time.perf_counter()
    run_sweep(sweep, runs, workers=workers, progress=progress)
    tasks = resolve_sweep_tasks(sweep)
    counts = counts_by_level(ResultsStore(runs).episodes(), cfg, tasks)
    incomplete = [t for t, per in counts.items() if any(n < cfg.episodes for _, n in per)]
    if incomplete:
        raise RuntimeError(f"the calibration sweep in {runs} lacks episodes of {incomplete}")
    return protocol_from_counts(
        counts,
        cfg.levels,
        backbone={
            "checkpoint": cfg.checkpoint or REFERENCE,
            "weights_sha256": weights_digest(cfg.checkpoint),
        },
        calibration={
            "sweep_seed": cfg.seed,
            "episodes_per_level": cfg.episodes,
            "max_steps": cfg.max_steps,
            "fingerprint": sweep.fingerprint(),
            "seconds": round(time.perf_counter() - t0, 1),
        },
    )
