"""The longest zero-order-hold period of the wheel law (tune.sampled_period_limit)
against the Jury criterion of the sampled PD loop, worked out by hand here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hopper_opt.tune import sampled_period_limit, sampled_radius


def jury_period_limit(I: float, k_p: float, k_d: float) -> float:
    """I alpha'' = -(k_p alpha + k_d alpha') with the torque held over T: the double
    integrator's ZOH pair Ad = [[1, T], [0, 1]], Bd = -[T^2/2, T]/I gives the
    characteristic polynomial z^2 + a1 z + a0, a1 = -2 + (k_p T^2/2 + k_d T)/I,
    a0 = 1 + (k_p T^2/2 - k_d T)/I.  Jury: 1 + a1 + a0 = k_p T^2/I > 0 always;
    a0 < 1 iff T < 2 k_d/k_p; 1 - a1 + a0 > 0 iff T < 2 I/k_d; a0 > -1 iff
    k_p T^2/2 - k_d T + 2 I > 0 (below the smaller root, if any)."""
    limits = [2 * k_d / k_p, 2 * I / k_d]
    disc = k_d**2 - 4 * (k_p / 2) * 2 * I
    if disc > 0:
        limits.append((k_d - math.sqrt(disc)) / k_p)
    return min(limits)


@pytest.mark.parametrize("seed", range(12))
def test_pd_period_limit_is_the_jury_bound(seed):
    rng = np.random.default_rng(seed)
    I = 10 ** rng.uniform(-2.5, -0.3)
    k_p, k_d = 10 ** rng.uniform(0, 3), 10 ** rng.uniform(-0.5, 2)
    T = sampled_period_limit(I, k_p, k_d)
    assert T == pytest.approx(jury_period_limit(I, k_p, k_d), rel=2e-3)
    assert sampled_radius(0.99 * T, I, k_p, k_d) < 1 < sampled_radius(1.01 * T, I, k_p, k_d)


def test_the_standing_gains_need_a_controller_faster_than_1_khz():
    """Table 4.4's I_b = 0.013 kg m^2 with the tuned k_p = 400, k_d = 40: 2 I_b/k_d."""
    assert sampled_period_limit(0.013, 400.0, 40.0) == pytest.approx(0.65e-3, rel=2e-3)
    assert sampled_radius(1e-3, 0.013, 400.0, 40.0) == pytest.approx(2.0823, abs=1e-3)


def test_the_integral_term_and_routh():
    """With the integral, I s^3 + k_d s^2 + k_p s + k_i is Hurwitz iff k_d k_p > I k_i
    (Routh): for I_b = 0.23465, k_p = 40, k_d = 20 the bound is k_i < 3409.4.  On either
    side of it the sampled loop is stable for short periods, or for none; and stable at
    every period below the limit found (checked on a grid)."""
    I, k_p, k_d = 0.23465, 40.0, 20.0
    for k_i in (100.0, 1000.0, 3400.0):
        T = sampled_period_limit(I, k_p, k_d, k_i)
        assert T is not None and T > 1e-3
        assert all(sampled_radius(f * T, I, k_p, k_d, k_i) < 1 for f in np.linspace(0.01, 0.99, 25))
        assert sampled_radius(1.01 * T, I, k_p, k_d, k_i) > 1
    assert sampled_period_limit(I, k_p, k_d, 3420.0) is None
    # a tiny integral gain leaves a stable loop (its radius rounds to 1 at short periods)
    assert sampled_period_limit(I, k_p, k_d, 1e-9) == pytest.approx(
        sampled_period_limit(I, k_p, k_d), rel=2e-3
    )
    assert sampled_period_limit(I, -k_p, k_d) is None  # a sign error: unstable unsampled
