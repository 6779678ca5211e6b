"""`wcd bench NAME`: run one benchmark (see `wcd.bench.BENCHMARKS`)."""

from __future__ import annotations

import argparse
import importlib

from wcd.bench import BENCHMARKS
from wcd.config import config_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="NAME")
    sub.required = True
    for name, (module, help_text) in BENCHMARKS.items():
        importlib.import_module(module).add_arguments(sub.add_parser(name, help=help_text))


def run(args: argparse.Namespace) -> int:
    rc = int(importlib.import_module(BENCHMARKS[args.benchmark][0]).run(args) or 0)
    if args.benchmark == "latency" and rc == 0:
        _lingbot_latency(args)
    return rc


def _lingbot_latency(namespace: argparse.Namespace) -> None:
    """The LingBot-VA part of `wcd bench latency`, after its TinyWAM part, with its options: the
    two parts share `wcd.bench.cycle` and import nothing of each other."""
    from wcd.bench.latency import LatencyArgs
    from wcd.bench.lingbot_latency import run_lingbot

    args = config_from_args(LatencyArgs, namespace)
    if not args.no_lingbot:
        run_lingbot(args.repeats)
