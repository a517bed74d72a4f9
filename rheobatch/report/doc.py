"""The report being written: its Markdown lines and figures, in reading order."""
from __future__ import annotations

from pathlib import Path

from .. import figures as fg


class _Doc:
    """The Markdown body and the figures, in reading order."""

    def __init__(self, outdir: Path):
        self.outdir = outdir
        self.lines: list[str] = []
        self.figs: list[Path] = []
        self.layout: dict = {}

    def add(self, *lines: str):
        self.lines.extend(lines)

    def figure(self, fig, name: str, caption: str):
        problems = fg.save(fig, self.outdir / name)
        self.figs.append(self.outdir / name)
        if problems:  # recorded, not fatal: an unreadable label should not cost the user the report
            self.layout[name] = problems
        self.add("", f"![{caption}]({name})", "")
