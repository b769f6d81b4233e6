"""Physical invariants the simulator must keep, beyond those of tests/unit/test_simulate.py.

Already there (not repeated): monopod energy plus impact losses conserved through hops
at reltol 1e-10 (1e-8); the energy balance with the controllers on for the standing and
constant-angle scenarios (1e-6 of the throughput); the body + wheel angular momentum
without hip torque; the touchdown reset removing exactly the toe's kinetic energy.

Here: conservation to 1e-9 relative with damping, drag and every torque off (monopod
through touchdowns and liftoffs, and the free pendulum); the energy balance of the gait
controller in the loop (its stance law (3.18), its virtual-toe reset and its stride
commands changing the parameters at each apex); the pendulum's balance
E - E0 = W_motor + W_dist; the drag wheel's closed-form spin-down; and what the contact
model asks of the ground (the statics of the constant-angle start); and SLIP-T's stance
(3.5): its power balance with the hip torque and damper, its central-force momentum.  Every energy and
closed form is written here, not taken from the package.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hopper_opt.closed_loop import HybridSystem, monopod_system, pendulum_system
from hopper_opt.problem import load_problem
from hopper_opt.runner import parameter_values, simulate_problem
from hopper_opt.simulate import SimulationOptions, Simulator

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
TIGHT = {"reltol": 1e-12, "abstol": 1e-12}

# Table 5.1 with every gain zero; d = K_drag = 0 (conservative) unless overridden
TABLE_5_1 = {"g": 9.81, "k": 15000.0, "d": 0.0, "m_rw": 1.0, "m_b": 2.0, "m_t": 0.2,
             "I_rw": 0.004, "I_b": 0.0156, "rho_0": 0.3, "K_drag": 0.0}  # fmt: skip


def monopod(wheel="none", hip="none", **values) -> HybridSystem:
    sys = monopod_system(wheel, hip)
    return replace(sys, values=dict.fromkeys(sys.param_names, 0.0) | TABLE_5_1 | values)


def state(sys: HybridSystem, **kw) -> np.ndarray:
    return sys.state_vector(kw)


def values_of(run) -> dict[str, float]:
    """The run's parameter values (its first row: the physical ones never change)."""
    return dict(zip(run.system.param_names, run.P[0]))


def monopod_energy(run) -> np.ndarray:
    """Kinetic + gravity + spring [J] per row, written from the states."""
    v, c = values_of(run), run.column
    M_B = v["m_b"] + v["m_rw"]
    rho = np.hypot(c("y_b") - c("y_t"), c("z_b") - c("z_t"))
    return (
        0.5 * M_B * (c("dy_b") ** 2 + c("dz_b") ** 2)
        + 0.5 * v["I_b"] * c("dalpha") ** 2
        + 0.5 * v["I_rw"] * (c("dalpha") + c("dbeta")) ** 2
        + 0.5 * v["m_t"] * (c("dy_t") ** 2 + c("dz_t") ** 2)
        + M_B * v["g"] * c("z_b")
        + v["m_t"] * v["g"] * c("z_t")
        + 0.5 * v["k"] * (rho - v["rho_0"]) ** 2
    )


def pendulum_energy(run) -> np.ndarray:
    """(2.2)-(2.4) written here: wheel spin on its absolute rate, pendulum + wheel swing."""
    v, c = values_of(run), run.column
    m = v["m_rw"] + v["m_p"]
    rho = (v["m_rw"] * v["rho_rw"] + v["m_p"] * v["rho_p"]) / m
    inertia = v["I_p"] + v["m_rw"] * v["rho_rw"] ** 2 + v["m_p"] * v["rho_p"] ** 2
    return (
        0.5 * v["I_rw"] * (c("dtheta") + c("dbeta")) ** 2
        + 0.5 * inertia * c("dtheta") ** 2
        + m * v["g"] * rho * (1 - np.cos(c("theta")))
    )


def pendulum(law: str, problem_case: str = "pd", **values) -> HybridSystem:
    prob = load_problem(PROBLEMS / "pendulum.yaml").case(problem_case)
    return replace(pendulum_system(law), values=parameter_values(prob) | values)


# ----------------------------------------------------------------------------
# conservation with everything off
# ----------------------------------------------------------------------------


