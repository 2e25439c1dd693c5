"""`python -m codegen [--out generated] [--horizons 300 ...] [--force]` (what `make codegen` runs)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import fingerprint
from .emit import generate_all


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "generated",
                    help="output directory for C, header, manifest and libraries")
    ap.add_argument("--horizons", type=int, nargs="+", default=list(fingerprint.DEFAULT_HORIZONS),
                    help="horizon lengths N (knots) for which horizon-wide functions are compiled")
    ap.add_argument("--force", action="store_true", help="rebuild even if up to date")
    ap.add_argument("--skip-sweep", action="store_true",
                    help="do not build the compiled backward sweep (C++/ProxSuite, ~30 s)")
    args = ap.parse_args(argv)
    if any(n < 1 for n in args.horizons):
        ap.error("--horizons must be positive integers")
    t0 = time.perf_counter()
    try:
        generate_all(args.out, tuple(sorted(set(args.horizons))), force=args.force)
        if not args.skip_sweep:
            from .sweep_build import build_sweep  # the compiled backward sweep (C++, ProxSuite)
            build_sweep(args.out, force=args.force)
    except fingerprint.CompilerError as exc:
        print(f"codegen: {exc}", file=sys.stderr)
        return 1
    print(f"codegen: done in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
