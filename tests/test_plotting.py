"""Tests for ddp_runtime.plotting (synthetic trajectories only; fast)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from PIL import Image

from ddp_runtime.arm.plotting import (
    RunCurves,
    arm_points,
    build_cost_history_figure,
    build_frames_strip_figure,
    build_mode_grid_figure,
    gif_frame_indices,
    plot_cost_history,
    plot_frames_strip,
    plot_mode_grid,
    save_arm_gif,
)

INF = np.inf


def _trajectory(S: int = 101, T: float = 1.0, actuated: int = 0):
    """Smooth made-up swing from q = (0, 0) to upright (pi, 0); last torque row NaN."""
    t = np.linspace(0.0, T, S)
    s = t / T
    smooth = 10 * s**3 - 15 * s**4 + 6 * s**5
    q1 = math.pi * smooth
    q2 = 0.8 * np.sin(2 * math.pi * s) * (1 - s)
    X = np.stack([q1, q2, np.gradient(q1, t), np.gradient(q2, t)], axis=1)
    U = np.zeros((S, 2))
    U[:, actuated] = 2.5 * np.sin(6 * t)
    U[-1] = np.nan
    return t, X, U


def _run(label="box-QP", *, bound=2.0, actuated=0, success=True, S=101):
    t, X, U = _trajectory(S, actuated=actuated)
    u_min = np.array([-INF, -INF])
    u_max = np.array([INF, INF])
    u_min[actuated], u_max[actuated] = -bound, bound
    return RunCurves(label, t, X, U, u_min, u_max, success)


def _bound_gids(ax):
    return sorted(l.get_gid() for l in ax.get_lines() if (l.get_gid() or "").startswith("bound"))


def _assert_png(path, min_w=100, min_h=100):
    assert path.is_file() and path.stat().st_size > 0
    with Image.open(path) as im:
        assert im.format == "PNG"
        im.verify()
    with Image.open(path) as im:
        assert im.width >= min_w and im.height >= min_h
    # atomic write leaves no temporary files behind
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []


# ----------------------------------------------------------------------------- kinematics


def test_arm_points_hanging_and_upright():
    P = arm_points(np.array([[0.0, 0.0, 0, 0], [math.pi, 0.0, 0, 0], [math.pi / 2, -math.pi / 2, 0, 0]]), 0.5, 0.3)
    np.testing.assert_allclose(P[0], [[0, 0], [0, -0.5], [0, -0.8]], atol=1e-12)
    np.testing.assert_allclose(P[1], [[0, 0], [0, 0.5], [0, 0.8]], atol=1e-12)
    np.testing.assert_allclose(P[2], [[0, 0], [0.5, 0], [0.5, -0.3]], atol=1e-12)


# ----------------------------------------------------------------------------- mode grid


def test_mode_grid_has_four_panels_of_three_axes(tmp_path):
    runs = [_run("unconstrained", bound=INF, success=True), _run("clamped", success=False),
            _run("box-QP", success=True), _run("acrobot", actuated=1, success=None)]
    fig = build_mode_grid_figure(runs, "grid")
    assert len(fig.axes) == 12
    assert len(fig.mode_grid_axes) == 4 and all(len(p) == 3 for p in fig.mode_grid_axes)
    assert len(fig.subfigs) == 4
    titles = [sf._suptitle.get_text() for sf in fig.subfigs]
    assert "(success)" in titles[0] and "(failed)" in titles[1] and titles[3] == "acrobot"
    # axes within a panel share t
    for ax_q, ax_qd, ax_u in fig.mode_grid_axes:
        assert ax_q.get_shared_x_axes().joined(ax_q, ax_u)
        assert ax_qd.get_shared_x_axes().joined(ax_qd, ax_u)
        assert "rad" in ax_q.get_ylabel() and "rad/s" in ax_qd.get_ylabel() and "N m" in ax_u.get_ylabel()
        assert ax_u.get_xlabel() == "t [s]"
    # upright targets drawn as dotted lines at pi and 0
    ax_q = fig.mode_grid_axes[0][0]
    targets = {l.get_gid(): l for l in ax_q.get_lines() if (l.get_gid() or "").startswith("target")}
    assert set(targets) == {"target_q1", "target_q2"}
    assert targets["target_q1"].get_ydata()[0] == pytest.approx(math.pi)
    assert targets["target_q2"].get_ydata()[0] == pytest.approx(0.0)
    assert targets["target_q1"].get_linestyle() == ":"

    out = plot_mode_grid(runs, "Pendubot swing-up", tmp_path / "sub" / "dir" / "grid.png")
    assert out == tmp_path / "sub" / "dir" / "grid.png"
    _assert_png(out, 800, 600)


def test_mode_grid_bounds_drawn_only_where_finite():
    runs = [_run("unbounded", bound=INF), _run("bounded", bound=2.0),
            _run("acrobot", actuated=1, bound=1.5)]
    t, X, U = _trajectory()
    U[:, 1] = 0.3 * np.cos(t)  # fully actuated, u1 bounded above only, u2 unbounded
    U[-1] = np.nan
    runs.append(RunCurves("full", t, X, U, np.array([-INF, -INF]), np.array([1.0, INF])))
    fig = build_mode_grid_figure(runs, "")
    u_axes = [p[2] for p in fig.mode_grid_axes]
    assert _bound_gids(u_axes[0]) == []
    assert _bound_gids(u_axes[1]) == ["bound_u1_max", "bound_u1_min"]
    assert _bound_gids(u_axes[2]) == ["bound_u2_max", "bound_u2_min"]
    assert _bound_gids(u_axes[3]) == ["bound_u1_max"]
    ys = {l.get_gid(): l.get_ydata()[0] for l in u_axes[1].get_lines() if l.get_gid()}
    assert ys["bound_u1_min"] == -2.0 and ys["bound_u1_max"] == 2.0
    for ax in u_axes[1:3]:
        assert all(l.get_linestyle() == "--" for l in ax.get_lines() if (l.get_gid() or "").startswith("bound"))


def test_mode_grid_target_follows_equivalent_upright_and_share_y():
    t, X, U = _trajectory()
    Xm = X.copy()
    Xm[:, [0, 2]] *= -1  # swings up the other way, to q1 = -pi (same upright pose)
    mirrored = RunCurves("mirror", t, Xm, U, [-2.0, -INF], [2.0, INF])
    runs = [_run("up", bound=5.0), mirrored]
    fig = build_mode_grid_figure(runs, "")
    ys = {l.get_gid(): l.get_ydata()[0] for l in fig.mode_grid_axes[1][0].get_lines() if l.get_gid()}
    assert ys["target_q1"] == pytest.approx(-math.pi)
    # independent y ranges by default; shared (covering every panel's data) on request
    assert fig.mode_grid_axes[0][0].get_ylim() != fig.mode_grid_axes[1][0].get_ylim()
    fig = build_mode_grid_figure(runs, "", share_y=True)
    for k in range(3):
        lims = {p[k].get_ylim() for p in fig.mode_grid_axes}
        assert len(lims) == 1
    lo, hi = fig.mode_grid_axes[0][0].get_ylim()
    assert lo < -math.pi and hi > math.pi
    lo, hi = fig.mode_grid_axes[0][2].get_ylim()
    assert lo < -5.0 and hi > 5.0


def test_mode_grid_shows_only_actuated_torques():
    fig = build_mode_grid_figure([_run("pendubot", actuated=0), _run("acrobot", actuated=1)], "")
    labels = [[l.get_label() for l in p[2].get_lines() if not l.get_label().startswith("_")
               and not (l.get_gid() or "").startswith("bound")] for p in fig.mode_grid_axes]
    assert labels == [["$u_1$"], ["$u_2$"]]


def test_mode_grid_fewer_runs_and_nan_last_row(tmp_path):
    fig = build_mode_grid_figure([_run("only")], "one")
    assert len(fig.axes) == 3
    # the NaN in the last row of U is skipped (plotted as a gap), not an error
    u_line = fig.mode_grid_axes[0][2].get_lines()[0]
    assert np.isnan(u_line.get_ydata()[-1]) and np.isfinite(u_line.get_ydata()[:-1]).all()
    _assert_png(plot_mode_grid([_run("a"), _run("b")], "two", tmp_path / "two.png"))


def test_mode_grid_rejects_bad_input():
    with pytest.raises(ValueError, match="empty"):
        build_mode_grid_figure([], "")
    with pytest.raises(ValueError, match="at most 4"):
        build_mode_grid_figure([_run()] * 5, "")
    with pytest.raises(ValueError, match="expected RunCurves"):
        build_mode_grid_figure([object()], "")


def test_runcurves_validation_messages():
    t, X, U = _trajectory()
    lo, hi = np.array([-1.0, -INF]), np.array([1.0, INF])
    with pytest.raises(ValueError, match=r"X must have shape \(S, 4\)"):
        RunCurves("r", t, X[:, :3], U, lo, hi)
    with pytest.raises(ValueError, match="X has 100 rows but t has 101"):
        RunCurves("r", t, X[:-1], U, lo, hi)
    with pytest.raises(ValueError, match=r"U must have shape \(S, 2\)"):
        RunCurves("r", t, X, U[:, :1], lo, hi)
    with pytest.raises(ValueError, match="U has 100 rows"):
        RunCurves("r", t, X, U[:-1], lo, hi)
    with pytest.raises(ValueError, match=r"t must be a 1-D array"):
        RunCurves("r", t[:, None], X, U, lo, hi)
    with pytest.raises(ValueError, match="strictly increasing"):
        RunCurves("r", t[::-1], X, U, lo, hi)
    with pytest.raises(ValueError, match=r"u_min must have shape \(2,\)"):
        RunCurves("r", t, X, U, np.array([-1.0]), hi)
    with pytest.raises(ValueError, match="u_min .* exceeds u_max"):
        RunCurves("r", t, X, U, hi, lo)
    with pytest.raises(ValueError, match="u_max contains NaN"):
        RunCurves("r", t, X, U, lo, np.array([np.nan, 1.0]))
    Xn = X.copy()
    Xn[40, 2] = np.nan
    with pytest.raises(ValueError, match=r"run 'r': X contains NaN \(first at row 40"):
        RunCurves("r", t, Xn, U, lo, hi)
    Un = U.copy()
    Un[10, 0] = np.nan
    with pytest.raises(ValueError, match="U contains non-finite values at row 10; only the last row"):
        RunCurves("r", t, X, Un, lo, hi)
    # NaN in the last row of U is fine, and arrays are stored as float ndarrays
    r = RunCurves("r", list(t), X.tolist(), U, [-1, -INF], [1, INF])
    assert isinstance(r.t, np.ndarray) and r.X.shape == (101, 4) and r.u_min.dtype == float


# ----------------------------------------------------------------------------- frames strip


def test_frames_strip(tmp_path):
    t, X, _ = _trajectory()
    fig = build_frames_strip_figure(t, X, n_frames=6, title="strip")
    assert len(fig.axes) == 6
    np.testing.assert_array_equal(fig.frame_indices, [0, 20, 40, 60, 80, 100])
    assert [ax.get_xlabel() for ax in fig.axes] == [f"t = {x:.2f} s" for x in (0, 0.2, 0.4, 0.6, 0.8, 1.0)]
    lims = {(ax.get_xlim(), ax.get_ylim()) for ax in fig.axes}
    assert len(lims) == 1  # same limits everywhere
    assert all(ax.get_aspect() == 1.0 for ax in fig.axes)
    out = plot_frames_strip(t, X, tmp_path / "strips" / "strip.png", l1=0.4, l2=0.6, n_frames=10, title="swing-up")
    _assert_png(out, 800, 100)
    with Image.open(out) as im:
        assert im.width > 4 * im.height  # a horizontal strip


def test_frames_strip_rejects_bad_input(tmp_path):
    t, X, _ = _trajectory()
    Xn = X.copy()
    Xn[5, 0] = np.nan
    with pytest.raises(ValueError, match="X contains NaN"):
        plot_frames_strip(t, Xn, tmp_path / "x.png")
    with pytest.raises(ValueError, match=r"X must have shape \(S, 4\)"):
        plot_frames_strip(t, X[:, :2], tmp_path / "x.png")
    with pytest.raises(ValueError, match="n_frames"):
        plot_frames_strip(t, X, tmp_path / "x.png", n_frames=0)
    with pytest.raises(ValueError, match="link lengths"):
        plot_frames_strip(t, X, tmp_path / "x.png", l1=-1.0)
    assert not (tmp_path / "x.png").exists()


# ----------------------------------------------------------------------------- GIF


def test_gif_frame_indices_subsample():
    t = np.arange(501) * 0.01  # 100 Hz, 5 s
    idx = gif_frame_indices(t, 25)
    assert len(idx) == 126 and idx[0] == 0 and idx[-1] == 500
    np.testing.assert_array_equal(np.diff(idx), 4)
    assert len(gif_frame_indices(t[:101], 10)) == 11
    # asking for more fps than the data has gives every row once
    assert len(gif_frame_indices(t[:11], 1000)) == 11


def test_save_arm_gif(tmp_path):
    t, X, _ = _trajectory(S=101, T=1.0)  # 100 Hz, 1 s
    out = save_arm_gif(t, X, tmp_path / "anim" / "arm.gif", fps=20, title="arm")
    assert out.is_file() and out.stat().st_size > 0
    expected = len(gif_frame_indices(t, 20))
    assert expected == 21
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == expected
        assert im.width > 100 and im.height > 100
        assert im.info.get("duration") == 50
    assert [p.name for p in out.parent.iterdir()] == ["arm.gif"]


def test_save_arm_gif_rejects_bad_input(tmp_path):
    t, X, _ = _trajectory()
    Xn = X.copy()
    Xn[-1, 3] = np.nan
    with pytest.raises(ValueError, match="X contains NaN"):
        save_arm_gif(t, Xn, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="must end in .gif"):
        save_arm_gif(t, X, tmp_path / "a.png")
    with pytest.raises(ValueError, match="fps"):
        save_arm_gif(t, X, tmp_path / "a.gif", fps=0)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- cost history


def test_cost_history(tmp_path):
    hist = {"box-QP": np.logspace(3, 0, 30), "clamped": [1000.0, 400.0, 300.0, 290.0]}
    fig = build_cost_history_figure(hist, title="cost")
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    assert [l.get_label() for l in ax.get_lines()] == ["box-QP", "clamped"]
    assert ax.get_xlabel() == "iteration"
    _assert_png(plot_cost_history(hist, tmp_path / "c" / "cost.png", title="DDP cost"))
    # non-positive costs cannot be shown on a log axis: falls back to linear
    assert build_cost_history_figure({"a": [1.0, 0.0, -1.0]}).axes[0].get_yscale() == "linear"
    with pytest.raises(ValueError, match="histories is empty"):
        plot_cost_history({}, tmp_path / "e.png")
    with pytest.raises(ValueError, match="history 'bad' must be a non-empty 1-D"):
        plot_cost_history({"bad": []}, tmp_path / "e.png")


# ----------------------------------------------------------------------------- atomic write


def test_existing_file_replaced_atomically(tmp_path):
    target = tmp_path / "grid.png"
    target.write_bytes(b"old")
    plot_mode_grid([_run()], "x", target)
    with Image.open(target) as im:
        assert im.format == "PNG"
    assert sorted(os.listdir(tmp_path)) == ["grid.png"]


def test_failed_render_leaves_target_untouched(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    target = tmp_path / "cost.png"
    target.write_bytes(b"old")

    def boom(self, *a, **k):
        with open(a[0], "wb") as f:
            f.write(b"partial")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(Figure, "savefig", boom)
    with pytest.raises(RuntimeError, match="interrupted"):
        plot_cost_history({"a": [3.0, 2.0, 1.0]}, target)
    assert target.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["cost.png"]
