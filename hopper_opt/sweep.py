"""`hopper-opt sweep`: one case simulated (or tuned) over a grid of problem values.

A design study: each ``--vary NAME=LO:HI:N`` gives N values from LO to HI
(inclusive, linearly spaced; ``NAME=log:LO:HI:N`` spaces them geometrically,
``NAME=V1,V2,...`` lists them), several ``--vary`` give their Cartesian
product.  NAME is a short name of the model (``K_drag``, ``k_p``, ``hip_k_p``,
``horizon``, ...: hopper_opt.api.short_names) or a key path as after
``--set`` (``controllers.wheel.k_p``).  Each point is applied exactly as
``hopper-opt simulate --set KEY=VALUE`` applies it, after the case and after
the sweep's own ``--set``: the problem loader validates it and converts its
unit (``rho_0=19 cm:21 cm:3``).

The results go to ``sweep.csv``, one row per point, appended (one whole line,
flushed) as each point finishes: the varied values first (SI, written as
Python writes a float, or as whole numbers when LO and HI are whole numbers),
then the metrics.  Running the same command again resumes: points already in
``sweep.csv`` (matched on the varied values as numbers) are skipped and
a truncated last line is dropped and redone.  ``sweep.json`` records what the
rows were computed from (problem, case, mode, every other value of the case);
a ``sweep.csv`` of other columns or other values is an error, never mixed.
When every point is done ``sweep.csv`` is rewritten in grid order,
``sweep.json`` gets the summary and ``sweep.png`` the trade-off figure.

``wheel_speed_bounded`` (the drag wheel's purpose, Sec. 5.4: the wheel speed
does not grow without bound) is true when the run reached its horizon and the
wheel speed has settled, and, only when a limit is given, its peak stays within
that motor limit:

* settled: with the gait controller, the wheel speed at the last
  ``SETTLED_STRIDES`` apexes (the same phase of every stride) spans at most
  ``SETTLED_REL`` of its mean magnitude (at least ``SETTLED_FLOOR``); without
  strides, the least-squares drift over the last second (``dbeta_drift``)
  changes the speed by at most that much in that second;
* within the limit: ``dbeta_peak <= omega_max`` with ``--omega-max`` (the thesis
  gives no motor limit; without the option, or with ``--omega-max none``, no
  limit is applied and ``wheel_speed_within_limit`` is empty).

The Pareto front is the set of points (that reached their horizon with
``body_upright``: |alpha| below ``UPRIGHT`` all along) not dominated in
(``alpha_rms``, ``dbeta_peak``, ``drag_power_mean``), all to be
minimised; values within a relative ``PARETO_RTOL`` count as equal, so that
the integrator's round-off does not decide between equal designs.

With ``--tune`` the tuner (hopper_opt.tune) runs at each point and the case is
then simulated over its whole horizon with the tuned values.  A varied name
that is also a tune variable (``K_drag``, ``k_p``, ``k_d``, ``k_i``) is held
at the point's value: it is left out of the tuning and the others are tuned.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import itertools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import HopperOptError, ProblemFileError
from .problem import (
    Problem,
    ProblemFile,
    load_yaml,
    parse_set,
    problem_from_text,
    read_input,
    resolve,
)
from .units import UnitError, parse_unit, to_si
from .workers import check_jobs, default_jobs, run_pool

CSV_NAME, JSON_NAME, PNG_NAME = "sweep.csv", "sweep.json", "sweep.png"
MAX_POINTS = 10_000  # a grid larger than this is almost surely a typo
SETTLED_STRIDES = 5  # apexes compared (the gait metrics' last five strides)
SETTLED_REL = 0.01  # the settled wheel speed varies by at most 1 % ...
SETTLED_FLOOR = 1.0  # rad/s: ... of its mean magnitude, or of 1 rad/s if smaller
PARETO_OBJECTIVES = ("alpha_rms", "dbeta_peak", "drag_power_mean")
UPRIGHT = math.pi / 2  # rad: |alpha| (the pendulum: |theta - pi|) below this all along
PARETO_RTOL = 1e-6  # relative: far above the simulator's round-off (reltol 1e-10)
TIMING_COLUMNS = ("wall_time_s", "realtime_factor", "point_time_s", "tune_wall_time_s")
# key path roots a point may set (outputs are switches, not design values)
VARY_ROOTS = ("parameters", "initial_state", "controllers", "disturbance", "simulation")
TUNE_VARIABLE_OF_KEY = {
    "controllers.wheel.k_p": "k_p",
    "controllers.wheel.k_d": "k_d",
    "controllers.wheel.k_i": "k_i",
    "parameters.K_drag": "K_drag",
}

# The metric columns, in the order of runner.compute_metrics and
# GaitLoop.stride_metrics (tests/unit/test_sweep.py checks that every scalar
# metric of a run has a column).
LEAD_COLUMNS = (
    "ok", "stop_reason", "alpha_rms", "alpha_mean_abs_last_2s", "dbeta_peak", "drag_power_mean",
    "wheel_speed_bounded", "wheel_speed_settled", "wheel_speed_within_limit", "body_upright",
)  # fmt: skip
COMMON_METRICS = (
    "t_final", "alpha_final", "alpha_peak", "dbeta_final", "dbeta_drift", "strides", "events",
)  # fmt: skip
MONOPOD_METRICS = (
    "tau_rw_final", "tau_rw_peak", "tau_rw_saturated_time", "phase_final",
    "dbeta_drag_equilibrium", "energy_final",
    "drag_energy", "hip_work", "ground_pull_peak", "ground_pull_time", "toe_below_ground_peak",
)  # fmt: skip
PENDULUM_METRICS = ("tau_final", "tau_peak")
GAIT_METRICS = (
    "apex_strides", "apex_height_target", "apex_speed_target", "apex_height_last5_mean",
    "apex_speed_last5_mean", "apex_height_last5_max_rel_err", "apex_speed_last5_max_rel_err",
    "dbeta_apex_last5_1", "dbeta_apex_last5_2", "dbeta_apex_last5_3", "dbeta_apex_last5_4",
    "dbeta_apex_last5_5", "dbeta_apex_last5_growing", "dbeta_apex_last5_variation_rel",
    "dbeta_growth_per_stride", "apex_within_3pct", "clipped_commands",
)  # fmt: skip
TAIL_COLUMNS = ("wall_time_s", "realtime_factor", "point_time_s")
TUNE_COLUMNS = (
    "tune_status", "tune_ok", "tune_message", "tune_iterations", "tune_wall_time_s",
    "criterion_empirical", "criterion_tuned", "criterion_ocp", "improvement",
)  # fmt: skip

BOUNDED_DEFINITION = (
    "ok (horizon reached) and settled (with strides: the wheel speed at the last "
    f"{SETTLED_STRIDES} apexes spans <= {SETTLED_REL:g} of max(mean |dbeta_apex|, "
    f"{SETTLED_FLOOR:g} rad/s); without: |dbeta_drift| * 1 s <= {SETTLED_REL:g} of "
    f"max(mean |dbeta| over the last second, {SETTLED_FLOOR:g} rad/s)) and "
    "dbeta_peak <= omega_max (when a limit is given)"
)


def _bad(what: str, expected: str) -> ProblemFileError:
    return ProblemFileError(what, "", expected)


# --------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Axis:
    """One ``--vary``: its name (the CSV column), key path and values.

    ``values`` are SI (or whole numbers), ``texts`` the same values as written
    in sweep.csv, ``assignments`` the ``--set`` assignment of each value (with
    the unit given on the command line, so that the loader checks it).
    """

    name: str
    key: str
    values: tuple[float | int, ...]
    texts: tuple[str, ...]
    assignments: tuple[str, ...]
    spacing: str  # "linear", "log" or "list"
    unit: str = ""


_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")
_WHOLE = re.compile(r"^\s*[-+]?\d+\s*$")


def _quantity(text: str, what: str) -> tuple[float, str, bool]:
    """'1e-4', '19 cm' -> (number in its unit, unit, written as a whole number)."""
    m = _QUANTITY.match(text)
    if not m:
        raise _bad(what, f"{text.strip()!r} is not a number (with an optional unit, e.g. '19 cm')")
    number, unit = float(m.group(1)), m.group(2)
    if not math.isfinite(number):
        raise _bad(what, f"{text.strip()!r} is not a finite number")
    if unit:
        try:
            parse_unit(unit)
        except UnitError as e:
            raise _bad(what, str(e)) from None
    return number, unit, bool(_WHOLE.match(text)) and not unit


def key_path(name: str, model: str) -> str:
    """The ``--set`` key path of a varied name: a short name of the model
    (hopper_opt.api.short_names) or a key path under parameters, initial_state,
    controllers, disturbance, simulation (or tune, in a tuning sweep)."""
    from .api import short_names

    if "." in name:
        root = name.split(".")[0]
        if root not in VARY_ROOTS + ("tune",) or any(not p for p in name.split(".")):
            raise _bad(f"--vary {name}", f"a key path starts with one of {', '.join(VARY_ROOTS)} "
                       "(or tune, with --tune), e.g. controllers.wheel.k_p")  # fmt: skip
        return name
    names = short_names(model)
    if name not in names:
        raise _bad(f"--vary {name}", f"unknown name; the short names of a {model} are "
                   f"{', '.join(names)}, or give a key path such as controllers.wheel.k_p")  # fmt: skip
    return names[name]


def parse_vary(text: str, model: str) -> Axis:
    """One ``--vary`` argument -> Axis.

    Forms: ``NAME=LO:HI:N`` (N values, LO and HI included, linear),
    ``NAME=log:LO:HI:N`` (geometric; LO, HI > 0) and ``NAME=V1,V2,...``.  LO,
    HI and the V may carry a unit (the same for LO and HI); values are rounded
    to 12 significant digits (of max(|LO|, |HI|) when linear) so that they
    are written as typed (1e-4:1e-3:10 gives 0.0003, not 0.00030000000000000003).
    """
    name, eq, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    what = f"--vary {text}"
    if not eq or not name or not spec:
        raise _bad(what, "expected NAME=LO:HI:N, NAME=log:LO:HI:N or NAME=V1,V2,..., "
                   "e.g. K_drag=1e-4:1e-3:10")  # fmt: skip
    key = key_path(name, model)
    spacing = "linear"
    if spec.startswith("log:"):
        spacing, spec = "log", spec[len("log:") :]
    if ":" in spec or spacing == "log":
        parts = spec.split(":")
        if len(parts) != 3:
            raise _bad(what, "expected LO:HI:N (three fields separated by ':'), e.g. 1e-4:1e-3:10")
        (lo, lo_unit, lo_whole), (hi, hi_unit, hi_whole) = (
            _quantity(parts[0], what), _quantity(parts[1], what))  # fmt: skip
        if lo_unit != hi_unit:
            raise _bad(what, f"LO and HI must have the same unit, got {lo_unit or 'none'!r} and "
                       f"{hi_unit or 'none'!r}")  # fmt: skip
        try:
            n = int(parts[2])
        except ValueError:
            raise _bad(what, f"N = {parts[2].strip()!r} is not a whole number of points") from None
        if n < 1:
            raise _bad(what, f"N = {n}: at least one point is needed")
        if n > MAX_POINTS:
            raise _bad(what, f"N = {n} is more than the {MAX_POINTS} points allowed")
        if n == 1 and lo != hi:
            raise _bad(what, "N = 1 gives one point: write NAME=VALUE (or LO = HI)")
        if n > 1 and lo == hi:
            raise _bad(what, f"LO = HI gives {n} equal points; use N = 1 or NAME=VALUE")
        if spacing == "log":
            if not (lo > 0 and hi > 0):
                raise _bad(what, "log spacing needs LO > 0 and HI > 0")
            nums = [lo] if n == 1 else [
                float(f"{lo * (hi / lo) ** (i / (n - 1)):.12g}") for i in range(n)
            ]  # fmt: skip
        else:
            scale = max(abs(lo), abs(hi))
            digits = 11 - math.floor(math.log10(scale)) if scale > 0 else 0
            nums = [lo] if n == 1 else [round(lo + (hi - lo) * i / (n - 1), digits)
                                         for i in range(n)]  # fmt: skip
        nums[0], nums[-1] = lo, hi
        unit = lo_unit
        whole = lo_whole and hi_whole and spacing == "linear"
        whole = whole and all(float(v).is_integer() for v in nums)
        values: list[float | int] = [int(v) for v in nums] if whole else [float(v) for v in nums]
    else:
        spacing = "list"
        items = [_quantity(p, what) for p in spec.split(",")]
        units = {u for _, u, _ in items}
        if len(units) > 1:
            raise _bad(what, "the values of a list must have the same unit")
        unit = units.pop()
        values = [int(v) if w else float(v) for v, _, w in items]
        if len(set(values)) != len(values):
            raise _bad(what, "the list repeats a value")
    scale = parse_unit(unit)[0] if unit else 1.0
    si = [v if isinstance(v, int) else float(v) * scale for v in values]
    texts = tuple(str(v) if isinstance(v, int) else repr(float(v)) for v in si)
    assignments = tuple(
        f"{key}={v if isinstance(v, int) else repr(float(v))}" + (f" {unit}" if unit else "")
        for v in values
    )
    return Axis(name=name, key=key, values=tuple(si), texts=texts, assignments=assignments,
                spacing=spacing, unit=unit)  # fmt: skip


def grid(axes: list[Axis]) -> list[tuple[int, ...]]:
    """Index tuples of every point, the Cartesian product in the order the axes
    were given (the first axis varies slowest)."""
    return list(itertools.product(*[range(len(a.values)) for a in axes]))


# --------------------------------------------------------------------------- one point


@dataclass(frozen=True)
class PointTask:
    """Everything a worker needs to compute one point (plain data: CasADi
    objects do not pickle, so the worker builds its own problem)."""

    index: int  # position in the grid
    key: tuple[str, ...]  # the varied values as written in sweep.csv
    source: str  # the problem file's name, for messages
    text: str  # the problem file's text (workers need no shared file system)
    case: str
    sets: tuple[str, ...]  # the sweep's --set, then the point's assignments
    mode: str  # "simulate" or "tune"
    held: tuple[str, ...] = ()  # tune variables held at the point's value
    omega_max: float | None = None  # rad/s, the wheel-speed limit of wheel_speed_bounded


def settled_from_apexes(dbeta_apex: list[float]) -> bool:
    """Whether the wheel speed at the last SETTLED_STRIDES apexes [rad/s] spans
    at most SETTLED_REL of max(their mean magnitude, SETTLED_FLOOR)."""
    w = np.asarray(dbeta_apex[-SETTLED_STRIDES:], dtype=float)
    if w.size < SETTLED_STRIDES or not np.all(np.isfinite(w)):
        return False
    return bool(np.ptp(w) <= SETTLED_REL * max(float(np.mean(np.abs(w))), SETTLED_FLOOR))


def settled_from_drift(drift: float, mean_abs: float, window: float = 1.0) -> bool:
    """Whether a wheel-speed drift [rad/s^2] changes the speed over ``window``
    [s] by at most SETTLED_REL of max(the mean |dbeta| there [rad/s], SETTLED_FLOOR)."""
    if not (math.isfinite(drift) and math.isfinite(mean_abs)):
        return False
    return abs(drift) * window <= SETTLED_REL * max(mean_abs, SETTLED_FLOOR)


def metric_columns(problem: Problem) -> tuple[str, ...]:
    """The metric columns of a simulated point of this problem (after the varied ones)."""
    cols = LEAD_COLUMNS + COMMON_METRICS
    cols += MONOPOD_METRICS if problem.model == "monopod" else PENDULUM_METRICS
    if problem.model == "monopod" and problem.controllers["hip"]["law"] == "gait":
        cols += GAIT_METRICS
    return cols + TAIL_COLUMNS


def tune_columns(problem: Problem, variables: list[str]) -> tuple[str, ...]:
    """The columns of a tuned point: the tuning, the tuned values
    (``tuned_<name>``, held ones at the point's value), then the metrics of the
    tuned case simulated over its horizon."""
    sim = metric_columns(problem)
    return sim[:2] + TUNE_COLUMNS + tuple(f"tuned_{v}" for v in variables) + sim[2:]


def point_row(res, omega_max: float | None) -> dict[str, Any]:
    """The metric columns of a simulated case (a runner.CaseResult): its
    metrics, the mean drag power E_drag / t_final [W] and the bounded-wheel-
    speed verdict (module docstring)."""
    m = dict(res.metrics)
    row: dict[str, Any] = {k: v for k, v in m.items() if not isinstance(v, (dict, list))}
    apex = m.get("dbeta_apex_last5")
    for i in range(SETTLED_STRIDES):
        row[f"dbeta_apex_last5_{i + 1}"] = apex[i] if apex and i < len(apex) else None
    t_final = m["t_final"]
    if "drag_energy" in m:
        row["drag_power_mean"] = m["drag_energy"] / t_final if t_final > 0 else None
    if res.strides:
        settled = settled_from_apexes([s["dbeta_apex"] for s in res.strides])
    else:
        run = res.run
        last = ~run.is_event & (run.t >= run.t[-1] - 1.0)
        mean_abs = float(np.mean(np.abs(run.column("dbeta")[last])))
        settled = t_final >= 1.0 and settled_from_drift(m["dbeta_drift"], mean_abs)
    within = None if omega_max is None else bool(m["dbeta_peak"] <= omega_max)
    row["wheel_speed_settled"] = bool(m["ok"] and settled)
    row["wheel_speed_within_limit"] = within
    row["wheel_speed_bounded"] = bool(m["ok"] and settled and within is not False)
    # the body (the pendulum) within 90 degrees of upright all along: a run that tumbles, as
    # the thesis's no-wheel baselines do, is no design however low its other objectives
    row["body_upright"] = bool(m["alpha_peak"] < UPRIGHT)
    return row


def run_point(task: PointTask) -> dict[str, Any]:
    """Compute one point (in a worker process, a Dask worker or in-process):
    load the case with the point's values, simulate it (or tune, then simulate
    the tuned values over the horizon); returns the row's values by column.
    A tuning that fails gives a row with ``ok`` false and the reason."""
    from .runner import simulate_problem, uninterrupted

    t_start = time.perf_counter()
    pf = resolve(load_yaml(task.text, task.source), task.source, parse_set(list(task.sets)))
    prob = pf.cases[task.case]
    row: dict[str, Any] = {}
    if task.mode == "tune":
        row = _tune_point(pf, task)
        overrides = row.pop("_overrides", None)
        if overrides is not None:
            res = uninterrupted(simulate_problem(prob, overrides=overrides))
            sim = point_row(res, task.omega_max)
            sim["ok"] = bool(sim["ok"] and row["tune_ok"])
            if not row["tune_ok"] and res.ok:  # the tuned values ran, the tuning did not succeed
                sim["stop_reason"] = f"tuning failed: {row['tune_message']}"
            row = sim | row | {"ok": sim["ok"]}
    else:
        res = uninterrupted(simulate_problem(prob))
        row = point_row(res, task.omega_max)
    row["point_time_s"] = time.perf_counter() - t_start
    return row


def _tune_spec(pf: ProblemFile, src: str, case: str, held: tuple[str, ...]):
    """The tune section of a loaded problem for ``case`` with the held variables
    left out (so that their bounds do not constrain the swept value)."""
    from .tune import parse_tune

    raw = copy.deepcopy(pf.cases[case].tune)
    if isinstance(raw, dict):
        raw["case"] = case
        if isinstance(raw.get("variables"), dict):
            raw["variables"] = {k: v for k, v in raw["variables"].items() if k not in held}
    cases = {n: dataclasses.replace(p, tune=raw) for n, p in pf.cases.items()}
    return parse_tune(dataclasses.replace(pf, cases=cases), src)


def _tune_point(pf: ProblemFile, task: PointTask) -> dict[str, Any]:
    from .tune import SHORT, tune

    prob = pf.cases[task.case]
    spec = _tune_spec(pf, task.source, task.case, task.held)
    spec = dataclasses.replace(spec, ipopt={"print_level": 0, "sb": "yes", **spec.ipopt})
    names = [k for k in (prob.tune or {}).get("variables", {})]
    row: dict[str, Any] = {}
    for n in names:  # held ones at the point's value, the others once tuned
        row[f"tuned_{n}"] = (prob.parameters["K_drag"] if n == "K_drag"
                             else prob.controllers["wheel"][n])  # fmt: skip
    t0 = time.perf_counter()
    try:
        out = tune(pf, spec, threads=1)  # the points themselves run on the CPUs
    except HopperOptError as e:
        row.update({"ok": False, "stop_reason": f"tuning failed: {e}", "tune_status": "failed",
                    "tune_ok": False, "tune_message": str(e),
                    "tune_wall_time_s": time.perf_counter() - t0})  # fmt: skip
        for n in names:
            if n not in task.held:
                row[f"tuned_{n}"] = None
        return row
    sol = out.solution
    for n in names:
        long = SHORT[n]
        if long in sol.params:
            row[f"tuned_{n}"] = float(sol.params[long])
    crit_emp = out.empirical["criterion"]
    crit_tuned = out.resim["criterion_sim"]
    row.update({
        "tune_status": sol.status, "tune_ok": bool(out.ok), "tune_message": out.message,
        "tune_iterations": sol.iterations, "tune_wall_time_s": time.perf_counter() - t0,
        "criterion_empirical": crit_emp, "criterion_tuned": crit_tuned,
        "criterion_ocp": sol.objective,
        "improvement": 1 - crit_tuned / crit_emp if crit_emp else None,
        "_overrides": {k: float(v) for k, v in sol.params.items()},
    })  # fmt: skip
    return row


# --------------------------------------------------------------------------- sweep.csv


def format_value(v: Any) -> str:
    """A CSV cell: floats as Python writes them (round-trip exact), nan as
    'nan', booleans as true/false, None as empty."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if math.isfinite(float(v)) else "nan"
    return " ".join(str(v).split())  # one line


