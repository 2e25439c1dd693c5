"""MuJoCo as the plant: an independent simulator of the 2R arm (optional: ``pip install .[mujoco]``).

``import mujoco`` happens only in this module (and only when a plant or model is built), so the
rest of the package works without MuJoCo.

The MJCF built from a RobotDescription (``build_mjcf``) follows the project's conventions, so that
(qpos, qvel) of the two hinges IS the project's state x = [q1, q2, qd1, qd2], no sign change:
hinges about +y, link 1 along -z at q = 0 (hanging), link 2 starting at the elbow (0, 0, -l1)
(q1 > 0 moves the elbow to (-l1 sin q1, 0, -l1 cos q1); the dynamics are mirror-symmetric, so
the sense in the x-z plane does not matter);
explicit inertials (centre of mass at -d along the link, ``diaginertia = (I, I, min(1e-6, I))``:
the y entry is the planar one; MuJoCo refuses (tiny, I, tiny), which breaks A + B >= C); gravity
(0, 0, -g); contacts off; RK4; timestep 1 ms by default; a motor (gear 1, no control limits) on
each joint, so the plant takes the joint torques tau (2,) [N m] whatever the robot.

What MuJoCo represents, and how closely (measured in tests/test_mujoco_plant.py):
  * viscous damping b: joint ``damping`` = b (negative accepted). Exact: with RK4 MuJoCo adds
    -b qd at every stage, as the project's model does.
  * Coulomb friction: joint ``frictionloss`` = ``coulomb_scale`` * cf. NOT the atan law
    cf atan(100 qd) of the project / RealAIGym: MuJoCo's dry friction is a (soft) constraint that
    opposes motion with up to frictionloss N m, holds the joint at rest against smaller torques
    (stiction: at low speed its force cancels what would change the velocity), and is
    saturated at +-frictionloss once moving. The atan law is smooth, zero at qd = 0, and tends to
    cf pi/2 (not cf) at speed: above |qd| = 0.1 rad/s it is within 7 % of cf pi/2. Default
    ``coulomb_scale = pi / 2`` (frictionloss = cf pi / 2, the atan law's level at speed: measured
    the closer of the two while the joints move); ``coulomb_scale = 1`` gives frictionloss = cf.
    The two differ most where a joint velocity crosses zero. MuJoCo's friction is soft: it opposes
    the acceleration relative to a reference deceleration of about v / timeconst, so with the
    default solreffriction timeconst of 0.02 s a joint still turning at 2-3 rad/s under an
    acceleration of some 300 rad/s^2 had its friction flip sign (measured: 0.13 rad/s off in one
    period). ``solreffriction`` is therefore (2 timestep, 1), the stiffest MuJoCo allows without
    disabling its safety clamp (measured: that error 2.4e-3). Negative cf (a robustness plant)
    cannot be a frictionloss: refused.
  * rotor inertia Ir with gear ratio gr (both motors alike, RealAIGym's model): the project's mass
    matrix gets M11 += gr^2 Ir + Ir, M12 = M21 -= gr Ir, M22 += gr^2 Ir. MuJoCo's ``armature`` is
    DIAGONAL (it adds to M's diagonal only): it cannot carry the -gr Ir coupling.
      rotor="diagonal": armature = (gr^2 Ir + Ir, gr^2 Ir), the coupling dropped (closest with
                        armature alone: the diagonal exact, the off-diagonal off by gr Ir).
      rotor="exact" (default): armature = (gr^2 Ir + Ir + gr Ir, gr^2 Ir + gr Ir) and link 2's
                        inertia lowered by gr Ir. A body turning with q1 + q2 adds c to M11, M12,
                        M22 alike, so c = -gr Ir on link 2 plus the larger armatures gives exactly
                        the coupled matrix (needs I2_joint > gr Ir; the MJCF's link 2 inertia is
                        then not the physical one).
  * inertias about the centre of mass <= 0 (a robustness plant with I_joint fixed and m r varied)
    cannot be a MuJoCo body. The planar dynamics depend on link 2 only through h2 = m2 d2 and
    J2 = I2 + m2 d2^2 (and m2 as a point mass at the elbow), on link 1 through h1 + m2 l1 and
    J1 + m2 l1^2; such a link is replaced by an equivalent body with the same h, J and a positive
    inertia (the mass difference of link 2 moved to the elbow on link 1). Same motion, other
    constraint forces.

``MujocoPlant`` owns its state: ``reset(x0)``, ``step(tau, dt) -> x_next``, ``state()``.
``StatelessAdapter`` gives it the old ``plant.step(x, tau, dt)`` interface of closed_loop.run_closed_loop,
resetting MuJoCo only when the x it is given differs from MuJoCo's own state (``resets`` counts).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .robot_file import RobotDescription
from ..types import as_array

NX = 4  # the arm's state

DEFAULT_TIMESTEP = 1e-3  # s
JOINT_NAMES = ("shoulder", "elbow")
ACTUATOR_NAMES = ("shoulder_motor", "elbow_motor")
ROTOR_MODES = ("exact", "diagonal")
#: frictionloss = COULOMB_SCALE * cf: the limit of cf atan(100 qd) at speed
COULOMB_SCALE = math.pi / 2
_POINT_RATIO = 1e-3  # a link whose I_com < this * I_joint gets the equivalent body
_EQUIV_RATIO = 0.1  # the equivalent body's I_com / I_joint


class MujocoPlantError(ValueError):
    """The MJCF cannot be built or used as the 2R plant (one line)."""


def _mujoco():
    import mujoco  # noqa: PLC0415  (optional dependency, imported here only)
    return mujoco


def mujoco_inertials(desc: RobotDescription, rotor: str = "exact") -> dict:
    """The MJCF's per-link (mass, com distance, inertia about the com) and per-joint armature.

    Equal to the description's links unless ``rotor="exact"`` (link 2's I_joint lowered by gr Ir)
    or a link's I_com is (nearly) zero or negative (the equivalent body, see the module doc)."""
    if rotor not in ROTOR_MODES:
        raise MujocoPlantError(f"rotor must be one of {ROTOR_MODES}, got {rotor!r}")
    p = desc.params()
    Ir, gr = p.Ir, p.gr
    arm = np.array([gr ** 2 * Ir + Ir, gr ** 2 * Ir])
    c = 0.0
    if rotor == "exact" and Ir > 0:
        c = -gr * Ir
        arm = arm - c
    m1, h1, J1 = p.m1, p.m1 * p.d1, p.I1 + p.m1 * p.d1 ** 2
    m2, h2, J2 = p.m2, p.m2 * p.d2, p.I2 + p.m2 * p.d2 ** 2 + c
    if J2 <= 0:
        raise MujocoPlantError(f"{desc.name}: link 2's inertia about the joint {J2 - c:.6g} kg m^2 is not above "
                               f"gr Ir = {-c:.6g}: use rotor='diagonal'")
    I2 = J2 - h2 ** 2 / m2
    equivalent = [False, False]
    if I2 < _POINT_RATIO * J2:
        I2 = _EQUIV_RATIO * J2
        m2_new = h2 ** 2 / (J2 - I2)
        dm = m2 - m2_new  # moved to the elbow, on link 1
        m2 = m2_new
        h1, J1 = h1 + dm * p.l1, J1 + dm * p.l1 ** 2
        equivalent[1] = True
    if J1 <= 0:
        raise MujocoPlantError(f"{desc.name}: no MuJoCo body reproduces this arm (link 1's equivalent inertia about "
                               f"the joint {J1:.6g} kg m^2 <= 0)")
    I1 = J1 - h1 ** 2 / m1
    if I1 < _POINT_RATIO * J1:  # then h1 != 0
        I1 = _EQUIV_RATIO * J1
        m1 = h1 ** 2 / (J1 - I1)
        equivalent[0] = True
    d1 = h1 / m1
    d2 = h2 / m2
    return {"mass": (m1, m2), "com": (d1, d2), "inertia_com": (I1, I2), "armature": tuple(float(a) for a in arm),
            "equivalent": tuple(equivalent), "link2_inertia_shift": c}


