"""Video flow surprisal: -log p of an imagined future under the WAM's own video flow.

In the oriented coordinate tau = 1 - sigma (u = -v) the log-density along a trajectory obeys
d/dtau log p_tau(x_tau) = -div u, so the surprisal of the sample x_R reached from noise x_0 is

    s_v = -log p_base(x_0) + sum_r div u(x_r) dtau_r
        = 0.5 |x_0|^2 + (D / 2) log(2 pi) - sum_r div v(x_r, sigma_r) (sigma_r - sigma_{r+1}).

Lower is better: a lower-density future has a higher surprisal. The divergence is estimated with
Hutchinson's trick, div v ~ eps^T (dv/dx) eps, with the same probes for every candidate of a
step (common random numbers make score *differences* less noisy), or computed exactly for small D.

Ways to get it (`SurprisalConfig.mode`):
- ``replay``: after sampling, re-evaluate the velocity with gradients on the saved trace
  (the paper's procedure: one extra forward + backward per solver step).
- ``fused``: take the vector-Jacobian products during sampling, on the velocity evaluations the
  sampler makes anyway (no replay, no stored states).
- ``jvp``: forward-mode Jacobian-vector products during sampling; the product returns the
  velocity the sampler needs together with (dv/dx) eps, so it replaces the step's evaluation.
- ``finite-difference``: the velocity evaluated on [x; x + h eps] in one widened batch during
  sampling, div v ~ eps . (v(x + h eps) - v(x)) / h (no autograd at all; biased by O(h)).
- ``exact``: the full Jacobian trace, D backward passes per step (tests, tiny latents).

Any mode can estimate the divergence at a subset of the solver steps only
(`SurprisalConfig.probe_every`, `probe_steps`); the others are interpolated linearly in sigma.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import Tensor

from wcd.flow import FlowTrace, VelocityFn

SurprisalMode = Literal["replay", "fused", "jvp", "finite-difference", "exact"]
ProbeKind = Literal["rademacher", "gaussian"]


@dataclass(frozen=True)
class SurprisalConfig:
    """How video flow surprisal is computed."""

    mode: SurprisalMode = "fused"
    """replay (re-evaluate the velocity on the saved trace, as in the paper), fused (VJPs during
    sampling, same numbers without the replay), jvp (forward-mode products during sampling, same
    numbers as fused up to float error), finite-difference (the velocity on [x; x + h eps] in one
    batch during sampling; no autograd) or exact (full trace; small latents only)."""
    probes: int = 1
    """Hutchinson probes P per solver step."""
    probe: ProbeKind = "rademacher"
    """Probe distribution: rademacher (+-1, lower variance) or gaussian."""
    common_probes: bool = True
    """Use the same probes for all candidates of a step (common random numbers)."""
    difference_step: float = 1e-3
    """h of the finite-difference mode: the velocity is also evaluated at x + h eps (each
    coordinate moved by +-h for Rademacher probes). Smaller h has less bias and more float
    round-off."""
    probe_every: int = 1
    """Estimate the divergence at every k-th solver step only, counted back from the last one
    (r = R - 1, R - 1 - k, ...: the step nearest the data, which weighs most, is always probed);
    the other steps are interpolated. 1 probes every step."""
    probe_steps: tuple[int, ...] = ()
    """The solver steps to probe instead, by index r (0 is the noise end; negative counts from
    the data end, -1 the last step); empty: as probe_every says. Unprobed steps get the
    divergence interpolated linearly in sigma between their probed neighbours (held constant
    before the first and after the last probed step). On the command line:
    --planner.surprisal.probe_steps=-3,-2,-1 (with '=', as the value starts with '-')."""

    def __post_init__(self) -> None:
        if self.mode not in get_args(SurprisalMode):
            raise ValueError(
                f"SurprisalConfig.mode must be one of {get_args(SurprisalMode)}, got {self.mode!r}"
            )
        if self.probe not in get_args(ProbeKind):
            raise ValueError(
                f"SurprisalConfig.probe must be one of {get_args(ProbeKind)}, got {self.probe!r}"
            )
        if self.probes < 1:
            raise ValueError(f"SurprisalConfig.probes must be >= 1, got {self.probes}")
        if not (self.difference_step > 0 and math.isfinite(self.difference_step)):
            raise ValueError(
                f"SurprisalConfig.difference_step must be > 0, got {self.difference_step}"
            )
        if self.probe_every < 1:
            raise ValueError(f"SurprisalConfig.probe_every must be >= 1, got {self.probe_every}")
        if self.probe_steps and self.probe_every != 1:
            raise ValueError("SurprisalConfig: give probe_steps or probe_every, not both")
        if len(set(self.probe_steps)) != len(self.probe_steps):
            raise ValueError(f"SurprisalConfig.probe_steps repeats a step: {self.probe_steps}")

    @property
    def all_steps(self) -> bool:
        """Whether every solver step is probed (no interpolation)."""
        return self.probe_every == 1 and not self.probe_steps

    def probed_steps(self, steps: int) -> tuple[int, ...]:
        """The probed solver steps of an R-step schedule, ascending, in 0 .. R - 1."""
        if self.probe_steps:
            resolved = sorted(r + steps if r < 0 else r for r in self.probe_steps)
            bad = [r for r in resolved if not 0 <= r < steps]
            if bad or len(set(resolved)) != len(resolved):
                raise ValueError(
                    f"SurprisalConfig.probe_steps {self.probe_steps} do not name distinct steps "
                    f"of a {steps}-step schedule"
                )
            return tuple(resolved)
        return tuple(range((steps - 1) % self.probe_every, steps, self.probe_every))


@dataclass
class Surprisal:
    """Surprisal of N candidates, with the pieces it is made of."""

    total: Tensor
    """[N] s_v, averaged over probes."""
    base: Tensor
    """[N] -log p_base(x_0) = 0.5 |x_0|^2 + (D / 2) log(2 pi)."""
    divergence: Tensor
    """[R, P, N] estimates of div v(x_r, sigma_r) per step and probe (P = 1 for exact);
    interpolated at the steps that were not probed."""
    per_probe: Tensor
    """[P, N] s_v computed with each probe alone."""

    @property
    def stderr(self) -> Tensor:
        """[N] standard error of `total` over probes (NaN for a single stochastic probe)."""
        p = self.per_probe.shape[0]
        if p == 1:
            return torch.full_like(self.total, float("nan"))
        return self.per_probe.std(0, unbiased=True) / math.sqrt(p)


def base_surprisal(x0: Tensor) -> Tensor:
    """-log N(x0; 0, I) per candidate: [N, *D] -> [N]."""
    flat = x0.detach().flatten(1).to(torch.float64)
    d = flat.shape[1]
    return 0.5 * flat.pow(2).sum(1) + 0.5 * d * math.log(2 * math.pi)


def draw_probes(
    n: int,
    shape: tuple[int, ...],
    config: SurprisalConfig,
    generator: torch.Generator,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """[P, N, *shape] probes; with common probes every candidate gets the same P vectors."""
    count = 1 if config.common_probes else n
    size = (config.probes, count, *shape)
    if config.probe == "rademacher":
        eps = torch.randint(0, 2, size, generator=generator).to(dtype) * 2 - 1
    else:
        eps = torch.randn(size, generator=generator, dtype=dtype)
    return eps.expand(config.probes, n, *shape) if config.common_probes else eps


def hutchinson_divergence(v: Tensor, x: Tensor, probes: Tensor) -> Tensor:
    """eps^T (dv/dx) eps per probe and candidate: v, x [N, *D], probes [P, N, *D] -> [P, N].

    One vector-Jacobian product per probe. Valid per candidate because candidates do not
    interact (the protocol's contract): the gradient of sum_n eps_n . v_n is eps_n^T J_n.
    """
    out = []
    for p in range(probes.shape[0]):
        eps = probes[p].to(v.dtype)
        (vjp,) = torch.autograd.grad(v, x, eps, retain_graph=True)
        out.append((vjp * eps).flatten(1).sum(1).to(torch.float64))
    return torch.stack(out)


def jvp_divergence(
    velocity: VelocityFn, x: Tensor, sigma: float, probes: Tensor
) -> tuple[Tensor, Tensor]:
    """eps^T (dv/dx) eps by forward mode: x [N, *D], probes [P, N, *D] -> (v [N, *D], [P, N]).

    One Jacobian-vector product on the batch of P copies of x, probe p the tangent of copy p
    (copies do not interact, as candidates do not); its primal is v(x, sigma), so the sampler
    needs no separate evaluation. With the same probes it equals `hutchinson_divergence` up to
    float error (eps^T J eps read from either side). For P > 1 the v returned comes from the
    widened batch, like `finite_difference_divergence`'s.
    """
    p, n = probes.shape[0], x.shape[0]
    eps = probes.to(x.dtype)
    wide = x.detach().unsqueeze(0).expand(p, *x.shape).flatten(0, 1)
    out = torch.func.jvp(lambda z: velocity(z, sigma), (wide,), (eps.reshape(p * n, *x.shape[1:]),))
    primal, tangent = out[0], out[1]
    div = (tangent.detach().view(p, n, *x.shape[1:]) * eps).flatten(2).sum(2)
    return primal.detach()[:n], div.to(torch.float64)


def finite_difference_divergence(
    velocity: VelocityFn, x: Tensor, sigma: float, probes: Tensor, step: float
) -> tuple[Tensor, Tensor]:
    """eps . (v(x + h eps) - v(x)) / h: x [N, *D], probes [P, N, *D] -> (v [N, *D], [P, N]).

    The velocity is evaluated once, on the widened batch [x; x + h eps_1; ...; x + h eps_P] of
    (1 + P) N rows (candidates and their shifted copies do not interact, so rows stay
    independent); the first N rows are v(x). Converges to eps^T (dv/dx) eps as h -> 0, with a
    bias of O(h) from the curvature of v and round-off of O(ulp(v) / h). The returned v comes
    from a wider batch than the sampler's own call would use, so on backbones whose kernels
    depend on the batch size it can differ from it in the last bits.
    """
    p, n = probes.shape[0], x.shape[0]
    x = x.detach()
    eps = probes.to(x.dtype)
    wide = torch.cat([x.unsqueeze(0), x.unsqueeze(0) + step * eps]).flatten(0, 1)
    with torch.no_grad():
        out = velocity(wide, sigma).view(1 + p, n, *x.shape[1:])
    v = out[0]
    # the difference is taken in the velocity's dtype, where it is exact for nearby values
    diff = (out[1:] - v).to(torch.float64) * eps.to(torch.float64)
    return v, diff.flatten(2).sum(2) / step


def exact_divergence(v: Tensor, x: Tensor) -> Tensor:
    """The exact trace of dv/dx per candidate, one backward pass per dimension: -> [1, N]."""
    n, d = x.shape[0], x[0].numel()
    total = torch.zeros(n, dtype=torch.float64)
    for i in range(d):
        basis = torch.zeros(n, d, dtype=v.dtype)
        basis[:, i] = 1.0
        (vjp,) = torch.autograd.grad(v, x, basis.view_as(v), retain_graph=True)
        total += vjp.reshape(n, d)[:, i].to(torch.float64)
    return total.unsqueeze(0)


def interpolate_steps(div: Tensor, probed: tuple[int, ...], sigmas: Tensor) -> Tensor:
    """Fill in the unprobed steps: div [S, P, N] at the probed steps -> [R, P, N].

    Linear in sigma between neighbouring probed steps, constant before the first and after the
    last one. The integral sum_r div_r dsigma_r of the result is then a fixed linear combination
    of the probed estimates, so it stays unbiased wherever the interpolation is exact: a
    divergence constant along the path, or linear in sigma between the first and last probed
    steps.
    """
    steps = sigmas.numel() - 1
    if len(probed) == steps:
        return div
    out = torch.empty((steps, *div.shape[1:]), dtype=div.dtype)
    for r in range(steps):
        right = bisect.bisect_left(probed, r)  # the first probed step >= r
        if right < len(probed) and probed[right] == r:
            out[r] = div[right]
        elif right == 0:
            out[r] = div[0]
        elif right == len(probed):
            out[r] = div[-1]
        else:
            s0, s1 = float(sigmas[probed[right - 1]]), float(sigmas[probed[right]])
            w = (float(sigmas[r]) - s0) / (s1 - s0)
            out[r] = (1.0 - w) * div[right - 1] + w * div[right]
    return out


class SurprisalAccumulator:
    """Collects divergence estimates step by step (fused modes, or a replay loop).

    Use its `evaluate` as the `evaluate` of `wcd.flow.sample` (every mode), or the accumulator
    itself as the `hook` of `wcd.flow.sample(..., grad=True)` (fused and exact only: jvp and
    finite-difference evaluate the velocity themselves).

    Args:
        config: the estimator.
        probes: [P, N, *D] Hutchinson probes (None for exact).
        steps: R, the solver steps of the schedule; needed when the config probes a subset.
    """

    def __init__(
        self, config: SurprisalConfig, probes: Tensor | None, steps: int | None = None
    ) -> None:
        if config.mode != "exact" and probes is None:
            raise ValueError("Hutchinson surprisal needs probes")
        if steps is None and not config.all_steps:
            raise ValueError("probing a subset of the solver steps needs the number of steps")
        self.config = config
        self.probes = probes
        self.probed: tuple[int, ...] | None = None if steps is None else config.probed_steps(steps)
        """The probed solver steps (None: every step the sampler makes)."""
        self.steps_seen: list[int] = []
        self.divergences: list[Tensor] = []
        self.seconds = 0.0
        """Time spent computing divergences (the cost the fused modes add to sampling). For jvp
        and finite-difference, whose one evaluation gives both the velocity and the divergence,
        it includes the velocity evaluation at the probed steps."""

    def wants(self, r: int) -> bool:
        """Whether solver step r is probed."""
        return self.probed is None or r in self.probed

    def __call__(self, r: int, x: Tensor, sigma: float, v: Tensor) -> None:
        if self.config.mode in ("jvp", "finite-difference"):
            raise ValueError(
                f"surprisal mode {self.config.mode!r} evaluates the velocity itself: pass the "
                "accumulator's evaluate to the sampler, not the accumulator as its hook"
            )
        if not self.wants(r):
            return
        t0 = time.perf_counter()
        if self.config.mode == "exact":
            div = exact_divergence(v, x)
        else:
            assert self.probes is not None
            div = hutchinson_divergence(v, x, self.probes)
        self._record(r, div, t0)

    def evaluate(self, velocity: VelocityFn, r: int, x: Tensor, sigma: float) -> Tensor:
        """v(x_r, sigma_r) [N, *D] for the sampler, estimating the divergence on the way when
        step r is probed (a `wcd.flow.StepEvaluator`)."""
        if not self.wants(r):
            with torch.no_grad():
                return velocity(x, sigma)
        mode = self.config.mode
        if mode in ("jvp", "finite-difference"):
            assert self.probes is not None
            t0 = time.perf_counter()
            if mode == "jvp":
                v, div = jvp_divergence(velocity, x, sigma, self.probes)
            else:
                v, div = finite_difference_divergence(
                    velocity, x, sigma, self.probes, self.config.difference_step
                )
            self._record(r, div, t0)
            return v
        with torch.enable_grad():
            x_in = x.detach().requires_grad_(True)
            v = velocity(x_in, sigma)
            self(r, x_in, sigma, v)
        return v.detach()

    def _record(self, r: int, div: Tensor, t0: float) -> None:
        self.steps_seen.append(r)
        self.divergences.append(div)
        self.seconds += time.perf_counter() - t0

    def result(self, x0: Tensor, sigmas: Tensor) -> Surprisal:
        """Combine the collected divergences with the base term of the initial noise x0."""
        steps = sigmas.numel() - 1
        probed = self.probed if self.probed is not None else tuple(range(steps))
        if tuple(self.steps_seen) != probed:
            raise ValueError(
                f"collected {len(self.divergences)} steps for a {steps}-step schedule "
                f"probed at {len(probed)} steps"
            )
        div = interpolate_steps(torch.stack(self.divergences), probed, sigmas)  # [R, P, N]
        dsigma = (sigmas[:-1] - sigmas[1:]).to(torch.float64)  # [R], positive
        integral = -(div * dsigma[:, None, None]).sum(0)  # [P, N]
        base = base_surprisal(x0)
        per_probe = base + integral
        return Surprisal(total=per_probe.mean(0), base=base, divergence=div, per_probe=per_probe)


def replay_surprisal(
    velocity: VelocityFn, trace: FlowTrace, config: SurprisalConfig, probes: Tensor | None
) -> Surprisal:
    """Surprisal by re-evaluating the velocity at the saved states x_r (the probed ones only)."""
    if trace.states is None:
        raise ValueError("replayed surprisal needs the trace states; sample with keep_states=True")
    acc = SurprisalAccumulator(config, probes, trace.steps)
    sigmas = trace.sigmas
    for r in range(trace.steps):
        if acc.wants(r):
            acc.evaluate(velocity, r, trace.states[r], float(sigmas[r]))
    return acc.result(trace.states[0], sigmas)
