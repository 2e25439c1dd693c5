"""MuJoCo as the plant (ddp_runtime/mujoco_plant.py) against the project's own plant and dynamics.

These tests FAIL (not skip) when MuJoCo is missing: it is in the `test` extra.

Tolerances. MuJoCo's RK4 at h = 1 ms over one 10 ms period and the project's Plant (RK4, 10
substeps of 1 ms, torque held) are the same classical RK4 map of the same ODE: they can differ
only by round-off, about 1e-16 relative per evaluation, a few 1e-15 rad after 10 steps (measured
<= 2e-15). 1e-9 leaves six orders of margin for round-off, yet catches any modelling difference:
a relative parameter error of 1e-8 already moves x by ~1e-9 in one period here, a 2 ms or
implicit integrator by ~1e-2 (MEASURED.md). The accelerations (no integration) agree to round-off
of an |qacc| of up to a few hundred rad/s^2: 1e-12 absolute plus 1e-14 relative.
"""
from __future__ import annotations

import math
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import mujoco  # noqa: F401  (a missing MuJoCo must fail this module, not skip it)
import numpy as np
import pytest

import realaigym_reference as ref
from ddp_runtime.functions import load_library
from ddp_runtime.arm.mujoco_plant import (ACTUATOR_NAMES, COULOMB_SCALE, JOINT_NAMES, MujocoPlant, MujocoPlantError,
                                      build_mjcf, mujoco_inertials)
from ddp_runtime.plant import PlantConfig, arm_plant as Plant
from ddp_runtime.arm.robot_file import preset

DT = 0.01
PERIOD_TOL = 1e-9


def samples(n, seed, qd_max=6.0, tau_max=5.0):
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-qd_max, qd_max, (n, 2))])
    return X, rng.uniform(-tau_max, tau_max, (n, 2))


def with_joints(desc, **kw):
    return replace(desc, joints=tuple(replace(j, **kw) for j in desc.joints))


def full_mass_matrix(plant) -> np.ndarray:
    M = np.zeros((2, 2))
    try:
        mujoco.mj_fullM(plant.model, plant.data, M)  # MuJoCo 4
    except TypeError:
        mujoco.mj_fullM(plant.model, M, plant.data.qM)  # MuJoCo 3
    return M


def qacc_tol(a):
    return 1e-12 + 1e-14 * np.abs(a)


@pytest.fixture(scope="module")
def dynamics():
    return load_library("full", "rk4").function("dynamics")


# -- conventions ---------------------------------------------------------------------------------
def test_mjcf_conventions():
    m = MujocoPlant(preset("paper_arm")).model
    assert m.opt.timestep == 1e-3 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_array_equal(m.opt.gravity, [0, 0, -9.81])
    np.testing.assert_array_equal(m.jnt_axis, [[0, 1, 0], [0, 1, 0]])
    assert m.nq == m.nv == 2 and m.nu == 2
    np.testing.assert_array_equal(m.body_mass[1:], [2.0, 2.0])
    np.testing.assert_allclose(m.body_inertia[1:, 1], [2.0 * 0.25 / 12] * 2, rtol=1e-15)  # the planar (y) entry
    np.testing.assert_array_equal(m.dof_solref, [[2e-3, 1.0]] * 2)  # solreffriction: 2 timesteps


def test_state_is_project_state():
    """(qpos, qvel) = x. q1 > 0 turns link 1 about +y, the elbow to (-l1 sin q1, 0, -l1 cos q1); the
    dynamics are mirror-symmetric (the tests below check them against the project's)."""
    plant = MujocoPlant(preset("paper_arm"))
    x = np.array([0.3, -0.4, 1.5, -2.0])
    plant.reset(x)
    np.testing.assert_array_equal(plant.state(), x)
    elbow = plant.data.xpos[2]
    np.testing.assert_allclose(elbow, [-0.5 * math.sin(0.3), 0, -0.5 * math.cos(0.3)], atol=1e-15)


