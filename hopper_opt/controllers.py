"""Controllers as CasADi expressions; gains are symbols until the last moment.

Sign convention (the one place it is written down).  The printed laws (2.11),
(2.17), (4.12), (4.14) and (5.7) close the loop with positive feedback when
read with the printed plant equations (2.9) and (4.2): the motor torque tau
acts on the wheel and its reaction -tau on the pendulum/body.  hopper-opt
therefore writes every wheel law on the *reaction*: the wheel torque is

    tau = +k_p e + k_d e' (+ k_i int e dt) (+ k_w (omega - w_d)),

so that the torque on the body, -tau, opposes the error e (theta - pi for the
pendulum, alpha for the monopod body).  The thesis's positive gain magnitudes
then stabilise (tested).  The hip laws act on the leg, not on the body, and are
used as printed, except (5.6), whose printed sum (theta+alpha)^des +
(theta+alpha) drives the leg to +30 deg; it is the PD on the error.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

SX = ca.SX


def pendulum_pd(theta: SX, dtheta: SX, k_p, k_d) -> SX:
    """(2.11) on the reaction: tau = k_p (theta - pi) + k_d theta' [N m]."""
    return k_p * (theta - np.pi) + k_d * dtheta


def pendulum_pd_wheel_speed(theta: SX, dtheta: SX, dbeta: SX, k_p, k_d, k_w, w_d) -> SX:
    """(2.17) on the reaction: tau = k_p th + k_d th' + k_w((beta' + th') - w_d) [N m].

    The printed (2.17) reuses k_pp for the wheel-speed term; it is a gain of
    its own here, k_w [N m s/rad].  w_d is the desired wheel speed [rad/s].
    """
    return k_p * (theta - np.pi) + k_d * dtheta + k_w * ((dbeta + dtheta) - w_d)


def pendulum_pole_placement(
    m: float, g: float, rho: float, inertia: float, I_rw: float, poles
) -> dict[str, float]:
    """Gains placing the poles of the linearised pendulum (2.10).

    Two poles give the PD (2.11) on [theta_bar, theta_bar'] (the wheel angle
    and speed do not act back on the pendulum); three give (2.17) on
    [theta_bar, theta_bar', beta' + theta_bar'].  Returns k_p, k_d (, k_w).
    """
    poles = list(poles)
    mgr = m * g * rho
    if len(poles) == 2:
        A = np.array([[0.0, 1.0], [mgr / inertia, 0.0]])
        B = np.array([[0.0], [-1.0 / inertia]])
    elif len(poles) == 3:
        A = np.array([[0.0, 1.0, 0.0], [mgr / inertia, 0.0, 0.0], [0.0, 0.0, 0.0]])
        B = np.array([[0.0], [-1.0 / inertia], [1.0 / I_rw]])
    else:
        raise ValueError("give 2 poles (PD) or 3 poles (PD with wheel speed)")
    from scipy.signal import place_poles  # scipy.signal is slow to import

    K = -place_poles(A, B, poles).gain_matrix.ravel()
    names = ("k_p", "k_d", "k_w")
    return {names[i]: float(K[i]) for i in range(len(poles))}


def wheel_pd(alpha: SX, dalpha: SX, k_p, k_d) -> SX:
    """(4.12) on the reaction: tau_rw = k_p alpha + k_d alpha' [N m]."""
    return k_p * alpha + k_d * dalpha


def wheel_pid(alpha: SX, dalpha: SX, int_alpha: SX, k_p, k_d, k_i) -> SX:
    """(4.14)/(5.7) on the reaction: tau_rw = k_p a + k_d a' + k_i int a dt [N m].

    int_alpha [rad s] is a state of the closed loop, (int_alpha)' = alpha.
    """
    return k_p * alpha + k_d * dalpha + k_i * int_alpha


def saturate(tau: SX, tau_sat) -> SX:
    """The motor's torque limit: tau clipped to [-tau_sat, tau_sat] [N m]; tau_sat = 0
    means no limit.  No anti-windup: a PID's integral goes on integrating at the limit."""
    return ca.if_else(tau_sat > 0, ca.fmin(ca.fmax(tau, -tau_sat), tau_sat), tau)


def hip_standing_pd(phi: SX, dphi: SX, k_p, k_d) -> SX:
    """(4.13): tau_hip = -k_p (theta+alpha) - k_d (theta'+alpha') [N m]."""
    return -k_p * phi - k_d * dphi


def hip_constant_angle_pd(phi: SX, dphi: SX, phi_des, k_p, k_d) -> SX:
    """(5.6) on the error: tau_hip = -k_p ((theta+alpha) - phi_des) - k_d (theta'+alpha')."""
    return -k_p * (phi - phi_des) - k_d * dphi


def hip_flight_pd(phi: SX, dphi: SX, theta_td, k_p, k_d) -> SX:
    """Flight hip PD on the absolute leg angle to the touchdown angle theta_td (3.11)."""
    return -k_p * (phi - theta_td) - k_d * dphi


def virtual_leg_angle(y_b: SX, z_b: SX, y_v) -> SX:
    """psi of the virtual toe (y_v, 0): v - body = xi (sin psi, -cos psi) (3.12)."""
    return ca.atan2(y_v - y_b, z_b)


def hip_stance_virtual_leg(rho: SX, phi: SX, psi: SX, F_spring: SX) -> SX:
    """(3.18) for the conventions of models.py: tau = rho F_s tan(psi - phi) [N m].

    It makes the leg force on the body parallel to body - virtual toe (so the
    angular momentum about the virtual toe is conserved, K_psi = 0).  The
    printed sign is the opposite, from the thesis's own angle convention.
    """
    return rho * F_spring * ca.tan(psi - phi)
