"""Contact geometry and friction cones (dynmanip_core.contact).

The grasp cone has two forms (DESIGN section 4): the *force form* (endpoint normal forces
>= 0 and |F_t| <= mu F_n, :func:`grasp_margins`) and the paper's *face form*
(A_g^T (a - g, alpha) <= 0, :func:`grasp_face_normals`).  Here they are compared with each
other and with a third, independent judge: a linear program that looks for endpoint forces
(f1t, f1n, f2t, f2n) inside the friction cones that produce the required wrench.  Test
accelerations are drawn at random and also built exactly on every face of the cone (as
nonnegative combinations of two adjacent generators) and perturbed by +-1e-9 of their size
across it.  The same is done for the roll (point-contact) cone.

The geometry helpers (flush angle, roll bounds, pose on a surface) are checked by where the
vertices end up.
"""
import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

from dynmanip_core.contact import (edge_contact, flush_angle, grasp_face_normals,
                                   grasp_margins, gravity_in, line_contact_forces,
                                   point_margins, pose_on_surface, roll_bounds,
                                   roll_face_normals)
from dynmanip_core.kinematics import point_acceleration
from dynmanip_core.model import GRAVITY, RigidObject, Surface


# ----------------------------------------------------------------------------- helpers

def random_object(rng):
    """Random convex polygon (convex hull of random points, CCW), CM at a random interior
    point, random size, mass and radius of gyration."""
    size = 10 ** rng.uniform(-1.7, 0.0)  # 2 cm .. 1 m
    while True:
        pts = rng.normal(size=(rng.integers(4, 12), 2)) * [1.0, rng.uniform(0.3, 1.0)]
        hull = ConvexHull(pts)
        V = pts[hull.vertices]  # counter-clockwise for 2-D hulls
        if len(V) >= 3:
            break
    w = rng.dirichlet(np.ones(len(V)))
    V = (V - w @ V) * size / np.ptp(V, axis=0).max()
    mass = 10 ** rng.uniform(-1.3, 1.3)
    rho = rng.uniform(0.15, 0.6) * size
    return RigidObject("random", V, mass, rho)


def long_edge(rng, obj):
    """A random edge that is not much shorter than the longest one (well-posed contact)."""
    L = np.array([obj.edge_length(i) for i in range(obj.n_vertices)])
    return int(rng.choice(np.nonzero(L >= 0.3 * L.max())[0]))


def surface_axes_in_B(obj, edge):
    """Unit (t, n) of the surface, in B, when ``edge`` lies flush: t along the edge,
    n into the object (the interior of a CCW polygon is on the left of its edges)."""
    a, b = obj.edge(edge)
    t = (b - a) / np.linalg.norm(b - a)
    return t, np.array([-t[1], t[0]])


def wrench_acc(obj, q, f):
    """Body acceleration (a_x, a_y, alpha) of force f applied at q (from the CM), same axes."""
    return np.array([f[0] / obj.mass, f[1] / obj.mass,
                     (q[0] * f[1] - q[1] * f[0]) / (obj.mass * obj.rho ** 2)])


def generators(obj, edge, mu):
    """Cone edges in B, in order around the cone: endpoint a on +mu, a on -mu, b on -mu,
    b on +mu (the cross-section is a parallelogram in (F_t/F_n, moment arm))."""
    a, b = obj.edge(edge)
    t, n = surface_axes_in_B(obj, edge)
    G = [wrench_acc(obj, a, n + mu * t), wrench_acc(obj, a, n - mu * t),
         wrench_acc(obj, b, n - mu * t), wrench_acc(obj, b, n + mu * t)]
    return np.array([g / np.linalg.norm(g) for g in G]).T  # (3, 4)


