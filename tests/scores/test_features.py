import torch

from wcd.flow import FlowTrace
from wcd.scores import candidate_features
from wcd.wam import Candidates


def test_features_by_hand():
    video = torch.zeros(2, 2, 1, 2, 2)  # N = 2, K = 2, C = 1, 2x2 grid
    video[0, 0] = 1.0
    video[0, 1] = 3.0
    video[1, 1, 0, 0, 0] = 4.0
    norms = torch.tensor([[1.0, 2.0], [0.5, 0.25], [1.0, 1.0]])  # [R = 3, N = 2]
    dummy = FlowTrace(sigmas=torch.linspace(1, 0, 4, dtype=torch.float64), velocity_norms=norms)
    cand = Candidates(
        video=video, actions=torch.zeros(2, 4, 2), video_trace=dummy, action_trace=dummy
    )
    last_real = torch.zeros(1, 2, 2)
    f = candidate_features(cand, last_real)
    assert torch.allclose(f.dynamics, torch.log(norms.T + 1e-8))
    # pooled latents then diff RMS, each [K * C]
    assert torch.allclose(f.motion[0], torch.tensor([1.0, 3.0, 1.0, 2.0]))
    assert torch.allclose(f.motion[1], torch.tensor([0.0, 1.0, 0.0, 2.0]))
    # without a real frame the first difference is zero
    assert candidate_features(cand, None).motion[0, 2] == 0.0
