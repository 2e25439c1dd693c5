"""Model variants, picked from the manifest's fields, not from their names (issue 23, item 3).

A generated model may be a variant of another (its base): the same states and controls, other
dynamics or another cost. Its specification says so (codegen.spec.Variant) and the manifest
records it, e.g. for ``pendubot_friction_implicit``::

    "variant": {"of": "pendubot", "features": {"friction": "implicit"}}

The runtime asks for a variant by its base and features::

    variant("pendubot", friction="implicit")      # -> "pendubot_friction_implicit"
    variant("pendubot", cost="periodic")          # -> "pendubot_periodic"
    variant("pendubot_periodic", cost=None)       # -> "pendubot": None removes a feature
    base_of("acrobot_friction")                   # -> "acrobot"
    features_of("acrobot_friction")               # -> {"friction": "explicit"}

A model given as the base counts with its own features (its base's variant with those and the
ones asked: ``variant("pendubot_friction", friction="implicit")`` is the implicit one). A variant
matches when its features are exactly those asked. No match (or two) is a VariantError, one line
naming the base, the features asked and the variants that exist. The manifest is read through
ddp_runtime.functions (no codegen import) and kept while its file is unchanged.
"""
from __future__ import annotations

from pathlib import Path

from .artifacts import HINT, MODEL_MANIFEST, generated_dir as _resolve
from .functions import available_models


class VariantError(ValueError):
    """No generated model (or more than one) is the variant asked for."""


_CACHE: dict[str, tuple] = {}


def _models(directory) -> dict:
    """{model name: its manifest description} of the generated directory, re-read when the
    manifest file changes (its mtime or size)."""
    path = _resolve(directory) / MODEL_MANIFEST
    try:
        st = path.stat()
        stamp = (st.st_mtime_ns, st.st_size)
    except FileNotFoundError:
        stamp = None
    hit = _CACHE.get(str(path))
    if hit is not None and stamp is not None and hit[0] == stamp:
        return hit[1]
    models = available_models(directory)  # GeneratedLibraryError for a missing or corrupt manifest
    _CACHE[str(path)] = (stamp, models)
    return models


def _record(info: dict) -> tuple[str, dict] | None:
    v = info.get("variant")
    return None if v is None else (v["of"], dict(v["features"]))


def _show(features: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in sorted(features.items())) or "no features"


def _root(name: str, models: dict) -> tuple[str, dict]:
    """(base, features) of a model name: a variant's record, (name, {}) for a model that is no
    variant or a base that only its variants name; VariantError for an unknown name."""
    if not isinstance(name, str):
        raise VariantError(f"a model is named by a string, got {name!r}")
    info = models.get(name)
    if info is not None:
        rec = _record(info)
        return rec if rec is not None else (name, {})
    if any((_record(m) or ("",))[0] == name for m in models.values()):
        return name, {}
    raise VariantError(f"unknown model {name!r} (generated models: {', '.join(sorted(models))})")


def variants_of(base: str, generated_dir: Path | None = None) -> dict:
    """{variant name: its features} of the model ``base`` (its base's, if ``base`` is a variant)."""
    models = _models(generated_dir)
    root = _root(base, models)[0]
    return {n: rec[1] for n, m in sorted(models.items()) if (rec := _record(m)) is not None and rec[0] == root}


def base_of(name: str, generated_dir: Path | None = None) -> str:
    """The model ``name`` is a variant of (``name`` itself when it is no variant)."""
    return _root(name, _models(generated_dir))[0]


def features_of(name: str, generated_dir: Path | None = None) -> dict:
    """The features of the variant ``name`` ({} for a model that is no variant)."""
    return _root(name, _models(generated_dir))[1]


def variant(model: str, /, generated_dir: Path | None = None, **features) -> str:
    """The generated model that is the variant of ``model``'s base with ``model``'s features and
    ``features`` (a value None removes that feature; an Enum counts by its value; no features left:
    the base itself). VariantError (one line: the base, the features asked, the variants there
    are) when no model, or more than one, is that variant."""
    models = _models(generated_dir)
    root, want = _root(model, models)
    for k, v in features.items():
        v = getattr(v, "value", v)
        if v is None:
            want.pop(k, None)
        elif isinstance(v, str):
            want[k] = v
        else:
            raise VariantError(f"variant feature {k!r} takes a string (or None), got {v!r}")
    if not want:
        if root in models:
            return root
        raise VariantError(f"the base model {root!r} is not generated (only its variants are); run `make codegen` "
                           f"(or `python -m codegen --model ...`)")
    found = [n for n, m in sorted(models.items()) if _record(m) == (root, want)]
    if len(found) == 1:
        return found[0]
    if found:
        raise VariantError(f"models {', '.join(found)} are all the variant of {root!r} with {_show(want)}: the "
                           f"generated directory is ambiguous; rebuild it (`make codegen`)")
    if not any("variant" in m for m in models.values()):  # built before the manifest had variant fields
        raise VariantError(f"the generated directory's manifest records no variants (built by an older codegen), so "
                           f"the variant of {root!r} with {_show(want)} cannot be found; {HINT}")
    have = variants_of(root, generated_dir)
    listed = "; ".join(f"{n} ({_show(f)})" for n, f in have.items()) or "none"
    raise VariantError(f"no generated variant of {root!r} with {_show(want)} (its variants: {listed}); declare it "
                       f"in the model's specification (codegen.spec.Variant, docs/models.md) and generate it")
