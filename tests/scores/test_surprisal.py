"""Video flow surprisal against closed forms (the Gaussian and Gaussian-mixture flows)."""

import argparse
import dataclasses
import math

import pytest
import torch

from tests.conftest import mixture_backbone, noise
from wcd.config import add_config_args, config_from_args
from wcd.flow import FlowSchedule, sample
from wcd.planner import Planner, PlannerConfig
from wcd.scores import (
    SurprisalAccumulator,
    SurprisalConfig,
    base_surprisal,
    draw_probes,
    exact_divergence,
    hutchinson_divergence,
    replay_surprisal,
)
from wcd.testing import GaussianFlowWAM, LinearWorld
from wcd.wam import Observation, propose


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


@pytest.mark.integration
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


@pytest.mark.integration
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


@pytest.mark.integration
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


# -- the cheaper estimators: jvp, finite-difference, probed steps -------------------------------


def estimated(model, cache, vn, an, cfg, probes):
    """Candidates and surprisal with the accumulator evaluating the video velocity (the planner's
    path)."""
    acc = SurprisalAccumulator(cfg, probes, model.spec.video_schedule.steps)
    cand = propose(model, cache, vn, an, video_evaluate=acc.evaluate)
    return cand, acc.result(vn, cand.video_trace.sigmas)


def probes_for(model, cfg, n, seed):
    return draw_probes(
        n, model.spec.latent_shape, cfg, torch.Generator().manual_seed(seed), torch.float64
    )


def test_the_default_through_the_evaluator_is_bitwise_the_hooked_fused_estimate(mixture):
    cache = mixture.reset("t")
    vn, an = noise(6, mixture.spec.latent_shape, 20), noise(6, mixture.spec.action_shape, 21)
    cfg = SurprisalConfig()
    probes = probes_for(mixture, cfg, 6, 22)
    acc = SurprisalAccumulator(cfg, probes)
    hooked = propose(mixture, cache, vn, an, video_hook=acc, video_grad=True)
    cand, s = estimated(mixture, cache, vn, an, cfg, probes)
    assert torch.equal(s.divergence, acc.result(vn, hooked.video_trace.sigmas).divergence)
    assert torch.equal(cand.video, hooked.video) and torch.equal(cand.actions, hooked.actions)


@pytest.mark.parametrize("mode", ["fused", "jvp", "finite-difference"])
def test_rademacher_estimators_are_exact_on_the_isotropic_gaussian(mode):
    # v is affine in x with Jacobian a(sigma) I: eps^T J eps = a D for every +-1 probe, and a
    # finite difference of an affine map has no truncation error
    model = isotropic(50)
    cache = model.reset("t")
    vn, an = noise(8, model.spec.latent_shape, 23), noise(8, model.spec.action_shape, 24)
    _, exact = exact_surprisal(model, cache, vn, an)
    cfg = SurprisalConfig(mode=mode, probes=2)
    _, s = estimated(model, cache, vn, an, cfg, probes_for(model, cfg, 8, 25))
    assert torch.allclose(s.total, exact.total, rtol=1e-9, atol=0)
    assert torch.allclose(s.per_probe, exact.total.expand_as(s.per_probe), rtol=1e-9, atol=0)


@pytest.mark.parametrize("mode", ["jvp", "finite-difference"])
@pytest.mark.parametrize("kind", ["rademacher", "gaussian"])
def test_new_estimators_agree_with_the_exact_trace_on_the_mixture(mixture, mode, kind):
    cache = mixture.reset("t")
    vn, an = noise(8, mixture.spec.latent_shape, 26), noise(8, mixture.spec.action_shape, 27)
    cand_exact, exact = exact_surprisal(mixture, cache, vn, an)
    cfg = SurprisalConfig(mode=mode, probes=16, probe=kind)
    cand, s = estimated(mixture, cache, vn, an, cfg, probes_for(mixture, cfg, 8, 28))
    z = (s.total - exact.total) / s.stderr
    assert (z.abs() < 4).all(), z
    # the trajectory is the ordinary one: the estimator only reads the velocity
    assert torch.allclose(cand.video, cand_exact.video, atol=1e-12)


@pytest.mark.parametrize("kind", ["rademacher", "gaussian"])
def test_jvp_equals_fused_with_the_same_probes(mixture, kind):
    cache = mixture.reset("t")
    vn, an = noise(6, mixture.spec.latent_shape, 29), noise(6, mixture.spec.action_shape, 30)
    probes = probes_for(mixture, SurprisalConfig(probes=3, probe=kind), 6, 31)
    _, fused = estimated(mixture, cache, vn, an, SurprisalConfig(probes=3, probe=kind), probes)
    cand, jvp = estimated(
        mixture, cache, vn, an, SurprisalConfig(mode="jvp", probes=3, probe=kind), probes
    )
    assert torch.allclose(jvp.divergence, fused.divergence, rtol=1e-12, atol=1e-10)
    assert torch.allclose(jvp.total, fused.total, rtol=0, atol=1e-10)
    assert torch.allclose(cand.video, propose(mixture, cache, vn, an).video, atol=1e-12)


