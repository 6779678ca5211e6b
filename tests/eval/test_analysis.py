"""Aggregation on a hand-built results folder whose rates are known by construction."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from wcd.base.stats import wilson
from wcd.eval import analysis as A
from wcd.eval import selection as S
from wcd.eval.store import append_line, write_json

# task -> horizon group, and successes out of 10 per variant
HORIZONS = {"a": "H1", "b": "H2", "c": "H3"}
SUCCESSES = {"base": {"a": 5, "b": 3, "c": 1}, "wcd": {"a": 7, "b": 3, "c": 4}}


def _decision(step: int, b: float, hindsight: list[float], chosen: int) -> dict:
    return {
        "step": step,
        "n": len(hindsight),
        "selector": "wcd",
        "phase": "pre-warm",
        "lam": 0.5,
        "chosen": chosen,
        "explored": False,
        "scores": {
            "surprisal": list(hindsight),  # ranks exactly as reality
            "effort": [-h for h in hindsight],  # ranks exactly backwards
            "predictor": None,
            "fused": None,
            "hindsight": list(hindsight),
        },
        "timings": {"sampling": 0.5, "surprisal": 0.25, "effort": 0.0, "total": 0.75},
        "backward_error": b,
        "all_frame_errors": [[h, h] for h in hindsight],
    }


def episodes() -> list[dict]:
    """Both variants ran seeds 0..9 of each task. Successes are the first k seeds for Base and
    the first k seeds for WCD, so the paired table is known: WCD wins seeds k_base..k_wcd-1."""
    out = []
    for variant, per_task in SUCCESSES.items():
        n = 1 if variant == "base" else 4
        for task, k in per_task.items():
            for seed in range(10):
                success = seed < k
                # WCD: the best candidate (index 0, error 1) chosen on even seeds, index 3 else
                chosen = 0 if seed % 2 == 0 else 3
                decisions = [
                    # early backward error grows with the seed: failures (high seeds) are late
                    _decision(
                        m, b=math.exp(seed + 0.1 * m), hindsight=[1.0, 2.0, 3.0, 4.0], chosen=chosen
                    )
                    for m in range(3)
                ]
                out.append(
                    {
                        "kind": "episode",
                        "group": f"{task}|hard|{variant}|n{n}|g0",
                        "task": task,
                        "scene": "hard",
                        "variant": variant,
                        "n": n,
                        "seed_group": 0,
                        "episode": seed,
                        "seed": 1000 + seed,
                        "success": success,
                        "steps": 40,
                        "seconds": 2.0,
                        "decisions": decisions if variant == "wcd" else [],
                    }
                )
    return out


@pytest.fixture
def results(tmp_path: Path) -> Path:
    for rec in episodes():
        append_line(tmp_path / "episodes.jsonl", rec)
    write_json(
        tmp_path / "horizons.json",
        {
            "definition": "test",
            "group": HORIZONS,
            "median": {"a": 10, "b": 20, "c": 30},
            "success_rate": {"a": 1, "b": 1, "c": 1},
        },
    )
    write_json(tmp_path / "sweep.json", {"fingerprint": "test", "config": {}})
    return tmp_path


def test_success_table_has_the_known_rates_and_wilson_intervals(results: Path) -> None:
    from wcd.eval.store import read_lines

    eps = read_lines(results / "episodes.jsonl")
    horizons = json.loads((results / "horizons.json").read_text())
    rows = {r["variant"]: r for r in A.success_table(eps, horizons, "hard", 4)}
    assert set(rows) == {"base", "wcd"}
    for variant, per_task in SUCCESSES.items():
        for task, col in HORIZONS.items():
            cell = rows[variant]["cells"][col]
            k = per_task[task]
            assert (cell["k"], cell["n"]) == (k, 10)
            assert cell["rate"] == pytest.approx(k / 10)
            assert (cell["lo"], cell["hi"]) == pytest.approx(wilson(k, 10))
        total = sum(per_task.values())
        overall = rows[variant]["cells"]["overall"]
        assert (overall["k"], overall["n"]) == (total, 30)
        assert (overall["lo"], overall["hi"]) == pytest.approx(wilson(total, 30))


def test_paired_differences_pair_by_seed(results: Path) -> None:
    from wcd.eval.store import read_lines

    eps = read_lines(results / "episodes.jsonl")
    horizons = json.loads((results / "horizons.json").read_text())
    (row,) = A.paired_differences(eps, horizons, "hard", 4, reference="base")
    assert row["variant"] == "wcd"
    h1, h3, overall = row["cells"]["H1"], row["cells"]["H3"], row["cells"]["overall"]
    # WCD's successes are a superset of Base's: only-WCD = the difference, only-Base = 0
    assert (h1["a"], h1["b"], h1["c"], h1["d"]) == (5, 2, 0, 3)
    assert (h3["b"], h3["c"]) == (3, 0)
    assert overall["diff"] == pytest.approx(5 / 30) and (overall["b"], overall["c"]) == (5, 0)
    assert overall["lo"] < overall["diff"] < overall["hi"]
    assert row["cells"]["H2"]["diff"] == 0


def test_summary_counts_and_lerobot_keys(results: Path) -> None:
    from wcd.eval.store import read_lines

    s = A.summary(read_lines(results / "episodes.jsonl"))
    assert s["episodes"] == 60 and s["duplicates"] == 0
    by = {r["variant"]: r for r in s["results"]}
    assert by["base"]["pc_success"] == pytest.approx(100 * 9 / 30)
    assert by["wcd"]["pc_success"] == pytest.approx(100 * 14 / 30)
    assert by["wcd"]["per_task"]["c"]["pc_success"] == pytest.approx(40.0)
    assert by["base"]["n_episodes"] == 30 and by["base"]["eval_ep_s"] == pytest.approx(2.0)
    dup = A.check_complete([*read_lines(results / "episodes.jsonl"), episodes()[0]])
    assert dup["duplicates"] == 1


def test_selection_quality_known_correlations_and_regret(results: Path) -> None:
    from wcd.eval.store import read_lines

    q = S.selection_quality(read_lines(results / "episodes.jsonl"))
    corr = q["correlation"]["wcd"]
    assert corr["surprisal"][0] == pytest.approx(1.0)
    assert corr["effort"][0] == pytest.approx(-1.0)
    assert corr["imagined_vs_executed"][0] == pytest.approx(1.0)
    assert "predictor" not in corr
    reg = q["regret"]["wcd"]
    # chosen index 0 (regret 0) on even seeds, index 3 (regret 3) on odd seeds: mean 1.5
    assert reg["regret"][0] == pytest.approx(1.5)
    assert reg["random_regret"][0] == pytest.approx(1.5)  # mean(1..4) - 1
    assert reg["top1"][0] == pytest.approx(0.5) and reg["chance_top1"][0] == pytest.approx(0.25)
    assert reg["regret"][3] == 90  # 30 episodes x 3 steps


def test_early_error_quartiles_rank_failures_last(results: Path) -> None:
    from wcd.eval.store import read_lines

    early = S.early_error_quartiles(read_lines(results / "episodes.jsonl"))
    # 30 WCD episodes (Base has no decisions): error grows with the seed, and so do failures
    assert early["episodes"] == 30
    rates = [q["rate"] for q in early["quartiles"]]
    assert rates == sorted(rates) and rates[0] < rates[-1]
    # the lowest-error quartile (seeds 0-1 of each task, 8 episodes) holds successes only
    assert early["quartiles"][0]["k"] == 0 and early["quartiles"][0]["n"] == 8
    assert early["score_failed_mean"] > early["score_succeeded_mean"]


def test_latency_split(results: Path) -> None:
    from wcd.eval.store import read_lines

    rows = A.latency(read_lines(results / "episodes.jsonl"))
    (row,) = [r for r in rows if r["variant"] == "wcd"]
    assert row["sampling"] == pytest.approx(0.5) and row["surprisal"] == pytest.approx(0.25)
    assert row["decision"] == pytest.approx(0.75)
    # WCD before warm-up needs surprisal and effort: sampling + surprisal
    assert row["own"] == pytest.approx(0.75)


def test_counterfactual_regret_recomputes_each_rule(results: Path) -> None:
    from wcd.eval.store import read_lines

    cf = S.counterfactual_regret(read_lines(results / "episodes.jsonl"))
    # hindsight [1, 2, 3, 4]: surprisal = hindsight picks the best, effort = -hindsight the worst
    assert cf["surprisal"][0] == pytest.approx(0.0)
    assert cf["action"][0] == pytest.approx(3.0)
    assert cf["oracle"][0] == pytest.approx(0.0)
    assert cf["random"][0] == pytest.approx(1.5)
    assert cf["predictor"][0] == pytest.approx(1.5)  # pre-warm: a uniform pick
    # WCD pre-warm with lambda 0.5: z(surprisal) + z(-surprisal) = 0 for all, argmin = first
    assert cf["wcd"][0] == pytest.approx(0.0)


@pytest.mark.parametrize("rule", ["action", "surprisal", "predictor", "wcd", "oracle"])
def test_rule_choice_is_the_live_selectors_choice(rule: str) -> None:
    from tests.test_record import live_records
    from wcd.select import make_selector

    records = live_records(rule)
    assert {r.phase for r in records} == {"pre-warm", "post-warm"}
    for r in records:
        # the sweep's JSON line of the step, "branch" log included
        line = json.loads(json.dumps(r.to_dict() | {"branch": {"real_spread": 0.0}}))
        if make_selector(rule).uniform(r.warm):
            assert S.rule_choice(line, rule) is None  # Predictor-only before warm-up
        else:
            assert S.rule_choice(line, rule) == r.chosen


@pytest.mark.parametrize("rule", ["random", "predictor"])
def test_random_picks_replay_from_the_episode_seed(rule: str) -> None:
    """A random pick is not in the record, but the episode's draws replay in step order from
    the planner's selection generator."""
    import torch

    from tests.test_record import live_records
    from wcd.base.seeds import derive_seed
    from wcd.record import StepRecord
    from wcd.select import make_selector

    records = live_records(rule, n=8, seed=7)
    generator = torch.Generator().manual_seed(derive_seed(7, "selection"))
    selector = make_selector(rule)
    for r in records:
        back = StepRecord.from_dict(json.loads(json.dumps(r.to_dict())))
        assert selector.choose(back.step_scores(), back.lam, back.warm, generator).index == r.chosen
        expected = None if selector.uniform(r.warm) else r.chosen
        assert S.rule_choice(back.to_dict(), rule) == expected


