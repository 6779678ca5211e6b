"""``wcd testbed``: the branch-outcome testbed, built once, then any selection rule scored offline.

    wcd testbed build --out runs/testbed --testbed.split tune --workers 2
    wcd testbed build --out runs/testbed-quick --testbed.tasks drawer-close,reach \\
        --testbed.episodes 1 --testbed.steps 1,3 --testbed.scenes hard
    wcd testbed score runs/testbed                 # every rule, in seconds
    wcd testbed score runs/testbed --progress-head runs/progress-head.safetensors

Running the same build again finishes an interrupted one (group by group). Every
``--testbed.*`` option is a field of `wcd.testbed.config.TestbedConfig`. ``--progress-head``
(a head of ``wcd progress-head``, trained on the testbed's backbone) adds the demonstration
progress of the stored imagined latents, and with it the demo-progress and wcd-progress rules.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import add_config_args

if TYPE_CHECKING:
    from wcd.scores.demo_progress import ProgressHead


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd testbed``."""
    from wcd.testbed.config import TestbedConfig

    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    build = sub.add_parser("build", help="run the base policy and branch every candidate")
    build.add_argument("--out", required=True, help="testbed folder (created or finished)")
    build.add_argument("--workers", type=int, default=1, help="[default: %(default)s]")
    build.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_args(build, TestbedConfig, "testbed")
    score = sub.add_parser("score", help="score every selection rule on a built testbed")
    score.add_argument("root", help="testbed folder")
    score.add_argument("--json", default=None, help="also write the metrics to this file")
    score.add_argument(
        "--progress-head",
        default=None,
        help="a demonstration-progress head (wcd progress-head) to score the stored latents with",
    )
    score.add_argument(
        "--progress-weights",
        default="",
        help="comma-separated weights at which wcd-progress is also scored, as rules "
        "wcd-progress@W (needs --progress-head) [default: none]",
    )


def run(args: argparse.Namespace) -> int:
    return _build(args) if args.action == "build" else _score(args)


def _build(args: argparse.Namespace) -> int:
    from wcd.testbed.build import build_testbed
    from wcd.testbed.config import TestbedConfig

    config = parsed_config(TestbedConfig, args, "testbed")
    t0 = time.perf_counter()
    try:
        workers = at_least(args.workers, 1, "--workers")
        summary = build_testbed(config, args.out, workers, progress=not args.no_progress)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    built = sum(summary["built"].values())
    print(
        f"{built} decision states in {len(summary['built'])} new groups "
        f"({summary['groups']} in all) in {time.perf_counter() - t0:.0f} s; "
        f"wcd testbed score {args.out}"
    )
    return 0


def _score(args: argparse.Namespace) -> int:
    from wcd.base.atomic import atomic_write_json
    from wcd.base.jsonable import jsonable
    from wcd.testbed.score import score_lines, score_states
    from wcd.testbed.store import load_states

    t0 = time.perf_counter()
    try:
        states = load_states(args.root)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    if not states:
        raise UserError(f"{args.root} holds no decision states yet")
    weights = _weights(args.progress_weights)
    if weights and not args.progress_head:
        raise UserError("--progress-weights needs --progress-head (wcd-progress reads its scores)")
    head = _progress_head(args.root, args.progress_head) if args.progress_head else None
    try:
        result = score_states(states, head, weights)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for line in score_lines(result):
        print(line)
    print(f"scored in {time.perf_counter() - t0:.1f} s")
    if args.json:
        atomic_write_json(args.json, jsonable(result))
    return 0


def _weights(text: str) -> list[float]:
    try:
        return [float(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise UserError(f"--progress-weights takes comma-separated numbers, got {text!r}") from None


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
