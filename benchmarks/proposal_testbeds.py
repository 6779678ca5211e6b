"""Proposals compared on per-step testbeds: the headroom each keeps and how foreseeable it is.

    wcd testbed build --out runs/step-shared --testbed.outcome chunk --testbed.episodes 2 \\
        --testbed.planner.proposal shared-action
    python benchmarks/proposal_testbeds.py independent=runs/step-tune shared-action=runs/step-shared

Each argument names a proposal (`--planner.proposal`) and its per-step testbed, all built on the
same split and backbone. States are paired by id (task, scene, episode seed, decision step), and
only the states every testbed holds are compared (the first testbed's extra episodes are left
out). Under the independent and shared-action proposals candidate 0 is Base's own sample, so
their Base episodes and decision states are the same; under mean-action the Base episode is
another, so its states share only the episode's initial state and the step index. Per proposal:

- **headroom**: the progress oracle's gain per chunk over a random pick (best minus mean chunk
  progress of a state), and the median within-state spread of the chunk progress;
- **foreseeability**: the probe (`wcd.testbed.probe`, default settings) trained on 70 % of the
  episodes and scored on the other 30 % (the same episodes for every proposal): its within-state
  Spearman with the chunk progress and its pick's gain.

Intervals bootstrap over episodes. Prints one line per proposal and ``ratio NAME VALUE`` lines of
each proposal's oracle gain over the first's.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import torch

from wcd.base.stats import cluster_bootstrap
from wcd.scores.verifier import VerifierConfig
from wcd.testbed.probe import evaluate, probe_data, split_episodes, train_verifier
from wcd.testbed.store import (
    State,
    load_states,
    testbed_checkpoint,
    testbed_settings,
    testbed_weights,
)


def _tasks(root: str) -> tuple[str, ...]:
    from wcd.eval.runner import load_backbone

    return tuple(load_backbone(testbed_checkpoint(root)).tasks)


def _incomparable(roots: list[str]) -> str | None:
    """Why the testbeds in `roots` cannot be paired state by state, or None: they must be
    per-step testbeds of one backbone (weights) and one split."""
    for root in roots:
        if testbed_settings(root).get("outcome") != "chunk":
            return f"{root} is not a per-step testbed (--testbed.outcome chunk)"
    for what, values in (
        ("backbones (weights)", {str(testbed_weights(root)) for root in roots}),
        ("splits", {str(testbed_settings(root).get("split")) for root in roots}),
    ):
        if len(values) != 1:
            return f"the testbeds were built with different {what}: {sorted(values)}"
    return None


def _interval(values: dict[str, list[float]]) -> str:
    mean, lo, hi, _ = cluster_bootstrap(list(values.values()))
    return f"{mean:+.4f} [{lo:+.4f}, {hi:+.4f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("testbeds", nargs="+", help="PROPOSAL=DIR, the first the reference")
    parser.add_argument("--held_out", type=float, default=0.3, help="share of episodes to test")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    named = [item.split("=", 1) for item in args.testbeds]
    if any(len(pair) != 2 for pair in named):
        parser.error("each testbed is PROPOSAL=DIR")
    if len({name for name, _ in named}) != len(named):
        parser.error("a proposal is named twice")
    if not 0.0 < args.held_out < 1.0:
        parser.error(f"--held_out must be in (0, 1), got {args.held_out}")
    problem = _incomparable([root for _, root in named])
    if problem:
        parser.error(problem)
    loaded = {name: {s.line["id"]: s for s in load_states(root)} for name, root in named}
    common = sorted(set.intersection(*(set(states) for states in loaded.values())))
    if not common:
        print("the testbeds share no decision state", file=sys.stderr)
        return 2
    tasks = _tasks(named[0][1])
    print(f"{len(common)} decision states in every testbed")
    reference_gain = None
    for name, states_by_id in loaded.items():
        states: list[State] = [states_by_id[i] for i in common]
        gains: dict[str, list[float]] = {}
        for s in states:
            gains.setdefault(s.episode, []).append(float(s.progress.max() - s.progress.mean()))
        spread = float(np.median([np.ptp(s.progress) for s in states]))
        try:
            data = probe_data(states, tasks)
            train, test = split_episodes(data, args.held_out, args.seed)
            verifier, _ = train_verifier(data.subset(train), tasks, VerifierConfig(seed=args.seed))
            probe = evaluate(verifier, data.subset(test))["all"]
        except ValueError as exc:
            parser.error(f"{name}: {exc}")
        rho, gain = probe["spearman"], probe["gain"]
        mean_gain = float(np.mean([g for v in gains.values() for g in v]))
        reference_gain = mean_gain if reference_gain is None else reference_gain
        print(
            f"{name:<14} oracle gain {_interval(gains)}  median spread {spread:.4f}  "
            f"probe rho {rho['mean']:+.3f} [{rho['lo']:+.3f}, {rho['hi']:+.3f}]  "
            f"probe gain {gain['mean']:+.4f} [{gain['lo']:+.4f}, {gain['hi']:+.4f}]"
        )
        ratio = mean_gain / reference_gain if reference_gain else math.nan
        print(f"ratio oracle_gain_{name}_over_{named[0][0]} {ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
