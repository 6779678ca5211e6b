"""How well the scores select: the pilot's branches, selection quality against hindsight,
the counterfactual regret of every rule (the real selectors on recorded scores), how much the
candidates' outcomes differ, and the early-error quartiles (paper Figure 5).

Pure functions from a sweep's JSON lines to tables, as in `wcd.eval.analysis`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from wcd.base.stats import cluster_bootstrap, rate, spearman
from wcd.eval.config import variant_key
from wcd.record import StepRecord
from wcd.select import SELECTORS, Score, Selector, StepScores, make_selector

Episode = dict[str, Any]
SCORES = ("surprisal", "effort", "predictor", "fused")


# ------------------------------------------------------------------------------------- pilot


def pilot_summary(pilot: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task: the within-prefix spread of hindsight errors (max - min over the N executed
    candidates), its median and 90th percentile over prefixes, the max/min ratio, and how often
    the branches disagree on eventual success (some succeed, some fail)."""
    by_task: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in pilot:
        if not row.get("ended_early") and row.get("hindsight"):
            by_task[row["task"]].append(row)
    by_task["all"] = [r for rows in list(by_task.values()) for r in rows]
    out = {}
    for task, rows in sorted(by_task.items()):
        if not rows:
            continue
        spread = [max(r["hindsight"]) - min(r["hindsight"]) for r in rows]
        ratio = [max(r["hindsight"]) / max(min(r["hindsight"]), 1e-12) for r in rows]
        mixed = [0 < sum(r["success"]) < len(r["success"]) for r in rows]
        out[task] = {
            "prefixes": len(rows),
            "spread_median": float(np.median(spread)),
            "spread_p90": float(np.quantile(spread, 0.9)),
            "ratio_median": float(np.median(ratio)),
            "error_median": float(np.median([np.median(r["hindsight"]) for r in rows])),
            "action_spread_median": float(np.median([r["action_spread"] for r in rows])),
            "success_mixed": rate(sum(mixed), len(mixed)),
            "branch_success": rate(
                sum(sum(r["success"]) for r in rows), sum(len(r["success"]) for r in rows)
            ),
        }
    return out


# ---------------------------------------------------------------------------- selection quality


def _steps_with_hindsight(episodes: list[Episode]) -> Iterable[tuple[Episode, dict[str, Any]]]:
    for e in episodes:
        for d in e.get("decisions", []):
            h = (d.get("scores") or {}).get("hindsight")
            if h is not None and d["n"] > 1 and all(math.isfinite(x) for x in h):
                yield e, d


def selection_quality(episodes: list[Episode]) -> dict[str, Any]:
    """Per decision step with hindsight errors (Oracle-N, or every variant when the sweep
    branched every step): Spearman between each score and the candidates' hindsight errors,
    and the executed candidate's regret against the best one (what Oracle-N would pick).

    Returns {"correlation": {variant or "all": {score: (mean, lo, hi, steps)}},
    "regret": {variant: {...}}}. "imagined_vs_executed" is the Spearman between the hindsight
    errors and every candidate's imagination against the *executed* branch's reality: close to 1
    when the realized futures barely differ, i.e. when the ranking is the imagined video's own
    error rather than a difference in outcomes.
    """
    per: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    regret: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(
        lambda: defaultdict(lambda: defaultdict(list))
    )
    for e, d in _steps_with_hindsight(episodes):
        h = np.asarray(d["scores"]["hindsight"], dtype=np.float64)
        ep = f"{e['group']}#{e['episode']}"
        names = {s: (d["scores"] or {}).get(s) for s in SCORES}
        if e["variant"] == "oracle":
            names.pop("fused")  # Oracle-N's fused score is the hindsight error itself
        if d.get("all_frame_errors"):
            names["imagined_vs_executed"] = [
                float(np.nanmean(row)) if row else math.nan for row in d["all_frame_errors"]
            ]
        for name, values in names.items():
            if values is None or len(values) != len(h):
                continue
            rho = spearman(values, h)
            if math.isfinite(rho):
                for key in (e["variant"], "all"):
                    per[key][name][ep].append(rho)
        best = float(h.min())
        chosen = int(d["chosen"])
        reg = regret[e["variant"]]
        reg["regret"][ep].append(float(h[chosen]) - best)
        reg["random_regret"][ep].append(float(h.mean()) - best)
        reg["top1"][ep].append(float(h[chosen] <= best))
        reg["chance_top1"][ep].append(1.0 / len(h))
        reg["hindsight_chosen"][ep].append(float(h[chosen]))
    corr = {
        v: {s: cluster_bootstrap(list(eps.values())) for s, eps in scores.items()}
        for v, scores in per.items()
    }
    reg_out = {
        v: {k: cluster_bootstrap(list(eps.values())) for k, eps in stats.items()}
        for v, stats in regret.items()
    }
    return {
        "correlation": dict(sorted(corr.items(), key=lambda kv: variant_key(kv[0]))),
        "regret": dict(sorted(reg_out.items(), key=lambda kv: variant_key(kv[0]))),
    }


