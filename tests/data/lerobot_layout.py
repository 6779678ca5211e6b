"""A small writer of LeRobot v3.0 folders as LeRobot itself lays them out, for reader tests.

It writes what LeRobot 0.4.4's `LeRobotDataset.save_episode` leaves on disk, without LeRobot:
data rows of (observation, action) with no row after the last action, `tasks.parquet` with the
task strings as the pandas index, episode rows with ``tasks`` and the data (and video)
locations, and, for a video camera, all episodes concatenated in one MP4 file, each a time
range of it (``videos/<key>/from_timestamp``).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FPS = 10
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="PNG")
    return buf.getvalue()


def make_episodes(lengths: list[int], size: int = 16, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Episodes of N rows each: frames whose brightness codes (episode, row), states, actions."""
    rng = np.random.default_rng(seed)
    out: list[dict[str, np.ndarray]] = []
    level = 8
    for n in lengths:
        frames = np.zeros((n, size, size, 3), np.uint8)
        for t in range(n):
            frames[t] = level
            frames[t, : size // 2, :, 1] = 255 - level  # not a flat colour: a codec keeps it
            level += 6
        out.append(
            {
                "frames": frames,
                "state": rng.normal(size=(n, 3)).astype(np.float32),
                "action": rng.uniform(-2, 2, size=(n, 2)).astype(np.float32),
            }
        )
    return out


def write_video(path: Path, frames: np.ndarray, fps: int) -> None:
    """Frames [N, H, W, 3] -> one H.264 (yuv420p) MP4 at `fps`."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "10", "g": "4"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def write_lerobot(
    root: Path,
    episodes: list[dict[str, np.ndarray]],
    tasks: list[str],
    video: bool = False,
    image_key: str = "observation.image",
    state_key: str = "observation.state",
    action_key: str = "action",
) -> Path:
    """Write `episodes` (see `make_episodes`) with task string `tasks[e]` as LeRobot would."""
    size = episodes[0]["frames"].shape[1]
    unique = list(dict.fromkeys(tasks))
    n_total = sum(len(ep["frames"]) for ep in episodes)
    features = {
        image_key: {
            "dtype": "video" if video else "image",
            "shape": [size, size, 3],
            "names": ["height", "width", "channels"],
        },
        state_key: {"dtype": "float32", "shape": [3], "names": None},
        action_key: {"dtype": "float32", "shape": [2], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    cols: dict[str, list] = {k: [] for k in features if not (video and k == image_key)}
    ep_rows = []
    index = 0
    elapsed = 0.0
    for e, ep in enumerate(episodes):
        n = len(ep["frames"])
        if not video:
            cols[image_key] += [{"bytes": png(f), "path": None} for f in ep["frames"]]
        cols[state_key] += ep["state"].tolist()
        cols[action_key] += ep["action"].tolist()
        cols["timestamp"] += (np.arange(n) / FPS).astype(np.float32).tolist()
        cols["frame_index"] += list(range(n))
        cols["episode_index"] += [e] * n
        cols["index"] += list(range(index, index + n))
        cols["task_index"] += [unique.index(tasks[e])] * n
        row = {
            "episode_index": e,
            "tasks": [tasks[e]],
            "length": n,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": index,
            "dataset_to_index": index + n,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        if video:
            row.update(
                {
                    f"videos/{image_key}/chunk_index": 0,
                    f"videos/{image_key}/file_index": 0,
                    f"videos/{image_key}/from_timestamp": elapsed,
                    f"videos/{image_key}/to_timestamp": elapsed + n / FPS,
                }
            )
        ep_rows.append(row)
        index += n
        elapsed += n / FPS
    types = {
        image_key: IMAGE_TYPE,
        state_key: pa.list_(pa.float32(), 3),
        action_key: pa.list_(pa.float32(), 2),
        "timestamp": pa.float32(),
    }
    table = pa.table({k: pa.array(v, type=types.get(k, pa.int64())) for k, v in cols.items()})
    data = root / "data/chunk-000/file-000.parquet"
    data.parent.mkdir(parents=True)
    pq.write_table(table, data)
    if video:
        video_path = root / f"videos/{image_key}/chunk-000/file-000.mp4"
        write_video(video_path, np.concatenate([ep["frames"] for ep in episodes]), FPS)
    episodes_path = root / "meta/episodes/chunk-000/file-000.parquet"
    episodes_path.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(ep_rows), episodes_path)
    # what pandas writes for a DataFrame indexed by the task strings
    tasks_table = pa.table({"task_index": list(range(len(unique))), "__index_level_0__": unique})
    pq.write_table(tasks_table, root / "meta/tasks.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": None,
        "total_episodes": len(episodes),
        "total_frames": n_total,
        "total_tasks": len(unique),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": FPS,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        if video
        else None,
        "features": features,
    }
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    return root