def test_monopod_energy_conserved_to_1e9_through_contacts():
    """Forward hops with the leg tilted and the body and wheel spinning, until it tips over.

    At the default reltol 1e-10 the drift is 8.5e-10 (too close to 1e-9); at 1e-12,
    used here, it is 1e-11.
    """
    sys = monopod()
    rho_0, phi, z = TABLE_5_1["rho_0"], 0.15, 0.35
    x0 = state(sys, z_b=z, y_t=rho_0 * math.sin(phi), z_t=z - rho_0 * math.cos(phi),
               dy_b=0.8, dy_t=0.8, dz_t=0.3, alpha=0.2, dalpha=1.5, dbeta=-40.0)  # fmt: skip
    run = Simulator(sys, SimulationOptions(horizon=2.0, **TIGHT)).run(x0, "flight", {})
    names = [e.name for e in run.events]
    assert names.count("touchdown") >= 2 and names.count("liftoff") >= 1, names
    E = monopod_energy(run) + run.column("E_impact")  # the toe's impacts, booked
    drift = np.max(np.abs(E - E[0])) / E[0]
    assert drift < 1e-9, drift
    assert run.column("E_impact")[-1] > 1e6 * drift * E[0]  # the impacts are not negligible


def test_pendulum_energy_conserved_to_1e9():
    """Free swing (no motor, no disturbance) through large angles with the wheel spinning.

    At reltol 1e-10 the drift over 10 s is 2.4e-10; at 1e-12, used here, 3.7e-12.
    """
    sys = pendulum("none", tau_d=0.0)
    x0 = state(sys, theta=2.5, dbeta=30.0)
    run = Simulator(sys, SimulationOptions(horizon=10.0, **TIGHT)).run(x0, "free", {})
    E = pendulum_energy(run)
    assert np.ptp(run.column("theta")) > 4.0  # it swings through +-2.5 rad
    drift = np.max(np.abs(E - E[0])) / E[0]
    assert drift < 1e-9, drift


# ----------------------------------------------------------------------------
# energy balances with the inputs on
# ----------------------------------------------------------------------------


def test_gait_energy_balance_closes():
    """Forward running under the gait controller, drag wheel PID: every account in play."""
    prob = load_problem(PROBLEMS / "locomotion.yaml", ["simulation.horizon=2"]).case("drag_pid")
    run = simulate_problem(prob).run
    assert run.stop_reason == "horizon"
    assert sum(e.name == "apex" for e in run.events) >= 3
    c = run.column
    # the stride commands change at every apex: the parameters are not constant
    assert len({tuple(p) for p in run.P}) > 2
    E = monopod_energy(run)
    accounts = c("W_hip") + c("W_rw") - c("E_damper") - c("E_drag") - c("E_impact")
    throughput = np.max(
        np.abs(c("W_hip")) + np.abs(c("W_rw")) + c("E_damper") + c("E_drag") + c("E_impact")
    )
    for acct in ("W_hip", "W_rw", "E_damper", "E_drag", "E_impact"):
        assert np.max(np.abs(c(acct))) > 1.0, acct
    residual = np.max(np.abs((E - E[0]) - accounts)) / throughput
    assert residual < 1e-6, residual  # measured 1.4e-11


@pytest.mark.parametrize("case", ["pd_disturbed", "pd_wheel_speed_disturbed"])
def test_pendulum_energy_balance(case):
    """E(t) - E(0) = W_motor + W_dist: the motor's tau*beta' and the disturbance's tau_d*theta'."""
    cr = simulate_problem(load_problem(PROBLEMS / "pendulum.yaml").case(case))
    run = cr.run
    assert run.stop_reason == "horizon"
    W_m, W_d = run.column("W_motor"), run.column("W_dist")
    E = pendulum_energy(run)
    throughput = np.max(np.abs(W_m)) + np.max(np.abs(W_d))
    residual = np.max(np.abs((E - E[0]) - (W_m + W_d))) / throughput
    assert residual < 1e-6, residual  # measured 1.5e-11, 3.4e-11
    # a constant torque's work is tau_d times the angle it turned through
    tau_d = cr.problem.disturbance["tau_d"]
    theta = run.column("theta")
    assert W_d == pytest.approx(tau_d * (theta - theta[0]), rel=1e-9, abs=1e-12 * throughput)