def csv_line(values: list[str]) -> str:
    """One CSV line (with its newline) of already formatted cells."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def point_key(texts) -> tuple:
    """The identity of a point: its varied values as numbers, so that a row written 20 by
    one grid is the point 20.0 of another (a cell that is not a number stays its text)."""
    out = []
    for t in texts:
        try:
            out.append(float(t))
        except ValueError:
            out.append(t)
    return tuple(out)


@dataclass
class Existing:
    """What an earlier run left in sweep.csv: the data lines by their varied
    values (point_key), in file order, and whether a truncated line was dropped."""

    lines: dict[tuple, str]
    truncated: bool
    size_ok: int  # bytes of the file up to the last complete line


def read_existing(path: Path, columns: tuple[str, ...], n_varied: int) -> Existing | None:
    """Read an earlier sweep.csv for resuming; None if there is none.

    A last line without its newline (the run was killed while writing) is
    dropped.  A header other than ``columns`` is a ProblemFileError that says
    what to do; so is a complete line with the wrong number of fields.
    """
    path = Path(path)
    if not path.exists():
        return None
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise _bad(str(path), "is not a sweep.csv (not UTF-8 text); give another --out or "
                   "delete it") from None  # fmt: skip
    end = text.rfind("\n") + 1
    truncated = end < len(text)
    complete = text[:end]
    lines = complete.splitlines(keepends=True)
    if not lines:
        return Existing({}, truncated, 0)
    header = next(csv.reader([lines[0]]))
    if tuple(header) != tuple(columns):
        j = next((j for j, (a, b) in enumerate(zip(header, columns)) if a != b),
                 min(len(header), len(columns)))  # fmt: skip
        there = repr(header[j]) if j < len(header) else "missing"
        here = repr(columns[j]) if j < len(columns) else "none"
        raise _bad(str(path), f"holds a sweep with other columns (column {j + 1} is {there} "
                   f"there, {here} in this command's; the varied values are "
                   f"{', '.join(columns[:n_varied])}): give another --out or delete the file")  # fmt: skip
    rows: dict[tuple, str] = {}
    for i, line in enumerate(lines[1:], start=2):
        cells = next(csv.reader([line]))
        if len(cells) != len(columns):
            raise _bad(f"{path}:{i}", f"has {len(cells)} fields, expected {len(columns)}: delete "
                       "that line (it is redone) or the file")  # fmt: skip
        rows.setdefault(point_key(cells[:n_varied]), line)
    return Existing(rows, truncated, len(complete.encode("utf-8")))


def parse_cell(text: str) -> Any:
    """A sweep.csv cell back to a value: '' -> None, true/false -> bool,
    numbers -> float, anything else the text."""
    if text == "":
        return None
    if text in ("true", "false"):
        return text == "true"
    try:
        return float(text)
    except ValueError:
        return text


def read_table(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """sweep.csv as its columns and rows of parsed cells (parse_cell)."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        cols = next(reader)
        return cols, [dict(zip(cols, (parse_cell(c) for c in r))) for r in reader]


