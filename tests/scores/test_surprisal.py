"""Video flow surprisal against closed forms (the Gaussian and Gaussian-mixture flows)."""

import math

import pytest
import torch

from tests.conftest import mixture_backbone, noise
from wcd.flow import FlowSchedule
from wcd.scores import (
    SurprisalAccumulator,
    SurprisalConfig,
    base_surprisal,
    draw_probes,
    exact_divergence,
    hutchinson_divergence,
    replay_surprisal,
)
from wcd.testing import GaussianFlowWAM
from wcd.wam import propose


def exact_surprisal(model, cache, vn, an):
    acc = SurprisalAccumulator(SurprisalConfig(mode="exact"), None)
    cand = propose(model, cache, vn, an, video_hook=acc, video_grad=True)
    return cand, acc.result(vn, cand.video_trace.sigmas)


def isotropic(steps: int) -> GaussianFlowWAM:
    return GaussianFlowWAM(
        mu=torch.tensor([1.0, -2.0, 0.5, 0.0]), std=0.5, video_schedule=FlowSchedule(steps)
    )


def relative_error(steps: int) -> float:
    model = isotropic(steps)
    cache = model.reset("t")
    cand, s = exact_surprisal(
        model, cache, noise(16, model.spec.latent_shape, 0), noise(16, model.spec.action_shape, 1)
    )
    closed = -model.log_prob(cache, cand.video)  # -log N(x; mu, s^2 I) of the sampled latent
    return float(((s.total - closed).abs() / closed.abs()).max())


def test_exact_surprisal_converges_to_the_gaussian_log_density():
    errors = {steps: relative_error(steps) for steps in (25, 50, 100)}
    # Euler and the left Riemann sum are first order: the error halves as the steps double.
    assert errors[25] > errors[50] > errors[100]
    assert 1.7 < errors[50] / errors[100] < 2.3
    assert errors[100] < 0.025  # measured 0.0225 (max over 16 samples) at 100 steps
    assert relative_error(400) < 0.006


def test_exact_surprisal_converges_for_a_mixture_too():
    model = mixture_backbone(steps=400)
    cache = model.reset("t")
    cand, s = exact_surprisal(
        model, cache, noise(8, model.spec.latent_shape, 2), noise(8, model.spec.action_shape, 3)
    )
    closed = -model.log_prob(cache, cand.video)
    assert ((s.total - closed).abs() / closed.abs()).max() < 0.02


def test_base_term_is_the_standard_normal_surprisal():
    x = torch.tensor([[1.0, 2.0], [0.0, 0.0]], dtype=torch.float64)
    expected = torch.tensor(
        [0.5 * 5 + math.log(2 * math.pi), math.log(2 * math.pi)], dtype=torch.float64
    )
    assert torch.allclose(base_surprisal(x), expected)


def test_exact_divergence_matches_a_known_jacobian():
    a = torch.tensor([[2.0, 1.0, 0.0], [0.5, -1.0, 3.0], [0.0, 0.0, 4.0]])
    x = torch.randn(5, 3, requires_grad=True)
    v = x @ a.T + x.pow(2)  # J = A + 2 diag(x): trace = 5 + 2 sum(x)
    expected = 5.0 + 2.0 * x.detach().sum(1)
    assert torch.allclose(exact_divergence(v, x)[0], expected.double(), atol=1e-5)


@pytest.mark.parametrize("kind", ["rademacher", "gaussian"])
def test_hutchinson_is_unbiased_for_a_fixed_matrix(kind):
    a = torch.randn(6, 6, generator=torch.Generator().manual_seed(0))
    x = torch.randn(1, 6, requires_grad=True)
    v = x @ a.T
    cfg = SurprisalConfig(probes=20000, probe=kind)
    probes = draw_probes(1, (6,), cfg, torch.Generator().manual_seed(1))
    est = hutchinson_divergence(v, x, probes)[:, 0]
    se = est.std() / math.sqrt(est.numel())
    assert abs(float(est.mean()) - float(torch.trace(a))) < 4 * float(se)


@pytest.mark.parametrize("kind", ["rademacher", "gaussian"])
def test_hutchinson_agrees_with_the_exact_trace_within_its_standard_error(mixture, kind):
    cache = mixture.reset("t")
    vn, an = noise(8, mixture.spec.latent_shape, 4), noise(8, mixture.spec.action_shape, 5)
    cand, exact = exact_surprisal(mixture, cache, vn, an)
    cfg = SurprisalConfig(mode="replay", probes=16, probe=kind)
    probes = draw_probes(
        8, mixture.spec.latent_shape, cfg, torch.Generator().manual_seed(6), torch.float64
    )
    est = replay_surprisal(
        lambda x, s: mixture.video_velocity(cache, x, s), cand.video_trace, cfg, probes
    )
    z = (est.total - exact.total) / est.stderr
    assert (z.abs() < 4).all(), z
    assert (est.stderr > 0).all()


