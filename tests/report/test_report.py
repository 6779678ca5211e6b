"""The Markdown report of a hand-built results folder: its numbers are those of the lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.eval.test_analysis import results  # noqa: F401  (the hand-built results folder)
from wcd.base.stats import wilson

# the `wcd` command of this interpreter (running wcd.cli as __main__ would duplicate its
# UserError class)
WCD = [sys.executable, "-c", "import sys; from wcd.cli import main; sys.exit(main())"]

pytest.importorskip("matplotlib")


def test_report_files_agree_with_the_lines(results: Path) -> None:  # noqa: F811
    from wcd.report import build_report

    path = build_report(results)
    text = path.read_text()
    lo, hi = wilson(7, 10)
    assert f"70.0 [{100 * lo:.1f}, {100 * hi:.1f}] (7/10)" in text
    lo, hi = wilson(14, 30)
    assert f"46.7 [{100 * lo:.1f}, {100 * hi:.1f}] (14/30)" in text
    data = json.loads((path.parent / "report.json").read_text())
    assert data["completeness"] == {"episodes": 60, "duplicates": 0}
    figs = {p.name for p in (path.parent / "figures").iterdir()}
    assert {"success-hard-n4.png", "selection.png", "early-error.png", "latency.png"} <= figs
    for name in figs:
        assert (path.parent / "figures" / name).stat().st_size > 1000
        assert f"figures/{name}" in text


@pytest.mark.integration
def test_wcd_report_command(results: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "rep"
    done = subprocess.run(
        [*WCD, "report", str(results), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert (out / "report.md").exists() and (out / "report.json").exists()
    lines = tmp_path / "lines"
    done = subprocess.run(
        [*WCD, "report", str(results), "--outcomes", str(lines), "--out", str(tmp_path / "r2")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert len((lines / "episodes.jsonl").read_text().splitlines()) == 60
    own = subprocess.run(
        [*WCD, "report", str(results), "--outcomes", str(results)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert own.returncode == 2 and "replace its own" in own.stderr
    missing = subprocess.run(
        [*WCD, "report", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode == 2 and "error" in missing.stderr


def test_report_parts_agree(results: Path) -> None:  # noqa: F811
    """The analysis is data, report.json its strict-JSON dump, and the Markdown links exactly
    the figures it asks for."""
    import re

    from wcd.report import ReportData, analyse
    from wcd.report.markdown import render

    data = analyse(results)
    assert isinstance(data, ReportData) and data.n_main == 4 and list(data.scenes) == ["hard"]
    assert list(data.scenes["hard"].success) == [4]
    assert list(data.to_dict()) == [
        "sweep",
        "horizons",
        "completeness",
        "n_main",
        "scenes",
        "pilot",
        "selection",
        "counterfactual_regret",
        "outcome_spread",
        "early_error",
        "early_error_by_variant",
        "latency",
    ]
    part = render(data)
    linked = re.findall(r"!\[[^]]*\]\(figures/([^)]+)\)", part.text())
    assert linked == [f.filename for f in part.figures] and len(set(linked)) == len(linked)

    from wcd.report import build_report
    from wcd.report.claims import claims_section

    path = build_report(results)
    claims = claims_section([results])
    assert path.read_text() == render(data, claims=claims).text()
    # the folder ran WCD and Base on hard scenes only: of the claims, only no-harm on Hard is
    # measured, on the 30 pairs of its lines
    (hard,) = [line for line in claims if "standard Hard scenes" in line]
    assert "30 pairs" in hard and "not run" not in hard
    assert sum("**not run**" in line for line in claims) == 6

    def no_constant(name: str) -> None:
        raise AssertionError(f"report.json holds {name}")

    # NaN (a rate over no episodes) is written as null: plain JSON for any reader
    data_json = json.loads((path.parent / "report.json").read_text(), parse_constant=no_constant)
    assert data_json["n_main"] == 4 and "4" in data_json["scenes"]["hard"]["success"]


def _first_k_succeed(root: Path, ks: dict[tuple[str, int], int]) -> None:
    """Episode lines of task "a" on 10 seeds, where the first k seeds of (variant, N) succeed."""
    from wcd.eval.store import append_line

    for (v, n), k in ks.items():
        for seed in range(10):
            append_line(
                root / "episodes.jsonl",
                {
                    "kind": "episode",
                    "group": f"a|hard|{v}|n{n}|g0",
                    "task": "a",
                    "scene": "hard",
                    "variant": v,
                    "n": n,
                    "seed_group": 0,
                    "episode": seed,
                    "seed": seed,
                    "success": seed < k,
                    "steps": 10,
                    "seconds": 1.0,
                    "decisions": [],
                },
            )


def test_the_report_states_headroom_and_capture(tmp_path: Path) -> None:
    from wcd.report import build_report

    ks = {"base": 2, "random": 3, "oracle-progress": 7, "wcd": 5}
    _first_k_succeed(tmp_path, {(v, 1 if v == "base" else 4): k for v, k in ks.items()})
    path = build_report(tmp_path)
    text = path.read_text()
    assert "Headroom of best-of-4: Progress-Oracle-N minus Base = +50.0 [" in text
    assert "| WCD | 50 % |" in text  # (0.5 - 0.3) / (0.7 - 0.3)
    assert "against Base, by N" not in text  # one N: the paired table above says it all
    data = json.loads((path.parent / "report.json").read_text())
    assert data["scenes"]["hard"]["headroom"]["capture"]["wcd"]["capture"] == pytest.approx(0.5)


def test_the_report_states_the_n_scaling_gains_over_base(tmp_path: Path) -> None:
    from wcd.report import build_report

    # Base 3 of 10, WCD 4 at N = 2 and 8 at N = 4, Random-N 3
    ks = {("base", 1): 3, ("random", 2): 3, ("random", 4): 3, ("wcd", 2): 4, ("wcd", 4): 8}
    _first_k_succeed(tmp_path, ks)
    path = build_report(tmp_path)
    text = path.read_text()
    scaling = text[text.index("### N-scaling") :]
    assert "| WCD | 30.0 [" in scaling and "| 80.0 [" in scaling  # rates, N = 1 being Base
    gains = scaling[scaling.index("Paired differences against Base, by N:") :]
    assert "| variant | N=2 | N=4 |" in gains
    assert "| Random-N | +0.0 [" in gains and "| WCD | +10.0 [" in gains and "+50.0 [" in gains
    data = json.loads((path.parent / "report.json").read_text())
    assert data["scenes"]["hard"]["n_scaling_vs_base"]["wcd"]["4"]["diff"] == pytest.approx(0.5)


def test_a_duplicated_line_counts_once_in_the_rates_as_in_the_pairs(tmp_path: Path) -> None:
    from wcd.eval.store import append_line, read_lines
    from wcd.report import build_report

    _first_k_succeed(tmp_path, {("base", 1): 6, ("wcd", 4): 6})
    # a resumed sweep that wrote Base's four failed episodes twice
    for line in read_lines(tmp_path / "episodes.jsonl")[6:10]:
        append_line(tmp_path / "episodes.jsonl", line)
    text = build_report(tmp_path).read_text()
    lo, hi = wilson(6, 10)
    assert f"| Base (N=1) | - | - | - | 60.0 [{100 * lo:.1f}, {100 * hi:.1f}] (6/10) |" in text
    assert "(6/14)" not in text
    data = json.loads((tmp_path / "report" / "report.json").read_text())
    assert data["completeness"] == {"episodes": 20, "duplicates": 4}


def test_the_paired_table_says_which_episodes_had_no_pair(tmp_path: Path) -> None:
    from wcd.report import build_report

    _first_k_succeed(tmp_path, {("base", 1): 5, ("wcd", 4): 6})
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines(keepends=True)
    # an unfinished sweep: Base has run 7 of WCD's 10 seeds
    (tmp_path / "episodes.jsonl").write_text("".join(lines[:7] + lines[10:]))
    text = build_report(tmp_path).read_text()
    assert "Episodes without a pair, left out: WCD 3 and Base 0." in text
    complete = tmp_path / "complete"
    complete.mkdir()
    _first_k_succeed(complete, {("base", 1): 5, ("wcd", 4): 6})
    assert "without a pair" not in build_report(complete).read_text()


def test_a_folder_mixing_two_backbones_is_refused(tmp_path: Path) -> None:
    from wcd.eval.store import append_line, read_lines, write_json
    from wcd.report import build_report

    _first_k_succeed(tmp_path, {("base", 1): 5, ("wcd", 4): 6})
    lines = read_lines(tmp_path / "episodes.jsonl")
    (tmp_path / "episodes.jsonl").unlink()
    for i, line in enumerate(lines):
        append_line(
            tmp_path / "episodes.jsonl", {**line, "backbone": "a" * 64 if i < 10 else "b" * 64}
        )
    with pytest.raises(ValueError, match="several backbones"):
        build_report(tmp_path)
    # one backbone in the lines, another in sweep.json: refused as well
    (tmp_path / "episodes.jsonl").unlink()
    for line in lines:
        append_line(tmp_path / "episodes.jsonl", {**line, "backbone": "a" * 64})
    write_json(tmp_path / "sweep.json", {"fingerprint": "x", "config": {}, "backbone": "b" * 64})
    with pytest.raises(ValueError, match="several backbones"):
        build_report(tmp_path)
    write_json(tmp_path / "sweep.json", {"fingerprint": "x", "config": {}, "backbone": "a" * 64})
    assert build_report(tmp_path).exists()


def test_an_empty_or_missing_folder_is_an_error_not_an_empty_report(tmp_path: Path) -> None:
    from wcd.report import build_report

    main = tmp_path / "main"
    main.mkdir()
    _first_k_succeed(main, {("base", 1): 5, ("wcd", 4): 6})
    with pytest.raises(FileNotFoundError, match="typo"):
        build_report(main, also=[tmp_path / "typo"])
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "episodes.jsonl").write_text('{"torn": ')  # only a torn line
    with pytest.raises(FileNotFoundError, match="no complete line"):
        build_report(empty)
    with pytest.raises(FileNotFoundError):
        build_report(main, also=[empty])