# -- against the project's plant and dynamics --------------------------------------------------------
CASES = [("paper_arm", 0.0), ("paper_arm", 0.05), ("realaigym_c1_rigid", 0.0), ("realaigym_c1_rigid", 0.001),
         ("realaigym_c1_rigid", -0.1)]


@pytest.mark.parametrize("name,b", CASES, ids=[f"{n}-b{b}" for n, b in CASES])
def test_one_period_matches_project_plant(name, b):
    desc = with_joints(preset(name), damping=b)
    p = desc.params()
    mj = MujocoPlant(desc)
    plant = Plant(PlantConfig(kind="true", substeps=10, params=p))
    X, T = samples(30, seed=1)
    err = 0.0
    for x0, tau in zip(X, T):
        mj.reset(x0)
        err = max(err, float(np.abs(mj.step(tau, DT) - plant.step_from(x0, tau, DT)).max()))
    print(f"{name}, b = {b}: max |x_mujoco - x_plant| over one period, 30 states: {err:.2e}")
    assert err < PERIOD_TOL


@pytest.mark.parametrize("name,b", CASES, ids=[f"{n}-b{b}" for n, b in CASES])
def test_qacc_matches_generated_dynamics(name, b, dynamics):
    desc = with_joints(preset(name), damping=b)
    p = desc.params()
    mj = MujocoPlant(desc)
    X, T = samples(30, seed=2)
    worst = 0.0
    for x, tau in zip(X, T):
        a_mj = mj.qacc(x, tau)
        a_gen = dynamics(x, tau, p.vector())[0].ravel()[2:]
        assert (np.abs(a_mj - a_gen) <= qacc_tol(a_gen)).all(), (x, tau, a_mj, a_gen)
        worst = max(worst, float(np.abs(a_mj - a_gen).max()))
    print(f"{name}, b = {b}: max |qacc_mujoco - f_generated| {worst:.2e} rad/s^2")


def test_numpy_reference_matches_generated_plant():
    """The RealAIGym-form reference (inertias about the joints) is the project's model when rotor
    and friction are 0: the reference used below is checked itself."""
    p = with_joints(preset("realaigym_c1_rigid"), damping=0.01).params()
    plant = Plant(PlantConfig(kind="true", substeps=10, params=p))
    X, T = samples(10, seed=3)
    for x0, tau in zip(X, T):
        np.testing.assert_allclose(ref.rk4(x0, tau, ref.from_params(p), DT, 10), plant.step_from(x0, tau, DT),
                                   rtol=0, atol=1e-12)


# -- what MuJoCo cannot represent exactly: rotor coupling, the atan friction law ---------------------
def test_rotor_mass_matrix():
    """MuJoCo's armature is diagonal. rotor='diagonal': M's diagonal exact, M12 off by exactly +gr Ir
    (the -gr Ir coupling missing); rotor='exact' (armature + link-2 inertia shift): M exact."""
    desc = with_joints(preset("realaigym_c1"), coulomb_friction=0.0)
    p = desc.params()
    c = ref.from_params(p)
    for rotor in ("exact", "diagonal"):
        mj = MujocoPlant(desc, rotor=rotor)
        for q in ([0.0, 0.0], [1.0, 2.0], [-2.0, 0.5]):
            mj.reset(np.r_[q, 0.0, 0.0])
            M = full_mass_matrix(mj)
            dM = M - ref.mass_matrix(np.array(q), c)
            if rotor == "exact":
                np.testing.assert_allclose(dM, 0, atol=1e-16)
            else:
                np.testing.assert_allclose(np.diag(dM), 0, atol=1e-16)
                np.testing.assert_allclose(dM[0, 1], p.gr * p.Ir, rtol=1e-9)
    print(f"realaigym_c1: the armature-only M12 is off by gr Ir = {p.gr * p.Ir:.3e} kg m^2 "
          f"(M22 = {ref.mass_matrix(np.zeros(2), c)[1, 1]:.4f} kg m^2)")


def _period_errors(plant, desc, X, T, c):
    errs = []
    for x0, tau in zip(X, T):
        plant.reset(x0)
        errs.append(float(np.abs(plant.step(tau, DT) - ref.rk4(x0, tau, c, DT, 10)).max()))
    return np.array(errs)