def probe_spread(model, cache, trace, probes: int, trials: int = 60) -> float:
    """Mean over candidates of the std of the P-probe estimate across independent probe draws."""
    cfg = SurprisalConfig(mode="replay", probes=probes)
    vel = lambda x, s: model.video_velocity(cache, x, s)
    shape = model.spec.latent_shape
    totals = [
        replay_surprisal(
            vel,
            trace,
            cfg,
            draw_probes(
                trace.states.shape[1], shape, cfg, torch.Generator().manual_seed(t), torch.float64
            ),
        ).total
        for t in range(trials)
    ]
    return float(torch.stack(totals).std(0).mean())


def test_more_probes_shrink_the_spread_like_one_over_sqrt_p(mixture):
    cache = mixture.reset("t")
    cand = propose(
        mixture,
        cache,
        noise(4, mixture.spec.latent_shape, 7),
        noise(4, mixture.spec.action_shape, 8),
    )
    s1, s4, s16 = (probe_spread(mixture, cache, cand.video_trace, p) for p in (1, 4, 16))
    assert s1 > s4 > s16
    assert 1.4 < s1 / s4 < 2.8 and 1.4 < s4 / s16 < 2.8  # sqrt(4) = 2


@pytest.mark.parametrize("kind", ["rademacher", "gaussian"])
def test_common_probes_reduce_the_variance_of_score_differences(mixture, kind):
    cache = mixture.reset("t")
    cand = propose(
        mixture,
        cache,
        noise(8, mixture.spec.latent_shape, 9),
        noise(8, mixture.spec.action_shape, 10),
    )
    vel = lambda x, s: mixture.video_velocity(cache, x, s)
    variances = {}
    for common in (True, False):
        cfg = SurprisalConfig(mode="replay", probes=1, probe=kind, common_probes=common)
        diffs = []
        for t in range(150):
            probes = draw_probes(
                8, mixture.spec.latent_shape, cfg, torch.Generator().manual_seed(t), torch.float64
            )
            s = replay_surprisal(vel, cand.video_trace, cfg, probes).total
            diffs.append(s[1:] - s[:-1])
        variances[common] = float(torch.stack(diffs).var(0).mean())
    assert variances[True] < 0.4 * variances[False]  # measured about 1/6 for both kinds


@pytest.mark.parametrize("mode", ["replay", "exact"])
def test_fused_and_replay_agree(mixture, mode):
    cache = mixture.reset("t")
    vn, an = noise(6, mixture.spec.latent_shape, 11), noise(6, mixture.spec.action_shape, 12)
    cfg = SurprisalConfig(mode="fused" if mode == "replay" else "exact", probes=3)
    probes = (
        None
        if mode == "exact"
        else draw_probes(
            6, mixture.spec.latent_shape, cfg, torch.Generator().manual_seed(0), torch.float64
        )
    )
    acc = SurprisalAccumulator(cfg, probes)
    cand = propose(mixture, cache, vn, an, video_hook=acc, video_grad=True)
    fused = acc.result(vn, cand.video_trace.sigmas)
    replay_cfg = SurprisalConfig(mode="replay" if mode == "replay" else "exact", probes=3)
    replayed = replay_surprisal(
        lambda x, s: mixture.video_velocity(cache, x, s), cand.video_trace, replay_cfg, probes
    )
    assert torch.allclose(fused.total, replayed.total, rtol=0, atol=1e-10)
    assert torch.allclose(fused.divergence, replayed.divergence, rtol=0, atol=1e-10)
    # and the fused samples are the ordinary samples: gradients do not change the trajectory
    plain = propose(mixture, cache, vn, an)
    assert torch.allclose(plain.video, cand.video, atol=1e-12)


def test_sign_lower_density_candidate_has_higher_surprisal():
    model = isotropic(100)
    cache = model.reset("t")
    near = torch.zeros(1, *model.spec.latent_shape, dtype=torch.float64)  # lands on the mode mu
    far = torch.full((1, *model.spec.latent_shape), 2.5, dtype=torch.float64)  # lands 2.5 s away
    vn = torch.cat([near, far])
    cand, s = exact_surprisal(model, cache, vn, noise(2, model.spec.action_shape, 0))
    log_p = model.log_prob(cache, cand.video)
    assert log_p[0] > log_p[1]  # the far candidate is in the lower-density region
    assert s.total[1] > s.total[0]
    # the divergence part is the log-volume change of the affine map x_data = mu + s eps, the
    # same for both candidates: sum_r div u dtau -> D log s (negative: the flow contracts)
    integral = s.total - s.base
    assert torch.allclose(integral[0], integral[1])
    assert abs(float(integral[0]) - 4 * math.log(0.5)) < 0.02 * abs(4 * math.log(0.5))


def test_replay_needs_states_and_hutchinson_needs_probes(mixture):
    cache = mixture.reset("t")
    cand = propose(
        mixture,
        cache,
        noise(2, mixture.spec.latent_shape, 0),
        noise(2, mixture.spec.action_shape, 1),
        keep_video_states=False,
    )
    with pytest.raises(ValueError, match="states"):
        replay_surprisal(lambda x, s: x, cand.video_trace, SurprisalConfig(mode="replay"), None)
    with pytest.raises(ValueError, match="probes"):
        SurprisalAccumulator(SurprisalConfig(mode="fused"), None)
    with pytest.raises(ValueError, match="probes"):
        SurprisalConfig(probes=0)
