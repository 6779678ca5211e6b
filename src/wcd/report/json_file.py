"""report.json: every number of a report, as plain JSON."""

from __future__ import annotations

from pathlib import Path

from wcd.base.jsonable import jsonable
from wcd.eval.store import write_json
from wcd.report.results import ReportData


def write_report_json(data: ReportData, path: str | Path) -> Path:
    """Write `data` to `path` (string keys, lists; NaN and inf as null); returns the path."""
    path = Path(path)
    write_json(path, jsonable(data.to_dict()))
    return path
