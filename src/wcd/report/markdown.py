"""report.md: the Markdown of a report's analyses, with the figures it links to.

part = render(analyse("runs/mt10-hard"))
part.text()                                  # the Markdown
[f.filename for f in part.figures]           # the figures it links to, not yet drawn
"""

from __future__ import annotations

from collections.abc import Sequence

from wcd.report.cells import diff_cell, num, pct, table
from wcd.report.diagnostics import (
    early_error_section,
    latency_section,
    pilot_section,
    selection_section,
    spread_section,
)
from wcd.report.document import Part
from wcd.report.results import ReportData
from wcd.report.scenes import scene_section

__all__ = ["diff_cell", "pct", "render"]


def render(data: ReportData, claims: Sequence[str] = ()) -> Part:
    """The whole report: header, the lines `claims` (the paper's claims, tested:
    `wcd.report.claims`), horizon groups, success per scene, then the diagnostics."""
    part = Part(_header(data) + list(claims) + _horizons(data))
    for scene, sd in data.scenes.items():
        part.extend(scene_section(scene, sd, data.n_main))
    for section in (
        pilot_section,
        selection_section,
        spread_section,
        early_error_section,
        latency_section,
    ):
        part.extend(section(data))
    return part


def _header(data: ReportData) -> list[str]:
    cfg = data.sweep.get("config", {})
    comp = data.completeness
    return [
        "# WCD evaluation report",
        "",
        f"Results folder `{data.root}`: {comp['episodes']} episodes ({comp['duplicates']} "
        f"duplicated lines), {len(data.pilot_rows)} pilot prefixes. Sweep fingerprint "
        f"`{data.sweep.get('fingerprint')}`; tasks `{cfg.get('tasks')}`, scenes "
        f"{cfg.get('scenes')}, N {cfg.get('n')}, {cfg.get('episodes')} episodes per group x "
        f"{cfg.get('seed_groups')} seed group(s), step budget {cfg.get('max_steps')}, "
        f"checkpoint `{cfg.get('checkpoint') or 'the reference'}`"
        + (
            f", weights sha256 `{data.sweep['backbone'][:12]}...`."
            if data.sweep.get("backbone")
            else "."
        ),
        "",
        "Rates: percent with a 95 % Wilson interval and (successes/episodes). Differences: "
        "percentage points, paired by episode seed, with a 95 % Newcombe interval for paired "
        "proportions (method 10); (+b/-c) counts the episodes only the variant / only the "
        "reference solved; * marks an interval that excludes 0. Rates over a horizon group pool "
        "its tasks' episodes.",
        "",
    ]


def _horizons(data: ReportData) -> list[str]:
    hz = data.horizons
    if not hz:
        return []
    rows = [
        [t, hz["group"][t], num(hz["median"][t]), f"{100 * hz['success_rate'][t]:.0f}%"]
        for t in sorted(hz["group"], key=lambda t: (hz["group"][t], hz["median"][t] or 1e9))
    ]
    header = ["task", "group", "expert median steps", "expert success"]
    return ["## Horizon groups", "", hz["definition"] + ".", "", *table(header, rows), ""]
