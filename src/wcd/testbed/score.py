"""Scoring selection rules on a testbed: each rule's pick against the branches' outcomes.

A rule is either a registered selector run on the state's recorded scores (the real selector,
as `wcd.eval.selection.rule_choice` runs it) or a signal of `wcd.testbed.signals` (its argmin).
Per rule, on an eventual-success testbed: how often its pick's episode succeeded against a
uniformly random pick (the mean over the branches), overall and on the states whose branches
disagree, and the regret against the best branch. On every testbed: its pick's chunk progress
against a random pick's (`progress_gain`; `lookahead_gain` where the testbed ran Base chunks
after each candidate's), and the mean within-state Spearman correlation of its score with each
outcome the testbed holds (eventual success, chunk progress, lookahead progress). Intervals
resample whole episodes.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from wcd.base.stats import cluster_bootstrap, spearman
from wcd.scores.demo_progress import ProgressHead
from wcd.scores.verifier import Verifier
from wcd.select import SELECTORS, StepScores, make_selector
from wcd.testbed.signals import SIGNALS, add_demo_progress, add_verifier
from wcd.testbed.store import State


def selector_pick(
    state: State, name: str, progress_weight: float = 1.0, scores: StepScores | None = None
) -> tuple[int, np.ndarray | None] | None:
    """The selector's pick at the state and the score it minimized ([N], lower better); None
    where the recorded scores do not determine the pick (a uniform draw, a missing score).
    `progress_weight` is wcd-progress's (`make_selector`); `scores`, the record's
    `step_scores()` where the caller has them already."""
    record = state.record
    selector = make_selector(name, progress_weight)
    if selector.uniform(record.warm, record.step == 0):
        return None
    try:
        scores = record.step_scores() if scores is None else scores
        choice = selector.choose(scores, record.lam, record.warm, torch.Generator())
    except ValueError:
        return None
    fused = None if choice.fused is None else choice.fused.detach().numpy().astype(np.float64)
    return choice.index, fused


def weighted_rule(weight: float) -> str:
    """The rule name of wcd-progress at another weight of the demonstration progress."""
    return f"wcd-progress@{weight:g}"


def rule_picks(
    state: State, progress_weights: Sequence[float] = ()
) -> dict[str, tuple[int, np.ndarray | None]]:
    """Every rule's (pick, score) at the state; wcd-progress also at each of `progress_weights`
    (rules named by `weighted_rule`), so that its weight is chosen on the testbed."""
    out: dict[str, tuple[int, np.ndarray | None]] = {}
    scores = state.record.step_scores()  # once for every rule
    for name, cls in SELECTORS.items():
        if cls.variant:
            pick = selector_pick(state, name, scores=scores)
            if pick is not None:
                out[name] = pick
    for weight in progress_weights:
        pick = selector_pick(state, "wcd-progress", weight, scores)
        if pick is not None:
            out[weighted_rule(weight)] = pick
    for name, (signal, _) in SIGNALS.items():
        values = signal(state)
        finite = np.where(np.isfinite(values), values, np.inf)
        out[name] = (int(np.argmin(finite)), values)
    return out


def _interval(per_episode: dict[str, list[float]]) -> dict[str, float]:
    mean, lo, hi, count = cluster_bootstrap(list(per_episode.values()))
    return {"mean": mean, "lo": lo, "hi": hi, "states": count}


def score_states(
    states: list[State],
    progress_head: ProgressHead | None = None,
    progress_weights: Sequence[float] = (),
    verifier: Verifier | None = None,
) -> dict[str, Any]:
    """Every rule's metrics over `states` (see the module docstring); with `progress_head`, the
    demonstration progress it reads in the stored latents is put into every state's record
    first, so the selectors that read it are scored too (wcd-progress also at each of
    `progress_weights`); with `verifier`, its score likewise, for the verifier selector."""
    for weight in progress_weights:
        make_selector("wcd-progress", weight)  # refuses a weight it cannot use, before any work
    if progress_head is not None:
        for state in states:
            add_demo_progress(state, progress_head)
    if verifier is not None:
        for state in states:
            add_verifier(state, verifier)
    acc: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for state in states:
        episode = state.episode
        outcomes = {"progress": state.progress}
        if state.finished:
            outcomes["success"] = state.success.astype(np.float64)
        if state.lookahead is not None:
            outcomes["lookahead"] = state.lookahead
        for name, (pick, score) in rule_picks(state, progress_weights).items():
            m = acc[name]
            if state.finished:
                success = outcomes["success"]
                gain = success[pick] - success.mean()
                m["gain"][episode].append(gain)
                m["pick_success"][episode].append(success[pick])
                m["random_success"][episode].append(success.mean())
                m["regret"][episode].append(success.max() - success[pick])
                if state.disagree:
                    m["gain_disagree"][episode].append(gain)
                    m["pick_success_disagree"][episode].append(success[pick])
                    m["random_success_disagree"][episode].append(success.mean())
            for outcome in ("progress", "lookahead"):
                if outcome in outcomes:
                    values = outcomes[outcome]
                    m[f"{outcome}_gain"][episode].append(values[pick] - values.mean())
            if score is not None:
                for outcome, values in outcomes.items():
                    rho = spearman(-score, values)
                    if math.isfinite(rho):
                        m[f"spearman_{outcome}"][episode].append(rho)
    return {
        "states": len(states),
        "disagree": sum(s.disagree for s in states),
        "per_step": not any(s.finished for s in states),
        "outcomes": outcome_summary(states),
        "rules": {
            name: {metric: _interval(values) for metric, values in metrics.items()}
            for name, metrics in acc.items()
        },
    }


def outcome_summary(states: list[State]) -> dict[str, dict[str, float]]:
    """Per scene: how often the branches of a state disagree on eventual success (a per-step
    testbed's: on success within the chunk), all fail (a failure no choice among the candidates
    avoids), or all succeed; the median within-state spread (max - min) of the chunk progress;
    and the correlation, on the same states, of the hindsight error with how much each branch's
    real scene changed."""
    from wcd.testbed.signals import real_motion

    out: dict[str, dict[str, float]] = {}
    for scene in sorted({s.line["scene"] for s in states}):
        mine = [s for s in states if s.line["scene"] == scene]
        rhos = [
            spearman(np.asarray(s.record.scores["hindsight"], dtype=np.float64), -real_motion(s))
            for s in mine
        ]
        finite = [r for r in rhos if math.isfinite(r)]
        won = [_won(s) for s in mine]
        out[scene] = {
            "states": len(mine),
            "disagree": float(np.mean([s.disagree for s in mine])),
            "all_fail": float(np.mean([not w.any() for w in won])),
            "all_succeed": float(np.mean([w.all() for w in won])),
            "branch_success": float(np.mean([w.mean() for w in won])),
            "progress_spread": float(np.median([np.ptp(s.progress) for s in mine])),
            "rho_hindsight_real_motion": float(np.mean(finite)) if finite else math.nan,
        }
    return out


def _won(state: State) -> np.ndarray:
    """bool [N] each branch's eventual success, or its success within its chunk where the
    testbed did not finish the branches."""
    if state.finished:
        return state.success
    return np.asarray([b["chunk_success"] for b in state.line["branches"]], dtype=bool)


def privileged(name: str) -> bool:
    name = name.split("@")[0]
    if name in SELECTORS:
        return SELECTORS[name].privileged
    return SIGNALS[name][1]


def tag(name: str) -> str:
    """The rule's name as tables print it: marked where it is not reward-free."""
    if privileged(name):
        return f"{name} (privileged)"
    if name in SELECTORS and SELECTORS[name].trained_on_rewards:
        return f"{name} (trained on rewards)"
    return name


