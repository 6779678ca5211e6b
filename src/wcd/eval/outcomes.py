"""A results folder's outcome lines: what the success tables need, without per-step records.

A sweep's `episodes.jsonl` holds every decision of every episode (scores, timings, errors),
hundreds of MB for a headline sweep. Its outcome lines keep one small line per episode, so the
measured artefacts of the headline sweeps can live in the repository and anyone can recompute
their tables:

    export_outcomes("runs/protocol-v2", "results/protocol-v2")   # or wcd report --outcomes
    wcd report results/protocol-v2                               # the success tables again

The exported folder is itself a results folder (`wcd.eval.store`): `episodes.jsonl` with
`OUTCOME_FIELDS` and the backbone's weights digest, beside the sweep's `sweep.json`,
`horizons.json` and `protocol.json` as they were. The success tables, paired differences,
headroom and N-scaling of `wcd report` come out the same as from the full folder; the analyses
that read decisions (selection quality, early error, latency) come out empty.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from wcd.base.atomic import atomic_write
from wcd.eval.store import EPISODES, HORIZONS, PROTOCOL_COPY, SWEEP, ResultsStore

OUTCOME_FIELDS = (
    "group",
    "task",
    "scene",
    "variant",
    "n",
    "seed_group",
    "episode",
    "seed",
    "success",
    "steps",
)
"""The fields of an episode line an outcome line keeps. It adds ``env_scene``, the scene the
episode ran at (a protocol task's level, e.g. ``hard@2``; an episode line names it only where it
differs from ``scene``), and ``backbone``, the weights' sha256."""

CARRIED = (SWEEP, HORIZONS, PROTOCOL_COPY)
"""The files of the results folder copied beside the outcome lines, where it has them."""


def outcome_line(record: dict[str, Any], backbone: str) -> dict[str, Any]:
    """An episode line (`wcd.eval.runner.episode_record`) reduced to its outcome, ``backbone``
    the folder's weights digest unless the line names its own (an outcome line exported again).

    Raises:
        KeyError: the line lacks one of `OUTCOME_FIELDS` (not an episode line of a sweep).
    """
    missing = [k for k in OUTCOME_FIELDS if k not in record]
    if missing:
        raise KeyError(f"episode line of {record.get('group')!r} lacks {missing}")
    return {
        **{k: record[k] for k in OUTCOME_FIELDS},
        "env_scene": record.get("env_scene", record["scene"]),
        "backbone": record.get("backbone", backbone),
    }


def export_outcomes(run: str | Path, out: str | Path) -> Path:
    """Write the outcome lines of the results folder `run` into the folder `out`; returns
    `out`'s episodes file.

    Raises:
        FileNotFoundError: `run` holds no sweep.
        ValueError: `out` is `run` itself (the export would replace the full lines).
    """
    run, out = Path(run), Path(out)
    store = ResultsStore(run)
    if not (run / SWEEP).exists():
        raise FileNotFoundError(f"{run} holds no {SWEEP}: not a results folder of wcd eval")
    if out.resolve() == run.resolve():
        raise ValueError(f"the outcome lines of {run} would replace its own episode lines")
    backbone = store.backbone()
    lines = sorted(
        (outcome_line(r, backbone) for r in store.episodes()),
        key=lambda r: (r["group"], int(r["episode"])),
    )
    out.mkdir(parents=True, exist_ok=True)
    for name in CARRIED:
        if (run / name).exists():
            shutil.copyfile(run / name, out / name)
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in lines)
    atomic_write(out / EPISODES, text)
    return out / EPISODES
