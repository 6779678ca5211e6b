"""Demonstrations: scripted-expert collection and the dataset format (LeRobotDataset v3.0).

- `collect` / `CollectConfig`: parallel, resumable collection of successful expert episodes
  with DART-style action noise (what ``wcd collect`` runs).
- `DemoDataset`: per-episode reading of a wcd dataset or any other LeRobot v3.0 dataset (image
  or video frames; the feature keys of a `DataConfig`). ``DemoDataset(root)`` has ``len()``,
  ``.tasks`` and ``episode(i)`` -> `Episode` with ``frames`` uint8 [T+1, H, W, 3] (frame t
  observed before action t, frame T after the last action), ``states`` float32 [T+1, S],
  ``actions`` float32 [T, A], ``task``, ``instruction``, ``scene`` ("easy" | "hard") and
  ``seed``.
- `WindowDataset`: training windows (history frames, future frames, action chunk).

Importing this package does not import MuJoCo; only collection does.
"""

from wcd.data.config import DataConfig
from wcd.data.format import DatasetError
from wcd.data.reader import DemoDataset, Episode
from wcd.data.windows import WindowDataset

__all__ = [
    "CollectConfig",
    "DataConfig",
    "DatasetError",
    "DemoDataset",
    "Episode",
    "WindowDataset",
    "collect",
]


def __getattr__(name: str) -> object:
    # collection needs the simulator; import it only when asked for
    if name in ("collect", "CollectConfig"):
        from wcd.data import collection

        return getattr(collection, name)
    raise AttributeError(name)
