"""Tiny unit parser for problem files: '30 deg', '4e-4 N m s^2', '1.5 m/s'.

A unit is a product of factors with optional integer exponents (``^``), each a
symbol of the table or N, J, W, Hz, m, s, g, rad with an SI prefix (n, u, m, k, M),
separated by spaces or ``*``; a single ``/`` divides everything after it, which
may be put in parentheses: ``N m/rad s`` and ``N m/(rad s)`` are one unit.
Dimensions are exponents of (kg, m, s); rad is dimensionless, deg is pi/180 rad.
"""

from __future__ import annotations

import math
import re

# symbol -> (scale to SI, (kg, m, s))
_UNITS: dict[str, tuple[float, tuple[int, int, int]]] = {
    "1": (1.0, (0, 0, 0)),
    "-": (1.0, (0, 0, 0)),
    "rad": (1.0, (0, 0, 0)),
    "deg": (math.pi / 180.0, (0, 0, 0)),
    "rev": (2 * math.pi, (0, 0, 0)),
    "kg": (1.0, (1, 0, 0)),
    "g": (1e-3, (1, 0, 0)),
    "m": (1.0, (0, 1, 0)),
    "cm": (1e-2, (0, 1, 0)),
    "mm": (1e-3, (0, 1, 0)),
    "s": (1.0, (0, 0, 1)),
    "ms": (1e-3, (0, 0, 1)),
    "min": (60.0, (0, 0, 1)),
    "N": (1.0, (1, 1, -2)),
    "J": (1.0, (1, 2, -2)),
    "W": (1.0, (1, 2, -3)),
    "Hz": (1.0, (0, 0, -1)),
    "rpm": (2 * math.pi / 60.0, (0, 0, -1)),
}

# SI prefixes of the symbols that take one (mN, kN, mJ, kW, um, us, mrad, ...): a symbol of the
# table itself (mm, ms, min, cm, kg) is never read as a prefixed one
_PREFIXES = {"n": 1e-9, "u": 1e-6, "µ": 1e-6, "μ": 1e-6, "m": 1e-3, "k": 1e3, "M": 1e6}
_PREFIXABLE = ("N", "J", "W", "Hz", "m", "s", "g", "rad")


def _symbol(sym: str) -> tuple[float, tuple[int, int, int]] | None:
    """Scale and dimensions of one unit symbol, an SI prefix allowed; None if unknown."""
    if sym in _UNITS:
        return _UNITS[sym]
    if len(sym) > 1 and sym[0] in _PREFIXES and sym[1:] in _PREFIXABLE:
        scale, dims = _UNITS[sym[1:]]
        return _PREFIXES[sym[0]] * scale, dims
    return None


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_VALUE_RE = re.compile(rf"^\s*({_NUMBER})\s*(.*?)\s*$")


class UnitError(ValueError):
    """A unit string that cannot be parsed or does not fit the expected one."""


def parse_unit(text: str) -> tuple[float, tuple[int, int, int]]:
    """Scale to SI and dimension exponents (kg, m, s) of a unit string."""
    text = text.strip()
    if not text:
        return 1.0, (0, 0, 0)
    if text.count("/") > 1:
        raise UnitError(f"unit {text!r} has more than one '/'")
    num, _, den = text.partition("/")
    den = den.strip()
    if den.startswith("(") and den.endswith(")"):
        den = den[1:-1]
    if "(" in num + den or ")" in num + den:
        raise UnitError(f"unit {text!r}: parentheses may only enclose the whole denominator")
    scale, dims = 1.0, [0, 0, 0]
    for part, sign in ((num, 1), (den, -1)):
        for tok in re.split(r"[\s*·]+", part.strip()):
            if not tok:
                continue
            sym, _, exp = tok.partition("^")
            known = _symbol(sym)
            if known is None:
                raise UnitError(f"unknown unit {sym!r} in {text!r} (the units: "
                                f"{', '.join(_UNITS)}, and {', '.join(_PREFIXABLE)} with a prefix "
                                f"{', '.join(p for p in _PREFIXES if p not in 'µμ')})")  # fmt: skip
            try:
                e = int(exp) if exp else 1
            except ValueError as err:
                raise UnitError(f"exponent {exp!r} in {text!r} is not an integer") from err
            s, d = known
            if abs(e) > 12:
                raise UnitError(f"exponent {exp!r} in {text!r} is out of range")
            scale *= s ** (sign * e)
            for i in range(3):
                dims[i] += sign * e * d[i]
    return scale, (dims[0], dims[1], dims[2])


def to_si(value: float | int | str, expected: str) -> float:
    """A number (taken as SI) or 'number unit' converted to SI.

    Raises UnitError when the unit's dimension differs from ``expected``.
    """
    if isinstance(value, bool):
        raise UnitError("a number is expected, not a boolean")
    if isinstance(value, (int, float)):
        try:
            return float(value)
        except OverflowError:  # an integer of more than ~308 digits
            digits = int(value.bit_length() * math.log10(2))  # within one of the count
            digits += 10**digits <= abs(value)
            raise UnitError(f"an integer of {digits} digits is too large for a floating-point "
                            "number (at most ~1.8e308)") from None  # fmt: skip
    if not isinstance(value, str):
        raise UnitError(f"a number or 'number unit' is expected, not {type(value).__name__}")
    m = _VALUE_RE.match(value)
    if not m:
        raise UnitError(f"{value!r} is not a number with an optional unit")
    number, unit = float(m.group(1)), m.group(2)
    if not unit:  # a bare number written as text (YAML reads 1e-4 as text): SI
        return number
    scale, dims = parse_unit(unit)
    _, want = parse_unit(expected)
    if dims != want:
        raise UnitError(f"unit {unit!r} is not a unit of {expected}")
    if _symbols(unit) & {"Hz"} and _symbols(expected) & _ANGLES:
        # rad is dimensionless, so Hz (1/s) would pass as rad/s: 1 rev/s read as 1 rad/s
        raise UnitError(f"unit {unit!r} for an angle rate is ambiguous (Hz counts cycles, not "
                        f"radians): write rad/s, rpm or rev/s ({number * scale:g} rev/s = "
                        f"{2 * math.pi * number * scale:.6g} rad/s)")  # fmt: skip
    return number * scale


_ANGLES = {"rad", "deg", "rev"}


def _symbols(unit: str) -> set[str]:
    """The unit symbols of a unit string, exponents and SI prefixes dropped (kHz is Hz)."""
    out = set()
    for tok in re.split(r"[\s*·/()]+", unit.strip()):
        sym = tok.partition("^")[0]
        if sym and sym not in _UNITS and sym[1:] in _PREFIXABLE:
            sym = sym[1:]
        if sym:
            out.add(sym)
    return out
