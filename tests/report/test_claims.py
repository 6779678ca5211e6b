"""The paper's claims table: verdicts, the MOVER rule, and the rows measured on hand-built lines."""

from __future__ import annotations

import math
from typing import Any

import pytest

from wcd.base.stats import newcombe_paired
from wcd.report.claims import (
    CONFIRMED,
    NOT_RUN,
    REFUTED,
    REVERSED,
    UNDECIDED,
    ClaimSource,
    claim_rows,
    claims_table,
    mover_difference,
    no_harm_verdict,
    verdict,
)

HORIZONS = {"group": {"a": "H1", "b": "H2", "c": "H3"}}


def lines(scene: str, variant: str, n: int, successes: dict[str, int], per_task: int = 100):
    """`per_task` episodes per task with seeds 0.., the first `successes[task]` of them won."""
    out: list[dict[str, Any]] = []
    for task, k in successes.items():
        for i in range(per_task):
            out.append(
                {
                    "group": f"{task}|{scene}|{variant}|n{n}|g0",
                    "task": task,
                    "scene": scene,
                    "variant": variant,
                    "n": 1 if variant == "base" else n,
                    "episode": i,
                    "seed": i,
                    "success": i < k,
                }
            )
    return out


def source(*parts: list[dict[str, Any]], name: str = "main") -> ClaimSource:
    return ClaimSource(name, [e for p in parts for e in p], HORIZONS)


def modules_at_8() -> list[dict[str, Any]]:
    """Base 50 %, WCD 55 % and the single modules (Surprisal-only best, 54 %) at N = 8."""
    return [
        *lines("protocol", "base", 8, {"a": 50, "b": 50, "c": 50}),
        *lines("protocol", "wcd", 8, {"a": 55, "b": 55, "c": 55}),
        *lines("protocol", "action", 8, {"a": 50, "b": 50, "c": 50}),
        *lines("protocol", "surprisal", 8, {"a": 54, "b": 54, "c": 54}),
        *lines("protocol", "predictor", 8, {"a": 51, "b": 51, "c": 51}),
    ]


def by_claim(rows, word: str):
    (row,) = [r for r in rows if word in r.claim]
    return row


def test_verdicts_follow_the_interval() -> None:
    assert verdict(0.01, 0.09, 0.05) == CONFIRMED
    assert verdict(-0.09, -0.01, 0.05) == REVERSED
    assert verdict(-0.02, 0.03, 0.05) == REFUTED  # holds 0, excludes the paper's +5
    assert verdict(-0.02, 0.08, 0.05) == UNDECIDED
    assert verdict(-0.02, 0.03, None) == UNDECIDED
    assert no_harm_verdict(-0.02, 0.03) == CONFIRMED
    assert no_harm_verdict(-0.05, 0.03) == UNDECIDED
    assert no_harm_verdict(-0.08, -0.01) == REFUTED


def test_mover_adds_the_half_widths_in_quadrature() -> None:
    x = {"diff": 0.10, "lo": 0.04, "hi": 0.18, "n": 50}
    y = {"diff": 0.02, "lo": -0.01, "hi": 0.06, "n": 80}
    d = mover_difference(x, y)
    assert d["diff"] == pytest.approx(0.08)
    assert d["lo"] == pytest.approx(0.08 - math.hypot(0.06, 0.04))
    assert d["hi"] == pytest.approx(0.08 + math.hypot(0.08, 0.03))
    assert d["n"] == 50


def test_gains_are_the_paired_differences_of_the_protocol_lines() -> None:
    base = lines("protocol", "base", 8, {"a": 40, "b": 50, "c": 30})
    rand = lines("protocol", "random", 8, {"a": 42, "b": 50, "c": 31})
    wcd = lines("protocol", "wcd", 8, {"a": 45, "b": 51, "c": 60})
    rows = claim_rows([source(base, rand, wcd)])
    over_base = by_claim(rows, "beats Base")
    want = newcombe_paired([e["success"] for e in wcd], [e["success"] for e in base])
    assert over_base.verdict == CONFIRMED and over_base.source == "main"
    assert over_base.measured == (
        f"{100 * want['diff']:+.1f} [{100 * want['lo']:+.1f}, {100 * want['hi']:+.1f}], 300 pairs"
    )
    assert by_claim(rows, "same N candidates").verdict == CONFIRMED
    # H3 gains +30, H1 +5, H2 +1: the longest horizon's gain is the largest
    longest = by_claim(rows, "longest horizon")
    assert longest.verdict == CONFIRMED and longest.measured.startswith("+25.0 [")
    assert "H3 +30.0, H2 +1.0, H1 +5.0" in longest.measured
    for word in ("module", "More candidates", "Easy", "Hard"):
        assert by_claim(rows, word).verdict == NOT_RUN


