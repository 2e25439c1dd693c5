"""argparse value types shared by the command lines (cli.py, robustness.py): each
parses one flag's text or raises argparse.ArgumentTypeError with the reason, which argparse
prints as "argument --flag: <reason>" with exit code 2."""
from __future__ import annotations

import argparse
import math


def number(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def floats(text: str) -> list[float]:
    """One or more numbers separated by commas or spaces."""
    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one number")
    return vals


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    v = number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative number, got {text!r}")
    return v


def fraction(text: str) -> float:
    """A number in [0, 1)."""
    v = nonnegative_float(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}")
    return v


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    v = _integer(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def nonnegative_int(text: str) -> int:
    v = _integer(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def seeds(text: str) -> tuple[int, ...]:
    """Seeds as a range A-B (inclusive) and/or a comma-separated list: 0-4, 3, 0,2,7."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seeds as A-B or A,B,..., got {text!r}") from None
        if a < 0 or b < a:
            raise argparse.ArgumentTypeError(f"expected non-negative seeds with A <= B, got {text!r}")
        out.extend(range(a, b + 1))
    if not out or len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"expected distinct seeds as A-B or A,B,..., got {text!r}")
    return tuple(out)


def window(text: str) -> tuple[float, float]:
    """Two non-negative numbers T_LO,T_HI with T_LO <= T_HI."""
    parts = text.replace(",", " ").split()
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two numbers T_LO,T_HI, got {text!r}")
    lo, hi = (nonnegative_float(p) for p in parts)
    if lo > hi:
        raise argparse.ArgumentTypeError(f"expected T_LO <= T_HI, got {text!r}")
    return lo, hi


def latency(text: str):
    """'measured' or a number of seconds >= 0 (the compute time charged to each replan)."""
    from .latency import Latency
    try:
        return Latency.parse(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'measured' or a number of seconds >= 0, got {text!r}") from None
