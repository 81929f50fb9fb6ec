"""Uniform cubic B-spline (dynmanip_core.bspline) against independent references.

References: scipy.interpolate.BSpline on the uniform knot vector (an independent
implementation of the same curve), central differences in t, in the knots and in the
duration T, and the closed-form facts of cubic B-splines (partition of unity, C2 joints).
"""
import numpy as np
import pytest
from scipy.interpolate import BSpline

from dynmanip_core.bspline import UniformCubicBSpline


def _scipy_spline(knots, T):
    """The same curve built by scipy: degree 3, uniform knot vector t_i = (i - 3) h."""
    K = len(knots)
    M = K - 3
    h = T / M
    t = (np.arange(K + 4) - 3.0) * h
    return BSpline(t, np.asarray(knots, dtype=float), 3, extrapolate=False)


def _interior_times(rng, spline, T, n, margin=0.05):
    """Random times kept `margin` (fraction of a segment) away from segment boundaries."""
    M = spline.n_segments
    seg = rng.integers(0, M, n)
    tau = rng.uniform(margin, 1.0 - margin, n)
    return (seg + tau) * T / M


CASES = [(4, 1.0), (7, 0.8), (8, 2.5), (9, 0.37), (12, 5.0)]


@pytest.mark.parametrize("n_knots,T", CASES)
def test_matches_scipy_bspline_all_orders(n_knots, T):
    rng = np.random.default_rng(n_knots)
    spline = UniformCubicBSpline(n_knots)
    c = rng.normal(size=n_knots)
    ref = _scipy_spline(c, T)
    t = np.concatenate([np.linspace(0.0, T, 41), rng.uniform(0, T, 50)])
    t_ref = np.clip(t, 0, T * (1 - 1e-15))  # scipy's base interval is half-open at T
    values = spline.evaluate(c, T, t, orders=(0, 1, 2, 3))
    for k in range(3):  # order 3 is piecewise constant: compare away from the joints below
        np.testing.assert_allclose(values[k], ref(t_ref, nu=k), rtol=1e-11,
                                   atol=1e-11 * np.max(np.abs(ref(t_ref, nu=k))))
    ti = _interior_times(rng, spline, T, 50)
    np.testing.assert_allclose(spline.evaluate(c, T, ti, orders=(3,))[0], ref(ti, nu=3),
                               rtol=1e-10, atol=1e-10 * np.max(np.abs(ref(ti, nu=3))))


@pytest.mark.parametrize("n_knots,T", CASES)
@pytest.mark.parametrize("order", [0, 1, 2])
def test_derivative_is_central_difference_of_lower_order(n_knots, T, order):
    rng = np.random.default_rng(10 * n_knots + order)
    spline = UniformCubicBSpline(n_knots)
    c = rng.normal(size=n_knots)
    t = _interior_times(rng, spline, T, 30)
    eps = 1e-6 * T / spline.n_segments
    lo = spline.evaluate(c, T, t - eps, orders=(order,))[0]
    hi = spline.evaluate(c, T, t + eps, orders=(order,))[0]
    fd = (hi - lo) / (2 * eps)
    d = spline.evaluate(c, T, t, orders=(order + 1,))[0]
    scale = np.max(np.abs(d))
    np.testing.assert_allclose(fd, d, rtol=1e-7, atol=1e-7 * scale)


@pytest.mark.parametrize("n_knots,T", CASES)
def test_knot_jacobian_is_basis_matrix(n_knots, T):
    rng = np.random.default_rng(100 + n_knots)
    spline = UniformCubicBSpline(n_knots)
    c = rng.normal(size=n_knots)
    t = rng.uniform(0, T, 25)
    B = spline.bases(t, T, (0, 1, 2, 3))
    eps = 1e-6
    for i in range(n_knots):
        e = np.zeros(n_knots)
        e[i] = eps
        fd = (spline.evaluate(c + e, T, t, (0, 1, 2, 3))
              - spline.evaluate(c - e, T, t, (0, 1, 2, 3))) / (2 * eps)
        for k in range(4):
            scale = np.max(np.abs(B[k]))
            col = B[k][:, i]
            assert np.all(np.abs(fd[k] - col) <= 1e-7 * np.maximum(np.abs(col), scale))
    # basis() is the single-order view of bases()
    for k in range(4):
        np.testing.assert_array_equal(spline.basis(t, T, k), B[k])


