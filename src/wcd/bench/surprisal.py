"""`wcd bench surprisal`: how accurate, how noisy and how costly video flow surprisal is.

Measured in one run, on the closed-form backbones of `wcd.testing`:
1. relative error of the exact-trace surprisal against -log p_data of the sampled latent, for
   25 / 50 / 100 / 400 Euler steps (isotropic Gaussian and a two-component mixture);
2. the spread of the Hutchinson estimate for 1 / 4 / 16 probes (std over independent probe
   draws, and the mean standard error the estimator reports for itself);
3. the variance of score *differences* between candidates with common versus independent probes;
4. the cost of a decision step without surprisal, with fused surprisal and with replayed
   surprisal, on the Gaussian backbone and on a backbone whose video velocity is a neural network
   (an MLP over a 2x4x8x8 latent), where the velocity evaluation dominates as in a real WAM.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from wcd.config import add_config_args, config_from_args
from wcd.flow import FlowSchedule
from wcd.planner import Planner, PlannerConfig
from wcd.scores import SurprisalAccumulator, SurprisalConfig, draw_probes, replay_surprisal
from wcd.testing import GaussianFlowWAM, LinearWorld
from wcd.wam import Observation, propose


@dataclass(frozen=True)
class SurprisalArgs:
    """Options of ``wcd bench surprisal``."""

    trials: int = 100
    """Probe draws per spread estimate."""
    repeats: int = 20
    """Timed decision steps per variant."""
    threads: int = 2
    """Torch threads."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_args(parser, SurprisalArgs)


def _noise(n: int, shape: tuple[int, ...], seed: int) -> Tensor:
    return torch.randn(
        (n, *shape), generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )


def _isotropic(steps: int) -> GaussianFlowWAM:
    return GaussianFlowWAM(
        mu=torch.tensor([1.0, -2.0, 0.5, 0.0]), std=0.5, video_schedule=FlowSchedule(steps)
    )


def _mixture(steps: int) -> GaussianFlowWAM:
    d = 8
    mu = torch.stack([torch.linspace(-1, 1, d), -torch.linspace(-1, 1, d)]) * 1.5
    std = torch.stack([torch.linspace(0.2, 0.6, d), torch.linspace(0.6, 0.2, d)])
    return GaussianFlowWAM(mu=mu, std=std, frames=2, video_schedule=FlowSchedule(steps))


def convergence() -> dict[str, dict[int, float]]:
    """Max relative error |s_v - (-log p)| / |log p| over 16 samples, per number of steps."""
    out: dict[str, dict[int, float]] = {}
    for name, build in (("gaussian", _isotropic), ("mixture", _mixture)):
        out[name] = {}
        for steps in (25, 50, 100, 400):
            model = build(steps)
            cache = model.reset("bench")
            vn, an = _noise(16, model.spec.latent_shape, 0), _noise(16, model.spec.action_shape, 1)
            acc = SurprisalAccumulator(SurprisalConfig(mode="exact"), None)
            cand = propose(model, cache, vn, an, video_hook=acc, video_grad=True)
            s = acc.result(vn, cand.video_trace.sigmas).total
            closed = -model.log_prob(cache, cand.video)
            out[name][steps] = float(((s - closed).abs() / closed.abs()).max())
    return out


def probe_spread(trials: int) -> dict[str, dict[int, tuple[float, float, float]]]:
    """(std over probe draws, mean self-reported stderr, |mean - exact|) per probe kind and P."""
    model = _mixture(50)
    cache = model.reset("bench")
    vn, an = _noise(8, model.spec.latent_shape, 2), _noise(8, model.spec.action_shape, 3)
    acc = SurprisalAccumulator(SurprisalConfig(mode="exact"), None)
    cand = propose(model, cache, vn, an, video_hook=acc, video_grad=True)
    exact = acc.result(vn, cand.video_trace.sigmas).total
    vel = lambda x, s: model.video_velocity(cache, x, s)
    out: dict[str, dict[int, tuple[float, float, float]]] = {}
    for kind in ("rademacher", "gaussian"):
        out[kind] = {}
        for p in (1, 4, 16):
            cfg = SurprisalConfig(mode="replay", probes=p, probe=kind)
            totals, stderrs = [], []
            for t in range(trials):
                probes = draw_probes(
                    8, model.spec.latent_shape, cfg, torch.Generator().manual_seed(t), torch.float64
                )
                est = replay_surprisal(vel, cand.video_trace, cfg, probes)
                totals.append(est.total)
                stderrs.append(est.stderr)
            stacked = torch.stack(totals)
            mean_se = float(torch.stack(stderrs).nanmean()) if p > 1 else float("nan")
            out[kind][p] = (
                float(stacked.std(0).mean()),
                mean_se,
                float((stacked.mean(0) - exact).abs().max()),
            )
    return out


def common_probe_gain(trials: int) -> dict[str, tuple[float, float]]:
    """Var(s_i - s_j) with independent and with common probes (P = 1), per probe kind."""
    model = _mixture(50)
    cache = model.reset("bench")
    cand = propose(
        model, cache, _noise(8, model.spec.latent_shape, 4), _noise(8, model.spec.action_shape, 5)
    )
    vel = lambda x, s: model.video_velocity(cache, x, s)
    out = {}
    for kind in ("rademacher", "gaussian"):
        var = {}
        for common in (False, True):
            cfg = SurprisalConfig(mode="replay", probes=1, probe=kind, common_probes=common)
            diffs = []
            for t in range(trials):
                probes = draw_probes(
                    8, model.spec.latent_shape, cfg, torch.Generator().manual_seed(t), torch.float64
                )
                s = replay_surprisal(vel, cand.video_trace, cfg, probes).total
                diffs.append(s[1:] - s[:-1])
            var[common] = float(torch.stack(diffs).var(0).mean())
        out[kind] = (var[False], var[True])
    return out


