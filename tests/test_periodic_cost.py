"""The cost periodic in the angles (codegen.spec.CostForm.PERIODIC, codegen/cost.py): the shipped
pendubot_periodic / acrobot_periodic models (their derivatives are checked against the numeric
reference in test_derivatives_vs_numeric.py), what periodic means, the hold mode's wrapped errors,
the RealAIGym entry's option, and the spec's validation (one-line errors, no C emitted)."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
from ddp_runtime.problem import Problem
from ddp_runtime.types import Bounds, CostWeights, InputMode, SolverOptions

ROOT = Path(__file__).resolve().parent.parent
USER_MODEL = (ROOT / "examples" / "pendulum.py").read_text()
TWO_PI = 2.0 * math.pi


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_manifest_marks_the_angles_periodic(robot):
    per, quad = load_model(f"{robot}_periodic", "rk4"), load_model(robot, "rk4")
    assert per.info["cost_form"] == "periodic" and quad.info["cost_form"] == "quadratic"
    np.testing.assert_array_equal(per.periodic, [True, True, False, False])
    assert not quad.periodic.any()


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_a_whole_turn_costs_nothing(robot):
    """Diagonal P: l(x + 2 pi k e_i) = l(x) for the angles (the quadratic cost grows by P_ii (2 pi k)^2),
    and near the target both forms agree to second order (value, gradient and Hessian at x*)."""
    per, quad = load_model(f"{robot}_periodic", "rk4"), load_model(robot, "rk4")
    rng = np.random.default_rng(5)
    w = CostWeights.diagonal((0.7, 1.3, 0.2, 0.4), (0.1,), (5.0, 4.0, 1.0, 2.0), np.array([math.pi, 0.0, 0.0, 0.0]))
    for _ in range(20):
        x, u = rng.uniform(-4, 4, 4), rng.uniform(-2, 2, 1)
        base = per.knot(x, u, w)
        for i in (0, 1):
            for k in (-3, 1, 2):
                y = x.copy()
                y[i] += TWO_PI * k
                d = per.knot(y, u, w)
                # |l| <= ~30 here; the chord's sine of an argument shifted by pi k loses ~|y| ulps
                assert abs(d.l - base.l) <= 1e-12 * 30
                np.testing.assert_allclose(d.l_x, base.l_x, rtol=0, atol=1e-11)
                assert abs(per.terminal(y, w)[0] - per.terminal(x, w)[0]) <= 1e-12 * 100
    at = np.array(w.x_ref, dtype=float)
    for m in (per, quad):
        d = m.knot(at, np.zeros(1), w)
        assert d.l == 0.0 and not np.any(d.l_x)
    np.testing.assert_allclose(per.knot(at, np.zeros(1), w).l_xx, quad.knot(at, np.zeros(1), w).l_xx, rtol=1e-14)


def test_hanging_at_rest_is_stationary_for_the_periodic_cost():
    """Why the RealAIGym entry seeds a periodic cold start with the quadratic plan: at x = 0 the chord
    gradient 2 P sin(e) vanishes (e = -pi), the quadratic one does not."""
    w = CostWeights.diagonal((0.01, 0.01, 0.0, 0.0), (0.1,), (100.0, 100.0, 10.0, 10.0), np.array([math.pi, 0.0, 0.0, 0.0]))
    x0 = np.zeros(4)
    g_per = load_model("pendubot_periodic", "rk4").terminal(x0, w)[1]
    g_quad = load_model("pendubot", "rk4").terminal(x0, w)[1]
    assert np.abs(g_per).max() < 1e-12 and abs(g_quad[0]) == pytest.approx(2 * 100 * math.pi)


@pytest.mark.parametrize("name, enters", [("pendubot_periodic", True), ("pendubot", False)])
def test_hold_mode_wraps_the_angles_of_a_periodic_cost(name, enters):
    """At the upright three turns away the periodic cost's controller enters hold mode (the errors it
    sees are wrapped); the quadratic one's does not (its cost sees 6 pi of error)."""
    model = load_model(name, "rk4")
    t = model.task
    problem = Problem(model, np.zeros(4), 50, t.weights(), Bounds.symmetric(5.0, 1))
    opts = MPCOptions(first_iterations=3, step_iterations=1, hold_P=t.hold_P, hold_enter=t.hold_enter,
                      hold_exit=t.hold_exit)
    rhc = RecedingHorizonController(problem, SolverOptions(input_mode=InputMode.BOXQP), opts)
    x = np.array([math.pi - 3 * TWO_PI + 0.05, 0.02, 0.1, -0.1])
    rhc.control(x)
    assert rhc.holding is enters


@pytest.mark.parametrize("robot", ["pendubot", "acrobot"])
def test_realaigym_entry_with_the_periodic_cost_swings_up(robot):
    """DDPFactory(periodic_cost=True): the v2 performance run from hanging at rest succeeds (the cold
    start's quadratic-cost seed breaks the symmetry) by the benchmark's criteria."""
    from ddp_runtime.realaigym import scoring
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    from ddp_runtime.realaigym.params import leaderboard_params
    from ddp_runtime.realaigym.simulate import run_episode
    p = leaderboard_params(robot)
    ctrl = DDPFactory(robot=robot, periodic_cost=True, ff_interp=True)()
    assert ctrl.problem.model.name == f"{robot}_periodic" and ctrl.seed_problem.model.name == robot
    ep = run_episode(ctrl, p, t_final=10.0, robot=robot)
    T, X, U = ep.saved_rows()
    crit = scoring.performance_criteria(T, X, U, p, 10.0)
    assert ep.error is None and crit["success"], crit
    assert crit["swingup_time"] < 3.0


def test_periodic_cost_option_is_validated():
    from ddp_runtime.realaigym.ddp_controller import DDPFactory, validate_factory
    with pytest.raises(ValueError, match="periodic_cost must be true or false"):
        validate_factory(DDPFactory(periodic_cost="yes"))


def _codegen(*args):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.mark.parametrize("edit, message", [
    ("cost_form='periodic'", "cost_form must be a codegen.spec.CostForm"),
    ("cost_form=__import__('codegen.spec', fromlist=['CostForm']).CostForm.PERIODIC",
     "cost_form PERIODIC needs at least one angle state"),
])
def test_bad_cost_form_is_refused(tmp_path, edit, message):
    model_file = tmp_path / "bad.py"
    assert "horizon=200, duration=4.0)" in USER_MODEL
    text = USER_MODEL.replace("horizon=200, duration=4.0)", f"horizon=200, duration=4.0), {edit}")
    if "PERIODIC" in edit:  # the pendulum's angle declared an ordinary state
        assert 'State("th", "rad", angle=True)' in text
        text = text.replace('State("th", "rad", angle=True)', 'State("th", "rad")')
    model_file.write_text(text)
    proc = _codegen("--model", str(model_file), "--generated-dir", str(tmp_path / "gen"), "--skip-sweep")
    assert proc.returncode == 1, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "gen").exists() or not list((tmp_path / "gen").glob("*.c"))