# --------------------------------------------------------------------------- summary


def pareto_front(points: np.ndarray, rtol: float = PARETO_RTOL) -> list[int]:
    """Indices of the non-dominated rows of ``points`` (n x k, every objective
    minimised).  a dominates b when a is no worse in every objective and better
    in one, 'worse' and 'better' beyond rtol*max(|a_i|, |b_i|)."""
    pts = np.asarray(points, dtype=float)
    n = pts.shape[0]
    front = []
    for j in range(n):
        dominated = False
        for i in range(n):
            if i == j:
                continue
            tol = rtol * np.maximum(np.abs(pts[i]), np.abs(pts[j]))
            if np.all(pts[i] <= pts[j] + tol) and np.any(pts[i] < pts[j] - tol):
                dominated = True
                break
        if not dominated:
            front.append(j)
    return front


def _runs(flags: list[bool]) -> list[tuple[int, int]]:
    out, start = [], None
    for i, f in enumerate(flags + [False]):
        if f and start is None:
            start = i
        if not f and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def summarise(axes: list[Axis], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The bounded range(s) and the Pareto front of the rows of a finished
    sweep (rows in grid order, parsed cells)."""
    names = [a.name for a in axes]
    bounded = [bool(r.get("wheel_speed_bounded")) for r in rows]
    out: dict[str, Any] = {"bounded": {"definition": BOUNDED_DEFINITION,
                                       "count": int(sum(bounded)),
                                       "indices": [i for i, b in enumerate(bounded) if b]}}  # fmt: skip
    if len(axes) == 1:  # contiguous in value, whatever order a list gave the values in
        by_value = sorted(range(len(rows)), key=lambda i: rows[i][names[0]])
        vals = [rows[i][names[0]] for i in by_value]
        runs = _runs([bounded[i] for i in by_value])
        out["bounded"]["ranges"] = [[vals[a], vals[b]] for a, b in runs]
        out["bounded"]["contiguous"] = len(out["bounded"]["ranges"]) <= 1
    else:
        out["bounded"]["ranges"] = {
            n: ([min(r[n] for r, b in zip(rows, bounded) if b),
                 max(r[n] for r, b in zip(rows, bounded) if b)] if any(bounded) else [])
            for n in names
        }  # fmt: skip

    def value(r: dict, o: str) -> bool:
        return isinstance(r.get(o), float) and math.isfinite(r[o])

    # the objectives the model has (the pendulum has no drag power), then the rows with them
    objectives = [o for o in PARETO_OBJECTIVES if any(r.get("ok") and value(r, o) for r in rows)]
    usable = [
        i
        for i, r in enumerate(rows)
        if objectives
        and r.get("ok")
        and r.get("body_upright") is not False
        and all(value(r, o) for o in objectives)
    ]
    front = []
    if usable:
        pts = np.array([[rows[i][o] for o in objectives] for i in usable])
        front = [usable[k] for k in pareto_front(pts)]
    out["pareto"] = {
        "objectives": objectives, "rtol": PARETO_RTOL, "indices": front,
        "points": [{n: rows[i][n] for n in names} for i in front],
        "conflict": len(front) > 1,
    }  # fmt: skip
    fb = [i for i in usable if bounded[i]]
    if fb:
        pts = np.array([[rows[i][o] for o in objectives] for i in fb])
        fb = [fb[k] for k in pareto_front(pts)]
    out["pareto"]["bounded_indices"] = fb  # the front among the bounded points
    t = [r["point_time_s"] for r in rows if isinstance(r.get("point_time_s"), float)]
    if t:
        out["point_time_s"] = {"mean": float(np.mean(t)), "min": float(np.min(t)),
                               "max": float(np.max(t)), "sum": float(np.sum(t))}  # fmt: skip
    return out


# --------------------------------------------------------------------------- figure


MARKER_PT = 2.8  # radius [pt] of a trade-off marker (s = 30 pt^2)
RING_PT = 6.3  # radius [pt] of the Pareto front's ring (ms = 11, edge 1.5)
LABEL_PT = 6  # font size of the trade-off labels


def _label_where_free(ax, xy: np.ndarray, texts: list[str], order: list[int],
                      radii: np.ndarray, always: int = 0) -> list[int]:  # fmt: skip
    """Label the points xy (data coordinates) of ``ax``, taken in ``order``, each where
    its text overlaps no marker (a disc of ``radii`` [pt] about each point, its own
    included), no label placed before it and nothing outside the axes: beside the point
    up-right, down-right, up-left or down-left, the first that is free; else it stays
    unlabelled, but for the first ``always`` of the order, which take the first place
    inside the axes that no label holds, over a neighbouring marker if need be.  Decided
    on the drawn figure, after its layout.  Returns the labelled."""
    fig = ax.figure
    renderer = fig.canvas.get_renderer()
    pt = fig.dpi / 72.0  # pixels per point
    centres = ax.transData.transform(xy)
    r_px = np.asarray(radii, float) * pt
    frame = ax.get_window_extent(renderer)

    def place(i: int, sx: int, sy: int):
        gap = radii[i] / math.sqrt(2.0) + 1.0  # the label's corner 1 pt off its own marker
        ann = ax.annotate(texts[i], xy[i], xytext=(sx * gap, sy * gap),
                          textcoords="offset points", fontsize=LABEL_PT,
                          ha="left" if sx > 0 else "right", va="bottom" if sy > 0 else "top")  # fmt: skip
        return ann, ann.get_window_extent(renderer)

    boxes, kept = [], []
    for n, i in enumerate(order):
        spot = None
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            ann, bb = place(i, sx, sy)
            inside = (bb.x0 >= frame.x0 and bb.x1 <= frame.x1
                      and bb.y0 >= frame.y0 and bb.y1 <= frame.y1)  # fmt: skip
            apart = not any(bb.overlaps(o) for o in boxes)
            # distance from each marker's centre to the box
            dx = np.maximum(0.0, np.maximum(bb.x0 - centres[:, 0], centres[:, 0] - bb.x1))
            dy = np.maximum(0.0, np.maximum(bb.y0 - centres[:, 1], centres[:, 1] - bb.y1))
            ann.remove()
            if inside and apart and np.all(np.hypot(dx, dy) > r_px):
                spot = (sx, sy)
                break
            if n < always and inside and apart and spot is None:
                spot = (sx, sy)
        if spot is not None:
            boxes.append(place(i, *spot)[1])
            kept.append(i)
    return kept


def plot_sweep(
    axes: list[Axis],
    rows: list[dict[str, Any]],
    summary: dict[str, Any],
    title: str,
    omega_max: float | None,
    mode: str = "simulate",
):
    """The trade-off figure: body attitude error, peak wheel speed and mean drag
    power against the first varied value (one line per combination of the
    others), the bounded range shaded (filled markers: bounded), the Pareto
    front ringed, and peak wheel speed against drag power.  Returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_axis = axes[0]
    xname = x_axis.name
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(tuple(r[a.name] for a in axes[1:]), []).append(i)
    nrow = 3 if mode == "tune" else 2
    fig, ax = plt.subplots(nrow, 2, figsize=(10, 3.3 * nrow))
    ax = ax.ravel()
    panels = [
        (ax[0], ("alpha_rms", "alpha_mean_abs_last_2s"), "body angle error [rad]"),
        (ax[1], ("dbeta_peak",), r"peak wheel speed $|\dot\beta|_{max}$ [rad/s]"),
        (ax[2], ("drag_power_mean",), "mean drag power [W]"),
    ]
    front = set(summary["pareto"]["indices"])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]

    def num(i, c):
        v = rows[i].get(c)
        return v if isinstance(v, float) and rows[i].get("ok") else math.nan

    for pax, cols, ylabel in panels:
        for g, (gkey, idx) in enumerate(groups.items()):
            label_g = ", ".join(f"{a.name}={v:g}" for a, v in zip(axes[1:], gkey))
            for c, col in enumerate(cols):
                xs = np.array([rows[i][xname] for i in idx], dtype=float)
                ys = np.array([num(i, col) for i in idx])
                color = colors[g % len(colors)]  # one colour per group, one line style per metric
                lab = col + (f" ({label_g})" if label_g else "")
                pax.plot(xs, ys, ("-", "--")[c % 2], color=color, lw=1, label=lab)
                b = np.array([bool(rows[i].get("wheel_speed_bounded")) for i in idx])
                pax.plot(xs[b], ys[b], "o", color=color, ms=5)
                pax.plot(xs[~b], ys[~b], "o", mfc="none", color=color, ms=5)
                fr = np.array([i in front for i in idx])
                pax.plot(xs[fr], ys[fr], "o", mfc="none", mec="k", ms=11, mew=1.5)
        pax.set_xlabel(f"{xname}" + (f" [SI; given in {x_axis.unit}]" if x_axis.unit else ""))
        pax.set_ylabel(ylabel)
        pax.grid(alpha=0.3)
        if x_axis.spacing == "log":
            pax.set_xscale("log")
    if omega_max is not None:
        ax[1].axhline(omega_max, color="tab:red", ls="--", lw=1,
                      label=f"omega_max = {omega_max:g} rad/s")  # fmt: skip
    if len(axes) == 1:
        xs = [r[xname] for r in rows]
        for a, b in summary["bounded"]["ranges"]:
            for pax, _, _ in panels:
                lo, hi = (a, b) if a != b else (a * 0.98 if a else -1e-12, b * 1.02 if b else 1e-12)
                pax.axvspan(lo, hi, color="tab:green", alpha=0.12, lw=0)
        if summary["bounded"]["ranges"]:
            ax[0].plot([], [], "s", color="tab:green", alpha=0.3, label="wheel speed bounded")
        del xs
    ax[0].plot([], [], "o", mfc="none", mec="k", ms=11, mew=1.5, label="Pareto front")
    for pax, _, _ in panels:
        pax.legend(fontsize=7)
    # peak wheel speed against drag power, colour = attitude error
    tr = ax[3]
    ok = [i for i, r in enumerate(rows) if r.get("ok")
          and all(isinstance(r.get(c), float) for c in PARETO_OBJECTIVES)]  # fmt: skip
    trade_title = "trade-off (labels: " + ", ".join(a.name for a in axes) + ", where they fit)"
    if ok:
        alpha = np.array([rows[i]["alpha_rms"] for i in ok])
        px = [rows[i]["drag_power_mean"] for i in ok]
        py = [rows[i]["dbeta_peak"] for i in ok]
        if np.ptp(alpha) <= PARETO_RTOL * np.max(np.abs(alpha)):
            # one attitude error for every point: a colour scale would show round-off
            tr.scatter(px, py, color="tab:blue", s=30, zorder=3)
            trade_title += f"\nalpha_rms = {alpha[0]:.4g} rad at every point"
        else:
            sc = tr.scatter(px, py, c=alpha, cmap="viridis", s=30, zorder=3)
            cb = fig.colorbar(sc, ax=tr, label="alpha_rms [rad]")
            cb.formatter.set_useOffset(False)
            cb.update_ticks()
        fr = sorted(front, key=lambda i: rows[i]["drag_power_mean"])
        tr.plot([rows[i]["drag_power_mean"] for i in fr], [rows[i]["dbeta_peak"] for i in fr],
                "o-", mfc="none", mec="k", color="k", ms=11, mew=1.5, lw=1, label="Pareto front")  # fmt: skip
        # labelled once the layout is known: the front first, then along the sweep
        order = sorted(range(len(ok)), key=lambda k: (ok[k] not in front, k))
        labels = (np.column_stack([px, py]),
                  [", ".join(f"{rows[i][a.name]:.3g}" for a in axes) for i in ok], order,
                  np.array([RING_PT if i in front else MARKER_PT for i in ok]),
                  len(front & set(ok)))  # fmt: skip
        tr.legend(fontsize=7)
    tr.margins(0.1)  # room beside the outer points (the front's) for their labels
    tr.set_xlabel("mean drag power [W]")
    tr.set_ylabel("peak wheel speed [rad/s]")
    tr.set_title(trade_title, fontsize=9)
    tr.grid(alpha=0.3)
    if mode == "tune":
        cx, gx = ax[4], ax[5]
        idx = next(iter(groups.values()))  # the first group only: the panels stay readable
        xs = [rows[i][xname] for i in idx]
        for col, ls in (("criterion_empirical", "--"), ("criterion_tuned", "-")):
            cx.plot(xs, [num(i, col) for i in idx], ls, marker="o", ms=4, label=col)
        for col in [c for c in rows[0] if c.startswith("tuned_")]:
            gx.plot(xs, [rows[i].get(col) if isinstance(rows[i].get(col), float) else math.nan
                         for i in idx], marker="o", ms=4, label=col)  # fmt: skip
        cx.set_ylabel("tuning criterion")
        gx.set_ylabel("tuned value (SI)")
        gx.set_yscale("log")
        for pax in (cx, gx):
            pax.set_xlabel(xname)
            pax.grid(alpha=0.3)
            pax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if ok:
        _label_where_free(tr, *labels)
    return fig


