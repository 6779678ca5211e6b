"""Writing a demonstrations dataset: staged episodes, then the LeRobotDataset v3.0 files.

Collection writes each finished episode to its own staging file, ``staging/<task>/<slot>.parquet``
(T + 1 frame rows with PNG frames, the last one the observation after the last action; the
episode's metadata and its image statistics in the parquet schema metadata), by writing a
temporary file and renaming it: a staged episode is either complete or absent, which is what makes
an interrupted collection resumable without duplicated or lost episodes. `finalize` then writes
the v3.0 layout (see `wcd.data.format`) from the staged episodes in a fixed order (task order, then
slot), so the result does not depend on which worker finished first, and removes the staging.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wcd.base.atomic import (
    atomic_write_with,
    fsync_file,
    fsync_folder,
    make_folders,
    remove_stale_temporaries,
)
from wcd.data import format as fmt
from wcd.data import stats as dset_stats
from wcd.data.styles import PLAIN

if TYPE_CHECKING:
    from wcd.data.rollout import EpisodeData

STAGING = "staging"
_META_KEY = b"wcd.episode"


def staged_path(root: Path, task: str, slot: int) -> Path:
    """Where the episode of `task`'s slot `slot` is staged."""
    return root / STAGING / task / f"{slot:06d}.parquet"


def episode_table(ep: EpisodeData, camera: str) -> pa.Table:
    """The staged frame rows of one episode: T + 1, the last one the observation after the last
    action (zero action, flagged); global indices are left at 0 and set by `finalize`."""
    n = ep.length + 1
    pad = np.zeros((1, 4), np.float32)
    schema = fmt.frame_schema(camera, staged=True)
    images = [{"bytes": fmt.encode_png(f), "path": None} for f in ep.frames]
    final = np.zeros(n, bool)
    final[-1] = True
    cols = {
        fmt.image_key(camera): pa.array(images, type=schema.field(0).type),
        "observation.state": fmt.vec_column(ep.states),
        "action": fmt.vec_column(np.concatenate([ep.actions, pad])),
        "expert_action": fmt.vec_column(np.concatenate([ep.expert_actions, pad])),
        "next.reward": pa.array(np.append(ep.rewards, 0.0).astype(np.float32)),
        "next.success": pa.array(np.append(ep.successes, False)),
        fmt.LEGACY_FINAL_FRAME: pa.array(final),
        "timestamp": pa.array((np.arange(n) / fmt.FPS).astype(np.float32)),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.zeros(n, np.int64)),
        "index": pa.array(np.zeros(n, np.int64)),
        "task_index": pa.array(np.zeros(n, np.int64)),
    }
    return pa.Table.from_pydict(cols, schema=schema)


def write_staged(
    root: Path, slot: int, ep: EpisodeData, camera: str, attempts: int, failures: int
) -> Path:
    """Stage one successful episode atomically; returns its path."""
    table = episode_table(ep, camera)
    meta = {
        "task": ep.task,
        "instruction": ep.instruction,
        "scene": ep.scene,
        "seed": ep.seed,
        "slot": slot,
        "length": ep.length + 1,
        "attempts": attempts,
        "failures": failures,
        "randomization": ep.randomization,
        "style": ep.style.to_json(),
        # over the T frames that become dataset rows (computed here, in the worker, so that
        # finalizing does not decode every frame again)
        "image_stats": dset_stats.to_json({"image": dset_stats.image_stats(ep.frames[:-1])})[
            "image"
        ],
    }
    table = table.replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
    path = staged_path(root, ep.task, slot)
    # atomic: the episode appears complete or not at all
    atomic_write_with(path, lambda tmp: pq.write_table(table, tmp))
    return path


def read_staged_meta(path: Path) -> dict[str, Any]:
    """The metadata of a staged episode (without reading its frames)."""
    try:
        raw = pq.read_schema(path).metadata or {}
        return json.loads(raw[_META_KEY])
    except (OSError, KeyError, pa.ArrowInvalid, json.JSONDecodeError) as exc:
        raise fmt.DatasetError(f"staged episode {path} is corrupt ({exc})") from None


def clean_partial(root: Path) -> int:
    """Remove the temporary files left by interrupted workers (those of live workers stay);
    returns how many."""
    staging = root / STAGING
    if not staging.is_dir():
        return 0
    folders = [staging, *(p for p in staging.iterdir() if p.is_dir() and not p.is_symlink())]
    return sum(len(remove_stale_temporaries(folder)) for folder in folders)


