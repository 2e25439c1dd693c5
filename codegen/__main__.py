"""`python -m codegen [--model NAME_OR_FILE ...] [--generated-dir DIR] [--horizons 300 ...] [--force]`
(what `make codegen` runs: every shipped model); `python -m codegen check [--generated-dir DIR]`
reports libraries that are stale against today's sources (codegen/check.py).

--model takes a shipped model's name (pendubot, acrobot, arm_full, arm_linear, cartpole,
cart_double_pendulum) or the path of a Python file defining SPEC / SPECS (codegen.spec); the
file's contents are part of the library's hash. Other models already in the manifest are kept.
"""
from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from . import fingerprint
from .spec import SpecError, load_spec_file


def resolve_models(names) -> list:
    """ModelSpecs for shipped names and model files (SpecError otherwise)."""
    from .models import SHIPPED
    if not names:
        return list(SHIPPED.values())
    specs = []
    for name in names:
        if name in SHIPPED:
            specs.append(SHIPPED[name])
        elif name.endswith(".py") or Path(name).exists():
            specs.extend(load_spec_file(name))
        else:
            raise SpecError(f"unknown model {name!r}: not a shipped model ({', '.join(SHIPPED)}) nor a .py file")
    return specs


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", metavar="NAME_OR_FILE",
                    help="model to build (repeatable; default: every shipped model)")
    ap.add_argument("--generated-dir", "--out", dest="out", type=Path, default=None,
                    help=f"output directory (default: ${fingerprint.GENERATED_ENV}, else the checkout's "
                         "generated/, else ~/.cache/ddp2r/generated)")
    ap.add_argument("--horizons", type=int, nargs="+", default=list(fingerprint.DEFAULT_HORIZONS),
                    help="horizon lengths N (knots) for which horizon-wide functions are compiled")
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    ap.add_argument("--skip-sweep", action="store_true",
                    help="do not build the compiled backward sweep (C++/ProxSuite, ~30 s per model size)")
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["check"]:
        from .check import main as check_main
        return check_main(argv[1:])
    ap = build_parser()
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.horizons):
        ap.error("--horizons must be positive integers")
    out = args.out if args.out is not None else fingerprint.default_generated_dir()
    t0 = time.perf_counter()
    try:
        specs = resolve_models(args.model)
        from .emit import generate, read_manifest
        sweep = None
        with ThreadPoolExecutor(max_workers=1) as bg:
            if not args.skip_sweep:  # the compiled backward sweep (C++, ProxSuite), built meanwhile
                from .sweep_build import build_sweep
                sizes = {(s.nx, s.nu) for s in specs} | {(e["model"]["nx"], e["model"]["nu"])
                                                         for e in read_manifest(out)["libraries"].values()
                                                         if "model" in e}
                sweep = bg.submit(build_sweep, out, sorted(sizes), args.force)
            generate(specs, out, tuple(sorted(set(args.horizons))), force=args.force)
            if sweep is not None:
                sweep.result()
    except (fingerprint.CompilerError, SpecError) as exc:
        print(f"codegen: {exc}", file=sys.stderr)
        return 1
    print(f"codegen: done in {time.perf_counter() - t0:.1f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
