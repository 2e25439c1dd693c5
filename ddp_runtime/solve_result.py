"""What a DDP solve returns (ddp.DDPSolver.solve, and the compiled solve of compiled_solve.py):
one record per iteration and the frozen result."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backward import Gains
from .types import StopReason


@dataclass(frozen=True)
class IterationRecord:
    """One DDP iteration: cost after it, mu used by its accepted backward sweep, alpha accepted
    (0 if the line search failed), expected and actual reduction, timings (s)."""

    iteration: int
    cost: float
    mu: float
    alpha: float
    expected: float
    actual: float
    accepted: bool
    backward_failures: int
    n_clamped: int
    backward_s: float
    forward_s: float


@dataclass(frozen=True)
class SolveResult:
    """X (N+1, nx), U (N, nu) controls applied to the model, V (N, nu) unsquashed controls (squash
    mode, else None), gains of the last backward sweep, final cost, per-iteration history."""

    X: np.ndarray
    U: np.ndarray
    V: np.ndarray | None
    gains: Gains
    cost: float
    initial_cost: float
    iterations: int
    stop_reason: StopReason
    mu: float
    mu_factor: float
    history: tuple[IterationRecord, ...]
    total_s: float
    backward_s: float
    forward_s: float

    @property
    def controls(self) -> np.ndarray:
        """The solver's decision variable (V in squash mode, else U): the warm start to reuse."""
        return self.U if self.V is None else self.V

    @property
    def costs(self) -> list[float]:
        return [self.initial_cost] + [r.cost for r in self.history if r.accepted]