def test_disturbance_work_alone_balances():
    """No motor: the whole energy change is the disturbance's work, tau_d*(theta - theta0)."""
    tau_d = 0.05
    sys = pendulum("none", tau_d=tau_d)
    x0 = state(sys, theta=1.0, dtheta=-2.0, dbeta=5.0)
    run = Simulator(sys, SimulationOptions(horizon=5.0, **TIGHT)).run(x0, "free", {})
    E, theta = pendulum_energy(run), run.column("theta")
    assert np.all(run.column("W_motor") == 0)
    W = tau_d * (theta - theta[0])
    assert np.max(np.abs(W)) > 0.05  # against E ~ 2 J: the test would see it missing
    assert np.max(np.abs(E - E[0] - W)) < 1e-9 * np.max(np.abs(E))


# ----------------------------------------------------------------------------
# the drag wheel alone
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("omega, w0", [(3.0, 200.0), (3.0, -150.0), (-5.0, 2.0)])
def test_drag_wheel_spin_down_closed_form(omega, w0):
    """No motor and no hip torque: alpha'' = 0 and I_rw (alpha'' + beta'') = -K sgn(W) W^2.

    The drag acts on the wheel's absolute rate W = alpha' + beta', its rate against
    the air.  With the body's rate alpha' = Omega constant, W decays as
    W(t) = W0/(1 + K|W0| t/I_rw), W0 = Omega + w0, so beta' = W - Omega and
    beta(t) = sgn(W0) (I_rw/K) ln(1 + K|W0| t/I_rw) - Omega t, and the drag's work is
    the drop of the wheel's kinetic energy, E_drag = I_rw/2 (W0^2 - W^2) >= 0.  The
    last case turns the wheel against the body (W0 = -3 rad/s): the drag slows the
    wheel's absolute rate while its speed relative to the body grows from 2 to ~5
    rad/s.  Flight, ballistic (leg at rest length, toe moving with the body), falling
    from 6 m: no event in 1 s.
    """
    K, I = 4e-4, TABLE_5_1["I_rw"]
    sys = monopod(d=100.0, K_drag=K)
    rho_0 = TABLE_5_1["rho_0"]
    x0 = state(sys, z_b=6.0, z_t=6.0 - rho_0, dz_b=-0.1, dz_t=-0.1, dy_b=0.5, dy_t=0.5,
               dalpha=omega, dbeta=w0)  # fmt: skip
    run = Simulator(sys, SimulationOptions(horizon=1.0, **TIGHT)).run(x0, "flight", {})
    assert run.stop_reason == "horizon" and run.events == []
    t = run.t
    W0 = omega + w0
    a = K * abs(W0) / I
    W = W0 / (1 + a * t)
    beta = math.copysign(I / K, W0) * np.log1p(a * t) - omega * t
    if abs(W0) > 100:
        assert W[-1] / W0 < 0.1  # a real spin-down: 203 rad/s -> 9.5 rad/s within the second
    assert np.max(np.abs(run.column("dbeta") - (W - omega))) < 1e-9 * abs(W0)
    assert np.max(np.abs(run.column("beta") - beta)) < 1e-9 * np.max(np.abs(beta))
    # the body does not feel the drag (the air takes its reaction, (5.2))
    assert np.max(np.abs(run.column("dalpha") - omega)) < 1e-12 * abs(omega)
    E_drag = 0.5 * I * (W0**2 - W**2)
    assert np.all(np.diff(run.column("E_drag")) >= 0)  # the drag only ever takes energy
    assert np.max(np.abs(run.column("E_drag") - E_drag)) < 1e-9 * E_drag[-1]


# ----------------------------------------------------------------------------
# what the flight/stance contact model asks of the ground
# ----------------------------------------------------------------------------


def test_ground_pull_of_the_constant_angle_start_is_the_hip_kick_statics():
    """At the constant-angle start everything is at rest, so the leg force on the body
    is F_s e_r - (tau/rho) e_perp with F_s = -k (rho - rho_0) (the spring 1e-5 m from
    its rest length, no damping), e_r = (-sin phi, cos phi), e_perp = (cos phi, sin phi),
    and the pinned toe's statics give F_z^ground = m_t g + F_s cos(phi) - (tau/rho)
    sin(phi), tau = -k_p (phi - phi_des) (5.6): a pull of ~450 N, which metrics.json
    reports as ``ground_pull_peak``."""
    prob = load_problem(PROBLEMS / "constant_angle.yaml", ["simulation.horizon=0.05"])
    case = prob.case("drag_wheel")
    res = simulate_problem(case)
    s0, p = case.initial_state, case.parameters
    ly, lz = s0["y_t"] - s0["y_b"], s0["z_t"] - s0["z_b"]
    rho, phi = math.hypot(ly, lz), math.atan2(ly, -lz)
    hip = case.controllers["hip"]
    tau = -hip["k_p"] * (phi - hip["angle"])
    F_s = -p["k"] * (rho - p["rho_0"])
    F_gz = p["m_t"] * p["g"] + F_s * math.cos(phi) - tau / rho * math.sin(phi)
    assert F_gz < -400
    assert res.metrics["ground_pull_peak"] == pytest.approx(-F_gz, rel=1e-9)
    assert 0 < res.metrics["ground_pull_time"] < 0.01
    assert res.metrics["toe_below_ground_peak"] == 0.0  # the toe never leaves the ground


