"""The package's layers: no module imports from a layer above its own.

The order is the one docs/architecture.md states, read from its ``layers`` block, so the
document and the check cannot drift apart. Every import counts, also those inside functions and
under ``TYPE_CHECKING``: a deferred import is still a dependency.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "wcd"
DOC = ROOT / "docs" / "architecture.md"


def layers() -> dict[str, int]:
    """{top-level module: layer} from the ``layers`` block of docs/architecture.md."""
    block = re.search(r"```layers\n(.*?)```", DOC.read_text(), re.S)
    assert block, "docs/architecture.md has no ```layers block"
    out: dict[str, int] = {}
    for line in block.group(1).splitlines():
        if not line.strip():
            continue
        number, *names = line.split()
        for name in names:
            out[name.removeprefix("wcd.")] = int(number)
    return out


def top(module: str) -> str:
    """wcd.serve.session -> serve; wcd.planner -> planner."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def module_name(path: Path) -> str:
    """src/wcd/serve/core.py -> wcd.serve.core; src/wcd/serve/__init__.py -> wcd.serve."""
    return ".".join(path.relative_to(SRC.parent).with_suffix("").parts).removesuffix(".__init__")


def imports() -> list[tuple[str, str, int]]:
    """(importing module, imported wcd module, line) for every import in the package.

    ``from wcd.envs import branching`` imports the module wcd.envs.branching, not wcd.envs."""
    modules = {module_name(p) for p in SRC.rglob("*.py")}
    out = []
    for path in sorted(SRC.rglob("*.py")):
        module = module_name(path)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [
                    f"{node.module}.{a.name}"
                    if f"{node.module}.{a.name}" in modules
                    else node.module
                    for a in node.names
                ]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            out += [(module, n, node.lineno) for n in names if n.split(".")[0] == "wcd"]
    return out


def test_every_module_has_a_layer() -> None:
    order = layers()
    modules = {p.stem for p in SRC.glob("*.py")} | {
        p.name for p in SRC.iterdir() if (p / "__init__.py").exists()
    }
    modules -= {"__init__"}
    missing = sorted(m for m in modules if m not in order)
    assert not missing, f"modules without a layer in docs/architecture.md: {missing}"


def test_no_module_imports_from_a_layer_above_its_own() -> None:
    order = layers()
    bad = []
    for module, target, line in imports():
        a, b = top(module), top(target)
        if a and b and order[b] > order[a]:
            bad.append(f"{module}:{line} imports {target} (layer {order[b]} above {order[a]})")
    assert not bad, "\n".join(bad)


def test_the_check_sees_an_upward_import(tmp_path) -> None:
    """The check itself: an import from a higher layer is found, also inside a function."""
    order = layers()
    assert order["base"] < order["wam"] < order["planner"] < order["rollout"] < order["commands"]
    tree = ast.parse("def f():\n    from wcd.planner import Planner\n")
    found = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert found == ["wcd.planner"] and order[top(found[0])] > order["wam"]


def cycles(edges: list[tuple[str, str, int]]) -> list[list[str]]:
    """Import cycles of `edges` (importer, imported, line), each as a closed path: the shortest
    one back to each module, skipping modules already checked. Empty iff there is none."""
    graph: dict[str, set[str]] = {}
    for a, b, _ in edges:
        if a != b:
            graph.setdefault(a, set()).add(b)
    out: list[list[str]] = []
    checked: set[str] = set()
    for start in sorted(graph):
        parent = {start: start}
        frontier = [start]
        while frontier:
            last = next((a for a in frontier if start in graph.get(a, ())), None)
            if last is not None:
                path = [last]
                while path[-1] != start:
                    path.append(parent[path[-1]])
                out.append([*reversed(path), start])
                break
            nxt = []
            for a in frontier:
                for b in sorted(graph.get(a, set()) - checked - parent.keys()):
                    parent[b] = a
                    nxt.append(b)
            frontier = nxt
        checked.add(start)
    return out


def test_no_import_cycles() -> None:
    """Dependencies run one way also within a layer: no module imports, directly or through
    others, a module that imports it (deferred and ``TYPE_CHECKING`` imports count)."""
    found = cycles(imports())
    assert not found, "import cycles:\n" + "\n".join(" -> ".join(c) for c in found)


def test_the_check_sees_a_cycle() -> None:
    """The check itself: a deferred import that closes a circle is found, a one-way chain is not."""
    edges = [
        ("wcd.bench.latency", "wcd.bench.cycle", 1),
        ("wcd.bench.lingbot", "wcd.bench.cycle", 1),
        ("wcd.bench.cycle", "wcd.planner", 1),
    ]
    assert cycles(edges) == []
    assert cycles([*edges, ("wcd.bench.latency", "wcd.planner", 9)]) == []
    looped = [*edges, ("wcd.planner", "wcd.bench.cycle", 9)]
    assert cycles(looped) == [["wcd.bench.cycle", "wcd.planner", "wcd.bench.cycle"]]
    tree = ast.parse("def f():\n    from wcd.bench.lingbot_latency import run_lingbot\n")
    assert [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)] == [
        "wcd.bench.lingbot_latency"
    ]
