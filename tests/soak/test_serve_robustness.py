"""A smoke run of benchmarks/serve_robustness.py: tiny counts, every target printed, the zero
targets zero."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "serve_robustness.py"


def _zero_targets() -> tuple[str, ...]:
    """The script's own list of targets that must be 0 (11 of them)."""
    spec = importlib.util.spec_from_file_location("serve_robustness", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return tuple(module.ZERO_TARGETS)


ZERO = _zero_targets()
MEASURED = ("soak_requests", "soak_healthz_p99_ms", "soak_metadata_p99_ms", "fuzz_messages")


def test_the_robustness_script_prints_every_target_and_the_zero_targets_are_zero() -> None:
    cmd = [sys.executable, str(SCRIPT), "--soak-requests", "12", "--fuzz-messages", "150"]
    cmd += ["--kills", "1", "--max-kill-delay", "1.0", "--part-seconds", "120"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    targets = dict(re.findall(r"^target (\w+) (\S+)$", done.stdout, re.M))
    assert len(ZERO) == 11
    for name in (*ZERO, *MEASURED, "signals_stops"):
        assert name in targets, (name, done.stdout)
    assert {n: float(targets[n]) for n in ZERO} == dict.fromkeys(ZERO, 0.0), done.stdout
    assert float(targets["fuzz_messages"]) == 150 and float(targets["signals_stops"]) == 2
    assert float(targets["soak_requests"]) >= 8 * 12
