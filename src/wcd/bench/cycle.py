"""The decision cycle that `wcd bench latency` times, on any backbone.

A decision cycle is what a robot waits for between handing in the real key frames of the chunk
it just executed and receiving the next chunk: `Planner.observe` (encode and audit the frames,
label the step, start or run the predictor's training) then `Planner.act` (sample N candidates,
score them, choose). Every configuration cycles on the same observations. Configurations take
turns cycle by cycle, so a change of machine load hits them alike; medians and 90th percentiles
are over the timed cycles after one warm-up cycle each.

    base        N = 1, no predictor (Base)
    bestof8     Random-N, N = 8, no predictor (plain best-of-N)
    wcd-prewarm WCD, N = 8, before warm-up: fused surprisal and path effort
    wcd-postwarm WCD, N = 8, after warm-up: the predictor's score, and its training on the
                last label (inline by default)
    oracle      Oracle-N, N = 8, no predictor: every candidate executed from the simulator's
                state
    wcd-pre-fast WCD before warm-up with the cheap surprisal (`CHEAP_SURPRISAL`) and a deferred
                predictor update
    wcd-post-dfr WCD after warm-up with a deferred predictor update: it trains after the
                decision, while the chunk would execute (here: the next cycle's set-up)
    lookahead-h2 lookahead-motion, N = 8, each candidate imagined H = 2 chunks ahead (and
    lookahead-h3, H = 3), no predictor; on backbones that declare `imagines_ahead`

`wcd.bench.latency` (TinyWAM on Meta-World) and `wcd.bench.lingbot_latency` (LingBot-VA's
transformer) both build on this module and on nothing of each other; `wcd.commands.bench` runs
one after the other.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from functools import partial
from typing import Any

import numpy as np

from wcd.online.predictor import PredictorConfig
from wcd.planner import Planner, PlannerConfig
from wcd.scores.surprisal import SurprisalConfig
from wcd.wam.protocol import Observation, WorldActionModel

PARTS = (
    "video sampling",
    "divergence",
    "action sampling",
    "effort",
    "features",
    "predictor score",
    "predictor wait",
    "predictor update",
    "predictor update (background)",
    "audit",
    "hindsight",
)
"""The parts of a cycle, in the order they run."""


@dataclass
class Observations:
    """What every configuration cycles on."""

    first: Observation
    """The episode's first frame (and state)."""
    chunk: Observation
    """The real key frames (and states) of one chunk executed from it."""
    executed: np.ndarray | None
    """[L, A] the actions that chunk executed (None: the chosen chunk, whole)."""


@dataclass
class Config:
    """One measured configuration: a planner and how a cycle calls it."""

    name: str
    planner: Planner
    hindsight: Callable[[Any], Any] | None = None
    cycles: list[float] = field(default_factory=list)
    parts: dict[str, list[float]] = field(default_factory=dict)

    def median(self) -> float:
        return statistics.median(self.cycles)

    def p90(self) -> float:
        return float(np.quantile(self.cycles, 0.9))


def planner_config(selector: str, n: int, **overrides: Any) -> PlannerConfig:
    """A planner config, leaving out the options this version of the planner lacks (so that the
    same benchmark measures earlier versions too)."""
    known = {f.name for f in fields(PlannerConfig)}
    kept = {k: v for k, v in overrides.items() if k in known}
    return PlannerConfig(n_candidates=n, selector=selector, **kept)  # type: ignore[arg-type]


def settle(planner: Planner) -> None:
    """Wait for the planner's background training (earlier versions trained inside observe)."""
    wait = getattr(planner, "settle", None)
    if wait is not None:
        wait()


def plain(n: int) -> PlannerConfig:
    """Best-of-N with a uniform pick and no predictor (Base at N = 1)."""
    return planner_config("random", n, train_predictor=False)


def oracle(n: int) -> PlannerConfig:
    """Oracle-N with no predictor: its cost over best-of-N is the branching alone."""
    return planner_config("oracle", n, train_predictor=False)


def lookahead(n: int, chunks: int) -> PlannerConfig:
    """Imagined lookahead (its motion rule, which needs no head) over `chunks` chunks, no
    predictor: its cost over best-of-N is imagining each candidate further."""
    return planner_config("lookahead-motion", n, train_predictor=False, lookahead_chunks=chunks)


