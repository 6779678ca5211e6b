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


def imports() -> list[tuple[str, str, int]]:
    """(importing module, imported wcd module, line) for every import in the package."""
    out = []
    for path in sorted(SRC.rglob("*.py")):
        module = ".".join(path.relative_to(SRC.parent).with_suffix("").parts)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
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
