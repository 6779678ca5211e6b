"""benchmarks/proposal_testbeds.py on real per-step testbeds: what it pairs and what it refuses."""

from __future__ import annotations

import dataclasses
import re

import pytest

from tests.testbed.test_testbed import PER_STEP, built
from wcd.planner import PlannerConfig
from wcd.wam.tiny import REFERENCE_DIR

pytestmark = [
    pytest.mark.skipif(
        not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
    ),
    pytest.mark.integration,  # builds testbeds: real simulators in loops
]

SMALL = dataclasses.replace(PER_STEP, episodes=3, then_base=0, planner=PlannerConfig())


@pytest.fixture(scope="module")
def tune(tmp_path_factory):
    return built(tmp_path_factory, "tune", SMALL)


def test_one_testbed_against_itself_keeps_all_its_headroom(proposal_testbeds, tune, capsys):
    assert (
        proposal_testbeds.main([f"independent={tune}", f"again={tune}", "--held_out", "0.34"]) == 0
    )
    out = capsys.readouterr().out
    gains = re.findall(r"oracle gain ([+-][0-9.]+)", out)
    assert len(gains) == 2 and gains[0] == gains[1] and float(gains[0]) > 0
    assert "ratio oracle_gain_again_over_independent 1.000" in out


def test_testbeds_that_cannot_be_paired_are_refused(
    proposal_testbeds, tune, tmp_path_factory, capsys
):
    other = built(tmp_path_factory, "test", dataclasses.replace(SMALL, split="test", episodes=1))
    cases = [
        ([f"a={tune}", f"b={other}"], "different splits"),
        ([f"a={tune}", f"a={tune}"], "named twice"),
        ([f"a={tune}", f"b={tune}", "--held_out", "1.0"], "--held_out must be"),
        ([f"a={tune}", f"b={tune}", "--held_out", "0.9"], "needs at least 2"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit):
            proposal_testbeds.main(argv)
        assert message in capsys.readouterr().err
