"""Helpers of the ROS integration tests (test_ros_*.py): a client that talks to the suite
through its ROS interfaces only, and hand-built plans for tests that need no planner."""
from __future__ import annotations

import math

import numpy as np

from dynmanip_core.contact import edge_contact
from dynmanip_core.kinematics import point_acceleration, point_position
from dynmanip_core.model import GRAVITY
from dynmanip_core.motor import inverse_dynamics, object_torque
from dynmanip_core.plan import ArmTrajectory, ObjectTrajectory, Plan
from dynmanip_ros.client import SuiteClient

Client = SuiteClient

# The executor refuses to execute when /joint_states is older than joint_state_timeout
# (0.5 s in config/nodes.yaml).  The shared test host has stalled a whole process for 0.6
# to 0.7 s (the drive's servo loop logged it), which made that refusal answer a test about
# something else; the suites' fixtures allow 3 s.  test_ros_executor.py tests the refusal
# itself, with the drive's servo timer stopped.
STALL_TOLERANT = {"executor": {"joint_state_timeout": 3.0}}


def quintic(theta0, theta1, T, t):
    """Rest-to-rest quintic: (theta, dtheta, ddtheta) at t in [0, T]."""
    s = np.clip(t / T, 0.0, 1.0)
    d = theta1 - theta0
    th = theta0 + d * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    dth = d * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
    ddth = d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2
    return th, dth, ddth


def grasp_plan(library, task_name="carry", waypoints=((0.0, 0.0), (1.5, 0.3)), dt=1e-3,
               hold=0.3):
    """A hand-built plan: the task's object held in grasp on its surface while the arm
    goes through rest-to-rest quintics between (time, theta) waypoints, then rests ``hold``
    s.  Feed-forward = inverse dynamics with the object's load; the object trajectory is
    the grasped object's pose (what a planner would predict)."""
    task = library.tasks[task_name]
    arm, obj = library.arm, library.objects[task.object]
    pieces_t, pieces = [], []
    for (t0, th0), (t1, th1) in zip(waypoints[:-1], waypoints[1:]):
        t = np.arange(t0, t1, dt)
        pieces_t.append(t)
        pieces.append(quintic(th0, th1, t1 - t0, t - t0))
    t_end = waypoints[-1][0] + hold
    t_rest = np.arange(waypoints[-1][0], t_end + dt / 2, dt)
    pieces_t.append(t_rest)
    th_end = waypoints[-1][1]
    pieces.append((np.full_like(t_rest, th_end), np.zeros_like(t_rest), np.zeros_like(t_rest)))
    t = np.concatenate(pieces_t)
    th = np.concatenate([p[0] for p in pieces])
    dth = np.concatenate([p[1] for p in pieces])
    ddth = np.concatenate([p[2] for p in pieces])
    surf = arm.surface(task.contact.surface)
    g = edge_contact(obj, surf, task.contact.edge, task.contact.s)
    x = point_position(th, g["c_L"])
    a = point_acceleration(th, dth, ddth, g["c_L"])
    F = obj.mass * (a - np.array([0.0, -GRAVITY]))
    tau_obj = object_torque(x, F, obj.inertia * ddth)
    effort = inverse_dynamics(arm, dth, ddth, tau_obj)
    phi = th + g["phi_L"]
    v = np.gradient(x, t, axis=0)
    arm_traj = ArmTrajectory(t=t, theta=th, dtheta=dth, ddtheta=ddth, effort=effort,
                             phase=["g1"] * len(t))
    obj_traj = ObjectTrajectory(t=t, x=x[:, 0], y=x[:, 1], phi=phi, dx=v[:, 0], dy=v[:, 1],
                                dphi=dth, mode=["grasp"] * len(t))
    return Plan(task=task_name, success=True, message="hand-built", mu=0.5, arm=arm_traj,
                object=obj_traj, goal={"pose": [float(x[-1, 0]), float(x[-1, 1]),
                                                float(phi[-1])]})


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi
