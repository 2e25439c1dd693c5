"""The closed loop: a controller against a simulated plant, one control period at a time.

``run_closed_loop`` steps the plant (ddp_runtime.plant.Plant) every control period dt s and asks
the controller (ddp_runtime.controller.Controller, or a bare RecedingHorizonController wrapped in
one with control_dt = its knot spacing) for the control; ``ClosedLoopRun`` holds the trajectory
and one ``StepRecord`` per period. (Moved out of mpc.py so that the dependencies go one way:
mpc -> controller -> closed_loop; issue 20, item 1.)
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .controller import Controller
from .ddp import SolveResult
from .latency import Planner
from .mpc import RecedingHorizonController, safe_control
from .plant import Plant
from .types import StopReason


@dataclass(frozen=True)
class StepRecord:
    t: float
    x: np.ndarray  # plant state at the start of the step (nx,)
    u: np.ndarray  # control applied (nu,)
    iterations: int
    cost: float
    stop_reason: StopReason | None  # None when the step fell back to the shifted plan
    mu: float
    solve_s: float
    fallback: bool = False  # the solve failed; the shifted previous plan was applied
    nonfinite: bool = False  # the controller produced a non-finite control (replaced, never applied)
    holding: bool = False  # the step planned with the hold-mode stage weights
    replan: bool = True  # the period started with a solve (else the plan's local policy: solve_s is its call)
    call_s: float = float("nan")  # the controller call's whole wall time (s)


class NonFiniteStateError(RuntimeError):
    """The measured state is not finite; ``run`` holds the closed loop up to that step."""

    def __init__(self, message: str, run: "ClosedLoopRun"):
        super().__init__(message)
        self.run = run


@dataclass(frozen=True)
class ClosedLoopRun:
    """t (S+1,), X (S+1, nx) plant states, U (S, nu) applied controls, per-step records (one per
    control period); plans: the controller's log (ddp_runtime.controller.Controller.log_arrays:
    replan periods, the plans' first knots, gains and references), None if it keeps none."""

    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    steps: tuple[StepRecord, ...]
    first_solve: SolveResult
    wall_s: float
    plans: dict | None = None
    calls: dict | None = None  # the controller's call times by kind (Controller.timing())
    late_periods: int = 0  # paced loop (thread planner): periods whose call started after their time


