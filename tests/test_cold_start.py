"""The cold solve as options of the controller stack (issue 20, item 1; mpc.MPCOptions
cold_multistart / keep_failed_cold_plan, RecedingHorizonController's seed_problem): a cold plan
whose solve stopped at mu_max keeps its true stop reason and is kept only when the option says so;
the multistart keeps the cheapest finite plan of its starts; the options reach a SwingupConfig
from config files and flags; bad values are one-line errors."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ddp_runtime.ddp import DDPSolver
from ddp_runtime.experiments import ConfigError, build_controller, load_config, make_config
from ddp_runtime.mpc import MPCOptions, RecedingHorizonController
from ddp_runtime.problem import Problem
from ddp_runtime.realaigym.ddp_controller import DDPFactory
from ddp_runtime.types import StopReason

#: a state after a v3 reset (seed 0, reset 5 of the pendubot): full DDP from zero controls ends at mu_max
X_RESET = np.array([2.92, -1.37, -8.35, -3.79])
TUNED_W = dict(P=(0.01, 0.01, 8e-3, 8e-3), R=(0.22,))  # the tuned pendubot's weights


def _entry_parts():
    c = DDPFactory(robot="pendubot", **TUNED_W)()
    return c.problem, c.sopt, c.mopt


def test_a_failed_cold_plan_keeps_its_stop_reason_and_is_kept_only_when_asked():
    problem, sopt, mopt = _entry_parts()
    plain = RecedingHorizonController(problem, sopt, mopt)
    u, plan, _, fallback = plain.control(X_RESET)
    assert fallback and plan is None and plain.plan is None and np.all(u == 0.0)  # discarded, as before
    keep = RecedingHorizonController(problem, sopt, replace(mopt, keep_failed_cold_plan=True))
    u, plan, _, fallback = keep.control(X_RESET)
    assert not fallback and keep.plan is plan and plan.stop_reason is StopReason.MAX_REGULARIZATION
    assert np.isfinite(plan.X).all() and u[0] == plan.U[0, 0] != 0.0
    # the same plan as the bare solve: nothing rewritten
    ref = DDPSolver(problem, sopt).solve(None, x0=X_RESET, max_iterations=mopt.first_iterations, budget=False)
    assert ref.stop_reason is StopReason.MAX_REGULARIZATION and np.array_equal(ref.U, plan.U)
    # the warm-started solve after it starts from fresh regularization (mu_init), not from the mu
    # above mu_max the kept plan stopped at (it would stop at once)
    assert plan.mu >= sopt.mu_max
    _, nxt, _, _ = keep.control(plan.X[1])
    assert nxt is not None and nxt.history and nxt.history[0].mu < plan.mu


def test_the_multistart_keeps_the_cheapest_finite_start():
    problem, sopt, mopt = _entry_parts()
    ms = RecedingHorizonController(problem, sopt, replace(mopt, cold_multistart=True, keep_failed_cold_plan=True))
    assert ms.multistart
    _, plan, _, fallback = ms.control(X_RESET)
    assert not fallback and np.isfinite(plan.U).all()
    its = mopt.first_iterations
    ddp = DDPSolver(problem, sopt).solve(None, x0=X_RESET, max_iterations=its, budget=False)
    pre = DDPSolver(problem, replace(sopt, second_order=False)).solve(None, x0=X_RESET, max_iterations=its,
                                                                       budget=False)
    polished = DDPSolver(problem, sopt).solve(pre.controls, x0=X_RESET, max_iterations=its, budget=False)
    costs = [c.cost for c in (ddp, pre, polished) if np.isfinite(c.cost) and np.isfinite(c.U).all()]
    assert plan.cost == min(costs) and plan.cost <= ddp.cost
    winner = min((ddp, pre, polished), key=lambda c: c.cost if np.isfinite(c.cost) else np.inf)
    assert plan.stop_reason is winner.stop_reason  # its own stop reason, not relabelled


def test_a_seed_problem_must_match_the_problem():
    problem, sopt, mopt = _entry_parts()
    short = Problem(problem.model, problem.x0, problem.N - 1, problem.weights, problem.bounds)
    with pytest.raises(ValueError, match=r"seed_problem must have the problem's nx, nu, N and dt"):
        RecedingHorizonController(problem, sopt, mopt, seed_problem=short)
    with pytest.raises(TypeError, match="seed_problem must be a Problem"):
        RecedingHorizonController(problem, sopt, mopt, seed_problem="quadratic")


@pytest.mark.parametrize("name", ["cold_multistart", "keep_failed_cold_plan"])
def test_the_options_are_booleans(name):
    with pytest.raises(ValueError, match=f"{name} must be true or false, got 1"):
        MPCOptions(**{name: 1})


def test_the_options_reach_the_controller_from_a_config_file_and_flags(tmp_path):
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text("[run]\ncold_multistart = true\nkeep_failed_cold_plan = true\n")
    c = make_config("pendubot", "boxqp", load_config(cfg_file), duration=0.02)
    assert c.mpc.cold_multistart and c.mpc.keep_failed_cold_plan
    o = build_controller(c).mpc.options
    assert o.cold_multistart and o.keep_failed_cold_plan
    assert not build_controller(make_config("pendubot", "boxqp", duration=0.02)).mpc.options.cold_multistart
    bad = tmp_path / "b.toml"
    bad.write_text("[run]\ncold_multistart = \"yes\"\n")
    with pytest.raises(ConfigError, match="cold_multistart must be true or false, got 'yes'"):
        make_config("pendubot", "boxqp", load_config(bad))
    from ddp_runtime.cli import build_parser
    from ddp_runtime.runflags import overrides
    out = ["--out", str(tmp_path / "out")]
    args = build_parser().parse_args(["swingup", *out, "--cold-multistart", "--keep-failed-cold-plan"])
    o = overrides(args)
    assert o["cold_multistart"] is True and o["keep_failed_cold_plan"] is True
    o = overrides(build_parser().parse_args(["swingup", *out]))
    assert o["cold_multistart"] is None and o["keep_failed_cold_plan"] is None


def test_the_entry_uses_the_stack_s_cold_solve():
    """The benchmark entry builds the one RecedingHorizonController with these options (no
    subclass of its own); its multistart keeps the plan with its true stop reason."""
    c = DDPFactory(robot="pendubot", cold_multistart=True, **TUNED_W)()
    assert type(c.rhc) is RecedingHorizonController
    assert c.rhc.options.cold_multistart and c.rhc.options.keep_failed_cold_plan
    plain = DDPFactory(robot="pendubot", **TUNED_W)()
    assert not plain.rhc.options.keep_failed_cold_plan and not plain.rhc.multistart


def test_the_multistart_keeps_the_multipliers_of_the_plan_it_keeps(monkeypatch):
    """With state bounds every start of the cold multistart runs the augmented-Lagrangian loop; the
    kept (cheapest) plan's multipliers and penalty warm-start the next replan, not the last start's
    (the acrobot from X_RESET with |qd| <= 6: iLQR's plan is the cheapest, 8.040e9 against 8.044e9)."""
    import ddp_runtime.mpc as mpc
    c = DDPFactory(robot="acrobot", qd_max=6.0, **TUNED_W)()
    problem, sopt, mopt = c.problem, c.sopt, c.mopt
    assert problem.constrained
    results, real = [], mpc.solve_constrained

    def recording(*args, **kwargs):
        results.append(real(*args, **kwargs))
        return results[-1]

    monkeypatch.setattr(mpc, "solve_constrained", recording)
    ms = RecedingHorizonController(problem, sopt, replace(mopt, cold_multistart=True, keep_failed_cold_plan=True))
    _, plan, _, fallback = ms.control(X_RESET)
    assert not fallback and len(results) == 3  # DDP, iLQR, DDP from iLQR's plan
    kept = [r for r in results if r.plan is plan]
    assert len(kept) == 1 and kept[0] is not results[-1]  # the case the old code got wrong
    k = kept[0]
    assert ms._Y[0] is k.Y_lo and ms._Y[1] is k.Y_hi and ms._Y[2] == k.rho and ms.plan_violation == k.max_violation
    assert not np.array_equal(k.Y_hi, results[-1].Y_hi)
