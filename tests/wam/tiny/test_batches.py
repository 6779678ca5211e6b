"""Reading demonstrations into training arrays: a dataset that would train a wrong model is
refused, with the episode or task named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wcd.wam.tiny.batches import load_demos
from wcd.wam.tiny.synthetic import ToyDemos


class _Edited:
    """ToyDemos with one episode's field replaced."""

    def __init__(self, field: str, index: int = 1) -> None:
        self.inner, self.field, self.index = ToyDemos(n=2, length=6, size=16), field, index

    def __len__(self) -> int:
        return len(self.inner)

    def episode(self, i: int):
        e = self.inner.episode(i)
        if i != self.index:
            return e
        values = np.array(getattr(e, self.field), dtype=np.float32)
        values[2, 0] = np.nan if self.field == "actions" else np.inf
        return dataclasses.replace(e, **{self.field: values})


@pytest.mark.parametrize("field", ["actions", "states"])
def test_nan_or_inf_in_an_episode_is_refused_not_trained_on(field: str) -> None:
    with pytest.raises(ValueError, match=f"an episode of left has NaN or inf {field}"):
        load_demos(_Edited(field))
    demos = load_demos(ToyDemos(n=2, length=6, size=16))
    assert all(np.isfinite(a).all() for a in demos.actions) and demos.n_episodes == 4


def test_a_task_asked_for_without_episodes_is_not_trained(tmp_path) -> None:
    from tests.wam.tiny.test_model import small_cfg
    from tests.wam.tiny.test_train import TINY_TRAIN
    from wcd.wam.tiny.train import train

    toy = ToyDemos(("left", "right"), n=2, length=6, size=16)
    demos = load_demos(toy, tasks=("left", "up"))  # read: a progress head covers every task
    assert demos.tasks == ("left", "up") and demos.n_episodes == 2
    with pytest.raises(ValueError, match="no episodes of the tasks up to train on"):
        train(demos, TINY_TRAIN, tmp_path / "run", small_cfg(demos.tasks), progress=False)
    assert not (tmp_path / "run").exists()
