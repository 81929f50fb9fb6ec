"""bench/RESULTS.md: each benchmark script owns one section of it, between its own markers."""
from __future__ import annotations

from pathlib import Path


def write_section(path, begin: str, end: str, heading: str, body: str) -> None:
    """Put ``body`` between the markers ``begin`` and ``end`` of the file at ``path``, keeping
    everything else; if the markers are absent, append them under ``heading``."""
    path = Path(path)
    block = f"{begin}\n{body.rstrip(chr(10))}\n{end}"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    if begin in text and end in text:
        text = text[:text.index(begin)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + f"\n\n{heading}\n\n{block}\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
