"""Plain-text tables for the CLI reports."""

from __future__ import annotations


def aligned(table: list[list[str]]) -> list[str]:
    """Rows of cells -> lines: first column left-aligned, the others right-aligned, a rule under the header."""
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    lines = []
    for j, r in enumerate(table):
        lines.append("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines
