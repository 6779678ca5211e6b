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
