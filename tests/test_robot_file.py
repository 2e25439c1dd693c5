"""Robot files (ddp_runtime/robot_file.py): presets, the I_com / I_joint conversion, bad files."""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.arm.robot_file import (PRESETS, Actuated, RobotDescription, RobotFileError, load_robot_file, loads_robot,
                                    preset)
from ddp_runtime.arm.params import PhysicalParams, Robot

C1 = dict(m1=0.5234602302310271, m2=0.6255677234174437, l1=0.2, l2=0.3, r1=0.2, r2=0.25569305436052964,
          I1=0.031887199591513114, I2=0.05086984812807257, Ir=6.287203962819607e-05, gr=6.0)


def test_presets_listed():
    assert set(PRESETS) >= {"paper_arm", "realaigym_c1", "realaigym_c1_rigid"}


def test_paper_arm_is_table_4_1():
    d = preset("paper_arm")
    assert d.params() == PhysicalParams()  # the project's defaults are Table 4.1
    assert d.links[0].inertia_about == "com"
    assert d.links[0].inertia_com == 2.0 * 0.5 ** 2 / 12
    assert d.links[0].inertia_joint == pytest.approx(2.0 * 0.5 ** 2 / 3, rel=1e-15)
    assert d.actuated is Actuated.BOTH
    np.testing.assert_array_equal(d.torque_limits, [5.0, 3.5])
    np.testing.assert_array_equal(d.torque_limit(Robot.PENDUBOT), [5.0])
    np.testing.assert_array_equal(d.torque_limit("acrobot"), [3.5])
    np.testing.assert_array_equal(d.bounds("pendubot").u_max, [5.0])
    assert d.name == "paper_arm" and d.source.name == "paper_arm.toml"


@pytest.mark.parametrize("name", ["realaigym_c1", "realaigym_c1_rigid"])
def test_realaigym_c1(name):
    d = preset(name)
    p = d.params()
    rigid = name.endswith("rigid")
    assert (p.m1, p.m2, p.l1, p.l2, p.d1, p.d2) == (C1["m1"], C1["m2"], C1["l1"], C1["l2"], C1["r1"], C1["r2"])
    # the file gives the inertias about the joints; params() is in the COM form; the round trip
    assert d.links[0].inertia_about == d.links[1].inertia_about == "joint"
    assert p.I1 == C1["I1"] - C1["m1"] * C1["r1"] ** 2
    assert p.I2 == C1["I2"] - C1["m2"] * C1["r2"] ** 2
    assert p.I1 + p.m1 * p.d1 ** 2 == pytest.approx(C1["I1"], rel=1e-15, abs=0)
    assert p.I2 + p.m2 * p.d2 ** 2 == pytest.approx(C1["I2"], rel=1e-15, abs=0)
    assert (p.Ir, p.gr) == ((0.0 if rigid else C1["Ir"]), C1["gr"])
    assert (p.b1, p.b2, p.cf1, p.cf2) == ((0.0,) * 4 if rigid else (0.001, 0.001, 0.16, 0.12))
    np.testing.assert_array_equal(d.torque_limits, [6.0, 6.0])
    assert d.robots == (Robot.PENDUBOT, Robot.ACROBOT, Robot.FULL)


def test_com_joint_round_trip(tmp_path):
    """The same arm written in both inertia forms gives the same PhysicalParams (to round-off)."""
    d = preset("realaigym_c1")
    com_links = tuple(replace(l, inertia=l.inertia_com, inertia_about="com") for l in d.links)
    d_com = replace(d, links=com_links)
    f = tmp_path / "c1_com.toml"
    f.write_text(d_com.to_toml())
    back = load_robot_file(f)
    assert back.links[0].inertia_about == "com"
    np.testing.assert_allclose(back.params().vector(), d.params().vector(), rtol=1e-15, atol=1e-17)
    for a, b in zip(back.links, d.links):
        assert a.inertia_joint == pytest.approx(b.inertia_joint, rel=1e-15)
    # and the joint form written out reads back exactly
    g = tmp_path / "c1_joint.toml"
    g.write_text(d.to_toml())
    assert load_robot_file(g).params() == d.params()


