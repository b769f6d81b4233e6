"""`hopper-opt bench`: the simulator against SciPy, the tuner against black-box
search, and the tuner's scaling with the number of strides.

Writes ``bench.json`` and ``bench.md`` to ``--out`` (default ``results/bench/``),
each whole, plus ``bench_tuning.png`` (criterion against wall time).

1. Simulation.  For standing/reaction_wheel, constant_angle/drag_wheel and
   locomotion/drag_pid, the event simulator (``runner.simulate_problem``; its
   time is ``metrics['wall_time_s']``, the simulation alone) in each of its
   configurations (``HOPPER_CONFIGS``: erk in every mode; rosenbrock in
   stance, ``SimulationOptions.stiff_modes``; the same with 1000 output
   intervals per integrator call) at several tolerances (reltol = abstol)
   against ``scipy.integrate.solve_ivp`` running the same closed loop
   (``hopper_opt.scipy_peer``: its own right-hand side, events and resets; the
   gait planner is shared) with RK45, DOP853, LSODA, Radau and BDF.  The error
   of a run is the largest state error at the final time, |x - x_ref|/max(1,
   |x_ref|) over the 14 states of the peer, against the event simulator at
   1e-12; that reference is checked against solve_ivp DOP853 at 1e-12 (events,
   final state, the whole output grid), and their difference is the error
   floor: errors below it cannot be told apart, so a peer configuration
   matches a hopper-opt run when its error is <= max(hopper-opt's error,
   floor).  The targets take, at each tolerance, hopper-opt's configuration
   with the largest speedup, as the peer's side takes its fastest method.
   Wall times are medians of ``repeats`` runs, taken in rounds over all the
   case's configurations of a side (a slow spell of a shared machine costs one
   sample of many, not all of one).  A method's tolerance sweep stops after a
   configuration whose first run is slower than ``peer_cap_s`` (tighter ones
   are slower still); where no measured configuration matches, the peer's time is
   reported as a lower bound (> the cap).
2. Tuning.  The tuning criterion (``tune.criterion_of_run`` over the tuning
   horizon, the motor limits as a penalty 100*relative violation) minimised
   over the same variables and bounds (scaled to [0, 1], as the tuner does)
   by Nelder-Mead (bounded) and differential evolution (seeded, started from
   the same start values), each evaluation an event simulation, against
   ``tune.tune``.  Black-box evaluations simulate at ``blackbox_tol`` (1e-6,
   the criterion differs by ~1e-7 relative, measured and reported) on an
   output grid of ``blackbox_dt`` (1e-4 s), where the limits are checked: on
   the problem's 1 ms grid a search places the torque peak between samples
   and so uses more of the limit than it is given (2e-4 relative, measured;
   ~2e-6 on the 1e-4 s grid).  Every optimum, the tuner's too, is checked
   again on a ``check_dt`` grid (1e-5 s: the continuous-time peak to ~1e-8).  Three sets of limits: as stated (the
   target), backed off as the NLP's bound, and at the peaks the tuner's
   optimum reaches.  hopper-opt's time to reach a black-box value is the
   set-up time (the initial simulation, phase plan, NLP construction) plus
   the IPOPT iterations mapped linearly over its wall time, counting only
   iterates with infeasibility <= 1e-6; if no iterate reaches it but the
   re-simulated optimum does, it is the total time.  Diagnostics (``tune``
   with one thing changed in-process): IPOPT restarted from a black-box
   optimum, the back-off fitted to the measured overshoot, no back-off.
3. Scaling.  ``tune.tune`` with 1, 2, 4, 8, 16 strides: IPOPT wall time,
   iterations, time per iteration, NLP size and Jacobian non-zeros, and
   IPOPT's own timing split (function evaluations, Hessian, linear solver).

Configurations: ``full`` (the default), ``quick`` (``--quick``: 1 s
simulations, fewer tolerances, a 1-stride tuning, small budgets, 1/2/4-stride
scaling) and ``tiny`` (even smaller, for the test suite).  The environment
variable ``HOPPER_OPT_BENCH_CONFIG=full|quick|tiny`` overrides the choice,
and ``run_bench(args, config=BenchConfig(...))`` takes any configuration.
"""

from __future__ import annotations

import cProfile
import dataclasses
import datetime as _dt
import math
import os
import platform
import pstats
import re
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .results import atomic_write_text, json_text

CASES = (
    ("standing", "reaction_wheel"),
    ("constant_angle", "drag_wheel"),
    ("locomotion", "drag_pid"),
)
PEER_METHODS = ("RK45", "DOP853", "LSODA", "Radau", "BDF")
TARGET_SIM_SPEEDUP = 50.0
TARGET_REALTIME = 1000.0
TARGET_TUNE_SPEEDUP = 10.0
FEASIBLE = 1e-6  # IPOPT iterates with infeasibility <= this count
# a criterion "reaches" another within this relative margin: the criterion moves ~100x
# the relative torque limit, and the limits are checked to ~1e-6 of it
MATCH_RTOL = 1e-4
PENALTY = 100.0  # black-box objective: criterion + PENALTY * relative limit violation
FAILED = 1e3  # black-box objective of a simulation that did not complete
# hopper-opt's configurations: label, modes on rosenbrock (SimulationOptions.stiff_modes),
# output intervals per integrator call (None: the problem's simulation.window), integrators
# compiled to C (SimulationOptions.compile, the default) or interpreted by CasADi
HOPPER_CONFIGS = (
    ("erk", (), None, True),
    ("erk, rosenbrock in stance", ("stance",), None, True),
    ("erk, rosenbrock in stance, window 1000", ("stance",), 1000, True),
    ("erk, interpreted", (), None, False),
)


@dataclass(frozen=True)
class BenchConfig:
    """What one benchmark configuration (full, quick, tiny) runs: simulation horizon [s] (None: each
    case's own), tolerances of both sides, hopper-opt's simulator configurations, and the
    tuning and scaling settings."""

    name: str
    sim_horizon: float | None  # None: each case's own horizon
    hopper_tols: tuple[float, ...]
    peer_tols: tuple[float, ...]
    hopper_configs: tuple[tuple[str, tuple[str, ...], int | None, bool], ...] = HOPPER_CONFIGS
    peer_methods: tuple[str, ...] = PEER_METHODS
    ref_tol: float = 1e-12
    repeats: int = 5
    slow_s: float = 1e9  # a configuration slower than this is run slow_repeats times
    slow_repeats: int = 5
    peer_cap_s: float = 30.0
    tune_strides: int | None = None  # None: the problem's tune.horizon
    tune_horizon: float | None = None  # shorten the tuned case's simulation.horizon
    nm_maxfev: int = 400
    de_popsize: int = 10
    de_maxiter: int = 25
    de_polish: bool = True
    blackbox_tol: float = 1e-6
    blackbox_dt: float = 1e-4  # output grid on which the black box checks the limits [s]
    check_dt: float = 1e-5  # output grid of the final check of every optimum's limits [s]
    tune_diagnostics: tuple[str, ...] = ("restart", "no_margin")
    scaling_strides: tuple[int, ...] = (1, 2, 4, 8, 16)
    cases: tuple[tuple[str, str], ...] = CASES


CONFIGS = {
    "full": BenchConfig(
        name="full", sim_horizon=None,
        hopper_tols=tuple(float(f"{10 ** (-k / 2):.3g}") for k in range(8, 21)),  # 1e-4 .. 1e-10
        peer_tols=tuple(float(f"{10 ** (-k / 2):.3g}") for k in range(8, 25)),  # 1e-4 .. 1e-12
        peer_cap_s=5.0, nm_maxfev=800, de_popsize=15, de_maxiter=60,
    ),
    "quick": BenchConfig(
        name="quick", sim_horizon=1.0, hopper_tols=(1e-6, 1e-8, 1e-10),
        peer_tols=(1e-6, 1e-8, 1e-10), peer_methods=("RK45", "DOP853", "LSODA", "Radau"),
        slow_s=0.5, slow_repeats=2, peer_cap_s=3.0,
        tune_strides=1, tune_horizon=2.0, nm_maxfev=24, de_popsize=3, de_maxiter=1,
        de_polish=False, scaling_strides=(1, 2, 4),
    ),
    "tiny": BenchConfig(
        name="tiny", sim_horizon=0.5, hopper_tols=(1e-6, 1e-10), peer_tols=(1e-6, 1e-10),
        hopper_configs=HOPPER_CONFIGS[::2], peer_methods=("RK45", "DOP853", "LSODA"), repeats=3,
        tune_diagnostics=("no_margin",), slow_s=0.3, slow_repeats=1,
        peer_cap_s=2.0, tune_strides=1, tune_horizon=1.0, nm_maxfev=10, de_popsize=2,
        de_maxiter=1, de_polish=False, scaling_strides=(1, 2),
    ),
}  # fmt: skip


def _root() -> Path:
    here = Path(__file__).resolve().parents[1]
    return here if (here / "problems").is_dir() else Path.cwd()


def _problem_path(name: str) -> Path:
    return _root() / "problems" / f"{name}.yaml"


def _with_sim(prob, **changes):
    return dataclasses.replace(prob, simulation=dataclasses.replace(prob.simulation, **changes))


def _with_tol(prob, tol: float):
    return _with_sim(prob, reltol=tol, abstol=tol)


def _with_config(prob, stiff_modes: tuple[str, ...], window: int | None, compile: bool = True):
    return _with_sim(
        prob, stiff_modes=stiff_modes, window=window or prob.simulation.window, compile=compile
    )


def _with_dt(prob, dt: float):
    """The same run on a finer output grid, each integrator call as long as before."""
    from .tune import with_output_dt

    return with_output_dt(prob, dt)


def _median(xs) -> float:
    return float(np.median(np.asarray(xs, float)))


