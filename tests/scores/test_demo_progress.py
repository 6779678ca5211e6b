"""The demonstration-progress head: its score, its files, and the checks against a backbone."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
import torch

from wcd.scores.demo_progress import (
    ProgressHead,
    ProgressHeadConfig,
    check_progress_head,
    demo_progress,
    head_files,
    load_progress_head,
    read_progress_head,
    save_progress_head,
)
from wcd.select import StepScores, make_selector


def monotone_head(latent=(4, 8, 8), tasks=("left", "right"), hidden: int = 8) -> ProgressHead:
    """A head whose progress increases with every entry of a non-negative latent frame: every
    layer averages its inputs (weights 1 / fan-in, no biases, a zero task embedding), and SiLU
    and the sigmoid increase on non-negative inputs."""
    head = ProgressHead(latent, tasks, hidden)
    with torch.no_grad():
        for module in head.modules():
            if isinstance(module, torch.nn.Linear | torch.nn.Conv2d):
                module.weight.fill_(1.0 / module.weight[0].numel())
                module.bias.zero_()
        head.task.weight.zero_()
    return head.eval()


def backbone(latent=(4, 8, 8), tasks=("left", "right"), frames: int = 2) -> SimpleNamespace:
    """What the checks read of a backbone: its spec's latent shape and name, its task list."""
    spec = SimpleNamespace(latent_shape=(frames, *latent), name="fake")
    return SimpleNamespace(spec=spec, tasks=tasks)


def test_the_score_prefers_the_candidate_whose_last_imagined_frame_is_furthest() -> None:
    head = monotone_head()
    video = torch.zeros(3, 2, 4, 8, 8)
    # last frames: candidate 1 furthest along; first frames in the opposite order
    for n, (first, last) in enumerate([(0.9, 0.2), (0.1, 0.8), (0.5, 0.5)]):
        video[n, 0], video[n, 1] = first, last
    s = demo_progress(head, video, "left")
    assert s.dtype == torch.float64 and s.shape == (3,)
    assert s.tolist() == pytest.approx((-head.score(video[:, -1], 0)).tolist())
    assert int(torch.argmin(s)) == 1
    choice = make_selector("demo-progress").choose(
        StepScores(n=3, demo_progress=s), 0.5, False, torch.Generator()
    )
    assert choice.index == 1
    assert make_selector("demo-progress").needs(False) == {"demo_progress"}
    with pytest.raises(ValueError, match="not on 'up'"):
        demo_progress(head, video, "up")


def test_a_saved_head_loads_back_with_its_description(tmp_path) -> None:
    torch.manual_seed(0)
    head = ProgressHead((4, 8, 8), ("left", "right"), hidden=16)
    config = ProgressHeadConfig(hidden=16, steps=7)
    path = tmp_path / "head.safetensors"
    save_progress_head(head, path, config, {"val_mse": 0.01}, {"backbone": "fake"})
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["tasks"] == ["left", "right"] and meta["latent_shape"] == [4, 8, 8]
    assert meta["config"]["steps"] == 7 and meta["accuracy"] == {"val_mse": 0.01}
    back = load_progress_head(path, backbone())
    z = torch.rand(5, 4, 8, 8)
    assert torch.equal(back.score(z, "right"), head.score(z, "right"))
    assert back.tasks == head.tasks and back.hidden == 16
    # no temporaries left beside the files
    assert sorted(p.name for p in tmp_path.iterdir()) == ["head.json", "head.safetensors"]


def test_a_head_of_another_task_order_or_latent_shape_is_refused(tmp_path) -> None:
    path = tmp_path / "head.safetensors"
    save_progress_head(monotone_head(), path, ProgressHeadConfig(hidden=8))
    with pytest.raises(ValueError, match=r"tasks left, right \(in this order\).*right, left"):
        load_progress_head(path, backbone(tasks=("right", "left")))
    with pytest.raises(ValueError, match=r"shape \(4, 8, 8\).*\(4, 4, 4\)"):
        load_progress_head(path, backbone(latent=(4, 4, 4)))
    # a backbone without a task list (free-text instructions) is checked on its latents only
    check_progress_head(read_progress_head(path)[0], SimpleNamespace(spec=backbone().spec))


def test_a_head_learned_on_other_weights_is_refused(tmp_path) -> None:
    """Two trainings of one architecture share latent shape and tasks, not latent space."""
    path = tmp_path / "head.safetensors"
    head = monotone_head()
    head.backbone_sha256 = "a" * 64
    save_progress_head(head, path, ProgressHeadConfig(hidden=8))
    assert json.loads(path.with_suffix(".json").read_text())["backbone_sha256"] == "a" * 64
    assert read_progress_head(path)[0].backbone_sha256 == "a" * 64
    same, other = backbone(), backbone()
    same.weights_sha256, other.weights_sha256 = "a" * 64, "b" * 64
    assert load_progress_head(path, same).tasks == ("left", "right")
    with pytest.raises(ValueError, match="latents of the backbone with weights sha256 aaaaaaaa"):
        load_progress_head(path, other)
    load_progress_head(path, backbone())  # a backbone that does not know its weights: shapes only


def test_broken_or_mismatched_files_are_clear_errors(tmp_path) -> None:
    path = tmp_path / "head.safetensors"
    with pytest.raises(FileNotFoundError, match="no progress head"):
        read_progress_head(path)
    with pytest.raises(ValueError, match=r"ends in \.safetensors"):
        head_files(tmp_path / "head.pt")
    save_progress_head(monotone_head(), path, ProgressHeadConfig(hidden=8))
    other = tmp_path / "other.safetensors"
    save_progress_head(monotone_head(hidden=4), other, ProgressHeadConfig(hidden=4))
    path.write_bytes(other.read_bytes())  # weights of another save beside this JSON
    with pytest.raises(ValueError, match="not the weights"):
        read_progress_head(path)
    path.with_suffix(".json").write_text("{}")
    with pytest.raises(ValueError, match="not a progress head"):
        read_progress_head(path)
