"""Compiled (numba) SLSQP: Kraft's sequential least-squares QP iteration, as scipy >= 1.16
writes it in C (scipy/optimize/src/slsqp.c and nnls.c; BSD-3-Clause, Copyright (c)
2001-2002 Enthought, Inc. and 2003-2024 SciPy Developers; the Fortran original by Dieter
Kraft, DFVLR), with the LAPACK and BLAS routines it calls written out as loops.

Why: scipy's routine solves each QP subproblem as a least-distance problem by
Lawson-Hanson NNLS over one column per inequality row, and applies each Householder
reflection to each column with its own LAPACK ``dlarf`` call (a BLAS ``dgemv`` and ``dger``
per column). With the planner's 600 to 800 rows and 12 to 15 variables, those calls'
overhead is most of a subproblem's 1 to 5 ms; written as loops, the routine takes 2.6 to
4.5x less time on the shipped tasks, 5.0x on the throw at 50 samples a phase
(bench/RESULTS.md, "SLSQP backends").

The algorithm is scipy's step for step: the same reverse-communication modes, L1 merit
line search, BFGS update of the LDL' factors (Fletcher and Powell's composite-t method),
augmented problem for an inconsistent linearisation, LSQ -> LSEI -> LSI -> LDP -> NNLS
reduction, NNLS's column choice, rank tests and iteration limit. The LAPACK routines
(dgeqr2, dorm2r, dgerq2, dormr2, dlarfg, dlarfgp, dlartgp, dtrsm, dtrsv, dtpsv, dtpmv) are
their reference algorithms. Only the rounding differs: sums run in another order than the
BLAS kernels' (test_slsqp.py compares the two routines' answers and iterates). One guard is
added: NNLS's inner loop ends when its passive set empties, where scipy's C would index
before its array.

The state that scipy keeps in a struct is two arrays here: ``fs`` (floats, ``F_NAMES``)
and ``ist`` (integers, ``I_NAMES``). Every bound must be finite or NaN (no bound), as in
scipy. No ``fastmath``. Imported lazily and cached in ``__pycache__`` (``cache=True``).
"""
from __future__ import annotations

import math

import numba
import numpy as np

F_NAMES = ("acc", "alpha", "f0", "gs", "h1", "h2", "h3", "h4", "t", "t0", "tol")
I_NAMES = ("exact", "inconsistent", "reset", "iter", "itermax", "line", "m", "meq", "mode",
           "n")
(ACC, ALPHA, F0, GS, H1, H2, H3, H4, T, T0, TOL) = range(len(F_NAMES))
(EXACT, INCONSISTENT, RESET, ITER, ITERMAX, LINE, M, MEQ, MODE, N) = range(len(I_NAMES))

EPSMACH = 2.220446049250313e-16
SAFMIN = np.finfo(float).tiny / (np.finfo(float).eps / 2)  # dlamch('S') / dlamch('E')


