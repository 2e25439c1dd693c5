"""The README does not lie: every Python example in it runs, the worked model example is the file
it shows, and every shell command in it parses with the real command-line parsers (the runs
themselves are tested elsewhere: swing-ups, campaigns, codegen of a user model)."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)
SH_LINES = [line for block in re.findall(r"```sh\n(.*?)```", README, re.S) for line in block.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_readme_has_the_examples():
    assert len(PYTHON_BLOCKS) >= 4 and len(SH_LINES) >= 10


@pytest.mark.slow
@pytest.mark.parametrize("i", range(len(PYTHON_BLOCKS)))
def test_python_example_runs(i):
    code = PYTHON_BLOCKS[i]
    if "SPEC = ModelSpec(" in code:  # the worked model example: the file itself
        assert code == (ROOT / "examples" / "pendulum.py").read_text()
    exec(compile(code, f"README python block {i}", "exec"), {"__name__": "readme_example"})


def _parse(argv: list[str]):
    if argv[:2] == ["-m", "ddp_runtime"]:
        from ddp_runtime.cli import build_parser
        return build_parser().parse_args(argv[2:])
    if argv[:3] == ["-m", "codegen", "check"]:
        from codegen.check import build_parser
        return build_parser().parse_args(argv[3:])
    if argv[:2] == ["-m", "codegen"]:
        from codegen.__main__ import build_parser, resolve_models
        args = build_parser().parse_args(argv[2:])
        assert resolve_models(args.model)  # the named models and files exist and validate
        return args
    raise AssertionError(f"unexpected command {argv}")


@pytest.mark.parametrize("line", SH_LINES)
def test_shell_command_parses(line):
    cmd = shlex.split(line.split("  #")[0].split(" # ")[0])
    if cmd[0] == "make":
        makefile = (ROOT / "Makefile").read_text()
        for target in cmd[1:]:
            assert re.search(rf"^{re.escape(target)}:", makefile, re.M), target
        return
    assert cmd[0].endswith("python"), cmd
    import os
    cwd = os.getcwd()
    os.chdir(ROOT)  # the README's paths are relative to the checkout
    try:
        _parse(cmd[1:])
    finally:
        os.chdir(cwd)