# --------------------------------------------------------------------------- the command


@dataclass(frozen=True)
class SweepPlan:
    """A validated sweep: the points to compute and where they go."""

    source: str
    text: str
    problem: str
    case: str
    mode: str
    sets: tuple[str, ...]
    axes: tuple[Axis, ...]
    columns: tuple[str, ...]
    held: tuple[str, ...]
    omega_max: float | None
    omega_max_origin: str
    fixed_values: dict[str, Any]
    out: Path

    @property
    def identity(self) -> dict[str, Any]:
        """What the rows are computed from (compared when resuming)."""
        return {"problem": self.problem, "case": self.case, "mode": self.mode,
                "omega_max": self.omega_max, "values": self.fixed_values}  # fmt: skip


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        for k, v in obj.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: obj}


def case_values(prob: Problem, mode: str, drop: list[str]) -> dict[str, Any]:
    """Every resolved value of a case by key path (SI), the keys in ``drop``
    (the varied ones) and those under them left out; with the tune section in
    a tuning sweep."""
    vals = {
        "model": prob.model,
        "initial_state.phase": prob.initial_phase,
        **_flatten({"parameters": prob.parameters, "initial_state": prob.initial_state,
                    "controllers": prob.controllers, "disturbance": prob.disturbance,
                    "simulation": dataclasses.asdict(prob.simulation)}),
    }  # fmt: skip
    if mode == "tune":
        vals.update(_flatten({"tune": prob.tune or {}}))
    vals = {k: v for k, v in vals.items()
            if not any(k == d or k.startswith(d + ".") for d in drop)}  # fmt: skip
    return json.loads(json.dumps(vals, default=str))


