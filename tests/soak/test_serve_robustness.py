"""The robustness benchmark (benchmarks/serve_robustness.py) at tiny counts: soak, fuzz and stop
signals against `wcd serve` subprocesses on 127.0.0.1.

It runs the benchmark as its users run it, a script, and reads its machine-readable lines:
every target printed, the zero targets (the script names them in its ``zero_targets`` line)
all zero. Opt-in (``-m soak``): it takes minutes.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "serve_robustness.py"
MEASURED = ("soak_requests", "soak_healthz_p99_ms", "soak_metadata_p99_ms", "fuzz_messages")

pytestmark = [pytest.mark.soak, pytest.mark.integration]


def test_the_robustness_script_prints_every_target_and_the_zero_targets_are_zero() -> None:
    cmd = [sys.executable, str(SCRIPT), "--soak-requests", "12", "--fuzz-messages", "150"]
    cmd += ["--kills", "1", "--max-kill-delay", "1.0", "--part-seconds", "120"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    targets = dict(re.findall(r"^target (\w+) (\S+)$", done.stdout, re.M))
    named = re.search(r"^zero_targets (.+)$", done.stdout, re.M)
    assert named is not None, done.stdout
    zero = named.group(1).split()
    assert len(zero) == 11, zero
    for name in (*zero, *MEASURED, "signals_stops"):
        assert name in targets, (name, done.stdout)
    assert {n: float(targets[n]) for n in zero} == dict.fromkeys(zero, 0.0), done.stdout
    assert float(targets["fuzz_messages"]) == 150 and float(targets["signals_stops"]) == 2
    assert float(targets["soak_requests"]) >= 8 * 12