def rule_choice(decision: dict[str, Any], rule: str, z_eps: float = 1e-6) -> int | None:
    """The candidate the selector `rule` picks from a decision step's recorded scores (its
    JSON line, see `StepRecord.from_dict`): what the live selector picked on the same scores,
    non-finite scores included (they rank last). None where a score it needs was not recorded,
    and where it picks at random (Random-N, Predictor-only before warm-up, Coherence at an
    episode's first step): a random pick is a draw from the planner's selection generator, whose
    state at a step the record does not hold (it depends on every earlier draw of the episode;
    replaying the episode's records in order from the generator's seed reproduces the picks)."""
    record = StepRecord.from_dict(decision)
    return _recorded_choice(make_selector(rule), record, record.step_scores(), z_eps)


def _recorded_choice(
    selector: Selector, record: StepRecord, scores: StepScores, z_eps: float
) -> int | None:
    """`selector`'s pick on `scores` at `record`'s phase and lambda; None as in `rule_choice`."""
    warm = record.warm
    if selector.uniform(warm, scores.first) or any(
        scores.find(s) is None for s in selector.needs(warm)
    ):
        return None
    # deterministic at this phase: the generator is never drawn from
    return selector.choose(scores, record.lam, warm, torch.Generator(), z_eps).index


def _finite(scores: StepScores, names: Iterable[Score]) -> bool:
    """Whether every named score was recorded and is finite for every candidate."""
    return all(
        scores.find(s) is not None and bool(torch.isfinite(scores.get(s)).all()) for s in names
    )


def counterfactual_regret(episodes: list[Episode], z_eps: float = 1e-6) -> dict[str, Any]:
    """Regret of every selection rule on the *same* branched decision steps.

    At a step where every candidate's hindsight error is known, each registered selector is
    run on the recorded scores (`rule_choice`; Random-N, Predictor-only before warm-up and
    Coherence at a first step: the expected regret of a uniform pick) and its regret is the hindsight error of its pick minus
    the best. A rule is left out at a step where a score it needs is missing or not finite.
    Unlike `selection_quality`'s regret, which is measured on each variant's own trajectory,
    all rules face the same states here (those of the branched groups, e.g. Oracle-N's when
    only Oracle-N branches).
    """
    # wcd-progress with its default weight: the records do not hold a sweep's setting
    selectors = [make_selector(name) for name in SELECTORS]
    acc: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for e, d in _steps_with_hindsight(episodes):
        h = np.asarray(d["scores"]["hindsight"], dtype=np.float64)
        best = float(h.min())
        ep = f"{e['group']}#{e['episode']}"
        record = StepRecord.from_dict(d)
        scores = record.step_scores()
        for selector in selectors:
            if selector.uniform(record.warm, scores.first):
                acc[selector.name][ep].append(float(h.mean()) - best)
                continue
            if _finite(scores, selector.needs(record.warm)):
                i = _recorded_choice(selector, record, scores, z_eps)
                assert i is not None
                acc[selector.name][ep].append(float(h[i]) - best)
    return {
        rule: cluster_bootstrap(list(eps.values()))
        for rule, eps in sorted(acc.items(), key=lambda kv: variant_key(kv[0]))
    }


