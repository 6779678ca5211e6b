"""benchmarks/tiny_wam_eval.py's results file: continued after a crash, never across weights."""

from __future__ import annotations

import json

import pytest

from wcd.eval.store import read_lines
from wcd.wam.tiny.checkpoint import weights_digest


def _job(tiny_wam_eval):
    """A job that names the loaded backbone's weights, as the script's jobs do, without running
    an episode (the resumption is what is tested)."""
    return lambda job: {"backbone": tiny_wam_eval._STATE["wam"].weights_sha256, "seed": job[0]}


def _key(r: dict) -> tuple[int]:
    return (r["seed"],)


def test_a_torn_last_line_is_cut_off_and_its_job_runs_again(tiny_wam_eval, tmp_path) -> None:
    out = tmp_path / "r.jsonl"
    mine = weights_digest(None)
    out.write_text(json.dumps({"backbone": mine, "seed": 0}) + '\n{"backbone": "' + mine[:9])
    done = tiny_wam_eval._run([(0,), (1,)], _job(tiny_wam_eval), out, _key, 0, None, 1)
    assert [r["seed"] for r in done] == [0, 1]
    assert [r["seed"] for r in read_lines(out)] == [0, 1]
    assert out.read_text().count("\n") == 2  # the torn line is gone, not glued to the next


def test_a_file_of_other_weights_is_refused_before_any_job_runs(tiny_wam_eval, tmp_path) -> None:
    out = tmp_path / "r.jsonl"
    out.write_text(json.dumps({"backbone": weights_digest("mt10"), "seed": 0}) + "\n")
    with pytest.raises(ValueError, match="not of this backbone"):
        tiny_wam_eval._run([(0,), (1,)], _job(tiny_wam_eval), out, _key, 0, None, 1)
    assert len(read_lines(out)) == 1
    done = tiny_wam_eval._run([(0,), (1,)], _job(tiny_wam_eval), out, _key, 0, "mt10", 1)
    assert [r["seed"] for r in done] == [0, 1]  # on its own weights it continues
