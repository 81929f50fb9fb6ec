"""Independent re-check of a solved plan (DESIGN section 5).

A plan is called feasible only when every constraint, re-sampled ``density`` (>= 4) times
more densely than the solver saw it, holds within the tolerances below.  The check rebuilds
every quantity from the solution with the mechanics modules themselves (kinematics, contact,
roll, flight, motor) and a finer RK4 grid; it shares no code with the NLP's per-sample
functions and never reads the solver's success flag.
"""
from __future__ import annotations

import math

import numpy as np

from .bspline import UniformCubicBSpline
from .contact import grasp_margins, point_margins, roll_bounds
from .flight import bang_bang, bang_bang_profile, flight_state, release_state
from .kinematics import point_acceleration, point_position
from .model import GRAVITY, cross2, perp, rot
from .motor import inverse_dynamics, object_torque
from .roll import RollGeometry, integrate_roll, roll_dynamics

TOLERANCES = {
    "force": 5e-3,  # contact friction margins (mu F_n -+ F_t), in units of m g
    "tip": 1e-6,  # end normal forces of a line contact, m g: no tip at all between samples
    "angle": 2e-3,  # rad: joint limits, roll bounds, roll completion, goal angle
    "speed": 1e-3,  # fraction of the speed limit
    "torque": 2e-3,  # fraction of the peak torque
    "position": 2e-3,  # m: goal position
    "velocity": 1e-2,  # m/s, rad/s: goal velocities and end at rest
    "time": 2e-3,  # s: catch timing
    "clearance": 1e-6,  # m: no vertex into an arm surface or an obstacle (any penetration is
    #                    a contact: in the simulator an unplanned impact; at 0.2 mm one threw
    #                    the demo's rolling throw, planned with 11 knots, off the arm)
    "tip_on": 2e-3,  # m g |c - w|: a roll's landing leaves the object short of tipping on
    "onset": 2e-3,  # s: a roll with an exact onset begins (the lifting end's normal force
    #                 reaches zero, the object still flush) this soon after the planned onset
}


def _g_L(theta):
    """Gravity in link axes."""
    return np.stack([-GRAVITY * np.sin(theta), -GRAVITY * np.cos(theta)], -1)


def obstacle_penetration(obstacles, vertices_W) -> float:
    """Deepest penetration (m, >= 0) of world vertices (..., 2) into any obstacle segment
    they are over (less than its thickness below it)."""
    worst = 0.0
    for ob in obstacles:
        sf = ob.as_surface()
        rel = vertices_W - sf.start
        along = rel @ sf.tangent
        height = rel @ sf.normal
        over = (along >= 0) & (along <= sf.length) & (height > -ob.thickness)
        if np.any(over):
            worst = max(worst, float(np.max(-height[over])))
    return worst


def _tip_on_excess(obj, r, geom, w_B, r_v, r_w, J, psi, dpsi, th, dth, ddth) -> float:
    """How far (in m g |c - w|) the object's kinetic energy after a roll's landing impact
    exceeds the energy it needs to tip on over the struck vertex w (<= 0: it stays).

    From the sticking impulse J at w (already solved): the spin relative to the arm after it
    is dpsi + (r_w x J) / I.  The potential of the effective gravity of the arm frame at the
    landing instant (gravity less the arm's acceleration at w) is swept over the turn about
    w in the roll's sense, up to the next edge lying flush; its largest rise is the barrier.
    A spin against the roll's sense rocks the object back onto the landing edge: no tip.
    """
    m, I = obj.mass, obj.inertia
    w_rel = dpsi + float(cross2(r_w, J)) / I
    sense = np.sign(r["psi_goal"] - r["psi0"])
    d0 = -r_w  # w -> CM
    rw = float(np.hypot(*d0))
    w_L = geom.P - r_v + r_w
    a_W = point_acceleration(np.array([th]), np.array([dth]), np.array([ddth]), w_L)[0]
    g_eff_L = rot(-th) @ (np.array([0.0, -GRAVITY]) - a_W)
    # the turn about w until the next edge at w lies flush: the exterior angle at w
    k = [i for i in range(obj.n_vertices) if np.allclose(obj.vertex(i), w_B)][0]
    lo, hi = roll_bounds(obj, k)
    turns = np.linspace(0.0, hi - lo, 20001)
    heights = -(rot(sense * turns) @ d0) @ g_eff_L  # potential per unit mass
    barrier = m * float(np.max(heights) - heights[0])
    ke = 0.5 * (I + m * rw ** 2) * w_rel ** 2 if sense * w_rel > 0 else 0.0
    return (ke - barrier) / (m * GRAVITY * rw)


