"""``wcd calibrate``: a selection-sensitive protocol for a backbone, from Base alone.

    wcd calibrate --out protocols/tinywam-v2.json --runs runs/calibrate-v2 --workers 2
    wcd calibrate --out p.json --runs runs/cal --calibrate.tasks reach,push \\
        --calibrate.levels 0,1,2 --calibrate.episodes 10 --calibrate.checkpoint RUN
    wcd eval --out runs/protocol --sweep.scenes protocol --sweep.protocol p.json

Runs Base on every task at every scene strength of ``--calibrate.levels`` (a resumable sweep
in ``--runs``), then writes the protocol: each task's level where Base succeeds 35-65 % (else
25-75 %; tasks outside that are left out and listed), Base's rate there with its interval, the
backbone's digest and the seeds used (`wcd.eval.protocol`). Every ``--calibrate.*`` option is a
field of `wcd.eval.calibrate.CalibrateConfig`.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from wcd.cli import UserError, at_least, parsed_config
from wcd.config import add_config_args
from wcd.eval.calibrate import CalibrateConfig


@dataclass(frozen=True)
class CalibrateArgs:
    """Options of ``wcd calibrate``."""

    out: str
    """The protocol file to write (JSON)."""
    runs: str
    """The calibration sweep's results folder (created or resumed)."""
    workers: int = 1
    """Worker processes; 0 runs in this process."""
    no_progress: bool = False
    """No progress bar."""
    calibrate: CalibrateConfig = field(default_factory=CalibrateConfig)
    """What to measure."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``wcd calibrate``."""
    add_config_args(parser, CalibrateArgs)


def protocol_lines(protocol_json: dict) -> list[str]:
    """The protocol as a table: task, level, Base's rate and interval; then the left-out."""
    lines = [f"{'task':<24} {'scene':<10} {'Base':>12}  95 % interval"]
    for task, v in protocol_json["tasks"].items():
        lo, hi = v["interval"]
        rate = f"{v['successes']}/{v['episodes']}"
        lines.append(f"{task:<24} {v['scene']:<10} {rate:>12}  [{100 * lo:.1f}, {100 * hi:.1f}]")
    for task, why in protocol_json["excluded"].items():
        lines.append(f"{task:<24} left out: {why}")
    return lines


def run(args: argparse.Namespace) -> int:
    from wcd.eval.calibrate import calibrate
    from wcd.eval.protocol import write_protocol

    try:
        opts = parsed_config(CalibrateArgs, args)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    at_least(opts.workers, 0, "--workers")
    try:
        protocol = calibrate(
            opts.calibrate, opts.runs, workers=opts.workers, progress=not opts.no_progress
        )
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from None
    path = write_protocol(protocol, opts.out)
    for line in protocol_lines(protocol.to_json()):
        print(line)
    seconds = protocol.calibration.get("seconds", 0.0)
    print(f"protocol in {path} ({len(protocol.tasks)} tasks kept; this run {seconds:.0f} s)")
    return 0
