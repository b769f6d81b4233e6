"""Event-stepping hybrid simulator on a CasADi integrator (``erk``).

The closed loop is integrated window by window on a uniform output grid.  The
integrator's own zero-crossing events locate each guard (touchdown, liftoff,
apex, falls) on the dense output of the step in which it becomes negative; the
transition applies the reset and *freezes* the state (a ``run`` flag
multiplying the right-hand side), so that every event ends the integrator
call.  Python then records the event, lets the event handlers act (the gait
controller at apex) and restarts from the event.  Time is scaled per output
interval (a piecewise-constant control ``u``), so one integrator Function
serves any start time: the first interval runs from the event to the next grid
point, the others are one grid step each.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .closed_loop import HybridSystem
from .errors import SimulationError

SX = ca.SX

MAX_NUM_STEPS = 100000  # integrator steps per integrator call (one window)


class _SigintFlag:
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
        if self.raised:
            raise KeyboardInterrupt
        self.raised = True

    def restore(self) -> None:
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
    jit: bool = False  # compile the right-hand sides to C (needs a C compiler)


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

    @property
    def ok(self) -> bool:
        return self.stop_reason == "horizon"

    def column(self, name: str) -> np.ndarray:
        return self.X[:, self.system.state_names.index(name)]

    def outputs(self) -> dict[str, np.ndarray]:
        """Derived outputs (torques, forces, leg length/angle) per row."""
        names = list(self.system.outputs)
        out = np.zeros((len(self.t), len(names)))
        for k, mode in enumerate(self.system.modes):
            rows = np.nonzero(self.mode == k)[0]
            if rows.size == 0:
                continue
            f = self.system.output_function(mode).map(rows.size)
            out[rows] = np.asarray(f(self.X[rows].T, self.P[rows].T)).T.reshape(rows.size, -1)
        return {n: out[:, j] for j, n in enumerate(names)}

    def mode_names(self) -> list[str]:
        return [self.system.modes[int(m)] for m in self.mode]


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


class Simulator:
    """Builds, once per hybrid system and options, the integrator with events."""

    def __init__(self, system: HybridSystem, options: SimulationOptions = SimulationOptions()):
        if options.dt <= 0 or options.horizon <= 0:
            raise SimulationError("horizon and dt must be positive")
        self.system = system
        self.options = options
        self._build()

    def _build(self) -> None:
        """One integrator per mode: the mode is constant between events."""
        sys, opt = self.system, self.options
        X, P = sys.X, sys.P
        nX = X.numel()
        mode, run, ev, tev = SX.sym("mode"), SX.sym("run"), SX.sym("ev"), SX.sym("tev")
        Xpre = SX.sym("Xpre", nX)
        Z = ca.vertcat(X, mode, run, ev, tev, Xpre)
        delta, dt = SX.sym("delta"), SX.sym("dt")
        Pa = ca.vertcat(P, delta, dt)
        u = SX.sym("u")
        idx, t = SX.sym("index"), SX.sym("t")
        t_real = ca.if_else(t <= 1, t * delta, delta + (t - 1) * dt)
        z = SX.sym("z", 0)
        tout = [float(k) for k in range(1, opt.window + 1)]
        self.F: dict[int, ca.Function] = {}
        for k, m in enumerate(sys.modes):
            ode = u * run * ca.vertcat(sys.rhs[m], SX.zeros(4 + nX))
            dae = {"x": Z, "p": Pa, "u": u, "ode": ode}
            iopts = {
                "abstol": opt.abstol,
                "reltol": opt.reltol,
                "control_group_size": [1, opt.window - 1],
                "max_num_steps": MAX_NUM_STEPS,
            }
            if opt.max_step > 0:
                iopts["max_step_size"] = opt.max_step
            if opt.jit:
                iopts["common_options"] = {
                    "jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]},
                }  # fmt: skip
            ids = [i for i, g in enumerate(sys.guards) if g.mode == m]
            if ids:
                post = ca.vertcat(X, k, 0, -1, t_real, X)
                for j in range(len(ids) - 1, -1, -1):
                    g = sys.guards[ids[j]]
                    target = sys.modes.index(g.target) if g.target is not None else k
                    post_j = ca.vertcat(g.reset, target, 0, ids[j], t_real, X)
                    post = ca.if_else(idx == j, post_j, post)
                dae["zero"] = ca.vertcat(
                    *[ca.if_else(run > 0.5, sys.guards[i].expr, 1) for i in ids]
                )
                tr = ca.Function(
                    f"transition_{m}", [idx, t, Z, z, Pa, u], [post, z],
                    ca.event_in(), ca.event_out(),
                )  # fmt: skip
                iopts.update(
                    transition=tr, max_events=10 * len(ids) + 10,
                    event_tol=opt.event_tol, max_event_iter=100,
                )  # fmt: skip
            self.F[k] = ca.integrator(f"hybrid_{m}", "erk", dae, 0.0, tout, iopts)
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
        StopRun.  The result's stop_reason is 'horizon', 'fall (<guard>) at
        t = ...', 'chattering: ...', 'integrator failure at t = ...: <why>',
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
        if on_start is not None:
            upd = on_start(x, builder)
            if upd:
                builder.params.update(upd)
        pvec = sys.param_vector(builder.params)
        dt, horizon = opt.dt, opt.horizon
        n_grid = int(round(horizon / dt))
        rows_t, rows_x, rows_m, rows_p, rows_e = [0.0], [x.copy()], [mode], [pvec], [False]
        t, k_next = 0.0, 1  # k_next: index of the next grid point
        stop = "horizon"
        N = self.n_window
        nX = self.nX
        wall0 = time.perf_counter()
        sigint = _SigintFlag()
        try:
            while k_next <= n_grid:
                if sigint.raised:
                    raise KeyboardInterrupt
                delta = k_next * dt - t
                z0 = np.concatenate([x, [mode, 1.0, -1.0, 0.0], x])
                pa = np.concatenate([pvec, [delta, dt]])
                try:
                    res = self.F[mode](x0=z0, p=pa, u=np.array([[delta, dt]]))
                except RuntimeError as err:
                    if sigint.raised or "KeyboardInterrupt" in str(err):  # Ctrl-C inside CasADi
                        raise KeyboardInterrupt from None
                    stop = f"integrator failure at t = {t:.6g} s: {self._failure_reason(mode, err)}"
                    break
                Zf = np.asarray(res["xf"])
                if not np.all(np.isfinite(Zf[:nX])):
                    bad = np.nonzero(~np.all(np.isfinite(Zf[:nX]), axis=0))[0][0]
                    Zf = Zf[:, :bad]
                    if Zf.shape[1] == 0:
                        stop = f"integrator failure at t = {t:.6g} s: non-finite state"
                        break
                run = Zf[nX + 1]
                frozen = np.nonzero(run < 0.5)[0]
                n_ok = frozen[0] if frozen.size else Zf.shape[1]
                times = (k_next + np.arange(Zf.shape[1])) * dt
                n_ok = min(n_ok, n_grid - k_next + 1)
                for j in range(n_ok):
                    rows_t.append(times[j])
                    rows_x.append(Zf[:nX, j].copy())
                    rows_m.append(mode)
                    rows_p.append(pvec)
                    rows_e.append(False)
                if not frozen.size or frozen[0] >= n_grid - k_next + 1:
                    if Zf.shape[1] < N and not frozen.size:
                        stop = f"integrator failure at t = {times[Zf.shape[1] - 1]:.6g} s: non-finite state"
                        break
                    k_next += n_ok
                    t = times[n_ok - 1]
                    x = Zf[:nX, n_ok - 1].copy()
                    continue
                zc = Zf[:, frozen[0]]
                gi = int(round(zc[nX + 2]))
                t_ev = t + float(zc[nX + 3])
                guard = sys.guards[gi]
                x_post = zc[:nX].copy()
                x_pre = zc[nX + 4 :].copy()
                new_mode = int(round(zc[nX]))
                evt = Event(
                    t=t_ev, name=guard.name, stride=builder.stride, x_pre=x_pre, x_post=x_post,
                    mode_before=sys.modes[mode], mode_after=sys.modes[new_mode],
                )  # fmt: skip
                builder.events.append(evt)
                k_next += n_ok
                t, x, mode = t_ev, x_post, new_mode
                if guard.target is None:
                    stop = f"fall ({guard.name.removeprefix('fall_')}) at t = {t_ev:.6g} s"
                    self._append_event(rows_t, rows_x, rows_m, rows_p, rows_e, evt, mode, pvec)
                    break
                h = handlers.get(guard.name)
                if h is not None:
                    try:
                        upd = h(evt, builder)
                    except StopRun as s:
                        stop = str(s)
                        self._append_event(rows_t, rows_x, rows_m, rows_p, rows_e, evt, mode, pvec)
                        break
                    if upd:
                        builder.params.update(upd)
                        pvec = sys.param_vector(builder.params)
                if guard.name == "apex":
                    builder.stride += 1
                self._append_event(rows_t, rows_x, rows_m, rows_p, rows_e, evt, mode, pvec)
                recent = [e for e in builder.events if e.t > t_ev - opt.chatter_window]
                if len(recent) >= opt.chatter_events:
                    stop = (
                        f"chattering: {len(recent)} events within {opt.chatter_window:g} s "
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
        order = np.argsort(np.asarray(rows_t), kind="stable")
        return SimulationResult(
            system=sys,
            t=np.asarray(rows_t)[order],
            X=np.asarray(rows_x)[order],
            mode=np.asarray(rows_m)[order],
            P=np.asarray(rows_p)[order],
            is_event=np.asarray(rows_e)[order],
            events=builder.events,
            stop_reason=stop,
            wall_time_s=wall,
            extra={"params": builder.params},
        )

    def _failure_reason(self, mode: int, err: RuntimeError) -> str:
        """Why an integrator call failed: CasADi's message says only 'Evaluation failed'."""
        try:
            steps = int(self.F[mode].stats().get("n_steps", 0))
        except Exception:  # the statistics are a courtesy
            steps = 0
        if steps >= MAX_NUM_STEPS:
            return (
                f"{MAX_NUM_STEPS} steps within one integrator call of {self.n_window} output "
                "intervals (the closed loop is too stiff for the explicit erk, or the tolerances "
                "are too tight)"
            )
        return str(err).splitlines()[-1]

    @staticmethod
    def _append_event(rows_t, rows_x, rows_m, rows_p, rows_e, evt, mode, pvec) -> None:
        # one row per event, right-continuous: the state after the reset
        rows_t.append(evt.t)
        rows_x.append(evt.x_post)
        rows_m.append(mode)
        rows_p.append(pvec)
        rows_e.append(True)


def grid_steps(horizon: float, dt: float) -> int:
    """Number of output intervals; the horizon must be a multiple of dt."""
    n = horizon / dt
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise SimulationError(f"horizon {horizon} s is not a multiple of dt = {dt} s")
    return int(math.floor(n + 0.5))
