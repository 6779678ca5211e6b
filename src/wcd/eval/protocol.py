"""A selection-sensitive protocol: per task, the scene strength at which Base is middling.

Most episodes of the standard scenes carry no information about selection: a task the base
policy nearly always solves, or never does, leaves nothing for a choice among candidates to
change. A protocol fixes, per task, the hard-scene strength (`wcd.envs.HardSceneConfig
.at_strength`: 0 the easy scene, 1 the standard hard one, above 1 wider ranges and more
distractors) at which Base succeeds about half the time, measured on calibration seeds of its own
(`wcd calibrate`). Sweeps run it as the scene ``protocol`` (`SweepConfig.protocol`).

The rule, from Base's success per (task, level) alone:

1. The rates are made non-increasing in the level (isotonic regression, counts as weights):
   strength only makes the scene harder, so a rise is sampling noise.
2. A task takes the level whose smoothed rate is nearest 50 % among those in [35 %, 65 %]
   (the lower level on a tie); failing that, the nearest in [25 %, 75 %].
3. A task with no level in [25 %, 75 %] is left out of the protocol and listed with its rates.

No selector's result enters: calibration runs Base only.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wcd.base.scenes import scene_name, scene_strength
from wcd.base.stats import wilson

FORMAT = "wcd-protocol/1"
TARGET_BAND = (0.35, 0.65)
"""Where a task's level should put Base's success."""
KEEP_BAND = (0.25, 0.75)
"""Where it must put it for the task to stay in the protocol."""
PROTOCOL_SCENE = "protocol"
"""The scene name under which sweeps run a protocol."""


def isotonic_decreasing(rates: Sequence[float], weights: Sequence[float]) -> list[float]:
    """The non-increasing sequence nearest `rates` in weighted least squares (pool adjacent
    violators): rates [L], weights [L] > 0 -> [L]."""
    if len(rates) != len(weights):
        raise ValueError("rates and weights must have the same length")
    blocks: list[list[float]] = []  # [mean, weight, count]
    for r, w in zip(rates, weights, strict=True):
        blocks.append([float(r), float(w), 1])
        while len(blocks) > 1 and blocks[-2][0] < blocks[-1][0]:
            m2, w2, c2 = blocks.pop()
            m1, w1, c1 = blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, c1 + c2])
    out: list[float] = []
    for mean, _, count in blocks:
        out.extend([mean] * int(count))
    return out


def choose_level(levels: list[float], successes: list[int], counts: list[int]) -> int | None:
    """The index of the level the rule picks, or None (the task is left out).

    Args:
        levels: strengths, increasing.
        successes: Base's successes at each level.
        counts: episodes at each level (each > 0).
    """
    if sorted(levels) != list(levels) or len(set(levels)) != len(levels):
        raise ValueError(f"levels must be strictly increasing, got {levels}")
    if any(c <= 0 for c in counts):
        raise ValueError("every level needs at least one episode")
    smooth = isotonic_decreasing([s / c for s, c in zip(successes, counts, strict=True)], counts)
    for lo, hi in (TARGET_BAND, KEEP_BAND):
        inside = [i for i, r in enumerate(smooth) if lo - 1e-12 <= r <= hi + 1e-12]
        if inside:
            # rounded: 55 % and 45 % are equally near in decimal, if not in binary
            return min(inside, key=lambda i: (round(abs(smooth[i] - 0.5), 9), i))
    return None


@dataclass(frozen=True)
class TaskLevel:
    """One task's calibrated level."""

    level: float
    """Scene strength (0 easy, 1 the standard hard scene)."""
    successes: int
    """Base's successes at that level in calibration."""
    episodes: int
    """Calibration episodes at that level."""

    @property
    def scene(self) -> str:
        """The scene name episodes of this task run in (``easy``, ``hard`` or ``hard@S``)."""
        return scene_name(self.level)

    @property
    def rate(self) -> float:
        return self.successes / self.episodes


@dataclass(frozen=True)
class Protocol:
    """A calibrated protocol: task -> level, with how it was found."""

    tasks: dict[str, TaskLevel]
    """The tasks in the protocol and their levels."""
    excluded: dict[str, str] = field(default_factory=dict)
    """Tasks left out, each with the reason (its rates at every level)."""
    levels: tuple[float, ...] = ()
    """The strengths calibration tried."""
    per_level: dict[str, list[list[int]]] = field(default_factory=dict)
    """task -> [[successes, episodes] per level]: the raw calibration counts."""
    backbone: dict[str, Any] = field(default_factory=dict)
    """Which backbone it was calibrated for: checkpoint and weights digest."""
    calibration: dict[str, Any] = field(default_factory=dict)
    """The seeds and episodes used (the calibration sweep's config)."""

    def scene_for(self, task: str) -> str:
        """The scene `task` runs in under this protocol; KeyError for a task it leaves out."""
        if task not in self.tasks:
            why = self.excluded.get(task, "not calibrated")
            raise KeyError(f"the protocol has no level for {task} ({why})")
        return self.tasks[task].scene

    @property
    def strongest(self) -> float:
        """The strongest level any task runs at (at least 1)."""
        return max([1.0, *(t.level for t in self.tasks.values())])

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "rule": {"target": list(TARGET_BAND), "keep": list(KEEP_BAND), "isotonic": True},
            "tasks": {
                t: {
                    "level": v.level,
                    "scene": v.scene,
                    "successes": v.successes,
                    "episodes": v.episodes,
                    "rate": round(v.rate, 4),
                    "interval": [round(x, 4) for x in wilson(v.successes, v.episodes)],
                }
                for t, v in sorted(self.tasks.items())
            },
            "excluded": dict(sorted(self.excluded.items())),
            "levels": list(self.levels),
            "per_level": dict(sorted(self.per_level.items())),
            "backbone": self.backbone,
            "calibration": self.calibration,
        }

    def digest(self) -> str:
        """A hash of the task -> level map (what decides a sweep's episodes)."""
        levels = {t: v.level for t, v in sorted(self.tasks.items())}
        return hashlib.sha256(json.dumps(levels, sort_keys=True).encode()).hexdigest()[:16]


