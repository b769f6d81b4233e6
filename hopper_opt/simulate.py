"""Event-stepping hybrid simulator on CasADi integrators (``erk``, ``rosenbrock``).

The closed loop is integrated window by window on a uniform output grid, one
integrator per mode: the explicit 5(4) pair ``erk``, or the linearly implicit
``rosenbrock`` in the modes listed in ``SimulationOptions.stiff_modes``.  The
integrator's own zero-crossing events locate each guard (touchdown, liftoff,
apex, falls) on the dense output of the step in which it becomes negative; the
transition *freezes* the state (the event index, -1 while running, switches
the right-hand side off), so that every event ends the integrator call with
the state before the event.  Python then applies the guard's reset, records
the event, lets the event handlers act (the gait controller at apex) and
restarts from the event.  Time is scaled per
output interval (a piecewise-constant control ``u``), so one integrator
Function serves any start time: the first interval runs from the event to the
next grid point, the others are one grid step each.  Each mode's integrator,
events and transition included, is compiled to C (``SimulationOptions.compile``,
:mod:`hopper_opt.codegen`): the same run, bit for bit, without CasADi's
interpreter and per-step bookkeeping.

What a call costs is mostly the integrator's own work per step on its state, so
that state holds only what can change: the entries of X whose right-hand side
is not structurally zero in the mode (the others, e.g. the pinned toe in
stance, are parameters of the call and stay exactly constant), then the event
index and time.  Each call writes into
preallocated arrays (``Function.buffer``).
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .closed_loop import HybridSystem
from .codegen import compiled_or_interpreted
from .errors import SimulationError, record_stop_signal

SX = ca.SX

MAX_NUM_STEPS = 100000  # integrator steps per output interval


class SigintFlag:
    """While a run lasts, Ctrl-C sets a flag that the loop checks between integrator calls.

    A KeyboardInterrupt raised inside CasADi's Python wrapper is sometimes lost, or
    turned into a wrong-argument RuntimeError (measured: about 1 SIGINT in 4 was
    ignored or reported as an integrator failure); the flag is never lost.  A second
    Ctrl-C raises KeyboardInterrupt as usual.  Outside the main thread: no change.
    """

    def __init__(self) -> None:
        self.raised = False
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGINT, self._handler)

    def _handler(self, signum, frame) -> None:
        record_stop_signal("SIGINT")  # for the command line, should this run not report it
        if self.raised:
            raise KeyboardInterrupt
        self.raised = True

    def restore(self) -> None:
        """Put back the SIGINT handler that was there before the run."""
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
            self.previous = None


@dataclass(frozen=True)
class SimulationOptions:
    """Numerical options of a run (all times in s)."""

    horizon: float = 5.0
    dt: float = 1e-3
    window: int = 100  # output intervals per integrator call
    reltol: float = 1e-10
    abstol: float = 1e-10
    event_tol: float = 1e-13
    chatter_events: int = 20  # this many events ...
    chatter_window: float = 0.02  # ... within this time is "chattering"
    max_step: float = 0.0  # 0: unbounded
    # the mode integrators compiled to C (codegen; needs a C compiler, else interpreted with
    # a warning): the same numbers, 2-10x sooner
    compile: bool = True
    # modes integrated by CasADi's linearly implicit "rosenbrock" instead of the explicit "erk":
    # for closed loops whose steps the explicit pair can only take at its stability limit
    stiff_modes: tuple[str, ...] = ()
    # a rate or bounded coordinate (HybridSystem.mechanical, SI units) larger in magnitude ends
    # the run as "diverged": no robot of the model reaches 1e6 rad/s or m/s, and an unstable
    # loop that does is not a result
    state_limit: float = 1e6


@dataclass
class Event:
    """One event: time [s], guard name, stride index, state before/after the reset."""

    t: float
    name: str
    stride: int
    x_pre: np.ndarray
    x_post: np.ndarray
    mode_before: str
    mode_after: str


@dataclass
class SimulationResult:
    """A run: grid and event rows (time-ordered), events, stop reason, timing."""

    system: HybridSystem
    t: np.ndarray
    X: np.ndarray  # rows = samples, columns = system.state_names
    mode: np.ndarray  # mode index per row
    P: np.ndarray  # parameter vector per row
    is_event: np.ndarray
    events: list[Event]
    stop_reason: str
    wall_time_s: float
    extra: dict = field(default_factory=dict)
    # the outputs evaluated by compiled C (SimulationOptions.compile: the same numbers, bit for
    # bit, 7-13x sooner), else interpreted by CasADi
    compile_outputs: bool = False
    _outputs: dict | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        """Whether the run reached its horizon (no fall, chattering, divergence or failure)."""
        return self.stop_reason == "horizon"

    def column(self, name: str) -> np.ndarray:
        """State ``name`` at every row (SI units)."""
        return self.X[:, self.system.state_names.index(name)]

    def outputs(self) -> dict[str, np.ndarray]:
        """Derived outputs (torques, forces, leg length/angle) per row.

        Evaluated once per result (metrics, the criterion, tables and figures all ask);
        the arrays are read-only views of that evaluation."""
        if self._outputs is None:
            out = self.evaluate_outputs()
            out.flags.writeable = False
            self._outputs = {n: out[:, j] for j, n in enumerate(self.system.outputs)}
        return dict(self._outputs)

    def output(self, name: str, rows: np.ndarray | None = None) -> np.ndarray:
        """One derived output at ``rows`` (indices or a boolean mask; default: every row),
        evaluated alone (the fine grids of a limit check hold ~1e5 rows), unless
        :meth:`outputs` already were."""
        if name not in self.system.outputs:
            raise KeyError(f"no output {name!r}; the outputs are {', '.join(self.system.outputs)}")
        idx = np.arange(len(self.t)) if rows is None else np.arange(len(self.t))[rows]
        if self._outputs is not None:
            return self._outputs[name][idx]
        out = np.zeros(len(idx))
        for k, mode in enumerate(self.system.modes):
            at = np.flatnonzero(self.mode[idx] == k)
            if at.size:
                fm = _output_function(self.system, mode, name, self.compile_outputs)
                out[at] = _eval_rows(fm, self.X[idx[at]], self.P[idx[at]])[:, 0]
        return out

    def evaluate_outputs(self) -> np.ndarray:
        """The outputs of every row (columns in the order of system.outputs), evaluated anew."""
        out = np.zeros((len(self.t), len(self.system.outputs)))
        for k, mode in enumerate(self.system.modes):
            rows = np.nonzero(self.mode == k)[0]
            if rows.size == 0:
                continue
            fm = _output_function(self.system, mode, compile=self.compile_outputs)
            out[rows] = _eval_rows(fm, self.X[rows], self.P[rows])
        return out

    def mode_names(self) -> list[str]:
        """The mode of every row by name."""
        return [self.system.modes[int(m)] for m in self.mode]


OUTPUT_CHUNK = 1024  # rows per evaluation of the mapped output function
# mapped output functions by id(system.outputs); the dict itself is kept (and compared) so
# that an id cannot be reused by another system's outputs while its entry exists
_OUTPUT_FUNCTIONS: dict[tuple[int, str, str | None, bool], tuple[dict, ca.Function]] = {}


def _output_function(system: HybridSystem, mode: str, name: str | None = None,
                     compile: bool = False) -> ca.Function:  # fmt: skip
    """The outputs of ``mode`` (or the one named), mapped over OUTPUT_CHUNK rows; with
    ``compile``, compiled to C (codegen; interpreted, with a warning, where it cannot be)."""
    key = (id(system.outputs), mode, name, compile)
    hit = _OUTPUT_FUNCTIONS.get(key)
    if hit is None or hit[0] is not system.outputs:
        fm = system.output_function(mode, name).map(OUTPUT_CHUNK)
        if compile:
            fm = compiled_or_interpreted([fm], "simulation.compile", "the outputs")[0]
        hit = (system.outputs, fm)
        _OUTPUT_FUNCTIONS[key] = hit
    return hit[1]


def _eval_rows(fm: ca.Function, X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The mapped output function fm for every row of X and P, chunk by chunk, in place
    (C-order rows of a chunk are the column-major (entries, chunk) block fm reads)."""
    n = X.shape[0]
    X, P = np.ascontiguousarray(X), np.ascontiguousarray(P)
    out = np.zeros((n, fm.size1_out(0)))
    buf, run = fm.buffer()
    full = n - n % OUTPUT_CHUNK
    for a in range(0, full, OUTPUT_CHUNK):
        buf.set_arg(0, memoryview(X[a : a + OUTPUT_CHUNK]))
        buf.set_arg(1, memoryview(P[a : a + OUTPUT_CHUNK]))
        buf.set_res(0, memoryview(out[a : a + OUTPUT_CHUNK]))
        run()
    if (
        full < n
    ):  # the last rows, padded with the last row (a zero row would put the toe on the body)
        k = n - full
        Xp = np.repeat(X[-1:], OUTPUT_CHUNK, axis=0)
        Pp = np.repeat(P[-1:], OUTPUT_CHUNK, axis=0)
        Xp[:k], Pp[:k] = X[full:], P[full:]
        op = np.zeros((OUTPUT_CHUNK, out.shape[1]))
        buf.set_arg(0, memoryview(Xp))
        buf.set_arg(1, memoryview(Pp))
        buf.set_res(0, memoryview(op))
        run()
        out[full:] = op[:k]
    return out