def test_benchmark_plant_values_accepted(tmp_path):
    """RealAIGym's robustness test varies damping down to -0.1 N m s/rad, Coulomb friction down to
    -0.2 N m, and m r with the inertias about the joints held fixed (I_com may go negative)."""
    text = preset("realaigym_c1").to_toml()
    text = text.replace("damping_Nms_per_rad = 0.001", "damping_Nms_per_rad = -0.1")
    text = text.replace("coulomb_friction_Nm = 0.16", "coulomb_friction_Nm = -0.2")
    text = text.replace("coulomb_friction_Nm = 0.12", "coulomb_friction_Nm = -0.2")
    # m2 r2 up by 60 %: m2 r2^2 = 0.0654 > I2_joint 0.0509, so I2_com < 0
    text = text.replace(f"mass_kg = {C1['m2']!r}", f"mass_kg = {1.6 * C1['m2']!r}")
    f = tmp_path / "plant.toml"
    f.write_text(text)
    d = load_robot_file(f)
    p = d.params()
    assert p.b1 == p.b2 == -0.1 and p.cf1 == p.cf2 == -0.2
    assert p.I2 < 0 and p.I2 + p.m2 * p.d2 ** 2 == pytest.approx(C1["I2"], rel=1e-15)


GOOD = preset("paper_arm").to_toml()


def _edit(old, new, count=1):
    assert old in GOOD, old
    return GOOD.replace(old, new, count)


def _drop(line):
    return _edit(line + "\n", "")


# (label, file text, key the message must name, further text it must contain)
BAD_FILES = [
    ("malformed TOML", _edit("mass_kg = 2.0", "mass_kg 2.0"), None, "malformed TOML: Expected '='"),
    ("missing key", _drop("mass_kg = 2.0"), "link1.mass_kg", "missing"),
    ("missing table", GOOD.split("[joint2]")[0] + "[motor]\n", "joint2", "missing table"),
    ("missing gravity", _drop("gravity_m_per_s2 = 9.81"), "gravity_m_per_s2", "missing"),
    ("missing actuated", _drop('actuated = "both"'), "actuated", "missing"),
    ("unknown top-level key", "mass = 3\n" + GOOD, "mass", "unknown key"),
    ("unknown key in a table", _edit("length_m = 0.5", "lenght_m = 0.5"), "link1.lenght_m", "unknown key"),
    ("unknown table", GOOD + "[link3]\nmass_kg = 1.0\n", "link3", "unknown key"),
    ("wrong type: string", _edit("mass_kg = 2.0", 'mass_kg = "2.0"'), "link1.mass_kg", "must be a number"),
    ("wrong type: bool", _edit("gear_ratio = 1.0", "gear_ratio = true"), "motor.gear_ratio", "must be a number"),
    ("wrong type: table as value", "motor = 1\n" + _edit("[motor]\nrotor_inertia_kg_m2 = 0.0\ngear_ratio = 1.0\n", ""),
     "motor", "must be a table"),
    ("non-finite: nan", _edit("length_m = 0.5", "length_m = nan"), "link1.length_m", "must be finite"),
    ("non-finite: inf", _edit("coulomb_friction_Nm = 0.0", "coulomb_friction_Nm = inf"), "joint1.coulomb_friction_Nm",
     "must be finite"),
    ("negative mass", _edit("mass_kg = 2.0", "mass_kg = -2.0"), "link1.mass_kg", "must be positive"),
    ("zero length", _edit("length_m = 0.5", "length_m = 0.0"), "link1.length_m", "must be positive"),
    ("negative com distance", _edit("com_distance_m = 0.25", "com_distance_m = -0.25"), "link1.com_distance_m",
     "non-negative"),
    ("both inertias", _edit("inertia_com_kg_m2 = 0.041666666666666664",
                            "inertia_com_kg_m2 = 0.041666666666666664\ninertia_joint_kg_m2 = 0.16666666666666666"),
     "link1.inertia_com_kg_m2 / link1.inertia_joint_kg_m2", "both given"),
    ("neither inertia", _drop("inertia_com_kg_m2 = 0.041666666666666664"),
     "link1.inertia_com_kg_m2 / link1.inertia_joint_kg_m2", "neither given"),
    ("I_joint <= 0", _edit("inertia_com_kg_m2 = 0.041666666666666664", "inertia_joint_kg_m2 = 0.0"),
     "link1.inertia_joint_kg_m2", "about the joint <= 0"),
    ("negative I_com in the COM form", _edit("inertia_com_kg_m2 = 0.041666666666666664", "inertia_com_kg_m2 = -0.01"),
     "link1.inertia_com_kg_m2", "must be non-negative"),
    ("unknown actuated joint", _edit('actuated = "both"', 'actuated = "wrist"'), "actuated", "must be one of"),
    ("actuated not a string", _edit('actuated = "both"', 'actuated = 1'), "actuated", "must be one of"),
    ("negative torque limit", _edit("torque_limit_Nm = 5.0", "torque_limit_Nm = -5.0"), "joint1.torque_limit_Nm",
     "non-negative"),
    ("actuated joint without a limit", _edit('actuated = "both"', 'actuated = "shoulder"').replace(
        "torque_limit_Nm = 5.0\n", ""), "joint1.torque_limit_Nm", "missing"),
    ("limit on a joint without motor", _edit('actuated = "both"', 'actuated = "shoulder"'), "joint2.torque_limit_Nm",
     "has no motor"),
    ("zero limit on the actuated joint", _edit("torque_limit_Nm = 3.5", "torque_limit_Nm = 0.0"),
     "joint2.torque_limit_Nm", "must be positive"),
    ("negative rotor inertia", _edit("rotor_inertia_kg_m2 = 0.0", "rotor_inertia_kg_m2 = -1e-5"),
     "motor.rotor_inertia_kg_m2", "non-negative"),
    ("zero gear ratio", _edit("gear_ratio = 1.0", "gear_ratio = 0.0"), "motor.gear_ratio", "must be positive"),
    ("negative gravity", _edit("gravity_m_per_s2 = 9.81", "gravity_m_per_s2 = -9.81"), "gravity_m_per_s2",
     "non-negative"),
    ("empty name", _edit('name = "paper_arm"', 'name = ""'), "name", "non-empty string"),
]