def test_rotor_coupling_difference_measured():
    """realaigym_c1 without friction over one period from 40 states (|qd| <= 6 rad/s, |tau| <= 6 N m):
    the exact representation agrees with the NumPy reference to round-off; the armature-only one
    misses the -gr Ir coupling, and that is measured here."""
    desc = with_joints(preset("realaigym_c1"), coulomb_friction=0.0)
    c = ref.from_params(desc.params())
    X, T = samples(40, seed=4, tau_max=6.0)
    exact = _period_errors(MujocoPlant(desc, rotor="exact"), desc, X, T, c)
    diag = _period_errors(MujocoPlant(desc, rotor="diagonal"), desc, X, T, c)
    mj_d = MujocoPlant(desc, rotor="diagonal")
    rel_acc = [np.abs(mj_d.qacc(x, t) - ref.qdd(x, t, c)).max() / np.abs(ref.qdd(x, t, c)).max() for x, t in zip(X, T)]
    print(f"rotor='exact':    one-period |dx| max {exact.max():.2e}")
    print(f"rotor='diagonal': one-period |dx| median {np.median(diag):.2e}, max {diag.max():.2e}; "
          f"qacc relative error median {np.median(rel_acc):.2e}, max {max(rel_acc):.2e}")
    assert exact.max() < PERIOD_TOL
    # measured on 2026-12-15: median 1.7e-2, max 1.0e-1 (rad or rad/s); qacc relative 1.5 % median, 3.4 % max
    assert 1e-3 < np.median(diag) < 1e-1 and diag.max() < 0.3


def test_coulomb_friction_difference_measured():
    """realaigym_c1 (rotor exact) over one period from 60 states: MuJoCo's frictionloss against the
    atan law, split by whether a joint velocity comes near zero during the period (there
    MuJoCo's stiction and the smooth law differ in kind)."""
    desc = preset("realaigym_c1")
    c = ref.from_params(desc.params())
    X, T = samples(60, seed=5, tau_max=6.0)
    # does a joint velocity come within 0.2 rad/s of zero during the period (1 ms samples)?
    near_zero = []
    for x0, tau in zip(X, T):
        x, low = x0.copy(), np.abs(x0[2:]).min()
        for _ in range(10):
            x = ref.rk4(x, tau, c, 1e-3, 1)
            low = min(low, np.abs(x[2:]).min())
        near_zero.append(low < 0.2)
    near_zero = np.array(near_zero)
    res = {}
    for scale in (1.0, COULOMB_SCALE):
        e = _period_errors(MujocoPlant(desc, coulomb_scale=scale), desc, X, T, c)
        res[scale] = e
        print(f"frictionloss = {scale:.4f} cf: one-period |dx| moving ({(~near_zero).sum()} states) median "
              f"{np.median(e[~near_zero]):.2e} max {e[~near_zero].max():.2e}; near qd = 0 ({near_zero.sum()}) "
              f"median {np.median(e[near_zero]):.2e} max {e[near_zero].max():.2e}")
    moving_default, moving_cf = res[COULOMB_SCALE][~near_zero], res[1.0][~near_zero]
    # measured on 2026-12-15: moving, pi/2 cf: median 1.7e-4, max 2.4e-3; cf: median 2.6e-2;
    # near qd = 0: pi/2 cf median 1.1e-2, max 2.7e-2 (cf: 1.8e-2, 4.3e-2)
    assert moving_default.max() < 5e-3
    assert np.median(moving_cf) > 5 * np.median(moving_default)
    assert res[COULOMB_SCALE][near_zero].max() < 0.1