def test_finite_difference_converges_to_fused_at_first_order(mixture):
    cache = mixture.reset("t")
    vn, an = noise(6, mixture.spec.latent_shape, 32), noise(6, mixture.spec.action_shape, 33)
    cfg = SurprisalConfig(probes=3, probe="gaussian")
    probes = probes_for(mixture, cfg, 6, 34)
    _, fused = estimated(mixture, cache, vn, an, cfg, probes)
    errors = {}
    for h in (1e-1, 1e-2, 1e-3, 1e-4):
        fd_cfg = SurprisalConfig(
            mode="finite-difference", probes=3, probe="gaussian", difference_step=h
        )
        _, fd = estimated(mixture, cache, vn, an, fd_cfg, probes)
        errors[h] = float((fd.divergence - fused.divergence).abs().max())
    assert errors[1e-1] > errors[1e-2] > errors[1e-3] > errors[1e-4]
    for h in (1e-2, 1e-3, 1e-4):  # the error shrinks like h: a tenth per decade
        assert 5 < errors[h * 10] / errors[h] < 20, errors
    assert errors[1e-4] < 1e-3 * float(fused.divergence.abs().max())


def linear_field(a: float, b: float, seed: int = 0):
    """v(x, sigma) = (a + b sigma) M x on D = 6, with div v = (a + b sigma) tr M: linear in sigma."""
    m = torch.randn(6, 6, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return (lambda x, s: (a + b * s) * (x @ m.T)), m


def integrate(velocity, cfg, probes, steps=10, shift=3.0, n=4, counter=None):
    schedule = FlowSchedule(steps, shift)
    x0 = noise(n, (6,), 35)
    acc = SurprisalAccumulator(cfg, probes, steps)

    def counted(x, s):
        if counter is not None:
            counter.append(x.requires_grad)
        return velocity(x, s)

    _, trace = sample(counted, x0, schedule, evaluate=acc.evaluate)
    return acc, acc.result(x0, trace.sigmas)


@pytest.mark.parametrize(
    "steps_cfg",
    [{"probe_every": 3}, {"probe_steps": (0, 4, -1)}, {"probe_steps": (9, 0)}],
)
def test_probed_steps_are_exact_when_the_divergence_is_linear_in_sigma(steps_cfg):
    velocity, _ = linear_field(0.3, -0.8)
    _, full = integrate(velocity, SurprisalConfig(mode="exact"), None)
    calls: list[bool] = []
    acc, part = integrate(velocity, SurprisalConfig(mode="exact", **steps_cfg), None, counter=calls)
    assert torch.allclose(part.total, full.total, rtol=0, atol=1e-10)
    assert torch.allclose(part.divergence, full.divergence, rtol=0, atol=1e-10)
    # gradients were taken at the probed steps only
    assert acc.steps_seen == list(acc.probed) and acc.steps_seen[0] == 0
    assert sum(calls) == len(acc.probed) and len(calls) == 10


def test_probed_steps_hold_the_end_values_so_a_constant_divergence_needs_one_step():
    velocity, _ = linear_field(0.7, 0.0)
    _, full = integrate(velocity, SurprisalConfig(mode="exact"), None)
    for steps in ((-1,), (2,), (-3, -2, -1)):
        _, part = integrate(velocity, SurprisalConfig(mode="exact", probe_steps=steps), None)
        assert torch.allclose(part.total, full.total, rtol=0, atol=1e-10)
    # ...but not a divergence that varies in sigma outside the probed range
    velocity, _ = linear_field(0.3, -0.8)
    _, full = integrate(velocity, SurprisalConfig(mode="exact"), None)
    _, last = integrate(velocity, SurprisalConfig(mode="exact", probe_steps=(-1,)), None)
    assert not torch.allclose(last.total, full.total, atol=1e-3)


@pytest.mark.parametrize("mode", ["fused", "jvp", "finite-difference"])
def test_probed_steps_reweighting_is_unbiased_for_a_linear_field(mode):
    velocity, _ = linear_field(0.3, -0.8, seed=1)
    _, full = integrate(velocity, SurprisalConfig(mode="exact"), None)
    cfg = SurprisalConfig(mode=mode, probes=4000, probe="gaussian", probe_every=4)
    probes = draw_probes(4, (6,), cfg, torch.Generator().manual_seed(36), torch.float64)
    acc, s = integrate(velocity, cfg, probes)
    assert acc.probed == (1, 5, 9)  # counted back from the last step; step 0 is extrapolated
    # steps 1..9 are linearly interpolated exactly; step 0 holds step 1's value, so compare with
    # the full sum of that same quadrature, which the exact mode gives with the same steps
    _, same_quadrature = integrate(velocity, SurprisalConfig(mode="exact", probe_every=4), None)
    z = (s.total - same_quadrature.total) / s.stderr
    assert (z.abs() < 4).all(), z
    cfg_ends = dataclasses.replace(cfg, probe_every=1, probe_steps=(0, 5, 9))
    _, ends = integrate(velocity, cfg_ends, probes)
    z = (ends.total - full.total) / ends.stderr
    assert (z.abs() < 4).all(), z


@pytest.mark.parametrize("mode", ["replay", "fused"])
def test_replay_and_fused_probe_the_same_steps(mixture, mode):
    cache = mixture.reset("t")
    vn, an = noise(4, mixture.spec.latent_shape, 37), noise(4, mixture.spec.action_shape, 38)
    cfg = SurprisalConfig(mode=mode, probes=2, probe_steps=(1, -2))
    probes = probes_for(mixture, cfg, 4, 39)
    _, fused = estimated(mixture, cache, vn, an, dataclasses.replace(cfg, mode="fused"), probes)
    cand = propose(mixture, cache, vn, an)
    replayed = replay_surprisal(
        lambda x, s: mixture.video_velocity(cache, x, s), cand.video_trace, cfg, probes
    )
    assert torch.allclose(fused.total, replayed.total, rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mode": "hutchinson"}, "mode must be one of"),
        ({"probe": "sobol"}, "probe must be one of"),
        ({"difference_step": 0.0}, "difference_step"),
        ({"difference_step": float("nan")}, "difference_step"),
        ({"probe_every": 0}, "probe_every"),
        ({"probe_every": 2, "probe_steps": (1,)}, "not both"),
        ({"probe_steps": (1, 1)}, "repeats"),
    ],
)
def test_bad_estimator_configs_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SurprisalConfig(**kwargs)


