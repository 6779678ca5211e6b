"""`wcd calibrate` on the real simulator, then a sweep over the protocol it wrote."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.eval.conftest import QUICK_TASKS

pytestmark = pytest.mark.integration  # real simulators and sweeps

pytest.importorskip("wcd.envs")
pytest.importorskip("metaworld")


def test_calibrate_then_sweep_the_protocol(
    checkpoint: str | None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from wcd.cli import main
    from wcd.eval.protocol import load_protocol, protocol_from_counts, write_protocol
    from wcd.eval.store import read_lines
    from wcd.wam.tiny.checkpoint import weights_digest

    args = ["calibrate", "--out", str(tmp_path / "p.json"), "--runs", str(tmp_path / "cal")]
    args += ["--calibrate.tasks", ",".join(QUICK_TASKS), "--calibrate.levels", "0,2"]
    args += ["--calibrate.episodes", "2", "--calibrate.max_steps", "12", "--workers", "0"]
    args += ["--no_progress"]
    if checkpoint is not None:
        args += ["--calibrate.checkpoint", checkpoint]
    assert main(args) == 0
    printed = capsys.readouterr().out
    data = json.loads((tmp_path / "p.json").read_text())
    lines = read_lines(tmp_path / "cal" / "episodes.jsonl")
    assert len(lines) == 2 * 2 * 2 and {e["variant"] for e in lines} == {"base"}
    assert {e["scene"] for e in lines} == {"easy", "hard@2"}
    assert {e["env_scene"] for e in lines if "env_scene" in e} == set()
    # the file is what the rule makes of the lines
    for task in QUICK_TASKS:
        per = [
            [sum(e["success"] for e in lines if e["task"] == task and e["scene"] == s), 2]
            for s in ("easy", "hard@2")
        ]
        assert data["per_level"][task] == per
        assert (task in data["tasks"]) != (task in data["excluded"])
        assert task in printed
    assert data["backbone"]["weights_sha256"] == weights_digest(checkpoint)
    assert data["calibration"]["sweep_seed"] == 7_000_003

    # whatever the tiny model scored, a protocol that keeps both tasks at given levels
    protocol = protocol_from_counts(
        {QUICK_TASKS[0]: [(2, 4), (1, 4)], QUICK_TASKS[1]: [(4, 4), (2, 4)]}, (0.0, 2.0)
    )
    path = write_protocol(protocol, tmp_path / "kept.json")
    sweep = ["eval", "--out", str(tmp_path / "sweep"), "--workers", "0", "--no_progress"]
    sweep += ["--sweep.tasks", ",".join(QUICK_TASKS), "--sweep.variants", "base"]
    sweep += ["--sweep.episodes", "1", "--sweep.max_steps", "8", "--sweep.pilot_seeds", "0"]
    sweep += ["--sweep.expert_episodes", "1", "--sweep.scenes", "protocol"]
    sweep += ["--sweep.protocol", str(path)]
    if checkpoint is not None:
        sweep += ["--sweep.checkpoint", checkpoint]
    assert main(sweep) == 0
    ran = {e["task"]: e for e in read_lines(tmp_path / "sweep" / "episodes.jsonl")}
    assert ran[QUICK_TASKS[0]]["scene"] == "protocol"
    assert ran[QUICK_TASKS[0]]["env_scene"] == "easy"
    assert ran[QUICK_TASKS[1]]["env_scene"] == "hard@2"
    assert load_protocol(tmp_path / "sweep" / "protocol.json").digest() == protocol.digest()
    # the same folder with a protocol whose levels changed is refused, not silently mixed
    moved = protocol_from_counts(
        {QUICK_TASKS[0]: [(4, 4), (2, 4)], QUICK_TASKS[1]: [(4, 4), (2, 4)]}, (0.0, 2.0)
    )
    write_protocol(moved, path)
    assert main(sweep) == 2
    assert "no longer gives the levels" in capsys.readouterr().err
    # a protocol calibrated for other weights places another backbone's Base: refused before
    # any folder is made
    other = protocol_from_counts(
        {QUICK_TASKS[0]: [(2, 4), (1, 4)]}, (0.0, 2.0), backbone={"weights_sha256": "e" * 64}
    )
    write_protocol(other, path)
    elsewhere = [*sweep]
    elsewhere[elsewhere.index("--out") + 1] = str(tmp_path / "elsewhere")
    assert main(elsewhere) == 2
    assert "was calibrated for the backbone with weights sha256 eeeeeeeeeeee" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "elsewhere").exists()
    # a protocol calibrated for this backbone's weights is taken
    mine = protocol_from_counts(
        {QUICK_TASKS[0]: [(2, 4), (1, 4)]},
        (0.0, 2.0),
        backbone={"weights_sha256": weights_digest(checkpoint)},
    )
    write_protocol(mine, path)
    assert main(elsewhere) == 0
    assert len(read_lines(tmp_path / "elsewhere" / "episodes.jsonl")) == 1
