"""Seeded fault injection for closed-loop swing-ups: model mismatch, measurement noise, torque
noise, a torque impulse, actuation delay, Coulomb friction and a constant torque bias.

    faults = FaultConfig(mismatch=0.1, q_noise=1e-3, qd_noise=1e-2, impulse=0.5)
    real = faults.realize(seed=7, robot=Robot.PENDUBOT, dt=0.01, steps=500, base=PhysicalParams())
    run_swingup(config, faults=real)        # real.plant_params, real.measure, real.disturbance, ...

Every draw is made up front in ``realize`` from ``numpy.random.default_rng`` on one child of
``SeedSequence(seed)`` per fault kind (parameters, damping, measurement noise, torque noise,
impulse), so a realisation depends on the seed alone: not on the order of the hook calls, nor on
the other fault kinds' levels. The draws are standardised (uniform in [-1, 1], standard normal,
...) and only then scaled by the levels, so the same seed at another level gives the same
"direction" of fault (common random numbers across a sweep).

Where the faults act (the plant is the 2R arm with joint torques tau (2,)):
  mismatch      each of m1 m2 l1 l2 d1 d2 I1 I2 b1 b2 of the plant scaled by its own factor,
                uniform in [1 - mismatch, 1 + mismatch] (g is not scaled; b is 0 by default so
                its factor only matters with non-zero base damping);
  damping       then b1, b2 each increased by a draw uniform in [0, damping] N m s/rad;
  friction      then cf1, cf2 each increased by friction * 2 / pi (not drawn): ``friction`` is the
                Coulomb torque's limit at speed [N m] of the plant's law cf atan(100 qd), on both
                joints (the controller is not told; see docs/friction.md);
  bias          a constant torque [N m] on the ACTUATED joint (the shoulder for the fully
                actuated arm) during the whole run, added to the plant's input disturbance;
  q_noise       Gaussian noise (std, rad) on the measured joint angles the controller sees;
  qd_noise      Gaussian noise (std, rad/s) on the measured joint speeds;
  torque_noise  white Gaussian noise (std, N m), one independent draw per control period, held
                over the period, on the ACTUATED joint(s) only (an unactuated joint has no
                motor): tau += actuation @ n, n ~ N(0, torque_noise^2 I_nu);
  impulse       one torque pulse of that magnitude (sign +-1 at random) on the actuated joint
                (the shoulder for the fully actuated arm), starting at a time drawn uniformly in
                impulse_window, lasting impulse_duration. The plant holds torques constant over
                a control period, so the pulse covers the periods s0 .. s0 + n - 1 with
                s0 = ceil(t_drawn / dt) and n = max(1, round(impulse_duration / dt)); describe()
                reports both the drawn and the applied start. A pulse drawn past the end of the
                run does not happen (describe()["impulse"]["in_run"] is False);
  delay_steps   the plant receives the control computed delay_steps periods earlier (zero
                torque before the first one arrives), see closed_loop.run_closed_loop.
Torque noise and the impulse are disturbances added after the controller's clipping: they may
take the joint torque past the input bounds (the controls themselves never do).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Callable

import numpy as np

from .params import PhysicalParams, Robot

NX = 4  # the arm's state dimension

#: Physical parameters of the plant scaled by the mismatch factors (g is a constant of nature).
MISMATCH_PARAMS = ("m1", "m2", "l1", "l2", "d1", "d2", "I1", "I2", "b1", "b2")
#: Order of the child seed sequences of SeedSequence(seed), one stream per fault kind.
STREAMS = ("params", "damping", "measurement", "torque", "impulse")


def _number(name: str, v, unit: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number ({unit}), got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite ({unit}), got {v!r}")
    return v


def _nonnegative(name: str, v, unit: str) -> float:
    v = _number(name, v, unit)
    if v < 0:
        raise ValueError(f"{name} must be >= 0 ({unit}), got {v!r}")
    return v


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


@dataclass(frozen=True)
class FaultConfig:
    """Levels of the faults injected into one closed-loop run (all zero: the nominal run).

    mismatch [-] in [0, 1): plant parameter factors uniform in [1 - mismatch, 1 + mismatch];
    damping [N m s/rad]: extra plant damping on each joint, uniform in [0, damping];
    q_noise [rad], qd_noise [rad/s]: std of the Gaussian measurement noise;
    torque_noise [N m]: std of the white torque noise on the actuated joint(s);
    impulse [N m], impulse_duration [s] > 0, impulse_window (t_lo, t_hi) [s]: one pulse;
    delay_steps [control periods] >= 0: actuation delay;
    friction [N m] >= 0: Coulomb friction's limit at speed added on both joints of the plant
        (cf += friction * 2 / pi in cf atan(100 qd));
    bias [N m], any sign: constant torque on the actuated joint.
    """

    mismatch: float = 0.0
    damping: float = 0.0
    q_noise: float = 0.0
    qd_noise: float = 0.0
    torque_noise: float = 0.0
    impulse: float = 0.0
    impulse_duration: float = 0.05
    impulse_window: tuple = (0.5, 4.0)
    delay_steps: int = 0
    friction: float = 0.0
    bias: float = 0.0

    def __post_init__(self):
        m = _nonnegative("mismatch", self.mismatch, "a relative factor")
        if m >= 1:
            raise ValueError(f"mismatch must be < 1 so that every scaled parameter stays positive, got {m!r}")
        object.__setattr__(self, "mismatch", m)
        for name, unit in (("damping", "N m s/rad"), ("q_noise", "rad"), ("qd_noise", "rad/s"),
                           ("torque_noise", "N m"), ("impulse", "N m"), ("friction", "N m")):
            object.__setattr__(self, name, _nonnegative(name, getattr(self, name), unit))
        d = _number("impulse_duration", self.impulse_duration, "s")
        if d <= 0:
            raise ValueError(f"impulse_duration must be > 0 (s), got {d!r}")
        object.__setattr__(self, "impulse_duration", d)
        w = self.impulse_window
        if isinstance(w, (str, bytes)) or not hasattr(w, "__len__") or len(w) != 2:
            raise ValueError(f"impulse_window must be a pair (t_lo, t_hi) in s, got {w!r}")
        lo = _nonnegative("impulse_window start", w[0], "s")
        hi = _nonnegative("impulse_window end", w[1], "s")
        if lo > hi:
            raise ValueError(f"impulse_window must have start <= end, got {tuple(w)!r}")
        object.__setattr__(self, "impulse_window", (lo, hi))
        k = self.delay_steps
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError(f"delay_steps must be a non-negative integer number of control periods, got {k!r}")
        object.__setattr__(self, "delay_steps", int(k))
        object.__setattr__(self, "bias", _number("bias", self.bias, "N m"))

    @property
    def nominal(self) -> bool:
        """True when no fault is injected."""
        return (self.mismatch == self.damping == self.q_noise == self.qd_noise == self.torque_noise
                == self.impulse == self.friction == self.bias == 0.0 and self.delay_steps == 0)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["impulse_window"] = list(self.impulse_window)
        return d

    def realize(self, seed: int, robot: Robot | str, dt: float, steps: int,
                base: PhysicalParams | None = None) -> "FaultRealization":
        """Draw every fault of one run of ``steps`` control periods of ``dt`` s, deterministically
        from ``seed``. ``base`` is the plant's nominal parameters (default PhysicalParams())."""
        seed = _seed(seed)
        try:
            robot = Robot(robot)
        except ValueError:
            raise ValueError(f"unknown robot {robot!r}; choose from {[r.value for r in Robot]}") from None
        dt = _number("dt", dt, "s")
        if dt <= 0:
            raise ValueError(f"dt must be > 0 (s), got {dt!r}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        steps = int(steps)
        base = PhysicalParams() if base is None else base
        if not isinstance(base, PhysicalParams):
            raise TypeError(f"base must be a PhysicalParams, got {type(base).__name__}")
        rngs = dict(zip(STREAMS, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(STREAMS)))))
        A = robot.actuation  # (2, nu)

        # plant parameters
        unit = rngs["params"].uniform(-1.0, 1.0, len(MISMATCH_PARAMS))
        factors = {k: float(1.0 + self.mismatch * u) for k, u in zip(MISMATCH_PARAMS, unit)}
        plant = base.scaled(**factors)
        extra = self.damping * rngs["damping"].uniform(0.0, 1.0, 2)
        plant = replace(plant, b1=plant.b1 + float(extra[0]), b2=plant.b2 + float(extra[1]))
        if self.friction > 0:
            dcf = self.friction * 2.0 / math.pi  # the law's limit at speed is cf pi / 2
            plant = replace(plant, cf1=plant.cf1 + dcf, cf2=plant.cf2 + dcf)

        # measurement noise, one row per control step
        std = np.array([self.q_noise, self.q_noise, self.qd_noise, self.qd_noise])
        meas = rngs["measurement"].standard_normal((steps, NX)) * std

        # joint torque disturbances (steps, 2): torque noise + impulse
        tau = (rngs["torque"].standard_normal((steps, A.shape[1])) * self.torque_noise) @ A.T
        r = rngs["impulse"]
        lo, hi = self.impulse_window
        t_drawn = float(lo + (hi - lo) * r.uniform())
        sign = 1.0 if r.uniform() < 0.5 else -1.0
        s0 = int(math.ceil(t_drawn / dt - 1e-9))
        n = max(1, int(round(self.impulse_duration / dt)))
        joint = int(np.flatnonzero(A[:, 0])[0])
        impulse_steps = range(s0, min(s0 + n, steps))
        if self.impulse > 0:
            for s in impulse_steps:
                tau[s, joint] += sign * self.impulse
        if self.bias != 0:
            tau[:, joint] += self.bias
        impulse = {"magnitude": self.impulse, "sign": sign, "joint": joint, "t_drawn": t_drawn,
                   "t_start": s0 * dt, "duration": n * dt, "start_step": s0, "periods": n,
                   "in_run": bool(self.impulse > 0 and s0 < steps)}

        description = {
            "seed": seed, "robot": robot.value, "dt": dt, "steps": steps, "config": self.as_dict(),
            "param_factors": factors, "extra_damping": extra.tolist(),
            "plant_params": {f.name: getattr(plant, f.name) for f in fields(plant)},
            "impulse": impulse, "delay_steps": self.delay_steps, "bias": {"joint": joint, "torque": self.bias},
        }
        return FaultRealization(plant, meas if (self.q_noise or self.qd_noise) else None,
                                tau if (self.torque_noise or impulse["in_run"] or self.bias) else None,
                                self.delay_steps, description)


