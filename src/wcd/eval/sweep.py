"""Run a sweep into a results folder, resuming whatever an earlier run of it left undone.

    from wcd.eval import SweepConfig, run_sweep
    summary = run_sweep(SweepConfig(tasks="drawer-close,reach", episodes=3, n=(4,)), "runs/quick")

Steps: check the tasks against the backbone, record the sweep (a restart must be the same
sweep), measure the scripted experts' episode lengths for the horizon groups (once), run the
pilot prefixes and every group's remaining episodes on the chosen backend with a progress bar,
then write summary.json.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from wcd.eval.config import EXPERT_BUDGET, SweepConfig, groups
from wcd.eval.runner import expert_lengths, horizon_groups, load_backbone, pilot_jobs
from wcd.eval.store import HORIZONS, PROTOCOL_COPY, SUMMARY, ResultsStore, write_json


class _LineCounter:
    """Counts the lines of a growing file by reading only what was appended."""

    def __init__(self, path: Path) -> None:
        self.path, self.offset, self.count = path, 0, 0

    def poll(self) -> int:
        if self.path.exists():
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
            self.offset += len(data)
            self.count += data.count(b"\n")
        return self.count


def resolve_sweep_tasks(sweep: SweepConfig) -> tuple[str, ...]:
    """The sweep's tasks; raises ValueError for a task the backbone was not trained on, and for
    a demonstration-progress head that does not fit the backbone (FileNotFoundError for a
    missing one), before any episode runs."""
    from wcd.envs import resolve_tasks
    from wcd.scores.demo_progress import load_progress_head

    tasks = resolve_tasks(sweep.tasks)
    backbone = load_backbone(sweep.checkpoint, sweep.threads)
    known = backbone.tasks
    unknown = [t for t in tasks if t not in known]
    if unknown:
        raise ValueError(
            f"the backbone was trained on {', '.join(known)}; not on {', '.join(unknown)}"
        )
    if sweep.planner.progress_head is not None:
        load_progress_head(sweep.planner.progress_head, backbone)
    return tasks


def check_protocol_backbone(path: str, backbone: str) -> None:
    """Refuse a protocol calibrated for other weights than `backbone` (sha256): its levels
    place that backbone's Base near half, not this one's. ValueError."""
    from wcd.eval.protocol import load_protocol

    calibrated_for = load_protocol(path).backbone.get("weights_sha256")
    if calibrated_for is not None and calibrated_for != backbone:
        raise ValueError(
            f"{path} was calibrated for the backbone with weights sha256 {calibrated_for[:12]}..., "
            f"this sweep's has {backbone[:12]}...; calibrate this one (wcd calibrate "
            "--calibrate.checkpoint ...) or pass its own protocol"
        )


def _keep_protocol(root: Path, path: str) -> None:
    """Copy the protocol into the results folder; a restart whose file changed is refused
    (the folder's episodes ran at the levels of the copy)."""
    from wcd.eval.protocol import load_protocol, write_protocol

    protocol = load_protocol(path)
    copy = root / PROTOCOL_COPY
    if not copy.exists():
        write_protocol(protocol, copy)
    elif load_protocol(copy).digest() != protocol.digest():
        raise ValueError(
            f"{path} no longer gives the levels this results folder ran at ({copy}); "
            "restore it or start a new folder"
        )


def run_sweep(
    sweep: SweepConfig,
    out: str | Path,
    backend: str = "local",
    workers: int = 1,
    progress: bool = True,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Run (or finish) `sweep` into the folder `out`; returns the summary.

    Args:
        backend: "local" (a process pool of `workers`; 0 runs everything in this process) or
            "ray" (`workers` actors at a time).
    """
    from wcd.eval.analysis import summary
    from wcd.eval.backends import Work, run_pool, run_ray, run_serial

    root = Path(out)
    store = ResultsStore(root)
    tasks = resolve_sweep_tasks(sweep)
    # the weights resolve_sweep_tasks loaded (and the in-process backend runs), hashed once
    backbone = load_backbone(sweep.checkpoint, sweep.threads).weights_sha256
    if sweep.protocol is not None:
        check_protocol_backbone(sweep.protocol, backbone)
    if not groups(sweep, tasks):  # before a folder is made for it
        raise ValueError(
            f"the sweep runs no episode: no task of {sweep.tasks!r} runs in its scenes "
            f"{', '.join(sweep.scenes)} (a protocol keeps only its own tasks, by their names)"
        )
    store.create(sweep.to_dict(), sweep.fingerprint(), backbone)
    if sweep.protocol is not None:
        _keep_protocol(root, sweep.protocol)

    if not (root / HORIZONS).exists():
        lengths = {
            t: expert_lengths(t, sweep.expert_episodes, sweep.seed, EXPERT_BUDGET) for t in tasks
        }
        write_json(root / HORIZONS, horizon_groups(lengths))

    all_groups = groups(sweep, tasks)
    done = store.done_episodes()
    remaining = [g for g in all_groups if len(done.get(g.key, ())) < sweep.episodes]
    done_pilot = store.done_pilot()
    pilots = [j for j in pilot_jobs(sweep, tasks) if j not in done_pilot]
    total = len(all_groups) * sweep.episodes + len(pilot_jobs(sweep, tasks))

    episodes_counter = _LineCounter(store.episodes_path)
    pilot_counter = _LineCounter(store.pilot_path)
    start = episodes_counter.poll() + pilot_counter.poll()
    bar = None
    if progress:
        from tqdm import tqdm

        # `initial`: the rate and ETA count only what this run does, not what a killed run did
        bar = tqdm(
            total=total, initial=start, unit="ep", desc="eval", smoothing=0.05, dynamic_ncols=True
        )
    last = [start]

    def tick() -> None:
        n = episodes_counter.poll() + pilot_counter.poll()
        if bar is not None and n > last[0]:
            bar.update(n - last[0])
        last[0] = n

    t0 = time.perf_counter()
    work = Work(sweep, remaining, pilots, root)
    if backend == "ray":
        run_ray(work, max(1, workers), tick, ray_address)
    elif backend == "local":
        if workers <= 0:
            run_serial(work, tick)
        else:
            run_pool(work, workers, tick)
    else:
        raise ValueError(f"unknown backend {backend!r}; choose local or ray")
    tick()
    if bar is not None:
        bar.close()

    result = summary(store.episodes(), {"fingerprint": sweep.fingerprint()})
    result["wall_seconds_this_run"] = time.perf_counter() - t0
    result["backend"] = backend
    result["workers"] = workers
    result["host_cpus"] = os.cpu_count()
    write_json(root / SUMMARY, result)
    return result
