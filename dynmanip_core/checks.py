"""The type predicates that the package's argument checks share: what counts as a real
number or an integer.  A bool is neither (True is an int to Python, never a coefficient or a
count here); a numpy scalar is one; a 0-d numpy array counts as a real number only where a
caller asks for it (``arrays=True``: scalar arguments that numpy code may hand over)."""
from __future__ import annotations

import numbers

import numpy as np


def is_real(x, arrays: bool = False) -> bool:
    """Whether ``x`` is a real number: int, float or a numpy one, not a bool; with
    ``arrays``, also a 0-d numpy array of integers or floats."""
    if isinstance(x, float):  # the common case first (the simulator's per-step checks)
        return True
    if isinstance(x, (bool, np.bool_)):
        return False
    if isinstance(x, numbers.Real):
        return True
    return arrays and isinstance(x, np.ndarray) and x.ndim == 0 and x.dtype.kind in "iuf"


def is_int(x) -> bool:
    """Whether ``x`` is an integer (Python's or numpy's), not a bool."""
    return isinstance(x, numbers.Integral) and not isinstance(x, (bool, np.bool_))
