"""Contact geometry and friction cones of an object on an arm surface (paper section 5.1.2).

Surface frame S: origin at the surface's start, axes (t, n) = (tangent, outward normal),
fixed in the link frame at angle beta.  An object touching the surface is described by the
angle ``psi`` of its body frame B relative to S, and the arc length ``s`` where a chosen
vertex v touches.  Its centre of mass and angle in L are

    c_L = o_S + s t - R(beta + psi) v_B,        phi_L = beta + psi.

Edge i (vertex i -> i+1, counter-clockwise) lies flush when R(psi) e_i points along +t:
psi_flush(i) = -atan2(e_i).  Rolling about vertex i sweeps psi from psi_flush(i) (edge i
flush) up to psi_flush(i - 1) = psi_flush(i) + exterior angle at i (edge i - 1 flush).

Grasp (line contact, edge endpoints q1, q2 relative to the CM, in S axes; length L): the
contact must supply the wrench F = m (a_cm - g), I alpha.  Tangential forces act along the
contact line, so moments about q1 fix the endpoint normal forces uniquely:

    f2n = (I alpha - q1 x F) / L,      f1n = F_n - f2n,

and the cone holds iff f1n >= 0, f2n >= 0 and |F_t| <= mu F_n (the *force form*).  The paper's
*face form* writes the same cone as A_g^T (a - g) <= 0 with A_g built from the four edge
accelerations of forces on the friction-cone boundaries at the two endpoints.

Roll (point contact): a force F through the contact is admissible iff |F_t| <= mu F_n; the
face form is A_r^T a_roll <= 0 with A_r from the two boundary accelerations.
"""
from __future__ import annotations

import numpy as np

from .model import GRAVITY, RigidObject, Surface, cross2, perp, rot


def edge_angle(obj: RigidObject, edge: int) -> float:
    """Direction of edge ``edge`` in B, rad."""
    a, b = obj.edge(edge)
    d = b - a
    return float(np.arctan2(d[1], d[0]))


def flush_angle(obj: RigidObject, edge: int) -> float:
    """psi at which ``edge`` lies flush on a surface (object on the normal side), rad."""
    return -edge_angle(obj, edge)


def roll_bounds(obj: RigidObject, vertex: int) -> tuple:
    """(psi_min, psi_max) while the object rolls on ``vertex`` with no other vertex
    below the surface: edge ``vertex`` is flush at psi_min, edge ``vertex - 1`` at psi_max."""
    lo = flush_angle(obj, vertex)
    ext = (edge_angle(obj, vertex) - edge_angle(obj, vertex - 1)) % (2 * np.pi)
    return lo, lo + ext


def pose_on_surface(surface: Surface, vertex_B, s, psi):
    """Object CM in L (..., 2) and angle in L (...) with ``vertex_B`` at arc length s and
    relative angle psi."""
    psi = np.asarray(psi, dtype=float)
    beta = surface.angle
    c = surface.point(s) - np.einsum("...ij,j->...i", rot(beta + psi), np.asarray(vertex_B))
    return c, beta + psi


def edge_contact(obj: RigidObject, surface: Surface, edge: int, s: float):
    """Line-contact geometry of ``edge`` flush with its start vertex at arc length s.

    Returns dict with c_L (CM in L), phi_L, q1, q2 (endpoints relative to the CM in S axes)
    and length.
    """
    psi = flush_angle(obj, edge)
    a, b = obj.edge(edge)
    c_L, phi_L = pose_on_surface(surface, a, s, psi)
    R = rot(psi)
    return {"c_L": c_L, "phi_L": phi_L, "psi": psi, "q1": R @ a, "q2": R @ b,
            "length": obj.edge_length(edge)}


def line_contact_forces(F_S, I_alpha, q1, length):
    """Endpoint normal forces of a line contact.

    Args:
        F_S: (..., 2) contact force on the object in S axes (t, n), N.
        I_alpha: (...) I * alpha, N m (the moment the contact must supply about the CM).
        q1: (2,) first endpoint relative to the CM, S axes, m.
        length: contact length L, m.
    Returns:
        (f1n, f2n): normal forces at the endpoints, N.
    """
    f2n = (I_alpha - cross2(q1, F_S)) / length
    f1n = F_S[..., 1] - f2n
    return f1n, f2n


