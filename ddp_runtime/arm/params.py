"""The 2R arm's physical parameters (codegen/models/arm2r.py), its two actuations and its task states."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

import numpy as np

#: Upright equilibrium q_uu at rest, the swing-up target x* (section 4.3.1).
X_UPRIGHT = np.array([math.pi, 0.0, 0.0, 0.0])
#: Hanging at rest, q_dd, the swing-up start.
X_HANGING = np.zeros(4)


class FrictionStep(str, Enum):
    """The discrete step of the controller's friction model (docs/friction.md): one explicit RK4
    step per knot (EXPLICIT, the variants with friction = "explicit", *_friction: unstable for a
    steep law cf atan(kf qd) with cf kf h / M beyond ~2.8), or RK4 of the rest with the Coulomb
    torque's impulse linearly implicit (IMPLICIT, friction = "implicit", *_friction_implicit:
    stable for any slope). The value is the variant's friction feature (codegen/models/arm2r.py)."""

    EXPLICIT = "explicit"
    IMPLICIT = "implicit"


def arm_model_name(base: str, params=None, step: FrictionStep = FrictionStep.EXPLICIT, generated_dir=None) -> str:
    """The generated model for an arm (pendubot, acrobot, arm_full) with these PhysicalParams: the
    rigid model unless the parameters have Coulomb friction or a rotor (then its friction variant
    with ``step``, friction_model_name)."""
    if params is not None and (params.cf1 != 0 or params.cf2 != 0 or params.Ir != 0):
        return friction_model_name(base, step, generated_dir)
    return base


def friction_model_name(base: str, step: FrictionStep = FrictionStep.EXPLICIT, generated_dir=None) -> str:
    """The friction model of an arm (its rigid model's name or a friction model's) with ``step``:
    the manifest's variant of its base with friction = step (ddp_runtime.variants; a VariantError
    names the variants there are when none is, e.g. arm_full has no implicit one)."""
    from ..variants import variant
    return variant(base, generated_dir, friction=FrictionStep(step).value)


def robot_of_model(name: str, generated_dir=None) -> "Robot":
    """The Robot (actuation) of a generated arm model: its own, or its base's for a variant (from
    the manifest: ddp_runtime.variants.base_of)."""
    from ..variants import base_of
    return Robot(base_of(name, generated_dir))


class Robot(str, Enum):
    """The arm's generated models: which joints receive the input u. The value is the model name."""

    PENDUBOT = "pendubot"  # torque on joint 1 (shoulder), nu = 1
    ACROBOT = "acrobot"  # torque on joint 2 (elbow), nu = 1
    FULL = "arm_full"  # both joints, nu = 2 (the arm's plant; exercises the general box QP)
    LINEAR = "arm_linear"  # the pendubot linearised about upright (an LQ test problem), nu = 1

    @property
    def nu(self) -> int:
        return 2 if self is Robot.FULL else 1

    @property
    def actuation(self) -> np.ndarray:
        """(2, nu) map from u to the joint torques."""
        return {Robot.PENDUBOT: np.array([[1.0], [0.0]]), Robot.ACROBOT: np.array([[0.0], [1.0]]),
                Robot.FULL: np.eye(2), Robot.LINEAR: np.array([[1.0], [0.0]])}[self]


@dataclass(frozen=True)
class PhysicalParams:
    """Physical parameters of the 2R arm (Table 4.1 defaults; damping 0: the paper gives none).

    Order of ``vector()`` = the arm models' parameter names. I1, I2 are about the centres of mass
    (the joint form I + m d^2 must be positive; I itself may be negative, as a plant whose joint
    inertia is held while m d varies implies). Damping b and Coulomb friction cf may be negative
    (the public benchmark's robustness test uses down to -0.1 N m s/rad and -0.2 N m).
    """

    g: float = 9.81  # m/s^2
    m1: float = 2.0  # kg
    m2: float = 2.0
    l1: float = 0.5  # m
    l2: float = 0.5
    d1: float = 0.25  # m, joint to centre of mass
    d2: float = 0.25
    I1: float = 2.0 * 0.5**2 / 12  # kg m^2, about the centre of mass
    I2: float = 2.0 * 0.5**2 / 12
    b1: float = 0.0  # N m s / rad, viscous damping
    b2: float = 0.0
    cf1: float = 0.0  # N m, Coulomb friction cf atan(kf qd)
    cf2: float = 0.0
    Ir: float = 0.0  # kg m^2, rotor inertia of each motor
    gr: float = 1.0  # gear ratio
    kf: float = 100.0  # s/rad, slope of the Coulomb law cf atan(kf qd) (the benchmark's 100)

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"physical parameter {f.name} must be a finite number, got {v!r}")
        for name in ("m1", "m2", "l1", "l2", "gr", "kf"):
            if getattr(self, name) <= 0:
                raise ValueError(f"physical parameter {name} must be positive, got {getattr(self, name)}")
        for name in ("g", "d1", "d2", "Ir"):
            if getattr(self, name) < 0:
                raise ValueError(f"physical parameter {name} must be non-negative, got {getattr(self, name)}")
        for j in (1, 2):
            I, m, d = getattr(self, f"I{j}"), getattr(self, f"m{j}"), getattr(self, f"d{j}")
            if I + m * d * d <= 0:
                raise ValueError(f"physical parameter I{j}: the inertia about joint {j}, I{j} + m{j} d{j}^2 = "
                                 f"{I + m * d * d:.4g}, must be positive")

    @property
    def names(self) -> tuple:
        return PARAM_NAMES

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in fields(self)], dtype=float)

    def as_dict(self) -> dict:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def scaled(self, **factors: float) -> "PhysicalParams":
        """A copy with the named parameters multiplied by the given factors."""
        vals = self.as_dict()
        for k, fac in factors.items():
            if k not in vals:
                raise ValueError(f"unknown physical parameter {k!r}")
            vals[k] = vals[k] * fac
        return PhysicalParams(**vals)


PARAM_NAMES = tuple(f.name for f in fields(PhysicalParams))
