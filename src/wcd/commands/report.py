"""``wcd report``: a results folder of ``wcd eval`` -> a Markdown report with figures.

    wcd report runs/mt10-hard                   # writes runs/mt10-hard/report/report.md
    wcd report runs/mt10-hard --out docs/mt10   # elsewhere
    wcd report runs/protocol-v2 --also runs/protocol-v2-ablation --outcomes results/protocol-v2

The report holds the success tables by horizon group with Wilson intervals, paired differences
between variants (Newcombe intervals), per-task rates, N-scaling, the pilot's within-prefix
spread, selection quality (score-hindsight correlations, regret against Oracle-N, how much the
real outcomes differ), early error against failure, and the latency split; report.json beside
it holds every number. It opens with the paper's claims, tested (`wcd.report.claims`), on
RESULTS and the folders of ``--also``.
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
    also: tuple[str, ...] = ()
    """Further results folders the table of the paper's claims may draw on, after RESULTS (an
    ablation or N-scaling folder beside the main sweep)."""
    outcomes: str | None = None
    """Also write RESULTS' outcome lines (one small line per episode, no per-step records,
    `wcd.eval.outcomes`) into this folder, which wcd report reads like a results folder."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd report``."""
    add_config_args(parser, ReportArgs)


def run(args: argparse.Namespace) -> int:
    from wcd.report import build_report

    opts = parsed_config(ReportArgs, args)
    try:
        if opts.outcomes is not None:
            from wcd.eval.outcomes import export_outcomes

            print(export_outcomes(opts.results, opts.outcomes))
        path = build_report(opts.results, opts.out, also=opts.also)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None
    print(path)
    return 0
