"""The results folder of a sweep: JSON lines appended as episodes finish, and resumption.

    results/
      sweep.json          the SweepConfig, its fingerprint and the backbone's weights sha256
                          (a restart must match both)
      horizons.json       scripted-expert episode lengths per task and the H1/H2/H3 grouping
      episodes.jsonl      one line per finished episode (see `wcd.eval.runner.episode_record`)
      pilot.jsonl         one line per branched prefix (the pilot)
      summary.json        success per variant, N and scene, written at the end of a sweep
      protocol.json       the protocol file of a sweep over protocol scenes, as it ran
      state/<group>/after-<k>/   the group's online state after k episodes (for resumption)

Appends are one ``write`` of a whole line under an exclusive ``flock``, then flush and fsync:
several worker processes can append to the same file, and a crash leaves at worst an incomplete
last line, which readers skip and the next append cuts off.

Resumption is exact: before the line of episode k is appended, the group's online state after
episode k is saved (`state/<group>/after-<k>/`, a `TaskStateStore` folder). A restart counts the episode lines of
a group, loads the state saved after the last of them and continues with the next episode, so an
interrupted and restarted sweep gives the same lines as an uninterrupted one. A state saved for
an episode whose line never got written is overwritten when that episode runs again.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from wcd.base.atomic import atomic_write_json

EPISODES = "episodes.jsonl"
PILOT = "pilot.jsonl"
SWEEP = "sweep.json"
HORIZONS = "horizons.json"
SUMMARY = "summary.json"
PROTOCOL_COPY = "protocol.json"
"""The copy of the protocol file a sweep over protocol scenes ran (`wcd.eval.sweep`)."""


def _repair_tail(fd: int) -> None:
    """Cut an incomplete last line (a crash mid-append) so the next line starts clean."""
    size = os.lseek(fd, 0, os.SEEK_END)
    if size == 0:
        return
    os.lseek(fd, size - 1, os.SEEK_SET)
    if os.read(fd, 1) == b"\n":
        return
    # walk back to the last newline
    pos, chunk = size, 4096
    while pos > 0:
        start = max(0, pos - chunk)
        os.lseek(fd, start, os.SEEK_SET)
        data = os.read(fd, pos - start)
        i = data.rfind(b"\n")
        if i >= 0:
            os.ftruncate(fd, start + i + 1)
            return
        pos = start
    os.ftruncate(fd, 0)


def append_line(path: str | Path, record: dict[str, Any]) -> None:
    """Append `record` as one JSON line, durably (flock, one write, fsync)."""
    line = (json.dumps(record, allow_nan=True, separators=(",", ":")) + "\n").encode()
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            _repair_tail(fd)
            os.lseek(fd, 0, os.SEEK_END)
            view = memoryview(line)
            while view:
                written = os.write(fd, view)
                view = view[written:]
            os.fsync(fd)
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def read_lines(path: str | Path) -> list[dict[str, Any]]:
    """Every complete JSON line of `path` ([] if it does not exist); an incomplete last line
    (a crash mid-append) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    with open(path, "rb") as fh:
        for raw in fh:
            if not raw.endswith(b"\n"):
                break
            try:
                out.append(json.loads(raw))
            except json.JSONDecodeError:
                continue
    return out


def resumable_lines(path: str | Path, backbone: str) -> list[dict[str, Any]]:
    """The complete lines of an append-only results file (`read_lines`) that a rerun continues
    with the weights `backbone` (sha256). ValueError where a line names other weights in its
    ``backbone`` field, or none (a file written before its lines named them): continuing it
    would mix two backbones' results in one file with nothing to tell them apart."""
    lines = read_lines(path)
    other = {line.get("backbone") for line in lines} - {backbone}
    if other:
        named = ", ".join(
            "no weights" if d is None else f"weights {d[:12]}..." for d in sorted(other, key=str)
        )
        raise ValueError(
            f"{path} holds results of {named}, not of this backbone's {backbone[:12]}...: "
            "write to another file, or move this one away"
        )
    return lines


def write_json(path: str | Path, data: Any) -> None:
    """Write a JSON file (indented, NaN allowed) atomically and durably (`wcd.base.atomic`)."""
    atomic_write_json(path, data, indent=2)


