"""tune.starts: the Halton starts, the choice among the solves and the input check."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from hopper_opt.errors import ProblemFileError
from hopper_opt.problem import load_problem
from hopper_opt.tune import (
    IPOPT_LOG,
    MAX_STARTS,
    START_TIE,
    choose_start,
    halton,
    parse_tune,
    start_points,
    starts_summary,
)

LOCOMOTION = Path(__file__).resolve().parents[2] / "problems" / "locomotion.yaml"


def _radical_inverse(i: int, b: int) -> Fraction:
    """The base-b digits of i mirrored about the radix point, exactly (the definition)."""
    digits = []
    while i:
        i, d = divmod(i, b)
        digits.append(d)
    return sum((Fraction(d, b ** (k + 1)) for k, d in enumerate(digits)), Fraction(0))


def test_halton_points_are_the_radical_inverses():
    assert np.allclose(halton(1, 4), [1 / 2, 1 / 3, 1 / 5, 1 / 7], rtol=0, atol=1e-15)
    assert np.allclose(halton(2, 3), [1 / 4, 2 / 3, 2 / 5], rtol=0, atol=1e-15)
    assert np.allclose(halton(3, 2), [3 / 4, 1 / 9], rtol=0, atol=1e-15)
    for i in range(1, 40):
        want = [float(_radical_inverse(i, b)) for b in (2, 3, 5, 7)]
        assert np.allclose(halton(i, 4), want, rtol=0, atol=1e-15)


def test_start_points_begin_at_the_start_values_and_fill_the_box():
    pf = load_problem(LOCOMOTION, ["tune.starts=8"])
    spec = parse_tune(pf, str(LOCOMOTION))
    pts = start_points(spec)
    assert len(pts) == 8
    assert pts[0] == {n: v[2] for n, v in spec.variables.items()}
    for p in pts[1:]:
        for n, (lo, hi, _) in spec.variables.items():
            assert lo < p[n] < hi
    assert len({tuple(p.values()) for p in pts}) == 8  # all different
    assert start_points(spec) == pts  # the same every run
    # point 1 of the sequence is (1/2, 1/3, 1/5, 1/7) of the box, k_p, k_d, k_i, K_drag
    names = ["wheel.k_p", "wheel.k_d", "wheel.k_i", "K_drag"]
    for d, n in enumerate(names):
        lo, hi, _ = spec.variables[n]
        assert pts[1][n] == pytest.approx(lo + (hi - lo) / (2, 3, 5, 7)[d], rel=1e-14)


def test_start_points_do_not_depend_on_the_order_of_the_variables():
    pf = load_problem(LOCOMOTION, ["tune.starts=5"])
    spec = parse_tune(pf, str(LOCOMOTION))
    flipped = dict(reversed(list(spec.variables.items())))
    assert list(flipped) != list(spec.variables)
    from dataclasses import replace

    assert start_points(replace(spec, variables=flipped)) == start_points(spec)


def test_the_starts_are_tried_best_first():
    from hopper_opt.tune import start_order

    assert start_order([0.6, 0.55, None, 0.58]) == [1, 3, 0, 2]
    assert start_order([None, None]) == [0, 1]
    assert start_order([0.7, 0.7 * (1 + START_TIE / 2), 0.5]) == [2, 0, 1]


def test_the_best_converged_start_is_chosen_and_ties_keep_the_first():
    assert choose_start([0.6, 0.55, None, 0.58]) == 1
    assert choose_start([None, None]) == 0  # none converged: the first (its failure is reported)
    assert choose_start([None, 0.7, 0.7 * (1 - START_TIE / 2)]) == 1  # the same optimum
    assert choose_start([0.7, 0.7 * (1 - 3 * START_TIE)]) == 1  # a better one
    assert choose_start([0.51]) == 0


def test_starts_summary_counts_the_distinct_optima():
    rows = [
        {"start": 1, "ok": True, "criterion_sim": 0.5511, "chosen": False},
        {"start": 2, "ok": True, "criterion_sim": 0.5333, "chosen": True},
        {"start": 3, "ok": False, "chosen": False},
        {"start": 4, "ok": True, "criterion_sim": 0.5333 * (1 + 1e-9), "chosen": False},
    ]
    line = starts_summary(rows)
    assert line.startswith("4 starts: 3 converged within the limits, criterion 0.5333 to 0.5511")
    assert "at 2 distinct optima" in line and line.endswith("start 2 chosen")


@pytest.mark.parametrize("value", ["0", "1.5", "true", str(MAX_STARTS + 1), "'two'"])
def test_starts_must_be_a_whole_number_in_range(value):
    pf = load_problem(LOCOMOTION, [f"tune.starts={value}"])
    with pytest.raises(ProblemFileError, match=f"tune.starts.*from 1 to {MAX_STARTS}"):
        parse_tune(pf, str(LOCOMOTION))


def test_the_logs_of_every_start_are_the_tunings_files():
    for name in ("ipopt.1.log", "ipopt.start2.log", "ipopt.start12.3.log"):
        assert IPOPT_LOG.fullmatch(name)
    for name in ("ipopt.old.log", "ipopt.start.log", "ipopt.start2.x.log", "my.log"):
        assert not IPOPT_LOG.fullmatch(name)


def test_a_tuning_whose_gains_are_unstable_stride_to_stride_is_warned_of():
    import types

    from hopper_opt.tune import stability_warnings

    spec = types.SimpleNamespace(strides=1)
    st = {"spectral_radius_tuned": 1.0259, "spectral_radius_empirical": 0.7635}
    (w,) = stability_warnings(st, spec)
    assert "unstable stride to stride: spectral radius 1.026" in w and "over 1 stride " in w
    assert "empirical gains 0.7635" in w and "tune.stability.max_spectral_radius" in w
    # a plain wheel's speed is neutral (multiplier 1 within round-off), not a growing mode
    assert stability_warnings(st | {"spectral_radius_tuned": 1 + 1e-9}, spec) == []
    assert stability_warnings(st | {"spectral_radius_tuned": 0.73}, spec) == []
    # no analysis (no gait), or one that could not be made at the tuned gains
    assert stability_warnings(None, spec) == []
    assert stability_warnings({"spectral_radius_empirical": 0.76, "error_tuned": "x"}, spec) == []
