"""Presets of the DDP entry: named configurations per robot in a TOML file (presets.toml beside
this module, or a user's file), loaded into a validated DDPFactory.

    load_preset("tuned", "pendubot")              -> DDPFactory
    load_preset("mine", "acrobot", path=FILE)     -> from FILE

A table [NAME.ROBOT] sets DDPFactory fields (ddp_controller.py); unknown names, keys, wrong
types and out-of-range values raise PresetError (a ValueError) with a one-line message. The
preset describes the controller only: nothing in it refers to a test or its level.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from pathlib import Path

from .ddp_controller import DDPFactory, validate_factory

PRESETS_FILE = Path(__file__).with_name("presets.toml")
ROBOTS = ("pendubot", "acrobot")


class PresetError(ValueError):
    pass


# key -> kind: "vec4" / "vec1" (nonnegative finite numbers), "int", "float", "bool", "str", "latency"
_KINDS = {"u_max": "float", "horizon": "int", "between": "str", "vel_filter_tau": "float", "filter_plan": "bool",
          "observer_gain": "float", "observer_q_gain": "float", "P": "vec4", "R": "vec1", "P_N": "vec4",
          "hold_mode": "bool", "first_iterations": "int", "step_iterations": "int", "cold_gap": "float",
          "wrap_on_start": "bool", "dt": "float", "ff_interp": "bool", "hold_P": "vec4", "hold_enter": "vec4",
          "hold_exit": "vec4", "cold_multistart": "bool", "rewrap": "float", "periodic_cost": "bool", "replan_every": "int", "delay_max_steps": "int",
          "latency": "latency", "qd_max": "float"}
assert set(_KINDS) == {f.name for f in fields(DDPFactory)} - {"robot"}, "presets: _KINDS out of date"


def _convert(where: str, key: str, value):
    kind = _KINDS[key]
    if kind in ("vec4", "vec1"):
        n = 4 if kind == "vec4" else 1
        if not isinstance(value, list) or len(value) != n or \
                not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise PresetError(f"{where}: {key} must be a list of {n} numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if kind == "int":
        if not isinstance(value, int) or isinstance(value, bool):
            raise PresetError(f"{where}: {key} must be an integer, got {value!r}")
        return value
    if kind == "float":
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise PresetError(f"{where}: {key} must be a finite number, got {value!r}")
        return float(value)
    if kind == "latency":  # "measured" or seconds >= 0
        from ..latency import Latency
        if isinstance(value, bool):
            raise PresetError(f"{where}: latency must be 'measured' or a number of seconds >= 0, got {value!r}")
        try:
            return Latency.parse(value)
        except ValueError as exc:
            raise PresetError(f"{where}: {exc}") from None
    if kind == "bool":
        if not isinstance(value, bool):
            raise PresetError(f"{where}: {key} must be true or false, got {value!r}")
        return value
    if not isinstance(value, str):
        raise PresetError(f"{where}: {key} must be a string, got {value!r}")
    return value


def read_presets(path: Path | str | None = None) -> dict:
    path = Path(path) if path is not None else PRESETS_FILE
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise PresetError(f"cannot read presets file {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise PresetError(f"presets file {path} is not valid TOML: {exc}") from None


def preset_names(path: Path | str | None = None) -> tuple[str, ...]:
    return tuple(read_presets(path))


def load_preset(name: str, robot: str, path: Path | str | None = None) -> DDPFactory:
    """The DDPFactory of preset ``name`` for ``robot`` (validated)."""
    data = read_presets(path)
    src = path if path is not None else PRESETS_FILE.name
    if name not in data:
        raise PresetError(f"unknown preset {name!r} in {src}; choose from {', '.join(data) or '(none)'}")
    table = data[name]
    if not isinstance(table, dict) or any(not isinstance(v, dict) for v in table.values()):
        raise PresetError(f"preset {name!r} in {src} must hold one table per robot ([{name}.pendubot], ...)")
    bad_robots = [r for r in table if r not in ROBOTS]
    if bad_robots:
        raise PresetError(f"preset {name!r}: unknown robot table(s) {', '.join(bad_robots)}; choose from "
                          f"{', '.join(ROBOTS)}")
    if robot not in table:
        raise PresetError(f"preset {name!r} has no table for robot {robot!r}")
    where = f"preset {name}.{robot}"
    kw = {}
    from ..factory import RENAMED, renamed_error
    for key, value in table[robot].items():
        if key in RENAMED:
            raise PresetError(f"{where}: " + renamed_error(key))
        if key not in _KINDS:
            raise PresetError(f"{where}: unknown key {key!r}; known: {', '.join(sorted(_KINDS))}")
        kw[key] = _convert(where, key, value)
    try:
        f = DDPFactory(robot=robot, **kw)
        validate_factory(f)
    except ValueError as exc:
        raise PresetError(f"{where}: {exc}") from None
    return f


def with_overrides(f: DDPFactory, **kw) -> DDPFactory:
    """f with the given fields replaced (None values ignored), validated."""
    g = replace(f, **{k: v for k, v in kw.items() if v is not None})
    validate_factory(g)
    return g