def force_verdict(obj, edge, mu, w):
    """Force form for required accelerations w (..., 3) in B: (ok, margins, force scale)."""
    t, n = surface_axes_in_B(obj, edge)
    ec = edge_contact(obj, Surface("s", [0, 0], [1, 0]), edge, 0.0)
    F_B = obj.mass * w[..., :2]
    F_S = np.stack([F_B @ t, F_B @ n], -1)
    I_alpha = obj.inertia * w[..., 2]
    margins = grasp_margins(F_S, I_alpha, ec["q1"], ec["length"], mu)
    L = ec["length"]
    q = max(np.linalg.norm(ec["q1"]), np.linalg.norm(ec["q2"]))
    scale = (np.linalg.norm(F_B, axis=-1) * (1 + mu + q / L) + np.abs(I_alpha) / L)
    return np.all(margins >= 0, -1), margins, scale


def face_verdict(A, w):
    m = w @ A  # (..., n_faces) = A^T w
    return np.all(m <= 0, -1), m.max(-1) / np.linalg.norm(w, axis=-1)


def lp_grasp_feasible(obj, edge, mu, w):
    """Independent judge: do endpoint forces in the friction cones produce wrench w?"""
    t, n = surface_axes_in_B(obj, edge)
    a, b = obj.edge(edge)
    q1 = np.array([a @ t, a @ n])
    q2 = np.array([b @ t, b @ n])
    F_B = obj.mass * w[:2]
    rhs = np.array([F_B @ t, F_B @ n, obj.inertia * w[2]])
    rhs /= np.linalg.norm(rhs)  # the cone is scale-free: solve at order one
    # x = (f1t, f1n, f2t, f2n) in S axes; moment of (ft, fn) at q = q_t fn - q_n ft
    A_eq = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [-q1[1], q1[0], -q2[1], q2[0]]])
    A_ub = np.array([[1, -mu, 0, 0], [-1, -mu, 0, 0], [0, 0, 1, -mu], [0, 0, -1, -mu]])
    res = linprog(np.zeros(4), A_ub=A_ub, b_ub=np.zeros(4), A_eq=A_eq, b_eq=rhs,
                  bounds=[(None, None), (0, None), (None, None), (0, None)], method="highs")
    assert res.status in (0, 2), res.message
    return res.status == 0


# ----------------------------------------------------------------------------- geometry

@pytest.mark.parametrize("seed", range(20))
def test_flush_angle_and_pose_put_edge_on_surface(seed):
    rng = np.random.default_rng(seed)
    obj = random_object(rng)
    start = rng.uniform(-0.5, 0.5, 2)
    end = start + rng.normal(size=2)
    surf = Surface("s", start, end)
    s = rng.uniform(0, surf.length)
    for i in range(obj.n_vertices):
        psi = flush_angle(obj, i)
        c_L, phi_L = pose_on_surface(surf, obj.vertex(i), s, psi)
        assert np.isclose(phi_L, surf.angle + psi)
        c, sn = np.cos(phi_L), np.sin(phi_L)
        V_L = c_L + obj.vertices @ np.array([[c, sn], [-sn, c]])  # R(phi_L) v for all v
        heights = (V_L - surf.start) @ surf.normal
        along = (V_L - surf.start) @ surf.tangent
        scale = np.ptp(obj.vertices, axis=0).max()
        # the pinned vertex is at arc length s; edge i lies on the surface, along +t
        np.testing.assert_allclose(V_L[i], surf.point(s), atol=1e-12)
        j = (i + 1) % obj.n_vertices
        assert abs(heights[i]) < 1e-12 and abs(heights[j]) < 1e-12
        assert along[j] > along[i]
        # every other vertex is strictly on the normal side (the object sits on the surface)
        others = np.delete(heights, [i, j])
        assert np.all(others > 1e-9 * scale)
        # edge_contact reports the same pose and the endpoints in S axes
        ec = edge_contact(obj, surf, i, s)
        np.testing.assert_allclose(ec["c_L"], c_L, atol=1e-14)
        t, n = surface_axes_in_B(obj, i)
        a, b = obj.edge(i)
        np.testing.assert_allclose(ec["q1"], [a @ t, a @ n], atol=1e-14)
        np.testing.assert_allclose(ec["q2"], [b @ t, b @ n], atol=1e-14)
        assert np.isclose(ec["length"], np.linalg.norm(b - a))
        assert ec["q1"][1] < 0  # the CM is above the contact line


