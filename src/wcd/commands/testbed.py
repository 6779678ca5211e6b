"""``wcd testbed``: the branch-outcome testbed, built once, then any selection rule scored offline.

    wcd testbed build --out runs/testbed --testbed.split tune --workers 2
    wcd testbed build --out runs/testbed-quick --testbed.tasks drawer-close,reach \\
        --testbed.episodes 1 --testbed.steps 1,3 --testbed.scenes hard
    wcd testbed score runs/testbed                 # every rule, in seconds
    wcd testbed score runs/testbed --progress_head runs/progress-head.safetensors
    wcd testbed build --out runs/step-tune --testbed.outcome chunk --testbed.episodes 6
    wcd testbed probe runs/step-tune --test runs/step-test --out runs/verifier.safetensors

Running the same build again finishes an interrupted one (group by group). Every
``--testbed.*`` option is a field of `wcd.testbed.config.TestbedConfig`. ``--progress_head``
(a head of ``wcd progress-head``, trained on the testbed's backbone) adds the demonstration
progress of the stored imagined latents, and with it the demo-progress and wcd-progress rules.

``--testbed.outcome chunk`` builds the per-step testbed (each candidate's own chunk progress at
every decision, no episodes finished). ``wcd testbed probe`` trains the foreseeability probe on a
per-step testbed's tune states and scores it on the test states (`wcd.testbed.probe`); the file
it writes is the verifier selector's (``--planner.verifier``), trained on privileged labels.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import POSITIONAL, add_config_args
from wcd.scores.verifier import VerifierConfig
from wcd.testbed.config import TestbedConfig

T = TypeVar("T")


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
    verifier: str | None = None
    """A verifier (wcd testbed probe) to score the stored candidates with, for the verifier
    rule; refused on episodes it was trained on (its JSON records them since `tune_episodes`)."""


@dataclass(frozen=True)
class ProbeArgs:
    """Options of ``wcd testbed probe``."""

    tune: str = field(metadata=POSITIONAL)
    """Per-step testbed to train on (its tune split)."""
    test: str
    """Per-step testbed to score on (its test split)."""
    out: str | None = None
    """Write the verifier here (NAME.safetensors and NAME.json)."""
    json: str | None = None
    """Also write the metrics to this file."""
    ablation: bool = False
    """Also train on each feature group alone and on all but each (which features carry it)."""
    threads: int = 1
    """Torch threads."""
    verifier: VerifierConfig = field(default_factory=VerifierConfig)
    """The verifier's network and training."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd testbed``."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION")
    sub.required = True
    build = sub.add_parser("build", help="run the base policy and branch every candidate")
    add_config_args(build, BuildArgs)
    score = sub.add_parser("score", help="score every selection rule on a built testbed")
    add_config_args(score, ScoreArgs)
    probe = sub.add_parser(
        "probe", help="train the foreseeability probe (a verifier) on tune states, score on test"
    )
    add_config_args(probe, ProbeArgs)


def run(args: argparse.Namespace) -> int:
    return {"build": _build, "score": _score, "probe": _probe}[args.action](args)


def _build(args: argparse.Namespace) -> int:
    from wcd.testbed.build import build_testbed

    opts = parsed_config(BuildArgs, args)
    t0 = time.perf_counter()
    try:
        workers = at_least(opts.workers, 1, "--workers")
        summary = build_testbed(opts.testbed, opts.out, workers, progress=not opts.no_progress)
    except (ValueError, FileNotFoundError) as exc:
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
    from wcd.scores.demo_progress import load_progress_head
    from wcd.scores.verifier import load_verifier, read_verifier
    from wcd.testbed.probe import check_disjoint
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
    # the heads are checked against the backbone the testbed was built with (loaded once)
    model = _backbone(opts.root) if opts.progress_head or opts.verifier else None
    head = _checked(load_progress_head, opts.progress_head, model) if opts.progress_head else None
    verifier = _checked(load_verifier, opts.verifier, model) if opts.verifier else None
    try:
        if opts.verifier:
            trained_on = read_verifier(opts.verifier)[1].get("tune_episodes", [])
            check_disjoint(trained_on, [s.episode for s in states])
        result = score_states(states, head, weights, verifier)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for line in score_lines(result):
        print(line)
    print(f"scored in {time.perf_counter() - t0:.1f} s")
    if opts.json:
        atomic_write_json(opts.json, jsonable(result))
    return 0


def _checked(load: Callable[[str, Any], T], path: str, model: Any) -> T:
    """`load(path, model)`, its errors as the user's."""
    try:
        return load(path, model)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None


def _checkpoint(root: str) -> str | None:
    from wcd.testbed.store import testbed_checkpoint

    try:
        return testbed_checkpoint(root)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None


def _backbone(root: str) -> Any:
    from wcd.testbed.store import testbed_backbone

    try:
        return testbed_backbone(root)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None


def _probe(args: argparse.Namespace) -> int:
    import torch

    from wcd.base.atomic import atomic_write_json
    from wcd.base.jsonable import jsonable
    from wcd.scores.verifier import save_verifier
    from wcd.testbed.probe import (
        ablation,
        check_disjoint,
        evaluate,
        probe_data,
        probe_lines,
        train_verifier,
    )
    from wcd.testbed.store import testbed_weights

    opts = parsed_config(ProbeArgs, args)
    torch.set_num_threads(at_least(opts.threads, 1, "--threads"))
    t0 = time.perf_counter()
    tasks = _testbed_tasks(opts.tune, opts.test)
    try:
        tune = probe_data(_per_step_states(opts.tune), tasks)
        test = probe_data(_per_step_states(opts.test), tasks)
        check_disjoint(tune.episodes, test.episodes)
        verifier, history = train_verifier(tune, tasks, opts.verifier, progress=True)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    result: dict = {"tune_states": len(tune), "test_states": len(test), "history": history}
    result["test"] = evaluate(verifier, test)
    if opts.ablation:
        result["ablation"] = ablation(tune, test, tasks, opts.verifier)
    for line in probe_lines(result):
        print(line)
    print(f"trained and scored in {time.perf_counter() - t0:.0f} s")
    if opts.out:
        extra = {
            "tune": opts.tune,
            "test": opts.test,
            "test_metrics": jsonable(result["test"]),
            "tune_episodes": sorted(set(tune.episodes)),
        }
        verifier.backbone_sha256 = testbed_weights(opts.tune)
        try:
            save_verifier(verifier, opts.out, opts.verifier, extra)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if opts.json:
        atomic_write_json(opts.json, jsonable(result))
    return 0


def _per_step_states(root: str) -> list:
    from wcd.testbed.store import load_states

    try:
        states = load_states(root)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    if not states:
        raise UserError(f"{root} holds no decision states yet")
    if any(s.finished for s in states):
        raise UserError(
            f"{root} is an eventual-success testbed; the probe needs --testbed.outcome chunk"
        )
    return states


def _testbed_tasks(*roots: str) -> tuple[str, ...]:
    """The task list of the backbone the testbeds were built with (one backbone)."""
    from wcd.testbed.store import testbed_weights

    checkpoints = {_checkpoint(root) for root in roots}
    weights = {testbed_weights(root) for root in roots}
    if len(checkpoints) != 1 or len(weights) != 1:
        raise UserError(
            f"the testbeds were built with different backbones: {sorted(map(str, checkpoints))}"
            f" (weights {sorted(str(w)[:12] for w in weights)})"
        )
    tasks = getattr(_backbone(roots[0]), "tasks", None)
    if not tasks:
        raise UserError("the verifier needs a backbone with a task list")
    return tuple(tasks)
