"""`hopper-opt bench` end to end, and the SciPy peer as a cross-check of the simulator.

The bench runs in its ``tiny`` configuration (HOPPER_OPT_BENCH_CONFIG=tiny: 0.5 s
simulations, two tolerances, a one-stride tuning, 1/2-stride scaling; ~1 min)
through the same code path as ``hopper-opt bench --quick``.  The peer is an
independent implementation of the closed loop (numpy right-hand side, its own
event functions and resets), so its agreement with the event simulator at
1e-12 is a correctness test of both.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hopper_opt.cli import main

ROOT = Path(__file__).resolve().parents[2]

SIM_ROW = {"case", "peer", "tolerance", "hopper_s", "peer_s", "hopper_err", "peer_err", "speedup",
           "realtime_factor"}  # fmt: skip
BLACKBOX_ROW = {"method", "best_criterion", "time_s", "hopper_time_to_match_s", "speedup"}
SCALING_ROW = {"strides", "wall_s", "iterations", "per_iteration_s", "variables", "constraints"}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    mp = pytest.MonkeyPatch()
    mp.setenv("HOPPER_OPT_BENCH_CONFIG", "tiny")
    try:
        assert main(["bench", "--quick", "--out", str(out), "--quiet"]) == 0
    finally:
        mp.undo()
    return out, json.loads((out / "bench.json").read_text())


def test_bench_files_and_schema(bench):
    out, data = bench
    assert (out / "bench.md").stat().st_size > 0
    assert not list(out.glob(".*.tmp"))  # written whole
    for key in ("machine", "simulation", "tuning", "scaling"):
        assert key in data
    for key in ("cpu", "cores", "python", "casadi", "numpy", "scipy", "date"):
        assert key in data["machine"]
    cases = {r["case"] for r in data["simulation"]}
    assert cases == {"standing/reaction_wheel", "constant_angle/drag_wheel", "locomotion/drag_pid"}
    for r in data["simulation"]:
        assert SIM_ROW <= set(r)
        assert r["hopper_s"] > 0 and r["realtime_factor"] > 0
        assert r["hopper_err"] is not None and r["hopper_err"] < 1e-3
    tun = data["tuning"]
    for key in ("hopper_s", "hopper_criterion", "blackbox"):
        assert key in tun
    assert tun["hopper_ipopt_s"] < tun["hopper_s"]
    assert tun["hopper_criterion"] < tun["criterion_start"]
    methods = {r["method"] for r in tun["blackbox"]}
    assert {"Nelder-Mead", "differential_evolution"} <= methods
    for r in tun["blackbox"]:
        assert BLACKBOX_ROW <= set(r)
        assert r["evaluations"] > 0
        if r["speedup"] is not None:
            assert r["speedup"] == pytest.approx(r["time_s"] / r["hopper_time_to_match_s"])
    assert [r["strides"] for r in data["scaling"]] == [1, 2]
    for r in data["scaling"]:
        assert SCALING_ROW <= set(r) and "jac_nnz" in r
        assert r["per_iteration_s"] == pytest.approx(r["wall_s"] / r["iterations"])
    md = (out / "bench.md").read_text()
    assert "hopper-opt bench --quick" in md
    assert md.count("**met**") + md.count("**missed**") == 4


def test_peer_agrees_with_the_event_simulator(bench):
    _, data = bench
    val = data["simulation_detail"]["validation"]
    assert len(val) == 3
    for v in val:
        assert v["hopper_ok"] and v["peer_ok"], v
        assert v["event_sequence_same"], v
        assert v["max_event_time_diff_s"] < 1e-6, v
        assert v["final_state_agreement"] < 1e-6, v
        assert v["grid_max_deviation"] < 1e-6, v


def test_errors_fall_with_the_tolerance(bench):
    _, data = bench
    runs = data["simulation_detail"]["runs"]
    for case in {r["case"] for r in runs}:
        for impl, meth in {(r["impl"], r["method"]) for r in runs if r["case"] == case}:
            rs = sorted((r for r in runs if r["case"] == case and r["impl"] == impl and r["method"] == meth),
                        key=lambda r: -r["tolerance"])  # fmt: skip
            errs = [r["err"] for r in rs]
            assert all(e is not None for e in errs)
            assert errs[-1] <= errs[0] * 1.5 + 1e-12, (case, impl, meth, errs)


def test_peer_locomotion_events_at_tight_tolerance():
    """The peer on its own: the gait run's events, against the event simulator, over 1 s."""
    import dataclasses

    from hopper_opt.problem import load_problem
    from hopper_opt.runner import simulate_problem
    from hopper_opt.scipy_peer import PEER_STATES, PeerModel, simulate_peer

    prob = load_problem(ROOT / "problems/locomotion.yaml").cases["drag_pid"]
    prob = dataclasses.replace(prob, simulation=dataclasses.replace(
        prob.simulation, horizon=1.0, reltol=1e-12, abstol=1e-12))  # fmt: skip
    ref = simulate_problem(prob)
    peer = simulate_peer(prob, "DOP853", 1e-12)
    assert peer.ok and ref.ok
    assert [n for _, n in peer.events] == [e.name for e in ref.run.events]
    assert max(abs(t - e.t) for (t, _), e in zip(peer.events, ref.run.events)) < 1e-8
    names = ref.run.system.state_names
    x_ref = ref.run.X[-1, [names.index(n) for n in PEER_STATES]]
    assert np.max(np.abs(peer.x_final - x_ref) / np.maximum(1, np.abs(x_ref))) < 1e-8
    # the vectorised right-hand side is the scalar one
    m = PeerModel(prob)
    X = np.random.default_rng(0).normal(size=(len(PEER_STATES), 5)) * 0.1
    X[1] += 0.3  # body above the toe
    for mode in ("flight", "stance"):
        f, fv = m.rhs(mode), m.rhs_vectorized(mode)
        cols = np.column_stack([f(0.0, X[:, j]) for j in range(X.shape[1])])
        np.testing.assert_allclose(fv(0.0, X), cols, rtol=1e-13, atol=1e-12)


