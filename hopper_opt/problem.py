"""Problem files: YAML, validated on load, with named cases.

Sections (each separate, as the file reference in the README lists them):
``version``, ``name``, ``description``, ``model``, ``parameters``,
``initial_state``, ``controllers``, ``disturbance``, ``simulation``,
``outputs``, ``cases`` and ``tune``.  A case overrides any of the first
sections; ``--set key.path=value`` overrides after the case (a value of those
sections or of ``tune``).  Every number may carry a unit ('30 deg',
'4e-4 N m s^2'); bare numbers are SI.  Every error names the file, the key
path and what is expected, where the value was given: at the top level
(``simulation.dt``), in a case (``cases.<case>.simulation.dt``) or by a
``--set`` (the error then names the argument, ``--set simulation.dt``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ProblemFileError
from .models import MONOPOD_BOUNDED, PENDULUM_BOUNDED
from .simulate import SimulationOptions
from .units import UnitError, to_si

FORMAT_VERSION = 1

# key -> (unit, default or REQUIRED, check) ; check: 'pos', 'nonneg', 'any'
REQUIRED = object()

MONOPOD_PARAMETERS = {
    "g": ("m/s^2", 9.81, "pos"),
    "k": ("N/m", REQUIRED, "pos"),
    "d": ("N s/m", REQUIRED, "nonneg"),
    "m_rw": ("kg", REQUIRED, "pos"),
    "m_b": ("kg", REQUIRED, "pos"),
    "m_t": ("kg", REQUIRED, "pos"),
    "I_rw": ("kg m^2", REQUIRED, "pos"),
    "I_b": ("kg m^2", REQUIRED, "pos"),
    "rho_0": ("m", REQUIRED, "pos"),
    "K_drag": ("N m s^2", 0.0, "nonneg"),
    # geometry, for drawing only (Tables 4.4, 4.5, 5.1)
    "r_rw": ("m", 0.05, "pos"),
    "b_w": ("m", 0.05, "pos"),
    "b_l": ("m", 0.2, "pos"),
}
PENDULUM_PARAMETERS = {
    "g": ("m/s^2", 9.81, "pos"),
    "m_rw": ("kg", REQUIRED, "pos"),
    "m_p": ("kg", REQUIRED, "pos"),
    "I_rw": ("kg m^2", REQUIRED, "pos"),
    "I_p": ("kg m^2", REQUIRED, "pos"),
    "rho_rw": ("m", REQUIRED, "pos"),
    "rho_p": ("m", REQUIRED, "pos"),
}
MONOPOD_INITIAL = {
    "phase": (None, REQUIRED, ("flight", "stance")),
    "y_b": ("m", REQUIRED, "any"),
    "z_b": ("m", REQUIRED, "any"),
    "y_t": ("m", REQUIRED, "any"),
    "z_t": ("m", REQUIRED, "any"),
    "beta": ("rad", 0.0, "any"),
    "alpha": ("rad", 0.0, "any"),
    "dy_b": ("m/s", 0.0, "any"),
    "dz_b": ("m/s", 0.0, "any"),
    "dy_t": ("m/s", 0.0, "any"),
    "dz_t": ("m/s", 0.0, "any"),
    "dbeta": ("rad/s", 0.0, "any"),
    "dalpha": ("rad/s", 0.0, "any"),
    "int_alpha": ("rad s", 0.0, "any"),
}
PENDULUM_INITIAL = {
    "theta": ("rad", REQUIRED, "any"),
    "beta": ("rad", 0.0, "any"),
    "dtheta": ("rad/s", 0.0, "any"),
    "dbeta": ("rad/s", 0.0, "any"),
}
WHEEL = {
    "law": (None, REQUIRED, ("none", "pd", "pid")),
    "k_p": ("N m/rad", 0.0, "nonneg"),
    "k_d": ("N m s/rad", 0.0, "nonneg"),
    "k_i": ("N m/rad s", 0.0, "nonneg"),
    "tau_sat": ("N m", 0.0, "nonneg"),  # the motor's torque limit in the simulation; 0: none
}
HIP = {
    "law": (None, REQUIRED, ("none", "standing_pd", "constant_angle_pd", "gait")),
    "k_p": ("N m/rad", 0.0, "nonneg"),
    "k_d": ("N m s/rad", 0.0, "nonneg"),
    "angle": ("rad", 0.0, "any"),
}
GAIT = {
    "apex_height": ("m", REQUIRED, "pos"),
    "apex_speed": ("m/s", REQUIRED, "any"),
    "loss_gain": ("1", 0.5, "unit_interval"),  # (0, 1]: gait.GaitController
}
PENDULUM_CTRL = {
    "law": (None, REQUIRED, ("none", "pd", "pd_wheel_speed")),
    "k_p": ("N m/rad", 0.0, "nonneg"),
    "k_d": ("N m s/rad", 0.0, "nonneg"),
    "k_w": ("N m s/rad", 0.0, "nonneg"),
    "w_d": ("rad/s", 0.0, "any"),
}
DISTURBANCE = {"tau_d": ("N m", 0.0, "any")}
SIMULATION = {
    "horizon": ("s", REQUIRED, "pos"),
    "dt": ("s", 1e-3, "pos"),
    "reltol": ("1", 1e-10, "pos"),
    "abstol": ("1", 1e-10, "pos"),
    "window": (int, 100, "pos"),
    "chatter_events": (int, 20, "pos"),
    "chatter_window": ("s", 0.02, "pos"),
    "compile": (bool, True, "any"),
    "state_limit": ("1", 1e6, "pos"),
}
OUTPUTS = {"figures": (bool, True, "any"), "trajectory": (bool, True, "any")}
# simulation.reltol and abstol: finer than 1e-14 is beneath double precision (the integrator
# cannot meet it), coarser than 1e-2 misplaces the events; the benchmarks use 1e-4 to 1e-12
TOLERANCE_RANGE = (1e-14, 1e-2)
MAX_HORIZON = 600.0  # s: longer runs are almost surely a typo (600 s = 600 000 rows)
MAX_ROWS = 10_000_000  # output rows horizon/dt (600 s at 0.1 ms is 6e6)
MAX_WINDOW = 100_000  # output intervals per integrator call
MAX_BYTES = 1_000_000  # a problem file is a few kB
MAX_NODES = 100_000  # values of the document with every YAML alias expanded
CASE_SECTIONS = ("description", "parameters", "initial_state", "controllers", "disturbance",
                 "simulation", "outputs")  # fmt: skip
TOP = ("version", "name", "model", "cases", "tune") + CASE_SECTIONS
SET_SECTIONS = CASE_SECTIONS + ("tune",)  # what --set may override (after the case)


@dataclass(frozen=True)
class Problem:
    """One case of a problem file, validated and in SI units."""

    name: str
    case: str
    source: str
    model: str
    description: str
    parameters: dict[str, float]
    initial_state: dict[str, float]
    initial_phase: str
    controllers: dict[str, dict[str, Any]]
    disturbance: dict[str, float]
    simulation: SimulationOptions
    outputs: dict[str, bool]
    tune: dict[str, Any] | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class ProblemFile:
    """A loaded problem file: its cases, each a validated Problem."""

    name: str
    source: str
    cases: dict[str, Problem]

    def case(self, name: str | None) -> Problem:
        """The case ``name`` (None: the first); ProblemFileError naming the cases if unknown."""
        if name is None:
            return next(iter(self.cases.values()))
        if name not in self.cases:
            raise ProblemFileError(
                self.source, "cases", f"no case {name!r}; the cases are {', '.join(self.cases)}"
            )
        return self.cases[name]


def _err(src: str, path: str, msg: str, related: tuple[str, ...] = ()) -> ProblemFileError:
    """A ProblemFileError; ``related``: the other key paths the check depends on (an
    override of one of them is named as the cause)."""
    e = ProblemFileError(src, path, msg)
    e.related = related
    return e


def _number(src: str, path: str, value: Any, unit: str) -> float:
    try:
        v = to_si(value, unit)
    except UnitError as e:
        raise _err(src, path, f"{e} (expected a number in {unit})") from None
    if not math.isfinite(v):
        raise _err(src, path, f"{value!r} is not a finite number (expected a number in {unit})")
    return v


def _section(src: str, path: str, data: Any, schema: dict, partial: bool = False,
             also: tuple[str, ...] = ()) -> dict:  # fmt: skip
    """The values of one section checked against its schema (unit, default, check), with
    the defaults filled in; with ``partial`` (a fragment, e.g. a tuned file) only the keys
    given, nothing required.  ``also``: the section's keys read elsewhere (named in the
    message of an unknown key, not in ``data`` here)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise _err(
            src, path, f"expected a mapping of {', '.join(schema)}, not {type(data).__name__}"
        )
    unknown = [k for k in data if k not in schema]
    if unknown:
        keys = ", ".join([*schema, *also])
        raise _err(src, f"{path}.{unknown[0]}", f"unknown key; the keys of {path} are {keys}")
    out: dict[str, Any] = {}
    for key, (unit, default, check) in schema.items():
        kp = f"{path}.{key}"
        if key not in data:
            if partial:
                continue
            if default is REQUIRED:
                raise _err(
                    src,
                    kp,
                    "missing value" + (f" (a number in {unit})" if isinstance(unit, str) else ""),
                )
            out[key] = default
            continue
        v = data[key]
        if isinstance(check, tuple):
            if v not in check:
                raise _err(src, kp, f"{v!r} is not one of {', '.join(check)}")
            out[key] = v
            continue
        if unit is bool:
            if not isinstance(v, bool):
                raise _err(src, kp, f"expected true or false, not {v!r}")
            out[key] = v
            continue
        if unit is int:
            if isinstance(v, bool) or not isinstance(v, int):
                raise _err(src, kp, f"expected a whole number, not {v!r}")
        else:
            v = _number(src, kp, v, unit)
        if check == "pos" and not v > 0:
            raise _err(src, kp, f"must be positive, got {v!r}")
        if check == "unit_interval" and not 0 < v <= 1:
            raise _err(src, kp, f"must be in (0, 1], got {v!r}")
        if check == "nonneg" and not v >= 0:
            if key.startswith("k_"):
                raise _err(
                    src, kp, f"gains are magnitudes and must be >= 0, got {v!r} "
                    "(the sign convention is fixed: see the README, 'Sign conventions')",
                )  # fmt: skip
            raise _err(src, kp, f"must be >= 0, got {v!r}")
        out[key] = v
    return out


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


