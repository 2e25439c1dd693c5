"""Parameters of the RealAIGym double pendulum (design C.1, model 1.0) as plain data.

Source: dfki-ric-underactuated-lab/double_pendulum,
data/system_identification/identified_parameters/design_C.1/model_1.0/model_parameters.yml; the
leaderboards (leaderboard/{pendubot,acrobot}/{simulation_v2,robustness_v2}/sim_parameters.py) use
it with motor inertia, damping and Coulomb friction set to 0 (the "rigid" variant) and torque
limits [6, 0] (pendubot) / [0, 6] (acrobot). simulation_v3 uses model_1.1, which is the same
rigid parameter set, and a plant with limits [6, 6] (the reset PID may drive both joints).

Inertias I1, I2 are about the JOINTS (the benchmark's convention), not about the centres of mass.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

ROBOTS = ("pendubot", "acrobot")
TORQUE_LIMIT = 6.0  # N m on the actuated joint


@dataclass(frozen=True)
class PendulumParams:
    m1: float = 0.5234602302310271  # kg
    m2: float = 0.6255677234174437
    l1: float = 0.2  # m
    l2: float = 0.3
    r1: float = 0.2  # m, joint to centre of mass
    r2: float = 0.25569305436052964
    I1: float = 0.031887199591513114  # kg m^2 about the joint
    I2: float = 0.05086984812807257
    Ir: float = 6.287203962819607e-05  # kg m^2, rotor inertia
    gr: float = 6.0  # gear ratio
    b1: float = 0.001  # N m s / rad, viscous
    b2: float = 0.001
    cf1: float = 0.16  # N m, Coulomb (smoothed: cf atan(100 qd))
    cf2: float = 0.12
    g: float = 9.81
    tl1: float = 10.0  # N m, torque limits (the identified robot's; the leaderboard sets its own)
    tl2: float = 10.0

    def rigid(self) -> "PendulumParams":
        """Ir = b = cf = 0 (what the leaderboards simulate)."""
        return replace(self, Ir=0.0, b1=0.0, b2=0.0, cf1=0.0, cf2=0.0)

    def for_robot(self, robot: str, limit: float = TORQUE_LIMIT) -> "PendulumParams":
        """Torque limits of ``robot``: pendubot [limit, 0], acrobot [0, limit]."""
        if robot == "pendubot":
            return replace(self, tl1=limit, tl2=0.0)
        if robot == "acrobot":
            return replace(self, tl1=0.0, tl2=limit)
        raise ValueError(f"unknown robot {robot!r}; choose from {ROBOTS}")

    def with_(self, **changes) -> "PendulumParams":
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def actuated(self) -> tuple[bool, bool]:
        return (self.tl1 != 0.0, self.tl2 != 0.0)


#: design C.1, model 1.0 as identified (with friction and rotor inertia).
DESIGN_C1_MODEL_1_0 = PendulumParams()


def leaderboard_params(robot: str) -> PendulumParams:
    """The plant of the v2 performance and robustness leaderboards for ``robot``."""
    return DESIGN_C1_MODEL_1_0.rigid().for_robot(robot)
