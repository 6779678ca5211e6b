"""The episode loop reproduces, line for line, a recording of every kind of episode it runs.

`golden.jsonl` holds episode lines of the four loops that run episodes (the in-process runner,
Base without the planner, the pilot's branching and the two robot-side client loops): sweep
groups of WCD, Oracle-N (branching at every step), Base and Random-N; a pilot prefix branched four
ways; a Base episode; and episodes through a real policy server in both message sets. They were
recorded on the shipped reference, `mt10-workspace` (its weights' sha256 is `RECORDED_ON`); the
lines recorded on TinyWAM v2 and, at commit f019312, on TinyWAM v1, before the loops became one,
were reproduced by the one loop until each was replaced. Each is run again here and compared with its
recorded line, timings aside: every choice, step count, success and every other integer, boolean
and string exactly, and the floats within a tolerance that grows with the decision
(`float_tolerance`, below: why that much, and no more).
Fields added to the lines since the recording are not compared. A change that is meant to change
episodes re-records the file:

    python3 -m tests.rollout.test_golden --record
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from wcd.eval.config import Group, SweepConfig
from wcd.eval.runner import GroupRunner, run_pilot
from wcd.online.predictor import PredictorConfig
from wcd.planner import PlannerConfig
from wcd.rollout.agents import BaseAgent, make_env
from wcd.rollout.loop import run_episode
from wcd.wam.tiny import REFERENCE_DIR, load_model

GOLDEN = Path(__file__).with_name("golden.jsonl")
RECORDED_ON = "7c36e64acab20faf7db624027402355948d0f915ebe975ffe9511988f8c49b7c"
"""sha256 of the reference weights the recording was made with."""
UNTIMED = ("timings", "seconds", "pid", "round_trip_ms")
FIRST_TOLERANCE = 1e-3
"""How far a recorded float may move at an episode's first decision (and outside decisions), as a
share of the largest magnitude of the list it is in (a score over the N candidates, a frame error
over the K frames; a lone float: of itself)."""
GROWTH, MOST_TOLERANCE = 2.0, 0.2
"""The tolerance doubles with every decision of an episode, up to `MOST_TOLERANCE`
(`float_tolerance`).

The recording machine's float32 kernels are not another CPU's: vector width, fused
multiply-adds and summation order differ in the last bits, and the torch and numpy builds a
release brings differ again. The simulator's contacts and the online predictor, which trains on
the labels, amplify a difference with every chunk. Measured on v2's recording, made on an Intel
Xeon, from an AMD EPYC with AVX-512: the largest move as a share of its list's scale was 8e-5 at the
first decision, 2.2e-4 at the third, 3.8e-3 at the sixth and 4.2e-2 at the eleventh, with
every choice, step and success identical (an earlier AMD EPYC: 1.3e-3 by the ninth). 1e-3
doubling gives margins of 12 or more over the first decisions, where a change to what a score
computes (another formula, a sign, a seed, a normalisation) shows at once by far more than
0.1 % of its scale; late in an episode the floats are checked loosely and the choices, which
such a change nearly always moves, exactly. Scaled by the list, not by each value: a z-score
near 0 moves by the same absolute amount as its neighbours."""
STEPPED = ("decisions", "records")
"""The keys whose lists are an episode's decisions, in order."""


def float_tolerance(step: int | None) -> float:
    """The tolerance of a float at decision `step` of an episode (None: outside decisions)."""
    if step is None:
        return FIRST_TOLERANCE
    return min(MOST_TOLERANCE, FIRST_TOLERANCE * GROWTH**step)


pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
)


def strip(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if k not in UNTIMED}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x


def _finite_float(x: Any) -> bool:
    return isinstance(x, float) and math.isfinite(x)


def assert_same(
    got: Any, want: Any, where: str = "", scale: float = 0.0, step: int | None = None
) -> None:
    """`got` is `want`: integers, booleans and strings exactly, floats within
    `float_tolerance(step)` of `scale` (the largest magnitude in their list) or of themselves,
    `step` being the decision they belong to."""
    if isinstance(want, dict):
        # keys the recording lacks are fields added since; every recorded key must be there
        assert isinstance(got, dict) and set(want) <= set(got), f"{where}: keys missing"
        for k in want:
            if k in STEPPED and isinstance(want[k], list):
                assert isinstance(got[k], list) and len(got[k]) == len(want[k]), (
                    f"{where}.{k}: lengths differ"
                )
                for i, (g, w) in enumerate(zip(got[k], want[k], strict=True)):
                    assert_same(g, w, f"{where}.{k}[{i}]", step=i)
            else:
                assert_same(got[k], want[k], f"{where}.{k}", step=step)
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: lengths differ"
        scale = max((abs(w) for w in want if _finite_float(w)), default=0.0)
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, f"{where}[{i}]", scale, step)
    elif isinstance(want, float):
        assert isinstance(got, int | float) and not isinstance(got, bool), (
            f"{where}: {got!r} is not a number"
        )
        if math.isnan(want) or math.isinf(want):
            assert got == want or (math.isnan(got) and math.isnan(want)), f"{where}: {got!r}"
            return
        allowed = float_tolerance(step) * max(scale, abs(want)) + 1e-12
        assert abs(got - want) <= allowed, f"{where}: {got!r} != {want!r} (allowed {allowed:.3g})"
    else:
        assert got == want and type(got) is type(want), f"{where}: {got!r} != {want!r}"


@pytest.fixture(scope="module")
def golden() -> list[dict[str, Any]]:
    return [json.loads(line) for line in GOLDEN.read_text().splitlines()]


