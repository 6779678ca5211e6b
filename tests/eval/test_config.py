"""Sweep configurations: the default variants, the reward-free variants' head, fingerprints."""

from __future__ import annotations

import dataclasses

import pytest

from wcd.eval.config import DEFAULT_VARIANTS, VARIANTS, SweepConfig
from wcd.planner import PlannerConfig

# fingerprints of sweeps as they were before the reward-free selectors and their settings were
# added: the results folders of those sweeps must still resume
PINNED = [
    (SweepConfig(), "6b7b80b4917b131e"),
    (SweepConfig(tasks="reach"), "27b1a11b5aa8c5e7"),
    (
        SweepConfig(
            tasks="drawer-close,reach", variants=("base", "wcd", "magnitude"), n=(2, 4), episodes=3
        ),
        "a16b6f2b881e8a07",
    ),
    (SweepConfig(planner=PlannerConfig(lambda_base=0.3, exploration=0.1)), "7bf19232efc1bad1"),
]


@pytest.mark.parametrize(("sweep", "fingerprint"), PINNED)
def test_the_fingerprints_of_earlier_sweeps_do_not_change(sweep, fingerprint) -> None:
    assert sweep.fingerprint() == fingerprint


def test_the_new_settings_count_once_they_are_set() -> None:
    base = SweepConfig(variants=("base", "coherence"))
    for change in ({"coherence_actions": 3}, {"progress_weight": 0.5}, {"progress_head": "h"}):
        planner = dataclasses.replace(base.planner, **change)
        changed = dataclasses.replace(base, planner=planner)
        assert changed.fingerprint() != base.fingerprint(), change
    # set to their defaults they are the sweep without them
    same = dataclasses.replace(base, planner=PlannerConfig(coherence_actions=2))
    assert same.fingerprint() == base.fingerprint()


def test_the_reward_free_variants_run_only_when_named_and_need_their_head() -> None:
    new = ("demo-progress", "wcd-progress", "coherence", "motion")
    assert all(v in VARIANTS for v in new) and not set(new) & set(DEFAULT_VARIANTS)
    assert SweepConfig().variants == DEFAULT_VARIANTS
    assert tuple(v for v in VARIANTS if v not in new) == DEFAULT_VARIANTS
    SweepConfig(variants=("coherence", "motion"))  # no head needed
    for variant in ("demo-progress", "wcd-progress"):
        with pytest.raises(
            ValueError, match=rf"{variant} read a .*--sweep\.planner\.progress_head"
        ):
            SweepConfig(variants=("base", variant))
        SweepConfig(variants=(variant,), planner=PlannerConfig(progress_head="h.safetensors"))
