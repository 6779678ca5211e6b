"""Reading a testbed back: one `State` per decision state, its arrays loaded on demand."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wcd.record import StepRecord
from wcd.scores.consensus import consensus
from wcd.scores.magnitude import action_magnitude
from wcd.scores.motion import imagined_motion
from wcd.testbed.build import BACKBONE_KEY, CONFIG


@dataclass
class State:
    """One decision state: the candidates' scores and every branch's outcome."""

    line: dict[str, Any]
    """The stored line (ids, the planner's record, the branches)."""
    arrays: Any = field(repr=False)
    """The group's npz file (opened lazily by numpy)."""
    key: str
    """This state's prefix in `arrays`."""
    _loaded: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """Arrays read so far (an npz member is decompressed on every read)."""

    @cached_property
    def record(self) -> StepRecord:
        """The planner's record; scores that are functions of the stored candidates alone and
        that the recording lacks (it predates them) are filled in from the arrays."""
        record = StepRecord.from_dict(self.line["record"])
        if record.scores.get("magnitude") is None:
            actions = torch.as_tensor(self.array("actions"))
            record.scores["magnitude"] = action_magnitude(actions).tolist()
        if record.scores.get("motion") is None:
            video, last = torch.as_tensor(self.array("video")), self.array("last_real")
            record.scores["motion"] = imagined_motion(video, torch.as_tensor(last)).tolist()
        if record.scores.get("action_consensus") is None:
            actions = torch.as_tensor(self.array("actions"))
            record.scores["action_consensus"] = consensus(actions).tolist()
        if record.scores.get("latent_consensus") is None:
            video = torch.as_tensor(self.array("video"))
            record.scores["latent_consensus"] = consensus(video).tolist()
        return record

    @property
    def n(self) -> int:
        return int(self.line["n"])

    @property
    def episode(self) -> str:
        """The Base episode the state was recorded in: "task|scene|seed" (the unit that the
        intervals resample and that a tune and a test split must not share)."""
        return f"{self.line['task']}|{self.line['scene']}|{self.line['seed']}"

    @property
    def finished(self) -> bool:
        """Whether the branches' episodes were finished by Base (outcome "episode"), so that
        their eventual success is known; a per-step testbed's (outcome "chunk") are not."""
        return "success" in self.line["branches"][0]

    @cached_property
    def success(self) -> np.ndarray:
        """bool [N] whether each branch's episode, finished by Base, succeeded."""
        if not self.finished:
            raise ValueError(
                f"state {self.line['id']} is of a per-step testbed: no episode outcome"
            )
        return np.asarray([b["success"] for b in self.line["branches"]], dtype=bool)

    @cached_property
    def lookahead(self) -> np.ndarray | None:
        """[N] the progress after each candidate's chunk and the Base chunks that followed it
        (`TestbedConfig.then_base`), or None where the testbed did not look further."""
        if "lookahead_progress" not in self.line["branches"][0]:
            return None
        values = [b["lookahead_progress"] for b in self.line["branches"]]
        return np.asarray(values, dtype=np.float64)

    @cached_property
    def progress(self) -> np.ndarray:
        """[N] the progress each branch's own chunk made (success in it, then its end reward)."""
        return np.asarray(self.line["record"]["scores"]["progress"], dtype=np.float64)

    @property
    def disagree(self) -> bool:
        """Whether the branches differ in eventual success (where a choice can matter); for a
        per-step testbed, in success within their own chunk."""
        if self.finished:
            return bool(self.success.any() and not self.success.all())
        chunk = [bool(b["chunk_success"]) for b in self.line["branches"]]
        return any(chunk) and not all(chunk)

    def has(self, name: str) -> bool:
        """Whether the state stores the array `name` (older testbeds lack some)."""
        return f"{self.key}/{name}" in self.arrays.files

    def array(self, name: str) -> np.ndarray:
        """video [N, K, C, H, W] (imagined), real [N, K, C, H, W] (NaN past a branch's end),
        actions [N, L, A], last_real [C, H, W], state [S] (the proprioception at the decision;
        testbeds built since it is recorded)."""
        if name not in self._loaded:
            self._loaded[name] = np.asarray(self.arrays[f"{self.key}/{name}"])
        return self._loaded[name]


def testbed_checkpoint(root: str | Path) -> str | None:
    """The checkpoint the testbed in `root` was built with (None: the shipped reference). A
    testbed stored before the weights digest was recorded, with None, was built on the
    reference of then (`REFERENCE_BEFORE_DIGESTS`), which it names."""
    from wcd.wam.tiny.checkpoint import REFERENCE_BEFORE_DIGESTS

    stored = testbed_settings(root)
    if stored.get("checkpoint") is None and BACKBONE_KEY not in stored:
        return REFERENCE_BEFORE_DIGESTS
    return stored.get("checkpoint")


def testbed_backbone(root: str | Path) -> Any:
    """The backbone the testbed in `root` was built on, loaded; a ValueError where its
    checkpoint now holds other weights (the reference changed, or the run folder was trained
    again), whose latents the stored candidates are not."""
    from wcd.eval.runner import load_backbone

    checkpoint = testbed_checkpoint(root)
    model = load_backbone(checkpoint)
    built_on, now = testbed_weights(root), getattr(model, "weights_sha256", None)
    if built_on is not None and now is not None and built_on != now:
        raise ValueError(
            f"{root} was built on the backbone with weights sha256 {built_on[:12]}...; its "
            f"checkpoint ({checkpoint or 'the reference'}) now holds {now[:12]}..."
        )
    return model


def testbed_weights(root: str | Path) -> str | None:
    """The weights digest of the backbone the testbed in `root` was built on: as recorded, or
    for a testbed built before it was, `weights_of_record` of its checkpoint (None where that
    is gone)."""
    from wcd.wam.tiny.checkpoint import weights_of_record

    stored = testbed_settings(root)
    if stored.get(BACKBONE_KEY) is not None:
        return str(stored[BACKBONE_KEY])
    try:
        return weights_of_record(stored.get("checkpoint"))
    except FileNotFoundError:
        return None


def testbed_settings(root: str | Path) -> dict[str, Any]:
    """The testbed.json of `root`: the fields of its `TestbedConfig` and the weights digest."""
    path = Path(root) / CONFIG
    if not path.exists():
        raise FileNotFoundError(f"{root} is not a testbed (no {CONFIG}); run wcd testbed build")
    return dict(json.loads(path.read_text()))


def load_states(root: str | Path) -> list[State]:
    """Every state of the testbed in `root`, in group then state order."""
    root = Path(root)
    if not (root / CONFIG).exists():
        raise FileNotFoundError(f"{root} is not a testbed (no {CONFIG}); run wcd testbed build")
    states = []
    for path in sorted((root / "states").glob("*.jsonl")):
        arrays = np.load(root / "arrays" / f"{path.stem}.npz")
        for i, text in enumerate(path.read_text().splitlines()):
            states.append(State(line=json.loads(text), arrays=arrays, key=str(i)))
    return states