def score_lines(result: dict[str, Any]) -> list[str]:
    """A plain-text table of `score_states`' result, one rule a line."""

    def cell(m: dict[str, Any], key: str, unit: str) -> str:
        c = m.get(key)
        if c is None or not math.isfinite(c["mean"]):
            return "-"
        # points of success, rank correlations, progress (success counts 1, reward below 1)
        scale, digits = {"pts": (100.0, 1), "rho": (1.0, 2), "progress": (1.0, 4)}[unit]
        lo = c["lo"] if math.isfinite(c["lo"]) else math.nan
        hi = c["hi"] if math.isfinite(c["hi"]) else math.nan
        return (
            f"{scale * c['mean']:+.{digits}f} [{scale * lo:+.{digits}f}, {scale * hi:+.{digits}f}]"
        )

    per_step = result.get("per_step", False)
    what = "on success within the chunk" if per_step else "on success"
    columns = [
        ("gain vs random (pts)", "gain", "pts"),
        ("gain, disagreeing", "gain_disagree", "pts"),
        ("progress gain", "progress_gain", "progress"),
        ("rho success", "spearman_success", "rho"),
        ("rho progress", "spearman_progress", "rho"),
    ]
    if any("lookahead_gain" in m for m in result["rules"].values()):
        columns += [
            ("lookahead gain", "lookahead_gain", "progress"),
            ("rho lookahead", "spearman_lookahead", "rho"),
        ]
    if per_step:
        columns = [c for c in columns if c[1] not in ("gain", "gain_disagree", "spearman_success")]
    lines = [f"{result['states']} states, {result['disagree']} where the branches disagree {what}"]
    for scene, o in result.get("outcomes", {}).items():
        lines.append(
            f"  {scene}: {o['states']} states, branches disagree {100 * o['disagree']:.0f} %, "
            f"all fail {100 * o['all_fail']:.0f} %, all succeed {100 * o['all_succeed']:.0f} %; "
            f"median progress spread {o.get('progress_spread', math.nan):.4f}; "
            f"rho(hindsight, real motion) {o['rho_hindsight_real_motion']:+.2f}"
        )
    lines.append(f"{'rule':<30}" + "".join(f" {title:>24}" for title, _, _ in columns))
    for name, m in result["rules"].items():
        lines.append(
            f"{tag(name):<30}" + "".join(f" {cell(m, key, pts):>24}" for _, key, pts in columns)
        )
    return lines
