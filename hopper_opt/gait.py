"""Gait-level (apex) planner of Sec. 3.2: Ankarali's SLIP-T deadbeat controller.

Numpy/SciPy only (no CasADi; :mod:`hopper_opt.gait_compiled` makes the Newton
solve of :class:`GaitController` compiled code from the formulas here, which take
``xp`` = math, numpy or casadi).  Everything inside is dimensionless (Table 3.4):
m = rho_0 = g = 1, time unit lambda = sqrt(rho_0/g), speed unit sqrt(g*rho_0),
energy unit m*g*rho_0, force unit m*g, torque unit m*g*rho_0.  The public
:class:`GaitController` takes and returns SI values.

Conventions (the project's, used everywhere):

* planar, y forward, z up, angles counter-clockwise;
* physical leg: toe - body = rho*(sin phi, -cos phi); phi > 0 puts the toe ahead;
* virtual leg: v - body = xi*(sin psi, -cos psi), v the virtual toe on the ground;
* F_s = -k(rho - rho_0) - d*rho' (positive when compressed) acts on the body
  along e_r = (body - toe)/rho; the leg force on the body is
  F = F_s*e_r - (tau/rho)*e_perp, e_perp = (cos phi, sin phi);
* stance hip torque tau = rho*F_s*tan(psi - phi) ((3.18) with this convention's
  sign), which makes F parallel to body - virtual toe (central force about v);
* touchdown: physical leg at rest length at theta_td, virtual toe at
  y_v = y_b + z_b*tan(psi_td); stride commands U = [psi_td, xi_td, xi_lo = 1].

What the thesis prints and what is reconstructed (each docstring says which):

* (3.23)-(3.25) Geyer's map: implemented as printed except that b uses the
  radial form (NOTES) and the bottom time is 3*pi/(2*omega_0) (the printed
  3*pi/omega_0 is not the minimum of sin).
* Reconstructed: the SLIP-T stance model used by the planner
  (:func:`slipt_stance_map`).  In the virtual coordinates the leg force is
  central, so p_psi = xi^2 psi' is conserved up to the gravity torque (which
  Geyer neglects, as here).  Its radial part is K_xi = F_s/cos(psi - phi)
  ~= kappa*(l(psi) - xi) - c*rho', where l(psi) is the virtual leg length at
  which the physical spring is at rest for the current psi (exact geometry,
  both toes on the ground), and rho' ~= xi' - l'.  l(psi_td) = xi_td and l
  grows as the body passes the virtual toe; the hip work is
  W = int F_s * dl/dt dt.  With l linear in time (secant rate over the
  predicted stance) Geyer's linearised radial equation keeps a closed-form
  (damped sinusoid plus ramp) solution; with xi_td = 1 and c = 0 it is exactly
  Geyer's map.  Liftoff when F_s = 0 (vertical ground force zero, toe mass
  neglected).  The thesis's (1 - rho) ~= (1 - xi) of (3.32) treats the virtual
  leg as pre-compressed at touchdown (Table 3.7) and underestimates the hip
  work by one to two orders of magnitude (NOTES), so it is not used.
* Reconstructed: (3.28) as the mechanical-energy difference
  dE = E(desired apex) - E(current apex) + E_loss, E = z + |v|^2/2 per unit mass.
* Reconstructed: E_loss = c*int rho'^2 dt along the approximate stance plus
  the inelastic toe impact 0.5*m_t*|v_td|^2, plus a bias learnt stride to
  stride from the measured apex energies (:meth:`GaitController.observe`).
* Reconstructed: the speed map uses the direction of the predicted liftoff
  velocity and its magnitude from the energy balance E_lo = E_td + W - E_loss.
* (3.11) with the sign: theta_td = sign(psi_td)*arccos(xi_td*cos(psi_td)).
* Reconstructed: psi_td and xi_td are solved together, as the root of the
  speed residual (3.36) (predicted next apex speed minus target) and the
  energy residual W(xi_td) - dE: Newton steps with Broyden updates, started
  from the previous stride's solution (warm start) or from Raibert's
  neutral-point estimate.  Where that finds no interior root (a bound is
  active) the fixed point of the two 1-D solves (speed, brentq on the
  difference; energy, brentq), secant-accelerated from the neutral angle
  (3.34) of the passive map, gives the clipped commands.  The thesis solves
  xi_td at the neutral angle only.

Limits: the (3.18) torque injects energy only while the body sweeps past the
virtual toe (W ~ D * psi sweep), so hopping in place or reversing the running
direction cannot be commanded; such requests come back clipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Scaling",
    "BallisticResult",
    "GeyerStance",
    "SlipTStance",
    "ApexPrediction",
    "StrideCommands",
    "GaitParameters",
    "GaitController",
    "apex_to_touchdown",
    "liftoff_to_apex",
    "geyer_stance_map",
    "polar_from_cartesian",
    "cartesian_from_polar",
    "slipt_stance_map",
    "touchdown_velocity",
    "hip_work",
    "solve_xi_td",
    "predict_apex",
    "neutral_angle",
    "stance_hip_torque",
    "virtual_toe_y",
    "touchdown_angle",
]

# Unclipped stride commands solve both planner equations to this (dimensionless; the
# solves' own tolerances leave ~1e-10, the psi/xi alternation's consistency check ~2e-6)
UNSOLVED_TOL = 1e-5

# Gauss-Legendre rule on [0, 1] (nodes, weights).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(32)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W
_GL_X.flags.writeable = False
_GL_W.flags.writeable = False


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not (
            isinstance(value, (int, float, np.floating, np.integer))
            and math.isfinite(value)
            and value > 0
        ):
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")


# ----------------------------------------------------------------------------
# Scaling (Table 3.4)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Scaling:
    """Dimensionless scaling of Table 3.4 (m = rho_0 = g = 1).

    m [kg] (the body mass the planner sees), rho_0 [m] (leg rest length),
    g [m/s^2].  Time unit lambda = sqrt(rho_0/g) (3.7), speed unit
    rho_0/lambda = sqrt(g*rho_0), energy unit m*g*rho_0, force unit m*g.
    """

    m: float
    rho_0: float
    g: float

    def __post_init__(self) -> None:
        _check_positive(m=self.m, rho_0=self.rho_0, g=self.g)

    @property
    def lam(self) -> float:
        """Time unit lambda = sqrt(rho_0/g) [s], (3.7)."""
        return math.sqrt(self.rho_0 / self.g)

    @property
    def speed_unit(self) -> float:
        """rho_0/lambda = sqrt(g*rho_0) [m/s]."""
        return math.sqrt(self.g * self.rho_0)

    @property
    def energy_unit(self) -> float:
        """m*g*rho_0 [J]."""
        return self.m * self.g * self.rho_0

    def kappa(self, k: float) -> float:
        """kappa = k*rho_0/(m*g) [-] from k [N/m] (Table 3.4)."""
        _check_positive(k=k)
        return k * self.rho_0 / (self.m * self.g)

    def c(self, d: float) -> float:
        """c = d*rho_0/(lambda*m*g) [-] from d [N s/m] (Table 3.4).

        With rho = rho_0*rho_bar and t = lambda*t_bar, d*rho' = d*(rho_0/lambda)*
        rho_bar', so d*rho'/(m*g) = c*rho_bar'.  (Table 3.4 prints
        rho_bar' := lambda*rho'/g; it is lambda*rho'/rho_0.)
        """
        if not (math.isfinite(d) and d >= 0):
            raise ValueError(f"d must be a finite non-negative number, got {d!r}")
        return d * self.rho_0 / (self.lam * self.m * self.g)

    def k_from_kappa(self, kappa: float) -> float:
        """k [N/m] from kappa."""
        return kappa * self.m * self.g / self.rho_0

    def d_from_c(self, c: float) -> float:
        """d [N s/m] from c."""
        return c * self.lam * self.m * self.g / self.rho_0

    def time(self, t: float) -> float:
        """t [s] -> t_bar = t/lambda (3.6)."""
        return t / self.lam

    def time_si(self, t_bar: float) -> float:
        """t_bar -> t [s]."""
        return t_bar * self.lam

    def length(self, x: float) -> float:
        """x [m] -> x/rho_0."""
        return x / self.rho_0

    def length_si(self, x_bar: float) -> float:
        """x_bar -> x [m]."""
        return x_bar * self.rho_0

    def speed(self, v: float) -> float:
        """v [m/s] -> v*lambda/rho_0."""
        return v / self.speed_unit

    def speed_si(self, v_bar: float) -> float:
        """v_bar -> v [m/s]."""
        return v_bar * self.speed_unit

    def energy(self, e: float) -> float:
        """E [J] -> E/(m*g*rho_0)."""
        return e / self.energy_unit

    def energy_si(self, e_bar: float) -> float:
        """E_bar -> E [J]."""
        return e_bar * self.energy_unit

    def force(self, f: float) -> float:
        """F [N] -> F/(m*g) (Table 3.4)."""
        return f / (self.m * self.g)

    def torque(self, tau: float) -> float:
        """tau [N m] -> tau/(m*g*rho_0) (Table 3.4)."""
        return tau / self.energy_unit


# ----------------------------------------------------------------------------
# Small geometric helpers
# ----------------------------------------------------------------------------


def stance_hip_torque(rho, phi, psi, F_s):
    """Stance hip torque (3.18) in the project's convention: tau = rho*F_s*tan(psi - phi).

    Any consistent units (rho [m], F_s [N] -> tau [N m]); numpy broadcasting.
    The printed (3.18) has a minus sign from the thesis's own angle
    conventions; with this sign F_s*e_r - (tau/rho)*e_perp is parallel to
    body - virtual toe with magnitude F_s/cos(psi - phi).
    """
    return np.asarray(rho) * np.asarray(F_s) * np.tan(np.asarray(psi) - np.asarray(phi))


def virtual_toe_y(y_b, z_b, psi_td):
    """Virtual toe on the ground at touchdown: y_v = y_b + z_b*tan(psi_td) (units of y_b).

    Replaces the garbled (3.12); it places v so that v - body = xi*(sin psi, -cos psi)
    with v on the ground, i.e. xi_td = z_b/cos(psi_td).
    """
    return np.asarray(y_b) + np.asarray(z_b) * np.tan(np.asarray(psi_td))


def touchdown_angle(psi_td, xi_td):
    """Physical touchdown angle [rad] (3.11) with the sign: sign(psi)*arccos(xi*cos(psi)).

    xi_td [-] is the virtual leg length in units of rho_0 (xi_td*cos(psi_td) <= 1).
    The printed (3.11) loses the sign (NOTES).
    """
    scalar = isinstance(psi_td, (float, int)) and isinstance(xi_td, (float, int))  # the hot path
    psi = psi_td if scalar else np.asarray(psi_td, dtype=float)
    arg = xi_td * math.cos(psi) if scalar else np.asarray(xi_td, dtype=float) * np.cos(psi)
    bad = (arg > 1.0 + 1e-12) | (arg < -1.0)
    if bad if scalar else np.any(bad):
        raise ValueError(f"xi_td*cos(psi_td) must be in [-1, 1], got {arg}")
    if scalar:
        return math.copysign(math.acos(min(max(arg, -1.0), 1.0)), psi) if psi != 0 else 0.0
    theta = np.sign(psi) * np.arccos(np.clip(arg, -1.0, 1.0))
    return float(theta) if theta.ndim == 0 else theta


def polar_from_cartesian(
    dy: float, z: float, vy: float, vz: float
) -> tuple[float, float, float, float]:
    """(body - pivot) = (dy, z) and body velocity -> (r, angle, r', angle').

    Angle convention of the legs: body - pivot = r*(-sin a, cos a), a CCW.
    """
    r = math.hypot(dy, z)
    a = math.atan2(-dy, z)
    rd = (dy * vy + z * vz) / r
    ad = (dy * vz - z * vy) / (r * r)
    return r, a, rd, ad


def cartesian_from_polar(
    r: float, a: float, rd: float, ad: float, xp=math
) -> tuple[float, float, float, float]:
    """Inverse of :func:`polar_from_cartesian`: returns (dy, z, vy, vz) of the body relative to the pivot.

    xp = math for floats, casadi for symbols (one formula for both).
    """
    s, c = xp.sin(a), xp.cos(a)
    return -r * s, r * c, -rd * s - r * ad * c, rd * c - r * ad * s


# ----------------------------------------------------------------------------
# Ballistic maps (exact)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class BallisticResult:
    """End of a ballistic flight: duration t, forward travel dy_travel, height z, velocity (dy, dz)."""

    t: float
    y_travel: float
    z: float
    dy: float
    dz: float


def apex_to_touchdown(
    z_apex: float, dy_apex: float, h_td: float, dz_apex: float = 0.0, g: float = 1.0
) -> BallisticResult:
    """Ballistic flight until the body height falls to h_td (f_a2t of (3.21)); exact.

    Any consistent units (dimensionless with g = 1).  With the leg at rest
    length at theta_td, h_td = rho_0*cos(theta_td) = xi_td*cos(psi_td)*rho_0.
    dz_apex may be non-zero (state not exactly at the apex).
    Raises ValueError if the flight never reaches h_td going down.
    """
    _check_positive(g=g)
    z_max = z_apex + 0.5 * dz_apex * dz_apex / g
    if h_td > z_max:
        raise ValueError(f"touchdown height {h_td} is above the flight's apex {z_max}")
    dz_td = -math.sqrt(dz_apex * dz_apex + 2.0 * g * (z_apex - h_td))
    t = (dz_apex - dz_td) / g
    return BallisticResult(t=t, y_travel=dy_apex * t, z=h_td, dy=dy_apex, dz=dz_td)


def liftoff_to_apex(z_lo: float, dy_lo: float, dz_lo: float, g: float = 1.0) -> BallisticResult:
    """Ballistic flight from liftoff to the apex dz = 0 (f_l2a of (3.21)); exact.

    Raises ValueError if dz_lo < 0 (no apex after liftoff).
    """
    _check_positive(g=g)
    if dz_lo < 0:
        raise ValueError(f"liftoff vertical speed {dz_lo} < 0: no apex after liftoff")
    t = dz_lo / g
    return BallisticResult(
        t=t, y_travel=dy_lo * t, z=z_lo + 0.5 * dz_lo * dz_lo / g, dy=dy_lo, dz=0.0
    )


# ----------------------------------------------------------------------------
# Geyer's approximate stance map (3.23)-(3.25)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class GeyerStance:
    """Result of Geyer's map (3.23)-(3.25), dimensionless, polar about the (virtual) toe.

    t_stance = t_lo - t_td; (xi_lo, psi_lo, dxi_lo, dpsi_lo) the liftoff leg
    state; (dy_lo, z_lo) body position relative to the pivot at liftoff;
    (vy_lo, vz_lo) body velocity at liftoff; p_psi, omega0, a, b the constants
    of (3.24); t_td, t_bottom, t_lo the event times of (3.25).
    """

    t_stance: float
    xi_lo: float
    psi_lo: float
    dxi_lo: float
    dpsi_lo: float
    dy_lo: float
    z_lo: float
    vy_lo: float
    vz_lo: float
    p_psi: float
    omega0: float
    a: float
    b: float
    t_td: float
    t_bottom: float
    t_lo: float

    @property
    def speed_lo(self) -> float:
        """Liftoff speed |v_lo| as the map predicts it (energy not enforced)."""
        return math.hypot(self.vy_lo, self.vz_lo)


def geyer_stance_map(
    kappa: float, xi_td: float, psi_td: float, dxi_td: float, dpsi_td: float, xi_lo: float = 1.0
) -> GeyerStance:
    """Geyer's approximate stance map (3.23)-(3.25) of the SLIP (dimensionless).

    Radial motion of xi'' = p^2/xi^3 - 1 + kappa*(1 - xi) linearised about
    xi = 1 (gravity taken radial, its torque neglected, p_psi = xi^2 psi'
    conserved): xi = 1 + a + b*sin(omega0*t), omega0 = sqrt(kappa + 3p^2),
    a = (p^2 - 1)/omega0^2; psi from psi' = p/xi^2 ~= p*(1 - 2(xi - 1)).
    b uses the radial form sqrt((xi_td - 1 - a)^2 + (dxi_td/omega0)^2) (NOTES;
    the energy form of (3.24) is exact only for the linearised energy).
    Event times (3.25); t_bottom = 3*pi/(2*omega0) (the printed 3*pi/omega0 is
    not the minimum).  Liftoff angular rate p/xi_lo^2 (momentum conservation).
    Raises ValueError if the leg is not compressing at touchdown or never
    reaches xi_lo.
    """
    _check_positive(kappa=kappa, xi_td=xi_td, xi_lo=xi_lo)
    if dxi_td >= 0:
        raise ValueError(f"dxi_td = {dxi_td} >= 0: the leg is not compressing at touchdown")
    p = xi_td * xi_td * dpsi_td
    w = math.sqrt(kappa + 3.0 * p * p)
    a = (p * p - 1.0) / (w * w)
    b = math.hypot(xi_td - 1.0 - a, dxi_td / w)
    s_lo = (xi_lo - 1.0 - a) / b
    if abs(s_lo) > 1.0:
        raise ValueError(f"the leg never reaches xi_lo = {xi_lo} (amplitude {b}, centre {1 + a})")
    t_td = (math.pi - math.asin((xi_td - 1.0 - a) / b)) / w
    t_lo = (2.0 * math.pi + math.asin(s_lo)) / w
    t_b = 1.5 * math.pi / w

    def psi_of(t: float) -> float:
        return (
            psi_td
            + p * (1.0 - 2.0 * a) * (t - t_td)
            + 2.0 * b * p / w * (math.cos(w * t) - math.cos(w * t_td))
        )

    psi_lo = psi_of(t_lo)
    dxi_lo = b * w * math.cos(w * t_lo)
    dpsi_lo = p / (xi_lo * xi_lo)
    dy, z, vy, vz = cartesian_from_polar(xi_lo, psi_lo, dxi_lo, dpsi_lo)
    return GeyerStance(
        t_stance=t_lo - t_td,
        xi_lo=xi_lo,
        psi_lo=psi_lo,
        dxi_lo=dxi_lo,
        dpsi_lo=dpsi_lo,
        dy_lo=dy,
        z_lo=z,
        vy_lo=vy,
        vz_lo=vz,
        p_psi=p,
        omega0=w,
        a=a,
        b=b,
        t_td=t_td,
        t_bottom=t_b,
        t_lo=t_lo,
    )


# ----------------------------------------------------------------------------
# SLIP-T approximate stance (reconstructed generalisation of Geyer's map)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class SlipTStance:
    """Approximate SLIP-T stance (dimensionless), virtual-leg coordinates about v.

    t_stance; liftoff virtual-leg state (xi_lo, psi_lo, dxi_lo, dpsi_lo); body
    position (dy_lo, z_lo) relative to v and velocity (vy_lo, vz_lo) at liftoff
    as the model predicts them; hip_work = int tau*phi' dt (3.29) [m g rho_0];
    rate_integral = int rho'^2 dt (the damping loss is c times it);
    theta_td, D = y_v - y_t (virtual minus physical toe) [rho_0];
    liftoff_times the liftoff time of each refinement pass (the last is t_stance).
    """

    t_stance: float
    xi_lo: float
    psi_lo: float
    dxi_lo: float
    dpsi_lo: float
    dy_lo: float
    z_lo: float
    vy_lo: float
    vz_lo: float
    hip_work: float
    rate_integral: float
    theta_td: float
    D: float
    liftoff_times: tuple[float, ...] = ()


def _rest_length(psi, D: float, xp=np, curvature: bool = False):
    """Virtual leg length l(psi) at which the physical leg has rho = 1 (both toes on the ground).

    Returns (l, dl/dpsi), plus d2l/dpsi2 with curvature=True; xp = math for
    floats, numpy for arrays, casadi for symbols (one formula for all).
    """
    c, s = xp.cos(psi), xp.sin(psi)
    root = xp.sqrt(1.0 - (D * c) ** 2)
    dd = D * D
    slope = D * c + dd * c * s / root
    if not curvature:
        return D * s + root, slope
    curv = -D * s + dd * (c * c - s * s) / root - (dd * c * s) ** 2 / root**3
    return D * s + root, slope, curv


class _Trajectory:
    """Closed-form approximate stance for one secant rate l1 of the rest length.

    xi(t) = P0 + P1 t + exp(-sig t)(A cos(wd t) + B sin(wd t)) solves
    xi'' + c xi' + w2 (xi - 1) = p^2 - 1 + kappa (xi_td + l1 t - 1) + c l1 from
    (xi_td, dxi_td), sig = c/2, wd = sqrt(w2 - sig^2); psi from
    psi' = p(1 - 2(xi - 1)) integrated in closed form.
    """

    __slots__ = (
        "p",
        "sig",
        "wd",
        "P0",
        "P1",
        "A",
        "B",
        "ca",
        "sa",
        "cb",
        "sb",
        "k0",
        "k1",
        "k2",
        "kh",
        "kc",
    )

    def __init__(self, psi_td, p, w2, sig, wd, xi_td, dxi_td, kappa, c, l1):
        P1 = kappa * l1 / w2
        P0 = 1.0 + (p * p - 1.0 + kappa * (xi_td - 1.0) + c * (l1 - P1)) / w2
        A = xi_td - P0
        B = (dxi_td - P1 + sig * A) / wd
        ca, sa = wd * B - sig * A, -(sig * B + wd * A)  # xi' = P1 + e*(ca*cos + sa*sin)
        q2 = 2.0 * p / w2
        self.p, self.sig, self.wd, self.P0, self.P1, self.A, self.B = p, sig, wd, P0, P1, A, B
        self.ca, self.sa = ca, sa
        self.cb, self.sb = wd * sa - sig * ca, -(sig * sa + wd * ca)  # xi'' = e*(cb*cos + sb*sin)
        # psi = k0 + t*(k1 - k2*t) - kh*e*sin - kc*(1 - e*cos)
        self.k0, self.k1, self.k2 = psi_td, p * (3.0 - 2.0 * P0), p * P1
        self.kh, self.kc = q2 * (A * wd - B * sig), q2 * (A * sig + B * wd)

    def state(self, t, xp=np, rates=False):
        """(xi, xi', psi) at t, with rates=True also (xi'', psi'); xp: math (float), numpy or casadi."""
        e = xp.exp(-self.sig * t)
        wt = self.wd * t
        es, ec = e * xp.sin(wt), e * xp.cos(wt)
        x = (self.P0 + self.P1 * t) + (self.A * ec + self.B * es)
        dx = self.P1 + (self.ca * ec + self.sa * es)
        ps = (self.k0 + t * (self.k1 - self.k2 * t)) - (self.kh * es + self.kc * (1.0 - ec))
        if not rates:
            return x, dx, ps
        return x, dx, ps, self.cb * ec + self.sb * es, self.p * (3.0 - 2.0 * x)


def _spring_force(traj: _Trajectory, t, D: float, kappa: float, c: float, xp=np, rate=False):
    """Spring force F_s = kappa*(l(psi) - xi) - c*rho' along the approximate trajectory.

    rho' = xi' - l' with l' = l_psi(psi)*p/xi^2.  Returns (F_s, l', rho'), and
    with rate=True also dF_s/dt (psi' of the closed form; for Newton on liftoff).
    """
    p = traj.p
    if not rate:
        x, dx, ps = traj.state(t, xp)
        l, lp = _rest_length(ps, D, xp)
    else:
        x, dx, ps, ddx, dps = traj.state(t, xp, rates=True)
        l, lp, lpp = _rest_length(ps, D, xp, curvature=True)
    q = p / (x * x)
    ld = lp * q
    rd = dx - ld
    f = kappa * (l - x) - c * rd
    if not rate:
        return f, ld, rd
    dld = lpp * dps * q - 2.0 * ld * dx / x
    return f, ld, rd, kappa * (lp * dps - dx) - c * (ddx - dld)


def _liftoff_time(force, half: float, t_guess: float | None) -> float:
    """First time the spring force F_s falls to zero (liftoff), to ~1e-13.

    force(t) -> (F_s, dF_s/dt); half = pi/wd.  The sign change is bracketed
    by a scan of 0.1*half steps from 0.4*half (from 0.02*half for unusually
    short stances) up to 4*half and solved by Newton kept inside the bracket
    (bisection when a step would leave it).  With t_guess (the liftoff of a
    nearby stance) plain Newton from there comes first; its root is taken if
    the scan interval around it has the sign change and it lies before
    1.5*half (the radial motion is a damped oscillation of period 2*half, so
    the spring cannot unload, reload and unload again that early and the
    scan would stop in that interval).
    """
    t_max, step, t_scan = 4.0 * half, 0.1 * half, 0.4 * half
    if t_guess is not None and 0.0 < t_guess < t_max:
        t = t_guess
        for _ in range(12):
            f, df = force(t)
            if not (df < 0.0 and math.isfinite(f)):
                break
            dt = f / df
            t -= dt
            if not (0.0 < t < t_max):
                break
            if abs(dt) <= 1e-9 * t:  # quadratic convergence: error after this step ~dt^2
                if t_scan <= t < 1.5 * half:
                    a = t_scan + step * math.floor((t - t_scan) / step)
                    if force(a)[0] > 0.0 >= force(a + step)[0]:
                        return t
                break
    a = t_scan
    fa = force(a)[0]
    if fa <= 0.0:  # unusually short stance: restart the scan near touchdown
        a = 0.02 * half
        fa = force(a)[0]
    while True:
        if a >= t_max:
            raise ValueError("approximate stance found no liftoff (the spring never unloads)")
        b = a + step
        fb = force(b)[0]
        if fa > 0.0 >= fb:
            break
        a, fa = b, fb
    # Safeguarded Newton in [a, b], F_s(a) > 0 >= F_s(b), from the secant point.
    t = a - fa * (b - a) / (fb - fa)
    for _ in range(100):
        f, df = force(t)
        if f > 0.0:
            a = t
        else:
            b = t
        if f == 0.0 or b - a <= 1e-13 + 1e-12 * b:
            return t
        t_new = t - f / df if df < 0.0 else math.nan
        if not (a < t_new < b):
            t_new = 0.5 * (a + b)
        elif abs(t_new - t) <= 1e-9 * t:
            return t_new
        t = t_new
    return t


def slipt_stance_map(
    kappa: float,
    psi_td: float,
    xi_td: float,
    dy_td: float,
    dz_td: float,
    c: float = 0.0,
    refinements: int = 2,
    t_guess: float | tuple[float, ...] | None = None,
) -> SlipTStance:
    """Approximate SLIP-T stance under the (3.18) torque (dimensionless), spring kappa, damper c.

    Reconstructed (see the module docstring): central force about the virtual
    toe with radial part F_xi ~= F_s = kappa*(l(psi) - xi) - c*rho', where
    l(psi) is the virtual length at which the physical spring is at rest and
    rho' ~= xi' - l'.  With l(t) ~= xi_td + l1*t (secant rate over the
    predicted stance, refined ``refinements`` times) Geyer's linearised radial
    equation xi'' + c*xi' + w^2*(xi - 1) = p^2 - 1 + kappa*(l - 1) + c*l1,
    w = sqrt(kappa + 3p^2), has the closed-form solution
    xi = P0 + P1*t + exp(-c t/2)*(A*cos(wd t) + B*sin(wd t)), and
    psi' = p*(1 - 2(xi - 1)) integrates in closed form.  Liftoff when the
    spring force is back to zero, F_s = 0 (1-D root: first sign change on a
    scan, then Newton with the closed-form dF_s/dt; with t_guess, a start for
    the first pass or for each pass (the liftoff_times of a nearby stance),
    Newton starts there and two scan points confirm the bracket: the same
    root, see :func:`_liftoff_time`; later passes start from the previous
    pass's root).  Hip work (3.29) as
    int F_s*dl/dt dt (tau*phi' = F_xi*xi' - F_s*rho' with F_xi ~= F_s,
    rho' ~= xi' - l'), and int rho'^2 dt, by Gauss-Legendre quadrature along
    the approximate trajectory with l' = l_psi(psi)*p/xi^2.
    With xi_td = 1 and c = 0 (D = 0, l = 1) this is Geyer's map (3.23), W = 0.
    Approximations: gravity radial and torque-free (as Geyer), p^2/xi^3
    linearised about 1, cos(psi - phi) ~= 1 in the force, l linear in time
    for the trajectory (not for the quadrature).
    """
    _check_positive(kappa=kappa, xi_td=xi_td)
    if not (math.isfinite(c) and c >= 0):
        raise ValueError(f"c must be a finite non-negative number, got {c!r}")
    psi_td, xi_td = float(psi_td), float(xi_td)
    theta = touchdown_angle(psi_td, xi_td)
    D = xi_td * math.sin(psi_td) - math.sin(theta)
    s, cps = math.sin(psi_td), math.cos(psi_td)
    dxi = -dy_td * s + dz_td * cps
    dpsi = -(dy_td * cps + dz_td * s) / xi_td
    slope_td = _rest_length(psi_td, D, math)[1]
    if dxi - slope_td * dpsi >= 0:
        raise ValueError("the physical leg is not compressing at touchdown (rho' >= 0)")
    p = xi_td * xi_td * dpsi
    w2 = kappa + 3.0 * p * p
    sig = 0.5 * c
    if sig * sig >= w2:
        raise ValueError(f"damping c = {c} is overcritical for the stance (omega0^2 = {w2})")
    wd = math.sqrt(w2 - sig * sig)
    l1 = slope_td * p
    half = math.pi / wd

    guesses = t_guess if isinstance(t_guess, tuple) else (t_guess,)
    times: list[float] = []
    T = None
    for i in range(refinements + 1):
        traj = _Trajectory(psi_td, p, w2, sig, wd, xi_td, dxi, kappa, c, l1)

        def force(t: float, traj: _Trajectory = traj) -> tuple[float, float]:
            f, _, _, df = _spring_force(traj, t, D, kappa, c, math, rate=True)
            return f, df

        T = _liftoff_time(force, half, guesses[i] if i < len(guesses) else T)
        times.append(T)
        l1 = (_rest_length(traj.state(T, math)[2], D, math)[0] - xi_td) / T

    xi_lo, dxi_lo, psi_lo = traj.state(T, math)
    dpsi_lo = p / (xi_lo * xi_lo)
    wq = T * _GL_W
    fq, ldq, rdq = _spring_force(traj, T * _GL_X, D, kappa, c, np)
    W = float(wq @ (fq * ldq))
    rate = float(wq @ (rdq * rdq))
    dy, z, vy, vz = cartesian_from_polar(xi_lo, psi_lo, dxi_lo, dpsi_lo)
    return SlipTStance(
        t_stance=T,
        xi_lo=xi_lo,
        psi_lo=psi_lo,
        dxi_lo=dxi_lo,
        dpsi_lo=dpsi_lo,
        dy_lo=dy,
        z_lo=z,
        vy_lo=vy,
        vz_lo=vz,
        hip_work=W,
        rate_integral=rate,
        theta_td=theta,
        D=D,
        liftoff_times=tuple(times),
    )


def touchdown_velocity(
    psi_td: float, xi_td: float, z_apex: float, dy_apex: float, dz_apex: float = 0.0
) -> tuple[float, float]:
    """Body velocity (dy, dz) at touchdown height xi_td*cos(psi_td) after the apex (dimensionless, exact)."""
    fl = apex_to_touchdown(z_apex, dy_apex, xi_td * math.cos(psi_td), dz_apex)
    return fl.dy, fl.dz


def hip_work(
    kappa: float,
    psi_td: float,
    xi_td: float,
    z_apex: float,
    dy_apex: float,
    dz_apex: float = 0.0,
    c: float = 0.0,
) -> float:
    """Hip work per stance dE(xi_td, psi_td, apex) [m g rho_0], (3.29)-(3.33) reconstructed.

    Apex -> touchdown exactly, then :func:`slipt_stance_map`.  Zero at xi_td = 1;
    roughly linear in 1 - xi_td and larger for smaller psi_td.
    """
    vy, vz = touchdown_velocity(psi_td, xi_td, z_apex, dy_apex, dz_apex)
    return slipt_stance_map(kappa, psi_td, xi_td, vy, vz, c).hip_work


def solve_xi_td(
    kappa: float,
    psi_td: float,
    dE: float,
    z_apex: float,
    dy_apex: float,
    dz_apex: float = 0.0,
    bounds: tuple[float, float] = (0.8, 1.0),
    c: float = 0.0,
) -> tuple[float, bool]:
    """Solve hip_work(xi_td) = dE for xi_td in bounds (1-D brentq); returns (xi_td, clipped).

    Reconstructed replacement of Table 3.7.  If dE is outside the range of the
    hip work over the bounds the nearest bound is returned with clipped = True
    (dE <= 0 gives the upper bound, no energy can be removed).  The upper bound
    is lowered if needed so that the touchdown height stays below the flight's apex.
    """
    lo, hi = _xi_range(psi_td, z_apex, dz_apex, bounds)
    return _solve_xi(
        lambda xi: hip_work(kappa, psi_td, xi, z_apex, dy_apex, dz_apex, c) - dE, lo, hi
    )


def _xi_range(
    psi_td: float, z_apex: float, dz_apex: float, bounds: tuple[float, float], margin: float = 1e-3
) -> tuple[float, float]:
    z_max = z_apex + 0.5 * dz_apex * dz_apex
    hi = min(bounds[1], (z_max - margin) / math.cos(psi_td), 1.0)
    return bounds[0], hi


def _solve_xi(residual, lo: float, hi: float, step: float = 0.02) -> tuple[float, bool]:
    """Largest-xi root of residual (hip work minus requirement, decreasing in xi) on [lo, hi].

    Scans down from hi (the hip work grows as xi_td falls); where the model has
    no stride (nan) the last feasible xi is returned, clipped.
    """
    from scipy.optimize import brentq  # here: the planner's usual path never needs SciPy

    if hi <= lo:
        return hi, True
    r_prev = residual(hi)
    if not math.isfinite(r_prev):
        return hi, True
    if r_prev >= 0.0:
        return hi, r_prev > 1e-12
    x_prev = hi
    n = max(1, math.ceil((hi - lo) / step))
    for x in np.linspace(hi, lo, n + 1)[1:]:
        r = residual(float(x))
        if not math.isfinite(r):
            return x_prev, True
        if r >= 0.0:
            return brentq(residual, float(x), x_prev, xtol=1e-12), False
        x_prev = float(x)
    return lo, True


# ----------------------------------------------------------------------------
# Approximate apex return map (3.21), neutral angle (3.34)
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ApexPrediction:
    """Approximate next apex (dimensionless): height z, speed dy; plus stance numbers.

    hip_work, rate_integral and liftoff_times as in :class:`SlipTStance`;
    energy_lo the liftoff energy used (E_td + hip_work - loss); feasible
    False if the model could not produce a stride (then z, dy are nan).
    """

    z: float
    dy: float
    hip_work: float
    rate_integral: float
    energy_lo: float
    touchdown_speed: float
    feasible: bool
    liftoff_times: tuple[float, ...] = ()

    @property
    def t_stance(self) -> float:
        """Predicted stance time (nan if the stance model failed)."""
        return self.liftoff_times[-1] if self.liftoff_times else math.nan


def predict_apex(
    kappa: float,
    psi_td: float,
    xi_td: float,
    z_apex: float,
    dy_apex: float,
    dz_apex: float = 0.0,
    c: float = 0.0,
    loss: float | None = 0.0,
    toe_mass: float = 0.0,
    t_guess: float | tuple[float, ...] | None = None,
) -> ApexPrediction:
    """Approximate apex return map f_a = f_l2a o f_t2l o f_a2t (3.21), dimensionless.

    Reconstructed: the liftoff velocity keeps the direction the stance model
    predicts and takes its magnitude from E_lo = E_apex + W - E_loss, with
    E_loss = loss + c*int rho'^2 + 0.5*toe_mass*|v_td|^2 (toe_mass = m_t/m).
    ``loss=None`` ignores all losses and the hip work (passive map).
    t_guess: starting estimate of the liftoff times (see :func:`slipt_stance_map`).
    """
    nan = float("nan")
    try:
        fl = apex_to_touchdown(z_apex, dy_apex, xi_td * math.cos(psi_td), dz_apex)
        st = slipt_stance_map(kappa, psi_td, xi_td, fl.dy, fl.dz, c, t_guess=t_guess)
    except ValueError:
        return ApexPrediction(nan, nan, nan, nan, nan, nan, False)
    v_td2 = fl.dy * fl.dy + fl.dz * fl.dz
    e_apex = z_apex + 0.5 * (dy_apex * dy_apex + dz_apex * dz_apex)
    if loss is None:
        e_lo = e_apex
    else:
        e_lo = e_apex + st.hip_work - loss - c * st.rate_integral - 0.5 * toe_mass * v_td2
    kin = e_lo - st.z_lo
    v_td = math.sqrt(v_td2)
    if kin <= 0:
        return ApexPrediction(
            nan, nan, st.hip_work, st.rate_integral, e_lo, v_td, False, st.liftoff_times
        )
    scale = math.sqrt(2.0 * kin) / math.hypot(st.vy_lo, st.vz_lo)
    vy, vz = st.vy_lo * scale, st.vz_lo * scale
    z_next = st.z_lo + 0.5 * max(vz, 0.0) ** 2
    return ApexPrediction(
        z_next, vy, st.hip_work, st.rate_integral, e_lo, v_td, True, st.liftoff_times
    )


def _root_decreasing(
    f, lo: float, hi: float, guess: float | None = None, step: float = 0.05
) -> tuple[float, bool]:
    """Root of a decreasing f on [lo, hi]: bracket outward from guess, then brentq; (x, clipped).

    If f keeps its sign up to a bound, that bound is returned with clipped = True;
    if f is undefined (nan) on the way, falls back to the bounded argmin of f^2.
    """
    from scipy.optimize import brentq, minimize_scalar  # here, as in _solve_xi

    if hi <= lo:
        return hi, True
    x0 = 0.5 * (lo + hi) if guess is None else min(max(guess, lo), hi)
    f0 = f(x0)
    while math.isfinite(f0):
        if f0 == 0.0:
            return x0, False
        direction = 1.0 if f0 > 0.0 else -1.0
        bound = hi if direction > 0 else lo
        if x0 == bound:
            return x0, True
        x1 = min(max(x0 + direction * step, lo), hi)
        f1 = f(x1)
        if not math.isfinite(f1):
            break
        if f1 * f0 <= 0.0:
            a, b = (x0, x1) if x0 < x1 else (x1, x0)
            return brentq(f, a, b, xtol=1e-12), False
        x0, f0 = x1, f1
        step *= 2.0

    def sq(x: float) -> float:
        v = f(x)
        return v * v if math.isfinite(v) else 1e300

    res = minimize_scalar(sq, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    return float(res.x), True


def _psi_domain(
    z_apex: float, dz_apex: float, xi: float, psi_max: float, side: float, margin: float = 1e-3
) -> tuple[float, float]:
    """psi interval (on the running side) with touchdown height xi*cos(psi) below the apex."""
    z_max = z_apex + 0.5 * dz_apex * dz_apex
    ratio = (z_max - margin) / xi
    band = 0.0 if ratio >= 1.0 else math.acos(max(ratio, -1.0))
    lo = min(max(band, 1e-4), psi_max)
    if side >= 0:
        return lo, psi_max
    return -psi_max, -lo


def neutral_angle(
    kappa: float, z_apex: float, dy_apex: float, dz_apex: float = 0.0, psi_max: float = 1.2
) -> float:
    """Neutral touchdown angle (3.34) [rad] of the passive map (xi_td = 1, no losses).

    The psi_td for which the predicted next apex speed equals the current one
    (brentq on the difference; argmin of its square if no sign change).
    """
    side = 1.0 if dy_apex >= 0 else -1.0
    lo, hi = _psi_domain(z_apex, dz_apex, 1.0, psi_max, side)
    hint: list[tuple[float, ...]] = [()]  # liftoff times of the last evaluation: the next guess

    def f(psi: float) -> float:
        pr = predict_apex(kappa, psi, 1.0, z_apex, dy_apex, dz_apex, loss=None, t_guess=hint[0])
        hint[0] = pr.liftoff_times or hint[0]
        return pr.dy - dy_apex

    return _root_decreasing(f, lo, hi)[0]


def _fd_jacobian(fun, x0: float, x1: float, h: float = 1e-6) -> tuple[float, float, float, float]:
    """Forward-difference Jacobian (row-major) of fun: (x0, x1) -> (r0, r1); x1 is stepped down."""
    r0, r1 = fun(x0, x1)
    a0, a1 = fun(x0 + h, x1)
    b0, b1 = fun(x0, x1 - h)
    return (a0 - r0) / h, (r0 - b0) / h, (a1 - r1) / h, (r1 - b1) / h


def _broyden(
    fun, x0: float, x1: float, jac: tuple[float, ...], tol: float = 1e-10, max_iter: int = 12
) -> tuple[float, float, tuple[float, float, float, float]] | None:
    """Root of fun: (x0, x1) -> (r0, r1) by Newton steps with Broyden's (good) Jacobian update.

    jac = (d r0/d x0, d r0/d x1, d r1/d x0, d r1/d x1), an estimate at the start.
    A step into a region where fun is undefined (nan) is halved.  Returns
    (x0, x1, jac) at the first point whose Newton step is below tol in both
    components (superlinear convergence: the error is well below tol), or None
    (residual undefined, singular Jacobian or no convergence).
    """
    a, b, c, d = jac
    r0, r1 = fun(x0, x1)
    for _ in range(max_iter):
        det = a * d - b * c
        if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(det) and det != 0.0):
            return None
        s0 = (b * r1 - d * r0) / det
        s1 = (c * r0 - a * r1) / det
        if abs(s0) <= tol and abs(s1) <= tol:
            return x0, x1, (a, b, c, d)
        for _ in range(6):  # halve the step where the residual is undefined
            n0, n1 = fun(x0 + s0, x1 + s1)
            if math.isfinite(n0) and math.isfinite(n1):
                break
            s0, s1 = 0.5 * s0, 0.5 * s1
        else:
            return None
        x0, x1 = x0 + s0, x1 + s1
        ss = s0 * s0 + s1 * s1
        u0 = (n0 - r0 - a * s0 - b * s1) / ss
        u1 = (n1 - r1 - c * s0 - d * s1) / ss
        a, b, c, d = a + u0 * s0, b + u0 * s1, c + u1 * s0, d + u1 * s1
        r0, r1 = n0, n1
    return None


# ----------------------------------------------------------------------------
# The planner
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class StrideCommands:
    """Commands for one stride, computed at an apex (SI).

    psi_td [rad] virtual touchdown angle; xi_td [-] virtual touchdown length in
    units of rho_0; xi_lo = 1 [-]; theta_td [rad] physical touchdown angle
    (3.11) for the flight hip PD; touchdown_height [m] = rho_0*cos(theta_td);
    dE_required [J] (3.28) incl. the loss estimate; dE_model [J] the hip work
    the model predicts for (psi_td, xi_td) (differs from dE_required when
    clipped); E_loss_estimate [J]; predicted_apex_height [m] and
    predicted_apex_speed [m/s] of the next apex by the approximate return map;
    clipped True if a bound or a feasibility limit was hit, or if the solves ended away
    from a root of the two equations (a residual above UNSOLVED_TOL: seen only far outside
    the shipped problems, e.g. a toe of 5 kg of 7).
    """

    psi_td: float
    xi_td: float
    xi_lo: float
    theta_td: float
    touchdown_height: float
    dE_required: float
    dE_model: float
    E_loss_estimate: float
    predicted_apex_height: float
    predicted_apex_speed: float
    clipped: bool


@dataclass(frozen=True)
class GaitParameters:
    """SI parameters and targets of :class:`GaitController` (validated)."""

    m: float
    m_t: float
    rho_0: float
    g: float
    k: float
    d: float
    apex_height: float
    apex_speed: float
    loss_gain: float = 0.7
    xi_bounds: tuple[float, float] = (0.8, 1.0)
    psi_max: float = 1.2
    max_iterations: int = 8


@dataclass(frozen=True)
class _WarmStart:
    """The last unclipped solution (dimensionless): start of the next GaitController.commands.

    side of running, psi_td, xi_td, the Broyden Jacobian of the two residuals
    there (None: to be estimated) and the liftoff times of its stance.
    """

    side: float
    psi: float
    xi: float
    jac: tuple[float, float, float, float] | None
    liftoff_times: tuple[float, ...]


class GaitController:
    """Apex planner (Sec. 3.2.3): at each flight apex, commands for the next stride.

    Parameters (SI): m [kg] body mass seen by the leg (m_b + m_rw), m_t [kg] toe
    mass (used only for the touchdown impact loss estimate 0.5*m_t*|v_td|^2),
    rho_0 [m], g [m/s^2], k [N/m], d [N s/m]; targets apex_height [m] and
    apex_speed [m/s]; options loss_gain in (0, 1] (stride-to-stride update gain
    of the loss bias), xi_bounds (bounds of xi_td, within (0, 1]), psi_max [rad]
    (|psi_td| bound, < pi/2), max_iterations of the psi/xi alternation;
    solver: the Newton solve of the two equations as compiled code
    (:class:`hopper_opt.gait_compiled.StrideSolver`), tried first from each
    start, or None (Python only).

    Use: ``cmd = ctl.commands(apex)`` at an apex, run the stride, then
    ``ctl.observe(apex, next_apex, cmd)``; apex states are (y_b, z_b, dy_b, dz_b)
    in SI.  Mutable state: the learnt loss bias (:attr:`loss_bias` [J]) and the
    warm start, the last unclipped solution (psi_td, xi_td, the Jacobian of the
    two residuals there and the liftoff times of its stance).  The warm start
    only moves the start of the next solve: warm- and cold-started commands
    agree to ~1e-9 (solver tolerances; ``commands(apex, warm_start=False)``
    ignores it).  :meth:`reset` forgets both.
    """

    def __init__(
        self,
        m: float,
        m_t: float,
        rho_0: float,
        g: float,
        k: float,
        d: float,
        apex_height: float,
        apex_speed: float,
        *,
        loss_gain: float = 0.7,
        xi_bounds: tuple[float, float] = (0.8, 1.0),
        psi_max: float = 1.2,
        max_iterations: int = 8,
        solver=None,
    ) -> None:
        _check_positive(m=m, rho_0=rho_0, g=g, k=k, apex_height=apex_height)
        for name, value in (("m_t", m_t), ("d", d)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite non-negative number, got {value!r}")
        if not math.isfinite(apex_speed):
            raise ValueError(f"apex_speed must be finite, got {apex_speed!r}")
        if not (0.0 < loss_gain <= 1.0):
            raise ValueError(f"loss_gain must be in (0, 1], got {loss_gain!r}")
        lo, hi = (float(xi_bounds[0]), float(xi_bounds[1]))
        if not (0.0 < lo < hi <= 1.0):
            raise ValueError(f"xi_bounds must satisfy 0 < lo < hi <= 1, got {xi_bounds!r}")
        if not (0.0 < psi_max < 0.5 * math.pi):
            raise ValueError(f"psi_max must be in (0, pi/2), got {psi_max!r}")
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations!r}")
        self.params = GaitParameters(
            m,
            m_t,
            rho_0,
            g,
            k,
            d,
            apex_height,
            apex_speed,
            loss_gain,
            (lo, hi),
            psi_max,
            int(max_iterations),
        )
        self.scaling = Scaling(m, rho_0, g)
        self.kappa = self.scaling.kappa(k)
        self.c = self.scaling.c(d)
        self._loss_bias = 0.0  # dimensionless
        self._warm: _WarmStart | None = None
        self.solver = solver

    @property
    def loss_bias(self) -> float:
        """Learnt correction of the loss estimate [J]."""
        return self.scaling.energy_si(self._loss_bias)

    def reset(self) -> None:
        """Forget the learnt loss bias and the warm start."""
        self._loss_bias = 0.0
        self._warm = None

    def set_loss_bias(self, value: float) -> None:
        """Set the learnt loss bias [J] (a state of the stride-to-stride map); forgets the warm start."""
        if not math.isfinite(value):
            raise ValueError(f"loss bias must be finite, got {value!r}")
        self._loss_bias = self.scaling.energy(float(value))
        self._warm = None

    def _stride_equations(self, psi: float, xi: float, z: float, dy: float, bias: float):
        """The planner's two residuals and its outputs at (psi, xi) for apex (z, dy, dz = 0), bias.

        Dimensionless; the equations :meth:`commands` solves: residuals
        (hip work - energy gap - loss estimate, predicted apex speed - target),
        outputs (theta_td, psi_td, hip work W, loss estimate).  nan where the
        stance model fails.
        """
        P, s = self.params, self.scaling
        z_t, dy_t = s.length(P.apex_height), s.speed(P.apex_speed)
        mt, c = P.m_t / P.m, self.c
        pr = predict_apex(self.kappa, psi, xi, z, dy, 0.0, c=c, loss=bias, toe_mass=mt)
        loss = c * pr.rate_integral + 0.5 * mt * pr.touchdown_speed**2 + bias
        e_gap = (z_t + 0.5 * dy_t * dy_t) - (z + 0.5 * dy * dy)
        res = np.array([pr.hip_work - (e_gap + loss), pr.dy - dy_t if pr.feasible else math.nan])
        out = np.array([touchdown_angle(psi, xi), psi, pr.hip_work, loss])
        return res, out

    def command_sensitivity(
        self, apex, commands: StrideCommands, h: float = 1e-5
    ) -> tuple[np.ndarray, np.ndarray]:
        """Commands of an apex solved to machine precision, and their derivatives.

        apex (y_b, z_b, dy_b, dz_b = 0) [SI] and its ``commands`` (unclipped: an
        interior root of the two planner equations).  The root (psi_td, xi_td) is
        polished by Newton steps; the derivatives follow from the implicit function
        theorem on the residuals R(u, q) = 0, u = (psi_td, xi_td), q = (z_b, dy_b,
        loss bias): dO/dq = O_q - O_u R_u^-1 R_q, the partials by central differences
        (step h, dimensionless) of the smooth approximate stride map.
        Returns (O, dO/dq): O = (theta_td [rad], psi_td [rad], dE_model [J],
        E_loss_estimate [J]); dO/dq [4 x 3] in SI (per m, per m/s, per J).
        ValueError if the commands are clipped (a bound is active: no interior root).
        """
        if commands.clipped:
            raise ValueError(
                "clipped stride commands: the planner's equations have no interior root"
            )
        z, dy, dz = self._apex_bar(apex)
        if abs(dz) > 1e-9:
            raise ValueError(f"not an apex: dz_b = {self.scaling.speed_si(dz)} m/s")
        q = np.array([z, dy, self._loss_bias])
        u = np.array([commands.psi_td, commands.xi_td])

        def partials(u, q):
            x = np.concatenate([u, q])
            R, O = np.zeros((2, 5)), np.zeros((4, 5))
            for j in range(5):
                e = np.zeros(5)
                e[j] = h
                rp, op = self._stride_equations(*(x + e))
                rm, om = self._stride_equations(*(x - e))
                R[:, j], O[:, j] = (rp - rm) / (2 * h), (op - om) / (2 * h)
            return R, O

        for _ in range(4):  # Newton polish of the root
            r, _ = self._stride_equations(*u, *q)
            R, _ = partials(u, q)
            step = np.linalg.solve(R[:, :2], r)
            u = u - step
            if np.max(np.abs(step)) < 1e-14:
                break
        r, out = self._stride_equations(*u, *q)
        if not np.all(np.isfinite(r)) or np.max(np.abs(r)) > 1e-10:
            raise ValueError(f"the planner's equations did not converge (residual {r})")
        R, O = partials(u, q)
        d = O[:, 2:] - O[:, :2] @ np.linalg.solve(R[:, :2], R[:, 2:])
        s = self.scaling
        q_unit = np.array([s.length(1.0), s.speed(1.0), s.energy(1.0)])  # d q_bar / d q_SI
        o_unit = np.array([1.0, 1.0, s.energy_si(1.0), s.energy_si(1.0)])
        out_si = out * o_unit
        return out_si, (o_unit[:, None] * d) * q_unit[None, :]

    def _apex_bar(self, apex) -> tuple[float, float, float]:
        try:  # (a tuple of 4 floats in the loop: no array for them)
            if not isinstance(apex, (tuple, list)):
                apex = np.asarray(apex, dtype=float).reshape(-1).tolist()
            a = [float(v) for v in apex] if len(apex) == 4 else None
        except (TypeError, ValueError):
            a = None
        if a is None or not all(map(math.isfinite, a)):
            raise ValueError(
                f"apex must be 4 finite numbers (y_b, z_b, dy_b, dz_b) [SI], got {apex!r}"
            )
        s = self.scaling
        return s.length(a[1]), s.speed(a[2]), s.speed(a[3])

    def energy(self, apex) -> float:
        """Mechanical energy of the body m*(g*z + |v|^2/2) [J] at a state (y_b, z_b, dy_b, dz_b)."""
        z, dy, dz = self._apex_bar(apex)
        return self.scaling.energy_si(z + 0.5 * (dy * dy + dz * dz))

    def commands(self, apex, *, warm_start: bool = True) -> StrideCommands:
        """Stride commands at the apex (y_b [m], z_b [m], dy_b [m/s], dz_b [m/s]).

        Energy (3.28): dE = E* - E + E_loss (per unit mass, physical energies).
        xi_td from hip_work(xi_td) = dE in xi_bounds and psi_td from (3.36)
        (predicted next apex speed = target) on the running side, solved
        together (reconstructed).  From each start, the last commands (warm
        start, when ``warm_start`` and the running side is unchanged), then
        Raibert's neutral-point angle (cold start): first the compiled Newton
        solve of ``solver`` if there is one, else (or if it finds no interior
        root) Newton steps with Broyden updates on the two residuals.  If that
        finds no interior root (a bound or a feasibility limit is active), the
        alternation of the two 1-D solves (brentq in xi_bounds; brentq, argmin
        of the square if there is no sign change, in psi) from the neutral
        angle, secant-accelerated, gives the clipped commands.
        Infeasible requests are clipped and flagged, as is a result that is not
        a root of both equations (UNSOLVED_TOL); ValueError only for an apex
        from which no stride is possible (z_b not above xi_min*cos(psi_max)).
        """
        z, dy, dz = self._apex_bar(apex)
        P = self.params
        s = self.scaling
        xi_min = P.xi_bounds[0]
        z_max = z + 0.5 * dz * dz
        if z_max <= xi_min * math.cos(P.psi_max) + 1e-3:
            raise ValueError(
                f"apex height {s.length_si(z_max)} m is below the lowest touchdown height {s.length_si(xi_min * math.cos(P.psi_max))} m"
            )
        z_t = s.length(P.apex_height)
        dy_t = s.speed(P.apex_speed)
        e_now = z + 0.5 * (dy * dy + dz * dz)
        e_gap = (z_t + 0.5 * dy_t * dy_t) - e_now
        mt = P.m_t / P.m
        side = 1.0 if (dy + dy_t) >= 0 else -1.0
        kap, c, bias = self.kappa, self.c, self._loss_bias
        warm = self._warm if (warm_start and self._warm and self._warm.side == side) else None
        cache: dict[tuple[float, float], ApexPrediction] = {}
        hint = [warm.liftoff_times if warm else ()]

        def predict(psi: float, xi: float) -> ApexPrediction:
            # predict_apex memoised within this call, its liftoff times the next one's guess.
            # hip_work, rate_integral and touchdown_speed do not depend on the loss
            # arguments, so one evaluation serves both residuals.
            pr = cache.get((psi, xi))
            if pr is None:
                pr = predict_apex(
                    kap, psi, xi, z, dy, dz, c=c, loss=bias, toe_mass=mt, t_guess=hint[0]
                )
                cache[(psi, xi)] = pr
                hint[0] = pr.liftoff_times or hint[0]
            return pr

        def model_loss(pr: ApexPrediction) -> float:
            return c * pr.rate_integral + 0.5 * mt * pr.touchdown_speed**2 + bias

        def energy_residual(psi: float, xi: float) -> float:
            pr = predict(psi, xi)
            return pr.hip_work - (e_gap + model_loss(pr))  # nan if the stance failed

        def speed_residual(psi: float, xi: float) -> float:
            pr = predict(psi, xi)
            return (pr.dy - dy_t) if pr.feasible else float("nan")

        def residuals(psi: float, xi: float) -> tuple[float, float]:
            return energy_residual(psi, xi), speed_residual(psi, xi)

        def solve_energy(psi: float) -> tuple[float, bool]:
            lo, hi = _xi_range(psi, z, dz, P.xi_bounds)
            return _solve_xi(lambda xi: energy_residual(psi, xi), lo, hi)

        def solve_speed(xi: float, guess: float) -> tuple[float, bool]:
            lo, hi = _psi_domain(z, dz, xi, P.psi_max, side)
            return _root_decreasing(lambda psi: speed_residual(psi, xi), lo, hi, guess=guess)

        def neutral() -> float:
            if side > 0:
                return neutral_angle(kap, z, dy, dz, P.psi_max)
            return -neutral_angle(kap, z, -dy, dz, P.psi_max)

        def cold_start() -> tuple[float, float]:
            # psi: Raibert's neutral-point estimate asin(v*T_s/2) for the stance time
            # T_s = pi/sqrt(kappa) of the bare spring; xi a quarter down its range.
            lo, hi = _psi_domain(z, dz, 1.0, P.psi_max, side)
            psi = side * math.asin(min(0.5 * abs(dy) * math.pi / math.sqrt(kap), 0.9))
            psi = min(max(psi, lo), hi)
            lo, hi = _xi_range(psi, z, dz, P.xi_bounds)
            return psi, hi - 0.25 * (hi - lo)

        def interior(sol: tuple[float, float, tuple[float, ...]] | None) -> bool:
            # An interior root on the branches the 1-D solves take: both residuals
            # decreasing (energy in xi, speed in psi; on either running side).
            if sol is None:
                return False
            psi, xi, jac = sol
            xi_lo, xi_hi = _xi_range(psi, z, dz, P.xi_bounds)
            psi_lo, psi_hi = _psi_domain(z, dz, xi, P.psi_max, side)
            return (
                xi_lo < xi < xi_hi
                and psi_lo < psi < psi_hi
                and jac[1] < 0.0
                and jac[2] < 0.0
                and predict(psi, xi).feasible
            )

        def compiled(psi: float, xi: float, times: tuple[float, ...]):
            # the compiled Newton solve; its prediction serves the checks and the commands
            fast = None
            if self.solver is not None and times:
                fast = self.solver.solve(psi, xi, times, (z, dy, dz, bias, z_t, dy_t, kap, c, mt))
            if fast is None:
                return None
            cache[(fast.psi, fast.xi)] = fast.prediction
            return fast.psi, fast.xi, fast.jac

        def solved(psi: float, xi: float, times: tuple[float, ...], jac=None):
            # an interior root from (psi, xi): compiled, else Broyden steps; or None
            sol = compiled(psi, xi, times)
            if not interior(sol):
                sol = _broyden(residuals, psi, xi, jac or _fd_jacobian(residuals, psi, xi))
            return sol if interior(sol) else None

        sol = solved(warm.psi, warm.xi, warm.liftoff_times, warm.jac) if warm else None
        if sol is None:
            psi, xi = cold_start()
            sol = solved(psi, xi, predict(psi, xi).liftoff_times)
        if sol is not None:
            psi, xi, jac = sol
            clip_e = clip_s = False
        else:
            psi, xi, clip_e, clip_s = self._alternate(neutral(), solve_energy, solve_speed)
            jac = None
        pr = predict(psi, xi)
        clipped = bool(clip_e or clip_s or not pr.feasible)
        if not clipped and not (abs(energy_residual(psi, xi)) <= UNSOLVED_TOL
                                and abs(speed_residual(psi, xi)) <= UNSOLVED_TOL):  # fmt: skip
            clipped = True  # the 1-D solves' fixed point is not a root of both equations
        self._warm = (
            None if clipped else _WarmStart(side, float(psi), float(xi), jac, pr.liftoff_times)
        )
        loss = model_loss(pr) if math.isfinite(pr.rate_integral) else bias
        w = pr.hip_work if math.isfinite(pr.hip_work) else 0.0
        theta = float(touchdown_angle(psi, xi))
        return StrideCommands(
            psi_td=float(psi),
            xi_td=float(xi),
            xi_lo=1.0,
            theta_td=theta,
            touchdown_height=s.length_si(math.cos(theta)),
            dE_required=s.energy_si(e_gap + loss),
            dE_model=s.energy_si(w),
            E_loss_estimate=s.energy_si(loss),
            predicted_apex_height=s.length_si(pr.z),
            predicted_apex_speed=s.speed_si(pr.dy),
            clipped=clipped,
        )

    def _alternate(self, psi: float, solve_energy, solve_speed) -> tuple[float, float, bool, bool]:
        """Fixed point psi = P(X(psi)) (X: energy solve, P: speed solve), secant-accelerated.

        The globally convergent fallback of :meth:`commands`; returns
        (psi, xi, energy clipped, speed clipped).
        """

        def step(psi_in: float) -> tuple[float, float, bool]:
            xi_in, ce = solve_energy(psi_in)
            psi_out, cs = solve_speed(xi_in, psi_in)
            return psi_out, xi_in, ce or cs

        psi_max = self.params.psi_max
        psi_b, _, _ = step(psi)
        h_a, psi_a = psi_b - psi, psi
        for _ in range(self.params.max_iterations):
            psi_c, _, clipped_step = step(psi_b)
            h_b = psi_c - psi_b
            if abs(h_b) < 1e-9:
                break
            if clipped_step or h_b == h_a:
                psi_next = psi_c
            else:
                psi_next = psi_b - h_b * (psi_b - psi_a) / (h_b - h_a)
                psi_next = min(max(psi_next, -psi_max), psi_max)
            psi_a, h_a, psi_b = psi_b, h_b, psi_next
        psi = psi_c
        xi, clip_e = solve_energy(psi)
        psi_check, clip_s = solve_speed(xi, psi)
        return psi, xi, clip_e, clip_s or abs(psi_check - psi) > 1e-6

    def observe(self, apex_before, apex_after, commands: StrideCommands) -> float:
        """Correct the loss estimate from the measured apex energies of one stride (reconstructed).

        Effective loss of the stride L = E_before + dE_model - E_after [J]
        (damping, impacts and hip-work model error together); the bias moves
        by loss_gain*(L - E_loss_estimate) (exponential update, integral action
        on the apex energy error).  Returns the new bias [J].
        """
        s = self.scaling
        e0 = self.energy(apex_before)
        e1 = self.energy(apex_after)
        realised = e0 + commands.dE_model - e1
        self._loss_bias += self.params.loss_gain * s.energy(realised - commands.E_loss_estimate)
        return self.loss_bias
