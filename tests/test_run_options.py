"""A run's options composed of groups (ddp_runtime/run_options.py; issue 23, item 1) and the benchmark
entry's validation derived from the options schema."""
from __future__ import annotations

import re
from dataclasses import fields

import pytest

from ddp_runtime import options_schema as S
from ddp_runtime import run_options as RO
from ddp_runtime.controller import Between, PlanInterpolation
from ddp_runtime.experiments import ConfigError, SwingupConfig, make_config
from ddp_runtime.latency import Planner
from ddp_runtime.realaigym.ddp_controller import DDPFactory, validate_factory


def test_make_config_routes_each_keyword_to_its_group():
    cfg = make_config("pendubot", "boxqp", duration=0.1, control_dt=0.002, replan_every=2, first_iterations=7,
                      ilqr_replans=True, between="hold", planner="sync", substeps=4, constraint_margin=0.0,
                      vel_filter_tau=0.01, estimation_enabled=False, time_budget_s=0.01)
    assert (cfg.rate.control_dt, cfg.rate.replan_every, cfg.rate.between) == (0.002, 2, Between.HOLD)
    assert cfg.rate.plan_interpolation is PlanInterpolation.MODEL and cfg.rate.planner is Planner.SYNC
    assert (cfg.mpc.first_iterations, cfg.mpc.ilqr_replans) == (7, True)
    assert (cfg.plant.substeps, cfg.estimators.vel_filter_tau, cfg.solver.time_budget_s) == (4, 0.01, 0.01)
    assert cfg.estimators.active and cfg.period == 0.002 and cfg.control_ratio == 5
    # the groups reach the controller's parts
    from ddp_runtime.factory import build_controller, rate_controller
    parts = build_controller(cfg)
    assert parts.mpc.options.first_iterations == 7 and parts.mpc.options.replan_every == 2
    assert parts.mpc.solver_options.time_budget_s == 0.01
    c = rate_controller(cfg, parts)
    assert c.between is Between.HOLD and c.replan_every == 2 and c.control_dt == 0.002


def test_with_options_replaces_flat_keywords_in_their_groups():
    cfg = make_config("acrobot", "boxqp", duration=0.1)
    new = cfg.with_options(replan_every=3, warm_start_rescue=2.0, duration=0.2)
    assert new.rate.replan_every == 3 and new.mpc.warm_start_rescue == 2.0 and new.duration == 0.2
    assert cfg.rate.replan_every == 1 and new.mpc.first_iterations == cfg.mpc.first_iterations
    with pytest.raises(ConfigError, match="replan_every must be an integer >= 1"):
        cfg.with_options(replan_every=0)


@pytest.mark.parametrize("keyword", sorted(RO.FIELD_PATHS))
def test_a_moved_field_read_flat_names_its_place(keyword):
    cfg = make_config("pendubot", "boxqp", duration=0.1)
    g, a = RO.FIELD_PATHS[keyword]
    with pytest.raises(AttributeError, match=rf"SwingupConfig\.{keyword} is config\.{g}\.{a}"):
        getattr(cfg, keyword)
    getattr(getattr(cfg, g), a)  # where it is


def test_moved_methods_and_unknown_names():
    cfg = make_config("pendubot", "boxqp", duration=0.1)
    with pytest.raises(AttributeError, match=r"config\.estimators\.active"):
        cfg.period_estimation
    with pytest.raises(AttributeError, match="no field 'nonsense'"):
        cfg.nonsense
    with pytest.raises(ConfigError, match="unknown option 'nonsense'"):
        SwingupConfig.of("pendubot", "boxqp", cfg.weights, 5.0, nonsense=1)
    with pytest.raises(ValueError, match="replan_knots is the old name of replan_every"):
        SwingupConfig.of("pendubot", "boxqp", cfg.weights, 5.0, replan_knots=2)
    with pytest.raises(ConfigError, match="rate must be a run_options.RateGroup"):
        SwingupConfig("pendubot", "boxqp", cfg.weights, 5.0, rate={"control_dt": 0.002})


def test_each_group_validates_by_the_schema():
    """A bad value in a group is the schema's one-line ConfigError naming the keyword."""
    for cls, kw, msg in ((RO.RateGroup, {"replan_every": 0}, "replan_every must be an integer >= 1 (knots)"),
                         (RO.RateGroup, {"between": "later"}, "unknown between 'later'; choose from policy, hold"),
                         (RO.RateGroup, {"latency": "soon"}, "latency must be 'measured' or a number"),
                         (RO.MPCGroup, {"step_iterations": 1.5}, "step_iterations must be an integer >= 1"),
                         (RO.SolverGroup, {"time_budget_s": -1.0}, "time_budget_s must be a positive number"),
                         (RO.EstimatorsGroup, {"observer_gain": 2.0}, "observer_gain must be a finite number"),
                         (RO.PlantGroup, {"substeps": 0}, "substeps must be an integer >= 1"),
                         (RO.ConstraintsGroup, {"tol": 0.0}, "constraint_tol must be a positive number")):
        with pytest.raises(ConfigError, match=re.escape(msg)) as e:
            cls(**kw)
        assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="vel_filter_tau and observer_gain both"):
        RO.EstimatorsGroup(vel_filter_tau=0.01, observer_gain=0.1)
    with pytest.raises(ConfigError, match="an MJCF file needs the MuJoCo plant"):
        RO.PlantGroup(mjcf="arm.xml")


