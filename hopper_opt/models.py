"""The thesis's models as CasADi SX expressions with symbolic parameters.

Every model is plain data: named states, named parameters (symbols, no numbers)
and functions that build expressions of them.  The simulator and the optimiser
share these expressions.

Conventions (one place, used everywhere):

* planar, y forward, z up, angles counter-clockwise (Tables 2.2, 4.1, 4.2);
* absolute leg angle phi = theta + alpha, toe - body = rho*(sin phi, -cos phi);
* spring force F_s = -k (rho - rho_0) - d rho' (positive when compressed) acts on
  the body along e_r = (body - toe)/rho;
* tau_hip acts on the leg (counter-clockwise), -tau_hip on the body (4.2);
  tau_rw acts on the wheel, -tau_rw on the body (4.1)-(4.2);
* the leg force on the body is F = F_s e_r - (tau_hip/rho) e_perp with
  e_perp = (cos phi, sin phi): the moment balance of the massless leg.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

SX = ca.SX


class _NamedParameters:
    """Parameters by name: ``par()['k']`` is the symbol of k."""

    def par(self) -> dict[str, SX]:
        return {n: self.p[i] for i, n in enumerate(self.params)}


def signed_square(w: SX, smooth_eps: float = 0.0) -> SX:
    """sgn(w)*w^2 of (5.2).

    With ``smooth_eps > 0`` it is w*sqrt(w^2 + eps^2), which is C-infinity and
    differs from w|w| by at most eps*|w|: used where second derivatives are
    taken (the optimiser).  ``smooth_eps = 0`` is the exact w|w| (simulator).
    """
    if smooth_eps > 0.0:
        return w * ca.sqrt(w * w + smooth_eps * smooth_eps)
    return w * ca.fabs(w)


# ----------------------------------------------------------------------------
# Reaction-wheel pendulum, Ch. 2
# ----------------------------------------------------------------------------

PENDULUM_STATES = ("theta", "beta", "dtheta", "dbeta")
PENDULUM_PARAMS = ("g", "m_rw", "m_p", "I_rw", "I_p", "rho_rw", "rho_p")


@dataclass(frozen=True)
class Pendulum(_NamedParameters):
    """Reaction-wheel pendulum (2.1)-(2.9): theta from hanging down, beta relative."""

    x: SX
    p: SX
    tau: SX
    states: tuple[str, ...] = PENDULUM_STATES
    params: tuple[str, ...] = PENDULUM_PARAMS

    @staticmethod
    def build() -> Pendulum:
        """The pendulum with fresh symbols: x = (theta, beta, theta', beta'), p, tau."""
        return Pendulum(x=SX.sym("x", 4), p=SX.sym("p", len(PENDULUM_PARAMS)), tau=SX.sym("tau"))

    def lumped(self) -> dict[str, SX]:
        """m, rho (2.5) and I (2.3) of the whole system."""
        q = self.par()
        m = q["m_rw"] + q["m_p"]
        rho = (q["m_rw"] * q["rho_rw"] + q["m_p"] * q["rho_p"]) / m
        inertia = q["I_p"] + q["m_rw"] * q["rho_rw"] ** 2 + q["m_p"] * q["rho_p"] ** 2
        return {"m": m, "rho": rho, "I": inertia}

    def rhs(self, tau: SX | None = None, tau_d: SX | float = 0.0) -> SX:
        """(2.9), with a disturbance torque tau_d [N m] on the pendulum.

        x' = [theta', beta', theta'', beta''] with
        theta'' = (-tau - m g rho sin(theta) + tau_d)/I,
        beta''  = tau/I_rw - theta''.
        """
        tau = self.tau if tau is None else tau
        q, L = self.par(), self.lumped()
        theta, dtheta, dbeta = self.x[0], self.x[2], self.x[3]
        ddtheta = (-tau - L["m"] * q["g"] * L["rho"] * ca.sin(theta) + tau_d) / L["I"]
        ddbeta = tau / q["I_rw"] - ddtheta
        return ca.vertcat(dtheta, dbeta, ddtheta, ddbeta)

    def energy(self) -> SX:
        """Mechanical energy K + P of (2.2) and (2.4) [J]."""
        q, L = self.par(), self.lumped()
        theta, dtheta, dbeta = self.x[0], self.x[2], self.x[3]
        kin = 0.5 * q["I_rw"] * (dbeta + dtheta) ** 2 + 0.5 * L["I"] * dtheta**2
        return kin + L["m"] * q["g"] * L["rho"] * (1 - ca.cos(theta))

    def linearisation(self) -> tuple[SX, SX]:
        """(2.10)/(2.15): A, B of x_bar' = A x_bar + B tau about theta = pi.

        State x_bar = [theta - pi, beta, theta', beta'] (the model's order; (2.15)
        prints [theta_bar, theta_bar', beta, beta']).
        """
        xb = SX.sym("xb", 4)
        tau = SX.sym("tau")
        f = ca.substitute(self.rhs(tau), ca.vertcat(self.x, self.tau), ca.vertcat(xb, tau))
        f = ca.substitute(f, xb[0], xb[0] + np.pi)
        at = ca.vertcat(xb, tau)
        jac_x = ca.substitute(ca.jacobian(f, xb), at, ca.DM.zeros(5))
        jac_u = ca.substitute(ca.jacobian(f, tau), at, ca.DM.zeros(5))
        return jac_x, jac_u


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """C(A, B) = [B, AB, A^2 B, ...] of (2.16)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    cols = [B]
    for _ in range(A.shape[0] - 1):
        cols.append(A @ cols[-1])
    return np.hstack(cols)


