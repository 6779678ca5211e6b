"""Sweeps on the real simulator with the built-in WAM: files, consistency, backends, restarts.

The quick configuration (2 tasks, 4 variants, N = 2, 2 episodes per group, 16-step episodes) is
run once in this process; a process-pool run, a Ray run (on a local Ray, and on a two-node Ray
cluster) and a killed-and-restarted run of the same command must give the same episode lines.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.eval.conftest import comparable, quick_args, quick_config

pytestmark = pytest.mark.integration  # real simulators, sweeps, trainings

# the `wcd` command of this interpreter (running wcd.cli as __main__ would duplicate its
# UserError class)
WCD = [sys.executable, "-c", "import sys; from wcd.cli import main; sys.exit(main())"]

pytest.importorskip("wcd.envs")  # chooses the headless GL backend before mujoco loads
pytest.importorskip("metaworld")


def _lines(root: Path) -> dict[tuple[str, int], str]:
    from wcd.eval.store import read_lines

    out: dict[tuple[str, int], str] = {}
    for rec in read_lines(root / "episodes.jsonl"):
        key = (rec["group"], rec["episode"])
        assert key not in out, f"duplicated episode {key}"
        out[key] = json.dumps(comparable(rec), sort_keys=True)
    return out


@pytest.fixture(scope="module")
def serial(checkpoint: str | None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from wcd.eval import run_sweep

    root = tmp_path_factory.mktemp("serial")
    run_sweep(quick_config(checkpoint), root, workers=0, progress=False)
    return root


def test_quick_sweep_files_and_consistency(serial: Path) -> None:
    from wcd.eval.selection import rule_choice
    from wcd.eval.store import read_lines
    from wcd.report import build_report

    for name in ("sweep.json", "horizons.json", "episodes.jsonl", "pilot.jsonl", "summary.json"):
        assert (serial / name).exists(), name
    eps = read_lines(serial / "episodes.jsonl")
    # 2 tasks x (base + 3 variants at N = 2) x 2 episodes
    assert len(eps) == 16 and len(_lines(serial)) == 16
    horizons = json.loads((serial / "horizons.json").read_text())
    assert set(horizons["group"]) == {"drawer-close", "reach"}
    assert all(x is None or x > 0 for ls in horizons["lengths"].values() for x in ls)

    seeds = {}
    for e in eps:
        assert e["steps"] <= 16 and e["decisions"]
        # paired: every variant met the same episode seeds
        seeds.setdefault((e["task"], e["episode"]), set()).add(e["seed"])
        for d in e["decisions"]:
            h = d["scores"]["hindsight"]
            if e["variant"] == "base":
                assert h is None and d["n"] == 1
                continue
            # every non-base step was branched; the executed branch's hindsight error is the
            # planner's own backward error (branching leaves the episode untouched)
            assert len(h) == 2 and "branch" in d
            assert h[d["chosen"]] == pytest.approx(d["backward_error"], rel=1e-6)
            if e["variant"] in ("oracle", "wcd"):
                # the analysis recomputes a deterministic rule's pick from the recorded scores
                assert rule_choice(d, e["variant"]) == d["chosen"]
            assert d["scores"]["surprisal"] is not None and d["scores"]["effort"] is not None
    assert all(len(s) == 1 for s in seeds.values())
    assert any(d["phase"] == "post-warm" for e in eps for d in e["decisions"])

    summary = json.loads((serial / "summary.json").read_text())
    assert summary["episodes"] == 16 and summary["duplicates"] == 0
    for row in summary["results"]:
        sel = [e for e in eps if e["variant"] == row["variant"] and e["n"] == row["n"]]
        assert row["n_episodes"] == len(sel)
        assert row["pc_success"] == pytest.approx(100 * sum(e["success"] for e in sel) / len(sel))

    report = build_report(serial)
    text = report.read_text()
    data = json.loads((report.parent / "report.json").read_text())
    rows = {r["variant"]: r for r in data["scenes"]["hard"]["success"]["2"]}
    for variant, r in rows.items():
        sel = [e for e in eps if e["variant"] == variant]
        assert r["cells"]["overall"]["n"] == len(sel)
        assert r["cells"]["overall"]["k"] == sum(e["success"] for e in sel)
    assert "## Pilot" in text and "## Selection quality" in text and "## Latency" in text
    for fig in (report.parent / "figures").iterdir():
        assert fig.stat().st_size > 1000 and f"figures/{fig.name}" in text
    pilot = read_lines(serial / "pilot.jsonl")
    assert len(pilot) == 2
    assert all(r["ended_early"] or len(r["hindsight"]) == 2 for r in pilot)
    q = data["selection"]["regret"]["oracle"]["regret"]
    assert q[0] == pytest.approx(0.0) and math.isfinite(q[0])


def test_process_pool_gives_the_serial_results(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    from wcd.eval import run_sweep

    run_sweep(quick_config(checkpoint), tmp_path, workers=2, progress=False)
    assert _lines(tmp_path) == _lines(serial)


def test_killed_sweep_restarts_without_loss_or_duplicates(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    cmd = [*WCD, "eval", "--out", str(tmp_path), "--workers", "2"]
    cmd += ["--no-progress", *quick_args(checkpoint)]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    episodes = tmp_path / "episodes.jsonl"
    deadline = time.monotonic() + 600  # generous: a loaded 2-core machine is slow to start
    while time.monotonic() < deadline and proc.poll() is None:
        if episodes.exists() and episodes.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"the sweep ended before it could be killed: {proc.stderr.read()}"
    os.killpg(proc.pid, signal.SIGKILL)  # the main process and its workers, like a crash
    proc.wait()
    partial = _lines(tmp_path)
    assert 3 <= len(partial) < 16
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    final = _lines(tmp_path)  # raises on a duplicated episode
    assert final == _lines(serial)
    for key, line in partial.items():
        assert final[key] == line


def test_ray_backend_gives_the_serial_results(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    import ray  # the dev extra installs Ray: a missing Ray fails here instead of skipping

    from wcd.eval import run_sweep

    try:
        run_sweep(quick_config(checkpoint), tmp_path, backend="ray", workers=2, progress=False)
        addresses = {n["NodeManagerAddress"] for n in ray.nodes()}
    finally:
        ray.shutdown()
    assert addresses == {"127.0.0.1"}  # a local sweep's Ray listens on this machine only
    assert _lines(tmp_path) == _lines(serial)


def _ray_sweep(checkpoint: str | None, root: Path, address: str) -> None:
    """The quick sweep on the Ray cluster at `address`, two actors at a time."""
    from wcd.eval import run_sweep

    run_sweep(
        quick_config(checkpoint),
        root,
        backend="ray",
        workers=2,
        progress=False,
        ray_address=address,
    )


def test_ray_backend_on_a_two_node_cluster_gives_the_serial_results(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    """A head node and a worker node (the recipe of docs/install.md, both on this machine)."""
    import ray
    from ray.cluster_utils import Cluster
    from ray.util.state import list_actors

    # one CPU per node and two actors at a time: whenever two groups run, one runs on each node
    # both nodes on the loopback address: a test never listens on the machine's network
    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1"}
    )
    try:
        worker = cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        cluster.wait_for_nodes()
        _ray_sweep(checkpoint, tmp_path, cluster.address)
        nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
        addresses = {n["NodeManagerAddress"] for n in ray.nodes()}
        used = {a.node_id for a in list_actors(filters=[("class_name", "=", "_GroupActor")])}
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert len(nodes) == 2 and worker.node_id in nodes and addresses == {"127.0.0.1"}
    assert used == nodes  # the worker node ran groups too
    assert _lines(tmp_path) == _lines(serial)


def test_a_sweep_that_loses_a_ray_node_mid_group_loses_and_repeats_no_episode(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    """The worker node of a two-node cluster is killed while it runs a group: its groups start
    again on the head node from their last written episode, and the lines are the serial ones."""
    import threading
    import warnings

    import ray
    from ray.cluster_utils import Cluster
    from ray.util.state import list_actors

    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "node_ip_address": "127.0.0.1"}
    )
    killed: dict[str, int] = {}

    def kill_worker_mid_group() -> None:
        episodes = tmp_path / "episodes.jsonl"
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            lines = episodes.read_bytes().count(b"\n") if episodes.exists() else 0
            if lines >= 1 and ray.is_initialized():
                alive = list_actors(
                    filters=[("class_name", "=", "_GroupActor"), ("state", "=", "ALIVE")]
                )
                if any(a.node_id == worker.node_id for a in alive):
                    killed["after_lines"] = lines
                    cluster.remove_node(worker, allow_graceful=False)
                    return
            time.sleep(0.05)

    try:
        worker = cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        cluster.wait_for_nodes()
        killer = threading.Thread(target=kill_worker_mid_group, daemon=True)
        killer.start()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _ray_sweep(checkpoint, tmp_path, cluster.address)
        killer.join(timeout=5)
        alive = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert "after_lines" in killed, "the worker node was never seen running a group"
    assert killed["after_lines"] < 16  # killed while groups were still running
    assert worker.node_id not in alive
    lost = [w for w in caught if "Ray actor was lost" in str(w.message)]
    assert lost, "no group noticed the lost node"
    assert _lines(tmp_path) == _lines(serial)  # raises on a duplicated episode


def test_a_sweep_of_the_reward_free_variants_end_to_end(
    checkpoint: str | None, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One short episode per reward-free variant through `wcd eval`, a head given by file."""
    from tests.scores.test_demo_progress import monotone_head
    from wcd.cli import main
    from wcd.eval.runner import load_backbone
    from wcd.eval.selection import rule_choice
    from wcd.eval.store import read_lines
    from wcd.scores.demo_progress import ProgressHeadConfig, save_progress_head

    wam = load_backbone(checkpoint)
    head = tmp_path / "head.safetensors"
    save_progress_head(
        monotone_head(wam.spec.latent_shape[1:], wam.tasks), head, ProgressHeadConfig(hidden=8)
    )
    variants = ("demo-progress", "wcd-progress", "coherence")
    args = ["eval", "--out", str(tmp_path / "run"), "--workers", "0", "--no-progress"]
    args += ["--sweep.tasks", "reach", "--sweep.variants", ",".join(variants), "--sweep.n", "2"]
    args += ["--sweep.episodes", "1", "--sweep.max_steps", "16", "--sweep.pilot_seeds", "0"]
    args += ["--sweep.expert_episodes", "1", "--sweep.hindsight_all", "false"]
    if checkpoint is not None:
        args += ["--sweep.checkpoint", checkpoint]
    # the head is asked for before anything runs
    assert main(args) == 2 and "--sweep.planner.progress_head" in capsys.readouterr().err
    assert main([*args, "--sweep.planner.progress_head", str(head)]) == 0
    eps = read_lines(tmp_path / "run" / "episodes.jsonl")
    assert sorted(e["variant"] for e in eps) == sorted(variants)
    for e in eps:
        assert len(e["decisions"]) == 2
        for d in e["decisions"]:
            # score_all records both reward-free scores for every variant, a head given
            assert len(d["scores"]["demo_progress"]) == 2 and len(d["scores"]["coherence"]) == 2
            if e["variant"] == "coherence" and d["step"] == 0:
                assert d["scores"]["coherence"] == [0.0, 0.0]
                assert rule_choice(d, "coherence") is None  # a uniform draw
            else:
                assert rule_choice(d, e["variant"]) == d["chosen"]


