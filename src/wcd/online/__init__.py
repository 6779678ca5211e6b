"""Delayed self-verification and online calibration."""

from wcd.online.audit import FusionWeight, frame_errors
from wcd.online.buffer import ReplayBuffer
from wcd.online.predictor import ErrorPredictor, OnlinePredictor, PredictorConfig
from wcd.online.state import TaskState, atomic_save_safetensors, task_filename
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
    "task_filename",
]
