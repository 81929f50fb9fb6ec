"""Figures of simulations (and, later, plans) as PNG files.

Uses matplotlib's object-oriented API on the Agg canvas (no pyplot, no display, no global
backend switch), so it runs headless and inside ROS nodes.

- :func:`plot_simulation`: arm and object angles over time, the object's position, contact
  modes as coloured bands, mode changes marked.
- ``plot_plan`` (to come) will draw a plan with the same helpers: :data:`MODE_COLORS`,
  :func:`new_figure`, :func:`shade_modes`, :func:`mark_events`, :func:`save`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

MODE_COLORS = {
    "grasp": "#4c9f70",
    "slip": "#e0a030",
    "roll": "#4a7fc1",
    "roll-slip": "#9b59b6",
    "flight": "#d9d9d9",
    "landed": "#c0392b",
    "rest": "#a6d8b8",
}
"""Band colour of each contact mode (simulator modes, plus a plan's ``rest``)."""


def new_figure(rows: int, width: float = 9.0, height_per_row: float = 2.6):
    """A figure with ``rows`` stacked axes sharing the time axis: (figure, [axes])."""
    fig = Figure(figsize=(width, height_per_row * rows + 0.6), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def shade_modes(ax, intervals, alpha: float = 0.35) -> set:
    """Shade (mode, t_start, t_end) intervals as vertical bands; returns the modes drawn."""
    seen = set()
    for mode, t0, t1 in intervals:
        ax.axvspan(t0, t1, color=MODE_COLORS.get(mode, "#eeeeee"), alpha=alpha, lw=0,
                   zorder=0)
        seen.add(mode)
    return seen


def mark_events(ax, events, label: bool = True, max_labels: int = 12):
    """Vertical lines at the events' times; the first ``max_labels`` get a short label."""
    for i, ev in enumerate(events):
        ax.axvline(ev.t, color="k", lw=0.7, ls=":", zorder=1)
        if label and i < max_labels:
            ax.annotate(f"{ev.to_mode}", xy=(ev.t, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -2), textcoords="offset points", rotation=90, va="top",
                        ha="left", fontsize=7)


def mode_legend(modes):
    """Legend handles for the mode bands, in a fixed order."""
    return [Patch(color=MODE_COLORS[m], alpha=0.5, label=m) for m in MODE_COLORS if m in modes]


def save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path


def _sample_motion(arm_motion, t):
    if arm_motion is None:
        return None
    if hasattr(arm_motion, "sample"):
        return np.asarray(arm_motion.sample(t)[0], dtype=float)
    return np.array([float(arm_motion(tt)[0]) for tt in t])


def plot_simulation(result, path, arm_motion=None, title: str = "dynmanip simulation") -> Path:
    """Draw a :class:`~dynmanip_core.simulator.SimResult` to a PNG file.

    Top: arm angle theta (the simulated arm, and ``arm_motion`` dashed if given: a callable
    t -> (theta, ...) or an ArmTrajectory), the object's angle phi and its angle relative to
    the link phi - theta.  Bottom: the object's position x, y.  Both panels shade the contact
    modes and mark every event.  Returns the path written.
    """
    t = np.asarray(result.t)
    fig, (ax_angle, ax_pos) = new_figure(2)
    modes = shade_modes(ax_angle, result.mode_intervals())
    shade_modes(ax_pos, result.mode_intervals())
    lines = []
    if result.theta is not None:
        lines += ax_angle.plot(t, result.theta, color="k", lw=1.4, label="arm theta")
    planned = _sample_motion(arm_motion, t)
    if planned is not None:
        lines += ax_angle.plot(t, planned, color="k", lw=1.0, ls="--", label="planned theta")
    lines += ax_angle.plot(t, result.phi, color="#c0392b", lw=1.4, label="object phi")
    if result.theta is not None:
        lines += ax_angle.plot(t, np.asarray(result.phi) - np.asarray(result.theta),
                               color="#2471a3", lw=1.0, label="phi - theta")
    ax_angle.set_ylabel("angle (rad)")
    ax_angle.set_title(title)
    mark_events(ax_angle, result.events)
    mark_events(ax_pos, result.events, label=False)
    ax_angle.legend(handles=lines + mode_legend(modes), loc="upper left", fontsize=7, ncol=2,
                    framealpha=0.8)
    l2 = ax_pos.plot(t, result.x, color="#117a65", lw=1.3, label="object x")
    l2 += ax_pos.plot(t, result.y, color="#b9770e", lw=1.3, label="object y")
    ax_pos.set_ylabel("position (m)")
    ax_pos.set_xlabel("time (s)")
    ax_pos.legend(handles=l2, loc="upper left", fontsize=7)
    for ax in (ax_angle, ax_pos):
        ax.grid(True, lw=0.3)
        ax.set_xlim(t[0], t[-1])
    return save(fig, path)