@pytest.mark.parametrize("label,text,key,what", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_bad_file_one_line_error(tmp_path, label, text, key, what):
    f = tmp_path / "bad_robot.toml"
    f.write_text(text)
    with pytest.raises(RobotFileError) as info:
        load_robot_file(f)
    msg = str(info.value)
    print(f"{label}: {msg}")
    assert "\n" not in msg
    assert msg.startswith(f"{f}: ")
    if key is not None:
        assert f"key {key!r}" in msg
    assert what in msg
    assert isinstance(info.value, ValueError)


def test_missing_file(tmp_path):
    f = tmp_path / "nope.toml"
    with pytest.raises(RobotFileError, match=re.escape(f"{f}: robot file not found")):
        load_robot_file(f)


def test_good_base_file_loads(tmp_path):
    assert loads_robot(GOOD).params() == PhysicalParams()


def test_single_motor_files():
    pend = loads_robot(_edit('actuated = "both"', 'actuated = "shoulder"').replace("torque_limit_Nm = 3.5", "torque_limit_Nm = 0.0"))
    assert pend.robots == (Robot.PENDUBOT,)
    np.testing.assert_array_equal(pend.torque_limits, [5.0, 0.0])
    with pytest.raises(ValueError, match="the acrobot needs a motor on joint"):
        pend.torque_limit("acrobot")
    acro = loads_robot(_edit('actuated = "both"', 'actuated = "elbow"').replace("torque_limit_Nm = 5.0\n", ""))
    assert acro.robots == (Robot.ACROBOT,) and acro.actuated is Actuated.ELBOW
    np.testing.assert_array_equal(acro.torque_limit("acrobot"), [3.5])


def test_description_validated_when_built_in_code():
    d = preset("paper_arm")
    with pytest.raises(RobotFileError, match="key 'link2.mass_kg': must be positive"):
        replace(d, links=(d.links[0], replace(d.links[1], mass=0.0)))
    with pytest.raises(RobotFileError, match="key 'actuated'"):
        replace(d, actuated="wrist")


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown robot preset 'nope'; choose from"):
        preset("nope")


def test_description_is_frozen():
    d = preset("paper_arm")
    with pytest.raises(AttributeError):
        d.g = 1.0
    assert isinstance(d, RobotDescription)


def _benchmark_success(X, l1, l2, threshold=0.45):
    """The public benchmark's rule: the end effector height -l1 cos q1 - l2 cos(q1 + q2) stays
    above threshold from the swing-up time to the end (written here from its definition)."""
    h = -l1 * np.cos(X[:, 0]) - l2 * np.cos(X[:, 0] + X[:, 1])
    below = np.flatnonzero(h <= threshold)
    return below.size == 0 or below[-1] < len(h) - 1, (0 if below.size == 0 else below[-1] + 1)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_benchmark_rigid_preset_swings_up_at_500_hz(robot, tmp_path):
    """`swingup --robot-file realaigym_c1_rigid --control-dt 0.002` (10 s, 6 N m): the saved
    trajectory passes the benchmark's success rule, and the limit is the preset's."""
    import json
    import subprocess
    import sys
    from pathlib import Path
    out = tmp_path / robot
    proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", "--robot", robot, "--robot-file",
                           "realaigym_c1_rigid", "--control-dt", "0.002", "--duration", "10", "--out", str(out),
                           "--no-progress", "--no-figures"], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parent.parent)
    assert proc.returncode == 0, proc.stderr
    d = np.load(out / "trajectory.npz")
    s = json.loads((out / "summary.json").read_text())
    assert s["u_max"] == 6.0 and np.abs(d["controls"]).max() <= 6.0 + 1e-12
    assert np.allclose(np.diff(d["t"]), 0.002)
    ok, k_up = _benchmark_success(d["X"], 0.2, 0.3)
    assert ok, k_up
    # the summary's own evaluation of the rule (ddp_runtime.arm.height_rule) agrees with this one
    assert s["height_rule"]["success"] and s["height_rule"]["t_swingup"] == pytest.approx(d["t"][k_up], abs=1e-12)
    print(f"{robot}: benchmark swing-up time {d['t'][k_up]:.3f} s")