def outcome_spread(episodes: list[Episode]) -> dict[str, Any]:
    """How much the N branches' real outcomes differ at a decision step (from the branching
    logs): the spread of the realized latent futures against that of the imagined ones and of the
    action chunks (mean over entries of the std across candidates), and how often some branches
    succeed within the chunk while others do not."""
    real, imagined, actions, mixed = [], [], [], []
    travel_rho: list[float] = []
    travel_chosen: list[float] = []
    travel_mean: list[float] = []
    for e in episodes:
        for d in e.get("decisions", []):
            b = d.get("branch")
            if not b or d["n"] < 2:
                continue
            real.append(b["real_spread"])
            imagined.append(b["imagined_spread"])
            actions.append(b["action_spread"])
            s = b["chunk_success"]
            mixed.append(0 < sum(s) < len(s))
            travel = b.get("hand_travel")
            h = (d.get("scores") or {}).get("hindsight")
            if travel and h and len(travel) == len(h):
                rho = spearman(h, travel)
                if math.isfinite(rho):
                    travel_rho.append(rho)
                travel_chosen.append(travel[int(d["chosen"])])
                travel_mean.append(float(np.mean(travel)))
    if not real:
        return {"steps": 0}
    return {
        "steps": len(real),
        "real_spread_median": float(np.median(real)),
        "imagined_spread_median": float(np.median(imagined)),
        "real_over_imagined": float(np.median(real) / max(np.median(imagined), 1e-12)),
        "action_spread_median": float(np.median(actions)),
        "chunk_success_mixed": rate(sum(mixed), len(mixed)),
        "real_spread": real,
        "imagined_spread": imagined,
        # does a low hindsight error mean a candidate that moves the hand less?
        "hindsight_vs_travel_spearman": float(np.mean(travel_rho)) if travel_rho else math.nan,
        "travel_chosen_mean": float(np.mean(travel_chosen)) if travel_chosen else math.nan,
        "travel_all_mean": float(np.mean(travel_mean)) if travel_mean else math.nan,
    }


# --------------------------------------------------------------------------- early error (Fig 5)


def early_error_quartiles(
    episodes: list[Episode], depth: int = 3, variants: Iterable[str] | None = None
) -> dict[str, Any]:
    """Failure rate by quartile of the early imagination-reality mismatch (paper Figure 5).

    For each episode, the log backward error log b_m of its first `depth` decision steps is
    normalized per (task, scene, m) (z-score over the episodes considered, so that tasks and
    depths of different scale are comparable) and averaged; episodes are split into four
    groups of equal size by that score, lowest first.
    """
    keep = set(variants) if variants is not None else None
    eps = [e for e in episodes if keep is None or e["variant"] in keep]
    logs: dict[tuple[str, str, int], list[tuple[int, float]]] = defaultdict(list)
    for i, e in enumerate(eps):
        for d in e.get("decisions", [])[:depth]:
            b = d.get("backward_error")
            if b is not None and math.isfinite(b):
                logs[(e["task"], e["scene"], int(d["step"]))].append((i, math.log(max(b, 1e-12))))
    per_episode: dict[int, list[float]] = defaultdict(list)
    for values in logs.values():
        x = np.array([v for _, v in values])
        mu, sd = x.mean(), x.std()
        for (i, _), v in zip(values, x, strict=True):
            per_episode[i].append(float((v - mu) / sd) if sd > 0 else 0.0)
    scored = sorted((float(np.mean(v)), i) for i, v in per_episode.items())
    quartiles = []
    for q, part in enumerate(np.array_split(np.arange(len(scored)), 4)):
        if len(part) == 0:
            continue
        members = [scored[j] for j in part]
        failures = sum(not eps[i]["success"] for _, i in members)
        quartiles.append(
            {
                "quartile": q + 1,
                "score_lo": members[0][0],
                "score_hi": members[-1][0],
                **rate(failures, len(members)),
            }
        )
    fail = [s for s, i in scored if not eps[i]["success"]]
    ok = [s for s, i in scored if eps[i]["success"]]
    return {
        "episodes": len(scored),
        "depth": depth,
        "quartiles": quartiles,
        "score_failed_mean": float(np.mean(fail)) if fail else math.nan,
        "score_succeeded_mean": float(np.mean(ok)) if ok else math.nan,
    }
