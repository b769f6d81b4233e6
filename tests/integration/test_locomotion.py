"""The thesis's forward-running cases (Sec. 4.4.2, 5.4.2) end to end, Table 4.5, 8 s."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from hopper_opt.problem import load_problem
from hopper_opt.runner import simulate_problem

ROOT = Path(__file__).resolve().parents[2]


@cache
def run(case: str, horizon: float = 8.0):
    pf = load_problem(ROOT / "problems/locomotion.yaml", [f"simulation.horizon={horizon}"])
    return simulate_problem(pf.case(case))


@pytest.mark.parametrize("case", ["rw_pd", "rw_pid", "drag_pid"])
def test_runs_8s_at_the_targets(case):
    res = run(case)
    m = res.metrics
    assert m["stop_reason"] == "horizon"
    # Sec. 4.4.2: apex 0.23 m and 1.5 m/s; the acceptance band is 3 %
    assert m["apex_height_last5_max_rel_err"] < 0.03
    assert m["apex_speed_last5_max_rel_err"] < 0.03
    assert m["apex_strides"] >= 25


def test_plain_wheel_pd_drifts_and_keeps_an_offset():
    m = run("rw_pd").metrics
    assert m["dbeta_apex_last5_growing"]
    assert m["dbeta_growth_per_stride"] > 100  # rad/s per stride: no bound in sight
    # the steady offset: the PD leaves |alpha| far from 0 on average
    assert m["alpha_mean_abs_last_2s"] > 0.02


def test_pid_removes_the_offset():
    pd, pid = run("rw_pd").metrics, run("rw_pid").metrics
    assert pid["alpha_mean_abs_last_2s"] < 0.1 * pd["alpha_mean_abs_last_2s"]
    assert pid["dbeta_apex_last5_growing"]  # the plain wheel still drifts


def test_drag_wheel_bounds_the_wheel_speed():
    m = run("drag_pid").metrics
    assert m["dbeta_apex_last5_variation_rel"] < 0.02
    assert m["dbeta_peak"] < 300  # rad/s, against ~25 000 rad/s for the plain wheel
    assert m["alpha_mean_abs_last_2s"] < 0.01


def test_strides_table_is_consistent():
    res = run("drag_pid", 2.0)
    s = res.strides
    assert len(s) >= 5
    for a, b in zip(s, s[1:]):
        # apex to apex: stance + flight fill the stride exactly
        assert a["t_apex"] + a["t_stance"] + a["t_flight"] == pytest.approx(b["t_apex"], abs=1e-9)
        assert a["t_stance"] > 0 and a["t_flight"] > 0
    # the hip motor injects what the damper and the impacts take, stride after stride
    late = s[-3:]
    assert np.mean([r["E_injected"] for r in late]) == pytest.approx(
        np.mean([r["E_lost"] for r in late]), rel=0.1
    )
