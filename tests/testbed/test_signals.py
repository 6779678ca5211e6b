"""Signals of the stored latents: the demonstration progress on a hand-written testbed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.scores.test_demo_progress import monotone_head
from wcd.config import stored_dict
from wcd.scores.demo_progress import ProgressHeadConfig, save_progress_head
from wcd.testbed.build import CONFIG, arrays_path, states_path
from wcd.testbed.config import TestbedConfig
from wcd.testbed.score import rule_picks, score_states
from wcd.testbed.signals import demo_progress_signal
from wcd.testbed.store import load_states
from wcd.wam.tiny import REFERENCE_DIR

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
)

LAST = [0.2, 0.9, 0.5]
"""Per candidate: the level of its last imagined frame (the first frames run the other way)."""


def reference_tasks() -> tuple[str, ...]:
    return tuple(json.loads((REFERENCE_DIR / "config.json").read_text())["model"]["tasks"])


def write_testbed(root: Path, task: str = "reach", states: int = 2) -> Path:
    """A testbed of `states` decision states of 3 candidates in the reference's latent shape,
    as `wcd testbed build` lays it out, every branch succeeding but candidate 1's."""
    (root / "states").mkdir(parents=True)
    (root / "arrays").mkdir()
    config = TestbedConfig(tasks=task, scenes=("hard",), n=3)
    (root / CONFIG).write_text(json.dumps(stored_dict(config)))
    lines, arrays = [], {}
    for i in range(states):
        video = np.zeros((3, 2, 4, 8, 8), np.float32)
        for n, level in enumerate(LAST):
            video[n, 0], video[n, 1] = 1.0 - level, level
        arrays[f"{i}/video"] = video
        arrays[f"{i}/real"] = video + 0.1 * (i + 1)
        arrays[f"{i}/actions"] = np.zeros((3, 8, 4), np.float32)
        arrays[f"{i}/last_real"] = np.zeros((4, 8, 8), np.float32)
        scores = {
            "surprisal": [1.0, 2.0, 3.0],
            "effort": [0.1, 0.2, 0.3],
            "hindsight": [0.3, 0.2, 0.1],
            "progress": [0.0, 0.5, 0.2],
        }
        record = dict(step=i + 1, n=3, selector="first", phase="pre-warm", lam=0.5, chosen=0)
        lines.append(
            {
                "id": f"{task}|hard|{i}|1",
                "task": task,
                "scene": "hard",
                "episode": i,
                "seed": i,
                "step": i + 1,
                "n": 3,
                "branches": [{"success": n != 1} for n in range(3)],
                "record": record | {"explored": False, "scores": scores},
            }
        )
    np.savez(arrays_path(root, task, "hard"), **arrays)
    states_path(root, task, "hard").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return root


def test_the_head_reads_the_last_imagined_frames_and_the_selectors_score_on_them(tmp_path):
    states = load_states(write_testbed(tmp_path))
    head = monotone_head(tasks=reference_tasks())
    s = demo_progress_signal(states[0], head)
    assert int(np.argmin(s)) == int(np.argmax(LAST)) == 1
    assert "demo-progress" not in rule_picks(states[0])  # no head, no score
    result = score_states(states, head)
    picks = rule_picks(states[0])
    assert picks["demo-progress"][0] == 1 and "wcd-progress" in picks
    # candidate 1 is the one branch that fails: the pick loses 2/3 against a random pick
    assert result["rules"]["demo-progress"]["gain"]["mean"] == pytest.approx(-2 / 3)
    assert result["rules"]["demo-progress"]["spearman_progress"]["mean"] > 0
    # the old records hold no coherence: the rule is left out rather than guessed
    assert "coherence" not in result["rules"]


def test_the_score_command_takes_a_head_checked_against_the_testbeds_backbone(tmp_path, capsys):
    from wcd.cli import main

    root = write_testbed(tmp_path / "tb")
    good, bad = tmp_path / "good.safetensors", tmp_path / "bad.safetensors"
    save_progress_head(monotone_head(tasks=reference_tasks()), good, ProgressHeadConfig(hidden=8))
    reordered = tuple(reversed(reference_tasks()))
    save_progress_head(monotone_head(tasks=reordered), bad, ProgressHeadConfig(hidden=8))
    assert main(["testbed", "score", str(root), "--progress_head", str(good)]) == 0
    out = capsys.readouterr().out
    assert "demo-progress" in out and "wcd-progress" in out
    assert main(["testbed", "score", str(root), "--progress_head", str(bad)]) == 2
    assert "in this order" in capsys.readouterr().err


def test_the_score_command_scores_wcd_progress_at_each_weight(tmp_path, capsys):
    from wcd.cli import main

    root = write_testbed(tmp_path / "tb")
    head_path = tmp_path / "head.safetensors"
    save_progress_head(
        monotone_head(tasks=reference_tasks()), head_path, ProgressHeadConfig(hidden=8)
    )
    metrics = tmp_path / "metrics.json"
    args = ["testbed", "score", str(root), "--progress_head", str(head_path)]
    assert main([*args, "--progress_weights", "0,100", "--json", str(metrics)]) == 0
    rules = json.loads(metrics.read_text())["rules"]
    # weight 0 is WCD's fused score (candidate 0, a success); a large weight follows the head
    # to candidate 1, the one failing branch
    assert rules["wcd-progress@0"]["gain"]["mean"] == pytest.approx(1 / 3)
    assert rules["wcd"]["gain"]["mean"] == pytest.approx(1 / 3)
    assert rules["wcd-progress@100"]["gain"]["mean"] == pytest.approx(-2 / 3)
    assert "wcd-progress@100" in capsys.readouterr().out
    assert main([*args[:3], "--progress_weights", "1"]) == 2
    assert "needs --progress_head" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # not a number: the parser refuses it
        main([*args, "--progress_weights", "1,x"])
    assert exc.value.code == 2
    assert main([*args, "--progress_weights", "nan"]) == 2
