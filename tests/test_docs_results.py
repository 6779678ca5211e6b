"""Every table the docs quote from a committed results folder is the one its lines give.

A block of README.md or docs/**/*.md that opens with the line

    <!-- wcd report results/protocol-v2 --also results/protocol-v2-ablation -->

and closes with the line ``<!-- /wcd report -->`` holds tables copied from that report; each must be a
table of the report that `wcd report` makes from the committed lines today.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from wcd.report.claims import claims_section
from wcd.report.markdown import render
from wcd.report.results import analyse

ROOT = Path(__file__).resolve().parents[1]
OPEN = re.compile(r"^<!-- wcd report (.+?) -->$", re.MULTILINE)  # a line of its own
CLOSE = "\n<!-- /wcd report -->"


def blocks(text: str) -> list[tuple[list[str], str]]:
    """(the report's arguments, the block's text) for each block of `text`."""
    out = []
    for m in OPEN.finditer(text):
        end = text.index(CLOSE, m.end())
        out.append((shlex.split(m.group(1)), text[m.end() : end]))
    return out


def tables(text: str) -> list[str]:
    """The Markdown tables of `text`, each as its lines joined."""
    found, current = [], []
    for line in [*text.splitlines(), ""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            found.append("\n".join(current))
            current = []
    return found


def report_text(args: list[str]) -> str:
    """report.md of ``wcd report RESULTS [--also F ...]``, rendered without drawing figures."""
    # --also takes a comma-separated list, as on the command line
    results, also = args[0], args[2].split(",") if args[1:2] == ["--also"] else []
    return render(analyse(results), claims=claims_section([results, *also])).text()


def documents() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_the_readme_headline_is_a_block() -> None:
    found = blocks((ROOT / "README.md").read_text())
    assert found, "the README's headline table is not marked as a wcd report block"
    assert any("the paper's claim" in body for _, body in found)


@pytest.mark.parametrize("doc", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_quoted_tables_are_the_reports(doc: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # the blocks name folders relative to the repository
    for args, body in blocks(doc.read_text()):
        quoted = tables(body)
        assert quoted, f"{doc.name}: a block of {args} quotes no table"
        made = tables(report_text(args))
        for t in quoted:
            assert t in made, f"{doc.name}: this table is not in the report of {args}:\n{t}"
