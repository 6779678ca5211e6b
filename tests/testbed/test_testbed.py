"""The branch-outcome testbed, built for real on a small set, then scored offline."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from wcd.eval.config import SweepConfig, episode_seed
from wcd.planner import PlannerConfig
from wcd.testbed.build import build_testbed, states_path
from wcd.testbed.config import TestbedConfig
from wcd.testbed.score import rule_picks, score_states
from wcd.testbed.store import load_states
from wcd.wam.tiny import REFERENCE_DIR

pytestmark = [
    pytest.mark.skipif(
        not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
    ),
    pytest.mark.integration,  # builds a testbed: real simulators in loops
]

SMALL = TestbedConfig(
    tasks="drawer-close", scenes=("hard",), episodes=2, steps=(0, 2), n=3, max_steps=40
)


def built(tmp_path_factory, name: str, config: TestbedConfig) -> Path:
    """A testbed of `config` built in a fresh folder, on one thread."""
    root = tmp_path_factory.mktemp(name)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        build_testbed(config, root, workers=1, progress=False)
    finally:
        torch.set_num_threads(threads)
    return root


@pytest.fixture(scope="module")
def testbed(tmp_path_factory) -> Path:
    return built(tmp_path_factory, "testbed", SMALL)


def test_every_state_holds_its_branches_and_branch_zero_is_the_base_episode(testbed) -> None:
    states = load_states(testbed)
    assert [s.line["step"] for s in states] == [0, 2, 0, 2]
    for s in states:
        assert s.n == 3 and len(s.line["branches"]) == 3 and s.record.chosen == 0
        # candidate 0 is Base's own sample, finished by Base: the episode the testbed ran
        assert s.line["branches"][0]["success"] == s.line["base_success"]
        assert s.line["branches"][0]["steps"] == s.line["base_steps"]
        assert s.array("video").shape == (3, 2, 4, 8, 8)
        assert s.array("real").shape == (3, 2, 4, 8, 8)
        assert s.array("actions").shape == (3, 8, 4)
        assert np.isfinite(s.progress).all()
        # the privileged hindsight error is the imagination against the stored real latents
        err = ((s.array("video") - s.array("real")) ** 2).mean(axis=(2, 3, 4)).mean(axis=1)
        assert np.allclose(err, s.record.scores["hindsight"], rtol=1e-4)


def test_scoring_matches_the_picks_and_the_branch_outcomes(testbed) -> None:
    states = load_states(testbed)
    result = score_states(states)
    assert result["states"] == 4
    picks = [rule_picks(s)["oracle-progress"][0] for s in states]
    assert picks == [int(np.argmax(s.progress)) for s in states]
    # the gain of a rule is its pick's eventual success minus the branches' mean
    gains = [s.success[p] - s.success.mean() for s, p in zip(states, picks, strict=True)]
    assert result["rules"]["oracle-progress"]["gain"]["mean"] == pytest.approx(np.mean(gains))
    # the progress oracle's score is the progress itself: a perfect rank correlation
    assert result["rules"]["oracle-progress"]["spearman_progress"]["mean"] == pytest.approx(1.0)
    assert set(result["outcomes"]) == {"hard"} and result["outcomes"]["hard"]["states"] == 4
    # the live planner records the coherence: a rule wherever it is no uniform draw (step 0)
    assert [s.line["step"] for s in states[:2]] == [0, 2]
    assert "coherence" not in rule_picks(states[0]) and "coherence" in rule_picks(states[1])
    assert states[0].record.scores["coherence"] == [0.0] * 3


def test_a_build_resumes_by_group_and_refuses_another_config(testbed) -> None:
    before = states_path(testbed, "drawer-close", "hard").stat().st_mtime_ns
    summary = build_testbed(SMALL, testbed, workers=1, progress=False)
    assert summary["built"] == {}  # nothing left to do
    assert states_path(testbed, "drawer-close", "hard").stat().st_mtime_ns == before
    with pytest.raises(ValueError, match="another testbed"):
        build_testbed(TestbedConfig(tasks="reach", n=3), testbed, progress=False)
    assert json.loads((testbed / "testbed.json").read_text())["n"] == 3


def test_a_testbed_whose_checkpoint_now_holds_other_weights_is_refused(testbed, tmp_path) -> None:
    """Its stored candidates are another backbone's latents: resuming the build or loading the
    backbone for a head or verifier would mix two latent spaces."""
    import shutil

    from wcd.testbed.store import testbed_backbone, testbed_weights
    from wcd.wam.tiny.checkpoint import weights_digest

    stored = json.loads((testbed / "testbed.json").read_text())
    assert stored["backbone_sha256"] == weights_digest(None) == testbed_weights(testbed)
    assert testbed_backbone(testbed).weights_sha256 == weights_digest(None)
    moved = tmp_path / "moved"
    shutil.copytree(testbed, moved)
    (moved / "testbed.json").write_text(json.dumps({**stored, "backbone_sha256": "9" * 64}))
    with pytest.raises(ValueError, match="built on the backbone with weights sha256 999999"):
        build_testbed(SMALL, moved, workers=1, progress=False)
    with pytest.raises(ValueError, match="now holds"):
        testbed_backbone(moved)
    assert testbed_weights(moved) == "9" * 64


def test_a_testbed_from_before_the_digests_names_the_reference_of_then(testbed, tmp_path) -> None:
    """Stored with checkpoint None before the weights digest was: built on v2, which scoring
    loads, and which a build on today's reference may not continue."""
    import shutil

    from wcd.testbed.store import testbed_backbone, testbed_checkpoint, testbed_weights
    from wcd.wam.tiny.checkpoint import weights_digest

    old = tmp_path / "old"
    shutil.copytree(testbed, old)
    stored = json.loads((old / "testbed.json").read_text())
    del stored["backbone_sha256"]
    (old / "testbed.json").write_text(json.dumps(stored))
    assert testbed_checkpoint(old) == "mt10" and testbed_weights(old) == weights_digest("mt10")
    assert testbed_backbone(old).weights_sha256 == weights_digest("mt10")
    with pytest.raises(ValueError, match="was built on the backbone"):
        build_testbed(SMALL, old, workers=1, progress=False)


