"""Intervals and rank correlations used by the analyses.

- `wilson`: the Wilson score interval of a success rate (95 %).
- `newcombe_paired`: the difference of two success rates measured on the *same* episodes
  (paired by episode seed), with Newcombe's hybrid score interval for paired proportions
  (Newcombe 1998, method 10): Wilson intervals of both rates combined with the (adjusted) phi
  correlation of the 2x2 table of paired outcomes. It is narrower than an unpaired interval when the two
  variants tend to succeed on the same episodes.
- `paired_capture`: (x - y) / (z - y) over paired outcomes, the share of a gap that a variant
  closes, with a percentile bootstrap over pairs.
- `cluster_bootstrap`: a percentile bootstrap of a mean over values that come in clusters
  (decision steps within episodes), resampling whole clusters.
- `spearman`: Spearman's rank correlation with average ranks for ties.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = [
    "cluster_bootstrap",
    "newcombe_paired",
    "paired_capture",
    "rankdata",
    "rate",
    "spearman",
    "wilson",
]


def wilson(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate(successes: int, total: int) -> dict[str, int | float]:
    """A success rate with its Wilson interval."""
    lo, hi = wilson(successes, total)
    return {
        "k": successes,
        "n": total,
        "rate": successes / total if total else math.nan,
        "lo": lo,
        "hi": hi,
    }


def newcombe_paired(
    x: Sequence[bool], y: Sequence[bool], z: float = 1.959964
) -> dict[str, float | int]:
    """Rate of `x` minus rate of `y` on paired outcomes, with a 95 % Newcombe interval.

    Args:
        x, y: outcomes of the same episodes (same length, same order) under two variants.

    Returns:
        diff, lo, hi, n, and the 2x2 counts: both (a), only x (b), only y (c), neither (d).
    """
    if len(x) != len(y):
        raise ValueError(f"paired outcomes need equal lengths, got {len(x)} and {len(y)}")
    xs, ys = np.asarray(x, dtype=bool), np.asarray(y, dtype=bool)
    n = len(xs)
    a = int(np.sum(xs & ys))
    b = int(np.sum(xs & ~ys))
    c = int(np.sum(~xs & ys))
    d = int(np.sum(~xs & ~ys))
    if n == 0:
        return {"diff": math.nan, "lo": -1.0, "hi": 1.0, "n": 0, "a": 0, "b": 0, "c": 0, "d": 0}
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson(a + b, n, z)
    l2, u2 = wilson(a + c, n, z)
    denom = (a + b) * (c + d) * (a + c) * (b + d)
    # Newcombe's adjusted correlation: a positive phi is shrunk by n/2 in its numerator, so that
    # a table without discordant pairs does not collapse the interval to a point
    num: float = a * d - b * c
    if num > 0:
        num = max(num - n / 2, 0.0)
    phi = num / math.sqrt(denom) if denom > 0 else 0.0
    diff = p1 - p2
    lo = diff - math.sqrt(
        max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2)
    )
    hi = diff + math.sqrt(
        max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2)
    )
    return {
        "diff": diff,
        "lo": max(-1.0, lo),
        "hi": min(1.0, hi),
        "n": n,
        "a": a,
        "b": b,
        "c": c,
        "d": d,
    }


def rankdata(x: Sequence[float] | npt.NDArray[np.floating]) -> np.ndarray:
    """Ranks 1..n, ties sharing their average rank."""
    v = np.asarray(x, dtype=np.float64)
    order = np.argsort(v, kind="mergesort")
    ranks = np.empty(len(v), dtype=np.float64)
    ranks[order] = np.arange(1, len(v) + 1)
    sorted_v = v[order]
    if not (sorted_v[1:] == sorted_v[:-1]).any():
        return ranks  # no ties (the usual case): nothing to average
    i = 0
    while i < len(v):
        j = i
        while j + 1 < len(v) and sorted_v[j + 1] == sorted_v[i]:
            j += 1
        if j > i:
            ranks[order[i : j + 1]] = (i + j + 2) / 2.0
        i = j + 1
    return ranks


def spearman(
    x: Sequence[float] | npt.NDArray[np.floating], y: Sequence[float] | npt.NDArray[np.floating]
) -> float:
    """Spearman's rho of paired values; NaN if fewer than 2 finite pairs or a constant side."""
    xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if len(xa) < 2:
        return math.nan
    rx, ry = rankdata(xa), rankdata(ya)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    denom = math.sqrt(float(rx @ rx) * float(ry @ ry))
    return float(rx @ ry) / denom if denom > 0 else math.nan


def paired_capture(
    x: Sequence[bool],
    y: Sequence[bool],
    z: Sequence[bool],
    reps: int = 4000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, float | int]:
    """(rate x - rate y) / (rate z - rate y) on outcomes paired by index, with a percentile
    bootstrap interval that resamples the pairs: how much of the gap from y to z that x closes.

    Resamples whose gap z - y is not positive have no share to speak of; they count in
    `undefined` (the fraction of resamples) and the interval is taken over the others.

    Returns:
        capture (NaN when the observed gap is not positive), lo, hi, n, gap, undefined.
    """
    if not len(x) == len(y) == len(z):
        raise ValueError(f"paired outcomes need equal lengths, got {len(x)}, {len(y)}, {len(z)}")
    xs, ys, zs = (np.asarray(v, dtype=np.float64) for v in (x, y, z))
    n = len(xs)
    nan = math.nan
    if n == 0:
        return {"capture": nan, "lo": nan, "hi": nan, "n": 0, "gap": nan, "undefined": 1.0}
    gap = float(zs.mean() - ys.mean())
    capture = float(xs.mean() - ys.mean()) / gap if gap > 0 else nan
    idx = np.random.default_rng(seed).integers(0, n, size=(reps, n))
    gaps = zs[idx].mean(axis=1) - ys[idx].mean(axis=1)
    ok = gaps > 0
    shares = (xs[idx].mean(axis=1) - ys[idx].mean(axis=1))[ok] / gaps[ok]
    alpha = (1 - level) / 2
    lo, hi = np.quantile(shares, [alpha, 1 - alpha]) if len(shares) else (nan, nan)
    return {
        "capture": capture,
        "lo": float(lo),
        "hi": float(hi),
        "n": n,
        "gap": gap,
        "undefined": float(1 - ok.mean()),
    }


def cluster_bootstrap(
    clusters: Sequence[Sequence[float]], reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float, int]:
    """Mean over all finite values, and its percentile bootstrap interval resampling clusters.

    Returns:
        (mean, lo, hi, number of values); NaNs when there are no values.
    """
    cl = [np.asarray([v for v in c if math.isfinite(v)], dtype=np.float64) for c in clusters]
    cl = [c for c in cl if len(c)]
    count = int(sum(len(c) for c in cl))
    if not cl:
        return (math.nan, math.nan, math.nan, 0)
    sums = np.array([c.sum() for c in cl])
    sizes = np.array([len(c) for c in cl], dtype=np.float64)
    mean = float(sums.sum() / sizes.sum())
    if len(cl) < 2:
        return (mean, math.nan, math.nan, count)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(cl), size=(reps, len(cl)))
    means = sums[idx].sum(axis=1) / sizes[idx].sum(axis=1)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(means, [alpha, 1 - alpha])
    return (mean, float(lo), float(hi), count)
