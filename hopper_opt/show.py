"""`hopper-opt show`: the resolved problem of a case, every value with its unit and origin.

Every value the case runs with is listed (parameters, initial state,
controllers, disturbance, simulation, outputs and, when the file has one, the
tune section), in SI units (the units of the schema tables of
hopper_opt.problem), with its origin:

* ``thesis``: the file gives it and no comment marks it reconstructed;
* ``tuning``: the file's tune section gives it: hopper-opt's set-up of the tuning, which
  the thesis leaves to future work (Sec. 6.2), so none of it is the thesis's;
* ``reconstructed``: the file gives it and a comment containing
  'reconstructed' (any case) is on its line, in the comment lines directly
  above it, or on the header of a section it is in (the header's own line,
  the comment lines directly above the header, or those between the header
  and its first key);
* ``default``: not in the file, the schema's default;
* ``override``: set by the case (``cases.<case>....``) or by ``--set``; a case's value
  that a comment marks reconstructed, as above, is ``reconstructed`` (via the case).

The origins are read from the YAML text: ``yaml.compose`` gives each key's
line, the comments are found on those lines and the lines above.  The nearest
such comment is shown with the value.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import yaml

from .errors import ProblemFileError
from .ocp import IPOPT_DEFAULTS
from .problem import (
    DISTURBANCE,
    GAIT,
    HIP,
    MONOPOD_INITIAL,
    MONOPOD_PARAMETERS,
    OUTPUTS,
    PENDULUM_CTRL,
    PENDULUM_INITIAL,
    PENDULUM_PARAMETERS,
    SIMULATION,
    WHEEL,
    load_problem,
    parse_set,
)  # fmt: skip

ORIGINS = ("thesis", "reconstructed", "tuning", "default", "override")
TUNE_CRITERION_UNITS = {"w_alpha": "1/rad^2", "w_omega": "1", "w_tau": "1", "w_drag": "1/W",
                        "omega_max": "rad/s", "tau_max": "N m"}  # fmt: skip
TUNE_IPOPT_DEFAULTS = IPOPT_DEFAULTS


def _unit(u: Any) -> str:
    return u if isinstance(u, str) and u not in ("1", "-") else "-"


def line_comment(line: str) -> str | None:
    """The comment of a YAML line (text after a '#' outside quotes), or None."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
            continue
        if ch in "'\"" and (i == 0 or line[i - 1] in " \t:[{,"):
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[i + 1 :].strip()
    return None


class _Positions:
    """Key lines of a YAML document (0-based), by key path, and its comments."""

    def __init__(self, text: str):
        self.lines = text.splitlines()
        self.keys: dict[tuple[str, ...], tuple[int, int, int | None]] = {}
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if isinstance(root, yaml.MappingNode):
            self._walk(root, ())

    def _walk(self, node: yaml.MappingNode, path: tuple[str, ...]) -> None:
        for k, v in node.value:
            p = path + (str(k.value),)
            first = None
            if isinstance(v, yaml.MappingNode) and v.value:
                first = v.value[0][0].start_mark.line
            self.keys[p] = (
                k.start_mark.line,
                v.end_mark.line if isinstance(v, yaml.ScalarNode) else k.start_mark.line,
                first,
            )
            if isinstance(v, yaml.MappingNode):
                self._walk(v, p)

    def has(self, path: tuple[str, ...]) -> bool:
        return path in self.keys

    def _own(self, ln: int) -> list[str]:
        c = line_comment(self.lines[ln]) if 0 <= ln < len(self.lines) else None
        return [c] if c else []

    def _above(self, ln: int) -> list[str]:
        out = []
        i = ln - 1
        while i >= 0 and self.lines[i].strip().startswith("#"):
            out.insert(0, self.lines[i].strip().lstrip("#").strip())
            i -= 1
        return out

    def _between(self, ln: int, first: int | None) -> list[str]:
        if first is None:
            return []
        return [s.strip().lstrip("#").strip() for s in self.lines[ln + 1 : first]
                if s.strip().startswith("#")]  # fmt: skip

    def comments(self, path: tuple[str, ...]) -> tuple[list[str], list[str]]:
        """(the value's own comments: its line, then the lines above; the
        comments of the sections it is in, innermost first)."""
        key_line, end_line, _ = self.keys[path]
        own = self._own(key_line) + (self._own(end_line) if end_line != key_line else [])
        own += self._above(key_line)
        sections = []
        for n in range(len(path) - 1, 0, -1):
            a = path[:n]
            if a not in self.keys:
                continue
            ln, _, first = self.keys[a]
            sections += self._own(ln) + self._above(ln) + self._between(ln, first)
        return own, sections