def test_not_a_testbed_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="not a testbed"):
        load_states(tmp_path)


def test_building_on_a_missing_checkpoint_is_a_clear_error(tmp_path, capsys) -> None:
    from wcd.cli import main

    args = ["testbed", "build", "--out", str(tmp_path / "tb"), "--no_progress"]
    assert main([*args, "--testbed.checkpoint", str(tmp_path / "none")]) == 2
    assert "no TinyWAM checkpoint" in capsys.readouterr().err


def test_testbed_seeds_are_disjoint_from_the_sweeps_and_between_splits() -> None:
    tasks, sweep = ("drawer-close", "reach"), SweepConfig()
    evaluated = {
        episode_seed(sweep, t, sc, 0, i)
        for t in tasks
        for sc in ("easy", "hard")
        for i in range(500)
    }
    for split in ("tune", "test"):
        cfg = TestbedConfig(split=split)
        mine = {
            cfg.episode_seed(t, sc, i) for t in tasks for sc in ("easy", "hard") for i in range(50)
        }
        assert not mine & evaluated
    tune, test = TestbedConfig(split="tune"), TestbedConfig(split="test")
    assert tune.episode_seed("reach", "hard", 0) != test.episode_seed("reach", "hard", 0)
    with pytest.raises(ValueError, match="split"):
        TestbedConfig(split="eval")