def _onset_delay(problem, g, arm_state, t_roll, window=0.01, step=1e-5) -> float:
    """How long after the planned onset t_roll a roll actually begins: the first time the
    normal force at the end of the edge that lifts (not the pivot vertex; q1 is the edge's
    start) reaches zero with the object still flush on g1's edge and the arm following the
    plan on.  0 if it has by t_roll (the grasp's tip check covers an early onset); the
    window (s) if not within it."""
    obj = problem.obj
    lift = 1 if problem.roll["vertex"] == g["edge"] else 0
    t = t_roll + np.arange(0.0, window + step / 2, step)
    th, dth, ddth = arm_state(t)
    a_W = point_acceleration(th, dth, ddth, g["c_L"])
    F_W = obj.mass * (a_W - np.array([0.0, -GRAVITY]))
    F_S = np.einsum("nji,nj->ni", rot(th + problem.surface.angle), F_W)
    f_lift = grasp_margins(F_S, obj.inertia * ddth, g["q1"], g["length"], 1.0)[:, lift]
    down = np.nonzero(f_lift <= 0.0)[0]
    return float(t[down[0]] - t_roll) if len(down) else window


def _roll_on_knot_grid(geom, arm_state, start, d, knot_times, N, y0):
    """The roll from ``start`` for ``d`` seconds by RK4 on N uniform steps, each step that
    holds one of the arm's spline's ``knot_times`` split there in two.

    The arm's acceleration is piecewise linear in time, its jerk jumps at the knot times; an
    RK4 step across such a kink is only second-order accurate, and the pivoting object (an
    inverted pendulum, errors growing ~e^(12 t)) amplifies that error: on the uniform grid
    alone the rolling throw's release angle moved by 2 to 5 mrad each time the steps were
    halved.  Split at the kinks, every step is smooth and the steps converge at RK4's fourth
    order.  The uniform nodes (which hold the solver's roll samples) are all kept.
    Returns the node times (n,) and the states (n, 2) there."""
    nodes = start + d * np.arange(N + 1) / N
    h = d / N
    for tk in knot_times:
        if start < tk < start + d and np.min(np.abs(nodes - tk)) > 1e-9 * h:
            nodes = np.insert(nodes, np.searchsorted(nodes, tk), tk)
    steps = np.diff(nodes)
    times, states = [nodes[:1]], [np.array([y0], dtype=float)]
    i = 0
    while i < len(steps):  # runs of equal steps, one RK4 call each
        j = i + 1
        while j < len(steps) and abs(steps[j] - steps[i]) <= 1e-9 * h:
            j += 1
        n, step = j - i, (nodes[j] - nodes[i]) / (j - i)
        t_half = nodes[i] + step * np.arange(2 * n + 1) / 2
        y = integrate_roll(geom, np.stack(arm_state(t_half), -1), step,
                           tuple(states[-1][-1]))
        times.append(nodes[i + 1:j + 1])
        states.append(y[1:])
        i = j
    return np.concatenate(times), np.concatenate(states)