class Assignment(tuple):
    """One override, the pair (keys, value), remembering the argument it came from:
    ``label`` (e.g. '--set') and ``key`` (its key path as given), for error messages."""

    def __new__(cls, keys: list[str], value: Any, label: str = "--set", key: str | None = None):
        self = super().__new__(cls, (keys, value))
        self.label = label
        self.key = ".".join(keys) if key is None else key
        return self

    def __getnewargs__(self):
        return (self[0], self[1], self.label, self.key)


def _set_origin(a: Any) -> tuple[str, str]:
    """(label, key text) of an override: an Assignment's, or '--set' and the joined keys."""
    if isinstance(a, Assignment):
        return a.label, a.key
    return "--set", ".".join(str(k) for k in a[0])


def _set_error(label: str, key: str, path: str, expected: str) -> ProblemFileError:
    """An override's error: '--set KEY: [PATH: ]...' for an option, 'FILE: PATH: ...' for
    overrides read from a file (a tuned.yaml fragment)."""
    if label.startswith("-"):
        return ProblemFileError(f"{label} {key}", "" if path == key else path, expected)
    return ProblemFileError(label, path or key, expected)


def _check_set_keys(label: str, key: str, keys: list[str]) -> None:
    """ProblemFileError unless ``keys`` address a value of a case section or of tune."""
    if not keys or not all(isinstance(k, str) and k for k in keys):
        raise _set_error(label, key, key, "expected key.path=value, e.g. controllers.wheel.k_p=50")
    if keys[0] in SET_SECTIONS:
        return
    if keys[0] in TOP:
        raise _set_error(label, key, key, f"{keys[0]} is not a value of a case and cannot be "
                         f"overridden; --set overrides the selected case in {', '.join(SET_SECTIONS)}")  # fmt: skip
    raise _set_error(
        label, key, key, f"unknown section {keys[0]!r}; the sections are {', '.join(SET_SECTIONS)}"
    )


