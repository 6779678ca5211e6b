"""`wcd demo` and `wcd train` end to end (short runs)."""

from __future__ import annotations

import json

import pytest

from wcd.cli import main
from wcd.wam.tiny import REFERENCE_DIR
from wcd.wam.tiny.checkpoint import WEIGHTS_FILE


@pytest.mark.integration
@pytest.mark.skipif(not (REFERENCE_DIR / WEIGHTS_FILE).exists(), reason="no reference checkpoint")
def test_demo_runs_both_planners_and_writes_a_picture_per_episode(tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib")
    rc = main(
        [
            "demo",
            "--tasks",
            "drawer-close",
            "--scenes",
            "hard",
            "--seeds",
            "3",
            "--selectors",
            "wcd,demo-progress",
            "--n",
            "2",
            "--max_steps",
            "16",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "drawer-close" in out and "wcd (N=2)" in out and "demo-progress (N=2)" in out
    # one row per scene, one "successes/episodes, seconds" cell per planner
    row = next(line for line in out.splitlines() if line.startswith("hard "))
    assert row.split()[1] == "1" and row.count("/1,") == 3
    # demo-progress read the head shipped beside the reference's weights
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "drawer-close-hard-3-base.png",
        "drawer-close-hard-3-demo-progress.png",
        "drawer-close-hard-3-wcd.png",
    ]


def test_demo_refuses_bad_selectors_before_running(tmp_path, capsys) -> None:
    if not (REFERENCE_DIR / WEIGHTS_FILE).exists():
        pytest.skip("no reference checkpoint")
    for bad in ("wcd,wcd", "base", "best", "", "random,oracle-progress"):
        assert main(["demo", "--selectors", bad, "--out", str(tmp_path)]) == 2, bad
    err = capsys.readouterr().err
    assert "--selectors" in err and "'best'" in err and "reads the simulator" in err
    missing = tmp_path / "none.safetensors"
    args = ["demo", "--selectors", "demo-progress", "--progress_head", str(missing)]
    assert main([*args, "--out", str(tmp_path)]) == 2
    assert "none.safetensors" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.png"))


def test_demo_refuses_a_task_the_model_does_not_know(tmp_path, capsys) -> None:
    if not (REFERENCE_DIR / WEIGHTS_FILE).exists():
        pytest.skip("no reference checkpoint")
    assert main(["demo", "--tasks", "assembly", "--out", str(tmp_path)]) == 2
    assert "not on assembly" in capsys.readouterr().err
    # a task set, as wcd eval's --sweep.tasks takes it
    assert main(["demo", "--tasks", "mt50", "--out", str(tmp_path)]) == 2
    assert "not on assembly" in capsys.readouterr().err


def test_train_refuses_a_missing_dataset_and_an_existing_run(tmp_path, capsys) -> None:
    assert main(["train", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "r")]) == 2
    assert "cannot read the dataset" in capsys.readouterr().err
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "train_state.json").write_text(json.dumps({}))
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.parametrize("verb", ["train", "demo"])
def test_help_lists_the_options(verb, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([verb, "--help"])
    assert exc.value.code == 0
    assert "--out" in capsys.readouterr().out


def test_demo_and_client_refuse_a_bad_budget_or_seed_and_pass_the_budget_on(
    tmp_path, capsys
) -> None:
    from wcd.cli import step_budget
    from wcd.rollout.agents import make_env
    from wcd.testing.tiny import random_tiny_wam

    for verb in (["demo", "--out", str(tmp_path)], ["client", "--port", "9"]):
        assert main([*verb, "--max_steps", "0"]) == 2
        assert "--max_steps must be >= 1" in capsys.readouterr().err
        assert main([*verb, "--seeds", "3,-1"]) == 2
        assert "--seeds takes one or more seeds >= 0" in capsys.readouterr().err
    # a budget beyond the environment's default reaches the environment (it used to stop at 300)
    env = make_env(random_tiny_wam(("reach",)), "reach", **step_budget(500))
    assert env.config.max_steps == 500
    assert make_env(random_tiny_wam(("reach",)), "reach").config.max_steps == 300
    assert not list(tmp_path.glob("*.png"))
    from wcd.rollout.loop import run_episode

    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        run_episode(None, env, 0, max_steps=0)  # type: ignore[arg-type]
