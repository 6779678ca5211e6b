"""Task names, task sets and MT50's difficulty groups."""

from __future__ import annotations

import pytest

from wcd.envs import tasks as T


def test_difficulty_groups_partition_mt50_in_lerobots_sizes() -> None:
    groups = T.DIFFICULTY_GROUPS
    assert {g: len(t) for g, t in groups.items()} == {
        "easy": 28,
        "medium": 11,
        "hard": 6,
        "very-hard": 5,
    }
    every = [t for ts in groups.values() for t in ts]
    assert sorted(every) == list(T.MT50)  # each task in exactly one group
    assert T.difficulty("pick-place-v3") == "hard" and T.difficulty("reach") == "easy"
    assert T.difficulty("peg-insert-side") == "medium"
    assert T.difficulty("stick-pull") == "very-hard"


def test_a_difficulty_group_is_a_task_set() -> None:
    assert T.resolve_tasks("mt50-very-hard") == T.DIFFICULTY_GROUPS["very-hard"]
    assert T.resolve_tasks("mt50-hard,reach") == (*T.DIFFICULTY_GROUPS["hard"], "reach")
    with pytest.raises(T.UnknownTaskError, match="task sets: mt10, mt50, mt50-easy"):
        T.resolve_tasks("mt50-impossible")
