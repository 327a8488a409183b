"""Rates and their confidence intervals for the evaluation's report."""

from __future__ import annotations

import math


def wilson(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default): it stays inside
    [0, 1] and keeps its coverage at 0 or n successes, where the normal interval collapses."""
    if trials <= 0:
        raise ValueError("a rate needs at least one trial")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in 0..{trials}, got {successes}")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    # k = 0 and k = n give exactly 0 and 1 in exact arithmetic; floats leave 1e-18 residues.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def rate_text(successes: int, trials: int) -> str:
    """ "49/50 = 98.0 % [89.5, 99.6]": the rate with its 95 % Wilson interval, in percent."""
    lo, hi = wilson(successes, trials)
    return (
        f"{successes}/{trials} = {100 * successes / trials:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
    )
