"""`hopper-opt tune` and `hopper-opt compare`: IPOPT over multiple-shooting phases.

The performance criterion (Sec. 6.2 asks for one) is the time average over the
tuning horizon [t_0, t_f] of

    L = w_alpha alpha^2 + w_omega (beta'/omega_max)^2 + w_tau (tau_rw/tau_max)^2
        + w_drag K_drag |alpha' + beta'|^3,

with the hard motor limits |beta'| <= omega_max and |tau_rw| <= tau_max at every
shooting node.  The drag power K_drag |alpha' + beta'|^3 (the drag on the wheel's
rate against the air, models.Monopod.tau_drag) is reported (``drag_energy``) and
weighted only when w_drag > 0.

How a tuning runs: (1) the empirical case is simulated by the event simulator;
(2) its events give the phase plan (mode sequence, guards, stride commands:
the gait controller's commands are taken from this simulation, which is exact
because the translational motion does not depend on the wheel) and the initial
guess, and with ``tune.formulation: cascade`` the translation and the event
times, which the wheel gains cannot change (ocp.exogenous_states); (3) IPOPT
solves the multiple-shooting NLP of ocp.py over the states the gains reach (or
every state, ``full``); (4) the tuned
gains are re-simulated by the event simulator with its own event location and
the OCP trajectory is checked against that simulation (same phase sequence,
phase durations within ``duration_tol``, states within ``state_tol``).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import yaml

from .closed_loop import HybridSystem, monopod_system
from .errors import ProblemFileError, SimulationError, TuningError, stop_signal
from .ocp import MultiPhaseOcp, OcpOptions, OcpSolution, OrbitBound, Phase
from .problem import (
    MONOPOD_PARAMETERS,
    WHEEL,
    Problem,
    ProblemFile,
    _err,
    _number,
    _section,
    _set_error,
    load_problem,
    load_yaml,
    read_input,
)
from .results import atomic_savefig, atomic_write_text, json_text
from .runner import (
    SATURATED,
    CaseResult,
    laws_of,
    parameter_values,
    saturated_time,
    simulate_problem,
    uninterrupted,
)

SHORT = {"k_p": "wheel.k_p", "k_d": "wheel.k_d", "k_i": "wheel.k_i", "K_drag": "K_drag"}
UNITS = {"k_p": "N m/rad", "k_d": "N m s/rad", "k_i": "N m/rad s", "K_drag": "N m s^2"}
# cascade: the NLP carries only the states the tuned values reach, with the run's event times,
# when the events do not depend on them (ocp.exogenous_states); full: every state,
# with free phase durations and the guards as constraints
FORMULATIONS = ("cascade", "full")
OCP_STATES = (
    "y_b", "z_b", "y_t", "z_t", "beta", "alpha", "dy_b", "dz_b", "dy_t", "dz_t",
    "dbeta", "dalpha", "int_alpha", "y_v",
)  # fmt: skip
SMOOTH_EPS = 1e-3  # rad/s: smoothing of |alpha' + beta'| in the NLP (models.signed_square)
CRITERION = (
    "time average over the tuning horizon of w_alpha*alpha^2 + w_omega*(dbeta/omega_max)^2"
    " + w_tau*(tau_rw/tau_max)^2 + w_drag*K_drag*|dalpha + dbeta|^3, with the hard limits"
    " |dbeta| <= omega_max and |tau_rw| <= tau_max"
)


@dataclass(frozen=True)
class TuneSpec:
    """The validated ``tune:`` section."""

    case: str
    variables: dict[str, tuple[float, float, float]]  # long name -> (lower, upper, start)
    w_alpha: float
    w_omega: float
    w_tau: float
    w_drag: float
    omega_max: float
    tau_max: float
    strides: int | None
    time: float | None
    periodic: bool
    intervals: dict[str, int]
    steps: int
    ipopt: dict[str, Any]
    state_tol: float
    duration_tol: float
    max_spectral_radius: float | None = None  # bound on the tuned loop's Floquet multipliers
    stability_power: int = 64
    limit_check_dt: float = 1e-5  # s: output grid on which the re-simulated limits are checked
    limit_refinements: int = 3  # re-solves that fit the limit back-off to the measured peaks
    starts: int = 1  # IPOPT runs: from the start values, then from Halton points of the box
    formulation: str = "cascade"  # FORMULATIONS: which states the NLP carries
    compile: bool = True  # the cascade NLP's interval derivatives compiled to C (OcpOptions)


def _given(raw: dict, key: str) -> Any:
    """A subsection (of tune, or of a tuned file) as given; {} (the defaults) only when it
    is absent or empty (``key:`` alone), so that a value of the wrong kind (``[]``, ``0``,
    ``""``) is an error."""
    v = raw.get(key)
    return {} if v is None else v


def parse_tune(problem_file, src: str, case: str | None = None, structural: bool = False,
               tuning: bool = True) -> TuneSpec:  # fmt: skip
    """Validate the tune section of a loaded problem file (see the README) for the
    case ``case`` (``hopper-opt tune --case``), else ``tune.case``, else the first.

    ``structural``: only what holds whatever the case's values (keys, units, numbers,
    the named case): how the commands that do not tune check a tune section; the
    checks against the case (its wheel law, hip law, horizon, output step, the starts
    inside the bounds) are left to tune and compare.  The spec is then not for use.
    ``tuning`` False (compare, show): what only the NLP needs is not asked (a tau_max
    above the motor's tau_sat, which compare may set to see the motor saturate)."""
    first = next(iter(problem_file.cases.values()))
    raw = first.tune
    if raw is None:
        raise _err(src, "tune", "missing: this problem file has no tune section")
    if not isinstance(raw, dict):
        raise _err(src, "tune", "expected a mapping")
    allowed = (
        "case",
        "variables",
        "criterion",
        "horizon",
        "periodic",
        "discretisation",
        "ipopt",
        "resimulation",
        "stability",
        "starts",
        "formulation",
        "compile",
    )
    bad = [k for k in raw if k not in allowed]
    if bad:
        raise _err(src, f"tune.{bad[0]}", f"unknown key; the keys of tune are {', '.join(allowed)}")
    where = "--case" if case is not None else "tune.case"
    if case is None:
        case = raw.get("case", next(iter(problem_file.cases)))
    if not isinstance(case, str) or case not in problem_file.cases:
        what = (
            f"no case {case!r}" if isinstance(case, str) else f"expected a case name, not {case!r}"
        )
        raise _err(src, where, f"{what}; the cases are {', '.join(problem_file.cases)}")
    prob = problem_file.cases[case]
    if prob.model != "monopod":
        raise _err(src, "tune", "tuning is defined for the monopod")
    wheel = prob.controllers["wheel"]
    if wheel["law"] == "none" and not structural:
        raise _err(src, where, f"case {case} has no wheel controller (controllers.wheel.law is none): "
                   "there are no wheel gains to tune")  # fmt: skip
    vars_raw = raw.get("variables")
    if not isinstance(vars_raw, dict) or not vars_raw:
        raise _err(
            src,
            "tune.variables",
            "expected a mapping of k_p, k_d, k_i, K_drag to {lower, upper, start}",
        )
    variables = {}
    for name, spec in vars_raw.items():
        path = f"tune.variables.{name}"
        if name not in SHORT:
            raise _err(src, path, f"unknown variable; the tunable ones are {', '.join(SHORT)}")
        if name == "k_i" and wheel["law"] != "pid" and not structural:
            raise _err(src, path, f"k_i needs the wheel law pid (case {case} has {wheel['law']})")
        if name in ("k_p", "k_d") and wheel["law"] == "none" and not structural:
            raise _err(src, path, f"case {case} has no wheel controller")
        spec = {} if spec is None else spec  # `k_p:` alone: the default bounds
        if not isinstance(spec, dict):
            raise _err(src, path, "expected a mapping with lower, upper and start")
        bad = [k for k in spec if k not in ("lower", "upper", "start")]
        if bad:
            raise _err(src, f"{path}.{bad[0]}", "unknown key; the keys are lower, upper, start")
        default = prob.parameters["K_drag"] if name == "K_drag" else wheel.get(name, 0.0)
        lo_d, hi_d = (1e-4, 1e-3) if name == "K_drag" else (0.0, None)
        lo = _number(src, path + ".lower", spec.get("lower", lo_d), UNITS[name])
        if "upper" not in spec and hi_d is None:
            raise _err(src, path + ".upper", "missing value")
        hi = _number(src, path + ".upper", spec.get("upper", hi_d), UNITS[name])
        start = _number(src, path + ".start", spec.get("start", default), UNITS[name])
        if lo < 0 or not lo < hi:
            raise _err(src, path, f"bounds must satisfy 0 <= lower < upper, got [{lo}, {hi}]")
        if structural and "start" not in spec:
            pass  # the start is the case's value: checked by tune and compare
        elif not lo <= start <= hi and "start" not in spec:
            what = (
                f"parameters.K_drag = {start:g}"
                if name == "K_drag"
                else f"controllers.wheel.{name} = {start:g}"
            )
            drop = (
                " (to tune the plain wheel, leave K_drag out of tune.variables)"
                if name == "K_drag"
                else ""
            )
            raise _err(src, path, f"the start, case {case}'s {what}, is outside the bounds "
                       f"[{lo:g}, {hi:g}]: give {path}.start, or other bounds{drop}")  # fmt: skip
        elif not lo <= start <= hi:
            raise _err(src, path + ".start", f"{start} is outside the bounds [{lo}, {hi}]")
        variables[SHORT[name]] = (lo, hi, start)
    crit = _given(raw, "criterion")
    ck = {
        "w_alpha": "1/rad^2",
        "w_omega": "1",
        "w_tau": "1",
        "w_drag": "1/W",
        "omega_max": "rad/s",
        "tau_max": "N m",
    }
    if not isinstance(crit, dict):
        raise _err(src, "tune.criterion", f"expected a mapping of {', '.join(ck)}, not {crit!r}")
    bad = [k for k in crit if k not in ck]
    if bad:
        raise _err(src, f"tune.criterion.{bad[0]}", f"unknown key; the keys are {', '.join(ck)}")
    cv = {}
    for k, unit in ck.items():
        if k in ("omega_max", "tau_max") and k not in crit:
            raise _err(src, f"tune.criterion.{k}", f"missing value (the motor limit, in {unit})")
        default = {"w_alpha": 1e4, "w_omega": 1.0, "w_tau": 1.0, "w_drag": 0.0}.get(k)
        v = crit.get(k, default)
        v = _number(src, f"tune.criterion.{k}", v, unit)  # (w_drag "0.1 1/W", w_alpha "3 1/deg^2")
        if v < 0 or (k in ("omega_max", "tau_max") and v <= 0):
            raise _err(
                src,
                f"tune.criterion.{k}",
                "must be positive" if k.endswith("max") else "must be >= 0",
            )
        cv[k] = v
    sat = wheel.get("tau_sat", 0.0)
    if 0 < sat < cv["tau_max"] and tuning and not structural:
        raise _err(src, "tune.criterion.tau_max", f"is {cv['tau_max']:g} N m, above the motor's "
                   f"saturation controllers.wheel.tau_sat = {sat:g} N m of case {case}: the limit "
                   "could never bind and the NLP would meet the kink of the saturation; give "
                   "tau_max <= tau_sat (or tau_sat 0, no saturation)")  # fmt: skip
    hz = _given(raw, "horizon")
    bad = [k for k in hz if k not in ("strides", "time")] if isinstance(hz, dict) else []
    if bad:
        raise _err(src, f"tune.horizon.{bad[0]}", "unknown key; the keys are strides, time "
                   "(exactly one of {strides: N} or {time: T s})")  # fmt: skip
    if not isinstance(hz, dict) or len(hz) != 1:
        raise _err(src, "tune.horizon", "expected exactly one of {strides: N} or {time: T s}")
    strides = time = None
    if "strides" in hz:
        strides = hz["strides"]
        if isinstance(strides, bool) or not isinstance(strides, int) or not 1 <= strides <= 100:
            raise _err(
                src, "tune.horizon.strides", "expected a whole number of strides from 1 to 100"
            )
        if prob.controllers["hip"]["law"] != "gait" and not structural:
            raise _err(
                src, "tune.horizon.strides", "strides need the gait controller; give a time instead"
            )
    else:
        time = _number(src, "tune.horizon.time", hz["time"], "s")
        if not 0 < time <= (math.inf if structural else prob.simulation.horizon):
            raise _err(
                src,
                "tune.horizon.time",
                f"must be in (0, {prob.simulation.horizon}] s (the case's horizon)",
            )
    periodic = raw.get("periodic", False)
    if not isinstance(periodic, bool):
        raise _err(src, "tune.periodic", "expected true or false")
    if periodic and strides is None:
        raise _err(src, "tune.periodic", "periodicity needs a horizon in strides")
    disc = _given(raw, "discretisation")
    dk = ("flight", "stance", "steps")
    if not isinstance(disc, dict) or [k for k in disc if k not in dk]:
        raise _err(
            src, "tune.discretisation", f"expected a mapping of {', '.join(dk)} (whole numbers)"
        )
    dv = {"flight": 12, "stance": 16, "steps": 4}
    for k, v in disc.items():
        if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 2000:
            raise _err(src, f"tune.discretisation.{k}", "expected a whole number from 2 to 2000")
        dv[k] = v
    ipopt = check_ipopt(src, raw.get("ipopt"))
    rs = _given(raw, "resimulation")
    rk = ("state_tol", "duration_tol", "limit_check_dt", "limit_refinements")
    if not isinstance(rs, dict) or [k for k in rs if k not in rk]:
        raise _err(src, "tune.resimulation", f"expected a mapping with {', '.join(rk)}")
    state_tol = _number(src, "tune.resimulation.state_tol", rs.get("state_tol", 1e-3), "1")
    duration_tol = _number(src, "tune.resimulation.duration_tol", rs.get("duration_tol", 1e-4), "s")
    for k, v, unit in (("state_tol", state_tol, "relative"), ("duration_tol", duration_tol, "s")):
        if not v > 0:
            raise _err(src, f"tune.resimulation.{k}", f"must be positive ({unit}), got {v!r}")
    check_dt = _number(src, "tune.resimulation.limit_check_dt", rs.get("limit_check_dt", 1e-5), "s")
    if not 1e-7 <= check_dt <= (math.inf if structural else prob.simulation.dt):
        raise _err(src, "tune.resimulation.limit_check_dt",
                   f"must be in [1e-7, {prob.simulation.dt:g}] s (at most the case's output step)")  # fmt: skip
    refinements = rs.get("limit_refinements", 3)
    if (
        isinstance(refinements, bool)
        or not isinstance(refinements, int)
        or not 0 <= refinements <= 10
    ):
        raise _err(
            src, "tune.resimulation.limit_refinements", "expected a whole number from 0 to 10"
        )
    max_rho, power = _parse_stability(src, raw.get("stability"), prob, variables, structural)
    starts = raw.get("starts", 1)
    if isinstance(starts, bool) or not isinstance(starts, int) or not 1 <= starts <= MAX_STARTS:
        raise _err(src, "tune.starts", f"expected a whole number from 1 to {MAX_STARTS} (the "
                   "solves from the start values and from points spread over the bounds)")  # fmt: skip
    formulation = raw.get("formulation", "cascade")
    if formulation not in FORMULATIONS:
        given = ("an empty value" if formulation is None else str(formulation).lower()
                 if isinstance(formulation, bool) else repr(formulation))  # fmt: skip
        raise _err(src, "tune.formulation", f"expected one of {', '.join(FORMULATIONS)}, not "
                   f"{given} (cascade: the NLP carries only the states the tuned values "
                   "reach, when the events do not depend on them; full: every state)")  # fmt: skip
    compile_ = raw.get("compile", True)
    if not isinstance(compile_, bool):
        raise _err(src, "tune.compile", f"expected true or false, not {compile_!r} (true: the "
                   "NLP's interval derivatives compiled to C, as simulation.compile does for "
                   "the integrators)")  # fmt: skip
    return TuneSpec(
        case=case, variables=variables, w_alpha=cv["w_alpha"], w_omega=cv["w_omega"],
        w_tau=cv["w_tau"], w_drag=cv["w_drag"], omega_max=cv["omega_max"], tau_max=cv["tau_max"],
        strides=strides, time=time, periodic=periodic,
        intervals={"flight": dv["flight"], "stance": dv["stance"]}, steps=dv["steps"],
        ipopt=dict(ipopt), state_tol=state_tol, duration_tol=duration_tol,
        max_spectral_radius=max_rho, stability_power=power, limit_check_dt=check_dt,
        limit_refinements=refinements, starts=starts, formulation=formulation,
        compile=compile_,
    )  # fmt: skip


IPOPT_FILE_OPTIONS = ("output_file",)  # written by IPOPT: checked as a text, not tried out
IPOPT_QUIET = {"sb": "yes", "print_level": 0, "print_user_options": "no",
               "print_options_documentation": "no", "print_timing_statistics": "no"}  # fmt: skip


def _flush_c_stdio() -> None:
    """fflush(NULL): C's buffered stdout (IPOPT's printf) written out now."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextmanager
def _captured_output():
    """What IPOPT prints during the block, kept from the terminal: CasADi passes it to
    Python's sys.stdout, C code writes to file descriptors 1 and 2; both are sent
    aside.  Yields a callable returning the text (complete after the block)."""
    import io

    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_stdio()
    saved = [os.dup(1), os.dup(2)]
    buf = tempfile.TemporaryFile(mode="w+b")
    py_out = io.StringIO()
    text: list[str] = []
    old_streams = sys.stdout, sys.stderr
    try:
        os.dup2(buf.fileno(), 1)
        os.dup2(buf.fileno(), 2)
        sys.stdout = sys.stderr = py_out
        yield lambda: "".join(text)
    finally:
        sys.stdout, sys.stderr = old_streams
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        buf.seek(0)
        text.append(py_out.getvalue() + buf.read().decode("utf-8", "replace"))
        buf.close()


C_INT_MAX = 2**31 - 1  # IPOPT's whole-number options are C ints


def _ipopt_probe(options: dict[str, Any], solve: bool = False, capture: bool = False,
                 quiet: bool = True):  # fmt: skip
    """Build (and with ``solve`` run) IPOPT on min (x - 1)^2 with these options
    (with ``quiet``, IPOPT_QUIET under them, or over them for a solve):
    (None or the error text or the solve's Invalid_Option status, IPOPT's output)."""
    x = ca.MX.sym("x")
    base = dict(IPOPT_QUIET) if quiet else {}
    merged = (options | base) if solve else (base | options)
    opts = {f"ipopt.{k}": v for k, v in merged.items()} | {"print_time": False}

    def run() -> str | None:
        try:
            solver = ca.nlpsol("ipopt_option_check", "ipopt", {"x": x, "f": (x - 1) ** 2}, opts)
            if solve:
                solver(x0=0)
                status = solver.stats().get("return_status", "")
                return status if status == "Invalid_Option" else None
        except RuntimeError as e:
            return " ".join(str(e).split())
        return None

    if not capture:
        return run(), ""
    with _captured_output() as printed:
        result = run()
    return result, printed()


@functools.lru_cache(maxsize=1)
def _ipopt_documentation() -> dict[str, tuple[str, str]]:
    """IPOPT's documented options: name -> (integer/real/string, the sentence on
    their valid range or the possible values), from its own documentation."""
    opts = {"print_options_documentation": "yes", "print_options_mode": "doxygen",
            "print_advanced_options": "yes", "max_iter": 0, "sb": "yes", "print_level": 5}  # fmt: skip
    _, text = _ipopt_probe(opts, solve=True, capture=True, quiet=False)
    docs = {}
    for block in text.split("\\anchor OPT_")[1:]:
        name = block.split(None, 1)[0]
        m = re.search(r"this (integer|real|string) option", block)
        if not m:
            continue
        valid = re.search(
            r"The valid range for this \w+ option is (.*?) and its default", block, re.S
        )
        values = re.findall(r"^ - ([^:\s]+):", block, re.M)
        what = ("valid: " + " ".join(valid.group(1).split()) if valid
                else "possible values: " + ", ".join(values) if values else "")  # fmt: skip
        for a, b in (
            ("&le;", "<="),
            ("&ge;", ">="),
            ("&lt;", "<"),
            ("&gt;", ">"),
            ("<sup>", "^"),
            ("</sup>", ""),
        ):
            what = what.replace(a, b)
        docs[name] = (m.group(1), what)
    return docs


def check_ipopt(src: str, raw: Any) -> dict[str, Any]:
    """Validate ``tune.ipopt`` (a mapping of IPOPT option names to values) against
    IPOPT itself: each option is set on a one-variable problem, then all of them
    are tried on one solve.  YAML's true/false become IPOPT's yes/no.  Raises
    ProblemFileError naming the option and what IPOPT accepts."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise _err(
            src, "tune.ipopt", f"expected a mapping of IPOPT option names to values, not {raw!r}"
        )
    out: dict[str, Any] = {}
    for k, v in raw.items():
        path = f"tune.ipopt.{k}"
        if not isinstance(k, str) or not k:
            raise _err(src, f"tune.ipopt.{k}", "expected an IPOPT option name")
        if isinstance(v, bool):
            v = "yes" if v else "no"
        if not isinstance(v, (int, float, str)):
            raise _err(src, path, f"expected a number or a text, not {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise _err(src, path, f"{v!r} is not a finite number")
        if isinstance(v, int) and not -C_INT_MAX <= v <= C_INT_MAX:
            # IPOPT's whole numbers are C ints: a larger value would wrap around (3e19 became
            # a max_iter that stopped at once); a real option takes it as a float
            doc = _ipopt_documentation().get(k)
            if doc is None:
                _check_one_ipopt_option(src, k, 0)  # an unknown name is said to be one
            if doc is None or doc[0] == "integer":
                raise _err(src, path, f"{v} is too large: IPOPT's whole-number options are "
                           f"at most {C_INT_MAX}" + (f" ({doc[1]})" if doc and doc[1] else ""))  # fmt: skip
            try:
                v = float(v)
            except OverflowError:
                raise _err(src, path, "too large for a floating-point number") from None
        out[k] = v
    for k, v in out.items():
        if k in IPOPT_FILE_OPTIONS:
            if not isinstance(v, str) or not v:
                raise _err(src, f"tune.ipopt.{k}", "expected a file name")
            continue
        _check_one_ipopt_option(src, k, v)
    tried = {k: v for k, v in out.items() if k not in IPOPT_FILE_OPTIONS}
    if tried:
        status, _ = _ipopt_probe(tried, solve=True)
        if status is not None:
            _, printed = _ipopt_probe(tried | {"print_level": 5, "sb": "yes"}, solve=True,
                                      capture=True, quiet=False)  # fmt: skip
            lines = [ln.strip() for ln in printed.splitlines() if ln.strip()]
            why = [
                ln.split(":", 1)[1].strip()
                for ln in lines
                if ln.startswith(("EXIT:", "Exception message:"))
            ]
            raise _err(src, "tune.ipopt", f"IPOPT refuses these options when it solves ({status}"
                       + (f": {'; '.join(why)}" if why else "") + ")")  # fmt: skip
    return out


def _check_one_ipopt_option(src: str, name: str, value: Any) -> None:
    path = f"tune.ipopt.{name}"
    err, printed = _ipopt_probe({name: value}, capture=True)  # IPOPT prints why it refuses a value
    doc = _ipopt_documentation().get(name) if err is not None or isinstance(value, float) else None
    if err is None:
        if doc and doc[0] == "integer" and isinstance(value, float) and not value.is_integer():
            raise _err(src, path, f"expected a whole number, not {value!r}"
                       + (f" ({doc[1]})" if doc[1] else ""))  # fmt: skip
        return
    if "No such IPOPT option" in err:
        near = difflib.get_close_matches(name, list(_ipopt_documentation()), n=3)
        hint = f"; did you mean {' or '.join(near)}?" if near else " (see IPOPT's option reference)"
        raise _err(src, path, f"not an IPOPT option{hint}")
    kind = doc[0] if doc else None
    if "type mismatch" in err:
        if kind == "string" or (kind is None and not isinstance(value, str)):
            expected = "a text setting" + (f" ({doc[1]})" if doc and doc[1] else "")
        else:
            expected = ("a whole number" if kind == "integer" else "a number") + (
                f" ({doc[1]})" if doc and doc[1] else ""
            )
        raise _err(src, path, f"expected {expected}, not {value!r}")
    if "Invalid options" in err:
        lines = [ln.strip() for ln in printed.splitlines() if ln.strip()]
        rng = [ln for ln in lines if re.fullmatch(r"\S+ <=? \(.*\) <=? \S+", ln)]
        settings = lines[lines.index("Valid Settings:") + 1 :] if "Valid Settings:" in lines else []
        settings = [ln.split(" (")[0] for ln in settings if not ln.startswith("Default:")]
        if rng:
            why = f"valid: {rng[0].split(' (')[0]} {name} {rng[0].split(') ')[1]}"
        elif settings:
            why = "possible values: " + ", ".join(settings)
        else:
            why = doc[1] if doc and doc[1] else ""
        raise _err(src, path, f"{value!r} is not a valid setting" + (f" ({why})" if why else ""))
    raise _err(src, path, f"IPOPT does not accept {value!r}: {err[-200:]}")


def _parse_stability(src: str, st: Any, prob: Problem, variables: dict,
                     structural: bool = False) -> tuple[float | None, int]:  # fmt: skip
    """``tune.stability: {max_spectral_radius: r, power: q}`` -> (r or None, q); with
    ``structural``, its keys and numbers only (see parse_tune)."""
    path = "tune.stability"
    if st is None:
        return None, 64
    if not isinstance(st, dict) or [k for k in st if k not in ("max_spectral_radius", "power")]:
        raise _err(src, path, "expected a mapping {max_spectral_radius: r, power: q}")
    if "max_spectral_radius" not in st:
        raise _err(src, path + ".max_spectral_radius", "missing value (a number in (0, 1])")
    r = _number(src, path + ".max_spectral_radius", st["max_spectral_radius"], "1")
    if not 0 < r <= 1:
        raise _err(src, path + ".max_spectral_radius", f"must be in (0, 1], got {r}")
    power = st.get("power", 64)
    if (
        isinstance(power, bool)
        or not isinstance(power, int)
        or power < 2
        or power > 1024
        or (power & (power - 1))
    ):
        raise _err(src, path + ".power", "expected a power of two from 2 to 1024")
    if not structural:  # what the case must be
        if prob.controllers["hip"]["law"] != "gait":
            raise _err(
                src, path, "a stride map needs the gait controller (controllers.hip.law gait)"
            )
        if prob.controllers["wheel"]["law"] == "none":
            raise _err(src, path, f"case {prob.case} has no wheel controller")
    if "K_drag" in variables:
        k_lo = variables["K_drag"][0]
    elif structural:  # the case's own K_drag: for tune and compare to check
        return r, power
    else:
        k_lo = prob.parameters["K_drag"]
    if k_lo <= 0:
        raise _err(src, path, "with K_drag = 0 the wheel speed has the multiplier 1 whatever the "
                   "gains (it drifts by a fixed amount each stride): bound the spectral radius with "
                   "the drag wheel (K_drag > 0, or tune K_drag with a positive lower bound)")  # fmt: skip
    return r, power


def check_tune_section(problem_file, src: str, sets: list[str] | None = None) -> None:
    """The tune section of a problem file, if it has one, checked as far as it holds
    whatever the case's values (parse_tune's ``structural``): for the commands that
    simulate or analyse a file without tuning it.  ProblemFileError if bad, naming
    the --set (of ``sets``, the last that gave the value) when one gave it."""
    if next(iter(problem_file.cases.values())).tune is None:
        return
    parse_tune_of(problem_file, src, sets, structural=True)


def parse_tune_of(problem_file, src: str, sets: list[str] | None, case: str | None = None,
                  structural: bool = False, tuning: bool = True) -> TuneSpec:  # fmt: skip
    """parse_tune, with an error in a value that a --set gave (of ``sets``, the last that
    gave it) named as that --set, not as the problem file's; so is an error of a whole
    section (IPOPT refusing the options of tune.ipopt) that a --set gave a value in."""
    try:
        return parse_tune(problem_file, src, case=case, structural=structural, tuning=tuning)
    except ProblemFileError as e:
        for a in reversed(sets or []):
            key = a.split("=", 1)[0].strip()
            if e.path == key or e.path.startswith(key + "."):
                raise _set_error("--set", key, e.path, e.expected) from None
        for a in reversed(sets or []):
            key = a.split("=", 1)[0].strip()
            if e.path and key.startswith(e.path + "."):
                raise _set_error("--set", key, e.path, e.expected) from None
        raise


def criterion_values(spec: TuneSpec) -> dict[str, float]:
    """The ``crit.*`` parameters of the closed loop for this criterion."""
    return {
        "crit.w_alpha": spec.w_alpha, "crit.w_omega": spec.w_omega, "crit.w_tau": spec.w_tau,
        "crit.w_drag": spec.w_drag, "crit.omega_max": spec.omega_max, "crit.tau_max": spec.tau_max,
    }  # fmt: skip


def criterion_of_run(res: CaseResult, t0: float, t1: float) -> dict[str, float]:
    """The criterion over [t0, t1] of a run simulated with the criterion's
    weights: (J(t1) - J(t0))/(t1 - t0), J integrated by the simulator itself
    (closed_loop.criterion_integrand); and the peak |beta'| and |tau_rw| there."""
    run = res.run
    J = run.column("J")
    sel = (run.t >= t0 - 1e-12) & (run.t <= t1 + 1e-12)
    val = float((np.interp(t1, run.t, J) - np.interp(t0, run.t, J)) / (t1 - t0))
    return {
        "criterion": val,
        "dbeta_peak": float(np.max(np.abs(run.column("dbeta")[sel]))),
        "tau_rw_peak": float(np.max(np.abs(run.output("tau_rw", sel)))),
    }


def _start_state(prob: Problem, res: CaseResult, spec: TuneSpec):
    """Where the tuning horizon starts: the first apex (strides) or t = 0."""
    names = res.run.system.state_names
    if spec.strides is None:
        return 0.0, np.array([prob.initial_state.get(n, 0.0) for n in OCP_STATES]), None
    apexes = [e for e in res.run.events if e.name == "apex"]
    if len(apexes) < spec.strides + 1:  # the run reached its horizon: too short for them
        raise _err(prob.source, "tune.horizon.strides",
                   f"{spec.strides} strides, but the case's {prob.simulation.horizon:g} s "
                   f"(simulation.horizon) hold {max(len(apexes) - 1, 0)} complete ones: ask "
                   "fewer, or lengthen simulation.horizon")  # fmt: skip
    a0 = apexes[0]
    x0 = np.array([a0.x_post[names.index(n)] for n in OCP_STATES])
    return a0.t, x0, a0


def _armed_after(run, mode: str, ta: float, tb: float) -> float:
    """Time after ta at which the mode's witness (z_t in flight, F_z^ground in
    stance) first becomes positive in the run: when the simulator arms it."""
    sel = (run.t > ta + 1e-12) & (run.t < tb - 1e-12)
    if mode == "flight":
        w = run.column("z_t")[sel]
    else:
        w = run.outputs()["F_ground_z"][sel]
    t = run.t[sel]
    pos = np.nonzero(w > 0)[0]
    if pos.size == 0:
        return tb - ta  # never armed in this phase: no sign is held
    if pos[0] == 0:
        return 0.0
    return float(t[pos[0]] - ta)


def phase_plan(res: CaseResult, spec: TuneSpec, t0: float) -> tuple[list[Phase], float]:
    """Phases (mode, ending guard, parameters, duration) of the empirical run."""
    run = res.run
    sel = [run.system.state_names.index(n) for n in OCP_STATES]
    at_t0 = [e for e in run.events if abs(e.t - t0) <= 1e-12]
    # the run's state at each phase start (after the event that starts it)
    x_start = (at_t0[-1].x_post if at_t0 else run.X[int(np.searchsorted(run.t, t0 - 1e-12))])[sel]
    events = [e for e in run.events if e.t > t0 + 1e-12]
    phases, t_prev = [], t0
    mode = None
    row0 = int(np.searchsorted(run.t, t0 + 1e-12))
    mode = run.system.modes[int(run.mode[min(row0, len(run.t) - 1)])]
    n_apex = 0
    t_end = t0 + spec.time if spec.time is not None else None
    for e in events:
        if t_end is not None and e.t >= t_end:
            break
        rowp = int(np.searchsorted(run.t, t_prev + 1e-12)) - 1
        params = run.P[max(rowp, 0)].copy()
        phases.append(Phase(mode=mode, end_guard=e.name, params=params, duration_guess=e.t - t_prev,
                            armed_after=_armed_after(run, mode, t_prev, e.t),
                            x_start=x_start))  # fmt: skip
        t_prev, mode, x_start = e.t, e.mode_after, e.x_post[sel]
        if e.name == "apex":
            n_apex += 1
            if spec.strides is not None and n_apex == spec.strides:
                return phases, t_prev
    if t_end is None:
        raise TuningError("the empirical run ended before the tuning horizon")
    rowp = int(np.searchsorted(run.t, t_prev + 1e-12)) - 1
    phases.append(Phase(mode=mode, end_guard=None, params=run.P[max(rowp, 0)].copy(),
                        duration_guess=t_end - t_prev,
                        armed_after=_armed_after(run, mode, t_prev, t_end),
                        x_start=x_start))  # fmt: skip
    return phases, t_end


@dataclass
class TuneOutcome:
    """A whole tuning: the spec, the case, the chosen solve, the empirical gains' criterion,
    the tuned gains' re-simulation and stability records, and whether every check held."""

    spec: TuneSpec
    problem: Problem
    solution: OcpSolution
    empirical: dict[str, float]
    resim: dict[str, Any]
    tuned_result: CaseResult
    t0: float
    t1: float
    ok: bool
    message: str
    stability: dict[str, Any] | None = None  # spectral radii at the empirical and tuned gains
    starts: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # one row per start
    # d criterion / d value (criterion_gradient), short name -> value
    gradient: dict[str, float | None] = dataclasses.field(default_factory=dict)
    warnings: list[str] = dataclasses.field(default_factory=list)  # of a tuning that is ok
    # wall time [s]: the set-up (start simulation, phase plan, NLP), the solves (IPOPT and the
    # fine-grid checks of every start: the answer is known at their end), the report (the
    # re-simulation against the OCP, the return maps, the gradient) and the whole
    timing: dict[str, float] = dataclasses.field(default_factory=dict)


def _resimulate(prob: Problem, gains: dict[str, float], t1: float,
                metrics: bool = True) -> CaseResult:  # fmt: skip
    """The case re-simulated from its own initial state with the given gains, up
    to just past t1 (the same run as the empirical one, so the gait controller's
    stride commands and its loss-estimate history are the same); ``metrics``: as
    :func:`simulate_problem`'s."""
    dt = prob.simulation.dt
    horizon = min(prob.simulation.horizon, math.ceil(t1 / dt + 2) * dt)
    prob = dataclasses.replace(
        prob, simulation=dataclasses.replace(prob.simulation, horizon=horizon)
    )
    return uninterrupted(simulate_problem(prob, overrides=gains, metrics=metrics))


GRADIENT_STEP = 1e-4  # of a variable's bound range: the central-difference step of `gradient`


def criterion_gradient(prob: Problem, spec: TuneSpec, values: dict[str, float], t0: float,
                       t1: float) -> dict[str, float | None]:  # fmt: skip
    """d criterion / d value at ``values`` (long name -> value), per unit of each value: central
    differences of the re-simulated criterion over [t0, t1], step GRADIENT_STEP of the
    variable's bound range (the criterion is smooth in the gains: the event times move
    with them).  The total derivative, the active limits' share included: IPOPT's bound
    multipliers give it only where a bound alone is active.  None where a step's run stops."""
    weights = criterion_values(spec)
    out: dict[str, float | None] = {}
    for name, (lo, hi, _) in spec.variables.items():
        h = GRADIENT_STEP * (hi - lo)
        J = []
        for sign in (1.0, -1.0):
            res = _resimulate(prob, values | {name: values[name] + sign * h} | weights, t1)
            J.append(criterion_of_run(res, t0, t1)["criterion"] if res.ok else None)
        out[_key(name)] = None if None in J else (J[0] - J[1]) / (2 * h)
    return out


def with_output_dt(prob: Problem, dt: float) -> Problem:
    """The same case on an output grid of dt [s], each integrator call as long as before
    (the integration itself, and so every state, is unchanged: only what is sampled)."""
    s = prob.simulation
    sim = dataclasses.replace(s, dt=dt, window=max(2, int(round(s.window * s.dt / dt))))
    return dataclasses.replace(prob, simulation=sim)


def limit_peaks(prob: Problem, spec: TuneSpec, gains: dict[str, float], t0: float, t1: float,
                dt: float | None = None) -> dict[str, Any]:  # fmt: skip
    """The criterion and the peaks of |beta'| [rad/s] and |tau_rw| [N m] over [t0, t1]
    of the event simulation with these gains, sampled every dt (default
    ``spec.limit_check_dt``; at 1e-5 s the sampled peaks are within ~1e-7 of the
    continuous ones on the locomotion case, while the 1 ms output grid misses ~1.5e-4)."""
    dt = spec.limit_check_dt if dt is None else dt
    res = _resimulate(with_output_dt(prob, dt), gains | criterion_values(spec), t1, metrics=False)
    if not res.ok:
        return {"ok": False, "dt": dt, "stop_reason": res.run.stop_reason}
    c = criterion_of_run(res, t0, t1)
    return {"ok": True, "dt": dt, **c, "omega_max": c["dbeta_peak"] / spec.omega_max,
            "tau_max": c["tau_rw_peak"] / spec.tau_max}  # fmt: skip


LIMIT_TOL = (
    1e-6  # relative: a peak up to (1 + LIMIT_TOL) * limit meets it (the fine grid's resolution)
)
LIMIT_AIM = 3e-7  # a re-solve aims the re-simulated peak of an active limit this far below it
LIMIT_GAP = 3e-6  # and accepts a peak within this much below it


def within_limits(peaks: dict[str, Any]) -> bool:
    """Whether a :func:`limit_peaks` result completed with both peaks within the limits."""
    return bool(
        peaks["ok"] and peaks["omega_max"] <= 1 + LIMIT_TOL and peaks["tau_max"] <= 1 + LIMIT_TOL
    )


def _refined_bounds(sol: OcpSolution, peaks: dict[str, Any]) -> dict[str, float]:
    """New bound factors for the limits that are active at the nodes but whose
    re-simulated peak (relative to the limit) is above it or more than LIMIT_GAP
    below it: f' = f (1 - LIMIT_AIM) / peak (the overshoot between the check points
    measured, then taken off)."""
    new = {}
    for name, f in sol.limit_factors.items():
        active = sol.limits[name] > f * (1 - 1e-4)
        p = peaks[name]
        if active and not 1 - LIMIT_GAP <= p <= 1:
            new[name] = min(1.0, f * (1 - LIMIT_AIM) / p)
    return new


def _solve_within_limits(ocp: MultiPhaseOcp, w0, ip: dict, progress, prob: Problem,
                         spec: TuneSpec, t0: float, t1: float):  # fmt: skip
    """IPOPT, then up to ``spec.limit_refinements`` warm-started re-solves whose bound
    factors are fitted to the re-simulated peaks (fine grid), so that the stated
    limits are met, not a fixed back-off below them.  Returns the best solution
    whose re-simulation stays within the limits (else the last), with the
    iteration history and IPOPT time of all the solves, and a record per solve."""
    sols, records = [], []
    sol = ocp.solve(w0, ip, callback=progress)
    for k in range(spec.limit_refinements + 1):
        peaks = limit_peaks(prob, spec, sol.params, t0, t1)
        within = within_limits(peaks)
        records.append({
            "solve": k, "status": sol.status, "iterations": sol.iterations, "ipopt_s": sol.wall_time_s,
            "bound_factors": dict(sol.limit_factors), "node_ratios": dict(sol.limits),
            "objective_ocp": sol.objective, "criterion_sim": peaks.get("criterion"),
            "peak_ratios": {n: peaks.get(n) for n in sol.limit_factors}, "within_limits": within,
            "gains": {_key(n): v for n, v in sol.params.items()},
        })  # fmt: skip
        sols.append((sol, peaks, within and sol.success))
        new = _refined_bounds(sol, peaks) if sol.success and peaks["ok"] else {}
        if not new or k == spec.limit_refinements:
            break
        ipk = dict(ip)
        if "ipopt.output_file" in ipk:  # one log per solve: ipopt.log, ipopt.1.log, ...
            f = Path(ipk["ipopt.output_file"])
            ipk["ipopt.output_file"] = str(f.with_name(f"{f.stem}.{k + 1}{f.suffix}"))
        sol = ocp.solve(w0, ipk, callback=progress, limit_factors=sol.limit_factors | new, warm=sol)
    good = [i for i, x in enumerate(sols) if x[2]]
    best = min(good, key=lambda i: sols[i][1]["criterion"]) if good else len(sols) - 1
    chosen, peaks, _ = sols[best]
    history = {key: [v for s, _, _ in sols for v in s.history[key]] for key in chosen.history}
    chosen = dataclasses.replace(
        chosen, history=history, iterations=sum(s.iterations for s, _, _ in sols),
        wall_time_s=sum(s.wall_time_s for s, _, _ in sols),
    )  # fmt: skip
    for i, r in enumerate(records):
        r["chosen"] = i == best
    return chosen, peaks, records


MAX_STARTS = 16
START_TIE = 1e-6  # relative: criteria this close are one optimum (the earlier start is kept)
_PRIMES = (2, 3, 5, 7, 11, 13)


def halton(i: int, n: int) -> np.ndarray:
    """Point i (1, 2, ...) of the n-dimensional Halton sequence in (0, 1)^n: the radical
    inverses of i in the first n primes (point 1 is (1/2, 1/3, 1/5, ...))."""
    out = np.zeros(n)
    for d in range(n):
        b, f, k, x = _PRIMES[d], 1.0, i, 0.0
        while k > 0:
            f /= b
            x += f * (k % b)
            k //= b
        out[d] = x
    return out


def start_points(spec: TuneSpec) -> list[dict[str, float]]:
    """The starts of the solves: the start values, then ``spec.starts - 1`` points of the
    Halton sequence over the box of the bounds, lower + h_i (upper - lower), the same
    every run (the NLP's own scaling of the variables is linear in the box too).  The
    dimensions are the variables in the order k_p, k_d, k_i, K_drag, whatever the file's."""
    names = [SHORT[k] for k in SHORT if SHORT[k] in spec.variables]
    lo = np.array([spec.variables[n][0] for n in names])
    hi = np.array([spec.variables[n][1] for n in names])
    pts = [{n: spec.variables[n][2] for n in names}]
    for i in range(1, spec.starts):
        u = lo + halton(i, len(names)) * (hi - lo)
        pts.append({n: float(v) for n, v in zip(names, u)})
    return pts


def _log_of_start(ip: dict, k: int) -> dict:
    """IPOPT's options of start k (0: the first) with its own log, ipopt.start<k+1>.log."""
    if k == 0 or "ipopt.output_file" not in ip:
        return ip
    f = Path(ip["ipopt.output_file"])
    return ip | {"ipopt.output_file": str(f.with_name(f"{f.stem}.start{k + 1}{f.suffix}"))}


def rk4_steps(system: HybridSystem, spec: TuneSpec, base: CaseResult, phases: list[Phase],
              h_lambda: float = 1.0) -> tuple[int, float]:  # fmt: skip
    """RK4 steps per shooting interval that resolve the stiffest closed loop the
    bounds allow: h*|lambda_max| <= h_lambda (RK4's stability limit on the real
    axis is 2.79).  lambda_max is the largest eigenvalue modulus of the
    right-hand side's Jacobian along the empirical run, with the decision
    parameters at their start values and at their upper bounds."""
    run = base.run
    J = {
        m: ca.Function("J", [system.X, system.P], [ca.jacobian(system.rhs[m], system.X)])
        for m in system.modes
    }
    rows = np.linspace(0, len(run.t) - 1, 200).astype(int)
    lam = 0.0
    for corner in ("start", "upper"):
        for r in rows:
            p = run.P[r].copy()
            for n, (_lo, hi, st) in spec.variables.items():
                p[system.param_names.index(n)] = st if corner == "start" else hi
            A = np.asarray(J[system.modes[int(run.mode[r])]](run.X[r], p))
            lam = max(lam, float(np.max(np.abs(np.linalg.eigvals(A)))))
    h_max = max(p.duration_guess / spec.intervals[p.mode] for p in phases)
    return max(spec.steps, int(math.ceil(h_max * lam / h_lambda))), lam


def _key(name: str) -> str:
    """The short name of a tune variable as tune.json writes it (k_p, ..., K_drag)."""
    return _short(name) if name != "K_drag" else name


def start_order(criteria: list[float | None]) -> list[int]:
    """Every start, in the order their solves are tried as the answer: those that converged
    within the limits by choose_start (the best first, one optimum reached twice in start
    order), then the others in start order."""
    left, out = list(criteria), []
    while any(c is not None for c in left):
        k = choose_start(left)
        out.append(k)
        left[k] = None
    return out + [k for k in range(len(criteria)) if k not in out]


def choose_start(criteria: list[float | None]) -> int:
    """The start whose solve is the answer: the least re-simulated criterion among those that
    converged within the limits (None: did not), a later start only if it is lower by more
    than START_TIE (one optimum reached twice keeps the first); 0 if none did."""
    good = [k for k, c in enumerate(criteria) if c is not None]
    if not good:
        return 0
    c_min = min(criteria[k] for k in good)
    return next(k for k in good if criteria[k] <= c_min + START_TIE * abs(c_min))


def starts_summary(starts: list[dict[str, Any]]) -> str:
    """One line on the solves of a multi-start tuning: how many ended within the limits, at
    how many distinct optima (criteria apart by more than START_TIE), which was chosen."""
    ok = sorted(r["criterion_sim"] for r in starts if r["ok"])
    optima = [c for i, c in enumerate(ok) if i == 0 or c > ok[i - 1] * (1 + START_TIE)]
    chosen = next(r["start"] for r in starts if r["chosen"])
    spread = (f", criterion {ok[0]:.6g} to {ok[-1]:.6g} at {len(optima)} distinct "
              f"optim{'a' if len(optima) > 1 else 'um'}") if ok else ""  # fmt: skip
    return (
        f"{len(starts)} starts: {len(ok)} converged within the limits{spread}; "
        f"start {chosen} chosen"
    )


def _start_row(k: int, run: tuple, chosen: bool) -> dict[str, Any]:
    """tune.json's record of start k: where it began, how its solves ended."""
    p0, sol, peaks, _ = run
    row: dict[str, Any] = {"start": k + 1, "from": {_key(n): v for n, v in p0.items()},
                           "chosen": chosen}  # fmt: skip
    if sol is None:
        return row | {"status": "skipped: the roll-out of these values diverges", "ok": False}
    return row | {
        "status": sol.status, "ok": bool(sol.success and within_limits(peaks)),
        "iterations": sol.iterations, "ipopt_s": sol.wall_time_s,
        "tuned": {_key(n): v for n, v in sol.params.items()},
        "criterion_sim": peaks.get("criterion"), "within_limits": within_limits(peaks),
    }  # fmt: skip


@dataclass
class _Setup:
    """What every solve of a tuning needs: the start simulation, the phase plan, the NLP."""

    spec: TuneSpec
    prob: Problem
    start: dict[str, float]  # the start values of the variables
    base: CaseResult
    t0: float
    t1: float
    ocp: MultiPhaseOcp
    ip: dict[str, Any]
    durations: list[float]
    gait: bool
    stab0: Any
    orbit: OrbitBound | None
    steps: int
    lam: float


def _setup(problem_file: ProblemFile, spec: TuneSpec, orbit: OrbitBound | None = None,
           threads: int = 1) -> _Setup:  # fmt: skip
    """Steps (1) and (2) of the module docstring, and the NLP of step (3).  ``orbit``: the
    stability bound's orbit if already made (a worker gets its parent's; its set-up then
    has no analysis of the start gains, ``stab0`` None).  ``threads``: of the NLP's
    derivatives (OcpOptions.threads)."""
    prob = problem_file.cases[spec.case]
    start = {n: v[2] for n, v in spec.variables.items()}
    base = uninterrupted(simulate_problem(prob, overrides=start | criterion_values(spec)))
    if not base.ok:
        raise TuningError(
            f"the simulation at the start values did not complete: {base.run.stop_reason}"
        )
    t0, x0, _ = _start_state(prob, base, spec)
    phases, t1 = phase_plan(base, spec, t0)
    laws = laws_of(prob)
    system = monopod_system(laws[0], laws[1], smooth_eps=SMOOTH_EPS, saturated=SATURATED in laws)
    system = dataclasses.replace(system, values=parameter_values(prob) | criterion_values(spec))
    guards = {g.name: g for g in system.guards}
    # the criterion's integrand: the simulator's own J' (the same in both modes)
    L = system.rhs["flight"][system.state_names.index("J")]
    lim = {
        "omega_max": (system.X[system.state_names.index("dbeta")], spec.omega_max),
        "tau_max": (system.outputs["tau_rw"]["flight"], spec.tau_max),
    }
    mode_path = {"flight": guards["touchdown"].expr, "stance": guards["liftoff"].expr}
    periodic = ("alpha", "dalpha", "dbeta", "int_alpha") if spec.periodic else ()
    if spec.periodic and prob.controllers["wheel"]["law"] != "pid":
        periodic = ("alpha", "dalpha", "dbeta")
    steps, lam = rk4_steps(system, spec, base, phases)
    opts = OcpOptions(intervals=spec.intervals, steps=steps, threads=threads,
                      cascade=spec.formulation == "cascade", compile=spec.compile)  # fmt: skip
    gait = prob.controllers["hip"]["law"] == "gait" and prob.controllers["wheel"]["law"] != "none"
    # the start gains' return map: before the solve only when the OCP needs its orbit (the
    # bound), else after it, with the tuned gains' (a report, not an input of the solve)
    bounded = gait and spec.max_spectral_radius is not None
    stab0 = None
    if not bounded:
        orbit = None
    elif orbit is None:
        stab0 = _stability(prob, start)
        orbit = _orbit_bound(prob, spec, stab0)
    ocp = MultiPhaseOcp(system, OCP_STATES, L, phases, spec.variables, x0,
                        path_limits=lim, periodic=periodic, options=opts, mode_path=mode_path,
                        horizon=(t1 - t0) if spec.time is not None else None,
                        orbit=orbit)  # fmt: skip
    # sb: no IPOPT banner on stdout (``tune --json`` prints JSON only); an option can say otherwise
    ip = {f"ipopt.{k}": v for k, v in ({"sb": "yes"} | spec.ipopt).items()}
    durations = [p.duration_guess for p in phases]
    return _Setup(spec, prob, start, base, t0, t1, ocp, ip, durations, gait, stab0, orbit, steps,
                  lam)  # fmt: skip


def _solve_start(su: _Setup, k: int, p0: dict[str, float], progress=None) -> tuple:
    """Start k (0: the start values) of the tuning: (start values, solution, peaks, records)
    of _solve_within_limits, or (p0, None, None, None) if the roll-out of p0 diverges."""
    w0 = su.ocp.guess(su.durations, p0)
    if not np.isfinite(w0).all():  # the roll-out of these gains diverges: no start
        return p0, None, None, None
    return (p0, *_solve_within_limits(su.ocp, w0, _log_of_start(su.ip, k), progress, su.prob,
                                      su.spec, su.t0, su.t1))  # fmt: skip


_WORKER: dict[str, _Setup] = {}  # a start worker's own set-up (workers.run_pool)


def _worker_setup(problem_file: ProblemFile, spec: TuneSpec, orbit: OrbitBound | None) -> None:
    """A start worker's initializer: its own set-up of the tuning, built once (with the
    parent's orbit of a stability bound: its analysis of the start gains takes seconds)."""
    _WORKER["setup"] = _setup(problem_file, spec, orbit)


def _worker_start(k: int, p0: dict[str, float]) -> tuple:
    """Start k from p0 in a worker (_solve_start on the worker's set-up)."""
    return _solve_start(_WORKER["setup"], k, p0)


def _start_workers(spec: TuneSpec, jobs: int) -> int:
    """The worker processes that solve the starts (1 or less: this process solves them)."""
    return min(jobs, spec.starts)


def _solve_starts(problem_file, su: _Setup, progress, note, jobs: int) -> list[tuple]:
    """Every start's _solve_start, in order: here, or with jobs > 1 (and more than one
    start) over that many worker processes, each of which builds the same set-up once
    (the same NLP, so the same solves bit for bit).  With workers the iterations are not
    reported (``progress``); ``note`` is told each start as it is given out and as it ends."""
    spec = su.spec
    points = start_points(spec)

    def told(k: int, p0: dict[str, float]) -> None:
        if note is not None and spec.starts > 1:
            note(f"start {k + 1}/{spec.starts}: " + ", ".join(f"{_key(n)} = {v:.4g}"
                                                             for n, v in p0.items()))  # fmt: skip

    workers = _start_workers(spec, jobs)
    if workers <= 1:
        runs = []
        for k, p0 in enumerate(points):
            told(k, p0)
            runs.append(_solve_start(su, k, p0, progress))
        return runs
    from .workers import run_pool

    runs: list = [None] * len(points)

    def done(k: int, run: tuple) -> None:
        runs[k] = run
        if note is not None:
            note(f"start {k + 1}/{spec.starts} done: {_start_outcome(run)}")

    if note is not None:
        note(f"{len(points)} starts, {workers} at a time in worker processes:")
    for k, p0 in enumerate(points):
        told(k, p0)
    broken = TuningError(
        "a worker process of the starts ended unexpectedly (out of memory? from a Python "
        'script: is the tuning called under `if __name__ == "__main__":`, which worker '
        "processes need?); to solve the starts one after the other: tune --jobs 1 "
        "(api.tune(jobs=1))"
    )
    run_pool(workers, [(_worker_start, k, p0) for k, p0 in enumerate(points)], done, broken,
             _worker_setup, (problem_file, spec, su.orbit))  # fmt: skip
    return runs


def _start_outcome(run: tuple) -> str:
    """One start's result in a few words (for the note of a finished start)."""
    _, sol, peaks, _ = run
    if sol is None:
        return "the roll-out of these values diverges, not solved"
    crit = peaks.get("criterion") if peaks else None
    value = f", criterion {crit:.6g}" if crit is not None and math.isfinite(crit) else ""
    return f"{sol.status}, {sol.iterations} iterations in {sol.wall_time_s:.1f} s{value}"


def tune(problem_file, spec: TuneSpec, progress=None, note=None, jobs: int = 1,
         threads: int | None = None) -> TuneOutcome:  # fmt: skip
    """Run the whole tuning (see the module docstring).

    With ``spec.starts`` > 1 the NLP is solved from each of start_points (each with its
    limit re-solves) and the best re-simulated criterion among the solves that converged
    within the limits is the answer; ``note(text)`` is told each start.  ``jobs`` > 1
    solves the starts in that many processes at once (the same answer).  ``threads``:
    of the NLP's derivatives when the starts are solved in this process (default: one
    per CPU; a worker solving starts always has one)."""
    began = time.perf_counter()
    if threads is None:
        from .workers import default_jobs

        threads = default_jobs()
    in_workers = _start_workers(spec, jobs) > 1
    su = _setup(problem_file, spec, threads=1 if in_workers else threads)
    prob, base, t0, t1, ocp, gait = su.prob, su.base, su.t0, su.t1, su.ocp, su.gait
    stab0, orbit, steps, lam = su.stab0, su.orbit, su.steps, su.lam
    if in_workers and ocp.exogenous and spec.compile:
        # the workers' derivatives compiled here, once, for all of them to load
        ocp.interval_functions("jac")
        if spec.ipopt.get("hessian_approximation", "exact") == "exact":
            ocp.interval_functions("hess")
    set_up = time.perf_counter()
    runs = _solve_starts(problem_file, su, progress, note, jobs)
    solved = time.perf_counter()
    if all(r[1] is None for r in runs):
        raise TuningError("the roll-out of the start values diverges (non-finite states): "
                          "give other tune.variables.<name>.start values")  # fmt: skip
    empirical = criterion_of_run(base, t0, t1)
    if gait:
        stab0 = stab0 or _stability(prob, su.start)
    # the starts in order of their criterion (converged within the limits first); the answer
    # is the first whose every check holds, else the first one's failure is reported
    order = start_order([r[2]["criterion"] if r[1] is not None and r[1].success
                         and within_limits(r[2]) else None for r in runs])  # fmt: skip
    first = None
    for k in order:
        if runs[k][1] is None:
            continue
        v = _verdict(ocp, prob, spec, runs[k], t0, t1, stab0 if gait else None, orbit)
        first = first or (k, v)
        if not v[0]:
            best, (msgs, resim, tuned_res, stability) = k, v
            break
    else:
        best, (msgs, resim, tuned_res, stability) = first
    _, sol, peaks, refinements = runs[best]
    starts = [_start_row(k, r, k == best) for k, r in enumerate(runs)]
    ok = not msgs
    resim["rk4_steps"] = steps
    resim["lambda_max"] = lam
    gradient = criterion_gradient(prob, spec, sol.params, t0, t1) if tuned_res.ok else {}
    end = time.perf_counter()
    timing = {
        "setup_s": set_up - began,
        "solves_s": solved - set_up,
        "report_s": end - solved,
        "total_s": end - began,
    }
    return TuneOutcome(spec, prob, sol, empirical, resim, tuned_res, t0, t1, ok,
                       "; ".join(msgs) if msgs else "ok", stability, starts, gradient,
                       stability_warnings(stability, spec), timing)  # fmt: skip


UNSTABLE_RADIUS = 1 + 1e-6  # a plain wheel's speed is neutral (multiplier 1 to ~1e-9), not unstable


def stability_warnings(stability: dict | None, spec: TuneSpec) -> list[str]:
    """What the exact return map says against the tuned gains though the criterion is met: a
    Floquet multiplier outside the unit circle (perturbations grow stride to stride, beyond
    what a criterion over a few strides sees)."""
    if not stability or "spectral_radius_tuned" not in stability:
        return []
    r, r0 = stability["spectral_radius_tuned"], stability["spectral_radius_empirical"]
    if not r > UNSTABLE_RADIUS:
        return []
    n = (
        f"{spec.strides} stride{'s' if spec.strides != 1 else ''}"
        if spec.strides
        else "the horizon"
    )
    return [f"the tuned gains are unstable stride to stride: spectral radius {r:.4g} of the "
            f"return map (empirical gains {r0:.4g}); the criterion over {n} does not see "
            "perturbations grow.  Tune over more strides, or bound it with "
            "tune.stability.max_spectral_radius"]  # fmt: skip


def _verdict(ocp: MultiPhaseOcp, prob: Problem, spec: TuneSpec, run: tuple, t0: float,
             t1: float, stab0, orbit) -> tuple[list[str], dict, CaseResult, dict | None]:  # fmt: skip
    """The checks of one start's solve (run = (start values, solution, peaks, refinements)):
    IPOPT's status, the limits at the nodes and on the fine grid, the re-simulation against
    the OCP, and with a gait the exact return map (the spectral radius bound).  Returns
    (what failed, the re-simulation record, the re-simulated run, the stability record)."""
    _, sol, peaks, refinements = run
    tuned_res = _resimulate(prob, sol.params | criterion_values(spec), t1)
    resim = check_resimulation(ocp, sol, tuned_res, spec, t0, t1 - t0)
    resim["limit_check_dt"] = spec.limit_check_dt
    resim["limit_refinements"] = refinements
    msgs = []
    if peaks["ok"]:  # the peaks on the fine grid (the output grid's miss the ones between)
        resim["dbeta_peak"], resim["tau_rw_peak"] = peaks["dbeta_peak"], peaks["tau_rw_peak"]
    else:
        msgs.append(f"the fine-grid limit check did not complete: {peaks['stop_reason']}")
    if not sol.success:
        msgs.append(f"IPOPT ended with {sol.status}")
    for name, ratio in sol.limits.items():
        if ratio > 1 + LIMIT_TOL:
            bound = spec.omega_max if name == "omega_max" else spec.tau_max
            what = "|dbeta|" if name == "omega_max" else "|tau_rw|"
            msgs.append(
                f"the limit {what} <= {name} = {bound:g} is violated by a factor {ratio:.3g}"
            )
    if resim["dbeta_peak"] > spec.omega_max * (1 + LIMIT_TOL):
        msgs.append(
            f"re-simulated, |dbeta| reaches {resim['dbeta_peak']:.4g} rad/s > omega_max = {spec.omega_max:g}"
        )
    if resim["tau_rw_peak"] > spec.tau_max * (1 + LIMIT_TOL):
        msgs.append(
            f"re-simulated, |tau_rw| reaches {resim['tau_rw_peak']:.4g} N m > tau_max = {spec.tau_max:g}"
        )
    if not resim["ok"]:
        msgs.append("the OCP trajectory does not match its re-simulation: " + resim["why"])
    stability = None
    if stab0 is not None:
        empirical = {
            "max_spectral_radius": spec.max_spectral_radius,
            "spectral_radius_empirical": stab0.data["spectral_radius"],
            "periodic_empirical": stab0.data["periodic"],
        }
        try:
            stab1 = _stability(prob, sol.params)
        except SimulationError as e:
            # a failed solve's gains may not even complete a stride: what failed is reported,
            # with the solve's own failures above, instead of ending the tuning on it
            msgs.append(f"the tuned gains' return map could not be computed ({e})")
            return msgs, resim, tuned_res, empirical | {
                "error_tuned": str(e),
                "note": "exact return map (hopper-opt stability) at the empirical gains; at the "
                        "tuned gains it could not be computed",
            }  # fmt: skip
        stability = empirical | {
            "spectral_radius_tuned": stab1.data["spectral_radius"],
            "periodic_tuned": stab1.data["periodic"],
            "gait_spectral_radius": stab1.data["blocks"]["gait_spectral_radius"],
            "attitude_spectral_radius_empirical": stab0.data["blocks"]["attitude_spectral_radius"],
            "attitude_spectral_radius_tuned": stab1.data["blocks"]["attitude_spectral_radius"],
            "multipliers_tuned": stab1.data["multipliers"],
            "directions_tuned": stab1.data["directions"],
            "drift_per_stride_tuned": stab1.data["drift_per_stride"],
            "note": "exact return map (hopper-opt stability) at the empirical and the tuned gains",
        }  # fmt: skip
        if orbit is not None:
            stability.update({
                "power": spec.stability_power,
                "ocp_radius_bound": sol.orbit.get("radius_bound"),
                "ocp_radius_rk4": sol.orbit.get("radius_rk4"),
            })  # fmt: skip
            r = spec.max_spectral_radius
            if not stab1.data["periodic"]:
                msgs.append("the tuned closed loop has no periodic orbit (the spectral radius bound "
                            "assumes one)")  # fmt: skip
            elif stab1.data["spectral_radius"] > r * (1 + 1e-6):
                msgs.append(f"the tuned closed loop's spectral radius "
                            f"{stab1.data['spectral_radius']:.6g} exceeds max_spectral_radius = {r:g} "
                            "(exact return map)")  # fmt: skip
    return msgs, resim, tuned_res, stability


def _stability(prob: Problem, gains: dict[str, float]):
    """The exact return-map analysis (stability.analyse) of the case with these gains."""
    from .stability import analyse

    return analyse(prob, overrides=gains, fd_check=False)


def _orbit_bound(prob: Problem, spec: TuneSpec, stab0) -> OrbitBound:
    """The periodic stride of the empirical gains as an OrbitBound of the OCP.

    The gait's part of the orbit (translation, planner, event times) does not
    depend on the wheel, so the empirical orbit's stride serves every gain.
    """

    d = stab0.data
    r = spec.max_spectral_radius
    if not d["periodic"]:
        raise TuningError("the case at the start gains has no periodic orbit to bound: "
                          f"{d['drift_per_stride']}")  # fmt: skip
    gait_r = d["blocks"]["gait_spectral_radius"]
    if r <= gait_r * (1 + 1e-9):
        raise ProblemFileError(prob.source, "tune.stability.max_spectral_radius",
                               f"must exceed {gait_r:.6g}, the spectral radius of the gait's own "
                               "multipliers (they do not depend on the wheel gains)")  # fmt: skip
    st, rmap = stab0.stride, stab0.map
    names = rmap.names
    x0 = np.array([st.x0[names.index(n)] for n in OCP_STATES])
    pvec = rmap.system.param_vector(rmap.values | criterion_values(spec) | {
        "gait.theta_td": float(st.commands[0]), "gait.psi_td": float(st.commands[1])})  # fmt: skip
    phases = [
        Phase(mode=m, end_guard=rmap.system.guards[gi].name, params=pvec, duration_guess=dur,
              fixed_duration=dur)
        for m, gi, dur in st.segments
    ]  # fmt: skip
    free = tuple(n for n in ("alpha", "dalpha", "int_alpha") if n in rmap.states)
    scale = np.array([d["scale"][n] for n in free])
    return OrbitBound(phases=phases, x0=x0, free=free, max_radius=r, scale=scale,
                      power=spec.stability_power)  # fmt: skip


def check_resimulation(ocp: MultiPhaseOcp, sol: OcpSolution, res: CaseResult, spec: TuneSpec,
                       t_start: float, span: float) -> dict[str, Any]:  # fmt: skip
    """Phase sequence, durations and states of the OCP against the event simulation."""
    run = res.run
    names = run.system.state_names
    sel = [names.index(n) for n in OCP_STATES]
    events = [e for e in run.events if e.t > t_start + 1e-12]
    want = [p.end_guard for p in ocp.phases if p.end_guard is not None]
    got = [e.name for e in events[: len(want)]]
    out: dict[str, Any] = {"phase_sequence_ok": got == want, "ok": False, "why": ""}
    crit = criterion_of_run(res, t_start, t_start + float(np.sum(sol.durations)))
    out.update({"criterion_sim": crit["criterion"], "criterion_ocp": sol.objective,
                "dbeta_peak": crit["dbeta_peak"], "tau_rw_peak": crit["tau_rw_peak"]})  # fmt: skip
    if got != want:
        out["why"] = f"phase sequence {got} != {want}"
        out["max_duration_mismatch_s"] = None
        out["max_state_mismatch"] = None
        return out
    t_ev = np.array([e.t for e in events[: len(want)]]) - t_start
    ends = np.cumsum(sol.durations)[: len(want)]
    dur_err = (
        float(
            np.max(
                np.abs(np.diff(np.concatenate([[0], t_ev])) - np.diff(np.concatenate([[0], ends])))
            )
        )
        if want
        else 0.0
    )
    st_err = 0.0
    by_state: dict[str, float] = {}
    j = 0
    for k, ph in enumerate(ocp.phases):
        x_ocp = sol.nodes[k][-1, : len(OCP_STATES)]
        if ph.end_guard is not None:
            x_sim = events[j].x_pre[sel]
            j += 1
        else:
            row = int(np.argmin(np.abs(run.t - (t_start + float(np.sum(sol.durations))))))
            x_sim = run.X[row, sel]
        scale = np.maximum(1.0, np.abs(x_sim))
        err = np.abs(x_ocp - x_sim) / scale
        st_err = max(st_err, float(np.max(err)))
        for n, v in zip(OCP_STATES, err):
            by_state[n] = max(by_state.get(n, 0.0), float(v))
    out["max_duration_mismatch_s"] = dur_err
    out["max_state_mismatch"] = st_err
    out["state_mismatch_by_state"] = by_state
    out["state_tol"] = spec.state_tol
    out["duration_tol"] = spec.duration_tol
    why = []
    if dur_err > spec.duration_tol:
        why.append(f"phase durations differ by {dur_err:.3g} s > {spec.duration_tol:g} s")
    if st_err > spec.state_tol:
        why.append(f"states differ by {st_err:.3g} (relative to max(1, |x|)) > {spec.state_tol:g}")
    out["ok"] = not why
    out["why"] = "; ".join(why)
    return out


# --------------------------------------------------------------------------- CLI


def _short(name: str) -> str:
    return name.split(".")[-1]


def tuned_fragment(
    out: TuneOutcome, source: str, sets: list[str] | tuple[str, ...] | None = None
) -> str:
    """The tuned.yaml text of a tuning: the case, the problem's name, the wheel
    controller and the tuned parameters (what :func:`read_tuned` reads back), and
    the ``--set`` overrides of the tuning as a record (``sets``, not applied by
    the readers)."""
    # the law and its gains; the motor (tau_sat) is the problem's, not the tuning's result
    wheel = {k: v for k, v in out.problem.controllers["wheel"].items() if k in WHEEL_GAIN_KEYS}
    params = {}
    for n, v in out.solution.params.items():
        if n == "K_drag":
            params["K_drag"] = float(v)
        else:
            wheel[_short(n)] = float(v)
    frag: dict[str, Any] = {"case": out.spec.case, "problem": out.problem.name,
                            "controllers": {"wheel": wheel}}  # fmt: skip
    if params:
        frag["parameters"] = params
    if sets:
        frag["sets"] = [str(a) for a in sets]
    head = (f"# Tuned by hopper-opt tune from {source}, case {out.spec.case}.\n"
            f"# Criterion {out.solution.objective:.6g} (OCP), "
            f"{out.resim['criterion_sim']:.6g} re-simulated; empirical {out.empirical['criterion']:.6g}.\n"
            "# Load with: hopper-opt simulate PROBLEM.yaml --gains tuned.yaml (applied to its case only)\n")  # fmt: skip
    if sets:
        head += (
            "# Tuned with: "
            + " ".join(f"--set {a}" for a in sets)
            + " (a record: not applied by --gains)\n"
        )
    return head + yaml.safe_dump(frag, sort_keys=False)


TUNED_KEYS = ("case", "problem", "controllers", "parameters", "sets")
WHEEL_GAIN_KEYS = ("law", "k_p", "k_d", "k_i")  # what a tuned file gives of controllers.wheel


@dataclass(frozen=True)
class TunedGains:
    """A tuned.yaml fragment, read and validated by :func:`read_tuned` (SI values)."""

    source: str  # the file, as named on the command line
    case: str | None  # the case the gains were tuned for (None: a fragment that names none)
    problem: str | None  # the tuned problem's name (older files: from their header line)
    wheel: dict[str, Any]  # controllers.wheel: law and gains
    parameters: dict[str, float]
    sets: tuple[str, ...] = ()  # the tuning's --set overrides, as recorded

    def as_sets(self) -> list[str]:
        """The gains as --set assignments (exact: floats written in full)."""
        out = [f"controllers.wheel.{k}={_yaml_number(v)}" for k, v in self.wheel.items()]
        return out + [f"parameters.{k}={_yaml_number(v)}" for k, v in self.parameters.items()]

    def case_in(self, pf, case: str | None = None) -> str:
        """The case of the problem file ``pf`` these gains apply to: the recorded one
        (``case``, from --case, must be it), or ``case`` for a fragment that records
        none; a recorded problem name must be ``pf``'s.  ProblemFileError, naming this
        file, on any mismatch."""
        of = f" of {self.problem}" if self.problem else ""
        if self.problem is not None and self.problem != pf.name:
            raise _err(self.source, "", f"tuned for problem {self.problem!r}, not {pf.name!r} "
                       f"({pf.source}); to try these gains there, give them with --set: "
                       f"{' '.join(self.as_sets())}")  # fmt: skip
        if self.case is not None:
            if self.case not in pf.cases:
                raise _err(self.source, "", f"tuned for case {self.case!r}{of}; {pf.source} has no such "
                           f"case (its cases are {', '.join(pf.cases)})")  # fmt: skip
            if case is not None and case != self.case:
                raise _err(self.source, "", f"tuned for case {self.case!r}{of}, not {case!r} "
                           "(leave out --case, or tune that case)")  # fmt: skip
            case = self.case
        elif case is None:
            if len(pf.cases) != 1:
                raise _err(self.source, "", "names no case: give the case with --case (one of "
                           f"{', '.join(pf.cases)})")  # fmt: skip
            case = next(iter(pf.cases))
        elif case not in pf.cases:
            raise _err(
                pf.source, "--case", f"no case {case!r}; the cases are {', '.join(pf.cases)}"
            )
        if pf.cases[case].model != "monopod":
            raise _err(self.source, "", f"holds monopod gains; {pf.source} is a "
                       f"{pf.cases[case].model} problem")  # fmt: skip
        return case


def _yaml_number(v: Any) -> str:
    """A value as --set text that YAML reads back as the same number (or text)."""
    if isinstance(v, str):
        return v
    text = repr(float(v))
    mant, e, exp = text.partition("e")
    if e and "." not in mant:  # YAML 1.1 reads 1e-05 as text: write 1.0e-05
        text = f"{mant}.0e{exp if exp[0] in '+-' else '+' + exp}"
    return text


def read_tuned(path: Path) -> TunedGains:
    """Read and validate a tuned.yaml fragment (as ``hopper-opt tune`` writes it, or
    by hand: case, controllers.wheel, parameters).  Raises ProblemFileError naming
    the file (exit 2) for anything that is not one; older files (no ``problem``
    or ``sets`` key) are read as before."""
    src = str(path)
    text = read_input(Path(path))
    data = load_yaml(text, src)  # a key given twice is an error too
    what = "a tuned.yaml fragment: a mapping with case, controllers: {wheel: ...} and parameters"
    if not isinstance(data, dict):
        raise _err(src, "", f"expected {what}")
    bad = [k for k in data if k not in TUNED_KEYS]
    if bad:
        raise _err(
            src, str(bad[0]), f"unknown key; the keys of a tuned file are {', '.join(TUNED_KEYS)}"
        )
    case = data.get("case")
    if case is not None and (not isinstance(case, str) or not case):
        raise _err(src, "case", f"expected a case name, not {case!r}")
    problem = data.get("problem")
    if problem is not None and not isinstance(problem, str):
        raise _err(src, "problem", f"expected a problem name, not {problem!r}")
    if problem is None:  # older files: "# Tuned by hopper-opt tune from FILE, case CASE."
        for line in text.splitlines():
            if line.startswith("# Tuned by hopper-opt tune from ") and ", case " in line:
                problem = Path(
                    line[len("# Tuned by hopper-opt tune from ") :].rsplit(", case ", 1)[0]
                ).stem
                break
    ctrl = _given(data, "controllers")
    if not isinstance(ctrl, dict):
        raise _err(
            src,
            "controllers",
            f"expected a mapping {{wheel: {{law, k_p, k_d, k_i}}}}, not {ctrl!r}",
        )
    other = [k for k in ctrl if k != "wheel"]
    if other:
        raise _err(src, f"controllers.{other[0]}", "a tuned file sets only controllers.wheel (the "
                   "tuned gains); set other controllers in the problem file or with --set")  # fmt: skip
    wheel_raw = _given(ctrl, "wheel")
    if not isinstance(wheel_raw, dict):
        raise _err(
            src, "controllers.wheel", f"expected a mapping of {', '.join(WHEEL)}, not {wheel_raw!r}"
        )
    wheel = _section(src, "controllers.wheel", wheel_raw, WHEEL, partial=True)
    extra = [k for k in wheel if k not in WHEEL_GAIN_KEYS]
    if extra:  # --gains would override the problem's motor with it
        raise _err(src, f"controllers.wheel.{extra[0]}", "a tuned file gives the wheel law and its "
                   f"gains ({', '.join(WHEEL_GAIN_KEYS)}); the motor's limit is the problem's: "
                   "remove this line, and give a limit in the problem file or with --set")  # fmt: skip
    params_raw = _given(data, "parameters")
    if not isinstance(params_raw, dict):
        raise _err(
            src, "parameters", f"expected a mapping such as {{K_drag: 0.001}}, not {params_raw!r}"
        )
    params = _section(src, "parameters", params_raw, MONOPOD_PARAMETERS, partial=True)
    sets = data.get("sets")
    if sets is None:
        sets = []
    if not isinstance(sets, list) or not all(isinstance(a, str) for a in sets):
        raise _err(src, "sets", "expected a list of the tuning's KEY.PATH=VALUE overrides")
    if not wheel and not params:
        raise _err(src, "", f"holds no gains (expected {what})")
    return TunedGains(source=src, case=case, problem=problem, wheel=wheel, parameters=params,
                      sets=tuple(sets))  # fmt: skip


def load_tuned(path: Path, tuned: TunedGains, sets: list[str] | None = None,
               case: str | None = None):  # fmt: skip
    """The problem file at ``path`` (with ``sets``) and the case the tuned gains are
    for (:meth:`TunedGains.case_in`), the gains applied to that case only:
    (plain ProblemFile, ProblemFile with the tuned case replaced, case)."""
    plain = load_problem(path, sets, case=case)
    case = tuned.case_in(plain, case)
    with_gains = load_problem(path, list(sets or []) + tuned.as_sets(), case=case)
    cases = dict(plain.cases)
    cases[case] = with_gains.cases[case]
    return plain, dataclasses.replace(plain, cases=cases), case


def _progress(args):
    quiet = getattr(args, "quiet", False) or getattr(args, "json", False)
    if quiet or not (sys.stdout.isatty() or getattr(args, "progress", False)):
        return None

    live = sys.stdout.isatty()  # one line rewritten on a terminal, a line per iteration in a file

    def show(it: int, f: float, inf: float, p: dict) -> None:
        gains = " ".join(f"{_short(k)}={v:.4g}" for k, v in p.items())
        line = f"  iter {it:3d}  objective {f:.6g}  infeasibility {inf:.2e}  {gains}"
        print(f"\r{line}   " if live else line, end="" if live else "\n", flush=True)

    show.live = live

    return show


def _chosen(out: TuneOutcome) -> int:
    """The index of the start whose solve is the answer (0 for a single start)."""
    return next((i for i, r in enumerate(out.starts) if r["chosen"]), 0)


def _figures(out: TuneOutcome, outdir: Path) -> None:
    import matplotlib.pyplot as plt

    from .figures import plot_convergence

    k = _chosen(out)
    start = f"start {k + 1} of {len(out.starts)}, the chosen one" if len(out.starts) > 1 else ""
    fig, _ = plot_convergence(out.solution.history, out.solution.status,
                              solves=out.resim.get("limit_refinements"), start=start)  # fmt: skip
    fig.tight_layout()
    atomic_savefig(fig, outdir / "convergence.png")
    plt.close(fig)
    # OCP nodes over the re-simulation
    run = out.tuned_result.run
    t_shift = out.t0
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    idx = {n: OCP_STATES.index(n) for n in ("alpha", "dbeta", "z_b")}
    for ax, n, lab in zip(
        axes, ("alpha", "dbeta", "z_b"), (r"$\alpha$ [rad]", r"$\dot\beta$ [rad/s]", "$z_b$ [m]")
    ):
        ax.plot(run.t, run.column(n), lw=1, label="re-simulation (event simulator)")
        tk = t_shift
        for k, nodes in enumerate(out.solution.nodes):
            T = out.solution.durations[k]
            tt = tk + np.linspace(0, T, nodes.shape[0])
            ax.plot(
                tt,
                nodes[:, idx[n]],
                ".",
                ms=3,
                color="tab:red",
                label="OCP nodes" if k == 0 else None,
            )
            tk += T
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Tuned gains: OCP trajectory over its re-simulation", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, outdir / "ocp_vs_resimulation.png")
    plt.close(fig)


# a tuning's files, and the comparison of its gains that `compare` writes beside them (set aside
# with it: a comparison left beside a new tuning would pass for one of the new gains)
TUNE_RESULTS = (
    "tuned.yaml",
    "tune.json",
    "convergence.png",
    "ocp_vs_resimulation.png",
    "ipopt.log",
    "compare.json",
    "compare.md",
    "compare.png",
)
PREVIOUS = "previous"  # OUT/previous/: the last good tuning, set aside while a new one runs
# what simulate --gains and stability --tuned make from OUT/tuned.yaml, by default in OUT/
DERIVED = ("simulate", "stability")
INTERRUPTED = "interrupted"  # OUT/interrupted/: the IPOPT logs of a tuning stopped by Ctrl-C


# the logs of the re-solves (ipopt.1.log, ...) and of the other starts (ipopt.start2.log,
# ipopt.start2.1.log, ...); ipopt.log itself is in TUNE_RESULTS
IPOPT_LOG = re.compile(r"ipopt(\.start\d+)?(\.\d+)?\.log")


def _tune_results(outdir: Path) -> list[Path]:
    """The files of a tuning in ``outdir``: TUNE_RESULTS and the other solves' IPOPT logs,
    then the folders made from its tuned.yaml (DERIVED)."""
    files = [outdir / f for f in TUNE_RESULTS if (outdir / f).is_file()]
    return files + sorted(p for p in outdir.glob("ipopt.*.log")
                          if IPOPT_LOG.fullmatch(p.name) and p.is_file()) + _derived_folders(outdir)  # fmt: skip


def derived_folder(tuned: Path | str, what: str) -> Path:
    """The default output folder of ``simulate --gains`` (what = "simulate") or
    ``stability --tuned`` ("stability") for a tuned file: DERIVED's folder beside it, which a
    new tuning into that folder sets aside with the earlier one."""
    if what not in DERIVED:
        raise ValueError(f"{what!r} is not one of {DERIVED}")
    return Path(tuned).parent / what


def _derived_folders(outdir: Path) -> list[Path]:
    """The folders that ``simulate --gains`` and ``stability --tuned`` write beside a
    tuned.yaml by default: OUT/simulate/ and OUT/stability/ (DERIVED), where they exist."""
    return [outdir / d for d in DERIVED if (outdir / d).is_dir()]


def _remove(p: Path) -> None:
    """Remove a file of a tuning, or a folder made from it."""
    if p.is_dir():
        shutil.rmtree(p)
    else:
        p.unlink()


def _set_aside(outdir: Path) -> Path | None:
    """Move an earlier tuning out of the way before a new one starts, so that
    nothing in ``outdir`` can pass for the new run's result: one with a tuned.yaml
    goes whole to OUT/previous/ (replacing what was there), a failed one's report
    is removed.  Returns OUT/previous/ if it holds a tuning afterwards."""
    old = _tune_results(outdir) if outdir.is_dir() else []
    prev = outdir / PREVIOUS
    if (outdir / "tuned.yaml") in old:
        prev.mkdir(exist_ok=True)
        for p in _tune_results(prev):
            _remove(p)
        for p in old:
            os.replace(p, prev / p.name)
    else:
        for p in old:
            _remove(p)
    return prev if (prev / "tuned.yaml").is_file() else None


def _put_back(outdir: Path) -> None:
    """Undo _set_aside: the tuning in OUT/previous/ back in ``outdir`` (whose own tuning
    files must be gone), and OUT/previous/ removed if that leaves it empty."""
    prev = outdir / PREVIOUS
    for p in _tune_results(prev):
        os.replace(p, outdir / p.name)
    try:
        prev.rmdir()
    except OSError:
        pass  # something else is kept there


def _keep_interrupted(outdir: Path, logs: list[Path]) -> Path | None:
    """OUT/interrupted/ holding ``logs`` (moved there) and nothing else; removed when there
    are none.  Returns the folder if it holds logs."""
    folder = outdir / INTERRUPTED
    if folder.is_dir():
        for p in folder.glob("ipopt*.log"):
            p.unlink()
    if not logs:
        try:
            folder.rmdir()
        except OSError:
            pass  # absent, or something else is kept there
        return None
    folder.mkdir(exist_ok=True)
    for p in logs:
        os.replace(p, folder / p.name)
    return folder


def _drop_previous(outdir: Path) -> None:
    """Remove OUT/previous/ once a new tuning has succeeded (it replaces it)."""
    prev = outdir / PREVIOUS
    if prev.is_dir():
        for p in _tune_results(prev):
            _remove(p)
        try:
            prev.rmdir()
        except OSError:
            pass  # something else is kept there


def _check_tune_out(outdir: Path) -> None:
    from .results import check_out_dir

    check_out_dir(outdir)
    for sub, why in ((PREVIOUS, "a new tuning keeps the previous one there"),
                     (INTERRUPTED, "an interrupted tuning keeps its IPOPT logs there")):  # fmt: skip
        if (outdir / sub).exists() and not (outdir / sub).is_dir():
            raise ProblemFileError(f"--out {outdir}", "", f"{outdir / sub} exists and is not a "
                                   f"folder ({why})")  # fmt: skip


def run_tune(args) -> int:
    """`hopper-opt tune PROBLEM.yaml [--case NAME] [--set K=V] [--out DIR]`.

    Every input is checked before anything runs (exit 2, nothing written).  An
    earlier tuning in the output folder is set aside first (_set_aside); if this
    one fails before its report is written, its partial files are removed (the
    IPOPT logs are kept) and a folder it created empty is removed too.  Input refused
    only once the tuning has begun (a stability bound below the gait's own radius) and
    Ctrl-C leave the folder as it was: the partial files are removed and the earlier
    tuning is put back (_put_back); Ctrl-C keeps the run's IPOPT logs in OUT/interrupted/."""
    path = Path(args.problem)
    sets = list(getattr(args, "set", None) or [])
    pf = load_problem(path, sets)
    spec = parse_tune_of(pf, str(path), sets, case=getattr(args, "case", None))
    jobs = getattr(args, "jobs", None)
    if jobs is not None:
        from .workers import check_jobs

        check_jobs(jobs)
    outdir = Path(args.out) if args.out else Path("results") / pf.name / "tune"
    _check_tune_out(outdir)
    fresh = not outdir.exists()
    moved = (outdir / "tuned.yaml").is_file()  # _set_aside moves this tuning to previous/
    previous = _set_aside(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    _keep_interrupted(outdir, [])  # the logs of an earlier interrupted tuning are superseded
    try:
        began = time.perf_counter()
        report, out = _tune_and_write(args, pf, spec, path, outdir, sets)
        if stop_signal():  # Ctrl-C or SIGTERM, its KeyboardInterrupt lost inside CasADi
            raise KeyboardInterrupt
    except BaseException as err:
        # refused input writes nothing; a crash keeps its logs to be looked at, and Ctrl-C
        # (or SIGTERM, whatever error it made on the way) keeps them in OUT/interrupted/,
        # where they cannot pass for a tuning's
        interrupted = isinstance(err, KeyboardInterrupt) or stop_signal() is not None
        as_before = interrupted or isinstance(err, ProblemFileError)
        if interrupted:
            kept = _keep_interrupted(
                outdir, [p for p in _tune_results(outdir) if p.suffix == ".log"]
            )
            if kept is not None and not getattr(args, "quiet", False):
                print(f"note: the interrupted tuning's IPOPT logs are in {kept}", file=sys.stderr)
        for p in _tune_results(outdir):
            if as_before or p.suffix != ".log":
                _remove(p)
        if as_before and moved:
            _put_back(outdir)
            previous = None
        if fresh:
            try:
                outdir.rmdir()  # only if empty
            except OSError:
                pass
        if previous is not None and not getattr(args, "quiet", False):
            print(f"note: the previous tuning is kept in {previous}", file=sys.stderr)
        raise
    if out.ok:
        _drop_previous(outdir)
    sol = out.solution
    if getattr(args, "json", False):
        print(json.dumps(json.loads(json_text(report))))
    elif not getattr(args, "quiet", False):
        gains = ", ".join(f"{k} = {v:.6g}" for k, v in report["tuned"].items())
        print(
            f"{pf.name}/{spec.case}: {sol.status} in {sol.iterations} iterations, IPOPT "
            f"{sol.wall_time_s:.2f} s of {time.perf_counter() - began:.1f} s "
            f"({'cascade' if sol.exogenous else 'full'} NLP, {sol.n_variables} variables); {gains}"
        )
        if out.ok:
            print(f"  criterion {out.empirical['criterion']:.6g} (empirical) -> {out.resim['criterion_sim']:.6g} "
                  f"(tuned, re-simulated), {100 * report['improvement']:.1f} % lower -> {outdir}")  # fmt: skip
        if report["active"]:  # the bounds and limits that hold the answer (tune.json: active)
            held = [a.split(" (")[0] if a.startswith(("omega_max", "tau_max")) else a
                    for a in report["active"]]  # fmt: skip
            print(f"  at a bound or limit: {'; '.join(held)}")
        if len(out.starts) > 1:
            print(f"  {starts_summary(out.starts)}")
    if not getattr(args, "quiet", False):
        for w in out.warnings if out.ok else []:
            print(f"warning: {w}", file=sys.stderr)
    if not out.ok:
        kept = f"; the previous tuning is kept in {previous}" if previous is not None else ""
        raise TuningError(
            f"tuning failed: {out.message} (no tuned.yaml written; see {outdir / 'tune.json'}{kept})"
        )
    return 0


def tune_report(out: TuneOutcome, log_path: Path | None = None) -> dict[str, Any]:
    """tune.json of a tuning but for the command's own keys (``sets``, ``problem``):
    ``ipopt_log`` names the answer's log beside ``log_path`` (None: no log was written)."""
    spec = out.spec
    sol = out.solution
    multipliers = {_key(n): -sol.multipliers[n] for n in sol.params}
    active = []
    for n, (lo, hi, _) in spec.variables.items():
        v = sol.params[n]
        tol = 1e-6 * max(1.0, abs(hi - lo))
        if abs(v - lo) <= tol:
            active.append(f"{_key(n)} = lower bound {lo:g}")
        if abs(v - hi) <= tol:
            active.append(f"{_key(n)} = upper bound {hi:g}")
    for name, ratio in sol.limits.items():
        f = sol.limit_factors.get(name, 1.0)
        if ratio > f * (1 - 1e-4):  # held at its bound there
            what = "dbeta" if name == "omega_max" else "tau_rw"
            peak = out.resim["dbeta_peak" if name == "omega_max" else "tau_rw_peak"]
            lim = spec.omega_max if name == "omega_max" else spec.tau_max
            active.append(f"{name} (|{what}| reaches {ratio:.6f} of the limit at the nodes and inner RK4 "
                          f"steps, {f:.6f} allowed there; {peak / lim:.6f} re-simulated on a "
                          f"{spec.limit_check_dt:g} s grid)")  # fmt: skip
    return {
        "status": sol.status,
        "ok": out.ok,
        "message": out.message,
        "case": spec.case,
        "iterations": sol.iterations,
        "objective": sol.objective,
        "infeasibility": sol.infeasibility,
        "wall_time_s": sol.wall_time_s,
        "timing": out.timing,
        "tuned": {_key(n): v for n, v in sol.params.items()},
        # where the answer's solve started: the start values, or the chosen start's point
        "start": (
            out.starts[_chosen(out)]["from"]
            if out.starts
            else {_key(n): v[2] for n, v in spec.variables.items()}
        ),
        "bounds": {_key(n): [v[0], v[1]] for n, v in spec.variables.items()},
        "gradient": out.gradient,
        "gradient_note": "d criterion / d value at the solution, per unit of the value: central "
        f"differences of the re-simulated criterion (step {GRADIENT_STEP:g} of "
        "the bound range), the active limits' share included",
        "bound_multipliers": multipliers,
        "bound_multipliers_note": "minus IPOPT's bound multipliers: what moving a bound would "
        "change the optimum by, per unit (zero where no bound is active)",
        "active": active,
        "limits_ratio": sol.limits,
        "criterion_empirical": out.empirical["criterion"],
        "criterion_tuned_resimulated": out.resim["criterion_sim"],
        "improvement": 1 - out.resim["criterion_sim"] / out.empirical["criterion"],
        "warnings": out.warnings,
        "horizon": {"t0": out.t0, "t1": out.t1, "strides": spec.strides, "time": spec.time},
        "resimulation": out.resim,
        "nlp": {
            # what was built: cascade is asked for by default, and falls back to full when
            # the tuned values reach the events (tune.formulation_requested)
            "formulation": "cascade" if sol.exogenous else "full",
            "formulation_requested": spec.formulation,
            # the cascade's interval derivatives compiled to C or interpreted (tune.compile),
            # or CasADi's of the whole NLP (full)
            "derivatives": sol.derivatives,
            # the states held as the run's numbers (cascade); empty: every state was a variable
            "exogenous_states": list(sol.exogenous),
            "variables": sol.n_variables,
            "constraints": sol.n_constraints,
            "jacobian_nonzeros": sol.jac_nnz,
        },
        "ipopt_log": (
            None
            if log_path is None
            else log_path.name
            if _chosen(out) == 0
            else f"{log_path.stem}.start{_chosen(out) + 1}{log_path.suffix}"
        ),  # the answer's
        "starts": out.starts,  # one row per start (tune.starts), the chosen one marked
        "iterations_all_starts": sum(r.get("iterations", 0) for r in out.starts),
        "ipopt_s_all_starts": sum(r.get("ipopt_s", 0.0) for r in out.starts),
        "stability": out.stability,
    }


def _tune_and_write(args, pf, spec: TuneSpec, path: Path, outdir: Path, sets: list[str]):
    """The tuning of run_tune and its files: (the tune.json report, the TuneOutcome)."""
    log_path = outdir / "ipopt.log"
    spec = dataclasses.replace(spec, ipopt={"output_file": str(log_path), "print_level": 0,
                                            "file_print_level": 5, **spec.ipopt})  # fmt: skip
    show = _progress(args)
    quiet = getattr(args, "quiet", False) or getattr(args, "json", False)

    from .workers import default_jobs

    jobs = min(getattr(args, "jobs", None) or default_jobs(), spec.starts)
    # a live progress line that the next print must end (none when workers solve the starts)
    live = show is not None and show.live and jobs <= 1

    def note(text: str) -> None:
        if not quiet:
            print(("\n" if live and note.said else "") + f"  {text}", flush=True)
        note.said = True

    note.said = False
    out = tune(pf, spec, progress=show, note=note, jobs=jobs)
    if live:
        print()
    report = tune_report(out, log_path) | {
        "sets": list(sets),  # the --set overrides of this tuning
        "problem": pf.name,
        "jobs": jobs,  # processes that solved the starts (1: the command's own)
    }
    _figures(out, outdir)
    atomic_write_text(outdir / "tune.json", json_text(report))
    if out.ok:
        atomic_write_text(outdir / "tuned.yaml", tuned_fragment(out, str(path), sets))
    return report, out


def run_compare(args) -> int:
    """`hopper-opt compare PROBLEM.yaml [--tuned FILE] [--case NAME] [--set K=V] [--out DIR]`:
    the tuned file's case, simulated with the empirical and the tuned gains."""
    from .results import check_out_dir

    path = Path(args.problem)
    sets = list(getattr(args, "set", None) or [])
    pf = load_problem(path, sets, case=getattr(args, "case", None))
    if getattr(args, "case", None) is not None:
        pf.case(args.case)  # an unknown case is named before any file is looked for
    check_tune_section(pf, str(path), sets)  # and the tune section, naming a --set's value
    # by default beside the tuned file, whose tuning's other files are there
    if args.out:
        outdir = Path(args.out)
    elif args.tuned:
        outdir = Path(args.tuned).parent
    else:
        outdir = Path("results") / pf.name / "tune"
    tuned_path = Path(args.tuned) if args.tuned else outdir / "tuned.yaml"
    if not tuned_path.exists():
        prev = tuned_path.parent / PREVIOUS / "tuned.yaml"
        hint = (f"; the last good tuning is {prev}, give it with --tuned" if not args.tuned and prev.is_file()
                else " (run hopper-opt tune first, or give --tuned)")  # fmt: skip
        raise ProblemFileError(str(tuned_path), "", "no such file" + hint)
    tuned = read_tuned(tuned_path)
    case = getattr(args, "case", None)
    if case is None and tuned.case is None:  # a fragment naming no case: the tune section's
        case = parse_tune_of(pf, str(path), sets, tuning=False).case
    _, tuned_pf, case = load_tuned(path, tuned, sets, case)
    try:
        spec = parse_tune_of(pf, str(path), sets, case=case, tuning=False)
    except ProblemFileError as e:
        if getattr(args, "case", None) is not None or tuned.case is None:
            raise
        # the case came from the tuned file: say so, the tune section may not fit it
        raise ProblemFileError(e.source, e.path, f"{e.expected}; the case {case} is the one "
                               f"{tuned_path} was tuned for") from None  # fmt: skip
    check_out_dir(outdir)
    if not getattr(args, "quiet", False) and tuned_on_another_case(path, tuned, sets, case):
        print(f"note: {tuned_path} was tuned with {sets_text(tuned.sets)}, compared with "
              f"{sets_text(sets)}", file=sys.stderr)  # fmt: skip
    report, results = compare_report(pf.name, case, spec, pf.cases[case], tuned_pf.cases[case])
    report |= {"tuned_file": str(tuned_path), "sets": sets, "tuned_sets": list(tuned.sets)}
    rows = {k: report[k] for k in ("empirical", "tuned")}
    outdir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(outdir / "compare.json", json_text(report))
    atomic_write_text(outdir / "compare.md", compare_table(report, spec))
    _compare_figures(results, outdir, rows)
    if not getattr(args, "quiet", False):
        e, t = rows["empirical"]["criterion"], rows["tuned"]["criterion"]
        print(
            f"{pf.name}/{case}: criterion {e:.6g} (empirical) vs {t:.6g} (tuned), {100 * (1 - t / e):.1f} % lower -> {outdir / 'compare.md'}"
        )
    return 0


def compare_report(name: str, case: str, spec: TuneSpec, emp: Problem,
                   tun: Problem) -> tuple[dict[str, Any], dict[str, CaseResult]]:  # fmt: skip
    """compare.json (without the files' names) of a case with the empirical gains
    (``emp``) and the tuned ones (``tun``), and the two simulations."""
    rows, results = {}, {}
    for label, prob in (("empirical", emp), ("tuned", tun)):
        rows[label], results[label] = compare_row(prob, spec, label)
    report = {"problem": name, "case": case, "criterion_definition": CRITERION,
              "weights": {"w_alpha": spec.w_alpha, "w_omega": spec.w_omega, "w_tau": spec.w_tau,
                          "w_drag": spec.w_drag, "omega_max": spec.omega_max, "tau_max": spec.tau_max},
              "empirical": rows["empirical"], "tuned": rows["tuned"],
              "bounds": {_short(n): [v[0], v[1]] for n, v in spec.variables.items()},
              "robustness": robustness(emp, tun, spec)}  # fmt: skip
    return report, results


def tuned_on_another_case(path: Path, tuned: TunedGains, sets: list[str], case: str,
                          tuning: bool = True) -> bool:  # fmt: skip
    """Whether ``case`` of the problem file at ``path`` with ``sets`` is another system
    than the one the gains were tuned on (the file with the tuning's recorded --set
    overrides): other parameters, initial state, controllers (the wheel's gains
    aside: its saturation counts) or disturbance, and with ``tuning`` also another
    tuning (the validated tune section).  The same values count as the same, however written."""
    if list(tuned.sets) == list(sets):
        return False
    try:
        then_pf = load_problem(path, list(tuned.sets), case=case)
    except ProblemFileError:  # the recorded overrides no longer apply
        return True
    if case not in then_pf.cases:
        return True
    now_pf = load_problem(path, sets, case=case)

    def system(pf: ProblemFile) -> tuple:
        p = pf.cases[case]
        ctrl = {k: v for k, v in p.controllers.items() if k != "wheel"}
        ctrl["wheel.tau_sat"] = p.controllers["wheel"].get("tau_sat", 0.0)  # the motor, not a gain
        key = (p.parameters, p.initial_state, p.initial_phase, ctrl, p.disturbance)
        return key + (parse_tune(pf, str(path), case=case, tuning=False),) if tuning else key

    try:
        return system(then_pf) != system(now_pf)
    except ProblemFileError:  # the tuning's own tune section no longer validates
        return True


def sets_text(sets) -> str:
    """--set overrides as the command line gives them ("no --set" for none)."""
    return " ".join(f"--set {a}" for a in sets) if sets else "no --set"


STEADY_S = 2.0  # s: compare's steady state, the end of the full run
# compare's robustness rows: one change at a time, (label, section, name, factor, offset)
ROBUSTNESS = (
    ("I_b -10 %", "parameters", "I_b", 0.9, 0.0),
    ("I_b +10 %", "parameters", "I_b", 1.1, 0.0),
    ("m_b -10 %", "parameters", "m_b", 0.9, 0.0),
    ("m_b +10 %", "parameters", "m_b", 1.1, 0.0),
    ("start tilted, alpha +0.05 rad", "initial_state", "alpha", 1.0, 0.05),
)


def sampled_radius(T: float, I_b: float, k_p: float, k_d: float, k_i: float = 0.0) -> float:
    """Spectral radius of the body-attitude loop with the wheel law run as a sampled
    controller: tau_rw = k_p alpha + k_d alpha' + k_i int(alpha) measured every T [s]
    and held (zero-order hold) on I_b alpha'' = -tau_rw - tau_hip [kg m^2].

    Exact for the monopod's hip laws, which act on the absolute leg angle: tau_hip
    does not depend on the attitude (an input to this loop), and neither does the
    drag.  The state (alpha, alpha'[, int alpha]) steps by exp of the augmented
    matrix [[A T, B T], [0, 0]]; the integral is left out when k_i = 0."""
    from scipy.linalg import expm

    n = 3 if k_i else 2
    A = np.zeros((n, n))
    A[0, 1] = 1.0
    if k_i:
        A[2, 0] = 1.0
    B = np.zeros((n, 1))
    B[1, 0] = -1.0 / I_b
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = A * T, B * T
    E = expm(M)
    K = np.array([[k_p, k_d, k_i][:n]])
    return float(np.max(np.abs(np.linalg.eigvals(E[:n, :n] + E[:n, n:] @ K))))


def sampled_period_limit(I_b: float, k_p: float, k_d: float, k_i: float = 0.0) -> float | None:
    """The longest sampling period [s] (to 1e-3 relative) for which the sampled wheel
    law keeps the attitude loop stable (:func:`sampled_radius` < 1).  None if the
    continuous loop is not asymptotically stable (Routh: I_b s^2 + k_d s + k_p, or
    I_b s^3 + k_d s^2 + k_p s + k_i with k_d k_p > I_b k_i), so that no period is
    short enough; 10 s if every period up to 10 s is stable.  The periods are scanned
    down from 10 s by halves to the first stable one, then bisected."""
    if k_i:
        hurwitz = k_p > 0 and k_d > 0 and k_i > 0 and k_d * k_p > I_b * k_i
    else:
        hurwitz = k_p > 0 and k_d > 0
    if not hurwitz:
        return None
    stable = lambda T: sampled_radius(T, I_b, k_p, k_d, k_i) < 1.0  # noqa: E731
    hi = 10.0
    if stable(hi):
        return hi
    lo = hi / 2
    while not stable(lo):
        if lo < 1e-12:  # stable in continuous time, but below what a radius resolves
            return lo
        lo, hi = lo / 2, lo
    while hi / lo > 1.001:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def perturbed(prob: Problem, section: str, name: str, factor: float, offset: float) -> Problem:
    """The case with one value of ``parameters`` or ``initial_state`` changed to
    factor*value + offset (SI)."""
    values = dict(getattr(prob, section))
    values[name] = factor * values.get(name, 0.0) + offset
    return dataclasses.replace(prob, **{section: values})


def robustness(emp: Problem, tun: Problem, spec: TuneSpec) -> list[dict[str, Any]]:
    """Both gain sets re-simulated under each change of ROBUSTNESS: the criterion over
    the changed run's own tuning horizon, and the peaks over the whole run against
    the limits (on the output grid, simulation.dt)."""
    rows = []
    for label, section, name, factor, offset in ROBUSTNESS:
        row: dict[str, Any] = {"change": label}
        for side, prob in (("empirical", emp), ("tuned", tun)):
            res = uninterrupted(simulate_problem(perturbed(prob, section, name, factor, offset),
                                                 overrides=criterion_values(spec)))  # fmt: skip
            r: dict[str, Any] = {"ok": res.ok, "stop_reason": res.run.stop_reason}
            if res.ok:
                try:
                    t0, _, _ = _start_state(prob, res, spec)
                    _, t1 = phase_plan(res, spec, t0)
                    r["criterion"] = criterion_of_run(res, t0, t1)["criterion"]
                except (ProblemFileError, TuningError) as err:  # fewer strides than asked
                    r["criterion"], r["stop_reason"] = None, str(err)
            r["tau_rw_peak_ratio"] = res.metrics["tau_rw_peak"] / spec.tau_max
            r["dbeta_peak_ratio"] = res.metrics["dbeta_peak"] / spec.omega_max
            row[side] = r
        rows.append(row)
    return rows


def _robustness_lines(report: dict, spec: TuneSpec) -> list[str]:
    rows = report.get("robustness")
    if not rows:
        return []

    def cell(r: dict) -> str:
        if r.get("criterion") is None:
            return f"stopped: {r['stop_reason']}"
        flag = " **over**" if r["tau_rw_peak_ratio"] > 1 or r["dbeta_peak_ratio"] > 1 else ""
        return f"{r['criterion']:.4g} / {r['tau_rw_peak_ratio']:.3f} / {r['dbeta_peak_ratio']:.3f}{flag}"

    lines = ["", "Robustness: each gain set re-simulated with one change (criterion over the "
             "run's tuning horizon / peak |tau_rw| / tau_max / peak |dbeta| / omega_max, the "
             "peaks over the whole run on the output grid; **over**: a limit exceeded):", "",
             "| change | empirical | tuned |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {r['change']} | {cell(r['empirical'])} | {cell(r['tuned'])} |" for r in rows]
    return lines


def _sampling_lines(e: dict, t: dict) -> list[str]:
    """A sentence on the longest zero-order-hold sampling period of each wheel law."""
    if "sampling_period_max_s" not in e:
        return []

    def ms(v) -> str:
        if v is None:
            return "none (the continuous loop is unstable)"
        return "10 s or more" if v >= 10.0 else f"{1e3 * v:.3g} ms"

    te, tt = e["sampling_period_max_s"], t["sampling_period_max_s"]
    s = (f"Run as a sampled controller (zero-order hold), the wheel law keeps the attitude loop "
         f"stable up to a period of {ms(te)} (empirical), {ms(tt)} (tuned)")  # fmt: skip
    if tt is not None and tt < 1e-3:
        s += ": the tuned gains need a controller faster than 1 kHz"
    return ["", s + " (exact for the attitude loop: the hip torque does not depend on it)."]


def _bound_lines(report: dict) -> list[str]:
    """A sentence naming the tuned values that sit on a bound of their search range."""
    at = []
    for name, (lo, hi) in (report.get("bounds") or {}).items():
        v = report["tuned"]["gains"].get(name)
        if v is None:
            continue
        tol = 1e-6 * (hi - lo)
        if abs(v - lo) <= tol:
            at.append(f"{name} = {v:.4g} (lower bound)")
        elif abs(v - hi) <= tol:
            at.append(f"{name} = {v:.4g} (upper bound)")
    if not at:
        return []
    return [
        "",
        f"On a bound of the search range: {', '.join(at)}. There the bound, not the "
        "criterion, sets the value: widen it (tune.variables) to see where the criterion "
        "would take it.",
    ]


def compare_row(prob: Problem, spec: TuneSpec, label: str) -> tuple[dict[str, Any], CaseResult]:
    """One side of ``compare``: the case simulated with the criterion's weights, its
    metrics over the tuning horizon, the limits checked on the fine grid
    (:func:`limit_peaks`); and the simulation.  Raises TuningError if either run stops."""
    res = uninterrupted(simulate_problem(prob, overrides=criterion_values(spec)))
    if not res.ok:
        raise TuningError(f"the {label} simulation did not complete: {res.run.stop_reason}")
    t0, _, _ = _start_state(prob, res, spec)
    _, t1 = phase_plan(res, spec, t0)
    pk = limit_peaks(prob, spec, {}, t0, t1)  # the peaks between the output samples too
    if not pk["ok"]:
        raise TuningError(f"the {label} limit check ({spec.limit_check_dt:g} s grid) did not "
                          f"complete: {pk['stop_reason']}")  # fmt: skip
    crit = criterion_of_run(res, t0, t1) | {k: pk[k] for k in ("dbeta_peak", "tau_rw_peak")}
    return _compare_metrics(prob, res, crit, spec, t0, t1, within_limits(pk)), res


def _compare_metrics(prob, res, crit, spec, t0, t1, limits_ok: bool) -> dict[str, Any]:
    m = res.metrics
    run = res.run
    sel = (run.t >= t0) & (run.t <= t1)
    alpha = run.column("alpha")[sel]
    gains = {k: prob.controllers["wheel"][k] for k in ("k_p", "k_d", "k_i")}
    gains["K_drag"] = prob.parameters["K_drag"]
    gains["law"] = prob.controllers["wheel"]["law"]
    n_str = sum(e.name == "touchdown" for e in run.events if t0 < e.t <= t1)
    E = run.column("E_drag")
    e_drag = float(np.interp(t1, run.t, E) - np.interp(t0, run.t, E))
    w = prob.controllers["wheel"]
    k_i = w["k_i"] if w["law"] == "pid" else 0.0
    T_max = sampled_period_limit(prob.parameters["I_b"], w["k_p"], w["k_d"], k_i)
    out = {
        "gains": gains,
        "sampling_period_max_s": T_max,
        "criterion": crit["criterion"],
        "horizon_s": [t0, t1],
        "alpha_rms": float(np.sqrt(np.mean(alpha**2))),
        "alpha_peak": float(np.max(np.abs(alpha))),
        "dbeta_peak": crit["dbeta_peak"],
        "dbeta_final": float(np.interp(t1, run.t, run.column("dbeta"))),
        "tau_rw_peak": crit["tau_rw_peak"],
        # the motor's limit (controllers.wheel.tau_sat, 0: none) and the time at it
        "tau_sat": w["tau_sat"],
        "tau_rw_saturated_time": saturated_time(run, w["tau_sat"], prob.simulation.dt, sel),
        "drag_energy": e_drag,
        "drag_energy_per_stride": e_drag / n_str if n_str else None,
        "omega_max": spec.omega_max,
        "tau_max": spec.tau_max,
        "limits_ok": limits_ok,  # on the fine grid, to the tuner's own LIMIT_TOL
        "limit_check_dt": spec.limit_check_dt,
        "full_horizon_metrics": m,
    }
    # the steady state: the last STEADY_S of the full run, well past the start-up
    # transient that the tuning horizon holds
    T = float(run.t[-1])
    ts = max(T - STEADY_S, 0.0)
    steady = (run.t >= ts) & ~run.is_event
    out["steady_s"] = [ts, T]
    out["steady_criterion"] = criterion_of_run(res, ts, T)["criterion"]
    out["steady_alpha_rms"] = float(np.sqrt(np.mean(run.column("alpha")[steady] ** 2)))
    out["steady_tau_rw_peak"] = float(np.max(np.abs(run.outputs()["tau_rw"][steady])))
    if res.strides:
        st = [s for s in res.strides if t0 - 1e-9 <= s["t_apex"] <= t1]
        w = [s["dbeta_apex"] for s in st]
        # the mean change of the apex wheel speed over the horizon (its spin-up from
        # rest included), and over the full run's last 5 strides (a drift)
        out["dbeta_change_per_stride_horizon"] = float(np.mean(np.diff(w))) if len(w) > 1 else 0.0
        out["dbeta_growth_per_stride"] = m.get("dbeta_growth_per_stride")
        g = prob.controllers["gait"]
        h = [s["apex_height"] for s in st[1:]] or [math.nan]
        v = [s["apex_speed"] for s in st[1:]] or [math.nan]
        out["apex_height_max_rel_err"] = float(np.max(np.abs(np.array(h) / g["apex_height"] - 1)))
        out["apex_speed_max_rel_err"] = float(np.max(np.abs(np.array(v) / g["apex_speed"] - 1)))
    else:
        d = run.column("dbeta")[sel]
        out["dbeta_change_per_stride_horizon"] = None
        out["dbeta_growth_per_stride"] = None
        out["dbeta_drift_last_s"] = (
            float(np.polyfit(run.t[sel][-1000:], d[-1000:], 1)[0]) if d.size > 2 else 0.0
        )
    return out


def compare_table(report: dict, spec: TuneSpec) -> str:
    """The Markdown table of comparison.md: empirical against tuned gains, criterion and limits."""
    e, t = report["empirical"], report["tuned"]

    def f(v, fmt="{:.4g}"):
        return (
            "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)
        )

    lines = [
        f"# {report['problem']} / {report['case']}: empirical against tuned gains",
        "",
        f"Horizon {e['horizon_s'][0]:.4f} s to {e['horizon_s'][1]:.4f} s; limits |dbeta| <= {spec.omega_max:g} rad/s, |tau_rw| <= {spec.tau_max:g} N m.",
        "",
        "| | empirical | tuned | change |",
        "|---|---|---|---|",
    ]
    gk = ["k_p", "k_d", "k_i", "K_drag"]
    lines.append("| gains (k_p, k_d, k_i, K_drag) | " + ", ".join(f(e["gains"][k]) for k in gk) + " | "
                 + ", ".join(f(t["gains"][k]) for k in gk) + " | |")  # fmt: skip
    keys = [
        ("criterion", "criterion"), ("alpha_rms", "RMS body angle [rad]"), ("alpha_peak", "peak body angle [rad]"),
        ("dbeta_peak", "peak wheel speed [rad/s]"), ("dbeta_final", "final wheel speed [rad/s]"),
        ("dbeta_change_per_stride_horizon", "apex wheel-speed change per stride, spin-up included [rad/s]"),
        ("tau_rw_peak", "peak wheel torque [N m]"),
        *([("tau_rw_saturated_time", "time at the motor limit tau_sat [s]")]
          if e.get("tau_sat") or t.get("tau_sat") else []),
        ("drag_energy", "drag energy over the horizon [J]"), ("drag_energy_per_stride", "drag energy per stride [J]"), ("apex_height_max_rel_err", "apex height error (max, rel.)"),
        ("apex_speed_max_rel_err", "apex speed error (max, rel.)"),
    ]  # fmt: skip
    for k, lab in keys:
        a, b = e.get(k), t.get(k)
        ch = "-"
        if isinstance(a, (int, float)) and isinstance(b, (int, float)) and a:
            ch = f"{100 * (b / a - 1):+.1f} %"
        lines.append(f"| {lab} | {f(a)} | {f(b)} | {ch} |")
    lines.append(f"| limits met | {e['limits_ok']} | {t['limits_ok']} | |")
    if "steady_s" in e:
        lines += ["", f"Steady state, the last {e['steady_s'][1] - e['steady_s'][0]:g} s of the "
                  f"{e['steady_s'][1]:g} s run (the tuning horizon holds the start-up from rest):",
                  "", "| | empirical | tuned | change |", "|---|---|---|---|"]  # fmt: skip
        steady = [("steady_criterion", "criterion"), ("steady_alpha_rms", "RMS body angle [rad]"),
                  ("steady_tau_rw_peak", "peak wheel torque [N m]"),
                  ("dbeta_growth_per_stride", "apex wheel-speed drift per stride, last 5 [rad/s]")]  # fmt: skip
        for k, lab in steady:
            a, b = e.get(k), t.get(k)
            if a is None and b is None:
                continue
            ch = (
                f"{100 * (b / a - 1):+.1f} %"
                if isinstance(a, float) and isinstance(b, float) and a
                else "-"
            )
            lines.append(f"| {lab} | {f(a)} | {f(b)} | {ch} |")
    lines += _bound_lines(report)
    lines += _sampling_lines(e, t)
    if e.get("tau_sat") or t.get("tau_sat"):
        lines += ["", f"The motor saturates at tau_sat = {t.get('tau_sat') or e.get('tau_sat'):g} N m "
                  "(controllers.wheel.tau_sat): the runs are of the clipped torque; the sampling "
                  "period above is the law's below the limit (small deviations)."]  # fmt: skip
    lines += _robustness_lines(report, spec)
    w = report.get("weights", {})
    lines += ["", "Criterion: " + report["criterion_definition"]
              + (" (" + ", ".join(f"{k} = {v:g}" for k, v in w.items()) + ")" if w else "") + ".", ""]  # fmt: skip
    return "\n".join(lines) + "\n"


def _compare_figures(results: dict[str, CaseResult], outdir: Path, rows) -> None:
    import matplotlib.pyplot as plt

    from .figures import plot_time

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, var in zip(axes, ("alpha", "dbeta", "tau_rw")):
        plot_time(results, var, ax=ax, events=False)
        t0, t1 = rows["tuned"]["horizon_s"]
        ax.axvspan(t0, t1, color="0.93", zorder=0)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    fig.suptitle("Empirical against tuned gains (shaded: the tuning horizon)", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, outdir / "compare.png")
    plt.close(fig)