def test_bench_takes_one_configuration_per_case(bench):
    _, data = bench
    rows = data["simulation"]
    configs = {r["config"] for r in rows}
    assert len(configs) == len(data["config"]["hopper_configs"]) >= 2
    for case in {r["case"] for r in rows}:
        rs = [r for r in rows if r["case"] == case]
        chosen = {r["config"] for r in rs if r["best_config"]}
        assert len(chosen) == 1
        med = {
            c: float(np.median([r["speedup"] or 0 for r in rs if r["config"] == c]))
            for c in configs
        }
        assert med[chosen.pop()] == max(med.values())
        for tol in {r["tolerance"] for r in rs}:
            assert sum(r["best_config"] for r in rs if r["tolerance"] == tol) == 1


def test_bench_checks_every_optimum_on_the_same_fine_grid(bench):
    _, data = bench
    tun = data["tuning"]
    lim = tun["limits"]
    assert {r["limit_set"] for r in tun["blackbox"]} == {"stated"}
    solves = tun["hopper_solves"]
    assert solves and sum(r["chosen"] for r in solves) == 1
    assert sum(r["iterations"] for r in solves) == tun["hopper_iterations"]
    assert all(0 < r["known_at_s"] <= tun["hopper_s"] for r in solves)
    for r in tun["blackbox"]:
        if r["best_gains"] is None:
            continue
        fc = r["fine_check"]
        assert fc["ok"] and fc["dt"] == data["config"]["check_dt"]
        # the search checks its limits on a 1e-4 s grid, where the peak is within ~1e-7 of the
        # continuous one (measured); the 1e-5 s check must agree to that
        assert fc["tau_rw_peak"] <= r["limits"]["tau_max"] * (1 + 1e-5), r
        assert fc["dbeta_peak"] <= r["limits"]["omega_max"] * (1 + 1e-5), r
    hf = tun["hopper_fine_check"]
    # the tuner's own optimum: within the stated limits in continuous time, and the 1 ms grid
    # peak it was accepted on is never above the continuous one
    assert hf["within_stated_limits"], hf
    assert tun["hopper_grid_peaks"]["tau_rw_peak"] <= hf["tau_rw_peak"] * (1 + 1e-9)
    assert hf["tau_rw_peak"] <= lim["tau_max"] * (1 + 1e-6)