class NeuralVideoWAM(GaussianFlowWAM):
    """The Gaussian backbone with its video velocity replaced by a random MLP (benchmark only).

    Its surprisal means nothing; it makes the velocity evaluation cost what a network costs.
    """

    def __init__(
        self,
        latent_shape: tuple[int, int, int, int] = (2, 4, 8, 8),
        width: int = 1024,
        steps: int = 10,
    ):
        d = math.prod(latent_shape)
        super().__init__(
            mu=torch.zeros(latent_shape[0] * latent_shape[1]),
            std=1.0,
            frames=latent_shape[0],
            video_schedule=FlowSchedule(steps),
        )
        self._spec = type(self._spec)(
            name="neural-bench",
            latent_shape=latent_shape,
            action_shape=self._spec.action_shape,
            frame_shape=(latent_shape[1],),
            video_schedule=FlowSchedule(steps),
            action_schedule=self._spec.action_schedule,
        )
        g = torch.Generator().manual_seed(0)
        self.net = nn.Sequential(
            nn.Linear(d + 1, width),
            nn.SiLU(),
            nn.Linear(width, width),
            nn.SiLU(),
            nn.Linear(width, d),
        )
        with torch.no_grad():
            for p in self.net.parameters():
                p.copy_(torch.randn(p.shape, generator=g) / math.sqrt(p.shape[-1]))
        self.net.requires_grad_(False)
        la = self._spec.action_shape[0] * self._spec.action_shape[1]
        self.action_map = torch.randn(la, d, generator=g, dtype=torch.float64) / math.sqrt(d)

    def video_velocity(self, cache, x, sigma):
        flat = x.flatten(1).float()
        inp = torch.cat([flat, torch.full_like(flat[:, :1], sigma)], dim=1)
        return self.net(inp).view_as(x).to(x.dtype)

    def encode(self, frames):
        x = torch.as_tensor(frames, dtype=torch.float32)
        return x[:, :, None, None].expand(-1, -1, *self._spec.latent_shape[2:]).clone()


def step_cost(model: GaussianFlowWAM, n: int, repeats: int, probes: int = 1) -> dict[str, float]:
    """Median CPU seconds of one decision step (act) per way of computing surprisal.

    CPU time of this process (all its threads), not wall time: it stays comparable when other
    work loads the machine, which wall time on a 2-core machine does not.
    """
    variants = {
        "no surprisal": PlannerConfig(n_candidates=n, selector="random"),
        "fused": PlannerConfig(
            n_candidates=n,
            selector="surprisal",
            surprisal=SurprisalConfig(mode="fused", probes=probes),
        ),
        "replay": PlannerConfig(
            n_candidates=n,
            selector="surprisal",
            surprisal=SurprisalConfig(mode="replay", probes=probes),
        ),
    }
    frames = LinearWorld(model, seed=0).initial_frames()
    times: dict[str, list[float]] = {name: [] for name in variants}
    planners = {name: Planner(model, cfg) for name, cfg in variants.items()}
    for i in range(repeats + 2):  # interleaved, so load on the machine hits every variant alike
        for name, planner in planners.items():
            planner.reset("bench", seed=i)
            t0 = time.process_time()
            planner.act(Observation(frames=frames))
            if i >= 2:
                times[name].append(time.process_time() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def run(namespace: argparse.Namespace) -> int:
    args = config_from_args(SurprisalArgs, namespace)
    torch.set_num_threads(args.threads)
    print("1. exact-trace surprisal vs -log p_data of the sample (max relative error, 16 samples)")
    conv = convergence()
    for name, errs in conv.items():
        print(f"   {name:9s} " + "  ".join(f"R={r}: {e:.4f}" for r, e in errs.items()))
    print(f"\n2. Hutchinson spread over {args.trials} probe draws (mixture, D=8, 50 steps)")
    print("   probe        P   std of estimate   mean reported stderr   |mean - exact|")
    for kind, rows in probe_spread(args.trials).items():
        for p, (std, se, bias) in rows.items():
            print(f"   {kind:11s} {p:2d}   {std:15.4f}   {se:20.4f}   {bias:14.4f}")
    print(f"\n3. variance of score differences between candidates, P=1, {args.trials} draws")
    for kind, (indep, common) in common_probe_gain(args.trials).items():
        print(
            f"   {kind:11s} independent {indep:.4f}  common {common:.4f}  reduction x{indep / common:.1f}"
        )
    print(f"\n4. one decision step, median CPU time of {args.repeats} (ratio to no surprisal)")
    for label, model, n in (
        ("gaussian D=8, R=50, N=8", _mixture(50), 8),
        ("neural D=512, R=10, N=8", NeuralVideoWAM(), 8),
    ):
        cost = step_cost(model, n, args.repeats)
        base = cost["no surprisal"]
        print(
            f"   {label}: "
            + "  ".join(f"{k} {v * 1e3:.1f} ms (x{v / base:.2f})" for k, v in cost.items())
        )
        print(f"      replay / fused = {cost['replay'] / cost['fused']:.2f}")
    return 0
