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
    changes = ({"coherence_actions": 3}, {"progress_weight": 0.5}, {"progress_head": "h"})
    for change in (*changes, {"verifier": "v"}, {"proposal": "shared-action"}):
        planner = dataclasses.replace(base.planner, **change)
        changed = dataclasses.replace(base, planner=planner)
        assert changed.fingerprint() != base.fingerprint(), change
    # set to their defaults they are the sweep without them
    same = dataclasses.replace(base, planner=PlannerConfig(coherence_actions=2))
    assert same.fingerprint() == base.fingerprint()


def test_the_reward_free_variants_run_only_when_named_and_need_their_head() -> None:
    new = ("demo-progress", "wcd-progress", "coherence", "motion", "verifier")
    new += ("consensus-action", "consensus-latent", "lookahead", "lookahead-motion")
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
    with pytest.raises(ValueError, match=r"verifier read a verifier: .*planner\.verifier"):
        SweepConfig(variants=("base", "verifier"))
    SweepConfig(variants=("verifier",), planner=PlannerConfig(verifier="v.safetensors"))


# Every field, at every level, that enters a sweep's fingerprint without the LATER marker: the
# names as they were when the sweeps of docs/results/sweeps.md ran. A field added to one of these
# configs changes the fingerprint of every sweep, and with it every results folder's, unless it
# carries `metadata=LATER` (wcd.config.LATER).
RECORDED_FIELDS: dict[str, tuple[str, ...]] = {
    "SweepConfig": (
        "tasks",
        "scenes",
        "variants",
        "n",
        "episodes",
        "seed_groups",
        "seed",
        "max_steps",
        "checkpoint",
        "score_all",
        "hindsight_all",
        "pilot_seeds",
        "pilot_prefixes",
        "pilot_n",
        "expert_episodes",
        "threads",
        "planner",
    ),
    "PlannerConfig": (
        "n_candidates",
        "selector",
        "lambda_base",
        "z_eps",
        "backward_eps",
        "effort_eps",
        "exploration",
        "score_all",
        "train_predictor",
        "predictor_update",
        "seed",
        "surprisal",
        "predictor",
    ),
    "SurprisalConfig": (
        "mode",
        "probes",
        "probe",
        "common_probes",
        "difference_step",
        "probe_every",
        "probe_steps",
    ),
    "PredictorConfig": (
        "hidden",
        "lr",
        "weight_decay",
        "batch_size",
        "train_steps",
        "warmup",
        "capacity",
        "label_all_candidates",
    ),
}

HOW_TO_ADD_A_FIELD = """
{cls}: {what}.
Every field of {cls} enters the fingerprint of every sweep (SweepConfig.fingerprint), so a new
field would give every existing results folder another fingerprint, and none of them would
resume. Declare a new field as

    name: type = field(default=..., metadata=LATER)   # from wcd.config import LATER

with a default that is the behaviour before the field existed: stored_dict leaves it out while
it holds that default, and the fingerprints stay. Only a change meant to make every stored sweep
a different one edits RECORDED_FIELDS and the PINNED fingerprints in tests/eval/test_config.py.
"""


def fingerprinted_configs(cls: type, seen: dict[str, type] | None = None) -> dict[str, type]:
    """`cls` and every dataclass nested in it, by class name."""
    import typing

    seen = {} if seen is None else seen
    seen[cls.__name__] = cls
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]) and hints[f.name].__name__ not in seen:
            fingerprinted_configs(hints[f.name], seen)
    return seen


def unmarked_field_problems(classes: dict[str, type], recorded: dict[str, tuple[str, ...]]):
    """What a contributor must fix: one message per config whose unmarked fields differ."""
    problems = []
    for name in sorted(set(classes) - set(recorded)):
        problems.append(
            HOW_TO_ADD_A_FIELD.format(
                cls=name, what="a new config nested in a sweep; mark the field that holds it LATER"
            )
        )
    for name, cls in classes.items():
        if name not in recorded:
            continue
        fields = dataclasses.fields(cls)
        unmarked = {f.name for f in fields if not f.metadata.get("later")}
        added, removed = unmarked - set(recorded[name]), set(recorded[name]) - unmarked
        if added:
            problems.append(
                HOW_TO_ADD_A_FIELD.format(cls=name, what=f"fields without LATER: {sorted(added)}")
            )
        if removed:
            problems.append(
                f"\n{name}: fields {sorted(removed)} are gone or were marked LATER afterwards: "
                "the fingerprints of the sweeps stored with them change. Keep them (unmarked)."
            )
        defaultless = [
            f.name
            for f in fields
            if f.metadata.get("later")
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ]
        if defaultless:
            problems.append(f"\n{name}: LATER fields need a default, {defaultless} have none.")
    return problems


def test_every_fingerprinted_field_is_recorded_or_marked_later() -> None:
    problems = unmarked_field_problems(fingerprinted_configs(SweepConfig), RECORDED_FIELDS)
    assert not problems, "".join(problems)


def test_the_field_check_catches_an_unmarked_field() -> None:
    from wcd.config import LATER

    @dataclasses.dataclass(frozen=True)
    class Marked(PlannerConfig):
        marked: int = dataclasses.field(default=0, metadata=LATER)
        """Added the right way."""

    @dataclasses.dataclass(frozen=True)
    class Grown(Marked):
        unmarked: int = 0
        """Added without LATER."""

    assert not unmarked_field_problems(
        {**fingerprinted_configs(SweepConfig), "PlannerConfig": Marked}, RECORDED_FIELDS
    )

    classes = {**fingerprinted_configs(SweepConfig), "PlannerConfig": Grown}
    (problem,) = unmarked_field_problems(classes, RECORDED_FIELDS)
    assert "PlannerConfig: fields without LATER: ['unmarked']" in problem
    assert "metadata=LATER" in problem
    # the marked field leaves the fingerprint of a sweep at its defaults alone, the other not
    assert SweepConfig(planner=Marked()).fingerprint() == SweepConfig().fingerprint()
    assert SweepConfig(planner=Grown()).fingerprint() != SweepConfig().fingerprint()
