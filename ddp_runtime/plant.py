"""The simulated robot, separate from the controller.

Kinds:
  TRUE    RK4 with ``substeps`` substeps inside each zero-order hold of length dt: the "true"
          physics (to round-off: the local error of RK4 at h = 1 ms is ~1e-15 rad here).
  EULER   the forward-Euler model at dt (eq. 2.1): the plant of the paper's own simulation.
The plant may have other physical parameters than the controller (model mismatch). Torque
disturbances are added on the joint torques (2,), which requires the fully actuated model.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from .functions import load_library
from .model import check_dt
from .types import NX, PhysicalParams, Robot, as_array


class PlantKind(str, Enum):
    TRUE = "true"
    EULER = "euler"


@dataclass(frozen=True)
class PlantConfig:
    kind: PlantKind = PlantKind.TRUE
    substeps: int = 10
    params: PhysicalParams = PhysicalParams()

    def __post_init__(self):
        object.__setattr__(self, "kind", PlantKind(self.kind))
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"plant substeps must be an integer >= 1, got {self.substeps!r}")
        if not isinstance(self.params, PhysicalParams):
            raise TypeError("plant params must be a PhysicalParams")


class Plant:
    """Simulated 2R arm. ``step(x, tau, dt)`` advances the state (nx,) by dt seconds with the joint
    torques tau (2,) [N m] held constant."""

    def __init__(self, config: PlantConfig, generated_dir=None):
        self.config = config
        integrator = "rk4" if config.kind is PlantKind.TRUE else "euler"
        self._fn = load_library(Robot.FULL.value, integrator, generated_dir).function("step")
        self._fn.in_buffers[2][:] = config.params.vector()
        self._n = config.substeps if config.kind is PlantKind.TRUE else 1

    def step(self, x: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (2,) or not np.isfinite(tau).all():
            raise ValueError(f"plant torque must be finite with shape (2,), got {tau}")
        b, o = self._fn.in_buffers, self._fn.out_buffers
        b[1][:] = tau
        b[3][0] = check_dt(dt) / self._n
        xk = as_array("x", x, (NX,)).copy()
        for _ in range(self._n):
            b[0][:] = xk
            self._fn.run()
            xk = o[0].copy()
        return xk
