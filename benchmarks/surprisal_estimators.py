"""Cheaper video flow surprisal: cost and within-step ranking of divergence estimators.

    python benchmarks/surprisal_estimators.py [--states 40] [--reference-probes 16] [--threads 1]

Decision states are real: Base episodes of the reference TinyWAM (`wcd.wam.tiny.load_model()`)
on Meta-World MT10 tasks, Easy and Hard scenes, each decision step's causal cache kept. At every
state the N candidates of that step (the planner's own noise streams) are scored by

- the reference: fused Hutchinson with `--reference-probes` probes at every solver step, probes
  drawn independently of the estimators' (the exact trace needs D = 512 backward passes per
  solver step, about a minute per state on one core: `--exact-states K` checks the reference
  against it on the first K states);
- every estimator below, with the planner's probe stream (the probes a real step would use).

Reported per estimator: the median CPU seconds of the surprisal part of one decision step (video
sampling with the estimator minus plain video sampling of the same state, measured interleaved,
1 torch thread by default; the action flow is the same for all and left out), its ratio to the
fused default, and the mean and 10th percentile over states of the within-step Spearman rho with
the reference. A second table compares jvp and finite-difference with fused on *the same* probes.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wcd.base.seeds import derive_seed
from wcd.base.stats import spearman
from wcd.envs import MT10
from wcd.flow import sample
from wcd.rollout.agents import BaseAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.scores.surprisal import (
    Surprisal,
    SurprisalAccumulator,
    SurprisalConfig,
    draw_probes,
    replay_surprisal,
)
from wcd.wam.protocol import WorldActionModel
from wcd.wam.sampling import candidate_noise
from wcd.wam.tiny import load_model

ESTIMATORS: dict[str, SurprisalConfig] = {
    "fused (default)": SurprisalConfig(),
    "replay (paper)": SurprisalConfig(mode="replay"),
    "fused P=2": SurprisalConfig(probes=2),
    "jvp": SurprisalConfig(mode="jvp"),
    "finite-difference": SurprisalConfig(mode="finite-difference"),
    "finite-difference P=2": SurprisalConfig(mode="finite-difference", probes=2),
    "finite-difference P=4": SurprisalConfig(mode="finite-difference", probes=4),
    "fused every 2nd step": SurprisalConfig(probe_every=2),
    "fused every 3rd step": SurprisalConfig(probe_every=3),
    "fused last 3 steps": SurprisalConfig(probe_steps=(-3, -2, -1)),
    "fused first 3 steps": SurprisalConfig(probe_steps=(0, 1, 2)),
    "finite-difference every 2nd": SurprisalConfig(mode="finite-difference", probe_every=2),
    "finite-difference last 3": SurprisalConfig(mode="finite-difference", probe_steps=(-3, -2, -1)),
    "finite-difference last 2": SurprisalConfig(mode="finite-difference", probe_steps=(-2, -1)),
    "finite-difference last step": SurprisalConfig(mode="finite-difference", probe_steps=(-1,)),
}
"""The estimators timed and ranked, all with the planner's probe stream."""

SAME_PROBES: dict[str, SurprisalConfig] = {
    "jvp": SurprisalConfig(mode="jvp"),
    **{
        f"finite-difference h={h:g}": SurprisalConfig(mode="finite-difference", difference_step=h)
        for h in (1e-1, 1e-2, 1e-3, 1e-4)
    },
}
"""Compared with fused on the same probes (no timing)."""

PLAIN = "plain sampling"


@dataclass
class State:
    """One real decision step: the backbone's cache and the planner's noise and probe seeds."""

    task: str
    scene: str
    cache: Any
    seed: int
    step: int


class _RecordingAgent(BaseAgent):
    """Base, keeping the cache of every decision step it takes."""

    def __init__(self, model: WorldActionModel, task: str, scene: str) -> None:
        super().__init__(model)
        self.task, self.scene = task, scene
        self.states: list[State] = []

    def act(self) -> np.ndarray:
        self.states.append(State(self.task, self.scene, self.cache, self.seed, self.step))
        return super().act()


