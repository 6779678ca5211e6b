"""A report being rendered: its Markdown lines and the figures those lines link to."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

FIGURES = "figures"
"""The folder of the figures, beside report.md."""


@dataclass(frozen=True)
class Figure:
    """A figure that a report links to, drawn when the report is written."""

    filename: str
    draw: Callable[[Path], object]
    """Draws the figure into the PNG file it is given."""


@dataclass
class Part:
    """Markdown lines and the figures they link to (a section, or the whole report)."""

    lines: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)

    def figure(self, alt: str, filename: str, draw: Callable[[Path], object]) -> str:
        """Register a figure; returns the Markdown line that shows it."""
        self.figures.append(Figure(filename, draw))
        return f"![{alt}]({FIGURES}/{filename})"

    def extend(self, other: Part) -> None:
        self.lines += other.lines
        self.figures += other.figures

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"