def parse_set(assignments: list[str] | None, src: str = "--set") -> list[tuple[list[str], Any]]:
    """'a.b.c=value' -> (['a','b','c'], YAML-parsed value), as an Assignment.

    The first key must be a case section or ``tune``; a ProblemFileError names
    the argument (``src`` and its key path) otherwise.  ``src`` labels the
    errors of these values: an option ('--set') or a file they were read from.
    An Assignment already parsed is kept as it is (with its own label).
    """
    out = []
    for a in assignments or []:
        if isinstance(a, Assignment):
            _check_set_keys(a.label, a.key, list(a[0]))
            out.append(a)
            continue
        key, eq, val = a.partition("=")
        if not eq or not key.strip():
            raise _set_error(src, a, a, "expected key.path=value, e.g. controllers.wheel.k_p=50")
        key = key.strip()
        keys = key.split(".")
        _check_set_keys(src, key, keys)
        try:
            value = yaml.load(val, Loader=UniqueKeyLoader)
        except DuplicateKeyError as e:
            raise _set_error(src, key, key, f"duplicate key {e.path} in the value; each key "
                             "may be given once") from None  # fmt: skip
        except (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError):
            value = val  # not YAML (PyYAML's scalar constructors raise ValueError too)
        out.append(Assignment(keys, value, src, key))
    return out


