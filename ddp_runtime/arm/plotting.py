"""Plots for closed-loop swing-up runs of a 2R planar arm (pendubot / acrobot).

Reproduces the layouts of the paper's figures:

* :func:`plot_mode_grid` -- Figures 4.2 / 4.4: a 2x2 grid, one panel per input
  mode, each panel three stacked axes sharing time (angles, speeds, torque).
* :func:`plot_frames_strip` -- Figures 4.3 / 4.5: a strip of arm snapshots.
* :func:`save_arm_gif` -- an animated GIF of the arm.
* :func:`plot_cost_history` -- DDP cost per iteration (semilogy).

Conventions: state rows are ``[q1, q2, qd1, qd2]`` (rad, rad/s), ``q1`` measured
from hanging straight down, ``q2`` relative to link 1; upright is ``q = (pi, 0)``.
The pivot is at the origin, y points up.

Only matplotlib's object API (``Figure`` + ``FigureCanvasAgg``) is used, so no
global pyplot state is touched and no GUI backend is needed.  Every file is
written atomically: rendered to a temporary file in the target directory, then
moved onto the target with :func:`os.replace`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure

from ..plots import FastPillowWriter, NoIdleDrawCanvas, atomic_write, gif_frame_indices, nearest_rows, new_figure, save_png

__all__ = [
    "RunCurves",
    "arm_points",
    "build_mode_grid_figure",
    "plot_mode_grid",
    "build_frames_strip_figure",
    "plot_frames_strip",
    "gif_frame_indices",
    "save_arm_gif",
    "build_cost_history_figure",
    "plot_cost_history",
    "DPI",
]

DPI = 110
_JOINT_COLORS = ("tab:blue", "tab:orange")
_LINK_COLORS = ("tab:blue", "tab:orange")


# --------------------------------------------------------------------------- validation


def _as_time(t, name: str = "t") -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of shape (S,), got shape {t.shape}")
    if t.shape[0] == 0:
        raise ValueError(f"{name} is empty: need at least one time step")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} contains non-finite values (NaN/inf)")
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        raise ValueError(f"{name} must be strictly increasing")
    return t


def _as_states(X, S: int, name: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 4:
        raise ValueError(
            f"{name} must have shape (S, 4) = [q1, q2, qd1, qd2] per row, got shape {X.shape}"
        )
    if X.shape[0] != S:
        raise ValueError(f"{name} has {X.shape[0]} rows but t has {S} entries; they must match")
    if np.isnan(X).any():
        rows = np.flatnonzero(np.isnan(X).any(axis=1))
        raise ValueError(
            f"{name} contains NaN (first at row {rows[0]}, {rows.size} row(s) affected)"
        )
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains infinite values")
    return X


def _as_controls(U, S: int, name: str = "U") -> np.ndarray:
    U = np.asarray(U, dtype=float)
    if U.ndim != 2 or U.shape[1] != 2:
        raise ValueError(f"{name} must have shape (S, 2) = [u1, u2] per row, got shape {U.shape}")
    if U.shape[0] != S:
        raise ValueError(f"{name} has {U.shape[0]} rows but t has {S} entries; they must match")
    # Only the last row may be non-finite (no control is applied after the final state).
    bad = ~np.isfinite(U[:-1])
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        raise ValueError(
            f"{name} contains non-finite values at row {row}; only the last row may be NaN"
        )
    return U


def _as_bound(b, name: str) -> np.ndarray:
    b = np.asarray(b, dtype=float)
    if b.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {b.shape}")
    if np.isnan(b).any():
        raise ValueError(f"{name} contains NaN; use -inf/inf for 'no bound'")
    return b


def _check_lengths(l1: float, l2: float) -> tuple[float, float]:
    l1, l2 = float(l1), float(l2)
    if not (math.isfinite(l1) and math.isfinite(l2) and l1 > 0 and l2 > 0):
        raise ValueError(f"link lengths must be positive and finite, got l1={l1}, l2={l2}")
    return l1, l2


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class RunCurves:
    """One closed-loop run, one row per control step.

    ``U``'s last row may be NaN. ``u_min``/``u_max`` are drawn as dashed lines on
    the torque axis where finite (use -inf/inf for "no bound").  ``actuated``
    optionally lists the actuated joint indices (0 = shoulder, 1 = elbow); when
    None they are inferred: a joint is shown if its torque is ever non-zero, or
    if it has a non-degenerate bound with at least one finite side.
    """

    label: str
    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    success: bool | None = None
    actuated: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        where = f"run {self.label!r}: "
        try:
            t = _as_time(self.t)
            S = t.shape[0]
            X = _as_states(self.X, S)
            U = _as_controls(self.U, S)
            u_min = _as_bound(self.u_min, "u_min")
            u_max = _as_bound(self.u_max, "u_max")
        except ValueError as exc:
            raise ValueError(where + str(exc)) from None
        if np.any(u_min > u_max):
            raise ValueError(where + f"u_min {u_min} exceeds u_max {u_max}")
        act = self.actuated
        if act is not None:
            act = tuple(int(j) for j in act)
            if not act or any(j not in (0, 1) for j in act) or len(set(act)) != len(act):
                raise ValueError(where + f"actuated must be distinct joint indices in {{0, 1}}, got {self.actuated}")
        for name, val in (("t", t), ("X", X), ("U", U), ("u_min", u_min), ("u_max", u_max), ("actuated", act)):
            object.__setattr__(self, name, val)

    def actuated_joints(self) -> tuple[int, ...]:
        if self.actuated is not None:
            return self.actuated
        U = np.where(np.isfinite(self.U), self.U, 0.0)
        joints = []
        for j in range(2):
            moves = bool(np.any(U[:, j] != 0.0))
            bounded = (self.u_min[j] < self.u_max[j]) and (
                math.isfinite(self.u_min[j]) or math.isfinite(self.u_max[j])
            )
            if moves or bounded:
                joints.append(j)
        return tuple(joints) if joints else (0, 1)


def arm_points(X, l1: float = 0.5, l2: float = 0.5) -> np.ndarray:
    """Pivot, elbow and tip positions, shape (S, 3, 2) (x, y), for states X (S, >=2)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    q1, q2 = X[:, 0], X[:, 1]
    P = np.zeros((X.shape[0], 3, 2))
    P[:, 1, 0] = l1 * np.sin(q1)
    P[:, 1, 1] = -l1 * np.cos(q1)
    P[:, 2, 0] = P[:, 1, 0] + l2 * np.sin(q1 + q2)
    P[:, 2, 1] = P[:, 1, 1] - l2 * np.cos(q1 + q2)
    return P


