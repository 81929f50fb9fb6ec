"""What the benchmark scripts in bench/ share: the repository root on sys.path, ROS isolation
for the ROS benchmarks, progress lines, and their sections of bench/RESULTS.md (each script
owns one, between its own markers)."""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def isolate_ros() -> None:
    """Put the repository on sys.path and keep this run's ROS graph to itself (this host, a
    domain id of its own unless one is set).  Call before anything imports rclpy."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", str(110 + os.getpid() % 100))


def host_probe(repeat: int = 9) -> float:
    """Median wall time (s) of a fixed workload that does not depend on this project's code:
    40 SVDs of one 500 x 13 matrix (LAPACK's gesdd, as the planner's restoration calls it,
    BLAS on one thread) and a 100 000-step Python loop (the interpreter, as the planner's
    glue).  Sampled beside a benchmark it says how fast the shared host was then: two runs'
    times compare after each is divided by its own probe."""
    import numpy as np
    from scipy.linalg import svd
    from threadpoolctl import threadpool_limits

    a = np.random.default_rng(0).standard_normal((500, 13))

    def work():
        for _ in range(40):
            svd(a, full_matrices=False, check_finite=False)
        s = 0.0
        for i in range(100_000):
            s += i * 0.5
        return s
    times = []
    with threadpool_limits(limits=1, user_api="blas"):
        work()
        for _ in range(repeat):
            t0 = time.perf_counter()
            work()
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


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
