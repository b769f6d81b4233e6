"""A small Python API for notebooks: load, simulate, tune, compare, stability, sweep.

Example (tests/unit/test_api.py runs it, from the repository's root):

>>> import hopper_opt.api as ho
>>> p = ho.load("problems/standing.yaml", case="reaction_wheel", horizon=0.5)
>>> p.simulation.horizon, p.controllers["wheel"]["k_p"]
(0.5, 40.0)
>>> sim = ho.simulate(p.with_values(k_p=60, k_d=25))
>>> sim.ok, sim.metrics["stop_reason"], sim.problem.controllers["wheel"]["k_p"]
(True, 'horizon', 60.0)
>>> traj = sim.to_frame()   # a dict of numpy columns (a pandas DataFrame if pandas is installed)
>>> len(traj["t"]) > 500, float(traj["alpha"][0])
(True, 0.0)
>>> fig, ax = sim.plot(var="alpha")
>>> t = ho.tune("problems/locomotion.yaml", strides=1, horizon=1)   # one stride: ~5 s
>>> t.status, t.ok, sorted(t.tuned)
('Solve_Succeeded', True, ['K_drag', 'k_d', 'k_i', 'k_p'])
>>> t.warnings[0][:57]   # the return map: what one stride of criterion cannot see
'the tuned gains are unstable stride to stride: spectral r'
>>> c = ho.compare("problems/locomotion.yaml", t)
>>> c.report["tuned"]["criterion"] < c.report["empirical"]["criterion"]
True
>>> print(c.table().splitlines()[0])
# locomotion / drag_pid: empirical against tuned gains
>>> s = ho.stability("problems/locomotion.yaml", tuned=t)   # its return map: ~3 s
>>> round(s.spectral_radius, 3), s.report["case"]
(1.026, 'drag_pid')

Values are given by short names (``k_p``, ``K_drag``, ``horizon``, ...: see
``short_names``) or by key path (``**{"controllers.hip.k_p": 30}``, or
``controllers__hip__k_p=30``); a value is a number (SI), a text with a unit
(``"30 deg"``) or a law name, exactly as after ``--set``.  Every bad value
raises hopper_opt.errors.ProblemFileError naming the key and what is expected.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .errors import ProblemFileError
from .problem import (
    MONOPOD_INITIAL,
    MONOPOD_PARAMETERS,
    OUTPUTS,
    PENDULUM_INITIAL,
    PENDULUM_PARAMETERS,
    SIMULATION,
    Problem,
    ProblemFile,
    load_problem,
)  # fmt: skip
from .runner import CaseResult, simulate_problem

__all__ = ["load", "simulate", "tune", "compare", "stability", "sweep", "short_names",
           "HopperProblem", "Simulation", "Tuning", "Comparison", "Stability", "Sweep"]  # fmt: skip

CRITERION_KEYS = ("w_alpha", "w_omega", "w_tau", "w_drag", "omega_max", "tau_max")


def short_names(model: str) -> dict[str, str]:
    """Short value names of a model -> their key paths (as after --set)."""
    names: dict[str, str] = {}
    if model == "monopod":
        for k in ("k_p", "k_d", "k_i", "tau_sat"):
            names[k] = f"controllers.wheel.{k}"
        names["wheel_law"] = "controllers.wheel.law"
        for k in ("law", "k_p", "k_d", "angle"):
            names[f"hip_{k}"] = f"controllers.hip.{k}"
        for k in ("apex_height", "apex_speed", "loss_gain"):
            names[k] = f"controllers.gait.{k}"
        params, init = MONOPOD_PARAMETERS, MONOPOD_INITIAL
    else:
        for k in ("k_p", "k_d", "k_w", "w_d"):
            names[k] = f"controllers.pendulum.{k}"
        names["law"] = "controllers.pendulum.law"
        names["tau_d"] = "disturbance.tau_d"
        params, init = PENDULUM_PARAMETERS, PENDULUM_INITIAL
    for k in params:
        names.setdefault(k, f"parameters.{k}")
    for k in init:
        names.setdefault(k, f"initial_state.{k}")
    for k in SIMULATION:
        names.setdefault(k, f"simulation.{k}")
    names.setdefault("stiff_modes", "simulation.stiff_modes")  # a list: not in SIMULATION's table
    for k in OUTPUTS:
        names.setdefault(k, f"outputs.{k}")
    return names


def _yaml_value(v: Any) -> str:
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, Path):
        v = str(v)
    try:
        text = yaml.safe_dump(v, default_flow_style=True, width=10**9).strip()
    except yaml.YAMLError:
        raise ProblemFileError("api", repr(v), "expected a number, a text or a mapping") from None
    if text.endswith("\n..."):
        text = text[: -len("\n...")].strip()
    return text


def _sets(model: str, values: dict[str, Any], where: str = "api") -> list[str]:
    names = short_names(model)
    out = []
    for key, v in values.items():
        path = key.replace("__", ".")
        if "." not in path:
            if path not in names:
                raise ProblemFileError(where, key, "unknown value name; the short names of a "
                                       f"{model} are {', '.join(names)}, or give a key path "
                                       "such as controllers.wheel.k_p")  # fmt: skip
            path = names[path]
        out.append(f"{path}={_yaml_value(v)}")
    return out


def _model_of(path: Path) -> str:
    """The model named in a problem file (to map short names before loading)."""
    pf = load_problem(path)
    return next(iter(pf.cases.values())).model


@dataclass(frozen=True)
class HopperProblem:
    """One case of a problem file with overrides, validated; the attributes of
    hopper_opt.problem.Problem (parameters, controllers, simulation, ...) are
    read through."""

    path: Path
    case: str
    sets: tuple[str, ...]
    problem: Problem = field(repr=False)
    file: ProblemFile = field(repr=False)
    case_given: bool = field(default=False, repr=False)

    def __getattr__(self, name: str) -> Any:
        # only for names the dataclass does not have (and never while it is built)
        if name.startswith("_") or name in (
            "path",
            "case",
            "sets",
            "problem",
            "file",
            "case_given",
        ):
            raise AttributeError(name)
        return getattr(self.problem, name)

    def with_values(self, **values: Any) -> HopperProblem:
        """A copy with more overrides (short names or key paths), validated."""
        sets = self.sets + tuple(_sets(self.problem.model, values))
        return _load(self.path, self.case, sets, self.case_given)

    def origins(self) -> dict[str, Any]:
        """Every value with its unit and origin, as ``hopper-opt show --json``."""
        from .show import resolve_origins

        return resolve_origins(self.path, self.case, list(self.sets))

    def describe(self) -> str:
        """The table of ``hopper-opt show``."""
        from .show import table_text

        return table_text(self.origins())


def _load(path: Path, case: str | None, sets: tuple[str, ...], case_given: bool) -> HopperProblem:
    pf = load_problem(path, list(sets))
    prob = pf.case(case)
    return HopperProblem(path=path, case=prob.case, sets=sets, problem=prob, file=pf,
                         case_given=case_given)  # fmt: skip


def load(path: str | Path, case: str | None = None, **overrides: Any) -> HopperProblem:
    """Load one case of a problem file (default: its first), with overrides."""
    path = Path(path)
    sets = tuple(_sets(_model_of(path), overrides)) if overrides else ()
    return _load(path, case, sets, case is not None)


def _as_problem(problem: HopperProblem | Problem | str | Path) -> Problem:
    if isinstance(problem, HopperProblem):
        return problem.problem
    if isinstance(problem, Problem):
        return problem
    return load(problem).problem


@dataclass
class Simulation:
    """A simulated case: ``metrics``, ``strides``, ``to_frame()``, ``plot()``, ``save()``."""

    result: CaseResult = field(repr=False)

    @property
    def problem(self) -> Problem:
        """The resolved problem case that was simulated."""
        return self.result.problem

    @property
    def ok(self) -> bool:
        """Whether the run reached its horizon (no fall, divergence or failure)."""
        return self.result.ok

    @property
    def metrics(self) -> dict[str, Any]:
        """The run's metrics, as metrics.json (SI units, rad)."""
        return self.result.metrics

    @property
    def strides(self) -> list[dict[str, float]]:
        """One row per stride (gait runs; empty otherwise), as strides.csv."""
        return self.result.strides

    def to_frame(self):
        """The trajectory (the columns of trajectory.csv, SI units): a pandas
        DataFrame if pandas is importable, else a dict of numpy arrays."""
        from .results import trajectory_columns

        cols, columns = trajectory_columns(self.result)
        data = {
            c: np.array(v, dtype=object if c == "phase" else float) for c, v in zip(cols, columns)
        }
        try:
            import pandas as pd
        except ImportError:
            return data
        return pd.DataFrame(data)

    def plot(self, ax=None, var: str = "alpha"):
        """One variable against time (hopper_opt.figures.VARIABLES); (fig, ax)."""
        from .figures import plot_time

        results = {self.problem.case: self.result}
        _check_plot_variable(results, var)
        return plot_time(results, var, ax=ax)

    def save(self, outdir: str | Path) -> list[Path]:
        """Write the case folder (trajectory.csv, events.csv, metrics.json, ...)."""
        from .results import check_out_dir, write_case

        check_out_dir(Path(outdir), "save")
        return write_case(self.result, Path(outdir))


