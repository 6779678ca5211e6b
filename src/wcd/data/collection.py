"""Scripted-expert demonstration collection: parallel, resumable, successful episodes only.

The work is a fixed grid of *slots*: ``episodes`` slots per task. Slot k of a task is filled by
the first successful attempt j = 0, 1, ... whose episode seed is derived from (config seed, task
name, k, j); failed attempts are counted, not kept. Whether slot k is an easy or hard scene is
fixed by k and the hard fraction (``floor((k+1) f) - floor(k f)``, so exactly ``floor(n f)``
hard episodes per task, spread evenly). Each slot is therefore a deterministic function of the
config, and a finished slot is one atomically written staging file (`wcd.data.writer`): a rerun
of the same command skips the slots already staged and fills the rest, and the final dataset is
the same whichever workers ran, in whatever order, with however many interruptions.

Workers are spawned processes (each with its own OpenGL context and environments); the parent
only schedules slots, shows a tqdm progress bar and finally writes the dataset files.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing as mp
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wcd.data import format as fmt
from wcd.data import writer
from wcd.data.styles import StyleConfig, draw_style
from wcd.envs.metaworld import EnvConfig


@dataclass(frozen=True)
class CollectConfig:
    """What to collect. Every field but `workers` fixes the dataset's content."""

    tasks: str = "mt10"
    """A task set (mt10, mt50) or comma-separated Meta-World task names."""
    episodes: int = 50
    """Successful episodes per task."""
    hard_fraction: float = 0.3
    """Fraction of each task's episodes in hard (randomized) scenes, in [0, 1]."""
    noise_scale: float = 0.2
    """DART noise: standard deviation added to every executed action component ([-1, 1] units)."""
    noise_correlation: float = 0.0
    """AR(1) correlation of the action noise across steps (0: independent per step)."""
    style: StyleConfig = field(default_factory=StyleConfig)
    """Expert styles: each episode's demonstrator bends the expert's labels its own way (fading
    detours, slower motion), so one state is followed by several motions (`wcd.data.styles`)."""
    max_attempts: int = 20
    """Attempts per slot before giving up on it (a task whose expert keeps failing)."""
    seed: int = 0
    """Base seed of every episode seed, scene and noise stream."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Camera, image size, step budget, goal markers and hard-scene factors."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.hard_fraction <= 1.0:
            raise ValueError(f"hard_fraction must be in [0, 1], got {self.hard_fraction}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes}")
        if self.noise_scale < 0:
            raise ValueError(f"noise_scale must be non-negative, got {self.noise_scale}")
        if not 0.0 <= self.noise_correlation < 1.0:
            raise ValueError(f"noise_correlation must be in [0, 1), got {self.noise_correlation}")
        if self.max_attempts < 1:
            raise ValueError("max_attempts must be at least 1")
        if not self.env.image:
            raise ValueError("collection records images: env.image must be true")


def is_hard(slot: int, fraction: float) -> bool:
    """Whether slot `slot` is a hard scene: exactly floor(n * fraction) of slots 0..n-1 are."""
    return int(np.floor((slot + 1) * fraction + 1e-9)) - int(np.floor(slot * fraction + 1e-9)) == 1


def style_rng(seed: int) -> np.random.Generator:
    """The stream an episode's style is drawn from (apart from its scene and noise streams)."""
    return np.random.default_rng([int(seed), 0x57E1])


def episode_seed(base: int, task: str, slot: int, attempt: int) -> int:
    """The seed of attempt `attempt` at slot `slot` of `task` (31 bits)."""
    seq = np.random.SeedSequence([int(base), zlib.crc32(task.encode()), int(slot), int(attempt)])
    return int(seq.generate_state(1)[0] & 0x7FFFFFFF)


@dataclass(frozen=True)
class SlotResult:
    """What a worker reports for one slot."""

    task: str
    """The slot's task."""
    slot: int
    """The slot's index within the task."""
    success: bool
    """Whether an attempt succeeded (and was staged)."""
    attempts: int
    """Attempts made, the successful one included."""
    frames: int
    """Frames of the staged episode (T + 1), 0 on failure."""


# per-worker environments, reused across slots of the same task
_ENVS: dict[str, Any] = {}
_MAX_ENVS = 6


