"""Figures of robustness campaigns and sweeps (robustness.json / sweep.json reports)."""
from __future__ import annotations

from pathlib import Path

import numpy as np



def plot_campaign(report: dict, path) -> Path:
    """robustness.png: t_upright histogram (successful runs), final joint error histogram, and
    the success rate with its 95 % Wilson interval."""
    SUCCESS_Q_TOL = 0.1  # rad: the arm's task (codegen/models/arm2r.py success_tol)
    from .plots import new_figure as _new_figure, save_png as _save_png
    fig = _new_figure(figsize=(12, 3.8), layout="constrained")
    a1, a2, a3 = fig.subplots(1, 3, width_ratios=(1, 1, 0.5))
    runs = report["per_run"]
    t_up = [r["t_upright"] for r in runs if r["success"] and r["t_upright"] is not None]
    if t_up:
        a1.hist(t_up, bins=min(20, max(5, len(t_up) // 2)), color="tab:blue", edgecolor="white")
    else:
        a1.text(0.5, 0.5, "no successful run", ha="center", va="center", transform=a1.transAxes)
    a1.set_xlabel("t_upright [s]")
    a1.set_ylabel("runs")
    a1.set_title("time to stay upright (successful runs)")
    err = np.array([r["final_q_error"] for r in runs if r["final_q_error"] is not None], dtype=float)
    if err.size:
        e = np.maximum(err, 1e-8)
        bins = np.logspace(np.floor(np.log10(e.min())), np.ceil(np.log10(max(e.max(), SUCCESS_Q_TOL))) + 1e-9, 25)
        ok = np.array([r["success"] for r in runs if r["final_q_error"] is not None])
        a2.hist([e[ok], e[~ok]], bins=bins, stacked=True, color=["tab:green", "tab:red"],
                label=["success", "failure"], edgecolor="white")
        a2.axvline(SUCCESS_Q_TOL, color="k", ls="--", lw=1, label=f"tolerance {SUCCESS_Q_TOL} rad")
        a2.set_xscale("log")
        a2.legend(fontsize=8)
    else:
        a2.text(0.5, 0.5, "no final error", ha="center", va="center", transform=a2.transAxes)
    a2.set_xlabel("final max |joint error| [rad]")
    a2.set_title("final error to upright")
    rate, (lo, hi) = report["success_rate"], report["success_rate_ci95"]
    a3.bar([0], [rate], color="tab:green", width=0.6)
    a3.errorbar([0], [rate], yerr=[[rate - lo], [hi - rate]], color="k", capsize=8, lw=1.5)
    a3.set_xlim(-1, 1)
    a3.set_ylim(0, 1.05)
    a3.set_xticks([0], [f"{report['successes']}/{report['runs']}"])
    a3.set_ylabel("success rate (95 % Wilson CI)")
    a3.set_title(f"{rate:.0%} [{lo:.0%}, {hi:.0%}]")
    f = report["faults"]
    fig.suptitle(f"{report['robot']}, {report['method']}, {report['setting']}: mismatch {f['mismatch']:g}, "
                 f"noise {f['q_noise']:g} rad / {f['qd_noise']:g} rad/s, impulse {f['impulse']:g} N m, "
                 f"torque noise {f['torque_noise']:g} N m, delay {f['delay_steps']}", fontsize=10)
    return _save_png(fig, path)


def plot_sweep(report: dict, path) -> Path:
    """robustness_curves.png: success rate with 95 % Wilson error bars against each level, one
    line per robot."""
    from .plots import new_figure as _new_figure, save_png as _save_png
    fig = _new_figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    spec = {"mismatch": (100.0, "model mismatch [% of each parameter]"),
            "noise": (1e3, f"measurement noise std: q [mrad], qd = {report['qd_ratio']:g} x q [mrad/s]")}
    for ax, (axis, (scale, label)) in zip(axes, spec.items()):
        data = report["axes"][axis]
        for j, (robot, rows) in enumerate(data["robots"].items()):
            x = np.array([r["level"] for r in rows]) * scale
            y = np.array([r["success_rate"] for r in rows])
            lo = np.array([r["success_rate_ci95"][0] for r in rows])
            hi = np.array([r["success_rate_ci95"][1] for r in rows])
            span = (x.max() - x.min()) or 1.0
            ax.errorbar(x + (j - 0.5) * 0.01 * span, y, yerr=[y - lo, hi - y], marker="o", capsize=4, label=robot)
        ax.set_xlabel(label)
        ax.set_ylim(-0.02, 1.05)
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("success rate (95 % Wilson CI)")
    fig.suptitle(f"{report['method']}, {report['setting']} setting, {report['runs_per_level']} runs per level",
                 fontsize=10)
    return _save_png(fig, path)
