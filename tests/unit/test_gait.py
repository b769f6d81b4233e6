"""Tests of the gait-level (apex) planner, hopper_opt.gait (thesis Sec. 3.2).

Every truth here is produced independently of the code under test: closed-form
kinematics written out in the test, or scipy's solve_ivp on the equations of
motion written out in the test (the SLIP and SLIP-T stance, and a small SLIP-T
hopper for the closed loop).  Each tolerance carries its reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hopper_opt import gait
from hopper_opt.gait import (
    GaitController,
    Scaling,
    apex_to_touchdown,
    geyer_stance_map,
    hip_work,
    liftoff_to_apex,
    neutral_angle,
    polar_from_cartesian,
    predict_apex,
    slipt_stance_map,
    solve_xi_td,
    stance_hip_torque,
    touchdown_angle,
    virtual_toe_y,
)

# Table 4.5 locomotion scenario (m = m_b + m_rw), NOTES: rho_0 = 0.19 m, targets 0.23 m, 1.5 m/s.
M, M_T, K_SI, D_SI, RHO0, G = 7.0, 0.2, 12000.0, 72.0, 0.19, 9.81
Z_TARGET, V_TARGET = 0.23, 1.5
KAPPA = K_SI * RHO0 / (M * G)  # 33.20, written out independently of Scaling
LAM = math.sqrt(RHO0 / G)
C_DAMP = D_SI * RHO0 / (LAM * M * G)  # 1.431


# ----------------------------------------------------------------------------
# Independent simulators (dimensionless stance; SI hopper)
# ----------------------------------------------------------------------------


def _stance_sim(kappa, c, body, vel, y_toe, y_v=None, rtol=1e-10):
    """Toe pinned at (y_toe, 0); body point mass; spring kappa, damper c; (3.18) torque about
    the virtual toe y_v (no torque if y_v is None).  Liftoff when the vertical leg force on
    the body falls to zero.  Returns liftoff time, state, hip work and damper loss."""

    def leg(s):
        y, z, vy, vz = s[:4]
        rho = math.hypot(y - y_toe, z)
        e_r = np.array([y - y_toe, z]) / rho
        phi = math.atan2(y_toe - y, z)
        e_p = np.array([math.cos(phi), math.sin(phi)])
        rho_dot = e_r @ np.array([vy, vz])
        f_s = -kappa * (rho - 1.0) - c * rho_dot
        tau = 0.0 if y_v is None else rho * f_s * math.tan(math.atan2(y_v - y, z) - phi)
        phi_dot = -(e_p @ np.array([vy, vz])) / rho
        return f_s * e_r - (tau / rho) * e_p, tau * phi_dot, c * rho_dot**2

    def rhs(t, s):
        f, p_hip, p_loss = leg(s)
        return [s[2], s[3], f[0], f[1] - 1.0, p_hip, p_loss]

    def liftoff(t, s):
        return leg(s)[0][1]

    liftoff.terminal, liftoff.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 5.0), [*body, *vel, 0.0, 0.0], rtol=rtol, atol=1e-12, events=liftoff)
    assert sol.status == 1, sol.message
    s = sol.y_events[0][0]
    return sol.t_events[0][0], s[:4], s[4], s[5]


def _hopper_stride(apex, cmd):
    """One SI stride of a SLIP-T hopper (point-mass body M, massless leg, toe mass ignored):
    flight with the leg set to theta_td until the toe touches the ground, stance with the toe
    pinned, spring+damper and the (3.18) torque about the virtual toe, flight to the apex.
    Returns the next apex (y, z, dy, dz) and the hip work [J]."""
    flight = lambda t, s: [s[2], s[3], 0.0, -G]  # noqa: E731
    touch = lambda t, s: s[1] - RHO0 * math.cos(cmd.theta_td)  # noqa: E731
    touch.terminal, touch.direction = True, -1
    sol = solve_ivp(flight, (0.0, 2.0), apex, rtol=1e-11, atol=1e-12, events=touch)
    assert sol.status == 1
    td = sol.y_events[0][0]
    y_toe = td[0] + RHO0 * math.sin(cmd.theta_td)
    y_v = td[0] + td[1] * math.tan(cmd.psi_td)

    def leg(s):
        rho = math.hypot(s[0] - y_toe, s[1])
        e_r = np.array([s[0] - y_toe, s[1]]) / rho
        phi = math.atan2(y_toe - s[0], s[1])
        e_p = np.array([math.cos(phi), math.sin(phi)])
        f_s = -K_SI * (rho - RHO0) - D_SI * (e_r @ s[2:4])
        tau = rho * f_s * math.tan(math.atan2(y_v - s[0], s[1]) - phi)
        return f_s * e_r - (tau / rho) * e_p, tau * (-(e_p @ s[2:4]) / rho)

    def stance(t, s):
        f, p_hip = leg(s)
        return [s[2], s[3], f[0] / M, f[1] / M - G, p_hip]

    lift = lambda t, s: leg(s)[0][1]  # noqa: E731
    lift.terminal, lift.direction = True, -1
    sol = solve_ivp(stance, (0.0, 1.0), [*td, 0.0], rtol=1e-10, atol=1e-12, events=lift)
    assert sol.status == 1
    lo = sol.y_events[0][0]
    top = lambda t, s: s[3]  # noqa: E731
    top.terminal, top.direction = True, -1
    sol = solve_ivp(flight, (0.0, 2.0), lo[:4], rtol=1e-11, atol=1e-12, events=top)
    assert sol.status == 1, "no apex after liftoff"
    return sol.y_events[0][0], lo[4]


def _touchdown(za, vy, psi, xi):
    """Touchdown state after an apex (za, vy) with commands (psi, xi): written out here."""
    theta = math.copysign(math.acos(xi * math.cos(psi)), psi)
    h = math.cos(theta)
    return theta, h, -math.sqrt(2.0 * (za - h))


# ----------------------------------------------------------------------------
# Scaling (Table 3.4)
# ----------------------------------------------------------------------------


def test_scaling_matches_table_3_4():
    s = Scaling(M, RHO0, G)
    assert s.kappa(K_SI) == pytest.approx(33.2022, abs=1e-4)  # 2280/68.67 by hand
    assert s.lam == pytest.approx(LAM, rel=1e-14)  # same formula, round-off only
    assert s.c(D_SI) == pytest.approx(C_DAMP, rel=1e-14)  # same formula, round-off only
    # c must make c*rho_bar' equal d*rho'/(m g) with rho_bar' = d(rho/rho_0)/d(t/lambda).
    rho_dot = -0.83  # m/s
    rho_bar_dot = rho_dot * LAM / RHO0
    assert s.c(D_SI) * rho_bar_dot == pytest.approx(D_SI * rho_dot / (M * G), rel=1e-13)
    assert s.kappa(K_SI) * 0.1 == pytest.approx(K_SI * 0.1 * RHO0 / (M * G), rel=1e-13)


def test_scaling_round_trips():
    s = Scaling(M, RHO0, G)
    for f, inv, x in [
        (s.time, s.time_si, 0.37),
        (s.length, s.length_si, 0.23),
        (s.speed, s.speed_si, 1.5),
        (s.energy, s.energy_si, 12.0),
        (s.kappa, s.k_from_kappa, K_SI),
        (s.c, s.d_from_c, D_SI),
    ]:
        assert inv(f(x)) == pytest.approx(x, rel=1e-13)  # round-off only
    # energy unit: m g z + m v^2/2 [J] -> z/rho_0 + v_bar^2/2
    e_si = M * G * 0.23 + 0.5 * M * 1.5**2
    assert s.energy(e_si) == pytest.approx(
        0.23 / RHO0 + 0.5 * (1.5 / math.sqrt(G * RHO0)) ** 2, rel=1e-13
    )
    with pytest.raises(ValueError):
        Scaling(0.0, RHO0, G)
    with pytest.raises(ValueError):
        s.c(-1.0)


# ----------------------------------------------------------------------------
# Geometry helpers
# ----------------------------------------------------------------------------


def test_touchdown_angle_sign_and_geometry():
    for psi, xi in [(0.3, 0.97), (-0.3, 0.97), (0.05, 1.0), (-0.6, 0.85)]:
        theta = touchdown_angle(psi, xi)
        assert math.copysign(1.0, theta) == math.copysign(1.0, psi)
        # Body at the virtual-leg height xi*cos(psi); the rest-length leg at theta reaches z = 0.
        assert math.cos(theta) == pytest.approx(xi * math.cos(psi), abs=1e-14)  # round-off
        # Forward lean: physical toe at least as far ahead as the virtual toe (xi <= 1).
        assert abs(math.sin(theta)) >= abs(xi * math.sin(psi)) - 1e-15
    with pytest.raises(ValueError):
        touchdown_angle(0.0, 1.2)
    # Arrays take the numpy branch, floats the math one: the same numbers (round-off).
    psi, xi = np.array([0.3, -0.3, 0.0, -0.6]), np.array([0.97, 0.97, 1.0, 0.85])
    expected = [touchdown_angle(float(p), float(x)) for p, x in zip(psi, xi)]
    np.testing.assert_allclose(touchdown_angle(psi, xi), expected, rtol=0, atol=1e-15)


def test_virtual_toe_placement():
    y_b, z_b, psi = 0.4, 0.93, 0.27
    y_v = virtual_toe_y(y_b, z_b, psi)
    xi = z_b / math.cos(psi)
    # v - body = xi*(sin psi, -cos psi) with v on the ground.
    assert y_v - y_b == pytest.approx(xi * math.sin(psi), abs=1e-15)  # round-off
    assert z_b - xi * math.cos(psi) == pytest.approx(0.0, abs=1e-15)  # round-off


def test_stance_torque_makes_leg_force_point_along_virtual_leg():
    rng = np.random.default_rng(1)
    for _ in range(500):
        rho, phi = rng.uniform(0.6, 1.0), rng.uniform(-0.8, 0.8)
        psi, f_s = phi + rng.uniform(-0.4, 0.4), rng.uniform(-5.0, 50.0)
        tau = float(stance_hip_torque(rho, phi, psi, f_s))
        e_r = np.array([-math.sin(phi), math.cos(phi)])  # (body - toe)/rho from toe - body
        e_p = np.array([math.cos(phi), math.sin(phi)])
        force = f_s * e_r - (tau / rho) * e_p
        u = np.array([-math.sin(psi), math.cos(psi)])  # (body - virtual toe)/xi
        cross = force[0] * u[1] - force[1] * u[0]
        assert abs(cross) <= 1e-12 * max(1.0, np.linalg.norm(force))  # parallel up to round-off
        assert force @ u == pytest.approx(f_s / math.cos(psi - phi), rel=1e-12, abs=1e-12)


# ----------------------------------------------------------------------------
# Ballistic maps
# ----------------------------------------------------------------------------


def test_apex_to_touchdown_against_parabola_and_ode():
    za, vy, dz0, h = 0.266, 1.2281, 0.05, 0.17
    fl = apex_to_touchdown(za, vy, h, dz_apex=dz0, g=G)
    # analytic parabola z(t) = za + dz0 t - g t^2/2
    assert za + dz0 * fl.t - 0.5 * G * fl.t**2 == pytest.approx(h, abs=1e-13)  # round-off
    assert fl.dz == pytest.approx(dz0 - G * fl.t, abs=1e-13)  # round-off
    assert fl.dz < 0
    ev = lambda t, s: s[1] - h  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(
        lambda t, s: [s[2], s[3], 0.0, -G],
        (0, 2),
        [0, za, vy, dz0],
        events=ev,
        rtol=1e-12,
        atol=1e-13,
    )
    assert fl.t == pytest.approx(sol.t_events[0][0], abs=1e-9)  # event location accuracy
    assert fl.y_travel == pytest.approx(sol.y_events[0][0][0], abs=1e-9)
    with pytest.raises(ValueError):
        apex_to_touchdown(0.1, 1.0, 0.2, g=G)


def test_liftoff_to_apex_against_ode():
    z0, vy, vz = 0.18, 1.4, 0.9
    ap = liftoff_to_apex(z0, vy, vz, g=G)
    ev = lambda t, s: s[3]  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(
        lambda t, s: [s[2], s[3], 0.0, -G],
        (0, 2),
        [0, z0, vy, vz],
        events=ev,
        rtol=1e-12,
        atol=1e-13,
    )
    assert ap.t == pytest.approx(sol.t_events[0][0], abs=1e-9)  # event location accuracy
    assert ap.z == pytest.approx(sol.y_events[0][0][1], abs=1e-9)
    assert ap.dy == vy and ap.dz == 0.0
    with pytest.raises(ValueError):
        liftoff_to_apex(z0, vy, -0.1)


# ----------------------------------------------------------------------------
# Geyer's map against the passive SLIP
# ----------------------------------------------------------------------------


def _geyer_vs_slip(kappa, psi_deg, za, vy):
    psi = math.radians(psi_deg)
    h = math.cos(psi)
    vz = -math.sqrt(2.0 * (za - h))
    t_true, s, _, _ = _stance_sim(kappa, 0.0, (0.0, h), (vy, vz), math.sin(psi))
    _, psi_true, _, _ = polar_from_cartesian(s[0] - math.sin(psi), s[1], s[2], s[3])
    gm = geyer_stance_map(kappa, *polar_from_cartesian(-math.sin(psi), h, vy, vz))
    energy = h + 0.5 * (vy * vy + vz * vz)
    return gm, t_true, psi_true, math.hypot(s[2], s[3]), energy


@pytest.mark.parametrize("kappa", [20.0, 35.0])
@pytest.mark.parametrize("psi_deg", [10.0, 15.0, 20.0, 25.0])
@pytest.mark.parametrize("za,vy", [(1.2, 1.0), (1.3, 0.9)])
def test_geyer_map_against_passive_slip(kappa, psi_deg, za, vy):
    gm, t_true, psi_true, v_true, energy = _geyer_vs_slip(kappa, psi_deg, za, vy)
    # Geyer linearises the radial dynamics about rest length: stance time error grows with the
    # compression (up to ~3.2 % at kappa = 20, psi = 10 deg); 4 % bounds the grid.
    assert gm.t_stance == pytest.approx(t_true, rel=0.04)
    # The gravity torque about the toe is neglected: the liftoff angle is off by up to
    # 0.045 rad on this grid (worst at the most asymmetric stances, psi = 25 deg).
    assert gm.psi_lo == pytest.approx(psi_true, abs=0.05)
    # Geyer's radial gravity ignores the height change td -> lo, so its liftoff speed is the
    # touchdown speed: up to 9.5 % off here.
    assert gm.speed_lo == pytest.approx(v_true, rel=0.10)
    # With the energy restored (what the planner does) the speed error is the height error
    # of the predicted liftoff point only: 2 %.
    assert math.sqrt(2.0 * (energy - gm.z_lo)) == pytest.approx(v_true, rel=0.02)
    # Radial form of b: the solution passes through the touchdown state.
    w, a, b = gm.omega0, gm.a, gm.b
    assert 1 + a + b * math.sin(w * gm.t_td) == pytest.approx(
        1.0, abs=1e-12
    )  # xi_td = 1, round-off
    assert gm.t_td < gm.t_bottom < gm.t_lo


def test_geyer_error_shrinks_with_compression():
    errs = []
    for kappa in (20.0, 35.0, 80.0):
        gm, t_true, psi_true, _, _ = _geyer_vs_slip(kappa, 10.0, 1.2, 1.0)
        errs.append((abs(gm.t_stance / t_true - 1.0), abs(gm.psi_lo - psi_true), gm.b - gm.a))
    for (e_t0, e_p0, c0), (e_t1, e_p1, c1) in zip(errs[:-1], errs[1:]):
        assert c1 < c0  # stiffer leg: smaller peak compression b - a
        assert e_t1 < 0.5 * e_t0  # measured ratios 0.29, 0.05
        assert e_p1 < 0.5 * e_p0  # measured ratios 0.39, 0.00


def test_slipt_map_is_geyer_when_the_legs_coincide():
    # xi_td = 1, no damping: physical and virtual leg coincide and the model is (3.23).
    psi, za, vy = 0.25, 1.25, 1.0
    vz = -math.sqrt(2.0 * (za - math.cos(psi)))
    st = slipt_stance_map(KAPPA, psi, 1.0, vy, vz)
    gm = geyer_stance_map(KAPPA, *polar_from_cartesian(-math.sin(psi), math.cos(psi), vy, vz))
    assert st.t_stance == pytest.approx(gm.t_stance, rel=1e-9)  # root-finder tolerance
    assert st.psi_lo == pytest.approx(gm.psi_lo, abs=1e-9)
    assert st.xi_lo == pytest.approx(1.0, abs=1e-9)
    assert st.vy_lo == pytest.approx(gm.vy_lo, abs=1e-8)
    assert abs(st.hip_work) < 1e-12


# ----------------------------------------------------------------------------
# Hip work model against the SLIP-T stance
# ----------------------------------------------------------------------------


def _slipt_truth(psi_deg, xi, c, za=1.25, vy=1.0):
    psi = math.radians(psi_deg)
    theta, h, vz = _touchdown(za, vy, psi, xi)
    t, s, w, loss = _stance_sim(KAPPA, c, (0.0, h), (vy, vz), math.sin(theta), h * math.tan(psi))
    return t, s, w, loss


@pytest.mark.parametrize("c", [0.0, C_DAMP])
@pytest.mark.parametrize("psi_deg", [10.0, 15.0, 20.0])
@pytest.mark.parametrize("xi", [0.99, 0.97, 0.95])
def test_hip_work_model_against_slipt_stance(c, psi_deg, xi):
    t_true, _, w_true, loss_true = _slipt_truth(psi_deg, xi, c)
    w_model = hip_work(KAPPA, math.radians(psi_deg), xi, 1.25, 1.0, c=c)
    # The model neglects the gravity torque about the virtual toe: it overestimates the hip
    # work by 2-9 % near the neutral angle (~14 deg here) and by up to 13 % at 20 deg.
    tol = 0.10 if psi_deg <= 15.0 else 0.15
    assert w_model == pytest.approx(w_true, rel=tol)
    if c > 0:
        st = slipt_stance_map(
            KAPPA,
            math.radians(psi_deg),
            xi,
            1.0,
            _touchdown(1.25, 1.0, math.radians(psi_deg), xi)[2],
            c,
        )
        # Damper loss c*int rho'^2 along the approximate stance: measured within 3.5 %.
        assert c * st.rate_integral == pytest.approx(loss_true, rel=0.05)
        assert st.t_stance == pytest.approx(t_true, rel=0.03)  # stance time: measured <= 2 %


def test_stance_time_guess_does_not_change_the_stance():
    # t_guess only starts the liftoff solve (Newton) elsewhere; it must give the root of the
    # scan: equal to the root-finder tolerance (1e-13 in t) for guesses up to 20 % off.
    for psi_deg in (5.0, 10.0, 15.0, 25.0):
        for xi in (0.8, 0.9, 0.97, 1.0):
            for c in (0.0, C_DAMP):
                psi = math.radians(psi_deg)
                vz = _touchdown(1.25, 1.0, psi, xi)[2]
                try:
                    ref = slipt_stance_map(KAPPA, psi, xi, 1.0, vz, c)
                except ValueError:  # no stance from the scan: none from a guess either
                    for guess in (0.3, 0.5, 0.7):
                        with pytest.raises(ValueError):
                            slipt_stance_map(KAPPA, psi, xi, 1.0, vz, c, t_guess=guess)
                    continue
                for factor in (0.8, 0.95, 1.05, 1.2):
                    st = slipt_stance_map(KAPPA, psi, xi, 1.0, vz, c, t_guess=factor * ref.t_stance)
                    assert st.t_stance == pytest.approx(ref.t_stance, rel=1e-11)
                    assert st.hip_work == pytest.approx(ref.hip_work, rel=1e-9, abs=1e-13)
                    assert st.rate_integral == pytest.approx(ref.rate_integral, rel=1e-9)
                    assert st.vy_lo == pytest.approx(ref.vy_lo, rel=1e-9)
                    assert st.vz_lo == pytest.approx(ref.vz_lo, rel=1e-9, abs=1e-12)
    # A grazing stance (slow, low apex, xi_td at its bound): the spring force dips to ~0 between
    # two scan points without a sign change there, so the scan finds no liftoff; Newton from a
    # guess would find the near-double root, and the scan check must reject it.
    za, vy = 0.2 / RHO0, 0.5 / math.sqrt(G * RHO0)
    for psi in (0.0822386, 0.0823):
        vz = _touchdown(za, vy, psi, 0.8)[2]
        with pytest.raises(ValueError, match="no liftoff"):
            slipt_stance_map(KAPPA, psi, 0.8, vy, vz, C_DAMP)
        for guess in (0.4, 0.6, 0.8):
            with pytest.raises(ValueError, match="no liftoff"):
                slipt_stance_map(KAPPA, psi, 0.8, vy, vz, C_DAMP, t_guess=guess)


def test_hip_work_is_linear_in_compression_not_table_3_7():
    w = {xi: _slipt_truth(20.0, xi, 0.0)[2] for xi in (0.99, 0.98, 0.96)}
    # NOTES: roughly linear in (1 - xi_td); the exact ratios are 2.0 and 4.0 within 3 %.
    assert w[0.98] / w[0.99] == pytest.approx(2.0, rel=0.03)
    assert w[0.96] / w[0.99] == pytest.approx(4.0, rel=0.03)
    # Table 3.7's kappa*(1 - xi)^2/2 is more than an order of magnitude too small.
    assert w[0.99] > 20.0 * KAPPA * 0.01**2 / 2.0
    m = {xi: hip_work(KAPPA, math.radians(20.0), xi, 1.25, 1.0) for xi in (0.99, 0.96)}
    assert m[0.96] / m[0.99] == pytest.approx(4.0, rel=0.03)  # the model keeps the linearity


def test_solve_xi_td_inverts_hip_work():
    psi = math.radians(15.0)
    for de in (0.02, 0.1, 0.3):
        xi, clipped = solve_xi_td(KAPPA, psi, de, 1.25, 1.0, c=C_DAMP)
        assert not clipped
        assert hip_work(KAPPA, psi, xi, 1.25, 1.0, c=C_DAMP) == pytest.approx(de, abs=1e-9)
    assert solve_xi_td(KAPPA, psi, -0.1, 1.25, 1.0) == (1.0, True)  # no energy can be removed
    assert solve_xi_td(KAPPA, psi, 0.0, 1.25, 1.0) == (1.0, False)
    xi, clipped = solve_xi_td(KAPPA, psi, 50.0, 1.25, 1.0)
    assert clipped and 0.8 <= xi < 0.9


def test_neutral_angle():
    za, vy = 1.3, 1.0
    psi_n = neutral_angle(KAPPA, za, vy)
    assert 0.1 < psi_n < 0.4
    pred = predict_apex(KAPPA, psi_n, 1.0, za, vy, loss=None)
    assert pred.dy == pytest.approx(vy, abs=1e-9)  # root-finder tolerance
    # The true passive SLIP at psi_n nearly keeps its speed; Geyer's error gives ~1-2 %.
    theta, h, vz = _touchdown(za, vy, psi_n, 1.0)
    _, s, _, _ = _stance_sim(KAPPA, 0.0, (0.0, h), (vy, vz), math.sin(theta))
    assert s[2] == pytest.approx(vy, rel=0.03)
    assert neutral_angle(KAPPA, za, -vy) == pytest.approx(-psi_n, abs=1e-9)  # mirror symmetry


# ----------------------------------------------------------------------------
# The controller
# ----------------------------------------------------------------------------


def _controller(**kw):
    return GaitController(M, M_T, RHO0, G, K_SI, D_SI, Z_TARGET, V_TARGET, **kw)


def test_controller_rejects_nonsense():
    for bad in [
        dict(m=0.0),
        dict(k=-1.0),
        dict(rho_0=0.0),
        dict(g=0.0),
        dict(d=-1.0),
        dict(apex_height=0.0),
    ]:
        args = dict(
            m=M, m_t=M_T, rho_0=RHO0, g=G, k=K_SI, d=D_SI, apex_height=Z_TARGET, apex_speed=V_TARGET
        )
        args.update(bad)
        with pytest.raises(ValueError):
            GaitController(**args)
    with pytest.raises(ValueError):
        _controller(xi_bounds=(0.9, 1.1))
    ctl = _controller()
    with pytest.raises(ValueError, match="below the lowest touchdown height"):
        ctl.commands([0.0, 0.02, 1.5, 0.0])
    with pytest.raises(ValueError):
        ctl.commands([0.0, float("nan"), 1.5, 0.0])
    with pytest.raises(ValueError):
        ctl.commands([0.0, 0.25, 1.5])


def test_commands_are_feasible_over_a_range_of_apexes():
    ctl = _controller()
    for z in (0.20, 0.23, 0.27, 0.33):
        for v in (0.8, 1.2, 1.5, 2.0):
            cmd = ctl.commands([0.0, z, v, 0.0])
            assert 0.8 <= cmd.xi_td <= 1.0 and cmd.xi_lo == 1.0
            assert (
                0.0 < cmd.psi_td < 1.2 and cmd.theta_td >= cmd.psi_td - 1e-12
            )  # round-off of arccos
            assert cmd.touchdown_height < z
            assert cmd.touchdown_height == pytest.approx(
                RHO0 * cmd.xi_td * math.cos(cmd.psi_td), rel=1e-12
            )
            assert cmd.theta_td == pytest.approx(touchdown_angle(cmd.psi_td, cmd.xi_td), abs=1e-15)
            if not cmd.clipped:
                # deadbeat: the model's next apex is the target (solver tolerances)
                assert cmd.predicted_apex_speed == pytest.approx(V_TARGET, abs=1e-6)
                assert cmd.predicted_apex_height == pytest.approx(Z_TARGET, abs=1e-6)
                assert cmd.dE_model == pytest.approx(cmd.dE_required, abs=1e-6)


def test_commands_clip_when_energy_must_be_removed():
    cmd = _controller().commands([0.0, 0.40, 2.2, 0.0])
    assert cmd.dE_required < 0 and cmd.xi_td == 1.0 and cmd.clipped


def test_backward_running_is_the_mirror_image():
    fwd = _controller().commands([0.0, 0.25, 1.3, 0.0])
    bwd = GaitController(M, M_T, RHO0, G, K_SI, D_SI, Z_TARGET, -V_TARGET).commands(
        [0.0, 0.25, -1.3, 0.0]
    )
    assert bwd.psi_td == pytest.approx(-fwd.psi_td, abs=1e-8)  # solver tolerances
    assert bwd.xi_td == pytest.approx(fwd.xi_td, abs=1e-8)
    assert bwd.theta_td == pytest.approx(-fwd.theta_td, abs=1e-8)


def _closed_loop(z0, v0, strides):
    ctl = _controller()
    apex = np.array([0.0, z0, v0, 0.0])
    rows = []
    for _ in range(strides):
        cmd = ctl.commands(apex)
        nxt, _ = _hopper_stride(apex, cmd)
        ctl.observe(apex, nxt, cmd)
        rows.append(
            (nxt[1] / Z_TARGET - 1.0, nxt[2] / V_TARGET - 1.0, cmd.clipped, ctl.energy(nxt))
        )
        apex = nxt
    return rows


@pytest.mark.parametrize("z0,v0", [(0.266, 1.2281), (0.25, 1.3), (0.30, 1.0)])
def test_closed_loop_apex_regulation(z0, v0):
    rows = _closed_loop(z0, v0, 20)
    err = np.array([(abs(r[0]), abs(r[1])) for r in rows])
    # Measured: within 1 % from stride 2-3 on, steady state -0.54 % height, +0.54 % speed
    # (the remaining bias is the stance model's liftoff-direction error).
    assert np.all(err[4:] < 0.03)
    assert np.all(err[9:] < 0.01)
    assert not any(r[2] for r in rows[1:])
    # The loss correction gives integral action on the apex energy: it settles on the target.
    e_target = M * (G * Z_TARGET + 0.5 * V_TARGET**2)
    assert rows[-1][3] == pytest.approx(e_target, rel=1e-4)  # converged to ~1e-6 by stride 20


def test_warm_start_agrees_with_cold_start():
    # The warm start (the last commands) only moves the start of the solve: along the closed
    # loop the commands agree with a cold start to the solver tolerances (measured <= 2e-9).
    ctl = _controller()
    apex = np.array([0.0, 0.266, 1.2281, 0.0])
    for _ in range(8):
        warm = ctl.commands(apex)
        cold = ctl.commands(apex, warm_start=False)
        for name in ("psi_td", "xi_td", "theta_td", "predicted_apex_height", "dE_model"):
            assert getattr(warm, name) == pytest.approx(getattr(cold, name), rel=1e-6)
        assert not warm.clipped and not cold.clipped
        nxt, _ = _hopper_stride(apex, warm)
        ctl.observe(apex, nxt, warm)
        apex = nxt
    ctl.reset()  # forgets the loss bias and the warm start: a fresh controller again
    assert ctl.commands(apex) == _controller().commands(apex)


def test_commands_need_few_stance_evaluations(monkeypatch):
    # What makes the planner fast: a handful of stance-map evaluations per call.  Measured on
    # this loop: 10 for the cold start, then 9, 6, 5, 4, 4, ... and 1-3 once the apex settles
    # (the alternation of 1-D solves it replaces needed ~120 per call).
    real = gait.slipt_stance_map
    calls = []
    monkeypatch.setattr(gait, "slipt_stance_map", lambda *a, **k: calls.append(1) or real(*a, **k))
    ctl = _controller()
    apex = np.array([0.0, 0.266, 1.2281, 0.0])
    counts = []
    for _ in range(10):
        n0 = len(calls)
        cmd = ctl.commands(apex)
        counts.append(len(calls) - n0)
        nxt, _ = _hopper_stride(apex, cmd)
        ctl.observe(apex, nxt, cmd)
        apex = nxt
    assert counts[0] <= 15 and max(counts) <= 12, counts
    assert max(counts[4:]) <= 5, counts


# ----------------------------------------------------------------------------
# The compiled stride solve (hopper_opt.gait_compiled)
# ----------------------------------------------------------------------------


def _solver(compile: bool = True):
    from hopper_opt.gait_compiled import StrideSolver

    return StrideSolver(compile=compile)


def _params(ctl, apex):
    z, dy, dz = ctl._apex_bar(apex)
    s, P = ctl.scaling, ctl.params
    return (z, dy, dz, ctl._loss_bias, s.length(P.apex_height), s.speed(P.apex_speed),
            ctl.kappa, ctl.c, P.m_t / P.m)  # fmt: skip


def ca_vector(values):
    import casadi as ca

    return ca.DM(list(values))


def test_stride_system_vanishes_at_the_python_root():
    # The planner's equations written as CasADi expressions are the Python ones: at the
    # Python solve's root (psi_td, xi_td and the stance map's liftoff times, each found by
    # its own root solve to ~1e-13) every residual is zero and the prediction is the same.
    from hopper_opt.gait_compiled import stride_system

    ctl = _controller()
    apex = np.array([0.0, 0.25, 1.3, 0.0])
    cmd = ctl.commands(apex)
    assert not cmd.clipped
    q = _params(ctl, apex)
    pr = predict_apex(ctl.kappa, cmd.psi_td, cmd.xi_td, *q[:3], c=ctl.c, loss=q[3],
                      toe_mass=q[8])  # fmt: skip
    out = stride_system()(ca_vector([cmd.psi_td, cmd.xi_td, *pr.liftoff_times]), ca_vector(q))
    R, info = np.array(out[0]).ravel(), np.array(out[4]).ravel()
    assert np.max(np.abs(R[:2])) < 1e-9  # the Python solve's tolerance, 1e-10 in (psi, xi)
    assert np.max(np.abs(R[2:])) < 1e-9 * KAPPA  # F_s at the liftoff roots (t to ~1e-13)
    z_next, dy_next, W, rate, e_lo, v_td = info[-6:]
    for mine, theirs in ((z_next, pr.z), (dy_next, pr.dy), (W, pr.hip_work),
                         (rate, pr.rate_integral), (e_lo, pr.energy_lo), (v_td, pr.touchdown_speed)):  # fmt: skip
        assert mine == pytest.approx(theirs, rel=1e-13, abs=1e-14)  # same formulas, same order


def test_compiled_commands_agree_with_the_python_solve_along_the_closed_loop(monkeypatch):
    # The same equations solved two ways: along the closed loop of the independent SLIP-T
    # hopper the compiled Newton solve gives the Python solve's commands (both converge to
    # ~1e-10), and after the cold start's first prediction no Python stance map runs.
    real = gait.slipt_stance_map
    calls = []
    monkeypatch.setattr(gait, "slipt_stance_map", lambda *a, **k: calls.append(1) or real(*a, **k))
    fast, slow = _controller(solver=_solver()), _controller()
    apex = np.array([0.0, 0.266, 1.2281, 0.0])
    for stride in range(12):
        n0 = len(calls)
        a = fast.commands(apex)
        n_fast = len(calls) - n0
        b = slow.commands(apex)
        assert n_fast == (1 if stride == 0 else 0)
        for name in ("psi_td", "xi_td", "theta_td"):
            assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-9)
        for name in ("dE_model", "E_loss_estimate", "predicted_apex_height",
                     "predicted_apex_speed"):  # fmt: skip
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-8, abs=1e-12)
        assert a.clipped == b.clipped is False
        nxt, _ = _hopper_stride(apex, a)
        fast.observe(apex, nxt, a)
        slow.observe(apex, nxt, a)
        apex = nxt


def test_compiled_solve_jacobian_is_the_derivative_of_the_planner_residuals():
    # jac: the total derivatives of the two residuals with the liftoff times following;
    # against central differences of the Python residuals (step 1e-6: error ~1e-9).
    ctl = _controller()
    apex = np.array([0.0, 0.25, 1.3, 0.0])
    cmd = ctl.commands(apex)
    q = _params(ctl, apex)
    sol = _solver().solve(cmd.psi_td, cmd.xi_td, ctl._warm.liftoff_times, q)
    assert sol is not None and sol.evaluations <= 3  # started at the root
    h = 1e-6
    z, dy = q[0], q[1]
    fd = []
    for dpsi, dxi in ((h, 0.0), (0.0, h)):
        rp, _ = ctl._stride_equations(sol.psi + dpsi, sol.xi + dxi, z, dy, q[3])
        rm, _ = ctl._stride_equations(sol.psi - dpsi, sol.xi - dxi, z, dy, q[3])
        fd.append((rp - rm) / (2 * h))
    fd = np.array(fd).T.ravel()  # row-major: d r0/d psi, d r0/d xi, d r1/d psi, d r1/d xi
    # the apex here has dz = 0, so e_gap is the same in both; the loss terms match
    assert np.allclose(sol.jac, fd, rtol=1e-6, atol=1e-7)


def test_compiled_solve_refuses_what_the_python_solve_would_not_take():
    ctl = _controller()
    apex = np.array([0.0, 0.25, 1.3, 0.0])
    cmd = ctl.commands(apex)
    q = _params(ctl, apex)
    times = ctl._warm.liftoff_times
    solver = _solver()
    assert solver.solve(cmd.psi_td, cmd.xi_td, times[:2], q) is None  # not one time per pass
    # Undamped, the spring force of the closed-form stance unloads again one period later
    # (measured: Newton started 1 or 3 half-periods late converges to those roots, at
    # 1.10 and 2.19 against 0.55); the Python stance map takes only the first unloading,
    # so the compiled solve must refuse them.
    undamped = GaitController(M, M_T, RHO0, G, K_SI, 0.0, Z_TARGET, V_TARGET)
    cmd0 = undamped.commands(apex)
    q0, times0 = _params(undamped, apex), undamped._warm.liftoff_times
    half = math.pi / math.sqrt(KAPPA + 3 * 1.3**2)
    for k in (1.0, 3.0):
        late = tuple(t + k * half for t in times0)
        assert solver.solve(cmd0.psi_td, cmd0.xi_td, late, q0) is None
    first = solver.solve(cmd0.psi_td, cmd0.xi_td, times0, q0)
    assert first.prediction.liftoff_times == pytest.approx(times0, abs=1e-9)
    # an overcritically damped stance has no liftoff by this model: undefined, refused
    heavy = q[:7] + (50.0,) + q[8:]
    assert solver.solve(cmd.psi_td, cmd.xi_td, times, heavy) is None
    # energy to be removed (test_commands_clip_when_energy_must_be_removed): the same
    # commands as the Python solve
    assert _controller(solver=solver).commands([0.0, 0.40, 2.2, 0.0]) == _controller().commands(
        [0.0, 0.40, 2.2, 0.0]
    )


def test_compiled_and_interpreted_stride_solves_are_the_same_numbers():
    from hopper_opt.codegen import c_compiler

    if c_compiler() is None:
        pytest.skip("no C compiler: nothing compiled to compare with")
    assert _solver(True).f.class_name() == "External" != _solver(False).f.class_name()
    ctl = _controller()
    apex = np.array([0.0, 0.25, 1.3, 0.0])
    cmd = ctl.commands(apex)
    q = _params(ctl, apex)
    start = (cmd.psi_td + 0.01, cmd.xi_td - 0.01, ctl._warm.liftoff_times, q)
    a, b = _solver(True).solve(*start), _solver(False).solve(*start)
    assert a is not None and a == b


def test_compiled_solve_finds_the_root_where_the_python_broyden_steps_fail():
    # A corner far outside the shipped problems (a 5 kg toe of 7 kg, an undamped 6 kN/m
    # spring, running backwards): from the cold start the Python solve's Broyden steps do
    # not converge and its fallback, the alternation of 1-D solves, ends clipped; Newton
    # with the exact Jacobian finds an interior root.  Truth: the Python equations vanish there.
    kw = dict(m=7.0, m_t=5.0, rho_0=0.19, g=9.81, k=6000.0, d=0.0,
              apex_height=0.18912703646693568, apex_speed=-0.04426274897443783)  # fmt: skip
    apex = [0.0, 0.29401331040138196, -1.60833323537513, 0.0]
    out = {}
    for name, solver in (("compiled", _solver()), ("python", None)):
        ctl = GaitController(**kw, solver=solver)
        ctl.set_loss_bias(0.6073203502470392 * ctl.scaling.energy_unit)
        cmd = ctl.commands(apex)
        z, dy, _ = ctl._apex_bar(apex)
        res, _ = ctl._stride_equations(cmd.psi_td, cmd.xi_td, z, dy, ctl._loss_bias)
        out[name] = (cmd, res)
    cmd, res = out["compiled"]
    assert not cmd.clipped and np.max(np.abs(res)) < 1e-10
    cmd, res = out["python"]
    assert cmd.clipped and np.max(np.abs(res)) > 1e-3  # measured: speed residual -9.9e-3


def test_commands_off_the_equations_are_flagged_clipped():
    # Another such corner (a 5 kg toe, 25 kN/m, 200 N s/m): the alternation of 1-D solves
    # ends at a fixed point whose prediction misses the target speed (1.73 against 2.10 m/s)
    # and the energy; such commands are not a stride solution and say so.
    ctl = GaitController(m=7.0, m_t=5.0, rho_0=0.19, g=9.81, k=25000.0, d=200.0,
                         apex_height=0.20926305939783485, apex_speed=2.103545306094067)  # fmt: skip
    ctl._loss_bias = -0.022911088550738833
    cmd = ctl.commands([0.0, 0.24144958224833304, 2.337833888418963, 0.0], warm_start=False)
    assert abs(cmd.predicted_apex_speed - 2.103545306094067) > 0.1
    assert cmd.clipped and ctl._warm is None  # not a warm start for the next stride either
