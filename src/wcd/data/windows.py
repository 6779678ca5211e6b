"""Training windows from a demonstrations dataset: history frames, future frames, action chunk.

A window at step t of an episode (T actions, frames o_0..o_T) holds

- ``history``: frames o_{t-H+1} .. o_t, uint8 [H, h, w, 3] (the newest last),
- ``future``: frames o_{t+1} .. o_{t+K}, uint8 [K, h, w, 3] (frame k observed after action k),
- ``actions``: actions a_t .. a_{t+K-1}, float32 [K, A],
- ``state``: proprioception at t, float32 [S], and ``task`` / ``instruction``,

with boolean masks ``history_is_pad`` [H] and ``future_is_pad`` [K] (LeRobot's ``*_is_pad``
convention): steps before the start repeat o_0, steps past the end repeat o_T with zero actions.
Windows start at every `stride`-th step t = 0, stride, ..., T-1.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np

from wcd.data.reader import DemoDataset, Episode


class WindowDataset:
    """Indexable windows over all episodes (a map-style dataset; works with a torch DataLoader)."""

    def __init__(
        self,
        dataset: DemoDataset,
        history: int = 2,
        chunk: int = 8,
        stride: int = 1,
        episodes: list[int] | None = None,
        cache_episodes: int = 64,
    ) -> None:
        if history < 1 or chunk < 1 or stride < 1:
            raise ValueError("history, chunk and stride must be at least 1")
        self.dataset = dataset
        self.history, self.chunk, self.stride = history, chunk, stride
        eps = list(range(len(dataset))) if episodes is None else list(episodes)
        self._index: list[tuple[int, int]] = []
        for e in eps:
            t_max = dataset.n_actions(e)
            self._index.extend((e, t) for t in range(0, t_max, stride))
        self._cache: OrderedDict[int, Episode] = OrderedDict()
        self._cache_size = max(1, cache_episodes)

    def __len__(self) -> int:
        return len(self._index)

    def _episode(self, e: int) -> Episode:
        if e not in self._cache:
            self._cache[e] = self.dataset.episode(e)
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        self._cache.move_to_end(e)
        return self._cache[e]

    def __getitem__(self, i: int) -> dict[str, Any]:
        e, t = self._index[i]
        ep = self._episode(e)
        T = ep.length
        hist_t = np.arange(t - self.history + 1, t + 1)
        fut_t = np.arange(t + 1, t + self.chunk + 1)
        act_t = np.arange(t, t + self.chunk)
        act_pad = act_t >= T
        actions = ep.actions[np.minimum(act_t, T - 1)].copy()
        actions[act_pad] = 0.0
        return {
            "history": ep.frames[np.clip(hist_t, 0, T)],
            "future": ep.frames[np.clip(fut_t, 0, T)],
            "actions": actions,
            "state": ep.states[t],
            "history_is_pad": hist_t < 0,
            "future_is_pad": fut_t > T,
            "actions_is_pad": act_pad,
            "task": ep.task,
            "instruction": ep.instruction,
            "episode": e,
            "t": t,
        }
