"""Model kits (issue 23, item 3): what a family of models brings to the experiments.

A generated model is enough to plan for: its manifest gives the states, controls, parameters
(their defaults), task and kinematics, and the experiments need nothing else. A family of models
may bring more: its own parameter type and defaults, the choice among its generated variants
(the arm's friction and implicit-friction models), its own plant (the arm's fully actuated model
or MuJoCo), its own estimator, extra success rules and drawings. ``ModelKit`` names these hooks,
``GenericKit`` is the kit of a model that brings nothing (what the manifest says), and
``kit_for(model)`` returns the kit registered for a model, or the generic kit.

Registering a family of one's own (docs/design.md, "Model kits")::

    from ddp_runtime.kits import GenericKit, register

    @dataclass(frozen=True)
    class CraneKit(GenericKit):
        def extra_summary(self, config, run, plant_params, error):
            return {...}

    register(CraneKit(family="crane", models=("crane", "crane_rope")))

The dependencies go one way: experiments / factory -> kits -> the families' kits (arm.kit);
a family's kit imports neither this module's users nor, for the built-in ones, this module (the
arm's kit satisfies the ModelKit protocol structurally and is registered below).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .arm.kit import ARM_KIT
from .options_schema import ConfigError, PlantSim
from .plant import PlantConfig, SimulatedPlant


@runtime_checkable
class ModelKit(Protocol):
    """What a family of models brings (every hook has the generic kit's meaning by default:
    GenericKit). ``config`` is an experiments.SwingupConfig (read by attribute)."""

    family: str  # the family's name (e.g. "arm", "cart")
    models: tuple  # the generated models' names the kit serves
    brings: tuple  # what it brings that others lack, named in messages ("robot files", "MuJoCo")

    def experiment_error(self, name: str) -> str | None:
        """Why the family's model ``name`` has no closed-loop experiment (None: no objection)."""

    def default_params(self, name: str):
        """The controller's and the plant's parameters by default (None: the manifest's Params)."""

    def controller_tables(self, robot_file) -> dict:
        """The config-file tables {table: {key: value}} a robot file asks of the controller (the
        arm's [controller] tables; applied under the user's config and flags); {} if none."""

    def configure(self, name: str, cfg: dict, *, realistic: bool, estimation_enabled: bool | None,
                  robot_file=None, plant_robot_file=None) -> dict:
        """SwingupConfig fields the family sets from the loaded config (make_config; below the
        keyword overrides): e.g. u_max, estimation, controller_params, plant_params."""

    def check_config(self, config) -> None:
        """ConfigError (one line) for what a configuration asks of the family and it lacks."""

    def controller_model(self, config, generated_dir=None) -> tuple[str, object]:
        """The generated model the controller plans with (the variant, from the manifest of
        ``generated_dir``; None: the default directory) and its parameters."""

    def rigid_params(self, params):
        """The parameters the warm-start rescue's LQR gain linearises with (factory.rescue_gain)."""

    def plant(self, config, params, generated_dir=None):
        """The simulated robot of ``config`` with the parameters ``params``."""

    def estimator(self, config, model, params):
        """The family's own online estimator (None: none); ``model``: the controller's Model."""

    def estimation_summary(self, config, estimator) -> dict:
        """What the family's estimator did in a run (summary.json "estimation")."""

    def extra_summary(self, config, run, plant_params, error: str | None) -> dict:
        """RunSummary fields the family adds (e.g. the arm's height_rule); ``error``: the run's."""

    def draw(self, result, out: Path, title: str) -> None:
        """The family's drawings of a run (frames.png and an animation) in ``out``."""