def test_headroom_and_capture_are_paired_over_the_episodes_all_variants_ran() -> None:
    # per task: Base k, Random-N k, the progress oracle k, WCD k (the first k seeds succeed)
    ks = {"base": 2, "random": 3, "oracle-progress": 7, "wcd": 5}
    lines = [
        {
            "task": task,
            "scene": "hard",
            "variant": v,
            "n": 1 if v == "base" else 4,
            "seed": seed,
            "success": seed < k,
        }
        for v, k in ks.items()
        for task in ("a", "b")
        for seed in range(10)
    ]
    h = A.headroom(lines, "hard", 4)
    assert h is not None and h["n"] == 4
    assert h["headroom"]["diff"] == pytest.approx(0.5) and h["headroom"]["n"] == 20
    assert h["headroom"]["lo"] > 0  # 10 of 20 pairs won, none lost
    wcd = h["capture"]["wcd"]
    assert wcd["capture"] == pytest.approx((0.5 - 0.3) / (0.7 - 0.3)) and wcd["n"] == 20
    assert wcd["lo"] < wcd["capture"] < wcd["hi"]
    assert h["capture"]["random"]["capture"] == pytest.approx(0.0)
    assert set(h["capture"]) == {"random", "wcd"}
    # without the oracle there is no headroom to speak of
    assert A.headroom([e for e in lines if e["variant"] != "oracle-progress"], "hard", 4) is None