def test_a_harmful_wcd_reads_reversed_and_refuted() -> None:
    base = lines("protocol", "base", 8, {"a": 60, "b": 60, "c": 60})
    wcd = lines("protocol", "wcd", 8, {"a": 40, "b": 40, "c": 40})
    easy_base = lines("easy", "base", 8, {"a": 80, "b": 80, "c": 80})
    easy_wcd = lines("easy", "wcd", 8, {"a": 70, "b": 70, "c": 70})
    rows = claim_rows([source(base, wcd, easy_base, easy_wcd)])
    assert by_claim(rows, "beats Base").verdict == REVERSED
    assert by_claim(rows, "Easy").verdict == REFUTED
    assert by_claim(rows, "same N candidates").verdict == NOT_RUN


def test_modules_and_scaling_come_from_the_folder_that_ran_them() -> None:
    main = source(
        lines("protocol", "base", 8, {"a": 50, "b": 50, "c": 50}),
        lines("protocol", "wcd", 8, {"a": 55, "b": 55, "c": 55}),
        name="main",
    )
    ablation = source(
        modules_at_8(),
        lines("protocol", "random", 2, {"a": 50, "b": 50, "c": 50}),
        lines("protocol", "wcd", 2, {"a": 50, "b": 50, "c": 50}),
        lines("protocol", "random", 8, {"a": 50, "b": 50, "c": 50}),
        name="ablation",
    )
    rows = claim_rows([main, ablation])
    assert by_claim(rows, "beats Base").source == "main"
    modules = by_claim(rows, "module")
    # the best single module by rate is Surprisal-only (54 %): WCD beats it by 1 point
    assert modules.source == "ablation" and "against surprisal" in modules.measured
    assert modules.measured.startswith("+1.0 [")
    scaling = by_claim(rows, "More candidates")
    assert scaling.source == "ablation" and "(N = 8 against N = 2)" in scaling.measured
    assert scaling.measured.startswith("+5.0 [")


def test_the_table_has_one_line_per_claim() -> None:
    rows = claim_rows([source()])
    text = claims_table(rows)
    assert len(text) == 2 + len(rows) == 9
    assert all(line.count("|") == 6 for line in text)


def test_each_claim_is_measured_at_an_n_all_its_variants_ran() -> None:
    # an ablation folder whose WCD and Random-N have also run N = 16 (a growing sweep), its
    # single modules only N = 8: the module claim is measured at N = 8, not refused
    ablation = source(
        modules_at_8(),
        lines("protocol", "wcd", 16, {"a": 70, "b": 70, "c": 70}),
        lines("protocol", "random", 16, {"a": 50, "b": 50, "c": 50}),
    )
    rows = claim_rows([ablation])
    modules = by_claim(rows, "module")
    assert modules.measured.startswith("+1.0 [") and "against surprisal" in modules.measured
    # WCD against Random-N: only N = 16 has both
    assert by_claim(rows, "same N candidates").measured.startswith("+20.0 [")
    # WCD against Base: WCD's largest N
    assert by_claim(rows, "beats Base").measured.startswith("+20.0 [")


def test_a_no_harm_claim_is_refuted_by_a_harm_shown_within_the_margin(tmp_path) -> None:
    from wcd.eval.store import append_line, write_json
    from wcd.report.claims import claims_section

    assert no_harm_verdict(-0.025, -0.005) == REFUTED
    for line in lines("easy", "base", 8, {"a": 90}, per_task=100) + lines(
        "easy", "wcd", 8, {"a": 80}, per_task=100
    ):
        append_line(tmp_path / "episodes.jsonl", line)
    write_json(tmp_path / "horizons.json", {"group": HORIZONS})
    text = "\n".join(claims_section([tmp_path]))
    assert "a no-harm claim is refuted when the interval lies below 0" in text
    assert "| WCD does no harm on the standard Easy scenes (WCD minus Base) |" in text
    assert "**refuted**" in text


def test_claims_over_folders_of_two_backbones_are_refused() -> None:
    one = ClaimSource("one", lines("protocol", "base", 8, {"a": 5}), HORIZONS, "a" * 64)
    two = ClaimSource("two", lines("protocol", "wcd", 8, {"a": 5}), HORIZONS, "b" * 64)
    with pytest.raises(ValueError, match="different backbones"):
        claim_rows([one, two])
    assert len(claim_rows([one, ClaimSource("three", [], HORIZONS, "a" * 64)])) == 7