CHEAP_SURPRISAL = SurprisalConfig(mode="finite-difference", probe_steps=(-2, -1))
"""The cheapest estimator whose within-step ranking agrees with the full one (Spearman >= 0.95,
benchmarks/surprisal_estimators.py): a finite difference at the last two solver steps."""


def wcd(
    n: int, warm: bool, surprisal: SurprisalConfig | None = None, update: str | None = None
) -> PlannerConfig:
    cfg = (
        planner_config("wcd", n)
        if update is None
        else planner_config("wcd", n, predictor_update=update)
    )
    if not warm:  # a warm-up the benchmark never reaches (a full buffer): every cycle is pre-warm
        default = PredictorConfig()
        cfg = replace(cfg, predictor=replace(default, warmup=default.capacity))
    if surprisal is not None:
        cfg = replace(cfg, surprisal=surprisal)
    return cfg


def cycle(config: Config, obs: Observations, task: str, seed: int) -> None:
    """One timed decision cycle: observe the real chunk, then act."""
    planner = config.planner
    planner.reset(task, seed=seed)
    planner.act(obs.first, config.hindsight)
    t0 = time.perf_counter()
    record = planner.observe(obs.chunk, executed_actions=obs.executed)
    decision = planner.act(None, config.hindsight)
    config.cycles.append(time.perf_counter() - t0)
    settle(planner)  # the observed step's training time is known from here
    timings = {**record.timings, **{f"next.{k}": v for k, v in decision.record.timings.items()}}
    background = getattr(planner.config, "predictor_update", "inline") != "inline"
    for part, seconds in split(timings, background).items():
        config.parts.setdefault(part, []).append(seconds)


def split(t: dict[str, float], background: bool) -> dict[str, float]:
    """The parts of a cycle from the observed step's timings and the next decision's
    (``next.``): the observed step's audit and training, the next decision's sampling and
    scores. The report splits `sampling` into video and action by `video_share`."""
    nxt = {k[5:]: v for k, v in t.items() if k.startswith("next.")}
    out = {
        "sampling": nxt.get("sampling", 0.0),
        "divergence": nxt.get("surprisal", 0.0),
        "effort": nxt.get("effort", 0.0),
        "features": nxt.get("features", 0.0),
        "predictor score": nxt.get("predictor_score", 0.0),
        "predictor wait": nxt.get("predictor_wait", 0.0),
        "audit": t.get("audit", 0.0),
        "hindsight": nxt.get("hindsight", 0.0),
    }
    # trained inside observe it is part of the cycle; in the background, only the wait above is
    key = "predictor update (background)" if background else "predictor update"
    out[key] = t.get("predictor_train", 0.0)
    return out


def sampling_shares(model: WorldActionModel, cache: Any, n: int, repeats: int) -> float:
    """The video flow's share of candidate sampling time at N = n, measured by running the two
    flows of `propose` separately."""
    from wcd.flow import sample
    from wcd.wam.sampling import candidate_noise

    spec = model.spec
    video_s, action_s = [], []
    for r in range(repeats):
        vn = candidate_noise(r, 0, n, spec.latent_shape, "video")
        an = candidate_noise(r, 0, n, spec.action_shape, "action")
        t0 = time.perf_counter()
        video, _ = sample(lambda x, s: model.video_velocity(cache, x, s), vn, spec.video_schedule)
        t1 = time.perf_counter()
        condition = model.prepare_actions(cache, video)
        sample(partial(model.action_velocity, condition), an, spec.action_schedule)
        t2 = time.perf_counter()
        video_s.append(t1 - t0)
        action_s.append(t2 - t1)
    v, a = statistics.median(video_s), statistics.median(action_s)
    return v / (v + a)


def measure(
    configs: Sequence[Config], obs: Observations, task: str, repeats: int, desc: str
) -> None:
    """Cycle every configuration `repeats` + 1 times, taking turns; drop each one's first."""
    from tqdm import tqdm

    for r in tqdm(range(repeats + 1), desc=desc, leave=False):
        for config in configs:
            cycle(config, obs, task, seed=r)
    for config in configs:
        config.cycles = config.cycles[1:]
        config.parts = {k: v[1:] for k, v in config.parts.items()}