def test_probed_steps_are_checked_against_the_schedule(mixture):
    assert SurprisalConfig(probe_every=3).probed_steps(10) == (0, 3, 6, 9)
    assert SurprisalConfig(probe_every=4).probed_steps(10) == (1, 5, 9)
    assert SurprisalConfig(probe_steps=(-1, 0, 4)).probed_steps(10) == (0, 4, 9)
    for steps in ((10,), (-11,), (9, -1)):
        with pytest.raises(ValueError, match="distinct steps"):
            SurprisalConfig(probe_steps=steps).probed_steps(10)
    probes = probes_for(mixture, SurprisalConfig(), 2, 0)
    with pytest.raises(ValueError, match="number of steps"):
        SurprisalAccumulator(SurprisalConfig(probe_every=2), probes)
    with pytest.raises(ValueError, match="evaluates the velocity itself"):
        acc = SurprisalAccumulator(SurprisalConfig(mode="jvp"), probes)
        cache = mixture.reset("t")
        propose(
            mixture,
            cache,
            noise(2, mixture.spec.latent_shape, 0),
            noise(2, mixture.spec.action_shape, 1),
            video_hook=acc,
            video_grad=True,
        )
    acc = SurprisalAccumulator(SurprisalConfig(probe_steps=(0, 1)), probes, 50)
    with pytest.raises(ValueError, match="collected"):
        acc.result(torch.zeros(2, 8), FlowSchedule(50).sigmas())


@pytest.mark.parametrize(
    "surprisal",
    [
        SurprisalConfig(mode="jvp"),
        SurprisalConfig(mode="finite-difference"),
        SurprisalConfig(probe_steps=(-3, -2, -1)),
        SurprisalConfig(mode="replay", probe_every=2),
    ],
)
def test_the_planner_computes_every_estimator_with_its_own_probe_stream(mixture, surprisal):
    frames = LinearWorld(mixture, seed=0).initial_frames()
    records = {}
    for cfg in (SurprisalConfig(), surprisal):
        planner = Planner(
            mixture, PlannerConfig(n_candidates=4, selector="surprisal", surprisal=cfg)
        )
        planner.reset("t", seed=3)
        records[cfg] = planner.act(Observation(frames=frames)).record
    got = torch.tensor(records[surprisal].scores["surprisal"], dtype=torch.float64)
    default = torch.tensor(records[SurprisalConfig()].scores["surprisal"], dtype=torch.float64)
    if surprisal.mode == "jvp":  # the same probes: fused up to float error
        assert torch.allclose(got, default, rtol=1e-6, atol=0)
    elif surprisal.all_steps:  # and O(h) plus float32 round-off over h (the planner's noise)
        assert torch.allclose(got, default, rtol=1e-3, atol=0)
    else:
        assert torch.isfinite(got).all() and not torch.allclose(got, default, rtol=1e-6)
    assert records[surprisal].timings["surprisal"] > 0


def test_the_cli_reaches_the_new_estimator_options():
    parser = argparse.ArgumentParser()
    add_config_args(parser, PlannerConfig, "planner")
    args = parser.parse_args(
        [
            "--planner.surprisal.mode",
            "finite-difference",
            "--planner.surprisal.difference_step",
            "0.01",
            "--planner.surprisal.probe_steps=-3,-2,-1",
        ]
    )
    cfg = config_from_args(PlannerConfig, args, "planner")
    assert cfg.surprisal == SurprisalConfig(
        mode="finite-difference", difference_step=0.01, probe_steps=(-3, -2, -1)
    )
    args = parser.parse_args(["--planner.surprisal.probe_every", "2"])
    assert config_from_args(PlannerConfig, args, "planner").surprisal.probe_every == 2