def _check_plot_variable(results: dict[str, CaseResult], var: str) -> None:
    """ProblemFileError unless every run has the variable ``var`` (a monopod has no
    pendulum angle, and the other way round), naming the ones they have."""
    from .figures import VARIABLES, series

    def has(v: str) -> bool:
        try:
            for res in results.values():
                series(res, v)
        except (KeyError, ValueError, IndexError):
            return False
        return True

    if var not in VARIABLES or not has(var):
        known = [v for v in VARIABLES if has(v)]
        raise ProblemFileError("plot", str(var), f"not a variable of this run; its variables are "
                               f"{', '.join(known)}")  # fmt: skip


def simulate(problem: HopperProblem | Problem | str | Path, **values: Any) -> Simulation:
    """Simulate a case (a loaded problem, or a file's first case), with overrides."""
    if values:
        if isinstance(problem, Problem):
            raise ProblemFileError(
                "api", "simulate", "overrides need a problem from hopper_opt.api.load"
            )
        problem = (problem if isinstance(problem, HopperProblem) else load(problem)).with_values(
            **values
        )
    return Simulation(simulate_problem(_as_problem(problem)))


@dataclass
class Tuning:
    """A tuning: ``tuned`` (short names -> values), ``status``, ``ok``,
    ``report``, ``plot()`` of the IPOPT convergence, ``tuned_yaml()``."""

    outcome: Any = field(repr=False)
    source: str
    problem: HopperProblem = field(repr=False)

    @property
    def spec(self):
        """The tuning specification read from the problem file's tune section."""
        return self.outcome.spec

    @property
    def tuned(self) -> dict[str, float]:
        """The tuned values by short name (k_p, k_d, k_i, K_drag; SI units), as tuned.yaml."""
        return {n.split(".")[-1]: float(v) for n, v in self.outcome.solution.params.items()}

    @property
    def status(self) -> str:
        """IPOPT's return status of the chosen solve."""
        return self.outcome.solution.status

    @property
    def ok(self) -> bool:
        """Whether the tuning passed every check (IPOPT, limits, re-simulation, stability bound)."""
        return bool(self.outcome.ok)

    @property
    def message(self) -> str:
        """What the checks found: 'ok', or the failed checks in words."""
        return self.outcome.message

    @property
    def warnings(self) -> list[str]:
        """What holds against a tuning that is ``ok`` (e.g. gains unstable stride to stride)."""
        return list(self.outcome.warnings)

    @property
    def report(self) -> dict[str, Any]:
        """tune.json's content (hopper_opt.tune.tune_report), ``sets`` the overrides it ran
        with, ``ipopt_log`` None (no log is written)."""
        from .tune import tune_report

        return tune_report(self.outcome) | {"sets": list(self.problem.sets),
                                            "problem": self.problem.file.name}  # fmt: skip

    def simulation(self) -> Simulation:
        """The tuned gains re-simulated over the tuning horizon."""
        return Simulation(self.outcome.tuned_result)

    def tuned_yaml(self) -> str:
        """The tuned.yaml fragment (``hopper-opt simulate ... --gains``)."""
        from .tune import tuned_fragment

        return tuned_fragment(self.outcome, self.source, list(self.problem.sets))

    def save(self, path: str | Path) -> Path:
        """Write the tuned.yaml fragment (only for a successful tuning)."""
        from .results import atomic_write_text

        if not self.ok:
            raise ProblemFileError(
                str(path), "", f"not written: the tuning failed ({self.message})"
            )
        atomic_write_text(Path(path), self.tuned_yaml())
        return Path(path)

    def plot(self, axes=None):
        """IPOPT's objective and infeasibility per iteration; (fig, (ax1, ax2))."""

        from .figures import plot_convergence

        return plot_convergence(self.outcome.solution.history, self.status, axes,
                                solves=self.outcome.resim.get("limit_refinements"))  # fmt: skip


