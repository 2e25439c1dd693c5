"""Model variants from the manifest's fields (issue 23, item 3): every shipped variant is found
from its base and features (ddp_runtime.variants), never from its name; a missing one is a
one-line error naming the base, the features asked and the variants there are; the arm's name
functions delegate to the lookup; a specification's Variant is validated; a user's model file
declares its variants the same way (built, found, renamed)."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from codegen.models import SHIPPED
from codegen.spec import SpecError, Variant, validate
from ddp_runtime.arm.params import FrictionStep, PhysicalParams, Robot, arm_model_name, friction_model_name, \
    robot_of_model
from ddp_runtime.artifacts import default_generated_dir
from ddp_runtime.functions import available_models
from ddp_runtime.model import load_model
from ddp_runtime.variants import VariantError, base_of, features_of, variant, variants_of

ROOT = Path(__file__).resolve().parent.parent

#: the shipped variants: name -> (base, features), as codegen/models/arm2r.py declares them
SHIPPED_VARIANTS = {
    "pendubot_friction": ("pendubot", {"friction": "explicit"}),
    "acrobot_friction": ("acrobot", {"friction": "explicit"}),
    "arm_full_friction": ("arm_full", {"friction": "explicit"}),
    "pendubot_friction_implicit": ("pendubot", {"friction": "implicit"}),
    "acrobot_friction_implicit": ("acrobot", {"friction": "implicit"}),
    "pendubot_periodic": ("pendubot", {"cost": "periodic"}),
    "acrobot_periodic": ("acrobot", {"cost": "periodic"}),
}


def test_the_manifest_records_every_shipped_variant_and_only_those():
    models = available_models()
    recorded = {n: (m["variant"]["of"], m["variant"]["features"]) for n, m in models.items() if m.get("variant")}
    assert recorded == SHIPPED_VARIANTS
    assert all(models[n]["variant"] is None for n in models if n not in SHIPPED_VARIANTS)
    # the specification and the manifest agree
    assert {n: (s.variant.of, dict(s.variant.features)) for n, s in SHIPPED.items() if s.variant} == SHIPPED_VARIANTS


@pytest.mark.parametrize("name", sorted(SHIPPED_VARIANTS))
def test_every_shipped_variant_is_found_from_its_base(name):
    base, features = SHIPPED_VARIANTS[name]
    assert variant(base, **features) == name
    assert base_of(name) == base and features_of(name) == features
    assert name in variants_of(base) and variants_of(name) == variants_of(base)
    # from the variant itself: its own features, a feature removed gives the base back
    assert variant(name) == name
    assert variant(name, **{k: None for k in features}) == base
    assert load_model(variant(base, **features), "rk4").info["variant"] == {"of": base, "features": features}


def test_lookup_merges_the_models_own_features_and_takes_enums():
    assert variant("pendubot") == "pendubot" and base_of("pendubot") == "pendubot" and features_of("cartpole") == {}
    assert variant("pendubot_friction", friction="implicit") == "pendubot_friction_implicit"
    assert variant("acrobot", friction=FrictionStep.IMPLICIT) == "acrobot_friction_implicit"
    assert variant("acrobot_periodic", cost=None) == "acrobot"
    assert variants_of("cartpole") == {}


@pytest.mark.parametrize("call, pieces", [
    (lambda: variant("arm_full", friction="implicit"),
     ["no generated variant of 'arm_full' with friction='implicit'", "arm_full_friction (friction='explicit')"]),
    (lambda: variant("pendubot_periodic", friction="explicit"),
     ["variant of 'pendubot' with cost='periodic', friction='explicit'", "pendubot_friction_implicit (friction="
      "'implicit')", "pendubot_periodic (cost='periodic')"]),
    (lambda: variant("cartpole", cost="periodic"), ["variant of 'cartpole' with cost='periodic'", "variants: none"]),
    (lambda: variant("no_such_model", friction="explicit"), ["unknown model 'no_such_model'", "pendubot"]),
    (lambda: base_of("no_such_model"), ["unknown model 'no_such_model'"]),
    (lambda: variant("pendubot", friction=1), ["feature 'friction' takes a string"]),
    (lambda: friction_model_name("arm_full", FrictionStep.IMPLICIT), ["'arm_full' with friction='implicit'"]),
])
def test_a_missing_variant_is_a_one_line_error_naming_base_features_and_variants(call, pieces):
    with pytest.raises(VariantError) as exc:
        call()
    msg = str(exc.value)
    assert "\n" not in msg and all(p in msg for p in pieces), msg


def test_a_manifest_without_variant_fields_asks_for_a_rebuild(tmp_path):
    manifest = json.loads((default_generated_dir() / "manifest.json").read_text())
    for entry in manifest["libraries"].values():
        del entry["model"]["variant"]
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(VariantError) as exc:
        variant("pendubot", generated_dir=tmp_path, friction="explicit")
    msg = str(exc.value)
    assert "\n" not in msg and "records no variants" in msg and "make codegen" in msg, msg
    assert variant("pendubot", generated_dir=tmp_path) == "pendubot"


def test_the_arms_name_functions_delegate_to_the_manifest():
    friction = PhysicalParams(cf1=0.1)
    assert arm_model_name("pendubot") == "pendubot" and arm_model_name("pendubot", PhysicalParams()) == "pendubot"
    assert arm_model_name("pendubot", friction) == "pendubot_friction"
    assert arm_model_name("acrobot", PhysicalParams(Ir=1e-4), FrictionStep.IMPLICIT) == "acrobot_friction_implicit"
    assert arm_model_name("arm_full", friction) == "arm_full_friction"
    assert friction_model_name("acrobot_friction_implicit") == "acrobot_friction"
    assert {robot_of_model(n) for n in ("pendubot", "pendubot_friction", "pendubot_friction_implicit",
                                        "pendubot_periodic")} == {Robot.PENDUBOT}
    assert robot_of_model("arm_full_friction") is Robot.FULL


def _spec(**kw):
    return replace(SHIPPED["pendubot"], name="pendubot_x", **kw)


@pytest.mark.parametrize("v, message", [
    (Variant("pendubot_x", {"cost": "periodic"}), "variant.of must name another model"),
    (Variant("pendubot-1", {"cost": "periodic"}), "variant.of must name another model"),
    (Variant("pendubot", {}), "variant.features must be a non-empty dict"),
    (Variant("pendubot", {"cost": 1}), "variant feature 'cost' must have a string value"),
    (Variant("pendubot", {"cost": "a b"}), "variant feature 'cost' must have a string value"),
    (Variant("pendubot", {"generated_dir": "x"}), "variant feature name 'generated_dir'"),
    (Variant("pendubot", (("cost", "a"), ("cost", "b"))), "variant features repeat a name"),
    ("pendubot", "variant must be a codegen.spec.Variant"),
])
def test_a_bad_variant_declaration_is_a_one_line_spec_error(v, message):
    with pytest.raises(SpecError) as exc:
        validate(_spec(variant=v))
    assert message in str(exc.value) and "\n" not in str(exc.value) and "'pendubot_x'" in str(exc.value)


def test_variant_features_are_stored_sorted_and_go_to_the_manifest():
    v = Variant("pendubot", {"friction": "explicit", "cost": "periodic"})
    assert v.features == (("cost", "periodic"), ("friction", "explicit"))
    assert v == Variant("pendubot", {"cost": "periodic", "friction": "explicit"})
    assert validate(_spec(variant=v)).manifest()["variant"] == {"of": "pendubot", "features": {
        "cost": "periodic", "friction": "explicit"}}


USER_MODEL = (ROOT / "examples" / "pendulum.py").read_text()
USER_VARIANT = """
from dataclasses import replace as _replace
from codegen.spec import CostForm, Variant

