"""`wcd bench latency`: a short real run on the reference TinyWAM and Meta-World."""

from __future__ import annotations

import math

import pytest

from wcd.bench.cycle import split
from wcd.cli import main
from wcd.wam.tiny import REFERENCE_DIR

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / "model.safetensors").exists(), reason="needs the reference TinyWAM"
)


def test_a_synchronous_update_is_part_of_the_cycle_a_background_one_is_not() -> None:
    observed = {"audit": 0.003, "predictor_train": 0.040}
    nxt = {"next.sampling": 0.1, "next.surprisal": 0.05, "next.predictor_wait": 0.001}
    sync = split({**observed, **nxt}, background=False)
    assert sync["predictor update"] == 0.040 and "predictor update (background)" not in sync
    bg = split({**observed, **nxt}, background=True)
    assert bg["predictor update (background)"] == 0.040 and "predictor update" not in bg
    assert bg["predictor wait"] == 0.001 and bg["divergence"] == 0.05 and bg["audit"] == 0.003


@pytest.mark.integration
def test_the_benchmark_prints_every_ratio(capsys) -> None:
    assert main(["bench", "latency", "--repeats", "2", "--curve", "1,2", "--no-lingbot"]) == 0
    out = capsys.readouterr().out
    ratios = {
        line.split()[1]: float(line.split()[2])
        for line in out.splitlines()
        if line.startswith("ratio ")
    }
    names = (
        "bestof8_over_base",
        "wcd_prewarm_over_bestof8",
        "wcd_postwarm_over_bestof8",
        "oracle_over_bestof8",
        "wcd_prewarm_fast_over_bestof8",
        "wcd_postwarm_deferred_over_bestof8",
        "plain_n1_over_n1",
        "plain_n2_over_n1",
    )
    assert set(names) <= set(ratios)
    assert ratios["plain_n1_over_n1"] == 1.0
    assert all(math.isfinite(v) and v > 0 for v in ratios.values())
    # the oracle executes eight branches in the simulator at every step: far dearer than sampling
    assert ratios["oracle_over_bestof8"] > 1.2
    # the parts table names the fused divergence of the pre-warm configuration
    divergence = next(line for line in out.splitlines() if line.startswith("divergence"))
    assert float(divergence.split()[3]) > 0  # the wcd-prewarm column
    assert float(divergence.split()[2]) == 0  # bestof8 computes none
