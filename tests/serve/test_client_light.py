"""The robot-side client imports without torch or a simulator, and its install needs neither."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # the dev extra installs tomli there
    import tomli as tomllib

# the robot side's install: these tests also run where torch is not installed
pytestmark = pytest.mark.torch_free

ROOT = Path(__file__).resolve().parents[2]

WITHOUT_TORCH = textwrap.dedent(
    """
    import importlib.abc, importlib.metadata, json, sys

    before = set(sys.modules)  # what the interpreter's start-up (site, .pth files) loaded
    BLOCKED = {"torch", "mujoco", "metaworld"}

    class Unimportable(importlib.abc.MetaPathFinder):
        # as if these were not installed: every import of them fails
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Unimportable())

    import wcd.serve.client
    import wcd.serve.runtime
    import wcd.serve.wire
    from wcd.serve import PolicyClient, run_remote_episode
    from wcd.serve.client import PolicyClient as Direct

    assert PolicyClient is Direct and isinstance(PolicyClient, type)
    assert callable(run_remote_episode) and callable(wcd.serve.runtime.RemoteAgent)
    loaded = {m.partition(".")[0] for m in set(sys.modules) - before}
    try:  # the blocker works: the server side does need torch
        import wcd.serve.server
    except ModuleNotFoundError as exc:
        server = exc.name
    else:
        server = None
    # the distributions those modules come from (unmapped ones are the standard library and
    # runtime modules of compiled extensions, such as Cython's)
    owners = importlib.metadata.packages_distributions()
    third_party = sorted({d.lower() for m in loaded for d in owners.get(m, [])})
    print(json.dumps({"server": server, "third_party": third_party}))
    """
)


def _client_extra() -> list[str]:
    with open(ROOT / "pyproject.toml", "rb") as fh:
        project = tomllib.load(fh)["project"]
    return project["optional-dependencies"]["client"]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower()


def test_the_client_imports_with_torch_mujoco_and_metaworld_unimportable() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", WITHOUT_TORCH],
        cwd=str(ROOT),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["server"] == "torch"
    # the distributions the client loaded are those the client extra installs
    allowed = {"wcd"} | {_name(r) for r in _client_extra()}
    assert set(out["third_party"]) <= allowed, out["third_party"]


def test_the_client_extra_names_no_torch_and_the_docs_install_it_without_the_base_deps() -> None:
    extra = {_name(r) for r in _client_extra()}
    assert extra == {"numpy", "msgpack", "websockets"}
    # the base dependencies do name torch (the server needs it), so a plain
    # `pip install wcd[client]` would pull it: the documented install skips them
    with open(ROOT / "pyproject.toml", "rb") as fh:
        base = {_name(r) for r in tomllib.load(fh)["project"]["dependencies"]}
    assert "torch" in base
    doc = (ROOT / "docs" / "serving.md").read_text()
    command = re.search(r"pip install --no-deps [^\n]*\n\s*pip install ([^\n]+)", doc)
    assert command, "docs/serving.md: no --no-deps install of the client"
    assert {_name(r.strip("'\"")) for r in command.group(1).split()} == extra