def _tune_sets(case, strides, time, criterion, ipopt, starts=None) -> list[str]:
    sets = [] if starts is None else [f"tune.starts={_yaml_value(starts)}"]
    if case is not None:
        sets.append(f"tune.case={_yaml_value(case)}")
    if strides is not None and time is not None:
        raise ProblemFileError("api", "tune", "give strides or time, not both")
    if strides is not None:
        sets.append(f"tune.horizon={_yaml_value({'strides': strides})}")
    if time is not None:
        sets.append(f"tune.horizon={_yaml_value({'time': time})}")
    for k, v in criterion.items():
        sets.append(f"tune.criterion.{k}={_yaml_value(v)}")
    for k, v in (ipopt or {}).items():
        sets.append(f"tune.ipopt.{k}={_yaml_value(v)}")
    return sets


def tune(problem: HopperProblem | str | Path, *, case: str | None = None, strides: int | None = None,
         time: float | None = None, ipopt: dict[str, Any] | None = None, verbose: bool = False,
         starts: int | None = None, jobs: int = 1, **options: Any) -> Tuning:  # fmt: skip
    """Tune the wheel gains and K_drag (hopper_opt.tune), as ``hopper-opt tune``.

    ``strides``/``time`` replace the tune section's horizon, ``starts`` its
    ``starts`` (solves from the start values and from points spread over the
    bounds; the best is kept; ``jobs`` processes solve them at once, to the same
    answer: from a script, call it under ``if __name__ == "__main__":``, since the
    worker processes import the script), ``ipopt`` adds IPOPT options, the criterion's
    keys (w_alpha, ..., omega_max, tau_max) set the criterion; other keywords are overrides of the problem (short names or
    key paths, e.g. ``horizon=1`` for the simulation horizon).  IPOPT prints
    nothing unless ``verbose``.  A failed tuning is returned (``ok`` False,
    ``message`` says why), not raised.
    """
    from .tune import parse_tune
    from .tune import tune as run
    from .workers import check_jobs

    check_jobs(jobs, "jobs")
    if isinstance(problem, HopperProblem):
        base = problem
        if case is None and problem.case_given:
            case = problem.case
    else:
        base = load(problem)
    criterion = {k: options.pop(k) for k in list(options) if k in CRITERION_KEYS}
    extra = _sets(base.problem.model, options) if options else []
    sets = base.sets + tuple(extra) + tuple(_tune_sets(case, strides, time, criterion, ipopt,
                                                       starts))  # fmt: skip
    hp = _load(base.path, case, sets, base.case_given or case is not None)
    spec = parse_tune(hp.file, str(hp.path))
    if hp.case != spec.case:
        hp = _load(base.path, spec.case, sets, True)
    if not verbose:
        spec = dataclasses.replace(spec, ipopt={"print_level": 0, "sb": "yes", **spec.ipopt})
    outcome = run(hp.file, spec, jobs=jobs)
    return Tuning(outcome=outcome, source=str(hp.path), problem=hp)


