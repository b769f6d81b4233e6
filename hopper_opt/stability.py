"""Stride-to-stride stability: the apex return map, its periodic orbit and Floquet multipliers.

The closed loop of a gait-controlled monopod (gait planner + wheel controller)
is a discrete map between flight apexes, P: s_k -> s_{k+1}, on the Poincare
section dz_b = 0.  Its coordinates s are the states that can repeat:

    z_b, y_t - y_b, z_t, alpha, dy_b, dy_t, dz_t, dbeta, dalpha, int_alpha, loss_bias

(the planner's learnt loss bias [J] is a state of the map: it is updated at
every apex, gait.GaitController.observe).  Left out, because they grow by
design: the forward position y_b (the dynamics are invariant to a shift of
y_b, y_t and the virtual toe together) and the wheel angle beta (nothing
depends on it); the energy accounts and the criterion are integrals, not
states of the loop; y_v is set afresh at every touchdown.

One stride of P is the event simulation (simulate.Simulator, tight
tolerances) from the apex with the planner's commands to the next apex.  Its
Jacobian is exact, from sensitivities:

* the flow of each mode between events by CVODES forward sensitivities of
  x' = T f(x, p) on [0, 1] (T the segment's duration),
* the event times by the implicit function theorem on the guards
  g_i(x(T_1..T_i)) = 0, i.e. dT/dz = -(dG/dT)^-1 dG/dz (this is the
  saltation of each touchdown, liftoff and apex, resets included),
* the planner's commands (theta_td, psi_td) and loss estimate by the implicit
  function theorem on its two equations (gait.GaitController.command_sensitivity).

Coordinates are compared in scaled units (each state by its range over the
stride), in which the finite-difference check and the eigenvector directions
are stated.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import ProblemFileError, SimulationError, stderr_unless_interrupted, stop_signal
from .gait_loop import GaitLoop
from .problem import Problem
from .simulate import Event, SimulationOptions, Simulator, StopRun

MAP_STATES = (  # int_alpha only under the PID law
    "z_b", "y_t - y_b", "z_t", "alpha", "dy_b", "dy_t", "dz_t",
    "dbeta", "dalpha", "int_alpha", "loss_bias",
)  # fmt: skip
# the gait (translation + planner) does not see the attitude: dP/ds is block-triangular
GAIT_STATES = ("z_b", "y_t - y_b", "z_t", "dy_b", "dy_t", "dz_t", "loss_bias")
ATTITUDE_STATES = ("alpha", "dalpha", "int_alpha", "dbeta")
LEFT_OUT = {
    "y_b": "forward position: grows by design (the dynamics are invariant to a shift of y_b, y_t, y_v)",
    "beta": "wheel angle: grows by design (nothing depends on it)",
}
UNITS = {
    "z_b": "m", "y_t - y_b": "m", "z_t": "m", "alpha": "rad", "dy_b": "m/s", "dy_t": "m/s",
    "dz_t": "m/s", "dbeta": "rad/s", "dalpha": "rad/s", "int_alpha": "rad s", "loss_bias": "J",
    "y_b": "m", "beta": "rad",
}  # fmt: skip
REQUIRED_EVENTS = ("touchdown", "liftoff", "apex")
# a state whose Jacobian column is the unit vector to this (scaled) tolerance
# moves nothing but itself: it is cyclic, with multiplier 1
CYCLIC_TOL = 1e-9


WHEEL_GAINS = {"pd": ("k_p", "k_d"), "pid": ("k_p", "k_d", "k_i")}
NO_ORBIT = ("nothing regulates the body's attitude, whose rate carries over from stride to "
            "stride (a Floquet multiplier 1), so the apex map has no isolated periodic orbit")  # fmt: skip


def check_gait_problem(problem: Problem, overrides: dict[str, float] | None = None) -> None:
    """ProblemFileError unless the case is a gait-controlled monopod starting in flight
    with a wheel controller (law pd or pid, not every gain zero; ``overrides`` by
    parameter name, e.g. wheel.k_p, replace the case's gains)."""
    where = f"cases.{problem.case}" if problem.case != "default" else "controllers"
    if problem.model != "monopod" or problem.controllers["hip"]["law"] != "gait":
        raise ProblemFileError(
            problem.source, where,
            "stability needs a running gait (model monopod, controllers.hip.law gait); "
            f"this case has model {problem.model}"
            + (f", hip law {problem.controllers['hip']['law']}" if problem.model == "monopod" else ""),
        )  # fmt: skip
    if problem.initial_phase != "flight":
        raise ProblemFileError(problem.source, "initial_state.phase", "a gait run starts in flight")
    wheel = problem.controllers["wheel"]
    if wheel["law"] not in WHEEL_GAINS:
        raise ProblemFileError(problem.source, where, "stability needs a wheel controller "
                               f"(controllers.wheel.law pd or pid); with law {wheel['law']} {NO_ORBIT}")  # fmt: skip
    gains = {k: (overrides or {}).get(f"wheel.{k}", wheel[k]) for k in WHEEL_GAINS[wheel["law"]]}
    if not any(gains.values()):
        raise ProblemFileError(problem.source, where, "stability needs a wheel controller: with "
                               f"every gain of the {wheel['law']} law zero ({', '.join(gains)}) {NO_ORBIT}")  # fmt: skip


@dataclass
class Stride:
    """One stride of the map from s (MAP_STATES) to s_next, with what its Jacobian needs."""

    s: np.ndarray
    s_next: np.ndarray
    x0: np.ndarray  # full closed-loop state at the first apex
    x1: np.ndarray  # full state at the next apex (after its reset)
    pvec: np.ndarray  # parameter vector of the stride (commands included)
    commands: np.ndarray  # (theta_td, psi_td, dE_model, E_loss_estimate)
    d_commands: np.ndarray  # d commands / d (z_b, dy_b, loss_bias) [SI]
    segments: list[tuple[str, int, float]]  # (mode, guard index ending it, duration [s])
    events: list[Event] = field(default_factory=list)
    t: np.ndarray | None = None
    X: np.ndarray | None = None  # grid rows of the stride

    @property
    def period(self) -> float:
        """Apex-to-apex time [s]."""
        return float(sum(d for _, _, d in self.segments))


class ReturnMap:
    """The apex-to-apex map of a gait-controlled monopod case, with its exact Jacobian.

    ``problem``: a validated case (hip law gait); the wheel law, gains and K_drag
    are the case's, or ``overrides`` (parameter values by name, e.g. wheel.k_p).  ``reltol``/``abstol``: tolerances of the stride simulations
    and of the sensitivity integration.
    """

    def __init__(self, problem: Problem, reltol: float = 1e-12, abstol: float = 1e-12,
                 overrides: dict[str, float] | None = None):  # fmt: skip
        from .runner import _system, laws_of, parameter_values

        check_gait_problem(problem, overrides)
        self.problem = problem
        values = parameter_values(problem)
        unknown = [k for k in overrides or {} if k not in values]
        if unknown:
            raise SimulationError(f"unknown parameter {unknown[0]!r}; known: {', '.join(values)}")
        values.update(overrides or {})
        self.system = replace(_system(problem.model, laws_of(problem)), values=values)
        dt = problem.simulation.dt
        self.options = SimulationOptions(
            horizon=dt * round(2.0 / dt), dt=dt, reltol=reltol, abstol=abstol,
            max_step=problem.simulation.max_step,
        )  # fmt: skip
        self.sim = Simulator(self.system, self.options)
        self.loop = GaitLoop(problem)
        self.ctrl = self.loop.ctrl
        self.values = values
        self.reltol, self.abstol = reltol, abstol
        sysm = self.system
        self.names = sysm.state_names
        self._i = {n: k for k, n in enumerate(self.names)}
        self._ip = {n: k for k, n in enumerate(sysm.param_names)}
        self._chains: dict[tuple, ca.Function] = {}
        self._flows: dict[str, ca.Function] = {}
        self._guard_f = [
            ca.Function(f"g_{g.name}", [sysm.X, sysm.P], [g.expr]) for g in sysm.guards
        ]
        self._reset_f = [
            ca.Function(f"r_{g.name}", [sysm.X, sysm.P], [g.reset]) for g in sysm.guards
        ]
        # the linear embedding s -> x0 and projection x1 -> s (states only; the bias apart)
        # the PID's integral is a state of the loop only under the PID law
        law = problem.controllers["wheel"]["law"]
        self.states = tuple(n for n in MAP_STATES if n != "int_alpha" or law == "pid")
        n, nX = len(self.states), len(self.names)
        self.E = np.zeros((nX, n))
        self.Pi = np.zeros((n, nX))
        for j, name in enumerate(self.states[:-1]):
            if name == "y_t - y_b":
                self.E[self._i["y_t"], j] = 1.0
                self.Pi[j, self._i["y_t"]] = 1.0
                self.Pi[j, self._i["y_b"]] = -1.0
            else:
                self.E[self._i[name], j] = 1.0
                self.Pi[j, self._i[name]] = 1.0
        p = problem.parameters
        self.m = p["m_b"] + p["m_rw"]
        self.g = p["g"]

    # -- the map -------------------------------------------------------------------------

    def embed(self, s: np.ndarray) -> np.ndarray:
        """The full closed-loop state at an apex from map coordinates (y_b = beta = 0, dz_b = 0)."""
        return self.E @ np.asarray(s, float)

    def coordinates(self, x: np.ndarray, loss_bias: float) -> np.ndarray:
        """Map coordinates of a full apex state and the planner's loss bias [J]."""
        s = self.Pi @ np.asarray(x, float)
        s[-1] = loss_bias
        return s

    def _energy(self, x: np.ndarray) -> float:
        """The planner's apex energy m*(g*z_b + (dy_b^2 + dz_b^2)/2) [J]."""
        i = self._i
        return self.m * (self.g * x[i["z_b"]] + 0.5 * (x[i["dy_b"]] ** 2 + x[i["dz_b"]] ** 2))

    def _energy_gradient(self, x: np.ndarray) -> np.ndarray:
        i, gr = self._i, np.zeros(len(self.names))
        gr[i["z_b"]] = self.m * self.g
        gr[i["dy_b"]] = self.m * x[i["dy_b"]]
        gr[i["dz_b"]] = self.m * x[i["dz_b"]]
        return gr

    def stride(self, s: np.ndarray, keep_rows: bool = False) -> Stride:
        """Simulate one stride from map coordinates s; SimulationError if it does not reach the next apex."""
        s = np.asarray(s, float)
        x0 = self.embed(s)
        i = self._i
        apex = (x0[i["y_b"]], x0[i["z_b"]], x0[i["dy_b"]], 0.0)
        self.ctrl.set_loss_bias(s[-1])
        try:
            cmd = self.ctrl.commands(apex, warm_start=False)
            O, dO = self.ctrl.command_sensitivity(apex, cmd)
        except ValueError as e:
            raise SimulationError(
                f"the gait planner has no smooth solution at this apex: {e}"
            ) from None
        params = {"gait.theta_td": float(O[0]), "gait.psi_td": float(O[1])}

        def stop(evt, builder):
            raise StopRun("next apex")

        run = self.sim.run(x0, "flight", params, handlers={"apex": stop})
        if run.stop_reason.startswith("interrupted"):  # Ctrl-C: not a failure of the stride
            raise KeyboardInterrupt
        if run.stop_reason != "next apex":
            raise SimulationError(f"the stride did not reach the next apex: {run.stop_reason}")
        evs = run.events
        names = [e.name for e in evs]
        if [n for n in names if n not in REQUIRED_EVENTS] or names[-1] != "apex":
            raise SimulationError(f"unexpected events in the stride: {names}")
        segments, t_prev, mode = [], 0.0, "flight"
        for e in evs:
            gi = next(
                k for k, g in enumerate(self.system.guards)
                if g.name == e.name and g.mode == e.mode_before
            )  # fmt: skip
            segments.append((mode, gi, e.t - t_prev))
            t_prev, mode = e.t, e.mode_after
        x1 = evs[-1].x_post.copy()
        b_next = s[-1] + self.ctrl.params.loss_gain * (
            self._energy(x0) + O[2] - self._energy(x1) - O[3]
        )
        pvec = self.system.param_vector(self.values | params)
        return Stride(
            s=s, s_next=self.coordinates(x1, b_next), x0=x0, x1=x1, pvec=pvec,
            commands=O, d_commands=dO, segments=segments, events=evs,
            t=run.t if keep_rows else None, X=run.X if keep_rows else None,
        )  # fmt: skip

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """P(s): the map coordinates at the next apex."""
        return self.stride(s).s_next

    # -- exact Jacobian ------------------------------------------------------------------

    def _flow(self, mode: str) -> ca.Function:
        """x(T) of mode ``mode`` from x(0) (CVODES, time scaled to [0, 1]); p = (P, T).

        Adams' method with functional iteration: at these tolerances the steps are set by
        accuracy, far below the stance's stability limit, so BDF's Newton iterations (the
        linear solves of the state and of every sensitivity direction) buy nothing; the
        Jacobian of a locomotion stride takes 0.14 s against 0.69 s with BDF, the two
        agreeing to 7e-12 to 1.2e-10 relative (rw_pd, drag_pid)."""
        if mode not in self._flows:
            sysm = self.system
            T = ca.SX.sym("T")
            dae = {"x": sysm.X, "p": ca.vertcat(sysm.P, T), "ode": T * sysm.rhs[mode]}
            opts = {"abstol": self.abstol, "reltol": self.reltol, "max_num_steps": 200000,
                    "linear_multistep_method": "adams",
                    "nonlinear_solver_iteration": "functional"}  # fmt: skip
            self._flows[mode] = ca.integrator(f"flow_{mode}", "cvodes", dae, 0.0, 1.0, opts)
        return self._flows[mode]

    def _chain(
        self, key: tuple[tuple[str, int], ...], Dx: np.ndarray, Dp: np.ndarray
    ) -> ca.Function:
        """(x0, p, T) -> (x_end, G, and their derivatives along Dx in x0, along Dp in p, in T)
        for one sequence of segments: x0 + Dx a, p + Dp b, derivatives in a and b at 0.

        Only the directions asked for are integrated: the sensitivity integration's cost
        grows with their number (the state and every parameter would be 50 of them)."""
        ck = (key, Dx.shape, Dp.shape, Dx.tobytes(), Dp.tobytes())
        if ck not in self._chains:
            nX, nP = len(self.names), len(self.system.param_names)
            X0, Pm, T = ca.MX.sym("x0", nX), ca.MX.sym("p", nP), ca.MX.sym("T", len(key))
            a, b = ca.MX.sym("a", Dx.shape[1]), ca.MX.sym("b", Dp.shape[1])
            x, P, G = X0 + ca.mtimes(ca.DM(Dx), a), Pm + ca.mtimes(ca.DM(Dp), b), []
            for k, (mode, gi) in enumerate(key):
                xm = self._flow(mode)(x0=x, p=ca.vertcat(P, T[k]))["xf"]
                G.append(self._guard_f[gi](xm, P))
                x = self._reset_f[gi](xm, P)
            G = ca.vertcat(*G)
            # one Jacobian: one forward sensitivity integration in all the directions together
            ka, kb = Dx.shape[1], Dp.shape[1]
            J = ca.jacobian(ca.vertcat(x, G), ca.vertcat(a, b, T))
            outs = [x, G]
            for r in (slice(0, nX), slice(nX, nX + len(key))):
                outs += [J[r, :ka], J[r, ka : ka + kb], J[r, ka + kb :]]
            F = ca.Function("stride_chain", [X0, Pm, T, a, b], outs)
            za, zb = np.zeros(Dx.shape[1]), np.zeros(Dp.shape[1])
            self._chains[ck] = lambda x0, p, T, F=F: F(x0, p, T, za, zb)
        return self._chains[ck]

    def flow_jacobian(self, st: Stride, Dx: np.ndarray | None = None,
                      Dp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """Exact d x1 / d x0 Dx and d x1 / d p Dp of a stride, event times moving with the state.

        Dx (states x k) and Dp (parameters x m): the directions, by default every state
        and every parameter (the full Jacobians).  Returns (x1 by the sensitivity
        integration, dx1/dx0 Dx, dx1/dp Dp).
        """
        nX, nP = len(self.names), len(self.system.param_names)
        Dx = np.eye(nX) if Dx is None else np.asarray(Dx, float)
        Dp = np.eye(nP) if Dp is None else np.asarray(Dp, float)
        for name, D, n, what in (("Dx", Dx, nX, "states"), ("Dp", Dp, nP, "parameters")):
            if D.ndim != 2 or D.shape[0] != n or not np.all(np.isfinite(D)):
                raise SimulationError(f"{name} must be a finite matrix with one row per {what[:-1]} "
                                      f"({n} {what}), got shape {D.shape}")  # fmt: skip
        key = tuple((m, gi) for m, gi, _ in st.segments)
        T = np.array([d for _, _, d in st.segments])
        try:
            values = self._chain(key, Dx, Dp)(st.x0, st.pvec, T)
        except RuntimeError as err:  # Ctrl-C inside CVODES comes back as its failure
            if "KeyboardInterrupt" in str(err) or stop_signal() is not None:
                raise KeyboardInterrupt from None
            raise
        x, G, Xx, Xp, XT, Gx, Gp, GT = (np.asarray(v) for v in values)
        if np.max(np.abs(G)) > 1e-6:
            raise SimulationError(
                f"the guards are not zero at the simulated event times: {G.ravel()}"
            )
        try:
            dTdx = -np.linalg.solve(GT, Gx)
            dTdp = -np.linalg.solve(GT, Gp)
        except np.linalg.LinAlgError:
            raise SimulationError(
                "the event times of the stride are not determined by the state (a singular "
                "dG/dT: an event grazes its guard); events "
                + ", ".join(self.system.guards[gi].name for _, gi, _ in st.segments)
            ) from None
        return x.ravel(), Xx + XT @ dTdx, Xp + XT @ dTdp

    def jacobian(self, st: Stride) -> np.ndarray:
        """Exact dP/ds at a stride (states x states)."""
        n = len(self.states)
        # the commands theta_td, psi_td are the only parameters that move with s
        cmd = [self._ip["gait.theta_td"], self._ip["gait.psi_td"]]
        Dp = np.zeros((len(self.system.param_names), 2))
        Dp[cmd, [0, 1]] = 1.0
        _, JxE, Jcmd = self.flow_jacobian(st, self.E, Dp)
        # d commands / d s: the planner sees z_b, dy_b and the bias
        dq = np.zeros((3, n))
        dq[0, self.states.index("z_b")] = 1.0
        dq[1, self.states.index("dy_b")] = 1.0
        dq[2, n - 1] = 1.0
        dO = st.d_commands @ dq  # 4 x n
        dx1 = JxE + Jcmd @ dO[:2]  # full state at the next apex, per s
        J = np.zeros((n, n))
        J[:-1] = (self.Pi @ dx1)[:-1]
        gain = self.ctrl.params.loss_gain
        J[-1] = gain * (self._energy_gradient(st.x0) @ self.E + dO[2] - dO[3]
                        - self._energy_gradient(st.x1) @ dx1)  # fmt: skip
        J[-1, -1] += 1.0
        return J

    def fd_jacobian(self, s: np.ndarray, scale: np.ndarray, rel_step: float = 1e-4) -> np.ndarray:
        """Central finite differences of P, step rel_step*scale per coordinate."""
        n = len(self.states)
        J = np.zeros((n, n))
        for j in range(n):
            h = rel_step * scale[j]
            e = np.zeros(n)
            e[j] = h
            J[:, j] = (self(s + e) - self(s - e)) / (2 * h)
        return J

    def scale(self, st: Stride) -> np.ndarray:
        """Per-coordinate scale: the range of each state over the stride (loss bias: 1 % of m*g*rho_0)."""
        if st.X is None:
            st = self.stride(st.s, keep_rows=True)
        rows = np.vstack([st.X, st.x1[None, :]])
        ranges = np.ptp(rows @ self.Pi[:-1].T, axis=0)
        floor = 1e-6 * np.maximum(np.max(np.abs(rows @ self.Pi[:-1].T), axis=0), 1.0)
        bias = 0.01 * self.m * self.g * self.problem.parameters["rho_0"]
        return np.concatenate([np.maximum(ranges, floor), [bias]])


# -- orbit and multipliers ---------------------------------------------------------------


@dataclass
class StabilityReport:
    """The result of :func:`analyse` (see :meth:`as_json` for the keys)."""

    data: dict[str, Any]
    jacobian: np.ndarray
    multipliers: np.ndarray
    stride: Stride | None = None  # the orbit's stride
    map: ReturnMap | None = None

    def block_radius(self, names: tuple[str, ...]) -> float:
        """Spectral radius of the Jacobian's block over the named coordinates."""
        idx = [self.map.states.index(n) for n in names if n in self.map.states]
        return float(np.max(np.abs(np.linalg.eigvals(self.jacobian[np.ix_(idx, idx)]))))


def scaled_rel_err(J: np.ndarray, J_ref: np.ndarray, scale: np.ndarray) -> float:
    """Largest entry of |J - J_ref| relative to the largest entry of |J_ref|, both scaled D^-1 J D."""
    S = lambda A: A * scale[None, :] / scale[:, None]  # noqa: E731
    A, B = S(J), S(J_ref)
    return float(np.max(np.abs(A - B)) / max(np.max(np.abs(B)), 1e-300))


def cyclic_states(J: np.ndarray, scale: np.ndarray, tol: float = CYCLIC_TOL) -> list[int]:
    """Indices j whose (scaled) Jacobian column is the unit vector e_j: they feed nothing back."""
    A = J * scale[None, :] / scale[:, None]
    n = J.shape[0]
    return [j for j in range(n) if np.max(np.abs(A[:, j] - np.eye(n)[:, j])) < tol]


def modes(J: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Multipliers (|.| descending), participation factors and scaled right eigenvectors.

    The participation of state i in mode k, |l_ik r_ik| / sum_i |l_ik r_ik| (l, r
    the left and right eigenvectors), does not depend on the units of the states;
    with the block-triangular map (the translation does not see the attitude) a
    mode of the gait block participates only in translational states.  The
    eigenvectors are returned in scaled coordinates, largest component +1.
    """
    from scipy.linalg import eig

    mult, left, right = eig(J, left=True, right=True)
    order = np.argsort(-np.abs(mult), kind="stable")
    mult, left, right = mult[order], left[:, order], right[:, order]
    p = np.abs(np.conj(left) * right)
    p = p / np.maximum(p.sum(axis=0, keepdims=True), 1e-300)
    v = right / scale[:, None]
    big = np.argmax(np.abs(v), axis=0)
    v = v / v[big, np.arange(v.shape[1])][None, :]
    return mult, p, v


def initial_apex(rmap: ReturnMap) -> tuple[np.ndarray, int, float]:
    """Map coordinates at the last apex of the case's own simulation (and the count, the time)."""
    prob = rmap.problem
    from .runner import initial_vector

    loop = GaitLoop(prob)
    sim = Simulator(rmap.system, prob.simulation)
    x0 = initial_vector(prob, rmap.system)
    run = sim.run(x0, prob.initial_phase, {}, handlers=loop.handlers(), on_start=loop.on_start)
    if run.stop_reason.startswith("interrupted"):
        raise KeyboardInterrupt
    apexes = [e for e in run.events if e.name == "apex"]
    if len(apexes) < 2:
        raise SimulationError(
            f"the case's simulation reached {len(apexes)} apexes ({run.stop_reason}); "
            "the orbit search starts from the last of at least 2"
        )
    return rmap.coordinates(apexes[-1].x_post, loop.ctrl.loss_bias), len(apexes), apexes[-1].t


# a scaled Newton matrix dP/ds - I this ill-conditioned is singular up to the rounding of its
# sensitivities (a multiplier 1 to ~1e-12: e.g. a saturated wheel that leaves the attitude
# free); a periodic orbit's is ~1e2-1e3 on the locomotion cases
NEWTON_COND_MAX = 1e12


def analyse(problem: Problem, newton_tol: float = 1e-10, max_newton: int = 15,
            fd_step: float = 1e-4, overrides: dict[str, float] | None = None,
            fd_check: bool = True) -> StabilityReport:  # fmt: skip
    """Periodic orbit of the apex map, its Floquet multipliers and a finite-difference check.

    Newton on P(s)_k = s_k over the coordinates that can repeat: a cyclic
    coordinate (one that feeds nothing back, e.g. the plain wheel's speed)
    is held and its per-stride change reported as a drift.  The multipliers
    are the eigenvalues of dP/ds at the orbit (cyclic coordinates included:
    each contributes a multiplier 1).  Ctrl-C raises KeyboardInterrupt, without what
    CasADi prints of the integration it cut short.
    """
    with stderr_unless_interrupted():
        return _analyse(problem, newton_tol, max_newton, fd_step, overrides, fd_check)


def _analyse(problem: Problem, newton_tol: float, max_newton: int, fd_step: float,
             overrides: dict[str, float] | None, fd_check: bool) -> StabilityReport:  # fmt: skip
    """:func:`analyse`."""
    wall0 = time.perf_counter()
    rmap = ReturnMap(problem, overrides=overrides)
    s, n_apex, t_apex = initial_apex(rmap)
    st = rmap.stride(s, keep_rows=True)
    scale = rmap.scale(st)
    names = rmap.states
    J = rmap.jacobian(st)
    cyc = cyclic_states(J, scale)
    free = [j for j in range(len(names)) if j not in cyc]
    history = []
    # Newton in the units of the start stride's ranges; if the orbit's own ranges differ
    # from them by more than 2x (the start apex was far from the orbit, e.g. the last apex
    # of a diverging run), once more in the orbit's units, in which the tolerance and the
    # FD check are meant
    for rescaled in (False, True):
        converged = False
        for it in range(max_newton + 1):
            r = (st.s_next - st.s)[free] / scale[free]
            history.append(float(np.max(np.abs(r))))
            if history[-1] < newton_tol:
                converged = True
                break
            if it == max_newton:
                break
            A = (J[np.ix_(free, free)] - np.eye(len(free))) * scale[None, free] / scale[free, None]
            try:
                if not np.linalg.cond(A) < NEWTON_COND_MAX:  # singular to rounding
                    raise np.linalg.LinAlgError
                step = np.linalg.solve(A, -r) * scale[free]
            except np.linalg.LinAlgError:
                raise SimulationError(
                    f"the orbit search's Newton matrix dP/ds - I is singular at iteration {it}: the "
                    "apex map has a multiplier 1 in a direction that is not a cyclic state, so it "
                    "has no isolated periodic orbit"
                ) from None
            lam, st_try, failure = 1.0, None, None
            for _ in range(8):  # backtracking: keep the step if the residual does not grow
                s_try = st.s.copy()
                s_try[free] += lam * step
                try:
                    st_try = rmap.stride(s_try)
                except SimulationError as e:
                    st_try, failure = None, e
                    lam *= 0.5
                    continue
                r_try = (st_try.s_next - st_try.s)[free] / scale[free]
                if np.max(np.abs(r_try)) < max(history[-1], 1e-14) or lam < 0.01:
                    break
                lam *= 0.5
            if st_try is None:  # every trial stride, down to 1/128 of the step, failed
                raise SimulationError(
                    f"the orbit search failed at Newton iteration {it}: no stride from the "
                    f"apexes along the step (down to 1/128 of it) completes ({failure}); the "
                    "closed loop may have no periodic orbit near the start"
                ) from None
            st = st_try
            J = rmap.jacobian(st)
        st = rmap.stride(st.s, keep_rows=True)
        J = rmap.jacobian(st)
        orbit_scale = rmap.scale(st)
        far = bool(np.any(np.abs(np.log(orbit_scale / scale)) > math.log(2.0)))
        if far:
            scale = orbit_scale
        if rescaled or not far:
            break
    fd_err = None
    if fd_check:
        fd_err = scaled_rel_err(J, rmap.fd_jacobian(st.s, scale, fd_step), scale)
    try:
        mult, part, vecs = modes(J, scale)
        blocks = _blocks(J, scale, names)
    except np.linalg.LinAlgError as e:  # scipy.linalg raises numpy's LinAlgError too
        raise SimulationError(
            f"the eigenvalues of dP/ds at the orbit could not be computed ({e})"
        ) from None
    directions = [names[int(np.argmax(part[:, k]))] for k in range(len(mult))]
    drift = {}
    for j in cyc:
        d = float(st.s_next[j] - st.s[j])
        if abs(d) > newton_tol * scale[j]:
            drift[names[j]] = d
    for name in LEFT_OUT:
        drift[name] = float(st.x1[rmap._i[name]] - st.x0[rmap._i[name]])
    periodic = converged and not (set(drift) - set(LEFT_OUT))
    rho = float(np.max(np.abs(mult)))
    details = []
    for k, lam in enumerate(mult):
        details.append({
            "re": float(lam.real), "im": float(lam.imag), "abs": float(abs(lam)),
            "direction": directions[k],
            "participation": {n: float(p) for n, p in zip(names, part[:, k]) if p > 1e-3},
            "eigenvector_scaled": {n: [float(c.real), float(c.imag)]
                                   for n, c in zip(names, vecs[:, k]) if abs(c) > 1e-3},
        })  # fmt: skip
    events = [(e.name, float(e.t)) for e in st.events]
    data = {
        "problem": problem.name,
        "case": problem.case,
        "periodic": bool(periodic),
        "spectral_radius": rho,
        "stable": bool(periodic and rho < 1.0),
        "multipliers": [[float(m.real), float(m.imag)] for m in mult],
        "directions": directions,
        "drift_per_stride": drift,
        "fd_check_rel_err": fd_err,
        "fd_check": {
            "definition": "max |J_exact - J_fd| / max |J_fd| over the entries, states scaled by "
            "their range over the stride (D^-1 J D); central differences",
            "relative_step": fd_step,
        },  # fmt: skip
        "states": list(names),
        "left_out": LEFT_OUT,
        "units": UNITS,
        "cyclic_states": [names[j] for j in cyc],
        "orbit": {n: float(v) for n, v in zip(names, st.s)},
        "scale": {n: float(v) for n, v in zip(names, scale)},
        "newton": {
            "converged": bool(converged),
            "iterations": len(history) - 1,
            "residual_history": history,
            "tolerance": newton_tol,
            "start": f"apex {n_apex} of the case's simulation, t = {t_apex:.6g} s",
        },  # fmt: skip
        "stride": {
            "period_s": st.period,
            "events": events,
            "commands": {"theta_td": float(st.commands[0]), "psi_td": float(st.commands[1])},
        },
        "multiplier_details": details,
        "blocks": blocks,
        "jacobian": J.tolist(),
        "wall_time_s": time.perf_counter() - wall0,
    }
    return StabilityReport(data=data, jacobian=J, multipliers=mult, stride=st, map=rmap)


def _blocks(J: np.ndarray, scale: np.ndarray, names: tuple[str, ...]) -> dict[str, float]:
    """Spectral radii of the gait and attitude blocks and the (scaled) coupling attitude -> gait."""
    g = [names.index(n) for n in GAIT_STATES if n in names]
    a = [names.index(n) for n in ATTITUDE_STATES if n in names]
    A = J * scale[None, :] / scale[:, None]
    rad = lambda idx: float(np.max(np.abs(np.linalg.eigvals(J[np.ix_(idx, idx)]))))  # noqa: E731
    return {
        "gait_spectral_radius": rad(g),
        "attitude_spectral_radius": rad(a),
        "attitude_to_gait_coupling": float(np.max(np.abs(A[np.ix_(g, a)]))),
    }


def _figure(report: StabilityReport, path: Path) -> None:
    """stability.png: :func:`plot_multipliers`, written whole."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .results import atomic_savefig

    fig, _ = plot_multipliers(report)
    atomic_savefig(fig, path)
    plt.close(fig)


def plot_multipliers(report: StabilityReport):
    """The Floquet multipliers of an analysis in the complex plane, with the unit circle
    (outside it: unstable) and the drifts of the cyclic coordinates; (fig, ax)."""
    import matplotlib.pyplot as plt

    d = report.data
    fig, ax = plt.subplots(figsize=(5.6, 5.2))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=1)
    ax.axhline(0, color="0.85", lw=0.8)
    ax.axvline(0, color="0.85", lw=0.8)
    small = []
    for (re, im), name in zip(d["multipliers"], d["directions"]):
        r = math.hypot(re, im)
        col = "tab:red" if r >= 1 - 1e-9 else "tab:blue"
        ax.plot(re, im, "x", color=col, ms=8, mew=2)
        if r < 0.1:
            small.append(name)
        elif im >= 0:  # one label per conjugate pair
            ax.annotate(f"{name}\n|{r:.3g}|", (re, im), textcoords="offset points",
                        xytext=(6, 4), fontsize=8)  # fmt: skip
    if small:
        ax.text(0.02, 0.02, f"{len(small)} below 0.1: {', '.join(dict.fromkeys(small))}",
                transform=ax.transAxes, fontsize=7, color="0.3")  # fmt: skip
    lim = max(1.1, 1.05 * max(math.hypot(*m) for m in d["multipliers"]))
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    state = "periodic orbit" if d["periodic"] else "no periodic orbit"
    drift = {k: v for k, v in d["drift_per_stride"].items() if k not in LEFT_OUT}
    extra = "".join(f"\n{k} drifts {v:.4g} {UNITS.get(k, '')} per stride" for k, v in drift.items())
    ax.set_title(f"{d['problem']}/{d['case']}: Floquet multipliers\n{state}, spectral radius "
                 f"{d['spectral_radius']:.4f}{extra}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    return fig, ax


def default_case(pf, how: str) -> str:
    """The case analysed when none is named: the tune section's case, else the file's only
    one; ProblemFileError saying to name it (``how``: --case, or the API's case=) else."""
    tune = next(iter(pf.cases.values())).tune
    tune_case = tune.get("case") if isinstance(tune, dict) else None
    if tune_case in pf.cases:
        return tune_case
    if len(pf.cases) == 1:
        return next(iter(pf.cases))
    raise ProblemFileError(pf.source, "cases",
                           f"name the case with {how}: one of {', '.join(pf.cases)}")  # fmt: skip


def write_report(report: StabilityReport, out: Path) -> list[Path]:
    """stability.png and stability.json (report.data) in the folder ``out``, each whole."""
    from .results import atomic_write_text, json_text

    out.mkdir(parents=True, exist_ok=True)
    _figure(report, out / "stability.png")
    atomic_write_text(out / "stability.json", json_text(report.data))
    return [out / "stability.png", out / "stability.json"]


def run_stability(args) -> int:
    """`hopper-opt stability PROBLEM.yaml [--case NAME | --tuned FILE] [--out DIR]`."""
    from .problem import load_problem
    from .tune import check_tune_section

    case = args.case
    if args.tuned is not None:  # the gains on the case they were tuned for, as simulate --gains
        from .tune import load_tuned, read_tuned

        _, pf, case = load_tuned(Path(args.problem), read_tuned(args.tuned), args.set or [], case)
    else:
        pf = load_problem(Path(args.problem), args.set or [], case=case)
    check_tune_section(pf, args.problem, args.set)
    prob = pf.case(case if case is not None else default_case(pf, "--case"))
    check_gait_problem(prob)
    # the tuned gains' analysis beside their tuned file (the rest of their tuning is there)
    if args.out:
        out = Path(args.out)
    elif args.tuned is not None:
        from .tune import derived_folder

        out = derived_folder(args.tuned, "stability")
    else:
        out = Path("results") / pf.name / case / "stability"
    report = analyse(prob)
    d = report.data
    d["gains"] = str(args.tuned) if args.tuned is not None else "case"
    write_report(report, out)
    if not getattr(args, "quiet", False):
        drift = {k: v for k, v in d["drift_per_stride"].items() if k not in LEFT_OUT}
        print(f"{pf.name}/{case}: {'periodic orbit' if d['periodic'] else 'no periodic orbit'}, "
              f"spectral radius {d['spectral_radius']:.6g}, FD check {d['fd_check_rel_err']:.2e}"
              + "".join(f", {k} drifts {v:.6g} {UNITS.get(k, '')}/stride" for k, v in drift.items())
              + f" ({d['wall_time_s']:.1f} s) -> {out}")  # fmt: skip
    return 0
