"""Markdown of the analyses beyond success: the pilot, selection quality, how much the real
outcomes differ, early error against failure, and latency."""

from __future__ import annotations

import math
from functools import partial
from typing import Any

from wcd.report import figures as F
from wcd.report.cells import label, mean_ci, num, pct, table
from wcd.report.document import Part
from wcd.report.results import ReportData

LATENCY_PHASES = ("sampling", "surprisal", "effort", "predictor_score", "predictor_train", "audit")


def pilot_section(data: ReportData) -> Part:
    """The pilot's within-prefix spread of hindsight errors, per task."""
    part = Part()
    if not data.pilot:
        return part
    part.lines += [
        "## Pilot: within-prefix hindsight-error spread",
        "",
        "Base runs a few decision steps; then each of the N candidates of the next step is "
        "executed from the same simulator state and its imagined latents compared with the "
        "encoded real key frames; every branch is finished by Base. Spread = max - min "
        "hindsight error of the N candidates of a prefix.",
        "",
    ]
    header = ["task", "prefixes", "spread median", "spread p90", "max/min median"]
    header += ["error median", "action std median", "branches disagree on success"]
    keys = ("spread_median", "spread_p90", "ratio_median", "error_median", "action_spread_median")
    part.lines += table(
        header,
        [
            [t, str(s["prefixes"]), *(num(s[k]) for k in keys), pct(s["success_mixed"])]
            for t, s in data.pilot.items()
        ],
    )
    draw = partial(F.pilot_plot, data.pilot_rows, data.pilot)
    part.lines += ["", part.figure("pilot", "pilot.png", draw), ""]
    return part


def selection_section(data: ReportData) -> Part:
    """Score-hindsight correlations, regret per variant and per rule on common steps."""
    part = Part()
    sel = data.selection
    if not sel["correlation"]:
        return part
    part.lines += _correlation(sel["correlation"])
    part.lines += _regret(sel["regret"])
    part.lines += _counterfactual(data.counterfactual_regret)
    draw = partial(F.selection_plot, sel, data.counterfactual_regret)
    part.lines += ["", part.figure("selection", "selection.png", draw), ""]
    return part


def _correlation(corr: dict[str, dict[str, Any]]) -> list[str]:
    lines = [
        "## Selection quality",
        "",
        "Per decision step with every candidate's hindsight error (branching), the Spearman "
        "correlation between each score and the hindsight errors (positive: the score ranks "
        "the candidates as reality does; chance 0), averaged over steps with a bootstrap "
        "interval over episodes. `imagined_vs_executed`: the hindsight errors against every "
        "candidate's imagination compared with the executed branch's reality (near 1: the "
        "realized futures barely differ, and ranking by hindsight is ranking the imagined "
        "video's own error).",
        "",
    ]
    cols = list(corr)
    score_names = sorted({s for v in corr.values() for s in v})
    lines += table(
        ["score", *(label(c) for c in cols)],
        [[s, *(mean_ci(corr[c][s]) if s in corr[c] else "-" for c in cols)] for s in score_names],
    )
    return lines


def _regret(regret: dict[str, dict[str, Any]]) -> list[str]:
    lines = [
        "",
        "Regret: hindsight error of the executed candidate minus the best candidate's "
        "(what Oracle-N executes), against a uniformly random pick's; top-1: how often the "
        "executed candidate was the best (chance 1/N).",
        "",
    ]
    lines += table(
        ["variant", "regret", "random-pick regret", "top-1", "chance top-1"],
        [
            [
                label(v),
                mean_ci(r["regret"]),
                mean_ci(r["random_regret"]),
                mean_ci(r["top1"]),
                num(r["chance_top1"][0]),
            ]
            for v, r in regret.items()
        ],
    )
    return lines


