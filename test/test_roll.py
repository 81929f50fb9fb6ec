"""Roll (pin-joint) dynamics and its RK4 integration (dynmanip_core.roll).

Independent references:

* a Lagrangian derived here with sympy: a rigid body (mass m, radius of gyration rho)
  whose vertex v is pinned to the link point P moving along x_P(t) = R(theta(t)) P, under
  gravity, with generalised coordinate psi (world angle phi = theta + beta + psi).  The
  Euler-Lagrange equation gives ddpsi; Newton on the CM gives the pin force;
* the paper's own closed forms for a_roll (section 5.1.2);
* the compound pendulum (arm at rest): energy is conserved and RK4 errors scale as h^4;
* central differences of the whole integration for the forward sensitivities.
"""
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from dynmanip_core.bspline import UniformCubicBSpline
from dynmanip_core.config import load_library
from dynmanip_core.contact import point_margins, roll_face_normals
from dynmanip_core.model import GRAVITY, RigidObject, Surface
from dynmanip_core.roll import (RollGeometry, RollRK4, _RollODE, _RollRK4Reference,
                                 integrate_roll, roll_dynamics)

_LIB = load_library()


# ----------------------------------------------------------------------------- sympy model

@pytest.fixture(scope="module")
def lagrangian_model():
    return derive_lagrangian_model()


def derive_lagrangian_model():
    t = sp.symbols("t")
    m, rho, g, Px, Py, vx, vy, beta = sp.symbols("m rho g P_x P_y v_x v_y beta", real=True)
    th_f, ps_f = sp.Function("theta")(t), sp.Function("psi")(t)

    def R(a):
        return sp.Matrix([[sp.cos(a), -sp.sin(a)], [sp.sin(a), sp.cos(a)]])

    phi = th_f + beta + ps_f
    x_cm = R(th_f) * sp.Matrix([Px, Py]) - R(phi) * sp.Matrix([vx, vy])
    v_cm = x_cm.diff(t)
    L = (m / 2 * (v_cm.T * v_cm)[0] + m * rho ** 2 / 2 * phi.diff(t) ** 2
         - m * g * x_cm[1])
    EL = sp.diff(L.diff(ps_f.diff(t)), t) - L.diff(ps_f)
    th, dth, ddth, ps, dps, ddps = sp.symbols("th dth ddth ps dps ddps", real=True)

    def plain(expr):
        return (expr.subs(th_f.diff(t, 2), ddth).subs(ps_f.diff(t, 2), ddps)
                .subs(th_f.diff(t), dth).subs(ps_f.diff(t), dps)
                .subs(th_f, th).subs(ps_f, ps))

    EL = sp.expand(plain(EL))
    ddpsi = -EL.subs(ddps, 0) / EL.coeff(ddps)
    a_cm = plain(x_cm.diff(t, 2))
    F = (m * (a_cm - sp.Matrix([0, -g]))).subs(ddps, ddpsi)  # Newton on the CM
    args = (th, dth, ddth, ps, dps, m, rho, g, Px, Py, vx, vy, beta)
    return {
        "ddpsi": sp.lambdify(args, ddpsi, "numpy"),
        "F": sp.lambdify(args, [F[0], F[1]], "numpy"),
        "partials": sp.lambdify(args, [sp.diff(ddpsi, s) for s in (ps, th, dth, ddth)],
                                "numpy"),
    }


def random_geometry(rng):
    beta = rng.uniform(-np.pi, np.pi)
    size = 10 ** rng.uniform(-1.5, -0.3)
    return RollGeometry(P=rng.uniform(-0.6, 0.6, 2), beta=beta,
                        vertex_B=rng.normal(size=2) * size, rho=rng.uniform(0.2, 0.6) * size,
                        mass=10 ** rng.uniform(-1, 1),
                        tangent=np.array([np.cos(beta), np.sin(beta)]),
                        normal=np.array([-np.sin(beta), np.cos(beta)]))


def random_states(rng, n):
    return (rng.uniform(-np.pi, np.pi, n), rng.normal(0, 5, n), rng.normal(0, 40, n),
            rng.uniform(-np.pi, np.pi, n), rng.normal(0, 5, n))