def test_negative_implied_com_inertia_and_negative_damping():
    """A robustness plant: I_joint fixed, m2 r2 up 60 % (I2_com < 0), b = -0.1: MuJoCo gets an
    equivalent body with the same planar dynamics (qacc against the NumPy reference)."""
    d = preset("realaigym_c1_rigid")
    d = replace(d, links=(d.links[0], replace(d.links[1], mass=1.6 * d.links[1].mass)))
    d = with_joints(d, damping=-0.1)
    assert d.params().I2 < 0
    inert = mujoco_inertials(d)
    assert inert["equivalent"][1] and min(inert["inertia_com"]) > 0
    mj = MujocoPlant(d)
    c = ref.from_params(d.params())
    X, T = samples(20, seed=6)
    for x, tau in zip(X, T):
        a = ref.qdd(x, tau, c)
        np.testing.assert_allclose(mj.qacc(x, tau), a, rtol=1e-11, atol=1e-11)
    err = _period_errors(mj, d, X, T, c)
    assert err.max() < PERIOD_TOL


def test_negative_coulomb_refused():
    d = with_joints(preset("realaigym_c1"), coulomb_friction=-0.2)
    with pytest.raises(MujocoPlantError, match="Coulomb friction -0.2 N m < 0 cannot be a MuJoCo frictionloss"):
        MujocoPlant(d)


# -- the plant's interface ---------------------------------------------------------------------------
def test_plant_owns_its_state():
    d = preset("paper_arm")
    mj = MujocoPlant(d)
    plant = Plant(PlantConfig(kind="true", substeps=10, params=d.params()))
    x = np.array([0.1, 0.2, 0.0, 0.0])
    mj.reset(x)
    for k in range(5):
        tau = np.array([0.5 * k, -0.2])
        x = plant.step_from(x, tau, DT)
        np.testing.assert_allclose(mj.step(tau, DT), x, atol=1e-13)
    s = mj.state()
    s[0] = 99.0
    assert mj.state()[0] != 99.0  # a copy
    np.testing.assert_allclose(mj.step(np.zeros(2), 0.002), plant.step_from(x, np.zeros(2), 0.002), atol=1e-13)


@pytest.mark.parametrize("dt", [0.0105, 0.0, -0.01, 1e-4, math.nan])
def test_step_needs_whole_timesteps(dt):
    mj = MujocoPlant(preset("paper_arm"))
    with pytest.raises(MujocoPlantError, match="is not a positive whole number of the MuJoCo timestep"):
        mj.step(np.zeros(2), dt)


def test_bad_torque_and_state():
    mj = MujocoPlant(preset("paper_arm"))
    with pytest.raises(ValueError, match="shape"):
        mj.step(np.zeros(1), DT)
    with pytest.raises(ValueError, match="finite"):
        mj.step(np.array([np.nan, 0.0]), DT)
    with pytest.raises(ValueError, match="x0"):
        mj.reset(np.zeros(3))


def test_other_timestep():
    d = preset("paper_arm")
    mj = MujocoPlant(d, timestep=5e-4)
    plant = Plant(PlantConfig(kind="true", substeps=20, params=d.params()))
    x0, tau = np.array([2.0, -1.0, 3.0, 1.0]), np.array([1.0, -1.0])
    mj.reset(x0)
    np.testing.assert_allclose(mj.step(tau, DT), plant.step_from(x0, tau, DT), atol=PERIOD_TOL)


def test_arm_plant_protocol_maps_the_control_and_adds_the_disturbance():
    """MujocoArmPlant: u (nu,) through the actuation, a disturbance (2,) added, MuJoCo owns the state."""
    from ddp_runtime.arm.mujoco_plant import MujocoArmPlant
    from ddp_runtime.plant import Plant as PlantProtocol
    d = preset("paper_arm")
    arm = MujocoArmPlant(MujocoPlant(d), np.array([[0.0], [1.0]]))  # the acrobot
    assert isinstance(arm, PlantProtocol)
    ref_mj = MujocoPlant(d)
    x0 = np.array([0.1, -0.2, 0.3, 0.0])
    arm.reset(x0)
    ref_mj.reset(x0)
    for k in range(3):
        x = arm.step(np.array([0.5 * k]), DT, disturbance=np.array([0.1, 0.0]))
        np.testing.assert_array_equal(x, ref_mj.step(np.array([0.1, 0.5 * k]), DT))
    assert arm.resets == 1