@numba.njit(cache=True)
def _fmax(a, b):
    """C's fmax: the larger of a and b, the other where one is NaN (Python's max keeps a
    NaN first argument)."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b


# ------------------------------------------------------------------ LAPACK as loops
@numba.njit(cache=True)
def _nrm2(x):
    """The 2-norm, scaled as BLAS dnrm2 is against overflow."""
    scale = 0.0
    for v in x:
        a = abs(v)
        if a > scale:
            scale = a
    if scale == 0.0:
        return 0.0
    s = 0.0
    for v in x:
        r = v / scale
        s += r * r
    return scale * math.sqrt(s)


@numba.njit(cache=True)
def _guarded_beta(x, alpha, xnorm, sign):
    """A reflector's beta = sign |(alpha, x)| with the sign of alpha, and LAPACK's guard for
    a tiny one: x and alpha scaled by 1 / SAFMIN until beta is not tiny (at most 20 times).
    Returns (alpha, beta, xnorm) as scaled, and the number of scalings."""
    beta = sign * math.copysign(math.hypot(alpha, xnorm), alpha)
    knt = 0
    if abs(beta) < SAFMIN:
        big = 1.0 / SAFMIN
        while abs(beta) < SAFMIN and knt < 20:
            knt += 1
            x *= big
            beta *= big
            alpha *= big
        xnorm = _nrm2(x)
        beta = sign * math.copysign(math.hypot(alpha, xnorm), alpha)
    return alpha, beta, xnorm, knt


@numba.njit(cache=True)
def _larfg(v):
    """dlarfg: a reflector H = I - tau u u' with H v = (beta, 0, ..., 0), u[0] = 1.  v is
    overwritten by (beta, u[1:]); returns tau."""
    n = v.size
    if n <= 1:
        return 0.0
    x = v[1:]
    xnorm = _nrm2(x)
    if xnorm == 0.0:
        return 0.0
    alpha, beta, xnorm, knt = _guarded_beta(x, v[0], xnorm, -1.0)
    tau = (beta - alpha) / beta
    x *= 1.0 / (alpha - beta)
    for _ in range(knt):
        beta *= SAFMIN
    v[0] = beta
    return tau


@numba.njit(cache=True)
def _larfgp(v):
    """dlarfgp: as :func:`_larfg` with beta >= 0."""
    n = v.size
    if n <= 0:
        return 0.0
    x = v[1:]
    xnorm = _nrm2(x)
    alpha = v[0]
    if xnorm == 0.0:
        if alpha >= 0.0:
            return 0.0
        x[:] = 0.0
        v[0] = -alpha
        return 2.0
    alpha, beta, xnorm, knt = _guarded_beta(x, alpha, xnorm, 1.0)
    savealpha = alpha
    alpha = alpha + beta
    if beta < 0.0:
        beta = -beta
        tau = -alpha / beta
    else:
        alpha = xnorm * (xnorm / alpha)
        tau = alpha / beta
        alpha = -alpha
    if abs(tau) <= SAFMIN:
        if savealpha >= 0.0:
            tau = 0.0
        else:
            tau = 2.0
            x[:] = 0.0
            beta = -savealpha
    else:
        x *= 1.0 / alpha
    for _ in range(knt):
        beta *= SAFMIN
    v[0] = beta
    return tau


@numba.njit(cache=True)
def _reflect_rows(u, tau, A, r0, c0, c1):
    """A[r0:r0+len(u), c0:c1] = (I - tau u u') A[...] (dlarf, side L)."""
    if tau == 0.0:
        return
    k = u.size
    for j in range(c0, c1):
        w = 0.0
        for i in range(k):
            w += u[i] * A[r0 + i, j]
        if w != 0.0:
            w *= tau
            for i in range(k):
                A[r0 + i, j] -= u[i] * w


@numba.njit(cache=True)
def _reflect_cols(u, tau, A, r1, c0):
    """A[0:r1, c0:c0+len(u)] = A[...] (I - tau u u') (dlarf, side R)."""
    if tau == 0.0:
        return
    k = u.size
    for i in range(r1):
        w = 0.0
        for j in range(k):
            w += A[i, c0 + j] * u[j]
        if w != 0.0:
            w *= tau
            for j in range(k):
                A[i, c0 + j] -= w * u[j]


@numba.njit(cache=True)
def _geqr2(A):
    """dgeqr2: A (m x n) = Q R in place, R on and above the diagonal, the reflectors below;
    returns their tau."""
    m, n = A.shape
    k = min(m, n)
    tau = np.zeros(k)
    u = np.empty(m)
    for i in range(k):
        col = A[i:, i].copy()
        tau[i] = _larfg(col)
        A[i:, i] = col
        if i < n - 1:
            u[0] = 1.0
            u[1:m - i] = col[1:]
            _reflect_rows(u[:m - i], tau[i], A, i, i + 1, n)
    return tau


@numba.njit(cache=True)
def _orm2r_t(A, tau, b):
    """dorm2r (side L, transposed): b = Q' b for the Q of :func:`_geqr2`."""
    m = A.shape[0]
    u = np.empty(m)
    bb = b.reshape(m, 1)
    for i in range(tau.size):
        u[0] = 1.0
        u[1:m - i] = A[i + 1:, i]
        _reflect_rows(u[:m - i], tau[i], bb, i, 0, 1)


@numba.njit(cache=True)
def _gerq2(E):
    """dgerq2: E (me x n, me <= n) = R Q in place, R in the last me columns, the
    reflectors' vectors in the rows to its left; returns their tau."""
    me, n = E.shape
    k = min(me, n)
    tau = np.zeros(k)
    u = np.empty(n)
    for i in range(k - 1, -1, -1):
        row, col = me - k + i, n - k + i
        v = np.empty(col + 1)
        v[0] = E[row, col]
        v[1:] = E[row, :col]
        tau[i] = _larfg(v)
        E[row, col] = v[0]
        E[row, :col] = v[1:]
        u[:col] = E[row, :col]
        u[col] = 1.0
        _reflect_cols(u[:col + 1], tau[i], E, row, 0)
    return tau


@numba.njit(cache=True)
def _ormr2_right_t(E, tau, C):
    """dormr2 (side R, transposed): C = C Q' for the Q of :func:`_gerq2`."""
    k = tau.size
    n = E.shape[1]
    u = np.empty(n)
    for i in range(k - 1, -1, -1):
        ni = n - k + i + 1
        u[:ni - 1] = E[i, :ni - 1]
        u[ni - 1] = 1.0
        _reflect_cols(u[:ni], tau[i], C, C.shape[0], 0)


@numba.njit(cache=True)
def _ormr2_left_t(E, tau, x):
    """dormr2 (side L, transposed): x = Q' x for the Q of :func:`_gerq2`."""
    k = tau.size
    n = E.shape[1]
    u = np.empty(n)
    xx = x.reshape(x.size, 1)
    for i in range(k):
        mi = n - k + i + 1
        u[:mi - 1] = E[i, :mi - 1]
        u[mi - 1] = 1.0
        _reflect_rows(u[:mi], tau[i], xx, 0, 0, 1)


@numba.njit(cache=True)
def _trsv_upper(R, x):
    """dtrsv U N: x = R^-1 x, R upper triangular."""
    n = x.size
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= R[i, k] * x[k]
        x[i] = s / R[i, i]


@numba.njit(cache=True)
def _trsv_upper_t(R, x):
    """dtrsv U T: x = R'^-1 x, R upper triangular."""
    n = x.size
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= R[k, i] * x[k]
        x[i] = s / R[i, i]


@numba.njit(cache=True)
def _packed(n, i, j):
    """Index of element (i, j), i >= j, of a lower triangle packed by columns."""
    return j * n - (j * (j - 1)) // 2 + (i - j)


@numba.njit(cache=True)
def _tpsv_lower_unit(L, x):
    """dtpsv L N U: x = L^-1 x, L unit lower triangular, packed."""
    n = x.size
    for j in range(n):
        xj = x[j]
        if xj != 0.0:
            base = _packed(n, j, j)
            for i in range(j + 1, n):
                x[i] -= xj * L[base + i - j]


@numba.njit(cache=True)
def _tpmv_lower_unit_t(L, x):
    """dtpmv L T U: x = L' x, L unit lower triangular, packed."""
    n = x.size
    for i in range(n):
        s = x[i]
        base = _packed(n, i, i)
        for k in range(i + 1, n):
            s += L[base + k - i] * x[k]
        x[i] = s


@numba.njit(cache=True)
def _tpmv_lower_unit(L, x):
    """dtpmv L N U: x = L x, L unit lower triangular, packed."""
    n = x.size
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i):
            s += L[_packed(n, i, k)] * x[k]
        x[i] = s


