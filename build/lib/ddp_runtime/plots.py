"""Figures every model gets: states and controls against time, and (when the specification has
kinematics) an animation and a strip of frames of the planar linkage. Only matplotlib's Agg
canvas (no display); every image is written atomically.

    plot_run(t, X, U, path, state_names=..., control_names=..., u_min=..., u_max=..., title=...)
    save_linkage_gif(t, P, path)      # P (S, k, 2): the model's points per row (Model.points)
    plot_linkage_frames(t, P, path)
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 110


def atomic_write(path, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` for a temp file next to ``path``, then move it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix or ".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; make the image readable like a normal file
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def save_png(fig: Figure, path, dpi: int = DPI) -> Path:
    FigureCanvasAgg(fig)  # make sure the figure has an Agg canvas
    return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))


def new_figure(**kwargs) -> Figure:
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig




class NoIdleDrawCanvas(FigureCanvasAgg):
    """Agg canvas whose ``draw_idle`` does nothing.

    FuncAnimation calls ``draw_idle`` after each frame update, and the writer's
    ``grab_frame`` then renders the figure again; with a plain Agg canvas that is
    two full renders per frame. Only the writer's render is needed.
    """

    def draw_idle(self, *args, **kwargs):  # noqa: D401 - matplotlib API
        pass


class FastPillowWriter(PillowWriter):
    """PillowWriter that palettises each frame on grab (fast octree, opaque RGB).

    The stock writer keeps RGBA frames and lets Pillow's GIF encoder quantise them
    at the end, which is the slowest part of writing a GIF of a few hundred frames.
    """

    def grab_frame(self, **savefig_kwargs):
        from PIL import Image

        super().grab_frame(**savefig_kwargs)
        im = self._frames[-1]
        self._frames[-1] = im.convert("RGB").quantize(colors=64, method=Image.Quantize.FASTOCTREE)


def gif_frame_indices(t, fps: float = 25) -> np.ndarray:
    """Rows of t shown in the GIF: nearest rows to t0, t0 + 1/fps, ..., up to t[-1] (duplicates dropped)."""
    t = np.asarray(t, dtype=float)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    dt = 1.0 / fps
    n = int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
    times = t[0] + dt * np.arange(n)
    idx = np.unique(nearest_rows(t, times))
    return idx


def nearest_rows(t: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the row of t nearest to each of times (t strictly increasing)."""
    hi = np.clip(np.searchsorted(t, times), 1, max(t.shape[0] - 1, 1))
    lo = hi - 1
    if t.shape[0] == 1:
        return np.zeros(times.shape, dtype=int)
    pick_hi = np.abs(t[hi] - times) < np.abs(times - t[lo])
    return np.where(pick_hi, hi, lo).astype(int)


def plot_run(t, X, U, path, *, state_names, control_names, state_units=None, control_units=None,
             u_min=None, u_max=None, title: str = "", success: bool | None = None) -> Path:
    """States (split into configuration and velocity panels when nx is even) and controls (with
    their bounds dashed) against time. t (S+1,), X (S+1, nx), U (S, nu) or (S+1, nu). Saves a PNG."""
    t = np.asarray(t, dtype=float)
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    nx = X.shape[1]
    groups = [list(range(nx // 2)), list(range(nx // 2, nx))] if nx % 2 == 0 and nx > 1 else [list(range(nx))]
    fig = new_figure(figsize=(7.5, 2.3 * (len(groups) + 1) + 0.4), layout="constrained")
    axes = fig.subplots(len(groups) + 1, 1, sharex=True)
    units = state_units or [""] * nx
    for ax, g in zip(axes, groups):
        for i in g:
            ax.plot(t, X[:, i], lw=1.2, label=f"{state_names[i]} [{units[i]}]" if units[i] else state_names[i])
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    ax = axes[-1]
    tu = t[: U.shape[0]]
    cu = control_units or [""] * U.shape[1]
    for j in range(U.shape[1]):
        line, = ax.step(tu, U[:, j], where="post", lw=1.2,
                        label=f"{control_names[j]} [{cu[j]}]" if cu[j] else control_names[j])
        for b in (u_min, u_max):
            if b is not None and np.isfinite(b[j]):
                ax.axhline(b[j], color=line.get_color(), ls="--", lw=0.8, alpha=0.7)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_xlabel("t [s]")
    if title or success is not None:
        verdict = "" if success is None else (" (success)" if success else " (failed)")
        fig.suptitle(f"{title}{verdict}", fontsize=11)
    return save_png(fig, path)


def _limits(P: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = P.reshape(-1, 2).min(axis=0), P.reshape(-1, 2).max(axis=0)
    pad = 0.1 * max(float((hi - lo).max()), 0.1)
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


def _style(ax, lims) -> None:
    ax.set_xlim(lims[0], lims[1])
    ax.set_ylim(lims[2], lims[3])
    ax.set_aspect("equal")
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_linkage_frames(t, P, path, *, n_frames: int = 8, title: str = "") -> Path:
    """A strip of n_frames drawings of the linkage P (S, k, 2) at evenly spaced times. Saves a PNG."""
    t = np.asarray(t, dtype=float)
    P = np.asarray(P, dtype=float)
    idx = nearest_rows(t, np.linspace(t[0], t[-1], n_frames))
    lims = _limits(P)
    fig = new_figure(figsize=(1.6 * n_frames, 2.2), layout="constrained")
    for k, i in enumerate(idx):
        ax = fig.add_subplot(1, n_frames, k + 1)
        _style(ax, lims)
        ax.plot(P[i, :, 0], P[i, :, 1], "-o", lw=2.0, ms=3.5, color="tab:blue")
        ax.set_title(f"{t[i]:.2f} s", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_png(fig, path)


def save_linkage_gif(t, P, path, *, fps: float = 25, title: str = "") -> Path:
    """Animated GIF of the linkage P (S, k, 2) (the model's kinematics), subsampled to fps."""
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"GIF path must end in .gif, got {path.name!r}")
    t = np.asarray(t, dtype=float)
    P = np.asarray(P, dtype=float)
    idx = gif_frame_indices(t, fps)
    fig = Figure(figsize=(4.2, 3.4))
    NoIdleDrawCanvas(fig)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.02, top=0.9 if title else 0.98)
    ax = fig.add_subplot()
    _style(ax, _limits(P))
    if title:
        ax.set_title(title, fontsize=9)
    (trace,) = ax.plot([], [], color="tab:green", lw=1.0, alpha=0.35)
    (links,) = ax.plot(P[idx[0], :, 0], P[idx[0], :, 1], "-o", lw=2.5, ms=4.0, color="tab:blue")
    label = ax.text(0.03, 0.96, "", transform=ax.transAxes, va="top", ha="left", fontsize=9, family="monospace")

    def update(k: int):
        i = idx[k]
        links.set_data(P[i, :, 0], P[i, :, 1])
        trace.set_data(P[: i + 1, -1, 0], P[: i + 1, -1, 1])
        label.set_text(f"t = {t[i]:5.2f} s")
        return links, trace, label

    anim = FuncAnimation(fig, update, frames=len(idx), interval=1000.0 / fps, blit=False, repeat=False)
    return atomic_write(path, lambda tmp: anim.save(tmp, writer=FastPillowWriter(fps=fps), dpi=80))