def sympy_args(geom, th, dth, ddth, ps, dps):
    return (th, dth, ddth, ps, dps, geom.mass, geom.rho, GRAVITY, geom.P[0], geom.P[1],
            geom.vertex_B[0], geom.vertex_B[1], geom.beta)


SEEDS = list(range(6))


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpsi_matches_euler_lagrange(lagrangian_model, seed):
    rng = np.random.default_rng(seed)
    geom = random_geometry(rng)
    th, dth, ddth, ps, dps = random_states(rng, 200)
    out = roll_dynamics(geom, th, dth, ddth, ps, dps)
    ref = lagrangian_model["ddpsi"](*sympy_args(geom, th, dth, ddth, ps, dps))
    scale = np.max(np.abs(ref))
    assert np.all(np.abs(out["ddpsi"] - ref) <= 1e-10 * np.maximum(np.abs(ref), scale))
    np.testing.assert_allclose(out["alpha"], out["ddpsi"] + ddth, rtol=1e-14, atol=1e-10)
    # the fast scalar ODE used by integrate_roll gives the same, and its partials are exact
    f = _RollODE(geom)
    dref = lagrangian_model["partials"](*sympy_args(geom, th, dth, ddth, ps, dps))
    for k in range(0, 200, 7):
        v = f(ps[k], dps[k], th[k], dth[k], ddth[k], partials=True)
        assert v[0] == dps[k]
        assert abs(v[1] - ref[k]) <= 1e-10 * max(abs(ref[k]), scale)
        got = [v[2], *v[3]]
        for j in range(4):
            d = np.broadcast_to(dref[j], th.shape)[k]
            assert abs(got[j] - d) <= 1e-10 * max(abs(d), 1.0), j


@pytest.mark.parametrize("seed", SEEDS)
def test_pin_force_matches_newton(lagrangian_model, seed):
    rng = np.random.default_rng(50 + seed)
    geom = random_geometry(rng)
    th, dth, ddth, ps, dps = random_states(rng, 200)
    out = roll_dynamics(geom, th, dth, ddth, ps, dps)
    Fx, Fy = lagrangian_model["F"](*sympy_args(geom, th, dth, ddth, ps, dps))
    c, s = np.cos(th), np.sin(th)
    F_W = np.stack([c * out["F_L"][:, 0] - s * out["F_L"][:, 1],
                    s * out["F_L"][:, 0] + c * out["F_L"][:, 1]], -1)
    ref = np.stack([Fx, Fy], -1)
    scale = np.max(np.abs(ref))
    assert np.all(np.abs(F_W - ref) <= 1e-10 * np.maximum(np.abs(ref), scale))
    np.testing.assert_allclose(out["F_S"][:, 0], out["F_L"] @ geom.tangent, atol=1e-12 * scale)
    np.testing.assert_allclose(out["F_S"][:, 1], out["F_L"] @ geom.normal, atol=1e-12 * scale)


@pytest.mark.parametrize("seed", SEEDS)
def test_matches_paper_a_roll_formulas(seed):
    """Section 5.1.2: a_roll from the pin acceleration a (with g negated) and omega."""
    rng = np.random.default_rng(80 + seed)
    geom = random_geometry(rng)
    th, dth, ddth, ps, dps = random_states(rng, 100)
    out = roll_dynamics(geom, th, dth, ddth, ps, dps)
    # a and r in link axes (the formulas are frame-independent rotations of each other)
    P = geom.P
    a = (ddth[:, None] * np.array([-P[1], P[0]]) - dth[:, None] ** 2 * P
         + GRAVITY * np.stack([np.sin(th), np.cos(th)], -1))
    ang = geom.beta + ps
    v = geom.vertex_B
    r = np.stack([np.cos(ang) * v[0] - np.sin(ang) * v[1],
                  np.sin(ang) * v[0] + np.cos(ang) * v[1]], -1)
    rx, ry, ax, ay = r[:, 0], r[:, 1], a[:, 0], a[:, 1]
    w2 = (dth + dps) ** 2
    rho2 = geom.rho ** 2
    D = rho2 + rx ** 2 + ry ** 2
    a_rx = (ax * (rho2 + rx ** 2) + ay * rx * ry + rx * w2 * D) / D
    a_ry = (ay * (rho2 + ry ** 2) + ax * rx * ry + ry * w2 * D) / D
    alpha = (rx * a_ry - ry * a_rx) / rho2
    scale = np.max(np.abs(out["F_L"] / geom.mass))
    np.testing.assert_allclose(out["F_L"][:, 0] / geom.mass, a_rx, atol=1e-10 * scale)
    np.testing.assert_allclose(out["F_L"][:, 1] / geom.mass, a_ry, atol=1e-10 * scale)
    np.testing.assert_allclose(out["alpha"], alpha, atol=1e-9 * np.max(np.abs(alpha)))
    np.testing.assert_allclose(out["r_L"], r, atol=1e-14)


