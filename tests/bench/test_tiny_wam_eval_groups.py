"""benchmarks/tiny_wam_eval.py's report by MT50 difficulty group."""

from __future__ import annotations


def _lines(task: str, scene: str, successes: list[bool]) -> list[dict]:
    return [
        {"task": task, "scene": scene, "seed": i, "success": s, "sampling_seconds": 0.01}
        for i, s in enumerate(successes)
    ]


def test_the_groups_pool_their_own_tasks_only(tiny_wam_eval, capsys) -> None:
    results = (
        _lines("reach", "easy", [True, True, True, False])  # easy group
        + _lines("door-open", "easy", [True, False, False, False])  # easy group
        + _lines("pick-place", "easy", [False] * 4)  # hard group
        + _lines("stick-pull", "hard", [True, False])  # very hard, Hard scenes only
    )
    tiny_wam_eval.report_groups(results)
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert rows["easy"].split()[1] == "50.0%"  # 4 of the 8 easy-group episodes
    assert "2/28" in rows["easy"] and rows["easy"].rstrip().endswith("-")  # no Hard episode
    assert rows["hard"].split()[1] == "0.0%" and "1/6" in rows["hard"]
    assert rows["medium"].split()[1:] == ["-", "-"]
    assert rows["very-hard"].split()[1] == "-" and "50.0% [" in rows["very-hard"]
