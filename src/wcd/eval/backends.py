"""Where groups run: in this process, in a local process pool, or on Ray actors.

All three run the same `GroupRunner` code on the same seeds, so they write the same episode
lines (up to `seconds`, `pid` and line order). The serial and process-pool backends write the
results folder from the worker itself (state first, then the line; see `wcd.eval.store`): an
episode that finished is on disk even if the sweep's main process is killed. The Ray backend
returns each episode (and the group's state) to the driver, which writes them, so actors may
run on other machines; the driver collects in completion order with ``ray.wait``. An actor
lost with its node or process is started again on the nodes left, from the group's last
episode on disk: no episode is lost, and none is written twice (only the driver writes).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing as mp
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wcd.config import from_dict
from wcd.eval.config import Group, SweepConfig
from wcd.eval.runner import GroupRunner, run_pilot
from wcd.eval.store import ResultsStore, append_line
from wcd.online.persist import task_filename

BACKENDS = ("local", "ray")

PilotJob = tuple[str, str, int, int]


def _contiguous(done: set[int]) -> int:
    """How many episodes 0, 1, ... are done (lines past a gap are rerun; none should exist)."""
    k = 0
    while k in done:
        k += 1
    return k


def run_group_local(
    sweep_dict: dict[str, Any], group: Group, root: str, parent: int | None = None
) -> int:
    """Run a group's remaining episodes here, writing each to the results folder as it ends.

    Holds the group's lock throughout (a worker left over from a killed sweep finishes its
    episode first), and stops between episodes when the sweep that started it is gone
    (`parent` no longer its parent process). Returns the episodes run.
    """
    sweep = from_dict(SweepConfig, sweep_dict)
    store = ResultsStore(root)
    ran = 0
    with store.group_lock(group.filename):
        done = _contiguous(store.done_episodes().get(group.key, set()))
        if done >= sweep.episodes:
            return 0
        state_dir = store.state_dir(group.filename, done) if done else None
        runner = GroupRunner(sweep, group, state_dir, done, store.sweep().get("backbone"))
        try:
            for k in range(done, sweep.episodes):
                if parent is not None and os.getppid() != parent:
                    break  # orphaned: the restarted sweep will run the rest
                record = runner.run(k)
                runner.save_state(store.state_dir(group.filename, k + 1))
                append_line(store.episodes_path, record)
                store.prune_states(group.filename, k + 1)
                ran += 1
        finally:
            runner.close()
    return ran


def run_pilot_local(sweep_dict: dict[str, Any], job: PilotJob, root: str) -> int:
    """Run one pilot prefix here and append its line (unless another worker did already)."""
    sweep = from_dict(SweepConfig, sweep_dict)
    store = ResultsStore(root)
    name = "pilot__" + "__".join(map(str, job))
    with store.group_lock(name):
        if tuple(job) in store.done_pilot():
            return 0
        append_line(store.pilot_path, run_pilot(sweep, job))
    return 1


@dataclass(frozen=True)
class Work:
    """What a backend runs: the sweep's remaining groups and pilot prefixes, into `root`."""

    sweep: SweepConfig
    groups: list[Group]
    pilots: list[PilotJob]
    root: Path


def run_serial(work: Work, tick: Callable) -> None:
    """Everything in this process, one after the other (tests and debugging)."""
    sweep, groups, pilots, root = work.sweep, work.groups, work.pilots, work.root
    d = sweep.to_dict()
    for job in pilots:
        run_pilot_local(d, job, str(root))
        tick()
    for g in groups:
        run_group_local(d, g, str(root))
        tick()


def run_pool(work: Work, workers: int, tick: Callable) -> None:
    """A local process pool (spawned processes: MuJoCo's GL context does not survive a fork)."""
    sweep, groups, pilots, root = work.sweep, work.groups, work.pilots, work.root
    d = sweep.to_dict()
    ctx = mp.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(run_group_local, d, g, str(root), os.getpid()) for g in groups]
        futures += [pool.submit(run_pilot_local, d, job, str(root)) for job in pilots]
        pending = set(futures)
        while pending:
            finished, pending = cf.wait(pending, timeout=1.0, return_when=cf.FIRST_COMPLETED)
            for f in finished:
                f.result()  # a worker's exception ends the sweep here, with its traceback
            tick()


# ---------------------------------------------------------------------------------------- Ray


class _GroupActor:
    """A Ray actor holding one group's backbone, environment and planner."""

    def __init__(
        self,
        sweep_dict: dict[str, Any],
        group: Group,
        state: bytes | None,
        done: int,
        weights: str | None = None,
    ):
        self.sweep = from_dict(SweepConfig, sweep_dict)
        self.group = group
        self.tmp = Path(tempfile.mkdtemp(prefix="wcd-actor-"))
        state_dir = None
        if state is not None:
            state_dir = self.tmp / "in"
            state_dir.mkdir()
            (state_dir / task_filename(group.task)).write_bytes(state)
        self.runner = GroupRunner(self.sweep, group, state_dir, done, weights)

    def run(self, index: int) -> tuple[dict[str, Any], bytes]:
        record = self.runner.run(index)
        out = self.tmp / f"after-{index + 1}"
        self.runner.save_state(out)
        return record, (out / task_filename(self.group.task)).read_bytes()

    def close(self) -> None:
        self.runner.close()
        shutil.rmtree(self.tmp, ignore_errors=True)


MAX_ACTOR_RESTARTS = 3
"""How often a group (or pilot prefix) may lose its Ray worker before the sweep gives up."""