def _default_case(cases: dict, tune: Any) -> str | None:
    """The case a command without --case works on: the tune section's case if it names one
    of ``cases``, else the only case; None if neither says."""
    tcase = tune.get("case") if isinstance(tune, dict) else None
    if isinstance(tcase, str) and tcase in cases:
        return tcase
    only = next(iter(cases)) if len(cases) == 1 else None
    return only if isinstance(only, str) else None


def _choose_case(pf: ProblemFile, case: str | None) -> str:
    if case is not None:
        return pf.case(case).case
    chosen = _default_case(pf.cases, next(iter(pf.cases.values())).tune)
    if chosen is not None:
        return chosen
    raise _bad(pf.source, f"has {len(pf.cases)} cases and no tune.case: give --case, one of "
               f"{', '.join(pf.cases)}")  # fmt: skip


def _case_of_text(text: str, src: str) -> str | None:
    """The case a sweep without --case works on, as the file's text gives it (the rule of
    :func:`_choose_case` on the raw document), so that an error every case shares is named
    in it; None if the text does not say (the loader's error about the file then comes
    first)."""
    try:
        data = load_yaml(text, src)
    except ProblemFileError:
        return None
    cases = data.get("cases") if isinstance(data, dict) else None
    return _default_case(cases, data.get("tune")) if isinstance(cases, dict) else None


