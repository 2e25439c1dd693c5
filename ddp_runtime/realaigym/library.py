"""Plan libraries for the entry's restarts (ddp_runtime/plan_library.py): the start states of the
benchmark's resets, and the build (``realaigym library --robot R``).

The v3 board hands the arm back after 0.2 s of its reset PID (global_v3.py), started from wherever
the arm was: mostly upright (a recovery that held), sometimes anywhere. ``reset_states`` samples
such hand-backs, seeded (its own stream: none of the board's draws): the arm at the reset's start
upright (q ~ N((pi, 0), 0.1 rad), qd ~ N(0, 0.5 rad/s)) with probability ``upright_share``, else
q ~ U(-pi, pi)^2 and qd ~ U(-5, 5)^2 rad/s, q1 a whole turn up or down or not (equal odds); then
the v3 PID (a fresh one: no errors carried over from an earlier reset) with its gravity
compensation towards a goal ~ U(-pi, pi)^2, on the v3 plant (torque limits 6 N m, one RK4 step per
2 ms), until its reset time passes 0.2 s. The state there starts a library entry.

Each entry is the entry's ``best_start`` from that state after ``restart()`` (every start a restart
tries, the best by the preset's candidate rank), on the campaign runner (one process per worker).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..plan_library import PlanLibrary, fingerprint
from .ddp_controller import DDPFactory
from .global_v3 import KD, KI, KP, PID_DT, RESET_LENGTH
from .params import leaderboard_params
from .plant import Plant
from .reset_pid import PIDGains, ResetPID

#: seeds the library's draws apart from the boards' (SeedSequence([seed, LIBRARY_CODE]))
LIBRARY_CODE = 7
UPRIGHT_SHARE = 0.8
CALL_DT = 0.002
#: the lookup: entries tried per restart, and the distance's scale per state (rad per rad; s: 10 rad/s
#: count as 1 rad)
NEIGHBOURS = 4
#: start states of a library unless told (realaigym library --states)
DEFAULT_STATES = 1200
SCALE = (1.0, 1.0, 0.1, 0.1)


def reset_states(robot: str, n: int, seed: int = 0, upright_share: float = UPRIGHT_SHARE) -> np.ndarray:
    """n (>= 1) seeded states (n, 4) [q1, q2, qd1, qd2] (rad, rad/s) where the v3 reset hands the
    arm back (module docstring)."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of states must be an integer >= 1, got {n!r}")
    p = leaderboard_params(robot).with_(tl1=6.0, tl2=6.0)
    plant = Plant(p)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), LIBRARY_CODE]))
    out = np.empty((n, 4))
    for i in range(n):
        if rng.random() < upright_share:
            x = np.array([math.pi, 0.0, 0.0, 0.0]) + rng.normal(0.0, [0.1, 0.1, 0.5, 0.5])
        else:
            x = np.concatenate([rng.uniform(-math.pi, math.pi, 2), rng.uniform(-5.0, 5.0, 2)])
        x[0] += 2 * math.pi * int(rng.integers(-1, 2))
        goal = rng.uniform(-math.pi, math.pi, 2)
        out[i] = _handed_back(plant, tuple(float(v) for v in x), goal)
    return out


def _handed_back(plant: Plant, x: tuple, goal: np.ndarray) -> np.ndarray:
    """The state after the v3 reset PID (global_v3.GlobalResets._pid) from x towards goal."""
    pid = ResetPID(PIDGains(KP, KI, KD, PID_DT), (6.0, 6.0))
    timer = 0.0
    B = plant.B
    while timer <= RESET_LENGTH:
        u = pid.torques(goal, x)
        G = plant.gravity(x[0], x[1])
        x = plant.step(x, (u[0] - B[0] * G[0], u[1] - B[1] * G[1]), CALL_DT)
        timer += CALL_DT
    return np.array(x)


@dataclass(frozen=True)
class EntrySpec:
    """One library entry to build: the entry's factory (without a library), its index, its start state (4,)."""

    factory: DDPFactory
    index: int
    x: tuple

    @property
    def key(self) -> str:
        return f"entry{self.index}"


_CONTROLLERS: dict = {}


def build_entry(spec: EntrySpec) -> list:
    """Module-level worker function: the controls (N, nu) of the entry's best start from spec.x
    after the first restart() of a fresh MPC (RecedingHorizonController.best_start), as nested
    lists; the same in any process, whatever it built before."""
    key = repr(spec.factory)
    c = _CONTROLLERS.get(key)
    if c is None:
        c = _CONTROLLERS[key] = spec.factory()
    c.reset()  # a fresh MPC: its first restart, so the random starts' seeds do not depend on the
    rhc = c.rhc  # entries this process built before (global_start.named_seed)
    rhc.restart()
    return rhc.best_start(np.asarray(spec.x, dtype=float)).U.tolist()


def builder_factory(f: DDPFactory) -> DDPFactory:
    """The factory a library for ``f`` is built with: f without a library, synchronous, no latency."""
    return replace(f, plan_library=None, latency=0, planner="sync")


def build_library(f: DDPFactory, states: np.ndarray, run, meta: dict) -> PlanLibrary:
    """The library of ``f``'s restarts from ``states`` (n, 4): each entry built by ``run(build_entry,
    specs)`` (the campaign runner), its fingerprint the problem of f's plans after a restart."""
    g = builder_factory(f)
    specs = [EntrySpec(g, i, tuple(float(v) for v in x)) for i, x in enumerate(states)]
    controls = np.array(run(build_entry, specs), dtype=float)
    rhc = g().rhc
    rhc.restart()  # its problem now the plans' after a restart (restart_P)
    return PlanLibrary(np.asarray(states, dtype=float), controls,
                       dict(meta, fingerprint=fingerprint(rhc.problem), neighbours=NEIGHBOURS, scale=list(SCALE)))