# --------------------------------------------------------------------------- file output


# --------------------------------------------------------------------------- mode grid


def _nearest_equivalent(target: float, value: float) -> float:
    """``target + 2*pi*k`` closest to ``value`` (an upright arm after a full spin is still upright)."""
    return target + 2.0 * math.pi * round((value - target) / (2.0 * math.pi))


def _panel_title(run: RunCurves) -> tuple[str, str]:
    if run.success is None:
        return run.label, "black"
    if run.success:
        return f"{run.label}  (success)", "darkgreen"
    return f"{run.label}  (failed)", "firebrick"


def _draw_run(axes, run: RunCurves) -> None:
    ax_q, ax_qd, ax_u = axes
    t, X, U = run.t, run.X, run.U

    for j in range(2):
        ax_q.plot(t, X[:, j], color=_JOINT_COLORS[j], lw=1.4, label=f"$q_{j + 1}$")
    q1_star = _nearest_equivalent(math.pi, X[-1, 0])
    q2_star = _nearest_equivalent(0.0, X[-1, 1])
    ax_q.axhline(q1_star, color=_JOINT_COLORS[0], ls=":", lw=1.0, gid="target_q1", label=r"$q_1^\star$")
    ax_q.axhline(q2_star, color=_JOINT_COLORS[1], ls=":", lw=1.0, gid="target_q2", label=r"$q_2^\star$")
    ax_q.set_ylabel("angle [rad]")

    for j in range(2):
        ax_qd.plot(t, X[:, 2 + j], color=_JOINT_COLORS[j], lw=1.4, label=rf"$\dot q_{j + 1}$")
    ax_qd.axhline(0.0, color="0.6", lw=0.6)
    ax_qd.set_ylabel("speed [rad/s]")

    for j in run.actuated_joints():
        u = np.where(np.isfinite(U[:, j]), U[:, j], np.nan)  # NaN -> gap in the line
        ax_u.plot(t, u, color=_JOINT_COLORS[j], lw=1.4, drawstyle="steps-post", label=f"$u_{j + 1}$")
        bound_labelled = False
        for side, b in (("min", run.u_min[j]), ("max", run.u_max[j])):
            if math.isfinite(b):
                ax_u.axhline(
                    b, color=_JOINT_COLORS[j], ls="--", lw=1.0, alpha=0.8, gid=f"bound_u{j + 1}_{side}",
                    label=None if bound_labelled else f"$u_{j + 1}$ bounds",
                )
                bound_labelled = True
    ax_u.margins(y=0.12)  # keep saturated torques off the frame edge
    ax_u.set_ylabel("torque [N m]")
    ax_u.set_xlabel("t [s]")

    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
        # Outside the data area, so a legend never hides the curves converging to the target.
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  fontsize=7, frameon=False, handlelength=1.6)
        ax.tick_params(labelsize=8)
    ax_q.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)


