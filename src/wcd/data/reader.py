"""Reading a demonstrations dataset episode by episode.

``DemoDataset(root)`` opens a dataset written by ``wcd collect`` (LeRobotDataset v3.0 layout,
PNG image frames; see `wcd.data.format`)::

    ds = DemoDataset("data/mt10")
    len(ds)            # number of episodes
    ds.tasks           # task names, e.g. ["reach", "push", ...]
    ep = ds.episode(0)
    ep.frames          # uint8 [T+1, H, W, 3]: frame t observed before action t, frame T after
                       #   the last action (every environment step is rendered)
    ep.states          # float32 [T+1, 4]: hand xyz (metres) and gripper opening, with frames
    ep.actions         # float32 [T, 4] in [-1, 1]: the executed actions
    ep.expert_actions  # float32 [T, 4]: the expert's clean action at each state (DART label)
    ep.task, ep.instruction, ep.scene ("easy" | "hard"), ep.seed, ep.randomization

Frames are lossless: they equal the rendered images exactly. `episodes_of(task)` lists the
episode indices of one task.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from wcd.data import format as fmt


@dataclass
class Episode:
    """One demonstration: T actions and the T + 1 observations around them."""

    frames: np.ndarray
    """uint8 [T+1, H, W, 3]."""
    states: np.ndarray
    """float32 [T+1, 4]."""
    actions: np.ndarray
    """float32 [T, 4] in [-1, 1]."""
    task: str
    """Meta-World task name, e.g. ``pick-place``."""
    instruction: str
    """The task's instruction text."""
    scene: str
    """``easy`` or ``hard``."""
    seed: int
    """Episode seed: ``MetaWorldEnv.reset(seed=seed, options={"scene": scene})`` restarts it."""
    expert_actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    """float32 [T, 4]."""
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


class DemoDataset:
    """Random access to the episodes of a dataset folder (see the module docstring)."""

    def __init__(self, root: str | Path, cache_files: int = 2) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise fmt.DatasetError(f"{self.root} is not a folder")
        self.info = fmt.read_json(self.root / "meta" / "info.json")
        version = self.info.get("codebase_version")
        if version != fmt.CODEBASE_VERSION:
            raise fmt.DatasetError(
                f"{self.root}: codebase_version {version!r}, expected {fmt.CODEBASE_VERSION!r}"
            )
        try:
            self.camera = self.info["wcd"]["camera"]
            self.image_key = fmt.image_key(self.camera)
            feat = self.info["features"][self.image_key]
        except (KeyError, TypeError):
            raise fmt.DatasetError(
                f"{self.root}: meta/info.json has no WCD camera feature"
            ) from None
        if feat.get("dtype") != "image":
            raise fmt.DatasetError(f"{self.root}: only image (PNG) frames are supported")
        self.image_shape = tuple(feat["shape"])
        self.fps = self.info["fps"]
        self.stats = fmt.read_json(self.root / "meta" / "stats.json")
        ep_files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not ep_files:
            raise fmt.DatasetError(f"{self.root}: no meta/episodes/*/*.parquet")
        try:
            table = pa.concat_tables([pq.read_table(p) for p in ep_files])
            self._episodes = table.to_pylist()
            tasks = pq.read_table(self.root / "meta" / "tasks.parquet").to_pylist()
        except (OSError, pa.ArrowInvalid) as exc:
            raise fmt.DatasetError(f"{self.root}: unreadable metadata ({exc})") from None
        self._episodes.sort(key=lambda r: r["episode_index"])
        if len(self._episodes) != self.info.get("total_episodes"):
            raise fmt.DatasetError(
                f"{self.root}: {len(self._episodes)} episode rows but info.json says "
                f"{self.info.get('total_episodes')}"
            )
        self.task_table = tasks
        self.tasks: list[str] = list(dict.fromkeys(r["wcd.task"] for r in self._episodes))
        self._files: OrderedDict[tuple[int, int], tuple[int, pa.Table]] = OrderedDict()
        self._cache_files = max(1, cache_files)

    def __len__(self) -> int:
        return len(self._episodes)

    def __repr__(self) -> str:
        return f"DemoDataset({str(self.root)!r}, episodes={len(self)}, tasks={len(self.tasks)})"

    def meta(self, i: int) -> dict[str, Any]:
        """The episode row of episode `i` (no frames decoded)."""
        return self._episodes[i]

    def episodes_of(self, task: str) -> list[int]:
        """Indices of the episodes of `task`."""
        return [i for i, r in enumerate(self._episodes) if r["wcd.task"] == task]

    def _file(self, chunk: int, file: int) -> tuple[int, pa.Table]:
        key = (chunk, file)
        if key not in self._files:
            path = self.root / fmt.DATA_PATH.format(chunk_index=chunk, file_index=file)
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
        if frames:
            image_column = rows.column(self.image_key).combine_chunks()
            assert isinstance(image_column, pa.StructArray)  # the frame schema's image struct
            # the PNG bytes of every frame row are set (the writer never leaves one null)
            images = cast("list[bytes]", image_column.field("bytes").to_pylist())
            frame_arr = np.stack([fmt.decode_png(b) for b in images])
        else:
            frame_arr = np.zeros((n, 0, 0, 3), np.uint8)
        t = n - 1
        return Episode(
            frames=frame_arr,
            states=fmt.vec_from_column(rows.column("observation.state")),
            actions=fmt.vec_from_column(rows.column("action"))[:t],
            task=row["wcd.task"],
            instruction=row["tasks"][0],
            scene=row["wcd.scene"],
            seed=int(row["wcd.seed"]),
            expert_actions=fmt.vec_from_column(rows.column("expert_action"))[:t],
            rewards=rows.column("next.reward").to_numpy()[:t].astype(np.float32),
            successes=rows.column("next.success").to_numpy(zero_copy_only=False)[:t].astype(bool),
            randomization=json.loads(row["wcd.randomization"]),
            index=int(row["episode_index"]),
        )

    def __getitem__(self, i: int) -> Episode:
        return self.episode(i)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)
