"""Every analysis a report shows, computed from a results folder: pure data, no files written.

data = analyse("runs/mt10-hard")
data.scenes["hard"].success[8]          # rows of the success table at N = 8
data.to_dict()                          # the layout of report.json
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wcd.eval import analysis as A
from wcd.eval import selection as S
from wcd.eval.store import ResultsStore

Table = list[dict[str, Any]]


@dataclass(frozen=True)
class SceneResults:
    """The success analyses of one scene (easy or hard)."""

    success: dict[int, Table]
    """N -> rows of the success table (Base at N = 1), see `analysis.success_table`."""
    vs_base: Table
    """Paired differences against Base at the main N."""
    vs_random: Table
    """Paired differences against Random-N at the main N."""
    per_task: dict[str, dict[str, dict[str, Any]]]
    """task -> variant -> rate at the main N."""
    n_scaling: dict[str, Table]
    """variant -> success against N."""
    n_scaling_vs_base: dict[str, dict[int, dict[str, Any]]]
    """variant -> N -> its paired difference against Base (`analysis.n_scaling_differences`)."""
    headroom: dict[str, Any] | None = None
    """Progress-Oracle-N minus Base, and each variant's capture of it (`analysis.headroom`);
    None unless Base, Random-N and the progress oracle ran."""

    def to_dict(self) -> dict[str, Any]:
        """Every field, in order (the layout of a scene in report.json)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclass(frozen=True)
class ReportData:
    """Every number of a report (the tables are those of `wcd.eval.analysis`)."""

    root: Path
    """The results folder."""
    sweep: dict[str, Any]
    """sweep.json ({} if the folder has none)."""
    horizons: dict[str, Any] | None
    """horizons.json (None if the folder has none)."""
    completeness: dict[str, int]
    n_main: int
    """The largest N: the one of the paired, per-task and latency tables."""
    scenes: dict[str, SceneResults]
    pilot_rows: Table
    """The pilot's lines (for the figure; not part of report.json)."""
    pilot: dict[str, dict[str, Any]]
    selection: dict[str, Any]
    counterfactual_regret: dict[str, Any]
    outcome_spread: dict[str, Any]
    early_error: dict[str, Any]
    early_error_by_variant: dict[str, dict[str, Any]]
    latency: Table

    def to_dict(self) -> dict[str, Any]:
        """The layout of report.json (key order included)."""
        return {
            "sweep": self.sweep,
            "horizons": self.horizons,
            "completeness": self.completeness,
            "n_main": self.n_main,
            "scenes": {scene: s.to_dict() for scene, s in self.scenes.items()},
            "pilot": self.pilot,
            "selection": self.selection,
            "counterfactual_regret": self.counterfactual_regret,
            "outcome_spread": self.outcome_spread,
            "early_error": self.early_error,
            "early_error_by_variant": self.early_error_by_variant,
            "latency": self.latency,
        }


def _scene(
    episodes: Table, horizons: dict[str, Any] | None, scene: str, ns: list[int], n_main: int
) -> SceneResults:
    return SceneResults(
        success={n: A.success_table(episodes, horizons, scene, n) for n in ns},
        vs_base=A.paired_differences(episodes, horizons, scene, n_main, "base"),
        vs_random=A.paired_differences(episodes, horizons, scene, n_main, "random"),
        per_task=A.task_table(episodes, scene, n_main),
        n_scaling=A.n_scaling(episodes, scene),
        n_scaling_vs_base=A.n_scaling_differences(episodes, scene),
        headroom=A.headroom(episodes, scene, n_main),
    )


def analyse(root: str | Path) -> ReportData:
    """Every analysis of the results folder `root`."""
    store = ResultsStore(root)
    episodes = store.report_episodes()
    horizons = store.horizons()
    # Base's N = 1 is not a candidate count of its own: every other variant's N is
    ns = sorted({e["n"] for e in episodes if e["variant"] != "base"}) or [1]
    n_main = max(ns)
    pilot = store.pilot()
    return ReportData(
        root=Path(root),
        sweep=store.sweep() if (store.root / "sweep.json").exists() else {},
        horizons=horizons,
        completeness=A.check_complete(store.episodes()),
        n_main=n_main,
        scenes={
            scene: _scene(episodes, horizons, scene, ns, n_main)
            for scene in sorted({e["scene"] for e in episodes})
        },
        pilot_rows=pilot,
        pilot=S.pilot_summary(pilot),
        selection=S.selection_quality(episodes),
        counterfactual_regret=S.counterfactual_regret(episodes),
        outcome_spread=S.outcome_spread(episodes),
        early_error=S.early_error_quartiles(episodes),
        early_error_by_variant={
            v: S.early_error_quartiles(episodes, variants=[v])
            for v in A.variant_order(e["variant"] for e in episodes)
        },
        latency=A.latency(episodes),
    )
