"""The paper's claims, tested: each claim, the paper's number, ours with its interval, a verdict.

rows = claim_rows([ClaimSource.load("results/protocol-v2"),
                   ClaimSource.load("results/protocol-v2-ablation")])
"\\n".join(claims_table(rows))          # the README's headline table

Each claim is measured on the first folder, in the order given, that ran the variants it needs
(the main sweep first, then the ablation and scaling folders). Differences are in points,
paired by episode seed with Newcombe's interval (`wcd.base.stats.newcombe_paired`). A claim
that compares two differences measured on different episodes (the longest horizon against the
others, a gain at large N against one at small N) combines their intervals by Newcombe's
MOVER rule (`mover_difference`), treating them as independent.

Verdicts (`verdict`), for a claim the paper puts at +p points with our 95 % interval [lo, hi]:
``confirmed`` (lo > 0: an effect of the claimed sign), ``reversed`` (hi < 0), ``refuted``
(hi < p: no effect shown, and the paper's size excluded), otherwise ``undecided``. A claim of
no harm (the standard scenes) is ``refuted`` when hi < 0 (a harm shown, however small), and
otherwise ``confirmed`` when lo > -`NO_HARM_MARGIN`. A claim whose variants no folder ran reads
``not run``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wcd.eval import analysis as A
from wcd.eval.protocol import PROTOCOL_SCENE
from wcd.eval.store import SWEEP, ResultsStore
from wcd.report.cells import table

Cell = dict[str, Any]

MODULES = ("action", "surprisal", "predictor")
"""The paper's single-module variants (Table 3): Action-only, Surprisal-only, Predictor-only."""

NO_HARM_MARGIN = 0.03
"""How far below 0 the lower bound of a no-harm claim may reach and still confirm it (the
issue's precision target for the main contrasts, +-3 points)."""

CONFIRMED, REVERSED, REFUTED, UNDECIDED, NOT_RUN = (
    "confirmed",
    "reversed",
    "refuted",
    "undecided",
    "not run",
)


@dataclass(frozen=True)
class ClaimSource:
    """One results folder's episode lines (full or outcome lines) and horizon groups."""

    name: str
    """How the table names the folder (its path as given)."""
    episodes: list[dict[str, Any]]
    horizons: dict[str, Any] | None
    backbone: str | None = None
    """The sha256 of the weights its episodes ran on (None where the folder does not say)."""

    @classmethod
    def load(cls, root: str | Path) -> ClaimSource:
        store = ResultsStore(root)
        episodes = store.report_episodes()
        named = [e["backbone"] for e in episodes if e.get("backbone") is not None]
        if (store.root / SWEEP).exists():
            backbone: str | None = store.backbone()
        else:
            backbone = str(named[0]) if named else None
        return cls(str(root), episodes, store.horizons(), backbone)

    def ran(self, scene: str, variants: Sequence[str], n: int | None = None) -> bool:
        """Whether the folder holds episodes of every variant in `scene` (at N = `n` for the
        variants other than Base, where given)."""
        have = {
            e["variant"]
            for e in self.episodes
            if e["scene"] == scene and (n is None or e["variant"] == "base" or e["n"] == n)
        }
        return set(variants) <= have

    def shared_n(self, scene: str, variants: Sequence[str]) -> int | None:
        """The largest N at which the folder ran every variant of `variants` in `scene` (Base
        at its N = 1); None where there is none."""
        selecting = [v for v in variants if v != "base"]
        if "base" in variants and not self.ran(scene, ("base",)):
            return None
        if not selecting:
            return 1
        common = set.intersection(*(set(self.candidate_counts(scene, v)) for v in selecting))
        return max(common) if common else None

    def candidate_counts(self, scene: str, variant: str) -> list[int]:
        return sorted(
            {int(e["n"]) for e in self.episodes if e["scene"] == scene and e["variant"] == variant}
        )

    def paired(self, scene: str, variant: str, reference: str, n: int) -> dict[str, Cell]:
        """`variant` minus `reference` at N = `n`, by horizon column (H1, H2, H3, overall)."""
        for row in A.paired_differences(self.episodes, self.horizons, scene, n, reference):
            if row["variant"] == variant:
                return dict(row["cells"])
        raise ValueError(f"{self.name} holds no pairs of {variant} and {reference} in {scene}")


@dataclass(frozen=True)
class Claim:
    """One row of the table."""

    claim: str
    """The paper's claim, in words."""
    paper: str
    """The paper's number and where it is."""
    measured: str
    """Ours: a difference with its interval and the number of pairs, or why there is none."""
    verdict: str
    """One word (the module docstring)."""
    source: str = ""
    """The results folder it was measured on ('' when not run)."""


