"""Every relative link in README.md and docs/**/*.md points to a file that exists.

Links are Markdown's ``[text](target)``; a target with a scheme (``https:``, ``mailto:``) or
only an anchor (``#section``) is not a file and is skipped, and an anchor after a path is
dropped (the file must exist, the heading is not checked). Code spans and fenced blocks are not
links.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
CODE = re.compile(r"`[^`\n]*`")


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def links(text: str) -> list[str]:
    """The link targets of a Markdown text, outside code."""
    text = CODE.sub("", FENCE.sub("", text))
    return LINK.findall(text)


def broken(page: Path, root: Path = ROOT) -> list[str]:
    """'page: target' for every relative link of `page` to a file that does not exist."""
    out = []
    for target in links(page.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            out.append(f"{page.relative_to(root)}: {target}")
    return out


def test_every_relative_link_points_to_an_existing_file() -> None:
    bad = [line for page in pages() for line in broken(page)]
    assert not bad, "links to files that do not exist:\n" + "\n".join(bad)


def test_every_doc_path_named_in_the_source_exists() -> None:
    """Docstrings and comments that send readers to ``docs/NAME.md`` name a page that exists."""
    named = re.compile(r"docs/[\w./-]*?\.md")
    bad = [
        f"{path.relative_to(ROOT)}: {doc}"
        for path in sorted((ROOT / "src" / "wcd").rglob("*.py"))
        for doc in named.findall(path.read_text())
        if not (ROOT / doc).exists()
    ]
    assert not bad, "doc paths that do not exist:\n" + "\n".join(bad)


def test_the_check_sees_a_broken_link(tmp_path) -> None:
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("")
    page.write_text(
        "[ok](there.md) [anchor](there.md#a) [web](https://x.org/y.md) [self](#top)\n"
        "[gone](results/missing.md#a) `[code](no.md)`\n```\n[fenced](no.md)\n```\n"
    )
    assert [b.split(": ", 1)[1] for b in broken(page, tmp_path)] == ["results/missing.md#a"]