def _tasks_table(instructions: list[str], names: list[str]) -> pa.Table:
    """meta/tasks.parquet: task_index and wcd.task_name per task string.

    LeRobot reads this file with pandas and looks tasks up by the DataFrame's index, so the
    task string is marked as the pandas index in the schema metadata (what pandas itself
    writes); to arrow, and to our reader, it is an ordinary column.
    """
    table = pa.table(
        {
            "task_index": pa.array(range(len(instructions)), pa.int64()),
            "wcd.task_name": pa.array(names, pa.string()),
            "task": pa.array(instructions, pa.string()),
        }
    )
    column = lambda name, kind, np_kind: {
        "name": name,
        "field_name": name,
        "pandas_type": kind,
        "numpy_type": np_kind,
        "metadata": None,
    }
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            column("task_index", "int64", "int64"),
            column("wcd.task_name", "unicode", "object"),
            column("task", "unicode", "object"),
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


@dataclass(frozen=True)
class DatasetSummary:
    """What `finalize` wrote."""

    episodes: int
    frames: int
    tasks: int
    attempts: dict[str, int]
    failures: dict[str, int]


def _final_observation(table: pa.Table, camera: str) -> tuple[pa.Table, dict[str, Any]]:
    """Split a staged episode into its T dataset rows and the observation after the last action
    (episode-row columns: its PNG frame and its state)."""
    n = table.num_rows - 1
    last = table.slice(n, 1)
    image = last.column(fmt.image_key(camera))[0].as_py()
    state = fmt.vec_from_column(last.column("observation.state"))[0]
    rows = table.slice(0, n)
    rows = rows.drop_columns([fmt.LEGACY_FINAL_FRAME])
    return rows, {fmt.FINAL_IMAGE: image["bytes"], fmt.FINAL_STATE: state.tolist()}


def _row_stats(
    rows: pa.Table, camera: str, image: dict[str, Any] | None
) -> dict[str, dset_stats.Stats]:
    """LeRobot's per-episode statistics of every numeric feature of the frame rows."""
    out: dict[str, dset_stats.Stats] = {}
    key = fmt.image_key(camera)
    if image is None:  # staged by an earlier version: decode the frames
        images = rows.column(key).combine_chunks()
        assert isinstance(images, pa.StructArray)
        pngs = cast("list[bytes]", images.field("bytes").to_pylist())  # never null in staging
        out[key] = dset_stats.image_stats(np.stack([fmt.decode_png(b) for b in pngs]))
    else:
        out[key] = dset_stats.from_json({key: image})[key]
    for name in rows.column_names:
        if name == key:
            continue
        column = rows.column(name)
        if pa.types.is_fixed_size_list(column.type):
            values = fmt.vec_from_column(column)
        else:
            values = column.to_numpy(zero_copy_only=False).astype(np.float64)
        out[name] = dset_stats.vector_stats(values)
    return out


