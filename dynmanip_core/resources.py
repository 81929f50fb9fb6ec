"""Where the package's shared files (``config/*.yaml``) are.

:func:`config_dir` looks in this order and takes the first folder that exists:

1. the ament index: the first prefix ``P`` in ``AMENT_PREFIX_PATH`` that has the marker
   ``P/share/ament_index/resource_index/packages/dynmanip`` gives ``P/share/dynmanip/config``
   (a colcon build, after ``source install/setup.bash``);
2. the installed share folder ``sys.prefix/share/dynmanip/config`` (a non-editable
   ``pip install .``, which installs the data files under the environment's prefix);
3. the source tree ``<repo>/config`` beside the ``dynmanip_core`` package (a checkout, and an
   editable ``pip install -e .`` such as the ``.venv`` of ``./run-tests.sh``, which installs
   no data files).

The ament index is read directly from the file system (the same rule as ``ament_index_python``),
so this module needs no ROS.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = "dynmanip"


def _ament_share_dir() -> Path | None:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if not prefix:
            continue
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", PACKAGE)
        if marker.is_file():
            return Path(prefix, "share", PACKAGE)
    return None


def config_candidates() -> list:
    """The folders :func:`config_dir` tries, in order (those that do not apply are left out)."""
    candidates = []
    ament = _ament_share_dir()
    if ament is not None:
        candidates.append(ament / "config")
    candidates.append(Path(sys.prefix, "share", PACKAGE, "config"))
    candidates.append(Path(__file__).resolve().parent.parent / "config")
    return candidates


def config_dir() -> Path:
    """The folder holding ``arm.yaml``, ``objects.yaml``, ``tasks.yaml`` and ``world.yaml``.

    Raises FileNotFoundError naming every folder tried.
    """
    candidates = config_candidates()
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError("dynmanip config folder not found; tried: "
                            + ", ".join(str(c) for c in candidates))


def folder_problem(path) -> str | None:
    """Why ``path`` cannot be, or be made, a folder to write files in, or None: the nearest
    folder at or above it that exists must be a writable folder (the ones below it are made
    when a file is written)."""
    probe = Path(path)
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        return f"{str(probe)!r} is not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"folder {str(probe)!r} is not writable"
    return None
