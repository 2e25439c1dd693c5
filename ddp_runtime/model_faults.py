"""Model mismatch and measurement noise for any model's closed loop (the arm has its own richer
fault models in ddp_runtime.arm.faults).

    faults = ModelFaults(plant_params=model.default_params().scaled(mp=1.3).replace(bc=0.5),
                         meas_std=(1e-3, 1e-3, 1e-2, 1e-2), seed=7)
    run_swingup(config, faults=faults)

``measure(x, s)`` adds seeded Gaussian noise (std per state, the states' units) to what the
controller sees at control period s (the same draw for the same seed and period, whatever else
runs); ``plant_params`` is the simulated plant's parameters (None: the configuration's).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ModelFaults:
    """plant_params: the plant's parameters (a Params, or None: the configuration's); meas_std:
    measurement noise std per state (one number: every state), states' units; seed: the noise's."""

    plant_params: object = None
    meas_std: object = 0.0
    seed: int = 0
    delay_steps: int = 0
    disturbance = None  # no input disturbance (run_swingup's hook)

    def __post_init__(self):
        v = np.atleast_1d(np.asarray(self.meas_std, dtype=float))
        if v.ndim != 1 or not np.isfinite(v).all() or (v < 0).any():
            raise ValueError(f"meas_std must be numbers >= 0 (one, or one per state), got {self.meas_std!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")

    def measure(self, x: np.ndarray, s: int) -> np.ndarray:
        std = np.asarray(self.meas_std, dtype=float)
        if not std.any():
            return x
        rng = np.random.default_rng([int(self.seed), int(s)])
        return x + std * rng.standard_normal(np.shape(x))

    def describe(self) -> dict:
        p = self.plant_params
        return {"plant_params": None if p is None else dict(zip(p.names, map(float, p.vector()))),
                "meas_std": np.atleast_1d(np.asarray(self.meas_std, dtype=float)).tolist(), "seed": int(self.seed)}