@pytest.mark.parametrize("seed", range(20))
def test_roll_bounds_are_where_neighbour_edges_land(seed):
    rng = np.random.default_rng(100 + seed)
    obj = random_object(rng)
    scale = np.ptp(obj.vertices, axis=0).max()
    for i in range(obj.n_vertices):
        lo, hi = roll_bounds(obj, i)
        assert 0 < hi - lo < np.pi

        def heights(psi):
            c, s = np.cos(psi), np.sin(psi)
            rel = (obj.vertices - obj.vertex(i)) @ np.array([[c, s], [-s, c]])
            return np.delete(rel[:, 1], i)  # normal coordinate of every other vertex

        assert np.isclose(lo, flush_angle(obj, i))
        assert np.isclose(np.cos(hi - flush_angle(obj, i - 1)), 1.0)  # edge i-1 flush at hi
        for psi in np.linspace(lo, hi, 9)[1:-1]:
            assert np.all(heights(psi) > 1e-9 * scale)
        d = 1e-4
        assert np.min(heights(lo - d)) < 0  # vertex i+1 goes through the surface
        assert np.min(heights(hi + d)) < 0  # vertex i-1 goes through the surface


def test_gravity_in_rotated_axes():
    for ang in np.linspace(-4, 4, 17):
        g = gravity_in(ang)
        c, s = np.cos(ang), np.sin(ang)
        np.testing.assert_allclose([c * g[0] - s * g[1], s * g[0] + c * g[1]], [0, -GRAVITY],
                                   atol=1e-14)


def test_line_contact_forces_statics_closed_form():
    """A block resting on a horizontal surface with its CM at x_c from the first endpoint:
    lever rule f2n = m g x_c / L."""
    obj = RigidObject("block", [[-0.1, -0.05], [0.3, -0.05], [0.3, 0.05], [-0.1, 0.05]], 2.0,
                      0.1)
    ec = edge_contact(obj, Surface("s", [0, 0], [1, 0]), 0, 0.2)
    f1n, f2n = line_contact_forces(np.array([0.0, 2.0 * GRAVITY]), 0.0, ec["q1"], ec["length"])
    np.testing.assert_allclose(f2n, 2.0 * GRAVITY * 0.1 / 0.4)
    np.testing.assert_allclose(f1n, 2.0 * GRAVITY * 0.3 / 0.4)


# ----------------------------------------------------------------------------- grasp cone

MU_TABLE = [0.05, 0.2, 0.7, 2.0]


@pytest.mark.parametrize("mu", MU_TABLE)
def test_grasp_face_normals_are_outward(mu):
    rng = np.random.default_rng(int(mu * 1000))
    for _ in range(60):
        obj = random_object(rng)
        edge = long_edge(rng, obj)
        A = grasp_face_normals(obj, edge, mu)
        assert A.shape == (3, 4)
        np.testing.assert_allclose(np.linalg.norm(A, axis=0), 1.0)
        G = generators(obj, edge, mu)
        P = A.T @ G  # (face, generator)
        # every generator lies on or inside every face
        assert np.all(P <= 1e-12), P
        # face i is spanned by generators i and i + 1 (the paper's a_{i+1} x a_i), the other
        # two are strictly inside
        for i in range(4):
            on = [i, (i + 1) % 4]
            off = [k for k in range(4) if k not in on]
            assert np.all(np.abs(P[i, on]) < 1e-12)
            assert np.all(P[i, off] < -1e-6)
        # the cone's interior direction is strictly inside
        assert np.all(A.T @ G.sum(1) < 0)


