"""Training the online predictor off the decision's critical path.

After `Planner.observe` labels a step, the predictor's Adam steps need nothing from the next
decision until it scores candidates with the predictor, which comes after the next decision's
video and action sampling. So the training runs in a background thread, overlapped with that
sampling, and whoever reads the predictor first waits for it (`TaskState.settle`). Trainings of
one task run one after another, in the order of their labels, on the same random stream: the
predictor ends up bit-for-bit as if every training had run inside `observe`.

torch's operators release the GIL, so the training and the sampling do run at the same time
on two cores; on one core they interleave, and nothing is lost but the overlap.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import torch

_WORKERS = 2
"""Threads shared by every task's background training (each task has at most one pending)."""

_executor: ThreadPoolExecutor | None = None
_lock = threading.Lock()


def _pool() -> ThreadPoolExecutor:
    global _executor
    with _lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="wcd-predictor")
        return _executor


def in_background(fn: Callable[[], float]) -> Future[float]:
    """Run `fn` in a background thread with the caller's number of torch threads."""
    threads = torch.get_num_threads()

    def run() -> float:
        # OpenMP keeps the thread count per thread: a new worker would otherwise use every core
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
        return fn()

    return _pool().submit(run)