# ----------------------------------------------------------------------------
# SLIP-T, Ch. 3
# ----------------------------------------------------------------------------

SLIPT_STATES = ("y_b", "z_b", "y_t", "z_t", "dy_b", "dz_b", "dy_t", "dz_t")
SLIPT_PARAMS = ("g", "k", "d", "m_b", "m_t", "rho_0")


def leg_kinematics(y_b, z_b, y_t, z_t, dy_b, dz_b, dy_t, dz_t) -> dict[str, SX]:
    """rho, phi, rho', phi' of the leg from body and toe positions/velocities.

    toe - body = rho (sin phi, -cos phi).
    """
    ly, lz = y_t - y_b, z_t - z_b
    dly, dlz = dy_t - dy_b, dz_t - dz_b
    rho = ca.sqrt(ly * ly + lz * lz)
    phi = ca.atan2(ly, -lz)
    drho = (ly * dly + lz * dlz) / rho
    dphi = (-lz * dly + ly * dlz) / (rho * rho)
    return {"rho": rho, "phi": phi, "drho": drho, "dphi": dphi}


@dataclass(frozen=True)
class SlipT(_NamedParameters):
    """SLIP-T (3.4)/(3.5): point-mass body held level, massless leg, toe mass."""

    x: SX
    p: SX
    tau: SX
    states: tuple[str, ...] = SLIPT_STATES
    params: tuple[str, ...] = SLIPT_PARAMS

    @staticmethod
    def build() -> SlipT:
        """SLIP-T with fresh symbols: x of (3.4), p = SLIPT_PARAMS, hip torque tau."""
        return SlipT(x=SX.sym("x", 8), p=SX.sym("p", len(SLIPT_PARAMS)), tau=SX.sym("tau"))

    def kin(self) -> dict[str, SX]:
        """Leg length rho, angle phi and their rates (toe - body = rho (sin phi, -cos phi))."""
        return leg_kinematics(*[self.x[i] for i in range(8)])

    def rhs(self, phase: str) -> SX:
        """(3.4) in flight (body ballistic) or (3.5) in stance (toe pinned)."""
        q = self.par()
        return _slipt_rhs(
            self.x, self.tau, phase, q["g"], q["k"], q["d"], q["m_b"], q["m_t"], q["rho_0"]
        )