# ------------------------------------------------------------------ NNLS, LDP, LSI, LSEI
@numba.njit(cache=True)
def nnls(At, b, maxiter):
    """Lawson and Hanson's NNLS, min |A x - b| subject to x >= 0, for A (m x n) given as
    its transpose ``At`` (n x m: a column per row, each contiguous); At and b are
    overwritten.  Returns (x, residual norm, info): info 1 solved, 3 iteration limit."""
    n, m = At.shape
    x = np.zeros(n)
    w = np.zeros(n)
    zz = np.zeros(m)
    idx = np.arange(n)
    info = 1
    indz = 0
    iteration = 0
    izmax = 0
    jj = 0
    tau = 0.0
    tauvtb = 0.0
    pivot = 1.0
    done = False
    while indz < min(m, n) and not done:
        # the dual vector over set Z
        for i in range(indz, n):
            j = idx[i]
            s = 0.0
            for r in range(indz, m):
                s += At[j, r] * b[r]
            w[j] = s
        # the next independent column with the largest dual
        iz = 0
        j = 0
        while True:
            wmax = 0.0
            for k in range(indz, n):
                jk = idx[k]
                if w[jk] > wmax:
                    wmax = w[jk]
                    izmax = k
            if wmax <= 0.0:
                done = True
                break
            iz = izmax
            j = idx[iz]
            unorm = _nrm2(At[j, :indz]) if indz > 0 else 0.0
            spacing = np.nextafter(unorm, 2.0 * unorm) - unorm if unorm > 0.0 else 0.0
            if _nrm2(At[j, indz:]) > 100.0 * spacing:
                zz[indz:] = At[j, indz:]
                tau = _larfgp(zz[indz:])
                pivot = zz[indz]
                zz[indz] = 1.0
                s = 0.0
                for r in range(indz + 1, m):
                    s += zz[r] * b[r]
                tauvtb = tau * (b[indz] + s)
                ztest = (b[indz] - tauvtb) / pivot
                if ztest > 0.0:
                    break
            w[j] = 0.0
        if done:
            break
        # move column j from Z to P: store its reflector, apply it to b and set Z
        At[j, indz:] = zz[indz:]
        b[indz] -= tauvtb
        for r in range(indz + 1, m):
            b[r] -= tauvtb * zz[r]
        idx[iz] = idx[indz]
        idx[indz] = j
        indz += 1
        if indz < n:
            u = At[j, indz - 1:]
            for k in range(indz, n):
                _reflect_row(u, tau, At, idx[k], indz - 1)
        At[j, indz - 1] = pivot
        At[j, indz:] = 0.0
        w[j] = 0.0
        _solve_p(At, b, idx, indz, zz)
        # inner loop: step towards zz, dropping coefficients that turn nonpositive
        while True:
            iteration += 1
            if iteration >= maxiter:
                info = 3
                done = True
                break
            alpha = 2.0
            for ip in range(indz):
                k = idx[ip]
                if zz[ip] <= 0.0:
                    t = -x[k] / (zz[ip] - x[k])
                    if alpha > t:
                        alpha = t
                        jj = ip
            if alpha == 2.0:
                break
            for ip in range(indz):
                k = idx[ip]
                x[k] = x[k] + alpha * (zz[ip] - x[k])
            i = idx[jj]
            while True:
                x[i] = 0.0
                if jj != indz - 1:
                    jj += 1
                    for jr in range(jj, indz):
                        ii = idx[jr]
                        idx[jr - 1] = ii
                        cc, ss, rr = _lartgp(At[ii, jr - 1], At[ii, jr])
                        At[ii, jr - 1] = rr
                        At[ii, jr] = 0.0
                        for k in range(n):
                            if k != ii:
                                tmp = At[k, jr - 1]
                                At[k, jr - 1] = cc * tmp + ss * At[k, jr]
                                At[k, jr] = -ss * tmp + cc * At[k, jr]
                        tmp = b[jr - 1]
                        b[jr - 1] = cc * tmp + ss * b[jr]
                        b[jr] = -ss * tmp + cc * b[jr]
                indz -= 1
                idx[indz] = i
                # the rest of P should be feasible; drop any that round-off left nonpositive
                all_positive = True
                for jj2 in range(indz):
                    i = idx[jj2]
                    if x[i] <= 0.0:
                        jj = jj2
                        all_positive = False
                        break
                if all_positive:
                    break
            zz[:] = b
            _solve_p(At, b, idx, indz, zz)
        if done:
            break
        for k in range(indz):
            x[idx[k]] = zz[k]
    if indz < m:
        rnorm = _nrm2(b[indz:])
    else:
        rnorm = 0.0
    return x, rnorm, info