def _lost_worker_errors(ray: Any) -> tuple[type[BaseException], ...]:
    """The errors Ray raises for a result whose actor, worker process or node died (not for an
    exception raised by wcd's own code, which ends the sweep)."""
    exc = ray.exceptions
    names = ("RayActorError", "WorkerCrashedError", "NodeDiedError", "ObjectLostError")
    return tuple(getattr(exc, n) for n in names if hasattr(exc, n))


def driver_node_ip(address: str) -> str | None:
    """The node address of a driver joining the Ray cluster at `address`: 127.0.0.1 for a
    cluster on the loopback address (host:port, with or without ray://), else None (Ray's
    choice: the interface the cluster reaches this machine by)."""
    host = address.removeprefix("ray://").rsplit(":", 1)[0].strip("[]")
    return "127.0.0.1" if host in ("localhost", "::1") or host.startswith("127.") else None


def run_ray(work: Work, workers: int, tick: Callable, address: str | None = None) -> None:
    """One Ray actor per group (at most `workers` alive at once), results in completion order."""
    sweep, groups, pilots, root = work.sweep, work.groups, work.pilots, work.root
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the Ray backend needs Ray: pip install 'wcd[ray]'") from exc
    store = ResultsStore(root)
    d = sweep.to_dict()
    if not ray.is_initialized():
        if address:
            # "auto", or the head node's host:port (docs/install.md); a cluster on the loopback
            # address gets a driver on it too, not on the machine's outward interface
            ray.init(address=address, _node_ip_address=driver_node_ip(address))
        else:
            # "local": a Ray of this sweep's own, even where another cluster runs on this machine
            # (plain ray.init() would join the one last started here), reachable from this
            # machine only (Ray's default is the address of the machine's outward interface).
            # Ray on Linux replaces a loopback node address by the machine's outward one unless
            # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 is set before ray is imported (the tests set
            # it; docs/install.md).
            ray.init(
                address="local",
                num_cpus=workers * sweep.threads,
                include_dashboard=False,
                _node_ip_address="127.0.0.1",
            )
    # Any: Ray's annotations type an actor handle's methods as the plain methods, without the
    # `.remote` that Ray adds to them at run time
    actor_cls: Any = ray.remote(num_cpus=sweep.threads)(_GroupActor)
    pilot_fn = ray.remote(num_cpus=sweep.threads)(run_pilot)

    todo = list(groups)
    done_counts = {g.key: _contiguous(store.done_episodes().get(g.key, set())) for g in groups}
    inflight: dict[Any, tuple[str, Any, Group | PilotJob]] = {}
    restarts: dict[str, int] = {}
    lost = _lost_worker_errors(ray)

    def launch(g: Group) -> None:
        """A new actor for `g`, resuming after its last episode on disk."""
        k = done_counts[g.key]
        state = None
        if k:
            path = store.state_dir(g.filename, k) / task_filename(g.task)
            state = path.read_bytes()
        actor = actor_cls.remote(d, g, state, k, store.sweep().get("backbone"))
        inflight[actor.run.remote(k)] = ("group", actor, g)

    def relaunch(g: Group, actor: Any, exc: BaseException) -> None:
        """`g`'s actor died with its node or process: start it again from the last episode the
        driver wrote (the lost episode reruns from the same state, so its line is the same)."""
        restarts[g.key] = restarts.get(g.key, 0) + 1
        if restarts[g.key] > MAX_ACTOR_RESTARTS:
            raise RuntimeError(
                f"group {g.key} lost its Ray actor {restarts[g.key]} times; last: {exc}"
            ) from exc
        # an actor that is only unreachable may still hold its CPU; its result is dropped
        with contextlib.suppress(Exception):
            ray.kill(actor)
        warnings.warn(
            f"group {g.key}: its Ray actor was lost ({type(exc).__name__}); restarting it "
            f"after episode {done_counts[g.key]}",
            RuntimeWarning,
            stacklevel=2,
        )
        launch(g)

    def start_next_group() -> None:
        while todo:
            g = todo.pop(0)
            if done_counts[g.key] >= sweep.episodes:
                continue
            launch(g)
            return

    pilot_queue = list(pilots)

    def start_next_pilot() -> bool:
        if not pilot_queue:
            return False
        job = pilot_queue.pop(0)
        inflight[pilot_fn.remote(sweep, job)] = ("pilot", None, job)
        return True

    for _ in range(workers):
        if not start_next_pilot():
            start_next_group()
    while inflight:
        ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
        for ref in ready:
            kind, actor, item = inflight.pop(ref)
            if kind == "pilot":
                try:
                    line = ray.get(ref)
                except lost as exc:  # Ray retries a task itself; past its retries, once more
                    assert not isinstance(item, Group)
                    restarts[str(item)] = restarts.get(str(item), 0) + 1
                    if restarts[str(item)] > MAX_ACTOR_RESTARTS:
                        raise RuntimeError(f"pilot prefix {item} lost its worker: {exc}") from exc
                    inflight[pilot_fn.remote(sweep, item)] = ("pilot", None, item)
                    continue
                append_line(store.pilot_path, line)
                if not start_next_pilot():
                    start_next_group()
                continue
            g = item
            assert isinstance(g, Group)
            try:
                record, state = ray.get(ref)
            except lost as exc:
                relaunch(g, actor, exc)
                continue
            k = int(record["episode"]) + 1
            out = store.state_dir(g.filename, k)
            out.mkdir(parents=True, exist_ok=True)
            (out / task_filename(g.task)).write_bytes(state)
            append_line(store.episodes_path, record)
            store.prune_states(g.filename, k)
            done_counts[g.key] = k
            if k < sweep.episodes:
                inflight[actor.run.remote(k)] = ("group", actor, g)
            else:
                ray.get(actor.close.remote())
                ray.kill(actor)
                start_next_group()
        tick()
        time.sleep(0.01)