def plan_sweep(args) -> SweepPlan:
    """Validate a sweep command completely (nothing is written): the problem,
    the case, every --vary, every point through the loader (and the tuner's
    section with --tune), the options and an earlier sweep.csv in --out."""
    path = Path(args.problem)
    sets = list(getattr(args, "set", None) or [])
    from .tune import check_tune_section

    src = str(path)
    text = read_input(path)  # read once: the points and the workers use what was validated
    pf = problem_from_text(text, src, sets,
                           case=getattr(args, "case", None) or _case_of_text(text, src))  # fmt: skip
    check_tune_section(pf, src, sets)
    case = _choose_case(pf, getattr(args, "case", None))
    prob = pf.cases[case]
    mode = "tune" if getattr(args, "tune", False) else "simulate"
    if not args.vary:
        raise _bad("--vary", "give at least one NAME=LO:HI:N, e.g. K_drag=1e-4:1e-3:10")
    axes = [parse_vary(v, prob.model) for v in args.vary]
    seen: dict[str, str] = {}
    fixed_keys = {s.partition("=")[0].strip() for s in sets}
    for a in axes:
        if a.key in seen:
            raise _bad(f"--vary {a.name}", f"varies {a.key}, as --vary {seen[a.key]} does")
        seen[a.key] = a.name
        if a.key in fixed_keys:
            raise _bad(f"--vary {a.name}", f"{a.key} is also given by --set; give it once")
        if a.key.startswith("tune.") and mode != "tune":
            raise _bad(f"--vary {a.name}", "a tune value changes nothing without --tune")
    points = grid(axes)
    if len(points) > MAX_POINTS:
        raise _bad("--vary", f"the grid has {len(points)} points; at most {MAX_POINTS} are allowed")
    held: tuple[str, ...] = ()
    names: list[str] = []
    if mode == "tune":
        if prob.model != "monopod" or not isinstance(prob.tune, dict):
            raise _bad(src, "--tune needs a monopod problem with a tune section")
        names = [k for k in (prob.tune.get("variables") or {})]
        held = tuple(TUNE_VARIABLE_OF_KEY[a.key] for a in axes
                     if TUNE_VARIABLE_OF_KEY.get(a.key) in names)  # fmt: skip
        if names and set(names) <= set(held):
            raise _bad("--vary", f"every tune variable ({', '.join(names)}) is varied: nothing "
                       "is left to tune (simulate instead, without --tune)")  # fmt: skip
    data = load_yaml(text, src)
    for p in points:
        point_sets = [axes[k].assignments[i] for k, i in enumerate(p)]
        try:
            ppf = resolve(copy.deepcopy(data), src, parse_set(sets + point_sets), case)
            if mode == "tune":
                _tune_spec(ppf, src, case, held)
        except ProblemFileError as e:
            at = ", ".join(f"{axes[k].name}={axes[k].texts[i]}" for k, i in enumerate(p))
            raise _bad(f"--vary {at}", str(e)) from None
    omega_max, origin = None, "none"
    given = getattr(args, "omega_max", None)
    if given is not None and str(given).strip().lower() == "none":
        origin = "--omega-max none"
    elif given is not None:
        try:
            omega_max = to_si(str(given), "rad/s")
        except UnitError as e:
            raise _bad("--omega-max", f"{e} (a speed, e.g. 300 or '3000 rpm')") from None
        if not (math.isfinite(omega_max) and omega_max > 0):
            raise _bad("--omega-max", "must be a positive speed")
        origin = "--omega-max"
    jobs = getattr(args, "jobs", None)
    if jobs is not None:
        check_jobs(jobs)
    if getattr(args, "scheduler", None):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise _bad("--scheduler", "needs dask.distributed: pip install 'hopper-opt[dask]' "
                       "(or pip install distributed)") from None  # fmt: skip
    cols = tune_columns(prob, names) if mode == "tune" else metric_columns(prob)
    columns = tuple(a.name for a in axes) + cols
    out = Path(args.out) if getattr(args, "out", None) else Path("results") / pf.name / "sweep"
    from .results import check_out_dir

    check_out_dir(
        out, "--out" if getattr(args, "out", None) else "output folder"
    )  # before any point runs
    plan = SweepPlan(source=src, text=text, problem=pf.name, case=case, mode=mode,
                     sets=tuple(sets), axes=tuple(axes), columns=columns, held=held,
                     omega_max=omega_max, omega_max_origin=origin,
                     fixed_values=case_values(prob, mode, [a.key for a in axes]), out=out)  # fmt: skip
    _check_resume(plan)
    return plan