@pytest.mark.parametrize("seed", SEEDS)
def test_roll_force_cone_forms_agree_along_dynamics(seed):
    """A_r^T a_roll <= 0 (paper, in W) and |F_t| <= mu F_n on roll_dynamics' own force."""
    rng = np.random.default_rng(90 + seed)
    obj = RigidObject("sq", [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]],
                      0.4, 0.041)
    surf = Surface("top", [-0.6, 0.05], [0.6, 0.05])
    geom = RollGeometry.make(obj, surf, 1, rng.uniform(0.2, 1.0))
    th, dth, ddth, ps, dps = random_states(rng, 300)
    ps = rng.uniform(0, np.pi / 2, 300)
    out = roll_dynamics(geom, th, dth, ddth, ps, dps)
    mu = rng.uniform(0.1, 1.5)
    force_ok = np.all(point_margins(out["F_S"], mu) >= 0, -1)
    agree = near = 0
    for k in range(300):
        c, s = np.cos(th[k]), np.sin(th[k])
        Rt = np.array([[c, -s], [s, c]])
        A = roll_face_normals(obj, Rt @ out["r_L"][k], Rt @ surf.normal, mu)
        a_roll = np.concatenate([Rt @ out["F_L"][k] / obj.mass, [out["alpha"][k]]])
        m = (A / np.linalg.norm(A, axis=0)).T @ a_roll / np.linalg.norm(a_roll)
        if np.min(np.abs(m)) < 1e-9:
            near += 1
            continue
        assert bool(np.all(m <= 0)) == bool(force_ok[k])
        agree += 1
    assert near == 0 and 0 < force_ok.sum() < 300


# ----------------------------------------------------------------------------- pendulum

def _pendulum_run(geom, theta0, psi0, dpsi0, t_end, N):
    u = np.tile([theta0, 0.0, 0.0], (2 * N + 1, 1))
    return integrate_roll(geom, u, t_end / N, (psi0, dpsi0))


def _energy(geom, theta0, y):
    psi, dpsi = y[:, 0], y[:, 1]
    cm_L = geom.cm_L(psi)
    y_cm = np.sin(theta0) * cm_L[:, 0] + np.cos(theta0) * cm_L[:, 1]
    return geom.mass * (GRAVITY * y_cm + 0.5 * (geom.rho ** 2 + geom.r2) * dpsi ** 2)


PENDULA = [  # (theta0, psi0, dpsi0, seed)
    (0.0, 0.3, 0.0, 1), (0.7, -1.0, 2.0, 2), (-2.0, 2.5, -4.0, 3), (np.pi / 2, 0.0, 8.0, 4)]


