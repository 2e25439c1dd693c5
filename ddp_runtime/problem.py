"""The optimal control problem of section 2.1 with the cost of 4.3.2, validated once."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import Model, check_dt
from .types import Bounds, CostWeights, StateBounds, as_array, check_psd


@dataclass(frozen=True)
class Problem:
    """min_U sum_i l(x^i, u^i) + l_f(x^N)  s.t.  x^{i+1} = F(x^i, u^i), x^0 = x0, u_min <= u <= u_max
    (and x_min <= x^i <= x_max with ``state_bounds``, g(x^i, u^i) <= 0 and h(x^N) <= 0 of the
    model's inequalities named in ``constraints_on``, held by ddp_runtime/constrained.py).

    model: the controller's model; x0 (nx,); N knots; weights (P may be overridden per knot by
    P_seq (N, nx, nx)); bounds (nu,) (may be +-inf, e.g. for InputMode.NONE); params and dt of
    the model (defaults: the model's).
    """

    model: Model
    x0: np.ndarray
    N: int
    weights: CostWeights
    bounds: Bounds
    params: object = None  # Params / the arm's PhysicalParams; None: the model's
    dt: float | None = None
    P_seq: np.ndarray | None = None
    state_bounds: StateBounds | None = None  # None: none (every bound infinite)
    # the model's own inequalities held (names, Model.constraint_names); None: those it enables by default
    constraints_on: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.model, Model):
            raise TypeError("model must be a ddp_runtime.Model (see load_model)")
        if not isinstance(self.N, (int, np.integer)) or isinstance(self.N, bool) or self.N < 1:
            raise ValueError(f"horizon N must be a positive integer, got {self.N!r}")
        object.__setattr__(self, "N", int(self.N))
        NX = self.model.nx
        object.__setattr__(self, "x0", as_array("x0", self.x0, (NX,)))
        if not isinstance(self.weights, CostWeights):
            raise TypeError("weights must be a CostWeights")
        if self.weights.nu != self.model.nu:
            raise ValueError(f"R is {self.weights.nu}x{self.weights.nu} but the model has nu = {self.model.nu}")
        if self.weights.nx != NX:
            raise ValueError(f"P is {self.weights.nx}x{self.weights.nx} but the model has nx = {NX}")
        object.__setattr__(self, "weights", self.weights.with_target(self.model.task.target))
        if not isinstance(self.bounds, Bounds):
            raise TypeError("bounds must be a Bounds")
        if self.bounds.nu != self.model.nu:
            raise ValueError(f"bounds have {self.bounds.nu} entries but the model has nu = {self.model.nu}")
        if self.params is None:
            object.__setattr__(self, "params", self.model.params)
        else:
            self.model.check_params(self.params)
        object.__setattr__(self, "dt", self.model.dt if self.dt is None else check_dt(self.dt))
        if self.state_bounds is None:
            object.__setattr__(self, "state_bounds", StateBounds.none(NX))
        elif not isinstance(self.state_bounds, StateBounds) or self.state_bounds.nx != NX:
            raise ValueError(f"state_bounds must be a StateBounds with {NX} entries (one per state)")
        if self.constraints_on is not None:
            on = (self.constraints_on,) if isinstance(self.constraints_on, str) else tuple(self.constraints_on)
            object.__setattr__(self, "constraints_on", on)
        self.model.constraint_switches(self.constraints_on)  # unknown names: ValueError
        if self.P_seq is not None:
            Ps = as_array("P_seq", self.P_seq, (self.N, NX, NX))
            _check_psd_stack("P_seq", Ps)
            object.__setattr__(self, "P_seq", Ps)

    @property
    def nu(self) -> int:
        return self.model.nu

    @property
    def nx(self) -> int:
        return self.model.nx

    @property
    def switches(self) -> tuple[np.ndarray, np.ndarray]:
        """(g_on (ng,), h_on (nh,)) in {0, 1}: the model's inequalities this problem holds."""
        return self.model.constraint_switches(self.constraints_on)

    @property
    def constrained(self) -> bool:
        """Some state bound is finite or some model inequality is held (the augmented-Lagrangian
        loop of constrained.py runs)."""
        g_on, h_on = self.switches
        return self.state_bounds.active or bool(g_on.any() or h_on.any())

    def control_reference(self, squash: bool) -> np.ndarray:
        """(nu,) what the stage cost's (u - u_ref)'R(u - u_ref) takes as u_ref (model.cost_reference)."""
        from .model import cost_reference
        return cost_reference(self.weights, self.bounds if squash else None)

    def stage_weights(self) -> np.ndarray:
        """(N, nx, nx) stage weights P^i."""
        if self.P_seq is not None:
            return self.P_seq
        return np.broadcast_to(self.weights.P, (self.N, self.nx, self.nx))


def _check_psd_stack(name: str, Ps: np.ndarray) -> None:
    """check_psd on every Ps[i] (N, nx, nx) in one batched call; the error names the first bad i."""
    asym = ~np.isclose(Ps, Ps.transpose(0, 2, 1), rtol=1e-12, atol=1e-12).all(axis=(1, 2))
    ev = np.linalg.eigvalsh(Ps)
    bad = asym | (ev.min(axis=1) < -1e-12 * np.maximum(1.0, np.abs(ev).max(axis=1)))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        check_psd(f"{name}[{i}]", Ps[i])  # raises with the reason
