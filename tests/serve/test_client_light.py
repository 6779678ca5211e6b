"""The robot side is its own distribution, `wcd-client`: it installs and imports without torch,
a simulator or wcd, and wcd's server imports its wire format and episode loop from it."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # the dev extra installs tomli there
    import tomli as tomllib

# the robot side's install: these tests also run where neither torch nor wcd is installed
pytestmark = pytest.mark.torch_free

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "packages" / "wcd-client"
SOURCE = PACKAGE / "src" / "wcd_client"

WITHOUT_TORCH = textwrap.dedent(
    """
    import importlib.abc, importlib.metadata, json, sys

    before = set(sys.modules)  # what the interpreter's start-up (site, .pth files) loaded
    BLOCKED = {"torch", "mujoco", "metaworld", "wcd"}

    class Unimportable(importlib.abc.MetaPathFinder):
        # as if these were not installed: every import of them fails
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, Unimportable())

    import numpy as np
    import wcd_client
    import wcd_client.client, wcd_client.errors, wcd_client.keyframes
    import wcd_client.loop, wcd_client.runtime, wcd_client.wire
    from wcd_client import ChunkResult, PolicyClient, packb, run_episode, unpackb

    assert PolicyClient is wcd_client.client.PolicyClient and isinstance(PolicyClient, type)
    assert callable(wcd_client.run_remote_episode) and callable(wcd_client.RemoteAgent)
    assert np.array_equal(unpackb(packb({"a": np.arange(3)}))["a"], np.arange(3))

    class Env:  # the episode loop over a numpy environment, as a robot driver would be
        task = "t"
        def reset(self, *, seed=None, options=None):
            return {"image": np.zeros((4, 4, 3), np.uint8), "state": np.zeros(4)}, {}
        def step_chunk(self, actions, render_at=None):
            n = len(actions)
            return ChunkResult(np.zeros((n, 4, 4, 3), np.uint8), np.zeros((n, 4), np.float32),
                               np.zeros(n), np.arange(n) == n - 1, False, False)

    class Agent(wcd_client.Agent):
        def start(self, task, seed, image, state):
            return np.zeros((4, 2), np.float32)
        def observe(self, outcome):
            self.seen = outcome.key_frames.shape
        def act(self):
            return np.zeros((4, 2), np.float32)

    agent = Agent(2, 2)
    episode = run_episode(agent, Env(), seed=0)
    assert episode.success and episode.steps == 4 and agent.seen == (2, 4, 4, 3)

    loaded = {m.partition(".")[0] for m in set(sys.modules) - before}
    try:  # the blocker works
        import wcd
    except ModuleNotFoundError as exc:
        blocked = exc.name
    else:
        blocked = None
    # the distributions those modules come from (unmapped ones are the standard library and
    # runtime modules of compiled extensions, such as Cython's)
    owners = importlib.metadata.packages_distributions()
    third_party = sorted({d.lower() for m in loaded for d in owners.get(m, [])})
    print(json.dumps({"blocked": blocked, "third_party": third_party}))
    """
)


def _project(path: Path) -> dict:
    with open(path / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower()


def _client_deps() -> set[str]:
    return {_name(r) for r in _project(PACKAGE)["dependencies"]}


def _run_without_torch(python: str) -> dict:
    proc = subprocess.run(
        [python, "-c", WITHOUT_TORCH], cwd=str(ROOT), capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_client_imports_and_runs_with_torch_the_simulator_and_wcd_unimportable() -> None:
    out = _run_without_torch(sys.executable)
    assert out["blocked"] == "wcd"
    # the distributions the client loaded are wcd-client and its own dependencies
    assert set(out["third_party"]) <= {"wcd-client"} | _client_deps(), out["third_party"]


def test_the_client_distribution_names_numpy_msgpack_and_websockets_only() -> None:
    project = _project(PACKAGE)
    assert project["name"] == "wcd-client"
    assert project["requires-python"] == ">=3.10"
    assert sorted(project["dependencies"]) == ["msgpack>=1.0", "numpy>=1.26", "websockets>=12"]
    assert (SOURCE / "__init__.py").exists() and (SOURCE / "py.typed").exists()


def test_the_client_source_imports_no_torch_and_nothing_of_wcd() -> None:
    """Every import in packages/wcd-client/src, deferred and TYPE_CHECKING ones included, is of
    the standard library, of wcd_client itself or of a declared dependency."""
    deps = {"numpy", "msgpack", "websockets"}
    assert {_name(d) for d in deps} == _client_deps()
    files = sorted(SOURCE.rglob("*.py"))
    assert len(files) >= 6
    bad = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else ["wcd_client"]
            else:
                continue
            for name in names:
                root = name.split(".")[0]
                if root not in sys.stdlib_module_names and root not in deps | {"wcd_client"}:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
    assert not bad, "\n".join(bad)


def test_wcd_depends_on_the_client_distribution_and_no_doc_installs_with_no_deps() -> None:
    project = _project(ROOT)
    extras = project["optional-dependencies"]
    # the episode loop and the wire format are wcd-client's, so wcd itself needs it
    assert "wcd-client" in {_name(r) for r in project["dependencies"]}
    assert "wcd-client" in {_name(r) for r in extras["serve"]}
    assert {_name(r) for r in extras["client"]} == {"wcd-client"}
    assert "torch" not in _client_deps()
    for doc in ("docs/serving.md", "docs/install.md"):
        text = (ROOT / doc).read_text()
        assert "pip install packages/wcd-client" in text, doc
        assert "--no-deps" not in text, doc


def test_wcd_serve_re_exports_the_client_and_imports_its_wire_format() -> None:
    pytest.importorskip("torch")
    import wcd.serve
    import wcd.serve.server
    import wcd_client
    import wcd_client.wire
    from wcd.rollout import loop

    for name in ("PolicyClient", "ServerError", "run_remote_episode", "packb", "unpackb"):
        assert getattr(wcd.serve, name) is getattr(wcd_client, name)
    assert wcd.serve.server.unpackb is wcd_client.wire.unpackb
    assert loop.run_episode is wcd_client.loop.run_episode


@pytest.mark.network
@pytest.mark.integration
def test_a_fresh_venv_installs_the_client_with_its_dependencies_and_no_torch(
    tmp_path: Path,
) -> None:
    """`pip install packages/wcd-client`, dependencies and all (no --no-deps), in a venv of its
    own: it brings no torch and no wcd, and the client imports and runs there."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python = str(venv / "bin" / "python")
    pip = [python, "-m", "pip", "--disable-pip-version-check", "install", "-q"]
    done = subprocess.run(
        [*pip, str(PACKAGE)], capture_output=True, text=True, timeout=600, cwd=str(tmp_path)
    )
    if done.returncode != 0:
        probe = subprocess.run(
            [*pip, "--dry-run", "--no-deps", "msgpack>=1.0"], capture_output=True, text=True
        )
        if probe.returncode != 0:
            pytest.skip(f"the package registry is unreachable: {probe.stderr[-300:]}")
        pytest.fail(f"pip could not install packages/wcd-client:\n{done.stderr[-2000:]}")
    find = "import importlib.util as u; print([m for m in ('torch', 'wcd') if u.find_spec(m)])"
    found = subprocess.run([python, "-c", find], capture_output=True, text=True, cwd=str(tmp_path))
    assert found.stdout.strip() == "[]", found.stdout + found.stderr
    check = subprocess.run([python, "-m", "pip", "check"], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    out = _run_without_torch(python)
    assert set(out["third_party"]) <= {"wcd-client"} | _client_deps(), out["third_party"]


def test_a_client_that_cannot_read_the_metadata_closes_its_connection() -> None:
    """A server that answers the handshake with something other than the metadata map: the
    client raises, and the connection it opened is closed (the server sees it end), not left
    open with no object to close it."""
    import threading

    from websockets.sync.server import serve

    from wcd_client import PolicyClient
    from wcd_client.wire import WireError

    ended: list[str] = []

    def handler(ws) -> None:
        ws.send("not the metadata")  # a text frame where the msgpack map belongs
        try:
            ws.recv(timeout=5)
            ended.append("a message")
        except TimeoutError:
            ended.append("still open")
        except Exception as exc:  # the connection closed
            ended.append(type(exc).__name__)

    with serve(handler, "127.0.0.1", 0) as server:
        port = server.socket.getsockname()[1]
        threading.Thread(target=server.serve_forever, daemon=True).start()
        with pytest.raises(WireError):
            PolicyClient(port=port, connect_timeout=2)
        for _ in range(100):
            if ended:
                break
            time.sleep(0.05)
        server.shutdown()
    assert ended and ended[0] not in ("still open", "a message")
