"""``wcd collect``: record scripted-expert demonstrations into a LeRobotDataset v3.0 folder.

Example (the MT10 dataset the built-in WAM trains on)::

    wcd collect --root data/mt10 --collect.tasks mt10 --collect.episodes 50 --workers 2

Interrupted runs resume: run the same command again and only the missing episodes are
collected. Every ``--collect.*`` option is a field of `wcd.data.collection.CollectConfig`
(``--collect.env.*`` of `wcd.envs.EnvConfig`, ``--collect.env.hard.*`` of `HardSceneConfig`).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field

from wcd.cli import UserError
from wcd.config import add_config_args, config_from_args
from wcd.data.collection import CollectConfig


@dataclass(frozen=True)
class CollectArgs:
    """Options of ``wcd collect``."""

    root: str
    """Dataset folder (created or resumed)."""
    workers: int = min(2, os.cpu_count() or 1)
    """Worker processes (0: run in this process)."""
    no_progress: bool = False
    """Hide the progress bar."""
    collect: CollectConfig = field(default_factory=CollectConfig)
    """What to collect."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd collect``."""
    add_config_args(parser, CollectArgs)


def _build_config(args: argparse.Namespace) -> CollectArgs:
    from wcd.envs.tasks import UnknownTaskError, resolve_tasks

    try:
        opts = config_from_args(CollectArgs, args)
        resolve_tasks(opts.collect.tasks)
    except (ValueError, UnknownTaskError) as exc:  # config validation: one clear line
        raise UserError(str(exc)) from None
    return opts


def run(args: argparse.Namespace) -> int:
    """Collect; prints per-task attempts and failures, frames per second and the size on disk."""
    from wcd.data.collection import CollectError, collect
    from wcd.data.format import DatasetError
    from wcd.envs.gl import RenderBackendError

    opts = _build_config(args)
    cfg = opts.collect
    if opts.workers < 0:
        raise UserError(f"--workers must be >= 0, got {opts.workers}")
    try:
        report = collect(cfg, opts.root, workers=opts.workers, progress=not opts.no_progress)
    except (DatasetError, RenderBackendError) as exc:
        raise UserError(str(exc)) from None
    except CollectError as exc:
        print(f"wcd collect: {exc}")
        return 1
    except KeyboardInterrupt:
        print("wcd collect: interrupted; run the same command again to resume")
        return 130
    if report.already_complete:
        print(
            f"{opts.root}: already complete ({len(report.tasks)} tasks x {cfg.episodes} episodes)"
        )
        return 0
    summary = report.summary
    assert summary is not None
    print(f"{'task':<28} {'episodes':>8} {'attempts':>8} {'failed':>6} {'success':>7}")
    for task in report.tasks:
        att = summary.attempts.get(task, 0)
        fail = summary.failures.get(task, 0)
        rate = (att - fail) / att if att else 0.0
        print(f"{task:<28} {cfg.episodes:>8} {att:>8} {fail:>6} {rate:>7.0%}")
    size = sum(p.stat().st_size for p in report.root.rglob("*") if p.is_file())
    print(
        f"{summary.episodes} episodes, {summary.frames} frames in {report.root} "
        f"({size / 2**20:.1f} MiB); this run: {report.new_episodes} episodes, "
        f"{report.new_frames} frames in {report.seconds:.1f} s ({report.fps:.1f} frames/s, "
        f"{opts.workers} workers)"
    )
    return 0
