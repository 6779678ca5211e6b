"""Video flow surprisal: -log p of an imagined future under the WAM's own video flow.

In the oriented coordinate tau = 1 - sigma (u = -v) the log-density along a trajectory obeys
d/dtau log p_tau(x_tau) = -div u, so the surprisal of the sample x_R reached from noise x_0 is

    s_v = -log p_base(x_0) + sum_r div u(x_r) dtau_r
        = 0.5 |x_0|^2 + (D / 2) log(2 pi) - sum_r div v(x_r, sigma_r) (sigma_r - sigma_{r+1}).

Lower is better: a lower-density future has a higher surprisal. The divergence is estimated with
Hutchinson's trick, div v ~ eps^T (dv/dx) eps, one vector-Jacobian product per probe, with the
same probes for every candidate of a step (common random numbers make score *differences* less
noisy), or computed exactly for small D.

Three ways to get it:
- ``replay``: after sampling, re-evaluate the velocity with gradients on the saved trace
  (the paper's procedure: one extra forward + backward per solver step).
- ``fused``: take the vector-Jacobian products during sampling, on the velocity evaluations the
  sampler makes anyway (no replay, no stored states).
- ``exact``: the full Jacobian trace, D backward passes per step (tests, tiny latents).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from wcd.flow import FlowTrace, VelocityFn

SurprisalMode = Literal["replay", "fused", "exact"]
ProbeKind = Literal["rademacher", "gaussian"]


@dataclass(frozen=True)
class SurprisalConfig:
    """How video flow surprisal is computed."""

    mode: SurprisalMode = "fused"
    """replay (re-evaluate the velocity on the saved trace, as in the paper), fused (during
    sampling, same numbers without the replay) or exact (full trace; small latents only)."""
    probes: int = 1
    """Hutchinson probes P per solver step."""
    probe: ProbeKind = "rademacher"
    """Probe distribution: rademacher (+-1, lower variance) or gaussian."""
    common_probes: bool = True
    """Use the same probes for all candidates of a step (common random numbers)."""

    def __post_init__(self) -> None:
        if self.probes < 1:
            raise ValueError(f"SurprisalConfig.probes must be >= 1, got {self.probes}")


@dataclass
class Surprisal:
    """Surprisal of N candidates, with the pieces it is made of."""

    total: Tensor
    """[N] s_v, averaged over probes."""
    base: Tensor
    """[N] -log p_base(x_0) = 0.5 |x_0|^2 + (D / 2) log(2 pi)."""
    divergence: Tensor
    """[R, P, N] estimates of div v(x_r, sigma_r) per step and probe (P = 1 for exact)."""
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


class SurprisalAccumulator:
    """Collects divergence estimates step by step (fused mode, or a replay loop).

    Use as the `hook` of `wcd.flow.sample(..., grad=True)`.
    """

    def __init__(self, config: SurprisalConfig, probes: Tensor | None) -> None:
        if config.mode != "exact" and probes is None:
            raise ValueError("Hutchinson surprisal needs probes")
        self.config = config
        self.probes = probes
        self.divergences: list[Tensor] = []
        self.seconds = 0.0
        """Time spent computing divergences (the cost fused mode adds to sampling)."""

    def __call__(self, r: int, x: Tensor, sigma: float, v: Tensor) -> None:
        t0 = time.perf_counter()
        if self.config.mode == "exact":
            self.divergences.append(exact_divergence(v, x))
        else:
            assert self.probes is not None
            self.divergences.append(hutchinson_divergence(v, x, self.probes))
        self.seconds += time.perf_counter() - t0

    def result(self, x0: Tensor, sigmas: Tensor) -> Surprisal:
        """Combine the collected divergences with the base term of the initial noise x0."""
        div = torch.stack(self.divergences)  # [R, P, N]
        if div.shape[0] != sigmas.numel() - 1:
            raise ValueError(
                f"collected {div.shape[0]} steps for a {sigmas.numel() - 1}-step schedule"
            )
        dsigma = (sigmas[:-1] - sigmas[1:]).to(torch.float64)  # [R], positive
        integral = -(div * dsigma[:, None, None]).sum(0)  # [P, N]
        base = base_surprisal(x0)
        per_probe = base + integral
        return Surprisal(total=per_probe.mean(0), base=base, divergence=div, per_probe=per_probe)


def replay_surprisal(
    velocity: VelocityFn, trace: FlowTrace, config: SurprisalConfig, probes: Tensor | None
) -> Surprisal:
    """Surprisal by re-evaluating the velocity with gradients at the saved states x_r."""
    if trace.states is None:
        raise ValueError("replayed surprisal needs the trace states; sample with keep_states=True")
    acc = SurprisalAccumulator(config, probes)
    sigmas = trace.sigmas
    for r in range(trace.steps):
        with torch.enable_grad():
            x = trace.states[r].detach().requires_grad_(True)
            v = velocity(x, float(sigmas[r]))
            acc(r, x, float(sigmas[r]), v)
    return acc.result(trace.states[0], sigmas)
