"""Direct multiple shooting over a sequence of hybrid phases (the tuner's NLP).

A *phase plan* is the mode sequence of a run (e.g. flight descent, stance,
flight ascent, ... per stride) with, per phase, the guard that ends it (or
None for a phase that ends at the horizon), the parameter vector in force
(stride commands) and the reset applied after it.  Each phase has its own
duration as a decision variable (time scaling, bounded away from zero), N
shooting intervals and M classical RK4 steps per interval, written with the
same CasADi right-hand sides as the simulator.  Guards are equalities at the
phase ends, their signs are held at every node inside (z_t >= 0 in flight,
F_z^ground >= 0 in stance), each guard crosses in its direction (its rate
is <= 0 at the phase end), and the decision parameters (gains, K_drag) are
shared by every interval.  Solved by IPOPT with exact derivatives.

When the decision parameters cannot reach the states that the events depend on
(:func:`exogenous_states`: for the monopod, the wheel gains and K_drag reach the
body's attitude, the wheel and the PID integral, never the translation under a
hip law of the leg's absolute angle), the NLP is the *cascade* one: the phases
last as long as in the run the plan was taken from, the other states are rolled
out once by the same RK4 steps from the run's state at each phase start, and
only the driven states are shooting variables.  On the run's event times it is
the full NLP's RK4 discretisation, but for the exogenous states restarting from
the run's own state at each phase start (the full NLP carries their RK4 error
across the events, and locates the events by it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .closed_loop import HybridSystem
from .codegen import FLAGS_LARGE, compiled_or_interpreted
from .simulate import SigintFlag

SX, MX = ca.SX, ca.MX


@dataclass(frozen=True)
class Phase:
    """One phase of the plan: mode, ending guard (None: ends at the horizon)."""

    mode: str
    end_guard: str | None
    params: np.ndarray  # parameter vector in force (decision entries are replaced)
    duration_guess: float
    fixed_duration: float | None = None
    # the run's state (the OCP's states) at the phase start: where the states the decision
    # parameters cannot reach (MultiPhaseOcp.exogenous) start the phase
    x_start: np.ndarray | None = None
    # The simulator arms a guard only once its witness is positive (a witness that
    # starts at or below zero is ignored): after liftoff, the flight hip PD first
    # pushes the toe slightly into the ground.  The mode sign is held from the
    # node at this time (s after the phase start) on, as the simulator does.
    armed_after: float = 0.0


@dataclass(frozen=True)
class OrbitBound:
    """A bound on the spectral radius of the attitude part of the stride map at a periodic orbit.

    One stride (``phases``, fixed durations: the gait's event times do not depend
    on the wheel) from the orbit's apex state ``x0`` (OCP states), rolled out once
    by RK4 at the start values.  Its monodromy over the attitude states ``free``
    is B = prod_k dF_k/dx (the intervals' own Jacobians, resets included).  The
    attitude dynamics are linear in those states along a given gait motion (the
    wheel torque is linear in them and the hip torque depends on the gait alone),
    so B depends on the decision parameters only and its eigenvalues are the
    attitude's Floquet multipliers.  The smooth constraint
    log ||(S^-1 B S / r)^q||_F / q <= 0 (q a power of two, S = diag(scale))
    implies rho(B) <= r, since rho(B)^q <= ||B^q|| for any norm; it tends to
    rho(B) <= r as q grows (conservative by the eigenvector condition number to
    the power 1/q).  The wheel speed is not in B: with drag its multiplier is
    ~exp(-2 K_drag |alpha' + beta'| T / I_rw), checked on the exact map after the solve.
    """

    phases: list[Phase]
    x0: np.ndarray
    free: tuple[str, ...]
    max_radius: float
    scale: np.ndarray  # per free state
    power: int = 64
    # shooting intervals per phase of the orbit stride (None: those of the main phases)
    intervals: dict[str, int] | None = None


# IPOPT's options unless the caller gives others.  The exact Hessian converges where L-BFGS
# does not: "limited-memory" did not converge in 300 iterations on the one-stride locomotion
# problem (the full NLP: its iterations grew with the horizon, 48 -> 284 from 1 to 16
# strides).  With the cascade NLP's derivatives by intervals the exact Hessian is as fast or
# faster (standing 5.0 s against 6.3 s, constant angle 14.9 s against 14.5 s): a problem
# file's choice.
IPOPT_DEFAULTS = {"tol": 1e-8, "max_iter": 300, "mu_strategy": "adaptive",
                  "hessian_approximation": "exact"}  # fmt: skip


@dataclass(frozen=True)
class OcpOptions:
    """Discretisation and solver options of the NLP: shooting intervals per mode, RK4 steps per
    interval, phase-duration bounds (relative to the guess), the back-off of the hard limits
    and IPOPT's options."""

    intervals: dict[str, int] = field(default_factory=lambda: {"flight": 12, "stance": 16})
    steps: int = 4  # RK4 steps per interval
    # threads evaluating the cascade NLP's interval derivatives (IPOPT itself runs on one)
    threads: int = 1
    duration_bounds: tuple[float, float] = (0.3, 3.0)  # relative to the guess
    # hard limits are held at the nodes and after every inner RK4 step, with this
    # relative back-off, so that they also hold in between (checked by the re-simulation)
    limit_margin: float = 0.001
    ipopt: dict = field(default_factory=dict)
    # carry only the states the decision parameters reach when the events do not depend on
    # them (exogenous_states); False: every state, with free phase durations
    cascade: bool = True
    # the cascade NLP's interval derivatives compiled to C (codegen, cached; interpreted with
    # a warning where no compiler is): the same numbers, 3-4.5x sooner
    compile: bool = True
    # ... those of at most this many SX instructions (larger ones take the compiler minutes)
    compile_max_instructions: int = 40_000


@dataclass
class OcpSolution:
    """What IPOPT returned, unpacked."""

    status: str
    success: bool
    iterations: int
    objective: float
    infeasibility: float
    wall_time_s: float
    params: dict[str, float]
    multipliers: dict[str, float]
    durations: np.ndarray
    nodes: list[np.ndarray]  # per phase: (N+1) x nx states
    history: dict[str, list[float]]
    limits: dict[str, float]  # limit name -> largest value / bound at the solution
    n_variables: int
    n_constraints: int
    jac_nnz: int
    hess_nnz: int
    log: str = ""
    # the orbit bound at the solution: ||.||-power bound and RK4 monodromy's radius
    orbit: dict = field(default_factory=dict)
    limit_factors: dict[str, float] = field(default_factory=dict)  # |limit| <= f * bound held
    # the states the NLP held as known numbers (MultiPhaseOcp.exogenous; () : none)
    exogenous: tuple[str, ...] = ()
    # how IPOPT's derivatives were evaluated (MultiPhaseOcp.derivatives)
    derivatives: str = ""
    w: np.ndarray | None = None  # the primal and dual optimum (for a warm start)
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None


def rk4_interval(f: ca.Function, nx: int, npar: int, steps: int) -> ca.Function:
    """x(h) from x(0) by `steps` RK4 steps of x' = f(x, p); inputs x, p, h.

    Second output: the states after each inner step (nx x steps-1), where the
    hard limits are held too.
    """
    x, p, h = SX.sym("x", nx), SX.sym("p", npar), SX.sym("h")
    dt = h / steps
    xk = x
    inner = []
    for i in range(steps):
        k1 = f(xk, p)
        k2 = f(xk + dt / 2 * k1, p)
        k3 = f(xk + dt / 2 * k2, p)
        k4 = f(xk + dt * k3, p)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if i < steps - 1:
            inner.append(xk)
    S = ca.horzcat(*inner) if inner else SX(nx, 0)
    return ca.Function("rk4_interval", [x, p, h], [xk, S])


def exogenous_states(system: HybridSystem, state_names: tuple[str, ...], decision: list[str],
                     phases: list[Phase], holds: tuple[SX, ...] = ()) -> tuple[str, ...]:  # fmt: skip
    """The states of ``state_names`` whose motion the ``decision`` parameters cannot reach,
    if the events that end the ``phases`` do not depend on them either; () otherwise, and
    if a phase has no x_start to start them from.

    A state is driven by the decision parameters if its right-hand side in some mode, or
    its row of the reset of a guard that ends a phase, depends on a decision parameter or
    on a driven state (the fixed point of that rule; the states outside ``state_names``, the
    energy accounts, enter no right-hand side).  If no ending guard depends on a driven
    state or a decision parameter, the event times are those of the run the plan was taken
    from, for every value of the decision parameters, and the other states are known
    numbers: for the monopod under a hip law of the leg's absolute angle, the body's and the
    toe's translation and the virtual toe, while the wheel gains and K_drag drive the body's
    attitude, the wheel and the PID integral.  ``holds``: expressions of (X, P) that must not
    depend on a driven state or a decision parameter either (the mode signs that the full NLP
    holds at its nodes, z_t in flight and F_z^ground in stance: the cascade drops them, which
    is right only if the gains cannot change them).
    """
    if not phases or any(ph.x_start is None for ph in phases):
        return ()
    X, P = system.X, system.P
    sel = [system.state_names.index(n) for n in state_names]
    others = [i for i in range(X.numel()) if i not in sel]

    def restrict(e: SX) -> SX:  # the states outside state_names set to 0
        return (
            ca.substitute(e, ca.vertcat(*[X[i] for i in others]), SX.zeros(len(others)))
            if others
            else e
        )

    dec = [P[system.param_names.index(n)] for n in decision]
    ends = {ph.end_guard for ph in phases if ph.end_guard is not None}
    guards = {g.name: g for g in system.guards}
    rows = [
        [restrict(system.rhs[m][i]) for m in system.modes]
        + [restrict(guards[n].reset[i]) for n in sorted(ends)]
        for i in sel
    ]
    driven: set[int] = set()
    while True:
        syms = ca.vertcat(*dec, *[X[sel[j]] for j in sorted(driven)])
        new = {
            j for j, exprs in enumerate(rows)
            if j not in driven and any(ca.depends_on(e, syms) for e in exprs)
        }  # fmt: skip
        if not new:
            break
        driven |= new
    syms = ca.vertcat(*dec, *[X[sel[j]] for j in sorted(driven)])
    fixed = [restrict(guards[n].expr) for n in ends] + [restrict(e) for e in holds]
    if len(driven) == len(sel) or any(ca.depends_on(e, syms) for e in fixed):
        return ()
    return tuple(n for j, n in enumerate(state_names) if j not in driven)


def rk4_interval_signals(f: ca.Function, nx: int, ns: int, npar: int, steps: int) -> ca.Function:
    """x(h) from x(0) by `steps` RK4 steps of x' = f(x, s, p), where s are known signals
    at the stages; inputs x, S (ns x 4*steps: the stages of step i in columns 4i..4i+3),
    p, h.  Second output as :func:`rk4_interval`'s."""
    x, S, p, h = SX.sym("x", nx), SX.sym("S", ns, 4 * steps), SX.sym("p", npar), SX.sym("h")
    dt = h / steps
    xk = x
    inner = []
    for i in range(steps):
        k1 = f(xk, S[:, 4 * i], p)
        k2 = f(xk + dt / 2 * k1, S[:, 4 * i + 1], p)
        k3 = f(xk + dt / 2 * k2, S[:, 4 * i + 2], p)
        k4 = f(xk + dt * k3, S[:, 4 * i + 3], p)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if i < steps - 1:
            inner.append(xk)
    out = ca.horzcat(*inner) if inner else SX(nx, 0)
    return ca.Function("rk4_interval_signals", [x, S, p, h], [xk, out])


def rk4_stages(f: ca.Function, nx: int, npar: int) -> ca.Function:
    """One classical RK4 step of x' = f(x, p): (x, p, dt) -> (the states at its four stages,
    nx x 4; the state after the step)."""
    x, p, dt = SX.sym("x", nx), SX.sym("p", npar), SX.sym("dt")
    k1 = f(x, p)
    x2 = x + dt / 2 * k1
    k2 = f(x2, p)
    x3 = x + dt / 2 * k2
    k3 = f(x3, p)
    x4 = x + dt * k3
    k4 = f(x4, p)
    xe = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_stages", [x, p, dt], [ca.horzcat(x, x2, x3, x4), xe])


class MultiPhaseOcp:
    """The NLP of a phase plan; build once, solve from a guess."""

    def __init__(
        self,
        system: HybridSystem,
        state_names: tuple[str, ...],
        integrand: SX,
        phases: list[Phase],
        decision: dict[str, tuple[float, float, float]],  # name -> (lower, upper, start)
        x0: np.ndarray,
        path_limits: dict[str, tuple[SX, float]] | None = None,  # name -> (expr, bound on |expr|)
        periodic: tuple[str, ...] = (),
        options: OcpOptions = OcpOptions(),
        mode_path: dict[str, SX] | None = None,
        horizon: float | None = None,
        orbit: OrbitBound | None = None,
    ):
        self.system, self.phases, self.options = system, phases, options
        self.state_names = state_names
        self.decision = decision
        X, P = system.X, system.P
        sel = [system.state_names.index(n) for n in state_names]
        nx = len(sel)
        x = SX.sym("x", nx)
        # the other states (energy accounts) do not enter the right-hand sides
        full = SX.zeros(X.numel())
        for j, i in enumerate(sel):
            full[i] = x[j]

        def restrict(expr: SX) -> SX:
            return ca.substitute(expr, X, full)

        q_int = restrict(integrand)
        self.f = {
            m: ca.Function(f"f_{m}", [x, P], [ca.vertcat(restrict(system.rhs[m])[sel], q_int)])
            for m in system.modes
        }
        self.nx = nx + 1  # + criterion quadrature
        xa = SX.sym("xa", self.nx)
        self.step = {
            m: rk4_interval(
                ca.Function(f"fa_{m}", [xa, P], [self.f[m](xa[:nx], P)]),
                self.nx,
                P.numel(),
                options.steps,
            )  # fmt: skip
            for m in system.modes
        }
        guards = {g.name: g for g in system.guards}
        self.guard_fn = {
            n: ca.Function(f"g_{n}", [x, P], [restrict(g.expr)]) for n, g in guards.items()
        }
        # the crossing direction: the witness falls through zero at the phase end
        self.guard_rate_fn = {
            n: ca.Function(
                f"gdot_{n}",
                [x, P],
                [ca.jtimes(restrict(g.expr), x, restrict(system.rhs[g.mode])[sel])],
            )  # fmt: skip
            for n, g in guards.items()
        }
        self.reset_fn = {
            n: ca.Function(f"r_{n}", [x, P], [restrict(g.reset)[sel]]) for n, g in guards.items()
        }
        self.path = {
            k: ca.Function(f"lim_{k}", [x, P], [restrict(e)])
            for k, (e, _) in (path_limits or {}).items()
        }
        self.path_bounds = {k: b for k, (_, b) in (path_limits or {}).items()}
        self.mode_path = {
            m: ca.Function(f"mode_{m}", [x, P], [restrict(e)]) for m, e in (mode_path or {}).items()
        }
        self.pnames = system.param_names
        holds = tuple(e for m, e in (mode_path or {}).items() if m in {ph.mode for ph in phases})
        self.exogenous = (
            exogenous_states(system, state_names, list(decision), phases, holds)
            if options.cascade
            else ()
        )
        self.x0 = np.asarray(x0, float)
        self.periodic = [state_names.index(n) for n in periodic]
        self.horizon = horizon
        self.orbit = orbit
        if orbit is not None:
            free = [state_names.index(n) for n in orbit.free]
            self.orbit_free = free
            xa, Pa, ha = SX.sym("xa", self.nx), SX.sym("Pa", P.numel()), SX.sym("ha")
            self.step_jac, self.orbit_step = {}, {}
            self.orbit_intervals = orbit.intervals or dict(options.intervals)
            for m in system.modes:
                k = int(np.ceil(options.intervals[m] * options.steps / self.orbit_intervals[m]))
                self.orbit_step[m] = rk4_interval(
                    ca.Function(f"fo_{m}", [xa, Pa], [self.f[m](xa[:nx], Pa)]), self.nx, P.numel(), k
                )  # fmt: skip
                xe = self.orbit_step[m](xa, Pa, ha)[0]
                self.step_jac[m] = ca.Function(
                    f"jstep_{m}", [xa, Pa, ha], [ca.jacobian(xe[free], xa)[:, free]]
                )
            self.reset_jac = {
                n: ca.Function(f"jr_{n}", [x, P], [ca.jacobian(restrict(g.reset)[sel][free], x)[:, free]])
                for n, g in guards.items()
            }  # fmt: skip
        if self.exogenous:
            self._build_cascade()
        else:
            self._build()

    def _decision_block(self, w, lbw, ubw) -> MX:
        """The decision parameters, scaled to [0, 1] between their bounds, as the first
        entries of w (K_drag ~ 1e-4 and k_i ~ 1e3 would otherwise differ by seven orders
        of magnitude); returns them unscaled."""
        names = list(self.decision)
        lo = np.array([self.decision[n][0] for n in names])
        hi = np.array([self.decision[n][1] for n in names])
        self.p_lo, self.p_span = lo, hi - lo
        u_dec = MX.sym("u_dec", len(names))
        w.append(u_dec)
        lbw += [0.0] * len(names)
        ubw += [1.0] * len(names)
        return ca.DM(lo) + ca.DM(hi - lo) * u_dec

    def _build(self) -> None:
        opt, phases = self.options, self.phases
        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []
        self._limit_rows: dict[str, list[int]] = {}  # rows of g that hold each path limit
        self._solvers: dict[str, ca.Function] = {}  # IPOPT solvers by their options
        self._nlp: ca.Function | None = None  # the NLP (x, p) -> (f, g) they share
        self.idx: dict[str, object] = {}
        names = list(self.decision)
        p_dec = self._decision_block(w, lbw, ubw)
        T_vars, node_vars, inner_states = [], [], []
        x_prev_end = None
        total_T = 0
        nx = self.nx
        for k, ph in enumerate(phases):
            N = opt.intervals[ph.mode]
            Pk = self._params(ph, names, p_dec)
            Tk = MX.sym(f"T{k}")
            w.append(Tk)
            if ph.fixed_duration is not None:
                lbw.append(ph.fixed_duration)
                ubw.append(ph.fixed_duration)
            else:
                lo, hi = opt.duration_bounds
                lbw.append(lo * ph.duration_guess)
                ubw.append(hi * ph.duration_guess)
            T_vars.append(Tk)
            total_T = total_T + Tk
            Xk = MX.sym(f"X{k}", nx, N + 1)
            w.append(ca.vec(Xk))
            lbw += [-np.inf] * (nx * (N + 1))
            ubw += [np.inf] * (nx * (N + 1))
            node_vars.append(Xk)
            # start of the phase: the initial state, or the reset of the previous end
            if k == 0:
                g.append(Xk[:, 0] - ca.vertcat(ca.DM(self.x0), 0))
            else:
                g.append(Xk[:, 0] - x_prev_end)
            lbg += [0.0] * nx
            ubg += [0.0] * nx
            # continuity over the N intervals (mapped)
            Fm = self.step[ph.mode].map(N)
            Xn, Sn = Fm(Xk[:, :N], ca.repmat(Pk, 1, N), Tk / N)
            inner_states.append((Sn, Pk))
            g.append(ca.vec(Xn - Xk[:, 1:]))
            lbg += [0.0] * (nx * N)
            ubg += [0.0] * (nx * N)
            xs = Xk[: nx - 1, :]
            # mode signs held inside (z_t >= 0 in flight, F_z^ground >= 0 in stance)
            j0 = (
                1 + int(np.ceil(N * ph.armed_after / ph.duration_guess))
                if ph.armed_after > 0
                else 1
            )
            if ph.mode in self.mode_path and j0 < N:
                n_in = N - j0
                mp = self.mode_path[ph.mode].map(n_in)(xs[:, j0:N], ca.repmat(Pk, 1, n_in))
                g.append(ca.vec(mp))
                lbg += [0.0] * n_in
                ubg += [np.inf] * n_in
            self._hold_limits(xs, Sn, Pk, g, lbg, ubg)
            xe = Xk[: nx - 1, N]
            if ph.end_guard is not None:
                g.append(self.guard_fn[ph.end_guard](xe, Pk))
                lbg.append(0.0)
                ubg.append(0.0)
                g.append(self.guard_rate_fn[ph.end_guard](xe, Pk))
                lbg.append(-np.inf)
                ubg.append(0.0)
                x_next = self.reset_fn[ph.end_guard](xe, Pk)
                # the next phase's parameters apply after the event (stride commands)
                if k + 1 < len(phases):
                    Pn = self._params(phases[k + 1], names, p_dec)
                    x_next = self.reset_fn[ph.end_guard](xe, Pn)
                x_prev_end = ca.vertcat(x_next, Xk[nx - 1, N])
            else:
                x_prev_end = Xk[:, N]
        self._periodic(node_vars, g, lbg, ubg)
        if self.horizon is not None:
            g.append(total_T - self.horizon)  # the last phase ends at the horizon
            lbg.append(0.0)
            ubg.append(0.0)
        self._finish(names, p_dec, w, lbw, ubw, g, lbg, ubg, total_T, T_vars, node_vars,
                     inner_states)  # fmt: skip

    def _finish(self, names, p_dec, w, lbw, ubw, g, lbg, ubg, total_T, T_vars, node_vars,
                inner_states) -> None:  # fmt: skip
        """The orbit bound, the objective (the criterion's mean over the horizon), the NLP's
        vectors and the functions that unpack a solution and report its limits."""
        phases, nx = self.phases, self.nx
        self.orbit_radius = None
        if self.orbit is not None:
            self.orbit_radius = self._orbit_block(names, p_dec, w, lbw, ubw, g, lbg, ubg)
        J = node_vars[-1][nx - 1, -1] / total_T
        self.w, self.g = ca.vertcat(*w), ca.vertcat(*g)
        self.lbw, self.ubw = np.array(lbw), np.array(ubw)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        self.J = J
        self.T_vars, self.node_vars, self.p_dec = T_vars, node_vars, p_dec
        self.names = names
        self._unpack = ca.Function("unpack", [self.w], [p_dec, ca.vertcat(*T_vars)] + node_vars)
        if self.orbit is not None:
            self._orbit_eval = ca.Function("orbit", [self.w], [self.orbit_radius, self.orbit_B])
        self._limits = {}
        for name, fn in self.path.items():
            vals = []
            for k in range(len(phases)):
                Sn, Pk = inner_states[k]
                N = node_vars[k].shape[1] - 1
                vals.append(
                    ca.vec(fn.map(N + 1)(node_vars[k][: nx - 1, :], ca.repmat(Pk, 1, N + 1)))
                )
                if Sn.shape[1]:
                    vals.append(
                        ca.vec(fn.map(Sn.shape[1])(Sn[: nx - 1, :], ca.repmat(Pk, 1, Sn.shape[1])))
                    )
            self._limits[name] = ca.Function(
                f"lim_{name}", [self.w], [ca.mmax(ca.fabs(ca.vertcat(*vals)))]
            )

    def _build_cascade(self) -> None:
        """The NLP over the driven states only (see :func:`exogenous_states`).

        Each phase lasts as long as in the run, and the exogenous states are rolled out once,
        by the same RK4 steps, from the phase's ``x_start`` (so the roll-out restarts from
        the run's own state at every event).  They enter the driven right-hand sides as
        known numbers at every RK4 stage, through the purely parametric parts of those
        right-hand sides (CasADi's ``extract_parametric``: the hip torque, the leg geometry,
        the constants), so that only the driven part is differentiated.  Within a phase this
        is the full NLP's RK4 discretisation on the same duration, computed in two parts.
        """
        opt, phases, nx = self.options, self.phases, self.nx
        n_ocp = nx - 1
        exo = [self.state_names.index(n) for n in self.exogenous]
        drv = [j for j in range(n_ocp) if j not in exo] + [n_ocp]  # + the criterion
        bad = [self.state_names[i] for i in self.periodic if i in exo]
        if bad:
            raise ValueError(
                f"periodic states {', '.join(bad)} do not depend on the decision parameters: "
                "their periodicity cannot be imposed"
            )
        self.exo_idx, self.drv_idx = exo, drv
        x_start0 = np.asarray(phases[0].x_start, float)
        if np.max(np.abs(x_start0 - self.x0) / np.maximum(1, np.abs(self.x0))) > 1e-12:
            raise ValueError("x0 is not the first phase's x_start: the cascade NLP starts the "
                             "exogenous states from x_start, the driven ones from x0")  # fmt: skip
        T_all = sum(ph.fixed_duration if ph.fixed_duration is not None else ph.duration_guess
                    for ph in phases)  # fmt: skip
        if self.horizon is not None and abs(T_all - self.horizon) > 1e-9 * max(1.0, self.horizon):
            raise ValueError(f"the phases last {T_all:.12g} s, not the horizon {self.horizon:.12g} "
                             "s: the cascade NLP takes their durations as they are")  # fmt: skip
        nd, nz = len(drv), len(exo)
        P = self.system.P
        dec_idx = [self.pnames.index(n) for n in self.decision]
        fixed = [P[i] for i in range(P.numel()) if i not in dec_idx]
        xd, z, pd = SX.sym("xd", nd), SX.sym("z", nz), SX.sym("pd", len(dec_idx))
        xa = SX.zeros(n_ocp)
        for j, i in enumerate(drv[:-1]):
            xa[i] = xd[j]
        for j, i in enumerate(exo):
            xa[i] = z[j]
        par = ca.vertcat(z, *fixed)
        self.sig_fn, self.step_red, self.zstep = {}, {}, {}
        for m in self.system.modes:
            f = self.f[m](xa, P)
            ret, syms, vals = ca.extract_parametric(f[drv], par, {"extract_trivial": True})
            ret = ca.substitute(ret, ca.vertcat(*[P[i] for i in dec_idx]), pd)
            sig = ca.vertcat(*syms) if syms else SX(0, 1)
            if ca.depends_on(ret, ca.vertcat(z, P)):  # extract_parametric's promise
                raise RuntimeError(f"the driven right-hand side of {m} still depends on z or P")
            self.sig_fn[m] = ca.Function(
                f"sig_{m}", [z, P], [ca.vertcat(*vals) if vals else SX(0, 1)]
            )
            fr = ca.Function(f"fr_{m}", [xd, sig, pd], [ret])
            self.step_red[m] = rk4_interval_signals(fr, nd, sig.numel(), len(dec_idx), opt.steps)
            self.zstep[m] = rk4_stages(ca.Function(f"fz_{m}", [z, P], [f[exo]]), nz, P.numel())
        self._zroll: dict[tuple[str, int], ca.Function] = {}
        # the interval constraints per mode, and their derivatives per kind, as first asked for
        self._interval_c: dict[str, tuple] = {}
        self._interval_fns: dict[str, dict[str, tuple]] = {}
        self._exo_plan = [self._exo_rollout(ph) for ph in phases]
        inv = list(np.argsort(drv + exo))

        def full(Xd, Z) -> MX:  # driven rows (MX) and exogenous rows (numbers), OCP order
            return ca.vertcat(Xd, MX(ca.DM(Z)))[inv, :]

        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []
        self._limit_rows = {}
        self._solvers, self._nlp, self.idx = {}, None, {}
        names = list(self.decision)
        p_dec = self._decision_block(w, lbw, ubw)
        T_vars, node_vars, inner_states = [], [], []
        total_T = 0.0
        x_prev_end = None
        # per phase: (its first entry in w, the positions in g of its shooting rows and of
        # its inner steps' limit rows), for the derivatives by intervals
        self._interval_parts = []
        w_off = len(names)
        for k, ph in enumerate(phases):
            N = opt.intervals[ph.mode]
            plan = self._exo_plan[k]
            Pk = self._params(ph, names, p_dec)
            T_vars.append(MX(plan["T"]))
            total_T += plan["T"]
            Xk = MX.sym(f"X{k}", nd, N + 1)
            w.append(ca.vec(Xk))
            lbw += [-np.inf] * (nd * (N + 1))
            ubw += [np.inf] * (nd * (N + 1))
            start = ca.vertcat(ca.DM(self.x0[drv[:-1]]), 0) if k == 0 else x_prev_end
            g.append(Xk[:, 0] - start)
            lbg += [0.0] * nd
            ubg += [0.0] * nd
            Xn, Sd = self.step_red[ph.mode].map(N)(
                Xk[:, :N], ca.DM(plan["S"]), ca.repmat(p_dec, 1, N), plan["T"] / N
            )
            shooting = len(g)
            g.append(ca.vec(Xn - Xk[:, 1:]))
            lbg += [0.0] * (nd * N)
            ubg += [0.0] * (nd * N)
            nodes, inner = full(Xk, plan["nodes"]), full(Sd, plan["inner"])
            node_vars.append(nodes)
            inner_states.append((inner, Pk))
            inner_limits = self._hold_limits(nodes[: nx - 1, :], inner, Pk, g, lbg, ubg)
            self._interval_parts.append((w_off, shooting, inner_limits))
            w_off += nd * (N + 1)
            if ph.end_guard is not None:
                Pn = self._params(phases[k + 1], names, p_dec) if k + 1 < len(phases) else Pk
                xr = self.reset_fn[ph.end_guard](nodes[: nx - 1, N], Pn)
                x_prev_end = ca.vertcat(xr[drv[:-1]], Xk[nd - 1, N])
            else:
                x_prev_end = Xk[:, N]
        self._periodic(node_vars, g, lbg, ubg)
        # no horizon constraint: the durations are the run's, which end at the horizon
        self._finish(names, p_dec, w, lbw, ubw, g, lbg, ubg, total_T, T_vars, node_vars,
                     inner_states)  # fmt: skip
        self._g_parts = g  # the constraint blocks, as appended (orbit bound included)

    def _interval_constraints(self, mode: str) -> tuple:
        """One shooting interval's constraints c(v) = (X_N; the limits after the inner RK4
        steps, limit by limit, step by step) over v = (x, u), the driven states at the
        interval's start and the scaled decision parameters (the exogenous states after
        the inner steps given, Zin), as SX: (c, v, the inputs x, S, u, h, Zin, P, where P
        are the phase's parameters)."""
        F, nd, nz = self.step_red[mode], len(self.drv_idx), len(self.exo_idx)
        ni, n_dec = self.options.steps - 1, len(self.decision)
        xd, u, h = SX.sym("x", nd), SX.sym("u", n_dec), SX.sym("h")
        S, Zin = SX.sym("S", F.sparsity_in(1)), SX.sym("Zin", nz, ni)
        P = SX.sym("P", self.system.P.numel())
        pd = ca.DM(self.p_lo) + ca.DM(self.p_span) * u
        Pd = SX(P)
        for j, n in enumerate(self.decision):
            Pd[self.pnames.index(n)] = pd[j]
        Xn, Sd = F(xd, S, pd, h)
        inv = list(np.argsort(self.drv_idx + self.exo_idx))
        c = [Xn]
        for fn in self.path.values():
            for i in range(ni):
                c.append(fn(ca.vertcat(Sd[:, i], Zin[:, i])[inv][: self.nx - 1], Pd))
        return ca.vertcat(*c), ca.vertcat(xd, u), [xd, S, u, h, Zin, P]

    def _interval_derivative(self, mode: str, kind: str) -> tuple:
        """``kind`` of one shooting interval's constraints (:meth:`_interval_constraints`),
        differentiated as one SX expression: ``jac``: dc/dv, ``hess``: d^2 (lam' c)/dv^2
        (the input lam after the others): (a Function giving its structural nonzeros,
        their rows, their columns)."""
        if mode not in self._interval_c:
            self._interval_c[mode] = self._interval_constraints(mode)
        c, v, inputs = self._interval_c[mode]
        if kind == "jac":
            M, extra = ca.jacobian(c, v), []
        else:
            lam = SX.sym("lam", c.numel())
            M, extra = ca.hessian(ca.dot(lam, c), v)[0], [lam]
        r, cc = M.sparsity().get_triplet()
        fn = ca.Function(f"{kind}_interval_{mode}", [*inputs, *extra], [ca.vertcat(*M.nonzeros())])
        return fn, np.array(r, int), np.array(cc, int)

    def interval_functions(self, kind: str) -> dict[str, tuple]:
        """Each mode's ``kind`` ("jac" or "hess") of one shooting interval
        (:meth:`_interval_derivative`), made once, when first asked for, and, with
        ``OcpOptions.compile``, compiled to C if it has at most
        ``OcpOptions.compile_max_instructions`` SX instructions (codegen.FLAGS_LARGE; every
        mode's library at the same time, kept in the cache; interpreted with a warning where
        they cannot be).  Larger ones are interpreted: the compiler's time and memory grow
        faster than the code (gcc -O1: 2-4 s for the locomotion problem's 24k instructions;
        the standing problem's 68k and 136k, at 56 RK4 steps, made its first tuning take
        124 s instead of 14 s, and constant angle's 252k took each compiler 2-3 GB)."""
        if kind not in self._interval_fns:
            made = {m: self._interval_derivative(m, kind) for m in self.system.modes}
            fns = {m: f for m, (f, _, _) in made.items()}
            limit = self.options.compile_max_instructions
            small = [m for m, f in fns.items() if f.n_instructions() <= limit]
            if self.options.compile and small:
                native = compiled_or_interpreted([fns[m] for m in small], "tune.compile",
                                                 "the interval derivatives", FLAGS_LARGE)  # fmt: skip
                fns |= dict(zip(small, native))
            self._interval_fns[kind] = {m: (fns[m], r, c) for m, (_, r, c) in made.items()}
        return self._interval_fns[kind]

    def derivatives(self) -> str:
        """How IPOPT's derivatives are evaluated: "interval, compiled", "interval,
        interpreted" or "interval, partly compiled" (the cascade's,
        :meth:`interval_functions`, as far as they are made), else "casadi" (CasADi's
        differentiation of the whole NLP)."""
        made = getattr(self, "_interval_fns", {})
        if not self.exogenous or not made:
            return "casadi"
        native = [f.class_name() == "External" for d in made.values() for f, _, _ in d.values()]
        if all(native):
            return "interval, compiled"
        return "interval, partly compiled" if any(native) else "interval, interpreted"

    def _by_intervals(self, kind: str, lam_g: MX | None = None):
        """The nonzeros of every shooting interval's ``kind`` (:meth:`_interval_derivative`),
        one mapped call per mode over all its intervals (``OcpOptions.threads`` threads),
        with their rows in g (jac) or w (hess) and their columns in w:
        (values, rows, cols, the first row in g of each constraint block)."""
        parts, nd, n_dec = self._g_parts, len(self.drv_idx), len(self.decision)
        ni = self.options.steps - 1
        starts = np.cumsum([0] + [gp.numel() for gp in parts])
        by_mode: dict[str, dict[str, list]] = {}
        for k, (ph, (w_off, shooting, inner)) in enumerate(zip(self.phases, self._interval_parts)):
            N, plan = self.options.intervals[ph.mode], self._exo_plan[k]
            a = by_mode.setdefault(ph.mode, {key: [] for key in "XSHZPGV"})
            # the rows of g of each interval's constraints c (interval j in column j)
            a["G"].append(np.vstack([starts[shooting] + np.arange(N)[None, :] * nd
                                     + np.arange(nd)[:, None]]
                                    + [starts[i] + np.arange(N)[None, :] * ni
                                       + np.arange(ni)[:, None] for i in inner]))  # fmt: skip
            a["X"].append(ca.reshape(self.w[w_off : w_off + nd * N], nd, N))
            a["S"].append(plan["S"])
            a["H"].append(np.full(N, plan["T"] / N))
            a["Z"].append(plan["inner"])
            a["P"].append(np.repeat(ph.params[:, None], N, axis=1))
            # the variables of each interval in w: its start node, then the decision block
            a["V"].append(np.vstack([w_off + np.arange(N)[None, :] * nd + np.arange(nd)[:, None],
                                     np.repeat(np.arange(n_dec)[:, None], N, axis=1)]))  # fmt: skip
        values, rows, cols = [], [], []
        for mode, a in by_mode.items():
            fn, r, c = self.interval_functions(kind)[mode]
            G, V = np.hstack(a["G"]), np.hstack(a["V"])
            n = G.shape[1]
            args = [ca.horzcat(*a["X"]), ca.DM(np.hstack(a["S"])), ca.repmat(self.w[:n_dec], 1, n),
                    ca.DM(np.concatenate(a["H"])).T, ca.DM(np.hstack(a["Z"])),
                    ca.DM(np.hstack(a["P"]))]  # fmt: skip
            if kind == "hess":
                args.append(ca.reshape(lam_g[G.ravel(order="F").tolist()], G.shape[0], n))
            threads = max(1, min(self.options.threads, n))
            fmap = fn.map(n, "thread", threads) if threads > 1 else fn.map(n)
            values.append(ca.vec(fmap(*args)))  # interval by interval, its nonzeros
            rows.append(((G if kind == "jac" else V)[r, :]).ravel(order="F"))
            cols.append(V[c, :].ravel(order="F"))
        return values, rows, cols, starts

    def _rest_parts(self) -> list[int]:
        """The positions in g of the constraint blocks outside the shooting intervals (the
        phase starts with their resets, the limits at the nodes, periodicity, the orbit)."""
        interval = {i for _, s, inner in self._interval_parts for i in (s, *inner)}
        return [i for i in range(len(self._g_parts)) if i not in interval]

    def lagrangian_hessian(self) -> ca.Function:
        """The cascade NLP's Lagrangian Hessian for IPOPT (upper triangle; inputs x, p, lam_f,
        lam_g, as CasADi's ``hess_lag``), summed from its parts: the shooting intervals'
        (with the limits at their inner RK4 steps), each one symbolic expression over its
        own driven states and the decision parameters (:meth:`_interval_derivative`), and
        the rest (:meth:`_rest_parts`, and the objective) by CasADi's automatic
        differentiation.  The same matrix as differentiating the whole Lagrangian, in a
        third of the time: the intervals' blocks need no colouring of a Hessian whose
        decision-parameter rows are dense."""
        if getattr(self, "_hess_lag", None) is None:
            nw, ng = self.w.numel(), self.g.numel()
            lam_f, lam_g = MX.sym("lam_f"), MX.sym("lam_g", ng)
            values, rows, cols, starts = self._by_intervals("hess", lam_g)
            r, c = np.concatenate(rows), np.concatenate(cols)
            keep = np.flatnonzero(r <= c)  # the upper triangle (each block is symmetric)
            H = _scatter(nw, nw, r[keep], c[keep], ca.vertcat(*values)[keep.tolist()])
            L_rest = lam_f * self.J
            for i in self._rest_parts():
                L_rest += ca.dot(lam_g[starts[i] : starts[i + 1]], self._g_parts[i])
            H = ca.triu(ca.hessian(L_rest, self.w)[0]) + H
            self._hess_lag = ca.Function("nlp_hess_l", [self.w, MX(0, 1), lam_f, lam_g], [H],
                                         ["x", "p", "lam_f", "lam_g"], ["hess"])  # fmt: skip
        return self._hess_lag

    def constraint_jacobian(self) -> ca.Function:
        """The cascade NLP's constraints and their Jacobian for IPOPT (inputs x, p; outputs
        g, dg/dx, as CasADi's ``jac_g``): the shooting intervals' rows from one symbolic
        expression each (:meth:`_interval_derivative`, and -I at the next node), the
        rest's (:meth:`_rest_parts`) by CasADi's automatic differentiation."""
        if getattr(self, "_jac_g", None) is None:
            nw, ng = self.w.numel(), self.g.numel()
            values, rows, cols, starts = self._by_intervals("jac")
            nd = len(self.drv_idx)
            for ph, (w_off, shooting, _) in zip(self.phases, self._interval_parts):
                n = nd * self.options.intervals[ph.mode]  # X_N - X_{j+1}: -1 at the next node
                rows.append(starts[shooting] + np.arange(n))
                cols.append(w_off + nd + np.arange(n))
                values.append(MX(ca.DM.ones(n) * -1.0))
            rest = self._rest_parts()
            g_rest = ca.vertcat(*[self._g_parts[i] for i in rest])
            J_rest = ca.jacobian(g_rest, self.w)
            rr, rc = J_rest.sparsity().get_triplet()
            g_row = np.concatenate([np.arange(starts[i], starts[i + 1]) for i in rest])
            rows.append(g_row[np.array(rr, int)])
            cols.append(np.array(rc, int))
            values.append(J_rest.nz[:])  # its nonzeros, column-major
            J = _scatter(ng, nw, np.concatenate(rows), np.concatenate(cols), ca.vertcat(*values))
            self._jac_g = ca.Function("nlp_jac_g", [self.w, MX(0, 1)], [self.g, J],
                                      ["x", "p"], ["g", "jac_g_x"])  # fmt: skip
        return self._jac_g

    def _exo_rollout(self, ph: Phase) -> dict:
        """The exogenous states of one phase by RK4 from ph.x_start over its duration: at
        the nodes (nz x N+1), after the inner steps (nz x N*(steps-1)), and the signals of
        the driven right-hand side at every stage (ns x N*4*steps)."""
        N, steps = self.options.intervals[ph.mode], self.options.steps
        T = ph.fixed_duration if ph.fixed_duration is not None else ph.duration_guess
        dt = T / N / steps
        z0, nz, n = np.asarray(ph.x_start, float)[self.exo_idx], len(self.exo_idx), N * steps
        if (ph.mode, n) not in self._zroll:  # the N*steps RK4 steps in one call
            zs, P, h = SX.sym("z", nz), SX.sym("P", self.system.P.numel()), SX.sym("h")
            stages, ze = self.zstep[ph.mode](zs, P, h)
            step = ca.Function("zstep", [zs, P, h], [ze, ca.vec(stages)])
            self._zroll[ph.mode, n] = step.mapaccum(n)
        after, stages = self._zroll[ph.mode, n](z0, np.repeat(ph.params[:, None], n, axis=1), dt)
        after, Z = np.asarray(after), np.reshape(np.asarray(stages), (nz, 4 * n), order="F")
        last = np.arange(n) % steps == steps - 1  # the steps that end an interval
        S = np.asarray(self.sig_fn[ph.mode].map(Z.shape[1])(Z, ph.params))
        return {
            "T": float(T),
            "nodes": np.hstack([z0[:, None], after[:, last]]),
            "inner": after[:, ~last],
            "S": S,
        }

    def _periodic(self, node_vars, g, lbg, ubg) -> None:
        """The last stride (3 phases) repeats in the chosen states: its end equals its start."""
        if self.periodic and len(self.phases) >= 3:
            a, b = node_vars[-3][:, 0], node_vars[-1][:, -1]
            for i in self.periodic:
                g.append(b[i] - a[i])
                lbg.append(0.0)
                ubg.append(0.0)

    def _params(self, ph: Phase, names: list[str], p_dec) -> MX:
        Pk = MX(ca.DM(ph.params))
        for j, n in enumerate(names):
            Pk[self.pnames.index(n)] = p_dec[j]
        return Pk

    def _params_at(self, ph: Phase, p0: np.ndarray) -> np.ndarray:
        """The phase's parameter vector with the decision entries (in the order of
        ``decision``) set to the numbers p0: the numeric twin of :meth:`_params`."""
        Pk = ph.params.copy()
        for j, n in enumerate(self.decision):
            Pk[self.pnames.index(n)] = p0[j]
        return Pk

    def _hold_limits(self, xs, Sn, Pk, g, lbg, ubg) -> list[int]:
        """|limit| <= bound*(1 - margin) at the nodes xs and after every inner RK4 step Sn;
        returns the positions in g of the inner steps' entries, one per limit (in the
        order of ``path``)."""
        N1, n_in = xs.shape[1], Sn.shape[1]
        inner_parts = []
        for name, fn in self.path.items():
            b = self.path_bounds[name] * (1 - self.options.limit_margin)
            rows = self._limit_rows.setdefault(name, [])
            rows.extend(range(len(lbg), len(lbg) + N1 + n_in))
            g.append(ca.vec(fn.map(N1)(xs, ca.repmat(Pk, 1, N1))))
            lbg += [-b] * N1
            ubg += [b] * N1
            if n_in:
                inner_parts.append(len(g))
                g.append(ca.vec(fn.map(n_in)(Sn[: self.nx - 1, :], ca.repmat(Pk, 1, n_in))))
                lbg += [-b] * n_in
                ubg += [b] * n_in
        return inner_parts

    def _orbit_rollout(self) -> list[np.ndarray]:
        """RK4 nodes (nx x N+1 per phase) of the orbit stride at the start values.

        Their gait part (translation, toe) is the same for every gain: the orbit
        block keeps it as numbers and makes only the free (attitude) rows variables.
        """
        ob, names = self.orbit, list(self.decision)
        p0 = np.array([self.decision[n][2] for n in names])
        x = np.concatenate([ob.x0, [0.0]])
        nodes = []
        for ph in ob.phases:
            N = self.orbit_intervals[ph.mode]
            Pk = self._params_at(ph, p0)
            cols = [x]
            for _ in range(N):
                x = np.asarray(self.orbit_step[ph.mode](x, Pk, ph.fixed_duration / N)[0]).ravel()
                cols.append(x)
            nodes.append(np.array(cols).T)
            xr = np.asarray(self.reset_fn[ph.end_guard](x[:-1], Pk)).ravel()
            x = np.concatenate([xr, [x[-1]]])
        return nodes

    def _orbit_block(self, names, p_dec, w, lbw, ubw, g, lbg, ubg) -> MX:
        """The bound of :class:`OrbitBound` on the orbit stride; returns it (<= 0 is feasible).

        The attitude dynamics are linear in the attitude states along a given gait
        motion, so the intervals' Jacobians over them do not depend on where the
        attitude is: evaluated at the start roll-out, B is a function of the decision
        parameters alone (no extra shooting variables, no periodicity to solve).
        """
        ob, nx, free = self.orbit, self.nx, self.orbit_free
        self._orbit_nodes0 = self._orbit_rollout()
        factors = []  # dF/dx of every interval and reset, in order
        for ph, nodes in zip(ob.phases, self._orbit_nodes0):
            N = self.orbit_intervals[ph.mode]
            Pk = self._params(ph, names, p_dec)
            h = ph.fixed_duration / N
            factors.append(
                self.step_jac[ph.mode].map(N)(ca.DM(nodes[:, :N]), ca.repmat(Pk, 1, N), h)
            )
            factors.append(self.reset_jac[ph.end_guard](ca.DM(nodes[: nx - 1, N]), Pk))
        F = ca.horzcat(*factors)
        bound, B = self._radius_bound(F.shape[1] // len(free))(F)
        g.append(bound)
        lbg.append(-np.inf)
        ubg.append(0.0)
        self.orbit_B = B
        return bound

    def _radius_bound(self, n_factors: int) -> ca.Function:
        """[F_1 .. F_K] -> (log ||(S^-1 B S / r)^q||_F / q, B), B = F_K ... F_1 (one SX graph)."""
        ob, nf = self.orbit, len(self.orbit_free)
        F = SX.sym("F", nf, nf * n_factors)
        B = SX.eye(nf)
        for j in range(n_factors):
            B = ca.mtimes(F[:, j * nf : (j + 1) * nf], B)
        S = ca.DM(ob.scale)
        M = (B * ca.repmat(S.T, nf, 1)) / ca.repmat(S, 1, nf) / ob.max_radius
        q = 1
        while q < ob.power:
            M = ca.mtimes(M, M)
            q *= 2
        bound = ca.log(ca.sumsqr(M) + 1e-300) / (2 * q)
        return ca.Function("radius_bound", [F], [bound, B])

    def guess(self, durations: list[float], params: dict[str, float] | None = None) -> np.ndarray:
        """Initial guess by forward RK4 roll-out of the plan with the start gains (or
        ``params``, long name -> value, for every decision variable); ``durations`` [s] per
        phase (the cascade NLP's are the run's: it takes those)."""
        names = self.names
        p0 = np.array([self.decision[n][2] if params is None else params[n] for n in names])
        parts = [(p0 - self.p_lo) / self.p_span]
        if self.exogenous:
            return np.concatenate(parts + self._cascade_rollout(p0))
        x = np.concatenate([self.x0, [0.0]])
        for k, ph in enumerate(self.phases):
            N = self.options.intervals[ph.mode]
            T = ph.fixed_duration if ph.fixed_duration is not None else durations[k]
            Pk = self._params_at(ph, p0)
            cols = [x]
            for _ in range(N):
                x = np.asarray(self.step[ph.mode](x, Pk, T / N)[0]).ravel()
                cols.append(x)
            parts += [np.array([T]), np.array(cols).T.ravel(order="F")]
            if ph.end_guard is not None:
                Pn = self._params_at(self.phases[k + 1], p0) if k + 1 < len(self.phases) else Pk
                xr = np.asarray(self.reset_fn[ph.end_guard](x[:-1], Pn)).ravel()
                x = np.concatenate([xr, [x[-1]]])
        return np.concatenate(parts)

    def _cascade_rollout(self, p0: np.ndarray) -> list[np.ndarray]:
        """The driven states' nodes (vec of nd x N+1 per phase) by RK4 with the gains p0:
        the guess of the cascade NLP (its durations are the run's)."""
        drv, exo = self.drv_idx, self.exo_idx
        nd, n_ocp = len(drv), self.nx - 1
        x = np.concatenate([self.x0[drv[:-1]], [0.0]])
        parts = []
        for k, ph in enumerate(self.phases):
            plan = self._exo_plan[k]
            N = self.options.intervals[ph.mode]
            per = plan["S"].shape[1] // N
            cols = [x]
            for j in range(N):
                S = plan["S"][:, j * per : (j + 1) * per]
                x = np.asarray(self.step_red[ph.mode](x, S, p0, plan["T"] / N)[0]).ravel()
                cols.append(x)
            parts.append(np.array(cols).T.ravel(order="F"))
            if ph.end_guard is not None:
                Pn = self._params_at(self.phases[k + 1] if k + 1 < len(self.phases) else ph, p0)
                xe = np.zeros(n_ocp)
                xe[drv[:-1]], xe[exo] = x[: nd - 1], plan["nodes"][:, -1]
                xr = np.asarray(self.reset_fn[ph.end_guard](xe, Pn)).ravel()
                x = np.concatenate([xr[drv[:-1]], [x[-1]]])
        return parts

    def solve(self, w0: np.ndarray, ipopt: dict | None = None, callback=None,
              limit_factors: dict[str, float] | None = None,
              warm: OcpSolution | None = None) -> OcpSolution:  # fmt: skip
        """Solve with IPOPT (IPOPT_DEFAULTS, then ``ipopt``; MUMPS); never raises on a
        failed solve.

        ``limit_factors``: name -> f, hold |limit| <= f * bound at the nodes and inner
        steps instead of (1 - limit_margin) * bound.  ``warm``: an earlier solution
        of this NLP to start from (its primal and dual values, IPOPT's warm start).
        The solver is built once per set of options and kept.
        """
        history: dict[str, list[float]] = {"objective": [], "infeasibility": []}
        opts = {"ipopt.print_level": 5, "print_time": False}
        opts.update({f"ipopt.{k}": v for k, v in IPOPT_DEFAULTS.items()})
        opts.update(ipopt or {})
        if warm is not None:
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-6,
                         "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
                         "ipopt.warm_start_slack_bound_push": 1e-9})  # fmt: skip
        key = repr(sorted(opts.items()))
        if key not in self._solvers:  # the callback is kept alive with its solver
            cb = _Recorder(history, callback, self)
            if self._nlp is None:  # one oracle: a second solver reuses its derivatives' analysis
                self._nlp = ca.Function("nlp", [self.w, MX(0, 1)], [self.J, self.g],
                                        ["x", "p"], ["f", "g"])  # fmt: skip
            extra = {"iteration_callback": cb}
            if self.exogenous:
                extra["jac_g"] = self.constraint_jacobian()
                if opts["ipopt.hessian_approximation"] == "exact":
                    extra["hess_lag"] = self.lagrangian_hessian()
            self._solvers[key] = (ca.nlpsol("tune", "ipopt", self._nlp, opts | extra), cb)
        solver, cb = self._solvers[key]
        lbg, ubg = self.limit_bounds(limit_factors)
        cb.history, cb.user, cb.lbg, cb.ubg = history, callback, lbg, ubg
        t0 = time.perf_counter()
        args = {"x0": w0, "lbx": self.lbw, "ubx": self.ubw, "lbg": lbg, "ubg": ubg}
        if warm is not None:
            args.update({"x0": warm.w, "lam_x0": warm.lam_x, "lam_g0": warm.lam_g})
        # Ctrl-C stops IPOPT at its next iteration (the callback asks it to), then raises
        # KeyboardInterrupt here: a KeyboardInterrupt inside CasADi's callback would
        # only end the solve as a failure (NonIpopt_Exception_Thrown)
        cb.sigint = SigintFlag()
        try:
            res = solver(**args)
        finally:
            cb.sigint.restore()
        if cb.sigint.raised:
            raise KeyboardInterrupt
        wall = time.perf_counter() - t0
        st = solver.stats()
        wopt = np.asarray(res["x"]).ravel()
        parts = self._unpack(wopt)
        # IPOPT may relax bounds by ~1e-8: report values inside them
        pd = self.p_lo + self.p_span * np.clip(
            (np.asarray(parts[0]).ravel() - self.p_lo) / self.p_span, 0, 1
        )
        # d J / d p = -lam_u / (upper - lower) for the scaled parameters u
        lam = np.asarray(res["lam_x"]).ravel()[: len(self.names)] / self.p_span
        gval = np.asarray(res["g"]).ravel()
        viol = np.maximum(lbg - gval, 0) + np.maximum(gval - ubg, 0)
        bviol = np.maximum(self.lbw - wopt, 0) + np.maximum(wopt - self.ubw, 0)
        limits = {k: float(fn(wopt)) / self.path_bounds[k] for k, fn in self._limits.items()}
        orbit = {}
        if self.orbit is not None:
            bound, B = self._orbit_eval(wopt)
            orbit = {
                "radius_bound": float(self.orbit.max_radius * np.exp(float(bound))),
                "radius_rk4": float(np.max(np.abs(np.linalg.eigvals(np.asarray(B))))),
                "monodromy": np.asarray(B).tolist(),
            }
        return OcpSolution(
            status=st.get("return_status", "unknown"),
            success=bool(st.get("success", False)),
            iterations=int(st.get("iter_count", -1)),
            objective=float(res["f"]),
            infeasibility=float(max(viol.max(initial=0), bviol.max(initial=0))),
            wall_time_s=wall,
            params={n: float(pd[j]) for j, n in enumerate(self.names)},
            multipliers={n: float(lam[j]) for j, n in enumerate(self.names)},
            durations=np.asarray(parts[1]).ravel(),
            nodes=[np.asarray(p).T for p in parts[2:]],
            history=history,
            limits=limits,
            n_variables=int(self.w.numel()),
            n_constraints=int(self.g.numel()),
            jac_nnz=int(solver.get_function("nlp_jac_g").sparsity_out(1).nnz())
            if _has(solver, "nlp_jac_g")
            else -1,
            hess_nnz=-1,
            orbit=orbit,
            limit_factors={
                k: (limit_factors or {}).get(k, 1 - self.options.limit_margin)
                for k in self.path_bounds
            },  # fmt: skip
            exogenous=self.exogenous,
            derivatives=self.derivatives(),
            w=wopt,
            lam_x=np.asarray(res["lam_x"]).ravel(),
            lam_g=np.asarray(res["lam_g"]).ravel(),
        )

    def limit_bounds(
        self, factors: dict[str, float] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg with the path limits held at factor * bound (others unchanged)."""
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        for name, f in (factors or {}).items():
            if name not in self._limit_rows:
                raise KeyError(
                    f"no path limit {name!r}; the limits are {', '.join(self._limit_rows)}"
                )
            if not 0 < f <= 1.01:
                raise ValueError(f"limit factor {name} = {f:g} must be in (0, 1.01]")
            rows = np.asarray(self._limit_rows[name], int)
            lbg[rows], ubg[rows] = -f * self.path_bounds[name], f * self.path_bounds[name]
        return lbg, ubg


def _scatter(nrow: int, ncol: int, rows: np.ndarray, cols: np.ndarray, values: MX) -> MX:
    """The nrow x ncol sparse MX whose entry (rows[i], cols[i]) is values[i], entries at the
    same place summed."""
    key, slot = np.unique(cols * nrow + rows, return_inverse=True)  # column-major order
    sp = ca.Sparsity.triplet(nrow, ncol, (key % nrow).tolist(), (key // nrow).tolist())
    A = ca.DM(ca.Sparsity.triplet(len(key), len(rows), slot.tolist(), list(range(len(rows)))), 1.0)
    return MX(sp, ca.mtimes(A, values))


def _has(solver, name: str) -> bool:
    try:
        solver.get_function(name)
        return True
    except RuntimeError:
        return False


class _Recorder(ca.Callback):
    """IPOPT iteration callback: records objective and infeasibility."""

    def __init__(self, history, user, ocp):
        ca.Callback.__init__(self)
        self.history, self.user, self.ocp = history, user, ocp
        self.lbg, self.ubg = ocp.lbg, ocp.ubg  # the bounds of the solve under way
        self.sigint: SigintFlag | None = None  # Ctrl-C during the solve under way
        self.nx, self.ng = ocp.w.numel(), ocp.g.numel()
        self.construct("recorder", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        d = {ca.nlpsol_out(i): arg[i] for i in range(self.get_n_in())}
        f = float(d["f"])
        gv = np.asarray(d["g"]).ravel()
        inf = float(
            max(
                (np.maximum(self.lbg - gv, 0) + np.maximum(gv - self.ubg, 0)).max(initial=0),
                0,
            )
        )
        self.history["objective"].append(f)
        self.history["infeasibility"].append(inf)
        if self.user is not None:
            u = np.asarray(d["x"]).ravel()[: len(self.ocp.names)]
            pd = self.ocp.p_lo + self.ocp.p_span * u
            self.user(len(self.history["objective"]) - 1, f, inf, dict(zip(self.ocp.names, pd)))
        return [1 if self.sigint is not None and self.sigint.raised else 0]  # 1: IPOPT stops
