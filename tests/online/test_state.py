"""Per-task state: round trips, a simulated restart, and crash-safe saving."""

import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from tests.online.test_predictor import synthetic
from wcd.online import PredictorConfig, TaskState, TaskStateStore, task_filename

DIMS = (10, 8, 2)


def trained_state(task="reach", rows=80, seed=0) -> TaskState:
    state = TaskState(task, PredictorConfig(train_steps=4, warmup=10), *DIMS, seed=seed)
    f, e = synthetic(rows, seed=seed)
    for i in range(0, rows, 8):
        state.learn(f.select(list(range(i, i + 8))), e[i : i + 8])
    return state


def test_round_trip_preserves_predictions_buffer_and_counters(tmp_path):
    state = trained_state()
    state.episodes = 3
    state.save(tmp_path / "s.safetensors")
    loaded = TaskState.load(tmp_path / "s.safetensors", expected_dims=DIMS)
    f, _ = synthetic(16, seed=9)
    assert torch.equal(state.predictor.predict(f), loaded.predictor.predict(f))
    for name, t in state.buffer.tensors().items():
        assert torch.equal(t, loaded.buffer.tensors()[name])
    assert (loaded.task, loaded.episodes, loaded.buffer.added, loaded.predictor.updates) == (
        "reach",
        3,
        80,
        40,
    )
    assert loaded.config == state.config


def test_a_restart_continues_exactly_where_it_stopped(tmp_path):
    """Training after save -> load gives bitwise the weights of training straight through."""
    straight = trained_state()
    restarted = TaskState.load(_saved(straight, tmp_path), expected_dims=DIMS)
    f, e = synthetic(16, seed=5)
    straight.learn(f, e)
    restarted.learn(f, e)
    probe, _ = synthetic(8, seed=6)
    assert torch.equal(straight.predictor.predict(probe), restarted.predictor.predict(probe))


def _saved(state, tmp_path):
    path = tmp_path / "state.safetensors"
    state.save(path)
    return path


def test_store_shares_states_and_restores_them_after_a_restart(tmp_path):
    store = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    a = store.get("reach")
    assert store.get("reach") is a  # shared between users of the store
    f, e = synthetic(12, seed=0)
    a.learn(f, e)
    store.get("push").learn(*synthetic(3, seed=1))
    store.save()
    again = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    assert len(again.get("reach").buffer) == 12 and again.get("reach").warm
    assert len(again.get("push").buffer) == 3 and not again.get("push").warm
    assert len(again.get("door-open").buffer) == 0
    with pytest.raises(ValueError, match="feature sizes"):
        TaskStateStore(PredictorConfig(), (11, 8, 2), directory=tmp_path).get("reach")


def test_task_filenames_are_distinct_and_safe():
    names = {task_filename(t) for t in ["a/b", "a_b", "a b", "A/B"]}
    assert len(names) == 4
    assert all("/" not in n and " " not in n for n in names)


def test_corrupt_files_raise_a_clear_error(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with pytest.raises(ValueError, match="not a readable WCD task state"):
        TaskState.load(bad)
    path = _saved(trained_state(), tmp_path)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(ValueError, match="not a readable WCD task state"):
        TaskState.load(truncated)


DYING_WRITER = textwrap.dedent(
    """
    import os, signal, sys
    import safetensors.torch
    import wcd.online.state as st
    from tests.online.test_state import trained_state

    def write_half_then_die(tensors, filename, metadata=None):
        data = safetensors.torch.save(tensors, metadata=metadata)
        with open(filename, "wb") as fh:
            fh.write(data[: len(data) // 2])
            fh.flush()
            os.fsync(fh.fileno())
        os.kill(os.getpid(), signal.SIGKILL)  # the process dies in the middle of the write

    st.save_file = write_half_then_die
    trained_state(rows=40, seed=1).save(sys.argv[1])
    """
)


def test_a_crash_mid_save_never_leaves_a_corrupt_state(tmp_path):
    """A process killed halfway through writing the state file leaves the previous state whole."""
    path = tmp_path / "state.safetensors"
    old = trained_state(rows=80, seed=0)
    old.save(path)
    proc = subprocess.run(
        [sys.executable, "-c", DYING_WRITER, str(path)], cwd=str(_repo_root()), capture_output=True
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-500:]
    loaded = TaskState.load(path, expected_dims=DIMS)
    assert len(loaded.buffer) == 80
    probe, _ = synthetic(8, seed=3)
    assert torch.equal(loaded.predictor.predict(probe), old.predictor.predict(probe))
    # the dead writer's half-written temporary is cleaned up by the next store on that folder
    assert len(list(tmp_path.glob(".*.tmp"))) == 1
    live = tmp_path / f".other.safetensors.{os.getpid()}.0123abcd.tmp"  # a save in progress: kept
    live.write_bytes(b"")
    TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    assert list(tmp_path.glob(".*.tmp")) == [live]


def _repo_root():
    from pathlib import Path

    return Path(__file__).resolve().parents[2]
