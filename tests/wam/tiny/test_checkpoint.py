"""Saved TinyWAM models: a save that fails part-way leaves the previous model loadable."""

from __future__ import annotations

from pathlib import Path

import pytest
import safetensors.torch
import torch

from tests.wam.tiny.test_model import small_cfg
from wcd.wam.tiny import (
    TinyWAMNet,
    checkpoint,
    load_config,
    load_model,
    save_model,
)


def _net(seed: int) -> TinyWAMNet:
    torch.manual_seed(seed)
    return TinyWAMNet(small_cfg())


def _same_weights(a: TinyWAMNet, b: TinyWAMNet) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def _save_file_that_dies_half_way(tensors, filename, metadata=None) -> None:
    """safetensors' writer, killed after half of the file is on the disk (a full disk, a crash)."""
    data = safetensors.torch.save(tensors, metadata=metadata)
    with open(filename, "wb") as fh:
        fh.write(data[: len(data) // 2])
    raise OSError("No space left on device")


def test_a_weights_write_that_fails_half_way_leaves_the_previous_model(tmp_path, monkeypatch):
    old = _net(0)
    save_model(old, tmp_path / "m", extra={"version": 1})
    monkeypatch.setattr(checkpoint, "save_file", _save_file_that_dies_half_way)
    with pytest.raises(OSError, match="No space"):
        save_model(_net(1), tmp_path / "m", extra={"version": 2})
    assert _same_weights(load_model(tmp_path / "m").net, old)
    assert load_config(tmp_path / "m")[1]["version"] == 1
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == [
        "config.json",
        "model.safetensors",
    ]


def test_a_config_that_cannot_be_written_leaves_the_previous_model(tmp_path) -> None:
    old = _net(0)
    save_model(old, tmp_path / "m", extra={"version": 1})
    with pytest.raises(TypeError):
        save_model(_net(1), tmp_path / "m", extra={"version": object()})  # not JSON
    assert _same_weights(load_model(tmp_path / "m").net, old)
    assert load_config(tmp_path / "m")[1]["version"] == 1


def test_weights_are_never_loaded_with_the_config_of_another_save(tmp_path, monkeypatch) -> None:
    save_model(_net(0), tmp_path / "m", extra={"version": 1})

    def dies(*args, **kwargs) -> None:
        raise OSError("killed between the weights and the config")

    # the new weights are in place, the config of the save before is still there
    monkeypatch.setattr(checkpoint, "atomic_write", dies)
    with pytest.raises(OSError, match="killed"):
        save_model(_net(1), tmp_path / "m", extra={"version": 2})
    with pytest.raises(ValueError, match="different saves"):
        load_model(tmp_path / "m")
    monkeypatch.undo()
    new = _net(2)
    save_model(new, tmp_path / "m", extra={"version": 3})  # a complete save repairs it
    assert _same_weights(load_model(tmp_path / "m").net, new)


def test_a_shipped_checkpoint_is_named_and_a_folder_of_that_name_wins(
    tmp_path, monkeypatch
) -> None:
    assert checkpoint.checkpoint_dir(None) == checkpoint.REFERENCE_DIR
    assert checkpoint.REFERENCE_DIR.name == "reference-mt10-workspace"
    assert checkpoint.checkpoint_dir("mt10-workspace") == checkpoint.REFERENCE_DIR
    assert checkpoint.checkpoint_dir("mt10").name == "reference-mt10"
    assert checkpoint.checkpoint_dir("mt50") == checkpoint.REFERENCES["mt50"]
    assert checkpoint.checkpoint_dir("mt50").name == "reference-mt50"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mt50").mkdir()  # a run folder the user named like a shipped checkpoint
    assert checkpoint.checkpoint_dir("mt50") == Path("mt50")
    assert checkpoint.checkpoint_dir(tmp_path / "run") == tmp_path / "run"
    with pytest.raises(FileNotFoundError, match="by name: mt10-workspace, mt10, mt50"):
        load_model(tmp_path / "run")


def test_the_collections_rendering_is_loaded_and_a_damaged_one_refused(tmp_path) -> None:
    rendering = {"fast_render": False, "goal_marker": False}
    save_model(
        _net(0), tmp_path / "m", extra={"dataset": {"camera": "corner4", "rendering": rendering}}
    )
    wam = load_model(tmp_path / "m")
    assert dict(wam.spec.rendering) == rendering and wam.spec.camera == "corner4"
    assert load_model(checkpoint.REFERENCE).spec.rendering == ()  # collected with the defaults
    save_model(_net(0), tmp_path / "bad", extra={"dataset": {"rendering": {"fast_render": "no"}}})
    with pytest.raises(ValueError, match=r"config\.json: rendering setting fast_render"):
        load_model(tmp_path / "bad")
