"""The learned verifier's network, its files and the checks against a backbone."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from wcd.scores.verifier import (
    Shapes,
    Verifier,
    VerifierConfig,
    load_verifier,
    read_verifier,
    save_verifier,
    verifier_score,
)

SHAPES = Shapes((4, 8, 8), 2, (8, 4), 4)


def backbone(latent=(2, 4, 8, 8), actions=(8, 4), tasks=("left", "right")) -> SimpleNamespace:
    """What the checks read of a backbone: its spec's shapes and name, its task list."""
    return SimpleNamespace(
        spec=SimpleNamespace(latent_shape=latent, action_shape=actions, name="fake"), tasks=tasks
    )


def inputs(n: int = 5, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(n, 2, 4, 8, 8, generator=g),
        torch.randn(n, 8, 4, generator=g),
        torch.randn(4, 8, 8, generator=g),
        torch.randn(4, generator=g),
    )


def test_a_saved_verifier_reads_back_with_the_same_scores(tmp_path) -> None:
    torch.manual_seed(0)
    config = VerifierConfig(hidden=16)
    verifier = Verifier(SHAPES, ("left", "right"), config).eval()
    with torch.no_grad():
        verifier.action_std.fill_(2.0)  # the statistics are saved with the weights
    path = tmp_path / "v.safetensors"
    save_verifier(verifier, path, config, {"tune": "somewhere"})
    back, meta = read_verifier(path)
    video, actions, last, state = inputs()
    first = verifier_score(verifier, video, actions, last, state, "right")
    assert first.shape == (5,) and first.dtype == torch.float64
    assert torch.equal(verifier_score(back, video, actions, last, state, "right"), first)
    # the task and the candidates matter
    assert not torch.equal(verifier_score(back, video, actions, last, state, "left"), first)
    assert meta["tune"] == "somewhere" and back.groups == config.groups
    assert load_verifier(path, backbone()).tasks == ("left", "right")


def test_a_verifier_that_does_not_fit_is_refused(tmp_path) -> None:
    config = VerifierConfig(hidden=4)
    path = tmp_path / "v.safetensors"
    save_verifier(Verifier(SHAPES, ("left", "right"), config), path, config, {})
    with pytest.raises(ValueError, match="reads latents"):
        load_verifier(path, backbone(latent=(2, 4, 4, 4)))
    with pytest.raises(ValueError, match="trained with the tasks left, right"):
        load_verifier(path, backbone(tasks=("right", "left")))
    # learned on another training's candidates
    learned = Verifier(SHAPES, ("left", "right"), config)
    learned.backbone_sha256 = "c" * 64
    save_verifier(learned, tmp_path / "w.safetensors", config, {})
    other = backbone()
    other.weights_sha256 = "d" * 64
    with pytest.raises(ValueError, match="verifier learned the latents of the backbone"):
        load_verifier(tmp_path / "w.safetensors", other)
    other.weights_sha256 = "c" * 64
    assert load_verifier(tmp_path / "w.safetensors", other).backbone_sha256 == "c" * 64
    weights = path.read_bytes()
    path.write_bytes(weights[:-1] + bytes([weights[-1] ^ 1]))
    with pytest.raises(ValueError, match="not the weights"):
        read_verifier(path)
    with pytest.raises(FileNotFoundError, match="no verifier"):
        read_verifier(tmp_path / "none.safetensors")
    with pytest.raises(ValueError, match=r"ends in \.safetensors"):
        read_verifier(tmp_path / "v.json")


def test_bad_settings_and_inputs_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="subset"):
        VerifierConfig(groups=("scores",))
    with pytest.raises(ValueError, match="twice"):
        VerifierConfig(groups=("actions", "actions"))
    for lr in (0.0, float("nan"), -1e-3):
        with pytest.raises(ValueError, match="lr must be"):
            VerifierConfig(lr=lr)
    with pytest.raises(ValueError, match="weight_decay must be"):
        VerifierConfig(weight_decay=-1.0)
    verifier = Verifier(SHAPES, ("left",), VerifierConfig(hidden=4))
    video, actions, last, _ = inputs()
    with pytest.raises(ValueError, match="proprioception"):
        verifier_score(verifier, video, actions, last, None, "left")
    with pytest.raises(ValueError, match="not on 'right'"):
        verifier_score(verifier, video, actions, last, torch.zeros(4), "right")
    blind = Verifier(SHAPES, ("left",), VerifierConfig(groups=("actions",), hidden=4))
    assert verifier_score(blind, video, actions, last, None, "left").shape == (5,)