def _rows(prob, spec) -> list[tuple[str, Any, str]]:
    """(key path, value, SI unit) of every resolved value of a case."""
    rows: list[tuple[str, Any, str]] = []
    mono = prob.model == "monopod"

    def add(section: str, schema: dict, values: dict) -> None:
        for k, (unit, _default, _check) in schema.items():
            if k in values:
                rows.append((f"{section}.{k}", values[k], _unit(unit)))

    add("parameters", MONOPOD_PARAMETERS if mono else PENDULUM_PARAMETERS, prob.parameters)
    init = dict(prob.initial_state)
    if mono:
        init["phase"] = prob.initial_phase
    add("initial_state", MONOPOD_INITIAL if mono else PENDULUM_INITIAL, init)
    ctrl = {"wheel": WHEEL, "hip": HIP, "gait": GAIT} if mono else {"pendulum": PENDULUM_CTRL}
    for name, schema in ctrl.items():
        if name in prob.controllers:
            add(f"controllers.{name}", schema, prob.controllers[name])
    add("disturbance", DISTURBANCE, prob.disturbance)
    add("simulation", SIMULATION, {k: getattr(prob.simulation, k) for k in SIMULATION})
    rows.append(("simulation.stiff_modes", list(prob.simulation.stiff_modes), "-"))
    add("outputs", OUTPUTS, prob.outputs)
    if spec is not None:
        from .tune import SHORT, UNITS

        long_to_short = {v: k for k, v in SHORT.items()}
        rows.append(("tune.case", spec.case, "-"))
        for long, (lo, hi, start) in spec.variables.items():
            s = long_to_short[long]
            u = UNITS[s]
            rows.append((f"tune.variables.{s}.lower", lo, u))
            rows.append((f"tune.variables.{s}.upper", hi, u))
            rows.append((f"tune.variables.{s}.start", start, u))
        for k, u in TUNE_CRITERION_UNITS.items():
            rows.append((f"tune.criterion.{k}", getattr(spec, k), _unit(u)))
        if spec.strides is not None:
            rows.append(("tune.horizon.strides", spec.strides, "-"))
        else:
            rows.append(("tune.horizon.time", spec.time, "s"))
        rows.append(("tune.periodic", spec.periodic, "-"))
        rows.append(("tune.formulation", spec.formulation, "-"))
        rows.append(("tune.compile", spec.compile, "-"))
        rows.append(("tune.starts", spec.starts, "-"))
        rows.append(("tune.stability.max_spectral_radius", spec.max_spectral_radius, "-"))
        rows.append(("tune.stability.power", spec.stability_power, "-"))
        for k in ("flight", "stance"):
            rows.append((f"tune.discretisation.{k}", spec.intervals[k], "-"))
        rows.append(("tune.discretisation.steps", spec.steps, "-"))
        for k in dict.fromkeys([*TUNE_IPOPT_DEFAULTS, *spec.ipopt]):
            rows.append((f"tune.ipopt.{k}", spec.ipopt.get(k, TUNE_IPOPT_DEFAULTS.get(k)), "-"))
        rows.append(("tune.resimulation.state_tol", spec.state_tol, "-"))
        rows.append(("tune.resimulation.duration_tol", spec.duration_tol, "s"))
        rows.append(("tune.resimulation.limit_check_dt", spec.limit_check_dt, "s"))
        rows.append(("tune.resimulation.limit_refinements", spec.limit_refinements, "-"))
    return rows


def _set_by(assignments: list[tuple[tuple[str, ...], Any]], path: tuple[str, ...]) -> bool | None:
    """Whether the last --set that reaches ``path`` gives it (True), replaces
    the mapping it was in without it (False: the schema default), or None."""
    for keys, value in reversed(assignments):
        if path[: len(keys)] != keys:
            continue
        node = value
        for k in path[len(keys) :]:
            if not isinstance(node, dict) or k not in node:
                return False
            node = node[k]
        return True
    return None


