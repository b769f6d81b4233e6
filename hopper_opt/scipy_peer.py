"""A SciPy peer of the event simulator: the same closed-loop hybrid monopod on
``scipy.integrate.solve_ivp``, written independently of the CasADi model.

This is the benchmark's reference implementation (``hopper-opt bench``), written
the way a competent SciPy user would write it from the README's conventions:

* state (14): y_b, z_b, y_t, z_t, beta, alpha, dy_b, dz_b, dy_t, dz_t, dbeta,
  dalpha, int_alpha, y_v (the energy accounts and the criterion integral of the
  CasADi closed loop are left out: they do not act back on the motion);
* leg: rho, phi = atan2(y_t - y_b, -(z_t - z_b)), F_s = -k (rho - rho_0) - d rho';
  the leg force on the body F = F_s e_r - (tau_hip/rho) e_perp, e_r = (body -
  toe)/rho = (-sin phi, cos phi), e_perp = (cos phi, sin phi);
* body + wheel: (m_b + m_rw) b'' = F - (m_b + m_rw) g; toe m_t t'' = -F - m_t g
  in flight, pinned in stance; I_b alpha'' = -tau_rw - tau_hip; I_rw (beta'' +
  alpha'') = tau_rw - K_drag sgn(w) w^2 with the wheel's absolute rate w = alpha' + beta';
* controllers (hopper_opt/controllers.py): wheel pd/pid on the reaction
  (tau_rw = k_p alpha + k_d alpha' + k_i int alpha); hip standing_pd
  -k_p phi - k_d phi', constant_angle_pd -k_p (phi - phi_des) - k_d phi', gait:
  flight -k_p (phi - theta_td) - k_d phi', stance rho F_s tan(psi - phi) with
  psi = atan2(y_v - y_b, z_b);
* events (terminal, falling through zero): touchdown z_t (flight), liftoff
  F_z^ground = F_z + m_t g (stance), apex z_b' (flight) and the falls (body
  below the toe, leg below 1e-3 rho_0, body below the ground).  A guard whose
  witness is not positive at a restart is armed by a rising-crossing event
  first (after liftoff the flight hip PD pushes the toe slightly into the
  ground; after an apex z_b' starts at 0), which is the simulator's semantics;
* resets: touchdown zeroes the toe's velocity and z_t and places the virtual
  toe y_v = y_b + z_b tan(psi_td); apex sets z_b' = 0; liftoff none;
* the gait planner is shared: hopper_opt.gait_loop.GaitLoop gives the stride
  commands at the start and at every apex, exactly as in the event simulator.
  Only the integration and event handling are the peer's own.

The right-hand side is scalar ``math`` (the fastest form in Python for 14
states); ``vectorized=True`` switches to a numpy form that takes (14, k)
arrays, which makes the finite-difference Jacobians of the implicit methods one
call instead of 14.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from scipy.integrate import solve_ivp

from .models import MONOPOD_STATES
from .problem import Problem
from .simulate import Event, StopRun

PEER_STATES = MONOPOD_STATES + ("int_alpha", "y_v")
N_STATES = len(PEER_STATES)
I = {n: k for k, n in enumerate(PEER_STATES)}


@dataclass
class PeerResult:
    """A peer run: grid samples, events, stop reason, timing."""

    t: np.ndarray
    X: np.ndarray  # rows = samples, columns = PEER_STATES
    events: list[tuple[float, str]]
    stop_reason: str
    wall_time_s: float
    t_final: float
    x_final: np.ndarray
    nfev: int = 0
    restarts: int = 0
    timing: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the peer run reached its horizon."""
        return self.stop_reason == "horizon"


