"""The foreseeability probe on states whose progress is a known function of the candidates."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from wcd.scores.verifier import VerifierConfig
from wcd.testbed.probe import ProbeData, ablation, evaluate, split_episodes, train_verifier

TASKS = ("left", "right")


def synthetic(states: int, seed: int) -> ProbeData:
    """States of 6 candidates whose chunk progress is the sum of their first action component,
    signed by the task: foreseeable from the actions with the context, from neither alone."""
    g = torch.Generator().manual_seed(seed)
    actions = torch.randn(states, 6, 8, 4, generator=g)
    task = torch.randint(0, 2, (states,), generator=g)
    sign = torch.where(task == 0, 1.0, -1.0)
    progress = (sign[:, None] * actions[..., 0].sum(dim=2)).double().numpy()
    return ProbeData(
        video=torch.randn(states, 6, 2, 4, 8, 8, generator=g),
        actions=actions,
        last_real=torch.randn(states, 4, 8, 8, generator=g),
        state=torch.randn(states, 4, generator=g),
        task=task,
        progress=progress,
        episodes=tuple(f"e{i // 4}" for i in range(states)),
        scenes=tuple("hard" if i % 2 else "easy" for i in range(states)),
    )


CONFIG = VerifierConfig(hidden=32, epochs=12, batch=16)


def test_the_probe_finds_progress_that_the_features_foresee() -> None:
    torch.set_num_threads(1)
    tune, test = synthetic(240, seed=0), synthetic(80, seed=1)
    verifier, history = train_verifier(tune, TASKS, CONFIG)
    assert len(history) == CONFIG.epochs
    result = evaluate(verifier, test)
    assert result["all"]["spearman"]["mean"] > 0.8
    assert result["all"]["capture"] > 0.6  # its pick gains most of what the oracle's does
    assert set(result) == {"all", "easy", "hard"}
    assert result["all"]["oracle_gain"]["mean"] == pytest.approx(
        float(np.mean(test.progress.max(axis=1) - test.progress.mean(axis=1)))
    )
    # the same seed trains the same verifier
    again, _ = train_verifier(tune, TASKS, CONFIG)
    assert evaluate(again, test)["all"]["spearman"]["mean"] == result["all"]["spearman"]["mean"]


def test_the_ablation_says_which_features_carry_it() -> None:
    torch.set_num_threads(1)
    tune, test = synthetic(240, seed=0), synthetic(80, seed=1)
    result = ablation(tune, test, TASKS, CONFIG)
    assert set(result) == {
        "all",
        "only imagined",
        "only actions",
        "only context",
        "without imagined",
        "without actions",
        "without context",
    }
    assert result["without imagined"]["spearman"]["mean"] > 0.8
    # without the actions nothing tells the candidates apart
    assert abs(result["without actions"]["spearman"]["mean"]) < 0.2
    # the context alone scores every candidate of a state alike: no ranking at all
    assert math.isnan(result["only context"]["spearman"]["mean"])
    # the actions without the task cannot know the sign
    assert abs(result["only actions"]["spearman"]["mean"]) < 0.3


def test_held_out_episodes_are_whole_and_states_without_differences_are_refused() -> None:
    data = synthetic(40, seed=0)
    train, held = split_episodes(data, 0.3, seed=0)
    assert not {data.episodes[i] for i in train} & {data.episodes[i] for i in held}
    assert len(train) + len(held) == 40 and len(held) >= 4
    flat = ProbeData(**{**data.__dict__, "progress": np.zeros((40, 6))})
    with pytest.raises(ValueError, match="progress differs"):
        train_verifier(flat, TASKS, CONFIG)


def test_a_split_always_leaves_episodes_on_both_sides_and_bad_shares_are_refused() -> None:
    data = synthetic(12, seed=0)  # three episodes of four states
    train, held = split_episodes(data, 0.9, seed=0)  # 0.9 of 3 rounds to all of them
    assert len(train) == 4 and len(held) == 8
    for share in (0.0, 1.0, 1.5, -3.0):
        with pytest.raises(ValueError, match="held-out share"):
            split_episodes(data, share, seed=0)
    one = ProbeData(**{**data.__dict__, "episodes": ("e0",) * 12})
    with pytest.raises(ValueError, match="at least 2"):
        split_episodes(one, 0.3, seed=0)


def test_a_diverged_training_and_non_finite_picks_are_refused() -> None:
    torch.set_num_threads(1)
    data = synthetic(80, seed=0)
    actions = data.actions.clone()
    actions[0, 0, 0, 0] = math.inf  # one corrupt input makes every statistic and weight NaN
    with pytest.raises(ValueError, match="diverged"):
        train_verifier(ProbeData(**{**data.__dict__, "actions": actions}), TASKS, CONFIG)
    verifier, _ = train_verifier(data, TASKS, CONFIG)
    with torch.no_grad():
        next(verifier.parameters()).fill_(math.nan)
    with pytest.raises(ValueError, match="non-finite"):
        evaluate(verifier, synthetic(20, seed=1))