@numba.njit(cache=True)
def _reflect_row(u, tau, At, col, r0):
    """Column ``col`` of A (row ``col`` of At), entries r0..: (I - tau u u') a."""
    if tau == 0.0:
        return
    k = u.size
    w = 0.0
    for i in range(k):
        w += u[i] * At[col, r0 + i]
    if w != 0.0:
        w *= tau
        for i in range(k):
            At[col, r0 + i] -= u[i] * w


@numba.njit(cache=True)
def _solve_p(At, b, idx, indz, zz):
    """zz[:indz] = the triangular solve over set P (NNLS's back substitution)."""
    zz[:indz] = b[:indz]
    jj = 0
    for k in range(indz):
        ip = indz - 1 - k
        if k != 0:
            for i in range(ip + 1):
                zz[i] = zz[i] - At[jj, i] * zz[ip + 1]
        jj = idx[ip]
        zz[ip] = zz[ip] / At[jj, ip]


@numba.njit(cache=True)
def _lartgp(f, g):
    """dlartgp: (c, s, r) with [c s; -s c] [f; g] = [r; 0], r >= 0."""
    if g == 0.0:
        return math.copysign(1.0, f), 0.0, abs(f)
    if f == 0.0:
        return 0.0, math.copysign(1.0, g), abs(g)
    r = math.hypot(f, g)
    c, s = f / r, g / r
    return c, s, r


