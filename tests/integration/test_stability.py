"""The apex return map: exact Jacobian against finite differences, orbits, multipliers, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hopper_opt import stability as S
from hopper_opt.cli import main
from hopper_opt.gait import GaitController
from hopper_opt.problem import load_problem
from hopper_opt.runner import simulate_problem

PROBLEM = "problems/locomotion.yaml"


@pytest.fixture(scope="module")
def pf():
    return load_problem(PROBLEM)


@pytest.fixture(scope="module")
def drag(pf):
    return S.analyse(pf.case("drag_pid"))


@pytest.fixture(scope="module")
def plain(pf):
    return S.analyse(pf.case("rw_pid"))


def _controller(prob) -> GaitController:
    p, g = prob.parameters, prob.controllers["gait"]
    return GaitController(
        m=p["m_b"] + p["m_rw"], m_t=p["m_t"], rho_0=p["rho_0"], g=p["g"], k=p["k"], d=p["d"],
        apex_height=g["apex_height"], apex_speed=g["apex_speed"], loss_gain=g["loss_gain"],
    )  # fmt: skip


def test_planner_sensitivity_matches_differences_of_the_planner(pf):
    """IFT derivatives of the commands against central differences of GaitController.commands."""
    ctrl = _controller(pf.case("drag_pid"))
    apex, bias = (0.0, 0.2295, 1.51, 0.0), 0.3
    ctrl.set_loss_bias(bias)
    cmd = ctrl.commands(apex, warm_start=False)
    O, D = ctrl.command_sensitivity(apex, cmd)
    assert np.allclose(O, [cmd.theta_td, cmd.psi_td, cmd.dE_model, cmd.E_loss_estimate],
                       rtol=0, atol=1e-8)  # fmt: skip

    def outs(z, dy, b):
        ctrl.set_loss_bias(b)
        c = ctrl.commands((0.0, z, dy, 0.0), warm_start=False)
        return np.array([c.theta_td, c.psi_td, c.dE_model, c.E_loss_estimate])

    q, h = np.array([apex[1], apex[2], bias]), np.array([1e-5, 1e-5, 1e-4])
    F = np.zeros((4, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h[j]
        F[:, j] = (outs(*(q + e)) - outs(*(q - e))) / (2 * h[j])
    assert np.max(np.abs(F - D) / np.abs(D).max(axis=0)) < 1e-6


def test_left_out_states_are_symmetries(pf):
    """Shifting y_b, y_t (and beta) at the apex shifts the next apex and changes nothing else."""
    rmap = S.ReturnMap(pf.case("drag_pid"))
    s, _, _ = S.initial_apex(rmap)
    st = rmap.stride(s)
    x0 = st.x0.copy()
    i = rmap._i
    x0[i["y_b"]] += 1.0
    x0[i["y_t"]] += 1.0
    x0[i["beta"]] += 3.0
    params = {"gait.theta_td": float(st.commands[0]), "gait.psi_td": float(st.commands[1])}

    def stop(evt, builder):
        raise S.StopRun("next apex")

    run = rmap.sim.run(x0, "flight", params, handlers={"apex": stop})
    x1 = run.events[-1].x_post
    d = x1 - st.x1
    for name in rmap.names:
        want = {"y_b": 1.0, "y_t": 1.0, "y_v": 1.0, "beta": 3.0}.get(name, 0.0)
        assert abs(d[i[name]] - want) < 1e-9 * max(1.0, abs(st.x1[i[name]])), name


def test_exact_jacobian_matches_finite_differences_off_the_orbit(pf):
    """At the case's last simulated apex (not the orbit), with a step unlike the report's."""
    rmap = S.ReturnMap(pf.case("drag_pid"))
    s, _, _ = S.initial_apex(rmap)
    st = rmap.stride(s, keep_rows=True)
    scale = rmap.scale(st)
    J = rmap.jacobian(st)
    J_fd = rmap.fd_jacobian(s, scale, rel_step=3e-4)
    assert S.scaled_rel_err(J, J_fd, scale) < 1e-5
    # the flow's own sensitivity integration lands where the event simulation did
    x1, _, _ = rmap.flow_jacobian(st)
    assert np.max(np.abs(x1 - st.x1)) < 1e-7


def test_drag_wheel_has_a_stable_orbit(pf, drag):
    d = drag.data
    assert d["periodic"] and d["newton"]["converged"]
    assert d["spectral_radius"] < 1.0 and d["stable"]
    assert d["fd_check_rel_err"] < 1e-5
    assert "dbeta" not in d["drift_per_stride"] and "dbeta" not in d["cyclic_states"]
    # the orbit repeats under the map
    rmap = S.ReturnMap(pf.case("drag_pid"))
    s = np.array([d["orbit"][n] for n in rmap.states])
    r = (rmap(s) - s) / np.array([d["scale"][n] for n in rmap.states])
    assert np.max(np.abs(r)) < 1e-8
    # the drag wheel's speed multiplier is far inside the unit circle
    k = d["directions"].index("dbeta")
    assert np.hypot(*d["multipliers"][k]) < 1e-3
    # one forward step of the stride: the stride length
    assert 0.3 < d["drift_per_stride"]["y_b"] < 0.5


def test_plain_wheel_drifts_with_a_multiplier_of_one(pf, plain):
    d = plain.data
    assert not d["periodic"] and d["newton"]["converged"]
    assert d["cyclic_states"] == ["dbeta"]
    k = d["directions"].index("dbeta")
    assert abs(d["multipliers"][k][0] - 1.0) < 1e-9 and abs(d["multipliers"][k][1]) < 1e-12
    assert d["fd_check_rel_err"] < 1e-5
    # the drift against the wheel-speed growth of the ordinary 8 s run (apex to apex)
    res = simulate_problem(pf.case("rw_pid"))
    growth = np.diff([r["dbeta_apex"] for r in res.strides])[-5:]
    assert np.allclose(growth, d["drift_per_stride"]["dbeta"], rtol=2e-3)


def test_the_drag_acts_on_the_wheel_speed_alone(plain, drag):
    """Plain and drag wheel share every multiplier but the wheel speed's (1 against ~0)."""

    def others(d):
        m = [complex(*z) for z, n in zip(d["multipliers"], d["directions"]) if n != "dbeta"]
        return np.array(sorted(m, key=lambda z: (round(abs(z), 6), z.imag)))

    a, b = others(plain.data), others(drag.data)
    big = np.abs(a) > 1e-3
    assert len(a) == len(b) and np.allclose(a[big], b[big], atol=1e-6)