@dataclass
class Comparison:
    """Empirical against tuned gains: ``report`` (as compare.json),
    ``table()`` (markdown, as compare.md), ``to_frame()``, ``simulations``."""

    report: dict[str, Any]
    spec: Any = field(repr=False)
    simulations: dict[str, Simulation] = field(repr=False, default_factory=dict)

    def table(self) -> str:
        """The comparison as the Markdown table of comparison.md."""
        from .tune import compare_table

        return compare_table(self.report, self.spec)

    def to_frame(self):
        """The scalar metrics, one row each: a pandas DataFrame (index: metric;
        columns: empirical, tuned) if pandas is importable, else a dict of
        columns ``metric``, ``empirical``, ``tuned``."""
        e, t = self.report["empirical"], self.report["tuned"]
        keys = [k for k in e if isinstance(e[k], (int, float)) and not isinstance(e[k], bool)]
        keys = [f"gains.{k}" for k in ("k_p", "k_d", "k_i", "K_drag")] + keys

        def get(row, k):
            if k.startswith("gains."):
                return float(row["gains"][k[6:]])
            v = row.get(k)
            return float(v) if isinstance(v, (int, float)) else float("nan")

        data = {"metric": np.array(keys, dtype=object),
                "empirical": np.array([get(e, k) for k in keys]),
                "tuned": np.array([get(t, k) for k in keys])}  # fmt: skip
        try:
            import pandas as pd
        except ImportError:
            return data
        return pd.DataFrame({"empirical": data["empirical"], "tuned": data["tuned"]}, index=keys)

    def plot(self, ax=None, var: str = "alpha"):
        """One variable of both runs against time; (fig, ax)."""
        from .figures import plot_time

        results = {k: s.result for k, s in self.simulations.items()}
        _check_plot_variable(results, var)
        return plot_time(results, var, ax=ax, events=False)