def decision_states(
    model: WorldActionModel, count: int, tasks: list[str], chunks: int
) -> list[State]:
    """`count` states from Base episodes over `tasks` x (easy, hard), `chunks` decisions each,
    spread evenly over the collected steps."""
    spec = model.spec
    states: list[State] = []
    for i, task in enumerate(tasks):
        env = make_env(model, task)
        for scene in ("easy", "hard"):
            agent = _RecordingAgent(model, task, scene)
            run_episode(agent, env, seed=100 + i, scene=scene, max_steps=chunks * spec.chunk_length)
            states.extend(agent.states)
        env.close()
    pick = np.linspace(0, len(states) - 1, min(count, len(states))).round().astype(int)
    return [states[j] for j in pick]


def plain_seconds(model: WorldActionModel, state: State, n: int) -> float:
    """CPU seconds of plain video sampling (no surprisal) at a state."""
    spec = model.spec
    noise = candidate_noise(state.seed, state.step, n, spec.latent_shape, "video")
    t0 = time.process_time()
    sample(
        lambda x, s: model.video_velocity(state.cache, x, s),
        noise,
        spec.video_schedule,
        keep_states=False,
    )
    return time.process_time() - t0


def estimate(
    model: WorldActionModel, state: State, config: SurprisalConfig, n: int, probe_stream: str
) -> tuple[Surprisal, float]:
    """The surprisal of the state's N candidates and the CPU seconds of video sampling with it."""
    spec = model.spec
    noise = candidate_noise(state.seed, state.step, n, spec.latent_shape, "video")
    velocity = lambda x, s: model.video_velocity(state.cache, x, s)
    probes = None
    if config.mode != "exact":
        g = torch.Generator().manual_seed(derive_seed(state.seed, state.step, probe_stream))
        probes = draw_probes(n, spec.latent_shape, config, g)
    t0 = time.process_time()
    if config.mode == "replay":
        _, trace = sample(velocity, noise, spec.video_schedule, keep_states=True)
        out = replay_surprisal(velocity, trace, config, probes)
    else:
        acc = SurprisalAccumulator(config, probes, spec.video_schedule.steps)
        _, trace = sample(
            velocity, noise, spec.video_schedule, keep_states=False, evaluate=acc.evaluate
        )
        out = acc.result(noise, trace.sigmas)
    return out, time.process_time() - t0


def _rho(a: Tensor, b: Tensor) -> float:
    return spearman(a.numpy(), b.numpy())


