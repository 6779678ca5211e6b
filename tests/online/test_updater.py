"""The predictor updater: inline trains at once, deferred owes until released, releases run one
after another in the labels' order, and a failure reaches the next wait once."""

import threading
import time

import pytest

from tests.online.test_predictor import synthetic
from wcd.online import PredictorConfig, TaskState
from wcd.online.updater import PredictorUpdater

DIMS = (10, 8, 2)


class Recording(TaskState):
    """A task state whose trainings note their order and threads and take a while (so that
    releases overlap); its `fail_on`-th training raises."""

    def __init__(self, task: str, fail_on: int | None = None) -> None:
        super().__init__(task, PredictorConfig(train_steps=2, warmup=4), *DIMS)
        self.order: list[tuple[str, int]] = []
        self.threads: set[str] = set()
        self.fail_on = fail_on

    def train(self) -> float:
        time.sleep(0.01)
        self.threads.add(threading.current_thread().name)
        self.order.append((self.task, len(self.buffer)))
        if len(self.order) == self.fail_on:
            raise RuntimeError("training failed")
        return super().train()


def _label(updater, state, seed):
    return updater.label(state, *synthetic(2, seed=seed))


def test_inline_trains_inside_label_and_returns_its_result():
    state = Recording("a")
    result = _label(PredictorUpdater("inline"), state, 0)
    assert result.done() and result.result().loss > 0 and state.predictor.updates == 2
    assert state.threads == {threading.current_thread().name}


def test_deferred_owes_until_released_and_runs_releases_in_order_in_a_thread():
    a, b = Recording("a"), Recording("b")
    updater = PredictorUpdater("deferred")
    first = [_label(updater, a, 0), _label(updater, b, 1)]
    assert updater.owed == 2 and a.order == [] and len(a.buffer) == 2  # rows in, not trained
    updater.release()
    second = _label(updater, a, 2)
    updater.release()  # starts only once the first release has finished
    assert updater.wait() >= 0 and updater.owed == 0
    assert [r.result().loss > 0 for r in [*first, second]] == [True] * 3
    assert a.order == [("a", 2), ("a", 4)] and b.order == [("b", 2)]
    assert threading.current_thread().name not in a.threads | b.threads


def test_a_failed_training_fails_the_labels_after_it_and_is_raised_once():
    state = Recording("a", fail_on=2)
    updater = PredictorUpdater("deferred")
    labels = [_label(updater, state, 0), _label(updater, state, 1), _label(updater, state, 2)]
    updater.release()
    with pytest.raises(RuntimeError, match="training failed"):
        updater.wait()
    assert updater.wait() == 0.0
    assert labels[0].exception() is None and len(state.order) == 2  # the third never ran
    assert all(isinstance(r.exception(), RuntimeError) for r in labels[1:])
    later = _label(updater, state, 3)  # the updater goes on
    updater.flush()
    assert later.result().loss > 0


def test_flush_runs_what_is_owed_here():
    state = Recording("a")
    updater = PredictorUpdater("deferred")
    result = _label(updater, state, 0)
    updater.flush()
    assert result.done() and state.threads == {threading.current_thread().name}


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="inline, deferred"):
        PredictorUpdater("overlapped")  # type: ignore[arg-type]
