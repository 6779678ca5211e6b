"""The results store: durable appends, torn last lines, sweep identity, state folders."""

from __future__ import annotations

from pathlib import Path

import pytest

from wcd.eval.config import Group, SweepConfig, episode_seed, groups
from wcd.eval.store import ResultsStore, append_line, read_lines, resumable_lines


def test_append_and_read_skip_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "x.jsonl"
    append_line(path, {"group": "g", "episode": 0})
    append_line(path, {"group": "g", "episode": 1})
    with open(path, "ab") as fh:  # a crash in the middle of a write
        fh.write(b'{"group": "g", "epi')
    assert [r["episode"] for r in read_lines(path)] == [0, 1]
    append_line(path, {"group": "g", "episode": 2})  # cuts the torn line off first
    assert [r["episode"] for r in read_lines(path)] == [0, 1, 2]
    assert path.read_bytes().count(b"\n") == 3
    assert read_lines(tmp_path / "missing.jsonl") == []


def test_a_results_file_is_continued_only_on_the_weights_it_names(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    assert resumable_lines(path, "a" * 64) == []
    append_line(path, {"backbone": "a" * 64, "seed": 1})
    assert resumable_lines(path, "a" * 64) == [{"backbone": "a" * 64, "seed": 1}]
    with pytest.raises(ValueError, match="weights aaaaaaaaaaaa"):
        resumable_lines(path, "b" * 64)
    append_line(path, {"seed": 2})  # a line from before lines named their weights
    with pytest.raises(ValueError, match="no weights"):
        resumable_lines(path, "a" * 64)


def test_done_episodes_and_a_different_sweep_is_refused(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    a, b = SweepConfig(tasks="reach"), SweepConfig(tasks="reach", episodes=3)
    store.create(a.to_dict(), a.fingerprint())
    store.create(a.to_dict(), a.fingerprint())  # the same sweep resumes
    with pytest.raises(ValueError, match="different sweep"):
        store.create(b.to_dict(), b.fingerprint())
    # threads change nothing in the results: same fingerprint
    assert SweepConfig(tasks="reach", threads=2).fingerprint() == a.fingerprint()
    append_line(store.episodes_path, {"group": "k", "episode": 0})
    append_line(store.episodes_path, {"group": "k", "episode": 1})
    assert store.done_episodes() == {"k": {0, 1}}


def test_a_folder_that_ran_on_other_weights_is_refused(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    a = SweepConfig(tasks="reach")
    store.create(a.to_dict(), a.fingerprint(), "a" * 64)
    store.create(a.to_dict(), a.fingerprint(), "a" * 64)  # the same weights resume
    assert store.backbone() == "a" * 64
    # same options, other weights (the reference changed, the run folder was trained again)
    with pytest.raises(ValueError, match="ran on the backbone with weights sha256 aaaaaaaaaaaa"):
        store.create(a.to_dict(), a.fingerprint(), "b" * 64)
    grown = SweepConfig(tasks="reach", episodes=30)
    with pytest.raises(ValueError, match="ran on the backbone"):
        store.create(grown.to_dict(), grown.fingerprint(), "b" * 64)
    store.create(grown.to_dict(), grown.fingerprint(), "a" * 64)  # growing keeps the record
    assert store.sweep()["backbone"] == "a" * 64
    assert store.sweep()["grown_from"] == [a.fingerprint()]


def test_a_folder_from_before_the_digests_ran_on_what_its_checkpoint_meant_then(tmp_path) -> None:
    """checkpoint None meant v2 (`REFERENCE_BEFORE_DIGESTS`) until the reference changed: such
    a folder continues on v2's weights only, and is then stamped with them."""
    from wcd.wam.tiny.checkpoint import REFERENCES, WEIGHTS_FILE, weights_digest

    if not (REFERENCES["mt10"] / WEIGHTS_FILE).exists():
        pytest.skip("no mt10 checkpoint in this checkout")
    v2, reference = weights_digest("mt10"), weights_digest(None)
    assert v2 != reference
    a = SweepConfig(tasks="reach")
    legacy = ResultsStore(tmp_path / "legacy")
    legacy.create(a.to_dict(), a.fingerprint())  # as written before the digests
    assert "backbone" not in legacy.sweep() and legacy.backbone() == v2
    with pytest.raises(ValueError, match="ran on the backbone"):
        legacy.create(a.to_dict(), a.fingerprint(), reference)  # None means another one now
    grown = SweepConfig(tasks="reach", episodes=30)
    with pytest.raises(ValueError, match="ran on the backbone"):
        legacy.create(grown.to_dict(), grown.fingerprint(), reference)
    legacy.create(a.to_dict(), a.fingerprint(), v2)
    assert legacy.sweep()["backbone"] == v2


def test_prune_keeps_the_newest_state(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    for k in (1, 2, 3):
        d = store.state_dir("grp", k)
        d.mkdir(parents=True)
        (d / "s.safetensors").write_bytes(b"x")
    store.prune_states("grp", 3)
    assert [p.name for p in (tmp_path / "state" / "grp").iterdir()] == ["after-3"]


def test_groups_and_paired_seeds() -> None:
    sweep = SweepConfig(tasks="reach", variants=("base", "random", "wcd"), n=(1, 2, 4), episodes=3)
    gs = groups(sweep, ("reach",))
    # base once at N = 1; other variants at N = 2 and 4 (their N = 1 is Base)
    assert sorted((g.variant, g.n) for g in gs) == [
        ("base", 1),
        ("random", 2),
        ("random", 4),
        ("wcd", 2),
        ("wcd", 4),
    ]
    # seeds depend on task, scene, seed group and index, never on the variant
    s = [episode_seed(sweep, "reach", "hard", 0, i) for i in range(3)]
    assert len(set(s)) == 3
    assert episode_seed(sweep, "reach", "hard", 1, 0) not in s
    g = Group("reach", "hard", "oracle", 2, 0)
    assert g.branches(sweep) and g.planner_config(sweep).selector == "oracle"
    assert not Group("reach", "hard", "base", 1, 0).planner_config(sweep).score_all
    with pytest.raises(ValueError, match="unknown variants"):
        SweepConfig(variants=("best",))


def test_a_sweep_grows_by_more_variants_candidate_counts_and_episodes_only() -> None:
    from wcd.eval.store import grows

    a = SweepConfig(tasks="reach", variants=("base", "wcd"), episodes=4).to_dict()
    more = SweepConfig(tasks="reach", variants=("wcd", "random", "base"), episodes=6).to_dict()
    assert grows(a, a) and grows(a, more)
    assert not grows(more, a)  # fewer variants and episodes
    assert not grows(a, SweepConfig(tasks="reach", variants=("random",), episodes=6).to_dict())
    assert not grows(a, SweepConfig(tasks="reach", variants=("base", "wcd"), episodes=3).to_dict())
    assert not grows(a, SweepConfig(tasks="push", variants=("base", "wcd"), episodes=4).to_dict())
    assert not grows({}, a) and not grows(a | {"episodes": "x"}, a)
    two = SweepConfig(tasks="reach", variants=("base", "wcd"), n=(2,), episodes=4).to_dict()
    assert grows(two, SweepConfig(tasks="reach", variants=("base", "wcd"), n=(4, 2)).to_dict())
    assert not grows(two, SweepConfig(tasks="reach", variants=("base", "wcd"), n=(4,)).to_dict())
    assert not grows(dict(two, n=[2, 4]), two)  # fewer candidate counts