def _slipt_rhs(x: SX, tau: SX, phase: str, g, k, d, m_b, m_t, rho_0) -> SX:
    """SLIP-T (3.4)/(3.5); with g = m_b = rho_0 = 1, k = kappa, d = c, m_t = n_t
    it is the dimensionless (3.9)/(3.10)."""
    kn = leg_kinematics(*[x[i] for i in range(8)])
    rho, th, drho = kn["rho"], kn["phi"], kn["drho"]
    s, c = ca.sin(th), ca.cos(th)
    spring = k * (rho - rho_0) + d * drho  # = -F_s
    if phase == "flight":
        acc = ca.vertcat(
            0,
            -g,
            tau * c / (m_t * rho) - s * spring / m_t,
            tau * s / (m_t * rho) + c * spring / m_t - g,
        )
    elif phase == "stance":
        acc = ca.vertcat(
            -tau * c / (m_b * rho) + s * spring / m_b,
            -tau * s / (m_b * rho) - c * spring / m_b - g,
            0,
            0,
        )
    else:
        raise ValueError(f"phase must be 'flight' or 'stance', not {phase!r}")
    return ca.vertcat(x[4:8], acc)


SLIPT_DIMLESS_PARAMS = ("kappa", "c", "n_t")


@dataclass(frozen=True)
class SlipTDimensionless(_NamedParameters):
    """SLIP-T in the dimensionless form (3.9)/(3.10) (Table 3.4: m = rho_0 = g = 1)."""

    x: SX
    p: SX
    tau: SX
    states: tuple[str, ...] = SLIPT_STATES
    params: tuple[str, ...] = SLIPT_DIMLESS_PARAMS

    @staticmethod
    def build() -> SlipTDimensionless:
        """Dimensionless SLIP-T with fresh symbols: x of (3.9), p = (kappa, c, n_t), tau."""
        return SlipTDimensionless(x=SX.sym("x", 8), p=SX.sym("p", 3), tau=SX.sym("tau"))

    def rhs(self, phase: str) -> SX:
        """(3.9) in flight or (3.10) in stance; tau is tau/(m g rho_0)."""
        kappa, c_d, n_t = self.p[0], self.p[1], self.p[2]
        return _slipt_rhs(self.x, self.tau, phase, 1, kappa, c_d, 1, n_t, 1)


def slipt_dimensionless_params(g, k, d, m_b, m_t, rho_0) -> dict[str, float]:
    """Table 3.4: kappa = k rho_0/(m g), c = d rho_0/(lambda m g), n_t = m_t/m.

    c as printed makes c*rho_bar' (rho_bar' = lambda rho'/rho_0) equal to
    d rho'/(m g); lambda = sqrt(rho_0/g) (3.7).
    """
    lam = np.sqrt(rho_0 / g)
    return {
        "kappa": k * rho_0 / (m_b * g),
        "c": d * rho_0 / (lam * m_b * g),
        "n_t": m_t / m_b,
        "lambda": lam,
    }


# ----------------------------------------------------------------------------
# Monopod with reaction / drag wheel, Ch. 4 and 5
# ----------------------------------------------------------------------------

MONOPOD_STATES = (
    "y_b", "z_b", "y_t", "z_t", "beta", "alpha",
    "dy_b", "dz_b", "dy_t", "dz_t", "dbeta", "dalpha",
)  # fmt: skip
# The states SimulationOptions.state_limit bounds: the heights and the body angle, and every
# rate.  The wheel's angle beta and the horizontal positions only accumulate (a wheel at a
# steady 3000 rad/s passes 1e6 rad in 5 min), so they are not signs of an unstable loop.
MONOPOD_BOUNDED = ("z_b", "z_t", "alpha", "dy_b", "dz_b", "dy_t", "dz_t", "dbeta", "dalpha")
PENDULUM_BOUNDED = ("dtheta", "dbeta")  # the pendulum's angle may go round and round too
MONOPOD_PARAMS = ("g", "k", "d", "m_rw", "m_b", "m_t", "I_rw", "I_b", "rho_0", "K_drag")
FLIGHT_UNKNOWNS = (
    "ddy_b", "ddz_b", "ddbeta", "ddalpha", "ddy_t", "ddz_t",
    "F_rw_y", "F_rw_z", "F_leg_y", "F_leg_z",
)  # fmt: skip
STANCE_UNKNOWNS = (
    "ddy_b", "ddz_b", "ddbeta", "ddalpha",
    "F_rw_y", "F_rw_z", "F_leg_y", "F_leg_z", "F_ground_y", "F_ground_z",
)  # fmt: skip
PHASES = ("flight", "stance")