def test_multipliers_predict_the_simulated_convergence(pf, drag):
    """Deviations from the orbit in the ordinary run shrink by the spectral radius per stride."""
    res = simulate_problem(pf.case("drag_pid"), overrides=None)
    rmap = S.ReturnMap(pf.case("drag_pid"))
    d = drag.data
    orbit = np.array([d["orbit"][n] for n in rmap.states[:-1]])
    scale = np.array([d["scale"][n] for n in rmap.states[:-1]])
    apexes = [e for e in res.run.events if e.name == "apex"]
    dev = [np.max(np.abs((rmap.Pi[:-1] @ a.x_post - orbit) / scale)) for a in apexes]
    k = np.arange(len(dev))
    sel = (k >= 10) & (k <= 24)
    slope = np.polyfit(k[sel], np.log(np.asarray(dev)[sel]), 1)[0]
    assert abs(np.exp(slope) - d["spectral_radius"]) < 0.08


def test_cli_writes_the_report(tmp_path):
    out = tmp_path / "st"
    assert main(["stability", PROBLEM, "--case", "drag_pid", "--out", str(out), "--quiet"]) == 0
    d = json.loads((out / "stability.json").read_text())
    for key in ("periodic", "spectral_radius", "multipliers", "directions", "drift_per_stride",
                "fd_check_rel_err"):  # fmt: skip
        assert key in d
    assert (out / "stability.png").stat().st_size > 1000
    assert all(len(m) == 2 for m in d["multipliers"]) and len(d["directions"]) == len(
        d["multipliers"]
    )


def test_cli_rejects_a_case_without_a_gait(tmp_path, capsys):
    out = tmp_path / "st"
    assert main(["stability", "problems/standing.yaml", "--out", str(out)]) == 2
    assert "hip.law gait" in capsys.readouterr().err
    assert not out.exists()


def test_a_saturated_wheel_has_no_isolated_orbit(tmp_path, capsys):
    # a 2 N m motor saturates through the stride: the attitude is left free, the apex map has
    # multipliers 1 beyond the cyclic states and its Newton matrix is singular (condition
    # ~5e16; a periodic orbit's is ~3e2), whatever the rounding of the sensitivities
    code = main(["stability", PROBLEM, "--case", "drag_pid", "--set",
                 "controllers.wheel.tau_sat=2", "--out", str(tmp_path / "s")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    assert "Newton matrix dP/ds - I is singular at iteration 0" in err
    assert not (tmp_path / "s" / "stability.json").exists()


def test_an_orbit_search_whose_trial_strides_all_fail_says_so(tmp_path, capsys, monkeypatch):
    # every stride of Newton's first line search fails (before, an unbound variable raised a
    # traceback): the strides after the start's are made to fail
    stride, calls = S.ReturnMap.stride, []

    def failing(self, s, keep_rows=False):
        calls.append(1)
        if len(calls) > 1:
            raise S.SimulationError("the stride did not reach the next apex (made to fail)")
        return stride(self, s, keep_rows)

    monkeypatch.setattr(S.ReturnMap, "stride", failing)
    code = main(["stability", PROBLEM, "--case", "drag_pid", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 3 and "Traceback" not in err
    assert "the orbit search failed at Newton iteration 0" in err and "1/128" in err
    assert "made to fail" in err and len(calls) == 1 + 8
    assert not (tmp_path / "s" / "stability.json").exists()