def _check_resume(plan: SweepPlan) -> Existing | None:
    """The rows an earlier run of this sweep left in --out, checked to be of this sweep (its
    problem, case, mode, limit, columns and values); None if there is no sweep.csv."""
    csv_path = plan.out / CSV_NAME
    meta_path = plan.out / JSON_NAME
    if not csv_path.exists():
        return None
    theirs = None
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            theirs = meta["identity"]
            if not isinstance(theirs, dict):
                raise TypeError
        except (OSError, ValueError, KeyError, TypeError):
            raise _bad(str(meta_path), f"cannot be read as a sweep summary, so the rows of "
                       f"{csv_path} cannot be checked: give another --out or delete both") from None  # fmt: skip
        mine = plan.identity
        # what the sweep is first: another mode also has other columns, and says so here
        for k in ("problem", "case", "mode", "omega_max"):
            if theirs.get(k) != mine[k]:
                raise _bad(str(csv_path), f"holds a sweep with {k} {theirs.get(k)!r}, not "
                           f"{mine[k]!r}: give another --out or delete the file")  # fmt: skip
    existing = read_existing(csv_path, plan.columns, len(plan.axes))
    if theirs is None:  # written before the first row: someone removed it
        if not existing.lines:
            return existing
        n = len(existing.lines)
        raise _bad(str(csv_path), f"holds {n} row{'s' * (n != 1)} but {meta_path} is gone, so "
                   "what they were computed with cannot be checked: give another --out or "
                   "delete the file")  # fmt: skip
    mine = plan.identity
    a, b = theirs.get("values") or {}, mine["values"]
    diff = sorted(set(a) ^ set(b)) + sorted(k for k in set(a) & set(b) if a[k] != b[k])
    if diff:
        k = diff[0]
        raise _bad(str(csv_path), f"holds a sweep computed with other values ({k}: "
                   f"{a.get(k, 'unset')!r} there, {b.get(k, 'unset')!r} now): give another "
                   "--out or delete the file")  # fmt: skip
    return existing


def _tasks(plan: SweepPlan, skip: set[tuple]) -> list[PointTask]:
    """The points of the grid whose point_key is not in ``skip``."""
    tasks = []
    for n, p in enumerate(grid(list(plan.axes))):
        key = tuple(plan.axes[k].texts[i] for k, i in enumerate(p))
        if point_key(key) in skip:
            continue
        point_sets = tuple(plan.axes[k].assignments[i] for k, i in enumerate(p))
        tasks.append(PointTask(index=n, key=key, source=plan.source, text=plan.text,
                               case=plan.case, sets=plan.sets + point_sets, mode=plan.mode,
                               held=plan.held, omega_max=plan.omega_max))  # fmt: skip
    return tasks


def _execute(tasks: list[PointTask], jobs: int, client, done) -> None:
    """Compute the tasks, calling ``done(task, row)`` in the parent as each ends:
    on the Dask ``client`` if one is given, else over ``jobs`` local processes."""
    if client is not None:
        _execute_dask(tasks, client, done)
        return
    if jobs <= 1 or len(tasks) <= 1:
        for t in tasks:
            done(t, run_point(t))
        return
    broken = HopperOptError("a worker process ended unexpectedly; the rows done are in "
                            "sweep.csv: run the same command again to resume")  # fmt: skip
    run_pool(min(jobs, len(tasks)), [(run_point, t) for t in tasks],
             lambda i, row: done(tasks[i], row), broken)  # fmt: skip


def _connect(address: str):
    from distributed import Client

    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as e:
        raise _bad("--scheduler", f"cannot connect to {address} ({' '.join(str(e).split())})") \
            from None  # fmt: skip