def verdict(lo: float, hi: float, paper: float | None) -> str:
    """The verdict of an effect claim (the module docstring), all in fractions (0.05 = 5 points);
    `paper` None: a claim of a positive effect without a number."""
    if lo > 0:
        return CONFIRMED
    if hi < 0:
        return REVERSED
    if paper is not None and hi < paper:
        return REFUTED
    return UNDECIDED


def no_harm_verdict(lo: float, hi: float) -> str:
    """The verdict of a claim that a variant does no harm (the module docstring): a harm the
    interval shows refutes it before a narrow interval could confirm it."""
    if hi < 0:
        return REFUTED
    if lo > -NO_HARM_MARGIN:
        return CONFIRMED
    return UNDECIDED


def mover_difference(x: Cell, y: Cell) -> Cell:
    """x - y for two independent differences with intervals (Newcombe's MOVER rule): the point
    estimates subtract, and each bound adds the two relevant half-widths in quadrature."""
    diff = x["diff"] - y["diff"]
    lo = diff - math.hypot(x["diff"] - x["lo"], y["hi"] - y["diff"])
    hi = diff + math.hypot(x["hi"] - x["diff"], y["diff"] - y["lo"])
    return {"diff": diff, "lo": lo, "hi": hi, "n": min(x["n"], y["n"])}


def _points(cell: Cell) -> str:
    return f"{100 * cell['diff']:+.1f} [{100 * cell['lo']:+.1f}, {100 * cell['hi']:+.1f}]"


def _paired_text(cell: Cell) -> str:
    return f"{_points(cell)}, {cell['n']} pairs"


_NAMES = {"base": "Base", "random": "Random-N"}


def _first(
    sources: Sequence[ClaimSource], scene: str, variants: Sequence[str]
) -> tuple[ClaimSource, int]:
    """The first source that ran every variant of `variants` at one N, and the largest such N."""
    for source in sources:
        n = source.shared_n(scene, variants)
        if n is not None:
            return source, n
    raise LookupError


def _not_run(claim: str, paper: str, needs: str) -> Claim:
    return Claim(claim, paper, f"needs {needs}", NOT_RUN)


def _gain(sources: Sequence[ClaimSource], claim: str, paper: str, p: float, ref: str) -> Claim:
    try:
        src, n = _first(sources, PROTOCOL_SCENE, ("wcd", ref))
    except LookupError:
        return _not_run(claim, paper, f"WCD and {_NAMES[ref]} on the protocol")
    cell = src.paired(PROTOCOL_SCENE, "wcd", ref, n)["overall"]
    return Claim(claim, paper, _paired_text(cell), verdict(cell["lo"], cell["hi"], p), src.name)


def _longest_horizon(sources: Sequence[ClaimSource]) -> Claim:
    claim = "The gain is largest on the longest horizon (H3 minus the better of H1, H2)"
    paper = "+12.07 (Table 2: H3 +16.43, H2 +4.36, H1 +3.39)"
    try:
        src, n = _first(sources, PROTOCOL_SCENE, ("wcd", "base"))
    except LookupError:
        return _not_run(claim, paper, "WCD and Base on the protocol")
    cells = src.paired(PROTOCOL_SCENE, "wcd", "base", n)
    if not all(cells[c]["n"] for c in ("H1", "H2", "H3")):
        return _not_run(claim, paper, "protocol tasks in every horizon group")
    other = max(("H1", "H2"), key=lambda c: cells[c]["diff"])
    cell = mover_difference(cells["H3"], cells[other])
    measured = (
        f"{_points(cell)} (H3 {100 * cells['H3']['diff']:+.1f}, H2 "
        f"{100 * cells['H2']['diff']:+.1f}, H1 {100 * cells['H1']['diff']:+.1f})"
    )
    return Claim(claim, paper, measured, verdict(cell["lo"], cell["hi"], 0.1207), src.name)


def _modules(sources: Sequence[ClaimSource]) -> Claim:
    claim = "Each module alone is weaker than WCD (WCD minus the best single module)"
    paper = "+1.6 (Table 3: 60.9 against Predictor-only 59.3)"
    try:
        src, n = _first(sources, PROTOCOL_SCENE, ("wcd", *MODULES))
    except LookupError:
        return _not_run(claim, paper, "Action-, Surprisal- and Predictor-only on the protocol")
    rates = {
        row["variant"]: row["cells"]["overall"]["rate"]
        for row in A.success_table(src.episodes, src.horizons, PROTOCOL_SCENE, n)
    }
    best = max(MODULES, key=lambda v: rates[v])
    cell = src.paired(PROTOCOL_SCENE, "wcd", best, n)["overall"]
    measured = f"{_paired_text(cell)} (against {best})"
    return Claim(claim, paper, measured, verdict(cell["lo"], cell["hi"], 0.016), src.name)