@pytest.mark.parametrize("theta0,psi0,dpsi0,seed", PENDULA)
def test_arm_at_rest_compound_pendulum_conserves_energy(theta0, psi0, dpsi0, seed):
    rng = np.random.default_rng(seed)
    geom = random_geometry(rng)
    r = np.sqrt(geom.r2)
    w0 = np.sqrt(GRAVITY * r / (geom.rho ** 2 + geom.r2))  # small-swing frequency
    t_end = 3 * 2 * np.pi / w0
    E_scale = geom.mass * (GRAVITY * r + 0.5 * (geom.rho ** 2 + geom.r2) * dpsi0 ** 2)
    drifts = []
    for N in (400, 800, 1600):  # 3 small-swing periods
        y = _pendulum_run(geom, theta0, psi0, dpsi0, t_end, N)
        E = _energy(geom, theta0, y)
        drifts.append(np.max(np.abs(E - E[0])) / E_scale)
    assert drifts[-1] < 1e-8, drifts
    # RK4 is fourth order; on an oscillator its energy (amplitude) error per step is even
    # O(h^6), so over a fixed time the drift falls like h^4 .. h^5 as h halves: 16 .. 32
    for coarse, fine in zip(drifts, drifts[1:]):
        assert 14 < coarse / fine < 36, drifts


@pytest.mark.parametrize("theta0,psi0,dpsi0,seed", [PENDULA[0], PENDULA[2], PENDULA[3]])
def test_arm_at_rest_state_converges_fourth_order(lagrangian_model, theta0, psi0, dpsi0, seed):
    """The RK4 state against a tight DOP853 solution of the sympy-derived ODE."""
    rng = np.random.default_rng(seed)
    geom = random_geometry(rng)
    t_end = 1.0
    f = lagrangian_model["ddpsi"]

    def rhs(_, y):
        return [y[1], f(*sympy_args(geom, theta0, 0.0, 0.0, y[0], y[1]))]

    ref = solve_ivp(rhs, (0, t_end), [psi0, dpsi0], method="DOP853", rtol=1e-13,
                    atol=1e-13, dense_output=True)
    errs = []
    for N in (200, 400, 800):
        y = _pendulum_run(geom, theta0, psi0, dpsi0, t_end, N)
        t = np.linspace(0, t_end, N + 1)
        errs.append(np.max(np.abs(y - ref.sol(t).T)))
    assert errs[-1] < 1e-7
    for coarse, fine in zip(errs, errs[1:]):  # global error O(h^4): ratio 16
        assert 14 < coarse / fine < 18, errs


def test_roll_without_gravity_moment_stays_at_rest():
    """CM straight above the pin on a level arm: an equilibrium (dpsi stays 0)."""
    obj = RigidObject("sq", [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]],
                      0.4, 0.041)
    geom = RollGeometry.make(obj, Surface("top", [-0.6, 0.05], [0.6, 0.05]), 0, 0.3)
    psi_up = np.pi / 4  # vertex 0 at (-0.05, -0.05): the diagonal vertical at psi = 45 deg
    out = roll_dynamics(geom, 0.0, 0.0, 0.0, psi_up, 0.0)
    assert abs(out["ddpsi"]) < 1e-12
    np.testing.assert_allclose(out["F_S"], [0.0, obj.mass * GRAVITY], atol=1e-12)


# ----------------------------------------------------------------------------- sensitivities

def _roll_setup(seed):
    """Geometry and a design vector z = (knots c_0..c_6, t_g1, t_roll, t_g2, psi0, dpsi0)
    whose half-step times keep clear of the spline's segment joints."""
    rng = np.random.default_rng(seed)
    spline = UniformCubicBSpline(7)
    N = 24
    while True:
        geom = random_geometry(rng)
        c = rng.normal(0, 0.8, 7)
        t_g1, t_roll, t_g2 = rng.uniform(0.1, 0.4), rng.uniform(0.2, 0.5), rng.uniform(0.1, 0.3)
        z = np.concatenate([c, [t_g1, t_roll, t_g2, rng.uniform(-1, 1), rng.normal(0, 2)]])
        T = t_g1 + t_roll + t_g2
        tau = t_g1 + np.arange(2 * N + 1) * t_roll / (2 * N)
        u = tau * spline.n_segments / T
        if np.min(np.abs(u - np.round(u))) > 1e-3:
            return geom, spline, N, z


