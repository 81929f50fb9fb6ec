"""What the benchmark scripts in bench/ share: the repository root on sys.path, ROS isolation
for the ROS benchmarks, progress lines, and their sections of bench/RESULTS.md (each script
owns one, between its own markers)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def isolate_ros() -> None:
    """Put the repository on sys.path and keep this run's ROS graph to itself (this host, a
    domain id of its own unless one is set).  Call before anything imports rclpy."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(110 + os.getpid() % 100))


def log(*a) -> None:
    """A progress line on stderr."""
    print(*a, file=sys.stderr, flush=True)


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