def _worker_env(task: str, env_cfg: EnvConfig) -> Any:
    from wcd.envs.metaworld import MetaWorldEnv

    if task not in _ENVS:
        if len(_ENVS) >= _MAX_ENVS:  # bound GL contexts and memory on mt50
            _ENVS.pop(next(iter(_ENVS))).close()
        _ENVS[task] = MetaWorldEnv(task, config=env_cfg)
    return _ENVS[task]


def collect_slot(root: str, cfg: CollectConfig, task: str, slot: int) -> SlotResult:
    """Fill one slot: attempts until an expert episode succeeds, then stage it."""
    from wcd.data.rollout import run_expert_episode

    env = _worker_env(task, cfg.env)
    scene = "hard" if is_hard(slot, cfg.hard_fraction) else "easy"
    for attempt in range(cfg.max_attempts):
        seed = episode_seed(cfg.seed, task, slot, attempt)
        ep = run_expert_episode(
            env,
            seed=seed,
            scene=scene,
            noise_scale=cfg.noise_scale,
            noise_correlation=cfg.noise_correlation,
            style=draw_style(cfg.style, style_rng(seed)),
        )
        if ep.success:
            writer.write_staged(
                Path(root), slot, ep, cfg.env.camera, attempts=attempt + 1, failures=attempt
            )
            return SlotResult(task, slot, True, attempt + 1, ep.length + 1)
    return SlotResult(task, slot, False, cfg.max_attempts, 0)


def _config_record(cfg: CollectConfig) -> dict[str, Any]:
    import json

    from wcd.config import to_dict

    # through JSON, so that a record compares equal to the one read back from disk
    return json.loads(json.dumps(to_dict(cfg)))


@dataclass
class CollectReport:
    """The outcome of `collect` (this run and, for counts, the whole dataset)."""

    root: Path
    tasks: list[str]
    episodes_per_task: int
    new_episodes: int = 0
    new_frames: int = 0
    seconds: float = 0.0
    resumed_episodes: int = 0
    attempts: dict[str, int] = field(default_factory=dict)
    failures: dict[str, int] = field(default_factory=dict)
    gave_up: list[tuple[str, int]] = field(default_factory=list)
    complete: bool = False
    already_complete: bool = False
    summary: writer.DatasetSummary | None = None

    @property
    def fps(self) -> float:
        """Recorded frames per second of wall time in this run."""
        return self.new_frames / self.seconds if self.seconds > 0 else 0.0


class CollectError(RuntimeError):
    """Collection stopped (a worker died, or slots could not be filled); rerun to resume."""


def check_root(root: Path, cfg: CollectConfig) -> str:
    """'new', 'resume' or 'complete'; raises DatasetError for a folder that is not ours."""
    record = _config_record(cfg)
    cfg_path = root / fmt.COLLECT_CONFIG
    if not root.exists() or (root.is_dir() and not any(root.iterdir())):
        return "new"
    if not root.is_dir():
        raise fmt.DatasetError(f"{root} exists and is not a folder")
    if not cfg_path.exists():
        raise fmt.DatasetError(
            f"{root} is not empty and holds no {fmt.COLLECT_CONFIG}: not a WCD dataset folder; "
            "choose a new or empty folder"
        )
    # fields added since the folder was collected, nested ones too, read as their defaults
    saved = _with_defaults(fmt.read_json(cfg_path), _config_record(CollectConfig()))
    if saved != record:
        diff = sorted(k for k in set(saved) | set(record) if saved.get(k) != record.get(k))
        raise fmt.DatasetError(
            f"{root} was collected with a different config (fields differ: {', '.join(diff)}); "
            "rerun with the same options or choose a new folder"
        )
    if (root / "meta" / "info.json").exists():
        fmt.read_json(root / "meta" / "info.json")  # corrupt -> DatasetError
        return "complete"
    return "resume"


def _with_defaults(saved: Any, defaults: Any) -> Any:
    """`saved` with every field of `defaults` it lacks, at any depth (maps within maps)."""
    if not (isinstance(saved, dict) and isinstance(defaults, dict)):
        return saved
    return {
        **defaults,
        **{k: _with_defaults(v, defaults.get(k)) for k, v in saved.items()},
    }


