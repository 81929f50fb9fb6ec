"""The compiled (numba) kernel modules, imported on first use.

``_roll_numba``, ``_bspline_numba``, ``_sample_numba``, ``_flight_numba`` and ``_trf_numba``
import numba (0.2 s, more on a cold start), so the modules that call them load them here, at
their first call, rather than at import: importing the planner does not import numba.
"""
from __future__ import annotations

import importlib

_LOADED: dict = {}


def kernels(name: str):
    """The kernel module ``dynmanip_core.<name>`` (e.g. ``"_roll_numba"``), imported once."""
    module = _LOADED.get(name)
    if module is None:
        module = _LOADED[name] = importlib.import_module(f"{__package__}.{name}")
    return module