def _apply_set(data: dict, sets: list[tuple[list[str], Any]]) -> dict:
    """``data`` with the overrides applied in order (a mapping on the way is created)."""
    data = copy.deepcopy(data)
    for keys, value in sets:
        node = data
        for k in keys[:-1]:
            if not isinstance(node.get(k), dict):
                node[k] = {}
            node = node[k]
        node[keys[-1]] = value
    return data


def _validate_case(src: str, name: str, case: str, top: dict) -> Problem:
    """One case from its merged document; error paths are the case's (``simulation.dt``),
    resolve() says where the value came from."""
    model = top.get("model")
    if model not in ("monopod", "pendulum"):
        raise _err(src, "model", f"{model!r} is not one of monopod, pendulum")
    pschema = MONOPOD_PARAMETERS if model == "monopod" else PENDULUM_PARAMETERS
    params = _section(src, "parameters", top.get("parameters"), pschema)
    ischema = MONOPOD_INITIAL if model == "monopod" else PENDULUM_INITIAL
    init = _section(src, "initial_state", top.get("initial_state"), ischema)
    ctrl_raw = top.get("controllers")
    if ctrl_raw is None or not isinstance(ctrl_raw, dict):
        raise _err(src, "controllers", "expected a mapping of the controllers")
    if model == "monopod":
        allowed = {"wheel": WHEEL, "hip": HIP, "gait": GAIT}
    else:
        allowed = {"pendulum": PENDULUM_CTRL}
    unknown = [k for k in ctrl_raw if k not in allowed]
    if unknown:
        raise _err(src, f"controllers.{unknown[0]}",
                   f"unknown controller; the controllers of a {model} are {', '.join(allowed)}")  # fmt: skip
    ctrls: dict[str, dict[str, Any]] = {}
    for cname, schema in allowed.items():
        if cname == "gait":
            continue
        ctrls[cname] = _section(src, f"controllers.{cname}", ctrl_raw.get(cname), schema)
    if model == "monopod":
        if ctrls["hip"]["law"] == "gait":
            if "gait" not in ctrl_raw:
                raise _err(src, "controllers.gait",
                           "missing: the gait hip law needs its targets apex_height and apex_speed")  # fmt: skip
            ctrls["gait"] = _section(src, "controllers.gait", ctrl_raw["gait"], GAIT)
        elif "gait" in ctrl_raw:
            raise _err(src, "controllers.gait", "given, but controllers.hip.law is not 'gait'")
    dist = _section(src, "disturbance", top.get("disturbance"), DISTURBANCE)
    if model == "monopod" and dist["tau_d"] != 0:
        raise _err(
            src, "disturbance.tau_d", "a disturbance torque is only defined for the pendulum"
        )
    sim_raw = top.get("simulation")
    stiff: tuple[str, ...] = ()
    if isinstance(sim_raw, dict) and "stiff_modes" in sim_raw:
        sim_raw = dict(sim_raw)
        stiff = _stiff_modes(src, "simulation.stiff_modes", sim_raw.pop("stiff_modes"), model)
    sim = _section(src, "simulation", sim_raw, SIMULATION, also=("stiff_modes",))
    sim["stiff_modes"] = stiff
    lo, hi = TOLERANCE_RANGE
    for key in ("reltol", "abstol"):
        if not lo <= sim[key] <= hi:
            raise _err(src, f"simulation.{key}", f"must be from {lo:g} to {hi:g}, got {sim[key]!r} "
                       "(double precision resolves no finer; coarser misplaces the events)")  # fmt: skip
    if sim["horizon"] > MAX_HORIZON:
        raise _err(
            src,
            "simulation.horizon",
            f"{sim['horizon']} s is longer than the {MAX_HORIZON:g} s allowed",
        )
    if sim["dt"] > sim["horizon"]:
        raise _err(src, "simulation.dt", "must not exceed the horizon", ("simulation.horizon",))
    n = sim["horizon"] / sim["dt"]
    if not n <= MAX_ROWS:  # also inf, for a dt that underflows the division
        raise _err(src, "simulation.dt", f"{sim['dt']} s gives {n:.3g} output rows over "
                   f"the horizon; at most {MAX_ROWS:.0e} are allowed", ("simulation.horizon",))  # fmt: skip
    if abs(n - round(n)) > 1e-6 * n:
        raise _err(src, "simulation.horizon", f"must be a whole multiple of dt = {sim['dt']} s",
                   ("simulation.dt",))  # fmt: skip
    if sim["window"] < 2 or sim["window"] > MAX_WINDOW:
        raise _err(src, "simulation.window", f"must be from 2 to {MAX_WINDOW}")
    outputs = _section(src, "outputs", top.get("outputs"), OUTPUTS)
    phase = "free"
    if model == "monopod":
        phase = init.pop("phase")
        if ctrls["hip"]["law"] == "gait" and phase != "flight":
            raise _err(src, "initial_state.phase", "the gait hip law plans from a flight apex: "
                       "a gait run starts in flight", ("controllers.hip.law",))  # fmt: skip
        _check_initial_monopod(src, "initial_state", init, phase, params)
    bounded = MONOPOD_BOUNDED if model == "monopod" else PENDULUM_BOUNDED
    for k in bounded:
        if abs(init.get(k, 0.0)) > sim["state_limit"]:
            raise _err(src, f"initial_state.{k}", f"{init[k]:g} is beyond simulation.state_limit "
                       f"= {sim['state_limit']:g} (SI units): the run would stop as diverged at "
                       "once", ("simulation.state_limit",))  # fmt: skip
    description = top.get("description", "")
    if not isinstance(description, str):
        raise _err(src, "description", "expected a text")
    return Problem(
        name=name, case=case, source=src, model=model, description=description,
        parameters=params, initial_state=init, initial_phase=phase, controllers=ctrls,
        disturbance=dist, simulation=SimulationOptions(**sim), outputs=outputs,
        tune=top.get("tune"), raw=top,
    )  # fmt: skip


