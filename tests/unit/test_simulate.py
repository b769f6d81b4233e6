"""The event-stepping simulator against physics and independent integrations.

References: conservation laws (energy, angular momentum), the energy balance
of the accounting states, closed-form ballistic flight, a SciPy DOP853
integration of the same right-hand side with its own event location and
reset, and the steady states of the thesis's scenarios derived here from the
equations of motion.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hopper_opt.closed_loop import HybridSystem, monopod_system
from hopper_opt.errors import SimulationError
from hopper_opt.problem import load_problem
from hopper_opt.runner import simulate_problem
from hopper_opt.simulate import SimulationOptions, Simulator

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"

# Table 4.4 with every gain zero; d = K_drag = 0 (conservative) unless overridden
TABLE_4_4 = {"g": 9.81, "k": 15000.0, "d": 0.0, "m_rw": 1.0, "m_b": 3.0, "m_t": 0.2,
             "I_rw": 0.002, "I_b": 0.013, "rho_0": 0.2236068, "K_drag": 0.0}  # fmt: skip


def monopod(wheel="none", hip="none", saturated=False, **values) -> HybridSystem:
    sys = monopod_system(wheel, hip, saturated=saturated)
    return replace(sys, values=dict.fromkeys(sys.param_names, 0.0) | TABLE_4_4 | values)


def state(sys: HybridSystem, **kw) -> np.ndarray:
    return sys.state_vector(kw)


def dropped_vertical(sys, z_b=0.4, **kw) -> np.ndarray:
    """Flight, leg vertical at rest length, body and toe at rest, plus kw."""
    rho_0 = sys.values["rho_0"]
    return state(sys, **({"z_b": z_b, "z_t": z_b - rho_0} | kw))


def mechanical_energy(x: np.ndarray, sys: HybridSystem) -> float:
    """Written here: kinetic + gravity + spring of the 12-state."""
    v = sys.values
    s = {n: x[sys.index(n)] for n in sys.state_names}
    M_B = v["m_b"] + v["m_rw"]
    rho = math.hypot(s["y_b"] - s["y_t"], s["z_b"] - s["z_t"])
    return (
        0.5 * M_B * (s["dy_b"] ** 2 + s["dz_b"] ** 2)
        + 0.5 * v["I_b"] * s["dalpha"] ** 2
        + 0.5 * v["I_rw"] * (s["dalpha"] + s["dbeta"]) ** 2
        + 0.5 * v["m_t"] * (s["dy_t"] ** 2 + s["dz_t"] ** 2)
        + M_B * v["g"] * s["z_b"]
        + v["m_t"] * v["g"] * s["z_t"]
        + 0.5 * v["k"] * (rho - v["rho_0"]) ** 2
    )


@cache
def case(problem: str, name: str, k_drag: float | None = None):
    over = None if k_drag is None else {"K_drag": k_drag}
    return simulate_problem(load_problem(PROBLEMS / f"{problem}.yaml").case(name), overrides=over)


# ----------------------------------------------------------------------------
# 6. energy
# ----------------------------------------------------------------------------


def test_energy_conserved_through_hops():
    sys = monopod()
    x0 = dropped_vertical(sys, dalpha=1.0, dbeta=20.0)
    run = Simulator(sys, SimulationOptions(horizon=2.0)).run(x0, "flight", {})
    assert run.stop_reason == "horizon"
    names = [e.name for e in run.events]
    assert names.count("touchdown") >= 3 and names.count("liftoff") >= 3, names
    assert names.count("apex") == names.count("liftoff"), names
    # energy plus what the touchdowns took out is the initial energy
    E = run.outputs()["energy"] + run.column("E_impact")
    assert E[0] == pytest.approx(mechanical_energy(x0, sys), rel=1e-14)
    drift = np.max(np.abs(E - E[0])) / E[0]
    # erk at reltol 1e-10 loses ~7e-10 relative per stance (measured 3.8e-9 over 5 stances)
    assert drift < 1e-8, drift
    # the impacts are not negligible: the test would see a missing loss term
    assert run.column("E_impact")[-1] > 1e3 * drift * E[0]


def test_outputs_are_evaluated_once_and_read_only():
    sys = monopod()
    x0 = dropped_vertical(sys, dalpha=1.0, dbeta=20.0)
    run = Simulator(sys, SimulationOptions(horizon=0.5)).run(x0, "flight", {})
    first, again = run.outputs(), run.outputs()
    fresh = run.evaluate_outputs()
    for j, name in enumerate(sys.outputs):
        assert again[name] is first[name]  # the one evaluation, shared
        np.testing.assert_array_equal(first[name], fresh[:, j])
    # the energy output is the closed-form kinetic + potential energy of each row
    E = np.array([mechanical_energy(x, sys) for x in run.X])
    np.testing.assert_allclose(first["energy"], E, rtol=1e-13)
    with pytest.raises(ValueError, match="read-only"):
        first["energy"][0] = 0.0
    first.pop("energy")  # the dict is the caller's own
    assert "energy" in run.outputs()


def test_one_output_alone_is_that_column_of_all_outputs():
    sys = monopod()
    x0 = dropped_vertical(sys, dalpha=1.0, dbeta=20.0)
    run = Simulator(sys, SimulationOptions(horizon=0.5)).run(x0, "flight", {})
    assert len(set(run.mode.tolist())) == 2  # rows of both modes
    sel = (run.t > 0.1) & (run.t < 0.4)
    alone = {n: run.output(n, sel) for n in sys.outputs}  # evaluated before outputs() is
    every = run.evaluate_outputs()
    for j, name in enumerate(sys.outputs):
        np.testing.assert_array_equal(alone[name], every[sel, j])
    np.testing.assert_array_equal(run.output("tau_rw"), every[:, list(sys.outputs).index("tau_rw")])
    with pytest.raises(KeyError, match="no output 'torque'"):
        run.output("torque")


@pytest.mark.parametrize(
    ("problem", "name", "k_drag"),
    [("standing", "reaction_wheel", 4e-4), ("constant_angle", "drag_wheel", None)],
)
def test_energy_balance_closes_with_controllers(problem, name, k_drag):
    run = case(problem, name, k_drag).run
    assert run.stop_reason == "horizon"
    E = run.outputs()["energy"]
    c = run.column
    accounts = c("W_hip") + c("W_rw") - c("E_damper") - c("E_drag") - c("E_impact")
    throughput = np.max(
        np.abs(c("W_hip")) + np.abs(c("W_rw")) + c("E_damper") + c("E_drag") + c("E_impact")
    )
    for acct in ("W_hip", "W_rw", "E_damper", "E_drag"):  # every account is in play
        assert np.max(np.abs(c(acct))) > 0, acct
    residual = np.max(np.abs((E - E[0]) - accounts)) / throughput
    # every account is integrated with the state at reltol 1e-10 (measured 1e-12)
    assert residual < 1e-6, residual


# ----------------------------------------------------------------------------
# 7. angular momentum, impact loss
# ----------------------------------------------------------------------------


def test_body_wheel_angular_momentum_conserved_without_hip_torque():
    # the wheel PD is on (internal torque between body and wheel), hip torque off
    sys = monopod("pd", "none", **{"wheel.k_p": 40.0, "wheel.k_d": 20.0})
    x0 = dropped_vertical(sys, alpha=0.2, dalpha=-3.0, dbeta=50.0)
    # 0.4 s: flight, touchdown, stance, liftoff, flight, before the first apex
    run = Simulator(sys, SimulationOptions(horizon=0.4)).run(x0, "flight", {})
    assert run.stop_reason == "horizon"
    assert [e.name for e in run.events] == ["touchdown", "liftoff"]
    v = sys.values
    dal, dbe = run.column("dalpha"), run.column("dbeta")
    H = v["I_b"] * dal + v["I_rw"] * (dal + dbe)
    scale = np.max(v["I_b"] * np.abs(dal) + v["I_rw"] * np.abs(dal + dbe))
    # the exchange between body and wheel is large ...
    assert np.ptp(v["I_rw"] * (dal + dbe)) > 0.1 * scale
    # ... but H' = -tau_hip - tau_drag = 0 is a linear invariant, which RK keeps to rounding
    assert np.max(np.abs(H - H[0])) < 1e-9 * scale


def test_touchdown_removes_toe_kinetic_energy():
    sys = monopod()
    # the toe moving relative to the body at touchdown, so the loss is not trivial
    x0 = dropped_vertical(sys, dz_t=-1.0, dy_t=0.5, dy_b=0.5)
    run = Simulator(sys, SimulationOptions(horizon=0.65)).run(x0, "flight", {})
    assert run.stop_reason == "horizon"
    tds = [e for e in run.events if e.name == "touchdown"]
    assert len(tds) == 2
    m_t = sys.values["m_t"]
    i = sys.index
    for e in tds:
        loss = 0.5 * m_t * (e.x_pre[i("dy_t")] ** 2 + e.x_pre[i("dz_t")] ** 2)
        assert loss > 0
        # energy before minus after the reset, by the test's own energy function
        drop = mechanical_energy(e.x_pre, sys) - mechanical_energy(e.x_post, sys)
        # a difference of O(10 J) numbers: rounding ~1e-15 * 10 J
        assert drop == pytest.approx(loss, rel=1e-12, abs=1e-12)
        assert e.x_post[i("E_impact")] - e.x_pre[i("E_impact")] == pytest.approx(loss, rel=1e-12)
        assert e.x_post[i("dy_t")] == 0 and e.x_post[i("dz_t")] == 0 and e.x_post[i("z_t")] == 0
        # nothing else changes at touchdown (y_v belongs to the gait controller)
        keep = [k for k, n in enumerate(sys.state_names)
                if n not in ("z_t", "dy_t", "dz_t", "E_impact", "y_v")]  # fmt: skip
        assert np.array_equal(e.x_pre[keep], e.x_post[keep])
        # the toe reached the ground to the event tolerance
        assert abs(e.x_pre[i("z_t")]) < 1e-12


# ----------------------------------------------------------------------------
# 8. event location
# ----------------------------------------------------------------------------


def test_event_times_match_scipy_reference():
    """Standing scenario (controllers on): touchdown, liftoff, touchdown."""
    cr = case("standing", "reaction_wheel")
    run = cr.run
    sys = run.system
    P = run.P[0]
    v = dict(zip(sys.param_names, P))
    i = sys.index
    f = {m: ca.Function(m, [sys.X, sys.P], [sys.rhs[m]]) for m in sys.modes}

    def rhs(mode):
        return lambda t, x: np.asarray(f[mode](x, P)).ravel()

    def touchdown(t, x):
        return x[i("z_t")]

    def liftoff(t, x):
        # vertical ground force from Newton on body + wheel and the resting toe
        a = np.asarray(f["stance"](x, P)).ravel()
        return (v["m_b"] + v["m_rw"]) * (a[i("dz_b")] + v["g"]) + v["m_t"] * v["g"]

    for ev in (touchdown, liftoff):
        ev.terminal, ev.direction = True, -1
    sim_events = run.events[:3]
    assert [e.name for e in sim_events] == ["touchdown", "liftoff", "touchdown"]
    t, x = 0.0, run.X[0].copy()
    for mode, ev, sim in zip(("flight", "stance", "flight"), (touchdown, liftoff, touchdown),
                             sim_events):  # fmt: skip
        sol = solve_ivp(rhs(mode), (t, t + 1.0), x, method="DOP853", rtol=1e-12, atol=1e-12,
                        events=ev)  # fmt: skip
        assert sol.status == 1, sol.message
        t, x = float(sol.t_events[0][0]), sol.y_events[0][0].copy()
        # both integrations are accurate to ~1e-11 in state (measured: 7e-13 s)
        assert abs(sim.t - t) < 1e-9, (sim.name, sim.t - t)
        if ev is touchdown:  # the reset, written here: the toe sticks
            x[i("z_t")] = x[i("dy_t")] = x[i("dz_t")] = 0.0


def test_ballistic_apex_and_touchdown_times():
    sys = monopod("pd", "none", **{"wheel.k_p": 40.0, "wheel.k_d": 20.0})
    vz, vy = 1.0, 0.3
    # spring at rest and toe velocity = body velocity: the leg force is exactly zero
    x0 = dropped_vertical(sys, dz_b=vz, dz_t=vz, dy_b=vy, dy_t=vy, alpha=0.1, dbeta=-30.0)
    run = Simulator(sys, SimulationOptions(horizon=0.35)).run(x0, "flight", {})
    g = sys.values["g"]
    z_t0 = x0[sys.index("z_t")]
    apex = next(e for e in run.events if e.name == "apex")
    td = next(e for e in run.events if e.name == "touchdown")
    # located to event_tol 1e-13 on dz_b, g = 9.81: time error ~1e-14 s; 1e-9 s is the spec
    assert abs(apex.t - vz / g) < 1e-9, apex.t - vz / g
    # z_t0 + vz t - g t^2/2 = 0
    assert abs(td.t - (vz + math.sqrt(vz**2 + 2 * g * z_t0)) / g) < 1e-9
    assert apex.x_pre[sys.index("z_b")] == pytest.approx(x0[sys.index("z_b")] + vz**2 / (2 * g),
                                                         abs=1e-10)  # fmt: skip


def test_apex_fires_once_per_flight():
    """Regression: with an identity apex reset the located dz_b (+1.7e-33 here) stayed
    positive, the guard fell through 0 again in the first step after the restart and
    the run ended 'chattering' after 20 apexes at one instant (fixed in b4069fe)."""
    sys = monopod()
    x0 = dropped_vertical(sys, dalpha=1.0, dbeta=20.0)
    run = Simulator(sys, SimulationOptions(horizon=2.0)).run(x0, "flight", {})
    apexes = [e.t for e in run.events if e.name == "apex"]
    assert run.stop_reason == "horizon", run.stop_reason
    assert np.all(np.diff(apexes) > 0.1), apexes  # one apex per hop (hops last ~0.4 s)


def _with_simulation(problem: str, name: str, **changes):
    prob = load_problem(PROBLEMS / f"{problem}.yaml").case(name)
    return replace(prob, simulation=replace(prob.simulation, **changes))


def test_rosenbrock_in_stance_matches_erk_and_holds_the_toe_exactly():
    """standing: the stiff stance loop on rosenbrock against erk, both at 1e-12."""
    runs = {
        sm: simulate_problem(_with_simulation("standing", "reaction_wheel", reltol=1e-12,
                                              abstol=1e-12, stiff_modes=sm)).run
        for sm in ((), ("stance",))
    }  # fmt: skip
    erk, ros = runs[()], runs[("stance",)]
    assert ros.stop_reason == erk.stop_reason == "horizon"
    assert [e.name for e in ros.events] == [e.name for e in erk.events]
    # two different integrators, each accurate to ~1e-11 in state (measured: 4e-15 s, 8e-13)
    assert max(abs(a.t - b.t) for a, b in zip(ros.events, erk.events)) < 1e-9
    scale = np.maximum(1.0, np.abs(erk.X[-1]))
    assert np.max(np.abs(ros.X[-1] - erk.X[-1]) / scale) < 1e-8
    # the pinned toe is held, not integrated: exactly at rest on the ground in stance
    stance = ros.mode == ros.system.modes.index("stance")
    for n in ("z_t", "dy_t", "dz_t"):
        assert np.all(ros.column(n)[stance] == 0.0), n


def test_rosenbrock_locomotion_has_no_spurious_touchdown():
    """Regression: with the pinned toe integrated, rosenbrock's linear solves left z_t at
    +-1e-16 m at liftoff; a positive z_t armed the touchdown guard at once and the toe,
    pushed down by the flight hip PD, 'touched down' 1 ns after liftoff, then the
    monopod fell at t = 0.87 s."""
    runs = {
        sm: simulate_problem(_with_simulation("locomotion", "drag_pid", horizon=1.0, reltol=1e-8,
                                              abstol=1e-8, stiff_modes=sm)).run
        for sm in ((), ("flight", "stance"))
    }  # fmt: skip
    erk, ros = runs[()], runs[("flight", "stance")]
    assert ros.stop_reason == "horizon", ros.stop_reason
    assert [e.name for e in ros.events] == [e.name for e in erk.events]
    # at 1e-8 both locate the events to ~1e-8 s (measured 1e-10 s)
    assert max(abs(a.t - b.t) for a, b in zip(ros.events, erk.events)) < 1e-6
    flight_gaps = [b.t - a.t for a, b in zip(ros.events, ros.events[1:]) if a.name == "liftoff"]
    assert min(flight_gaps) > 0.05  # liftoff is followed by a flight, not an instant touchdown


def test_unknown_stiff_mode_is_an_error():
    sys = monopod()
    with pytest.raises(SimulationError, match="stiff mode 'stnace'"):
        Simulator(sys, SimulationOptions(horizon=1.0, stiff_modes=("stnace",)))


# ----------------------------------------------------------------------------
# 9. stop reasons
# ----------------------------------------------------------------------------


def test_fall_ends_run_without_exception():
    sys = monopod(k=10.0)  # a spring far too soft to carry 4 kg
    x0 = state(sys, z_b=sys.values["rho_0"])
    run = Simulator(sys, SimulationOptions(horizon=2.0)).run(x0, "stance", {})
    assert run.stop_reason.startswith("fall"), run.stop_reason
    assert not run.ok
    assert run.events[-1].name.startswith("fall_")
    assert run.t[-1] == run.events[-1].t < 2.0


def test_chattering_detected():
    sys = monopod()
    x0 = dropped_vertical(sys)
    opts = SimulationOptions(horizon=2.0, chatter_events=3, chatter_window=10.0)
    run = Simulator(sys, opts).run(x0, "flight", {})
    assert run.stop_reason.startswith("chattering"), run.stop_reason
    # it stops at the third event, whatever it is
    assert len(run.events) == 3
    assert run.t[-1] == run.events[-1].t


# ----------------------------------------------------------------------------
# 10. the thesis scenarios (acceptance)
# ----------------------------------------------------------------------------


def _last(run, seconds=1.0):
    return (~run.is_event) & (run.t >= run.t[-1] - seconds)


def test_standing_reaction_wheel():
    cr = case("standing", "reaction_wheel")
    run, m = cr.run, cr.metrics
    assert run.stop_reason == "horizon"
    alpha = run.column("alpha")
    # slow pole of s^2 + (20/0.013) s + 40/0.013 is -2.0 1/s: 0.09 rad e^(-2*(4 - t_td)) ~ 4e-5
    assert np.max(np.abs(alpha[run.t >= 4.0])) < 1e-4
    assert abs(m["dbeta_drift"]) < 0.1  # the wheel coasts: the residual torque is ~6e-5 N m
    assert m["phase_final"] == "stance"


def static_leg(problem) -> tuple[float, float]:
    """Hip torque holding the body still on the leg under (5.6), derived here.

    Returns (tau_hip, phi).  Static body + wheel: leg force = (0, M_B g).  Moment balance of the massless
    leg: tau = rho (e_r x F) = -rho M_B g sin(phi); axial: k (rho_0 - rho) =
    M_B g cos(phi); the hip PD: tau = -k_p (phi - phi_des).
    """
    p, hip = problem.parameters, problem.controllers["hip"]
    W = (p["m_b"] + p["m_rw"]) * p["g"]
    phi = hip["angle"]
    for _ in range(100):  # contraction: |d phi_new / d phi| ~ rho W / k_p ~ 4e-3
        rho = p["rho_0"] - W * math.cos(phi) / p["k"]
        tau = -rho * W * math.sin(phi)
        phi = hip["angle"] - tau / hip["k_p"]
    return tau, phi


@pytest.mark.parametrize("name", ["reaction_wheel", "drag_wheel"])
def test_constant_angle_body_level(name):
    run = case("constant_angle", name).run
    assert run.stop_reason == "horizon"
    alpha = run.column("alpha")[_last(run)]
    # PID poles: s^3 + (20/I_b) s^2 + (40/I_b) s + 100/I_b -> -1280, -1 +- 2j: the
    # envelope decays as e^-t; measured max 2.2e-3 rad over the last second
    assert np.max(np.abs(alpha)) < 3e-3
    # and the leg is held at -30 deg less the PD's static error tau/k_p (2.2e-3 rad)
    phi = run.outputs()["theta"][-1] + run.column("alpha")[-1]
    tau, phi_static = static_leg(case("constant_angle", name).problem)
    # the leg's own poles are fast: static to 6e-10 rad by t = 5 s (measured)
    assert phi == pytest.approx(phi_static, abs=1e-5)
    assert abs(phi_static - math.radians(-30)) > 2e-3


def test_constant_angle_reaction_wheel_spins_up_linearly():
    cr = case("constant_angle", "reaction_wheel")
    run = cr.run
    t, w = run.t[~run.is_event], run.column("dbeta")[~run.is_event]
    assert abs(w[-1] - w[0]) > 1000.0  # measured 5378 rad/s in 5 s
    first, second = t <= 2.5, t >= 2.5
    s1, s2 = np.polyfit(t[first], w[first], 1)[0], np.polyfit(t[second], w[second], 1)[0]
    # measured 1.0 %: the first half still holds the start-up transient (~1 s)
    assert s2 == pytest.approx(s1, rel=0.02)
    # steady state: alpha'' = 0, so tau_rw = -tau_hip and beta'' = -tau_hip / I_rw
    tau, _ = static_leg(cr.problem)
    last = _last(run)
    slope = np.polyfit(run.t[last], run.column("dbeta")[last], 1)[0]
    # the remaining alpha transient (~2e-3 rad, e^-t) perturbs it little (measured 4e-6)
    assert slope == pytest.approx(-tau / cr.problem.parameters["I_rw"], rel=1e-4)


def test_constant_angle_drag_wheel_speed_bounded_at_drag_equilibrium():
    cr = case("constant_angle", "drag_wheel")
    K = cr.problem.parameters["K_drag"]
    w = cr.run.column("dbeta")[-1]
    tau_rw = cr.run.outputs()["tau_rw"][-1]
    # tau_rw = K_drag sgn(w) w^2 at steady state; the wheel time constant I_rw/(2 K |w|)
    # is 0.05 s, so after 5 s the residual is the slow alpha transient (measured 2e-6)
    assert abs(w) == pytest.approx(math.sqrt(abs(tau_rw) / K), rel=0.01)
    # and against the static torque derived from the leg, not from the run (measured 9e-6)
    tau, _ = static_leg(cr.problem)
    assert w == pytest.approx(-math.sqrt(tau / K), rel=1e-4)


def test_the_drag_torque_column_is_signed_and_its_power_is_the_drag_energy():
    # tau_drag = K_drag sgn(w) w^2 with w = alpha' + beta' (the wheel against the air): the
    # integral of tau_drag*w over the run is the simulator's own E_drag, and w changes sign
    # in forward running (a magnitude |tau_drag| would integrate to 5 % less)
    cr = case("locomotion", "drag_pid")
    run = cr.run
    w = run.column("dalpha") + run.column("dbeta")
    tau = run.outputs()["tau_drag"]
    K = cr.problem.parameters["K_drag"]
    np.testing.assert_allclose(tau, K * w * np.abs(w), rtol=1e-9, atol=1e-12)
    assert (w < -1).any() and (w > 1).any()
    power = tau * w
    energy = float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(run.t)))
    assert energy == pytest.approx(cr.metrics["drag_energy"], rel=2e-3)


def pendulum_mgr(p) -> tuple[float, float]:
    """m g rho (2.4)/(2.5) and I (2.3)."""
    m = p["m_rw"] + p["m_p"]
    rho = (p["m_rw"] * p["rho_rw"] + p["m_p"] * p["rho_p"]) / m
    inertia = p["I_p"] + p["m_rw"] * p["rho_rw"] ** 2 + p["m_p"] * p["rho_p"] ** 2
    return m * p["g"] * rho, inertia


def test_pendulum_pd_upright_constant_wheel_speed():
    cr = case("pendulum", "pd")
    run = cr.run
    assert run.stop_reason == "horizon"
    last = _last(run)
    # poles -6, -8 1/s: after 9 s the 0.17 rad start has decayed by e^-54
    assert np.max(np.abs(run.column("theta")[last] - math.pi)) < 1e-9
    w = run.column("dbeta")[last]
    assert abs(w[0]) > 100.0  # the wheel did spin up
    assert np.ptp(w) < 1e-6 * abs(w[0])  # and coasts


def test_pendulum_pd_disturbed_wheel_accelerates_at_steady_rate():
    cr = case("pendulum", "pd_disturbed")
    p, c = cr.problem.parameters, cr.problem.controllers["pendulum"]
    tau_d = cr.problem.disturbance["tau_d"]
    mgr, _ = pendulum_mgr(p)
    # equilibrium of (2.9) with the PD: -k_p th + m g rho sin(th) + tau_d = 0 (th = theta - pi)
    th = tau_d / (c["k_p"] - mgr)
    for _ in range(20):  # Newton
        th -= (-c["k_p"] * th + mgr * math.sin(th) + tau_d) / (-c["k_p"] + mgr * math.cos(th))
    assert cr.run.column("theta")[-1] - math.pi == pytest.approx(th, rel=1e-6)
    # beta'' = tau/I_rw - theta'' = k_p th / I_rw: unbounded growth
    drift = cr.metrics["dbeta_drift"]
    assert drift > 10.0
    # least-squares slope of an exact ramp (transient gone by e^-48)
    assert drift == pytest.approx(c["k_p"] * th / p["I_rw"], rel=1e-6)


@pytest.mark.parametrize("name", ["pd_wheel_speed", "pd_wheel_speed_disturbed"])
def test_pendulum_wheel_speed_law_settles(name):
    cr = case("pendulum", name)
    run = cr.run
    assert run.stop_reason == "horizon"
    p, c = cr.problem.parameters, cr.problem.controllers["pendulum"]
    tau_d = cr.problem.disturbance["tau_d"]
    mgr, _ = pendulum_mgr(p)
    # equilibrium of (2.9) with (2.17): beta'' = theta'' = 0 gives tau = 0, so
    # sin(theta) = tau_d/(m g rho) and k_p th + k_w (w - w_d) = 0
    w_exact = c["w_d"] + c["k_p"] * math.asin(tau_d / mgr) / c["k_w"]
    w_lin = c["w_d"] + c["k_p"] * tau_d / (mgr * c["k_w"])
    w = run.column("dbeta")[_last(run)] + run.column("dtheta")[_last(run)]
    # slowest pole -2 1/s: the transient (peak 1400 rad/s) is down by e^-18 ~ 1.5e-8 at
    # t = 9 s, i.e. ~2e-5 rad/s (measured 3e-5)
    assert np.max(np.abs(w - w_exact)) < 1e-4
    if tau_d:
        assert w[-1] == pytest.approx(w_lin, rel=0.01)
        assert w_exact == pytest.approx(w_lin, rel=1e-6)  # asin(x) ~ x, x = 1e-3


def test_state_limit_bounds_the_mechanical_state_only():
    # constant angle with the drag wheel: in its first second |dbeta| stays below 300 rad/s
    # while the drag takes more than 300 J; a limit of 300 bounds the rates and angles, not
    # the accumulated energies
    base = simulate_problem(_with_simulation("constant_angle", "drag_wheel", horizon=1.0)).run
    lim = simulate_problem(
        _with_simulation("constant_angle", "drag_wheel", horizon=1.0, state_limit=300.0)
    ).run
    assert base.ok and lim.ok
    assert base.X[-1, base.system.index("E_drag")] > 300.0
    np.testing.assert_array_equal(lim.X, base.X)
    low = simulate_problem(
        _with_simulation("constant_angle", "drag_wheel", horizon=1.0, state_limit=50.0)
    ).run
    assert low.stop_reason.startswith("diverged by t = ") and "|dbeta| = " in low.stop_reason
    i = [low.system.index(n) for n in low.system.mechanical]
    assert np.abs(low.X[:, i]).max() <= 50.0
    # the first row beyond the limit is the one after the last kept
    t_stop = float(low.stop_reason.split("t = ")[1].split(" s")[0])
    assert base.X[np.searchsorted(base.t, t_stop), base.system.index("dbeta")] > 50.0
    assert np.abs(base.X[base.t < t_stop - 1e-9][:, i]).max() <= 50.0


def test_a_saturated_wheel_torque_turns_the_body_at_constant_acceleration():
    # in flight without hip torque, I_b alpha'' = -tau_rw.  A PD law that asks for more than
    # tau_sat applies tau_sat: alpha = alpha_0 - tau_sat t^2 / (2 I_b), while k_p alpha > tau_sat
    sat, k_p, a0 = 0.5, 100.0, 0.1
    sys = monopod("pd", "none", saturated=True, **{"wheel.k_p": k_p, "wheel.tau_sat": sat})
    x0 = dropped_vertical(sys, z_b=5.0, alpha=a0)
    run = Simulator(sys, SimulationOptions(horizon=0.1, dt=1e-3)).run(x0, "flight", {})
    assert run.stop_reason == "horizon" and not run.events
    t, alpha = run.t, run.column("alpha")
    I_b = sys.values["I_b"]
    t_sat = math.sqrt(2 * I_b * (a0 - sat / k_p) / sat)  # where k_p alpha falls to tau_sat
    on = t < t_sat - 1e-3
    assert on.sum() > 20
    np.testing.assert_allclose(alpha[on], a0 - sat * t[on] ** 2 / (2 * I_b), rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.outputs()["tau_rw"][on], sat, rtol=0, atol=1e-12)
    # afterwards the body swings through (no damping): the law as it is below the limit, the
    # limit with the law's sign above it, on every row
    tau, law = run.outputs()["tau_rw"], k_p * alpha
    below = np.abs(law) < sat
    assert below.any() and (law < -sat).any()
    np.testing.assert_allclose(tau[below], law[below], rtol=1e-14, atol=0)
    np.testing.assert_allclose(tau[~below], np.sign(law[~below]) * sat, rtol=0, atol=0)
    # the wheel takes the reaction: I_rw (alpha' + beta')' = tau_rw (no drag)
    w = run.column("dalpha") + run.column("dbeta")
    np.testing.assert_allclose(w[on], sat * t[on] / sys.values["I_rw"], rtol=1e-12, atol=1e-12)
    # without the limit the same system is unclipped: the law's torque, k_p alpha_0 at t = 0
    free = Simulator(monopod("pd", "none", **{"wheel.k_p": k_p}),
                     SimulationOptions(horizon=0.01)).run(x0, "flight", {})  # fmt: skip
    assert free.outputs()["tau_rw"][0] == pytest.approx(k_p * a0, rel=1e-14)


def test_saturated_locomotion_matches_the_scipy_peer():
    from hopper_opt.scipy_peer import PEER_STATES, simulate_peer

    prob = _with_simulation("locomotion", "drag_pid", horizon=2.0, reltol=1e-12, abstol=1e-12)
    prob = replace(prob, controllers=prob.controllers | {
        "wheel": prob.controllers["wheel"] | {"tau_sat": 5.0}})  # fmt: skip
    ours = simulate_problem(prob)
    assert ours.ok and ours.metrics["tau_rw_saturated_time"] > 0.1
    assert ours.metrics["tau_rw_peak"] == pytest.approx(5.0, rel=1e-12)
    peer = simulate_peer(prob, "DOP853", 1e-12)
    assert [e[1] for e in peer.events] == [e.name for e in ours.run.events]
    x_peer = peer.x_final
    x_ours = np.array([ours.run.X[-1, ours.run.system.index(n)] for n in PEER_STATES])
    assert np.max(np.abs(x_ours - x_peer) / np.maximum(1, np.abs(x_peer))) < 1e-7


def test_a_run_that_stops_early_keeps_no_buffer_for_the_whole_horizon():
    # the row buffers are sized for the horizon: a result of far fewer rows is a copy
    prob = load_problem(PROBLEMS / "standing.yaml",
                        ["simulation.horizon=300", "parameters.m_b=60"]).cases["reaction_wheel"]  # fmt: skip
    run = simulate_problem(prob).run
    assert run.stop_reason.startswith("fall") and len(run.t) < 1000
    for a in (run.t, run.X, run.mode, run.is_event):
        assert a.base is None or a.base.nbytes <= 2 * a.nbytes


def test_the_compiled_gait_planner_runs_the_python_planners_strides(monkeypatch):
    # The planner's compiled Newton solve (gait_compiled) against its Python solve (no
    # solver) in the closed loop: the same equations, so the same strides, apart from the
    # solvers' tolerances (~1e-10; measured over 11 strides: psi_td 9.6e-11 rad, xi_td
    # 3.6e-11, the final state 2.1e-10 relative).
    import hopper_opt.gait_loop as gait_loop

    prob = _with_simulation("locomotion", "drag_pid", horizon=3.0, reltol=1e-10, abstol=1e-10)
    solves = []

    class Counted(gait_loop.StrideSolver):
        def solve(self, *args):
            sol = super().solve(*args)
            solves.append(sol is not None)
            return sol

    monkeypatch.setattr(gait_loop, "StrideSolver", Counted)
    fast = simulate_problem(prob)
    assert len(solves) >= 10 and all(solves)  # every stride's commands by the compiled solve
    monkeypatch.setattr(gait_loop, "StrideSolver", lambda **kw: None)
    slow = simulate_problem(prob)
    assert [e.name for e in fast.run.events] == [e.name for e in slow.run.events]
    assert len(fast.strides) == len(slow.strides) >= 10
    for a, b in zip(fast.strides, slow.strides):
        assert a["psi_td"] == pytest.approx(b["psi_td"], abs=1e-9)
        assert a["xi_td"] == pytest.approx(b["xi_td"], abs=1e-9)
    scale = np.maximum(1.0, np.abs(slow.run.X[-1]))
    assert np.max(np.abs(fast.run.X[-1] - slow.run.X[-1]) / scale) < 1e-7
