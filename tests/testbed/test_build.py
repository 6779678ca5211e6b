"""A testbed's stored configuration: one written before the newer planner settings resumes."""

from __future__ import annotations

import dataclasses
import json

import pytest

from tests.testbed.test_signals import write_testbed
from wcd.planner import PlannerConfig
from wcd.testbed.build import CONFIG, build_testbed
from wcd.testbed.config import TestbedConfig

pytest.importorskip("wcd.envs")  # chooses the headless GL backend before mujoco loads


def _drop_later_fields(config: object, stored: dict) -> None:
    """Delete from `stored` (the dict of `config`) every field marked `LATER`, in nested
    configs too."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if f.metadata.get("later"):
            del stored[f.name]
        elif dataclasses.is_dataclass(value):
            _drop_later_fields(value, stored[f.name])


def test_a_testbed_stored_before_the_new_planner_settings_still_resumes(tmp_path) -> None:
    root = write_testbed(tmp_path)  # every group is there: a build has nothing left to run
    # on a named checkpoint: with None it would have been built on the reference of then (v2)
    config = TestbedConfig(tasks="reach", scenes=("hard",), n=3, checkpoint="mt10")
    old = config.to_dict()
    # what testbed.json held before the settings added since existed, at every level
    _drop_later_fields(config, old)
    assert "progress_head" not in old["planner"] and "outcome" not in old
    assert "target" not in old["planner"]["predictor"]
    (root / CONFIG).write_text(json.dumps(old))
    assert build_testbed(config, root, progress=False)["built"] == {}
    # and it now records the weights it was built on
    from wcd.wam.tiny.checkpoint import weights_digest

    assert json.loads((root / CONFIG).read_text())["backbone_sha256"] == weights_digest("mt10")
    changed = dataclasses.replace(config, planner=PlannerConfig(coherence_actions=3))
    with pytest.raises(ValueError, match="another testbed"):
        build_testbed(changed, root, progress=False)
