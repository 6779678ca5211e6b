"""``wcd eval``: a sweep of the paper's experiments into a results folder.

    wcd eval --out runs/mt10-hard --workers 2                     # MT10, Hard, 7 variants, N = 8
    wcd eval --config v2-hard --out runs/sweep-v2-hard --workers 2  # a named sweep
    wcd eval --config quick --out runs/quick --sweep.episodes 1   # a named sweep, overridden
    wcd eval --list_configs                                       # the named sweeps
    wcd eval --out runs/mt10-hard --backend ray --workers 8        # one Ray actor per group

Running the same command again continues an interrupted sweep: finished episodes are skipped
and each group resumes from its saved online state. Every ``--sweep.*`` option is a field of
`wcd.eval.SweepConfig`; ``--sweep.planner.*`` sets the planner shared by all variants.
``--config NAME`` starts from the named sweep of `wcd.eval.experiments.EXPERIMENTS` instead of
the defaults.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Literal

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import add_config_args
from wcd.eval.config import SweepConfig


@dataclass(frozen=True)
class EvalArgs:
    """Options of ``wcd eval``."""

    out: str | None = None
    """Results folder (created or resumed); required unless --list_configs."""
    config: str | None = None
    """A named sweep (--list_configs lists them) to start from; --sweep.* options override it."""
    list_configs: bool = False
    """Print the named sweeps, one line each, and exit."""
    backend: Literal["local", "ray"] = "local"
    """Run the groups in local worker processes or on Ray."""
    workers: int = 1
    """Worker processes or Ray actors; 0 runs in this process."""
    ray_address: str | None = None
    """An existing Ray cluster to join."""
    no_progress: bool = False
    """No progress bar."""
    sweep: SweepConfig = field(default_factory=SweepConfig)
    """The sweep."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd eval``."""
    add_config_args(parser, EvalArgs)


def eval_args(args: argparse.Namespace) -> EvalArgs:
    """The options, the sweep starting from the named one where ``--config`` names one."""
    from wcd.eval.experiments import EXPERIMENTS

    name = args.config
    if name is None:
        return parsed_config(EvalArgs, args)
    if name not in EXPERIMENTS:
        raise UserError(
            f"--config: no named sweep {name!r}; choose from {', '.join(EXPERIMENTS)} "
            "(wcd eval --list_configs)"
        )
    return parsed_config(EvalArgs, args, base=EvalArgs(sweep=EXPERIMENTS[name].sweep))


def run(args: argparse.Namespace) -> int:
    from wcd.eval.analysis import summary_lines
    from wcd.eval.experiments import experiment_lines
    from wcd.eval.sweep import run_sweep

    if args.list_configs:
        for line in experiment_lines():
            print(line)
        return 0
    opts = eval_args(args)
    if opts.out is None:
        raise UserError("--out is required: the results folder")
    at_least(opts.workers, 0, "--workers")
    try:
        result = run_sweep(
            opts.sweep,
            opts.out,
            backend=opts.backend,
            workers=opts.workers,
            progress=not opts.no_progress,
            ray_address=opts.ray_address,
        )
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for line in summary_lines(result):
        print(line)
    print(f"results in {opts.out}/ (wcd report {opts.out})")
    return 0
