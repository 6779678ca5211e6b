"""``wcd eval``: a sweep of the paper's experiments into a results folder.

    wcd eval --out runs/mt10-hard --workers 2                     # MT10, Hard, 7 variants, N = 8
    wcd eval --out runs/quick --sweep.tasks drawer-close,reach --sweep.episodes 3 \\
        --sweep.n 2,4 --sweep.max_steps 60 --workers 2
    wcd eval --out runs/mt10-hard --backend ray --workers 8        # one Ray actor per group

Running the same command again continues an interrupted sweep: finished episodes are skipped
and each group resumes from its saved online state. Every ``--sweep.*`` option is a field of
`wcd.eval.SweepConfig`; ``--sweep.planner.*`` sets the planner shared by all variants.
"""

from __future__ import annotations

import argparse

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import add_config_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd eval``."""
    from wcd.eval.config import SweepConfig

    parser.add_argument("--out", required=True, help="results folder (created or resumed)")
    parser.add_argument(
        "--backend", choices=("local", "ray"), default="local", help="[default: %(default)s]"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes or Ray actors; 0 runs in this process [default: %(default)s]",
    )
    parser.add_argument("--ray-address", default=None, help="an existing Ray cluster to join")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_args(parser, SweepConfig, "sweep")


def run(args: argparse.Namespace) -> int:
    from wcd.eval.analysis import summary_lines
    from wcd.eval.config import SweepConfig
    from wcd.eval.sweep import run_sweep

    sweep = parsed_config(SweepConfig, args, "sweep")
    at_least(args.workers, 0, "--workers")
    try:
        result = run_sweep(
            sweep,
            args.out,
            backend=args.backend,
            workers=args.workers,
            progress=not args.no_progress,
            ray_address=args.ray_address,
        )
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for line in summary_lines(result):
        print(line)
    print(f"results in {args.out}/ (wcd report {args.out})")
    return 0
