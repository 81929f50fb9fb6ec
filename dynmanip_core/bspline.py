"""Uniform cubic B-spline joint trajectories (paper section 5.1.1).

A trajectory theta(t) on [0, T] is defined by K knot points c_0 .. c_{K-1} (the paper's
"knots": control points evenly spaced in time) and has M = K - 3 cubic segments.  With
u = M t / T, segment j = floor(u) and local time tau = u - j,

    theta(t) = B0(tau) c_j + B1(tau) c_{j+1} + B2(tau) c_{j+2} + B3(tau) c_{j+3}

    B0 = (1 - tau)^3 / 6          B1 = (3 tau^3 - 6 tau^2 + 4) / 6
    B2 = (-3 tau^3 + 3 tau^2 + 3 tau + 1) / 6                  B3 = tau^3 / 6

so theta is C2 and piecewise cubic, its velocity C1 and its acceleration C0 and piecewise
linear.  Every derivative is linear in the knots: d^k theta / dt^k = basis(k) @ c, with
basis(k) = S^(k)(u) (M / T)^k.  At fixed t the duration enters through u, which gives

    d theta^(k) / dT = -(t / T) theta^(k+1) - k theta^(k) / T.

>>> import numpy as np
>>> spline = UniformCubicBSpline(7)
>>> float(spline.evaluate(np.full(7, 0.3), 1.0, np.array([0.5]))[0, 0])
0.3
"""
from __future__ import annotations

import math

import numpy as np

from .checks import is_int, is_real
from .compiled import kernels

# Rows: power of tau (1, tau, tau^2, tau^3); columns: the four basis functions B0..B3.
_POWER_COEFFS = np.array([
    [1.0, 4.0, 1.0, 0.0],
    [-3.0, 0.0, 3.0, 0.0],
    [3.0, -6.0, 3.0, 0.0],
    [-1.0, 3.0, -3.0, 1.0],
]) / 6.0
# d^k/dtau^k tau^p = _DERIV_COEFFS[k][p] tau^(p - k): p (p - 1) ... (p - k + 1)
_DERIV_COEFFS = tuple(tuple(float(np.prod(np.arange(p - k + 1, p + 1))) if k > 0 else 1.0
                            for p in range(4)) for k in range(4))

_DERIV_ARRAY = np.array(_DERIV_COEFFS)  # (k, p), 0 where p < k: the compiled kernel's table
_ARANGE4 = np.arange(4)
_ORDER_TABLES: dict = {}
_ROW_STARTS: dict = {}
_END_POLYS: dict = {}  # (orders, tau bytes) -> local polynomials, at one or two samples


def _order_tables(orders):
    """For derivative orders ``orders``: the exponent (orders, 4) of tau in column p of
    each order's power row (clamped at 0 where p < k) and its coefficient (0 where p < k)."""
    if orders not in _ORDER_TABLES:
        sel = np.array([[max(p - k, 0) for p in range(4)] for k in orders])
        coef = np.array([[_DERIV_COEFFS[k][p] if p >= k else 0.0 for p in range(4)]
                         for k in orders])
        _ORDER_TABLES[orders] = (sel, coef)
    return _ORDER_TABLES[orders]


def _row_starts(n, K):
    """Flat index of each row's first column in an (n, K) matrix: 0, K, 2K, ..."""
    key = (n, K)
    starts = _ROW_STARTS.get(key)
    if starts is None:
        starts = np.arange(n) * K
        if len(_ROW_STARTS) < 64:  # the planner's few grids; anything else is computed
            _ROW_STARTS[key] = starts
    return starts


_ORDERS: dict = {}


def _orders_array(orders) -> np.ndarray:
    """``orders`` as the kernel's int64 array (memoised: the planner's few tuples).

    ``orders`` must be a non-empty sequence of integers 0..3 (a float such as 0.5 or 1.0, or
    a bool, is refused rather than truncated); the check runs before the memo (a tuple
    (True,) or (1.0,) would otherwise hit the memo of (1,), as they compare equal)."""
    if isinstance(orders, (str, bytes)) or not hasattr(orders, "__iter__"):
        raise TypeError(f"orders must be a sequence of derivative orders (integers 0..3), "
                        f"e.g. (0, 1, 2); got {orders!r}")
    key = tuple(orders)
    if not key:
        raise ValueError("orders must name at least one derivative order (0..3), got ()")
    if not all(is_int(k) for k in key):
        raise TypeError(f"derivative orders must be integers 0..3, got {key!r}")
    arr = _ORDERS.get(orders) if isinstance(orders, tuple) else None
    if arr is None:
        key = tuple(int(k) for k in key)
        if any(not 0 <= k <= 3 for k in key):
            raise ValueError(f"derivative orders must be 0..3, got {key}")
        arr = np.array(key, dtype=np.int64)
        if isinstance(orders, tuple) and len(_ORDERS) < 64:
            _ORDERS[orders] = arr
    return arr