def test_a_sweep_grown_by_variants_and_episodes_gives_the_full_sweeps_results(
    serial: Path, checkpoint: str | None, tmp_path: Path
) -> None:
    import dataclasses

    from wcd.eval import run_sweep
    from wcd.wam.tiny.checkpoint import weights_digest

    full = quick_config(checkpoint)
    small = dataclasses.replace(full, variants=("base", "wcd"), episodes=1)
    run_sweep(small, tmp_path, workers=0, progress=False)
    first = _lines(tmp_path)
    assert len(first) == 2 * 2  # 2 tasks x 2 variants x 1 episode
    with pytest.raises(ValueError, match="may only grow"):  # another option: refused
        run_sweep(dataclasses.replace(full, max_steps=8), tmp_path, workers=0, progress=False)
    run_sweep(full, tmp_path, workers=0, progress=False)
    grown = _lines(tmp_path)  # raises on a duplicated episode
    assert grown == _lines(serial)
    assert all(grown[key] == line for key, line in first.items())
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert sweep["fingerprint"] == full.fingerprint()
    assert sweep["grown_from"] == [small.fingerprint()]
    assert sweep["backbone"] == weights_digest(checkpoint)
    with pytest.raises(ValueError, match="may only grow"):  # and it cannot shrink back
        run_sweep(small, tmp_path, workers=0, progress=False)


