"""Robot files: the physical description of a 2R arm in TOML, with every unit in its key.

A file (see ddp_runtime/arm/robots/*.toml for complete examples)::

    name = "paper_arm"                  # optional; default: the file's stem
    description = "..."                 # optional, free text
    actuated = "both"                   # "shoulder" (pendubot), "elbow" (acrobot) or "both"
    gravity_m_per_s2 = 9.81

    [link1]                             # link 1: shoulder to elbow; [link2]: elbow to tip
    mass_kg = 2.0
    length_m = 0.5                      # joint to joint (link 2: joint to tip, not used by the dynamics)
    com_distance_m = 0.25               # joint to centre of mass, along the link
    inertia_com_kg_m2 = 0.0416667       # about the centre of mass, planar axis ...
    # inertia_joint_kg_m2 = 0.1666667   # ... OR about the joint: exactly one of the two
                                        #     (inertia_joint = inertia_com + mass * com_distance^2)

    [joint1]                            # joint 1: shoulder; [joint2]: elbow
    damping_Nms_per_rad = 0.0           # viscous: tau_friction = b qd + cf atan(100 qd)
    coulomb_friction_Nm = 0.0           # cf of that law (its limit at speed is cf pi / 2)
    torque_limit_Nm = 5.0               # |tau| <= limit; required on an actuated joint,
                                        # 0 or absent on a joint without a motor

    [motor]                             # both motors alike (RealAIGym's double-pendulum model)
    rotor_inertia_kg_m2 = 0.0           # M11 += gr^2 Ir + Ir, M12 = M21 -= gr Ir, M22 += gr^2 Ir
    gear_ratio = 1.0

Pendubot or acrobot: ``actuated`` says which joints HAVE a motor. A file with "both" (a double
pendulum with two motors, like RealAIGym's, or the paper's arm whose shoulder limit 5 N m is the
pendubot's and elbow limit 3.5 N m the acrobot's) serves either robot: the robot flag chooses the
joint, ``torque_limit(robot)`` gives that joint's limit.

Validation: every key known, every value a finite number of the right type, masses and lengths
positive, exactly one of the two inertias per link, inertia about the joint positive. Accepted
on purpose (a PLANT in a robustness test): negative damping and Coulomb friction, and inertias
about the joint held fixed while mass x com distance varies, which can make the implied
inertia about the centre of mass zero or negative. Any problem is a RobotFileError, one line
naming the file and the key; nothing is run.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from ..types import Bounds
from .params import PhysicalParams, Robot

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"


class RobotFileError(ValueError):
    """A robot file (or a RobotDescription) is malformed; the message is one line naming file and key."""


class Actuated(str, Enum):
    SHOULDER = "shoulder"  # pendubot
    ELBOW = "elbow"  # acrobot
    BOTH = "both"  # two motors: either robot, or fully actuated

    def joints(self) -> tuple[int, ...]:
        return {Actuated.SHOULDER: (0,), Actuated.ELBOW: (1,), Actuated.BOTH: (0, 1)}[self]


_JOINT_OF_ROBOT = {Robot.PENDUBOT: (0,), Robot.ACROBOT: (1,), Robot.FULL: (0, 1)}

_TOP_KEYS = {"name", "description", "actuated", "gravity_m_per_s2", "link1", "link2", "joint1", "joint2", "motor",
             "controller"}
#: the config-file tables a robot file's [controller] may hold (docs/configuration.md)
CONTROLLER_TABLES = ("run", "estimation", "plant", "constraints")
_LINK_KEYS = {"mass_kg", "length_m", "com_distance_m", "inertia_com_kg_m2", "inertia_joint_kg_m2"}
_JOINT_KEYS = {"damping_Nms_per_rad", "coulomb_friction_Nm", "torque_limit_Nm"}
_MOTOR_KEYS = {"rotor_inertia_kg_m2", "gear_ratio"}
_TABLES = {"link1": _LINK_KEYS, "link2": _LINK_KEYS, "joint1": _JOINT_KEYS, "joint2": _JOINT_KEYS,
           "motor": _MOTOR_KEYS}


class _KeyError(ValueError):
    """A problem with one key (dotted path); the loader adds the file name."""

    def __init__(self, key: str, problem: str):
        super().__init__(f"key {key!r}: {problem}")
        self.key = key


def _number(key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise _KeyError(key, f"must be a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise _KeyError(key, f"must be finite, got {v!r}")
    return v


def _check(key: str, v, *, positive=False, nonnegative=False) -> float:
    v = _number(key, v)
    if positive and not v > 0:
        raise _KeyError(key, f"must be positive, got {v!r}")
    if nonnegative and not v >= 0:
        raise _KeyError(key, f"must be non-negative, got {v!r}")
    return v


@dataclass(frozen=True)
class Link:
    """One link. ``inertia`` [kg m^2] is about the point named by ``inertia_about`` ("com" or "joint")."""

    mass: float  # kg
    length: float  # m
    com_distance: float  # m, joint to centre of mass
    inertia: float  # kg m^2
    inertia_about: str  # "com" | "joint"

    @property
    def inertia_com(self) -> float:
        """About the centre of mass (may be <= 0 for a link given about the joint)."""
        if self.inertia_about == "com":
            return self.inertia
        return self.inertia - self.mass * self.com_distance ** 2

    @property
    def inertia_joint(self) -> float:
        """About the joint: inertia_com + mass * com_distance^2."""
        if self.inertia_about == "joint":
            return self.inertia
        return self.inertia + self.mass * self.com_distance ** 2

    def validate(self, prefix: str) -> None:
        _check(f"{prefix}.mass_kg", self.mass, positive=True)
        _check(f"{prefix}.length_m", self.length, positive=True)
        _check(f"{prefix}.com_distance_m", self.com_distance, nonnegative=True)
        if self.inertia_about not in ("com", "joint"):
            raise _KeyError(f"{prefix}.inertia_about", f"must be 'com' or 'joint', got {self.inertia_about!r}")
        key = f"{prefix}.inertia_{self.inertia_about}_kg_m2"
        _number(key, self.inertia)
        if self.inertia_about == "com" and self.inertia < 0:
            raise _KeyError(key, f"an inertia about the centre of mass must be non-negative, got {self.inertia!r}")
        if not self.inertia_joint > 0:
            raise _KeyError(key, f"gives an inertia about the joint <= 0 ({self.inertia_joint!r} kg m^2); "
                                 "inertia_joint = inertia_com + mass * com_distance^2 must be positive")


@dataclass(frozen=True)
class Joint:
    damping: float = 0.0  # N m s / rad (may be negative for a plant)
    coulomb_friction: float = 0.0  # N m, cf of cf atan(100 qd) (may be negative for a plant)
    torque_limit: float = 0.0  # N m

    def validate(self, prefix: str) -> None:
        _number(f"{prefix}.damping_Nms_per_rad", self.damping)
        _number(f"{prefix}.coulomb_friction_Nm", self.coulomb_friction)
        _check(f"{prefix}.torque_limit_Nm", self.torque_limit, nonnegative=True)


@dataclass(frozen=True)
class RobotDescription:
    """A validated 2R arm: links (link 1, link 2), joints (shoulder, elbow), motor, g, actuation.

    ``params()`` gives the project's PhysicalParams (inertias about the centres of mass).
    """

    links: tuple[Link, Link]
    joints: tuple[Joint, Joint]
    actuated: Actuated
    g: float = 9.81  # m/s^2
    rotor_inertia: float = 0.0  # kg m^2, Ir, each motor
    gear_ratio: float = 1.0  # gr, each motor
    name: str = "robot"
    description: str = ""
    source: Path | None = field(default=None, compare=False)  # the file it was read from
    # the controller configuration this robot needs ([controller.run], [controller.estimation], ...:
    # config-file tables of docs/configuration.md, applied over defaults.toml and under the user's
    # --config and flags; e.g. the friction model and its identification for a robot with Coulomb
    # friction): ((table, ((key, value), ...)), ...), the values as the file gives them (lists as tuples)
    controller: tuple = ()

    def __post_init__(self):
        try:
            self._validate()
        except _KeyError as exc:
            raise RobotFileError(f"{self.source or self.name}: {exc}") from None

    def _validate(self) -> None:
        if not (isinstance(self.links, tuple) and len(self.links) == 2 and all(isinstance(l, Link) for l in self.links)):
            raise _KeyError("link1/link2", "need two Link entries")
        if not (isinstance(self.joints, tuple) and len(self.joints) == 2
                and all(isinstance(j, Joint) for j in self.joints)):
            raise _KeyError("joint1/joint2", "need two Joint entries")
        try:
            object.__setattr__(self, "actuated", Actuated(self.actuated))
        except ValueError:
            raise _KeyError("actuated", f"must be one of {[a.value for a in Actuated]}, got {self.actuated!r}") from None
        for i, link in enumerate(self.links):
            link.validate(f"link{i + 1}")
        for i, joint in enumerate(self.joints):
            joint.validate(f"joint{i + 1}")
            key = f"joint{i + 1}.torque_limit_Nm"
            if i in self.actuated.joints() and not joint.torque_limit > 0:
                raise _KeyError(key, f"joint {i + 1} is actuated (actuated = {self.actuated.value!r}): "
                                     f"its torque limit must be positive, got {joint.torque_limit!r}")
            if i not in self.actuated.joints() and joint.torque_limit != 0:
                raise _KeyError(key, f"joint {i + 1} has no motor (actuated = {self.actuated.value!r}): "
                                     f"give 0 or leave it out, got {joint.torque_limit!r}")
        _check("gravity_m_per_s2", self.g, nonnegative=True)
        _check("motor.rotor_inertia_kg_m2", self.rotor_inertia, nonnegative=True)
        _check("motor.gear_ratio", self.gear_ratio, positive=True)
        if not isinstance(self.name, str) or not self.name:
            raise _KeyError("name", f"must be a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise _KeyError("description", f"must be a string, got {self.description!r}")

    @property
    def controller_tables(self) -> dict:
        """{table: {key: value}} of the [controller] tables (validated: options_schema.check_table)."""
        return {t: {k: (list(v) if isinstance(v, tuple) else v) for k, v in kv} for t, kv in self.controller}

    @classmethod
    def from_params(cls, params: PhysicalParams, torque_limits=(0.0, 0.0), actuated="both",
                    name: str = "robot") -> "RobotDescription":
        """The description of an arm given by its PhysicalParams (inertias about the centres of mass)."""
        p = params
        links = (Link(p.m1, p.l1, p.d1, p.I1 + p.m1 * p.d1 ** 2, "joint"),
                 Link(p.m2, p.l2, p.d2, p.I2 + p.m2 * p.d2 ** 2, "joint"))
        joints = (Joint(p.b1, p.cf1, float(torque_limits[0])), Joint(p.b2, p.cf2, float(torque_limits[1])))
        return cls(links, joints, actuated, p.g, p.Ir, p.gr, name)

    # -- what the rest of the project uses ------------------------------------------------------
    def params(self) -> PhysicalParams:
        """PhysicalParams: d = com distance, I1, I2 about the centres of mass, b, cf, Ir, gr."""
        l1, l2 = self.links
        j1, j2 = self.joints
        return PhysicalParams(g=self.g, m1=l1.mass, m2=l2.mass, l1=l1.length, l2=l2.length,
                              d1=l1.com_distance, d2=l2.com_distance, I1=l1.inertia_com, I2=l2.inertia_com,
                              b1=j1.damping, b2=j2.damping, cf1=j1.coulomb_friction, cf2=j2.coulomb_friction,
                              Ir=self.rotor_inertia, gr=self.gear_ratio)

    @property
    def torque_limits(self) -> np.ndarray:
        """(2,) N m, shoulder and elbow (0 on a joint without a motor)."""
        return np.array([j.torque_limit for j in self.joints])

    @property
    def robots(self) -> tuple[Robot, ...]:
        """The robots this arm can be: pendubot needs a shoulder motor, acrobot an elbow motor."""
        act = set(self.actuated.joints())
        return tuple(r for r, js in _JOINT_OF_ROBOT.items() if set(js) <= act)

    def torque_limit(self, robot) -> np.ndarray:
        """(nu,) limits of the joints the robot actuates; ValueError if the arm has no motor there."""
        robot = Robot(robot)
        if robot not in _JOINT_OF_ROBOT:
            raise ValueError(f"robot {robot.value!r} is not a physical arm of a robot file")
        if robot not in self.robots:
            raise ValueError(f"{self.name}: the {robot.value} needs a motor on joint(s) "
                             f"{[j + 1 for j in _JOINT_OF_ROBOT[robot]]}, but actuated = {self.actuated.value!r}")
        return self.torque_limits[list(_JOINT_OF_ROBOT[robot])]

    def bounds(self, robot) -> Bounds:
        return Bounds.symmetric(self.torque_limit(robot), Robot(robot).nu)

    def to_toml(self) -> str:
        """The description as a robot file (inertias in the form they were given)."""
        out = [f"name = {_toml_str(self.name)}"]
        if self.description:
            out.append(f"description = {_toml_str(self.description)}")
        out += [f"actuated = \"{self.actuated.value}\"", f"gravity_m_per_s2 = {self.g!r}"]
        for i, link in enumerate(self.links):
            out += ["", f"[link{i + 1}]", f"mass_kg = {link.mass!r}", f"length_m = {link.length!r}",
                    f"com_distance_m = {link.com_distance!r}", f"inertia_{link.inertia_about}_kg_m2 = {link.inertia!r}"]
        for i, j in enumerate(self.joints):
            out += ["", f"[joint{i + 1}]", f"damping_Nms_per_rad = {j.damping!r}",
                    f"coulomb_friction_Nm = {j.coulomb_friction!r}", f"torque_limit_Nm = {j.torque_limit!r}"]
        out += ["", "[motor]", f"rotor_inertia_kg_m2 = {self.rotor_inertia!r}", f"gear_ratio = {self.gear_ratio!r}"]
        from ..options_schema import format_value
        for table, kv in self.controller:
            out += ["", f"[controller.{table}]", *(f"{k} = {format_value(v)}" for k, v in kv)]
        return "\n".join(out) + "\n"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


# -- reading files -------------------------------------------------------------------------------
def _table(doc: dict, name: str, required: bool = True) -> dict:
    if name not in doc:
        if required:
            raise _KeyError(name, f"missing table [{name}]")
        return {}
    t = doc[name]
    if not isinstance(t, dict):
        raise _KeyError(name, f"must be a table [{name}], got the value {t!r}")
    return t


def _get(table: dict, tname: str, key: str, default=None, required: bool = True):
    if key in table:
        return table[key]
    if required:
        raise _KeyError(f"{tname}.{key}" if tname else key, "missing")
    return default


def _parse(doc: dict, stem: str) -> dict:
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _KeyError(unknown[0], f"unknown key (known: {sorted(_TOP_KEYS)})")
    for tname, known in _TABLES.items():
        t = _table(doc, tname, required=tname != "motor")
        bad = sorted(set(t) - known)
        if bad:
            raise _KeyError(f"{tname}.{bad[0]}", f"unknown key (known in [{tname}]: {sorted(known)})")
    links = []
    for i in (1, 2):
        tname = f"link{i}"
        t = _table(doc, tname)
        forms = [f for f in ("com", "joint") if f"inertia_{f}_kg_m2" in t]
        if len(forms) != 1:
            raise _KeyError(f"{tname}.inertia_com_kg_m2 / {tname}.inertia_joint_kg_m2",
                            "give exactly one: the inertia about the centre of mass OR about the joint"
                            + (" (both given)" if forms else " (neither given)"))
        form = forms[0]
        links.append(Link(mass=_number(f"{tname}.mass_kg", _get(t, tname, "mass_kg")),
                          length=_number(f"{tname}.length_m", _get(t, tname, "length_m")),
                          com_distance=_number(f"{tname}.com_distance_m", _get(t, tname, "com_distance_m")),
                          inertia=_number(f"{tname}.inertia_{form}_kg_m2", t[f"inertia_{form}_kg_m2"]),
                          inertia_about=form))
    actuated = _get(doc, "", "actuated")
    if not isinstance(actuated, str) or actuated not in {a.value for a in Actuated}:
        raise _KeyError("actuated", f"must be one of {[a.value for a in Actuated]}, got {actuated!r}")
    joints = []
    for i in (1, 2):
        tname = f"joint{i}"
        t = _table(doc, tname)
        has_motor = (i - 1) in Actuated(actuated).joints()
        joints.append(Joint(
            damping=_number(f"{tname}.damping_Nms_per_rad", _get(t, tname, "damping_Nms_per_rad")),
            coulomb_friction=_number(f"{tname}.coulomb_friction_Nm", _get(t, tname, "coulomb_friction_Nm")),
            torque_limit=_number(f"{tname}.torque_limit_Nm",
                                 _get(t, tname, "torque_limit_Nm", 0.0, required=has_motor))))
    motor = _table(doc, "motor", required=False)
    name = doc.get("name", stem)
    if not isinstance(name, str) or not name:
        raise _KeyError("name", f"must be a non-empty string, got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise _KeyError("description", f"must be a string, got {description!r}")
    return dict(links=tuple(links), joints=tuple(joints), actuated=Actuated(actuated), controller=_controller(doc),
                g=_number("gravity_m_per_s2", _get(doc, "", "gravity_m_per_s2")),
                rotor_inertia=_number("motor.rotor_inertia_kg_m2", motor.get("rotor_inertia_kg_m2", 0.0)),
                gear_ratio=_number("motor.gear_ratio", motor.get("gear_ratio", 1.0)),
                name=name, description=description)


def _controller(doc: dict) -> tuple:
    """The [controller] tables, each checked as a config file's table of that name."""
    from ..options_schema import ConfigError, check_table
    out = []
    for table, values in sorted(_table(doc, "controller", required=False).items()):
        if table not in CONTROLLER_TABLES:
            raise _KeyError(f"controller.{table}", f"unknown table (known: {', '.join(CONTROLLER_TABLES)})")
        if not isinstance(values, dict):
            raise _KeyError(f"controller.{table}", f"must be a table [controller.{table}], got the value {values!r}")
        try:
            check_table(values, table, "")
        except ConfigError as exc:
            raise _KeyError(f"controller.{table}", str(exc)) from None
        out.append((table, tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in sorted(values.items()))))
    return tuple(out)


def loads_robot(text: str, source: str = "<string>") -> RobotDescription:
    """A RobotDescription from TOML text; ``source`` names it in errors."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotFileError(f"{source}: malformed TOML: {' '.join(str(exc).split())}") from None
    try:
        kw = _parse(doc, Path(source).stem)
    except _KeyError as exc:
        raise RobotFileError(f"{source}: {exc}") from None
    return RobotDescription(**kw, source=Path(source) if source != "<string>" else None)


def load_robot_file(path) -> RobotDescription:
    """Read and validate a robot file; RobotFileError (one line naming the file and the key) if bad."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RobotFileError(f"{path}: robot file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotFileError(f"{path}: cannot read the robot file: {' '.join(str(exc).split())}") from None
    return loads_robot(text, str(path))


#: Names of the presets shipped in ddp_runtime/arm/robots/.
PRESETS = tuple(sorted(p.stem for p in ROBOTS_DIR.glob("*.toml")))


def preset(name: str) -> RobotDescription:
    """A shipped robot file by name (see PRESETS)."""
    if name not in PRESETS:
        raise ValueError(f"unknown robot preset {name!r}; choose from {list(PRESETS)}")
    return load_robot_file(ROBOTS_DIR / f"{name}.toml")