def _checked_duration(T, name: str = "T") -> float:
    """A duration (s) as a float, or a TypeError / ValueError naming it: a real number (not a
    bool, a string or None), finite and > 0."""
    if not is_real(T, arrays=True):
        raise TypeError(f"duration {name} must be a real number > 0 (s), got {T!r}")
    value = float(T)
    if not (value > 0 and math.isfinite(value)):
        raise ValueError(f"duration {name} must be > 0 and finite (s), got {value!r}")
    return value


def _checked_times(t) -> np.ndarray:
    """Sample times t as the kernel's contiguous float64 1-D array, or an error naming t: a
    number or a 1-D array of finite numbers (not None, strings or a 2-D array)."""
    if type(t) is np.ndarray and t.ndim == 1 and t.dtype == np.float64 \
            and t.flags.c_contiguous:
        arr = t
    else:
        if t is None or isinstance(t, (str, bytes)):
            raise TypeError(f"t must be a sample time or a 1-D array of sample times (s), "
                            f"got {t!r}")
        try:
            arr = np.asarray(t, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"t must be a sample time or a 1-D array of sample times (s), "
                            f"got {t!r}") from None
        if arr.ndim > 1:
            raise ValueError(f"t must be a sample time or a 1-D array of sample times (s), "
                             f"got an array of shape {arr.shape}")
        arr = np.ascontiguousarray(np.atleast_1d(arr))
    if not np.all(np.isfinite(arr)):
        i = int(np.argmin(np.isfinite(arr)))
        raise ValueError(f"t must be finite sample times (s), got {float(arr[i])!r} at "
                         f"index {i}")
    return arr


_ORDERS_0123 = _orders_array((0, 1, 2, 3))


def warm_up():
    """Load the compiled kernels now (from numba's cache, or compile them once per machine
    and source change) for the array layouts the planner passes, so that the first plan
    of a process does not pay for it.  The planner's worker process calls it as it
    starts (:func:`dynmanip_core.planner.warm_up`)."""
    spline = UniformCubicBSpline(5)
    t = np.linspace(0.0, 1.0, 3)
    B = spline.bases_array(t, 1.0, (0, 1, 2, 3))
    k = kernels("_bspline_numba")
    k.arm_derivatives(B, B @ np.zeros(5), 1.0, t, np.zeros((3, 6)), np.zeros(6))
    k.speed_rows(np.zeros(6)[:5], 1.0, 2, 1.0, np.zeros(6), True)  # the knots: a slice of z