def recheck(problem, z, density: int = 4) -> dict:
    """Re-sample every constraint of ``problem`` at solution z.

    Returns dict: feasible, worst (list of {constraint, violation, unit, tolerance}),
    required_mu (the smallest mu the dense samples need), density.
    """
    if density < 4:
        raise ValueError(f"density must be >= 4, got {density}")
    task, arm, obj = problem.task, problem.arm, problem.obj
    knots, dur, mu = problem.unpack(z)
    mu = float(mu)
    spline = UniformCubicBSpline(task.knots)
    T = float(sum(dur[k] for k in problem.contact_phases))
    m_dense = density * (task.samples - 1) + 1
    opts = problem.opts
    tau_lim = opts["torque_fraction"] * arm.motor.peak_torque
    vmax = opts["speed_fraction"] * arm.motor.max_speed
    lo_t, hi_t = problem.theta_limits()
    checks = []  # (name, violation >= 0 means violated by that much, unit, tolerance)
    need_mu = 0.0

    def add(name, viol, unit):
        # a value that is not a number (a NaN design variable, an overflow) meets no
        # constraint: violated without bound, so that it is named among the violations
        viol = float(viol)
        checks.append({"constraint": name,
                       "violation": math.inf if math.isnan(viol) else max(viol, 0.0),
                       "unit": unit, "tolerance": TOLERANCES[unit]})

    def arm_state(t):
        return spline.evaluate(knots, T, t)

    th0 = arm_state(np.array([0.0]))[:, 0]
    add("initial_state.theta", abs(th0[0] - task.initial_theta), "angle")
    add("initial_state.dtheta", abs(th0[1] - task.initial_dtheta) / vmax, "speed")

    start = 0.0
    surf = problem.surface
    release = None
    knot_times = [j * T / spline.n_segments for j in range(1, spline.n_segments)]
    for key in problem.contact_phases:
        d = dur[key]
        t = start + np.linspace(0.0, d, m_dense)
        # and the knot times inside the phase: the arm's acceleration has a kink there (its
        # jerk jumps), so the forces and the torque, linear in it, have their corners there,
        # and a narrow dip of one between the dense samples would go unseen
        t = np.union1d(t, [tk for tk in knot_times if start < tk < start + d])
        th, dth, ddth = arm_state(t)
        add(f"joint_limits[{key}].position", max(np.max(lo_t - th), np.max(th - hi_t)), "angle")
        add(f"joint_limits[{key}].speed", np.max(np.abs(dth) - vmax) / vmax, "speed")
        if key == "roll":
            r = problem.roll
            geom = RollGeometry.make(obj, surf, r["vertex"], r["s"])
            # 4x the solver's RK4 steps, on a grid through the spline's knot times
            N = density * (task.samples - 1) * int(opts["roll_substeps"])
            t_roll, y = _roll_on_knot_grid(geom, arm_state, start, d, knot_times, N,
                                           (r["psi0"], 0.0))
            th, dth, ddth = arm_state(t_roll)
            psi, dpsi = y[:, 0], y[:, 1]
            dyn = roll_dynamics(geom, th, dth, ddth, psi, dpsi)
            margins = point_margins(dyn["F_S"], mu) / (obj.mass * GRAVITY)
            add("roll.cone", -np.min(margins), "force")
            Fn, Ft = dyn["F_S"][:, 1], dyn["F_S"][:, 0]
            add("roll.normal_force", -np.min(Fn) / (obj.mass * GRAVITY), "force")
            need_mu = max(need_mu, float(np.max(np.abs(Ft) / np.maximum(Fn, 1e-12))))
            add("roll.psi_bounds", max(np.max(r["lo"] - psi[1:-1]), np.max(psi[1:-1] - r["hi"])),
                "angle")
            if opts["roll_min_rate"] > 0:
                # the least roll rate, relative to the arm, in the roll's sense, on the
                # dense grid: w_min once roll_rate_ramp into the roll, quadratic before
                sense = np.sign(r["psi_goal"] - r["psi0"])
                since = t_roll - start
                need = opts["roll_min_rate"] * np.minimum(
                    1.0, since / opts["roll_rate_ramp"]) ** 2
                add("roll.min_rate", np.max(need[1:] - sense * dpsi[1:]), "velocity")
            if "g2" in problem.contact_phases:
                add("roll_completed", abs(psi[-1] - r["psi_goal"]), "angle")
                # the landing edge's far vertex strikes: a sticking plastic impact
                j, piv = r["land_edge"], r["vertex"]
                w_B = obj.vertex(j + 1) if j == piv % obj.n_vertices else obj.vertex(j)
                R = rot(geom.beta + psi[-1])
                r_v, r_w = R @ r["v_B"], R @ w_B
                v_w = dpsi[-1] * perp(-r_v) + dpsi[-1] * perp(r_w)
                K = np.eye(2) / obj.mass + np.outer(perp(r_w), perp(r_w)) / obj.inertia
                J = -np.linalg.solve(K, v_w)
                Jn, Jt = J @ surf.normal, J @ surf.tangent
                add("roll_landing.impact_cone", (abs(Jt) - mu * Jn) / obj.mass, "velocity")
                add("roll_landing.tip_on", _tip_on_excess(obj, r, geom, w_B, r_v, r_w, J,
                                                          psi[-1], dpsi[-1], th[-1], dth[-1],
                                                          ddth[-1]), "tip_on")
            # torque: the load of a rolling object
            cm_L = geom.cm_L(psi)
            F_W = np.einsum("nij,nj->ni", rot(th), dyn["F_L"])
            tau_obj = object_torque(point_position(th, np.zeros(2)) + np.einsum(
                "nij,nj->ni", rot(th), cm_L), F_W, obj.inertia * dyn["alpha"])
            release = ("roll", th[-1], dth[-1], psi[-1], dpsi[-1], geom)
            phi_W = th + geom.beta + psi
        else:
            g = problem.geom[key]
            c = g["c_L"]
            a_W = point_acceleration(th, dth, ddth, c)
            F_W = obj.mass * (a_W - np.array([0.0, -GRAVITY]))
            F_S = np.einsum("nji,nj->ni", rot(th + surf.angle), F_W)  # R^T F
            margins = grasp_margins(F_S, obj.inertia * ddth, g["q1"], g["length"], mu)
            # no tip anywhere, except in the last solver interval before a roll begins (or
            # the first after it lands), where an end force goes to zero by design
            tip = margins[:, :2] / (obj.mass * GRAVITY)
            hand = np.zeros(len(t), dtype=bool)
            step = d / (task.samples - 1)  # the solver's sample interval
            if key == "g1" and "roll" in problem.contact_phases:
                hand = t >= start + d - step * (1.0 + 1e-9)
            if key == "g2":
                hand = t <= start + step * (1.0 + 1e-9)
            add(f"grasp[{key}].tip", -np.min(tip[~hand]), "tip")
            if np.any(hand):
                add(f"grasp[{key}].tip_at_handover", -np.min(tip[hand]), "tip")
            add(f"grasp[{key}].friction", -np.min(margins[:, 2:]) / (obj.mass * GRAVITY),
                "force")
            if key == "g1" and "roll" in problem.contact_phases and opts["roll_exact_onset"]:
                add("roll_onset", _onset_delay(problem, g, arm_state, start + d), "onset")
            need_mu = max(need_mu, float(np.max(np.abs(F_S[:, 0])
                                                / np.maximum(F_S[:, 1], 1e-12))))
            tau_obj = object_torque(point_position(th, c), F_W, obj.inertia * ddth)
            release = ("grasp", th[-1], dth[-1], g)
            cm_L = np.tile(c, (len(th), 1))
            phi_W = th + g["phi_L"]
        if task.obstacles:
            x_W = np.einsum("nij,nj->ni", rot(th), cm_L)
            V = np.einsum("nij,vj->nvi", rot(phi_W), obj.vertices) + x_W[:, None, :]
            add(f"obstacles[{key}]", obstacle_penetration(task.obstacles, V), "clearance")
        tau = inverse_dynamics(arm, dth, ddth, tau_obj, coulomb_sign=0.0)
        add(f"torque[{key}]", (np.max(np.abs(tau)) + arm.motor.coulomb - tau_lim)
            / arm.motor.peak_torque, "torque")
        start += d

    if not problem.has_flight:
        thT = arm_state(np.array([T]))[:, 0]
        if task.end_at_rest:
            add("end_at_rest.dtheta", abs(thT[1]), "velocity")
            add("end_at_rest.ddtheta", abs(thT[2]) / 10.0, "velocity")
    if task.theta_end is not None:
        thT = arm_state(np.array([T]))[0, 0]
        add("end_angle", max(task.theta_end[0] - thT, thT - task.theta_end[1]), "angle")

    if problem.has_flight:
        th_r, dth_r = release[1], release[2]
        x0, v0, phi0, w0 = release_state(release)
        tf = float(dur["flight"])
        xf, vf, phif, wf = flight_state(x0, v0, phi0, w0, tf)
        state = {"x": xf[0], "y": xf[1], "phi": phif, "dx": vf[0], "dy": vf[1], "dphi": wf}
        for k, val in problem.goal_values.items():
            unit = "position" if k in ("x", "y") else "angle" if k == "phi" else "velocity"
            add(f"release_goal.{k}", abs(state[k] - val), unit)
        if problem.catch is not None:
            A = opts["brake_fraction"] * arm.motor.peak_torque / arm.inertia
            t_bb, t1, a1 = bang_bang(th_r, dth_r, problem.catch["theta"], A)
            add("catch.time", t_bb + opts["catch_margin"] - tf, "time")
            if abs(dth_r) > 1e-6:
                add("catch.brake_first", 0.0 if np.sign(a1) != np.sign(dth_r) else
                    abs(problem.catch["theta"] - th_r), "angle")
            ts = np.linspace(0.0, tf, m_dense)[1:-1]
            tha, _, _ = bang_bang_profile(th_r, dth_r, problem.catch["theta"], A, ts)
            xs, _, phis, _ = flight_state(x0, v0, phi0, w0, ts)
            V = np.einsum("nij,vj->nvi", rot(phis), obj.vertices) + xs[:, None, :]
            VL = np.einsum("nji,nvj->nvi", rot(tha), V)  # into link frame
            worst = 0.0
            for sf in arm.surfaces:
                rel = VL - sf.start
                along = rel @ sf.tangent
                height = rel @ sf.normal
                over = (along >= 0) & (along <= sf.length) & (height > -arm.width)
                if np.any(over):
                    worst = max(worst, float(np.max(-height[over])))
            add("catch.clearance", worst, "clearance")
            c = problem.catch
            if c["flush"]:
                # flat landing: plastic line impact, impulse in the line contact's cone,
                # both ends approaching
                a_B, b_B = c["edge_B"]
                R = rot(phif)
                q1, q2 = R @ a_B, R @ b_B
                J = -obj.mass * vf
                J_S = np.array([J @ c["t_W"], J @ c["n_W"]])
                q1_S = np.array([q1 @ c["t_W"], q1 @ c["n_W"]])
                margins = grasp_margins(J_S, -obj.inertia * wf, q1_S, float(np.hypot(
                    *(b_B - a_B))), mu)
                add("catch.line_impact_cone", -np.min(margins) / obj.mass, "velocity")
                vn = [(vf + wf * perp(q)) @ c["n_W"] for q in (q1, q2)]
                add("catch.edge_approaches", max(vn), "velocity")
            else:
                # touchdown: sticking plastic impact at the landing vertex (impulse in the cone),
                # then turning towards the settling edge
                r = rot(phif) @ problem.catch["v_B"]
                v_c = vf + wf * perp(r)
                K = np.eye(2) / obj.mass + np.outer(perp(r), perp(r)) / obj.inertia
                J = -np.linalg.solve(K, v_c)
                Jn, Jt = J @ problem.catch["n_W"], J @ problem.catch["t_W"]
                add("catch.impact_cone", (abs(Jt) - mu * Jn) / obj.mass, "velocity")
                L_c = obj.inertia * wf + obj.mass * float(cross2(-r, vf))
                w_after = L_c / (obj.inertia + obj.mass * r @ r)
                add("catch.turns_to_settle", -problem.catch["turn"] * w_after, "velocity")
                alpha = float(cross2(r, [0.0, GRAVITY])) / (obj.rho ** 2 + r @ r)
                F = obj.mass * (np.array([0.0, GRAVITY]) - alpha * perp(r) + w_after ** 2 * r)
                Fn, Ft = F @ problem.catch["n_W"], F @ problem.catch["t_W"]
                add("catch.pivot_cone", (abs(Ft) - mu * Fn) / (obj.mass * GRAVITY), "force")
                # settling on the resting arm: pivot on the vertex until the edge lands
                D = obj.rho ** 2 + r @ r
                worst_cone, worst_w2 = 0.0, 0.0
                for frac in np.linspace(0.0, 0.999, 4 * density + 1)[1:]:
                    q = rot(c["phi_land"] + frac * (c["settle"] - c["psi"])) @ c["v_B"]
                    w2 = w_after ** 2 - 2 * GRAVITY * (-q[1] + r[1]) / D
                    al = q[0] * GRAVITY / D
                    F = obj.mass * (np.array([0.0, GRAVITY]) - al * perp(q) + w2 * q)
                    Fn, Ft = F @ c["n_W"], F @ c["t_W"]
                    worst_cone = max(worst_cone, (abs(Ft) - mu * Fn) / (obj.mass * GRAVITY))
                    worst_w2 = max(worst_w2, -w2)
                add("catch.settle_cone", worst_cone, "force")
                add("catch.settle_keeps_turning", worst_w2, "velocity")

    worst = sorted(checks, key=lambda c: -c["violation"] / c["tolerance"])
    feasible = all(c["violation"] <= c["tolerance"] for c in checks)
    return {"feasible": bool(feasible), "density": density, "required_mu": need_mu,
            "worst": worst[:5], "violations": [c for c in checks
                                               if c["violation"] > c["tolerance"]],
            "tolerances": dict(TOLERANCES)}