def test_n_scaling_gives_each_variants_rate_and_paired_gain_at_every_n() -> None:
    # the first k seeds of 10 succeed: Base 3; Random-N 3 at both N; WCD 4 at N = 2, 8 at N = 4
    ks = {("base", 1): 3, ("random", 2): 3, ("random", 4): 3, ("wcd", 2): 4, ("wcd", 4): 8}
    lines = [
        {"task": "a", "scene": "hard", "variant": v, "n": n, "seed": seed, "success": seed < k}
        for (v, n), k in ks.items()
        for seed in range(10)
    ]
    points = A.n_scaling(lines, "hard")
    assert [p["N"] for p in points["wcd"]] == [1, 2, 4]  # N = 1 is Base
    assert [p["rate"] for p in points["wcd"]] == pytest.approx([0.3, 0.4, 0.8])
    gains = A.n_scaling_differences(lines, "hard")
    assert list(gains) == ["random", "wcd"] and sorted(gains["wcd"]) == [2, 4]
    assert gains["random"][4]["diff"] == pytest.approx(0.0)
    assert gains["wcd"][2]["diff"] == pytest.approx(0.1) and gains["wcd"][4]["diff"] == 0.5
    assert gains["wcd"][4]["n"] == 10 and gains["wcd"][4]["lo"] > 0  # 5 won, none lost
    assert A.n_scaling_differences(lines, "easy") == {}
