"""The on-disk layout of a demonstrations dataset (LeRobotDataset v3.0) and its frame schema.

Layout under the dataset root::

    meta/info.json                               codebase_version "v3.0", fps, features, totals
    meta/stats.json                              min, max, mean, std, count, q01..q99 per feature
    meta/tasks.parquet                           task_index, task (instruction), wcd.task_name
    meta/episodes/chunk-000/file-000.parquet     one row per episode, with per-episode stats
    data/chunk-000/file-000.parquet              one row per frame, many episodes per file
    meta/wcd.json                                wcd's own metadata (camera, tasks, collection)
    meta/wcd_collect.json                        the collection config (for resuming)

Frames are stored as PNG images in an image column (LeRobot's ``image`` dtype: a struct of
``bytes`` and ``path``), so frames round-trip exactly. An episode with T actions has T frame rows,
as LeRobot expects (every row an observation and the action taken from it): row t holds the frame
and state observed before action t, the action, and the reward and success after it (the last row
has ``next.success`` True). The observation after the last action, which no action follows, is not
a row: its frame (PNG) and state are kept in the episode's row of meta/episodes
(``wcd.final_image``, ``wcd.final_state``), where `wcd.data.DemoDataset` finds it.

wcd's metadata lives in meta/wcd.json and in the ``wcd.*`` columns of meta/episodes, not in
info.json: LeRobot rebuilds info.json from the keys it knows whenever it edits a dataset. Datasets
of the earlier layout (``info.json["wcd"]``, a terminal row flagged ``wcd.final_frame``) are read
too.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from wcd.base.atomic import atomic_write_json

CODEBASE_VERSION = "v3.0"
FPS = 80  # Meta-World: 5 substeps of 2.5 ms per control step
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILES_SIZE_MB = 100  # data files roll over past this size
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
COLLECT_CONFIG = "meta/wcd_collect.json"
WCD_META = "meta/wcd.json"  # wcd's dataset metadata, beside LeRobot's files
FINAL_IMAGE = "wcd.final_image"  # meta/episodes: PNG of the observation after the last action
FINAL_STATE = "wcd.final_state"  # meta/episodes: the state after the last action
LEGACY_FINAL_FRAME = "wcd.final_frame"  # earlier layout: flags the terminal frame row
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]


class DatasetError(ValueError):
    """A folder that is not a readable demonstrations dataset (missing or corrupt files)."""


def image_key(camera: str) -> str:
    """The LeRobot feature key of a camera's frames."""
    return f"observation.images.{camera}"


def features(camera: str, height: int, width: int) -> dict[str, dict[str, Any]]:
    """The ``features`` entry of info.json: dtype, shape and names per key."""
    vec = lambda names: {"dtype": "float32", "shape": [len(names)], "names": names}
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}
    return {
        image_key(camera): {
            "dtype": "image",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
        },
        "observation.state": vec(STATE_NAMES),
        "action": vec(ACTION_NAMES),
        "expert_action": vec(ACTION_NAMES),
        "next.reward": scalar("float32"),
        "next.success": scalar("bool"),
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
    }


_IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def frame_schema(camera: str, staged: bool = False) -> pa.Schema:
    """The arrow schema of frame rows (data/*.parquet).

    ``staged``: the schema of a staged episode, which also holds the observation after the last
    action as a last row flagged ``wcd.final_frame`` (`wcd.data.writer` moves it out on
    finalizing).
    """
    vec4 = pa.list_(pa.float32(), 4)
    flag = [(LEGACY_FINAL_FRAME, pa.bool_())] if staged else []
    return pa.schema(
        [
            (image_key(camera), _IMAGE_TYPE),
            ("observation.state", vec4),
            ("action", vec4),
            ("expert_action", vec4),
            ("next.reward", pa.float32()),
            ("next.success", pa.bool_()),
            *flag,
            ("timestamp", pa.float32()),
            ("frame_index", pa.int64()),
            ("episode_index", pa.int64()),
            ("index", pa.int64()),
            ("task_index", pa.int64()),
        ]
    )


def encode_png(frame: np.ndarray) -> bytes:
    """uint8 [H, W, 3] -> PNG bytes (lossless)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> uint8 [H, W, 3]."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def vec_column(rows: np.ndarray) -> pa.Array:
    """float32 [N, 4] -> a fixed-size-list arrow column."""
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(rows.reshape(-1)), rows.shape[1])


def vec_from_column(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A fixed-size-list arrow column -> float32 [N, width]."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    assert isinstance(column, pa.FixedSizeListArray)
    width = column.type.list_size
    return np.asarray(column.flatten().to_numpy(zero_copy_only=False), np.float32).reshape(
        -1, width
    )


def read_json(path: Path) -> dict[str, Any]:
    """Load a JSON file, raising DatasetError (with the path) when missing or corrupt."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path} is missing") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path} is not valid JSON ({exc})") from None


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write JSON atomically and durably (a reader never sees a half-written file)."""
    atomic_write_json(path, data, indent=2)
