"""The Markdown report of a hand-built results folder: its numbers are those of the lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.eval.test_analysis import results  # noqa: F401  (the hand-built results folder)
from wcd.base.stats import wilson

# the `wcd` command of this interpreter (running wcd.cli as __main__ would duplicate its
# UserError class)
WCD = [sys.executable, "-c", "import sys; from wcd.cli import main; sys.exit(main())"]

pytest.importorskip("matplotlib")


def test_report_files_agree_with_the_lines(results: Path) -> None:  # noqa: F811
    from wcd.report import build_report

    path = build_report(results)
    text = path.read_text()
    lo, hi = wilson(7, 10)
    assert f"70.0 [{100 * lo:.1f}, {100 * hi:.1f}] (7/10)" in text
    lo, hi = wilson(14, 30)
    assert f"46.7 [{100 * lo:.1f}, {100 * hi:.1f}] (14/30)" in text
    data = json.loads((path.parent / "report.json").read_text())
    assert data["completeness"] == {"episodes": 60, "duplicates": 0}
    figs = {p.name for p in (path.parent / "figures").iterdir()}
    assert {"success-hard-n4.png", "selection.png", "early-error.png", "latency.png"} <= figs
    for name in figs:
        assert (path.parent / "figures" / name).stat().st_size > 1000
        assert f"figures/{name}" in text


def test_wcd_report_command(results: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "rep"
    done = subprocess.run(
        [*WCD, "report", str(results), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert (out / "report.md").exists() and (out / "report.json").exists()
    missing = subprocess.run(
        [*WCD, "report", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode == 2 and "error" in missing.stderr