# (event handler) -> may return parameter overrides, or raise StopRun
Handler = Callable[["Event", "SimulationResultBuilder"], dict[str, float] | None]


class StopRun(Exception):
    """Raised by an event handler to end the run with a reason."""


@dataclass
class SimulationResultBuilder:
    """The part of a run known so far; handed to event handlers."""

    system: HybridSystem
    params: dict[str, float]
    events: list[Event] = field(default_factory=list)
    stride: int = 0


class _ModeIntegrator:
    """The integrator of one mode, evaluated in place on preallocated arrays.

    ``call`` returns the output window, one row per output time: the integrated
    entries ``dyn`` of the state, then (with guards) the event index and the
    event time within the call; the array is reused by the next call.  The
    ``held`` entries are parameters of the call.  ``reset`` applies a guard's
    reset map to the state before its event.
    """

    def __init__(self, F: ca.Function, X: SX, P: SX, guards: list, dyn: list[int],
                 held: list[int], window: int, native: ca.Function | None = None):  # fmt: skip
        self.F = F
        self.native = native or F  # the interpreted integrator F was compiled from
        nX = self.nX = X.numel()
        self.guards = guards
        self.dyn = np.asarray(dyn, dtype=int)
        self.held = np.asarray(held, dtype=int)
        self.nd = len(dyn)
        self.limited = np.arange(len(dyn))  # the integrated entries bounded by state_limit
        nZ = F.size1_in(F.index_in("x0"))
        self.z0 = np.zeros(nZ)
        self.p = np.zeros(F.size1_in(F.index_in("p")))
        self.u = np.zeros(2)
        self.out = np.zeros((window, nZ))  # C order: the (nZ, window) column-major result
        self.buf, self._eval = F.buffer()
        self.buf.set_arg(F.index_in("x0"), memoryview(self.z0))
        self.buf.set_arg(F.index_in("p"), memoryview(self.p))
        self.buf.set_arg(F.index_in("u"), memoryview(self.u))
        self.buf.set_res(F.index_out("xf"), memoryview(self.out))
        self._resets = []
        for g in guards:
            fn = ca.Function(f"reset_{g.name}", [X, P], [g.reset])
            xa, pa, out = np.zeros(nX), np.zeros(P.numel()), np.zeros(nX)
            buf, run = fn.buffer()
            buf.set_arg(0, memoryview(xa))
            buf.set_arg(1, memoryview(pa))
            buf.set_res(0, memoryview(out))
            self._resets.append((buf, run, xa, pa, out))

    def call(self, x: np.ndarray, pvec: np.ndarray, delta: float, dt: float) -> np.ndarray:
        nd, nP, nh = self.nd, pvec.size, self.held.size
        self.z0[:nd] = x[self.dyn]
        if self.guards:
            self.z0[nd] = -1.0  # running
            self.z0[nd + 1] = 0.0
        self.p[:nP] = pvec
        self.p[nP : nP + nh] = x[self.held]
        self.p[-2] = self.u[0] = delta
        self.p[-1] = self.u[1] = dt
        if self.native is self.F:  # interpreted: its warnings are caught by the re-run
            with contextlib.redirect_stderr(io.StringIO()):
                self._eval()
        else:
            self._eval()
        if self.buf.ret() != 0:  # the interpreted call fails the same way, with CasADi's message
            self._explain_failure()
        return self.out

    def _explain_failure(self) -> None:
        """Raise the failure of the last call with CasADi's reason: the interpreted twin is
        run on the same arguments, its warnings (one per rejected step, possibly hundreds)
        caught; a non-finite right-hand side is an unstable loop, named as such."""
        said = io.StringIO()
        try:
            with contextlib.redirect_stderr(said):
                self.native(x0=self.z0, p=self.p, u=self.u.reshape(1, 2))
        except RuntimeError:
            if re.search(r"(Inf|NaN) detected", said.getvalue()):
                raise RuntimeError(DIVERGED_RHS) from None
            raise
        raise RuntimeError("integrator evaluation failed")

    def reset(self, j: int, x: np.ndarray, pvec: np.ndarray) -> np.ndarray:
        """The state right after guard j's event, from the state x before it."""
        buf, run, xa, pa, out = self._resets[j]
        xa[:] = x
        pa[:] = pvec
        run()
        return out.copy()

    def state(self, row: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The full state of an output row; the held entries from x."""
        out = x.copy()
        out[self.dyn] = row[: self.nd]
        return out

    def stats(self) -> dict:
        """CasADi's statistics of the last call (of the interpreted integrator's last
        ordinary call when compiled: a compiled function keeps none)."""
        if self.native is not self.F:
            return self.native.stats()
        return self.buf.stats()


DIVERGED_RHS = "diverged: the right-hand side became non-finite within the output window"
EVENT_ROWS = 256  # output rows kept free for events before the row arrays grow


class _Rows:
    """Output rows (time, state, mode, parameter-vector index, event flag), grown as needed."""

    def __init__(self, capacity: int, nX: int, times: np.ndarray):
        self.times = times  # the output grid: times[k] is grid row k's time
        self.n = 0
        self.t = np.empty(capacity)
        self.X = np.empty((capacity, nX))
        self.mode = np.empty(capacity, dtype=int)
        self.p = np.empty(capacity, dtype=int)
        self.event = np.zeros(capacity, dtype=bool)

    def _reserve(self, k: int) -> None:
        if self.n + k <= self.t.size:
            return
        cap = max(2 * self.t.size, self.n + k)
        for name in ("t", "X", "mode", "p", "event"):
            old = getattr(self, name)
            new = np.zeros((cap,) + old.shape[1:], dtype=old.dtype)
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def add(self, t: float, x: np.ndarray, mode: int, p: int, event: bool) -> None:
        self._reserve(1)
        n = self.n
        self.t[n], self.X[n], self.mode[n], self.p[n], self.event[n] = t, x, mode, p, event
        self.n += 1

    def add_grid(self, k0: int, Z: np.ndarray, mi: _ModeIntegrator, x: np.ndarray, mode: int,
                 p: int) -> None:  # fmt: skip
        """Output rows k0, k0 + 1, ... (times from the grid) from the window rows Z."""
        k = Z.shape[0]
        self._reserve(k)
        n = self.n
        self.t[n : n + k] = self.times[k0 : k0 + k]
        if mi.held.size:
            self.X[n : n + k][:, mi.dyn] = Z[:, : mi.nd]
            self.X[n : n + k][:, mi.held] = x[mi.held]
        else:
            self.X[n : n + k] = Z[:, : mi.nd]
        self.mode[n : n + k] = mode
        self.p[n : n + k] = p  # (event: False from the allocation)
        self.n += k

    def arrays(self):
        """The rows so far: views of the buffers, or copies where the rows fill less than 90 %
        of them (a run that stopped early, or one whose events grew the buffers), so that a
        result does not keep a buffer sized for the whole horizon alive."""
        n = self.n
        out = (self.t[:n], self.X[:n], self.mode[:n], self.p[:n], self.event[:n])
        if n < 0.9 * self.t.size:
            out = tuple(a.copy() for a in out)
        return out


class Simulator:
    """Builds, once per hybrid system and options, the integrator with events."""

    def __init__(self, system: HybridSystem, options: SimulationOptions = SimulationOptions()):
        if options.dt <= 0 or options.horizon <= 0:
            raise SimulationError("horizon and dt must be positive")
        unknown = [m for m in options.stiff_modes if m not in system.modes]
        if unknown:
            raise SimulationError(
                f"stiff mode {unknown[0]!r} is not one of {', '.join(system.modes)}"
            )
        self.system = system
        self.options = options
        self._build()

    def _build(self) -> None:
        """One integrator per mode: the mode is constant between events.

        The integrated state of a mode is the part of X that can change in it:
        an entry whose right-hand side is structurally 0 in the mode (the pinned
        toe in stance, the virtual toe and the impact loss in both modes) is
        held, passed as a parameter, so it stays exactly constant until a reset
        changes it.  In a mode with guards the state goes on with the
        event index (-1 while running; the guard's index, which freezes the
        state, once it fires) and the event time within the call.
        """
        sys, opt = self.system, self.options
        X, P = sys.X, sys.P
        nX = X.numel()
        delta, dt = SX.sym("delta"), SX.sym("dt")
        u = SX.sym("u")
        idx, t = SX.sym("index"), SX.sym("t")
        t_real = ca.if_else(t <= 1, t * delta, delta + (t - 1) * dt)
        z = SX.sym("z", 0)
        tout = [float(k) for k in range(1, opt.window + 1)]
        self._modes: dict[int, _ModeIntegrator] = {}
        self.F: dict[int, ca.Function] = {}
        built = []  # (mode index, integrator, its guards, integrated and held entries)
        for k, m in enumerate(sys.modes):
            iopts = {
                "abstol": opt.abstol,
                "reltol": opt.reltol,
                "control_group_size": [1, opt.window - 1],
                "max_num_steps": MAX_NUM_STEPS,
            }
            if opt.max_step > 0:
                iopts["max_step_size"] = opt.max_step
            rhs = sys.rhs[m]
            ids = [i for i, g in enumerate(sys.guards) if g.mode == m]
            held = [i for i in range(nX) if rhs[i].is_zero()]
            dyn = [i for i in range(nX) if i not in held]
            Xd = ca.vertcat(*[X[i] for i in dyn])
            Pa = ca.vertcat(P, *[X[i] for i in held], delta, dt)
            f = ca.vertcat(*[rhs[i] for i in dyn])
            if ids:
                ev, tev = SX.sym("ev"), SX.sym("tev")
                Z = ca.vertcat(Xd, ev, tev)
                running = ev < -0.5
                ode = u * running * ca.vertcat(f, SX.zeros(2))
                # the transition only freezes the state: the reset is applied afterwards (in
                # run), so the frozen state is the state before the event
                post = ca.vertcat(Xd, idx, t_real)
                zero = ca.vertcat(*[ca.if_else(running, sys.guards[i].expr, 1) for i in ids])
                tr = ca.Function(
                    f"transition_{m}", [idx, t, Z, z, Pa, u], [post, z],
                    ca.event_in(), ca.event_out(),
                )  # fmt: skip
                iopts.update(
                    transition=tr, max_events=10 * len(ids) + 10,
                    event_tol=opt.event_tol, max_event_iter=100,
                )  # fmt: skip
                dae = {"x": Z, "p": Pa, "u": u, "ode": ode, "zero": zero}
            else:
                dae = {"x": Xd, "p": Pa, "u": u, "ode": u * f}
            plugin = "rosenbrock" if m in opt.stiff_modes else "erk"
            with _without_event_notice():
                native = ca.integrator(f"hybrid_{m}", plugin, dae, 0.0, tout, iopts)
            built.append((k, native, [sys.guards[i] for i in ids], dyn, held))
        natives = [b[1] for b in built]
        # every mode's library compiled at the same time (one compiler per core)
        Fs = (compiled_or_interpreted(natives, "simulation.compile", "the integrators")
              if opt.compile else natives)  # fmt: skip
        for (k, native, guards, dyn, held), F in zip(built, Fs):
            self.F[k] = F
            mi = self._modes[k] = _ModeIntegrator(F, X, P, guards, dyn, held, opt.window, native)
            if sys.mechanical:
                mech = {sys.state_names.index(n) for n in sys.mechanical}
                mi.limited = np.array([j for j, i in enumerate(dyn) if i in mech], dtype=int)
        self.n_window = opt.window
        self.nX = nX

    def run(
        self,
        x0: np.ndarray,
        mode0: str,
        params: dict[str, float],
        handlers: dict[str, Handler] | None = None,
        on_start: Callable[[np.ndarray, SimulationResultBuilder], dict | None] | None = None,
        progress: Callable[[float, int], None] | None = None,
    ) -> SimulationResult:
        """Simulate from x0 in mode0 over the horizon; never raises on a fall.

        ``handlers`` map a guard name to a function called after that event;
        it may return parameter overrides (new stride commands) or raise
        StopRun, as ``on_start`` may before the first step (the result then holds the
        initial row alone).  The result's stop_reason is 'horizon', 'fall (<guard>) at
        t = ...', 'chattering: ...', 'diverged ...' (an entry of system.mechanical beyond
        ``state_limit``, or a non-finite right-hand side), 'integrator failure at t = ...: <why>',
        'interrupted at t = ...' (Ctrl-C: the rows so far are returned) or
        the message of a StopRun.
        """
        sys, opt = self.system, self.options
        handlers = handlers or {}
        builder = SimulationResultBuilder(system=sys, params=dict(sys.values) | dict(params))
        x = np.asarray(x0, float).copy()
        if x.size != self.nX:
            raise SimulationError(f"initial state has {x.size} entries, expected {self.nX}")
        if mode0 not in sys.modes:
            raise SimulationError(f"mode {mode0!r} is not one of {sys.modes}")
        mode = sys.modes.index(mode0)
        stop = "horizon"
        if on_start is not None:
            try:
                upd = on_start(x, builder)
            except StopRun as s:  # the run ends before it starts: its initial row alone
                upd, stop = None, str(s)
            if upd:
                builder.params.update(upd)
        pvec = sys.param_vector(builder.params)
        dt, horizon = opt.dt, opt.horizon
        n_grid = int(round(horizon / dt))
        # grid rows, and one per event; the grid's times k dt, each as one product
        rows = _Rows(n_grid + 1 + EVENT_ROWS, self.nX, np.arange(n_grid + 1) * dt)
        pvecs = [pvec]
        rows.add(0.0, x, mode, 0, False)
        t, k_next = 0.0, 1  # k_next: index of the next grid point
        if stop != "horizon":
            k_next = n_grid + 1  # (no integrator call)
        N = self.n_window
        wall0 = time.perf_counter()
        sigint = SigintFlag()
        try:
            while k_next <= n_grid:
                if sigint.raised:
                    raise KeyboardInterrupt
                delta = k_next * dt - t
                mi = self._modes[mode]
                try:
                    Zf = mi.call(x, pvec, delta, dt)
                except RuntimeError as err:
                    if sigint.raised or "KeyboardInterrupt" in str(err):  # Ctrl-C inside CasADi
                        raise KeyboardInterrupt from None
                    if str(err) == DIVERGED_RHS:
                        t_end = min(t + delta + (N - 1) * dt, horizon)
                        stop = (
                            f"diverged between t = {t:.6g} s and {t_end:.6g} s: the "
                            "right-hand side became non-finite (an unstable loop)"
                        )
                    else:
                        why = self._failure_reason(mode, err)
                        stop = f"integrator failure at t = {t:.6g} s: {why}"
                    break
                nd = mi.nd
                n_rows = Zf.shape[0]
                if not np.isfinite(Zf[:, :nd]).all():
                    n_rows = int(np.argmin(np.isfinite(Zf[:, :nd]).all(axis=1)))
                    if n_rows == 0:
                        stop = f"integrator failure at t = {t:.6g} s: non-finite state"
                        break
                over = np.abs(Zf[:n_rows, mi.limited]) > opt.state_limit
                if over.any():  # (a fired guard freezes the state: no row after it is beyond)
                    j = int(np.argmax(over.any(axis=1)))
                    if j <= n_grid - k_next:  # within the horizon: the rows before it are kept
                        rows.add_grid(k_next, Zf[:j], mi, x, mode, len(pvecs) - 1)
                        stop = self._diverged(mi, Zf[j], k_next + j)
                        break
                # a fired guard freezes the state and keeps its index: the window's last
                # row says whether one fired, and the first row with an index which
                first = -1
                if mi.guards and Zf[n_rows - 1, nd] > -0.5:
                    first = int(np.argmax(Zf[:n_rows, nd] > -0.5))
                n_ok = first if first >= 0 else n_rows
                n_ok = min(n_ok, n_grid - k_next + 1)
                rows.add_grid(k_next, Zf[:n_ok], mi, x, mode, len(pvecs) - 1)
                if first < 0 or first >= n_grid - k_next + 1:
                    if n_rows < N and first < 0:
                        t_bad = (k_next + n_rows - 1) * dt
                        stop = f"integrator failure at t = {t_bad:.6g} s: non-finite state"
                        break
                    k_next += n_ok
                    t = (k_next - 1) * dt
                    x = mi.state(Zf[n_ok - 1], x)
                    continue
                zc = Zf[first]
                guard = mi.guards[int(round(zc[nd]))]
                t_ev = t + float(zc[nd + 1])
                x_pre = mi.state(zc, x)
                x_post = mi.reset(int(round(zc[nd])), x_pre, pvec)
                new_mode = sys.modes.index(guard.target) if guard.target is not None else mode
                evt = Event(
                    t=t_ev, name=guard.name, stride=builder.stride, x_pre=x_pre, x_post=x_post,
                    mode_before=sys.modes[mode], mode_after=sys.modes[new_mode],
                )  # fmt: skip
                builder.events.append(evt)
                k_next += n_ok
                t, x, mode = t_ev, x_post, new_mode
                if guard.target is None:
                    stop = f"fall ({guard.name.removeprefix('fall_')}) at t = {t_ev:.6g} s"
                    rows.add(evt.t, evt.x_post, mode, len(pvecs) - 1, True)
                    break
                h = handlers.get(guard.name)
                if h is not None:
                    try:
                        upd = h(evt, builder)
                    except StopRun as s:
                        stop = str(s)
                        rows.add(evt.t, evt.x_post, mode, len(pvecs) - 1, True)
                        break
                    if upd:
                        builder.params.update(upd)
                        pvec = sys.param_vector(builder.params)
                        pvecs.append(pvec)
                if guard.name == "apex":
                    builder.stride += 1
                # one row per event, right-continuous: the state after the reset
                rows.add(evt.t, evt.x_post, mode, len(pvecs) - 1, True)
                # (events are in time order: chatter_events of them within the window iff the
                # chatter_events-th last is)
                evs, n_ch = builder.events, opt.chatter_events
                if len(evs) >= n_ch and evs[-n_ch].t > t_ev - opt.chatter_window:
                    stop = (
                        f"chattering: {n_ch} events within {opt.chatter_window:g} s "
                        f"before t = {t_ev:.6g} s"
                    )
                    break
                if progress is not None:
                    progress(t, builder.stride)
        except KeyboardInterrupt:
            stop = f"interrupted at t = {t:.6g} s"
        finally:
            sigint.restore()
        if sigint.raised and stop == "horizon":  # Ctrl-C during the last integrator call
            stop = f"interrupted at t = {t:.6g} s"
        wall = time.perf_counter() - wall0
        tr, Xr, mr, pr, er = rows.arrays()
        if np.any(tr[1:] < tr[:-1]):  # (the rows are made in time order: no copy to sort them)
            order = np.argsort(tr, kind="stable")
            tr, Xr, mr, pr, er = tr[order], Xr[order], mr[order], pr[order], er[order]
        return SimulationResult(
            system=sys,
            t=tr,
            X=Xr,
            mode=mr,
            P=np.asarray(pvecs)[pr],
            is_event=er,
            events=builder.events,
            stop_reason=stop,
            wall_time_s=wall,
            extra={"params": builder.params},
            compile_outputs=opt.compile,
        )

    def _diverged(self, mi: _ModeIntegrator, row: np.ndarray, k: int) -> str:
        """The stop reason of a run whose output row k (window row ``row``) is beyond the
        state limit: the largest entry, its value and the time of the row."""
        names = [self.system.state_names[i] for i in mi.dyn[mi.limited]]
        vals = row[mi.limited]
        i = int(np.argmax(np.abs(vals)))
        return (
            f"diverged by t = {k * self.options.dt:.6g} s: |{names[i]}| = {abs(vals[i]):.7g}"
            f" > {self.options.state_limit:.7g} (SI units; simulation.state_limit)"
        )

    def _failure_reason(self, mode: int, err: RuntimeError) -> str:
        """Why an integrator call failed: CasADi's message says only 'Evaluation failed'."""
        try:
            steps = int(self._modes[mode].stats().get("n_steps", 0))
        except Exception:  # the statistics are a courtesy
            steps = 0
        if steps >= MAX_NUM_STEPS:
            plugin = "rosenbrock" if self.system.modes[mode] in self.options.stiff_modes else "erk"
            hint = "" if plugin == "rosenbrock" else " (SimulationOptions.stiff_modes: rosenbrock)"
            return (
                f"{MAX_NUM_STEPS} steps within one output interval of {plugin} in mode "
                f"{self.system.modes[mode]} (the closed loop is too stiff for the explicit "
                f"erk{hint}, or the tolerances are too tight)"
            )
        return str(err).splitlines()[-1]


EVENT_NOTICE = "Event support is experimental"


@contextlib.contextmanager
def _without_event_notice():
    """CasADi prints a notice that its zero-crossing events are experimental at every
    integrator with events it builds (on sys.stderr, once per mode and configuration); the
    simulator's events are tested against independent engines, so that line is dropped and
    anything else CasADi prints passes through."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf):
            yield
    finally:
        rest = [ln for ln in buf.getvalue().splitlines(keepends=True) if EVENT_NOTICE not in ln]
        if rest:
            sys.stderr.write("".join(rest))


def grid_steps(horizon: float, dt: float) -> int:
    """Number of output intervals; the horizon must be a multiple of dt."""
    n = horizon / dt
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise SimulationError(f"horizon {horizon} s is not a multiple of dt = {dt} s")
    return int(math.floor(n + 0.5))
