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

from wcd.cli import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd report``."""
    parser.add_argument("results", help="a results folder written by wcd eval")
    parser.add_argument("--out", default=None, help="report folder [default: RESULTS/report]")


def run(args: argparse.Namespace) -> int:
    from wcd.report import build_report

    try:
        path = build_report(args.results, args.out)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(path)
    return 0
