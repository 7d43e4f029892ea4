"""Reading the Markdown tables the docs quote, for the tests that check them against the
numbers they come from."""

from __future__ import annotations


def doc_rows(text: str, header: str) -> dict[str, list[str]]:
    """The table under the line starting with ``header``: its first cell -> the others."""
    lines = text[text.index(header):].splitlines()
    out = {}
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        parts = [c.strip() for c in line.strip().strip("|").split("|")]
        out[parts[0]] = parts[1:]
    return out
