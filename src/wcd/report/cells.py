"""Markdown cells and tables: rates, paired differences and means with their intervals."""

from __future__ import annotations

import math
from typing import Any

from wcd.eval.config import VARIANT_LABELS


def label(variant: str) -> str:
    """How tables name a variant (its own name if it has no label)."""
    return VARIANT_LABELS.get(variant, variant)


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


def num(x: float | None, digits: int = 3) -> str:
    """`x` to `digits` significant digits; "-" for None, NaN and inf."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def mean_ci(t: tuple[float, float, float, int] | list[Any]) -> str:
    """A bootstrap (mean, lo, hi, count) as "mean [lo, hi] (n=count)"."""
    mean, lo, hi, count = t
    if count == 0:
        return "-"
    if not math.isfinite(lo):
        return f"{num(mean)} (n={count})"
    return f"{num(mean)} [{num(lo)}, {num(hi)}] (n={count})"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table's lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out
