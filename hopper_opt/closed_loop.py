"""Closed loop: model + controllers -> hybrid system (modes, guards, resets).

A hybrid system is plain data.  Each guard is a named witness function that
is positive inside its mode and fires when it falls through zero (touchdown:
z_t; liftoff: F_z^ground; apex: z_b'), with a named reset map and a target
mode.  Falls are guards without a target: they end the run.  Parameters
(model parameters, gains, stride commands) stay symbolic; ``values`` holds
the numbers of one problem, by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from . import controllers as ctl
from .models import (
    MONOPOD_BOUNDED,
    MONOPOD_PARAMS,
    MONOPOD_STATES,
    PENDULUM_BOUNDED,
    PENDULUM_PARAMS,
    Monopod,
    Pendulum,
)

SX = ca.SX


@dataclass(frozen=True)
class Guard:
    """A witness function of one mode: positive inside, event on a falling crossing."""

    name: str
    mode: str
    expr: SX
    target: str | None  # None: the run stops (a fall)
    reset: SX  # state right after the event


@dataclass(frozen=True)
class HybridSystem:
    """States X, parameters P, one right-hand side per mode, guards and outputs."""

    X: SX
    P: SX
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    modes: tuple[str, ...]
    rhs: dict[str, SX]
    guards: tuple[Guard, ...]
    outputs: dict[str, dict[str, SX]]  # output name -> mode -> expression
    values: dict[str, float] = field(default_factory=dict)
    # the states SimulationOptions.state_limit bounds: the rates and the coordinates that stay
    # bounded in a sound run; the angles and positions that only accumulate (a spinning
    # wheel's angle) and the accumulated works and energies are not bounded (empty: every state)
    mechanical: tuple[str, ...] = ()

    def param_vector(self, overrides: dict[str, float] | None = None) -> np.ndarray:
        """The numbers of P in the order of param_names (SI units), ``overrides`` replacing values."""
        vals = dict(self.values)
        if overrides:
            vals.update(overrides)
        return np.array([vals[n] for n in self.param_names], dtype=float)

    def index(self, name: str) -> int:
        """The position of state ``name`` in X."""
        return self.state_names.index(name)

    def state_vector(self, values: dict[str, float]) -> np.ndarray:
        """A state vector with the named entries set, the others 0."""
        x = np.zeros(len(self.state_names))
        for k, v in values.items():
            x[self.index(k)] = v
        return x

    def output_function(self, mode: str, name: str | None = None) -> ca.Function:
        """(X, P) -> the outputs of ``mode`` stacked in the order of ``outputs``, or the one
        named (SI units)."""
        names = list(self.outputs) if name is None else [name]
        return ca.Function(
            f"outputs_{mode}" if name is None else f"output_{name}_{mode}",
            [self.X, self.P],
            [ca.vertcat(*[self.outputs[n][mode] for n in names])],
        )


# Extra closed-loop states of the monopod, after the 12 of Table 4.1.
MONOPOD_EXTRA = ("int_alpha", "y_v", "W_hip", "W_rw", "E_damper", "E_drag", "E_impact", "J")
MONOPOD_GAINS = (
    "wheel.k_p", "wheel.k_d", "wheel.k_i", "wheel.tau_sat",
    "hip.k_p", "hip.k_d", "hip.angle",
    "gait.theta_td", "gait.psi_td",
    "crit.w_alpha", "crit.w_omega", "crit.w_tau", "crit.w_drag", "crit.omega_max", "crit.tau_max",
)  # fmt: skip
# the tuning criterion's weights are off (0) unless a tuning sets them
CRITERION_DEFAULTS = {
    "crit.w_alpha": 0.0, "crit.w_omega": 0.0, "crit.w_tau": 0.0, "crit.w_drag": 0.0,
    "crit.omega_max": 1.0, "crit.tau_max": 1.0,
}  # fmt: skip
WHEEL_LAWS = ("none", "pd", "pid")
HIP_LAWS = ("none", "standing_pd", "constant_angle_pd", "gait")
PENDULUM_LAWS = ("none", "pd", "pd_wheel_speed")
PENDULUM_GAINS = ("pendulum.k_p", "pendulum.k_d", "pendulum.k_w", "pendulum.w_d", "tau_d")


def criterion_integrand(xs: dict, pv: dict, tau_rw: SX, smooth_eps: float = 0.0) -> SX:
    """Integrand of the tuning criterion (tune.py), J' [1]:

    w_alpha alpha^2 + w_omega (beta'/omega_max)^2 + w_tau (tau_rw/tau_max)^2
    + w_drag K_drag |alpha' + beta'|^3 (the drag power, models.Monopod.tau_drag),
    weights and limits are the ``crit.*`` parameters.
    """
    w = xs["dbeta"]
    wa = xs["dalpha"] + w
    aw = ca.sqrt(wa * wa + smooth_eps**2) if smooth_eps > 0 else ca.fabs(wa)
    w_om, w_tau = pv["crit.w_omega"], pv["crit.w_tau"]
    # a term whose weight is 0 is exactly 0, even with its limit left at 0
    return (
        pv["crit.w_alpha"] * xs["alpha"] ** 2
        + ca.if_else(w_om != 0, w_om * (w / pv["crit.omega_max"]) ** 2, 0)
        + ca.if_else(w_tau != 0, w_tau * (tau_rw / pv["crit.tau_max"]) ** 2, 0)
        + pv["crit.w_drag"] * pv["K_drag"] * aw**3
    )


def monopod_system(wheel_law: str, hip_law: str, smooth_eps: float = 0.0,
                   saturated: bool = False) -> HybridSystem:  # fmt: skip
    """The closed-loop monopod: flight/stance, touchdown/liftoff/apex, falls.

    ``saturated``: the wheel torque is clipped to +-``wheel.tau_sat`` (controllers.saturate);
    without it the expressions have no clip at all, so that a run without a motor limit is
    the same computation, to the last bit, as before the limit existed.

    Extra states: int_alpha (PID integral, (4.14)), y_v (virtual toe of the
    gait controller, set at touchdown) and energy accounts [J]: hip and wheel
    motor work, damper and drag dissipation, touchdown impact loss.
    """
    if wheel_law not in WHEEL_LAWS:
        raise ValueError(f"wheel law must be one of {WHEEL_LAWS}, not {wheel_law!r}")
    if hip_law not in HIP_LAWS:
        raise ValueError(f"hip law must be one of {HIP_LAWS}, not {hip_law!r}")
    names = MONOPOD_STATES + MONOPOD_EXTRA
    X = SX.sym("X", len(names))
    P = SX.sym("P", len(MONOPOD_PARAMS) + len(MONOPOD_GAINS))
    param_names = MONOPOD_PARAMS + MONOPOD_GAINS
    pv = {n: P[i] for i, n in enumerate(param_names)}
    xs = {n: X[i] for i, n in enumerate(names)}
    x12 = X[: len(MONOPOD_STATES)]
    base = Monopod.build(smooth_eps)
    model = Monopod(
        x=x12,
        p=P[: len(MONOPOD_PARAMS)],
        tau_hip=base.tau_hip,
        tau_rw=base.tau_rw,
        smooth_eps=smooth_eps,
    )
    kn = model.kin()
    alpha, dalpha = xs["alpha"], xs["dalpha"]

    if wheel_law == "none":
        tau_rw = SX(0)
    elif wheel_law == "pd":
        tau_rw = ctl.wheel_pd(alpha, dalpha, pv["wheel.k_p"], pv["wheel.k_d"])
    else:
        tau_rw = ctl.wheel_pid(
            alpha, dalpha, xs["int_alpha"], pv["wheel.k_p"], pv["wheel.k_d"], pv["wheel.k_i"]
        )
    if saturated and wheel_law != "none":  # the motor's limit
        tau_rw = ctl.saturate(tau_rw, pv["wheel.tau_sat"])

    phi, dphi = kn["phi"], kn["dphi"]
    tau_hip: dict[str, SX] = {}
    for mode in ("flight", "stance"):
        if hip_law == "none":
            tau_hip[mode] = SX(0)
        elif hip_law == "standing_pd":
            tau_hip[mode] = ctl.hip_standing_pd(phi, dphi, pv["hip.k_p"], pv["hip.k_d"])
        elif hip_law == "constant_angle_pd":
            tau_hip[mode] = ctl.hip_constant_angle_pd(
                phi, dphi, pv["hip.angle"], pv["hip.k_p"], pv["hip.k_d"]
            )
        elif mode == "flight":
            tau_hip[mode] = ctl.hip_flight_pd(
                phi, dphi, pv["gait.theta_td"], pv["hip.k_p"], pv["hip.k_d"]
            )
        else:
            psi = ctl.virtual_leg_angle(xs["y_b"], xs["z_b"], xs["y_v"])
            tau_hip[mode] = ctl.hip_stance_virtual_leg(kn["rho"], phi, psi, kn["F_spring"])

    rhs, outputs = {}, {}
    sub_from = ca.vertcat(model.tau_hip, model.tau_rw)
    per_mode_out: dict[str, dict[str, SX]] = {}
    for mode in ("flight", "stance"):
        sub_to = ca.vertcat(tau_hip[mode], tau_rw)
        sol = model.solve(mode)
        acc = [sol["dd" + n] for n in ("y_b", "z_b", "y_t", "z_t", "beta", "alpha")]
        pw = model.powers()
        extra = ca.vertcat(
            alpha, 0, pw["hip"], pw["wheel"], pw["damper"], pw["drag"], 0,
            criterion_integrand(xs, pv, tau_rw, smooth_eps),
        )  # int_alpha, y_v, energy accounts, tuning criterion  # fmt: skip
        f = ca.vertcat(x12[6:12], *acc, extra)
        if mode == "stance":  # the toe is pinned: no drift of its position
            f[2] = 0
            f[3] = 0
        rhs[mode] = ca.substitute(f, sub_from, sub_to)
        energy = model.energy()["total"]
        out = {
            "rho": kn["rho"],
            "theta": kn["theta"],
            "tau_hip": tau_hip[mode],
            "tau_rw": tau_rw,
            "tau_drag": model.tau_drag(),  # with the sign of the wheel's rate against the air
            "F_ground_y": sol["F_ground_y"],
            "F_ground_z": sol["F_ground_z"],
            "F_spring": kn["F_spring"],
            "energy": energy,
        }
        per_mode_out[mode] = {k: ca.substitute(v, sub_from, sub_to) for k, v in out.items()}
    for k in per_mode_out["flight"]:
        outputs[k] = {m: per_mode_out[m][k] for m in ("flight", "stance")}

    i = {n: k for k, n in enumerate(names)}
    # touchdown: the toe sticks and loses its velocity (inelastic impact of m_t)
    td = ca.SX(X)
    td[i["z_t"]] = 0
    td[i["dy_t"]] = 0
    td[i["dz_t"]] = 0
    td[i["y_v"]] = xs["y_b"] + xs["z_b"] * ca.tan(pv["gait.psi_td"])
    td[i["E_impact"]] = xs["E_impact"] + 0.5 * pv["m_t"] * (xs["dy_t"] ** 2 + xs["dz_t"] ** 2)
    same = ca.SX(X)
    # the apex is located to event_tol; its residual dz_b (~1e-15 m/s) is set to
    # 0 so that the guard cannot fire a second time right after the restart
    apex = ca.SX(X)
    apex[i["dz_b"]] = 0
    F_gz = per_mode_out["stance"]["F_ground_z"]
    guards = [
        Guard("touchdown", "flight", xs["z_t"], "stance", td),
        Guard("liftoff", "stance", F_gz, "flight", same),
        Guard("apex", "flight", xs["dz_b"], "flight", apex),
    ]
    rho_min = 1e-3 * pv["rho_0"]
    for mode in ("flight", "stance"):
        guards += [
            Guard("fall_body_below_toe", mode, xs["z_b"] - xs["z_t"], None, same),
            Guard("fall_leg_collapsed", mode, kn["rho"] - rho_min, None, same),
            Guard("fall_body_below_ground", mode, xs["z_b"], None, same),
        ]
    return HybridSystem(
        X=X,
        P=P,
        state_names=names,
        param_names=param_names,
        modes=("flight", "stance"),
        rhs=rhs,
        guards=tuple(guards),
        outputs=outputs,
        mechanical=MONOPOD_BOUNDED,
    )


def pendulum_system(law: str) -> HybridSystem:
    """The closed-loop reaction-wheel pendulum (2.9) with (2.11) or (2.17).

    One mode, no guards; tau_d is a constant disturbance torque on the
    pendulum [N m].  Extra state W_motor: the motor's work [J].
    """
    if law not in PENDULUM_LAWS:
        raise ValueError(f"pendulum law must be one of {PENDULUM_LAWS}, not {law!r}")
    names = ("theta", "beta", "dtheta", "dbeta", "W_motor", "W_dist")
    X = SX.sym("X", len(names))
    param_names = PENDULUM_PARAMS + PENDULUM_GAINS
    P = SX.sym("P", len(param_names))
    pv = {n: P[i] for i, n in enumerate(param_names)}
    base = Pendulum.build()
    pend = Pendulum(x=X[:4], p=P[: len(PENDULUM_PARAMS)], tau=base.tau)
    theta, dtheta, dbeta = X[0], X[2], X[3]
    if law == "none":
        tau = SX(0)
    elif law == "pd":
        tau = ctl.pendulum_pd(theta, dtheta, pv["pendulum.k_p"], pv["pendulum.k_d"])
    else:
        tau = ctl.pendulum_pd_wheel_speed(
            theta,
            dtheta,
            dbeta,
            pv["pendulum.k_p"],
            pv["pendulum.k_d"],
            pv["pendulum.k_w"],
            pv["pendulum.w_d"],
        )
    f = pend.rhs(tau, pv["tau_d"])
    rhs = ca.vertcat(f, tau * dbeta, pv["tau_d"] * dtheta)
    energy = ca.substitute(pend.energy(), base.tau, tau)
    return HybridSystem(
        X=X,
        P=P,
        state_names=names,
        param_names=param_names,
        modes=("free",),
        rhs={"free": rhs},
        guards=(),
        outputs={"tau": {"free": tau}, "energy": {"free": energy}},
        mechanical=PENDULUM_BOUNDED,
    )