# -- the user's MJCF ---------------------------------------------------------------------------------
def _user_file(tmp_path, d):
    """The generated MJCF with other names, and motors of gear 2 (the plant must divide by it)."""
    xml = build_mjcf(d)
    for old, new in zip(JOINT_NAMES + ACTUATOR_NAMES, ("j_sh", "j_el", "m_sh", "m_el")):
        xml = xml.replace(f'"{old}"', f'"{new}"')
    xml = xml.replace('gear="1"', 'gear="2"')
    f = tmp_path / "my_arm.xml"
    f.write_text(xml)
    return f


def test_user_mjcf_file(tmp_path):
    d = with_joints(preset("paper_arm"), damping=0.02)
    f = _user_file(tmp_path, d)
    mj = MujocoPlant.from_file(f, joints=("j_sh", "j_el"), actuators=("m_sh", "m_el"))
    plant = Plant(PlantConfig(kind="true", substeps=10, params=d.params()))
    X, T = samples(5, seed=7)
    for x0, tau in zip(X, T):
        mj.reset(x0)
        np.testing.assert_allclose(mj.step(tau, DT), plant.step_from(x0, tau, DT), atol=PERIOD_TOL)


@pytest.mark.parametrize("joints,actuators,message", [
    (("j_sh", "wrong"), ("m_sh", "m_el"), "no joint named 'wrong' (joints: ['j_sh', 'j_el'])"),
    (("j_sh", "j_el"), ("m_sh", "nope"), "no actuator named 'nope' (actuators: ['m_sh', 'm_el'])"),
    (("j_sh", "j_el"), ("m_el", "m_sh"), "actuator 'm_el' is not a direct torque motor on joint 'j_sh'"),
    (("j_sh",), ("m_sh", "m_el"), "need two joint names and two actuator names"),
])
def test_user_mjcf_bad_names(tmp_path, joints, actuators, message):
    f = _user_file(tmp_path, preset("paper_arm"))
    with pytest.raises(MujocoPlantError) as info:
        MujocoPlant.from_file(f, joints=joints, actuators=actuators)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{f}: ") and message in msg, msg


def test_user_mjcf_ctrlrange_refused_not_clipped(tmp_path):
    f = _user_file(tmp_path, preset("paper_arm"))
    f.write_text(f.read_text().replace('joint="j_sh" gear="2"', 'joint="j_sh" gear="2" ctrlrange="-1 1"'))
    mj = MujocoPlant.from_file(f, joints=("j_sh", "j_el"), actuators=("m_sh", "m_el"))
    mj.step(np.array([2.0, 5.0]), DT)  # |ctrl| = 1: at the limit
    with pytest.raises(ValueError, match="outside the actuators' range"):
        mj.step(np.array([2.5, 0.0]), DT)


def test_user_mjcf_missing_or_malformed(tmp_path):
    with pytest.raises(MujocoPlantError, match="MJCF file not found"):
        MujocoPlant.from_file(tmp_path / "none.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(MujocoPlantError) as info:
        MujocoPlant.from_file(bad)
    assert "MuJoCo refused the model" in str(info.value) and "\n" not in str(info.value)


# -- cost and isolation --------------------------------------------------------------------------------
def test_cost_per_period():
    mj = MujocoPlant(preset("realaigym_c1"))
    mj.reset([0.5, 0.5, 1.0, -1.0])
    tau = np.array([0.3, -0.2])
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            mj.step(tau, DT)
        times.append((time.perf_counter() - t0) / 200)
    print(f"MuJoCo cost per 10 ms period (10 RK4 steps, with friction): {np.median(times) * 1e3:.3f} ms")
    assert np.median(times) < 5e-3


def test_package_imports_without_mujoco():
    """Only ddp_runtime.mujoco_plant's plants import mujoco: the rest does not load it."""
    code = ("import sys; import ddp_runtime, ddp_runtime.arm.robot_file, ddp_runtime.experiments, ddp_runtime.arm.mujoco_plant; "
            "sys.exit(1 if 'mujoco' in sys.modules else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 0