def finalize(
    root: Path,
    tasks: list[str],
    slots: int,
    camera: str,
    height: int,
    width: int,
    extra_info: dict[str, Any] | None = None,
) -> DatasetSummary:
    """Write the LeRobot v3.0 files from the staged episodes and remove the staging folder.

    Expects exactly `slots` staged episodes per task; raises DatasetError otherwise.
    `extra_info` goes into meta/wcd.json beside the camera.
    """
    from wcd.envs.tasks import instruction

    paths = [[staged_path(root, t, s) for s in range(slots)] for t in tasks]
    missing = [str(p) for row in paths for p in row if not p.exists()]
    if missing:
        raise fmt.DatasetError(f"{len(missing)} staged episodes are missing, e.g. {missing[0]}")
    instructions = [instruction(t) for t in tasks]
    unique_instr = list(dict.fromkeys(instructions))
    task_index = {t: unique_instr.index(instruction(t)) for t in tasks}

    schema = fmt.frame_schema(camera)
    cap = fmt.DATA_FILES_SIZE_MB * 1024 * 1024
    chunk, file, file_bytes, writer = 0, 0, 0, None
    ep_rows: list[dict[str, Any]] = []
    ep_stats: list[dict[str, dset_stats.Stats]] = []
    attempts: dict[str, int] = {}
    failures: dict[str, int] = {}
    index = 0
    ep_index = 0
    data_files: list[Path] = []
    try:
        for task, row in zip(tasks, paths, strict=True):
            for path in row:
                meta = read_staged_meta(path)
                table, final = _final_observation(pq.read_table(path), camera)
                n = table.num_rows
                if writer is not None and file_bytes > cap:
                    writer.close()
                    writer, file_bytes = None, 0
                    file += 1
                    if file >= fmt.CHUNKS_SIZE:
                        chunk, file = chunk + 1, 0
                if writer is None:
                    out = root / fmt.DATA_PATH.format(chunk_index=chunk, file_index=file)
                    make_folders(out.parent)
                    writer = pq.ParquetWriter(out, schema)
                    data_files.append(out)
                table = table.replace_schema_metadata(None)
                for name, values in (
                    ("episode_index", np.full(n, ep_index, np.int64)),
                    ("index", np.arange(index, index + n, dtype=np.int64)),
                    ("task_index", np.full(n, task_index[task], np.int64)),
                ):
                    table = table.set_column(
                        table.schema.get_field_index(name), name, pa.array(values)
                    )
                table = table.cast(schema)
                writer.write_table(table)
                file_bytes += table.nbytes
                stats = _row_stats(table, camera, meta.get("image_stats"))
                ep_stats.append(stats)
                ep_rows.append(
                    {
                        "episode_index": ep_index,
                        "tasks": [meta["instruction"]],
                        "length": n,
                        "data/chunk_index": chunk,
                        "data/file_index": file,
                        "dataset_from_index": index,
                        "dataset_to_index": index + n,
                        # one episodes file; LeRobot reads these to find it (and to resume)
                        "meta/episodes/chunk_index": 0,
                        "meta/episodes/file_index": 0,
                        **dset_stats.episode_columns(stats),
                        "wcd.task": task,
                        "wcd.scene": meta["scene"],
                        "wcd.seed": int(meta["seed"]),
                        "wcd.slot": int(meta["slot"]),
                        "wcd.attempts": int(meta["attempts"]),
                        "wcd.randomization": json.dumps(meta["randomization"]),
                        # staged before styles existed: the plain expert
                        "wcd.style": json.dumps(meta.get("style", PLAIN.to_json())),
                        **final,
                    }
                )
                attempts[task] = attempts.get(task, 0) + int(meta["attempts"])
                failures[task] = failures.get(task, 0) + int(meta["failures"])
                index += n
                ep_index += 1
    finally:
        if writer is not None:
            writer.close()
    # info.json (written last) marks the dataset complete and the staging is deleted after it:
    # the frames it points to must be on the disk first
    for path in data_files:
        fsync_file(path)
    for folder in dict.fromkeys(path.parent for path in data_files):
        fsync_folder(folder)

    ep_table = pa.Table.from_pylist(ep_rows)
    atomic_write_with(
        root / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0),
        lambda tmp: pq.write_table(ep_table, tmp),
    )
    tasks_table = _tasks_table(unique_instr, [tasks[instructions.index(i)] for i in unique_instr])
    atomic_write_with(root / "meta" / "tasks.parquet", lambda tmp: pq.write_table(tasks_table, tmp))
    fmt.write_json(root / "meta" / "stats.json", dset_stats.to_json(dset_stats.merge_all(ep_stats)))
    fmt.write_json(root / fmt.WCD_META, {"camera": camera, **(extra_info or {})})
    info = {
        "codebase_version": fmt.CODEBASE_VERSION,
        "robot_type": "sawyer",
        "fps": fmt.FPS,
        "total_episodes": ep_index,
        "total_frames": index,
        "total_tasks": len(unique_instr),
        "chunks_size": fmt.CHUNKS_SIZE,
        "data_files_size_in_mb": fmt.DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": 200,
        "data_path": fmt.DATA_PATH,
        "video_path": None,
        "features": fmt.features(camera, height, width),
        "splits": {"train": f"0:{ep_index}"},
    }
    fmt.write_json(root / "meta" / "info.json", info)  # written last: marks the dataset complete
    shutil.rmtree(root / STAGING, ignore_errors=True)
    return DatasetSummary(ep_index, index, len(unique_instr), attempts, failures)