def build_mjcf(desc: RobotDescription, timestep: float = DEFAULT_TIMESTEP, rotor: str = "exact",
               coulomb_scale: float = COULOMB_SCALE, integrator: str = "RK4") -> str:
    """MJCF text of the arm (see the module doc for every convention and approximation)."""
    if not isinstance(desc, RobotDescription):
        raise TypeError(f"build_mjcf needs a RobotDescription, got {type(desc).__name__}")
    if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise MujocoPlantError(f"timestep must be a positive number of seconds, got {timestep!r}")
    if not (math.isfinite(coulomb_scale) and coulomb_scale >= 0):
        raise MujocoPlantError(f"coulomb_scale must be finite and >= 0, got {coulomb_scale!r}")
    p = desc.params()
    for i, cf in enumerate((p.cf1, p.cf2)):
        if cf < 0:
            raise MujocoPlantError(f"{desc.name}: joint {i + 1} Coulomb friction {cf} N m < 0 cannot be a MuJoCo "
                                   "frictionloss (it only dissipates)")
    inert = mujoco_inertials(desc, rotor)
    (m1, m2), (d1, d2), (I1, I2), (a1, a2) = inert["mass"], inert["com"], inert["inertia_com"], inert["armature"]

    def diag(I):
        return f"{I!r} {I!r} {min(1e-6, I)!r}"

    def joint(name, b, cf, arm):
        return (f'<joint name="{name}" type="hinge" axis="0 1 0" pos="0 0 0" limited="false" damping="{b!r}" '
                f'frictionloss="{coulomb_scale * cf!r}" solreffriction="{2 * timestep!r} 1" armature="{arm!r}"/>')

    note = ""
    if inert["link2_inertia_shift"]:
        note += (f"\n  <!-- rotor='exact': link 2 inertia lowered by gr Ir = {-inert['link2_inertia_shift']!r}, "
                 "armatures raised by it: the coupled rotor mass matrix -->")
    if any(inert["equivalent"]):
        note += "\n  <!-- equivalent inertial(s) for links with I_com <= 0: same planar dynamics -->"
    return f"""<mujoco model="{desc.name}">
  <!-- generated by ddp_runtime.mujoco_plant.build_mjcf: (qpos, qvel) = project state x -->{note}
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="0 0 {-p.g!r}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="link1" pos="0 0 0">
      {joint(JOINT_NAMES[0], p.b1, p.cf1, a1)}
      <inertial pos="0 0 {-d1!r}" mass="{m1!r}" diaginertia="{diag(I1)}"/>
      <body name="link2" pos="0 0 {-p.l1!r}">
        {joint(JOINT_NAMES[1], p.b2, p.cf2, a2)}
        <inertial pos="0 0 {-d2!r}" mass="{m2!r}" diaginertia="{diag(I2)}"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="{ACTUATOR_NAMES[0]}" joint="{JOINT_NAMES[0]}" gear="1"/>
    <motor name="{ACTUATOR_NAMES[1]}" joint="{JOINT_NAMES[1]}" gear="1"/>
  </actuator>
</mujoco>
"""