def grasp_margins(F_S, I_alpha, q1, length, mu):
    """Force-form grasp cone: array (..., 4) of (f1n, f2n, mu F_n - F_t, mu F_n + F_t), N;
    the grasp holds iff all are >= 0."""
    f1n, f2n = line_contact_forces(F_S, I_alpha, q1, length)
    Fn, Ft = F_S[..., 1], F_S[..., 0]
    return np.stack([f1n, f2n, mu * Fn - Ft, mu * Fn + Ft], -1)


def point_margins(F_S, mu):
    """Force-form point-contact cone: (..., 2) of (mu F_n - F_t, mu F_n + F_t), N."""
    Fn, Ft = F_S[..., 1], F_S[..., 0]
    return np.stack([mu * Fn - Ft, mu * Fn + Ft], -1)


def _edge_acceleration(mass, rho, q, f):
    """Body acceleration (a_x, a_y, alpha) of unit force f applied at q (relative to CM)."""
    return np.array([f[0] / mass, f[1] / mass, cross2(q, f) / (mass * rho ** 2)])


def _unit(v):
    return v / np.linalg.norm(v)


def grasp_face_normals(obj: RigidObject, edge: int, mu: float) -> np.ndarray:
    """The paper's A_g (3, 4), in the object frame B: outward face normals of the
    acceleration cone of the line contact of ``edge`` (normal pointing into the object).

    The edges a1..a4 are the accelerations from forces at the edge's endpoints on the
    friction-cone boundaries, ordered around the cone; column i is a_{i+1} x a_i.
    """
    a, b = obj.edge(edge)
    e = _unit(b - a)
    n = perp(e)  # into the object (interior is left of a CCW edge)
    m, rho = obj.mass, obj.rho
    gens = [_unit(_edge_acceleration(m, rho, a, n + mu * e)),
            _unit(_edge_acceleration(m, rho, a, n - mu * e)),
            _unit(_edge_acceleration(m, rho, b, n - mu * e)),
            _unit(_edge_acceleration(m, rho, b, n + mu * e))]
    cols = [np.cross(gens[(i + 1) % 4], gens[i]) for i in range(4)]
    A = np.stack([_unit(c) for c in cols], 1)
    inside = sum(gens)
    if np.all(A.T @ inside > 0):  # numbering ran the other way round the cone
        A = -A
    return A


def grasp_required_acceleration(a_cm_B, alpha, g_B):
    """(a - g) in B: the object's required acceleration with gravity negated, (..., 3)."""
    a = np.asarray(a_cm_B) - np.asarray(g_B)
    return np.concatenate([a, np.asarray(alpha, dtype=float)[..., None]], -1)


def roll_face_normals(obj: RigidObject, r_W, n_W, mu: float) -> np.ndarray:
    """The paper's A_r (3, 2) in W for a point contact at r_W (CM to contact) with outward
    surface normal n_W (pointing into the object)."""
    n = _unit(np.asarray(n_W, dtype=float))
    t = -perp(n)  # right-handed (t, n)
    m, rho = obj.mass, obj.rho
    a_l = _unit(_edge_acceleration(m, rho, r_W, n - mu * t))
    a_r = _unit(_edge_acceleration(m, rho, r_W, n + mu * t))
    a_perp = np.cross(a_r, a_l)
    A = np.stack([np.cross(a_perp, a_l), np.cross(a_r, a_perp)], 1)
    inside = a_l + a_r
    if np.all(A.T @ inside > 0):
        A = -A
    return A


def gravity_in(frame_angle):
    """Gravity (..., 2) expressed in axes rotated by frame_angle from W."""
    frame_angle = np.asarray(frame_angle, dtype=float)
    return np.stack([-GRAVITY * np.sin(frame_angle), -GRAVITY * np.cos(frame_angle)], -1)
