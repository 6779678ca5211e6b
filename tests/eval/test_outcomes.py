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
    from wcd.wam.tiny.checkpoint import REFERENCES, WEIGHTS_FILE

    out = tmp_path / "outcomes"
    path = export_outcomes(results, out)
    lines = read_lines(path)
    assert len(lines) == len(read_lines(results / "episodes.jsonl")) == 60
    # the hand-built folder records no weights and checkpoint None: what None meant before
    # the digests were recorded, v2
    digest = hashlib.sha256((REFERENCES["mt10"] / WEIGHTS_FILE).read_bytes()).hexdigest()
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
    # outcome lines exported again keep the weights each line names
    folder = tmp_path / "outcomes"
    sweep = json.loads((folder / "sweep.json").read_text())
    (folder / "sweep.json").write_text(json.dumps({**sweep, "backbone": "0" * 64}))
    again = read_lines(export_outcomes(folder, tmp_path / "again"))
    assert {line["backbone"] for line in again} == {"f" * 64}


def test_a_committed_v2_folder_keeps_naming_v2() -> None:
    """results/protocol-v2 was written before sweep.json recorded the weights (checkpoint
    None, which meant v2 then): its lines and its folder both name v2's weights."""
    from wcd.eval.store import ResultsStore

    root = Path(__file__).resolve().parents[2] / "results" / "protocol-v2"
    store = ResultsStore(root)
    assert "backbone" not in store.sweep() and store.sweep()["config"]["checkpoint"] is None
    v2 = "d7d7751f15bb83c7dd2ed8b1c878cadb0b8dd7358e425f42b9f96a4e8de68e9f"
    assert store.backbone() == v2
    assert {line["backbone"] for line in store.episodes()} == {v2}


def test_export_refuses_its_own_folder_and_a_non_results_folder(
    results: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    with pytest.raises(ValueError, match="replace its own"):
        export_outcomes(results, results)
    with pytest.raises(FileNotFoundError, match=r"sweep\.json"):
        export_outcomes(tmp_path / "nothing", tmp_path / "out")