def _fmt(v, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "-"
    return format(v, spec)


# ---------------------------------------------------------------------------- machine


def machine_info() -> dict[str, Any]:
    """The machine and software a run was measured on: CPU, cores, OS, versions, load average."""
    import casadi
    import scipy

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    git = {}
    try:
        import subprocess

        root = str(_root())
        git["commit"] = (
            subprocess.run(
                ["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
            ).stdout.strip()
            or None
        )
        dirty = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--", "hopper_opt", "problems"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.split("\n")
        git["modified"] = sorted(x[3:] for x in dirty if x.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "git": git,
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "load_average_at_start": list(load) if load else None,
    }


# ------------------------------------------------------------------------- simulation


def final_error(x: np.ndarray, x_ref: np.ndarray) -> float:
    """max_i |x_i - x_ref_i| / max(1, |x_ref_i|)."""
    return float(np.max(np.abs(x - x_ref) / np.maximum(1.0, np.abs(x_ref))))


def _hopper_final(res) -> np.ndarray:
    from .scipy_peer import PEER_STATES

    names = res.run.system.state_names
    return res.run.X[-1, [names.index(n) for n in PEER_STATES]]


def _hopper_events(res) -> list[tuple[float, str]]:
    return [(e.t, e.name) for e in res.run.events]


def _events_match(a, b) -> tuple[bool, float | None]:
    if [n for _, n in a] != [n for _, n in b]:
        return False, None
    return True, max([abs(x[0] - y[0]) for x, y in zip(a, b)], default=0.0)


def _grid_deviation(res, peer) -> float:
    """Largest scaled state difference over the common output grid."""
    from .scipy_peer import PEER_STATES

    run = res.run
    names = run.system.state_names
    cols = [names.index(n) for n in PEER_STATES]
    grid = ~run.is_event
    th, Xh = run.t[grid], run.X[grid][:, cols]
    # the peer's rows: grid rows and event rows; keep the grid rows
    ev_t = {t for t, _ in peer.events}
    keep = np.array([t not in ev_t for t in peer.t])
    tp, Xp = peer.t[keep], peer.X[keep]
    n = min(len(th), len(tp))
    if n == 0 or np.max(np.abs(th[:n] - tp[:n])) > 1e-9:
        return math.inf
    return float(np.max(np.abs(Xh[:n] - Xp[:n]) / np.maximum(1.0, np.abs(Xh[:n]))))


def _run_peer(prob, method: str, tol: float):
    from .scipy_peer import simulate_peer

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = simulate_peer(prob, method, tol)
    return res, len(w)


def _time_in_rounds(recs: list[dict], counts: list[int], timed: list) -> None:
    """Each record's ``wall_all_s`` (its first run's wall time [s]) taken on to counts[i]
    samples by ``timed[i]()``, one per round over all the records, then ``wall_s`` (the
    median) and ``repeats``: a slow spell of a shared machine costs one sample of many
    records, which their medians drop, rather than every sample of one."""
    for k in range(1, max(counts, default=1)):
        for rec, n, run in zip(recs, counts, timed):
            if k < n:
                rec["wall_all_s"].append(run())
    for rec in recs:
        rec["wall_s"] = _median(rec["wall_all_s"])
        rec["repeats"] = len(rec["wall_all_s"])


def validate_peer(prob, ref, tol: float) -> dict[str, Any]:
    """The peer (DOP853 at tol) against the event simulator's reference run."""
    peer, nwarn = _run_peer(prob, "DOP853", tol)
    rk45, _ = _run_peer(prob, "RK45", tol)
    eh, ep = _hopper_events(ref), peer.events
    same, dt_max = _events_match(eh, ep)
    return {
        "tolerance": tol,
        "peer": f"DOP853 rtol=atol={tol:g}",
        "hopper_ok": ref.ok,
        "peer_ok": peer.ok,
        "events_hopper": len(eh),
        "events_peer": len(ep),
        "event_sequence_same": same,
        "max_event_time_diff_s": dt_max,
        "final_state_agreement": final_error(peer.x_final, _hopper_final(ref)),
        "grid_max_deviation": _grid_deviation(ref, peer),
        # DOP853's 7th-order interpolant over its long steps is the larger part of the above
        "grid_max_deviation_rk45": _grid_deviation(ref, rk45),
        "final_state_agreement_rk45": final_error(rk45.x_final, _hopper_final(ref)),
        "peer_wall_s": peer.wall_time_s,
        "peer_warnings": nwarn,
    }


def bench_simulation(cfg: BenchConfig, say) -> dict[str, Any]:
    """Part 1: each case simulated by hopper-opt and by solve_ivp over the tolerances; the rows at
    matched error (wall times [s], median of the runs), the validation and the profiles."""
    from .problem import load_problem
    from .runner import simulate_problem

    rows, runs, validation = [], [], []
    # warm-up: SciPy's and CasADi's first calls load code
    _warm = _with_sim(load_problem(_problem_path("standing")).cases["reaction_wheel"], horizon=0.01)
    simulate_problem(_warm)
    _run_peer(_warm, "RK45", 1e-6)
    for fname, case in cfg.cases:
        prob = load_problem(_problem_path(fname)).cases[case]
        if cfg.sim_horizon is not None:
            prob = _with_sim(prob, horizon=min(cfg.sim_horizon, prob.simulation.horizon))
        T = prob.simulation.horizon
        label_case = f"{fname}/{case}"
        say(
            f"simulation {label_case}: reference (event simulator at {cfg.ref_tol:g}) and its check"
        )
        ref = simulate_problem(_with_tol(prob, cfg.ref_tol))
        x_ref = _hopper_final(ref)
        val = validate_peer(prob, ref, cfg.ref_tol)
        val["case"] = label_case
        # rosenbrock in stance at the same tolerance: a second integrator of the same model
        ros = simulate_problem(_with_config(_with_tol(prob, cfg.ref_tol), ("stance",), None))
        val["rosenbrock_stance_final_state_agreement"] = (
            final_error(_hopper_final(ros), x_ref) if ros.ok else math.inf
        )
        val["rosenbrock_stance_events_same"] = _events_match(
            _hopper_events(ref), _hopper_events(ros)
        )[0]
        validation.append(val)
        floor = val["final_state_agreement"]
        # each configuration run once (its error, events, and for the peer where its sweep
        # stops), then timed again in rounds (_time_in_rounds)
        hop, hop_runs = [], []
        for label, stiff, window, comp in cfg.hopper_configs:
            for tol in cfg.hopper_tols:
                q = _with_config(_with_tol(prob, tol), stiff, window, comp)
                r0 = simulate_problem(q)
                same, dt_max = _events_match(_hopper_events(ref), _hopper_events(r0))
                rec = {
                    "case": label_case, "impl": "hopper-opt", "method": label, "stiff_modes": list(stiff),
                    "window": q.simulation.window, "compiled": comp, "tolerance": tol,
                    "wall_all_s": [r0.metrics["wall_time_s"]],
                    "err": final_error(_hopper_final(r0), x_ref) if r0.ok else math.inf,
                    "ok": r0.ok, "stop_reason": r0.run.stop_reason, "events": len(r0.run.events),
                    "events_same": same, "max_event_time_err_s": dt_max,
                }  # fmt: skip
                hop.append(rec)
                hop_runs.append(lambda q=q: simulate_problem(q).metrics["wall_time_s"])
        _time_in_rounds(hop, [cfg.repeats] * len(hop), hop_runs)
        for rec in hop:
            runs.append(rec)
            say(f"  hopper-opt {rec['method']} {rec['tolerance']:g}: {rec['wall_s']:.4f} s, "
                f"error {rec['err']:.2e}")  # fmt: skip
        peers, peer_n, peer_runs = [], [], []
        for meth in cfg.peer_methods:
            for tol in cfg.peer_tols:
                first, nwarn = _run_peer(prob, meth, tol)
                same, dt_max = _events_match(_hopper_events(ref), first.events)
                rec = {
                    "case": label_case, "impl": "solve_ivp", "method": meth, "tolerance": tol,
                    "wall_all_s": [first.wall_time_s],
                    "err": final_error(first.x_final, x_ref) if first.ok else math.inf,
                    "ok": first.ok, "stop_reason": first.stop_reason,
                    "events": len(first.events), "events_same": same,
                    "max_event_time_err_s": dt_max, "nfev": first.nfev,
                    "restarts": first.restarts, "warnings": nwarn,
                }  # fmt: skip
                peers.append(rec)
                peer_n.append(cfg.repeats if first.wall_time_s < cfg.slow_s else cfg.slow_repeats)
                peer_runs.append(lambda p=prob, m=meth, t=tol: _run_peer(p, m, t)[0].wall_time_s)
                if first.wall_time_s > cfg.peer_cap_s:
                    break
        _time_in_rounds(peers, peer_n, peer_runs)
        for rec in peers:
            runs.append(rec)
            say(f"  solve_ivp {rec['method']} {rec['tolerance']:g}: {rec['wall_s']:.4f} s, "
                f"error {rec['err']:.2e}" + ("" if rec["ok"] else f" ({rec['stop_reason']})"))  # fmt: skip
        case_rows = []
        for h in hop:
            bound = max(h["err"], floor)
            ok_peers = [p for p in peers if p["ok"] and p["err"] <= bound]
            row = {
                "case": label_case, "config": h["method"], "tolerance": h["tolerance"],
                "hopper_s": h["wall_s"], "hopper_ok": h["ok"], "hopper_err": h["err"], "error_floor": floor,
                "realtime_factor": T / h["wall_s"] if h["wall_s"] > 0 else None,
                "simulated_s": T,
            }  # fmt: skip
            if not h["ok"]:
                row.update(peer=None, peer_method=None, peer_tolerance=None, peer_s=None, peer_err=None,
                           speedup=None, matched=False, peer_s_lower_bound=False)  # fmt: skip
            elif ok_peers:
                best = min(ok_peers, key=lambda p: p["wall_s"])
                row.update(
                    peer=f"{best['method']} rtol=atol={best['tolerance']:g}",
                    peer_method=best["method"], peer_tolerance=best["tolerance"],
                    peer_s=best["wall_s"], peer_err=best["err"],
                    speedup=best["wall_s"] / h["wall_s"], matched=True, peer_s_lower_bound=False,
                )  # fmt: skip
            else:
                # no configuration of the sweep reached this error: each method would need a
                # tighter tolerance than its last run, hence more time than that run (or than
                # the cap, where the sweep stopped there); the least of these bounds the peer
                last = {}
                for p in peers:
                    last[p["method"]] = p
                bound_s = min((p["wall_s"] for p in last.values()), default=None)
                best = min((p for p in peers if p["ok"]), key=lambda p: p["err"], default=None)
                row.update(
                    peer=None if best is None else f"none reached it (most accurate: {best['method']} "
                    f"rtol=atol={best['tolerance']:g}, error {best['err']:.1e})",
                    peer_method=None, peer_tolerance=None, peer_s=bound_s,
                    peer_err=None if best is None else best["err"],
                    speedup=None if bound_s is None else bound_s / h["wall_s"],
                    matched=False, peer_s_lower_bound=True,
                )  # fmt: skip
            case_rows.append(row)
        # hopper-opt's configuration for this case: the one with the largest median speedup over
        # the sweep (one choice per case, as a user picks an integrator for a problem; picking per
        # tolerance would favour whichever lands just below a cheap peer's error)
        med = {c[0]: _median([r["speedup"] or 0.0 for r in case_rows if r["config"] == c[0]])
               for c in cfg.hopper_configs}  # fmt: skip
        chosen = max(med, key=med.get)
        for r in case_rows:
            r["best_config"] = r["config"] == chosen
            r["config_median_speedup"] = med[r["config"]]
        rows += case_rows
    say("simulation: where the time goes")
    profile = simulation_profile(cfg)
    return {"rows": rows, "runs": runs, "validation": validation, "profile": profile}


STATS_RHS = ("t_wall_rhsF",)
STATS_EVENTS = (
    "t_wall_zeroF",
    "t_wall_fwd1_zeroF",
    "t_wall_jumpF",
)  # guards, their slopes, transitions
STATS_JAC = ("t_wall_jacF",)  # rosenbrock's Jacobian


class _TimedMode:
    """Wraps one mode's integrator call (simulate._ModeIntegrator.call): wall time per call
    and what the integrator's own statistics add up over the call (its timers are
    cumulative over the evaluation memory; step and evaluation counts are per call)."""

    def __init__(self, mi):
        self.mi, self.orig = mi, mi.call
        self.acc = dict.fromkeys(
            ("calls", "wall_s", "rhs_s", "events_s", "jac_s", "steps", "rhs_evals"), 0.0
        )
        self.last = self._timers()

    def _timers(self) -> dict[str, float]:
        try:
            st = self.mi.stats()
        except RuntimeError:  # not evaluated yet: every timer is at 0
            return {}
        return {k: float(st.get(k, 0.0)) for k in STATS_RHS + STATS_EVENTS + STATS_JAC} | {
            "_steps": float(st.get("n_steps", 0)), "_rhs": float(st.get("n_rhs", 0))}  # fmt: skip

    def __call__(self, *args):
        t = time.perf_counter()
        try:
            return self.orig(*args)
        finally:
            self.acc["wall_s"] += time.perf_counter() - t
            self.acc["calls"] += 1
            now = self._timers()
            d = {k: now.get(k, 0.0) - self.last.get(k, 0.0) for k in now}
            self.last = now
            self.acc["rhs_s"] += sum(d.get(k, 0.0) for k in STATS_RHS)
            self.acc["events_s"] += sum(d.get(k, 0.0) for k in STATS_EVENTS)
            self.acc["jac_s"] += sum(d.get(k, 0.0) for k in STATS_JAC)
            self.acc["steps"] += now.get("_steps", 0.0)
            self.acc["rhs_evals"] += now.get("_rhs", 0.0)


def _time_split(prob) -> dict[str, Any]:
    """One run of the event simulator, its wall time split by where it goes.

    A compiled integrator keeps no statistics: its steps and right-hand side evaluations
    are those of the interpreted twin (the same steps, bit for bit), whose own split is
    kept under ``interpreted``; the shares inside the integrator are then None."""
    split = _time_split_once(prob)
    if prob.simulation.compile:
        twin = _time_split_once(_with_sim(prob, compile=False))
        split.update(steps=twin["steps"], rhs_evals=twin["rhs_evals"], integrator_rhs_s=None,
                     integrator_events_s=None, integrator_jacobian_s=None, integrator_other_s=None,
                     interpreted={k: twin[k] for k in INTERPRETED_KEYS})  # fmt: skip
    return split


INTERPRETED_KEYS = (
    "wall_s",
    "integrator_s",
    "integrator_rhs_s",
    "integrator_events_s",
    "integrator_jacobian_s",
    "integrator_other_s",
    "gait_planner_s",
    "python_loop_s",
)


def _time_split_once(prob) -> dict[str, Any]:
    """_time_split of one run as configured."""
    from . import gait_loop, runner

    sim = runner._simulator(prob.model, runner.laws_of(prob), prob.simulation)
    timed = {k: _TimedMode(mi) for k, mi in sim._modes.items()}
    orig_apex = gait_loop.GaitLoop.on_apex
    planner = [0.0, 0]

    def on_apex(self, evt, builder):
        t = time.perf_counter()
        try:
            return orig_apex(self, evt, builder)
        finally:
            planner[0] += time.perf_counter() - t
            planner[1] += 1

    for k, tm in timed.items():
        sim._modes[k].call = tm
    gait_loop.GaitLoop.on_apex = on_apex
    try:
        t = time.perf_counter()
        res = runner.simulate_problem(prob)
        total = time.perf_counter() - t
    finally:
        for k in timed:
            del sim._modes[k].call
        gait_loop.GaitLoop.on_apex = orig_apex
    t = time.perf_counter()
    res.run.evaluate_outputs()
    t_out = time.perf_counter() - t
    acc = {k: sum(tm.acc[k] for tm in timed.values()) for k in next(iter(timed.values())).acc}
    wall = res.metrics["wall_time_s"]
    return {
        "wall_s": wall,
        "integrator_calls": int(acc["calls"]),
        "integrator_s": acc["wall_s"],
        "integrator_rhs_s": acc["rhs_s"],
        "integrator_events_s": acc["events_s"],
        "integrator_jacobian_s": acc["jac_s"],
        "integrator_other_s": acc["wall_s"] - acc["rhs_s"] - acc["events_s"] - acc["jac_s"],
        "steps": int(acc["steps"]),
        "rhs_evals": int(acc["rhs_evals"]),
        "integrated_entries": {
            sim.system.modes[k]: int(mi.z0.size) for k, mi in sim._modes.items()
        },
        "gait_planner_s": planner[0],
        "gait_planner_calls": planner[1],
        "python_loop_s": wall - acc["wall_s"] - planner[0],
        "events": len(res.run.events),
        "outputs_eval_s": t_out,
        "after_simulation_s": total - wall,  # metrics, outputs, strides (not in wall_time_s)
    }


def _peer_split(prob) -> dict[str, Any]:
    """One peer run (RK45 at the problem's tolerance), profiled."""
    from .scipy_peer import simulate_peer

    res = simulate_peer(prob, "RK45", prob.simulation.reltol)  # timed without the profiler
    pr = cProfile.Profile()
    pr.enable()
    simulate_peer(prob, "RK45", prob.simulation.reltol)
    pr.disable()
    st = pstats.Stats(pr)
    rhs_s = sum(v[2] for k, v in st.stats.items() if k[0].endswith("scipy_peer.py") and k[2] == "f")
    rhs_n = sum(v[1] for k, v in st.stats.items() if k[0].endswith("scipy_peer.py") and k[2] == "f")
    prof_total = sum(v[2] for v in st.stats.values())
    return {"method": "RK45", "tolerance": prob.simulation.reltol, "wall_s": res.wall_time_s,
            "nfev": res.nfev, "rhs_calls_profiled": rhs_n,
            "rhs_share_of_profile": rhs_s / prof_total if prof_total else None,
            "gait_planner_s": res.timing.get("gait_planner_s", 0.0)}  # fmt: skip


def _lambda_max(res, samples: int = 200) -> float:
    """Largest eigenvalue modulus of the closed loop's Jacobian along a run [1/s]
    (the energy accounts and the criterion state do not act back and are left out)."""
    import casadi as ca

    from .scipy_peer import PEER_STATES

    sysm = res.run.system
    idx = [sysm.state_names.index(n) for n in PEER_STATES]
    J = {
        m: ca.Function("J", [sysm.X, sysm.P], [ca.jacobian(sysm.rhs[m], sysm.X)])
        for m in sysm.modes
    }
    lam = 0.0
    for r in np.linspace(0, len(res.run.t) - 1, samples).astype(int):
        A = np.asarray(J[sysm.modes[int(res.run.mode[r])]](res.run.X[r], res.run.P[r]))[
            np.ix_(idx, idx)
        ]
        lam = max(lam, float(np.max(np.abs(np.linalg.eigvals(A)))))
    return lam


def _cprofile_top(fn, n: int = 10) -> list[dict[str, Any]]:
    pr = cProfile.Profile()
    pr.enable()
    fn()
    pr.disable()
    st = pstats.Stats(pr)
    items = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:n]
    out = []
    for (file, line, func), (_cc, nc, tt, ct, _) in items:
        short = file if file.startswith("{") or file == "~" else f"{Path(file).name}:{line}"
        out.append({"function": f"{short}({func})", "calls": nc, "tottime_s": tt, "cumtime_s": ct})
    return out


def simulation_profile(cfg: BenchConfig) -> dict[str, Any]:
    """Where the event simulator's time goes, per case and configuration, at the problem's
    own tolerance."""
    from .problem import load_problem
    from .runner import simulate_problem

    out = {}
    for fname, case in cfg.cases:
        prob = load_problem(_problem_path(fname)).cases[case]
        if cfg.sim_horizon is not None:
            prob = _with_sim(prob, horizon=min(cfg.sim_horizon, prob.simulation.horizon))
        for label, stiff, window, comp in cfg.hopper_configs:
            q0 = _with_config(prob, stiff, window, comp)
            res = simulate_problem(q0)  # (also builds the simulator)
            split = _time_split(q0)
            split["tolerance"] = prob.simulation.reltol
            split["case"], split["config"] = f"{fname}/{case}", label
            # steps at the loosest and tightest tolerance: a step count that hardly moves with
            # the tolerance is set by stability (stiffness), not accuracy
            # (counted interpreted: a compiled integrator keeps no statistics, and its steps are
            # the same; compiling these two tolerances only to count would be wasted)
            for key, tol in (
                ("steps_at_loosest_tol", cfg.hopper_tols[0]),
                ("steps_at_tightest_tol", cfg.hopper_tols[-1]),
            ):
                q = _with_sim(_with_tol(q0, tol), compile=False)
                simulate_problem(q)
                split[key] = [tol, _time_split_once(q)["steps"]]
            split["tolerance_horizon_s"] = prob.simulation.horizon
            if not stiff:
                lam = _lambda_max(res)
                split["lambda_max_per_s"] = lam
                split["rk45_stable_step_s"] = 3.3 / lam if lam > 0 else None
                split["peer"] = _peer_split(prob)
            out[f"{fname}/{case} | {label}"] = split
    fname, case = cfg.cases[-1]
    prob = load_problem(_problem_path(fname)).cases[case]
    if cfg.sim_horizon is not None:
        prob = _with_sim(prob, horizon=min(cfg.sim_horizon, prob.simulation.horizon))
    out["cprofile_case"] = f"{fname}/{case} | {cfg.hopper_configs[0][0]}"
    out["cprofile_top_by_tottime"] = _cprofile_top(lambda: simulate_problem(prob))
    return out


# ----------------------------------------------------------------------------- tuning


def _tune_setup(cfg: BenchConfig, log_dir: Path):
    from .problem import load_problem
    from .tune import parse_tune

    path = _problem_path("locomotion")
    pf = load_problem(path)
    spec = parse_tune(pf, str(path))
    if cfg.tune_strides is not None:
        spec = dataclasses.replace(spec, strides=cfg.tune_strides)
    if cfg.tune_horizon is not None:
        cases = {
            k: _with_sim(v, horizon=min(cfg.tune_horizon, v.simulation.horizon))
            for k, v in pf.cases.items()
        }
        pf = dataclasses.replace(pf, cases=cases)
    return pf, spec


def _ipopt_opts(spec, log: Path) -> dict:
    return {**spec.ipopt, "print_level": 0, "sb": "yes", "output_file": str(log),
            "file_print_level": 5, "print_timing_statistics": "yes"}  # fmt: skip


def parse_ipopt_timing(text: str) -> dict[str, float]:
    """Wall seconds of IPOPT's timing statistics (print_timing_statistics)."""
    out = {}
    m = re.search(r"Total seconds in IPOPT \(w/o function evaluations\)\s*=\s*([0-9.eE+-]+)", text)
    if m:
        out["ipopt_internal_s"] = float(m.group(1))
    m = re.search(r"Total seconds in NLP function evaluations\s*=\s*([0-9.eE+-]+)", text)
    if m:
        out["function_evaluations_s"] = float(m.group(1))
    keys = {
        "Lagrangian Hessian": "hessian_s", "Inequality constraint Jacobian": "jac_ineq_s",
        "Equality constraint Jacobian": "jac_eq_s", "Equality constraints": "g_eq_s",
        "PDSystemSolverTotal": "linear_solver_s", "LinearSystemFactorization": "factorization_s",
        "LinearSystemBackSolve": "back_solve_s", "OverallAlgorithm": "overall_s",
    }  # fmt: skip
    for name, key in keys.items():
        m = re.search(
            re.escape(name) + r"\.*:\s*[0-9.]+ \(sys:\s*[0-9.]+ wall:\s*([0-9.]+)\)", text
        )
        if m:
            out[key] = float(m.group(1))
    return out


def run_hopper_tune(pf, spec, log: Path) -> dict[str, Any]:
    """hopper-opt tune, timed: set-up, IPOPT, total; iterate trace."""
    from .tune import tune

    spec = dataclasses.replace(spec, ipopt=_ipopt_opts(spec, log))
    stamps: list[float] = []
    t_start = time.perf_counter()

    def progress(it, f, inf, p):
        stamps.append(time.perf_counter() - t_start)

    # on one thread, as the black boxes search (tune's default: every CPU for its derivatives)
    out = tune(pf, spec, progress=progress, threads=1)
    total = time.perf_counter() - t_start
    sol = out.solution
    hist = sol.history
    t_end = stamps[-1] if stamps else total
    # the wall time of every iterate, as it happened (the solves that fit the limit
    # back-off, and the fine-grid checks between them, included)
    iter_t = (
        list(stamps) if len(stamps) == len(hist["objective"]) else [t_end] * len(hist["objective"])
    )
    setup = stamps[0] if stamps else total
    # the answer is known once the solves and their fine-grid checks are done; the report
    # after them (the re-simulation against the OCP, the return maps, the gradient) is not
    # needed to reach it, as the black boxes' time is when they found their best
    answer = out.timing.get("setup_s", 0.0) + out.timing.get("solves_s", total)
    solves = solve_times(out.resim.get("limit_refinements", []), iter_t, answer)
    try:
        timing = parse_ipopt_timing(log.read_text())
    except OSError:
        timing = {}
    return {
        "outcome": out,
        "ok": out.ok,
        "status": sol.status,
        "iterations": sol.iterations,
        "ipopt_s": sol.wall_time_s,
        "setup_s": setup,
        "answer_s": answer,
        "report_s": out.timing.get("report_s"),
        "total_s": total,
        "after_ipopt_s": total - t_end,
        "objective_ocp": sol.objective,
        "criterion_sim": out.resim["criterion_sim"],
        "criterion_start": out.empirical["criterion"],
        "params": sol.params,
        "variables": sol.n_variables,
        "constraints": sol.n_constraints,
        "jac_nnz": sol.jac_nnz,
        "iter_time_s": iter_t,
        "solves": solves,
        "objective": list(hist["objective"]),
        "infeasibility": list(hist["infeasibility"]),
        "ipopt_timing": timing,
    }


def solve_times(records: list[dict], iter_t: list[float], total: float) -> list[dict]:
    """Each solve's record with ``known_at_s``: when its answer was known, i.e. its last
    iterate plus its fine-grid check, taken as the first iterate of the next solve
    (conservatively), or ``total`` for the last (the end of the solves and their checks).
    IPOPT reports iterates 0..N, so a solve of N iterations has N + 1 entries in the
    iterate times."""
    out, n = [], 0
    for k, r in enumerate(records):
        n += r["iterations"] + 1
        last = k == len(records) - 1
        out.append({**r, "known_at_s": total if last or n >= len(iter_t) else iter_t[n]})
    return out


def hopper_time_to(h: dict[str, Any], value: float) -> float | None:
    """When hopper-opt's tuning first reaches ``value`` (to MATCH_RTOL): the time its
    first solve whose re-simulation is within the stated limits (fine grid) and at
    or below the value was known, else its total time if its answer is."""
    for r in h.get("solves", []):
        if (
            r["within_limits"]
            and r["criterion_sim"] is not None
            and r["criterion_sim"] <= value * (1 + MATCH_RTOL)
        ):
            return r["known_at_s"]
    if h["criterion_sim"] <= value * (1 + MATCH_RTOL):
        return h["total_s"]
    return None


class _BlackBox:
    """The criterion of scaled gains u in [0, 1]^n, by the event simulator, with the motor
    limits (omega_lim, tau_lim) checked on the simulation's output grid as a penalty."""

    def __init__(self, prob, spec, t0: float, t1: float, limits: tuple[float, float] | None = None):
        from .tune import criterion_values

        self.prob, self.spec, self.t0, self.t1 = prob, spec, t0, t1
        self.omega_max, self.tau_max = limits or (spec.omega_max, spec.tau_max)
        self.names = list(spec.variables)
        self.lo = np.array([spec.variables[n][0] for n in self.names])
        self.hi = np.array([spec.variables[n][1] for n in self.names])
        self.crit = criterion_values(spec)
        self.trace: list[tuple[float, float, float, bool]] = []  # t, f, criterion, feasible
        self.t_start = time.perf_counter()
        self.best = (math.inf, None, None)  # criterion, u, t

    def gains(self, u) -> dict[str, float]:
        v = self.lo + (self.hi - self.lo) * np.clip(np.asarray(u, float), 0.0, 1.0)
        return dict(zip(self.names, (float(x) for x in v)))

    def evaluate(self, u, prob=None) -> tuple[float, float, bool]:
        f, c, feas, _ = self.evaluate_full(u, prob)
        return f, c, feas

    def evaluate_full(self, u, prob=None) -> tuple[float, float, bool, dict]:
        from .tune import _resimulate, criterion_of_run

        res = _resimulate(prob or self.prob, self.gains(u) | self.crit, self.t1, metrics=False)
        if not res.ok:
            return FAILED, math.nan, False, {}
        c = criterion_of_run(res, self.t0, self.t1)
        viol = max(0.0, c["dbeta_peak"] / self.omega_max - 1) + max(
            0.0, c["tau_rw_peak"] / self.tau_max - 1
        )
        return c["criterion"] + PENALTY * viol, c["criterion"], viol == 0.0, c

    def __call__(self, u) -> float:
        f, c, feas = self.evaluate(u)
        t = time.perf_counter() - self.t_start
        self.trace.append((t, f, c, feas))
        if feas and c < self.best[0]:
            self.best = (c, np.array(u, float), t)
        return f


def fine_check(
    prob, spec, gains: dict[str, float], t0: float, t1: float, dt: float
) -> dict[str, Any]:
    """The criterion and the peak |beta'|, |tau_rw| over [t0, t1] on an output grid of dt
    (the continuous-time peaks to ~1e-7 relative at 1e-5 s, measured), at the problem's
    tolerance: tune.limit_peaks, the tuner's own check."""
    from .tune import limit_peaks, within_limits

    c = limit_peaks(prob, spec, gains, t0, t1, dt)
    if not c["ok"]:
        return {"ok": False, "stop_reason": c["stop_reason"]}
    return {
        "ok": True, "dt": dt, "criterion": c["criterion"], "dbeta_peak": c["dbeta_peak"],
        "tau_rw_peak": c["tau_rw_peak"], "tau_rw_rel": c["tau_max"], "dbeta_rel": c["omega_max"],
        "within_stated_limits": within_limits(c),
    }  # fmt: skip


def run_blackbox(method: str, cfg: BenchConfig, prob_bb, prob_chk, spec, t0, t1, u0,
                 limits: tuple[float, float], limit_set: str, label: str) -> dict[str, Any]:  # fmt: skip
    """One scipy.optimize search on the criterion with the limits as a penalty; its best
    point is re-evaluated at the problem's tolerance (prob_chk) and on the fine grid."""
    from scipy.optimize import differential_evolution, minimize

    bb = _BlackBox(prob_bb, spec, t0, t1, limits)
    n = len(u0)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        if method == "Nelder-Mead":
            r = minimize(bb, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * n,
                         options={"maxfev": cfg.nm_maxfev})  # fmt: skip
        else:
            r = differential_evolution(bb, [(0.0, 1.0)] * n, seed=0, popsize=cfg.de_popsize,
                                       maxiter=cfg.de_maxiter, polish=cfg.de_polish, x0=u0)  # fmt: skip
    total = time.perf_counter() - bb.t_start
    best_c, best_u, best_t = bb.best
    check, fine = None, None
    if best_u is not None:  # the best point at the problem's own tolerance, and on the fine grid
        _, check, _ = bb.evaluate(best_u, prob_chk)
        fine = fine_check(prob_chk, spec, bb.gains(best_u), t0, t1, cfg.check_dt)
        fine["within_its_limits"] = bool(fine.get("ok") and fine["tau_rw_peak"] <= limits[1] * (1 + 1e-6)
                                         and fine["dbeta_peak"] <= limits[0] * (1 + 1e-6))  # fmt: skip
    improvements = []
    cur = math.inf
    for t, _f, c, feas in bb.trace:
        if feas and c < cur:
            cur = c
            improvements.append([t, c])
    return {
        "method": label,
        "algorithm": "Nelder-Mead" if method == "Nelder-Mead" else "differential_evolution",
        "limit_set": limit_set,
        "limits": {"omega_max": limits[0], "tau_max": limits[1]},
        "limit_margin": 1 - limits[1] / spec.tau_max,  # of the torque limit, relative
        "options": ({"maxfev": cfg.nm_maxfev, "bounds": "[0, 1] scaled"} if method == "Nelder-Mead"
                    else {"seed": 0, "popsize": cfg.de_popsize, "maxiter": cfg.de_maxiter,
                          "polish": cfg.de_polish, "x0": "start values"}),
        "best_criterion": best_c if best_u is not None else None,
        "best_criterion_at_problem_tol": check,
        "best_gains": bb.gains(best_u) if best_u is not None else None,
        "fine_check": fine,
        "time_s": best_t,
        "total_s": total,
        "evaluations": len(bb.trace),
        "per_evaluation_s": total / max(1, len(bb.trace)),
        "feasible_evaluations": sum(1 for x in bb.trace if x[3]),
        "message": str(getattr(r, "message", "")),
        "warnings": len(w),
        "trace": improvements,
    }  # fmt: skip


def bench_tuning(
    cfg: BenchConfig, say, tmp: Path, runs: dict[int, dict] | None = None
) -> dict[str, Any]:
    """The tuning benchmark; ``runs`` (if given) gets the timed tuning by its stride count,
    for the scaling to take instead of running it again."""
    from .ocp import OcpOptions
    from .runner import simulate_problem
    from .tune import _start_state, criterion_of_run, criterion_values, phase_plan

    pf, spec = _tune_setup(cfg, tmp)
    say(f"tuning: hopper-opt tune ({spec.strides} strides), a first run, untimed")
    # as the black boxes' integrators are built by the probe before their search: what the
    # cache lacks (the integrators of the fine-grid check, the NLP's compiled derivatives)
    # is built by a first run, whose time is recorded apart
    first = run_hopper_tune(pf, spec, tmp / "ipopt_tune_first.log")
    say(f"  {first['total_s']:.2f} s; now timed")
    h = run_hopper_tune(pf, spec, tmp / "ipopt_tune.log")
    if runs is not None:
        runs[spec.strides] = h
    say(f"  IPOPT {h['ipopt_s']:.2f} s, total {h['total_s']:.2f} s, {h['iterations']} iterations, "
        f"criterion {h['criterion_start']:.5g} -> {h['criterion_sim']:.5g}")  # fmt: skip
    prob = pf.cases[spec.case]
    start = {n: v[2] for n, v in spec.variables.items()}
    crit = criterion_values(spec)
    base = simulate_problem(prob, overrides=start | crit)
    t0, _, _ = _start_state(prob, base, spec)
    _, t1 = phase_plan(base, spec, t0)
    hopper_fine = fine_check(prob, spec, h["params"], t0, t1, cfg.check_dt)
    say(f"  re-simulated on a {cfg.check_dt:g} s grid: |tau_rw| peak {hopper_fine.get('tau_rw_peak')}, "
        f"|dbeta| peak {hopper_fine.get('dbeta_peak')}")  # fmt: skip
    prob_bb = _with_dt(_with_tol(prob, cfg.blackbox_tol), cfg.blackbox_dt)
    prob_chk = _with_dt(prob, cfg.blackbox_dt)
    # what the black box's looser tolerance and finer grid cost and change, at the start point
    probe = _BlackBox(prob, spec, t0, t1)
    u0 = (np.array([start[n] for n in probe.names]) - probe.lo) / (probe.hi - probe.lo)
    tt = {}
    for name, pr in (("problem", prob), ("problem_fine", prob_chk), ("blackbox", prob_bb),
                     ("blackbox_coarse", _with_tol(prob, cfg.blackbox_tol))):  # fmt: skip
        ts, cs = [], []
        for _ in range(3):
            t = time.perf_counter()
            _, c, _, full = probe.evaluate_full(u0, pr)
            ts.append(time.perf_counter() - t)
            cs.append(c)
        tt[name] = (_median(ts), cs[0], full)
    bb_tol = {
        "blackbox_tol": cfg.blackbox_tol, "problem_tol": prob.simulation.reltol,
        "blackbox_dt": cfg.blackbox_dt, "problem_dt": prob.simulation.dt, "check_dt": cfg.check_dt,
        "evaluation_s_at_problem_tol": tt["problem"][0], "evaluation_s_at_blackbox_tol": tt["blackbox"][0],
        "evaluation_s_at_blackbox_tol_problem_dt": tt["blackbox_coarse"][0],
        "criterion_at_start_problem_tol": tt["problem"][1], "criterion_at_start_blackbox_tol": tt["blackbox"][1],
        "criterion_rel_diff": abs(tt["problem_fine"][1] / tt["blackbox"][1] - 1),
    }  # fmt: skip
    margin = OcpOptions().limit_margin
    # the black boxes get the limits as stated, the tuner's own (it fits its back-off to
    # its re-simulated peaks, so that it uses them as stated too)
    limit_sets = [("stated", (spec.omega_max, spec.tau_max), "limits as stated")]
    rows = []
    for key, limits, desc in limit_sets:
        for method in ("Nelder-Mead", "differential_evolution"):
            label = method if key == "stated" else f"{method} ({desc})"
            say(f"tuning: {label}")
            r = run_blackbox(method, cfg, prob_bb, prob_chk, spec, t0, t1, u0, limits, key, label)
            r["hopper_time_to_match_s"] = (hopper_time_to(h, r["best_criterion"])
                                           if r["best_criterion"] is not None else None)  # fmt: skip
            tm = r["hopper_time_to_match_s"]
            r["speedup"] = (r["time_s"] / tm) if (tm and r["time_s"] is not None) else None
            say(f"  best {r['best_criterion']} after {_fmt(r['time_s'])} s ({r['evaluations']} evaluations, "
                f"{r['total_s']:.1f} s); hopper-opt reaches it after {_fmt(tm)} s")  # fmt: skip
            rows.append(r)
    diagnostics = _tune_diagnostics(
        cfg, say, tmp, pf, spec, prob, h, hopper_fine, rows, t0, t1, margin
    )
    hopper_trace = [
        [t, f, inf] for t, f, inf in zip(h["iter_time_s"], h["objective"], h["infeasibility"])
    ]
    empirical = criterion_of_run(base, t0, t1)["criterion"]
    return {
        "problem": "problems/locomotion.yaml",
        "case": spec.case,
        "strides": spec.strides,
        "horizon_s": [t0, t1],
        "variables": {n: list(v) for n, v in spec.variables.items()},
        "limits": {"omega_max": spec.omega_max, "tau_max": spec.tau_max},
        "nlp_limit_margin": margin,  # the initial back-off, before the fit to the peaks
        "criterion_start": empirical,
        "hopper_s": h["total_s"],
        # the first run, before the timed one: it built what the cache lacked
        "hopper_first_run_s": first["total_s"],
        "hopper_derivatives": h["outcome"].solution.derivatives,
        "hopper_ipopt_s": h["ipopt_s"],
        "hopper_setup_s": h["setup_s"],
        "hopper_after_ipopt_s": h["after_ipopt_s"],
        "hopper_answer_s": h["answer_s"],
        "hopper_report_s": h["report_s"],
        "hopper_iterations": h["iterations"],
        "hopper_status": h["status"],
        "hopper_ok": h["ok"],
        "hopper_message": h["outcome"].message,
        "hopper_criterion": h["criterion_sim"],
        "hopper_objective_ocp": h["objective_ocp"],
        "hopper_params": h["params"],
        "hopper_grid_peaks": {k: h["outcome"].resim.get(k) for k in ("dbeta_peak", "tau_rw_peak")},
        "hopper_fine_check": hopper_fine,
        "hopper_ipopt_timing": h["ipopt_timing"],
        "hopper_trace": hopper_trace,
        "hopper_solves": h["solves"],
        "blackbox_tolerance": bb_tol,
        "penalty": f"criterion + {PENALTY:g} * (max(0, |dbeta|_max/omega_lim - 1) + max(0, |tau_rw|_max/tau_lim - 1)); {FAILED:g} for a run that does not complete",
        "blackbox": rows,
        "diagnostics": diagnostics,
    }


def _tune_with_margin(pf, spec, log: Path, margin: float) -> dict[str, Any]:
    """hopper-opt tune with OcpOptions.limit_margin replaced (in this process only, for
    the duration of the call).  Not a configuration hopper-opt offers; a diagnostic."""
    import functools

    from . import ocp
    from . import tune as tune_mod

    orig = tune_mod.OcpOptions
    try:
        tune_mod.OcpOptions = functools.partial(ocp.OcpOptions, limit_margin=margin)
        return run_hopper_tune(pf, spec, log)
    finally:
        tune_mod.OcpOptions = orig


def _tune_diagnostics(
    cfg, say, tmp, pf, spec, prob, h, hopper_fine, rows, t0, t1, margin
) -> list[dict]:
    """How the tuner's optimum depends on where it starts (not hopper-opt configurations):
    IPOPT restarted from the best black-box optimum; no initial back-off below the
    limits (the fitted one then comes from above)."""
    out = []
    runs = []
    ok = [r for r in rows if r["limit_set"] == "stated" and r["best_gains"]]
    if ok:
        bb = min(ok, key=lambda r: r["best_criterion"])
        g = bb["best_gains"]
        sp = dataclasses.replace(
            spec, variables={n: (v[0], v[1], g[n]) for n, v in spec.variables.items()}
        )
        runs.append(("restart", f"IPOPT started from {bb['method']}'s optimum", sp, margin))
    runs.append(("no_margin", "no initial back-off (the fit starts above the limits)", spec, 0.0))
    for key, desc, sp, m in [r for r in runs if r[0] in cfg.tune_diagnostics]:
        say(f"tuning: diagnostic, {desc}")
        try:
            d = _tune_with_margin(pf, sp, tmp / f"ipopt_{key}.log", m)
        except Exception as e:  # a diagnostic only: report, never fail the bench
            out.append({"key": key, "description": desc, "error": f"{type(e).__name__}: {e}"})
            continue
        fine = fine_check(prob, spec, d["params"], t0, t1, cfg.check_dt)
        rec = {
            "key": key, "description": desc, "limit_margin": m, "start": {n: v[2] for n, v in sp.variables.items()},
            "ok": d["ok"], "message": d["outcome"].message, "status": d["status"], "iterations": d["iterations"],
            "ipopt_s": d["ipopt_s"], "total_s": d["total_s"], "criterion_sim": d["criterion_sim"],
            "objective_ocp": d["objective_ocp"], "params": d["params"], "fine_check": fine,
            "time_to_match_s": {}, "speedup": {},
        }  # fmt: skip
        for r in rows:
            if r["limit_set"] == "stated" and r["best_criterion"] is not None:
                tm = hopper_time_to(d, r["best_criterion"])
                rec["time_to_match_s"][r["method"]] = tm
                rec["speedup"][r["method"]] = (r["time_s"] / tm) if tm else None
        out.append(rec)
    return out


# ---------------------------------------------------------------------------- scaling


def bench_scaling(
    cfg: BenchConfig, say, tmp: Path, runs: dict[int, dict] | None = None
) -> dict[str, Any]:
    """`tune` at each of the configuration's stride counts; a count in ``runs`` (the same
    problem, timed the same way by the tuning benchmark) is taken from there."""
    pf, spec = _tune_setup(cfg, tmp)
    rows = []
    for n in cfg.scaling_strides:
        if runs and n in runs:
            say(f"scaling: {n} strides (the tuning benchmark's run)")
            h = runs[n]
        else:
            say(f"scaling: {n} strides")
            h = run_hopper_tune(pf, dataclasses.replace(spec, strides=n), tmp / f"ipopt_{n}.log")
        it = max(1, h["iterations"])
        rows.append({
            "strides": n, "wall_s": h["ipopt_s"], "total_s": h["total_s"],
            "iterations": h["iterations"], "per_iteration_s": h["ipopt_s"] / it,
            "per_iteration_per_stride_s": h["ipopt_s"] / it / n,
            "variables": h["variables"], "constraints": h["constraints"], "jac_nnz": h["jac_nnz"],
            "status": h["status"], "ok": h["ok"], "criterion_sim": h["criterion_sim"],
            "ipopt_timing": h["ipopt_timing"],
        })  # fmt: skip
        say(
            f"  {h['iterations']} iterations, {h['ipopt_s']:.2f} s, {rows[-1]['per_iteration_s']:.4f} s/iteration"
        )
    s = np.array([r["strides"] for r in rows], float)
    p = np.array([r["per_iteration_s"] for r in rows], float)
    slope = float(np.polyfit(np.log(s), np.log(p), 1)[0]) if len(rows) >= 2 else None
    ratio = float((p[-1] / p[0]) / (s[-1] / s[0])) if len(rows) >= 2 else None
    return {"rows": rows, "loglog_slope": slope, "per_stride_ratio_last_first": ratio}


# ----------------------------------------------------------------------------- report


def assess(sim, tun, sca) -> list[dict[str, Any]]:
    """Each target of the benchmark (speedup, real time, tuning, scaling) met or missed, with its
    numbers, from the three parts' results."""
    out = []
    best_rows = [r for r in sim["rows"] if r.get("best_config", True)]
    by_case: dict[str, list] = {}
    for r in best_rows:
        by_case.setdefault(r["case"], []).append(r)
    worst = {c: min(rs, key=lambda r: r["speedup"] or 0.0) for c, rs in by_case.items()}
    met = all((r["speedup"] or 0.0) >= TARGET_SIM_SPEEDUP for r in best_rows)
    out.append({
        "target": f"simulation >= {TARGET_SIM_SPEEDUP:g}x faster than the best solve_ivp configuration at equal or smaller error, every case",
        "met": met,
        "numbers": "; ".join(
            f"{c}: {min(r['speedup'] or 0.0 for r in rs):.2f}x to {max(r['speedup'] or 0.0 for r in rs):.2f}x "
            f"(hopper-opt {worst[c]['config']}; worst at tolerance {worst[c]['tolerance']:g} "
            f"against {worst[c]['peer'] or '-'})"
            for c, rs in by_case.items()),
    })  # fmt: skip
    met = all((r["realtime_factor"] or 0) >= TARGET_REALTIME for r in best_rows)
    fast = {c: max(rs, key=lambda r: r["realtime_factor"] or 0) for c, rs in by_case.items()}
    out.append({
        "target": f"simulation >= {TARGET_REALTIME:g}x faster than real time",
        "met": met,
        "numbers": "; ".join(
            f"{c}: {min(r['realtime_factor'] or 0 for r in rs):.0f}x to {max(r['realtime_factor'] or 0 for r in rs):.0f}x "
            f"({fast[c]['config']}, fastest at {fast[c]['tolerance']:g})"
            for c, rs in by_case.items()),
    })  # fmt: skip
    primary = [r for r in tun["blackbox"] if r["limit_set"] == "stated"]
    sp = [r["speedup"] for r in primary]
    met = all(s is not None and s >= TARGET_TUNE_SPEEDUP for s in sp)
    hf = tun["hopper_fine_check"]
    out.append({
        "target": f"tuning reaches the black-box methods' best criterion >= {TARGET_TUNE_SPEEDUP:g}x sooner",
        "met": met,
        "numbers": "limits as stated, checked for every optimum on the same fine grid: " + "; ".join(
            f"{r['method']}: best {_fmt(r['best_criterion'], '.5g')} after {_fmt(r['time_s'])} s, "
            f"hopper-opt after {_fmt(r['hopper_time_to_match_s'])} s -> "
            f"{_fmt(r['speedup'], '.1f')}x" for r in primary)
        + f" (reached: to {MATCH_RTOL:g} relative; hopper-opt's optimum {tun['hopper_criterion']:.5g} "
          f"after {tun['hopper_s']:.1f} s total, {tun['hopper_ipopt_s']:.1f} s in IPOPT over "
          f"{len(tun.get('hopper_solves') or [1])} solves, |tau_rw| peak {_fmt(hf.get('tau_rw_rel'), '.7f')} of "
          "tau_max)",
    })  # fmt: skip
    slope = sca["loglog_slope"]
    rows = sca["rows"]
    met = slope is not None and slope <= 1.1 and all(r["ok"] for r in rows)
    out.append({
        "target": f"time per IPOPT iteration grows no faster than linearly from {rows[0]['strides']} to {rows[-1]['strides']} strides",
        "met": met,
        "numbers": f"log-log slope {_fmt(slope, '.2f')} (<= 1.1 counts as linear); per iteration per stride "
        + ", ".join(f"{r['strides']}: {r['per_iteration_per_stride_s'] * 1e3:.1f} ms" for r in rows)
        + ("" if all(r["ok"] for r in rows) else "; a tuning failed: " + ", ".join(
            f"{r['strides']} strides {r['status']}" for r in rows if not r["ok"])),
    })  # fmt: skip
    return out


def _config_medians(rows: list[dict]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for r in rows:
        out.setdefault(r["case"], {})[r.get("config", "erk")] = (
            r.get("config_median_speedup") or 0.0
        )
    return out


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def report_md(data: dict[str, Any]) -> str:
    """bench.md: the targets, the tables of the three parts, the machine and where the time goes."""
    from .tune import LIMIT_GAP

    m, sim, tun, sca = (
        data["machine"],
        data["simulation_detail"],
        data["tuning"],
        data["scaling_detail"],
    )
    L = [
        "# hopper-opt benchmarks",
        "",
        f"Made by `{data['command']}` (configuration `{data['config']['name']}`) on {m['date']}, "
        f"{data['total_s']:.0f} s in all.",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['platform']}; Python {m['python']}, "
        f"CasADi {m['casadi']}, NumPy {m['numpy']}, SciPy {m['scipy']}; load average at the start "
        f"{', '.join(f'{x:.2f}' for x in m['load_average_at_start'] or [])}.  The machine is shared: "
        "speeds are compared as ratios measured in the same run.  Code: commit "
        f"{(m.get('git') or {}).get('commit') or '?'}"
        + (
            f", with uncommitted changes in {', '.join((m.get('git') or {}).get('modified'))}"
            if (m.get("git") or {}).get("modified")
            else ""
        )
        + ".",
        "",
        "## Targets",
        "",
    ]
    for a in data["targets"]:
        L.append(f"* **{'met' if a['met'] else 'missed'}**: {a['target']}. {a['numbers']}.")
    L += ["", "## 1. Simulation: event simulator against scipy.integrate.solve_ivp", ""]
    L += [
        "Both integrate the same closed loop from the same initial state over the case's horizon "
        "and write the same output grid (`simulation.dt`, with `t_eval` for solve_ivp).  "
        "`hopper_s`, `peer_s`: wall time of the simulation alone, median of the runs.  Error: the "
        "largest |x - x_ref|/max(1, |x_ref|) over the 14 states at the final time against the event "
        "simulator (erk) at 1e-12.  For each hopper-opt configuration and tolerance, the fastest "
        "solve_ivp configuration whose error is at most max(hopper-opt's error, the error floor), the "
        "floor being how far the two 1e-12 references are apart.  hopper-opt's configurations: "
        + "; ".join(
            f"`{lab}` (stiff_modes {list(st)}, window {w or 'as in the problem file'}, "
            f"{'compiled to C' if (c[0] if c else True) else 'interpreted by CasADi'})"
            for lab, st, w, *c in data["config"]["hopper_configs"]
        )
        + ".  Like solve_ivp's methods, each is a user's choice (`SimulationOptions`); the targets "
        "take, per case, the configuration with the largest median speedup over the sweep (one "
        "choice per case; the peer's side takes its fastest method and tolerance at each error).",
        "",
        "Validation at 1e-12 (the peer's own model against the event simulator; and the event "
        "simulator with rosenbrock in stance against its erk):",
        "",
    ]
    L += _table(
        ["case", "events (hopper-opt / peer)", "same sequence", "max event-time difference [s]",
         "final-state agreement", "max deviation over the output grid",
         "same with RK45 at 1e-12: final state / grid", "rosenbrock in stance: same events / final state"],
        [[v["case"], f"{v['events_hopper']} / {v['events_peer']}", str(v["event_sequence_same"]),
          _fmt(v["max_event_time_diff_s"], ".2e"), _fmt(v["final_state_agreement"], ".2e"),
          _fmt(v["grid_max_deviation"], ".2e"),
          f"{_fmt(v['final_state_agreement_rk45'], '.2e')} / {_fmt(v['grid_max_deviation_rk45'], '.2e')}",
          f"{v.get('rosenbrock_stance_events_same')} / {_fmt(v.get('rosenbrock_stance_final_state_agreement'), '.2e')}"]
         for v in sim["validation"]],
    )  # fmt: skip
    L += ["", "(The grid deviation with DOP853 comes from its interpolant between long steps, evaluated "
          "at `t_eval`: with RK45 at the same tolerance the whole output grid agrees to the final-state "
          "level.)"]  # fmt: skip
    case_order = {c: k for k, c in enumerate(dict.fromkeys(r["case"] for r in sim["rows"]))}
    L += ["", "At matched error, hopper-opt's configuration for the case (every configuration: "
          "`simulation.rows` in bench.json; the median speedup of each: "
          + "; ".join(f"{c}: " + ", ".join(f"{k} {v:.2f}x" for k, v in meds.items()) for c, meds in
                      _config_medians(sim["rows"]).items()) + "):", ""]  # fmt: skip

    def peer_s(r):
        if r["peer_s"] is None:
            return "-"
        return ("> " if r["peer_s_lower_bound"] else "") + f"{r['peer_s']:.4f}"

    def speedup(r):
        if r["speedup"] is None:
            return "-"
        return ("> " if r["peer_s_lower_bound"] else "") + f"{r['speedup']:.2f}"

    L += _table(
        ["case", "tolerance", "hopper-opt configuration", "hopper_s", "hopper_err",
         "peer (fastest at <= error)", "peer_s", "peer_err", "speedup", "realtime_factor"],
        [[r["case"], f"{r['tolerance']:g}", r.get("config", "erk"), f"{r['hopper_s']:.4f}",
          _fmt(r["hopper_err"], ".1e"), r["peer"] or "-", peer_s(r), _fmt(r["peer_err"], ".1e"),
          speedup(r), _fmt(r["realtime_factor"], ".0f")]
         for r in sorted((r for r in sim["rows"] if r.get("best_config", True)),
                         key=lambda r: (case_order[r["case"]], -r["tolerance"]))],
    )  # fmt: skip
    L += ["", "Every configuration run (wall time median [s] / error; `x`: did not reach the horizon or "
          "not run because a looser tolerance of the method was already slower than the cap "
          f"of {data['config']['peer_cap_s']:g} s):", ""]  # fmt: skip
    for case in dict.fromkeys(r["case"] for r in sim["runs"]):
        runs = [r for r in sim["runs"] if r["case"] == case]
        tols = sorted({r["tolerance"] for r in runs}, reverse=True)
        impls = list(dict.fromkeys((r["impl"], r["method"]) for r in runs))
        body = []
        for tol in tols:
            cells = []
            for impl, meth in impls:
                r = next(
                    (
                        x
                        for x in runs
                        if x["impl"] == impl and x["method"] == meth and x["tolerance"] == tol
                    ),
                    None,
                )
                if r is None:
                    cells.append("x")
                elif not r["ok"]:
                    cells.append(f"x ({r.get('stop_reason', '')[:40]})")
                else:
                    cells.append(
                        f"{r['wall_s']:.4f} / {r['err']:.1e}"
                        + ("" if r["events_same"] else " (events differ)")
                    )
            body.append([f"{tol:g}"] + cells)
        head = ["tolerance"] + [
            f"{'hopper-opt' if i == 'hopper-opt' else 'solve_ivp'} {m}" for i, m in impls
        ]
        L += [f"{case}:", ""] + _table(head, body) + [""]
    sim_missed = not (data["targets"][0]["met"] and data["targets"][1]["met"])
    prof = sim["profile"]
    L += ["### Where the simulation time goes" + ("" if sim_missed else " (for reference)"), ""]
    L += [
        "One run per case and configuration at the problem's own tolerance.  A compiled integrator "
        "keeps no statistics: its steps are those of the same configuration interpreted (bit for "
        "bit the same run), and the split inside it is '-'.  The integrator's own "
        "statistics give the share of the right-hand side, of the event functions (guards, their "
        "slopes, transitions) and of rosenbrock's Jacobian inside the CasADi calls (their timers add "
        "to what they time); `integrator, other` is the rest of the calls: the integrator's own work per "
        "step (stages, error control, dense output at the output times, event location, rosenbrock's "
        "linear solves).  The Python loop is the rest of `Simulator.run` (argument packing, copying the "
        "output window into the rows, event bookkeeping); the gait planner is the apex handler "
        "(`gait_loop.GaitLoop.on_apex`, shared with the peer).  Output evaluation (torques and forces "
        "per row, `SimulationResult.outputs`) is outside `wall_time_s`.",
        "",
    ]
    rows = []
    for s in prof.values():
        if not isinstance(s, dict) or "wall_s" not in s:
            continue
        w = s["wall_s"]

        def pct(x, w=w):
            return "-" if x is None else f"{x:.4f} ({100 * x / w:.0f} %)"

        peer = s.get("peer")
        rows.append([s["case"], s["config"], f"{w:.4f}", f"{s['tolerance_horizon_s'] / w:.0f}",
                     f"{s['integrator_calls']}",
                     " / ".join(f"{v}" for v in s["integrated_entries"].values()),
                     pct(s["integrator_rhs_s"]), pct(s["integrator_events_s"]),
                     pct(s["integrator_jacobian_s"]), pct(s["integrator_other_s"]),
                     pct(s["gait_planner_s"]), pct(s["python_loop_s"]), f"{s['outputs_eval_s']:.4f}",
                     f"{s['steps']}", f"{1e6 * s['integrator_s'] / max(1, s['steps']):.1f}",
                     "-" if "interpreted" not in s else
                     f"{1e6 * s['interpreted']['integrator_s'] / max(1, s['steps']):.1f}",
                     "-" if not peer else f"{1e6 * peer['wall_s'] / max(1, peer['nfev']) * 6:.1f}"])  # fmt: skip
    L += _table(["case", "configuration", "wall [s]", "x real time", "integrator calls",
                 "integrated entries (per mode)", "rhs evaluations [s]", "event functions [s]",
                 "Jacobian [s]", "integrator, other [s]", "gait planner [s]", "Python loop [s]",
                 "outputs (after) [s]", "steps", "us per step (hopper-opt)",
                 "us per step (the same, interpreted)", "us per step (solve_ivp RK45, 6 rhs)"],
                rows)  # fmt: skip
    rows = []
    for s in prof.values():
        if isinstance(s, dict) and "wall_s" in s:
            lo, hi = s["steps_at_loosest_tol"], s["steps_at_tightest_tol"]
            rows.append([s["case"], s["config"], _fmt(s.get("lambda_max_per_s"), ".0f"),
                         _fmt(1e3 * s["rk45_stable_step_s"], ".2f") if s.get("rk45_stable_step_s") else "-",
                         f"{lo[1]} at {lo[0]:g}", f"{hi[1]} at {hi[0]:g}",
                         f"{1e3 * s['tolerance_horizon_s'] / max(1, s['steps']):.2f}"])  # fmt: skip
    L += ["", "Stiffness: the largest eigenvalue modulus of the closed loop's Jacobian along the run, "
          "the step an explicit 5(4) pair can take stably (|h lambda| <= 3.3), and the event "
          "simulator's step counts at its loosest and tightest tolerance:", ""]  # fmt: skip
    L += _table(["case", "configuration", "max |lambda| [1/s]", "stable rk45 step [ms]",
                 "steps (loosest tol)", "steps (tightest tol)", "mean step at the problem's tol [ms]"],
                rows)  # fmt: skip
    L += ["", "Reading: " + _sim_reading(data), ""]
    L += [
        "",
        f"cProfile of one event-simulator run ({prof.get('cprofile_case')}), top entries by own time:",
        "",
    ]
    L += _table(["function", "calls", "own time [s]", "cumulative [s]"],
                [[e["function"], str(e["calls"]), f"{e['tottime_s']:.4f}", f"{e['cumtime_s']:.4f}"]
                 for e in prof.get("cprofile_top_by_tottime", [])])  # fmt: skip
    # tuning
    L += ["", "## 2. Tuning: hopper-opt tune against black-box search", ""]
    bt = tun["blackbox_tolerance"]
    hf = tun["hopper_fine_check"]
    hg = tun["hopper_grid_peaks"]
    lim = tun["limits"]
    L += [
        f"Problem `{tun['problem']}`, case `{tun['case']}`, {tun['strides']} strides "
        f"(t = {tun['horizon_s'][0]:.4f} to {tun['horizon_s'][1]:.4f} s), variables "
        + ", ".join(
            f"{k} in [{v[0]:g}, {v[1]:g}] from {v[2]:g}" for k, v in tun["variables"].items()
        )
        + f"; limits |dbeta| <= {lim['omega_max']:g} rad/s, |tau_rw| <= {lim['tau_max']:g} N m.  "
        f"Criterion at the start values: {tun['criterion_start']:.5g}.",
        "",
        "hopper-opt, on one thread (as the black boxes, one evaluation at a time; `tune` "
        "itself evaluates its NLP's derivatives on every CPU), its second run (the first, "
        f"{_fmt(tun.get('hopper_first_run_s'), '.2f')} s, built what the cache lacked; the NLP's "
        f"derivatives: {tun.get('hopper_derivatives') or '-'}): "
        f"{tun['hopper_status']} in {tun['hopper_iterations']} iterations; IPOPT "
        f"{tun['hopper_ipopt_s']:.2f} s, total {tun['hopper_s']:.2f} s (set-up before IPOPT "
        f"{tun['hopper_setup_s']:.2f} s: initial simulation, phase plan, RK4 step count, NLP; the "
        f"answer known at {_fmt(tun.get('hopper_answer_s'), '.2f')} s, at the end of the solves and their "
        f"fine-grid checks; then the report, {_fmt(tun.get('hopper_report_s'), '.2f')} s: the re-simulation "
        "against the NLP, the return maps of both gains, the gradient); criterion "
        f"{tun['hopper_criterion']:.6g} re-simulated ({tun['hopper_objective_ocp']:.6g} in the NLP); "
        "gains "
        + ", ".join(f"{k.split('.')[-1]} = {v:.4g}" for k, v in tun["hopper_params"].items())
        + f"; verdict: {tun['hopper_message']}.  The NLP holds the limits at its nodes and inner RK4 "
        f"steps, first {100 * tun['nlp_limit_margin']:g} % below them; each solve is re-simulated on a "
        "fine grid and, while an active limit's peak is over it or more than "
        f"{LIMIT_GAP:g} below, re-solved warm with the bound scaled by limit/peak (solves: "
        + "; ".join(
            f"{r['iterations']} iterations, tau bound {r['bound_factors'].get('tau_max', math.nan):.7f} "
            f"-> peak {_fmt((r['peak_ratios'] or {}).get('tau_max'), '.7f')}, criterion "
            f"{_fmt(r['criterion_sim'], '.6g')}"
            for r in tun.get("hopper_solves") or []
        )
        + f"); the answer's |tau_rw| peaks at {_fmt(hg.get('tau_rw_peak'), '.6g')} N m on the "
        f"{1e3 * bt['problem_dt']:g} ms output grid and at {_fmt(hf.get('tau_rw_peak'), '.7g')} N m on a "
        f"{bt['check_dt']:g} s grid, |dbeta| at {_fmt(hf.get('dbeta_peak'), '.5g')} rad/s.",
        "",
        "Black box: each evaluation is an event simulation over the tuning horizon at "
        f"rtol = atol = {bt['blackbox_tol']:g} on a {bt['blackbox_dt']:g} s output grid "
        f"({bt['evaluation_s_at_blackbox_tol']:.3f} s per evaluation; {bt['evaluation_s_at_blackbox_tol_problem_dt']:.3f} s "
        f"on the problem's {1e3 * bt['problem_dt']:g} ms grid, {bt['evaluation_s_at_problem_tol']:.3f} s at the "
        f"problem's {bt['problem_tol']:g}; the criterion differs by {bt['criterion_rel_diff']:.1e} relative), "
        f"objective {tun['penalty']}.  The limits are checked on the fine grid because the torque "
        f"peaks between the samples of the {1e3 * bt['problem_dt']:g} ms grid (hopper-opt's optimum: "
        f"{_fmt(hg.get('tau_rw_peak'), '.6g')} on it, {_fmt(hf.get('tau_rw_peak'), '.6g')} in continuous time), "
        "and a search that sees only the samples learns to place the peak between them, a use of the "
        "limit the tuner is not allowed.  On the fine grid a search can still gain ~2e-6 of the "
        f"limit between samples: the `fine check` column gives every optimum's peak on a {bt['check_dt']:g} s "
        "grid (the continuous-time peak to ~1e-8) relative to the limit the optimum was given.  Best "
        "criterion: the best feasible evaluation, then re-simulated at the problem's tolerance.  time_s: "
        "when the method found its best; total: when it stopped.  hopper_time_to_match_s: when hopper-opt "
        f"had a solve within the limits whose criterion is at most the black box's best (+{MATCH_RTOL:g} "
        "relative, what the 1e-6 resolution of the limit check is worth in criterion), its "
        "fine-grid check done (the report after the solves is not counted: the black boxes' "
        "time_s is when they found their best, too).",
        "",
    ]
    L += _table(
        ["method", "limits (omega, tau)", "best_criterion", "at problem tol", "fine check: criterion / "
         "tau_rw peak (relative to its limit)", "time_s", "total [s]", "evaluations", "hopper_time_to_match_s", "speedup"],
        [[r["method"], f"{r['limits']['omega_max']:.6g}, {r['limits']['tau_max']:.6g}",
          _fmt(r["best_criterion"], ".6g"), _fmt(r["best_criterion_at_problem_tol"], ".6g"),
          _fine_cell(r),
          _fmt(r["time_s"], ".2f"), f"{r['total_s']:.1f}", str(r["evaluations"]),
          _fmt(r["hopper_time_to_match_s"], ".2f") if r["hopper_time_to_match_s"] is not None
          else f"never (its optimum {tun['hopper_criterion']:.6g} is higher)",
          _fmt(r["speedup"], ".1f")] for r in tun["blackbox"]],
    )  # fmt: skip
    L += ["", "Criterion against wall time: `bench_tuning.png`; the traces are in bench.json "
          "(`tuning.hopper_trace`: time, NLP objective, infeasibility per iteration; "
          "`tuning.blackbox[].trace`: time, best feasible criterion so far).", ""]  # fmt: skip
    diags = tun.get("diagnostics") or []
    if diags:
        L += [
            "Diagnostics (not hopper-opt configurations: `tune` with one thing changed in-process):",
            "",
        ]
        L += _table(
            ["run", "back-off", "verdict", "iterations", "total [s]", "criterion (re-simulated)",
             "gains", "fine check: tau_rw peak", "within the stated limits", "time to reach the black boxes (speedup)"],
            [[d["description"], _fmt(d.get("limit_margin"), ".3g"), d.get("message", d.get("error", "")),
              str(d.get("iterations", "-")), _fmt(d.get("total_s"), ".1f"), _fmt(d.get("criterion_sim"), ".6g"),
              ", ".join(f"{k.split('.')[-1]} = {v:.5g}" for k, v in (d.get("params") or {}).items()),
              _fmt((d.get("fine_check") or {}).get("tau_rw_peak"), ".6g"),
              str((d.get("fine_check") or {}).get("within_stated_limits")),
              ", ".join(f"{k} {_fmt(v, '.2f')} s ({_fmt((d.get('speedup') or {}).get(k), '.1f')}x)"
                        for k, v in (d.get("time_to_match_s") or {}).items())]
             for d in diags],
        )  # fmt: skip
        L += [""]
    L += ["Reading: " + _tune_reading(tun), ""]
    it = tun["hopper_ipopt_timing"]
    if it:
        L += [
            "Where hopper-opt's tuning time goes: set-up (to IPOPT's first iterate) "
            f"{tun['hopper_setup_s']:.2f} s, IPOPT {tun['hopper_ipopt_s']:.2f} s over "
            f"{len(tun.get('hopper_solves') or [1])} solves; the first solve's log "
            f"({it.get('overall_s', math.nan):.2f} s): NLP function "
            f"evaluations (CasADi) {it.get('function_evaluations_s', math.nan):.2f} s ("
            + (
                f"Lagrangian Hessian {it['hessian_s']:.2f} s, "
                if it.get("hessian_s")
                else "no Hessian: L-BFGS, "
            )
            + "constraint Jacobians "
            f"{it.get('jac_ineq_s', 0) + it.get('jac_eq_s', 0):.2f} s) and IPOPT itself "
            f"{it.get('ipopt_internal_s', math.nan):.2f} s (linear solver {it.get('linear_solver_s', math.nan):.2f} s), "
            f"after IPOPT {tun['hopper_after_ipopt_s']:.2f} s.",
            "",
        ]
    # scaling
    L += ["## 3. Scaling: hopper-opt tune against the number of strides", ""]
    L += _table(
        ["strides", "status", "wall_s (IPOPT)", "total [s]", "iterations", "per_iteration_s",
         "per iteration per stride [ms]", "variables", "constraints", "jac_nnz",
         "function evaluations [s]", "linear solver [s]"],
        [[str(r["strides"]), r["status"], f"{r['wall_s']:.2f}", f"{r['total_s']:.2f}", str(r["iterations"]),
          f"{r['per_iteration_s']:.4f}", f"{1e3 * r['per_iteration_per_stride_s']:.1f}", str(r["variables"]),
          str(r["constraints"]), str(r["jac_nnz"]),
          _fmt(r["ipopt_timing"].get("function_evaluations_s"), ".2f"),
          _fmt(r["ipopt_timing"].get("linear_solver_s"), ".2f")] for r in sca["rows"]],
    )  # fmt: skip
    L += ["", f"Least-squares slope of log(per_iteration_s) against log(strides): "
          f"{_fmt(sca['loglog_slope'], '.3f')} (1 is linear); per-iteration time per stride, last over "
          f"first: {_fmt(sca['per_stride_ratio_last_first'], '.2f')}.", ""]  # fmt: skip
    return "\n".join(L) + "\n"


def _sim_reading(data: dict[str, Any]) -> str:
    """What the simulation numbers say, in words, from the numbers."""
    sim = data["simulation_detail"]
    prof = sim["profile"]
    parts = []
    per = [s for s in prof.values() if isinstance(s, dict) and "wall_s" in s]
    erk = [s for s in per if s.get("peer") and "interpreted" in s]  # compiled erk
    if erk:
        us_h = [1e6 * s["integrator_s"] / max(1, s["steps"]) for s in erk]
        us_i = [1e6 * s["interpreted"]["integrator_s"] / max(1, s["steps"]) for s in erk]
        us_p = [1e6 * s["peer"]["wall_s"] / max(1, s["peer"]["nfev"]) * 6 for s in erk]
        parts.append(
            f"per integrator step the event simulator's compiled erk costs {min(us_h):.1f}-{max(us_h):.1f} us, "
            f"interpreted by CasADi {min(us_i):.0f}-{max(us_i):.0f} us, solve_ivp's RK45 "
            f"{min(us_p):.0f}-{max(us_p):.0f} us (Python), so on equal steps hopper-opt is "
            f"~{np.median(us_p) / np.median(us_h):.0f}x faster"
        )
        src = [s["interpreted"] for s in erk]
        rhs = [100 * i["integrator_rhs_s"] / i["wall_s"] for i in src]
        oth = [
            100 * (i["integrator_other_s"] + i["integrator_events_s"]) / i["wall_s"] for i in src
        ]
        integ = [100 * s["integrator_s"] / s["wall_s"] for s in erk]
        py = [100 * s["python_loop_s"] / s["wall_s"] for s in erk]
        gp = [100 * s["gait_planner_s"] / s["wall_s"] for s in erk]
        parts.append(
            f"interpreted, the right-hand side is {min(rhs):.0f}-{max(rhs):.0f} % of an erk run's wall "
            f"time and the integrator's own per-step work and the event functions {min(oth):.0f}-{max(oth):.0f} %; "
            f"compiled, the integrator calls are {min(integ):.0f}-{max(integ):.0f} % of the run, the "
            f"Python loop {min(py):.0f}-{max(py):.0f} % and the gait planner {min(gp):.0f}-{max(gp):.0f} %"
        )
        stiff = []
        for s in erk:
            (t_lo, n_lo), (t_hi, n_hi) = s["steps_at_loosest_tol"], s["steps_at_tightest_tol"]
            expect = (
                t_lo / t_hi
            ) ** 0.2  # accuracy-limited steps of a 5(4) pair grow like tol^(-1/5)
            if n_hi / max(1, n_lo) < 0.25 * expect:
                ros = [r for r in per if r["case"] == s["case"] and not r.get("peer")]
                cut = min(ros, key=lambda r: r["steps_at_loosest_tol"][1]) if ros else None
                stiff.append(
                    f"{s['case']} ({n_lo} -> {n_hi} erk steps from {t_lo:g} to {t_hi:g}, where accuracy "
                    f"alone would ask ~{expect:.0f}x more"
                    + (f"; {cut['steps_at_loosest_tol'][1]} steps with {cut['config']} at {t_lo:g}" if cut else "")
                    + ")")  # fmt: skip
        if stiff:
            parts.append(
                "the explicit pair's steps are set by stability, not accuracy, on "
                + "; ".join(stiff)
                + ": the stance loops are stiff (max |lambda| in the table); rosenbrock there takes "
                "steps set by accuracy, as LSODA does when it switches to BDF"
            )
        planner = [s for s in erk if s["gait_planner_s"] > 0]
        for s in planner:
            budget = s["tolerance_horizon_s"] / TARGET_REALTIME
            parts.append(
                f"{s['case']}: {TARGET_REALTIME:g}x real time allows {1e3 * budget:.1f} ms; the gait "
                f"planner alone (the apex handler, {s['gait_planner_calls']} calls, the same code in "
                f"the peer) takes {1e3 * s['gait_planner_s']:.1f} ms of the run's "
                f"{1e3 * s['wall_s']:.1f} ms, and its {s['events']} events restart the integrator "
                f"{s['integrator_calls']} times"
            )
        rows = [r for r in sim["rows"] if r.get("best_config", True) and r["speedup"] is not None]
        for case in dict.fromkeys(r["case"] for r in rows):
            rs = [r for r in rows if r["case"] == case]
            b = max(rs, key=lambda r: r["realtime_factor"] or 0)
            peers = {r["peer_method"] for r in rs if r["peer_method"]}
            parts.append(
                f"{case}: at best {b['realtime_factor']:.0f}x real time ({b['config']} at {b['tolerance']:g}, "
                f"{1e3 * b['hopper_s']:.1f} ms); its matched peers are {', '.join(sorted(peers)) or '-'}, "
                f"and {TARGET_SIM_SPEEDUP:g}x faster than them would mean "
                f"{1e3 * min(r['peer_s'] for r in rs) / TARGET_SIM_SPEEDUP:.2f} ms or less for the whole "
                "run"
            )
    return "; ".join(parts) + "."


def _fine_cell(r: dict[str, Any]) -> str:
    fc = r.get("fine_check") or {}
    if not fc.get("ok"):
        return "-"
    rel = fc["tau_rw_peak"] / r["limits"]["tau_max"] - 1
    return f"{fc['criterion']:.6g} / {fc['tau_rw_peak']:.6g} ({rel:+.1e})"


def _tune_reading(tun: dict[str, Any]) -> str:
    rows = [r for r in tun["blackbox"] if r["best_criterion"] is not None]
    hc = tun["hopper_criterion"]
    hf = tun["hopper_fine_check"]
    parts = []

    def best(limit_set):
        rs = [r for r in rows if r["limit_set"] == limit_set]
        return min(rs, key=lambda r: r["best_criterion"]) if rs else None

    stated = best("stated")
    if stated is not None:
        rel = (hc - stated["best_criterion"]) / stated["best_criterion"]
        parts.append(
            f"with the limits as stated the black boxes' best is {stated['best_criterion']:.6g} "
            f"({stated['method']}); hopper-opt's is {hc:.6g} ({rel:+.1e} relative), its torque peak "
            f"{_fmt(hf.get('tau_rw_rel'), '.7f')} of tau_max on the fine grid"
        )
    restart = next((d for d in tun.get("diagnostics") or [] if d.get("key") == "restart"
                    and d.get("criterion_sim") is not None), None)  # fmt: skip
    if restart is not None:
        parts.append(f"IPOPT started from that optimum ends at {restart['criterion_sim']:.6g} "
                     f"({restart['iterations']} iterations)")  # fmt: skip
    for d in tun.get("diagnostics") or []:
        if d.get("criterion_sim") is None or d.get("key") == "restart":
            continue
        fc = d.get("fine_check") or {}
        parts.append(
            f"{d['description']}: {d['criterion_sim']:.6g} with the torque peak at "
            f"{_fmt(fc.get('tau_rw_peak'), '.6g')} N m"
            + ("" if fc.get("within_stated_limits") else " (over tau_max in continuous time)")
            + f", tune's verdict '{d['message']}'"
        )
    feas = [t for t, f, inf in tun["hopper_trace"][1:] if inf <= FEASIBLE]
    if feas:
        parts.append(
            f"IPOPT's iterates are feasible (<= {FEASIBLE:g}) only from {feas[0]:.1f} s of its "
            f"{tun['hopper_s']:.1f} s (the initial guess aside), so any value is reached late, whereas "
            "a black-box evaluation is one event simulation ("
            + ", ".join(f"{r['per_evaluation_s']:.3f} s" for r in rows[:2])
            + ")"
        )
    return "; ".join(parts) + "."


def tuning_figure(tun: dict[str, Any], path: Path) -> None:
    """bench_tuning.png: best criterion so far against wall time [s], hopper-opt and the black boxes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .results import atomic_savefig

    fig, ax = plt.subplots(figsize=(7, 4.2))
    hi = [(t, f) for t, f, inf in tun["hopper_trace"] if inf > FEASIBLE and f > 0]
    if hi:
        ax.plot([t for t, _ in hi], [f for _, f in hi], "x", color="0.6", ms=4,
                label=f"hopper-opt, infeasible IPOPT iterates (> {FEASIBLE:g}; objective > 0 shown)")  # fmt: skip
    ht = [(t, f) for t, f, inf in tun["hopper_trace"] if inf <= FEASIBLE]
    if ht:
        ax.plot(
            [t for t, _ in ht],
            [f for _, f in ht],
            "o-",
            ms=3,
            label="hopper-opt tune (feasible IPOPT iterates)",
        )
    ax.plot(
        [tun.get("hopper_answer_s") or tun["hopper_s"]],
        [tun["hopper_criterion"]],
        "k*",
        ms=10,
        label="hopper-opt, re-simulated optimum (when known)",
    )
    for r in tun["blackbox"]:
        tr = r["trace"]
        if tr:
            ax.step([t for t, _ in tr] + [r["total_s"]], [c for _, c in tr] + [tr[-1][1]], where="post",
                    label=f"{r['method']} (best so far)")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel("criterion")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(f"Tuning {tun['case']} over {tun['strides']} strides", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path)
    plt.close(fig)


def _config_for(args) -> BenchConfig:
    name = os.environ.get("HOPPER_OPT_BENCH_CONFIG") or (
        "quick" if getattr(args, "quick", False) else "full"
    )
    if name not in CONFIGS:
        from .errors import ProblemFileError

        raise ProblemFileError(
            "HOPPER_OPT_BENCH_CONFIG", "", f"{name!r} is not one of {', '.join(CONFIGS)}"
        )
    return CONFIGS[name]


def run_bench(args, config: BenchConfig | None = None) -> int:
    """`hopper-opt bench [--quick] [--out DIR]`: see the module docstring."""
    cfg = config or _config_for(args)
    out = Path(args.out) if getattr(args, "out", None) else Path("results") / "bench"
    quiet = getattr(args, "quiet", False)

    def say(msg: str) -> None:
        if not quiet:
            print(msg, flush=True)

    cmd = "hopper-opt bench" + (" --quick" if getattr(args, "quick", False) else "")
    if getattr(args, "out", None):
        cmd += f" --out {args.out}"
    if os.environ.get("HOPPER_OPT_BENCH_CONFIG"):
        cmd = f"HOPPER_OPT_BENCH_CONFIG={os.environ['HOPPER_OPT_BENCH_CONFIG']} " + cmd
    t_all = time.perf_counter()
    machine = machine_info()
    with tempfile.TemporaryDirectory(prefix="hopper-bench-") as td:
        tmp = Path(td)
        sim = bench_simulation(cfg, say)
        runs: dict[int, dict] = {}
        tun = bench_tuning(cfg, say, tmp, runs)
        sca = bench_scaling(cfg, say, tmp, runs)
    targets = assess(sim, tun, sca)
    data = {
        "machine": machine,
        "simulation": sim["rows"],
        "tuning": tun,
        "scaling": sca["rows"],
        "command": cmd,
        "config": dataclasses.asdict(cfg),
        "targets": targets,
        "simulation_detail": sim,
        "scaling_detail": sca,
        "total_s": time.perf_counter() - t_all,
    }
    out.mkdir(parents=True, exist_ok=True)
    tuning_figure(tun, out / "bench_tuning.png")
    atomic_write_text(out / "bench.md", report_md(data))
    atomic_write_text(out / "bench.json", json_text(data))
    for a in targets:
        say(f"{'met' if a['met'] else 'MISSED'}: {a['target']}: {a['numbers']}")
    say(f"-> {out / 'bench.json'}, {out / 'bench.md'}")
    return 0