def test_bad_robot_file_flag_is_a_one_line_cli_error(tmp_path):
    import subprocess
    import sys
    from pathlib import Path
    bad = tmp_path / "bad.toml"
    bad.write_text(preset("paper_arm").to_toml().replace("mass_kg = 2.0", "mass_kg = -2.0", 1))
    for args, msg in ((["--robot-file", str(bad)], "link1.mass_kg"),
                      (["--robot-file", str(tmp_path / "none.toml")], "none.toml"),
                      (["--plant-robot-file", str(bad)], "bad.toml"),
                      (["--model", "cartpole", "--robot-file", "paper_arm"], "robot files describe the arm")):
        proc = subprocess.run([sys.executable, "-m", "ddp_runtime", "swingup", *args, "--out", str(tmp_path / "o")],
                              capture_output=True, text=True, cwd=Path(__file__).resolve().parent.parent)
        assert proc.returncode == 2, (args, proc.stderr)
        assert msg in proc.stderr and "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, \
            (args, proc.stderr)


# ---- a robot file's [controller] tables (issue 22, item 2: the robot's friction out of the box) ----------

def test_realaigym_c1_states_the_controller_its_friction_needs(tmp_path):
    """realaigym_c1's [controller] tables (examples/friction_benchmark.toml's values, at 500 Hz) reach
    the configuration over defaults.toml and under the user's file and flags; they round-trip."""
    from ddp_runtime.arm.params import FrictionStep
    from ddp_runtime.experiments import load_config, make_config
    d = preset("realaigym_c1")
    assert d.controller_tables["run"] == {"control_dt": 0.002, "friction_step": "implicit", "second_order": False}
    assert loads_robot(d.to_toml()).controller == d.controller
    assert preset("paper_arm").controller == ()  # (realaigym_c1_rigid: its global swing-up, below)
    cfg = make_config("acrobot", "boxqp", robot_file="realaigym_c1", duration=0.02)
    assert cfg.rate.control_dt == 0.002 and cfg.friction_step is FrictionStep.IMPLICIT
    assert not cfg.solver.second_order
    e = cfg.estimation
    assert (e.friction, e.friction_slope, e.identification_slope, e.identify_base, e.rotor) == (True, 20.0, 100.0, False, True)
    # the user's file wins over the robot file, a flag over both
    f = tmp_path / "mine.toml"
    f.write_text("[run]\nsecond_order = true\n[estimation]\nfriction_slope = 30.0\n")
    mine = make_config("acrobot", "boxqp", load_config(f), robot_file="realaigym_c1", duration=0.02)
    assert mine.solver.second_order and mine.estimation.friction_slope == 30.0 and mine.rate.control_dt == 0.002
    flag = make_config("acrobot", "boxqp", load_config(f), robot_file="realaigym_c1", duration=0.02, control_dt=0.005)
    assert flag.rate.control_dt == 0.005
    # without the robot file nothing changes
    plain = make_config("acrobot", "boxqp", duration=0.02)
    assert plain.rate.control_dt is None and plain.solver.second_order


