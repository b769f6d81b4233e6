"""Problem -> closed loop -> simulation -> metrics: one case end to end."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from .closed_loop import CRITERION_DEFAULTS, HybridSystem, monopod_system, pendulum_system
from .errors import SimulationError
from .problem import Problem
from .simulate import SimulationOptions, SimulationResult, Simulator


@dataclass
class CaseResult:
    """A simulated case: the problem, the raw run, metrics and per-stride rows."""

    problem: Problem
    run: SimulationResult
    metrics: dict[str, Any]
    strides: list[dict[str, float]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether the run reached its horizon."""
        return self.run.ok

    @property
    def interrupted(self) -> bool:
        """Whether Ctrl-C stopped the run (the simulator returns the rows so far)."""
        return self.run.stop_reason.startswith("interrupted")


def uninterrupted(res: CaseResult) -> CaseResult:
    """``res``, or KeyboardInterrupt if Ctrl-C stopped its run: for the commands that
    use a run only when it is whole (tune, compare), not keeping partial ones."""
    if res.interrupted:
        raise KeyboardInterrupt
    return res


@lru_cache(maxsize=32)
def _system(model: str, laws: tuple[str, ...]) -> HybridSystem:
    if model == "pendulum":
        return pendulum_system(laws[0])
    return monopod_system(laws[0], laws[1], saturated=SATURATED in laws)


@lru_cache(maxsize=32)
def _simulator(model: str, laws: tuple[str, ...], options: SimulationOptions) -> Simulator:
    return Simulator(_system(model, laws), options)


SATURATED = "saturated"  # a flag of laws_of: the wheel motor has a torque limit


def laws_of(problem: Problem) -> tuple[str, ...]:
    """What the closed loop's expressions depend on: the laws (wheel, hip; or the pendulum's),
    and SATURATED when controllers.wheel.tau_sat > 0."""
    c = problem.controllers
    if problem.model == "pendulum":
        return (c["pendulum"]["law"],)
    laws = (c["wheel"]["law"], c["hip"]["law"])
    return laws + (SATURATED,) if c["wheel"].get("tau_sat", 0.0) > 0 else laws


def parameter_values(problem: Problem) -> dict[str, float]:
    """Numbers of every symbolic parameter of the closed loop, by name."""
    c, vals = problem.controllers, dict(problem.parameters)
    if problem.model == "pendulum":
        for k in ("k_p", "k_d", "k_w", "w_d"):
            vals[f"pendulum.{k}"] = c["pendulum"][k]
        vals["tau_d"] = problem.disturbance["tau_d"]
        return vals
    for k in ("k_p", "k_d", "k_i", "tau_sat"):
        vals[f"wheel.{k}"] = c["wheel"][k]
    for k in ("k_p", "k_d", "angle"):
        vals[f"hip.{k}"] = c["hip"][k]
    vals["gait.theta_td"] = 0.0
    vals["gait.psi_td"] = 0.0
    vals.update(CRITERION_DEFAULTS)
    return vals


def initial_vector(problem: Problem, system: HybridSystem) -> np.ndarray:
    """The problem's initial state as the system's state vector (SI units; unnamed entries 0)."""
    return system.state_vector(problem.initial_state)


def simulate_problem(
    problem: Problem,
    overrides: dict[str, float] | None = None,
    progress: Callable[[float, int], None] | None = None,
    metrics: bool = True,
) -> CaseResult:
    """Simulate one case; ``overrides`` replace parameter values by name.  ``metrics``
    False: the run alone (no metrics, no stride rows; e.g. a fine-grid check that reads
    two columns of ~1e5 rows)."""
    laws = laws_of(problem)
    system = _system(problem.model, laws)
    values = parameter_values(problem)
    if overrides:
        unknown = [k for k in overrides if k not in values]
        if unknown:
            raise SimulationError(f"unknown parameter {unknown[0]!r}; known: {', '.join(values)}")
        values.update(overrides)
    system = replace(system, values=values)
    sim = _simulator(problem.model, laws, problem.simulation)
    x0 = initial_vector(problem, system)
    handlers, on_start, gait = {}, None, None
    if problem.model == "monopod" and problem.controllers["hip"]["law"] == "gait":
        from .gait_loop import GaitLoop

        gait = GaitLoop(problem)
        handlers, on_start = gait.handlers(), gait.on_start
    run = sim.run(x0, problem.initial_phase, values, handlers=handlers, on_start=on_start,
                  progress=progress)  # fmt: skip
    if not metrics:
        return CaseResult(problem=problem, run=run, metrics={}, strides=[])
    measured = compute_metrics(problem, run)
    strides = gait.stride_rows(run) if gait is not None else []
    if gait is not None:
        measured.update(gait.stride_metrics(strides))
    return CaseResult(problem=problem, run=run, metrics=measured, strides=strides)


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    if t.size < 2 or np.ptp(t) == 0:
        return 0.0
    return float(np.polyfit(t, y, 1)[0])


