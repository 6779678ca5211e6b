"""A short fuzz run over the socket: malformed messages between valid steps, no crash."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "serve_fuzz.py"


@pytest.mark.integration
def test_fuzzed_messages_crash_nothing_and_lose_no_state() -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--messages", "200", "--seed", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "crashes: 0" in out.stdout and "(intact)" in out.stdout
