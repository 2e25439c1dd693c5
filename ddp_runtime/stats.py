"""Statistics of seeded campaigns: run seeds, binomial confidence intervals, distributions."""
from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054  # standard normal 97.5 % quantile


def check_int(name: str, v, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        kind = "positive" if minimum == 1 else "non-negative"
        raise ValueError(f"{name} must be a {kind} integer, got {v!r}")
    return int(v)


def run_seeds(seed: int, runs: int) -> list[int]:
    """The run seeds of a campaign: SeedSequence(seed).generate_state(runs) as ints."""
    seed = check_int("seed", seed, 0)
    runs = check_int("runs", runs, 1)
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(runs, dtype=np.uint32)]


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default z); (0, 1) if n = 0."""
    successes = check_int("successes", successes, 0)
    n = check_int("n", n, 0)
    if successes > n:
        raise ValueError(f"successes ({successes}) must not exceed n ({n})")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends (round-off otherwise)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def distribution(values) -> dict:
    """n, min, p25, p50, p75, max, mean of the finite values (None entries when there are none)."""
    a = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0, **{k: None for k in ("min", "p25", "p50", "p75", "max", "mean")}}
    p25, p50, p75 = np.percentile(a, [25, 50, 75])
    return {"n": int(a.size), "min": float(a.min()), "p25": float(p25), "p50": float(p50), "p75": float(p75),
            "max": float(a.max()), "mean": float(a.mean())}
