"""The run's step folders: written whole, pointed to once complete, pruned, resumed from.

Failures are injected into the real writers (safetensors' writer, the pointer's writer); the files
are real and so is the training.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import safetensors.torch
import torch

from tests.wam.tiny.test_model import small_cfg
from tests.wam.tiny.test_train import TINY_TRAIN
from wcd.base.atomic import atomic_write_json
from wcd.wam.tiny import checkpoint
from wcd.wam.tiny.batches import load_demos
from wcd.wam.tiny.checkpoint import (
    CHECKPOINTS,
    LAST,
    STATE_FILE,
    last_checkpoint,
    load_state,
    step_folders,
)
from wcd.wam.tiny.synthetic import ToyDemos
from wcd.wam.tiny.train import TrainConfig, train

pytestmark = pytest.mark.integration

# saves: ae 4, 8, 12 (the stage's end), wam 0 (its start), 4, 8, 12, 16
CFG = TrainConfig(**{**TINY_TRAIN.__dict__, "keep_checkpoints": 2})


@pytest.fixture(scope="module")
def demos():
    return load_demos(ToyDemos(n=4, length=20))


@pytest.fixture(scope="module")
def uninterrupted(demos, tmp_path_factory) -> dict[str, torch.Tensor]:
    net = train(demos, CFG, tmp_path_factory.mktemp("full"), small_cfg(demos.tasks), progress=False)
    return net.state_dict()


def _run(demos, out: Path, **kwargs):
    return train(demos, CFG, out, small_cfg(demos.tasks), progress=False, **kwargs)


def _names(run: Path) -> list[str]:
    return sorted(os.listdir(run / CHECKPOINTS))


def _pointer(run: Path) -> str:
    return json.loads((run / CHECKPOINTS / LAST).read_text())["checkpoint"]


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _state_writer_that_dies_at(n: int, monkeypatch) -> None:
    """Make the n-th write of a training state's tensors stop half-way with an error."""
    real, calls = checkpoint.save_file, []

    def save_file(tensors, filename, metadata=None):
        if Path(filename).name == STATE_FILE:
            calls.append(filename)
            if len(calls) == n:
                data = safetensors.torch.save(tensors, metadata=metadata)
                Path(filename).write_bytes(data[: len(data) // 2])
                raise OSError("No space left on device")
        return real(tensors, filename, metadata=metadata)

    monkeypatch.setattr(checkpoint, "save_file", save_file)


def test_the_state_is_kept_as_step_folders_with_a_pointer_to_the_last(demos, tmp_path) -> None:
    run = tmp_path / "run"
    _run(demos, run)
    assert _names(run) == ["last.json", "wam-000012", "wam-000016"]  # the newest two
    assert _pointer(run) == "wam-000016"
    assert last_checkpoint(run) == run / CHECKPOINTS / "wam-000016"
    state, _, cfg = load_state(last_checkpoint(run))
    assert (state.stage, state.step, cfg) == ("wam", 16, CFG)
    assert sorted(os.listdir(run / CHECKPOINTS / "wam-000016")) == [
        "train_state.json",
        "train_state.safetensors",
    ]


def test_one_checkpoint_can_be_kept(demos, tmp_path) -> None:
    cfg = TrainConfig(**{**CFG.__dict__, "keep_checkpoints": 1})
    train(demos, cfg, tmp_path / "run", small_cfg(demos.tasks), progress=False, stop_after=8)
    assert _names(tmp_path / "run") == ["ae-000008", "last.json"]


def test_a_save_that_fails_half_way_leaves_the_previous_step_to_resume(
    demos, tmp_path, monkeypatch, uninterrupted
) -> None:
    run = tmp_path / "run"
    _state_writer_that_dies_at(2, monkeypatch)  # ae 8
    with pytest.raises(OSError, match="No space"):
        _run(demos, run)
    # the pointer names the complete step before; the half-written one left nothing behind
    assert _names(run) == ["ae-000004", "last.json"]
    assert load_state(last_checkpoint(run))[0].step == 4
    monkeypatch.undo()
    resumed = _run(demos, run, resume=True)
    assert _equal(resumed.state_dict(), uninterrupted)


def test_a_dead_writers_temporary_folder_is_ignored_and_removed(
    demos, tmp_path, uninterrupted
) -> None:
    run = tmp_path / "run"
    _run(demos, run, stop_after=6)
    assert _pointer(run) == "ae-000006"
    dead = subprocess.Popen(["true"])  # a process id that no longer runs
    dead.wait()
    debris = run / CHECKPOINTS / f".ae-000008.{dead.pid}.0123abcd.tmp"
    debris.mkdir()
    (debris / STATE_FILE).write_bytes(b"half a state")
    assert last_checkpoint(run) == run / CHECKPOINTS / "ae-000006"
    resumed = _run(demos, run, resume=True)
    assert _equal(resumed.state_dict(), uninterrupted)
    assert not debris.exists()


def test_a_step_folder_the_pointer_never_named_is_not_resumed_from(
    demos, tmp_path, monkeypatch, uninterrupted
) -> None:
    run = tmp_path / "run"
    real, calls = checkpoint.atomic_write_json, []

    def dies_at_the_second_pointer(path, obj, **kwargs):
        calls.append(obj)
        if len(calls) == 2:  # ae 8 is in place, its pointer not yet
            raise OSError("killed before the pointer")
        real(path, obj, **kwargs)

    monkeypatch.setattr(checkpoint, "atomic_write_json", dies_at_the_second_pointer)
    with pytest.raises(OSError, match="killed"):
        _run(demos, run)
    assert _names(run) == ["ae-000004", "ae-000008", "last.json"]
    assert last_checkpoint(run) == run / CHECKPOINTS / "ae-000004"
    monkeypatch.undo()
    resumed = _run(demos, run, resume=True)
    assert _equal(resumed.state_dict(), uninterrupted)
    assert _names(run) == ["last.json", "wam-000012", "wam-000016"]


def test_resuming_where_the_run_stopped_keeps_the_step_folder(demos, tmp_path) -> None:
    run = tmp_path / "run"
    _run(demos, run, stop_after=6)
    before = (run / CHECKPOINTS / "ae-000006" / STATE_FILE).stat().st_mtime_ns
    _run(demos, run, resume=True, stop_after=6)  # stops again at once: nothing to write
    assert (run / CHECKPOINTS / "ae-000006" / STATE_FILE).stat().st_mtime_ns == before
    assert _pointer(run) == "ae-000006"


def test_a_fresh_run_into_a_folder_that_holds_one_is_refused(demos, tmp_path) -> None:
    _run(demos, tmp_path / "run", stop_after=4)
    with pytest.raises(ValueError, match="already holds a run"):
        _run(demos, tmp_path / "run")


def test_a_run_saved_before_step_folders_resumes(demos, tmp_path, uninterrupted) -> None:
    run = tmp_path / "run"
    _run(demos, run, stop_after=6)
    # the earlier layout: the state's two files in the run folder itself, no checkpoints/
    for path in (run / CHECKPOINTS / "ae-000006").iterdir():
        path.rename(run / path.name)
    shutil.rmtree(run / CHECKPOINTS)
    assert last_checkpoint(run) == run
    resumed = _run(demos, run, resume=True)
    assert _equal(resumed.state_dict(), uninterrupted)
    assert _pointer(run) == "wam-000016"


def test_a_pointer_to_no_step_folder_is_an_error(tmp_path) -> None:
    atomic_write_json(tmp_path / CHECKPOINTS / LAST, {"checkpoint": "../elsewhere"})
    with pytest.raises(ValueError, match="no step folder"):
        last_checkpoint(tmp_path)
    assert step_folders(tmp_path) == []


def test_a_damaged_last_step_folder_resumes_from_the_one_kept_before_it(
    demos, tmp_path, uninterrupted, capsys
) -> None:
    run = tmp_path / "run"
    _run(demos, run, stop_after=8)
    assert _names(run) == ["ae-000004", "ae-000008", "last.json"]
    (run / CHECKPOINTS / "ae-000008" / STATE_FILE).unlink()  # a disk that lost a file
    resumed = _run(demos, run, resume=True)
    assert "ae-000008 is damaged" in capsys.readouterr().out
    assert _equal(resumed.state_dict(), uninterrupted)  # from step 4: the same run
