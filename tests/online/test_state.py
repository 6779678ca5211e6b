"""Per-task state: round trips, a simulated restart, crash-safe saving, free-text task names,
bounded memory and unusable files."""

import logging
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

import wcd.online.persist as persist
import wcd.online.store as store_module
from tests.online.test_predictor import synthetic
from wcd.base.seeds import derive_seed
from wcd.online import (
    PredictorConfig,
    TaskState,
    TaskStateStore,
    load_state,
    save_state,
    task_filename,
)
from wcd.online.state import MAX_TASK_NAME_LENGTH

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
    save_state(state, tmp_path / "s.safetensors")
    loaded = load_state(tmp_path / "s.safetensors", expected_dims=DIMS)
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
    restarted = load_state(_saved(straight, tmp_path), expected_dims=DIMS)
    f, e = synthetic(16, seed=5)
    straight.learn(f, e)
    restarted.learn(f, e)
    probe, _ = synthetic(8, seed=6)
    assert torch.equal(straight.predictor.predict(probe), restarted.predictor.predict(probe))


def _saved(state, tmp_path):
    path = tmp_path / "state.safetensors"
    save_state(state, path)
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


def test_a_saved_state_of_other_predictor_settings_is_refused_not_silently_kept(tmp_path):
    store = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    store.get("reach").learn(*synthetic(12, seed=0))
    store.save()
    # the file's warmup (10) would have won: the one asked for would have done nothing
    other = TaskStateStore(PredictorConfig(warmup=2, capacity=3), DIMS, directory=tmp_path)
    with pytest.raises(ValueError, match="warmup 10 -> 2, capacity 4096 -> 3"):
        other.get("reach")
    same = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    assert same.get("reach").config.warmup == 10 and same.get("reach").warm


def test_a_saved_state_of_another_backbone_is_refused_not_mixed_with_this_ones(tmp_path):
    old, new = "a" * 64, "b" * 64
    store = TaskStateStore(
        PredictorConfig(warmup=10), DIMS, directory=tmp_path, backbone_sha256=old
    )
    store.get("reach").learn(*synthetic(12, seed=0))
    store.save()
    assert persist.read_header(store.path("reach"))["backbone_sha256"] == old
    retrained = TaskStateStore(
        PredictorConfig(warmup=10), DIMS, directory=tmp_path, backbone_sha256=new
    )
    with pytest.raises(ValueError, match="another state directory"):
        retrained.get("reach")
    same = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path, backbone_sha256=old)
    assert same.get("reach").warm and same.get("reach").backbone_sha256 == old


def test_task_filenames_are_distinct_and_safe():
    names = {task_filename(t) for t in ["a/b", "a_b", "a b", "A/B"]}
    assert len(names) == 4
    assert all("/" not in n and " " not in n for n in names)