@numba.njit(cache=True)
def _ldp(G, h):
    """min |x|^2 / 2 subject to G x >= h through NNLS on its dual.  Returns (mode, x,
    multipliers): mode 1 solved, 3 NNLS's iteration limit, 4 incompatible."""
    m, n = G.shape
    x = np.zeros(n)
    mult = np.zeros(m)
    if n <= 0:
        return 2, x, mult
    if m == 0:
        return 1, x, mult
    At = np.empty((m, n + 1))
    At[:, :n] = G
    At[:, n] = h
    b = np.zeros(n + 1)
    b[n] = 1.0
    y, rnorm, info = nnls(At, b, 3 * m)
    if info != 1:
        return info, x, mult
    if rnorm <= 0.0:
        return 4, x, mult
    fac = 1.0 - np.dot(h, y)
    if not ((1.0 + fac) - 1.0 > 0.0):
        return 4, x, mult
    fac = 1.0 / fac
    for i in range(n):
        s = 0.0
        for j in range(m):
            s += G[j, i] * y[j]
        x[i] = fac * s
    for j in range(m):
        mult[j] = fac * y[j]
    return 1, x, mult


@numba.njit(cache=True)
def _lsi(A, b, G, h):
    """min |A x - b| subject to G x >= h (A square or tall, full rank); A, b, G, h are
    overwritten.  Returns (mode, x, multipliers): mode 5 when A is rank deficient."""
    ma, n = A.shape
    x = np.zeros(n)
    k = min(ma, n)
    tau = _geqr2(A)
    _orm2r_t(A, tau, b)
    for i in range(k):
        if not (abs(A[i, i]) >= EPSMACH):
            return 5, x, np.zeros(G.shape[0])
    # G = G R^-1 (dtrsm R U N N)
    mg = G.shape[0]
    for j in range(n):
        for k2 in range(j):
            r = A[k2, j]
            if r != 0.0:
                for i in range(mg):
                    G[i, j] -= G[i, k2] * r
        inv = 1.0 / A[j, j]
        for i in range(mg):
            G[i, j] *= inv
    for i in range(mg):
        s = 0.0
        for j in range(n):
            s += G[i, j] * b[j]
        h[i] -= s
    mode, x, mult = _ldp(G, h)
    if mode != 1:
        return mode, x, mult
    for i in range(n):
        x[i] += b[i]
    _trsv_upper(A[:n, :n], x)
    return 1, x, mult


@numba.njit(cache=True)
def _lsei(A, b, E, f, G, h, x):
    """min |A x - b| subject to E x = f and G x >= h; every array is overwritten.  Writes
    x; returns (mode, inequality multipliers, equality multipliers).  Without inequality
    rows (no constraint rows and no finite bound: mg = 0) the least squares goes through
    :func:`_lsi`'s QR, where scipy uses dgelsy: the same answer for the full-rank A that
    SLSQP's BFGS factor gives, and mode 5 rather than scipy's 7 for a rank-deficient one."""
    ma, n = A.shape
    me = E.shape[0]
    mg = G.shape[0]
    x[:n] = 0.0
    gmults = np.zeros(mg)
    emults = np.zeros(me)
    if me > n:
        return 2, gmults, emults
    nvars = n - me
    tau = _gerq2(E)
    _ormr2_right_t(E, tau, A)
    _ormr2_right_t(E, tau, G)
    for i in range(me):
        if not (abs(E[i, nvars + i]) >= EPSMACH):
            return 6, gmults, emults
    for i in range(me):
        x[nvars + i] = f[i]
    _trsv_upper(E[:, nvars:], x[nvars:n])
    if me < n:
        wb = b.copy()
        for i in range(ma):
            s = 0.0
            for k in range(me):
                s += A[i, nvars + k] * x[nvars + k]
            wb[i] -= s
        for i in range(mg):
            s = 0.0
            for k in range(me):
                s += G[i, nvars + k] * x[nvars + k]
            h[i] -= s
        mode, xs, gm = _lsi(A[:, :nvars].copy(), wb, G[:, :nvars].copy(), h)
        x[:nvars] = xs
        gmults[:] = gm
        if me == 0 or mode != 1:
            return mode, gmults, emults
    # back to the original basis: residuals, equality multipliers, x = Q' x
    for i in range(ma):
        s = 0.0
        for k in range(n):
            s += A[i, k] * x[k]
        b[i] = s - b[i]
    for k in range(me):
        s = 0.0
        for i in range(ma):
            s += A[i, nvars + k] * b[i]
        for i in range(mg):
            s -= G[i, nvars + k] * gmults[i]
        f[k] = s
    _ormr2_left_t(E, tau, x[:n])
    emults[:] = f
    _trsv_upper_t(E[:, nvars:], emults)
    return 1, gmults, emults


