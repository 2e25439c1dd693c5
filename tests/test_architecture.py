"""The architecture guarded (issue 23, item 8): the import graph of the two packages, read from
the source (every import statement, also those inside functions), has no cycle; the runtime
imports no codegen module; the solver core imports no experiment, CLI, benchmark, plotting or
model-family module; every module path named in the code and the docs exists."""
from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ddp_runtime", "codegen")
#: the solver core: what a user's own loop needs (model, problem, solve); it sits below the MPC
SOLVER_CORE = ("ddp_runtime.artifacts", "ddp_runtime.functions", "ddp_runtime.types", "ddp_runtime.model",
               "ddp_runtime.problem", "ddp_runtime.forward", "ddp_runtime.backward", "ddp_runtime.boxqp",
               "ddp_runtime.compiled", "ddp_runtime.compiled_solve", "ddp_runtime.solve_result", "ddp_runtime.ddp",
               "ddp_runtime.constrained")
#: what the solver core must not import (prefixes)
ABOVE_THE_SOLVER = ("ddp_runtime.experiments", "ddp_runtime.cli", "ddp_runtime.runflags", "ddp_runtime.bench",
                    "ddp_runtime.plots", "ddp_runtime.realaigym", "ddp_runtime.arm", "ddp_runtime.robustness",
                    "ddp_runtime.reproduce", "ddp_runtime.campaign", "ddp_runtime.mpc", "ddp_runtime.controller",
                    "codegen")


def module_name(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules(root: Path = ROOT) -> dict[str, Path]:
    return {module_name(p, root): p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules that ``name`` (file ``path``) imports, anywhere in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[:len(base) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # a name imported from a module: the module itself
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Each module's imports of the packages' own modules (read once per root and process: the
    tests only read it)."""
    return _graph(Path(root).resolve())


@functools.lru_cache(maxsize=None)
def _graph(root: Path) -> dict[str, set[str]]:
    mods = modules(root)
    known = set(mods)
    # importing a.b.c runs a/__init__ and a/b/__init__: only the module itself counts as the edge
    return {m: imports_of(m, p, known) for m, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out




def test_no_import_cycle():
    found = cycles(graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_check_finds_a_cycle_when_one_is_added(tmp_path):
    """The cycle check itself can fail: a copy of the packages with one import added."""
    import shutil
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    types_py = tmp_path / "ddp_runtime" / "types.py"
    types_py.write_text(types_py.read_text() + "\n\ndef _loop():\n    from .ddp import DDPSolver  # noqa\n")
    found = cycles(graph(tmp_path))
    assert any("ddp_runtime.types" in c and "ddp_runtime.ddp" in c for c in found), found


def test_the_runtime_imports_no_codegen_module():
    g = graph()
    bad = {m: sorted(t for t in ts if t.split(".")[0] == "codegen")
           for m, ts in g.items() if m.startswith("ddp_runtime")}
    assert not {m: t for m, t in bad.items() if t}


@pytest.mark.parametrize("core", SOLVER_CORE)
def test_the_solver_core_imports_nothing_above_it(core):
    g = graph()
    assert core in g, f"{core} is not a module"
    above = sorted(t for t in g[core] if t.startswith(ABOVE_THE_SOLVER))
    assert not above, f"{core} imports {above}"


MODULE_PATH = re.compile(r"\b((?:ddp_runtime|codegen|tests|examples|docs)/[A-Za-z0-9_./-]+\.(?:py|toml|cpp|h|md))\b")


def _texts():
    for p in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        yield p, p.read_text()
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            yield p, p.read_text()


def test_every_module_path_named_in_code_and_docs_exists():
    missing = []
    for path, text in _texts():
        for m in MODULE_PATH.finditer(text):
            name = m.group(1).rstrip(".")
            if "<" in name or "*" in name:
                continue
            if not (ROOT / name).exists():
                missing.append(f"{path.relative_to(ROOT)}: {name}")
    assert not missing, "\n".join(missing)
