"""Outcome lines: a results folder reduced to one small line per episode gives the same tables."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from tests.eval.test_analysis import results  # noqa: F401  (the hand-built results folder)
from wcd.eval.outcomes import OUTCOME_FIELDS, export_outcomes, outcome_line
from wcd.eval.store import read_lines
from wcd.report.results import analyse


def test_outcome_line_keeps_the_outcome_and_names_the_level() -> None:
    rec = {k: i for i, k in enumerate(OUTCOME_FIELDS)} | {"decisions": [1, 2], "scene": "protocol"}
    line = outcome_line(rec | {"env_scene": "hard@2"}, "abc")
    assert set(line) == {*OUTCOME_FIELDS, "env_scene", "backbone"}
    assert (
        line["env_scene"] == "hard@2" and line["backbone"] == "abc" and line["seed"] == rec["seed"]
    )
    # a line without env_scene ran at its own scene
    assert outcome_line(rec, "abc")["env_scene"] == "protocol"
    del rec["success"]
    with pytest.raises(KeyError, match="success"):
        outcome_line(rec, "abc")


def test_exported_folder_gives_the_same_success_tables(results: Path, tmp_path: Path) -> None:  # noqa: F811
    from wcd.wam.tiny.checkpoint import REFERENCE_DIR, WEIGHTS_FILE

    out = tmp_path / "outcomes"
    path = export_outcomes(results, out)
    lines = read_lines(path)
    assert len(lines) == len(read_lines(results / "episodes.jsonl")) == 60
    digest = hashlib.sha256((REFERENCE_DIR / WEIGHTS_FILE).read_bytes()).hexdigest()
    assert {line["backbone"] for line in lines} == {digest}
    assert all("decisions" not in line for line in lines)
    assert json.loads((out / "horizons.json").read_text()) == json.loads(
        (results / "horizons.json").read_text()
    )
    full, small = analyse(results), analyse(out)
    assert small.completeness == full.completeness
    assert small.scenes["hard"].to_dict() == full.scenes["hard"].to_dict()
    assert small.scenes["hard"].vs_base[0]["cells"]["overall"]["b"] == 5
    # a second export of the same folder writes the same bytes (lines in a fixed order)
    first = path.read_bytes()
    export_outcomes(results, out)
    assert path.read_bytes() == first


def test_export_names_the_weights_the_folder_ran_on(results: Path, tmp_path: Path) -> None:  # noqa: F811
    """Not the weights its checkpoint names today: the reference may have changed since."""
    sweep = json.loads((results / "sweep.json").read_text())
    (results / "sweep.json").write_text(json.dumps({**sweep, "backbone": "f" * 64}))
    lines = read_lines(export_outcomes(results, tmp_path / "outcomes"))
    assert {line["backbone"] for line in lines} == {"f" * 64}
    assert json.loads((tmp_path / "outcomes" / "sweep.json").read_text())["backbone"] == "f" * 64


def test_export_refuses_its_own_folder_and_a_non_results_folder(
    results: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    with pytest.raises(ValueError, match="replace its own"):
        export_outcomes(results, results)
    with pytest.raises(FileNotFoundError, match=r"sweep\.json"):
        export_outcomes(tmp_path / "nothing", tmp_path / "out")
