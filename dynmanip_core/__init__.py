"""dynmanip_core: mechanics, planning, simulation and analysis for dynamic nonprehensile
manipulation with a one-joint arm (Lynch and Mason 1996), in Python on numpy and scipy (the
B-spline, the roll's RK4 integration and the NLP's per-sample and flight rows compiled with
numba).  This package never imports rclpy; the ROS 2 nodes live in ``dynmanip_ros``.

Modules: :mod:`.model` (records), :mod:`.config` (config/*.yaml), :mod:`.kinematics`,
:mod:`.contact` (friction cones), :mod:`.roll` (pin-joint roll), :mod:`.flight`,
:mod:`.motor`, :mod:`.bspline`, :mod:`.problem`, :mod:`.planner` and :mod:`.recheck` (the
NLP, the multi-start planner, the independent re-check), :mod:`.start_pool` (parallel
starts), :mod:`.plan_worker` (planning in a child process), :mod:`.plan` (plan files),
:mod:`.simulator` (hybrid simulator), :mod:`.plotting`, and the ``cli_*`` subcommands of the
``dynmanip`` command.

Conventions (DESIGN section 2): SI units and radians; world frame W with its origin on the
joint axis, x horizontal, y up, gravity g = (0, -9.81) m/s^2; the link frame L turns with the
arm; an object's body frame B has its origin at the centre of mass.

Glossary of the paper's symbols, as spelled in the code
--------------------------------------------------------
``theta``, ``dtheta``, ``ddtheta``
    arm angle (from W's x axis to L's, counter-clockwise), rate and acceleration:
    rad, rad/s, rad/s^2 (the paper's Theta).
``tau``, ``tau_obj``
    motor torque, and the part of it that the object needs (x_cm x F + I alpha), N m.
``J_total``
    inertia of link and rotor about the joint axis, kg m^2 (``Arm.inertia``).
``x``, ``y``, ``phi`` / ``dx``, ``dy``, ``dphi``
    the object's pose and twist in W: m, rad, m/s, rad/s.
``m``, ``rho``, ``I``
    object mass (kg), radius of gyration (m) and moment of inertia I = m rho^2 (kg m^2).
``mu``
    friction coefficient the planner requires (a design variable, paper section 5.1.1).
``mu_true``
    the real friction coefficient of the world (config/world.yaml), used only by the
    simulator to decide whether the object sticks, slips, rolls or flies.
``beta``
    angle of an arm surface's tangent in L, rad.
``s``, ``ds``
    arc length along a surface (m) of the contact (grasp: the flush edge's start vertex;
    roll: the pinned vertex), and its rate (m/s; nonzero only while slipping).
``psi``, ``dpsi``, ``ddpsi``
    the object's angle relative to the surface (phi = theta + beta + psi), its rate and
    acceleration; ``psi_min``/``psi_max`` are the roll bounds between which no other vertex
    enters the surface, ``psi_goal`` the angle at which a roll ends (an edge flush).
``r``
    vector from the object's centre of mass to the contact point, m.
``a``, ``alpha``
    accelerations: of the contact point on the arm minus gravity (the paper's
    a = Jdot theta' + J theta'' - g), and the object's angular acceleration, rad/s^2.
``a_roll``
    the object's acceleration (a_x, a_y, alpha) required by a rolling contact (paper
    section 5.1.2); ``A_r`` its cone's face normals: A_r^T a_roll <= 0.
``A_g``
    face normals (3 x 4) of a line contact's acceleration cone: A_g^T (a - g) <= 0 holds a
    dynamic grasp.
``F``, ``F_t``, ``F_n``, ``f1n``, ``f2n``
    contact force on the object (N), its tangential and normal parts in surface axes, and the
    normal forces at the two ends of a line contact.
``sigma``
    sliding friction ratio: F_t = sigma F_n with sigma = -mu_true sign(ds).
``omega``
    the object's angular velocity in W, dtheta + dpsi (rad/s).
phases ``g``, ``r``, ``f``
    the letters of a task's phase sequence: dynamic grasp, roll, free flight (tasks ``g``,
    ``rg``, ``gf``, ``grg``, ``grf``), with durations ``t_g1``, ``t_roll``, ``t_g2``,
    ``t_flight``.
modes
    the simulator's contact modes: ``grasp``, ``slip``, ``roll``, ``roll-slip``, ``flight``,
    ``landed`` (see :mod:`.simulator`).
"""

__all__ = ["UsageError"]


class UsageError(Exception):
    """Bad input to a ``dynmanip`` subcommand (a missing file, an unknown name, a value out
    of range).  The command line prints the message and exits with status 2; subcommands of
    both packages raise it."""
