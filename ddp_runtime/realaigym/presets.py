"""Presets of the DDP entry: named configurations per robot in a TOML file (presets.toml beside
this module, or a user's file), loaded into a validated DDPFactory.

    load_preset("tuned", "pendubot")              -> DDPFactory
    load_preset("mine", "acrobot", path=FILE)     -> from FILE

A table [NAME.ROBOT] sets DDPFactory fields (ddp_controller.py): the options schema's keys marked
preset (ddp_runtime/options_schema.py, docs/configuration.md), checked by its validator; unknown
names, keys, wrong types and out-of-range values raise PresetError (a ConfigError) with a one-line
message naming the file, the preset and the key. The
preset describes the controller only: nothing in it refers to a test or its level.
"""
from __future__ import annotations

import tomllib
from dataclasses import fields, replace
from pathlib import Path

from ..options_schema import RENAMED, ConfigError, coerce, preset_options, renamed_error
from .ddp_controller import DDPFactory, validate_factory

PRESETS_FILE = Path(__file__).with_name("presets.toml")
ROBOTS = ("pendubot", "acrobot")


class PresetError(ConfigError):
    pass


#: the keys of a preset: the schema's options marked preset (ddp_runtime.options_schema), whose
#: types and ranges ``coerce`` checks (the swing-up's config files are checked by the same)
_OPTIONS = preset_options()
assert set(_OPTIONS) == {f.name for f in fields(DDPFactory)} - {"robot"}, "presets: the schema's preset keys differ"
#: the benchmark's robots: four states, one control
_SIZES = {"nx": 4, "nu": 1}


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
    where = f"{src}: preset {name}.{robot}"
    kw = {}
    for key, value in table[robot].items():
        if key in RENAMED:
            raise PresetError(f"{where}: " + renamed_error(key))
        if key not in _OPTIONS:
            raise PresetError(f"{where}: unknown key {key!r}; known: {', '.join(sorted(_OPTIONS))}")
        try:
            kw[key] = coerce(_OPTIONS[key], value, f"{where}: ", sizes=_SIZES)
        except ConfigError as exc:
            raise PresetError(str(exc)) from None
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
