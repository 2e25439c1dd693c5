"""Drive ddp_runtime's controller from your own simulation loop (here: a hand-written NumPy
simulation of the pendubot, eq. 4.1 of the paper, 10 % heavier second link than the controller's
model, integrated with RK4 at 1 ms).

    .venv/bin/python examples/drive_controller.py                       # pendubot, 500 Hz, 5 s
    .venv/bin/python examples/drive_controller.py --robot acrobot --control-dt 0.005 --duration 4
    .venv/bin/python examples/drive_controller.py --planner thread      # real time, planning beside the loop

The controller's whole interface:

    ctrl = make_controller(config)   # from a SwingupConfig (experiments.make_config)
    u = ctrl.control(x, t)           # x (4,) = [q1, q2, qd1, qd2] measured at t (s); hold u over
                                     # [t, t + control_dt): it is finite and within +-u_max
    ctrl.reset()                     # a new run (fresh plan, estimator, hold mode)

It replans every knot (config.dt, 10 ms) by itself, from t, and follows the plan's local policy
u = sat(u_ff + K (x - x_plan(t))) at every control period in between.

With ``--planner thread`` the replans run on a worker thread beside the loop (config planner =
"thread"): ``control`` returns at once from the current plan's policy, a finished plan is swapped in
at the next call, indexed from the period of the measurement it was planned from. The loop then
runs in real time, as a robot's does: each period starts control_dt s of wall time after the
previous one (time.sleep to the next tick; the clock starts after the first call, whose plan is
computed before the robot moves). Not reproducible (the solves' wall times decide when plans take
effect); the run prints each call's wall time (p50 / p99 / max) and the periods that started late.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ddp_runtime.factory import make_controller
from ddp_runtime.experiments import make_config


def arm_acceleration(x, tau, m1=2.0, m2=2.2, l1=0.5, d1=0.25, d2=0.25, I1=2.0 * 0.5**2 / 12,
                     I2=2.2 * 0.5**2 / 12, g=9.81):
    """qdd (2,) of the 2R arm in the vertical plane (eq. 4.1; angles from hanging, q2 relative)."""
    q1, q2, v1, v2 = x
    a1 = I1 + m1 * d1**2 + I2 + m2 * (l1**2 + d2**2)
    a2, a3 = m2 * l1 * d2, I2 + m2 * d2**2
    a4, a5 = g * (m1 * d1 + m2 * l1), g * m2 * d2
    c2, s2 = math.cos(q2), math.sin(q2)
    M = np.array([[a1 + 2 * a2 * c2, a3 + a2 * c2], [a3 + a2 * c2, a3]])
    h = np.array([-a2 * s2 * v2 * (v2 + 2 * v1) + a4 * math.sin(q1) + a5 * math.sin(q1 + q2),
                  a2 * s2 * v1**2 + a5 * math.sin(q1 + q2)])
    return np.linalg.solve(M, tau - h)


def simulate_period(x, tau, period, h=1e-3):
    """RK4 substeps of at most h s over one control period, the torques tau (2,) held."""
    n = max(1, int(round(period / h)))
    h = period / n

    def f(z):
        return np.concatenate([z[2:], arm_acceleration(z, tau)])
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def run(robot="pendubot", control_dt=0.002, duration=5.0, seed=0, q_noise=1e-3, qd_noise=1e-2, planner="sync",
        stats=None):
    """One swing-up of the NumPy arm; returns (t (S+1,), X (S+1, 4), U (S, 1), config).
    planner "thread": in real time (see the module docstring). stats: a dict to receive call_s (S,)
    the wall time of every control call (s), late (periods that started after their tick) and
    timing (the controller's call times by kind, Controller.timing())."""
    config = make_config(robot, "boxqp", control_dt=control_dt, duration=duration, planner=planner)
    ctrl = make_controller(config)
    B = np.array([[1.0], [0.0]]) if robot == "pendubot" else np.array([[0.0], [1.0]])
    rng = np.random.default_rng(seed)
    steps = int(round(duration / control_dt))
    X = np.zeros((steps + 1, 4))  # hanging at rest
    U = np.zeros((steps, 1))
    call_s = np.zeros(steps)
    paced = planner == "thread"
    clock0, late = None, 0
    with ctrl:  # (closes the thread planner's worker at the end)
        for k in range(steps):
            if clock0 is not None:  # real time: wait for this period's tick
                tick = clock0 + k * control_dt
                late += time.perf_counter() > tick
                while (now := time.perf_counter()) < tick:
                    time.sleep(tick - now)
            t = k * control_dt
            y = X[k] + rng.standard_normal(4) * [q_noise, q_noise, qd_noise, qd_noise]  # your sensor
            c0 = time.perf_counter()
            U[k] = ctrl.control(y, t)
            call_s[k] = time.perf_counter() - c0
            if paced and clock0 is None:  # the first plan exists: the robot starts now
                clock0 = time.perf_counter() - (k + 1) * control_dt
            X[k + 1] = simulate_period(X[k], B @ U[k], control_dt)
        if stats is not None:
            stats.update(call_s=call_s, late=late, timing=ctrl.timing())
    return np.arange(steps + 1) * control_dt, X, U, config


def upright_error(X):
    """(S+1, 2) wrapped joint errors to upright (q1 = pi, q2 = 0)."""
    E = X[:, :2] - [math.pi, 0.0]
    return (E + math.pi) % (2 * math.pi) - math.pi


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", choices=("pendubot", "acrobot"), default="pendubot")
    ap.add_argument("--control-dt", type=float, default=0.002, help="control period in s (default 0.002)")
    ap.add_argument("--duration", type=float, default=5.0, help="s")
    ap.add_argument("--planner", choices=("sync", "thread"), default="sync",
                    help="sync: replan in the call (default); thread: on a worker thread, the loop in real time")
    args = ap.parse_args(argv)
    stats = {}
    t, X, U, config = run(args.robot, args.control_dt, args.duration, planner=args.planner, stats=stats)
    c = stats["call_s"][1:] * 1e3  # after the first call (the first plan)
    print(f"control calls after the first: p50 {np.percentile(c, 50):.3f} ms, p99 {np.percentile(c, 99):.3f} ms, "
          f"max {c.max():.3f} ms; first call {stats['call_s'][0] * 1e3:.1f} ms"
          + (f"; periods started late: {stats['late']}" if args.planner == "thread" else ""))
    e = np.abs(upright_error(X))
    last = t >= t[-1] - 0.5 - 1e-9
    ok = bool((e[last] < 0.1).all() and (np.abs(X[last, 2:]) < 0.5).all())
    print(f"{args.robot}: {len(U)} control periods of {args.control_dt * 1e3:g} ms, knots {config.dt * 1e3:g} ms; "
          f"max|u| = {np.abs(U).max():.3f} N m (limit {config.u_max}); final |q - q*| = {e[-1].round(4).tolist()} rad; "
          f"upright over the last 0.5 s: {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