def compute_metrics(problem: Problem, run: SimulationResult) -> dict[str, Any]:
    """Body-angle and wheel-speed metrics of a run (SI units, rad).

    For the pendulum, ``alpha_*`` is the pendulum's deviation from upright,
    theta - pi.  ``dbeta_drift`` is the least-squares slope of the wheel speed
    over the last second [rad/s^2].
    """
    t = run.t
    grid = ~run.is_event
    if problem.model == "pendulum":
        alpha = run.column("theta") - math.pi
    else:
        alpha = run.column("alpha")
    dbeta = run.column("dbeta")
    last = grid & (t >= t[-1] - 1.0)
    out = run.outputs()
    m: dict[str, Any] = {
        "problem": problem.name,
        "case": problem.case,
        "parameters": dict(problem.parameters),  # SI; also the drawing sizes for `animate`
        "ok": run.ok,
        "stop_reason": run.stop_reason,
        "t_final": float(t[-1]),
        "alpha_final": float(alpha[-1]),
        "alpha_peak": float(np.max(np.abs(alpha))),
        "alpha_rms": float(np.sqrt(np.mean(alpha[grid] ** 2))),
        "alpha_mean_abs_last_2s": float(np.mean(np.abs(alpha[grid & (t >= t[-1] - 2.0)]))),
        "dbeta_final": float(dbeta[-1]),
        "dbeta_peak": float(np.max(np.abs(dbeta))),
        "dbeta_drift": _slope(t[last], dbeta[last]),
        "strides": int(sum(e.name == "touchdown" for e in run.events)),
        "events": int(len(run.events)),
        "wall_time_s": float(run.wall_time_s),
        "realtime_factor": float(t[-1] / run.wall_time_s) if run.wall_time_s > 0 else None,
    }
    if problem.model == "pendulum":
        m["tau_final"] = float(out["tau"][-1])
        m["tau_peak"] = float(np.max(np.abs(out["tau"])))
    else:
        tau = out["tau_rw"]
        m["tau_rw_final"] = float(tau[-1])
        m["tau_rw_peak"] = float(np.max(np.abs(tau)))
        m["tau_rw_saturated_time"] = saturated_time(
            run, problem.controllers["wheel"]["tau_sat"], problem.simulation.dt
        )
        m["phase_final"] = run.system.modes[int(run.mode[-1])]
        K = problem.parameters["K_drag"]
        if K > 0:
            # steady drag wheel: tau_rw = K_drag sgn(w) w^2
            m["dbeta_drag_equilibrium"] = float(np.sign(tau[-1]) * math.sqrt(abs(tau[-1]) / K))
        m["energy_final"] = float(out["energy"][-1])
        m["drag_energy"] = float(run.column("E_drag")[-1])
        m["hip_work"] = float(run.column("W_hip")[-1])
        m.update(contact_metrics(run, problem.simulation.dt))
    return m


def saturated_time(run: SimulationResult, tau_sat: float, dt: float,
                   rows: np.ndarray | None = None) -> float:  # fmt: skip
    """Time [s] the wheel torque is at the motor's limit (controllers.wheel.tau_sat; 0 without
    one): the grid rows (of ``rows``, a mask, if given) at |tau_rw| >= tau_sat, times dt."""
    if not tau_sat > 0:
        return 0.0
    at = ~run.is_event & (np.abs(run.outputs()["tau_rw"]) >= tau_sat * (1 - 1e-9))
    if rows is not None:
        at &= rows
    return float(np.count_nonzero(at) * dt)


def contact_metrics(run: SimulationResult, dt: float) -> dict[str, float]:
    """Where the monopod's flight/stance model asks the ground for what it cannot do.

    ``ground_pull_peak`` [N]: the largest pull, -F_z^ground, the pinned toe needs in
    stance (0 when the ground only pushes); ``ground_pull_time`` [s]: the time in
    stance with F_z^ground < 0, on the output grid of step dt; ``toe_below_ground_peak``
    [m]: the deepest the toe goes below the ground in flight (0 if never).  (A guard
    fires on a falling crossing, so a stance entered with F_z^ground < 0, or a flight
    whose toe first moves down, keeps its mode: see the README's contact model.)
    """
    grid = ~run.is_event
    stance = run.mode == run.system.modes.index("stance")
    F = run.outputs()["F_ground_z"]
    z_t = run.column("z_t")
    pull = F[stance]
    below = z_t[~stance]
    return {
        "ground_pull_peak": float(max(0.0, -pull.min())) if pull.size else 0.0,
        "ground_pull_time": float(np.count_nonzero(grid & stance & (F < 0)) * dt),
        "toe_below_ground_peak": float(max(0.0, -below.min())) if below.size else 0.0,
    }