def _execute_dask(tasks: list[PointTask], client, done) -> None:
    from distributed import as_completed as dask_completed

    futures = []
    try:
        futures = client.map(run_point, tasks, pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        for f, row in dask_completed(futures, with_results=True):
            done(by_key[f.key], row)
    except BaseException:
        if futures:
            client.cancel(futures)
        raise


def _g(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else "-"


def _label(axes, key) -> str:
    return ", ".join(f"{a.name}={t}" for a, t in zip(axes, key))


def run_sweep(args) -> int:
    """`hopper-opt sweep`: validate, compute the missing points (in-process,
    over local processes or on a Dask cluster), append each to sweep.csv, then
    rewrite it in grid order and write sweep.json and sweep.png."""
    t_start = time.perf_counter()
    plan = plan_sweep(args)
    quiet = getattr(args, "quiet", False)
    csv_path = plan.out / CSV_NAME
    existing = _check_resume(plan)
    done_keys = set(existing.lines) if existing else set()
    tasks = _tasks(plan, done_keys)
    total = len(grid(list(plan.axes)))
    jobs = getattr(args, "jobs", None) or default_jobs()
    scheduler = getattr(args, "scheduler", None)
    say = (lambda msg: None) if quiet else (lambda msg: print(msg, flush=True))
    held_note = ""
    if plan.held:
        held_note = (f"; {', '.join(plan.held)} swept, so held at each point's value (the "
                     "tuner tunes the other variables)")  # fmt: skip
    if scheduler:
        where = f" on the Dask scheduler at {scheduler}"
    elif tasks:
        n_proc = 1 if jobs <= 1 or len(tasks) <= 1 else min(jobs, len(tasks))
        where = " in this process" if n_proc == 1 else f" on {n_proc} processes"
    else:
        where = ""
    say(f"{plan.problem}/{plan.case}: {plan.mode} at {total} points "
        f"({total - len(tasks)} already in {csv_path}), {len(tasks)} to run{where}{held_note}")  # fmt: skip
    client = _connect(scheduler) if scheduler and tasks else None  # before anything is written
    try:
        return _run_points(plan, existing, tasks, jobs, client, say, t_start)
    finally:
        if client is not None:
            client.close()


def _run_points(plan: SweepPlan, existing: Existing | None, tasks: list[PointTask], jobs: int,
                client, say, t_start: float) -> int:  # fmt: skip
    """Append the rows of the tasks to sweep.csv as they finish (sweep.json
    marks the sweep incomplete meanwhile); then sweep.csv in grid order, the
    summary in sweep.json and sweep.png."""
    csv_path, json_path = plan.out / CSV_NAME, plan.out / JSON_NAME
    total = len(grid(list(plan.axes)))
    plan.out.mkdir(parents=True, exist_ok=True)
    from .results import atomic_savefig, atomic_write_text, json_text

    meta = {"identity": plan.identity, "source": plan.source, "sets": list(plan.sets),
            "vary": [{"name": a.name, "key": a.key, "spacing": a.spacing, "unit": a.unit,
                      "values": list(a.values)} for a in plan.axes],
            "held": list(plan.held), "omega_max": plan.omega_max,
            "omega_max_origin": plan.omega_max_origin, "columns": list(plan.columns),
            "points": total, "complete": False}  # fmt: skip
    atomic_write_text(json_path, json_text(meta))
    if existing is not None and existing.truncated:
        os.truncate(csv_path, existing.size_ok)  # a line cut by a kill: dropped, redone
        say(f"  dropped the truncated last line of {csv_path}")
    new = existing is None or existing.size_ok == 0
    fh = open(csv_path, "a", newline="", encoding="utf-8")
    count = [total - len(tasks)]
    try:
        if new:
            fh.write(csv_line(list(plan.columns)))
            fh.flush()

        def done(task: PointTask, row: dict[str, Any]) -> None:
            cells = list(task.key) + [
                format_value(row.get(c)) for c in plan.columns[len(task.key) :]
            ]
            fh.write(csv_line(cells))  # one whole line per write
            fh.flush()
            count[0] += 1
            status = "ok" if row.get("ok") else "STOPPED"
            say(f"  [{count[0]}/{total}] {_label(plan.axes, task.key)}: {status} "
                f"({row.get('stop_reason')}), alpha_rms {_g(row.get('alpha_rms'))} rad, "
                f"dbeta_peak {_g(row.get('dbeta_peak'))} rad/s, drag power "
                f"{_g(row.get('drag_power_mean'))} W, wheel speed bounded "
                f"{'yes' if row.get('wheel_speed_bounded') else 'no'} ({row['point_time_s']:.2f} s)")  # fmt: skip

        try:
            _execute(tasks, jobs, client, done)
        except KeyboardInterrupt:
            print(f"{count[0]} of {total} points are in {csv_path}; run the same command again "
                  "to resume", file=sys.stderr)  # fmt: skip
            raise
    finally:
        fh.close()
    # every point done: the file in grid order, the summary and the figure
    existing = read_existing(csv_path, plan.columns, len(plan.axes))
    lines = existing.lines if existing else {}
    order = [tuple(plan.axes[k].texts[i] for k, i in enumerate(p)) for p in grid(list(plan.axes))]
    in_grid = {point_key(k): k for k in order}
    extra = [k for k in lines if k not in in_grid]

    def as_in_grid(texts: tuple[str, ...]) -> str:  # a reused row's values written as this grid's
        cells = next(csv.reader([lines[point_key(texts)]]))
        return csv_line(list(texts) + cells[len(texts) :])

    body = "".join(as_in_grid(k) for k in order if point_key(k) in lines) + "".join(
        lines[k] for k in extra
    )
    atomic_write_text(csv_path, csv_line(list(plan.columns)) + body)
    _, table = read_table(csv_path)
    keys = [k for k in order if point_key(k) in lines]
    rows = table[: len(keys)]  # the grid's rows come first
    summary = summarise(list(plan.axes), rows)
    meta.update({"complete": True, "done": len(rows), "ok": int(sum(bool(r.get("ok")) for r in rows)),
                 "rows_outside_grid": len(extra), **summary,
                 "run_wall_time_s": time.perf_counter() - t_start, "points_run": len(tasks)})  # fmt: skip
    b = summary["bounded"]
    if len(plan.axes) == 1:
        rng = "; ".join(f"[{lo:g}, {hi:g}]" if lo != hi else f"{{{lo:g}}}"
                        for lo, hi in b["ranges"]) or "none"  # fmt: skip
        rng = f"{plan.axes[0].name} in {rng}"
    else:
        rng = f"{b['count']} of {len(rows)} points"
    limit = (f"settled, peak <= {plan.omega_max:g} rad/s" if plan.omega_max is not None
             else "settled, no speed limit")  # fmt: skip
    idx = summary["pareto"]["indices"]
    front = "; ".join(_label(plan.axes, keys[i]) for i in idx)
    short = front if len(front) <= 50 else f"{len(idx)} points (sweep.json)"
    title = (f"{plan.problem} / {plan.case}: {plan.mode} over "
             f"{', '.join(a.name for a in plan.axes)} ({len(rows)} points)\n"
             f"wheel speed bounded ({limit}): {rng}; "
             f"Pareto front: {short or 'none'}")  # fmt: skip
    import matplotlib.pyplot as plt

    fig = plot_sweep(list(plan.axes), rows, summary, title, plan.omega_max, plan.mode)
    atomic_savefig(fig, plan.out / PNG_NAME)
    plt.close(fig)
    atomic_write_text(json_path, json_text(meta))
    say(f"{plan.problem}/{plan.case}: wheel speed bounded ({limit}) for "
        f"{rng}; Pareto front: {front or 'none'}; {meta['ok']} of {len(rows)} points ok, "
        f"{meta['run_wall_time_s']:.1f} s -> {plan.out}")  # fmt: skip
    return 0