def _tuned_sets(tuned: dict[str, Any]) -> list[str]:
    """The --set assignments of tuned values given by short name (k_p, k_d, k_i, K_drag);
    ProblemFileError for any other name."""
    from .tune import SHORT

    bad = [k for k in tuned if k not in SHORT]
    if bad:
        raise ProblemFileError("api", bad[0], f"unknown tuned value; expected {', '.join(SHORT)}")
    return _sets("monopod", tuned)


def _check_tuning(tuned: Tuning, base: HopperProblem, what: str) -> None:
    """ProblemFileError unless ``tuned`` succeeded, on the problem file of ``base``: its values
    are then tuned gains to ``what`` (compare, analyse) there."""
    if not tuned.ok:
        raise ProblemFileError("api", "tuned", f"the tuning did not succeed ({tuned.message}): "
                               f"its values are no tuned gains to {what}")  # fmt: skip
    if tuned.problem.file.name != base.file.name:
        raise ProblemFileError("api", "tuned", f"tuned for problem {tuned.problem.file.name!r}, "
                               f"not {base.file.name!r}")  # fmt: skip


def compare(problem: HopperProblem | str | Path, tuned: Tuning | dict | str | Path,
            case: str | None = None) -> Comparison:  # fmt: skip
    """Simulate the empirical case and the tuned gains (a Tuning, a dict of
    short names such as ``{"k_p": 80, "K_drag": 2e-4}``, or a tuned.yaml file)
    and compare them over the tuning horizon, as ``hopper-opt compare``.  With
    a Tuning of the same file, its overrides and tune options (its horizon)
    are used too."""
    from . import tune as T

    if isinstance(problem, HopperProblem):
        base = problem
    elif isinstance(tuned, Tuning) and Path(problem).resolve() == tuned.problem.path.resolve():
        base = tuned.problem
    else:
        base = load(problem)
    spec = T.parse_tune(base.file, str(base.path), tuning=False)
    if isinstance(tuned, Tuning):
        _check_tuning(tuned, base, "compare")
        if case is not None and case != tuned.spec.case:
            raise ProblemFileError(
                "api", "case", f"tuned for case {tuned.spec.case!r}, not {case!r}"
            )
        if base.path.resolve() == tuned.problem.path.resolve():
            spec = tuned.spec  # the tuning's own horizon and criterion
        gains = _sets("monopod", tuned.tuned)
        case = tuned.spec.case
    elif isinstance(tuned, dict):
        gains = _tuned_sets(tuned)
    else:
        tg = T.read_tuned(Path(tuned))  # ProblemFileError naming the file for a bad one
        case = tg.case_in(base.file, case)  # the case it was tuned for, or a clear refusal
        gains = tg.as_sets()
    case = case or spec.case
    emp = _load(base.path, case, base.sets, True)
    tun = _load(base.path, case, base.sets + tuple(gains), True)
    report, results = T.compare_report(base.file.name, case, spec, emp.problem, tun.problem)
    sims = {label: Simulation(res) for label, res in results.items()}
    return Comparison(report=report, spec=spec, simulations=sims)