def build_mode_grid_figure(runs: Sequence[RunCurves], title: str = "", *, share_y: bool = False) -> Figure:
    """Figure for :func:`plot_mode_grid`.

    ``share_y=True`` gives the same y range to corresponding axes of all panels
    (off by default: an unconstrained run's torques can dwarf the bounded ones).

    Axes are created run by run, so ``fig.axes[3*i + k]`` is run ``i``'s angle
    (k=0), speed (k=1) and torque (k=2) axis.  ``fig.mode_grid_axes`` holds the
    same as a list of ``(ax_q, ax_qd, ax_u)`` tuples.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("runs is empty: need 1 to 4 RunCurves")
    if len(runs) > 4:
        raise ValueError(f"at most 4 runs fit the 2x2 grid, got {len(runs)}")
    for i, r in enumerate(runs):
        if not isinstance(r, RunCurves):
            raise ValueError(f"runs[{i}] is a {type(r).__name__}, expected RunCurves")

    # as many panels as runs: one run fills the figure (no blank 2x2 grid), 2 side by side, 3-4 in 2x2
    ncols = 1 if len(runs) == 1 else 2
    nrows = 1 if len(runs) <= 2 else 2
    fig = new_figure(figsize=(6.0 * ncols, 4.5 * nrows + (0.5 if nrows == 1 else 0.0)), layout="constrained")
    subfigs = np.atleast_1d(fig.subfigures(nrows, ncols, wspace=0.03, hspace=0.03))
    panels = []
    for i, run in enumerate(runs):
        sf = subfigs.flat[i]
        axes = sf.subplots(3, 1, sharex=True)
        text, color = _panel_title(run)
        sf.suptitle(text, fontsize=11, color=color, fontweight="bold")
        _draw_run(axes, run)
        for ax in axes[:-1]:
            ax.tick_params(labelbottom=False)
        panels.append(tuple(axes))
    if share_y and len(panels) > 1:
        for k in range(3):
            first = panels[0][k]
            for p in panels[1:]:
                p[k].sharey(first)
            first.autoscale_view(scalex=False)  # rescale over all siblings' data
    if title:
        fig.suptitle(title, fontsize=13)
    fig.mode_grid_axes = panels
    return fig


def plot_mode_grid(runs: Sequence[RunCurves], title: str, path, *, share_y: bool = False) -> Path:
    """Figures 4.2/4.4 layout: one panel per run (2x2 for 3-4 runs), each q / qd / u vs t. Saves a PNG."""
    fig = build_mode_grid_figure(runs, title, share_y=share_y)
    return save_png(fig, path)


# --------------------------------------------------------------------------- arm drawing


def _arm_limits(l1: float, l2: float) -> float:
    return 1.1 * (l1 + l2)


def _style_arm_axes(ax, lim: float) -> None:
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.axhline(0.0, color="0.85", lw=0.5, zorder=0)
    ax.plot([0, 0], [0, lim], color="0.7", ls=":", lw=0.8, zorder=0)  # upright reference


def _draw_arm(ax, P: np.ndarray, lw: float = 2.5, ms: float = 4.0):
    """Draw one arm configuration P (3, 2); returns the artists (link1, link2, joints)."""
    (link1,) = ax.plot(P[:2, 0], P[:2, 1], color=_LINK_COLORS[0], lw=lw, solid_capstyle="round")
    (link2,) = ax.plot(P[1:, 0], P[1:, 1], color=_LINK_COLORS[1], lw=lw, solid_capstyle="round")
    (joints,) = ax.plot(P[:, 0], P[:, 1], "o", color="k", ms=ms, zorder=3)
    return link1, link2, joints


def build_frames_strip_figure(t, X, *, l1: float = 0.5, l2: float = 0.5, n_frames: int = 10, title: str = "") -> Figure:
    t = _as_time(t)
    X = _as_states(X, t.shape[0])
    l1, l2 = _check_lengths(l1, l2)
    if int(n_frames) != n_frames or n_frames < 1:
        raise ValueError(f"n_frames must be a positive integer, got {n_frames}")
    n_frames = int(n_frames)

    times = np.linspace(t[0], t[-1], n_frames)
    idx = nearest_rows(t, times)
    P = arm_points(X[idx], l1, l2)
    lim = _arm_limits(l1, l2)

    fig = new_figure(figsize=(1.45 * n_frames + 0.3, 2.15 if title else 1.85), layout="constrained")
    axes = fig.subplots(1, n_frames, squeeze=False)[0]
    for ax, i, p in zip(axes, idx, P):
        _style_arm_axes(ax, lim)
        _draw_arm(ax, p, lw=2.0, ms=3.0)
        ax.set_xlabel(f"t = {t[i]:.2f} s", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.frame_indices = idx
    return fig


def plot_frames_strip(t, X, path, *, l1: float = 0.5, l2: float = 0.5, n_frames: int = 10, title: str = "") -> Path:
    """Figures 4.3/4.5 layout: n_frames snapshots of the arm at evenly spaced times. Saves a PNG."""
    fig = build_frames_strip_figure(t, X, l1=l1, l2=l2, n_frames=n_frames, title=title)
    return save_png(fig, path)


def save_arm_gif(t, X, path, *, l1: float = 0.5, l2: float = 0.5, fps: float = 25, title: str = "") -> Path:
    """Animated GIF of the arm, rows subsampled to ``fps``, with time label and a faint tip trace."""
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"GIF path must end in .gif, got {path.name!r}")
    t = _as_time(t)
    X = _as_states(X, t.shape[0])
    l1, l2 = _check_lengths(l1, l2)
    idx = gif_frame_indices(t, fps)
    P = arm_points(X, l1, l2)
    lim = _arm_limits(l1, l2)

    # Fixed margins, no layout engine: re-running a layout engine on every frame is the
    # dominant cost of the animation.
    fig = Figure(figsize=(3.6, 3.9 if title else 3.6))
    NoIdleDrawCanvas(fig)
    top = 1.0 - (0.3 / 3.9 if title else 0.02)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=top)
    ax = fig.add_subplot()
    _style_arm_axes(ax, lim)
    if title:
        ax.set_title(title, fontsize=10)
    (trace,) = ax.plot([], [], color="tab:green", lw=1.0, alpha=0.35)
    link1, link2, joints = _draw_arm(ax, P[idx[0]])
    label = ax.text(0.03, 0.96, "", transform=ax.transAxes, va="top", ha="left", fontsize=9, family="monospace")

    def update(k: int):
        i = idx[k]
        p = P[i]
        link1.set_data(p[:2, 0], p[:2, 1])
        link2.set_data(p[1:, 0], p[1:, 1])
        joints.set_data(p[:, 0], p[:, 1])
        trace.set_data(P[: i + 1, 2, 0], P[: i + 1, 2, 1])
        label.set_text(f"t = {t[i]:5.2f} s")
        return trace, link1, link2, joints, label

    anim = FuncAnimation(fig, update, frames=len(idx), interval=1000.0 / fps, blit=False, repeat=False)
    writer = FastPillowWriter(fps=fps)

    def write(tmp: str) -> None:
        # PillowWriter infers the format from the extension: keep a .gif suffix on the temp file.
        anim.save(tmp, writer=writer, dpi=80)

    return atomic_write(path, write)


# --------------------------------------------------------------------------- cost history


def build_cost_history_figure(histories: Mapping[str, Sequence[float]], *, title: str = "") -> Figure:
    if not histories:
        raise ValueError("histories is empty: need at least one label -> costs")
    cleaned = {}
    for label, h in histories.items():
        h = np.asarray(h, dtype=float)
        if h.ndim != 1 or h.size == 0:
            raise ValueError(f"history {label!r} must be a non-empty 1-D sequence, got shape {h.shape}")
        if np.isnan(h).all():
            raise ValueError(f"history {label!r} has no finite values")
        cleaned[label] = np.where(np.isfinite(h), h, np.nan)

    all_vals = np.concatenate([h[np.isfinite(h)] for h in cleaned.values()])
    log = bool(np.all(all_vals > 0))

    fig = new_figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    for label, h in cleaned.items():
        ax.plot(np.arange(h.size), h, marker="o", ms=3, lw=1.3, label=str(label))
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost" if log else "cost (linear: non-positive values present)")
    ax.grid(True, which="both", lw=0.4, alpha=0.5)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def plot_cost_history(histories: Mapping[str, Sequence[float]], path, *, title: str = "") -> Path:
    """semilogy of cost per iteration, one line per label (linear axis if any cost <= 0). Saves a PNG."""
    fig = build_cost_history_figure(histories, title=title)
    return save_png(fig, path)