def _summary(values: list[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=np.float64)
    return float(np.nanmean(arr)), float(np.nanquantile(arr, 0.1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--states", type=int, default=40, help="decision states")
    parser.add_argument("--tasks", default=",".join(MT10[:5]), help="comma-separated tasks")
    parser.add_argument("--chunks", type=int, default=4, help="decision steps per episode")
    parser.add_argument("--n", type=int, default=8, help="candidates per step")
    parser.add_argument("--reference-probes", type=int, default=16)
    parser.add_argument("--exact-states", type=int, default=0, help="exact trace on K states")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--threshold", type=float, default=0.95, help="rho an estimator must reach")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    model = load_model(args.checkpoint)
    tasks = [t for t in args.tasks.split(",") if t]
    t0 = time.perf_counter()
    states = decision_states(model, args.states, tasks, args.chunks)
    print(
        f"{model.spec.name}: {len(states)} decision states from Base episodes on "
        f"{len(tasks)} tasks x easy/hard ({time.perf_counter() - t0:.0f} s), N={args.n}, "
        f"latent {model.spec.latent_shape}, {model.spec.video_schedule.steps} video steps, "
        f"{args.threads} torch thread(s)"
    )

    reference_cfg = SurprisalConfig(probes=args.reference_probes)
    half = args.reference_probes // 2
    default = ESTIMATORS["fused (default)"]
    names = list(ESTIMATORS)
    rho: dict[str, list[float]] = {k: [] for k in names}
    rho_default: dict[str, list[float]] = {k: [] for k in names}
    extra: dict[str, list[float]] = {k: [] for k in names}
    same_rho: dict[str, list[float]] = {k: [] for k in SAME_PROBES}
    same_err: dict[str, list[float]] = {k: [] for k in SAME_PROBES}
    split_half, exact_rho, base_rho = [], [], []
    spread_base, spread_integral = [], []
    # one untimed pass warms up allocators and kernels
    for cfg in ESTIMATORS.values():
        estimate(model, states[0], cfg, args.n, "probes")
    t0 = time.perf_counter()
    for i, state in enumerate(states):
        ref, _ = estimate(model, state, reference_cfg, args.n, "reference-probes")
        if half >= 1:
            split_half.append(
                _rho(ref.per_probe[:half].mean(0), ref.per_probe[half : 2 * half].mean(0))
            )
        base_rho.append(_rho(ref.base, ref.total))
        spread_base.append(float(ref.base.std()))
        spread_integral.append(float((ref.total - ref.base).std()))
        if i < args.exact_states:
            exact, _ = estimate(
                model, state, SurprisalConfig(mode="exact"), args.n, "reference-probes"
            )
            exact_rho.append(_rho(ref.total, exact.total))
        order = [*names, PLAIN]
        shift = i % len(order)  # rotate the order, so no variant always runs first
        seconds: dict[str, float] = {}
        results: dict[str, Surprisal] = {}
        for name in order[shift:] + order[:shift]:
            if name == PLAIN:
                seconds[name] = plain_seconds(model, state, args.n)
            else:
                results[name], seconds[name] = estimate(
                    model, state, ESTIMATORS[name], args.n, "probes"
                )
        fused = results["fused (default)"]
        for name in names:
            extra[name].append(seconds[name] - seconds[PLAIN])
            rho[name].append(_rho(results[name].total, ref.total))
            rho_default[name].append(_rho(results[name].total, fused.total))
        for name, cfg in SAME_PROBES.items():
            known = [k for k, c in ESTIMATORS.items() if c == cfg]
            out = results[known[0]] if known else estimate(model, state, cfg, args.n, "probes")[0]
            same_rho[name].append(_rho(out.total, fused.total))
            rel = (out.divergence - fused.divergence).abs() / fused.divergence.abs()
            same_err[name].append(float(rel.max()))
    elapsed = time.perf_counter() - t0

    base_cost = statistics.median(extra["fused (default)"])
    print(
        f"\nreference: fused Hutchinson, {args.reference_probes} independent probes at every "
        f"step; split-half rho ({half} vs {half} probes) mean {_summary(split_half)[0]:.3f}, "
        f"p10 {_summary(split_half)[1]:.3f}"
    )
    if exact_rho:
        print(f"reference vs exact trace on {len(exact_rho)} states: rho {exact_rho}")
    print(
        "between-candidate std within a step (median over states): base term 0.5|x_0|^2 "
        f"{statistics.median(spread_base):.1f}, divergence integral "
        f"{statistics.median(spread_integral):.1f}"
    )
    print(
        f"\n{'estimator':<28} {'surprisal s':>11} {'x fused':>8} {'rho ref':>8} {'p10':>6} "
        f"{'rho default':>11}"
    )
    for name in names:
        mean, p10 = _summary(rho[name])
        cost = statistics.median(extra[name])
        print(
            f"{name:<28} {cost:>11.4f} {cost / base_cost:>8.2f} {mean:>8.3f} {p10:>6.3f} "
            f"{_summary(rho_default[name])[0]:>11.3f}"
        )
    mean, p10 = _summary(base_rho)
    print(f"{'base term only (no div)':<28} {0.0:>11.4f} {0.0:>8.2f} {mean:>8.3f} {p10:>6.3f}")
    for label, stat in (("mean", 0), ("10th percentile", 1)):
        passing = [k for k in names if _summary(rho[k])[stat] >= args.threshold]
        best = min(passing, key=lambda k: statistics.median(extra[k]), default=None)
        print(f"cheapest with {label} rho >= {args.threshold}: {best}")
    print(f"\nsame probes as fused (default), {len(states)} states")
    print(f"{'estimator':<28} {'rho fused':>9} {'p10':>6} {'max rel err div':>16}")
    for name in SAME_PROBES:
        mean, p10 = _summary(same_rho[name])
        print(f"{name:<28} {mean:>9.4f} {p10:>6.3f} {max(same_err[name]):>16.2e}")
    print(f"\n({elapsed:.0f} s of measurement; settings of each estimator:)")
    for name, cfg in ESTIMATORS.items():
        changed = {
            f.name: getattr(cfg, f.name)
            for f in dataclasses.fields(cfg)
            if getattr(cfg, f.name) != getattr(default, f.name)
        }
        print(f"  {name:<28} {changed or 'SurprisalConfig()'}")


if __name__ == "__main__":
    main()