@dataclass
class Stability:
    """The stride-to-stride analysis of a gait case, as ``hopper-opt stability``: ``report``
    (stability.json's keys), ``spectral_radius``, ``multipliers``, ``plot()``, ``save()``."""

    result: Any = field(repr=False)  # hopper_opt.stability.StabilityReport
    problem: Problem = field(repr=False)
    gains: str = "case"  # whose gains: "case", "tuning", "values" or the tuned file

    def __post_init__(self) -> None:
        self.result.data["gains"] = self.gains  # as the command's stability.json

    @property
    def report(self) -> dict[str, Any]:
        """What stability.json holds: the orbit, its Floquet multipliers, the FD check, ..."""
        return self.result.data

    @property
    def spectral_radius(self) -> float:
        """Largest modulus of the Floquet multipliers of the apex return map [-]."""
        return float(self.result.data["spectral_radius"])

    @property
    def multipliers(self) -> np.ndarray:
        """The Floquet multipliers (eigenvalues of dP/ds at the periodic orbit)."""
        return np.asarray(self.result.multipliers)

    def plot(self):
        """The multipliers in the complex plane with the unit circle; (fig, ax)."""
        from .stability import plot_multipliers

        return plot_multipliers(self.result)

    def save(self, outdir: str | Path) -> list[Path]:
        """Write stability.json and stability.png to ``outdir``."""
        from .results import check_out_dir
        from .stability import write_report

        check_out_dir(Path(outdir), "save")
        return write_report(self.result, Path(outdir))


