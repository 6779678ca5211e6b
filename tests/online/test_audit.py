import math

import pytest
import torch

from wcd.online import FusionWeight, frame_errors
from wcd.online.labels import progress_labels


def test_frame_errors_by_hand():
    imagined = torch.zeros(2, 1, 2, 1)  # K = 2 frames of C = 1, 2x1 grid
    real = torch.tensor([[[[1.0], [1.0]]], [[[0.0], [2.0]]]])
    assert torch.allclose(
        frame_errors(imagined, real), torch.tensor([1.0, 2.0], dtype=torch.float64)
    )
    many = frame_errors(torch.stack([imagined, real]), real)
    assert many.shape == (2, 2) and torch.equal(many[1], torch.zeros(2, dtype=torch.float64))


def test_missing_frames_are_nan_not_zero():
    e = frame_errors(torch.zeros(3, 1, 1, 1), torch.ones(1, 1, 1, 1))
    assert e[0] == 1.0 and math.isnan(e[1]) and math.isnan(e[2])


@pytest.mark.parametrize(
    ("real", "message"),
    [
        (torch.zeros(2, 2, 1, 1), "real latents must be"),
        (torch.zeros(3, 1, 2, 1), "between 1 and 2"),
        (torch.full((2, 1, 2, 1), float("nan")), "non-finite"),
    ],
)
def test_frame_errors_reject_bad_real_latents(real, message):
    with pytest.raises(ValueError, match=message):
        frame_errors(torch.zeros(2, 1, 2, 1), real)


def test_lambda_update_follows_the_rule():
    w = FusionWeight(base=0.6, eps=1e-8)
    assert w.value == 0.6
    assert w.update(1.0) == 0.6  # no history yet
    assert w.update(2.0) == pytest.approx(0.6 * 1.0 / 2.0)  # mean(b_1) / b_2
    assert w.update(1.0) == pytest.approx(0.6)  # mean(1, 2) / 1 > 1, capped
    assert w.update(3.0) == pytest.approx(0.6 * (4 / 3) / 3)
    assert w.update(0.0) == pytest.approx(0.6)  # eps floor: ratio huge, capped at 1
    w.reset()
    assert w.value == 0.6 and w.history == []


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -1.0])
def test_lambda_update_rejects_bad_errors(bad):
    with pytest.raises(ValueError):
        FusionWeight().update(bad)
    with pytest.raises(ValueError):
        FusionWeight(base=1.5)


def test_progress_labels_are_minus_the_gain_placed_as_the_errors_are():
    progress = torch.tensor([0.25, 0.75])
    first = progress_labels(progress, 0.5, frames=3)
    assert first[:2].tolist() == [0.25, -0.25] and math.isnan(first[2])
    last = progress_labels(progress, 0.5, frames=3, trailing=True)
    assert math.isnan(last[0]) and last[1:].tolist() == [0.25, -0.25]
    # the same frames as the audit's errors
    errors = frame_errors(torch.zeros(3, 1, 1, 1), torch.ones(2, 1, 1, 1), trailing=True)
    assert torch.equal(errors.isnan(), last.isnan())
    for bad, message in [
        (torch.zeros(4), "1 <= K' <= 3"),
        (torch.zeros(1, 2), "K'"),
        (torch.tensor([float("nan")]), "finite"),
    ]:
        with pytest.raises(ValueError, match=message):
            progress_labels(bad, 0.5, frames=3)
    with pytest.raises(ValueError, match="finite"):
        progress_labels(progress, float("inf"), frames=3)
