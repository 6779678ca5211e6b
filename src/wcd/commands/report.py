"""``wcd report``: a results folder of ``wcd eval`` -> a Markdown report with figures.

    wcd report runs/mt10-hard                   # writes runs/mt10-hard/report/report.md
    wcd report runs/mt10-hard --out docs/mt10   # elsewhere

The report holds the success tables by horizon group with Wilson intervals, paired differences
between variants (Newcombe intervals), per-task rates, N-scaling, the pilot's within-prefix
spread, selection quality (score-hindsight correlations, regret against Oracle-N, how much the
real outcomes differ), early error against failure, and the latency split; report.json beside
it holds every number.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from wcd.cli import UserError, parsed_config
from wcd.config import POSITIONAL, add_config_args


@dataclass(frozen=True)
class ReportArgs:
    """Options of ``wcd report``."""

    results: str = field(metadata=POSITIONAL)
    """A results folder written by wcd eval."""
    out: str | None = None
    """Report folder; None: RESULTS/report."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd report``."""
    add_config_args(parser, ReportArgs)


def run(args: argparse.Namespace) -> int:
    from wcd.report import build_report

    opts = parsed_config(ReportArgs, args)
    try:
        path = build_report(opts.results, opts.out)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(path)
    return 0
