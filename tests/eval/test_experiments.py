"""Named sweeps: each is the command line of the docs it replaced, fingerprint and all."""

from __future__ import annotations

import argparse
import shlex

import pytest

from wcd.cli import main
from wcd.commands.eval import EvalArgs, add_arguments, eval_args
from wcd.config import normalize_options
from wcd.eval.experiments import (
    EXPERIMENTS,
    REFERENCE_HEAD,
    V2,
    V2_HEAD,
    V2_PROTOCOL,
    WORKSPACE,
    WORKSPACE_PROTOCOL,
    WORKSPACE_VERIFIER,
)

LEAN = "--sweep.hindsight_all false --sweep.score_all false --sweep.pilot_seeds 0"
MT10_HARD = "--sweep.tasks mt10 --sweep.scenes hard"
V2_PIN = f"--sweep.checkpoint {V2}"

# name -> the command line's --sweep options as docs/results/sweeps.md, evaluation.md and
# model-card.md gave them before the name replaced them
REPLACED = {
    "mt10-hard": f"{MT10_HARD} --sweep.episodes 20 --sweep.n 8 --sweep.hindsight_all false",
    "scaling-hard": "--sweep.tasks button-press-topdown,door-open --sweep.scenes hard "
    "--sweep.episodes 8 --sweep.n 2,4 --sweep.variants base,random,wcd "
    "--sweep.hindsight_all false --sweep.pilot_seeds 0",
    "mt10-scaling": "--sweep.n 2,4,6,8 --sweep.variants base,random,action,predictor,wcd",
    "quick": "--sweep.tasks drawer-close,reach --sweep.episodes 3 --sweep.n 2,4 "
    "--sweep.max_steps 60",
    "magnitude": f"{MT10_HARD} --sweep.variants base,random,magnitude,oracle-progress "
    f"--sweep.n 8 --sweep.episodes 4 {LEAN}",
    "magnitude-confirm": f"{MT10_HARD} --sweep.variants base,random,magnitude --sweep.n 8 "
    f"--sweep.episodes 10 {LEAN}",
    "mt10-hard-100": f"{MT10_HARD} --sweep.variants base,random,wcd,magnitude,oracle-progress "
    f"--sweep.n 8 --sweep.episodes 10 {LEAN}",
    "oracles-v2": f"{MT10_HARD} {V2_PIN} --sweep.variants base,oracle,oracle-progress --sweep.n 8 "
    f"--sweep.episodes 8 {LEAN}",
    "v2-hard": f"{MT10_HARD} {V2_PIN} --sweep.variants base,random,wcd,demo-progress,wcd-progress,motion,"
    f"oracle,oracle-progress --sweep.n 8 --sweep.episodes 20 {LEAN} "
    f"--sweep.planner.progress_head {V2_HEAD}",
    "v2-easy": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes easy --sweep.variants "
    f"base,random,wcd,motion,oracle-progress --sweep.n 8 --sweep.episodes 10 {LEAN} "
    f"--sweep.planner.progress_head {V2_HEAD}",
    "protocol-v2": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes protocol --sweep.protocol {V2_PROTOCOL} "
    f"--sweep.variants base,random,wcd --sweep.n 8 --sweep.episodes 143 {LEAN}",
    "protocol-v2-ablation": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {V2_PROTOCOL} --sweep.variants base,random,action,surprisal,"
    f"predictor,wcd,oracle-progress --sweep.n 8 --sweep.episodes 43 {LEAN}",
    "protocol-v2-scaling": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {V2_PROTOCOL} --sweep.variants base,random,wcd --sweep.n 2,4,16 "
    f"--sweep.episodes 43 {LEAN}",
    "protocol-v2-progress-predictor": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {V2_PROTOCOL} --sweep.variants base,random,predictor,wcd "
    f"--sweep.n 8 --sweep.episodes 43 {LEAN} --sweep.planner.progress_head {V2_HEAD} "
    "--sweep.planner.predictor.target demo-progress",
    "protocol-v2-progress-confirm": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {V2_PROTOCOL} --sweep.variants base,random,wcd --sweep.n 8 "
    f"--sweep.episodes 100 --sweep.seed 1 {LEAN} --sweep.planner.progress_head {V2_HEAD} "
    "--sweep.planner.predictor.target demo-progress",
    "protocol-workspace": f"--sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {WORKSPACE_PROTOCOL} --sweep.checkpoint {WORKSPACE} "
    f"--sweep.variants base,random,wcd --sweep.n 8 --sweep.episodes 143 {LEAN}",
    "protocol-workspace-ablation": f"--sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {WORKSPACE_PROTOCOL} --sweep.checkpoint {WORKSPACE} "
    "--sweep.variants base,random,action,surprisal,predictor,wcd,oracle-progress,motion,oracle "
    f"--sweep.n 8 --sweep.episodes 72 {LEAN}",
    "protocol-workspace-scaling": f"--sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {WORKSPACE_PROTOCOL} --sweep.checkpoint {WORKSPACE} "
    "--sweep.variants base,random,wcd,oracle-progress --sweep.n 2,4,16 "
    f"--sweep.episodes 43 {LEAN}",
    "selection-workspace": f"--sweep.tasks mt10 --sweep.scenes protocol "
    f"--sweep.protocol {WORKSPACE_PROTOCOL} --sweep.checkpoint {WORKSPACE} "
    "--sweep.variants base,random,magnitude,verifier --sweep.n 8 --sweep.episodes 100 "
    f"--sweep.seed 1 {LEAN} --sweep.planner.verifier {WORKSPACE_VERIFIER}",
    "standard-v2": f"{V2_PIN} --sweep.tasks mt10 --sweep.scenes easy,hard --sweep.variants base,random,wcd "
    f"--sweep.n 8 --sweep.episodes 50 {LEAN}",
    "standard-workspace": f"--sweep.checkpoint {WORKSPACE} --sweep.tasks mt10 --sweep.scenes "
    f"easy,hard --sweep.variants base,random,wcd --sweep.n 8 --sweep.episodes 50 {LEAN}",
    "reward-free": "--sweep.variants base,random,demo-progress,wcd-progress,coherence "
    f"--sweep.planner.progress_head {REFERENCE_HEAD}",
}