def protocol_from_counts(
    counts: dict[str, list[tuple[int, int]]],
    levels: tuple[float, ...],
    backbone: dict[str, Any] | None = None,
    calibration: dict[str, Any] | None = None,
) -> Protocol:
    """Apply the rule to Base's calibration counts: task -> [(successes, episodes) per level]."""
    tasks: dict[str, TaskLevel] = {}
    excluded: dict[str, str] = {}
    for task, per in sorted(counts.items()):
        if len(per) != len(levels):
            raise ValueError(f"{task}: {len(per)} counts for {len(levels)} levels")
        pick = choose_level(list(levels), [s for s, _ in per], [n for _, n in per])
        if pick is None:
            rates = ", ".join(
                f"{scene_name(lv)} {s}/{n}" for lv, (s, n) in zip(levels, per, strict=True)
            )
            excluded[task] = f"no level brings Base into 25-75 % ({rates})"
        else:
            s, n = per[pick]
            tasks[task] = TaskLevel(level=levels[pick], successes=s, episodes=n)
    return Protocol(
        tasks=tasks,
        excluded=excluded,
        levels=tuple(levels),
        per_level={t: [list(x) for x in per] for t, per in counts.items()},
        backbone=backbone or {},
        calibration=calibration or {},
    )


_ENTRY_KEYS = {"level", "scene", "successes", "episodes", "rate", "interval"}
"""The fields of a task's entry (`Protocol.to_json`); the last three are derived, and ``scene``
must agree with ``level``."""


def _task_level(path: Path, task: str, v: Any) -> TaskLevel:
    """One task's entry, checked: a real level that names a scene, whole counts with
    0 <= successes <= episodes, a ``scene`` that is the level's, no unknown field."""
    bad = f"{path}: bad entry for {task}: {v!r:.200}"
    if not isinstance(v, dict) or not {"level", "successes", "episodes"} <= set(v):
        raise ValueError(f"{bad} (it needs level, successes and episodes)")
    if set(v) - _ENTRY_KEYS:
        raise ValueError(f"{bad} (unknown fields {sorted(set(v) - _ENTRY_KEYS)})")
    level, n, s = v["level"], v["episodes"], v["successes"]
    numbers = isinstance(level, int | float) and not isinstance(level, bool)
    counts = all(isinstance(c, int) and not isinstance(c, bool) for c in (n, s))
    if not (numbers and counts and math.isfinite(level) and n > 0 and 0 <= s <= n):
        raise ValueError(f"{bad} (a finite level and whole counts, 0 <= successes <= episodes)")
    scene_strength(scene_name(float(level)))  # a valid strength
    if "scene" in v and v["scene"] != scene_name(float(level)):
        raise ValueError(f"{bad} (its scene is not its level's, {scene_name(float(level))})")
    return TaskLevel(level=float(level), successes=s, episodes=n)


def load_protocol(path: str | Path) -> Protocol:
    """Read a protocol file; ValueError for one that is not (or not a valid) protocol."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(
            f"no protocol file at {path} (write one with wcd calibrate)"
        ) from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a {FORMAT} protocol file")
    entries = data.get("tasks", {})
    if not isinstance(entries, dict):
        raise ValueError(f"{path}: 'tasks' must map each task to its level, got {entries!r:.80}")
    tasks = {str(task): _task_level(path, task, v) for task, v in entries.items()}
    if not tasks:
        raise ValueError(f"{path}: the protocol keeps no task")
    return Protocol(
        tasks=tasks,
        excluded={str(k): str(v) for k, v in data.get("excluded", {}).items()},
        levels=tuple(float(x) for x in data.get("levels", ())),
        per_level=data.get("per_level", {}),
        backbone=data.get("backbone", {}),
        calibration=data.get("calibration", {}),
    )


def write_protocol(protocol: Protocol, path: str | Path) -> Path:
    """Write `protocol` as JSON (atomically)."""
    from wcd.base.atomic import atomic_write_json

    path = Path(path)
    atomic_write_json(path, protocol.to_json())
    return path
