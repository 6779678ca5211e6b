"""matplotlib figures of the analyses (PNG, Agg backend: no display needed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from wcd.eval.analysis import COLUMNS
from wcd.eval.config import VARIANT_LABELS


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _err(cell: dict[str, Any]) -> tuple[float, float]:
    """Distances from the rate to its interval bounds, for error bars (percent)."""
    r = cell["rate"] if math.isfinite(cell["rate"]) else 0.0
    # max(0, .): float rounding can put a bound a hair on the wrong side of a 0 % or 100 % rate
    return (max(0.0, 100 * (r - cell["lo"])), max(0.0, 100 * (cell["hi"] - r)))


def success_bars(rows: list[dict[str, Any]], title: str, path: Path) -> Path:
    """Grouped bars: success per variant in H1, H2, H3 and overall, with Wilson intervals."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    width = 0.8 / max(len(rows), 1)
    xs = np.arange(len(COLUMNS))
    for i, row in enumerate(rows):
        cells = [row["cells"][c] for c in COLUMNS]
        rates = [100 * c["rate"] if math.isfinite(c["rate"]) else 0.0 for c in cells]
        err = np.array([_err(c) for c in cells]).T
        ax.bar(xs + i * width, rates, width, yerr=err, capsize=2, label=row["label"])
    ax.set_xticks(xs + width * (len(rows) - 1) / 2, COLUMNS)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.12))
    return _save(fig, path)


def n_scaling_plot(points: dict[str, list[dict[str, Any]]], title: str, path: Path) -> Path:
    """Success against N per variant, with Wilson intervals (paper Figure 6a)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for variant, pts in points.items():
        ns = [p["N"] for p in pts]
        rates = [100 * p["rate"] for p in pts]
        err = np.array([_err(p) for p in pts]).T
        ax.errorbar(
            ns, rates, yerr=err, marker="o", capsize=2, label=VARIANT_LABELS.get(variant, variant)
        )
    ax.set_xlabel("N (candidates per decision step)")
    ax.set_ylabel("success (%)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    return _save(fig, path)


def pilot_plot(pilot_rows: list[dict[str, Any]], stats: dict[str, Any], path: Path) -> Path:
    """(a) the N candidates' hindsight errors at a few prefixes, best green and worst brown;
    (b) per task, median and 90th percentile of the within-prefix spread (paper Figure 1)."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    rows = [r for r in pilot_rows if not r.get("ended_early") and r.get("hindsight")][:12]
    for x, r in enumerate(rows):
        h = np.asarray(r["hindsight"])
        colors = ["tab:gray"] * len(h)
        colors[int(h.argmin())] = "tab:green"
        colors[int(h.argmax())] = "tab:brown"
        a.scatter(np.full(len(h), x), h, c=colors, s=14)
    a.set_xticks(range(len(rows)), [f"{r['task'][:10]}\n@{r['prefix']}" for r in rows], fontsize=6)
    a.set_ylabel("hindsight error (latent MSE)")
    a.set_title("(a) candidates of one prefix", fontsize=9)
    tasks = [t for t in stats if t != "all"]
    xs = np.arange(len(tasks))
    b.bar(xs - 0.2, [stats[t]["spread_median"] for t in tasks], 0.4, label="median")
    b.bar(xs + 0.2, [stats[t]["spread_p90"] for t in tasks], 0.4, label="90th percentile")
    b.set_xticks(xs, tasks, rotation=30, ha="right", fontsize=7)
    b.set_ylabel("max - min hindsight error")
    b.set_title("(b) within-prefix spread over prefixes", fontsize=9)
    b.legend(fontsize=7)
    return _save(fig, path)


def selection_plot(quality: dict[str, Any], counterfactual: dict[str, Any], path: Path) -> Path:
    """(a) mean within-step Spearman of each score with the hindsight errors (all steps);
    (b) mean regret of each selection rule against the best candidate, on the same steps."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    corr = quality["correlation"].get("all", {})
    names = list(corr)
    means = [corr[s][0] for s in names]
    err = np.array(
        [
            [max(0.0, corr[s][0] - corr[s][1]), max(0.0, corr[s][2] - corr[s][0])]
            if math.isfinite(corr[s][1])
            else [0.0, 0.0]
            for s in names
        ]
    ).T.reshape(2, -1)
    a.bar(range(len(names)), means, yerr=err, capsize=3, color="tab:blue")
    a.axhline(0, color="k", lw=0.6)
    a.set_xticks(range(len(names)), names, rotation=20, fontsize=7)
    a.set_ylabel("Spearman with hindsight error")
    a.set_title("(a) score vs hindsight error, per step", fontsize=9)
    rules = list(counterfactual)
    means = [counterfactual[r][0] for r in rules]
    err = np.array(
        [
            [max(0.0, v[0] - v[1]), max(0.0, v[2] - v[0])] if math.isfinite(v[1]) else [0.0, 0.0]
            for v in (counterfactual[r] for r in rules)
        ]
    ).T.reshape(2, -1)
    b.bar(range(len(rules)), means, yerr=err, capsize=3, color="tab:orange")
    b.set_xticks(
        range(len(rules)), [VARIANT_LABELS.get(r, r) for r in rules], rotation=20, fontsize=7
    )
    b.set_ylabel("hindsight error - best")
    b.set_title("(b) regret against Oracle-N's pick, same steps", fontsize=9)
    return _save(fig, path)


def quartile_plot(early: dict[str, Any], path: Path) -> Path:
    """Failure rate per quartile of the early normalized backward error (paper Figure 5)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.8, 3.4))
    qs = early["quartiles"]
    rates = [100 * q["rate"] for q in qs]
    err = np.array([_err(q) for q in qs]).T.reshape(2, -1)
    ax.bar([f"Q{q['quartile']}" for q in qs], rates, yerr=err, capsize=3, color="tab:red")
    ax.set_ylabel("failure rate (%)")
    ax.set_xlabel(f"quartile of early error (first {early['depth']} chunks)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{early['episodes']} episodes", fontsize=9)
    return _save(fig, path)


def latency_plot(rows: list[dict[str, Any]], path: Path) -> Path:
    """Stacked mean seconds per decision step by phase, per variant and warm-up phase."""
    plt = _plt()
    keys = ["sampling", "surprisal", "effort", "predictor_score", "predictor_train", "audit"]
    fig, ax = plt.subplots(figsize=(8.5, 3.6))
    labels = [
        f"{VARIANT_LABELS.get(r['variant'], r['variant'])}\nN={r['n']} {r['phase']}" for r in rows
    ]
    bottom = np.zeros(len(rows))
    for k in keys:
        vals = np.array([r.get(k, 0.0) for r in rows])
        ax.bar(range(len(rows)), vals, bottom=bottom, label=k)
        bottom += vals
    ax.set_xticks(range(len(rows)), labels, fontsize=6, rotation=30, ha="right")
    ax.set_ylabel("seconds per decision step")
    ax.legend(fontsize=7)
    return _save(fig, path)


def spread_plot(spread: dict[str, Any], path: Path) -> Path:
    """Histogram of the realized against the imagined spread across the N branches."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.8, 3.4))
    real, imagined = spread["real_spread"], spread["imagined_spread"]
    top = max(max(real), max(imagined), 1e-9)
    bins = np.linspace(0, top, 30)
    ax.hist(imagined, bins=bins, alpha=0.6, label="imagined futures")
    ax.hist(real, bins=bins, alpha=0.6, label="realized futures")
    ax.set_xlabel("std across the N candidates (latent units)")
    ax.set_ylabel("decision steps")
    ax.legend(fontsize=7)
    return _save(fig, path)
