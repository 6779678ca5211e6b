import torch

from wcd.flow import FlowTrace
from wcd.scores import path_effort


def trace(states, sigmas):
    s = torch.as_tensor(states, dtype=torch.float64)
    return FlowTrace(
        sigmas=torch.as_tensor(sigmas, dtype=torch.float64),
        velocity_norms=torch.zeros(len(sigmas) - 1, s.shape[1]),
        states=s,
    )


def test_path_effort_by_hand():
    # two candidates, 1-D actions of 2 entries, 2 solver steps with sigmas 1 -> 0.75 -> 0
    states = [
        [[0.0, 0.0], [0.0, 0.0]],
        [[1.0, 1.0], [0.5, -0.5]],
        [[1.0, 3.0], [0.5, -0.5]],
    ]
    eff = path_effort(trace(states, [1.0, 0.75, 0.0]), eps=0.0)
    # candidate 0: mean(1, 1)/0.25 + mean(0, 4)/0.75 = 4 + 8/3 ; candidate 1: 0.25/0.25 + 0 = 1
    assert torch.allclose(eff, torch.tensor([4 + 8 / 3, 1.0], dtype=torch.float64))


def test_effort_normalizes_by_the_step_size():
    # a constant-velocity path costs the same whatever the spacing of the schedule:
    # sum (v dsigma)^2 / dsigma = v^2 sum dsigma
    uniform = trace([[[0.0]], [[0.5]], [[1.0]]], [1.0, 0.5, 0.0])
    uneven = trace([[[0.0]], [[0.9]], [[1.0]]], [1.0, 0.1, 0.0])
    assert torch.allclose(path_effort(uniform, eps=0.0), torch.tensor([1.0], dtype=torch.float64))
    assert torch.allclose(path_effort(uneven, eps=0.0), torch.tensor([1.0], dtype=torch.float64))
    # the same endpoints reached by a late correction cost more (Cauchy-Schwarz)
    late = trace([[[0.0]], [[0.1]], [[1.0]]], [1.0, 0.1, 0.0])
    assert path_effort(late, eps=0.0) > 1.5
    # and so does a detour
    detour = trace([[[0.0]], [[1.5]], [[1.0]]], [1.0, 0.5, 0.0])
    assert path_effort(detour) > path_effort(uniform)
