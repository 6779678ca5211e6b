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


def test_a_testbed_stored_before_the_new_planner_settings_still_resumes(tmp_path) -> None:
    root = write_testbed(tmp_path)  # every group is there: a build has nothing left to run
    config = TestbedConfig(tasks="reach", scenes=("hard",), n=3)
    old = config.to_dict()
    # what testbed.json held before the settings added since existed
    for cls, part in ((PlannerConfig, old["planner"]), (TestbedConfig, old)):
        for f in dataclasses.fields(cls):
            if f.metadata.get("later"):
                del part[f.name]
    assert "progress_head" not in old["planner"] and "outcome" not in old
    (root / CONFIG).write_text(json.dumps(old))
    assert build_testbed(config, root, progress=False)["built"] == {}
    changed = dataclasses.replace(config, planner=PlannerConfig(coherence_actions=3))
    with pytest.raises(ValueError, match="another testbed"):
        build_testbed(changed, root, progress=False)