def stability(problem: HopperProblem | Problem | str | Path,
              tuned: Tuning | dict | str | Path | None = None, case: str | None = None,
              **values: Any) -> Stability:  # fmt: skip
    """The apex return map of a gait case: its periodic orbit and Floquet multipliers, as
    ``hopper-opt stability``.  ``problem``: a loaded case or a problem file; ``tuned``: a
    Tuning (its case, and its overrides when ``problem`` is its file's path), a tuned.yaml
    or a dict of tuned values by short name; ``values``: overrides by short name or key
    path, applied last.  The case: ``case``, else the tuned gains', else the loaded
    problem's named case, else the command's (the tune section's case, else the only one)."""
    from . import tune as T
    from .stability import analyse, check_gait_problem, default_case

    if isinstance(problem, Problem):
        if tuned is not None or values or case is not None:
            raise ProblemFileError("api", "stability", "tuned values, overrides and case= need "
                                   "a problem from hopper_opt.api.load, or a path")  # fmt: skip
        check_gait_problem(problem)
        return Stability(analyse(problem), problem, "case")
    base = problem if isinstance(problem, HopperProblem) else load(problem)
    sets, gains, tuned_case, label = list(base.sets), [], None, "case"
    if isinstance(tuned, Tuning):
        _check_tuning(tuned, base, "analyse")
        if (
            not isinstance(problem, HopperProblem)
            and base.path.resolve() == tuned.problem.path.resolve()
        ):
            sets = list(tuned.problem.sets)  # the tuning's own overrides
        tuned_case, label = tuned.spec.case, "tuning"
        gains = _sets("monopod", tuned.tuned)
    elif isinstance(tuned, dict):
        gains, label = _tuned_sets(tuned), "values"
    elif tuned is not None:
        tg = T.read_tuned(Path(tuned))  # ProblemFileError naming the file for a bad one
        tuned_case, label = tg.case_in(base.file, case), str(tuned)
        gains = tg.as_sets()
    if case is not None and tuned_case is not None and case != tuned_case:
        raise ProblemFileError("api", "case", f"tuned for case {tuned_case!r}, not {case!r}")
    which = case or tuned_case or (base.case if base.case_given else None)
    which = which or default_case(base.file, "case=")
    sets += gains + _sets(base.problem.model, values)
    prob = _load(base.path, which, tuple(sets), True).problem
    check_gait_problem(prob)
    return Stability(analyse(prob), prob, label)


@dataclass
class Sweep:
    """A sweep, as ``hopper-opt sweep`` writes it: ``rows`` (sweep.csv, one dict per point, in
    grid order), ``summary`` (sweep.json: bounded ranges, the Pareto front, times), ``out``
    (the folder of sweep.csv, sweep.json and sweep.png)."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any] = field(repr=False)
    out: Path

    def to_frame(self):
        """The rows: a pandas DataFrame if pandas is importable, else a dict of columns."""
        cols = list(self.rows[0]) if self.rows else []
        data = {c: [r.get(c) for r in self.rows] for c in cols}
        try:
            import pandas as pd
        except ImportError:
            return data
        return pd.DataFrame(data)


def sweep(problem: str | Path, vary: str | list[str], out: str | Path, *, case: str | None = None,
          tune: bool = False, omega_max: float | str | None = None, jobs: int = 1,
          **values: Any) -> Sweep:  # fmt: skip
    """``hopper-opt sweep`` of a problem file: ``vary`` one or more ``NAME=LO:HI:N`` or
    ``NAME=v1,v2,...`` (as ``--vary``), ``out`` its folder (a sweep.csv there of the same
    sweep is resumed, as the command does), ``tune`` to tune at each point, ``omega_max`` the
    wheel-speed limit of the front, ``jobs`` processes, ``values`` overrides by short name or
    key path (as ``--set``).  ProblemFileError for bad input, before any point runs."""
    import json
    from argparse import Namespace

    from .results import check_out_dir
    from .sweep import CSV_NAME, JSON_NAME, read_table, run_sweep

    path = Path(problem)
    check_out_dir(Path(out), "out")
    args = Namespace(problem=str(path), vary=[vary] if isinstance(vary, str) else list(vary),
                     out=str(out), case=case, tune=tune, quiet=True, jobs=jobs, scheduler=None,
                     omega_max=None if omega_max is None else str(omega_max),
                     set=_sets(_model_of(path), values) if values else [])  # fmt: skip
    run_sweep(args)
    _, rows = read_table(Path(out) / CSV_NAME)
    summary = json.loads((Path(out) / JSON_NAME).read_text())
    return Sweep(rows=rows, summary=summary, out=Path(out))
