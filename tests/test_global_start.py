"""The globalised start (issue 22, item 1; ddp_runtime/global_start.py, MPCOptions.restart_seeds): a
cold plan stopped at a stationary point of the cost (hanging at rest with the periodic cost, whose
gradients all vanish there) is recognised, recorded and restarted from seeds; the record reaches the
run summary; the seeds are deterministic; bad options are one-line errors; and (slow) a closed-loop
swing-up of the benchmark's robot from a seeded random moving state."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ddp_runtime import load_model
from ddp_runtime.global_start import (energy_goal, falls_short, in_goal, pump_suits, seed_controls, stationary,
                                      u_fraction)
from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
from ddp_runtime.problem import Problem
from ddp_runtime.types import Backend, Bounds, InputMode, SolverOptions


def _periodic(N: int = 300, u_max: float = 5.0) -> Problem:
    model = load_model("pendubot_periodic", "rk4")
    return Problem(model, np.zeros(4), N, model.task.weights(), Bounds.symmetric(u_max, 1))


def _controller(problem: Problem, **options) -> RecedingHorizonController:
    return RecedingHorizonController(problem, SolverOptions(input_mode=InputMode.BOXQP, backend=Backend.COMPILED),
                                     MPCOptions(first_iterations=100, **options))


def test_a_stationary_cold_plan_is_detected_and_restarted():
    problem = _periodic()
    off = _controller(problem, restart_seeds=0)
    u, plan, _, fallback = off.control(np.zeros(4))
    # the fact of issue 22: from zero controls DDP stops at once and the plan is u = 0 throughout
    assert not fallback and np.all(plan.U == 0.0) and off.stationary_restarts == 0
    assert stationary(plan.U, plan.X, problem)
    on = _controller(problem)
    u, plan, _, fallback = on.control(np.zeros(4))
    assert not fallback and on.stationary_restarts == 1
    rec = on.stationary_log[0]
    assert rec.cold and rec.knot == 0 and rec.u_fraction == 0.0 and rec.kept != "solve"
    assert not rec.still_stationary and rec.kept_cost < rec.cost
    assert len(rec.seeds) == MPCOptions().restart_seeds
    assert not stationary(plan.U, plan.X, problem) and u_fraction(plan.U, problem) > 0.5
    assert on.plan is plan and u[0] == plan.U[0, 0] != 0.0
    # a new run forgets the record
    on.reset()
    assert on.stationary_restarts == 0


def test_a_restart_that_finds_nothing_says_so():
    """Over 1.5 s no seed's plan moves (each converges back to hanging at rest, the cheapest within
    that horizon): the stationary plan is kept and the record says it is still stationary."""
    problem = _periodic(N=150)
    rhc = _controller(problem)
    _, plan, _, _ = rhc.control(np.zeros(4))
    rec = rhc.stationary_log[0]
    assert rec.kept == "solve" and rec.still_stationary and stationary(plan.U, plan.X, problem)
    # the next warm solves do not restart again before a quarter horizon has passed
    for _ in range(3):
        rhc.control(np.zeros(4))
    assert rhc.stationary_restarts == 1


def test_a_plan_ending_in_the_goal_set_is_not_stationary():
    """At rest upright the zero plan is still but ends in the goal set: no restart."""
    problem = _periodic()
    up = np.array([math.pi, 0.0, 0.0, 0.0])
    assert in_goal(up, problem) and in_goal(up + np.array([2 * math.pi, 0, 0, 0]), problem)  # periodic: wrapped
    rhc = _controller(problem)
    _, plan, _, _ = rhc.control(up)
    assert rhc.stationary_restarts == 0 and not stationary(plan.U, plan.X, problem)
    still = np.zeros((problem.N, 1))
    assert not stationary(still, np.tile(up, (problem.N + 1, 1)), problem)
    assert stationary(still, np.zeros((problem.N + 1, 4)), problem)
    unbounded = Problem(problem.model, np.zeros(4), problem.N, problem.weights, Bounds.unbounded(1))
    assert not stationary(still, np.zeros((problem.N + 1, 4)), unbounded)  # no box: no scale, never


def test_the_seeds_are_deterministic_and_in_the_box():
    problem = _periodic()
    a = seed_controls(problem, np.zeros(4), 0, 6)
    b = seed_controls(problem, np.zeros(4), 0, 6)
    assert [s.name for s in a] == ["pump+", "pump-", "bang+", "bang-", "random 0", "random 1"]
    for s, t in zip(a, b):
        assert np.array_equal(s.U, t.U) and s.U.shape == (problem.N, 1)
        assert (np.abs(s.U) <= 5.0).all()
    assert not np.array_equal(seed_controls(problem, np.zeros(4), 1, 6)[4].U, a[4].U)  # another restart
    pump = a[0].U
    assert pump[0, 0] == 5.0 and (np.abs(pump) > 0).any()  # from rest the first side is +
    # one seed alone by its name (the deferred restart candidates build only the one they take)
    from itertools import islice
    from ddp_runtime.global_start import named_seed, seed_names
    x = np.array([1.0, -0.5, 2.0, 1.0])
    listed = seed_controls(problem, x, 3, 12)
    alone = [named_seed(problem, x, 3, n) for n in islice(seed_names(), 12)]
    assert [s.name for s in alone] == [s.name for s in listed]
    assert all(np.array_equal(s.U, t.U) for s, t in zip(alone, listed))


def test_the_summary_records_the_restart():
    from ddp_runtime.experiments import make_config, run_swingup
    cfg = make_config("pendubot_periodic", "boxqp", duration=0.3, first_iterations=100)
    s = run_swingup(cfg).summary
    assert s.stationary_restarts == 1 and s.stationary[0]["cold"] and s.max_abs_u > 1.0


def _small_box(**overrides):
    """The benchmark's rigid pendubot with a 0.5 N m box at 100 Hz: from hanging at rest a swing-up
    needs many more pumps than the 2 s horizon of its robot file spans."""
    from ddp_runtime.experiments import build_controller, make_config
    return build_controller(make_config("pendubot", "boxqp", robot_file="realaigym_c1_rigid", u_max=0.5,
                                        control_dt=0.01, **overrides)).mpc


def test_falls_short_by_the_goals_energy():
    mpc = _small_box()
    p = mpc.problem
    m, E = p.model, (lambda x: p.model.energy(x, p.params))
    goal = energy_goal(p)
    margin = goal.margin
    for x in (np.zeros(4), np.array([0.3, -1.2, 2.0, -4.0])):  # the bound meter: Model.energy's numbers
        assert goal.meter(x) == E(x)
    x_ref = np.asarray(p.weights.x_ref, dtype=float)
    assert margin > 0 and margin < 0.1 * (E(x_ref) - E(np.zeros(4)))  # the goal set's own, small
    hang = np.zeros((p.N + 1, 4))
    assert falls_short(hang, p)  # hanging at rest: far below the goal's energy
    assert not falls_short(np.tile(x_ref, (p.N + 1, 1)), p)  # at the goal
    fast = hang.copy()
    fast[-1, 2:] = (30.0, -30.0)  # outside the goal set with more energy than the goal's
    assert E(fast[-1]) > E(x_ref) and not falls_short(fast, p)
    # the pump suits a linkage of joint angles, not a cart or a free body (energy grows with speed alone)
    assert pump_suits(m) and pump_suits(load_model("pendubot_periodic", "rk4"))
    assert not pump_suits(load_model("cartpole", "rk4")) and not pump_suits(load_model("planar_quadrotor", "rk4"))
    assert mpc.options.energy_pump is True and MPCOptions().energy_pump is True


@pytest.mark.slow  # the MPC driven along its own plans for seconds (5-8 s)
def test_plans_stuck_short_for_a_horizon_are_replaced_by_the_energy_pump():
    """Driven along its own plans (the model as the plant): the plans hang at an offset with their
    controls at the box; once they have done so for a whole horizon with the energy not growing,
    the energy pump's plan replaces them."""
    on = _small_box()
    p = on.problem
    E = lambda x: p.model.energy(x, p.params)
    x = p.x0.copy()
    E_seen = []
    for k in range(3 * p.N):
        E_seen.append(E(x))
        u, plan, _, fallback = on.control(x)
        if on.pumped_replans:
            break
        # the fact (issue 22, item 1): moving, at the box, short of the goal's energy
        assert not fallback and falls_short(plan.X, p) and not stationary(plan.U, plan.X, p), k
        x = plan.X[1]
        u_ddp, plan_ddp = u, plan
    assert on.pumped_replans == 1 and k >= p.N, k  # not before a horizon of short plans
    # the energy did not grow over the last horizon (by more than the goal set's margin)
    assert E_seen[-1] <= E_seen[-1 - p.N] + energy_goal(p).margin
    assert np.abs(plan_ddp.U).max() == pytest.approx(0.5)
    assert not fallback and on.plan is plan
    assert abs(u[0]) == 0.5 and np.array_equal(plan.U[0], u)  # at the box's side
    assert np.all(plan.gains.K == 0.0) and np.all(plan.gains.k == 0.0)  # applied without feedback
    assert set(np.abs(plan.U[:, 0]).round(12)) <= {0.5, 0.0}  # the box's sides, then coasting
    assert E(plan.X[-1]) > E(plan_ddp.X[-1]) + 10 * energy_goal(p).margin  # more energy than the solve's plan
    # without the pump the same plans go on hanging at the offset
    off = _small_box(energy_pump=False)
    x = p.x0.copy()
    for _ in range(k + 1):
        u_off, plan_off, _, _ = off.control(x)
        x = plan_off.X[1]
    assert off.pumped_replans == 0 and falls_short(plan_off.X, p)