def test_every_group_field_is_declared_once_in_the_schema():
    """Composed, not copied: each group attribute is one option's place (or a documented one that
    the model's task or the family sets: hold_* from [<model>], plant params from the robot file)."""
    places = {RO.where(o.field) for o in S.OPTIONS if o.field and RO.where(o.field)}
    places.add("plant.params")  # the model's parameter type: the family's robot file (--plant-robot-file) or Python
    for name, cls in RO.GROUPS.items():
        for f in fields(cls):
            assert f"{name}.{f.name}" in places, f"{name}.{f.name} is no option's place"
    assert len(set(RO.FIELD_PATHS.values())) == len(RO.FIELD_PATHS)


@pytest.mark.parametrize("name", [f.name for f in fields(DDPFactory) if f.name != "robot"])
def test_validate_factory_checks_every_field_by_its_schema_option(name):
    """validate_factory is derived from the schema: a value of the wrong type in any field is a
    one-line ValueError naming the field (the schema's wording)."""
    o = S.preset_options()[name]
    bad = 1.5 if o.kind in (S.Kind.BOOL, S.Kind.INT, S.Kind.NAMES, S.Kind.ENUM, S.Kind.STR) else "bad"
    if o.kind is S.Kind.LATENCY:
        bad = "soon"
    with pytest.raises(ValueError) as e:
        validate_factory(DDPFactory(**{name: bad}))
    assert str(e.value).startswith(f"{name} must be") or f"unknown {name}" in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_the_lower_layers_take_their_defaults_from_the_schema():
    """MPCOptions, ALOptions, ModelEstimationOptions and Controller declare no default of their own
    for an option of the schema (each option appears once)."""
    import inspect

    from ddp_runtime.constrained import ALOptions
    from ddp_runtime.controller import Controller
    from ddp_runtime.model_estimation import ModelEstimationOptions
    from ddp_runtime.mpc import _SCHEMA_FIELDS, MPCOptions
    for name, key in _SCHEMA_FIELDS.items():
        assert getattr(MPCOptions(), name) == S.default(key), name
    assert MPCOptions().rescue_scales == S.default("rescue_scales")
    assert (ALOptions().tol, ALOptions().unconstrained_start) == (S.default("constraints.tol"),
                                                                 S.default("constraints.unconstrained_start"))
    for f in fields(ModelEstimationOptions):
        if f.name != "identify":
            assert f.default == S.default(f"model_estimation.{f.name}"), f.name
    sig = inspect.signature(Controller.__init__).parameters
    for name in ("replan_every", "latency", "planner", "ff_interp", "between", "cold_gap", "wrap_on_start", "rewrap"):
        assert sig[name].default == S.default(name), name
    assert sig["interpolation"].default == S.default("plan_interpolation")


def test_controller_and_mpc_options_refuse_by_the_schema():
    """The Python-level classes check their schema fields with the schema's coerce: the same
    one-line message as a config file's (without the file and table)."""
    from ddp_runtime.mpc import MPCOptions
    with pytest.raises(ValueError, match=re.escape("step_iterations must be an integer >= 1 (iterations), got 0")):
        MPCOptions(step_iterations=0)
    with pytest.raises(ValueError, match=re.escape("rescue_ratio must be a finite number >= 0, got -1")):
        MPCOptions(rescue_ratio=-1)
    with pytest.raises(ValueError, match="cold_multistart must be true or false"):
        MPCOptions(cold_multistart="yes")
    import numpy as np
    assert MPCOptions(cold_multistart=np.bool_(True)).cold_multistart is True


def test_the_solver_cores_own_defaults_agree_with_the_schema():
    """types.SolverOptions sits below the schema (options_schema imports types): its defaults for
    the options of the schema are checked equal here; its backend default is the solver API's own
    (the Python oracle), not the run's (the compiled solve, the schema's)."""
    from ddp_runtime.types import Backend, SolverOptions
    o = SolverOptions()
    assert o.second_order == S.default("second_order") and o.time_budget_s == S.default("time_budget")
    assert o.backend is Backend.PYTHON and RO.SolverGroup().backend is Backend(S.default("backend"))


def test_with_options_refuses_old_and_unknown_names():
    cfg = make_config("pendubot", "boxqp", duration=0.1)
    with pytest.raises(ConfigError, match="replan_knots is the old name of replan_every"):
        cfg.with_options(replan_knots=2)
    with pytest.raises(ConfigError, match="unknown option 'nonsense'"):
        cfg.with_options(nonsense=2)
