"""A globalised start of the receding-horizon DDP (issue 22, item 1; docs/global_swingup.md).

DDP from zero controls can stop at a stationary point of the cost: hanging at rest with the
periodic cost (every gradient is zero there), or with a steep Coulomb friction law in the model
(the torques below the friction do nothing, so the gradient from rest is tiny). Its plan is then
(near) zero while the state is far from the target, and applied it keeps the robot where it is.

``stationary(plan, problem)`` recognises such a plan, scale-free: the plan's controls all within
``fraction`` of the box's half-width of the box's centre (or of the control reference) and its
final state outside the task's goal set (its success tolerances, angles wrapped where the cost is
periodic). ``seed_controls`` gives a deterministic list of other initial control sequences to
restart DDP from (mpc.RecedingHorizonController does the restart and keeps the record):

  pump+ / pump-   an energy-pumping rollout of the model: each control at the side of the box in
                  the direction of its actuated joint's velocity (power into the robot > 0; the
                  first side + or - from rest), until the mechanical energy reaches the target's,
                  then the control reference (models with an energy function and a state [q, qd]);
  bang+ / bang-   bang-bang at the box, switched every quarter of the horizon;
  random i        piecewise-constant levels uniform in the box over tenths of the horizon, from
                  numpy's default_rng(SeedSequence([restart, i])).

A plan can also move and still not get there: a swing-up that needs more pumps than the horizon
spans (a small box) plans to hang at an offset with the controls at the box. ``falls_short(X,
problem)`` recognises it by energy (the plan ends outside the goal set with less mechanical energy
than the goal's, by more than the goal set's own margin); the controller then applies the pump+
rollout itself (mpc.MPCOptions.energy_pump) until a plan reaches.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import unsquash
from .problem import Problem
from .types import wrap_angles

#: a plan whose controls all stay within this fraction of the box's half-width is "still"
STILL_FRACTION = 0.05
#: pump rollouts switch the pumping off at this fraction of the target's energy (above the start's)
PUMP_ENERGY = 1.0


@dataclass(frozen=True)
class Seed:
    """One initial control sequence U (N, nu) in the box, named by how it was made."""

    name: str
    U: np.ndarray


@dataclass(frozen=True)
class StationaryRestart:
    """One restart of a stationary plan (RecedingHorizonController.stationary_log): at knot
    ``knot`` (since the run's start) the plan of cost ``cost`` had its controls within
    ``u_fraction`` of the box's half-width with its final state outside the goal set (``cold``:
    the solve had no previous plan); the seeds tried, the plan kept (its seed's name, or "solve"
    when the stationary plan itself stayed the best) and whether that plan is still stationary."""

    knot: int
    cold: bool
    cost: float
    u_fraction: float
    seeds: tuple[str, ...]
    kept: str
    kept_cost: float
    still_stationary: bool

    def as_dict(self) -> dict:
        return {"knot": self.knot, "cold": self.cold, "cost": self.cost, "u_fraction": self.u_fraction,
                "seeds": list(self.seeds), "kept": self.kept, "kept_cost": self.kept_cost,
                "still_stationary": self.still_stationary}


def _half_and_centre(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    b = problem.bounds
    ref = problem.weights.u_ref
    centre = (b.u_max + b.u_min) / 2 if ref is None else np.asarray(ref, dtype=float)
    return (b.u_max - b.u_min) / 2, centre


def u_fraction(U: np.ndarray, problem: Problem) -> float:
    """The plan's largest |u - u_c| / half-width over knots and controls (u_c: the control reference,
    else the box's centre); inf without a finite box."""
    if not problem.bounds.finite:
        return float("inf")
    half, centre = _half_and_centre(problem)
    return float(np.max(np.abs(np.asarray(U) - centre) / half)) if len(U) else 0.0


def in_goal(x: np.ndarray, problem: Problem) -> bool:
    """x within the task's success tolerances of the cost's target (angles wrapped where the cost is periodic)."""
    return bool(in_goal_rows(np.asarray(x, dtype=float)[None, :], problem)[0])


def in_goal_rows(X: np.ndarray, problem: Problem) -> np.ndarray:
    """(n,) booleans: each state of X (n, nx) within the task's success tolerances of the cost's
    target (angles wrapped where the cost is periodic): the problem's goal set."""
    m = problem.model
    e = np.abs(wrap_angles(np.asarray(X, dtype=float) - problem.weights.x_ref, m.periodic))
    return (e < np.asarray(m.task.success_tol, dtype=float)).all(axis=-1)


def stationary(U: np.ndarray, X: np.ndarray, problem: Problem, fraction: float = STILL_FRACTION) -> bool:
    """The plan (X (N+1, nx), U (N, nu)) is still (u_fraction <= fraction) and ends outside the goal
    set: DDP stopped at a stationary point far from the target. Never true without a finite box."""
    return u_fraction(U, problem) <= fraction and not in_goal(X[-1], problem)