def _run_pool(
    todo: list[tuple[str, int]],
    root: str,
    cfg: CollectConfig,
    workers: int,
    record: Callable[[SlotResult], None],
    report: CollectReport,
    total: int,
) -> None:
    """Run the slots in `todo` on `workers` spawned processes, calling `record` per result."""
    ctx = mp.get_context("spawn")  # GL contexts do not survive fork
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    futures = [pool.submit(collect_slot, root, cfg, t, s) for t, s in todo]
    clean = False
    try:
        for fut in cf.as_completed(futures):
            record(fut.result())
        clean = True
    except cf.process.BrokenProcessPool:
        raise CollectError(
            f"a worker process died; {report.resumed_episodes + report.new_episodes} of {total} "
            f"episodes are staged in {root}. Run the same command again to resume"
        ) from None
    finally:
        if not clean:
            # interrupted (Ctrl-C, a dead worker, an error): stop now rather than finishing the
            # queue; episodes being written are lost whole, never half (atomic staging)
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=clean, cancel_futures=not clean)


def collect(
    cfg: CollectConfig,
    root: str | Path,
    workers: int = 1,
    progress: bool = True,
    on_slot: Callable[[SlotResult], None] | None = None,
) -> CollectReport:
    """Collect `cfg` into `root` (new, or resumed from an interrupted run).

    Raises DatasetError for a folder that is not a matching WCD dataset, CollectError when a
    worker dies or slots exhaust their attempts (what was staged is kept; rerun to resume).
    """
    from tqdm import tqdm

    from wcd.envs.tasks import resolve_tasks

    root = Path(root)
    tasks = list(resolve_tasks(cfg.tasks))
    report = CollectReport(root, tasks, cfg.episodes)
    state = check_root(root, cfg)
    if state == "complete":
        report.complete = report.already_complete = True
        return report
    root.mkdir(parents=True, exist_ok=True)
    fmt.write_json(root / fmt.COLLECT_CONFIG, _config_record(cfg))
    writer.clean_partial(root)

    todo: list[tuple[str, int]] = []
    for task in tasks:
        for slot in range(cfg.episodes):
            path = writer.staged_path(root, task, slot)
            if path.exists():
                writer.read_staged_meta(path)  # corrupt staging -> DatasetError
                report.resumed_episodes += 1
            else:
                todo.append((task, slot))

    bar = tqdm(
        total=len(tasks) * cfg.episodes,
        initial=report.resumed_episodes,
        desc="collect",
        unit="ep",
        disable=not progress,
        dynamic_ncols=True,
    )
    start = time.perf_counter()

    def record(res: SlotResult) -> None:
        report.attempts[res.task] = report.attempts.get(res.task, 0) + res.attempts
        fails = res.attempts - int(res.success)
        report.failures[res.task] = report.failures.get(res.task, 0) + fails
        if res.success:
            report.new_episodes += 1
            report.new_frames += res.frames
            bar.update(1)
        else:
            report.gave_up.append((res.task, res.slot))
        bar.set_postfix(failed=sum(report.failures.values()), refresh=False)
        if on_slot is not None:
            on_slot(res)

    try:
        if workers <= 0:  # in-process (debugging)
            for task, slot in todo:
                record(collect_slot(str(root), cfg, task, slot))
        elif todo:
            _run_pool(todo, str(root), cfg, workers, record, report, len(tasks) * cfg.episodes)
    finally:
        report.seconds = time.perf_counter() - start
        bar.close()

    if report.gave_up:
        task, slot = report.gave_up[0]
        raise CollectError(
            f"{len(report.gave_up)} slots found no successful episode in {cfg.max_attempts} "
            f"attempts (e.g. {task} slot {slot}); raise --collect.max_attempts or lower "
            "--collect.noise_scale, then rerun to resume"
        )
    report.summary = writer.finalize(
        root,
        tasks,
        cfg.episodes,
        cfg.env.camera,
        cfg.env.height,
        cfg.env.width,
        extra_info={
            "tasks": tasks,
            "hard_fraction": cfg.hard_fraction,
            "noise_scale": cfg.noise_scale,
            "style": _config_record(cfg)["style"],
        },
    )
    report.complete = True
    return report


def replace_env(cfg: CollectConfig, **env_changes: Any) -> CollectConfig:
    """`cfg` with some `EnvConfig` fields changed."""
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, **env_changes))