MODES = {"monopod": ("flight", "stance"), "pendulum": ("free",)}


def _stiff_modes(src: str, path: str, v: Any, model: str) -> tuple[str, ...]:
    """``simulation.stiff_modes``: the modes integrated by rosenbrock (a list of names)."""
    modes = MODES[model]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(m, str) for m in v):
        raise _err(src, path, f"expected a list of mode names from {', '.join(modes)}")
    bad = [m for m in v if m not in modes]
    if bad:
        raise _err(
            src, path, f"{bad[0]!r} is not a mode of the {model}; its modes are {', '.join(modes)}"
        )
    return tuple(dict.fromkeys(v))


def _check_initial_monopod(src: str, path: str, s: dict, phase: str, params: dict) -> None:
    if s["z_t"] < 0:
        raise _err(
            src,
            path + ".z_t",
            f"the toe is below the ground (z_t = {s['z_t']} m); z_t >= 0 is expected",
        )
    if s["z_b"] <= s["z_t"]:
        raise _err(src, path + ".z_b", "the body must be above the toe (z_b > z_t)")
    rho = math.hypot(s["y_t"] - s["y_b"], s["z_t"] - s["z_b"])
    if rho > 2 * params["rho_0"]:
        raise _err(
            src, path, f"the leg is {rho:.4g} m long, more than twice rho_0 = {params['rho_0']} m"
        )
    if phase == "stance":
        if abs(s["z_t"]) > 1e-9:
            raise _err(
                src,
                path + ".z_t",
                f"a stance start needs the toe on the ground (z_t = 0), got {s['z_t']} m",
            )
        if s["dy_t"] != 0 or s["dz_t"] != 0:
            raise _err(
                src, path + ".dy_t", "a stance start needs the toe at rest (dy_t = dz_t = 0)"
            )


