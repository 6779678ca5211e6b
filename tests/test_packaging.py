"""What CI installs: every third-party module the package imports is either installed by the dev
extra or told to the type checker as untyped, and every package the dev extra installs is
pinned in constraints/ci.txt.

`python3 -m mypy` runs after `scripts/install.sh --dev` on a fresh machine. A module the dev
extra does not install (LingBot-VA's diffusers, say) makes mypy fail there with
"Cannot find implementation or library stub", while a machine that has it installed by hand
passes. So the check here does not ask what this machine has: it resolves the dev extra's
requirements through the installed distributions' metadata, and a module outside that closure
must be listed under `ignore_missing_imports` in pyproject.toml.
"""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import sys
from pathlib import Path

from packaging.requirements import Requirement

if sys.version_info >= (3, 11):
    import tomllib
else:  # the dev extra installs tomli there
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "wcd"


def third_party_imports() -> dict[str, str]:
    """{top-level module: a file importing it} for every non-stdlib, non-wcd import in src/wcd,
    deferred and TYPE_CHECKING imports included."""
    found: dict[str, str] = {}
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                root = name.split(".")[0]
                # _typeshed: the type checker's own stubs, never installed
                if root not in ("wcd", "_typeshed") and root not in sys.stdlib_module_names:
                    found.setdefault(root, str(path.relative_to(ROOT)))
    return found


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def dev_closure() -> set[str]:
    """The canonical names of every distribution `pip install -e '.[dev]'` brings in, from the
    installed distributions' own requirement metadata."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    todo: list[tuple[Requirement, frozenset[str]]] = [
        (Requirement(text), frozenset()) for text in project["optional-dependencies"]["dev"]
    ]
    todo += [(Requirement(text), frozenset()) for text in project["dependencies"]]
    seen: dict[str, set[str]] = {}
    while todo:
        req, parent_extras = todo.pop()
        if req.marker is not None and not any(
            req.marker.evaluate({"extra": extra}) for extra in (parent_extras or {""})
        ):
            continue
        name = _canonical(req.name)
        extras = set(req.extras)
        if name in seen and extras <= seen[name]:
            continue
        seen.setdefault(name, set()).update(extras)
        if name == "wcd":
            opt = project["optional-dependencies"]
            todo += [(Requirement(t), frozenset()) for e in extras for t in opt.get(e, [])]
            continue
        try:
            requires = md.requires(req.name) or []
        except md.PackageNotFoundError:
            continue  # not installed here: its own requirements are unknown, itself counts
        for text in requires:
            todo.append((Requirement(text), frozenset(extras)))
    return set(seen)


def ignored_modules() -> list[str]:
    """The module patterns pyproject.toml's mypy overrides mark `ignore_missing_imports`."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mypy"]
    out: list[str] = []
    for override in config.get("overrides", []):
        if override.get("ignore_missing_imports"):
            out += override["module"]
    return out


def test_every_import_the_dev_extra_does_not_install_is_ignored_by_mypy() -> None:
    closure = dev_closure()
    assert {"torch", "numpy", "pytest", "mypy", "metaworld"} <= closure  # the resolution works
    providers = md.packages_distributions()
    ignored = ignored_modules()
    missing = []
    for module, where in sorted(third_party_imports().items()):
        dists = {_canonical(d) for d in providers.get(module, [])}
        if dists & closure:
            continue
        if module in ignored or f"{module}.*" in ignored:
            continue
        missing.append(f"{module} (imported by {where})")
    assert not missing, (
        "modules that `scripts/install.sh --dev` does not install, so mypy cannot find them on a "
        "fresh machine; add them to [[tool.mypy.overrides]] ignore_missing_imports in "
        f"pyproject.toml, or to the dev extra: {', '.join(missing)}"
    )


def test_every_package_the_dev_extra_installs_is_pinned_for_ci() -> None:
    pins = {}
    for line in (ROOT / "constraints" / "ci.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            pins[_canonical(name)] = version
    local = {"wcd", "wcd-client", "lerobot-policy-wcd"}  # installed from this repository
    unpinned = sorted(d for d in dev_closure() - local if d not in pins)
    assert not unpinned, (
        "packages the dev install brings in without a pin in constraints/ci.txt, so a new "
        f"release changes CI unannounced: {', '.join(unpinned)}"
    )


def test_ci_runs_the_readme_test_command() -> None:
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"^    (bash scripts/install\.sh --dev && .+)$", readme, re.M)
    assert len(commands) == 1, "the README gives one test set-up command"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[0] in ci, f".ci/run does not run the README's test command {commands[0]!r}"


def test_every_shipped_checkpoint_file_is_package_data() -> None:
    """A wheel carries each folder of `REFERENCES` whole: its files match the package-data
    patterns (a checkpoint missing from the wheel would load in a checkout and fail installed)."""
    from fnmatch import fnmatch

    from wcd.wam.tiny.checkpoint import REFERENCES

    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"
    ]["wcd"]
    package = ROOT / "src" / "wcd"
    files = [f for folder in REFERENCES.values() if folder.is_dir() for f in folder.iterdir()]
    assert any(f.name == "model.safetensors" for f in files)
    for f in files:
        if f.is_file() and f.suffix in (".json", ".safetensors"):
            rel = f.relative_to(package).as_posix()
            assert any(fnmatch(rel, p) for p in patterns), rel
