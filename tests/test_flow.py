import pytest
import torch

from wcd.flow import FlowSchedule, euler_step, sample, shift_sigma, shifted_sigmas


def test_shifted_sigmas_follow_the_diffusers_formula():
    sig = shifted_sigmas(4, shift=5.0)
    # linspace(1, 0, 5) = 1, .75, .5, .25, 0 -> s*x / (1 + (s-1)*x)
    expected = torch.tensor([1.0, 3.75 / 4.0, 2.5 / 3.0, 1.25 / 2.0, 0.0], dtype=torch.float64)
    assert torch.allclose(sig, expected)
    assert torch.equal(shifted_sigmas(4, 1.0), torch.linspace(1, 0, 5, dtype=torch.float64))


def test_shift_keeps_endpoints_and_order():
    sig = FlowSchedule(steps=25, shift=5.0).sigmas()
    assert sig[0] == 1.0 and sig[-1] == 0.0
    assert (sig[1:] < sig[:-1]).all()
    # a shift > 1 spends more of the schedule near the noise end
    assert shift_sigma(torch.tensor(0.5), 5.0) > 0.5


@pytest.mark.parametrize("kwargs", [{"steps": 0}, {"shift": 0.0}, {"shift": -1.0}])
def test_bad_schedules_raise(kwargs):
    with pytest.raises(ValueError):
        FlowSchedule(**kwargs)


def test_euler_step_direction():
    # sigma decreases, so x moves against v
    x = torch.zeros(3)
    assert torch.equal(euler_step(torch.ones(3), 1.0, 0.75, x), torch.full((3,), -0.25))


def test_euler_reaches_a_point_mass_exactly_and_records_its_trace():
    # data = delta(x_d): the exact velocity is v = (x - x_d) / sigma, and Euler lands on x_d
    # exactly because each step scales the distance to x_d by sigma_{r+1} / sigma_r.
    x_d = torch.tensor([[0.5, -2.0, 3.0]], dtype=torch.float64)
    noise = torch.randn(4, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    out, trace = sample(lambda x, s: (x - x_d) / s, noise, FlowSchedule(steps=7, shift=3.0))
    assert torch.allclose(out, x_d.expand(4, 3), atol=1e-12)
    assert trace.states.shape == (8, 4, 3)
    assert torch.equal(trace.states[0], noise)
    assert trace.velocity_norms.shape == (7, 4)
    expected_norm0 = ((noise - x_d) / 1.0).pow(2).mean(1).sqrt()
    assert torch.allclose(trace.velocity_norms[0], expected_norm0)


def test_sample_hook_sees_differentiable_inputs_when_grad():
    seen = []

    def hook(r, x, s, v):
        seen.append((r, x.requires_grad, v.grad_fn is not None))

    sample(lambda x, s: 2 * x, torch.ones(2, 3), FlowSchedule(steps=3), hook=hook, grad=True)
    assert seen == [(0, True, True), (1, True, True), (2, True, True)]


@pytest.mark.parametrize("bad", [torch.ones(3), torch.tensor([[float("nan"), 0.0]])])
def test_sample_rejects_bad_noise(bad):
    with pytest.raises(ValueError):
        sample(lambda x, s: x, bad, FlowSchedule(steps=2))


def test_an_evaluator_replaces_the_velocity_call_and_the_hook_sees_its_result():
    calls, seen = [], []

    def evaluate(velocity, r, x, s):
        calls.append(r)
        return velocity(x, s)

    velocity = lambda x, s: x * (1.0 + s)
    noise = torch.randn(3, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    plain, plain_trace = sample(velocity, noise, FlowSchedule(steps=4))
    x, trace = sample(
        velocity,
        noise,
        FlowSchedule(steps=4),
        evaluate=evaluate,
        hook=lambda r, x, s, v: seen.append((r, v.requires_grad)),
    )
    assert calls == [0, 1, 2, 3]
    assert seen == [(0, False), (1, False), (2, False), (3, False)]
    assert torch.equal(x, plain) and torch.equal(trace.states, plain_trace.states)
    assert torch.equal(trace.velocity_norms, plain_trace.velocity_norms)


def test_an_evaluator_and_grad_are_exclusive():
    with pytest.raises(ValueError, match="not both"):
        sample(
            lambda x, s: x,
            torch.ones(2, 3),
            FlowSchedule(steps=2),
            evaluate=lambda velocity, r, x, s: velocity(x, s),
            grad=True,
        )