SPECS = (SPEC, _replace(SPEC, name={name!r}, cost_form=CostForm.PERIODIC, integrators=("rk4",),
                        variant=Variant("pendulum", {{"cost": "periodic"}}))){extra}
"""


def _codegen(*args):
    return subprocess.run([sys.executable, "-m", "codegen", *args, "--skip-sweep"], capture_output=True, text=True,
                          cwd=ROOT)


@pytest.mark.slow  # three builds of a user's model file (about 20 s)
def test_a_users_model_file_declares_its_variant_the_same_way(tmp_path):
    model_file, gen = tmp_path / "my_pendulum.py", tmp_path / "gen"
    model_file.write_text(USER_MODEL + USER_VARIANT.format(name="pendulum_chord", extra=""))
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen))
    assert proc.returncode == 0, proc.stderr
    assert variant("pendulum", generated_dir=gen, cost="periodic") == "pendulum_chord"
    assert base_of("pendulum_chord", gen) == "pendulum"
    m = load_model(variant("pendulum", generated_dir=gen, cost="periodic"), "rk4", generated_dir=gen)
    assert m.periodic is not None and list(m.periodic) == [True, False]
    # renamed in its file: the old name is dropped with its library, the new one is the variant
    model_file.write_text(USER_MODEL + USER_VARIANT.format(name="pendulum_cos", extra=""))
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen))
    assert proc.returncode == 0, proc.stderr
    libs = json.loads((gen / "manifest.json").read_text())["libraries"]
    assert set(libs) == {"pendulum_euler", "pendulum_rk4", "pendulum_cos_rk4"}
    assert not list(gen.glob("libddp_pendulum_chord_*"))
    assert variant("pendulum", generated_dir=gen, cost="periodic") == "pendulum_cos"
    # another file declaring the same variant is refused (one line) unless --force
    other = tmp_path / "other.py"
    other.write_text(USER_MODEL + USER_VARIANT.format(name="pendulum_twin", extra="[1:]"))
    proc = _codegen("--model", str(other), "--generated-dir", str(gen))
    err = proc.stderr.strip()
    assert proc.returncode == 1 and len(err.splitlines()) == 1, err
    assert "'pendulum_twin' is the variant of 'pendulum' with cost='periodic', which 'pendulum_cos'" in err


def test_clashing_or_nested_variants_in_one_build_are_refused_before_any_c(tmp_path):
    model_file, gen = tmp_path / "m.py", tmp_path / "gen"
    checks = [
        (", _replace(SPECS[1], name='pendulum_b')", "models 'pendulum_chord' and 'pendulum_b' are both the variant"),
        (", _replace(SPECS[1], name='pendulum_c', variant=Variant('pendulum_chord', {'x': 'y'}))",
         "variant.of 'pendulum_chord' is itself a variant (of 'pendulum')"),
    ]
    for extra, message in checks:
        model_file.write_text(USER_MODEL + USER_VARIANT.format(name="pendulum_chord", extra="") +
                              f"SPECS = (*SPECS{extra},)\n")
        proc = _codegen("--model", str(model_file), "--generated-dir", str(gen))
        err = proc.stderr.strip()
        assert proc.returncode == 1 and len(err.splitlines()) == 1 and message in err, err
        assert not gen.exists() or not list(gen.glob("*.c"))
    # a variant whose states differ from its base's
    model_file.write_text(USER_MODEL + USER_VARIANT.format(name="pendulum_chord", extra="") +
                          "from codegen.spec import State\n"
                          "SPECS = (SPECS[0], _replace(SPECS[1], states=(State('a', 'rad', angle=True), "
                          "State('ad', 'rad/s'))))\n")
    proc = _codegen("--model", str(model_file), "--generated-dir", str(gen))
    assert proc.returncode == 1 and "its states differ from those of 'pendulum'" in proc.stderr, proc.stderr