def test_a_sweep_grown_by_candidate_counts_keeps_its_episodes(
    checkpoint: str | None, tmp_path: Path
) -> None:
    """N-scaling grows one folder: the episodes at the old N stay as they were, and those at
    the new N are the ones a folder of that N alone gives."""
    import dataclasses

    from wcd.eval import run_sweep

    two = dataclasses.replace(
        quick_config(checkpoint, episodes=1), variants=("base", "wcd"), pilot_seeds=0
    )
    three = dataclasses.replace(two, n=(3,))
    run_sweep(two, tmp_path / "grown", workers=0, progress=False)
    first = _lines(tmp_path / "grown")
    run_sweep(dataclasses.replace(two, n=(2, 3)), tmp_path / "grown", workers=0, progress=False)
    run_sweep(three, tmp_path / "three", workers=0, progress=False)
    grown, alone = _lines(tmp_path / "grown"), _lines(tmp_path / "three")
    assert {k for k in grown if "|n3|" in k[0]} == {k for k in alone if "|n3|" in k[0]} != set()
    assert {k: v for k, v in grown.items() if k in first} == first
    assert all(grown[k] == v for k, v in alone.items())  # Base (N = 1) and WCD at N = 3
    assert len(grown) == len(first) + 2  # WCD at N = 3 on each of the 2 tasks
    with pytest.raises(ValueError, match="may only grow"):  # dropping N = 2 is no growth
        run_sweep(three, tmp_path / "grown", workers=0, progress=False)


def test_a_worker_whose_backbone_changed_under_the_sweep_stops(checkpoint: str | None) -> None:
    """A group's runner loads the backbone itself: weights other than those the folder ran on
    (a checkpoint folder rewritten mid-sweep) stop it before any episode."""
    from wcd.eval.config import Group
    from wcd.eval.runner import GroupRunner
    from wcd.wam.tiny.checkpoint import weights_digest

    sweep = quick_config(checkpoint)
    group = Group("reach", "easy", "base", 1, 0)
    with pytest.raises(RuntimeError, match="ran on weights sha256 000000000000"):
        GroupRunner(sweep, group, weights="0" * 64)
    runner = GroupRunner(sweep, group, weights=weights_digest(checkpoint))
    runner.close()