@pytest.mark.parametrize("options, message", [
    (dict(restart_seeds=-1), r"restart_seeds must be an integer >= 0 \(seeds\), got -1"),
    (dict(restart_seeds=True), "restart_seeds must be an integer >= 0"),
    (dict(still_fraction=0.0), r"still_fraction must be a number in \(0, 1\)"),
    (dict(still_fraction="0.1"), r"still_fraction must be a number in \(0, 1\)"),
    (dict(energy_pump=1), "energy_pump must be true or false"),
])
def test_bad_options_are_one_line_errors(options, message):
    with pytest.raises(ValueError, match=message) as exc:
        MPCOptions(**options)
    assert "\n" not in str(exc.value)


@pytest.mark.slow
def test_a_swing_up_longer_than_the_horizon_by_the_energy_pump():
    """The benchmark's rigid pendubot at 0.5 N m from hanging at rest, 100 Hz, 20 s (docs/
    global_swingup.md): without the pump its plans hang at an offset for the whole run (measured:
    never up); with it (the default) the energy is pumped and a plan then reaches the top."""
    from ddp_runtime.experiments import make_config, run_swingup
    cfg = make_config("pendubot", "boxqp", robot_file="realaigym_c1_rigid", u_max=0.5, control_dt=0.01,
                      duration=20.0)
    s = run_swingup(cfg).summary
    assert s.pumped_replans > 0 and s.height_rule.success and s.max_abs_u <= 0.5 + 1e-12, s.height_rule


@pytest.mark.slow
def test_a_random_moving_state_swings_up_by_the_height_rule():
    """One run of the random-state campaign (docs/global_swingup.md) with the default configuration:
    the benchmark's rigid robot, whose robot file's [controller.run] is examples/global_swingup.toml's
    (2 s horizon, whole turns off the start, 500 Hz), 6 N m, state 0 of seed 0's pendubot sequence
    (q uniform, |qd| <= 5; with the task's 3 s horizon it is not up by 4 s)."""
    from ddp_runtime.experiments import load_config
    from ddp_runtime.random_starts import random_states, run_one
    x0 = random_states("pendubot", 1, 0, math.pi, 5.0)[0]
    assert np.abs(x0[2:]).max() > 1.0  # moving
    r = run_one("pendubot", 0, x0, 3.0, load_config(), dict(robot_file="realaigym_c1_rigid", u_max=6.0,
                                                            duration=4.0))
    assert r.swung_up and not r.never_moved and r.t_swingup <= 3.0, r