@dataclass(frozen=True)
class GenericKit:
    """The kit of a model that brings nothing beyond its manifest: its Params, the model itself as
    controller model and plant, no estimator of its own (any model's ModelEstimator is the
    factory's, config.model_estimation), the task's success rule only, and the linkage drawing
    when the model has kinematics. Subclass it (frozen) for a family of one's own."""

    family: str = "generic"
    models: tuple = ()
    brings: tuple = ()

    def experiment_error(self, name: str) -> str | None:
        return None

    def default_params(self, name: str):
        return None

    def controller_tables(self, robot_file) -> dict:
        return {}  # no robot files (configure refuses one)

    def configure(self, name: str, cfg: dict, *, realistic: bool, estimation_enabled: bool | None,
                  robot_file=None, plant_robot_file=None) -> dict:
        if robot_file is not None or plant_robot_file is not None:
            raise ConfigError(f"robot files describe the {_families_with('robot files')}, not {name!r}")
        return {}

    def check_config(self, config) -> None:
        if config.plant.sim is PlantSim.MUJOCO or config.plant.mjcf is not None:
            raise ConfigError(f"the MuJoCo plant is the {_families_with('MuJoCo', possessive=True)}, not {config.model!r}")

    def controller_model(self, config, generated_dir=None) -> tuple[str, object]:
        return config.model, config.controller_params

    def rigid_params(self, params):
        return params

    def plant(self, config, params, generated_dir=None):
        pc = PlantConfig(kind=config.plant_kind, substeps=config.plant.substeps, params=params)
        return SimulatedPlant(config.model, pc, None, generated_dir)

    def estimator(self, config, model, params):
        return None

    def estimation_summary(self, config, estimator) -> dict:
        return {"enabled": False}

    def extra_summary(self, config, run, plant_params, error: str | None) -> dict:
        return {}

    def draw(self, result, out: Path, title: str) -> None:
        model = result.model
        if model is None or not model.info.get("has_kinematics"):
            return
        from . import plots  # plotting stays out of the solver's import graph
        P = np.array([model.points(x) for x in result.run.X])
        plots.plot_linkage_frames(result.run.t, P, out / "frames.png", title=title)
        plots.save_linkage_gif(result.run.t, P, out / "animation.gif", title=title)


#: the kit of any model no family registered
GENERIC_KIT = GenericKit()
#: the cart models' kit: nothing of their own beyond the manifest (defaults = its Params; drawing =
#: the generic linkage frames and animation.gif; the task's success rule); registered so that the
#: experiments treat them as a family like any other, and a place for what they may bring later
CART_KIT = GenericKit(family="cart", models=("cartpole", "cart_double_pendulum"))

_REGISTRY: dict[str, object] = {}


def register(kit) -> None:
    """Register ``kit`` (a ModelKit) for each of its ``models``; ValueError (one line) for an object
    that is not a ModelKit or a model another family's kit already serves."""
    if not isinstance(kit, ModelKit):
        raise ValueError(f"a model kit needs the ModelKit hooks (ddp_runtime.kits), got {type(kit).__name__}")
    for name in kit.models:
        other = _REGISTRY.get(name)
        if other is not None and other is not kit:
            raise ValueError(f"model {name!r} already has the {other.family!r} kit")
    for name in kit.models:
        _REGISTRY[name] = kit


def kit_for(model) -> object:
    """The kit of ``model`` (a model's name, a Model, its manifest description {"name": ...} or an
    Enum of names): the one registered for its name, else GENERIC_KIT."""
    if isinstance(model, dict):
        name = model.get("name")
    elif hasattr(model, "info") and isinstance(getattr(model, "info"), dict):
        name = model.info.get("name")
    else:
        name = getattr(model, "value", model)
    return _REGISTRY.get(name, GENERIC_KIT)


def registered_models() -> tuple:
    """The names of the models a kit is registered for (sorted)."""
    return tuple(sorted(_REGISTRY))


def check_experiment(name: str) -> None:
    """ConfigError (one line) when a family refuses a closed-loop experiment of its model ``name``."""
    for kit in dict.fromkeys(_REGISTRY.values()):
        msg = kit.experiment_error(name)
        if msg is not None:
            raise ConfigError(msg)


def _families_with(what: str, possessive: bool = False) -> str:
    """Text naming the registered families whose kit ``brings`` ``what``, with their models, for a
    message: "arm (pendubot, acrobot)", possessive "arm's (pendubot, acrobot)"."""
    owners = [k for k in dict.fromkeys(_REGISTRY.values()) if what in getattr(k, "brings", ())]
    s = "'s" if possessive else ""
    return " or ".join(f"{k.family}{s} ({', '.join(k.models)})" for k in owners) or f"family of a registered kit"


register(ARM_KIT)
register(CART_KIT)
