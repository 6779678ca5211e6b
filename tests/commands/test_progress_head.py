"""`wcd progress-head` end to end: a few steps on a tiny dataset over the reference TinyWAM."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wcd.cli import main
from wcd.wam.tiny import REFERENCE_DIR
from wcd.wam.tiny.checkpoint import WEIGHTS_FILE

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / WEIGHTS_FILE).exists(), reason="no reference checkpoint"
)


def tiny_dataset(root):
    """Two short random episodes of each of two reference tasks, 64 x 64 frames."""
    from tests.data.conftest import random_episode
    from wcd.data.writer import finalize, write_staged

    rng = np.random.default_rng(0)
    for task in ("reach", "drawer-close"):
        for slot in range(2):
            ep = random_episode(task, 5 + slot, rng, size=(64, 64))
            write_staged(root, slot, ep, "corner3", attempts=1, failures=0)
    finalize(root, ["reach", "drawer-close"], 2, "corner3", 64, 64)
    return root


def test_the_verb_trains_and_writes_a_head_that_loads_on_the_backbone(tmp_path, capsys) -> None:
    from wcd.scores.demo_progress import load_progress_head
    from wcd.wam.tiny import load_model

    data = tiny_dataset(tmp_path / "ds")
    out = tmp_path / "head.safetensors"
    argv = ["progress-head", "--data", str(data), "--out", str(out), "--no_progress"]
    argv += ["--head.steps", "3", "--head.batch", "8", "--head.hidden", "8"]
    assert main([*argv, "--head.validation", "0.5", "--threads", "1"]) == 0
    text = capsys.readouterr().out
    assert "loaded 4 episodes" in text and f"head written to {out}" in text
    meta = json.loads(out.with_suffix(".json").read_text())
    wam = load_model()
    assert meta["tasks"] == list(wam.tasks) and meta["config"]["steps"] == 3
    assert set(meta["accuracy"]) == {"val_mse", "val_spearman", "val_episodes"}
    assert meta["episodes"] == 4 and meta["backbone"] == wam.spec.name
    assert load_progress_head(out, wam).hidden == 8


def test_the_verb_refuses_a_bad_file_name_and_a_missing_dataset(tmp_path, capsys) -> None:
    assert main(["progress-head", "--data", str(tmp_path), "--out", str(tmp_path / "h.pt")]) == 2
    assert "ends in .safetensors" in capsys.readouterr().err
    out = str(tmp_path / "h.safetensors")
    assert main(["progress-head", "--data", str(tmp_path / "none"), "--out", out]) == 2
    assert "cannot read the dataset" in capsys.readouterr().err
    assert main(["progress-head", "--data", ".", "--out", out, "--head.validation", "2"]) == 2
    assert "validation" in capsys.readouterr().err