@pytest.fixture(scope="module")
def lines() -> list[dict[str, Any]]:
    """The recorded runs, run again through the rollout loop (1 torch thread, as recorded)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield _run_all()
    finally:
        torch.set_num_threads(threads)


def _run_all() -> list[dict[str, Any]]:
    predictor = PredictorConfig(warmup=2, train_steps=3, hidden=16)
    sweep = SweepConfig(
        tasks="drawer-close,reach",
        scenes=("easy", "hard"),
        n=(4,),
        episodes=3,
        max_steps=96,
        pilot_seeds=1,
        pilot_prefixes=(1,),
        pilot_n=4,
        planner=PlannerConfig(predictor=predictor),
    )
    out: list[dict[str, Any]] = []
    for variant, task, scene, n, episodes in [
        ("wcd", "drawer-close", "easy", 4, 3),
        ("oracle", "reach", "hard", 4, 1),
        ("base", "reach", "hard", 1, 1),
        ("random", "drawer-close", "hard", 4, 1),
    ]:
        runner = GroupRunner(sweep, Group(task, scene, variant, n, 0))
        out.extend(runner.run(k) for k in range(episodes))
        runner.close()
    out.append(run_pilot(sweep, ("reach", "hard", 12345, 1)))
    wam = load_model()
    env = make_env(wam, "drawer-close", max_steps=48)
    ep = run_episode(BaseAgent(wam), env, 5, "hard")
    out.append(
        {
            "kind": "base_episode",
            "task": ep.task,
            "seed": 5,
            "success": ep.success,
            "steps": ep.steps,
        }
    )
    from wcd.serve import BackgroundServer, PolicyClient, ServerConfig
    from wcd.serve.runtime import run_lingbot_episode, run_remote_episode

    config = PlannerConfig(n_candidates=4, selector="wcd", seed=7, predictor=predictor)
    with BackgroundServer(wam, ServerConfig(port=0), config) as srv:
        for loop, kind in [(run_remote_episode, "remote"), (run_lingbot_episode, "lingbot")]:
            with PolicyClient(port=srv.port) as client:
                for seed in (3, 4):
                    r = loop(client, env, seed, "hard", max_steps=48)
                    out.append(
                        {
                            "kind": kind,
                            "task": r.task,
                            "seed": seed,
                            "success": r.success,
                            "steps": r.steps,
                            "chosen": r.chosen,
                            "records": r.records,
                        }
                    )
    env.close()
    return [strip(json.loads(json.dumps(row))) for row in out]


def reference_digest() -> str:
    """sha256 of the shipped reference weights."""
    return hashlib.sha256((REFERENCE_DIR / "model.safetensors").read_bytes()).hexdigest()


def test_the_recording_was_made_on_the_shipped_reference() -> None:
    assert reference_digest() == RECORDED_ON, (
        "the reference checkpoint is not the one the golden episodes were recorded on: "
        "re-record them (python3 -m tests.rollout.test_golden --record) and update RECORDED_ON"
    )


def test_the_recording_covers_every_loop(golden) -> None:
    kinds = [g["kind"] for g in golden]
    assert kinds.count("episode") == 6 and {"pilot", "base_episode", "remote", "lingbot"} <= set(
        kinds
    )
    # the recording is not trivial: branching, both phases, a success, several choices
    episodes = [g for g in golden if g["kind"] == "episode"]
    assert any(g["success"] for g in episodes)
    assert any("branch" in d for g in episodes for d in g["decisions"])
    assert {d["phase"] for g in episodes for d in g["decisions"]} == {"pre-warm", "post-warm"}


def test_the_comparison_is_exact_on_choices_and_scaled_on_floats() -> None:
    want = {"chosen": 3, "success": True, "scores": {"fused": [1.2, -0.8, 0.0004, -0.4]}}
    drift = {"chosen": 3, "success": True, "scores": {"fused": [1.2012, -0.8009, 0.0014, -0.4]}}
    assert_same(drift, want)  # 1e-3 of the scale, also on the value near 0
    for wrong in (
        {**want, "chosen": 2},
        {**want, "success": False},
        {**want, "chosen": 3.0},
        {**want, "scores": {"fused": [1.2, -0.8, 0.0034, -0.4]}},  # 0.25 % of the scale
        {**want, "scores": {"fused": [1.2, -0.8, 0.0004]}},
    ):
        with pytest.raises(AssertionError):
            assert_same(wrong, want)
    # along an episode the floats may drift further, the choices not at all
    episode = {"decisions": [want] * 12}
    late = {"decisions": [want] * 11 + [{**want, "scores": {"fused": [1.2, -0.8, 0.05, -0.4]}}]}
    assert_same(late, episode)  # 4 % of the scale at the twelfth decision
    for wrong in (
        {"decisions": [{**want, "scores": {"fused": [1.2, -0.8, 0.05, -0.4]}}] + [want] * 11},
        {"decisions": [want] * 11 + [{**want, "scores": {"fused": [1.2, -0.8, 0.3, -0.4]}}]},
        {"decisions": [want] * 11 + [{**want, "chosen": 2}]},
        {"decisions": [want] * 11},
    ):
        with pytest.raises(AssertionError):
            assert_same(wrong, episode)


@pytest.mark.integration
def test_every_recorded_episode_is_reproduced(lines, golden) -> None:
    assert len(lines) == len(golden)
    for got, want in zip(lines, golden, strict=True):
        assert_same(got, want, f"{want['kind']} {want.get('variant', '')} seed {want['seed']}")


def record() -> None:
    """Write `GOLDEN` from the current code and reference (1 torch thread, as compared)."""
    torch.set_num_threads(1)
    rows = _run_all()
    GOLDEN.write_text("".join(json.dumps(row, sort_keys=True) + "\n" for row in rows))
    print(f"{len(rows)} lines written to {GOLDEN}; set RECORDED_ON = {reference_digest()!r}")


if __name__ == "__main__" and "--record" in sys.argv:
    record()