def test_corrupt_files_raise_a_clear_error(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with pytest.raises(ValueError, match="not a readable WCD task state"):
        load_state(bad)
    path = _saved(trained_state(), tmp_path)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(ValueError, match="not a readable WCD task state"):
        load_state(truncated)


DYING_WRITER = textwrap.dedent(
    """
    import os, signal, sys
    import safetensors.torch
    import wcd.online.persist as persist
    from tests.online.test_state import trained_state

    def write_half_then_die(tensors, filename, metadata=None):
        data = safetensors.torch.save(tensors, metadata=metadata)
        with open(filename, "wb") as fh:
            fh.write(data[: len(data) // 2])
            fh.flush()
            os.fsync(fh.fileno())
        os.kill(os.getpid(), signal.SIGKILL)  # the process dies in the middle of the write

    persist.save_file = write_half_then_die
    persist.save_state(trained_state(rows=40, seed=1), sys.argv[1])
    """
)


@pytest.mark.integration
def test_a_crash_mid_save_never_leaves_a_corrupt_state(tmp_path):
    """A process killed halfway through writing the state file leaves the previous state whole."""
    path = tmp_path / "state.safetensors"
    old = trained_state(rows=80, seed=0)
    save_state(old, path)
    proc = subprocess.run(
        [sys.executable, "-c", DYING_WRITER, str(path)], cwd=str(_repo_root()), capture_output=True
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()[-500:]
    loaded = load_state(path, expected_dims=DIMS)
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


# -- free-text task names, bounded memory, unusable files ------------------------------------------
COLLIDING = ("pick: =cube", "pick=:$!cube")
"""Two prompts whose 32-bit hashes collide (found by a short search): their files must differ."""


def _rows(store, task, n, seed):
    store.get(task).learn(*synthetic(n, seed=seed))


def test_colliding_task_names_keep_separate_state_across_a_restart(tmp_path):
    a, b = COLLIDING
    assert derive_seed(a) % 16**8 == derive_seed(b) % 16**8  # the collision names must survive
    store = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    _rows(store, a, 5, seed=0)
    _rows(store, b, 7, seed=1)
    store.save()
    again = TaskStateStore(PredictorConfig(warmup=10), DIMS, directory=tmp_path)
    assert (len(again.get(a).buffer), len(again.get(b).buffer)) == (5, 7)
    assert (again.get(a).task, again.get(b).task) == COLLIDING
    assert again.path(a) != again.path(b)


def test_an_over_long_task_name_is_refused_before_anything_is_created(tmp_path):
    store = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    with pytest.raises(ValueError, match="characters; at most"):
        store.get("é" * 100_000)  # far over the header size safetensors writes
    assert store.tasks() == [] and list(tmp_path.iterdir()) == []
    # the longest accepted name, in the characters that take most header bytes, round-trips
    longest = "\U0001f600" * MAX_TASK_NAME_LENGTH
    _rows(store, longest, 3, seed=0)
    store.save()
    assert len(task_filename(longest)) < 255  # one path component on every common file system
    assert len(TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path).get(longest).buffer) == 3


def test_save_saves_every_task_it_can_and_names_those_it_could_not(tmp_path, monkeypatch):
    store = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    for i, task in enumerate(["alpha", "broken", "gamma"]):
        _rows(store, task, 3 + i, seed=i)
    real_save = persist.save_state

    def save(state, path):
        if state.task == "broken":
            raise OSError(28, "No space left on device")
        real_save(state, path)

    monkeypatch.setattr(store_module, "save_state", save)
    with pytest.raises(Exception, match="'broken'") as info:
        store.save()
    assert isinstance(info.value, persist.StateSaveError) and set(info.value.failures) == {"broken"}
    again = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    assert len(again.get("alpha").buffer) == 3 and len(again.get("gamma").buffer) == 5
    assert not store.path("broken").exists()


def test_a_corrupt_task_file_is_moved_aside_logged_and_the_task_starts_afresh(tmp_path, caplog):
    store = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    path = store.path("reach")
    path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with caplog.at_level(logging.WARNING):
        state = store.get("reach")
    assert len(state.buffer) == 0 and state.task == "reach"
    aside = list(tmp_path.glob(f"{path.name}.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_bytes().endswith(b"{not json}")
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and aside[0].name in warnings[0].getMessage()
    # a truncated file, and one holding another task's state, go the same way
    _rows(store, "reach", 4, seed=0)
    store.save()
    path.write_bytes(path.read_bytes()[:-100])
    other = TaskState("push", PredictorConfig(), *DIMS)
    save_state(other, store.path("door"))
    fresh = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    assert len(fresh.get("reach").buffer) == 0 and fresh.get("door").task == "door"
    assert len(list(tmp_path.glob("*.corrupt-*"))) == 3


def test_least_recently_used_tasks_are_saved_and_unloaded_and_keep_their_rows(tmp_path):
    store = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path, max_tasks=2)
    _rows(store, "a", 3, seed=0)
    _rows(store, "b", 4, seed=1)
    store.get("a")  # a is now more recent than b
    _rows(store, "c", 5, seed=2)
    assert store.tasks() == ["a", "c"] and store.path("b").exists()
    assert len(store.get("b").buffer) == 4  # loaded back, with its rows; a goes out
    assert store.tasks() == ["b", "c"] and len(store.get("a").buffer) == 3
    # a state a planner still holds (an episode in progress) is never unloaded
    held = store.get("held")
    for task in ["d", "e", "f"]:
        store.get(task)
    assert "held" in store.tasks() and store.get("held") is held
    # without a directory nothing can be unloaded: a new task beyond the bound is refused
    memory = TaskStateStore(PredictorConfig(), DIMS, max_tasks=1)
    memory.get("a")
    with pytest.raises(ValueError, match="max_tasks=1"):
        memory.get("b")
    assert memory.tasks() == ["a"]


def test_opening_a_store_reads_no_task_file(tmp_path, monkeypatch):
    for i in range(5):
        save_state(
            TaskState(f"task-{i}", PredictorConfig(), *DIMS), tmp_path / task_filename(f"task-{i}")
        )
    opened = []
    real_open = persist.safe_open

    def counting_open(*args, **kwargs):
        opened.append(args[0])
        return real_open(*args, **kwargs)

    monkeypatch.setattr(persist, "safe_open", counting_open)
    store = TaskStateStore(PredictorConfig(), DIMS, directory=tmp_path)
    assert opened == [] and store.tasks() == []
    store.get("task-3")
    assert len(opened) == 1
