"""Delayed self-verification and online calibration."""

from wcd.online.audit import FusionWeight, frame_errors
from wcd.online.buffer import ReplayBuffer
from wcd.online.persist import atomic_save_safetensors, load_state, save_state, task_filename
from wcd.online.predictor import ErrorPredictor, OnlinePredictor, PredictorConfig
from wcd.online.state import TaskState
from wcd.online.store import TaskStateStore

__all__ = [
    "ErrorPredictor",
    "FusionWeight",
    "OnlinePredictor",
    "PredictorConfig",
    "ReplayBuffer",
    "TaskState",
    "TaskStateStore",
    "atomic_save_safetensors",
    "frame_errors",
    "load_state",
    "save_state",
    "task_filename",
]