class PeerModel:
    """The closed loop of one monopod problem case, in numpy/math."""

    def __init__(self, problem: Problem):
        if problem.model != "monopod":
            raise ValueError("the SciPy peer models the monopod")
        self.problem = problem
        p = problem.parameters
        c = problem.controllers
        self.wheel_law = c["wheel"]["law"]
        self.hip_law = c["hip"]["law"]
        self.par = dict(
            g=p["g"], k=p["k"], d=p["d"], M=p["m_b"] + p["m_rw"], m_t=p["m_t"],
            I_rw=p["I_rw"], I_b=p["I_b"], rho_0=p["rho_0"], K=p["K_drag"],
            wkp=c["wheel"]["k_p"], wkd=c["wheel"]["k_d"], wki=c["wheel"]["k_i"],
            sat=c["wheel"]["tau_sat"],
            hkp=c["hip"]["k_p"], hkd=c["hip"]["k_d"], angle=c["hip"]["angle"],
        )  # fmt: skip
        self.commands = {"theta_td": 0.0, "psi_td": 0.0}

    # ------------------------------------------------------------------ rhs
    def rhs(self, mode: str):
        """f(t, x) of one mode, scalar math, 14 floats in and out."""
        q = self.par
        g, k, d, M, m_t = q["g"], q["k"], q["d"], q["M"], q["m_t"]
        I_rw, I_b, rho_0, K = q["I_rw"], q["I_b"], q["rho_0"], q["K"]
        wkp, wkd, wki, sat = q["wkp"], q["wkd"], q["wki"], q["sat"]
        hkp, hkd, angle = q["hkp"], q["hkd"], q["angle"]
        wl, hl = self.wheel_law, self.hip_law
        cmd = self.commands
        flight = mode == "flight"
        sqrt, atan2, tan = math.sqrt, math.atan2, math.tan
        array = np.array

        def f(t, x):
            y_b, z_b, y_t, z_t, _beta, alpha, dy_b, dz_b, dy_t, dz_t, dbeta, dalpha, int_a, y_v = x
            ly, lz = y_t - y_b, z_t - z_b
            dly, dlz = dy_t - dy_b, dz_t - dz_b
            rho2 = ly * ly + lz * lz
            rho = sqrt(rho2)
            s, c = ly / rho, -lz / rho  # sin phi, cos phi
            drho = (ly * dly + lz * dlz) / rho
            F_s = -k * (rho - rho_0) - d * drho
            if wl == "none":
                tau_rw = 0.0
            elif wl == "pd":
                tau_rw = wkp * alpha + wkd * dalpha
            else:
                tau_rw = wkp * alpha + wkd * dalpha + wki * int_a
            if sat > 0:
                tau_rw = min(max(tau_rw, -sat), sat)
            if hl == "none":
                tau_hip = 0.0
            elif hl == "gait" and not flight:
                phi = atan2(ly, -lz)
                tau_hip = rho * F_s * tan(atan2(y_v - y_b, z_b) - phi)
            else:
                phi = atan2(ly, -lz)
                dphi = (-lz * dly + ly * dlz) / rho2
                if hl == "standing_pd":
                    tau_hip = -hkp * phi - hkd * dphi
                elif hl == "constant_angle_pd":
                    tau_hip = -hkp * (phi - angle) - hkd * dphi
                else:  # gait, flight
                    tau_hip = -hkp * (phi - cmd["theta_td"]) - hkd * dphi
            th = tau_hip / rho
            fy = -F_s * s - th * c
            fz = F_s * c - th * s
            ddalpha = (-tau_rw - tau_hip) / I_b
            w = dalpha + dbeta  # the wheel's rate against the air
            ddbeta = (tau_rw - K * w * abs(w)) / I_rw - ddalpha
            if flight:
                return array([dy_b, dz_b, dy_t, dz_t, dbeta, dalpha, fy / M, fz / M - g,
                              -fy / m_t, -fz / m_t - g, ddbeta, ddalpha, alpha, 0.0])  # fmt: skip
            return array([dy_b, dz_b, 0.0, 0.0, dbeta, dalpha, fy / M, fz / M - g,
                          0.0, 0.0, ddbeta, ddalpha, alpha, 0.0])  # fmt: skip

        return f

    def rhs_vectorized(self, mode: str):
        """f(t, X) of one mode for X of shape (14,) or (14, k), numpy."""
        q = self.par
        g, k, d, M, m_t = q["g"], q["k"], q["d"], q["M"], q["m_t"]
        I_rw, I_b, rho_0, K = q["I_rw"], q["I_b"], q["rho_0"], q["K"]
        wkp, wkd, wki, sat = q["wkp"], q["wkd"], q["wki"], q["sat"]
        hkp, hkd, angle = q["hkp"], q["hkd"], q["angle"]
        wl, hl = self.wheel_law, self.hip_law
        cmd = self.commands
        flight = mode == "flight"

        def f(t, X):
            y_b, z_b, y_t, z_t, _beta, alpha, dy_b, dz_b, dy_t, dz_t, dbeta, dalpha, int_a, y_v = X
            ly, lz = y_t - y_b, z_t - z_b
            dly, dlz = dy_t - dy_b, dz_t - dz_b
            rho2 = ly * ly + lz * lz
            rho = np.sqrt(rho2)
            s, c = ly / rho, -lz / rho
            drho = (ly * dly + lz * dlz) / rho
            F_s = -k * (rho - rho_0) - d * drho
            if wl == "none":
                tau_rw = 0.0 * alpha
            elif wl == "pd":
                tau_rw = wkp * alpha + wkd * dalpha
            else:
                tau_rw = wkp * alpha + wkd * dalpha + wki * int_a
            if sat > 0:
                tau_rw = np.clip(tau_rw, -sat, sat)
            phi = np.arctan2(ly, -lz)
            if hl == "none":
                tau_hip = 0.0 * alpha
            elif hl == "gait" and not flight:
                tau_hip = rho * F_s * np.tan(np.arctan2(y_v - y_b, z_b) - phi)
            else:
                dphi = (-lz * dly + ly * dlz) / rho2
                ref = {"standing_pd": 0.0, "constant_angle_pd": angle}.get(hl, cmd["theta_td"])
                tau_hip = -hkp * (phi - ref) - hkd * dphi
            th = tau_hip / rho
            fy = -F_s * s - th * c
            fz = F_s * c - th * s
            ddalpha = (-tau_rw - tau_hip) / I_b
            w = dalpha + dbeta  # the wheel's rate against the air
            ddbeta = (tau_rw - K * w * np.abs(w)) / I_rw - ddalpha
            zero = 0.0 * alpha
            if flight:
                rows = [dy_b, dz_b, dy_t, dz_t, dbeta, dalpha, fy / M, fz / M - g,
                        -fy / m_t, -fz / m_t - g, ddbeta, ddalpha, alpha, zero]  # fmt: skip
            else:
                rows = [dy_b, dz_b, zero, zero, dbeta, dalpha, fy / M, fz / M - g,
                        zero, zero, ddbeta, ddalpha, alpha, zero]  # fmt: skip
            return np.array(rows)

        return f

    # --------------------------------------------------------------- guards
    def guards(self, mode: str) -> list[tuple[str, object]]:
        """(name, witness(t, x)) of one mode: positive inside, event when falling."""
        q = self.par
        rho_min = 1e-3 * q["rho_0"]
        M, m_t, g = q["M"], q["m_t"], q["g"]
        sqrt = math.sqrt
        out = []
        if mode == "flight":
            out += [("touchdown", lambda t, x: x[3]), ("apex", lambda t, x: x[7])]
        else:
            f = self.rhs("stance")

            def liftoff(t, x):  # F_z^leg + m_t g, F_z^leg = M (z_b'' + g)
                return M * (f(t, x)[7] + g) + m_t * g

            out.append(("liftoff", liftoff))
        out += [
            ("fall_body_below_toe", lambda t, x: x[1] - x[3]),
            (
                "fall_leg_collapsed",
                lambda t, x: sqrt((x[2] - x[0]) ** 2 + (x[3] - x[1]) ** 2) - rho_min,
            ),
            ("fall_body_below_ground", lambda t, x: x[1]),
        ]
        return out

    def reset(self, name: str, x: np.ndarray) -> np.ndarray:
        """The state after event ``name`` from the state x before it: the toe pinned at touchdown
        (its rates zero, the virtual toe placed at psi_td), dz_b = 0 at the apex."""
        x = x.copy()
        if name == "touchdown":
            x[I["z_t"]] = 0.0
            x[I["dy_t"]] = 0.0
            x[I["dz_t"]] = 0.0
            x[I["y_v"]] = x[I["y_b"]] + x[I["z_b"]] * math.tan(self.commands["psi_td"])
        elif name == "apex":
            x[I["dz_b"]] = 0.0
        return x


