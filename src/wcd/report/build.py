"""A results folder -> report.md, report.json (every number of the report) and figures/*.png.

from wcd.report import build_report
path = build_report("runs/mt10-hard")          # runs/mt10-hard/report/report.md
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from wcd.eval.store import EPISODES, PILOT, ResultsStore
from wcd.report.claims import claims_section
from wcd.report.document import FIGURES
from wcd.report.json_file import write_report_json
from wcd.report.markdown import render
from wcd.report.results import analyse


def build_report(
    root: str | Path, out: str | Path | None = None, also: Sequence[str | Path] = ()
) -> Path:
    """Write report.md, report.json and figures/ for the results folder `root`; returns the
    path of report.md (default folder: `root`/report). The paper's claims are measured on
    `root`, then on the folders `also` (`wcd.report.claims`)."""
    root = Path(root)
    for folder in (root, *map(Path, also)):
        store = ResultsStore(folder)
        if not store.episodes() and not store.pilot():
            raise FileNotFoundError(f"{folder} holds no complete line in {EPISODES} or {PILOT}")
    out = Path(out) if out is not None else root / "report"
    figures = out / FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    data = analyse(root)
    write_report_json(data, out / "report.json")
    part = render(data, claims=claims_section([root, *also]))
    for figure in part.figures:
        figure.draw(figures / figure.filename)
    path = out / "report.md"
    path.write_text(part.text())
    return path
