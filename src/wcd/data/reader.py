"""Reading a LeRobot v3.0 dataset episode by episode: those of ``wcd collect`` and any other.

``DemoDataset(root)`` opens a dataset folder (see `wcd.data.format` for the layout wcd writes)::

    ds = DemoDataset("data/mt10")
    len(ds)            # number of episodes
    ds.tasks           # task names, e.g. ["reach", "push", ...]
    ep = ds.episode(0)
    ep.frames          # uint8 [T+1, H, W, 3]: frame t observed before action t, frame T after
                       #   the last action (every environment step is rendered)
    ep.states          # float32 [T+1, S]: proprioception, with the frames
    ep.actions         # float32 [T, A]: the executed actions
    ep.expert_actions  # float32 [T, A]: the expert's clean action at each state (wcd's DART
                       #   label; empty where a dataset has none)
    ep.task, ep.instruction, ep.scene ("easy" | "hard"), ep.seed, ep.randomization

The frames of a wcd dataset are lossless: they equal the rendered images exactly.

Any other LeRobot v3.0 dataset is read through the feature keys of a `DataConfig` (LeRobot's
names by default): its camera may be an ``image`` or a ``video`` feature (decoded with PyAV).
Its rows are (observation, action) pairs with no observation after the last action, so an
episode of N rows gives N frames and the N - 1 actions whose outcome was observed. The task is
the episode's task string (``tasks`` in meta/episodes), the scene ``easy``, the seed -1. A missing
feature is a `DatasetError` that names it and the option that picks another.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wcd.base.rendering import RENDERING_FIELDS, rendering_options
from wcd.data import format as fmt
from wcd.data import frames as frm
from wcd.data.config import IMAGE_DEFAULT, IMAGES_PREFIX, DataConfig


@dataclass
class Episode:
    """One demonstration: T actions and the T + 1 observations around them."""

    frames: np.ndarray
    """uint8 [T+1, H, W, 3]."""
    states: np.ndarray
    """float32 [T+1, S]."""
    actions: np.ndarray
    """float32 [T, A]."""
    task: str
    """Task name: the Meta-World task (e.g. ``pick-place``) or another dataset's task string."""
    instruction: str
    """The task's instruction text."""
    scene: str
    """``easy`` or ``hard``."""
    seed: int
    """Episode seed: ``MetaWorldEnv.reset(seed=seed, options={"scene": scene})`` restarts it
    (-1 where a dataset has none)."""
    expert_actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    """float32 [T, A]."""
    rewards: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    """float32 [T]."""
    successes: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """bool [T]: success after each action (the last is True for a successful demonstration)."""
    randomization: dict[str, Any] = field(default_factory=dict)
    """The scene record (``info['randomization']`` at reset)."""
    index: int = -1
    """The episode's index in the dataset."""

    @property
    def length(self) -> int:
        """Number of actions T."""
        return len(self.actions)


def wcd_metadata(root: Path, info: dict[str, Any]) -> dict[str, Any]:
    """wcd's dataset metadata: meta/wcd.json, else the earlier ``info.json["wcd"]``, else {}."""
    path = root / fmt.WCD_META
    if path.exists():
        return fmt.read_json(path)
    legacy = info.get("wcd")
    return dict(legacy) if isinstance(legacy, dict) else {}


def collected_rendering(root: Path) -> dict[str, Any]:
    """The rendering settings beside the camera (`wcd.base.rendering`) that ``wcd collect``
    rendered `root`'s frames with, from meta/wcd_collect.json; {} for a dataset wcd did not
    collect (nothing known: a runner renders its defaults)."""
    path = root / fmt.COLLECT_CONFIG
    if not path.exists():
        return {}
    env = fmt.read_json(path).get("env")
    if not isinstance(env, dict):
        raise fmt.DatasetError(f"{path} holds no env record")
    # a field the collection predates is left out: a runner renders its default, as then
    try:
        return rendering_options({k: env[k] for k in RENDERING_FIELDS if k in env})
    except ValueError as exc:
        raise fmt.DatasetError(f"{path}: {exc}") from None