TARGET = {"touchdown": "stance", "liftoff": "flight", "apex": "flight"}
# A guard is armed once its witness exceeds ARM_EPS (the simulator: once it is
# positive).  The tiny offset keeps the arming event's witness strictly negative
# at the restart, where it is often exactly 0 (z_t after liftoff, z_b' after an
# apex): solve_ivp's root bracketing needs a strict sign change.
ARM_EPS = 1e-12


def _event(fn, direction: float, offset: float = 0.0):
    if offset:

        def ev(t, x):
            return fn(t, x) - offset
    else:

        def ev(t, x):
            return fn(t, x)

    ev.terminal = True
    ev.direction = direction
    return ev


def initial_state(problem: Problem) -> np.ndarray:
    """The problem's initial state in the peer's state order (SI units; unnamed entries 0)."""
    x = np.zeros(N_STATES)
    for k, v in problem.initial_state.items():
        if k in I:
            x[I[k]] = v
    return x


def simulate_peer(
    problem: Problem,
    method: str = "RK45",
    rtol: float = 1e-8,
    atol: float | None = None,
    vectorized: bool = False,
    horizon: float | None = None,
    grid: bool = True,
) -> PeerResult:
    """Simulate one monopod case with solve_ivp; the same outputs as the event
    simulator's run (the uniform grid of simulation.dt plus the events)."""
    atol = rtol if atol is None else atol
    model = PeerModel(problem)
    opt = problem.simulation
    T = opt.horizon if horizon is None else horizon
    dt = opt.dt
    n_grid = int(round(T / dt))
    t_grid = dt * np.arange(1, n_grid + 1)
    x = initial_state(problem)
    mode = problem.initial_phase
    gait, start_stop = None, None
    builder = SimpleNamespace(system=SimpleNamespace(state_names=PEER_STATES))
    if problem.controllers["hip"]["law"] == "gait":
        from .gait_loop import GaitLoop

        gait = GaitLoop(problem)
        try:
            upd = gait.on_start(x, builder)
            model.commands["theta_td"] = upd["gait.theta_td"]
            model.commands["psi_td"] = upd["gait.psi_td"]
        except StopRun as s:  # no first stride: the run ends at its start, as the simulator's
            start_stop = str(s)
    rhs = {
        m: (model.rhs_vectorized(m) if vectorized else model.rhs(m)) for m in ("flight", "stance")
    }
    guards = {m: model.guards(m) for m in ("flight", "stance")}
    ts, xs = [np.zeros(1)], [x[:, None].copy()]
    events: list[tuple[float, str]] = []
    t = 0.0
    stop = "horizon" if start_stop is None else start_stop
    nfev = restarts = 0
    stride = 0
    armed = {g: fn(t, x) > ARM_EPS for g, fn in guards[mode]}
    t_planner = 0.0
    wall0 = time.perf_counter()
    while start_stop is None and t < T - 1e-12:
        evs, names = [], []
        for g, fn in guards[mode]:
            if armed[g]:
                evs.append(_event(fn, -1.0))
                names.append((g, "fire"))
            else:
                evs.append(_event(fn, +1.0, ARM_EPS))
                names.append((g, "arm"))
        i0 = int(np.searchsorted(t_grid, t, side="right"))
        te = t_grid[i0:] if grid else None
        try:
            sol = solve_ivp(rhs[mode], (t, T), x, method=method, rtol=rtol, atol=atol,
                            events=evs, t_eval=te, vectorized=vectorized)  # fmt: skip
        except ValueError as err:  # brentq: no sign change on the dense output
            stop = f"integrator failure at t = {t:.6g} s: event location failed ({err})"
            break
        nfev += sol.nfev
        restarts += 1
        if sol.status == -1:
            stop = f"integrator failure at t = {t:.6g} s: {sol.message}"
            break
        if grid and len(sol.t):
            ts.append(np.asarray(sol.t))
            xs.append(np.asarray(sol.y))
        if sol.status == 0:
            t, x = float(T), np.asarray(sol.y)[:, -1].copy()
            break
        # the terminal event: the earliest root among the active ones
        hits = [(sol.t_events[j][-1], j) for j in range(len(evs)) if len(sol.t_events[j])]
        t_ev, j = min(hits)
        x_pre = np.asarray(sol.y_events[j][-1], float)
        g, kind = names[j]
        t = float(t_ev)
        if kind == "arm":
            armed[g] = True
            x = x_pre
            continue
        events.append((t, g))
        if g.startswith("fall_"):
            stop = f"fall ({g.removeprefix('fall_')}) at t = {t:.6g} s"
            x = x_pre
            break
        x = model.reset(g, x_pre)
        new_mode = TARGET[g]
        if g == "apex" and gait is not None:
            tp = time.perf_counter()
            evt = Event(t=t, name=g, stride=stride, x_pre=x_pre, x_post=x,
                        mode_before=mode, mode_after=new_mode)  # fmt: skip
            try:
                upd = gait.on_apex(evt, builder)
            except StopRun as s:  # an apex with no stride from it ends the run, as there
                stop = str(s)
                ts.append(np.array([t]))
                xs.append(x[:, None].copy())
                break
            model.commands["theta_td"] = upd["gait.theta_td"]
            model.commands["psi_td"] = upd["gait.psi_td"]
            t_planner += time.perf_counter() - tp
        if g == "apex":
            stride += 1
        ts.append(np.array([t]))
        xs.append(x[:, None].copy())
        mode = new_mode
        armed = {gg: fn(t, x) > ARM_EPS for gg, fn in guards[mode]}
        recent = [e for e in events if e[0] > t - opt.chatter_window]
        if len(recent) >= opt.chatter_events:
            stop = f"chattering before t = {t:.6g} s"
            break
    wall = time.perf_counter() - wall0
    tt = np.concatenate(ts)
    XX = np.concatenate(xs, axis=1).T
    order = np.argsort(tt, kind="stable")
    return PeerResult(
        t=tt[order], X=XX[order], events=events, stop_reason=stop, wall_time_s=wall,
        t_final=t, x_final=np.asarray(x, float), nfev=nfev, restarts=restarts,
        timing={"gait_planner_s": t_planner},
    )  # fmt: skip
