"""Online estimation for the receding-horizon controller: identification of the arm's base
parameters and a Kalman filter on the measured state.

Base parameters. The dynamics of eq. 4.1 (with the corrected Coriolis row) are linear in
theta = (a1, a2, a3, a4, a5, b1, b2):

    M(q) qdd + c(q, qd) + e(q) + B qd = Y(q, qd, qdd) theta = tau,

    a1 = I1 + m1 d1^2 + I2 + m2 (l1^2 + d2^2),  a2 = m2 l1 d2,  a3 = I2 + m2 d2^2,
    a4 = g (m1 d1 + m2 l1),  a5 = g m2 d2,  b1, b2 viscous damping.

Only theta enters the dynamics (l2 only places the tip), so identifying theta identifies the
model. Over one control period of a zero-order hold, integrating the equation of motion with
the midpoint rule gives, to O(dt^2) relative error,

    Y(q_m, qd_m, (qd_{k+1} - qd_k) / dt) theta = tau_k,   q_m, qd_m the interval's midpoint,

so no acceleration is differentiated twice. ``ParameterEstimator`` accumulates these rows in
information form (MAP estimate with a Gaussian prior at the nominal parameters), weighting each
interval by the covariance that measurement noise puts on its equation error:
(2 sigma_qd^2 / dt^2) M M' + sigma_tau^2 I (N m)^2. ``params_from_base`` turns theta back into
one PhysicalParams that realises it, which the generated model takes at run time.

State filter. ``StateFilter`` is an extended Kalman filter with the controller's own discrete
model (RK4 or Euler at dt, its current parameters) as the prediction and the full measured state
as the observation; process noise is an unmodelled joint acceleration of std ``accel_std``.

The controller (mpc.py) feeds both with what it sees and applies: measured states and the
joint torques of its own controls, shifted by the actuation delay it knows of (torque
disturbances, and a delay it was not told of, are unknown to it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..model import Model
from ..options_schema import default as _default
from ..types import as_array
from .params import PhysicalParams, robot_of_model

NX = 4  # the arm's state dimension

BASE_NAMES = ("a1", "a2", "a3", "a4", "a5", "b1", "b2")
NIS_GATE = 18.47  # chi-square quantile 0.999 with 4 degrees of freedom
N_BASE = len(BASE_NAMES)


class UnrealizableParameters(ValueError):
    """Base parameters that no physical 2R arm has (e.g. a non-positive inertia)."""


def base_parameters(p: PhysicalParams) -> np.ndarray:
    """theta (7,) = (a1, a2, a3, a4, a5, b1, b2) of ``p`` (units kg m^2, kg m^2, kg m^2, N m, N m,
    N m s/rad, N m s/rad)."""
    a1 = p.I1 + p.m1 * p.d1 ** 2 + p.I2 + p.m2 * (p.l1 ** 2 + p.d2 ** 2)
    a2 = p.m2 * p.l1 * p.d2
    a3 = p.I2 + p.m2 * p.d2 ** 2
    a4 = p.g * (p.m1 * p.d1 + p.m2 * p.l1)
    a5 = p.g * p.m2 * p.d2
    return np.array([a1, a2, a3, a4, a5, p.b1, p.b2])


def params_from_base(theta, template: PhysicalParams = PhysicalParams()) -> PhysicalParams:
    """A PhysicalParams whose base parameters are ``theta`` (7,); g and l2 are taken from
    ``template``, and m2, d1 from it where that keeps every inertia positive (the split of mass,
    centre-of-mass distance and inertia is not identifiable; the dynamics do not depend on it).
    Negative damping estimates are set to 0. Raises UnrealizableParameters when no physical arm
    has these base parameters (M(q) not positive definite for some q, or a5, a2 <= 0)."""
    theta = as_array("theta", theta, (N_BASE,))
    a1, a2, a3, a4, a5, b1, b2 = (float(v) for v in theta)
    g = template.g
    if g <= 0:
        raise UnrealizableParameters("the template's g must be positive")
    if not (a2 > 0 and a3 > 0 and a5 > 0):
        raise UnrealizableParameters(f"a2, a3, a5 must be positive, got {a2:.4g}, {a3:.4g}, {a5:.4g}")
    # a5 = g m2 d2 and a2 = m2 l1 d2 fix l1 = g a2 / a5 whatever m2 is. Then, with d2 = a5 / (g m2):
    # I2 = a3 - a5^2 / (g^2 m2) > 0, m1 d1 = a4 / g - m2 l1 > 0, I1 + m1 d1^2 = a1 - a3 - m2 l1^2 > 0,
    # i.e. m2 in (lo, hi); the template's m2 is kept when it lies well inside.
    l1 = g * a2 / a5
    lo = a5 ** 2 / (g ** 2 * a3)
    hi = min((a1 - a3) / l1 ** 2, a4 / (g * l1))
    if not lo < hi:
        raise UnrealizableParameters(
            f"no positive masses and inertias realise theta = {np.round(theta, 6).tolist()} "
            f"(the mass of link 2 would need {lo:.4g} < m2 < {hi:.4g})")
    m2 = template.m2 if 1.25 * lo < template.m2 < 0.8 * hi else math.sqrt(lo * hi)
    d2 = a5 / (g * m2)
    I2 = a3 - m2 * d2 ** 2
    c = a4 / g - m2 * l1
    r = a1 - a3 - m2 * l1 ** 2
    d1 = template.d1 if 0 < template.d1 <= 0.8 * r / c else 0.5 * r / c  # I1 = r - c d1 >= r / 5
    m1 = c / d1
    I1 = r - m1 * d1 ** 2
    return replace(template, m1=m1, m2=m2, l1=l1, d1=d1, d2=d2, I1=I1, I2=I2, b1=max(b1, 0.0), b2=max(b2, 0.0))


def mass_matrix(q2: float, theta: np.ndarray) -> np.ndarray:
    """M(q) (2, 2) of eq. 4.1 from the base parameters."""
    a1, a2, a3 = theta[0], theta[1], theta[2]
    c2 = math.cos(q2)
    return np.array([[a1 + 2 * a2 * c2, a3 + a2 * c2], [a3 + a2 * c2, a3]])


def regressor(q, qd, qdd) -> np.ndarray:
    """Y (2, 7) with Y theta = M(q) qdd + c(q, qd) + e(q) + B qd (eq. 4.1)."""
    q1, q2 = q
    v1, v2 = qd
    w1, w2 = qdd
    s1, s2, c2, s12 = math.sin(q1), math.sin(q2), math.cos(q2), math.sin(q1 + q2)
    return np.array([
        [w1, 2 * c2 * w1 + c2 * w2 - s2 * v2 * (v2 + 2 * v1), w2, s1, s12, v1, 0.0],
        [0.0, c2 * w1 + s2 * v1 ** 2, w1 + w2, 0.0, s12, 0.0, v2],
    ])


def interval_regressor(x0: np.ndarray, x1: np.ndarray, dt: float) -> np.ndarray:
    """Y (2, 7) of one zero-order-hold period from x0 to x1 (nx,) over dt s: midpoint rule,
    Y theta = tau (the torque held over the period) to O(dt^2) relative error."""
    xm = 0.5 * (x0 + x1)
    return regressor(xm[:2], xm[2:], (x1[2:] - x0[2:]) / dt)


# -- options ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class EstimationOptions:
    """What the controller estimates online and with which noise model.

    identify: identify the base parameters and give the model the estimate;
    filter: feed the controller the Kalman-filtered state instead of the raw measurement;
    q_std [rad], qd_std [rad/s]: the sensor's noise std (set them to your encoders');
    accel_std [rad/s^2]: std of the joint accelerations the model does not explain beyond its
        parameter error (filter; the parameter error's share is added, see StateFilter);
    torque_std [N m]: std of the joint torques the model does not explain (identification);
    prior_rel_std [-]: prior std of a1..a5 relative to their nominal values;
    damping_prior_std [N m s/rad]: prior std of b1, b2 about their nominal values;
    window [knots]: intervals summed into one identification row (see ParameterEstimator; the
        estimator runs at the knots, every dt, also with a faster control rate);
    update_every [knots]: how often the model takes the newest estimate;
    min_intervals [knots]: intervals observed before the first update;
    friction: also identify Coulomb friction cf1, cf2 [N m] (columns atan(friction_slope qd)); the
        controller then plans with the *_friction model and the law cf atan(friction_slope qd)
        (docs/friction.md);
    friction_slope [s/rad] > 0: the slope kf of the controller's friction law (the plant's may be
        steeper: the benchmark's is 100);
    friction_prior_std [N m] > 0: prior std of cf1, cf2 about their nominal values;
    identification_slope [s/rad] >= 0: the slope of the friction columns (the law the identification
        assumes the plant has, e.g. the benchmark's 100); 0: friction_slope, the model's;
    filter_friction: estimate cf1, cf2 in the Kalman filter's state (a joint state and parameter
        EKF: the positions' trajectory tells the friction apart far better than the window sums of
        noisy velocities, docs/friction.md) instead of the identification's window regression;
        needs identify, friction and filter; the model takes the filter's cf at every update;
    filter_friction_walk [N m/sqrt(s)] > 0: the random walk of cf1, cf2 in that filter (how fast it
        lets the friction change); their prior std is friction_prior_std;
    rotor: also identify the rotor inertia Ir [kg m^2] (the gear ratio gr is the controller's), whose
        reflected inertia gr^2 Ir + Ir, -gr Ir, gr^2 Ir the base parameters cannot represent (the
        controller then plans with a friction model, which has the rotor terms); rotor_prior_std
        [kg m^2] > 0: its prior std about the controller's Ir;
    identify_base: false holds the base parameters a1..a5, b1, b2 at their nominal values (prior std
        BASE_FROZEN_REL_STD relative, i.e. only friction / bias are identified: the controller was
        given its rigid-body parameters), and the filter keeps its own trust in the model
        (prior_rel_std) instead of taking the identification's;
    identify_damping: with identify_base false, identify b1, b2 all the same (prior std
        damping_prior_std about their nominal values; a1..a5 held): a robot whose rigid-body
        parameters are known but whose joints' viscous damping is not; with filter_friction b1, b2
        are estimated in the state filter's state beside cf (not in the window regression, which
        has no friction columns then);
    friction_rate [N m/s] >= 0: the most the model's cf1, cf2 may change per second of the run (each
        update moves them toward the estimate by at most friction_rate times the time since the
        previous one); 0: no limit, the model takes the estimate;
    freeze_after [s] >= 0: the model takes no new parameters after this much of the run (the
        identification of the start of the swing-up, then a fixed model); 0: never frozen;
    bias: also estimate a constant torque bias [N m] on the actuated joint (a random walk: integral
        action), cancelled at the input while the controller holds the target (mpc.py);
    bias_walk_std [N m per window]: the random walk's std per identification window;
    bias_prior_std [N m] > 0: prior std of the bias about 0;
    filter_every_period: with a control rate faster than the knots (control_dt < dt, the rate
        controller of ddp_runtime.controller) the state filter also takes the measurements between
        knots, one update per control period (``OnlineEstimator.observe_between``), and the plan's
        local policy between knots uses its estimate instead of the raw measurement; false: the
        filter runs at the knots only (the identification does either way). Needs filter.
    """

    # the defaults: the options schema's (ddp_runtime/options_schema.py, [estimation]; units above)
    identify: bool = _default("estimation.identify")
    filter: bool = _default("estimation.filter")
    q_std: float = _default("estimation.q_std")
    qd_std: float = _default("estimation.qd_std")
    accel_std: float = _default("estimation.accel_std")
    torque_std: float = _default("estimation.torque_std")
    prior_rel_std: float = _default("estimation.prior_rel_std")
    damping_prior_std: float = _default("estimation.damping_prior_std")
    window: int = _default("estimation.window")
    update_every: int = _default("estimation.update_every")
    min_intervals: int = _default("estimation.min_intervals")
    friction: bool = _default("estimation.friction")
    friction_slope: float = _default("estimation.friction_slope")
    friction_prior_std: float = _default("estimation.friction_prior_std")
    identification_slope: float = _default("estimation.identification_slope")
    filter_friction: bool = _default("estimation.filter_friction")
    filter_friction_walk: float = _default("estimation.filter_friction_walk")
    rotor: bool = _default("estimation.rotor")
    rotor_prior_std: float = _default("estimation.rotor_prior_std")
    identify_base: bool = _default("estimation.identify_base")
    identify_damping: bool = _default("estimation.identify_damping")
    friction_rate: float = _default("estimation.friction_rate")
    freeze_after: float = _default("estimation.freeze_after")
    bias: bool = _default("estimation.bias")
    bias_walk_std: float = _default("estimation.bias_walk_std")
    bias_prior_std: float = _default("estimation.bias_prior_std")
    filter_every_period: bool = _default("estimation.filter_every_period")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, bool):
                    raise ValueError(f"estimation {f.name} must be true or false, got {v!r}")
            elif f.name in ("window", "update_every", "min_intervals"):
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                    raise ValueError(f"estimation {f.name} must be an integer >= 1, got {v!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise ValueError(f"estimation {f.name} must be a finite number >= 0, got {v!r}")
        for name in ("accel_std", "prior_rel_std", "damping_prior_std", "friction_slope", "friction_prior_std",
                     "bias_prior_std", "rotor_prior_std", "filter_friction_walk"):
            if getattr(self, name) <= 0:
                raise ValueError(f"estimation {name} must be > 0, got {getattr(self, name)!r}")
        if self.filter_friction and not (self.identify and self.friction and self.filter):
            raise ValueError("estimation filter_friction needs identify, friction and filter to be true")
        if self.identify_damping and self.identify_base:
            # an option without effect is refused: identify_base identifies b1, b2 already
            raise ValueError("estimation identify_damping applies with identify_base = false (identify_base "
                             "identifies b1, b2 already)")
        if self.filter_every_period and not self.filter:
            raise ValueError("estimation filter_every_period needs filter to be true")
        if self.filter_friction and self.q_std == 0 and self.qd_std == 0:
            raise ValueError("estimation filter_friction needs a sensor noise model (q_std or qd_std > 0): "
                             "the filter passes an exact sensor's states through")
        if self.qd_std == 0 and self.torque_std == 0:
            raise ValueError("estimation needs qd_std > 0 or torque_std > 0 (the identification's noise model)")

    @property
    def active(self) -> bool:
        return self.identify or self.filter


# -- base-parameter identification ----------------------------------------------------------
#: prior std of the base parameters relative to their nominal values (b1, b2: in N m s/rad) with
#: identify_base = false: they then move by ~1e-8 of themselves. Their prior precision dominates
#: their rows of the information matrix, so the solve for the others is not harmed (tested in
#: tests/test_friction.py: cf as with the base parameters known)
BASE_FROZEN_REL_STD = 1e-8
#: names of the optional features after the base parameters: Coulomb friction (N m) and the
#: torque bias on the actuated joint (N m)
FRICTION_NAMES = ("cf1", "cf2")
DAMPING_NAMES = ("b1", "b2")
ROTOR_NAME = "Ir"
BIAS_NAME = "bias"


def rotor_column(qdd: np.ndarray, gr: float) -> np.ndarray:
    """(2, 1) column of the rotor inertia Ir in Y theta = tau: its reflected inertia
    [[gr^2 + 1, -gr], [-gr, gr^2]] times the joint accelerations qdd (2,)."""
    w1, w2 = (float(v) for v in qdd)
    return np.array([[(gr ** 2 + 1) * w1 - gr * w2], [-gr * w1 + gr ** 2 * w2]])


def friction_columns(qd: np.ndarray, slope: float) -> np.ndarray:
    """(2, 2) columns of cf1, cf2 in Y theta = tau: diag(atan(slope qd)) at the speeds qd (2,)."""
    return np.diag(np.arctan(slope * np.asarray(qd, dtype=float)))


def bias_column(joint: int) -> np.ndarray:
    """(2, 1) column of a torque bias d on ``joint`` (0 or 1): the plant gets tau + d, so
    Y theta - e_joint d = tau."""
    col = np.zeros((2, 1))
    col[joint, 0] = -1.0
    return col


class ParameterEstimator:
    """MAP estimate of theta = (a1..a5, b1, b2[, cf1, cf2][, bias]) from zero-order-hold
    intervals (x_k, tau_k, x_{k+1}); ``names`` gives the order.

    prior: the nominal PhysicalParams (prior mean, and the template for params_from_base);
    dt [s]: the hold period; bias_joint: the actuated joint whose torque bias is estimated (with
    options.bias), None for none. The rows of ``window`` consecutive intervals are summed before they
    enter the estimate: the acceleration terms then telescope (sum M (qd_{j+1} - qd_j) / dt), so
    measurement noise on qd stays O(sigma_qd / dt) while the signal grows with the window, which
    keeps the errors-in-variables bias of least squares (noise in the regressor shrinks the
    estimate) small. Information form: A = Lambda_0 + sum Y' W Y, b = Lambda_0 theta_0 +
    sum Y' W tau, theta = A^-1 b, with W the inverse covariance of a window's equation error,
    (2 sigma_qd^2 / dt^2) M M' + window sigma_tau^2 I. With options.friction the rows carry the
    columns atan(friction_slope qd) at the interval's midpoint (friction_columns). With a bias the
    bias is a random walk: before each window its variance grows by bias_walk_std^2 (a Kalman time
    update in information form), so the estimate follows a slowly changing bias (integral action).
    """

    def __init__(self, prior: PhysicalParams, dt: float, options: EstimationOptions = EstimationOptions(),
                 bias_joint: int | None = None):
        self.prior = prior
        self.dt = float(dt)
        self.options = options
        self.bias_joint = bias_joint if options.bias else None
        self.friction = options.friction and not options.filter_friction  # cf in the regression
        names = BASE_NAMES + (FRICTION_NAMES if self.friction else ()) + ((ROTOR_NAME,) if options.rotor else ())
        self.names = names + ((BIAS_NAME,) if self.bias_joint is not None else ())
        theta0 = [base_parameters(prior)]
        if options.identify_base:
            std = [options.prior_rel_std * np.abs(theta0[0][:5]), [options.damping_prior_std] * 2]
        else:
            # identify_damping with filter_friction: b1, b2 in the state filter (StateFilter), held here
            here = options.identify_damping and not options.filter_friction
            damping = options.damping_prior_std if here else BASE_FROZEN_REL_STD
            std = [BASE_FROZEN_REL_STD * np.abs(theta0[0][:5]), [damping] * 2]
        if self.friction:
            theta0.append([prior.cf1, prior.cf2])
            std.append([options.friction_prior_std] * 2)
        if options.rotor:
            theta0.append([prior.Ir])
            std.append([options.rotor_prior_std])
        if self.bias_joint is not None:
            theta0.append([0.0])
            std.append([options.bias_prior_std])
        self.theta0 = np.concatenate(theta0).astype(float)
        std = np.concatenate(std).astype(float)
        Lambda0 = np.diag(1.0 / std ** 2)
        self._A = Lambda0.copy()
        self._b = Lambda0 @ self.theta0
        self._Yw = np.zeros((2, len(self.names)))
        self._tw = np.zeros(2)
        self._q2w = 0.0
        self._nw = 0
        self.intervals = 0
        self.rejected = 0  # estimates that no physical arm realises (kept the previous model)

    def row(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """Y (2, len(names)) of one interval from x0 to x1 (nx,)."""
        Y = interval_regressor(x0, x1, self.dt)
        cols = [Y]
        if self.friction:
            o = self.options
            cols.append(friction_columns(0.5 * (x0[2:] + x1[2:]), o.identification_slope or o.friction_slope))
        if self.options.rotor:
            cols.append(rotor_column((x1[2:] - x0[2:]) / self.dt, self.prior.gr))
        if self.bias_joint is not None:
            cols.append(bias_column(self.bias_joint))
        return np.hstack(cols) if len(cols) > 1 else Y

    def known_torque(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray | None:
        """(2,) joint torques of the prior's terms that the regression has no columns for over the
        interval x0 -> x1: the rotor's reflected inertia (prior Ir > 0 not identified) and Coulomb
        friction (prior cf > 0 without friction in the estimate). Y theta = tau minus these, so the
        base parameters do not absorb them (params() keeps them from the prior: counted once).
        None when there are none."""
        p, o = self.prior, self.options
        out = None
        if p.Ir != 0.0 and not o.rotor:
            out = rotor_column((x1[2:] - x0[2:]) / self.dt, p.gr)[:, 0] * p.Ir
        if (p.cf1 != 0.0 or p.cf2 != 0.0) and not o.friction:
            f = friction_columns(0.5 * (x0[2:] + x1[2:]), p.kf) @ np.array([p.cf1, p.cf2])
            out = f if out is None else out + f
        return out

    def add(self, x0: np.ndarray, tau: np.ndarray, x1: np.ndarray) -> None:
        """One interval: measured states x0, x1 (nx,) and the joint torques tau (2,) held between."""
        self._Yw += self.row(x0, x1)
        known = self.known_torque(x0, x1)
        self._tw += tau if known is None else tau - known
        self._q2w += 0.5 * (x0[1] + x1[1])
        self._nw += 1
        self.intervals += 1
        if self._nw == self.options.window:
            self._absorb()

    def _absorb(self) -> None:
        o, n = self.options, self._nw
        if self.bias_joint is not None and o.bias_walk_std > 0:
            theta = self.theta()
            P = np.linalg.inv(self._A)
            P[-1, -1] += o.bias_walk_std ** 2
            self._A = np.linalg.inv(P)
            self._b = self._A @ theta
        M = mass_matrix(self._q2w / n, self.theta0)
        cov = (2.0 * o.qd_std ** 2 / self.dt ** 2) * (M @ M.T) + n * o.torque_std ** 2 * np.eye(2)
        YtW = self._Yw.T @ np.linalg.inv(cov)
        self._A += YtW @ self._Yw
        self._b += YtW @ self._tw
        self._Yw[:] = 0.0
        self._tw[:] = 0.0
        self._q2w, self._nw = 0.0, 0

    def theta(self) -> np.ndarray:
        """Current MAP estimate (len(names),) (from the completed windows)."""
        return np.linalg.solve(self._A, self._b)

    def covariance(self) -> np.ndarray:
        """(n, n) posterior covariance of theta under the noise model."""
        return np.linalg.inv(self._A)

    def relative_std(self, theta: np.ndarray | None = None) -> float:
        """Largest posterior std of a1..a5 relative to the estimate ``theta`` (default: the
        current one; inf if an estimate is 0)."""
        theta = self.theta() if theta is None else theta
        sd = np.sqrt(np.diag(self.covariance())[:5])
        with np.errstate(divide="ignore"):
            return float((sd / np.abs(theta[:5])).max())

    def bias(self, theta: np.ndarray | None = None) -> float:
        """The torque bias estimate [N m] on bias_joint (0 without one)."""
        if self.bias_joint is None:
            return 0.0
        return float((self.theta() if theta is None else theta)[-1])

    def params(self, theta: np.ndarray | None = None) -> PhysicalParams | None:
        """PhysicalParams realising the estimate ``theta`` (default: the current one), or None if
        no physical arm does. Friction estimates below 0 are set to 0; the law's slope is
        options.friction_slope."""
        theta = self.theta() if theta is None else theta
        try:
            p = params_from_base(theta[:N_BASE], self.prior)
        except UnrealizableParameters:
            self.rejected += 1
            return None
        if self.friction:
            p = replace(p, cf1=max(float(theta[N_BASE]), 0.0), cf2=max(float(theta[N_BASE + 1]), 0.0),
                        kf=self.options.friction_slope)
        elif self.options.friction:  # cf from the state filter (OnlineEstimator), the law's slope here
            p = replace(p, kf=self.options.friction_slope)
        if self.options.rotor:
            p = replace(p, Ir=max(float(theta[self.names.index(ROTOR_NAME)]), 0.0))
        return p


# -- state filter ----------------------------------------------------------------------------
def _noise_gain(dt: float) -> np.ndarray:
    """(4, 2): how an acceleration held over dt s moves the state [q, qd] (dt^2/2, dt)."""
    return np.array([[0.5 * dt ** 2, 0.0], [0.0, 0.5 * dt ** 2], [dt, 0.0], [0.0, dt]])


class StateFilter:
    """Extended Kalman filter: prediction by the controller's discrete model, observation of the
    full state. ``update(z, u_prev)`` -> the filtered state (nx,) after measuring z (nx,), where
    u_prev (nu,) is the control held since the previous measurement (None at the first one).

    Process noise: an unexplained joint acceleration per axis of std
    accel_std + model_rel_std |qdd_model|, held over the period (qd gains dt w, q gains dt^2/2 w),
    where model_rel_std is how wrong the model's accelerations may be, relative (set by the
    identification as its estimate sharpens: see OnlineEstimator). An innovation beyond the
    0.999 chi-square gate (NIS > 18.47: a disturbance the model does not know, e.g. a torque
    impulse) inflates the predicted covariance by NIS / gate, so the filter does not lag it.

    With options.filter_friction the filter's state also holds the Coulomb coefficients cf (2,)
    [N m] (``cf``; prior: the params' cf with std friction_prior_std; a random walk of
    filter_friction_walk sqrt(dt) per period): the prediction runs the model with max(cf, 0), its
    sensitivity to cf by forward differences of the model's step (cf enters the continuous
    dynamics linearly), and the NIS gate inflates the state's block only (the friction is not a
    disturbance). With options.identify_damping as well, the viscous damping b1, b2 [N m s/rad] are in
    the state after cf (``b``; prior: the params' b with std damping_prior_std; the same random walk
    filter_friction_walk, per sqrt(s) in N m s/rad): cf and b are then estimated jointly.
    ``param_names`` and ``theta_p`` give the parameters in the state and their values."""

    def __init__(self, model: Model, params: PhysicalParams, dt: float,
                 options: EstimationOptions = EstimationOptions()):
        self.model = model
        self.params = params
        self.dt = float(dt)
        o = options
        self.accel_std = o.accel_std
        self.model_rel_std = o.prior_rel_std
        self.exact_sensor = o.q_std == 0 and o.qd_std == 0  # nothing to filter: update() returns z
        # a floor (std 1e-6) keeps S = P_pred + R well conditioned: the process noise has rank 2
        self._R = np.diag([o.q_std ** 2, o.q_std ** 2, o.qd_std ** 2, o.qd_std ** 2]) + 1e-12 * np.eye(NX)
        self._G = _noise_gain(self.dt)
        self.x: np.ndarray | None = None
        self.P = self._R.copy()
        self.inflations = 0  # updates whose innovation failed the NIS gate
        self.estimate_friction = o.filter_friction
        # with identify_damping as well, b1, b2 beside cf (the identification's window regression has
        # no friction columns then, and would read the Coulomb torque as damping; cf estimated before
        # b would read the damping as friction: docs/friction.md, "Coulomb friction and damping")
        self.estimate_damping = o.filter_friction and o.identify_damping
        #: the parameters in the filter's state, in order (their values: ``theta_p``)
        self.param_names = (FRICTION_NAMES if self.estimate_friction else ()) + (
            DAMPING_NAMES if self.estimate_damping else ())
        self.theta_p = np.array([getattr(params, k) for k in self.param_names], dtype=float)
        prior_std = [o.friction_prior_std if k in FRICTION_NAMES else o.damping_prior_std for k in self.param_names]
        self._P_cf = np.diag(np.square(prior_std)) if prior_std else np.zeros((0, 0))  # before the first prediction
        self._Q_cf = np.eye(self.theta_p.size) * o.filter_friction_walk ** 2 * self.dt

    def update(self, z: np.ndarray, u_prev: np.ndarray | None, dt: float | None = None) -> np.ndarray:
        """dt [s]: the time since the previous measurement, over which u_prev was held (default: the
        filter's dt, one knot; the control period when it also takes the measurements between knots)."""
        z = np.asarray(z, dtype=float)
        dt = self.dt if dt is None else float(dt)
        if self.exact_sensor:
            self.x = z.copy()
            return z.copy()
        if self.x is None or u_prev is None:
            self.x, self.P = z.copy(), self._R.copy()
            return self.x.copy()
        n = NX + self.theta_p.size
        if self.P.shape != (n, n):  # the first prediction: cf's prior beside the state's
            P = np.zeros((n, n))
            P[:NX, :NX], P[NX:, NX:] = self.P, self._P_cf
            self.P = P
        p = self._prediction_params()
        d = self.model.step_jacobians(self.x, u_prev, p, dt)
        x_pred = d.x_next
        F, Q = self._transition(d.F_x, p, u_prev, x_pred, dt)
        P_pred = F @ self.P @ F.T + Q
        S = P_pred[:NX, :NX] + self._R
        nu = z - x_pred
        nis = float(nu @ np.linalg.solve(S, nu))  # normalised innovation squared, chi2(nx) if consistent
        if nis > NIS_GATE:
            # the measurement is far from what the model expects (a disturbance it does not know):
            # inflate the state's predicted covariance (not cf's) so the estimate follows it at once
            f = nis / NIS_GATE
            P_pred[:NX, :NX] *= f
            P_pred[:NX, NX:] *= math.sqrt(f)
            P_pred[NX:, :NX] *= math.sqrt(f)
            S = P_pred[:NX, :NX] + self._R
            self.inflations += 1
        K = np.linalg.solve(S, P_pred[:NX, :]).T  # (n, NX): P_pred H' S^-1, H = [I 0]
        state = np.concatenate([x_pred, self.theta_p]) + K @ nu
        I_KH = np.eye(n)
        I_KH[:, :NX] -= K
        self.P = I_KH @ P_pred @ I_KH.T + K @ self._R @ K.T  # Joseph form
        if not np.isfinite(state).all():  # a diverged prediction: restart the state from the measurement
            self.x = z.copy()
            self.P[:NX, :] = 0.0
            self.P[:, :NX] = 0.0
            self.P[:NX, :NX] = self._R
            return self.x.copy()
        self.x, self.theta_p = state[:NX], state[NX:]
        return self.x.copy()

    def _transition(self, F_x, p: PhysicalParams, u_prev: np.ndarray, x_pred: np.ndarray, dt: float):
        """(F, Q) (n, n) of the prediction over dt s from the step's F_x (nx, nx): F_x and the process
        noise of an unexplained acceleration; with cf in the state also d x_next / d cf (forward
        differences: cf enters the dynamics linearly) and cf's random walk."""
        qdd = (x_pred[2:] - self.x[2:]) / dt
        G = self._G if dt == self.dt else _noise_gain(dt)
        Gw = G * (self.accel_std + self.model_rel_std * np.abs(qdd))
        if not self.estimate_friction:
            return F_x, Gw @ Gw.T
        m = self.theta_p.size
        n = NX + m
        J = np.empty((NX, m))
        h = 1e-6  # N m (N m s/rad): cf, b ~ 0.01-0.2, the step is smooth in them; round-off ~1e-10 relative
        for i, name in enumerate(self.param_names):
            p_i = replace(p, **{name: getattr(p, name) + h})
            J[:, i] = (self.model.step(self.x, u_prev, p_i, dt) - x_pred) / h
        F, Q = np.eye(n), np.zeros((n, n))
        F[:NX, :NX], F[:NX, NX:] = F_x, J
        Q[:NX, :NX], Q[NX:, NX:] = Gw @ Gw.T, self._Q_cf * (dt / self.dt)
        return F, Q

    @property
    def cf(self) -> np.ndarray:
        """(2,) the filter's cf1, cf2 [N m] (filter_friction; (0,) otherwise)."""
        return self.theta_p[:len(FRICTION_NAMES)] if self.estimate_friction else self.theta_p[:0]

    @property
    def b(self) -> np.ndarray:
        """(2,) the filter's b1, b2 [N m s/rad] (filter_friction and identify_damping; (0,) otherwise)."""
        return self.theta_p[-len(DAMPING_NAMES):] if self.estimate_damping else self.theta_p[:0]

    def _prediction_params(self) -> PhysicalParams:
        """The parameters the prediction uses: model_params, but with identify_damping the filter's
        cf and b as they are, also below 0 (they enter the dynamics linearly; a clipped state, which
        the prediction does not see, drifts as cf and b trade against each other: measured with
        b = 0 in the plant; projecting the state onto >= 0 instead ratchets the other up)."""
        if not self.estimate_damping:
            return self.model_params()
        return replace(self.params, **{k: float(v) for k, v in zip(self.param_names, self.theta_p)})

    def model_params(self) -> PhysicalParams:
        """The parameters for the plan: ``params``, with the filter's cf (and b) (>= 0) if it
        estimates them."""
        if not self.param_names:
            return self.params
        return replace(self.params, **{k: max(float(v), 0.0) for k, v in zip(self.param_names, self.theta_p)})


# -- both, as the controller uses them ------------------------------------------------------
class OnlineEstimator:
    """What RecedingHorizonController calls: ``observe(z)`` -> the state to plan from;
    ``applied(u)`` with the control the plant gets during the coming period (the commanded one,
    or with a known actuation delay the one commanded that many periods earlier);
    ``params_update()`` -> new PhysicalParams or None; ``input_offset()`` -> the estimated torque
    bias in the control space (nu,), which the controller subtracts from its control while it holds
    the target (zeros without options.bias).

    With options.friction the prior's friction law takes options.friction_slope (the model must
    be a *_friction one: experiments.build_controller picks it); with options.filter_friction the
    model's cf come from the state filter (StateFilter.cf) at every update. With options.bias (the
    pendubot and the acrobot: one actuated joint) the filter predicts with u + bias, the torque the
    model believes reached the plant."""

    def __init__(self, model: Model, params: PhysicalParams, dt: float,
                 options: EstimationOptions = EstimationOptions()):
        if not isinstance(options, EstimationOptions):
            raise TypeError(f"options must be an EstimationOptions, got {type(options).__name__}")
        self._init_args = (model, params, dt, options)
        self.options = options
        self.actuation = robot_of_model(model.name, model.library.directory).actuation
        if options.friction:
            params = replace(params, kf=options.friction_slope)
        joints = np.flatnonzero(np.abs(self.actuation).sum(axis=1))
        if options.bias and len(joints) != 1:
            raise ValueError(f"estimation bias needs one actuated joint; model {model.name!r} has {len(joints)}")
        bias_joint = int(joints[0]) if options.bias else None
        self.identifier = ParameterEstimator(params, dt, options, bias_joint) if options.identify else None
        self.filter = StateFilter(model, params, dt, options) if options.filter else None
        self._z_prev: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        self._since_update = 0
        self._offset = np.zeros(self.actuation.shape[1])
        self._dt = float(dt)
        self._cf_model = np.array([params.cf1, params.cf2], dtype=float)  # what the model has (friction_rate)
        self._last_update_intervals = 0
        self.updates: list[tuple[int, np.ndarray]] = []  # (intervals seen, theta) at each model update
        # filter_every_period: the control held over the current control period and its length (s)
        self._period_input: tuple[np.ndarray, float] | None = None

    @property
    def filters_every_period(self) -> bool:
        """The state filter takes every control period's measurement (options.filter_every_period):
        the rate controller then calls period_input and observe_between between knots."""
        return self.filter is not None and self.options.filter_every_period

    def period_input(self, u: np.ndarray, dt: float) -> None:
        """The control u (nu,) held over the coming control period of dt s (filters_every_period):
        the filter's input up to the next measurement, between knots or at one."""
        self._period_input = (np.asarray(u, dtype=float).copy(), float(dt))

    def observe_between(self, z: np.ndarray) -> np.ndarray:
        """A measurement z (nx,) between knots (filters_every_period): the state filter's update
        over the last control period -> the filtered state (nx,); no identification row (those
        are the knots'). Without filters_every_period (or before period_input) z itself."""
        z = np.asarray(z, dtype=float)
        if not self.filters_every_period or self._period_input is None:
            return z.copy()
        return self._filter_over_period(z)

    def _filter_over_period(self, z: np.ndarray) -> np.ndarray:
        """The state filter's update from the control held over the last control period."""
        u, dt = self._period_input
        return self.filter.update(z, u + self._offset, dt)

    def reset(self) -> None:
        """Forget everything: the estimator as constructed (a new run)."""
        self.__init__(*self._init_args)

    def observe(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        if self.identifier is not None and self._z_prev is not None and self._u_prev is not None:
            self.identifier.add(self._z_prev, self.actuation @ self._u_prev, z)
        self._z_prev = z.copy()
        if self.filters_every_period and self._period_input is not None:  # over the last control period
            x = self._filter_over_period(z)
        else:
            u_model = None if self._u_prev is None else self._u_prev + self._offset
            x = self.filter.update(z, u_model) if self.filter is not None else z.copy()
        self._since_update += 1
        return x

    def applied(self, u: np.ndarray) -> None:
        self._u_prev = np.asarray(u, dtype=float).copy()

    def input_offset(self) -> np.ndarray:
        """(nu,) the torque bias estimate [N m] mapped to the controls (zeros without a bias
        estimate), as of the last model update."""
        return self._offset.copy()

    def params_update(self) -> PhysicalParams | None:
        """New model parameters every ``update_every`` observations once ``min_intervals``
        intervals were seen; None otherwise (or when the estimate is not realisable).
        (Waiting until the estimate's relative std fell below 5 % was measured worse: the
        pendubot campaign of the README went from 46 to 38 successes in 50.)"""
        idf, o = self.identifier, self.options
        if idf is None or idf.intervals < o.min_intervals or self._since_update < o.update_every:
            return None
        if o.freeze_after > 0 and idf.intervals * self._dt > o.freeze_after:
            return None
        self._since_update = 0
        theta = idf.theta()
        if idf.bias_joint is not None:
            self._offset = self.actuation[idf.bias_joint] * idf.bias(theta)
        p = idf.params(theta)
        if p is not None and o.filter_friction:  # cf (and with identify_damping b) from the state filter
            f = self.filter.model_params()
            p = replace(p, **{k: getattr(f, k) for k in self.filter.param_names})
        if p is not None and o.friction and o.friction_rate > 0:
            step = o.friction_rate * (idf.intervals - self._last_update_intervals) * self._dt
            target = np.array([p.cf1, p.cf2])
            self._cf_model = self._cf_model + np.clip(target - self._cf_model, -step, step)
            p = replace(p, cf1=float(self._cf_model[0]), cf2=float(self._cf_model[1]))
        self._last_update_intervals = idf.intervals
        if p is not None:
            self.updates.append((idf.intervals, theta))
            if self.filter is not None:
                self.filter.params = p
                if o.identify_base:  # the filter trusts the model as much as the identification does
                    self.filter.model_rel_std = min(idf.relative_std(theta), o.prior_rel_std)
        return p