FINGERPRINTS = {
    "mt10-hard": "c7c4312416a3b5a9",
    "scaling-hard": "a8754eff49382006",
    "mt10-scaling": "e5a1729c3d98a8a7",
    "quick": "52da678c8984bb04",
    "magnitude": "b0474ca3df55775d",
    "magnitude-confirm": "7f1bf441063e16e5",
    "mt10-hard-100": "6a5aba4ba21b226b",
    "oracles-v2": "628a1a48402ceadc",
    "v2-hard": "0a03ce603e5cdb29",
    "v2-easy": "cf7bfbdf671ed6d5",
    "protocol-v2": "45aa0289eae6baa7",
    "protocol-v2-ablation": "9920312f3808f43d",
    "protocol-v2-scaling": "20290934dacfde54",
    "protocol-v2-progress-predictor": "7db7dc086a56ec33",
    "protocol-v2-progress-confirm": "ecc7b0d01a803a7f",
    "protocol-workspace": "240492d9cc6fe984",
    "protocol-workspace-ablation": "eaf5c11577cf2587",
    "protocol-workspace-scaling": "de2055fd5998b372",
    "selection-workspace": "d31f3af0424af48e",
    "standard-v2": "e34221b3aae219c7",
    "standard-workspace": "83e694ab42492cf6",
    "reward-free": "98d443911fc9bb8c",
}
"""The fingerprints those command lines gave when the names replaced them: their results folders
resume under the names as long as these hold. The v2 sweeps' changed once, when they came to
name v2 (``--sweep.checkpoint mt10``) as the reference moved on, and so did ``reward-free``'s,
whose head is the new reference's. ``protocol-workspace-ablation``'s changed when its folder
grew from 43 to 72 episodes per task and by `motion` and Oracle-N (the episode count and the
variants are part of a fingerprint)."""


def parsed(line: str) -> EvalArgs:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return eval_args(parser.parse_args(normalize_options(["--out", "runs/x", *shlex.split(line)])))


def test_every_named_sweep_is_recorded_here() -> None:
    assert set(EXPERIMENTS) == set(REPLACED) == set(FINGERPRINTS)


@pytest.mark.parametrize("name", sorted(REPLACED))
def test_a_named_sweep_has_the_fingerprint_of_the_command_line_it_replaced(name) -> None:
    named = parsed(f"--config {name}").sweep
    assert named == EXPERIMENTS[name].sweep
    assert named.fingerprint() == parsed(REPLACED[name]).sweep.fingerprint()
    assert named.fingerprint() == FINGERPRINTS[name]


def test_options_override_a_named_sweep() -> None:
    sweep = parsed("--config v2-hard --sweep.episodes 2 --sweep.planner.lambda_base 0.3").sweep
    base = EXPERIMENTS["v2-hard"].sweep
    assert sweep.episodes == 2 and sweep.planner.lambda_base == 0.3
    assert sweep.variants == base.variants and sweep.planner.progress_head == V2_HEAD


def test_list_configs_and_an_unknown_name(capsys) -> None:
    assert main(["eval", "--list_configs"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(EXPERIMENTS)
    assert all(len(line.split(maxsplit=1)) == 2 for line in lines)  # each with a description
    assert main(["eval", "--config", "nope", "--out", "runs/x"]) == 2
    assert "no named sweep 'nope'" in capsys.readouterr().err
    assert main(["eval", "--config", "quick"]) == 2
    assert "--out is required" in capsys.readouterr().err


def test_none_on_the_command_line_sets_a_named_sweeps_field_to_none() -> None:
    named = EXPERIMENTS["protocol-v2-progress-confirm"].sweep
    assert named.checkpoint is not None and named.planner.progress_head is not None
    args = parsed(
        "--config protocol-v2-progress-confirm --sweep.checkpoint None "
        "--sweep.planner.progress_head None"
    ).sweep
    assert args.checkpoint is None and args.planner.progress_head is None
    # an option not given keeps the named sweep's value
    assert parsed("--config protocol-v2-progress-confirm").sweep.checkpoint == named.checkpoint
