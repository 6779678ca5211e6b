"""``wcd testbed``: the branch-outcome testbed, built once, then any selection rule scored offline.

    wcd testbed build --out runs/testbed --testbed.split tune --workers 2
    wcd testbed build --out runs/testbed-quick --testbed.tasks drawer-close,reach \\
        --testbed.episodes 1 --testbed.steps 1,3 --testbed.scenes hard
    wcd testbed score runs/testbed                 # every rule, in seconds
    wcd testbed score runs/testbed --progress_head runs/progress-head.safetensors

Running the same build again finishes an interrupted one (group by group). Every
``--testbed.*`` option is a field of `wcd.testbed.config.TestbedConfig`. ``--progress_head``
(a head of ``wcd progress-head``, trained on the testbed's backbone) adds the demonstration
progress of the stored imagined latents, and with it the demo-progress and wcd-progress rules.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import POSITIONAL, add_config_args
from wcd.testbed.config import TestbedConfig

if TYPE_CHECKING:
    from wcd.scores.demo_progress import ProgressHead


@dataclass(frozen=True)
class BuildArgs:
    """Options of ``wcd testbed build``."""

    out: str
    """Testbed folder (created or finished)."""
    workers: int = 1
    """Worker processes."""
    no_progress: bool = False
    """No progress bar."""
    testbed: TestbedConfig = field(default_factory=TestbedConfig)
    """What the testbed holds."""


@dataclass(frozen=True)
class ScoreArgs:
    """Options of ``wcd testbed score``."""

    root: str = field(metadata=POSITIONAL)
    """Testbed folder."""
    json: str | None = None
    """Also write the metrics to this file."""
    progress_head: str | None = None
    """A demonstration-progress head (wcd progress-head) to score the stored latents with."""
    progress_weights: tuple[float, ...] = ()
    """Weights at which wcd-progress is also scored, as rules wcd-progress@W (needs
    progress_head)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd testbed``."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    build = sub.add_parser("build", help="run the base policy and branch every candidate")
    add_config_args(build, BuildArgs)
    score = sub.add_parser("score", help="score every selection rule on a built testbed")
    add_config_args(score, ScoreArgs)


def run(args: argparse.Namespace) -> int:
    return _build(args) if args.action == "build" else _score(args)


def _build(args: argparse.Namespace) -> int:
    from wcd.testbed.build import build_testbed

    opts = parsed_config(BuildArgs, args)
    t0 = time.perf_counter()
    try:
        workers = at_least(opts.workers, 1, "--workers")
        summary = build_testbed(opts.testbed, opts.out, workers, progress=not opts.no_progress)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    built = sum(summary["built"].values())
    print(
        f"{built} decision states in {len(summary['built'])} new groups "
        f"({summary['groups']} in all) in {time.perf_counter() - t0:.0f} s; "
        f"wcd testbed score {opts.out}"
    )
    return 0


def _score(args: argparse.Namespace) -> int:
    from wcd.base.atomic import atomic_write_json
    from wcd.base.jsonable import jsonable
    from wcd.testbed.score import score_lines, score_states
    from wcd.testbed.store import load_states

    opts = parsed_config(ScoreArgs, args)
    t0 = time.perf_counter()
    try:
        states = load_states(opts.root)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    if not states:
        raise UserError(f"{opts.root} holds no decision states yet")
    weights = list(opts.progress_weights)
    if weights and not opts.progress_head:
        raise UserError("--progress_weights needs --progress_head (wcd-progress reads its scores)")
    head = _progress_head(opts.root, opts.progress_head) if opts.progress_head else None
    try:
        result = score_states(states, head, weights)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for line in score_lines(result):
        print(line)
    print(f"scored in {time.perf_counter() - t0:.1f} s")
    if opts.json:
        atomic_write_json(opts.json, jsonable(result))
    return 0


def _progress_head(root: str, path: str) -> ProgressHead:
    """The head at `path`, checked against the backbone the testbed at `root` was built with."""
    import json
    from pathlib import Path

    from wcd.eval.runner import load_backbone
    from wcd.scores.demo_progress import load_progress_head
    from wcd.testbed.build import CONFIG

    checkpoint = json.loads((Path(root) / CONFIG).read_text()).get("checkpoint")
    try:
        return load_progress_head(path, load_backbone(checkpoint))
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None
