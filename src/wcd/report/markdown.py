"""A results folder -> report.md, report.json (every number of the report) and figures/*.png.

from wcd.report import build_report
path = build_report("runs/mt10-hard")          # runs/mt10-hard/report/report.md
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from wcd.eval import analysis as A
from wcd.eval.config import VARIANT_LABELS
from wcd.eval.store import HORIZONS, ResultsStore, write_json


def pct(cell: dict[str, Any]) -> str:
    """ "45.0 [32.1, 58.6] (9/20)": a rate in percent with its interval and counts."""
    if not cell["n"]:
        return "-"
    return f"{100 * cell['rate']:.1f} [{100 * cell['lo']:.1f}, {100 * cell['hi']:.1f}] ({cell['k']}/{cell['n']})"


def diff_cell(cell: dict[str, Any]) -> str:
    """A paired difference in points with its interval; * when the interval excludes 0."""
    if not cell["n"]:
        return "-"
    star = " *" if cell["lo"] > 0 or cell["hi"] < 0 else ""
    return (
        f"{100 * cell['diff']:+.1f} [{100 * cell['lo']:+.1f}, {100 * cell['hi']:+.1f}]"
        f" (+{cell['b']}/-{cell['c']}){star}"
    )


def _num(x: float, digits: int = 3) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _mean_ci(t: tuple[float, float, float, int] | list[Any]) -> str:
    mean, lo, hi, count = t
    if count == 0:
        return "-"
    if not math.isfinite(lo):
        return f"{_num(mean)} (n={count})"
    return f"{_num(mean)} [{_num(lo)}, {_num(hi)}] (n={count})"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def analyse(root: str | Path) -> dict[str, Any]:
    """Every analysis of a results folder, as one JSON-ready dict."""
    store = ResultsStore(root)
    episodes = store.episodes()
    pilot = store.pilot()
    sweep = store.sweep() if (store.root / "sweep.json").exists() else {}
    hpath = store.root / HORIZONS
    horizons = json.loads(hpath.read_text()) if hpath.exists() else None
    scenes = sorted({e["scene"] for e in episodes})
    ns = sorted({e["n"] for e in episodes if e["variant"] != "base"}) or [1]
    n_main = max(ns)
    out: dict[str, Any] = {
        "sweep": sweep,
        "horizons": horizons,
        "completeness": A.check_complete(episodes),
        "n_main": n_main,
        "scenes": {},
        "pilot": A.pilot_summary(pilot),
        "selection": A.selection_quality(episodes),
        "counterfactual_regret": A.counterfactual_regret(episodes),
        "outcome_spread": A.outcome_spread(episodes),
        "early_error": A.early_error_quartiles(episodes),
        "early_error_by_variant": {
            v: A.early_error_quartiles(episodes, variants=[v])
            for v in A.variant_order(e["variant"] for e in episodes)
        },
        "latency": A.latency(episodes),
    }
    for scene in scenes:
        out["scenes"][scene] = {
            "success": {n: A.success_table(episodes, horizons, scene, n) for n in ns},
            "vs_base": A.paired_differences(episodes, horizons, scene, n_main, "base"),
            "vs_random": A.paired_differences(episodes, horizons, scene, n_main, "random"),
            "per_task": A.task_table(episodes, scene, n_main),
            "n_scaling": A.n_scaling(episodes, scene),
        }
    return out


def build_report(root: str | Path, out: str | Path | None = None) -> Path:
    """Write report.md, report.json and figures/ for the results folder `root`; returns the
    path of report.md (default folder: `root`/report)."""
    from wcd.report import figures as F

    root = Path(root)
    if not (root / "episodes.jsonl").exists() and not (root / "pilot.jsonl").exists():
        raise FileNotFoundError(f"{root} holds no episodes.jsonl or pilot.jsonl")
    out = Path(out) if out is not None else root / "report"
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    data = analyse(root)
    write_json(out / "report.json", _jsonable(data))

    md: list[str] = []
    cfg = data["sweep"].get("config", {})
    comp = data["completeness"]
    md += [
        "# WCD evaluation report",
        "",
        f"Results folder `{root}`: {comp['episodes']} episodes ({comp['duplicates']} duplicated lines), "
        f"{len(ResultsStore(root).pilot())} pilot prefixes. Sweep fingerprint "
        f"`{data['sweep'].get('fingerprint')}`; tasks `{cfg.get('tasks')}`, scenes "
        f"{cfg.get('scenes')}, N {cfg.get('n')}, {cfg.get('episodes')} episodes per group x "
        f"{cfg.get('seed_groups')} seed group(s), step budget {cfg.get('max_steps')}, "
        f"checkpoint `{cfg.get('checkpoint') or 'reference'}`.",
        "",
        "Rates: percent with a 95 % Wilson interval and (successes/episodes). Differences: "
        "percentage points, paired by episode seed, with a 95 % Newcombe interval for paired "
        "proportions (method 10); (+b/-c) counts the episodes only the variant / only the "
        "reference solved; * marks an interval that excludes 0. Rates over a horizon group pool "
        "its tasks' episodes.",
        "",
    ]
    hz = data["horizons"]
    if hz:
        md += ["## Horizon groups", "", hz["definition"] + ".", ""]
        rows = [
            [t, hz["group"][t], _num(hz["median"][t]), f"{100 * hz['success_rate'][t]:.0f}%"]
            for t in sorted(hz["group"], key=lambda t: (hz["group"][t], hz["median"][t] or 1e9))
        ]
        md += [*_table(["task", "group", "expert median steps", "expert success"], rows), ""]

    for scene, sd in data["scenes"].items():
        md += [f"## Success, {scene} scenes", ""]
        for n, rows in sd["success"].items():
            md += [f"N = {n} (Base: N = 1).", ""]
            md += _table(
                ["variant", *A.COLUMNS],
                [[r["label"], *(pct(r["cells"][c]) for c in A.COLUMNS)] for r in rows],
            )
            md += [""]
            F.success_bars(rows, f"{scene}, N = {n}", figs / f"success-{scene}-n{n}.png")
            md += [f"![success]({Path('figures') / f'success-{scene}-n{n}.png'})", ""]
        for name, key in (("Base", "vs_base"), ("Random-N", "vs_random")):
            if sd[key]:
                md += [f"Paired differences against {name} (N = {data['n_main']}):", ""]
                md += _table(
                    ["variant", *A.COLUMNS],
                    [[r["label"], *(diff_cell(r["cells"][c]) for c in A.COLUMNS)] for r in sd[key]],
                )
                md += [""]
        variants = sorted({v for row in sd["per_task"].values() for v in row}, key=A._vkey)
        md += [f"Per task (N = {data['n_main']}):", ""]
        md += _table(
            ["task", *(VARIANT_LABELS.get(v, v) for v in variants)],
            [
                [t, *(pct(row[v]) if v in row else "-" for v in variants)]
                for t, row in sd["per_task"].items()
            ],
        )
        md += [""]
        if any(len(p) > 1 for p in sd["n_scaling"].values()):
            F.n_scaling_plot(sd["n_scaling"], f"{scene} scenes", figs / f"n-scaling-{scene}.png")
            md += ["### N-scaling", ""]
            all_n = sorted({p["N"] for pts in sd["n_scaling"].values() for p in pts})
            md += _table(
                ["variant", *(f"N={n}" for n in all_n)],
                [
                    [
                        VARIANT_LABELS.get(v, v),
                        *(next((pct(p) for p in pts if p["N"] == n), "-") for n in all_n),
                    ]
                    for v, pts in sd["n_scaling"].items()
                ],
            )
            md += ["", f"![N-scaling](figures/n-scaling-{scene}.png)", ""]

    if data["pilot"]:
        md += [
            "## Pilot: within-prefix hindsight-error spread",
            "",
            "Base runs a few decision steps; then each of the N candidates of the next step is "
            "executed from the same simulator state and its imagined latents compared with the "
            "encoded real key frames; every branch is finished by Base. Spread = max - min "
            "hindsight error of the N candidates of a prefix.",
            "",
        ]
        md += _table(
            [
                "task",
                "prefixes",
                "spread median",
                "spread p90",
                "max/min median",
                "error median",
                "action std median",
                "branches disagree on success",
            ],
            [
                [
                    t,
                    str(s["prefixes"]),
                    _num(s["spread_median"]),
                    _num(s["spread_p90"]),
                    _num(s["ratio_median"]),
                    _num(s["error_median"]),
                    _num(s["action_spread_median"]),
                    pct(s["success_mixed"]),
                ]
                for t, s in data["pilot"].items()
            ],
        )
        F.pilot_plot(ResultsStore(root).pilot(), data["pilot"], figs / "pilot.png")
        md += ["", "![pilot](figures/pilot.png)", ""]

    sel = data["selection"]
    if sel["correlation"]:
        md += [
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
        cols = list(sel["correlation"])
        score_names = sorted({s for v in sel["correlation"].values() for s in v})
        md += _table(
            ["score", *(VARIANT_LABELS.get(c, c) for c in cols)],
            [
                [
                    s,
                    *(
                        _mean_ci(sel["correlation"][c][s]) if s in sel["correlation"][c] else "-"
                        for c in cols
                    ),
                ]
                for s in score_names
            ],
        )
        md += [
            "",
            "Regret: hindsight error of the executed candidate minus the best candidate's "
            "(what Oracle-N executes), against a uniformly random pick's; top-1: how often the "
            "executed candidate was the best (chance 1/N).",
            "",
        ]
        md += _table(
            ["variant", "regret", "random-pick regret", "top-1", "chance top-1"],
            [
                [
                    VARIANT_LABELS.get(v, v),
                    _mean_ci(r["regret"]),
                    _mean_ci(r["random_regret"]),
                    _mean_ci(r["top1"]),
                    _num(r["chance_top1"][0]),
                ]
                for v, r in sel["regret"].items()
            ],
        )
        cf = data["counterfactual_regret"]
        if cf:
            md += [
                "",
                "Regret of every selection rule recomputed on the same branched steps (each "
                "rule's pick from the recorded scores; Random-N: the expected regret of a uniform "
                "pick; Predictor-only picks at random before warm-up):",
                "",
            ]
            md += _table(
                ["rule", "regret on common steps"],
                [[VARIANT_LABELS.get(r, r), _mean_ci(v)] for r, v in cf.items()],
            )
        F.selection_plot(sel, data["counterfactual_regret"], figs / "selection.png")
        md += ["", "![selection](figures/selection.png)", ""]
    sp = data["outcome_spread"]
    if sp.get("steps"):
        md += [
            "### How much the candidates' real outcomes differ",
            "",
            f"Over {sp['steps']} branched decision steps: median std across the N realized "
            f"futures {_num(sp['real_spread_median'])} against {_num(sp['imagined_spread_median'])} "
            f"across the imagined ones (ratio {_num(sp['real_over_imagined'])}); median action "
            f"std across candidates {_num(sp['action_spread_median'])}; steps where some "
            f"branches succeed within the chunk and others do not: {pct(sp['chunk_success_mixed'])}.",
            "",
        ]
        if math.isfinite(sp.get("hindsight_vs_travel_spearman", math.nan)):
            md += [
                "Hand travel over the chunk: mean within-step Spearman between hindsight error "
                f"and the metres the hand moved {_num(sp['hindsight_vs_travel_spearman'])}; the "
                f"executed candidate moved {_num(sp['travel_chosen_mean'])} m on average, the "
                f"average candidate {_num(sp['travel_all_mean'])} m.",
                "",
            ]
        F.spread_plot(sp, figs / "spread.png")
        md += ["![spread](figures/spread.png)", ""]

    early = data["early_error"]
    if early["quartiles"]:
        md += [
            "## Early imagination-reality mismatch and failure",
            "",
            f"Log backward error of the first {early['depth']} decision steps, z-scored per "
            "(task, scene, step) and averaged per episode; episodes cut into quartiles of that "
            f"score (all variants pooled, {early['episodes']} episodes). Mean score of failed "
            f"episodes {_num(early['score_failed_mean'])}, of successful ones "
            f"{_num(early['score_succeeded_mean'])}.",
            "",
        ]
        md += _table(
            ["quartile", "score range", "failure rate"],
            [
                [f"Q{q['quartile']}", f"{q['score_lo']:.2f} .. {q['score_hi']:.2f}", pct(q)]
                for q in early["quartiles"]
            ],
        )
        F.quartile_plot(early, figs / "early-error.png")
        md += ["", "![early error](figures/early-error.png)", ""]

    if data["latency"]:
        keys = ["sampling", "surprisal", "effort", "predictor_score", "predictor_train", "audit"]
        md += [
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
        md += _table(
            ["variant", "N", "phase", "steps", *keys, "own", "hindsight"],
            [
                [
                    VARIANT_LABELS.get(r["variant"], r["variant"]),
                    str(r["n"]),
                    r["phase"],
                    str(r["steps"]),
                    *(f"{r.get(k, 0.0):.4f}" for k in keys),
                    f"{r['own']:.4f}",
                    f"{r['hindsight']:.4f}",
                ]
                for r in data["latency"]
            ],
        )
        F.latency_plot(data["latency"], figs / "latency.png")
        md += ["", "![latency](figures/latency.png)", ""]

    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    return path


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x
