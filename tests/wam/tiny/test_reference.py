"""The shipped reference checkpoint: present, small, loadable, and a working backbone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wcd.wam.sampling import candidate_noise, propose
from wcd.wam.tiny import REFERENCE_DIR, load_config, load_model
from wcd.wam.tiny.model import CONFIG_FILE, WEIGHTS_FILE

pytestmark = pytest.mark.skipif(
    not (REFERENCE_DIR / WEIGHTS_FILE).exists(), reason="no reference checkpoint in this checkout"
)


def test_reference_checkpoint_is_small_and_documents_its_training() -> None:
    size = sum((REFERENCE_DIR / f).stat().st_size for f in (WEIGHTS_FILE, CONFIG_FILE))
    assert size <= 25 * 2**20
    cfg, meta = load_config(REFERENCE_DIR)
    assert len(cfg.tasks) == 10
    assert meta["train"]["protocol"] == "limited-randomization"
    assert meta["final_validation"]


def test_reference_model_imagines_and_acts() -> None:
    wam = load_model()
    spec = wam.spec
    frame = np.full((1, 64, 64, 3), 128, dtype=np.uint8)
    cache = wam.commit(wam.reset(wam.tasks[0]), wam.encode(frame), torch.zeros(1, 4), None)
    c = propose(
        wam,
        cache,
        candidate_noise(0, 0, 2, spec.latent_shape, "video"),
        candidate_noise(0, 0, 2, spec.action_shape, "action"),
    )
    assert torch.isfinite(c.video).all() and torch.isfinite(c.actions).all()
    assert wam.decode(c.video).shape == (2, 2, 64, 64, 3)