def _scaling(sources: Sequence[ClaimSource]) -> Claim:
    claim = (
        "More candidates help structured selection, not a random pick "
        "(WCD's gain over Random-N at the largest N minus at the smallest)"
    )
    paper = "a rising curve, no number (Figure 6)"
    for src in sources:
        counts = sorted(
            set(src.candidate_counts(PROTOCOL_SCENE, "wcd"))
            & set(src.candidate_counts(PROTOCOL_SCENE, "random"))
        )
        if len(counts) >= 2:
            low, high = counts[0], counts[-1]
            big = src.paired(PROTOCOL_SCENE, "wcd", "random", high)["overall"]
            small = src.paired(PROTOCOL_SCENE, "wcd", "random", low)["overall"]
            cell = mover_difference(big, small)
            measured = f"{_points(cell)} (N = {high} against N = {low})"
            return Claim(claim, paper, measured, verdict(cell["lo"], cell["hi"], None), src.name)
    return _not_run(claim, paper, "WCD and Random-N at two N on the protocol")


def _no_harm(sources: Sequence[ClaimSource], scene: str, paper: str) -> Claim:
    claim = f"WCD does no harm on the standard {scene.capitalize()} scenes (WCD minus Base)"
    try:
        src, n = _first(sources, scene, ("wcd", "base"))
    except LookupError:
        return _not_run(claim, paper, f"WCD and Base on {scene} scenes")
    cell = src.paired(scene, "wcd", "base", n)["overall"]
    return Claim(
        claim, paper, _paired_text(cell), no_harm_verdict(cell["lo"], cell["hi"]), src.name
    )


def claim_rows(sources: Sequence[ClaimSource]) -> list[Claim]:
    """The paper's claims, in the order of its text, each measured on the first source that
    ran what it needs. ValueError where the sources ran on different backbones: each claim
    would then be measured on whichever model's folder came first."""
    named = {s.backbone for s in sources if s.backbone is not None}
    if len(named) > 1:
        listed = "; ".join(f"{s.name}: {str(s.backbone)[:12]}..." for s in sources)
        raise ValueError(f"the folders ran on different backbones ({listed}): claim them apart")
    return [
        _gain(
            sources,
            "WCD beats Base where selection can matter (the calibrated protocol)",
            "+5.10 (Table 2, limited randomization)",
            0.051,
            "base",
        ),
        _gain(
            sources,
            "WCD beats a random pick of the same N candidates",
            "+7.40 (Table 3)",
            0.074,
            "random",
        ),
        _longest_horizon(sources),
        _modules(sources),
        _scaling(sources),
        _no_harm(sources, "easy", "+0.1 (Table 1, Easy overall)"),
        _no_harm(sources, "hard", "+0.7 (Table 1, Hard overall)"),
    ]


def claims_table(rows: Sequence[Claim]) -> list[str]:
    """The Markdown table of `rows`: claim, the paper's number, ours, verdict, and the folder."""
    header = [
        "the paper's claim",
        "paper (points)",
        "this project (points, 95 %)",
        "verdict",
        "measured on",
    ]
    body = [
        [r.claim, r.paper, r.measured, f"**{r.verdict}**", f"`{r.source}`" if r.source else "-"]
        for r in rows
    ]
    return table(header, body)


def claims_section(roots: Sequence[str | Path]) -> list[str]:
    """The report's section: the table over the results folders `roots`, in that order."""
    rows = claim_rows([ClaimSource.load(r) for r in roots])
    if all(r.verdict == NOT_RUN for r in rows):
        return []
    return [
        "## The paper's claims, tested",
        "",
        "Each claim on the first of these folders that ran its variants: "
        + ", ".join(f"`{r}`" for r in roots)
        + ". Verdicts: confirmed (the interval excludes 0, on the claimed side), reversed (it "
        "excludes 0 on the other), refuted (it holds 0 and excludes the paper's number), "
        "undecided (it holds both); a no-harm claim is refuted when the interval lies below 0, "
        f"and otherwise confirmed when it stays above -{100 * NO_HARM_MARGIN:.0f} points.",
        "",
        *claims_table(rows),
        "",
    ]