class DemoDataset:
    """Random access to the episodes of a dataset folder (see the module docstring)."""

    def __init__(
        self, root: str | Path, cache_files: int = 2, config: DataConfig | None = None
    ) -> None:
        self.root = Path(root)
        self.config = config or DataConfig()
        if not self.root.is_dir():
            raise fmt.DatasetError(f"{self.root} is not a folder")
        self.info = fmt.read_json(self.root / "meta" / "info.json")
        version = self.info.get("codebase_version")
        if version != fmt.CODEBASE_VERSION:
            raise fmt.DatasetError(
                f"{self.root}: codebase_version {version!r}, expected {fmt.CODEBASE_VERSION!r}"
            )
        features = self.info.get("features")
        if not isinstance(features, dict):
            raise fmt.DatasetError(f"{self.root}: meta/info.json has no features")
        self.features: dict[str, dict[str, Any]] = features
        self.wcd = wcd_metadata(self.root, self.info)
        self.camera: str | None = self.wcd.get("camera")
        self.rendering = collected_rendering(self.root)
        self.image_key = self._image_key()
        feat = features[self.image_key]
        if feat.get("dtype") not in ("image", "video"):
            raise fmt.DatasetError(
                f"{self.root}: feature {self.image_key!r} has dtype {feat.get('dtype')!r}, "
                "not image or video"
            )
        self.video = feat["dtype"] == "video"
        self.image_shape = tuple(feat.get("shape", ()))
        for key, what, option in (
            (self.config.state_key, "state", "state_key"),
            (self.config.action_key, "action", "action_key"),
        ):
            if key not in features:
                raise fmt.DatasetError(
                    f"{self.root}: no {what} feature {key!r} (features: {', '.join(features)}); "
                    f"name it with --dataset.{option}"
                )
        self.fps = float(self.info["fps"])
        stats_path = self.root / "meta" / "stats.json"
        self.stats = fmt.read_json(stats_path) if stats_path.exists() else {}
        self._episodes = self._read_episodes()
        if len(self._episodes) != self.info.get("total_episodes"):
            raise fmt.DatasetError(
                f"{self.root}: {len(self._episodes)} episode rows but info.json says "
                f"{self.info.get('total_episodes')}"
            )
        for i, row in enumerate(self._episodes):
            if not row.get("tasks"):
                raise fmt.DatasetError(
                    f"{self.root}: episode {i} has no task string ('tasks' in meta/episodes)"
                )
        self.tasks: list[str] = list(dict.fromkeys(self._task_name(r) for r in self._episodes))
        self._files: OrderedDict[tuple[int, int], tuple[int, pa.Table]] = OrderedDict()
        self._cache_files = max(1, cache_files)

    def _image_key(self) -> str:
        features = self.features
        if self.config.image_key:
            candidates = [self.config.image_key]
        else:
            own = [fmt.image_key(self.camera)] if self.camera else []
            rest = [k for k in features if k.startswith(IMAGES_PREFIX)]
            candidates = [*own, IMAGE_DEFAULT, *rest]
        for key in candidates:
            if key in features:
                return key
        cameras = [k for k, f in features.items() if f.get("dtype") in ("image", "video")]
        named = f" {self.config.image_key!r}" if self.config.image_key else ""
        raise fmt.DatasetError(
            f"{self.root}: no image feature{named} (looked for {', '.join(candidates)}; "
            f"camera features: {', '.join(cameras) or 'none'}); name one with --dataset.image_key"
        )

    def _read_episodes(self) -> list[dict[str, Any]]:
        ep_files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not ep_files:
            raise fmt.DatasetError(f"{self.root}: no meta/episodes/*/*.parquet")
        try:
            tables = []
            for path in ep_files:
                # the per-episode statistics are not needed to read frames
                names = [n for n in pq.read_schema(path).names if not n.startswith("stats/")]
                tables.append(pq.read_table(path, columns=names))
            rows = pa.concat_tables(tables, promote_options="default").to_pylist()
        except (OSError, pa.ArrowInvalid) as exc:
            raise fmt.DatasetError(f"{self.root}: unreadable metadata ({exc})") from None
        rows.sort(key=lambda r: r["episode_index"])
        return rows

    def _task_name(self, row: dict[str, Any]) -> str:
        return str(row.get("wcd.task") or row["tasks"][0])

    def __len__(self) -> int:
        return len(self._episodes)

    def __repr__(self) -> str:
        return f"DemoDataset({str(self.root)!r}, episodes={len(self)}, tasks={len(self.tasks)})"

    def meta(self, i: int) -> dict[str, Any]:
        """The episode row of episode `i` (no frames decoded)."""
        return self._episodes[i]

    def n_actions(self, i: int) -> int:
        """T, the number of actions of episode `i` (its frames are T + 1), without reading it."""
        row = self._episodes[i]
        # a wcd episode keeps its last observation in the episode row: every row has an action
        if row.get(fmt.FINAL_IMAGE) is not None:
            return int(row["length"])
        return int(row["length"]) - 1

    def episodes_of(self, task: str) -> list[int]:
        """Indices of the episodes of `task`."""
        return [i for i, r in enumerate(self._episodes) if self._task_name(r) == task]

    def _file(self, chunk: int, file: int) -> tuple[int, pa.Table]:
        key = (chunk, file)
        if key not in self._files:
            template = self.info.get("data_path") or fmt.DATA_PATH
            path = self.root / template.format(chunk_index=chunk, file_index=file)
            try:
                table = pq.read_table(path)
            except (OSError, pa.ArrowInvalid) as exc:
                raise fmt.DatasetError(f"{path} is missing or corrupt ({exc})") from None
            first = int(table.column("index")[0].as_py()) if table.num_rows else 0
            self._files[key] = (first, table)
            while len(self._files) > self._cache_files:
                self._files.popitem(last=False)
        self._files.move_to_end(key)
        return self._files[key]

    def _frames(self, row: dict[str, Any], rows: pa.Table) -> np.ndarray:
        key = self.image_key
        if not self.video:
            return frm.image_column_frames(rows.column(key), self.root, key)
        template = self.info.get("video_path")
        if not template:
            raise fmt.DatasetError(
                f"{self.root}: {key!r} is a video but info.json has no video_path"
            )
        try:
            path = self.root / template.format(
                video_key=key,
                chunk_index=row[f"videos/{key}/chunk_index"],
                file_index=row[f"videos/{key}/file_index"],
            )
            start = float(row[f"videos/{key}/from_timestamp"])
        except (AttributeError, KeyError, TypeError):
            raise fmt.DatasetError(
                f"{self.root}: episode {row['episode_index']} has no video location for {key!r}"
            ) from None
        times = start + rows.column("timestamp").to_numpy().astype(np.float64)
        return frm.video_frames(path, times, self.fps, key)

    def episode(self, i: int, frames: bool = True) -> Episode:
        """Episode `i` with its frames decoded (``frames=False``: an empty frames array)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"episode {i} out of range for {len(self)} episodes")
        row = self._episodes[i]
        first, table = self._file(row["data/chunk_index"], row["data/file_index"])
        n = row["length"]
        rows = table.slice(row["dataset_from_index"] - first, n)
        if (
            rows.num_rows != n
            or int(rows.column("episode_index")[0].as_py()) != row["episode_index"]
        ):
            raise fmt.DatasetError(f"{self.root}: frame rows of episode {i} are inconsistent")
        states = vectors(rows, self.config.state_key)
        actions = vectors(rows, self.config.action_key)
        final_image = row.get(fmt.FINAL_IMAGE)
        if frames:
            frame_arr = self._frames(row, rows)
            if final_image is not None:
                frame_arr = np.concatenate([frame_arr, frm.decode_image(final_image)[None]])
        else:
            frame_arr = np.zeros((0, 0, 0, 3), np.uint8)
        if final_image is not None:
            # every row is a transition; the observation after the last one is in the row
            final_state = np.asarray(row[fmt.FINAL_STATE], np.float32)[None]
            states = np.concatenate([states, final_state])
            t = n
        else:
            # an earlier wcd layout (a flagged terminal row) or another dataset's: the last
            # row's action has no observed outcome
            t = n - 1
        names = rows.column_names
        expert = vectors(rows, "expert_action")[:t] if "expert_action" in names else None
        return Episode(
            frames=frame_arr,
            states=states,
            actions=actions[:t],
            task=self._task_name(row),
            instruction=str(row["tasks"][0]),
            scene=str(row.get("wcd.scene") or "easy"),
            seed=int(row["wcd.seed"]) if row.get("wcd.seed") is not None else -1,
            expert_actions=expert if expert is not None else np.zeros((0, actions.shape[1])),
            rewards=_scalars(rows, "next.reward", t, np.float32),
            successes=_scalars(rows, "next.success", t, bool),
            randomization=json.loads(row.get("wcd.randomization") or "{}"),
            index=int(row["episode_index"]),
        )

    def __getitem__(self, i: int) -> Episode:
        return self.episode(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)


def vectors(rows: pa.Table, key: str) -> np.ndarray:
    """A numeric feature column -> float32 [N, D] (a scalar column gives D = 1)."""
    column = rows.column(key).combine_chunks()
    kind = column.type
    if pa.types.is_fixed_size_list(kind):
        return fmt.vec_from_column(column)
    if pa.types.is_list(kind) or pa.types.is_large_list(kind):
        values = [v if v is not None else [] for v in column.to_pylist()]
        widths = {len(v) for v in values}
        if len(widths) > 1:
            raise fmt.DatasetError(f"feature {key!r} has rows of different lengths {widths}")
        return np.asarray(values, np.float32).reshape(len(values), -1)
    if pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind):
        return np.asarray(column.to_numpy(zero_copy_only=False), np.float32).reshape(-1, 1)
    raise fmt.DatasetError(f"feature {key!r} is not numeric ({kind})")


def _scalars(rows: pa.Table, key: str, t: int, dtype: type) -> np.ndarray:
    if key not in rows.column_names:
        return np.zeros(t, dtype)
    return vectors(rows, key)[:t, 0].astype(dtype)
