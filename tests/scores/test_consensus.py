"""Consensus: the medoid of a step's candidates scores lowest."""

from __future__ import annotations

import pytest
import torch

from wcd.scores.consensus import consensus
from wcd.select import StepScores, make_selector


def test_the_score_is_the_mean_squared_distance_to_the_other_candidates() -> None:
    x = torch.tensor([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]])
    s = consensus(x)
    assert s.dtype == torch.float64
    # per entry (2 entries): 0-1: 0.5, 0-2: 8, 1-2: 4.5; each mean over the 2 others
    assert s.tolist() == pytest.approx([(0.5 + 8.0) / 2, (0.5 + 4.5) / 2, (8.0 + 4.5) / 2])
    assert consensus(x[:1]).tolist() == [0.0]
    chunks = torch.randn(5, 8, 4)
    assert consensus(chunks).tolist() == pytest.approx(consensus(chunks.flatten(1)).tolist())


def test_the_consensus_selectors_pick_the_medoid() -> None:
    actions = torch.tensor([[[0.0]], [[0.9]], [[1.0]], [[1.1]], [[2.0]]])
    video = torch.tensor([9.0, 0.0, 0.1, 0.3, 0.2]).reshape(5, 1)
    scores = StepScores(n=5, action_consensus=consensus(actions), latent_consensus=consensus(video))
    g = torch.Generator()
    assert make_selector("consensus-action").choose(scores, 0.5, False, g).index == 2
    # squared distances: the candidate nearest the mean (1.92), pulled there by the outlier
    assert make_selector("consensus-latent").choose(scores, 0.5, False, g).index == 3