def resolve_origins(
    path: str | Path, case: str | None = None, sets: list[str] | None = None
) -> dict[str, Any]:
    """The resolved case with every value's unit, origin and comment."""
    path = Path(path)
    from .tune import check_tune_section

    pf = load_problem(path, sets, case=case)  # validates: any bad input raises ProblemFileError
    check_tune_section(pf, str(path), sets)  # its keys and units; what depends on the case: a note
    prob = pf.case(case)
    text = path.read_text(encoding="utf-8")
    pos = _Positions(text)
    spec, tune_error = None, None
    if prob.tune is not None:
        from .tune import parse_tune

        try:
            spec = parse_tune(pf, str(path), tuning=False)
            parse_tune(pf, str(path))  # and what only tune asks (tau_max within tau_sat)
        except ProblemFileError as e:  # e.g. --set simulation.horizon shorter than tune's
            tune_error = str(e)
    assignments = [(tuple(k), v) for k, v in parse_set(sets)]
    values: dict[str, dict[str, Any]] = {}
    for key, value, unit in _rows(prob, spec):
        p = tuple(key.split("."))
        comment = ""
        by_set = _set_by(assignments, p)
        if by_set is not None:
            origin, via = ("override", "--set") if by_set else ("default", "schema default")
        elif pos.has(("cases", prob.case) + p):
            # a case's value is marked reconstructed by the same comments as a top-level one
            own, sec = pos.comments(("cases", prob.case) + p)
            recon = next((c for c in own + sec if "reconstructed" in c.lower()), None)
            origin, via = ("reconstructed" if recon else "override"), f"case {prob.case}"
            comment = recon or (own + sec + [""])[0]
        elif pos.has(p):
            own, sec = pos.comments(p)
            recon = any("reconstructed" in c.lower() for c in own + sec)
            origin, via = ("reconstructed" if recon else "thesis"), "file"
            if p[0] == "tune":  # no value of the tuning is the thesis's
                origin = "tuning"
            if recon:
                comment = next(c for c in own + sec if "reconstructed" in c.lower())
            else:
                comment = (own + sec + [""])[0]
        else:
            origin, via = "default", "schema default"
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        values[key] = {
            "value": value,
            "unit": unit,
            "origin": origin,
            "via": via,
            "comment": comment,
        }
    return {
        "file": str(path), "name": pf.name, "model": prob.model, "case": prob.case,
        "cases": list(pf.cases), "description": prob.description.strip(), "values": values,
        "tune_error": tune_error,
    }  # fmt: skip


def _fmt_value(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool) or isinstance(v, str):
        return str(v).lower() if isinstance(v, bool) else str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt_value(x) for x in v) + "]"
    return f"{v:.10g}"


def table_text(info: dict[str, Any], width: int = 60) -> str:
    """The readable table: one block per section, one line per value."""
    lines = [f"{info['name']} ({info['file']}), case {info['case']} "
             f"(cases: {', '.join(info['cases'])}), model {info['model']}"]  # fmt: skip
    if info["description"]:
        lines.append("  " + " ".join(info["description"].split()))
    lines.append("origins: thesis = in the file; reconstructed = in the file, marked reconstructed; "
                 "tuning = the file's tune section (the thesis has no tuning); "
                 "default = the schema default; override = the case or --set")  # fmt: skip
    groups: dict[str, list[tuple[str, dict]]] = {}
    for key, row in info["values"].items():
        head, _, leaf = key.rpartition(".")
        if key.startswith("tune."):
            parts = key.split(".")
            head, leaf = (
                ".".join(parts[:2]) if len(parts) > 2 else "tune",
                ".".join(parts[2:]) or parts[1],
            )
        groups.setdefault(head, []).append((leaf, row))
    kw = max(len(k) for rows in groups.values() for k, _ in rows)
    vw = max(len(_fmt_value(r["value"])) for rows in groups.values() for _, r in rows)
    uw = max(len(r["unit"]) for rows in groups.values() for _, r in rows)
    for head, rows in groups.items():
        lines.append("")
        lines.append(head)
        for leaf, r in rows:
            note = r["comment"]
            if r["via"].startswith("case ") or r["origin"] == "override":
                note = f"{r['via']}" + (f": {note}" if note else "")
            if len(note) > width:
                note = note[: width - 3] + "..."
            lines.append(f"  {leaf:<{kw}}  {_fmt_value(r['value']):>{vw}}  {r['unit']:<{uw}}  "
                         f"{r['origin']:<13}  {note}".rstrip())  # fmt: skip
    if info.get("tune_error"):
        lines += ["", "tune", f"  not valid with these values: {info['tune_error']}"]
    return "\n".join(lines) + "\n"


def run_show(args) -> int:
    """The CLI: ``hopper-opt show PROBLEM.yaml [--case NAME] [--set k=v] [--json]``."""
    try:
        info = resolve_origins(
            args.problem, getattr(args, "case", None), getattr(args, "set", None)
        )
    except yaml.YAMLError as e:  # load_problem already rejects invalid YAML; belt and braces
        raise ProblemFileError(str(args.problem), "", f"is not valid YAML ({e})") from None
    if getattr(args, "json", False):
        print(json.dumps(info, indent=2))
    else:
        print(table_text(info), end="")
    return 0
