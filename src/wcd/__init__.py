"""World-Coherent Decoding: self-verifying test-time planning for World Action Models.

WCD samples N future-action candidates from a frozen World Action Model, ranks them before
execution by model-internal signals (flow surprisal of the imagined video, path effort of the
action denoising), executes the best, audits the imagination against what the camera really saw,
and trains a small online predictor on that mismatch.
"""

__version__ = "0.1.0"
