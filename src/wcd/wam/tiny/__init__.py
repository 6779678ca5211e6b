"""TinyWAM, the built-in World Action Model: model, training, checkpoints.

from wcd.wam.tiny import load_model
wam = load_model()            # the reference: MT10 from the workspace camera
wam = load_model("mt10")      # another shipped checkpoint by name (REFERENCES)
"""

from wcd.wam.tiny.backbone import TinyActionCondition, TinyCache, TinyWAM
from wcd.wam.tiny.checkpoint import REFERENCE_DIR, load_config, load_model, load_net, save_model
from wcd.wam.tiny.model import TinyWAMConfig, TinyWAMNet

__all__ = [
    "REFERENCE_DIR",
    "TinyActionCondition",
    "TinyCache",
    "TinyWAM",
    "TinyWAMConfig",
    "TinyWAMNet",
    "load_config",
    "load_model",
    "load_net",
    "save_model",
]
