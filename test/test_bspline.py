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


# ------------------------------------------------------------------ compiled kernels
def _blas_sums_the_power_product_as_fmas():
    """Whether numpy's (n, 4) x (4, 4) product (the reference's local polynomials, handed to
    BLAS) rounds each entry as fma(a3, b3, fma(a2, b2, fma(a1, b1, a0 b0))), as OpenBLAS's
    gemm kernels with FMA do (exact values from fractions)."""
    from fractions import Fraction
    rng = np.random.default_rng(5)
    A, Bm = rng.normal(size=(64, 4)), rng.normal(size=(4, 4))

    def fma(a, b, c):
        return float(Fraction(a) * Fraction(b) + Fraction(c))
    want = np.array([[fma(A[i, 3], Bm[3, c], fma(A[i, 2], Bm[2, c],
                                                  fma(A[i, 1], Bm[1, c], A[i, 0] * Bm[0, c])))
                      for c in range(4)] for i in range(64)])
    # one row (numpy's gemv): fma(a2, b2, a0 b0) + fma(a3, b3, a1 b1)
    row = [[fma(A[i, 2], Bm[2, c], A[i, 0] * Bm[0, c]) + fma(A[i, 3], Bm[3, c],
                                                             A[i, 1] * Bm[1, c])
            for c in range(4)] for i in range(64)]
    return np.array_equal(A @ Bm, want) and all(
        np.array_equal(A[i:i + 1] @ Bm, np.array(row[i:i + 1])) for i in range(64))


BLAS_FMA = _blas_sums_the_power_product_as_fmas()


@pytest.mark.skipif(not BLAS_FMA, reason="this BLAS sums the reference's power product "
                                         "otherwise: the kernel then differs by a rounding")
@pytest.mark.parametrize("n_knots", [4, 7, 9, 15])
def test_compiled_bases_are_the_numpy_reference_s(n_knots):
    # the kernel of dynmanip_core._bspline_numba against the numpy implementation, bit for
    # bit, at random times (inside, at both ends, outside [0, T], on segment joints)
    rng = np.random.default_rng(n_knots)
    spline = UniformCubicBSpline(n_knots)
    for T in (0.05, 0.7, 2.3):
        M = spline.n_segments
        t = np.concatenate([rng.uniform(0.0, T, 2000), [0.0, T, -0.1, T + 0.1],
                            np.arange(M + 1) * (T / M)])
        for orders in ((0, 1, 2, 3), (0, 1), (2,), (3, 0)):
            got = spline.bases_array(t, T, orders)
            want = np.array(spline._bases_reference(t, T, orders))
            assert got.shape == want.shape == (len(orders), len(t), n_knots)
            assert np.array_equal(got, want)
        # one sample at a time (the motion's ends, the planner's start guesses), and two
        for tt in np.concatenate([rng.uniform(0.0, T, 200), [0.0, T]]):
            one = np.array([tt])
            assert np.array_equal(spline.bases_array(one, T, (0, 1, 2, 3)),
                                  np.array(spline._bases_reference(one, T, (0, 1, 2, 3))))
        two = t[:2]
        assert np.array_equal(spline.bases_array(two, T), np.array(spline._bases_reference(two, T)))


def test_compiled_bases_match_the_numpy_reference_closely():
    # whatever the BLAS: within a rounding
    rng = np.random.default_rng(2)
    spline = UniformCubicBSpline(9)
    t = rng.uniform(0.0, 1.3, 500)
    got = spline.bases_array(t, 1.3, (0, 1, 2, 3))
    want = np.array(spline._bases_reference(t, 1.3, (0, 1, 2, 3)))
    scale = np.max(np.abs(want), axis=(1, 2), keepdims=True)
    assert np.all(np.abs(got - want) <= 4e-16 * scale)


def test_compiled_arm_derivatives_are_numpy_s():
    from dynmanip_core import _bspline_numba as k
    rng = np.random.default_rng(3)
    spline = UniformCubicBSpline(9)
    T, n = 0.9, 13
    knots = rng.normal(0.0, 1.0, 9)
    t = np.sort(rng.uniform(0.0, T, 25))
    B = spline.bases_array(t, T, (0, 1, 2, 3))
    vals = B @ knots
    dt_dz = rng.normal(0.0, 1.0, (len(t), n))
    dT_dz = rng.normal(0.0, 1.0, n)
    du = k.arm_derivatives(B, vals, T, t, dt_dz, dT_dz)
    dT = spline.duration_derivative(vals, t, T)
    want = np.zeros((3, len(t), n))
    want[:, :, :9] = B[:3]
    want += vals[1:][:, :, None] * dt_dz[None] + dT[:, :, None] * dT_dz[None, None, :]
    assert np.array_equal(du, want)


def test_bad_derivative_order_raises():
    with pytest.raises(ValueError, match=r"derivative orders must be 0\.\.3, got \(0, 4\)"):
        UniformCubicBSpline(7).bases(np.array([0.1]), 1.0, (0, 4))
