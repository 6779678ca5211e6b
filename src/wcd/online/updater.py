"""When the online predictor trains on a step's label: the one schedule of a planner's trainings.

Two modes (`PlannerConfig.predictor_update`):

- ``inline`` (the default, the paper's order): `label` adds the rows and trains at once; the
  next decision scores with a predictor that has seen every label.
- ``deferred``: `label` adds the rows at once (so the warm-up count is current) and owes the
  training; `release`, called once the next decision has scored its candidates, starts what is
  owed in the updater's own thread, where it runs while that decision's chunk executes. The
  decision after waits for it (`wait`) before it reads the predictor, so each decision scores
  with a predictor one label behind inline's and waits for nothing on a robot. An episode's end
  runs what is still owed (`flush`).

Each label's result comes back as a `Future` of `Trained`, set by the thread that ran its
training; the planner reads it on its own thread. Trainings of one updater run one at a time,
in the order of their labels, on the predictor's own random stream, so a deferred run is the
same every time. Planners that share a task's state (a server's sessions) each have an updater;
the state's lock keeps a training and a read of the same predictor apart.
"""

from __future__ import annotations

import threading
import time
from concurrent import futures
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import Tensor

from wcd.online.state import TaskState
from wcd.scores.features import Features

UpdateMode = Literal["inline", "deferred"]
UPDATE_MODES: tuple[str, ...] = get_args(UpdateMode)


@dataclass(frozen=True)
class Trained:
    """The result of the training on one step's label."""

    loss: float
    """The last training loss."""
    seconds: float
    """How long the training took (not counting any wait before it)."""


def _train(state: TaskState) -> Trained:
    t0 = time.perf_counter()
    loss = state.train()
    return Trained(loss=loss, seconds=time.perf_counter() - t0)


class PredictorUpdater:
    """The schedule of one planner's predictor trainings (see the module docstring).

    Args:
        mode: inline or deferred.
    """

    def __init__(self, mode: UpdateMode = "inline") -> None:
        if mode not in UPDATE_MODES:
            raise ValueError(
                f"predictor_update must be one of {', '.join(UPDATE_MODES)}, got {mode!r}"
            )
        self.mode = mode
        self._owed: list[tuple[TaskState, Future[Trained]]] = []
        self._running: Future[None] | None = None

    @property
    def owed(self) -> int:
        """Trainings owed by `label` and not started yet."""
        return len(self._owed)

    def label(self, state: TaskState, features: Features, errors: Tensor) -> Future[Trained]:
        """Add labelled rows to `state`'s buffer and train on them: now (inline; an exception is
        raised here), or once `release` or `flush` runs the owed training (deferred).

        Waits first for the trainings released before (`wait`): each training reads the buffer
        as its own label left it, whatever the threads' timing."""
        self.wait()
        state.add(features, errors)
        result: Future[Trained] = Future()
        if self.mode == "inline":
            result.set_result(_train(state))
        else:
            self._owed.append((state, result))
        return result

    def release(self) -> None:
        """Start the owed trainings in a thread of their own (deferred: after a decision has
        scored its candidates, so they run while its chunk executes). They start once the
        trainings released before them have finished: one at a time, in the labels' order."""
        if not self._owed:
            return
        owed, self._owed = self._owed, []
        threads = torch.get_num_threads()
        previous = self._running
        done: Future[None] = Future()

        def run() -> None:
            try:
                if previous is not None:
                    # a failed training fails those after it: their predictor never saw it
                    futures.wait([previous])
                    if (error := previous.exception()) is not None:
                        for _, result in owed:
                            result.set_exception(error)
                        raise error
                # OpenMP keeps the thread count per thread: a new one would use every core
                torch.set_num_threads(threads)
                _run_in_order(owed)
            except BaseException as exc:
                done.set_exception(exc)
            else:
                done.set_result(None)

        self._running = done
        threading.Thread(target=run, name="wcd-predictor", daemon=True).start()

    def wait(self) -> float:
        """Wait for the trainings `release` started; returns the seconds waited. An exception a
        training raised is raised here (once; the labels after it were not trained)."""
        running, self._running = self._running, None
        if running is None:
            return 0.0
        t0 = time.perf_counter()
        running.result()
        return time.perf_counter() - t0

    def flush(self) -> None:
        """Run every owed training here and wait for those in flight: an episode's end, after
        which every label's result is set."""
        try:
            self.wait()
        finally:
            owed, self._owed = self._owed, []
            _run_in_order(owed)


def _run_in_order(owed: list[tuple[TaskState, Future[Trained]]]) -> None:
    """Train once per owed label, in order, setting each label's result. A failed training sets
    its label's exception and that of every label after it, and is raised."""
    for i, (state, result) in enumerate(owed):
        try:
            result.set_result(_train(state))
        except BaseException as exc:
            result.set_exception(exc)
            for _, later in owed[i + 1 :]:
                later.set_exception(exc)
            raise
