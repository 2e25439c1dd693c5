"""The options schema (ddp_runtime/options_schema.py; issue 23, item 1): every option declared
once; the generated defaults.toml and docs/configuration.md equal the schema's text; every
shipped config file, example and preset loads into the configuration frozen before the schema
(tests/data/config_snapshots.json); old names refused with the new one; a bad value is a one-line
error naming the file and the key."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from dataclasses import fields
from pathlib import Path

import pytest

import config_snapshots
from ddp_runtime import options_schema as S
from ddp_runtime.arm.estimation import EstimationOptions
from ddp_runtime.experiments import ConfigError, SwingupConfig, load_config, make_config

ROOT = Path(__file__).resolve().parents[1]


def test_committed_reference_files_equal_the_generated_text():
    """ddp_runtime/defaults.toml and docs/configuration.md are generated (config-reference --write)."""
    assert S.write_reference(ROOT, check=True) == [], \
        "run: python -m ddp_runtime config-reference --write"
    text = (ROOT / "ddp_runtime" / "defaults.toml").read_text()
    assert text == S.defaults_toml()
    assert (ROOT / "docs" / "configuration.md").read_text() == S.configuration_md()


def _section(text: str, table: str) -> list[str]:
    """The lines of defaults.toml's [table] (the [<model>] keys: the commented model table's)."""
    lines, out, inside = text.splitlines(), [], False
    for ln in lines:
        head = ln.lstrip("# ").strip()
        if head.startswith("[") and head.endswith("]") and "=" not in head:
            inside = head[1:-1] == table or (table == "model" and head[1:-1] not in S.FILE_TABLES)
            continue
        if inside:
            out.append(ln)
    return out


def test_defaults_toml_lists_every_key_with_unit_and_default():
    text = (ROOT / "ddp_runtime" / "defaults.toml").read_text()
    data = tomllib.loads(text)
    for o in S.OPTIONS:
        if not o.in_file:
            continue
        section = _section(text, o.table)
        line = next((ln for ln in section if ln.lstrip("# ").startswith(f"{o.key} =")), None)
        assert line is not None, f"{o.name} missing from defaults.toml"
        if o.unit:
            assert f"[{o.unit}]" in line, f"{o.name}: no unit on its line"
        if o.table != "model" and o.default not in (S.TASK, None):
            assert data[o.table][o.key] == (list(o.default) if isinstance(o.default, tuple) else o.default), o.name
        else:
            assert line.startswith("#"), f"{o.name}: default {o.default!r} should be a commented key"


def test_every_option_once_and_every_field_covered():
    names = [o.name for o in S.OPTIONS]
    assert len(names) == len(set(names))
    flags = [o.flag for o in S.OPTIONS if o.flag]
    assert len(flags) == len(set(flags)), "two options with one flag"
    # every SwingupConfig field and every field of its groups (run_options: composed, not copied)
    # is set by exactly one option, or by the options it is made of
    from ddp_runtime import run_options as RO
    made_of = {"weights": {"model.P", "model.R", "model.P_N", "model.u_ref"},
               "controller_params": {"cli.robot_file"}, "plant.params": {"cli.plant_robot_file"},
               "estimation": {o.name for o in S.table_options("estimation")},
               "model_estimation": {o.name for o in S.table_options("model_estimation")},
               "constraints.x_min": {"constraints.x_min", "constraints.qd_max"},
               "constraints.x_max": {"constraints.x_max", "constraints.qd_max"}}
    by_place = {}
    for o in S.OPTIONS:
        if o.field:
            by_place.setdefault(RO.where(o.field) or o.field, []).append(o.name)
    places = [f.name for f in fields(SwingupConfig) if f.name not in RO.GROUPS]
    places += [f"{g}.{f.name}" for g, cls in RO.GROUPS.items() for f in fields(cls)]
    for place in places:
        if place in made_of:
            continue
        assert len(by_place.get(place, [])) == 1, f"SwingupConfig.{place}: options {by_place.get(place)}"
    # and every option's field has a place (a field, a group's field or a make_config switch)
    switches = {"estimation_enabled", "hold", "robot_file", "plant_robot_file"}
    assert set(by_place) - set(places) <= switches, set(by_place) - set(places) - switches
    # every config-file key the loader takes is an option (the defaults file has no other key)
    for table, values in tomllib.loads(S.defaults_toml()).items():
        for key in values:
            assert S.option(f"{table}.{key}")


def test_the_dataclasses_take_their_defaults_from_the_schema():
    for f in fields(EstimationOptions):
        assert f.default == S.default(f"estimation.{f.name}"), f.name
    cfg = SwingupConfig(model="pendubot", method="boxqp", weights=make_config("pendubot", "boxqp").weights, u_max=5.0)
    from ddp_runtime import run_options as RO
    for o in S.OPTIONS:
        place = RO.FIELD_PATHS.get(o.field)
        own = o.field in {f.name for f in fields(SwingupConfig)}
        if (place or own) and o.default not in (S.TASK,) and o.table != "model":
            v = getattr(getattr(cfg, place[0]), place[1]) if place else getattr(cfg, o.field)
            d = o.default
            if o.enum and d is not None:
                d = o.enum_class()(d)
                v = o.enum_class()(v)
            if o.kind is S.Kind.LATENCY:
                from ddp_runtime.latency import Latency
                d = Latency.parse(d)
            assert v == d, (o.name, v, d)
    from ddp_runtime.mpc import MPCOptions
    assert S.default("rescue_iterations") == MPCOptions.rescue_iterations
    assert S.default("rescue_scales") == MPCOptions.rescue_scales
    from ddp_runtime.realaigym.ddp_controller import DDPFactory
    for f in fields(DDPFactory):
        if f.name != "robot":
            assert f.default == S.entry_default(f.name), f.name


def test_enum_choices_are_their_enums_values():
    for o in S.OPTIONS:
        if o.kind is S.Kind.ENUM:
            assert set(o.choices) == {e.value for e in o.enum_class()}, o.name


def test_shipped_and_tested_config_files_load_as_before(tmp_path):
    """Every example, tested config text and preset: the configuration frozen before the schema."""
    frozen = json.loads(config_snapshots.SNAPSHOT_FILE.read_text())
    now = json.loads(json.dumps(config_snapshots.snapshot(tmp_path), sort_keys=True))
    assert set(now) == set(frozen)
    for key in frozen:
        # fields renamed after the snapshot (RENAMED_FIELDS) compare under their new name
        if isinstance(frozen[key], dict):
            frozen[key] = {RENAMED_FIELDS.get(f, f): v for f, v in frozen[key].items()}
        # fields added after the snapshot must sit at their defaults (ADDED_FIELDS) in every frozen
        # configuration: they change nothing
        assert _without_added(now[key], frozen[key], key) == frozen[key], key


def _without_added(now, frozen, key):
    """``now`` without the fields added after the snapshot (ADDED_FIELDS; checked at their defaults),
    at every level of nested dataclasses (e.g. the [estimation] options' identify_damping)."""
    if not (isinstance(now, dict) and isinstance(frozen, dict)):
        return now
    added = {f: v for f, v in now.items() if f not in frozen}
    assert all(f in ADDED_FIELDS and v == ADDED_FIELDS[f] for f, v in added.items()), (key, added)
    return {f: _without_added(v, frozen[f], key) for f, v in now.items() if f not in added}


#: SwingupConfig fields renamed after the configurations were frozen: old -> new (issue 20: one name per knob)
RENAMED_FIELDS = {"delay_compensation_steps": "compensate_delay"}

#: SwingupConfig (and DDPFactory: qd_max) fields added after the configurations were frozen
ADDED_FIELDS = {"model_estimation": None, "constraints_on": None, "qd_max": None, "unconstrained_start": False,
                "restart_seeds": 6, "constraint_margin": 0.0, "margin": 0.0,
                "ilqr_replans": False, "second_order": True, "time_budget": None,
                "warm_start_choice": True, "filter_plan": True,
                "restart_multistart": True, "planner": "sync",
                # a restart's other starts deferred, one per replan (issue 20), off by default
                "restart_candidates": 0, "restart_candidates_beside": False,
                "restart_candidate_rank": "cost", "ilqr_candidates": False,
                # a plan library for the restarts (plan_library.py), off by default
                "plan_library": None,
                # the energy pump (issue 22, item 1): on, acting only where a plan falls short of the
                # goal's energy (the reproduce results are bit-identical with it, docs/global_swingup.md)
                "energy_pump": True,
                # the entry's online identification (issue 22, item 3), off unless identify_params
                "identify_params": None, "identify_filter": False, "identify_meas_std": 1e-3,
                "identify_process_std": 0.05, "identify_rel_std": 0.5, "identify_abs_std": 0.1, "identify_bound": 0.0,
                "identify_update_every": 5, "identify_min_calls": 50,
                # EstimationOptions: the damping identified with the rigid body held (issue 22, item 2)
                "identify_damping": False,
                # the entry's identification gated on its innovations (issue 22, item 3), off by default
                "identify_gate": 0.0, "identify_gate_window": 250,
                # the gated stretch's end restoring the estimate from before it (issue 22, item 3), off by default
                "identify_gate_restore": False,
                # the entry's friction options (issue 22, item 4), off unless set
                "friction_model": False, "friction_model_slope": 20.0, "friction_ff": 0.0,
                "friction_ff_slope": 100.0,
                # the plans' stage weight after a restart (issue 22, item 1: the v3 recoveries), off by default
                "restart_P": None}


@pytest.mark.parametrize("table, old, new", [("run", "knot_dt", "dt"), ("run", "replan_knots", "replan_every")])
def test_old_names_are_refused_with_the_new_one(tmp_path, table, old, new):
    f = tmp_path / "c.toml"
    f.write_text(f"[{table}]\n{old} = 2\n")
    with pytest.raises(ConfigError) as e:
        load_config(f)
    msg = str(e.value)
    assert msg == f"{f}: [{table}] {old} is the old name of {new}: write {new} instead"
    with pytest.raises(ConfigError, match=f"{old} is the old name of {new}: write {new} instead"):
        make_config("pendubot", "boxqp", **{old: 2})


def test_old_flags_are_refused_with_the_new_one(capsys):
    from ddp_runtime.cli import build_parser
    for old, new in S.RENAMED_FLAGS.items():
        with pytest.raises(SystemExit) as e:
            build_parser().parse_args(["swingup", "--out", "x", old, "1"])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"{old} is the old name of {new}: write {new} instead" in err
    args = build_parser().parse_args(["swingup", "--out", "x", "--first-iterations", "7", "--vel-filter-tau", "0.01",
                                      "--observer-gain", "0.2", "--plan-interpolation", "linear", "--ilqr",
                                      "--no-estimation", "--no-hold", "--time-budget", "0.01"])
    from ddp_runtime.runflags import overrides
    o = overrides(args)
    assert (o["first_iterations"], o["vel_filter_tau"], o["observer_gain"], o["plan_interpolation"]) == \
        (7, 0.01, 0.2, "linear")
    assert o["second_order"] is False and o["estimation_enabled"] is False and o["hold"] is False
    assert o["time_budget_s"] == 0.01 and o["step_iterations"] is None and o["terminal_slide"] is None


@pytest.mark.parametrize("text, needle", [
    ("[run]\nhorizon = 0\n", "[run] horizon must be an integer >= 1 (knots), got 0"),
    ("[run]\nhorizon = 2.5\n", "[run] horizon must be an integer >= 1 (knots), got 2.5"),
    ("[run]\ndt = -0.01\n", "[run] dt must be a positive number of seconds, got -0.01"),
    ("[run]\nobserver_gain = 2.0\n", "[run] observer_gain must be a finite number >= 0 and <= 1, got 2.0"),
    ("[run]\nbetween = \"never\"\n", "[run] unknown between 'never'; choose from policy, hold"),
    ("[run]\nlatency = \"soon\"\n", "[run] latency must be 'measured' or a number of seconds >= 0, got 'soon'"),
    ("[run]\nrescue_scales = [0.5, -1.0]\n", "[run] rescue_scales must be a number or a list (each > 0)"),
    ("[plant]\nsubsteps = true\n", "[plant] substeps must be an integer >= 1 (substeps), got True"),
    ("[estimation]\nwindow = 0\n", "[estimation] window must be an integer >= 1 (knots), got 0"),
    ("[estimation]\nq_std = -1e-3\n", "[estimation] q_std must be a finite number >= 0 (rad), got -0.001"),
    ("[constraints]\ntol = 0\n", "[constraints] tol must be a positive number (the states' units), got 0"),
    ("[pendubot]\nu_max = \"five\"\n", "[pendubot] u_max must be a number or one per control (N m or N)"),
    ("[run]\nsmoothing = 3\n", "unknown key(s) ['smoothing'] in [run]"),
])
def test_a_bad_value_is_one_line_naming_the_file_and_key(tmp_path, text, needle):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: ") and needle in msg and "\n" not in msg, msg


def test_flags_help_states_unit_default_and_config_key():
    from ddp_runtime.cli import build_parser
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    text = " ".join(sub.choices["swingup"].format_help().split())
    for needle in ("(knots; default: the model's task; config [run] horizon)",
                   "(iterations; default 200; config [run] first_iterations)",
                   "(s; default none; config [run] time_budget)", "(rad; default none; config [run] rewrap)"):
        assert needle in text, needle


def test_config_reference_command(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ddp_runtime", "config-reference", "--check"], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_commands_help_formats():
    """--help of every command formats (argparse expands % in help strings: the schema's help
    texts are escaped by flag_help)."""
    import contextlib
    import io
    from ddp_runtime.cli import main
    for argv in (["swingup", "--help"], ["robustness", "--help"], ["realaigym", "performance", "--help"]):
        out = io.StringIO()
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0, argv
        assert "--" in out.getvalue()
    assert "5 % of the box" in S.flag_help(S.option("restart_seeds")).replace("%%", "%")