def _roll_of_z(geom, spline, N, z, with_sens=False):
    c, (t_g1, t_roll, t_g2, psi0, dpsi0) = z[:7], z[7:]
    T = t_g1 + t_roll + t_g2
    h = t_roll / N
    j = np.arange(2 * N + 1)
    tau = t_g1 + j * h / 2
    if not with_sens:
        u = spline.evaluate(c, T, tau, (0, 1, 2)).T
        return integrate_roll(geom, u, h, (psi0, dpsi0))
    B = spline.bases(tau, T, (0, 1, 2, 3))
    vals = np.stack([Bk @ c for Bk in B])  # (4, n): theta .. theta'''
    u = vals[:3].T
    nz = len(z)
    du = np.zeros((len(tau), 3, nz))
    du[:, :, :7] = np.stack(B[:3], 1)  # d u / d knots: the basis matrices
    dT = spline.duration_derivative(vals, tau, T)  # (3, n): d u / dT at fixed time
    udot = vals[1:4]  # (3, n): d u / d tau
    dtau = {7: np.ones_like(tau), 8: j / (2 * N), 9: np.zeros_like(tau)}
    for k in (7, 8, 9):  # every duration moves T; t_g1 and t_roll also move the times
        du[:, :, k] = (udot * dtau[k] + dT).T
    dh = np.zeros(nz)
    dh[8] = 1.0 / N
    dy0 = np.zeros((2, nz))
    dy0[0, 10] = dy0[1, 11] = 1.0
    return integrate_roll(geom, u, h, (psi0, dpsi0), du, dh, dy0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_forward_sensitivities_vs_central_differences(seed):
    geom, spline, N, z = _roll_setup(seed)
    y, dy = _roll_of_z(geom, spline, N, z, with_sens=True)
    np.testing.assert_array_equal(y, _roll_of_z(geom, spline, N, z))  # same numbers
    assert dy.shape == (N + 1, 2, len(z))
    fd = np.empty_like(dy)
    for i in range(len(z)):
        eps = 1e-6 * max(1.0, abs(z[i])) if i < 7 or i > 9 else 1e-6 * z[i]
        zp, zm = z.copy(), z.copy()
        zp[i] += eps
        zm[i] -= eps
        fd[:, :, i] = (_roll_of_z(geom, spline, N, zp)
                       - _roll_of_z(geom, spline, N, zm)) / (2 * eps)
    scale = np.max(np.abs(fd), axis=2, keepdims=True)  # per step and state component
    bad = np.abs(dy - fd) > 1e-7 * np.maximum(np.abs(fd), scale)
    assert not bad.any(), np.argwhere(bad)[:5]
    # the initial row is the seed, and the duration columns are not trivially zero
    np.testing.assert_array_equal(dy[0, :, 10:], np.eye(2))
    assert np.all(np.abs(dy[-1, :, 7:10]) > 0)


# ----------------------------------------------------------------------------- compiled

def _bits_equal(a, b):
    """Same shape, dtype and bytes: equal to the last bit (signed zeros and NaNs included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _random_run(rng, N, n):
    """Random geometry, arm samples (2N + 1, 3), step, start and seeds of the sensitivities
    (du_half (2N + 1, 3, n), dh (n,), dy0 (2, n)); the arm samples span many turns."""
    geom = random_geometry(rng)
    u = np.stack([rng.uniform(-4, 4) + np.cumsum(rng.normal(0, 0.05, 2 * N + 1)),
                  rng.normal(0, 5, 2 * N + 1), rng.normal(0, 40, 2 * N + 1)], -1)
    h = 10 ** rng.uniform(-3.5, -1.5)
    y0 = (rng.uniform(-np.pi, np.pi), rng.normal(0, 3))
    return (geom, u, h, y0, rng.normal(size=(2 * N + 1, 3, n)), rng.normal(size=n),
            rng.normal(size=(2, n)))


def _blas_rounds_2x2_product_as_fma():
    """Whether numpy's dot of a 2x2 and a 2xn matrix (the reference's step map, handed to
    BLAS) rounds each entry as fma(P[i, 1], S[1], P[i, 0] S[0]), as OpenBLAS's gemm kernels
    with FMA do (exact reference values from fractions)."""
    from fractions import Fraction
    rng = np.random.default_rng(7)
    P, S = rng.normal(size=(2, 2)), rng.normal(size=(2, 64))
    got = P.dot(S)
    fma = [[float(Fraction(P[i, 1]) * Fraction(S[1, q]) + Fraction(P[i, 0] * S[0, q]))
            for q in range(S.shape[1])] for i in range(2)]
    plain = P[:, :1] * S[:1] + P[:, 1:] * S[1:]
    assert not _bits_equal(np.array(fma), plain)  # the probe tells the two apart
    return _bits_equal(got, np.array(fma))


BLAS_FMA = _blas_rounds_2x2_product_as_fma()


def test_compiled_sin_cos_are_libm_s():
    """LLVM turns the kernels' sin and cos of one angle into one libm sincos call: it must
    give the bits of math.sin and math.cos (vectorised sin/cos, e.g. numba with Intel SVML,
    would not)."""
    import numba

    @numba.njit
    def sin_cos(x):
        s, c = np.empty_like(x), np.empty_like(x)
        for i in range(x.size):
            s[i], c[i] = math.sin(x[i]), math.cos(x[i])
        return s, c
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-1, 1, 20000) * 10.0 ** rng.integers(-8, 20, 20000),
                        [0.0, -0.0, np.pi, -np.pi / 2, 1e300, 5e-324]])
    s, c = sin_cos(x)
    assert not numba.config.USING_SVML
    assert _bits_equal(s, [math.sin(v) for v in x])
    assert _bits_equal(c, [math.cos(v) for v in x])


@pytest.mark.parametrize("seed", range(8))
def test_compiled_states_are_the_reference_s(seed):
    """RollRK4 (numba) and _RollRK4Reference (Python): the same states to the last bit, for
    random geometries and arm motions, u_half in C and in Fortran order."""
    rng = np.random.default_rng(300 + seed)
    for N in (1, 2, 17, 116, 233):
        geom, u, h, y0 = _random_run(rng, N, 1)[:4]
        ref = _RollRK4Reference(geom, u, h, y0).y
        assert _bits_equal(RollRK4(geom, u, h, y0).y, ref)
        assert _bits_equal(RollRK4(geom, np.asfortranarray(u), h, y0).y, ref)
        assert _bits_equal(integrate_roll(geom, u, h, y0), ref)


@pytest.mark.skipif(not BLAS_FMA, reason="this BLAS does not round the reference's 2x2 step "
                    "product as fma(P[i, 1], S[1], P[i, 0] S[0]): the reference's "
                    "sensitivities then differ in their last bits (see the next test)")
@pytest.mark.parametrize("seed", range(8))
def test_compiled_sensitivities_are_the_reference_s(seed):
    """The same sensitivities to the last bit, for n >= 2 design variables (with n = 1
    numpy's einsum sums G du in another order), du_half contiguous or a moveaxis view (as
    the planner passes it)."""
    rng = np.random.default_rng(400 + seed)
    for N, n in ((1, 2), (3, 5), (40, 13), (116, 12), (233, 27)):
        geom, u, h, y0, du, dh, dy0 = _random_run(rng, N, n)
        ref = _RollRK4Reference(geom, u, h, y0).sensitivities(du, dh, dy0)
        run = RollRK4(geom, u, h, y0)
        assert _bits_equal(run.sensitivities(du, dh, dy0), ref)
        du_view = np.moveaxis(np.ascontiguousarray(np.moveaxis(du, 1, 0)), 0, 1)
        assert _bits_equal(run.sensitivities(du_view, dh, dy0), ref)
        # what integrate_roll returns is the same pair
        y, dy = integrate_roll(geom, u, h, y0, du, dh, dy0)
        assert _bits_equal(y, run.y) and _bits_equal(dy, ref)


@pytest.mark.parametrize("seed", range(4))
def test_compiled_sensitivities_agree_with_the_reference_anyway(seed):
    """Whatever the BLAS, and for n = 1: the reference and the kernels differ by rounding
    at most (with n = 1 here by up to 2e-12 of a step's largest entry, after 116 steps)."""
    rng = np.random.default_rng(500 + seed)
    for N, n in ((116, 1), (116, 13)):
        geom, u, h, y0, du, dh, dy0 = _random_run(rng, N, n)
        ref = _RollRK4Reference(geom, u, h, y0).sensitivities(du, dh, dy0)
        got = RollRK4(geom, u, h, y0).sensitivities(du, dh, dy0)
        scale = np.max(np.abs(ref), axis=2, keepdims=True)
        assert np.all(np.abs(got - ref) <= 1e-10 * np.maximum(np.abs(ref), scale))


ROLL_TASKS = sorted(k for k, t in _LIB.tasks.items() if "r" in t.phases)


@pytest.mark.skipif(not BLAS_FMA, reason="see test_compiled_sensitivities_are_the_reference_s")
@pytest.mark.parametrize("task", ROLL_TASKS)
def test_compiled_roll_is_the_reference_s_in_the_planner_problems(task, monkeypatch):
    """Every roll integration of a shipped task's NLP, at its first initial guess and at a
    perturbation of it, values and sensitivities: the kernels' numbers are the
    reference's."""
    from dynmanip_core import roll
    from dynmanip_core.planner import initial_guesses
    from dynmanip_core.problem import ManipulationProblem

    checked = []

    class Checked(RollRK4):
        def __init__(self, geom, u_half, h, y0):
            super().__init__(geom, u_half, h, y0)
            self.ref = _RollRK4Reference(geom, u_half, h, y0)
            assert _bits_equal(self.y, self.ref.y)
            checked.append("y")

        def sensitivities(self, du_half, dh, dy0):
            dy = super().sensitivities(du_half, dh, dy0)
            assert _bits_equal(dy, self.ref.sensitivities(du_half, dh, dy0))
            checked.append("dy")
            return dy
    monkeypatch.setattr(roll, "RollRK4", Checked)
    t = _LIB.tasks[task]
    problem = ManipulationProblem(_LIB.arm, _LIB.objects[t.object], t).add_defaults()
    lo, hi = np.array(problem.bounds(), dtype=float).T
    z0 = np.clip(initial_guesses(problem, n_random=0)[0][1], lo, hi)
    rng = np.random.default_rng(11)
    for z in (z0, np.clip(z0 + 0.02 * rng.standard_normal(problem.n), lo, hi)):
        problem.iterate(z, jac=True)
    assert checked.count("y") == 2 and checked.count("dy") == 2


def test_warm_up_loads_every_kernel_layout_the_planner_uses():
    """After planner.warm_up a roll task's NLP (values, Jacobians), its re-check and its
    plan record need no new compiled specialisation: warm_up covers their array layouts."""
    from dynmanip_core import _bspline_numba, _roll_numba
    from dynmanip_core.config import load_library
    from dynmanip_core.planner import build_plan, initial_guesses, warm_up
    from dynmanip_core.problem import ManipulationProblem
    from dynmanip_core.recheck import recheck
    warm_up()
    kernels = (_roll_numba.rk4_states, _roll_numba.rk4_sensitivities, _bspline_numba.bases,
               _bspline_numba.arm_derivatives)
    before = [len(k.signatures) for k in kernels]
    assert all(before)
    lib = load_library()
    task = lib.tasks["rolling_throw"]
    problem = ManipulationProblem(lib.arm, lib.objects[task.object], task).add_defaults()
    z = initial_guesses(problem, n_random=0)[0][1]
    problem.constraint_values(z, "ineq")
    chk = recheck(problem, z)
    build_plan(problem, z, {}, chk)
    assert [len(k.signatures) for k in kernels] == before


# A design vector of the rolling throw that SLSQP returned as a solution (its start 1 at
# ae5c4ac): the cube pivots near its balance for half a second and leaves at 12.7 rad/s, so
# integration errors grow ~e^(12 t); on the solver's uniform grid its release angle is
# 3.6 mrad off, and the re-check's uniform grid of the time was itself 1.8 mrad off.
ROLLING_THROW_Z = [0.005241370266314838, -0.0026206851331574237, 0.005241370266314838,
                   -0.7864679049988974, -0.6520680097788498, -0.9224595663712201,
                   -0.6171302935041405, 0.13530162997118836, 1.059699489439703,
                   0.4623961750066624, 0.5039443942580965, 0.2962371233479648,
                   1.172375040050004]


def _rolling_throw_arm():
    """The rolling throw's roll geometry and the arm motion of ROLLING_THROW_Z."""
    from dynmanip_core.problem import ManipulationProblem
    lib = load_library()
    task = lib.tasks["rolling_throw"]
    problem = ManipulationProblem(lib.arm, lib.objects[task.object], task).add_defaults()
    knots, dur, _ = problem.unpack(np.array(ROLLING_THROW_Z))
    T = float(sum(dur[k] for k in problem.contact_phases))
    spline = UniformCubicBSpline(task.knots)
    r = problem.roll
    geom = RollGeometry.make(problem.obj, problem.surface, r["vertex"], r["s"])
    M = spline.n_segments
    return geom, (lambda t: spline.evaluate(knots, T, t)), float(dur["g1"]), \
        float(dur["roll"]), [j * T / M for j in range(1, M)], (r["psi0"], 0.0)


def test_recheck_roll_grid_converges_at_fourth_order_to_an_adaptive_integration():
    # the re-check's roll (RK4 split at the spline's knot times) against scipy's DOP853 at
    # rtol 1e-12 on the same ODE (roll_dynamics, the arm from the spline): fourth order as
    # the steps halve, where the uniform grid, whose steps straddle the knots' jerk jumps,
    # is off by orders of magnitude more
    from dynmanip_core.recheck import _roll_on_knot_grid
    geom, arm_state, start, d, knot_times, y0 = _rolling_throw_arm()
    assert any(start < tk < start + d for tk in knot_times)  # knots inside the roll

    def rhs(t, y):
        th, dth, ddth = arm_state(np.array([t]))[:, 0]
        return [y[1], float(roll_dynamics(geom, th, dth, ddth, y[0], y[1])["ddpsi"])]
    cuts = sorted({start, start + d} | {tk for tk in knot_times if start < tk < start + d})
    y = np.array(y0, dtype=float)
    for a, b in zip(cuts[:-1], cuts[1:]):  # the adaptive integrator, also across each kink
        y = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    errors = []
    for N in (116, 232, 464):
        t, ys = _roll_on_knot_grid(geom, arm_state, start, d, knot_times, N, y0)
        assert t[0] == start and t[-1] == pytest.approx(start + d, abs=1e-15)
        assert np.all(np.diff(t) > 0)
        errors.append(np.max(np.abs(ys[-1] - y)))
    assert errors[-1] < 1e-7
    assert errors[0] / errors[1] > 12 and errors[1] / errors[2] > 12  # 2^4 = 16
    th_h = start + np.linspace(0.0, d, 2 * 464 + 1)
    uniform = integrate_roll(geom, np.stack(arm_state(th_h), -1), d / 464, y0)[-1]
    assert np.max(np.abs(uniform - y)) > 100 * errors[-1]


def test_recheck_roll_grid_keeps_the_uniform_nodes():
    # every uniform node (which hold the solver's roll samples) is a node of the split grid,
    # and the knot times inside the roll are added
    from dynmanip_core.recheck import _roll_on_knot_grid
    geom, arm_state, start, d, knot_times, y0 = _rolling_throw_arm()
    N = 58
    t, _ = _roll_on_knot_grid(geom, arm_state, start, d, knot_times, N, y0)
    uniform = start + d * np.arange(N + 1) / N
    inside = [tk for tk in knot_times if start < tk < start + d]
    assert len(t) == N + 1 + len(inside)
    assert np.min(np.abs(t[:, None] - uniform[None]), axis=0).max() < 1e-12
    assert np.min(np.abs(t[:, None] - np.array(inside)[None]), axis=0).max() < 1e-12
