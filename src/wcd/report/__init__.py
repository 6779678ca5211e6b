"""Reports of evaluation sweeps: Markdown tables and matplotlib figures.

from wcd.report import build_report
build_report("runs/mt10-hard")    # -> runs/mt10-hard/report/report.md (+ report.json, figures/)

The parts: `results` computes every analysis (`analyse` -> `ReportData`), `json_file` writes
report.json, `markdown` renders report.md (sections in `scenes` and `diagnostics`, cells in
`cells`), `figures` draws the PNGs, and `build` puts them together.
"""

from wcd.report.build import build_report
from wcd.report.results import ReportData, SceneResults, analyse

__all__ = ["ReportData", "SceneResults", "analyse", "build_report"]