class ResultsStore:
    """A sweep's results folder (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @property
    def episodes_path(self) -> Path:
        return self.root / EPISODES

    @property
    def pilot_path(self) -> Path:
        return self.root / PILOT

    def create(self, sweep: dict[str, Any], fingerprint: str, backbone: str | None = None) -> None:
        """Create the folder for a sweep, or check that it holds the same sweep or one that
        this sweep grows (`grows`): then the folder becomes this sweep, and only the new
        variants and episodes run. Anything else is a ValueError.

        `backbone` is the weights' sha256. A folder that ran on other weights is refused even
        under the same options: ``checkpoint`` None (the reference) or a run folder trained
        again names other weights then, and its episodes would mix two backbones. A folder
        written before the digest was recorded ran on `weights_of_record` of its checkpoint,
        and is stamped with it when that is this sweep's."""
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / SWEEP
        record: dict[str, Any] = {"fingerprint": fingerprint, "config": sweep}
        if path.exists():
            old = json.loads(path.read_text())
            ran_on = old.get("backbone")
            if ran_on is None and backbone is not None:
                ran_on = _weights_of_record(old.get("config", {}).get("checkpoint"))
            if backbone is not None and ran_on is not None and ran_on != backbone:
                raise ValueError(
                    f"{self.root} ran on the backbone with weights sha256 {ran_on[:12]}..., this "
                    f"sweep's has {backbone[:12]}... (the reference changed, or the checkpoint "
                    "folder holds another training); use another --out or that checkpoint"
                )
            if old.get("fingerprint") == fingerprint:
                if "backbone" not in old and backbone is not None:
                    write_json(path, {**old, "backbone": backbone})
                return
            if not grows(old.get("config", {}), sweep):
                raise ValueError(
                    f"{self.root} holds a different sweep (fingerprint {old.get('fingerprint')}, "
                    f"this one {fingerprint}); use another --out or the same options (a sweep "
                    "may only grow: more variants, candidate counts or episodes, every other "
                    "option alike)"
                )
            record["grown_from"] = [*old.get("grown_from", []), old.get("fingerprint")]
            backbone = backbone or ran_on
        if backbone is not None:
            record["backbone"] = backbone
        write_json(path, record)

    def backbone(self) -> str:
        """The sha256 of the weights the folder's episodes ran on (`create`); for a folder
        written before it was recorded, `weights_of_record` of its checkpoint."""
        recorded = self.sweep().get("backbone")
        if recorded is not None:
            return str(recorded)
        return _weights_of_record(self.sweep()["config"].get("checkpoint"))

    def sweep(self) -> dict[str, Any]:
        return json.loads((self.root / SWEEP).read_text())

    def episodes(self) -> list[dict[str, Any]]:
        return read_lines(self.episodes_path)

    def report_episodes(self) -> list[dict[str, Any]]:
        """The episode lines a report reads: one per episode (the first line, where a crash
        and a resume wrote one twice: counted twice, it would weigh double in a rate but once
        in a pair). ValueError where the lines name more than one backbone, or one other than
        the folder's (sweep.json): a table over them would mix two models' results."""
        seen: set[tuple[str, int]] = set()
        lines = []
        for line in self.episodes():
            key = (str(line["group"]), int(line["episode"]))
            if key not in seen:
                seen.add(key)
                lines.append(line)
        named = {str(line["backbone"]) for line in lines if line.get("backbone") is not None}
        if (self.root / SWEEP).exists():
            named.add(self.backbone())
        if len(named) > 1:
            listed = ", ".join(f"{d[:12]}..." for d in sorted(named))
            raise ValueError(
                f"{self.root} mixes the results of several backbones (weights {listed}): "
                "report each backbone's episodes from a folder of their own"
            )
        return lines

    def horizons(self) -> dict[str, Any] | None:
        """horizons.json (None if the folder has none)."""
        path = self.root / HORIZONS
        return json.loads(path.read_text()) if path.exists() else None

    def pilot(self) -> list[dict[str, Any]]:
        return read_lines(self.pilot_path)

    def done_episodes(self) -> dict[str, set[int]]:
        """group key -> indices of the episodes with a line."""
        done: dict[str, set[int]] = {}
        for rec in self.episodes():
            done.setdefault(rec["group"], set()).add(int(rec["episode"]))
        return done

    def done_pilot(self) -> set[tuple[str, str, int, int]]:
        return {(r["task"], r["scene"], int(r["seed"]), int(r["prefix"])) for r in self.pilot()}

    def state_dir(self, group_filename: str, after: int) -> Path:
        """The `TaskStateStore` folder of the group's online state after `after` episodes."""
        return self.root / "state" / group_filename / f"after-{after}"

    @contextlib.contextmanager
    def group_lock(self, group_filename: str) -> Iterator[None]:
        """Hold the group's lock: a worker left over from a killed sweep and the restarted
        sweep never run the same group at once."""
        path = self.root / "state" / f"{group_filename}.lock"
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def prune_states(self, group_filename: str, keep_after: int) -> None:
        """Delete the group's states older than `keep_after` (the newest one is all a restart
        needs; they are a few MB each)."""
        folder = self.root / "state" / group_filename
        if not folder.exists():
            return
        for p in folder.glob("after-*"):
            with contextlib.suppress(ValueError, OSError):
                if int(p.name.split("-")[1]) < keep_after:
                    shutil.rmtree(p)


def grows(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Whether the sweep config `new` holds all of `old` and more: the same options but for
    more variants (old's among them), more candidate counts (old's among them) and as many
    episodes per group or more. The episodes a folder holds stay valid then: a group's first k
    episodes (seeds, online state) do not depend on the other groups, their variants and N, or
    on how many episodes follow them."""
    old, new = json.loads(json.dumps(old)), json.loads(json.dumps(new))  # tuples as lists
    rest = {"variants", "n", "episodes"}
    if {k: v for k, v in old.items() if k not in rest} != {
        k: v for k, v in new.items() if k not in rest
    }:
        return False
    try:
        more_variants = set(old["variants"]) <= set(new["variants"])
        more_counts = {int(n) for n in old["n"]} <= {int(n) for n in new["n"]}
        return more_variants and more_counts and int(new["episodes"]) >= int(old["episodes"])
    except (KeyError, TypeError, ValueError):
        return False


def _weights_of_record(checkpoint: str | None) -> str:
    from wcd.wam.tiny.checkpoint import weights_of_record

    return weights_of_record(checkpoint)
