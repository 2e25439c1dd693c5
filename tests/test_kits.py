"""Model kits (issue 23, item 3): what a family of models brings is its kit's (ddp_runtime.kits);
the experiments and the factory hold no arm branch (a source test), the built-in families are
registered (the arm, the cart models), a user's family registers one and the experiments use it,
and the dependencies go experiments / factory -> kits -> arm only."""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ddp_runtime import kits
from ddp_runtime.arm.kit import ARM_KIT, ARM_MODELS
from ddp_runtime.arm.params import PhysicalParams

ROOT = Path(__file__).resolve().parent.parent
#: the modules that must not know the arm
KIT_USERS = ("ddp_runtime/experiments.py", "ddp_runtime/factory.py")
#: names of the arm's that mark an arm branch
ARM_NAMES = {"is_arm", "ARM_MODELS", "ARM_KIT", "ArmKit", "PhysicalParams", "Robot", "arm_model_name",
             "friction_model_name", "robot_of_model", "OnlineEstimator", "height_rule"}
#: the arm's model names, as string literals
ARM_LITERALS = ("pendubot", "acrobot", "arm_full", "arm_linear")


def arm_mentions(source: str) -> list[str]:
    """The arm's names used as identifiers (names, attributes, imports) and its model names in
    string literals other than docstrings, in ``source`` (comments are not read)."""
    tree = ast.parse(source)
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                docstrings.add(id(body[0].value))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in ARM_NAMES:
            out.append(f"line {node.lineno}: name {node.id}")
        elif isinstance(node, ast.Attribute) and node.attr in ARM_NAMES:
            out.append(f"line {node.lineno}: attribute .{node.attr}")
        elif isinstance(node, ast.alias) and (node.asname or node.name).split(".")[-1] in ARM_NAMES:
            out.append(f"line {node.lineno}: import {node.name}")
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
              and any(w in node.value for w in ARM_LITERALS)):
            out.append(f"line {node.lineno}: literal {node.value[:40]!r}")
    return out


@pytest.mark.parametrize("path", KIT_USERS)
def test_the_experiments_and_the_factory_hold_no_arm_branch(path):
    found = arm_mentions((ROOT / path).read_text())
    assert not found, f"{path} knows the arm: " + "; ".join(found)


@pytest.mark.parametrize("snippet", ["if config.is_arm:\n    pass\n", "x = ARM_MODELS\n",
                                     "from .arm.params import PhysicalParams\n", "ok = name == 'acrobot'\n",
                                     "def f(m):\n    return m in ('pendubot',)\n"])
def test_the_source_check_finds_an_arm_branch(snippet):
    assert arm_mentions('"""doc: pendubot."""\n' + snippet)
    assert not arm_mentions('"""doc: the pendubot, PhysicalParams."""\n# is_arm, acrobot\nx = 1\n')


def test_kits_depend_on_the_arm_and_not_back():
    from tests.test_architecture import graph
    g = graph()
    assert "ddp_runtime.arm.kit" in g["ddp_runtime.kits"]
    for m, targets in g.items():
        if m.startswith("ddp_runtime.arm"):
            above = sorted(t for t in targets if t in ("ddp_runtime.kits", "ddp_runtime.experiments",
                                                        "ddp_runtime.factory"))
            assert not above, f"{m} imports {above}"


def test_the_built_in_families_are_registered():
    for name in ARM_MODELS:
        assert kits.kit_for(name) is ARM_KIT
    assert kits.kit_for("cartpole") is kits.CART_KIT and kits.kit_for("cart_double_pendulum") is kits.CART_KIT
    # models no family registered (the arm's variants and test models too): the generic kit, as before
    for name in ("planar_quadrotor", "pendubot_periodic", "arm_full", "no_such_model"):
        assert kits.kit_for(name) is kits.GENERIC_KIT
    assert kits.kit_for({"name": "acrobot"}) is ARM_KIT
    for kit in (ARM_KIT, kits.CART_KIT, kits.GENERIC_KIT):
        assert isinstance(kit, kits.ModelKit)
    assert ARM_KIT.default_params("pendubot") == PhysicalParams()
    assert kits.CART_KIT.default_params("cartpole") is None  # the manifest's Params


def test_a_kit_is_found_from_the_model_and_its_manifest():
    from ddp_runtime.model import load_model
    m = load_model("cartpole")
    assert kits.kit_for(m) is kits.CART_KIT and kits.kit_for(m.info) is kits.CART_KIT


def test_register_refuses_a_non_kit_and_a_taken_model():
    with pytest.raises(ValueError, match="ModelKit hooks"):
        kits.register(object())
    with pytest.raises(ValueError, match="already has the 'arm' kit"):
        kits.register(kits.GenericKit(family="other", models=("pendubot",)))
    assert kits.kit_for("pendubot") is ARM_KIT


def test_the_family_messages_name_the_arm():
    from ddp_runtime.experiments import ConfigError, make_config
    with pytest.raises(ConfigError, match=r"the MuJoCo plant is the arm's \(pendubot, acrobot\), not 'cartpole'"):
        make_config("cartpole", "boxqp", plant_sim="mujoco")
    with pytest.raises(ConfigError, match=r"robot files describe the arm \(pendubot, acrobot\), not 'cartpole'"):
        make_config("cartpole", "boxqp", robot_file="paper_arm")
    with pytest.raises(ConfigError, match="defined for the pendubot and the acrobot"):
        make_config("arm_full", "boxqp")


def test_the_arm_kit_chooses_the_same_variants():
    from ddp_runtime.arm.estimation import EstimationOptions
    from ddp_runtime.experiments import make_config
    c = make_config("pendubot", "boxqp")
    assert ARM_KIT.controller_model(c) == ("pendubot", c.controller_params)
    c = make_config("acrobot", "boxqp", controller_params=PhysicalParams(cf1=0.05), friction_step="implicit")
    assert ARM_KIT.controller_model(c)[0] == "acrobot_friction_implicit"
    c = make_config("acrobot", "boxqp", estimation=EstimationOptions(friction=True, friction_slope=40.0))
    name, p = ARM_KIT.controller_model(c)
    assert name == "acrobot_friction" and p.kf == 40.0
    assert ARM_KIT.rigid_params(PhysicalParams(cf1=0.1, cf2=0.2, b1=0.1)) == PhysicalParams(b1=0.1)


@dataclass(frozen=True)
class _TaggedKit(kits.GenericKit):
    """A user's family: its own parameters and success rule."""

    def configure(self, name, cfg, **kw):
        out = super().configure(name, cfg, **kw)
        return {**out, "duration": 0.05}

    def extra_summary(self, config, run, plant_params, error):
        return {"family": {"max_abs_x0": float(np.abs(run.X[:, 0]).max()), "error": error}}


def test_a_users_family_registers_a_kit_the_experiments_use(monkeypatch):
    from ddp_runtime.experiments import make_config, run_swingup
    kit = _TaggedKit(family="quad", models=("planar_quadrotor",))
    monkeypatch.setattr(kits, "_REGISTRY", dict(kits._REGISTRY))
    kits.register(kit)
    c = make_config("planar_quadrotor", "boxqp")
    assert c.kit is kit and c.duration == 0.05
    s = run_swingup(c).summary
    assert s.family["error"] is None and s.family["max_abs_x0"] >= 0.0
    assert s.height_rule is None
