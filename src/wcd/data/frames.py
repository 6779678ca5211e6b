"""Decoding the frames of one episode: image columns (PNG, JPEG, ...) and video files.

LeRobot v3.0 stores a camera either as an ``image`` feature, a column of structs ``{bytes,
path}`` in the data files, or as a ``video`` feature: many episodes concatenated in one video
file per camera and chunk, each episode a time range of it (``videos/<key>/from_timestamp``
in its episode row), frame t at ``from_timestamp + timestamp_t``. Videos are decoded with PyAV,
whatever codec the file holds (AV1, H.264, ...).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from wcd.data.format import DatasetError


def decode_image(data: bytes) -> np.ndarray:
    """Encoded image bytes (any format PIL reads) -> uint8 [H, W, 3]."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def image_column_frames(column: pa.ChunkedArray | pa.Array, root: Path, key: str) -> np.ndarray:
    """The frames of an ``image`` column: uint8 [N, H, W, 3].

    A row holds the encoded image in ``bytes``, or else a ``path`` to an image file (relative
    to the dataset root, or absolute).
    """
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    if not isinstance(column, pa.StructArray):
        raise DatasetError(f"image feature {key!r} is not a column of {{bytes, path}} structs")
    names = {column.type.field(i).name for i in range(column.type.num_fields)}
    blobs = column.field("bytes").to_pylist() if "bytes" in names else [None] * len(column)
    paths = column.field("path").to_pylist() if "path" in names else [None] * len(column)
    out = []
    for t, (blob, path) in enumerate(zip(blobs, paths, strict=True)):
        if blob is None:
            if not path:
                raise DatasetError(f"frame {t} of image feature {key!r} has no bytes and no path")
            file = Path(path) if Path(path).is_absolute() else root / path
            try:
                blob = file.read_bytes()
            except OSError as exc:
                raise DatasetError(f"frame {t} of {key!r}: cannot read {file} ({exc})") from None
        out.append(decode_image(blob))
    return _stack(out, key)


def video_frames(path: Path, times: np.ndarray, fps: float, key: str) -> np.ndarray:
    """The frames of `path` nearest the times `times` (seconds): uint8 [N, H, W, 3].

    Raises DatasetError when a time has no frame within half a frame period (a video that does
    not cover the episode).
    """
    import av

    times = np.asarray(times, dtype=np.float64)
    if len(times) == 0:
        return np.zeros((0, 0, 0, 3), np.uint8)
    tolerance = 0.5 / fps
    try:
        container = av.open(str(path))
    except (OSError, av.FFmpegError) as exc:
        raise DatasetError(f"video of {key!r}: cannot open {path} ({exc})") from None
    decoded_t: list[float] = []
    decoded: list[np.ndarray] = []
    try:
        stream = container.streams.video[0]
        time_base = float(stream.time_base) if stream.time_base else 1.0 / fps
        start = float(times.min())
        # seek to the key frame at or before the episode's first frame, then decode forward
        container.seek(max(0, int((start - tolerance) / time_base)), stream=stream, backward=True)
        stop = float(times.max()) + tolerance
        for frame in container.decode(stream):
            t = _frame_time(frame, time_base)
            if t < start - tolerance:
                continue
            if t > stop:
                break
            decoded_t.append(t)
            decoded.append(frame.to_ndarray(format="rgb24"))
    except av.FFmpegError as exc:
        raise DatasetError(f"video of {key!r}: cannot decode {path} ({exc})") from None
    finally:
        container.close()
    if not decoded:
        raise DatasetError(f"video of {key!r}: {path} has no frames at {start:.3f} s")
    grid = np.asarray(decoded_t)
    nearest = np.abs(grid[None, :] - times[:, None]).argmin(1)
    off = np.abs(grid[nearest] - times)
    if off.max() > tolerance:
        t = float(times[off.argmax()])
        raise DatasetError(f"video of {key!r}: {path} has no frame at {t:.3f} s")
    return _stack([decoded[i] for i in nearest], key)


def _frame_time(frame: Any, time_base: float) -> float:
    if frame.pts is not None:
        return float(frame.pts) * time_base
    return float(frame.time or 0.0)


def _stack(frames: list[np.ndarray], key: str) -> np.ndarray:
    if not frames:
        return np.zeros((0, 0, 0, 3), np.uint8)
    shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise DatasetError(f"frames of {key!r} differ in size: {sorted(shapes)}")
    return np.stack(frames).astype(np.uint8, copy=False)