@pytest.mark.parametrize("n_knots,T", CASES)
def test_duration_derivative_vs_central_difference(n_knots, T):
    rng = np.random.default_rng(200 + n_knots)
    spline = UniformCubicBSpline(n_knots)
    c = rng.normal(size=n_knots)
    t = _interior_times(rng, spline, T, 30) * 0.999  # moving T must not cross a joint
    values = spline.evaluate(c, T, t, orders=(0, 1, 2, 3))
    dT = spline.duration_derivative(values, t, T)
    assert dT.shape == (3, len(t))
    eps = 1e-6 * T
    fd = (spline.evaluate(c, T + eps, t, (0, 1, 2))
          - spline.evaluate(c, T - eps, t, (0, 1, 2))) / (2 * eps)
    for k in range(3):
        scale = np.max(np.abs(fd[k]))
        assert np.all(np.abs(dT[k] - fd[k]) <= 1e-7 * np.maximum(np.abs(fd[k]), scale)), k


def test_duration_derivative_scaling_law():
    """theta(t; T) = f(t / T) so theta(T s; T) is independent of T, and theta'(T s) T is too."""
    spline = UniformCubicBSpline(8)
    c = np.random.default_rng(3).normal(size=8)
    s = np.linspace(0.01, 0.99, 13)
    for T in (0.5, 1.0, 3.0):
        v = spline.evaluate(c, T, s * T, orders=(0, 1, 2))
        np.testing.assert_allclose(v[0], spline.evaluate(c, 1.0, s, (0,))[0], rtol=1e-12)
        np.testing.assert_allclose(v[1] * T, spline.evaluate(c, 1.0, s, (1,))[0], rtol=1e-12)
        np.testing.assert_allclose(v[2] * T ** 2, spline.evaluate(c, 1.0, s, (2,))[0],
                                   rtol=1e-11)


@pytest.mark.parametrize("n_knots,T", CASES)
def test_partition_of_unity_and_local_support(n_knots, T):
    spline = UniformCubicBSpline(n_knots)
    t = np.linspace(0, T, 301)
    B0, B1, B2, B3 = spline.bases(t, T, (0, 1, 2, 3))
    np.testing.assert_allclose(B0.sum(1), 1.0, atol=1e-14)
    assert np.all(B0 >= -1e-15)
    for B in (B1, B2, B3):  # derivatives of a constant vanish
        np.testing.assert_allclose(B.sum(1), 0.0, atol=1e-9 * np.max(np.abs(B)))
    # a straight line in the knots reproduces a straight line in time (linear precision)
    h = T / spline.n_segments
    line = 0.3 + 2.0 * h * (np.arange(n_knots) - 1.0)  # c_i at times (i - 1) h
    np.testing.assert_allclose(B0 @ line, 0.3 + 2.0 * t, atol=1e-12)
    np.testing.assert_allclose(B1 @ line, 2.0, atol=1e-10)
    # at most four knots act at any time
    assert np.all((np.abs(B0) > 0).sum(1) <= 4)