@numba.njit(cache=True)
def _lsq(m, meq, n, augment, aug_weight, Lf, gradx, C, d, xl, xu, x, y):
    """The QP subproblem as a least-squares problem (scipy's ``lsq``): min |L'^1/2 s + ...|
    subject to the linearised constraints and the step's bounds; with ``augment``, with
    Kraft's extra variable for an inconsistent linearisation.  Writes x (the step) and y
    (the multipliers); returns the mode."""
    mineq = m - meq
    orign = n
    ld = n
    if augment:
        ld = n + 1
        x[n] = 1.0
        xl[n] = 0.0
        xu[n] = 1.0
    A = np.zeros((ld, ld))
    b = np.zeros(ld)
    cursor = 0
    for j in range(n):
        diag = math.sqrt(Lf[cursor])
        cursor += 1
        A[j, j] = diag
        for i in range(j + 1, n):
            A[j, i] = Lf[cursor] * diag
            cursor += 1
    b[:n] = gradx
    _tpsv_lower_unit(Lf, b[:n])
    cursor = 0
    for i in range(n):
        b[i] /= -math.sqrt(Lf[cursor])
        cursor += n - i
    if augment:
        A[ld - 1, ld - 1] = aug_weight
        n += 1
    E = np.empty((meq, n))
    f = np.empty(meq)
    for i in range(meq):
        for j in range(orign):
            E[i, j] = C[i, j]
        if augment:
            E[i, n - 1] = -d[i]
        f[i] = -d[i]
    nbounds = 0
    for i in range(n):
        if not math.isnan(xl[i]):
            nbounds += 1
        if not math.isnan(xu[i]):
            nbounds += 1
    rows = mineq + nbounds
    G = np.zeros((rows, n))
    h = np.zeros(rows)
    for i in range(mineq):
        h[i] = -d[meq + i]
        for j in range(orign):
            G[i, j] = C[meq + i, j]
        if augment:
            G[i, orign] = _fmax(-d[meq + i], 0.0)
    r = mineq
    for i in range(n):
        if not math.isnan(xl[i]):
            G[r, i] = 1.0
            h[r] = xl[i]
            r += 1
    for i in range(n):
        if not math.isnan(xu[i]):
            G[r, i] = -1.0
            h[r] = -xu[i]
            r += 1
    mode, gm, em = _lsei(A, b, E, f, G, h, x)
    if mode == 1:
        for i in range(meq):
            y[i] = em[i]
        for i in range(mineq):
            y[meq + i] = gm[i]
        for i in range(2 * n):
            y[m + i] = np.nan
    for i in range(n):
        if not math.isnan(xl[i]) and x[i] < xl[i]:
            x[i] = xl[i]
        elif not math.isnan(xu[i]) and x[i] > xu[i]:
            x[i] = xu[i]
    return mode


@numba.njit(cache=True)
def _ldl_update(n, a, z, sigma, w):
    """a's LDL' factors (packed) updated by sigma z z' (Fletcher and Powell's composite-t
    method, Kraft's ``ldl``); z and w are overwritten."""
    ij = 0
    if sigma == 0.0:
        return
    t = 1.0 / sigma
    if sigma <= 0.0:
        for i in range(n):
            w[i] = z[i]
        for i in range(n):
            v = w[i]
            t = t + v * v / a[ij]
            for j in range(i + 1, n):
                ij += 1
                w[j] = w[j] - v * a[ij]
            ij += 1
        if t >= 0.0:
            t = EPSMACH / sigma
        for i in range(n):
            j = n - i - 1
            ij -= i + 1
            u = w[j]
            w[j] = t
            t = t - u * u / a[ij]
    for i in range(n):
        v = z[i]
        delta = v / a[ij]
        tp = w[i] if sigma < 0.0 else t + delta * v
        alpha = tp / t
        a[ij] = alpha * a[ij]
        if i == n - 1:
            return
        beta = delta / tp
        if alpha <= 4.0:
            for j in range(i + 1, n):
                ij += 1
                z[j] = z[j] - v * a[ij]
                a[ij] = a[ij] + beta * z[j]
        else:
            gamma = t / tp
            for j in range(i + 1, n):
                ij += 1
                u = a[ij]
                a[ij] = gamma * u + beta * z[j]
                z[j] = z[j] - v * u
        ij += 1
        t = tp