_MERGE_TAG = "tag:yaml.org,2002:merge"


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A YAML mapping that gives a key twice (PyYAML's SafeLoader keeps the last one
    silently).  ``path``: the key's path in the document (``parameters.m_b``);
    ``line``, ``column``, ``first_line``: 1-based, of the repeat and of the first."""

    def __init__(self, path: str, first: yaml.Mark, mark: yaml.Mark):
        self.path = path
        self.line, self.column, self.first_line = mark.line + 1, mark.column + 1, first.line + 1
        super().__init__(f"while reading the mapping that holds {path}", first,
                         f"found the key {path} again", mark)  # fmt: skip


class UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a mapping giving a key twice (DuplicateKeyError).
    Keys are compared as the values they construct to (``1`` and ``0x1`` are one key);
    a key given by a merge (``<<: *base``) may be overridden, as YAML allows."""

    def construct_document(self, node):
        """The document, after every mapping in it was checked for a repeated key."""
        self._check_unique_keys(node)
        return super().construct_document(node)

    def _check_unique_keys(self, root: yaml.Node) -> None:
        seen_nodes: set[int] = set()
        stack: list[tuple[yaml.Node, str]] = [(root, "")]
        while stack:  # every node once, however often it is aliased
            node, path = stack.pop()
            if id(node) in seen_nodes:
                continue
            seen_nodes.add(id(node))
            # children pushed last first: nodes are visited in document order, so an
            # anchored mapping is named by the path where it is written, not by an alias
            if isinstance(node, yaml.SequenceNode):
                stack.extend(reversed([(v, f"{path}[{i}]") for i, v in enumerate(node.value)]))
            if not isinstance(node, yaml.MappingNode):
                continue
            first: dict[Any, yaml.Node] = {}
            kids: list[tuple[yaml.Node, str]] = []
            for k, v in node.value:
                if k.tag == _MERGE_TAG or not isinstance(k, yaml.ScalarNode):
                    kids.append((v, path))
                    continue
                key = self.construct_object(k)
                here = f"{path}.{key}" if path else str(key)
                try:
                    if key in first:
                        raise DuplicateKeyError(here, first[key].start_mark, k.start_mark)
                    first[key] = k
                except TypeError:  # unhashable: construct_mapping says so
                    pass
                kids.append((v, here))
            stack.extend(reversed(kids))


