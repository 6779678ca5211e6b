"""Training windows: history, future frames and action chunk, padded at the episode ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wcd.data import DemoDataset, WindowDataset


def test_windows_line_up_with_the_episode(tiny_dataset: Path) -> None:
    ds = DemoDataset(tiny_dataset)
    win = WindowDataset(ds, history=3, chunk=4, stride=2)
    assert len(win) == sum((ds.n_actions(i) + 1) // 2 for i in range(len(ds)))
    assert all(ds.n_actions(i) == ds.episode(i, frames=False).length for i in range(len(ds)))
    ep = ds.episode(0)
    first = win[0]
    assert first["t"] == 0 and first["history_is_pad"].tolist() == [True, True, False]
    assert np.array_equal(first["history"][-1], ep.frames[0])
    assert np.array_equal(first["future"], ep.frames[1:5])
    assert np.array_equal(first["actions"], ep.actions[:4])
    # the last window of the episode runs past its end: repeated last frame, zero actions
    last = max(i for i in range(len(win)) if win._index[i][0] == 0)
    w = win[last]
    t, T = w["t"], ep.length
    assert w["future_is_pad"].sum() == max(0, t + 4 - T)
    assert np.array_equal(w["future"][-1], ep.frames[min(t + 4, T)])
    assert (w["actions"][w["actions_is_pad"]] == 0).all()
    assert w["history"].shape == (3, 64, 64, 3) and w["actions"].shape == (4, 4)
