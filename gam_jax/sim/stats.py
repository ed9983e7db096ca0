"""Confidence intervals for success rates.

Success rates here come from tens of episodes per task and are often 0 % or 100 % (the experts
solve 10 / 10). We use the **Wilson score interval** (Wilson 1927): the set of rates p whose
normal-approximation score test does not reject k successes in n trials. Unlike the Wald
interval ``p_hat +- z sqrt(p_hat (1 - p_hat) / n)`` it does not collapse to zero width at 0 / n
or n / n, never leaves [0, 1], and its coverage stays close to the nominal 95 % down to
n ~ 10; Clopper-Pearson ("exact") would be wider than needed (it guarantees >= 95 %
coverage, typically ~98 % at these n). LIBERO papers report bare rates; these intervals say
how much a difference of a few points over 50 trials means (not much: +-13 points at 50 %).
"""

from __future__ import annotations

import math

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile (two-sided 95 %)


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """(low, high) Wilson score interval for ``successes`` out of ``trials``.

    ``(nan, nan)`` for no trials (nothing measured); raises ValueError for counts outside
    0 <= successes <= trials.
    """
    k, n = int(successes), int(trials)
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"wilson_interval: need 0 <= successes <= trials, got {k} of {n}")
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    z2n = z * z / n
    centre = (p + z2n / 2) / (1 + z2n)
    half = z / (1 + z2n) * math.sqrt(p * (1 - p) / n + z2n / (4 * n))
    # At k = 0 (k = n) the bound is exactly 0 (1); say so rather than leave rounding noise.
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n else min(1.0, centre + half)
    return low, high
