"""A smoke run of benchmarks/serve_robustness.py: tiny counts, every target printed, the zero
targets zero."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "serve_robustness.py"
ZERO = (
    "soak_crossed_or_lost_rows",
    "soak_nonfinite_actions",
    "soak_internal_errors",
    "soak_dropped_connections",
    "soak_server_deaths",
    "fuzz_crashes",
    "fuzz_refusals_without_code",
    "fuzz_refusals_that_changed_state",
    "signals_sigterm_lost_rows",
    "signals_sigkill_lost_rows_beyond_window",
    "signals_corrupt_files",
)
MEASURED = ("soak_requests", "soak_healthz_p99_ms", "soak_metadata_p99_ms", "fuzz_messages")


def test_the_robustness_script_prints_every_target_and_the_zero_targets_are_zero() -> None:
    cmd = [sys.executable, str(SCRIPT), "--soak-requests", "12", "--fuzz-messages", "150"]
    cmd += ["--kills", "1", "--max-kill-delay", "1.0", "--part-seconds", "120"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    targets = dict(re.findall(r"^target (\w+) (\S+)$", done.stdout, re.M))
    for name in (*ZERO, *MEASURED, "signals_stops"):
        assert name in targets, (name, done.stdout)
    assert {n: float(targets[n]) for n in ZERO} == dict.fromkeys(ZERO, 0.0), done.stdout
    assert float(targets["fuzz_messages"]) == 150 and float(targets["signals_stops"]) == 2
    assert float(targets["soak_requests"]) >= 8 * 12
