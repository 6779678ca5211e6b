"""Base helpers: key-frame alignment, Wilson intervals and derived seeds."""

from __future__ import annotations

import pytest

from wcd.base.keyframes import key_frame_indices
from wcd.base.seeds import derive_seed
from wcd.base.stats import wilson


def test_key_frames_are_the_frames_after_every_stride_th_action() -> None:
    assert key_frame_indices(8, 4, 2) == [3, 7]
    assert key_frame_indices(6, 4, 2) == [3]  # the episode ended inside the second half
    assert key_frame_indices(2, 4, 2) == [1]  # no key frame yet: the last frame stands in


def test_a_latent_frame_of_several_real_frames_gets_all_of_them() -> None:
    # LingBot-VA: every latent frame stands for the 4 real frames that end at its key frame
    assert key_frame_indices(8, 4, 2, per_latent=4) == list(range(8))
    assert key_frame_indices(8, 4, 2, per_latent=2) == [2, 3, 6, 7]
    assert key_frame_indices(6, 4, 2, per_latent=4) == [0, 1, 2, 3]  # ended inside frame 2
    assert key_frame_indices(3, 4, 2, per_latent=4) == []  # no whole latent frame: none
    with pytest.raises(ValueError, match="per_latent"):
        key_frame_indices(8, 4, 2, per_latent=5)


def test_wilson_interval_matches_known_values() -> None:
    lo, hi = wilson(10, 20)
    assert lo == pytest.approx(0.2993, abs=1e-4) and hi == pytest.approx(0.7007, abs=1e-4)
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)


def test_derive_seed_is_stable_and_distinct() -> None:
    assert derive_seed(1, "a") == derive_seed(1, "a")
    assert derive_seed(1, "a") != derive_seed(1, "b") != derive_seed(2, "a")
    assert 0 <= derive_seed("x") < 2**63
    # a fixed value: seeds must not change between releases (recorded results depend on them)
    assert derive_seed(0, "episode", 1) == 7603479332230375066