def test_the_score_command_prints_every_rule_and_writes_the_metrics(
    testbed, tmp_path, capsys
) -> None:
    from wcd.cli import main

    out = tmp_path / "score.json"
    assert main(["testbed", "score", str(testbed), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 states" in text and "oracle-progress (privileged)" in text and "motion " in text
    assert json.loads(out.read_text())["states"] == 4
    assert main(["testbed", "score", str(tmp_path / "nothing")]) == 2
    assert "not a testbed" in capsys.readouterr().err


PER_STEP = TestbedConfig(
    tasks="drawer-close",
    scenes=("hard",),
    episodes=2,
    outcome="chunk",
    then_base=1,
    n=3,
    max_steps=40,
    planner=PlannerConfig(score_lookahead=True),
)


@pytest.fixture(scope="module")
def per_step(tmp_path_factory) -> Path:
    return built(tmp_path_factory, "per-step", PER_STEP)


@pytest.fixture(scope="module")
def per_step_test(tmp_path_factory) -> Path:
    """The same per-step testbed on the test split's seeds (other episodes)."""
    config = dataclasses.replace(PER_STEP, split="test", episodes=1, then_base=0)
    return built(tmp_path_factory, "per-step-test", config)


def test_a_per_step_testbed_holds_every_decision_and_each_chunks_progress(per_step) -> None:
    states = load_states(per_step)
    for episode in (0, 1):  # 40 steps, chunks of 8: five decisions, unless the task succeeds
        steps = [s.line["step"] for s in states if s.line["episode"] == episode]
        assert steps == list(range(len(steps))) and 1 <= len(steps) <= 5
    for s in states:
        assert not s.finished and s.lookahead is not None and s.n == 3
        assert "success" not in s.line["branches"][0]
        assert s.array("real").shape == (3, 2, 4, 8, 8) and s.array("state").shape == (4,)
        err = ((s.array("video") - s.array("real")) ** 2).mean(axis=(2, 3, 4)).mean(axis=1)
        assert np.allclose(err, s.record.scores["hindsight"], rtol=1e-4)
        with pytest.raises(ValueError, match="per-step"):
            _ = s.success
    # candidate 0 is what the episode executed, and the Base chunk after it is the episode's
    # next chunk: its lookahead progress is the next state's chunk progress of candidate 0 (to
    # float rounding: the planner samples N candidates in one batch, Base one)
    for now, later in itertools.pairwise(states):
        if later.line["step"] == 0:
            continue  # the next episode
        if not any(b["chunk_success"] for b in now.line["branches"]):
            assert now.lookahead[0] == pytest.approx(later.progress[0], rel=1e-4)
    assert not np.allclose(states[1].lookahead, states[1].progress)


def test_a_per_step_testbed_scores_rules_by_the_progress_they_pick(per_step) -> None:
    states = load_states(per_step)
    result = score_states(states)
    assert result["per_step"] and result["states"] == len(states)
    oracle = result["rules"]["oracle-progress"]
    best = [s.progress.max() - s.progress.mean() for s in states]
    assert oracle["progress_gain"]["mean"] == pytest.approx(np.mean(best))
    assert "gain" not in oracle and "spearman_success" not in oracle
    picks = [rule_picks(s)["magnitude"][0] for s in states]
    ahead = [s.lookahead[p] - s.lookahead.mean() for s, p in zip(states, picks, strict=True)]
    assert result["rules"]["magnitude"]["lookahead_gain"]["mean"] == pytest.approx(np.mean(ahead))
    assert result["outcomes"]["hard"]["progress_spread"] == pytest.approx(
        np.median([np.ptp(s.progress) for s in states])
    )


def test_a_testbed_that_scored_the_lookahead_rates_the_lookahead_rule(per_step, testbed) -> None:
    states = load_states(per_step)
    result = score_states(states)
    picks = [rule_picks(s)["lookahead-motion"][0] for s in states]
    assert picks == [int(np.argmin(s.record.scores["lookahead_motion"])) for s in states]
    gains = [s.progress[p] - s.progress.mean() for s, p in zip(states, picks, strict=True)]
    rated = result["rules"]["lookahead-motion"]["progress_gain"]["mean"]
    assert rated == pytest.approx(np.mean(gains))
    # its horizon's motion is not the first chunk's
    assert any(s.record.scores["lookahead_motion"] != s.record.scores["motion"] for s in states)
    assert "lookahead-motion" not in rule_picks(load_states(testbed)[1])  # not recorded there


def test_per_step_settings_are_refused_where_they_mean_nothing() -> None:
    with pytest.raises(ValueError, match='outcome "chunk"'):
        TestbedConfig(then_base=1)
    with pytest.raises(ValueError, match='steps is a setting of outcome "episode"'):
        TestbedConfig(outcome="chunk", steps=(3, 5))
    with pytest.raises(ValueError, match="every"):
        TestbedConfig(outcome="chunk", every=0)
    with pytest.raises(ValueError, match="outcome"):
        TestbedConfig(outcome="success")  # type: ignore[arg-type]
    assert [TestbedConfig(outcome="chunk", every=3).branches_at(k) for k in range(4)] == [
        True,
        False,
        False,
        True,
    ]


def test_the_probe_command_writes_a_verifier_that_the_score_command_reads(
    per_step, per_step_test, tmp_path, capsys
) -> None:
    from wcd.cli import main

    out, metrics = tmp_path / "v.safetensors", tmp_path / "probe.json"
    args = ["testbed", "probe", str(per_step), "--test", str(per_step_test), "--out", str(out)]
    assert main([*args, "--verifier.epochs", "2", "--json", str(metrics)]) == 0
    text = capsys.readouterr().out
    assert "probe: trained on" in text and "test hard" in text
    assert len(json.loads(metrics.read_text())["history"]) == 2
    # the verifier names the weights of the backbone whose candidates it learned
    from wcd.wam.tiny.checkpoint import weights_digest

    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["backbone_sha256"] == weights_digest(None)
    assert meta["tune_episodes"] == sorted({s.episode for s in load_states(per_step)})
    assert main(["testbed", "score", str(per_step_test), "--verifier", str(out)]) == 0
    assert "verifier (trained on rewards)" in capsys.readouterr().out
    # scored on the episodes it learned from, its numbers would be training-set numbers
    assert main(["testbed", "score", str(per_step), "--verifier", str(out)]) == 2
    assert "training episodes" in capsys.readouterr().err
    assert (
        main(["testbed", "probe", str(per_step), "--test", str(per_step), "--out", str(out)]) == 2
    )
    assert "training episodes" in capsys.readouterr().err
    # the eventual-success testbed is not the probe's
    assert main(["testbed", "probe", str(per_step), "--test", str(tmp_path / "none")]) == 2
    assert "not a testbed" in capsys.readouterr().err


def test_the_testbed_episodes_are_base_whatever_exploration_the_planner_names() -> None:
    explored = TestbedConfig(planner=PlannerConfig(exploration=0.3)).planner_config()
    assert explored.exploration == 0.0 and explored.selector == "first"
