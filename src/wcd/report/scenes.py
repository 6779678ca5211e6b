"""Markdown of the success analyses of one scene: tables per N, paired differences, per task,
N-scaling."""

from __future__ import annotations

from functools import partial

from wcd.eval.analysis import COLUMNS, variant_order
from wcd.report import figures as F
from wcd.report.cells import diff_cell, label, pct, table
from wcd.report.document import Part
from wcd.report.results import SceneResults


def scene_section(scene: str, sd: SceneResults, n_main: int) -> Part:
    """The "Success, `scene` scenes" section."""
    part = Part([f"## Success, {scene} scenes", ""])
    part.extend(_success(scene, sd))
    part.lines += _paired(sd, n_main)
    part.lines += _headroom(sd)
    part.lines += _per_task(sd, n_main)
    part.extend(_n_scaling(scene, sd))
    return part


def _success(scene: str, sd: SceneResults) -> Part:
    part = Part()
    for n, rows in sd.success.items():
        part.lines += [f"N = {n} (Base: N = 1).", ""]
        part.lines += table(
            ["variant", *COLUMNS],
            [[r["label"], *(pct(r["cells"][c]) for c in COLUMNS)] for r in rows],
        )
        name = f"success-{scene}-n{n}.png"
        draw = partial(F.success_bars, rows, f"{scene}, N = {n}")
        part.lines += ["", part.figure("success", name, draw), ""]
    return part


def _paired(sd: SceneResults, n_main: int) -> list[str]:
    lines: list[str] = []
    for name, rows in (("Base", sd.vs_base), ("Random-N", sd.vs_random)):
        if rows:
            lines += [f"Paired differences against {name} (N = {n_main}):", ""]
            lines += table(
                ["variant", *COLUMNS],
                [[r["label"], *(diff_cell(r["cells"][c]) for c in COLUMNS)] for r in rows],
            )
            lines += [""]
            left = [
                f"{r['label']} {r['unpaired']['variant']} and {name} {r['unpaired']['reference']}"
                for r in rows
                if r["unpaired"]["variant"] or r["unpaired"]["reference"]
            ]
            if left:
                lines += [f"Episodes without a pair, left out: {'; '.join(left)}.", ""]
    return lines


def _headroom(sd: SceneResults) -> list[str]:
    h = sd.headroom
    if h is None:
        return []
    lines = [
        f"Headroom of best-of-{h['n']}: {label(h['oracle'])} minus Base = "
        f"{diff_cell(h['headroom'])}. Capture = (variant - Random-N) / ({label(h['oracle'])} - "
        "Random-N), paired over episodes, 95 % bootstrap interval:",
        "",
    ]
    lines += table(
        ["variant", "capture", "95 % interval", "episodes"],
        [
            [
                c["label"],
                _share(c["capture"]),
                f"[{_share(c['lo'])}, {_share(c['hi'])}]",
                str(c["n"]),
            ]
            for c in h["capture"].values()
        ],
    )
    return [*lines, ""]


def _share(x: float) -> str:
    return "-" if x != x else f"{100 * x:.0f} %"


def _per_task(sd: SceneResults, n_main: int) -> list[str]:
    variants = variant_order(v for row in sd.per_task.values() for v in row)
    lines = [f"Per task (N = {n_main}):", ""]
    lines += table(
        ["task", *(label(v) for v in variants)],
        [
            [t, *(pct(row[v]) if v in row else "-" for v in variants)]
            for t, row in sd.per_task.items()
        ],
    )
    return [*lines, ""]


def _n_scaling(scene: str, sd: SceneResults) -> Part:
    part = Part()
    if not any(len(p) > 1 for p in sd.n_scaling.values()):
        return part
    draw = partial(F.n_scaling_plot, sd.n_scaling, f"{scene} scenes")
    link = part.figure("N-scaling", f"n-scaling-{scene}.png", draw)
    part.lines += ["### N-scaling", ""]
    all_n = sorted({p["N"] for pts in sd.n_scaling.values() for p in pts})
    part.lines += table(
        ["variant", *(f"N={n}" for n in all_n)],
        [
            [
                label(v),
                *(next((pct(p) for p in pts if p["N"] == n), "-") for n in all_n),
            ]
            for v, pts in sd.n_scaling.items()
        ],
    )
    counts = sorted({n for cells in sd.n_scaling_vs_base.values() for n in cells})
    if len(counts) > 1:  # at one N it is the table of paired differences against Base
        part.lines += ["", "Paired differences against Base, by N:", ""]
        part.lines += table(
            ["variant", *(f"N={n}" for n in counts)],
            [
                [label(v), *(diff_cell(cells[n]) if n in cells else "-" for n in counts)]
                for v, cells in sd.n_scaling_vs_base.items()
            ],
        )
    part.lines += ["", link, ""]
    return part
