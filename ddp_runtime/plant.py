"""The simulated robot, separate from the controller, and the Plant protocol the MPC loop uses.

A Plant owns its state (a stateful simulator such as MuJoCo must not have its state overwritten
every period): ``reset(x0)``, then ``step(u, dt, disturbance=None) -> x`` advances it by dt
seconds with the controller's u (nu,) held, ``state()`` returns it.

SimulatedPlant steps a generated model (its own library, its own parameters):
  TRUE    RK4 with ``substeps`` substeps inside each zero-order hold of length dt: the "true"
          physics (to round-off: the local error of RK4 at h = 1 ms is ~1e-15 rad for the arm).
  EULER   the forward-Euler model at dt (eq. 2.1): the plant of the paper's own simulation.
Its model may differ from the controller's: the arm's plant is the fully actuated arm
(``arm_full``), the controller's u enters through an actuation matrix, and a disturbance
(joint torques) adds to it, so that torque faults reach the passive joint too.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from .functions import load_library
from .model import check_dt, check_fixed
from .types import Params, as_array


@runtime_checkable
class Plant(Protocol):
    """What the closed loop needs of a robot or simulator (shapes: x (nx,), u (nu,))."""

    def reset(self, x0: np.ndarray) -> None: ...

    def step(self, u: np.ndarray, dt: float, disturbance: np.ndarray | None = None) -> np.ndarray: ...

    def state(self) -> np.ndarray: ...


class PlantKind(str, Enum):
    TRUE = "true"
    EULER = "euler"


@dataclass(frozen=True)
class PlantConfig:
    """kind, substeps (TRUE only) and physical parameters (None: the plant model's defaults)."""

    kind: PlantKind = PlantKind.TRUE
    substeps: int = 10
    params: object = None

    def __post_init__(self):
        object.__setattr__(self, "kind", PlantKind(self.kind))
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"plant substeps must be an integer >= 1, got {self.substeps!r}")
        if self.params is not None and not (hasattr(self.params, "vector") and hasattr(self.params, "names")):
            raise TypeError("plant params must be a Params (or the arm's PhysicalParams)")


class SimulatedPlant:
    """A generated model as the robot. ``model``: the name of the generated model simulated;
    ``actuation`` (n_in, nu): maps the controller's u to that model's input (None: identity);
    ``step``'s disturbance (n_in,) is added to the mapped input."""

    def __init__(self, model: str, config: PlantConfig = PlantConfig(), actuation=None, generated_dir=None):
        self.config = config
        integrator = "rk4" if config.kind is PlantKind.TRUE else "euler"
        lib = load_library(model, integrator, generated_dir)
        self.nx, self.n_in = lib.nx, lib.nu
        names = tuple(p["name"] for p in lib.info["params"])
        params = config.params if config.params is not None else Params(names, [p["default"] for p in lib.info["params"]])
        if tuple(params.names) != names:
            raise ValueError(f"plant params are named {tuple(params.names)} but model {model!r} takes {names}")
        check_fixed(lib.info, params.vector())
        self._fn = lib.function("step")
        self._fn.inp["p"][:] = params.vector()
        self._S = None if actuation is None else np.asarray(actuation, dtype=float)
        self._n = config.substeps if config.kind is PlantKind.TRUE else 1
        self._x = np.zeros(self.nx)

    def reset(self, x0: np.ndarray) -> None:
        self._x = as_array("x0", x0, (self.nx,)).copy()

    def state(self) -> np.ndarray:
        return self._x.copy()

    def step(self, u: np.ndarray, dt: float, disturbance: np.ndarray | None = None) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        tau = u if self._S is None else self._S @ u
        if disturbance is not None:
            tau = tau + disturbance
        if tau.shape != (self.n_in,) or not np.isfinite(tau).all():
            raise ValueError(f"plant input must be finite with shape ({self.n_in},), got {tau}")
        b, o = self._fn.inp, self._fn.out
        b["u"][:] = tau
        b["dt"][0] = check_dt(dt) / self._n
        xk = self._x
        for _ in range(self._n):
            b["x"][:] = xk
            self._fn.run()
            xk = o["x_next"].copy()
        self._x = xk
        return xk.copy()

    def step_from(self, x: np.ndarray, u: np.ndarray, dt: float, disturbance: np.ndarray | None = None) -> np.ndarray:
        """reset(x), then step(u, dt, disturbance): one period from a given state."""
        self.reset(x)
        return self.step(u, dt, disturbance)


def arm_plant(config: PlantConfig = PlantConfig(), generated_dir=None) -> SimulatedPlant:
    """The arm's simulated robot: the fully actuated arm, input = joint torques (2,) (with Coulomb
    friction and rotor terms when its parameters have them)."""
    from .arm.params import arm_model_name
    return SimulatedPlant(arm_model_name("arm_full", config.params, generated_dir=generated_dir), config, None,
                          generated_dir)
