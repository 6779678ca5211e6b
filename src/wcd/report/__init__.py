"""Reports of evaluation sweeps: Markdown tables and matplotlib figures.

from wcd.report import build_report
build_report("runs/mt10-hard")    # -> runs/mt10-hard/report/report.md (+ report.json, figures/)
"""

from wcd.report.markdown import analyse, build_report

__all__ = ["analyse", "build_report"]