def load_yaml(text: str, src: str) -> Any:
    """The document of a YAML text, read with UniqueKeyLoader; a ProblemFileError naming
    ``src`` (and the line) if it is not valid YAML or gives a key twice."""
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)
    except DuplicateKeyError as e:
        raise _err(src, f"line {e.line}, column {e.column}",
                   f"duplicate key {e.path} (first given at line {e.first_line}); each key may "
                   "be given once (YAML would silently keep the last)") from None  # fmt: skip
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        why = " ".join(str(getattr(e, "problem", None) or e).split())  # one line
        raise _err(src, where, f"is not valid YAML ({why})") from None
    except (ValueError, TypeError, OverflowError) as e:
        # PyYAML's scalar constructors: a date like 2001-13-01, !!int abc, !!float x
        raise _err(src, "", f"is not valid YAML ({' '.join(str(e).split())})") from None
    except RecursionError:
        raise _err(src, "", "is nested too deeply") from None


def read_input(path: Path, encoding: str = "utf-8") -> str:
    """The text of an input file, or a ProblemFileError saying why it cannot be read."""
    try:
        return Path(path).read_text(encoding=encoding)
    except FileNotFoundError:
        raise _err(str(path), "", "no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise _err(str(path), "", f"cannot be read ({e.__class__.__name__}: {e})") from None


def load_problem(path: str | Path, sets: list[str] | None = None,
                 case: str | None = None) -> ProblemFile:  # fmt: skip
    """Read, validate and resolve every case of a problem file.

    ``sets`` are 'key.path=value' overrides applied to every case (or
    Assignments from parse_set, whose errors name their own source).
    ``case``: the case a command works on, validated first, so that an error
    every case shares is named in it.
    Raises ProblemFileError (and nothing else) for any bad input.
    """
    path = Path(path)
    return problem_from_text(read_input(path), str(path), sets, case)


def problem_from_text(text: str, src: str, sets: list[str] | None = None,
                      case: str | None = None) -> ProblemFile:  # fmt: skip
    """:func:`load_problem` on the text of a problem file already read (``src`` names it)."""
    if len(text) > MAX_BYTES:
        raise _err(src, "", f"is {len(text)} characters long; a problem file may have "
                   f"{MAX_BYTES:.0e}")  # fmt: skip
    if not text.strip():
        raise _err(src, "", "is empty (expected a mapping with the keys version, name, model, ...)")
    return resolve(load_yaml(text, src), src, parse_set(sets), case)


def _expanded_size(data: Any, limit: int) -> int:
    """Number of values of ``data`` with shared (aliased) nodes counted at every use,
    capped at ``limit + 1``; a node that contains itself counts as ``limit + 1``.
    Linear in the distinct nodes: a billion-laughs document is measured, not expanded."""
    memo: dict[int, int] = {}
    open_: set[int] = set()
    stack: list[tuple[Any, bool]] = [(data, False)]
    while stack:
        node, done = stack.pop()
        if not isinstance(node, (dict, list)):
            continue
        kids = [k for k in (node.values() if isinstance(node, dict) else node)
                if isinstance(k, (dict, list))]  # fmt: skip
        if done:
            open_.discard(id(node))
            n_leaves = len(node) - len(kids)
            memo[id(node)] = min(1 + n_leaves + sum(memo[id(k)] for k in kids), limit + 1)
            continue
        if id(node) in memo:
            continue
        if id(node) in open_:  # a recursive alias (&a [*a])
            return limit + 1
        open_.add(id(node))
        stack.append((node, True))
        stack.extend((k, False) for k in kids)
    return memo.get(id(data), 1)


_MISSING = object()


def _depth(data: Any, parts: list[str]) -> int:
    """How many leading keys of ``parts`` the nested mappings of ``data`` hold."""
    node, n = data, 0
    for part in parts:
        if not isinstance(node, dict):
            break
        key = next((k for k in node if str(k) == part), _MISSING)
        if key is _MISSING:
            break
        node, n = node[key], n + 1
    return n


def _locate(e: ProblemFileError, src: str, case: str, named: bool, base: dict, over: dict,
            before_sets: dict, sets: list) -> ProblemFileError:  # fmt: skip
    """The error of a case's value at the place it was given: the --set that gave it, the
    case's override (``cases.<case>.<path>``) or the top-level section (``<path>``)."""
    parts = e.path.split(".") if e.path else []
    related = [r.split(".") for r in getattr(e, "related", ())]
    in_case = f"{e.expected} (in case {case})" if named else e.expected
    for a in reversed(sets):  # the last override of the value is the one that holds
        keys = [str(k) for k in a[0]]
        under = any(p[: len(keys)] == keys for p in [parts, *related])  # the value set, or in it
        above = 0 < len(parts) < len(keys) and keys[: len(parts)] == parts
        if under or (above and _depth(before_sets, parts) < len(parts)):  # a mapping it made
            label, key = _set_origin(a)
            return _set_error(label, key, key if parts == keys else e.path, in_case)
    depth_case, depth_file = _depth(over, parts), _depth(base, parts)
    if named and depth_case and depth_case >= depth_file:
        return ProblemFileError(src, f"cases.{case}.{e.path}", e.expected)
    if parts and parts[0] in CASE_SECTIONS:
        return ProblemFileError(src, e.path, in_case)
    return ProblemFileError(src, e.path, e.expected)


def resolve(data: Any, src: str, sets: list[tuple[list[str], Any]] | None = None,
            first: str | None = None) -> ProblemFile:  # fmt: skip
    """Validate a parsed problem document (see load_problem).

    ``sets`` (from parse_set) override the values of every case; each error
    names where the bad value was given: the override, the case or the file.
    The case ``first`` (if there is one) is validated first; the cases keep the
    file's order.
    """
    for a in sets or []:
        _check_set_keys(*_set_origin(a), list(a[0]))
    if _expanded_size(data, MAX_NODES) > MAX_NODES:
        raise _err(src, "", f"holds more than {MAX_NODES} values once its YAML aliases are "
                   "expanded (a problem file has a few dozen)")  # fmt: skip
    if not isinstance(data, dict):
        raise _err(src, "", "expected a mapping with the keys version, name, model, ...")
    unknown = [k for k in data if k not in TOP]
    if unknown:
        raise _err(src, str(unknown[0]), f"unknown key; the top-level keys are {', '.join(TOP)}")
    if "version" not in data:
        raise _err(src, "version", f"missing value (this format is version {FORMAT_VERSION})")
    if data["version"] != FORMAT_VERSION or isinstance(data["version"], bool):
        raise _err(
            src, "version", f"{data['version']!r} is not a supported version ({FORMAT_VERSION})"
        )
    name = data.get("name")
    if not isinstance(name, str) or not name.strip() or "/" in name or name.startswith("."):
        raise _err(src, "name", "expected a short name (text, no '/'), used for the output folder")
    cases_raw = data.get("cases")
    base = {k: v for k, v in data.items() if k != "cases"}
    if cases_raw is None:
        cases_raw = {"default": {}}
    elif not isinstance(cases_raw, dict) or not cases_raw:
        raise _err(src, "cases", "expected a non-empty mapping of case names to overrides "
                   "(leave the key out for a single run)")  # fmt: skip
    cases: dict[str, Problem] = {}
    order = sorted(cases_raw, key=lambda c: c != first)  # stable: the file's order otherwise
    for cname in order:
        over = cases_raw[cname]
        if not isinstance(cname, str) or not cname or "/" in cname or cname.startswith("."):
            raise _err(src, f"cases.{cname}", "a case name must be a text without '/'")
        if over is None:
            over = {}
        if not isinstance(over, dict):
            raise _err(src, f"cases.{cname}", "expected a mapping of overrides")
        bad = [k for k in over if k not in CASE_SECTIONS]
        if bad:
            raise _err(src, f"cases.{cname}.{bad[0]}",
                       f"a case may override only {', '.join(CASE_SECTIONS)}")  # fmt: skip
        merged = _merge(base, over)
        full = _apply_set(merged, sets) if sets else merged
        try:
            cases[cname] = _validate_case(src, name, cname, full)
        except ProblemFileError as e:
            named = data.get("cases") is not None
            raise _locate(e, src, cname, named, base, over, merged, sets or []) from None
    return ProblemFile(name=name, source=src, cases={c: cases[c] for c in cases_raw})
