"""Analyses of a sweep's JSON lines: pure functions from records to tables (dicts and lists).

Every rate comes with a 95 % Wilson interval; differences between variants are paired by episode
(same task, scene and seed) with Newcombe's interval (`wcd.base.stats.newcombe_paired`); means
over decision steps come with a bootstrap interval that resamples whole episodes. Rates over a
horizon group or overall pool the episodes of its tasks (equal to the mean of the task rates when
every task has the same number of episodes, as in a finished sweep).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from typing import Any

import numpy as np

from wcd.base.stats import newcombe_paired, paired_capture, rate
from wcd.eval.config import VARIANT_LABELS, VARIANTS, variant_key
from wcd.select import make_selector

Episode = dict[str, Any]
COLUMNS = ("H1", "H2", "H3", "overall")
SCORES = ("surprisal", "effort", "predictor", "fused")
TIMING_KEYS = (
    "sampling",
    "surprisal",
    "effort",
    "features",
    "predictor_score",
    "audit",
    "predictor_train",
    "hindsight",
)


def variant_order(names: Iterable[str]) -> list[str]:
    """Variants in the paper's order (base, random, action, surprisal, predictor, wcd, oracle),
    then the progress oracle."""
    known = list(VARIANTS)
    return sorted(set(names), key=lambda v: (known.index(v) if v in known else len(known), v))


def _select(episodes: Iterable[Episode], scene: str, variant: str, n: int) -> list[Episode]:
    want_n = 1 if VARIANTS.get(variant, ("", False))[1] else n
    return [
        e for e in episodes if e["scene"] == scene and e["variant"] == variant and e["n"] == want_n
    ]


def _column(task: str, horizons: dict[str, Any] | None) -> str | None:
    if horizons is None:
        return None
    return horizons.get("group", {}).get(task)


def check_complete(episodes: list[Episode]) -> dict[str, int]:
    """Duplicated episode lines (should be 0) and the number of distinct episodes."""
    seen: dict[tuple[str, int], int] = defaultdict(int)
    for e in episodes:
        seen[(e["group"], int(e["episode"]))] += 1
    return {"episodes": len(seen), "duplicates": sum(c - 1 for c in seen.values())}


# ------------------------------------------------------------------------------ success tables


def success_table(
    episodes: list[Episode], horizons: dict[str, Any] | None, scene: str, n: int
) -> list[dict[str, Any]]:
    """Rows of the paper's Tables 2-4: per variant, success by horizon group and overall.

    Base is its N = 1 run; every other variant its run with N = `n`.
    """
    rows = []
    for variant in variant_order(e["variant"] for e in episodes):
        sel = _select(episodes, scene, variant, n)
        if not sel:
            continue
        cells = {}
        for col in COLUMNS:
            part = [e for e in sel if col == "overall" or _column(e["task"], horizons) == col]
            cells[col] = rate(sum(bool(e["success"]) for e in part), len(part))
        rows.append(
            {
                "variant": variant,
                "label": VARIANT_LABELS.get(variant, variant),
                "n": sel[0]["n"],
                "cells": cells,
            }
        )
    return rows


def task_table(episodes: list[Episode], scene: str, n: int) -> dict[str, dict[str, Any]]:
    """Success per task (rows) and variant (columns) at N = `n` (Base at 1)."""
    out: dict[str, dict[str, Any]] = defaultdict(dict)
    for variant in variant_order(e["variant"] for e in episodes):
        sel = _select(episodes, scene, variant, n)
        by_task: dict[str, list[bool]] = defaultdict(list)
        for e in sel:
            by_task[e["task"]].append(bool(e["success"]))
        for task, ok in by_task.items():
            out[task][variant] = rate(sum(ok), len(ok))
    return dict(sorted(out.items()))


def _paired_key(e: Episode) -> tuple[str, str, int]:
    return (e["task"], e["scene"], int(e["seed"]))


def paired_differences(
    episodes: list[Episode],
    horizons: dict[str, Any] | None,
    scene: str,
    n: int,
    reference: str = "base",
) -> list[dict[str, Any]]:
    """Each variant minus `reference`, paired by (task, scene, episode seed), by column.

    Only episodes that both variants ran enter a pair; a row's ``unpaired`` counts the episodes
    of the variant and of the reference left out for want of one (an unfinished sweep).
    """
    ref = {_paired_key(e): bool(e["success"]) for e in _select(episodes, scene, reference, n)}
    rows = []
    for variant in variant_order(e["variant"] for e in episodes):
        if variant == reference:
            continue
        mine = {_paired_key(e): bool(e["success"]) for e in _select(episodes, scene, variant, n)}
        keys = sorted(set(ref) & set(mine))
        if not keys:
            continue
        cells = {}
        for col in COLUMNS:
            part = [k for k in keys if col == "overall" or _column(k[0], horizons) == col]
            cells[col] = newcombe_paired([mine[k] for k in part], [ref[k] for k in part])
        rows.append(
            {
                "variant": variant,
                "label": VARIANT_LABELS.get(variant, variant),
                "reference": reference,
                "cells": cells,
                "unpaired": {"variant": len(mine) - len(keys), "reference": len(ref) - len(keys)},
            }
        )
    return rows


def headroom(
    episodes: list[Episode], scene: str, n: int, oracle: str = "oracle-progress"
) -> dict[str, Any] | None:
    """Best-of-N's headroom and how much of it each variant captures, at N = `n`.

    headroom = `oracle` - Base (paired by episode, Newcombe's interval); a variant's capture =
    (variant - Random-N) / (`oracle` - Random-N), paired over the episodes all three ran, with a
    bootstrap interval (`wcd.base.stats.paired_capture`). None unless Base, Random-N and the
    oracle were run at this scene (and N).
    """
    runs = {
        v: {_paired_key(e): bool(e["success"]) for e in _select(episodes, scene, v, n)}
        for v in variant_order(e["variant"] for e in episodes)
    }
    if not (runs.get("base") and runs.get("random") and runs.get(oracle)):
        return None
    both = sorted(set(runs[oracle]) & set(runs["base"]))
    out: dict[str, Any] = {
        "oracle": oracle,
        "n": n,
        "headroom": newcombe_paired(
            [runs[oracle][k] for k in both], [runs["base"][k] for k in both]
        ),
        "capture": {},
    }
    for variant, mine in runs.items():
        if variant in ("base", oracle):
            continue
        keys = sorted(set(mine) & set(runs["random"]) & set(runs[oracle]))
        out["capture"][variant] = {
            "label": VARIANT_LABELS.get(variant, variant),
            **paired_capture(
                [mine[k] for k in keys],
                [runs["random"][k] for k in keys],
                [runs[oracle][k] for k in keys],
            ),
        }
    return out


def n_scaling(episodes: list[Episode], scene: str) -> dict[str, list[dict[str, Any]]]:
    """Success against N per variant (paper Figure 6); N = 1 of every variant is Base."""
    base = [e for e in episodes if e["scene"] == scene and e["variant"] == "base"]
    out: dict[str, list[dict[str, Any]]] = {}
    for variant in variant_order(e["variant"] for e in episodes):
        if variant == "base":
            continue
        points = []
        if base:
            points.append({"N": 1, **rate(sum(bool(e["success"]) for e in base), len(base))})
        counts = sorted(
            {e["n"] for e in episodes if e["variant"] == variant and e["scene"] == scene}
        )
        for n in counts:
            sel = [
                e
                for e in episodes
                if e["variant"] == variant and e["scene"] == scene and e["n"] == n
            ]
            points.append({"N": n, **rate(sum(bool(e["success"]) for e in sel), len(sel))})
        out[variant] = points
    return out


def n_scaling_differences(
    episodes: list[Episode], scene: str, reference: str = "base"
) -> dict[str, dict[int, dict[str, Any]]]:
    """Each variant minus `reference` at every N it ran, paired by episode seed (the gain the
    paper's Figure 6 plots): variant -> N -> the overall cell of `paired_differences`."""
    counts = sorted({e["n"] for e in episodes if e["scene"] == scene and e["variant"] != "base"})
    out: dict[str, dict[int, dict[str, Any]]] = {}
    for n in counts:
        for row in paired_differences(episodes, None, scene, n, reference):
            if row["variant"] != "base":
                out.setdefault(row["variant"], {})[n] = row["cells"]["overall"]
    return {v: out[v] for v in variant_order(out)}


# ------------------------------------------------------------------------------------ latency


def latency(episodes: list[Episode]) -> list[dict[str, Any]]:
    """Mean seconds per decision step, split by phase, per (variant, N) and warm-up phase.

    "hindsight" is the privileged branching (Oracle-N, analysis), not part of a deployable
    decision; "decision" is the planner's act() without it, "audit + train" what observe() adds.
    With score_all, every variant computes every score: the per-phase columns are the costs of
    each signal, and "own" sums the phases the variant's selector actually needs.
    """
    acc: dict[tuple[str, int, str], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for e in episodes:
        for d in e.get("decisions", []):
            t = d.get("timings") or {}
            key = (e["variant"], int(e["n"]), d.get("phase", "pre-warm"))
            for k in TIMING_KEYS:
                acc[key][k].append(float(t.get(k, 0.0)))
            acc[key]["decision"].append(float(t.get("total", 0.0)) - float(t.get("hindsight", 0.0)))
            warm = d.get("phase") == "post-warm"
            needs = make_selector(VARIANTS[e["variant"]][0]).needs(warm)
            own = t.get("sampling", 0.0) + t.get("features", 0.0)
            own += sum(
                t.get(k, 0.0)
                for k, need in (
                    ("surprisal", "surprisal"),
                    ("effort", "effort"),
                    ("predictor_score", "predictor"),
                    ("demo_progress", "demo_progress"),
                    ("hindsight", "hindsight"),
                )
                if need in needs
            )
            acc[key]["own"].append(own)
    rows = []
    for (variant, n, phase), cols in sorted(
        acc.items(), key=lambda kv: (variant_key(kv[0][0]), kv[0])
    ):
        rows.append(
            {
                "variant": variant,
                "n": n,
                "phase": phase,
                "steps": len(cols["decision"]),
                **{k: float(np.mean(v)) for k, v in cols.items()},
            }
        )
    return rows


# ------------------------------------------------------------------------------------ summary


def summary(episodes: list[Episode], sweep: dict[str, Any] | None = None) -> dict[str, Any]:
    """summary.json: success per (scene, variant, N) and per task, in LeRobot's key names
    (pc_success, n_episodes, eval_ep_s) plus Wilson intervals."""
    groups: dict[tuple[str, str, int], list[Episode]] = defaultdict(list)
    for e in episodes:
        groups[(e["scene"], e["variant"], int(e["n"]))].append(e)
    rows = []
    for (scene, variant, n), sel in sorted(
        groups.items(), key=lambda kv: (kv[0][0], variant_key(kv[0][1]), kv[0][2])
    ):
        r = rate(sum(bool(e["success"]) for e in sel), len(sel))
        per_task: dict[str, list[bool]] = defaultdict(list)
        for e in sel:
            per_task[e["task"]].append(bool(e["success"]))
        rows.append(
            {
                "scene": scene,
                "variant": variant,
                "n": n,
                "n_episodes": len(sel),
                "pc_success": 100.0 * r["rate"],
                "ci95": [100.0 * r["lo"], 100.0 * r["hi"]],
                "eval_ep_s": float(np.mean([e["seconds"] for e in sel])),
                "steps_mean": float(np.mean([e["steps"] for e in sel])),
                "per_task": {
                    t: {"n_episodes": len(v), "pc_success": 100.0 * sum(v) / len(v)}
                    for t, v in sorted(per_task.items())
                },
            }
        )
    return {
        **check_complete(episodes),
        "fingerprint": (sweep or {}).get("fingerprint"),
        "results": rows,
    }


def summary_lines(result: dict[str, Any]) -> list[str]:
    """A few printable lines of a summary."""
    lines = [f"{result['episodes']} episodes, {result['duplicates']} duplicated"]
    for r in result["results"]:
        lo, hi = r["ci95"]
        lines.append(
            f"  {r['scene']:<5} {VARIANT_LABELS.get(r['variant'], r['variant']):<15} N={r['n']:<2} "
            f"{r['pc_success']:5.1f}% [{lo:5.1f}, {hi:5.1f}]  ({r['n_episodes']} episodes, "
            f"{r['eval_ep_s']:.1f} s each)"
        )
    return lines