# ------------------------------------------------------------------ the SQP iteration
_MODE0, _RESET_BFGS, _ITER_START, _LINE_SEARCH, _MODE1, _LABEL255, _MODEM1 = range(7)


@numba.njit(cache=True)
def _lagrangian_gradient(gradx, C, mult, m, out):
    """out[:n] = gradx - C' mult[:m], the Lagrangian's gradient (scipy's dgemv "T")."""
    for i in range(gradx.size):
        acc = gradx[i]
        for j in range(m):
            acc -= C[j, i] * mult[j]
        out[i] = acc


@numba.njit(cache=True)
def _violation(d, meq, m):
    """sum of fmax(-d_j, d_j) over the equalities and fmax(-d_j, 0) over the inequalities."""
    s = 0.0
    for j in range(m):
        s += _fmax(-d[j], d[j] if j < meq else 0.0)
    return s


@numba.njit(cache=True)
def slsqp(fs, ist, funx, gradx, C, d, sol, mult, xl, xu, buffer):
    """One call of the reverse-communication SLSQP iteration (scipy's ``__slsqp_body``):
    enter with ist[MODE] 0 (start), 1 (f and d evaluated at sol) or -1 (gradx and C
    evaluated at sol); leave with ist[MODE] 1 or -1 (evaluate and call again) or the exit
    mode.  ``buffer`` keeps the iteration's arrays between calls (at least
    n (n + 1) / 2 + 4 n + m + 3 entries)."""
    n = ist[N]
    m = ist[M]
    meq = ist[MEQ]
    n1 = n + 1
    n2 = n1 * n // 2
    bfgs = buffer[0:n2]
    x0 = buffer[n2:n2 + n]
    mu = buffer[n2 + n:n2 + n + m]
    s = buffer[n2 + n + m:n2 + n + m + n1]
    u = buffer[n2 + n + m + n1:n2 + n + m + 2 * n1]
    v = buffer[n2 + n + m + 2 * n1:n2 + n + m + 3 * n1]
    badlin = 0
    mode = ist[MODE]
    if mode == -1:
        label = _MODEM1
    elif mode == 1:
        label = _MODE1
    else:
        label = _MODE0
    while True:
        if label == _MODE0:
            ist[EXACT] = 0
            fs[ACC] = abs(fs[ACC])
            fs[TOL] = 10.0 * fs[ACC]
            ist[ITER] = 0
            ist[RESET] = 0
            s[:n] = 0.0
            mu[:] = 0.0
            label = _RESET_BFGS
        elif label == _RESET_BFGS:
            ist[RESET] += 1
            if ist[RESET] > 5:
                label = _LABEL255
                continue
            bfgs[:] = 0.0
            j = 0
            for i in range(n):
                bfgs[j] = 1.0
                j += n - i
            label = _ITER_START
        elif label == _ITER_START:
            ist[MODE] = 9
            if ist[ITER] >= ist[ITERMAX]:
                return
            ist[ITER] += 1
            for i in range(n):
                u[i] = -sol[i] + xl[i]
                v[i] = -sol[i] + xu[i]
            fs[H4] = 1.0
            ist[MODE] = _lsq(m, meq, n, False, 0.0, bfgs, gradx, C, d, u, v, s, mult)
            badlin = 0
            if ist[MODE] == 6 and n == meq:
                ist[MODE] = 4
            if ist[MODE] == 4:
                badlin = 1
                s[:n] = 0.0
                fs[H3] = 0.0
                rho = 100.0
                ist[INCONSISTENT] = 0
                while True:
                    ist[MODE] = _lsq(m, meq, n, True, rho, bfgs, gradx, C, d, u, v, s, mult)
                    fs[H4] = 1.0 - s[n]
                    if ist[MODE] == 4:
                        rho *= 10.0
                        ist[INCONSISTENT] += 1
                        if ist[INCONSISTENT] > 5:
                            return
                        continue
                    elif ist[MODE] != 1:
                        return
                    break
            elif ist[MODE] != 1:
                return
            # multipliers for the L1 test
            _lagrangian_gradient(gradx, C, mult, m, v)
            fs[F0] = funx
            x0[:] = sol[:n]
            gs = 0.0
            for i in range(n):
                gs += gradx[i] * s[i]
            fs[GS] = gs
            fs[H1] = abs(gs)
            fs[H2] = 0.0
            for j in range(m):
                fs[H3] = d[j] if j < meq else 0.0
                fs[H2] = fs[H2] + _fmax(-d[j], fs[H3])
                fs[H3] = abs(mult[j])
                mu[j] = _fmax(fs[H3], (mu[j] + fs[H3]) / 2.0)
                fs[H1] = fs[H1] + fs[H3] * abs(d[j])
            ist[MODE] = 0
            if fs[H1] < fs[ACC] and fs[H2] < fs[ACC] and not badlin and funx == funx:
                return
            fs[H1] = 0.0
            for j in range(m):
                fs[H3] = d[j] if j < meq else 0.0
                fs[H1] += mu[j] * _fmax(-d[j], fs[H3])
            fs[T0] = funx + fs[H1]
            fs[H3] = fs[GS] - fs[H1] * fs[H4]
            ist[MODE] = 8
            if fs[H3] >= 0.0:
                label = _RESET_BFGS
                continue
            ist[LINE] = 0
            fs[ALPHA] = 1.0
            label = _LINE_SEARCH
        elif label == _LINE_SEARCH:
            ist[LINE] += 1
            fs[H3] = fs[ALPHA] * fs[H3]
            for i in range(n):
                s[i] *= fs[ALPHA]
                sol[i] = x0[i] + s[i]
            ist[MODE] = 1
            return
        elif label == _MODE1:
            t = funx
            for j in range(m):
                fs[H1] = d[j] if j < meq else 0.0
                t = t + mu[j] * _fmax(-d[j], fs[H1])
            fs[T] = t
            fs[H1] = fs[T] - fs[T0]
            # as scipy's test, NaN-safe: a NaN merit (the objective or a constraint NaN
            # at the trial point) keeps the line search backtracking
            if not (fs[H1] <= fs[H3] / 10.0 or ist[LINE] > 10):
                fs[ALPHA] = _fmax(fs[H3] / (2.0 * (fs[H3] - fs[H1])), 0.1)
                label = _LINE_SEARCH
                continue
            fs[H3] = _violation(d, meq, m)
            if ((abs(funx - fs[F0]) < fs[ACC] or _nrm2(s[:n]) < fs[ACC])
                    and fs[H3] < fs[ACC] and not badlin and funx == funx):
                ist[MODE] = 0
            else:
                ist[MODE] = -1
            return
        elif label == _LABEL255:
            fs[H3] = _violation(d, meq, m)
            if ((abs(funx - fs[F0]) < fs[TOL] or _nrm2(s[:n]) < fs[TOL])
                    and fs[H3] < fs[TOL] and not badlin and funx == funx):
                ist[MODE] = 0
            else:
                ist[MODE] = 8
            return
        else:  # _MODEM1: gradients at the new iterate; the BFGS update
            _lagrangian_gradient(gradx, C, mult, m, u)
            u[:n] -= v[:n]
            v[:n] = s[:n]
            _tpmv_lower_unit_t(bfgs, v[:n])
            j = 0
            for i in range(n):
                v[i] = bfgs[j] * v[i]
                j += n - i
            _tpmv_lower_unit(bfgs, v[:n])
            h1 = 0.0
            h2 = 0.0
            for i in range(n):
                h1 += s[i] * u[i]
                h2 += s[i] * v[i]
            fs[H1] = h1
            fs[H2] = h2
            fs[H3] = 0.2 * h2
            if fs[H1] < fs[H3]:
                fs[H4] = (fs[H2] - fs[H3]) / (fs[H2] - fs[H1])
                fs[H1] = fs[H3]
                tmp = 1.0 - fs[H4]
                for i in range(n):
                    u[i] = fs[H4] * u[i] + tmp * v[i]
            if fs[H1] == 0.0 or fs[H2] == 0.0:
                label = _RESET_BFGS
                continue
            _ldl_update(n, bfgs, u, 1.0 / fs[H1], v)
            _ldl_update(n, bfgs, v, -1.0 / fs[H2], u)
            label = _ITER_START