def run_closed_loop(controller, plant: Plant, x0: np.ndarray, steps: int,
                    dt: float, progress: Callable[[int], None] | None = None,
                    measure: Callable[[np.ndarray, int], np.ndarray] | None = None,
                    disturbance: Callable[[int], np.ndarray] | None = None,
                    delay_steps: int = 0) -> ClosedLoopRun:
    """Simulate ``steps`` control periods of length dt s from x0 (the plant is reset to x0 and
    then owns its state; it steps dt s per period).

    controller: a ddp_runtime.controller.Controller whose control_dt is dt (it replans every
    replan_every knots and follows the plan's local policy in between), or a
    RecedingHorizonController, wrapped in one with control_dt = dt = its knot spacing (one solve
    per period: the loop of Algorithm 4).
    measure(x, s) -> what the controller sees (default: x itself; e.g. with noise);
    disturbance(s) -> the plant's input disturbance during period s (the arm: joint torques (2,));
    delay_steps: the plant receives the control computed delay_steps periods earlier (zero
    before the first one arrives). s, steps and delay_steps count control periods. The
    controller's output is already finite and within the bounds; the loop clips again (the last
    line of defence). A non-finite measured state raises NonFiniteStateError with the run so far.
    The records (one per period) say whether the period replanned; ``plans`` is the controller's
    log (Controller.log_arrays) when it records one; ``calls`` its call times (Controller.timing()).
    With the thread planner the loop runs in real time (paced: period s starts s dt s of wall time
    after the first plan), as the worker's solves take wall time; periods whose call started late
    (the loop behind its clock) are counted in ``late_periods``. Such runs are not reproducible:
    simulate with the synchronous planner and a latency (``--latency measured``) instead.
    """
    if isinstance(controller, RecedingHorizonController):
        controller = Controller(controller, control_dt=dt, record=False)
    elif not isinstance(controller, Controller):
        raise TypeError(f"controller must be a Controller or RecedingHorizonController, got {type(controller).__name__}")
    elif abs(controller.control_dt - dt) > 1e-12 * dt:
        raise ValueError(f"the loop's period dt = {dt:g} s is not the controller's control_dt = "
                         f"{controller.control_dt:g} s")
    prob = controller.problem
    lo, hi = prob.bounds.u_min, prob.bounds.u_max
    X = np.empty((steps + 1, prob.nx))
    U = np.empty((steps, prob.nu))
    plant.reset(x0)
    X[0] = plant.state()
    records: list[StepRecord] = []
    first = None
    queue = [np.zeros(prob.nu)] * delay_steps
    t_wall = time.perf_counter()
    paced = controller.planner is Planner.THREAD
    clock0, late = None, 0
    for s in range(steps):
        if paced and clock0 is not None:
            late += wait_until(clock0 + s * dt)
        x_seen = X[s] if measure is None else measure(X[s], s)
        if not (np.isfinite(X[s]).all() and np.isfinite(x_seen).all()):
            partial = ClosedLoopRun(np.arange(s + 1) * dt, X[:s + 1].copy(), U[:s].copy(), tuple(records), first,
                                    time.perf_counter() - t_wall, controller.log_arrays() if controller.record else None,
                                    controller.timing(), late)
            raise NonFiniteStateError(f"measured state at step {s} (t = {s * dt:.2f} s) is not finite: {x_seen}",
                                      partial)
        c = controller.step(x_seen, s)
        if paced and clock0 is None:  # the clock starts once the first plan exists
            clock0 = time.perf_counter() - s * dt
        if c.replan:
            plan = c.plan
            if first is None:
                first = plan
        u = safe_control(c.u, lo, hi)
        queue.append(u)
        u_apply = queue.pop(0)
        U[s] = u_apply
        X[s + 1] = plant.step(u_apply, dt, None if disturbance is None else disturbance(s))
        if c.replan:
            records.append(StepRecord(s * dt, X[s].copy(), u_apply, plan.iterations if plan else 0,
                                      plan.cost if plan else float("nan"),
                                      None if c.fallback or plan is None else plan.stop_reason,
                                      plan.mu if plan else float("nan"), c.solve_s, c.fallback, c.nonfinite,
                                      controller.holding, call_s=c.call_s))
        else:
            records.append(StepRecord(s * dt, X[s].copy(), u_apply, 0, float("nan"), None, float("nan"), c.solve_s,
                                      False, c.nonfinite, controller.holding, replan=False, call_s=c.call_s))
        if progress is not None:
            progress(s)
    return ClosedLoopRun(np.arange(steps + 1) * dt, X, U, tuple(records), first, time.perf_counter() - t_wall,
                         controller.log_arrays() if controller.record else None, controller.timing(), late)


def periods_overrun(clock0: float, k: int, dt: float) -> int:
    """Whole control periods (dt s) by which the paced loop whose clock started at clock0
    (perf_counter, s) is late for its call k (due at clock0 + k dt): the periods that pass
    without a call, the torque sent last held (0 when on time)."""
    return max(0, int((time.perf_counter() - (clock0 + k * dt)) / dt))


def wait_until(target: float) -> int:
    """Sleep until perf_counter() reaches target (s): 1 if it was already past (late), else 0."""
    now = time.perf_counter()
    if now >= target:
        return 1
    while now < target:
        time.sleep(target - now)  # (no busy wait: it would take the interpreter lock from the planner)
        now = time.perf_counter()
    return 0


def timed_call(fn: Callable[[], object]) -> tuple[object, str | None, float, float]:
    """fn() (a benchmark loop's call of its controller) with the perf_counter times (s) before and
    after it: (result, None, c0, c1); a controller's exception becomes the run's error message
    "controller raised <type>: <message>" (result None): a failing entry fails its run, not the
    campaign."""
    c0 = time.perf_counter()
    try:
        out = fn()
    except Exception as exc:  # noqa: BLE001 - a failing entry fails its run, not the campaign
        return None, f"controller raised {type(exc).__name__}: {exc}", c0, time.perf_counter()
    return out, None, c0, time.perf_counter()