class FaultRealization:
    """The drawn faults of one run, in the form run_swingup / run_closed_loop take them.

    plant_params: PhysicalParams of the plant; measure: callable(x, s) -> x + noise[s], or None
    without measurement noise; disturbance: callable(s) -> joint torques (2,) [N m], or None
    without torque noise or impulse; delay_steps: int; describe() -> dict of what was drawn.
    ``measurement_noise`` (steps, 4) and ``torques`` (steps, 2) are the drawn arrays (zeros when
    the corresponding hook is None)."""

    def __init__(self, plant_params: PhysicalParams, measurement_noise: np.ndarray | None,
                 torques: np.ndarray | None, delay_steps: int, description: dict):
        self.plant_params = plant_params
        steps = description["steps"]
        self.measurement_noise = np.zeros((steps, NX)) if measurement_noise is None else measurement_noise
        self.torques = np.zeros((steps, 2)) if torques is None else torques
        self.measurement_noise.setflags(write=False)
        self.torques.setflags(write=False)
        self.measure: Callable[[np.ndarray, int], np.ndarray] | None = \
            None if measurement_noise is None else self._measure
        self.disturbance: Callable[[int], np.ndarray] | None = None if torques is None else self._disturbance
        self.delay_steps = delay_steps
        self._description = description

    @property
    def steps(self) -> int:
        return self._description["steps"]

    def _index(self, s: int) -> int:
        if not 0 <= s < self.steps:
            raise IndexError(f"control step {s} outside the realised 0..{self.steps - 1}")
        return s

    def _measure(self, x: np.ndarray, s: int) -> np.ndarray:
        return np.asarray(x, dtype=float) + self.measurement_noise[self._index(s)]

    def _disturbance(self, s: int) -> np.ndarray:
        return self.torques[self._index(s)].copy()

    def describe(self) -> dict:
        """The seed, the drawn parameter factors and damping, the plant parameters, the impulse
        (sign, drawn and applied start, duration, joint) and the levels (a fresh copy)."""
        import copy
        return copy.deepcopy(self._description)