def _actuation(problem: Problem) -> np.ndarray | None:
    """(nq, nu) actuation matrix of a model with a state [q, qd], or None."""
    m = problem.model
    if m.nx % 2:
        return None
    A = m.info.get("actuation")
    S = np.eye(m.nx // 2, m.nu) if A is None else np.asarray(A, dtype=float)
    return S if S.shape == (m.nx // 2, m.nu) else None


def pump_rollout(problem: Problem, x0: np.ndarray, direction: float) -> np.ndarray | None:
    """U (N, nu) of the energy-pumping rollout from x0 (module docstring); None when the model has
    no energy function or no state [q, qd]."""
    m = problem.model
    S = _actuation(problem)
    if S is None or not m.library.has("energy"):
        return None
    b, p = problem.bounds, problem.params
    _, centre = _half_and_centre(problem)
    nq = m.nx // 2
    energy, stepper = m.energy_meter(p), m.stepper(p, problem.dt)  # (validated once: a loop of N knots)
    E_goal = energy(np.asarray(problem.weights.x_ref, dtype=float))
    x = np.asarray(x0, dtype=float).copy()
    U = np.empty((problem.N, m.nu))
    pumping = True
    for i in range(problem.N):
        if pumping and energy(x) >= PUMP_ENERGY * E_goal:
            pumping = False
        if pumping:
            v = S.T @ x[nq:]
            side = np.where(np.abs(v) > 1e-6, np.sign(v), direction)
            U[i] = np.where(side > 0, b.u_max, b.u_min)
        else:
            U[i] = centre
        x = stepper.step(x, U[i])
        if not np.isfinite(x).all():
            return None
    return U


def pump_suits(model) -> bool:
    """The energy pump (mpc.MPCOptions.energy_pump) suits the model: a state [q, qd] whose
    configuration q is all joint angles (the manifest's states), with an energy function (a
    linkage of revolute joints: pendulums, the arm; not a cart or a free body, whose energy grows
    with speed alone)."""
    states = model.info.get("states") or ()
    nq = model.nx // 2
    return (model.nx % 2 == 0 and len(states) == model.nx and model.library.has("energy")
            and all(bool(st.get("angle")) for st in states[:nq]))


@dataclass(frozen=True)
class EnergyGoal:
    """The goal's mechanical energy E (J) and the margin (J) the goal set allows below it:
    |E - E(x_ref + the task's configuration tolerances, at rest)|; ``meter`` E(x) of the problem's
    model and parameters (model.EnergyMeter)."""

    energy: float
    margin: float
    meter: object


def energy_goal(problem: Problem) -> EnergyGoal | None:
    """The problem's EnergyGoal; None without an energy function or a state [q, qd]."""
    m = problem.model
    if _actuation(problem) is None or not m.library.has("energy"):
        return None
    nq = m.nx // 2
    meter = m.energy_meter(problem.params)
    x_ref = np.asarray(problem.weights.x_ref, dtype=float)
    x = x_ref.copy()
    x[:nq] += np.asarray(m.task.success_tol, dtype=float)[:nq]
    x[nq:] = 0.0
    E = meter(x_ref)
    return EnergyGoal(E, abs(E - meter(x)), meter)


def falls_short(X: np.ndarray, problem: Problem, goal: EnergyGoal | None = None) -> bool:
    """The plan X (N+1, nx) ends outside the goal set with less mechanical energy than the goal's by
    more than its margin: within its horizon it does not get there (a swing-up that needs more
    pumping than the horizon spans). ``goal``: energy_goal(problem), passed to reuse it. False
    without an energy function."""
    if in_goal(X[-1], problem):
        return False
    goal = energy_goal(problem) if goal is None else goal
    return goal is not None and goal.meter(np.asarray(X[-1], dtype=float)) < goal.energy - goal.margin


def seed_names():
    """The seeds' names in the list's order (module docstring), without end: pump+, pump-, bang+,
    bang-, random 0, random 1, ..."""
    yield from ("pump+", "pump-", "bang+", "bang-")
    i = 0
    while True:
        yield f"random {i}"
        i += 1


def named_seed(problem: Problem, x0: np.ndarray, restart: int, name: str) -> Seed | None:
    """The seed ``name`` (``seed_names``) from x0 alone; None for a pump the model has not (no
    energy function or state [q, qd]) or whose rollout is not finite. ``restart`` seeds the random
    ones."""
    b, N, nu = problem.bounds, problem.N, problem.nu
    if name in ("pump+", "pump-"):
        U = pump_rollout(problem, x0, 1.0 if name == "pump+" else -1.0)
        return None if U is None else Seed(name, U)
    if name in ("bang+", "bang-"):
        quarter = max(N // 4, 1)
        sign = np.where((np.arange(N) // quarter) % 2 == 0, 1.0, -1.0)[:, None]
        d = 1.0 if name == "bang+" else -1.0
        return Seed(name, np.where(d * sign > 0, b.u_max, b.u_min) * np.ones((N, nu)))
    i = int(name.split()[1])
    tenth = max(N // 10, 1)
    rng = np.random.default_rng(np.random.SeedSequence([restart, i]))
    levels = rng.uniform(b.u_min, b.u_max, (-(-N // tenth), nu))
    return Seed(name, np.repeat(levels, tenth, axis=0)[:N])


def seed_controls(problem: Problem, x0: np.ndarray, restart: int, count: int) -> list[Seed]:
    """The first ``count`` seeds of the deterministic list (module docstring) from x0; ``restart``
    numbers the restart (it seeds the random ones)."""
    seeds: list[Seed] = []
    for name in seed_names():
        if len(seeds) >= count:
            break
        seed = named_seed(problem, x0, restart, name)
        if seed is not None:
            seeds.append(seed)
    return seeds


def as_decision(U: np.ndarray, problem: Problem, squash: bool) -> np.ndarray:
    """The solver's decision variable for controls U in the box: U, or in squash mode V with
    S(V) = U pulled 5 % inside the box (its edges are at infinity)."""
    if not squash:
        return U
    half, mid = (problem.bounds.u_max - problem.bounds.u_min) / 2, (problem.bounds.u_max + problem.bounds.u_min) / 2
    return unsquash(mid + 0.95 * np.clip((U - mid) / half, -1, 1) * half, problem.bounds)
