"""The paper-style figure of a plan: arm and object angles against time with the phases
marked, the feed-forward torque, and a strip of arm-and-object snapshots (cf. the paper's
Figures 5, 7, 9 and 12)."""
from __future__ import annotations

import numpy as np
from matplotlib.patches import Polygon as PolygonPatch

from .model import rot
from .plotting import MODE_COLORS, mode_legend, new_figure, save


def _phase_intervals(plan):
    return [(ph["mode"], ph["start"], ph["end"]) for ph in plan.phases]


def plot_plan(plan, library, path, n_frames: int = 8):
    """Draw ``plan`` (a successful Plan) to a PNG at ``path``; returns the path."""
    if not plan.success or plan.arm is None:
        raise ValueError(f"plan {plan.task!r} has no trajectory to draw: {plan.message}")
    arm, o = plan.arm, plan.object
    task = library.tasks.get(plan.task)
    obj_name = task.object if task is not None else library.sequences[plan.task].object
    obj = library.objects[obj_name]
    fig, axes = new_figure(3, width=10.0, height_per_row=2.4)
    ax0, ax1, ax2 = axes
    modes = set()
    for ax in (ax0, ax1):
        for mode, t0, t1 in _phase_intervals(plan):
            ax.axvspan(t0, t1, color=MODE_COLORS.get(mode, "#eeeeee"), alpha=0.35, lw=0)
            modes.add(mode)
    ax0.plot(arm.t, np.degrees(arm.theta), "k", lw=1.5, label="arm angle (ARMPOS)")
    obj_rel = np.interp(o.t, arm.t, arm.theta)
    ax0.plot(o.t, np.degrees(np.unwrap(o.phi) - obj_rel), "C3", lw=1.2,
             label="object angle relative to arm (OBJPOS)")
    ax0.set_ylabel("angle, deg")
    ax0.legend(handles=ax0.get_legend_handles_labels()[0] + mode_legend(modes), fontsize=7,
               loc="best", ncol=2)
    ax0.set_title(f"{plan.task}: mu {plan.mu:.3f}, "
                  f"{plan.solver.get('iterations', 0)} iterations, "
                  f"{plan.solver.get('time', 0.0):.2f} s")
    ax1.plot(arm.t, arm.effort, "C0", lw=1.2, label="feed-forward torque")
    peak = library.arm.motor.peak_torque
    ax1.axhline(peak, color="C0", ls="--", lw=0.8)
    ax1.axhline(-peak, color="C0", ls="--", lw=0.8)
    ax1.set_ylabel("torque, N m")
    ax1.set_xlabel("t, s")
    ax1.tick_params(labelbottom=True)  # the shared third axis is replaced by the strip
    ax1.legend(fontsize=7)
    # snapshot strip: frames side by side, each in world coordinates, shifted in x
    ax2.remove()
    ax2 = fig.add_subplot(3, 1, 3)
    t_end = o.t[-1]
    frames = np.linspace(0.0, t_end, n_frames)
    outline = library.arm.outline()
    spacing = 1.6
    for i, tf in enumerate(frames):
        dx = i * spacing
        th = float(arm.sample(tf)[0])
        R = rot(th)
        link = (R @ outline.T).T + [dx, 0.0]
        ax2.add_patch(PolygonPatch(link, closed=True, fc="#b0b0b0", ec="k", lw=0.6))
        for sf in library.arm.surfaces:
            seg = (R @ np.stack([sf.start, sf.end]).T).T + [dx, 0.0]
            ax2.plot(seg[:, 0], seg[:, 1], "k", lw=1.2)
        k = min(np.searchsorted(o.t, tf), len(o.t) - 1)
        V = (rot(o.phi[k]) @ obj.vertices.T).T + [o.x[k] + dx, o.y[k]]
        ax2.add_patch(PolygonPatch(V, closed=True, fc=MODE_COLORS.get(o.mode[k], "#dddddd"),
                                   ec="C3", lw=1.0))
        ax2.text(dx, -0.75, f"{tf:.2f} s\n{o.mode[k]}", ha="center", fontsize=7)
    ax2.set_aspect("equal")
    ax2.set_xlim(-0.8, (n_frames - 1) * spacing + 0.8)
    ax2.set_ylim(-0.9, 0.8)
    ax2.axis("off")
    return save(fig, path)