@dataclass(frozen=True)
class Monopod(_NamedParameters):
    """Planar monopod with reaction wheel (4.1)-(4.4) and drag wheel (5.2)-(5.5).

    ``x`` is the 12-state of Table 4.1 in the order of MONOPOD_STATES, ``p`` the
    parameters of MONOPOD_PARAMS, ``tau_hip`` and ``tau_rw`` the two actuator
    torques [N m].  K_drag = 0 is the plain reaction wheel.
    """

    x: SX
    p: SX
    tau_hip: SX
    tau_rw: SX
    smooth_eps: float = 0.0
    states: tuple[str, ...] = MONOPOD_STATES
    params: tuple[str, ...] = MONOPOD_PARAMS

    @staticmethod
    def build(smooth_eps: float = 0.0) -> Monopod:
        """The monopod with fresh symbols: x = MONOPOD_STATES, p, hip and wheel torques;
        ``smooth_eps`` > 0 smooths |.| and sign(.) of the drag torque for the NLP."""
        return Monopod(
            x=SX.sym("x", 12),
            p=SX.sym("p", len(MONOPOD_PARAMS)),
            tau_hip=SX.sym("tau_hip"),
            tau_rw=SX.sym("tau_rw"),
            smooth_eps=smooth_eps,
        )

    def s(self) -> dict[str, SX]:
        """The states by name."""
        return {n: self.x[i] for i, n in enumerate(self.states)}

    def kin(self) -> dict[str, SX]:
        """Mid-state variables of Table 4.2: rho, phi = theta + alpha, theta, rates, F_s."""
        s, q = self.s(), self.par()
        kn = leg_kinematics(
            s["y_b"], s["z_b"], s["y_t"], s["z_t"], s["dy_b"], s["dz_b"], s["dy_t"], s["dz_t"]
        )
        kn["theta"] = kn["phi"] - s["alpha"]
        kn["dtheta"] = kn["dphi"] - s["dalpha"]
        kn["F_spring"] = -q["k"] * (kn["rho"] - q["rho_0"]) - q["d"] * kn["drho"]
        return kn

    def wheel_rate(self) -> SX:
        """The wheel's absolute angular rate alpha' + beta' [rad/s]: its rate against the air."""
        s = self.s()
        return s["dalpha"] + s["dbeta"]

    def tau_drag(self) -> SX:
        """Signed drag torque K_drag sgn(w) w^2 of (5.2) on the wheel [N m], w = alpha' + beta'.

        (5.2) prints beta', the rate relative to the body; the blades move
        against the still air at the absolute rate w, and the air takes the
        reaction (the body row of (5.4)/(5.5) has no drag term), so the drag
        power tau_drag*w = K_drag |w|^3 is never negative.  In the thesis's
        runs the body is held level, alpha' ~ 0, and the two agree.
        """
        return self.par()["K_drag"] * signed_square(self.wheel_rate(), self.smooth_eps)

    def mass_matrix(self, phase: str) -> tuple[SX, SX]:
        """M and f of M x = f (4.5) for one phase; f is (5.4) or (5.5).

        Unknowns: FLIGHT_UNKNOWNS or STANCE_UNKNOWNS.  Rows: wheel (4.1) y, z,
        rotation; body (4.2) y, z, rotation; then the leg, (4.3) in flight (toe
        y, z, axial spring, moment) or (4.4) in stance (ground y, z, moment,
        axial spring).
        """
        q, kn = self.par(), self.kin()
        m_rw, m_b, m_t, g = q["m_rw"], q["m_b"], q["m_t"], q["g"]
        rho, phi = kn["rho"], kn["phi"]
        sp, cp = ca.sin(phi), ca.cos(phi)
        M = SX.zeros(10, 10)
        # columns 0..3: ddy_b, ddz_b, ddbeta, ddalpha
        M[0, 0] = m_rw
        M[1, 1] = m_rw
        M[2, 2] = q["I_rw"]
        M[2, 3] = q["I_rw"]
        M[3, 0] = m_b
        M[4, 1] = m_b
        M[5, 3] = q["I_b"]
        rw_y, rw_z, leg_y, leg_z = (6, 7, 8, 9) if phase == "flight" else (4, 5, 6, 7)
        M[0, rw_y] = 1
        M[1, rw_z] = 1
        M[3, rw_y] = -1
        M[3, leg_y] = -1
        M[4, rw_z] = -1
        M[4, leg_z] = -1
        tau_hip, tau_rw = self.tau_hip, self.tau_rw
        head = [0, -m_rw * g, tau_rw - self.tau_drag(), 0, -m_b * g, -tau_rw - tau_hip]
        if phase == "flight":
            M[6, 4] = m_t
            M[6, leg_y] = 1
            M[7, 5] = m_t
            M[7, leg_z] = 1
            M[8, leg_z] = cp
            M[8, leg_y] = -sp
            M[9, 4] = m_t * rho * cp
            M[9, 5] = m_t * rho * sp
            tail = [0, -m_t * g, kn["F_spring"], tau_hip - m_t * g * rho * sp]
        elif phase == "stance":
            M[6, 8] = 1
            M[6, leg_y] = -1
            M[7, 9] = 1
            M[7, leg_z] = -1
            M[8, leg_y] = rho * cp
            M[8, leg_z] = rho * sp
            M[9, leg_z] = cp
            M[9, leg_y] = -sp
            tail = [0, m_t * g, -tau_hip, kn["F_spring"]]
        else:
            raise ValueError(f"phase must be 'flight' or 'stance', not {phase!r}")
        return M, ca.vertcat(*head, *tail)

    def solve(self, phase: str, method: str = "elimination") -> dict[str, SX]:
        """Accelerations and internal/ground forces of M x = f (4.5), by name.

        ``method='elimination'`` solves M x = f by block elimination of its
        structure (small expressions, used by the simulator and the optimiser):
        wheel + body rows give (m_b + m_rw) b'' = F_leg - (m_b + m_rw) g; the
        leg's axial and moment rows give F_leg = F_s e_r - (tau_hip/rho) e_perp;
        the rotation rows give alpha'' and beta''.  ``method='qr'`` hands M, f
        to CasADi's symbolic solve (the reference the elimination is tested
        against).
        """
        names = FLIGHT_UNKNOWNS if phase == "flight" else STANCE_UNKNOWNS
        if phase not in PHASES:
            raise ValueError(f"phase must be 'flight' or 'stance', not {phase!r}")
        if method == "qr":
            M, f = self.mass_matrix(phase)
            sol = ca.solve(M, f)
            out = {n: sol[i] for i, n in enumerate(names)}
        elif method == "elimination":
            out = self._eliminate(phase)
        else:
            raise ValueError(f"method must be 'elimination' or 'qr', not {method!r}")
        if phase == "stance":
            out["ddy_t"] = SX(0)
            out["ddz_t"] = SX(0)
        else:
            out["F_ground_y"] = SX(0)
            out["F_ground_z"] = SX(0)
        return out

    def _eliminate(self, phase: str) -> dict[str, SX]:
        q, kn = self.par(), self.kin()
        g, m_rw, m_b, m_t = q["g"], q["m_rw"], q["m_b"], q["m_t"]
        fy, fz = leg_force_closed_form(self)
        M_B = m_b + m_rw
        out = {"ddy_b": fy / M_B, "ddz_b": fz / M_B - g}
        out["F_rw_y"] = -m_rw * out["ddy_b"]
        out["F_rw_z"] = -m_rw * (out["ddz_b"] + g)
        out["F_leg_y"], out["F_leg_z"] = fy, fz
        out["ddalpha"] = (-self.tau_rw - self.tau_hip) / q["I_b"]
        out["ddbeta"] = (self.tau_rw - self.tau_drag()) / q["I_rw"] - out["ddalpha"]
        if phase == "flight":
            out["ddy_t"] = -fy / m_t
            out["ddz_t"] = -fz / m_t - g
        else:
            out["F_ground_y"] = fy
            out["F_ground_z"] = fz + m_t * g
        del kn
        return out

    def rhs(self, phase: str) -> SX:
        """x' for one phase: velocities, then the accelerations of M x = f."""
        a = self.solve(phase)
        acc = [a["dd" + n] for n in ("y_b", "z_b", "y_t", "z_t", "beta", "alpha")]
        return ca.vertcat(self.x[6:12], *acc)

    def energy(self, phase: str = "flight") -> dict[str, SX]:
        """Kinetic, potential and total mechanical energy [J].

        In stance the toe is at rest, so its kinetic term is zero there as it
        should be; the expression is the same in both phases.
        """
        s, q, kn = self.s(), self.par(), self.kin()
        M_B = q["m_b"] + q["m_rw"]
        kin = (
            0.5 * M_B * (s["dy_b"] ** 2 + s["dz_b"] ** 2)
            + 0.5 * q["I_b"] * s["dalpha"] ** 2
            + 0.5 * q["I_rw"] * (s["dalpha"] + s["dbeta"]) ** 2
            + 0.5 * q["m_t"] * (s["dy_t"] ** 2 + s["dz_t"] ** 2)
        )
        pot = (
            M_B * q["g"] * s["z_b"]
            + q["m_t"] * q["g"] * s["z_t"]
            + 0.5 * q["k"] * (kn["rho"] - q["rho_0"]) ** 2
        )
        return {"kinetic": kin, "potential": pot, "total": kin + pot}

    def powers(self) -> dict[str, SX]:
        """Power flows [W]: hip and wheel motors in, damper and drag out.

        hip: tau_hip*theta' (the motor between body and leg); wheel motor:
        tau_rw*beta'; damper: d rho'^2; drag: the drag torque times the wheel's
        absolute rate alpha' + beta' (the air takes the reaction), K_drag |w|^3 >= 0.
        """
        s, q, kn = self.s(), self.par(), self.kin()
        return {
            "hip": self.tau_hip * kn["dtheta"],
            "wheel": self.tau_rw * s["dbeta"],
            "damper": q["d"] * kn["drho"] ** 2,
            "drag": self.tau_drag() * self.wheel_rate(),
        }

    def angular_momentum_body_wheel(self) -> SX:
        """Angular momentum of body + wheel about their common CoM [kg m^2/s]."""
        s, q = self.s(), self.par()
        return q["I_b"] * s["dalpha"] + q["I_rw"] * (s["dalpha"] + s["dbeta"])


def leg_force_closed_form(model: Monopod) -> tuple[SX, SX]:
    """Leg force on the body, F_s e_r - (tau_hip/rho) e_perp [N] (y, z).

    The independent closed form the mass-matrix solution is checked against.
    """
    kn = model.kin()
    rho, phi, fs = kn["rho"], kn["phi"], kn["F_spring"]
    fy = -fs * ca.sin(phi) - model.tau_hip / rho * ca.cos(phi)
    fz = fs * ca.cos(phi) - model.tau_hip / rho * ca.sin(phi)
    return fy, fz