def warm_up(planner: Planner, obs: Observations, task: str) -> None:
    """Label steps until the planner's task state is warm."""
    seed = 10_000
    while not planner.warm:
        planner.reset(task, seed=seed)
        planner.act(obs.first)
        planner.observe(obs.chunk, executed_actions=obs.executed)
        seed += 1
    settle(planner)


def report(configs: Sequence[Config], video_share: float) -> dict[str, float]:
    """Print the table of cycles and parts; returns the median cycle per configuration."""
    print(f"{'config':<13} {'median s':>9} {'p90 s':>7}")
    for c in configs:
        print(f"{c.name:<13} {c.median():>9.4f} {c.p90():>7.4f}")
    print()
    print("parts, median ms per cycle (video/action sampling split by their measured shares):")
    header = "".join(f"{c.name:>13}" for c in configs)
    print(f"{'part':<30}{header}")
    for part in PARTS:
        row = []
        for c in configs:
            if part in ("video sampling", "action sampling"):
                s = c.parts.get("sampling", [0.0])
                share = video_share if part == "video sampling" else 1 - video_share
                row.append(statistics.median(s) * share)
            else:
                row.append(statistics.median(c.parts.get(part, [0.0])))
        if any(v > 0 for v in row):
            print(f"{part:<30}" + "".join(f"{1000 * v:>13.2f}" for v in row))
    return {c.name: c.median() for c in configs}


def configurations(
    wam: WorldActionModel, obs: Observations, task: str, hindsight: Any = None
) -> list[Config]:
    """Every configuration of the table (the oracle where a simulator's `hindsight` hook is
    given), the post-warm ones warmed up."""
    configs = [
        Config("base", Planner(wam, plain(1))),
        Config("bestof8", Planner(wam, plain(8))),
        Config("wcd-prewarm", Planner(wam, wcd(8, warm=False))),
        Config("wcd-postwarm", Planner(wam, wcd(8, warm=True))),
        Config(
            "wcd-pre-fast",
            Planner(wam, wcd(8, warm=False, surprisal=CHEAP_SURPRISAL, update="deferred")),
        ),
        Config("wcd-post-dfr", Planner(wam, wcd(8, warm=True, update="deferred"))),
    ]
    if hindsight is not None:
        configs.insert(4, Config("oracle", Planner(wam, oracle(8)), hindsight))
    if wam.spec.imagines_ahead:
        configs += [
            Config("lookahead-h2", Planner(wam, lookahead(8, 2))),
            Config("lookahead-h3", Planner(wam, lookahead(8, 3))),
        ]
    for config in configs:
        if config.name.startswith("wcd-post"):
            warm_up(config.planner, obs, task)
    return configs


def ratios(medians: dict[str, float], prefix: str = "") -> dict[str, float]:
    """The ratio lines of the median cycles (each where its configurations were measured)."""
    pairs = {
        "bestof8_over_base": ("bestof8", "base"),
        "wcd_prewarm_over_bestof8": ("wcd-prewarm", "bestof8"),
        "wcd_postwarm_over_bestof8": ("wcd-postwarm", "bestof8"),
        "oracle_over_bestof8": ("oracle", "bestof8"),
        "wcd_prewarm_fast_over_bestof8": ("wcd-pre-fast", "bestof8"),
        "wcd_postwarm_deferred_over_bestof8": ("wcd-post-dfr", "bestof8"),
        "lookahead_h2_over_bestof8": ("lookahead-h2", "bestof8"),
        "lookahead_h3_over_bestof8": ("lookahead-h3", "bestof8"),
    }
    return {
        prefix + name: medians[a] / medians[b]
        for name, (a, b) in pairs.items()
        if a in medians and b in medians
    }


def print_ratios(medians: dict[str, float], prefix: str = "") -> None:
    """Print the ``ratio NAME VALUE`` lines of `ratios`."""
    for name, value in ratios(medians, prefix).items():
        print(f"ratio {name} {value:.3f}")