def test_toe_dips_below_the_ground_after_liftoff_in_forward_running():
    """After liftoff the flight PD swings the leg forward (a behind-angled leg of fixed
    length lowers its toe as it turns), and a touchdown guard that starts at 0 cannot
    see the toe go down: the dip is reported, and it stays sub-millimetre."""
    prob = load_problem(PROBLEMS / "locomotion.yaml", ["simulation.horizon=1"])
    res = simulate_problem(prob.case("drag_pid"))
    run = res.run
    stance = run.mode == run.system.modes.index("stance")
    z_t = run.column("z_t")
    assert np.all(z_t[stance] == 0.0)
    assert 1e-4 < res.metrics["toe_below_ground_peak"] < 1e-3
    assert res.metrics["ground_pull_peak"] == 0.0  # the gait's stances only push


@pytest.mark.parametrize("tau, d, g", [(0.0, 0.0, 9.81), (0.8, 72.0, 9.81), (0.0, 0.0, 0.0)])
def test_slipt_stance_power_balance_and_momentum(tau, d, g):
    """SLIP-T in stance (3.5), toe pinned: the body's energy m v^2/2 + m g z + k (rho -
    rho_0)^2/2 changes by the hip torque's work int tau phi' dt less the damper's
    int d rho'^2 dt (the torque acts between the pinned leg and the body: F . v = tau phi');
    without torque and gravity the force is central, so the angular momentum about the toe
    is conserved.  Written here from the mechanics, integrated by CVODES at 1e-12."""
    import casadi as ca

    from hopper_opt.models import SlipT

    m = SlipT.build()
    vals = {"g": g, "k": 12000.0, "d": d, "m_b": 6.0, "m_t": 0.2, "rho_0": 0.19}
    p = ca.DM([vals[n] for n in m.params])
    x = m.x
    f = ca.substitute(m.rhs("stance"), ca.vertcat(m.p, m.tau), ca.vertcat(p, tau))
    ly, lz = x[2] - x[0], x[3] - x[1]
    rho = ca.sqrt(ly**2 + lz**2)
    drho = (ly * (x[6] - x[4]) + lz * (x[7] - x[5])) / rho
    dphi = (-lz * (x[6] - x[4]) + ly * (x[7] - x[5])) / rho**2
    power = tau * dphi - d * drho**2
    W = ca.SX.sym("W")
    F = ca.integrator("stance", "cvodes", {"x": ca.vertcat(x, W), "ode": ca.vertcat(f, power)},
                      0.0, 0.04, {"abstol": 1e-12, "reltol": 1e-12})  # fmt: skip
    # touchdown at 30 deg behind the body, moving forward and down: the spring compresses
    x0 = [-0.095, 0.1645, 0.0, 0.0, 1.2, -0.6, 0.0, 0.0, 0.0]
    xf = np.asarray(F(x0=x0)["xf"]).ravel()

    def energy(s):
        r = math.hypot(s[2] - s[0], s[3] - s[1])
        return 3.0 * (s[4] ** 2 + s[5] ** 2) + 6.0 * g * s[1] + 6000.0 * (r - 0.19) ** 2

    def momentum(s):  # about the toe, per unit mass
        return (s[0] - s[2]) * s[5] - (s[1] - s[3]) * s[4]

    e0, e1 = energy(x0), energy(xf)
    r1 = math.hypot(xf[2] - xf[0], xf[3] - xf[1])
    assert r1 < 0.19 and abs(xf[2]) < 1e-15 and abs(xf[3]) < 1e-15  # compressed; toe pinned
    assert abs(e1 - e0 - xf[8]) <= 1e-9 * max(abs(e0), abs(xf[8]), 1.0)
    if tau == 0.0 and d == 0.0 and g == 0.0:
        assert momentum(xf) == pytest.approx(momentum(x0), rel=1e-9)