def _counterfactual(cf: dict[str, Any]) -> list[str]:
    if not cf:
        return []
    lines = [
        "",
        "Regret of every selection rule recomputed on the same branched steps (each "
        "rule's pick from the recorded scores; Random-N: the expected regret of a uniform "
        "pick; Predictor-only picks at random before warm-up):",
        "",
    ]
    lines += table(
        ["rule", "regret on common steps"],
        [[label(r), mean_ci(v)] for r, v in cf.items()],
    )
    return lines


def spread_section(data: ReportData) -> Part:
    """How much the N branches' real outcomes differ, against the imagined ones."""
    part = Part()
    sp = data.outcome_spread
    if not sp.get("steps"):
        return part
    part.lines += [
        "### How much the candidates' real outcomes differ",
        "",
        f"Over {sp['steps']} branched decision steps: median std across the N realized "
        f"futures {num(sp['real_spread_median'])} against {num(sp['imagined_spread_median'])} "
        f"across the imagined ones (ratio {num(sp['real_over_imagined'])}); median action "
        f"std across candidates {num(sp['action_spread_median'])}; steps where some "
        f"branches succeed within the chunk and others do not: {pct(sp['chunk_success_mixed'])}.",
        "",
    ]
    if math.isfinite(sp.get("hindsight_vs_travel_spearman", math.nan)):
        part.lines += [
            "Hand travel over the chunk: mean within-step Spearman between hindsight error "
            f"and the metres the hand moved {num(sp['hindsight_vs_travel_spearman'])}; the "
            f"executed candidate moved {num(sp['travel_chosen_mean'])} m on average, the "
            f"average candidate {num(sp['travel_all_mean'])} m.",
            "",
        ]
    part.lines += [part.figure("spread", "spread.png", partial(F.spread_plot, sp)), ""]
    return part


def early_error_section(data: ReportData) -> Part:
    """Failure rate by quartile of the early imagination-reality mismatch (paper Figure 5)."""
    early = data.early_error
    if not early["quartiles"]:
        return Part()
    part = Part(["## Early imagination-reality mismatch and failure", ""])
    part.lines += [
        f"Log backward error of the first {early['depth']} decision steps, z-scored per "
        "(task, scene, step) and averaged per episode; episodes cut into quartiles of that "
        f"score (all variants pooled, {early['episodes']} episodes). Mean score of failed "
        f"episodes {num(early['score_failed_mean'])}, of successful ones "
        f"{num(early['score_succeeded_mean'])}.",
        "",
    ]
    part.lines += table(
        ["quartile", "score range", "failure rate"],
        [
            [f"Q{q['quartile']}", f"{q['score_lo']:.2f} .. {q['score_hi']:.2f}", pct(q)]
            for q in early["quartiles"]
        ],
    )
    draw = partial(F.quartile_plot, early)
    part.lines += ["", part.figure("early error", "early-error.png", draw), ""]
    return part


def latency_section(data: ReportData) -> Part:
    """Mean seconds per decision step, split by phase."""
    part = Part()
    if not data.latency:
        return part
    part.lines += [
        "## Latency per decision step (seconds)",
        "",
        "Mean over decision steps. Phases: candidate sampling (video + action flows), flow "
        "surprisal (divergence), path effort, predictor scoring, predictor training and the "
        "audit (encoding the real frames, backward errors), measured on the machine that "
        "ran the sweep. `own`: sampling plus the scores the variant's selector needs (every "
        "variant computed every score here for the analysis); `hindsight`: the privileged "
        "branching, not part of a deployable decision.",
        "",
    ]
    part.lines += table(
        ["variant", "N", "phase", "steps", *LATENCY_PHASES, "own", "hindsight"],
        [
            [
                label(r["variant"]),
                str(r["n"]),
                r["phase"],
                str(r["steps"]),
                *(f"{r.get(k, 0.0):.4f}" for k in LATENCY_PHASES),
                f"{r['own']:.4f}",
                f"{r['hindsight']:.4f}",
            ]
            for r in data.latency
        ],
    )
    draw = partial(F.latency_plot, data.latency)
    part.lines += ["", part.figure("latency", "latency.png", draw), ""]
    return part