class MujocoPlant:
    """A MuJoCo simulation of the 2R arm that owns its state.

    Build from a RobotDescription (``MujocoPlant(desc)``, MJCF by ``build_mjcf``) or from a user's
    MJCF (``MujocoPlant.from_file(path, joints=(...), actuators=(...))``). The two named hinges are
    the shoulder and the elbow in the project's convention; the two named actuators must drive
    those joints directly (joint transmission, fixed gain, no bias): step() sets their controls so
    that the joint torques are tau.
    """

    def __init__(self, desc: RobotDescription | None = None, *, timestep: float = DEFAULT_TIMESTEP,
                 rotor: str = "exact", coulomb_scale: float = COULOMB_SCALE, xml: str | None = None,
                 joints=JOINT_NAMES, actuators=ACTUATOR_NAMES, source: str = "<generated MJCF>"):
        mujoco = _mujoco()
        if (desc is None) == (xml is None):
            raise TypeError("give exactly one of a RobotDescription or MJCF text (xml=)")
        if desc is not None:
            xml = build_mjcf(desc, timestep, rotor, coulomb_scale)
            source = f"<MJCF of {desc.name}>"
        self.description = desc
        self.xml = xml
        self.source = source
        self._load(lambda: mujoco.MjModel.from_xml_string(xml), joints, actuators)

    @classmethod
    def from_file(cls, path, joints=JOINT_NAMES, actuators=ACTUATOR_NAMES) -> "MujocoPlant":
        """A plant from the user's MJCF file; ``joints`` (shoulder, elbow) and ``actuators``
        (on the shoulder, on the elbow) name its elements. Include paths resolve next to the file."""
        path = Path(path)
        mujoco = _mujoco()
        if not path.is_file():
            raise MujocoPlantError(f"{path}: MJCF file not found")
        plant = cls.__new__(cls)
        plant.description, plant.xml, plant.source = None, path.read_text(), str(path)
        plant._load(lambda: mujoco.MjModel.from_xml_path(str(path.resolve())), joints, actuators)
        return plant

    def _load(self, make_model, joints, actuators) -> None:
        """Build the MuJoCo model with ``make_model()``, bind the named elements, reset to rest."""
        mujoco = _mujoco()
        try:
            self.model = make_model()
        except ValueError as exc:
            raise MujocoPlantError(f"{self.source}: MuJoCo refused the model: {' '.join(str(exc).split())}") from None
        self.data = mujoco.MjData(self.model)
        self._bind(tuple(joints), tuple(actuators))
        self._mujoco = mujoco
        self.reset(np.zeros(NX))

    def _bind(self, joints: tuple, actuators: tuple) -> None:
        mujoco, m = _mujoco(), self.model
        if len(joints) != 2 or len(actuators) != 2:
            raise MujocoPlantError(f"{self.source}: need two joint names and two actuator names, "
                                   f"got joints={joints!r}, actuators={actuators!r}")
        jids = []
        for name in joints:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                known = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)]
                raise MujocoPlantError(f"{self.source}: no joint named {name!r} (joints: {known})")
            if m.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                raise MujocoPlantError(f"{self.source}: joint {name!r} is not a hinge")
            jids.append(jid)
        self._qpos = np.array([m.jnt_qposadr[j] for j in jids])
        self._dof = np.array([m.jnt_dofadr[j] for j in jids])
        aids, scale = [], []
        for name, jid, jname in zip(actuators, jids, joints):
            aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if aid < 0:
                known = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
                raise MujocoPlantError(f"{self.source}: no actuator named {name!r} (actuators: {known})")
            direct = (m.actuator_trntype[aid] == mujoco.mjtTrn.mjTRN_JOINT and m.actuator_trnid[aid, 0] == jid
                      and m.actuator_dyntype[aid] == mujoco.mjtDyn.mjDYN_NONE
                      and m.actuator_gaintype[aid] == mujoco.mjtGain.mjGAIN_FIXED
                      and m.actuator_biastype[aid] == mujoco.mjtBias.mjBIAS_NONE)
            g = float(m.actuator_gear[aid, 0] * m.actuator_gainprm[aid, 0])
            if not direct or g == 0:
                raise MujocoPlantError(f"{self.source}: actuator {name!r} is not a direct torque motor on joint "
                                       f"{jname!r} (joint transmission, fixed gain, no bias, no dynamics)")
            aids.append(aid)
            scale.append(g)
        self._act = np.array(aids)
        self._act_scale = np.array(scale)
        # joint torques MuJoCo would clip (ctrlrange, forcerange): step() refuses them instead
        lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
        for i, (a, g) in enumerate(zip(aids, scale)):
            if m.actuator_ctrllimited[a]:
                lim = np.sort(m.actuator_ctrlrange[a] * g)
                lo[i], hi[i] = max(lo[i], lim[0]), min(hi[i], lim[1])
            if m.actuator_forcelimited[a]:
                lim = np.sort(m.actuator_forcerange[a] * m.actuator_gear[a, 0])
                lo[i], hi[i] = max(lo[i], lim[0]), min(hi[i], lim[1])
        self._tau_range = (lo, hi)
        self.joint_names, self.actuator_names = joints, actuators

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def reset(self, x0) -> None:
        """Put the simulation at x0 = [q1, q2, qd1, qd2] at rest in every other respect."""
        x0 = as_array("x0", x0, (NX,))
        mj = self._mujoco
        mj.mj_resetData(self.model, self.data)
        self.data.qpos[self._qpos] = x0[:2]
        self.data.qvel[self._dof] = x0[2:]
        mj.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """x = [q1, q2, qd1, qd2] (a copy)."""
        return np.concatenate([self.data.qpos[self._qpos], self.data.qvel[self._dof]])

    def steps_in(self, dt: float) -> int:
        """dt as a whole number of MuJoCo timesteps; MujocoPlantError otherwise."""
        h = self.timestep
        n = int(round(dt / h)) if (isinstance(dt, (int, float)) and math.isfinite(dt)) else 0
        if n < 1 or abs(n * h - dt) > 1e-9 * max(dt, h):
            raise MujocoPlantError(f"dt = {dt!r} s is not a positive whole number of the MuJoCo timestep {h!r} s")
        return n

    def step(self, tau, dt: float) -> np.ndarray:
        """Advance by dt (a whole number of timesteps) with the joint torques tau (2,) [N m] held;
        returns the new state x (4,)."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (2,) or not np.isfinite(tau).all():
            raise ValueError(f"plant torque must be finite with shape (2,), got {tau}")
        n = self.steps_in(dt)
        lo, hi = self._tau_range
        if (tau < lo).any() or (tau > hi).any():
            raise ValueError(f"{self.source}: torque {tau} N m outside the actuators' range [{lo}, {hi}] "
                             "(ctrlrange / forcerange: MuJoCo would clip it)")
        self.data.ctrl[self._act] = tau / self._act_scale
        mj_step = self._mujoco.mj_step
        for _ in range(n):
            mj_step(self.model, self.data)
        return self.state()

    def qacc(self, x, tau) -> np.ndarray:
        """MuJoCo's joint accelerations (2,) at state x with torques tau, the plant's own state untouched."""
        mj = self._mujoco
        d = mj.MjData(self.model)
        x = as_array("x", x, (NX,))
        d.qpos[self._qpos], d.qvel[self._dof] = x[:2], x[2:]
        d.ctrl[self._act] = np.asarray(tau, dtype=float) / self._act_scale
        mj.mj_forward(self.model, d)
        return d.qacc[self._dof].copy()


class MujocoArmPlant:
    """The Plant protocol (ddp_runtime.plant.Plant) over a MujocoPlant: the controller's u (nu,)
    reaches the joints through ``actuation`` (2, nu); a disturbance (2,) adds joint torques.
    MuJoCo owns the state: the closed loop resets it once, at the start (``resets`` counts)."""

    def __init__(self, plant: MujocoPlant, actuation):
        self.plant = plant
        self.actuation = np.asarray(actuation, dtype=float)
        self.resets = 0

    def reset(self, x0) -> None:
        self.resets += 1
        self.plant.reset(x0)

    def state(self) -> np.ndarray:
        return self.plant.state()

    def step(self, u, dt: float, disturbance=None) -> np.ndarray:
        tau = self.actuation @ np.asarray(u, dtype=float)
        if disturbance is not None:
            tau = tau + disturbance
        return self.plant.step(tau, dt)