@pytest.mark.parametrize("n_knots,T", [c for c in CASES if c[0] > 4])  # >= 2 segments
def test_c2_across_segment_joints(n_knots, T):
    rng = np.random.default_rng(300 + n_knots)
    spline = UniformCubicBSpline(n_knots)
    c = rng.normal(size=n_knots)
    M = spline.n_segments
    joints = np.arange(1, M) * T / M
    eps = 1e-9 * T
    left = spline.evaluate(c, T, joints - eps, (0, 1, 2, 3))
    right = spline.evaluate(c, T, joints + eps, (0, 1, 2, 3))
    scale = np.max(np.abs(spline.evaluate(c, T, np.linspace(0, T, 50), (0, 1, 2, 3))), 1)
    for k in range(3):  # value, velocity and acceleration continuous
        assert np.all(np.abs(left[k] - right[k]) <= 1e-6 * scale[k]), k
    # the jerk jumps (so the test above could see a discontinuity): by the fourth
    # difference of the knots
    jump = right[3] - left[3]
    h = T / M
    fourth_diff = np.array([c[j + 4] - 4 * c[j + 3] + 6 * c[j + 2] - 4 * c[j + 1] + c[j]
                           for j in range(M - 1)]) / h ** 3
    np.testing.assert_allclose(jump, fourth_diff, rtol=1e-6, atol=1e-6 * scale[3])


@pytest.mark.parametrize("n_knots,T,theta0,dtheta0", [
    (4, 1.0, 0.0, 0.0), (7, 0.8, -1.2, 3.0), (9, 2.0, 0.7, -0.4), (8, 0.2, 2.9, 11.0)])
def test_initial_knots_start_exactly(n_knots, T, theta0, dtheta0):
    spline = UniformCubicBSpline(n_knots)
    shape = np.random.default_rng(n_knots).normal(size=n_knots)
    for sh in (None, shape):
        c = spline.initial_knots(theta0, dtheta0, T, shape=sh)
        assert c.shape == (n_knots,)
        th, dth = spline.evaluate(c, T, [0.0], orders=(0, 1))[:, 0]
        assert abs(th - theta0) <= 1e-14 * max(1.0, abs(theta0))
        assert abs(dth - dtheta0) <= 1e-12 * max(1.0, abs(dtheta0))
    # without a shape it is the straight line theta0 + dtheta0 t on the whole interval
    c = spline.initial_knots(theta0, dtheta0, T)
    t = np.linspace(0, T, 11)
    np.testing.assert_allclose(spline.evaluate(c, T, t, (0,))[0], theta0 + dtheta0 * t,
                               atol=1e-12 * max(1.0, abs(dtheta0)))
    # the shape moves the motion later on (it is not ignored)
    cs = spline.initial_knots(theta0, dtheta0, T, shape=shape)
    assert not np.allclose(spline.evaluate(cs, T, [T], (0,)), spline.evaluate(c, T, [T], (0,)))


def _call(kind):
    s = UniformCubicBSpline(7)
    if kind == "n_knots_small":
        UniformCubicBSpline(3)
    elif kind == "n_knots_frac":
        UniformCubicBSpline(6.5)
    elif kind == "T_zero_basis":
        s.basis([0.1], 0.0)
    elif kind == "T_neg_bases":
        s.bases([0.1], -1.0)
    elif kind == "T_nan_evaluate":
        s.evaluate(np.zeros(7), float("nan"), [0.1])
    elif kind == "T_neg_initial":
        s.initial_knots(0.0, 1.0, -2.0)
    elif kind == "shape_wrong":
        s.initial_knots(0.0, 1.0, 1.0, shape=np.zeros(5))
    elif kind == "knots_short":
        s.evaluate(np.zeros(6), 1.0, [0.1])
    elif kind == "knots_2d":
        s.evaluate(np.zeros((7, 1)), 1.0, [0.1])


@pytest.mark.parametrize("kind,match", [
    ("n_knots_small", "n_knots"),
    ("n_knots_frac", "n_knots"),
    ("T_zero_basis", "T must be > 0"),
    ("T_neg_bases", "T must be > 0"),
    ("T_nan_evaluate", "T must be > 0"),
    ("T_neg_initial", "T must be > 0"),
    ("shape_wrong", r"shape must have shape \(7,\)"),
    ("knots_short", r"knots must have shape \(7,\)"),
    ("knots_2d", r"knots must have shape \(7,\)"),
])
def test_bad_input_raises_naming_argument(kind, match):
    with pytest.raises(ValueError, match=match):
        _call(kind)
