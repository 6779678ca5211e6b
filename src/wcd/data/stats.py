"""Dataset statistics in LeRobot v3.0's form: per episode, and merged over the dataset.

Every numeric feature gets ``min``, ``max``, ``mean``, ``std``, ``count`` and the quantiles
``q01``, ``q10``, ``q50``, ``q90``, ``q99`` (the set LeRobot computes and that its QUANTILES
normalization reads). ``count`` counts frames (rows), also for images, because LeRobot weights
episodes by it when it merges statistics: counting pixels would weigh image statistics
H x W times too much beside a LeRobot-made dataset. Image statistics are per channel, in [0, 1]
units, with shape (3, 1, 1).

Per-episode statistics are exact (over all frames of the episode). A quantile q is the inverted
empirical CDF, the smallest value with at least a fraction q of the sample at or below it: the
estimator LeRobot's fine histogram approximates, so ours equal LeRobot's to a bin of its
histogram. The dataset's statistics are merged from the episodes' the way LeRobot merges them (count-weighted means and quantiles, pooled variance), so that
``meta/stats.json`` equals what LeRobot's own tools recompute after an edit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)

Stats = dict[str, np.ndarray]


def vector_stats(x: np.ndarray) -> Stats:
    """Statistics over the rows of a numeric feature: [N] or [N, D] -> per-dimension values.

    A scalar feature ([N]) gets arrays of shape (1,), as LeRobot stores them.
    """
    x = np.asarray(x, dtype=np.float64)
    x = x.reshape(len(x), -1)
    if len(x) == 0:
        raise ValueError("statistics of an empty feature")
    q = np.quantile(x, QUANTILES, axis=0, method="inverted_cdf")
    out = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        "count": np.asarray([len(x)], np.int64),
    }
    out.update({k: q[i] for i, k in enumerate(QUANTILE_KEYS)})
    return out


def image_stats(frames: np.ndarray) -> Stats:
    """Per-channel statistics of uint8 frames [N, H, W, C] in [0, 1] units, shape (C, 1, 1).

    ``count`` is the number of frames N (LeRobot's convention), not of pixels.
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or len(frames) == 0:
        raise ValueError(f"image statistics need frames [N, H, W, C], got {frames.shape}")
    channels = frames.shape[-1]
    pixels = frames.reshape(-1, channels)
    # uint8 values: a histogram gives the exact quantiles without sorting every pixel
    out: dict[str, list[float]] = {k: [] for k in ("min", "max", "mean", "std", *QUANTILE_KEYS)}
    for c in range(channels):
        values = pixels[:, c]
        if values.dtype == np.uint8:
            hist = np.bincount(values, minlength=256).astype(np.float64)
            levels = np.arange(256, dtype=np.float64)
            n = hist.sum()
            mean = (hist * levels).sum() / n
            var = (hist * (levels - mean) ** 2).sum() / n
            cum = np.cumsum(hist)
            quant = [float(levels[np.searchsorted(cum, q * n, side="left")]) for q in QUANTILES]
            lo, hi = float(levels[hist > 0][0]), float(levels[hist > 0][-1])
        else:
            v = values.astype(np.float64)
            mean, var = float(v.mean()), float(v.var())
            quant = list(np.quantile(v, QUANTILES, method="inverted_cdf"))
            lo, hi = float(v.min()), float(v.max())
        out["min"].append(lo / 255.0)
        out["max"].append(hi / 255.0)
        out["mean"].append(mean / 255.0)
        out["std"].append(float(np.sqrt(var)) / 255.0)
        for k, value in zip(QUANTILE_KEYS, quant, strict=True):
            out[k].append(float(value) / 255.0)
    result: Stats = {k: np.asarray(v).reshape(channels, 1, 1) for k, v in out.items()}
    result["count"] = np.asarray([len(frames)], np.int64)
    return result


def merge(parts: list[Stats]) -> Stats:
    """Merge per-episode statistics of one feature into the dataset's (LeRobot's rule).

    min and max are exact; the mean is count-weighted; the variance pools the episodes'
    variances and the spread of their means; quantiles are count-weighted means of the
    episodes' quantiles (an approximation, which is what LeRobot computes too).
    """
    if not parts:
        raise ValueError("no statistics to merge")
    counts = np.asarray([float(p["count"][0]) for p in parts])
    total = counts.sum()
    shape = (-1,) + (1,) * np.asarray(parts[0]["mean"]).ndim
    w = (counts / total).reshape(shape)
    means = np.stack([np.asarray(p["mean"], np.float64) for p in parts])
    mean = (w * means).sum(0)
    var = (
        w * (np.stack([np.asarray(p["std"], np.float64) ** 2 for p in parts]) + (means - mean) ** 2)
    ).sum(0)
    out: Stats = {
        "min": np.min(np.stack([p["min"] for p in parts]), axis=0),
        "max": np.max(np.stack([p["max"] for p in parts]), axis=0),
        "mean": mean,
        "std": np.sqrt(np.maximum(var, 0.0)),
        "count": np.asarray([int(total)], np.int64),
    }
    for k in QUANTILE_KEYS:
        if all(k in p for p in parts):
            out[k] = (w * np.stack([np.asarray(p[k], np.float64) for p in parts])).sum(0)
    return out


def merge_all(episodes: list[dict[str, Stats]]) -> dict[str, Stats]:
    """Merge the per-episode statistics of every feature (the union of their features)."""
    keys = list(dict.fromkeys(k for ep in episodes for k in ep))
    return {k: merge([ep[k] for ep in episodes if k in ep]) for k in keys}


def to_json(stats: dict[str, Stats]) -> dict[str, dict[str, Any]]:
    """Statistics as nested lists (meta/stats.json)."""
    return {f: {k: np.asarray(v).tolist() for k, v in s.items()} for f, s in stats.items()}


def from_json(stats: dict[str, dict[str, Any]]) -> dict[str, Stats]:
    """Nested lists back to arrays."""
    return {f: {k: np.asarray(v) for k, v in s.items()} for f, s in stats.items()}


def episode_columns(stats: dict[str, Stats]) -> dict[str, Any]:
    """One episode's statistics as meta/episodes columns, ``stats/<feature>/<stat>``."""
    return {
        f"stats/{f}/{k}": np.asarray(v).tolist() for f, s in stats.items() for k, v in s.items()
    }


def from_episode_columns(row: dict[str, Any]) -> dict[str, Stats]:
    """The ``stats/<feature>/<stat>`` columns of one episode row back to arrays."""
    out: dict[str, Stats] = {}
    for key, value in row.items():
        if key.startswith("stats/") and value is not None:
            feature, stat = key[len("stats/") :].rsplit("/", 1)
            out.setdefault(feature, {})[stat] = np.asarray(value)
    return out
