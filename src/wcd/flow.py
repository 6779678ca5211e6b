"""Flow-matching utilities in the native sigma convention (diffusers, LingBot-VA).

Conventions, fixed for the whole project:

- sigma in [0, 1]; sigma = 1 is noise, sigma = 0 is data; x_sigma = (1 - sigma) x_data + sigma eps.
- the network predicts v = eps - x_data = dx/dsigma.
- schedule: sigma_r = linspace(1, 0, R + 1), shifted sigma' = s sigma / (1 + (s - 1) sigma).
- Euler: x_{r+1} = x_r + (sigma_{r+1} - sigma_r) v(x_r, sigma_r), from sigma = 1 down to 0.

The paper's oriented coordinate is tau = 1 - sigma with u = dx/dtau = -v; this module never uses
it, `wcd.scores.surprisal` converts where it matters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

VelocityFn = Callable[[Tensor, float], Tensor]
"""v(x, sigma): x [N, *D] -> v [N, *D]. Candidates must not interact (row n of v depends on
row n of x only), so one vector-Jacobian product yields every candidate's own divergence."""

StepHook = Callable[[int, Tensor, float, Tensor], None]
"""hook(r, x_r, sigma_r, v_r) called at each Euler step, x_r and v_r still attached to autograd
when the sampler was asked for gradients (fused surprisal)."""

StepEvaluator = Callable[[VelocityFn, int, Tensor, float], Tensor]
"""evaluate(velocity, r, x_r, sigma_r) -> v_r [N, *D]: evaluates the velocity at step r in its
own way instead of the sampler (with forward-mode tangents, on a widened batch, with gradients
at some steps only), so that a surprisal estimator rides on the evaluation sampling needs."""


@dataclass(frozen=True)
class FlowSchedule:
    """A shifted linear sigma schedule for an R-step Euler solver."""

    steps: int = 10
    """Number of Euler steps R."""
    shift: float = 1.0
    """Timestep shift s; sigma' = s sigma / (1 + (s - 1) sigma). 1 is no shift."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"FlowSchedule.steps must be >= 1, got {self.steps}")
        if not self.shift > 0:
            raise ValueError(f"FlowSchedule.shift must be > 0, got {self.shift}")

    def sigmas(self) -> Tensor:
        """The R + 1 sigmas from 1 (noise) to 0 (data), float64, strictly decreasing."""
        return shifted_sigmas(self.steps, self.shift)


def shift_sigma(sigma: Tensor, shift: float) -> Tensor:
    """sigma' = s sigma / (1 + (s - 1) sigma); maps [0, 1] onto itself, fixing 0 and 1."""
    return shift * sigma / (1.0 + (shift - 1.0) * sigma)


def shifted_sigmas(steps: int, shift: float = 1.0) -> Tensor:
    """linspace(1, 0, steps + 1) passed through `shift_sigma`: [steps + 1] float64."""
    return shift_sigma(torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64), shift)


def euler_step(v: Tensor, sigma: float, sigma_next: float, x: Tensor) -> Tensor:
    """One Euler step x + (sigma_next - sigma) v, in the diffusers `step(output, t, sample)` order."""
    return x + (sigma_next - sigma) * v


@dataclass
class FlowTrace:
    """What a sampler recorded along one batch of trajectories.

    Index r runs over solver steps; r = 0 is the noise end (sigma = 1).
    """

    sigmas: Tensor
    """[R + 1] float64, the schedule actually used."""
    velocity_norms: Tensor
    """[R, N] root-mean-square of v(x_r, sigma_r) per candidate (a predictor feature)."""
    states: Tensor | None = None
    """[R + 1, N, *D] the states x_r, x_0 the initial noise and x_R the sample; None if not kept."""

    @property
    def steps(self) -> int:
        return int(self.sigmas.numel()) - 1

    def select(self, index: Tensor | list[int]) -> FlowTrace:
        """The trace of a subset of candidates (along N)."""
        index = torch.as_tensor(index, dtype=torch.long)
        return FlowTrace(
            sigmas=self.sigmas,
            velocity_norms=self.velocity_norms[:, index],
            states=None if self.states is None else self.states[:, index],
        )


def rms(v: Tensor) -> Tensor:
    """Root-mean-square over all but the first axis: [N, *D] -> [N]."""
    return v.detach().flatten(1).pow(2).mean(1).sqrt()


def sample(
    velocity: VelocityFn,
    noise: Tensor,
    schedule: FlowSchedule,
    *,
    keep_states: bool = True,
    hook: StepHook | None = None,
    grad: bool = False,
    evaluate: StepEvaluator | None = None,
) -> tuple[Tensor, FlowTrace]:
    """Integrate dx/dsigma = v(x, sigma) from sigma = 1 (noise) to 0 (data) with Euler.

    Args:
        velocity: the velocity field, batched over candidates.
        noise: [N, *D] the initial states x_0 ~ N(0, I).
        schedule: the sigma schedule.
        keep_states: store every x_r in the trace (needed for replayed surprisal and effort).
        hook: called at each step with (r, x_r, sigma_r, v_r) before the update.
        grad: evaluate v with autograd enabled and x_r requiring grad, so that `hook` can take
            vector-Jacobian products (fused surprisal). The returned states are detached.
        evaluate: evaluates v at each step in place of the sampler (`StepEvaluator`); the hook,
            if any, then sees the detached v. Not combined with `grad`.

    Returns:
        x_R [N, *D], the samples, and the trace.
    """
    if noise.ndim < 2:
        raise ValueError(f"noise must be [N, *D] with N >= 1, got shape {tuple(noise.shape)}")
    if not torch.isfinite(noise).all():
        raise ValueError("noise contains non-finite values")
    if evaluate is not None and grad:
        raise ValueError("give the sampler an evaluate or grad=True, not both")
    sigmas = schedule.sigmas()
    x = noise.detach()
    states = [x] if keep_states else None
    norms = []
    for r in range(schedule.steps):
        s, s_next = float(sigmas[r]), float(sigmas[r + 1])
        if evaluate is not None:
            v = evaluate(velocity, r, x, s).detach()
            if hook is not None:
                hook(r, x, s, v)
        elif grad:
            with torch.enable_grad():
                x_in = x.detach().requires_grad_(True)
                v = velocity(x_in, s)
                if hook is not None:
                    hook(r, x_in, s, v)
            v = v.detach()
        else:
            with torch.no_grad():
                v = velocity(x, s)
            if hook is not None:
                hook(r, x, s, v)
        norms.append(rms(v))
        x = euler_step(v, s, s_next, x).detach()
        if states is not None:
            states.append(x)
    trace = FlowTrace(
        sigmas=sigmas,
        velocity_norms=torch.stack(norms),
        states=None if states is None else torch.stack(states),
    )
    return x, trace
