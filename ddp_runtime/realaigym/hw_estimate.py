"""Measurement noise and delay of the real double pendulum, estimated from a recorded run.

    python -m ddp_runtime.realaigym.hw_estimate TRAJECTORY.csv --robot pendubot|acrobot

reads a real-system trajectory as the benchmark's hardware loop saves it (columns time, pos_meas1,
pos_meas2, vel_meas1, vel_meas2, tau_con1, tau_con2; tau_meas1/2 if present) and prints, as JSON:

  vel_noise      rad/s per joint: the robust std (1.4826 x median absolute deviation) of the measured
                 velocity minus its smooth fit (Savitzky-Golay, cubic, window ``fit_window_s``) on
                 a uniform grid (the run's median period, linear interpolation); the fit error of the
                 fast swings is in it too, so it is an upper estimate;
  vel_noise_slow the same over the rows where the fitted speed |qd| < 1 rad/s (balancing, rest);
  pos_noise      rad per joint: the same for the measured positions (encoder quantisation shows here);
  pos_quantum    rad: the smallest non-zero change of the measured positions;
  delay_s        s: the lag L that best explains the measured accelerations by the model under the
                 commanded torque L earlier: a(t) = M(q)^-1 (B u(t - L) - C(q, qd) qd + G(q) - F(qd)),
                 q, qd, a from the smooth fits (zero phase) of the measurements, u held between its
                 rows (as the loop applies it), the model design C.1 / model 1.0 with its friction;
                 L searched on a 0.25 ms grid over [0, max_lag_s]; the minimum of the summed squared
                 residual of both joints' accelerations. This is the whole loop's lag from a command
                 (at its row time) to its visible effect in the measured state, i.e. what a simulated
                 measurement delay must reproduce;
  vel_lag_s      s: the lag of the measured velocity behind the derivative of the fitted positions
                 (least squares on the same grid; a filter in the motor's velocity shows here);
  torque_lag_s   s: the lag of the motors' measured torque behind the commanded one (when recorded).

The numbers of the published runs are in docs/realaigym.md ("Simulated hardware stage").
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from .params import DESIGN_C1_MODEL_1_0, PendulumParams
from .plant import Plant

COLUMNS = ("time", "pos_meas1", "pos_meas2", "vel_meas1", "vel_meas2", "tau_con1", "tau_con2")


def load_real_csv(path) -> dict:
    """The columns of a recorded run (a one-line ValueError for a file without them)."""
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    names = data.dtype.names or ()
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
    out = {c: np.asarray(data[c], dtype=float) for c in names}
    if len(out["time"]) < 100:
        raise ValueError(f"{path}: too short to estimate anything ({len(out['time'])} rows)")
    return out


def _robust_std(r: np.ndarray) -> float:
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _held(t_rows: np.ndarray, u_rows: np.ndarray, t: np.ndarray) -> np.ndarray:
    """u of the last row at or before each t (zero-order hold), the first row before the first."""
    i = np.searchsorted(t_rows, t, side="right") - 1
    return u_rows[np.clip(i, 0, len(u_rows) - 1)]


def _best_lag(a: np.ndarray, b_of_lag, lags: np.ndarray) -> tuple[float, np.ndarray]:
    cost = np.array([float(np.nansum((a - b_of_lag(L)) ** 2)) for L in lags])
    return float(lags[int(np.argmin(cost))]), cost


def estimate(run: dict, robot: str, params: PendulumParams = DESIGN_C1_MODEL_1_0,
             fit_window_s: float = 0.05, max_lag_s: float = 0.03, grid_s: float = 0.00025) -> dict:
    """The estimates described in the module docstring, from the columns of load_real_csv."""
    from scipy.signal import savgol_filter
    t_rows = run["time"]
    keep = np.concatenate([[True], np.diff(t_rows) > 0])  # the loop's rows are strictly increasing; drop repeats
    t_rows = t_rows[keep]
    cols = {k: v[keep] for k, v in run.items()}
    period = float(np.median(np.diff(t_rows)))
    # the uniform grid at the run's period: noise estimates
    tg = np.arange(t_rows[0], t_rows[-1], period)
    win = max(5, int(round(fit_window_s / period)) | 1)
    out = {"rows": int(len(t_rows)), "period_s": period, "fit_window_s": win * period}
    vel_noise, vel_noise_slow, pos_noise, quantum = [], [], [], []
    speed = np.hypot(*(savgol_filter(np.interp(tg, t_rows, cols[f"vel_meas{j}"]), win, 3) for j in (1, 2)))
    slow = speed < 1.0  # rad/s: the balancing (or resting) phases, where the fit error is small
    for j in (1, 2):
        v = np.interp(tg, t_rows, cols[f"vel_meas{j}"])
        q = np.interp(tg, t_rows, cols[f"pos_meas{j}"])
        vel_noise.append(_robust_std(v - savgol_filter(v, win, 3)))
        vel_noise_slow.append(_robust_std((v - savgol_filter(v, win, 3))[slow]) if slow.sum() > 20 else float("nan"))
        pos_noise.append(_robust_std(q - savgol_filter(q, win, 3)))
        dq = np.abs(np.diff(cols[f"pos_meas{j}"]))
        quantum.append(float(dq[dq > 0].min()) if np.any(dq > 0) else float("nan"))
    out["vel_noise"] = vel_noise
    out["vel_noise_slow"] = vel_noise_slow
    out["slow_fraction"] = float(slow.mean())
    out["pos_noise"] = pos_noise
    out["pos_quantum"] = min(quantum)
    # the fine grid: lags
    tf = np.arange(t_rows[0] + max_lag_s, t_rows[-1], grid_s)
    winf = max(5, int(round(fit_window_s / grid_s)) | 1)
    Q = np.stack([np.interp(tf, t_rows, cols[f"pos_meas{j}"]) for j in (1, 2)], axis=1)
    V = np.stack([np.interp(tf, t_rows, cols[f"vel_meas{j}"]) for j in (1, 2)], axis=1)
    Qs = savgol_filter(Q, winf, 3, axis=0)
    Vq = savgol_filter(Q, winf, 3, deriv=1, delta=grid_s, axis=0)  # velocity from the positions
    Vs = savgol_filter(V, winf, 3, axis=0)
    A = savgol_filter(V, winf, 3, deriv=1, delta=grid_s, axis=0)
    lags = np.arange(0.0, max_lag_s + 0.5 * grid_s, grid_s)
    shift = lambda X, L: np.stack([np.interp(tf - L, tf, X[:, j]) for j in range(X.shape[1])], axis=1)  # noqa: E731
    out["vel_lag_s"], _ = _best_lag(Vs, lambda L: shift(Vq, L), lags)
    p = params.with_(tl1=6.0, tl2=6.0)  # both motors take torque on the hardware
    plant = Plant(p)
    U_rows = np.stack([cols["tau_con1"], cols["tau_con2"]], axis=1)
    if robot == "pendubot":
        U_rows = U_rows * np.array([1.0, 0.0])
    elif robot == "acrobot":
        U_rows = U_rows * np.array([0.0, 1.0])
    else:
        raise ValueError(f"unknown robot {robot!r}; choose from pendubot, acrobot")
    # the free acceleration (no torque) and the torque's map, per grid point
    free = np.empty_like(A)
    Minv = np.empty((len(tf), 2, 2))
    for k in range(len(tf)):
        x = (Qs[k, 0], Qs[k, 1], Vs[k, 0], Vs[k, 1])
        free[k] = plant.rhs(x, (0.0, 0.0))[2:]
        Minv[k] = np.linalg.inv(plant.mass_matrix(Qs[k, 1]))
    moving = np.linalg.norm(Vs, axis=1) > 0.5  # rad/s: leave out the rest phases (Coulomb friction's switch)

    def predicted(L):
        u = _held(t_rows, U_rows, tf - L)
        return free + np.einsum("kij,kj->ki", Minv, u)

    resid_a = lambda L: np.where(moving[:, None], A - predicted(L), 0.0)  # noqa: E731
    cost = np.array([float(np.sum(resid_a(L) ** 2)) for L in lags])
    out["delay_s"] = float(lags[int(np.argmin(cost))])
    out["delay_cost_ratio"] = float(cost.min() / cost[0]) if cost[0] > 0 else float("nan")
    out["acc_residual_rms"] = float(math.sqrt(cost.min() / max(1, int(moving.sum()) * 2)))
    if "tau_meas1" in cols and "tau_meas2" in cols:
        j = 0 if robot == "pendubot" else 1
        tm = np.interp(tf, t_rows, cols[f"tau_meas{j + 1}"])
        out["torque_lag_s"], _ = _best_lag(tm, lambda L: _held(t_rows, U_rows[:, j], tf - L), lags)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddp_runtime.realaigym.hw_estimate",
                                 description="noise and delay of a recorded real-system run")
    ap.add_argument("csv", nargs="+")
    ap.add_argument("--robot", choices=("pendubot", "acrobot"), required=True)
    args = ap.parse_args(argv)
    try:
        for path in args.csv:
            print(json.dumps({"file": path, **estimate(load_real_csv(path), args.robot)}))
    except ValueError as exc:
        print(f"hw_estimate: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