class UniformCubicBSpline:
    """A uniform cubic B-spline with ``n_knots`` knot points on [0, T].

    Args:
        n_knots: K >= 4 knot points (K - 3 segments).
    """

    def __init__(self, n_knots: int):
        # an integer (or a float of integer value, as a config's 7.0: the loader and the
        # overrides name that themselves); not a bool, None, a string, nan or inf
        if not is_real(n_knots):
            raise TypeError(f"n_knots must be an integer >= 4 (a cubic B-spline needs four "
                            f"knot points per segment), got {n_knots!r}")
        if not math.isfinite(n_knots) or int(n_knots) != n_knots or n_knots < 4:
            raise ValueError(f"n_knots must be an integer >= 4 (a cubic B-spline needs four "
                             f"knot points per segment), got {n_knots!r}")
        self.n_knots = int(n_knots)
        self.n_segments = self.n_knots - 3

    def basis(self, t, T: float, order: int = 0) -> np.ndarray:
        """Matrix B (len(t), K) with d^order theta/dt^order (t) = B @ knots.

        Args:
            t: sample times, s, shape (n,), inside [0, T] (clipped to it).
            T: duration, s, > 0.
            order: derivative order 0..3 (an integer).
        """
        if not is_int(order) or not 0 <= order <= 3:
            raise (ValueError if is_int(order) else TypeError)(
                f"order must be an integer 0..3 (the derivative order), got {order!r}")
        return self.bases(t, T, (order,))[0]

    def bases(self, t, T: float, orders=(0, 1, 2)) -> list:
        """Basis matrices for several derivative orders at once (shared segment lookup)."""
        return list(self.bases_array(t, T, orders))

    def bases_array(self, t, T: float, orders=(0, 1, 2)) -> np.ndarray:
        """:meth:`bases` as one array (len(orders), len(t), K), compiled
        (:mod:`dynmanip_core._bspline_numba`).

        Args:
            t: a sample time or a 1-D array of them, s, finite (clipped to [0, T]).
            T: duration, s, finite and > 0.
            orders: a non-empty sequence of derivative orders, integers 0..3.
        """
        T = _checked_duration(T)
        t = _checked_times(t)
        orders = _orders_array(orders)
        k = kernels("_bspline_numba")
        return k.bases(t, T, self.n_segments, self.n_knots, orders, _POWER_COEFFS,
                       _DERIV_ARRAY)

    def bases_0123(self, t: np.ndarray, T: float) -> np.ndarray:
        """:meth:`bases_array` for orders (0, 1, 2, 3) without its argument checks, for
        callers that pass a contiguous float64 t and a float T > 0 (the planner's
        iterates, every evaluation)."""
        return kernels("_bspline_numba").bases(t, T, self.n_segments, self.n_knots,
                                               _ORDERS_0123, _POWER_COEFFS, _DERIV_ARRAY)

    def _bases_reference(self, t, T: float, orders=(0, 1, 2)) -> list:
        """The numpy implementation of :meth:`bases`, kept as its reference
        (``test/test_bspline.py``)."""
        if not T > 0:
            raise ValueError(f"duration T must be > 0, got {T!r}")
        t = np.atleast_1d(np.asarray(t, dtype=float))
        M = self.n_segments
        u = np.minimum(np.maximum(t * (M / T), 0.0), M)  # clipped to [0, M]
        j = np.minimum(np.floor(u).astype(int), M - 1)
        tau = u - j
        n = len(t)
        orders = tuple(orders)
        sel, coef = _order_tables(orders)
        # powers (orders, n, 4): _DERIV_COEFFS[k][p] tau^(p - k) in column p (0 for p < k;
        # the coefficient itself for p = k, tau^0 = 1): the columns [1, tau, tau^2, tau^3]
        # gathered by exponent, times the coefficients
        # the local polynomials at tau (before the (M / T)^k scaling); at one or two
        # samples (the ends of the motion, where tau is 0 or 1 every time) memoised, the
        # same product either way
        key = (orders, tau.tobytes()) if n <= 2 else None
        poly = _END_POLYS.get(key) if key is not None else None
        if poly is None:
            tau_pow = np.empty((4, n))
            tau_pow[0] = 1.0
            tau_pow[1] = tau
            tau_pow[2] = tau ** 2
            tau_pow[3] = tau ** 3
            powers = np.ascontiguousarray((tau_pow[sel] * coef[:, :, None]).transpose(0, 2, 1))
            poly = powers @ _POWER_COEFFS
            if key is not None and len(_END_POLYS) < 256:
                _END_POLYS[key] = poly
        MT = M / T
        scale = np.array([MT ** k for k in orders])[:, None, None]
        local = poly * scale
        # each row's four nonzeros sit at columns j .. j + 3: flat indices into B
        flat = (_row_starts(n, self.n_knots) + j)[:, None] + _ARANGE4
        B = np.zeros((len(orders), n, self.n_knots))
        B.reshape(len(orders), -1)[:, flat.ravel()] = local.reshape(len(orders), -1)
        return list(B)

    def evaluate(self, knots, T: float, t, orders=(0, 1, 2)) -> np.ndarray:
        """theta and its time derivatives at t: array (len(orders), len(t))."""
        knots = np.asarray(knots, dtype=float)  # (not checked finite: nan knots give nan)
        if knots.shape != (self.n_knots,):
            raise ValueError(f"knots must have shape ({self.n_knots},), got {knots.shape}")
        return np.stack([B @ knots for B in self.bases(t, T, orders)])

    def duration_derivative(self, values: np.ndarray, t, T: float) -> np.ndarray:
        """d theta^(k) / dT at fixed t, from the stacked values of orders 0..K+1.

        Args:
            values: (k_max + 2, n) derivatives of orders 0 .. k_max + 1 at t.
        Returns:
            (k_max + 1, n): row k is -(t/T) theta^(k+1) - k theta^(k) / T.
        """
        T = _checked_duration(T)
        t = _checked_times(t)
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or values.shape[0] < 2 or values.shape[1] != len(t):
            raise ValueError(f"values must have shape (k_max + 2, {len(t)}) (derivatives of "
                             f"orders 0 .. k_max + 1 at the {len(t)} times t, at least two "
                             f"orders), got {values.shape}")
        k = np.arange(values.shape[0] - 1)[:, None]
        return -(t / T) * values[1:] - k * values[:-1] / T

    def initial_knots(self, theta0: float, dtheta0: float, T: float,
                      shape=None) -> np.ndarray:
        """Knots of a motion that starts exactly at (theta0, dtheta0).

        A straight line theta0 + dtheta0 t, plus ``shape`` (K,) on the knots after the
        first three (those three alone set theta(0) = (c0 + 4 c1 + c2)/6 and
        dtheta(0) = (c2 - c0)/(2h), h = T / M, and stay on the line).
        """
        T = _checked_duration(T)
        for name, value in (("theta0", theta0), ("dtheta0", dtheta0)):
            if not is_real(value) or not math.isfinite(value):
                raise (ValueError if is_real(value) else TypeError)(
                    f"{name} must be a finite number, got {value!r}")
        h = T / self.n_segments
        c = theta0 + dtheta0 * h * (np.arange(self.n_knots) - 1.0)
        if shape is not None:
            shape = np.asarray(shape, dtype=float)
            if shape.shape != (self.n_knots,):
                raise ValueError(f"shape must have shape ({self.n_knots},), got {shape.shape}")
            if not np.all(np.isfinite(shape)):
                raise ValueError(f"shape must be finite, got {shape!r}")
            c[3:] += shape[3:]
        return c