def _random_required_accelerations(rng, obj, G, n):
    """Mix: inside combinations, mixed-sign combinations and plain random (a - g, alpha)."""
    lam_in = rng.exponential(size=(n // 3, 4))
    lam_mixed = rng.normal(size=(n // 3, 4)) + 0.3
    w1 = np.vstack([lam_in @ G.T, lam_mixed @ G.T])
    amag = 10 ** rng.uniform(-1, 2, n - len(w1))
    dirs = rng.normal(size=(n - len(w1), 3)) * [1.0, 1.0, 1.0 / obj.rho]
    w2 = dirs * (amag / np.linalg.norm(dirs[:, :2], axis=1))[:, None]
    return np.vstack([w1 * 10 ** rng.uniform(-1, 2, (len(w1), 1)), w2])


@pytest.mark.parametrize("mu", MU_TABLE)
def test_grasp_cone_two_forms_agree_on_random_draws(mu):
    rng = np.random.default_rng(7 + int(mu * 100))
    n_total = n_feasible = n_near = 0
    for _ in range(100):
        obj = random_object(rng)
        edge = long_edge(rng, obj)
        A = grasp_face_normals(obj, edge, mu)
        G = generators(obj, edge, mu)
        w = _random_required_accelerations(rng, obj, G, 30)
        face_ok, face_m = face_verdict(A, w)
        force_ok, _, _ = force_verdict(obj, edge, mu, w)
        near = np.abs(face_m) < 1e-9
        assert np.array_equal(face_ok[~near], force_ok[~near])
        n_total += len(w)
        n_feasible += int(face_ok.sum())
        n_near += int(near.sum())
    # the draws exercise both verdicts and (almost) never land on the boundary by chance
    assert 0.2 * n_total < n_feasible < 0.8 * n_total
    assert n_near <= 2


@pytest.mark.parametrize("mu", MU_TABLE)
def test_grasp_cone_two_forms_agree_on_and_across_every_face(mu):
    rng = np.random.default_rng(11 + int(mu * 100))
    for _ in range(60):
        obj = random_object(rng)
        edge = long_edge(rng, obj)
        A = grasp_face_normals(obj, edge, mu)
        G = generators(obj, edge, mu)
        inside = G.sum(1)
        w0, normals, faces = [], [], []
        for i in range(4):
            gi, gj = G[:, i], G[:, (i + 1) % 4]
            normal = np.cross(gi, gj)
            normal /= np.linalg.norm(normal)
            if normal @ inside > 0:
                normal = -normal
            for lam in rng.uniform(0.1, 1.0, (4, 2)):  # well inside the face, off its edges
                w0.append((lam[0] * gi + lam[1] * gj) * 10 ** rng.uniform(-1, 2))
                normals.append(normal)
                faces.append(i)
        w0, normals = np.array(w0), np.array(normals)
        size = np.linalg.norm(w0, axis=1)[:, None]
        # exactly on the face: both forms say "on the boundary" within round-off, and the
        # force form's tight margin is the one of that face
        _, face_m = face_verdict(A, w0)
        assert np.all(np.abs(face_m) < 1e-12)
        np.testing.assert_array_equal(np.argmax(w0 @ A, 1), faces)
        _, margins, scale = force_verdict(obj, edge, mu, w0)
        assert np.all(np.abs(margins.min(1)) < 1e-12 * scale)
        tight = {0: 1, 1: 3, 2: 0, 3: 2}  # face -> margin: f2n = 0, mu Fn + Ft = 0, f1n = 0, ...
        np.testing.assert_array_equal(np.argmin(margins, 1), [tight[f] for f in faces])
        # a hair outside: both say no; a hair inside: both say yes
        for sign, expect in ((+1, False), (-1, True)):
            w = w0 + sign * 1e-9 * size * normals
            f_ok, _ = face_verdict(A, w)
            g_ok, _, _ = force_verdict(obj, edge, mu, w)
            assert np.all(f_ok == expect) and np.all(g_ok == expect), sign


@pytest.mark.parametrize("mu", [0.1, 0.5, 1.5])
def test_grasp_cone_against_linear_program(mu):
    rng = np.random.default_rng(23 + int(mu * 10))
    checked = 0
    for _ in range(25):
        obj = random_object(rng)
        edge = long_edge(rng, obj)
        A = grasp_face_normals(obj, edge, mu)
        G = generators(obj, edge, mu)
        for w in _random_required_accelerations(rng, obj, G, 6):
            face_ok, face_m = face_verdict(A, w)
            if abs(face_m) < 1e-6:
                continue
            force_ok, _, _ = force_verdict(obj, edge, mu, w)
            lp_ok = lp_grasp_feasible(obj, edge, mu, w)
            assert bool(face_ok) == lp_ok == bool(force_ok)
            checked += 1
    assert checked > 120


@pytest.mark.parametrize("seed", range(6))
def test_grasp_on_moving_arm_frames(seed):
    """The planner's use: a grasped object on a moving link.  Face form in B on
    R(-phi)(a - g) and force form in S on m R(-(theta + beta))(a - g) agree."""
    rng = np.random.default_rng(300 + seed)
    obj = random_object(rng)
    surf = Surface("top", [-0.6, 0.05], [0.6, 0.05]) if seed % 2 else \
        Surface("palm", [0.5, 0.05], [0.5 - 0.1, 0.15])
    edge = long_edge(rng, obj)
    mu = rng.uniform(0.05, 2.0)
    ec = edge_contact(obj, surf, edge, rng.uniform(0, surf.length))
    A = grasp_face_normals(obj, edge, mu)
    th, dth, ddth = rng.uniform(-np.pi, np.pi, 400), rng.normal(0, 4, 400), rng.normal(0, 30, 400)
    a_W = point_acceleration(th, dth, ddth, ec["c_L"]) - np.array([0.0, -GRAVITY])
    phi = th + ec["phi_L"]
    c, s = np.cos(phi), np.sin(phi)
    a_B = np.stack([c * a_W[:, 0] + s * a_W[:, 1], -s * a_W[:, 0] + c * a_W[:, 1]], -1)
    w = np.concatenate([a_B, ddth[:, None]], 1)
    face_ok, face_m = face_verdict(A, w)
    ang = th + surf.angle
    c, s = np.cos(ang), np.sin(ang)
    F_S = obj.mass * np.stack([c * a_W[:, 0] + s * a_W[:, 1], -s * a_W[:, 0] + c * a_W[:, 1]], -1)
    force_ok = np.all(grasp_margins(F_S, obj.inertia * ddth, ec["q1"], ec["length"], mu) >= 0, -1)
    near = np.abs(face_m) < 1e-9
    assert np.array_equal(face_ok[~near], force_ok[~near])
    assert 0 < face_ok.sum() < len(w)


# ----------------------------------------------------------------------------- roll cone

def random_point_contact(rng):
    obj = random_object(rng)
    n = rng.normal(size=2)
    n /= np.linalg.norm(n)
    t = np.array([n[1], -n[0]])  # (t, n) right-handed
    size = np.ptp(obj.vertices, axis=0).max()
    r = size * (-rng.uniform(0.1, 0.6) * n + rng.uniform(-0.5, 0.5) * t)  # CM on the n side
    return obj, r, n, t


def roll_acc(obj, r, F):
    """a_roll (..., 3) in W of contact force F (..., 2) applied at r from the CM."""
    F = np.asarray(F)
    return np.concatenate([F / obj.mass, ((r[0] * F[..., 1] - r[1] * F[..., 0])
                                          / obj.inertia)[..., None]], -1)


@pytest.mark.parametrize("mu", MU_TABLE)
def test_roll_face_normals_are_outward_and_in_plane(mu):
    rng = np.random.default_rng(400 + int(mu * 100))
    for _ in range(100):
        obj, r, n, t = random_point_contact(rng)
        A = roll_face_normals(obj, r, n, mu)
        assert A.shape == (3, 2)
        g = roll_acc(obj, r, np.array([n + mu * t, n - mu * t]))
        g /= np.linalg.norm(g, axis=1)[:, None]
        plane = np.cross(g[0], g[1])
        plane /= np.linalg.norm(plane)
        Au = A / np.linalg.norm(A, axis=0)
        assert np.all(np.abs(plane @ Au) < 1e-12)  # the faces lie in the cone's plane
        P = Au.T @ g.T  # (face, generator)
        assert np.all(P <= 1e-12)
        # each face holds exactly one generator, the other strictly inside
        assert np.all(np.sort(np.abs(P), axis=1)[:, 0] < 1e-12)
        assert np.all(P.min(1) < -1e-6)
        assert np.all(Au.T @ g.sum(0) < 0)


@pytest.mark.parametrize("mu", MU_TABLE)
def test_roll_cone_two_forms_agree(mu):
    rng = np.random.default_rng(500 + int(mu * 100))
    n_feasible = n_total = 0
    for _ in range(150):
        obj, r, n, t = random_point_contact(rng)
        A = roll_face_normals(obj, r, n, mu)
        # random contact forces, biased so that about half are admissible
        F = (rng.normal(size=(20, 1)) * 2 * mu * t + rng.normal(size=(20, 1)) * n + 0.5 * n)
        F *= 10 ** rng.uniform(-1, 2, (20, 1))
        a_roll = roll_acc(obj, r, F)
        face_ok = np.all(a_roll @ A <= 0, -1)
        face_m = ((a_roll @ (A / np.linalg.norm(A, axis=0))).max(-1)
                  / np.linalg.norm(a_roll, axis=1))
        force_ok = np.all(point_margins(np.stack([F @ t, F @ n], -1), mu) >= 0, -1)
        near = np.abs(face_m) < 1e-9
        assert np.array_equal(face_ok[~near], force_ok[~near])
        n_feasible += int(face_ok.sum())
        n_total += len(F)
        # on each friction-cone edge, and 1e-9 across it
        for side in (+1, -1):
            edge_dir = n + side * mu * t
            across = side * t  # more tangential than the cone allows
            for lam in 10 ** rng.uniform(-1, 2, 2):
                F0 = lam * edge_dir
                a0 = roll_acc(obj, r, F0)
                fm = point_margins(np.array([F0 @ t, F0 @ n]), mu)
                assert np.min(np.abs(fm)) < 1e-12 * lam * (1 + mu)
                am = (A / np.linalg.norm(A, axis=0)).T @ a0 / np.linalg.norm(a0)
                assert np.min(np.abs(am)) < 1e-12
                for sgn, expect in ((+1, False), (-1, True)):
                    Fp = F0 + sgn * 1e-9 * lam * across
                    f_ok = np.all(A.T @ roll_acc(obj, r, Fp) <= 0)
                    p_ok = np.all(point_margins(np.array([Fp @ t, Fp @ n]), mu) >= 0)
                    assert bool(f_ok) == expect and bool(p_ok) == expect
    assert 0.2 * n_total < n_feasible < 0.8 * n_total


def test_roll_cone_against_linear_program():
    rng = np.random.default_rng(600)
    checked = 0
    for _ in range(150):
        obj, r, n, t = random_point_contact(rng)
        mu = rng.uniform(0.05, 2.0)
        A = roll_face_normals(obj, r, n, mu)
        F = rng.normal(size=2) * 10 ** rng.uniform(-1, 2)
        a_roll = roll_acc(obj, r, F)
        m = (A / np.linalg.norm(A, axis=0)).T @ a_roll / np.linalg.norm(a_roll)
        if np.min(np.abs(m)) < 1e-6:
            continue
        # (ft, fn) with |ft| <= mu fn producing a_roll (3 equations, 2 unknowns)
        cols = roll_acc(obj, r, np.array([t, n])).T
        scale = np.linalg.norm(a_roll)
        res = linprog(np.zeros(2), A_ub=[[1, -mu], [-1, -mu]], b_ub=[0, 0],
                      A_eq=cols / scale, b_eq=a_roll / scale,
                      bounds=[(None, None), (0, None)], method="highs")
        assert res.status in (0, 2)
        assert (res.status == 0) == bool(np.all(m <= 0))
        checked += 1
    assert checked > 120