@pytest.mark.parametrize("text, needle", [
    ("[controller.run]\nsecond_order = 1\n", "key 'controller.run': [run] second_order must be true or false, got 1"),
    ("[controller.run]\nnonsense = 1\n", "key 'controller.run': unknown key(s) ['nonsense'] in [run]"),
    ("[controller.pendubot]\nR = [1.0]\n", "key 'controller.pendubot': unknown table (known: run, estimation"),
    ("[controller]\nrun = 3\n", "key 'controller.run': must be a table [controller.run], got the value 3"),
])
def test_bad_controller_tables_are_one_line_errors(tmp_path, text, needle):
    f = tmp_path / "arm.toml"
    f.write_text(GOOD + "\n" + text)
    with pytest.raises(RobotFileError) as e:
        load_robot_file(f)
    assert str(e.value).startswith(str(f)) and needle in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_realaigym_c1_swings_up_with_the_default_configuration(robot):
    """Issue 22: `swingup --robot R --robot-file realaigym_c1 --umax 6` with nothing else (its
    [controller] tables: 500 Hz, the implicit friction model by iLQR, friction and rotor identified)
    swings both robots up by the benchmark's height rule (measured over 10 s: t_swingup 1.006 s
    pendubot, 2.024 s acrobot; here 3 s, the rule's line held from then to the end)."""
    from ddp_runtime.experiments import make_config, run_swingup
    res = run_swingup(make_config(robot, "boxqp", robot_file="realaigym_c1", u_max=6.0, duration=3.0))
    hr = res.summary.height_rule
    assert hr.success and hr.t_swingup < 2.5, hr
    assert res.summary.max_abs_u > 0.3  # it moves (the default before this: max |u| 0.023 N m)


def test_the_benchmarks_rigid_robot_states_its_global_swing_up():
    """realaigym_c1_rigid's [controller.run]: 500 Hz, the 2 s horizon and the whole turns taken off
    the start (examples/global_swingup.toml's values: from any state within 3 s, docs/global_swingup.md);
    examples/friction_benchmark.toml states the 3 s horizon it was measured with over them."""
    from pathlib import Path
    from ddp_runtime.experiments import load_config, make_config
    rigid = make_config("pendubot", "boxqp", robot_file="realaigym_c1_rigid", duration=0.02)
    assert (rigid.horizon, rigid.rate.wrap_on_start, rigid.rate.control_dt) == (200, True, 0.002)
    root = Path(__file__).resolve().parent.parent
    glob = make_config("pendubot", "boxqp", load_config(root / "examples" / "global_swingup.toml"), duration=0.02,
                       control_dt=0.002)
    assert (glob.horizon, glob.rate.wrap_on_start) == (rigid.horizon, rigid.rate.wrap_on_start)
    fb = make_config("pendubot", "boxqp", load_config(root / "examples" / "friction_benchmark.toml"),
                     robot_file="realaigym_c1_rigid", plant_robot_file="realaigym_c1", duration=0.02)
    assert (fb.horizon, fb.rate.wrap_on_start, fb.rate.control_dt) == (300, False, 0.002)


def test_a_value_changed_in_code_wins_over_the_robot_files_tables():
    """A LoadedConfig changed in Python (a value other than defaults.toml's) counts as the user's:
    the robot file's [controller] tables fill in only what nobody set."""
    from ddp_runtime.experiments import load_config, make_config
    cfg = load_config()
    cfg["run"]["horizon"] = 150
    c = make_config("pendubot", "boxqp", cfg, robot_file="realaigym_c1_rigid", duration=0.02)
    assert c.horizon == 150 and c.rate.wrap_on_start and c.rate.control_dt == 0.002
