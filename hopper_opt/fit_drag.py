"""`hopper-opt fit-drag`: the drag torque constant K_drag from a bench test (Sec. 5.5).

The method of Sec. 5.5.2: spin the wheel's motor at constant speeds, once
without and once with the drag wheel, and read its average current; the drag
torque at each speed is the torque constant times the difference of the
currents,

    tau_drag = K_t * (current_with - current_without),

and K_drag is the least-squares slope of tau_drag = K_drag * omega^2 through
the origin (5.2):

    K_drag = sum(omega^2 tau) / sum(omega^4),
    std_err = sqrt(s^2 / sum(omega^4)),  s^2 = sum(residual^2) / (n - 1),
    ci95 = K_drag -/+ t_{0.975, n-1} * std_err   (Student's t, n - 1 degrees of freedom),

with R^2 = 1 - SSR / sum((tau - mean tau)^2) (``r2``; ``r2_uncentered`` is
1 - SSR / sum(tau^2), the through-the-origin form).

Data format: a CSV file with a header line and one row per measurement,

    omega,current_without,current_with
    50,0.1125,6.8712
    ...

* ``omega`` [rad/s] (or ``rpm`` [rev/min] instead): the motor speed, >= 0;
* ``current_without`` [A]: the motor's average current without the drag wheel;
* ``current_with`` [A]: the same with the drag wheel mounted;
* other columns are ignored; repeated speeds are allowed (each row is one
  point of the fit); at least 3 rows;
* lines starting with ``#`` are comments; one of them may give the torque
  constant, ``# torque_constant: 0.0369 N m/A`` (also ``mN m/A``, ``mNm/A``);
  ``--torque-constant`` overrides it, and one of the two is required.

Outputs (to ``--out``, default ``results/fit_drag/``): ``fit.json`` and the
figures of Sec. 5.5: ``fig5_13_current.png`` (current against speed, with and
without the wheel), ``fig5_14_torque.png`` (motor torque against speed, both),
``fig5_15_drag_torque.png`` (drag torque against speed, with the fitted
K_drag omega^2) and ``fig5_16_drag_fit.png`` (drag torque against omega^2 with
the fit and its 95 % band).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ProblemFileError
from .problem import read_input

RPM = 2 * math.pi / 60.0
_KT_LINE = re.compile(r"^#\s*torque_constant\s*:\s*(.*?)\s*$", re.IGNORECASE)
_NUM_UNIT = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)$")
_KT_UNITS = {"": 1.0, "N m/A": 1.0, "Nm/A": 1.0, "N*m/A": 1.0, "N m / A": 1.0,
             "mN m/A": 1e-3, "mNm/A": 1e-3, "mN*m/A": 1e-3, "mN m / A": 1e-3}  # fmt: skip
COLUMNS = "omega [rad/s] (or rpm), current_without [A], current_with [A]"
KT_RANGE = (1e-6, 1e3)  # N m/A: from the smallest coreless motors to large torque motors
MAX_SPEED = 1e5  # rad/s (about 955 000 rpm): faster than any motor a drag wheel is tested on


@dataclass(frozen=True)
class BenchData:
    """Bench rows in SI: speed [rad/s], currents [A]; the file's torque constant."""

    source: str
    omega: np.ndarray
    current_without: np.ndarray
    current_with: np.ndarray
    torque_constant: float | None
    speed_column: str


def _parse_kt(src: str, where: str, text: str) -> float:
    m = _NUM_UNIT.match(text.strip())
    unit = m.group(2).strip() if m else None
    if not m or unit not in _KT_UNITS:
        raise ProblemFileError(src, where, f"torque_constant {text!r}: expected '<value> N m/A' "
                               "(or mN m/A), e.g. '# torque_constant: 0.0369 N m/A'")  # fmt: skip
    v = float(m.group(1)) * _KT_UNITS[unit]
    if not (math.isfinite(v) and v > 0):
        raise ProblemFileError(
            src, where, f"torque_constant must be a positive number, got {text!r}"
        )
    _check_kt_range(src, where, v)
    return v


def _check_kt_range(src: str, where: str, v: float) -> None:
    """ProblemFileError unless a torque constant [N m/A] is within KT_RANGE."""
    lo, hi = KT_RANGE
    if not lo <= v <= hi:
        raise ProblemFileError(src, where, f"torque constant {v:g} N m/A is outside {lo:g} to {hi:g} "
                               "N m/A, the range of real motors (check the unit: mN m/A is 1e-3 N m/A)")  # fmt: skip


def read_bench(path: str | Path) -> BenchData:
    """Read and validate a bench CSV (see the module docstring for the format)."""
    path = Path(path)
    src = str(path)
    text = read_input(path, encoding="utf-8-sig")
    kt = None
    data_lines: list[tuple[int, str]] = []
    for ln, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            m = _KT_LINE.match(s)
            if m:
                if kt is not None:
                    raise ProblemFileError(src, f"line {ln}", "a second torque_constant line")
                kt = _parse_kt(src, f"line {ln}", m.group(1))
            continue
        data_lines.append((ln, line))
    if not data_lines:
        raise ProblemFileError(src, "", f"has no header line; expected the columns {COLUMNS}")
    rows = list(csv.reader([ln_text for _, ln_text in data_lines]))
    header = [h.strip() for h in rows[0]]
    hl = data_lines[0][0]
    speed = [c for c in ("omega", "rpm") if c in header]
    if not speed:
        raise ProblemFileError(src, f"line {hl}: column omega",
                               f"missing column (the header is {', '.join(header)}); expected the columns {COLUMNS}")  # fmt: skip
    if len(speed) == 2:
        raise ProblemFileError(
            src, f"line {hl}: columns omega, rpm", "give the speed once: omega [rad/s] or rpm"
        )
    for c in ("current_without", "current_with"):
        if c not in header:
            raise ProblemFileError(src, f"line {hl}: column {c}",
                                   f"missing column (the header is {', '.join(header)}); expected the columns {COLUMNS}")  # fmt: skip
    dup = sorted(
        {
            c
            for c in header
            if header.count(c) > 1 and c in (speed[0], "current_without", "current_with")
        }
    )
    if dup:
        raise ProblemFileError(src, f"line {hl}: column {dup[0]}", "appears twice in the header")
    cols = (speed[0], "current_without", "current_with")
    idx = [header.index(c) for c in cols]
    vals = np.empty((len(rows) - 1, 3))
    for k, ((ln, _), r) in enumerate(zip(data_lines[1:], rows[1:])):
        if len(r) != len(header):
            raise ProblemFileError(
                src,
                f"line {ln}",
                f"has {len(r)} fields, the header has {len(header)} ({', '.join(header)})",
            )
        for j, (c, i) in enumerate(zip(cols, idx)):
            cell = r[i].strip()
            try:
                v = float(cell)
            except ValueError:
                unit = "rev/min" if c == "rpm" else ("rad/s" if c == "omega" else "A")
                raise ProblemFileError(
                    src,
                    f"line {ln}, column {c}",
                    f"{cell!r} is not a number (expected a number in {unit})",
                ) from None
            if not math.isfinite(v):
                raise ProblemFileError(
                    src, f"line {ln}, column {c}", f"{cell!r} is not a finite number"
                )
            if j == 0 and v < 0:
                raise ProblemFileError(src, f"line {ln}, column {c}", f"the speed must be >= 0, got {cell} "
                                       "(measure both directions as magnitudes)")  # fmt: skip
            if j == 0 and v * (RPM if c == "rpm" else 1.0) > MAX_SPEED:
                raise ProblemFileError(src, f"line {ln}, column {c}", f"the speed {cell} is faster than "
                                       f"any motor (at most {MAX_SPEED:g} rad/s, about 955 000 rpm)")  # fmt: skip
            vals[k, j] = v
    if vals.shape[0] < 3:
        raise ProblemFileError(src, "", f"has {vals.shape[0]} data row(s); at least 3 are needed for a fit "
                               "with a standard error")  # fmt: skip
    omega = vals[:, 0] * (RPM if speed[0] == "rpm" else 1.0)
    if not np.any(omega > 0):
        raise ProblemFileError(
            src, f"column {speed[0]}", "every speed is zero; the fit needs speeds > 0"
        )
    return BenchData(src, omega, vals[:, 1], vals[:, 2], kt, speed[0])


def fit_k_drag(omega: np.ndarray, tau: np.ndarray) -> dict[str, Any]:
    """Least squares of tau = K_drag*omega^2 through the origin, with its
    standard error, 95 % confidence interval (Student's t, n - 1 degrees of
    freedom), R^2 and residual statistics.

    Computed on omega^2 and tau scaled by their largest magnitudes (no overflow
    or underflow in the sums); ValueError if there is no speed or no torque to
    fit (at least 2 rows, a speed > 0, a torque != 0) or a result is not finite.
    """
    from scipy import stats

    with np.errstate(over="ignore"):  # an overflow is reported below
        x = np.asarray(omega, float) ** 2
    y = np.asarray(tau, float)
    n = int(x.size)
    if n < 2 or x.shape != y.shape:
        raise ValueError(
            f"the fit needs at least 2 pairs of speed and torque, got {x.shape} and {y.shape}"
        )
    xm, ym = float(np.max(np.abs(x))), float(np.max(np.abs(y)))
    if not (math.isfinite(xm) and xm > 0):
        raise ValueError("the speeds squared are not finite and positive: nothing to fit")
    if not math.isfinite(ym):
        raise ValueError(
            "the drag torque K_t*(current_with - current_without) overflows: "
            "the currents are not plausible"
        )
    if ym == 0:
        raise ValueError("the drag torque is zero in every row (current_with equals "
                         "current_without): the data show no drag")  # fmt: skip
    scale = ym / xm  # K_drag of the scaled fit -> N m s^2
    if not np.finfo(float).tiny <= scale < math.inf:
        raise ValueError(f"the fit is out of floating-point range (largest drag torque {ym:g} N m "
                         f"at speeds squared up to {xm:g} rad^2/s^2): the speeds and currents are "
                         "not plausible")  # fmt: skip
    xs, ys = x / xm, y / ym  # in [-1, 1]: the sums neither overflow nor underflow
    sxx = float(np.sum(xs * xs))
    ks = float(np.sum(xs * ys) / sxx)
    res = ys - ks * xs
    ssr = float(np.sum(res**2))
    dof = n - 1
    s2 = ssr / dof
    se = math.sqrt(s2 / sxx) * scale
    K = ks * scale
    tcrit = float(stats.t.ppf(0.975, dof))
    sst = float(np.sum((ys - ys.mean()) ** 2))
    syy = float(np.sum(ys * ys))
    out = {
        "K_drag": K,
        "std_err": se,
        "ci95": [K - tcrit * se, K + tcrit * se],
        "t_crit": tcrit,
        "dof": dof,
        "r2": 1.0 - ssr / sst if sst > 0 else (1.0 if ssr == 0 else 0.0),
        "r2_uncentered": 1.0 - ssr / syy if syy > 0 else 1.0,
        "n": n,
        "residuals": {
            "rms": math.sqrt(ssr / n) * ym,
            "max_abs": float(np.max(np.abs(res))) * ym,
            "mean": float(np.mean(res)) * ym,
            "std": math.sqrt(s2) * ym,
            "rms_relative": math.sqrt(ssr / n) / math.sqrt(float(np.mean(ys * ys))),
        },
    }
    numbers = [K, se, *out["ci95"], out["r2"], out["r2_uncentered"], *out["residuals"].values()]
    if not all(math.isfinite(v) for v in numbers):
        raise ValueError(f"the fit is out of floating-point range (K_drag = {K:g} N m s^2, "
                         f"standard error {se:g}): the speeds and currents are not plausible")  # fmt: skip
    return out


def fit_bench(data: BenchData, torque_constant: float | str | None = None) -> dict[str, Any]:
    """Sec. 5.5.2 on bench data: drag torque per row, then the K_drag fit.

    ``torque_constant``: N m/A, or a text with its unit ('36.9 mN m/A', as the file's)."""
    if isinstance(torque_constant, str):
        torque_constant = _parse_kt("--torque-constant", "", torque_constant)
    if torque_constant is not None:
        if not (
            isinstance(torque_constant, (int, float))
            and math.isfinite(torque_constant)
            and torque_constant > 0
        ):
            raise ProblemFileError(
                "--torque-constant",
                "",
                f"expected a positive number in N m/A, got {torque_constant!r}",
            )
        _check_kt_range("--torque-constant", "", float(torque_constant))
        kt, kt_src = float(torque_constant), "--torque-constant"
    elif data.torque_constant is not None:
        kt, kt_src = data.torque_constant, "file"
    else:
        raise ProblemFileError(data.source, "torque_constant", "missing: give --torque-constant KT [N m/A] "
                               "or a line '# torque_constant: <value> N m/A' in the file")  # fmt: skip
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported by the fit
        tau = kt * (data.current_with - data.current_without)
    try:
        fit = fit_k_drag(data.omega, tau)
    except ValueError as e:
        raise ProblemFileError(data.source, "", str(e)) from None
    K = fit["K_drag"]
    if not K > 0:
        raise ProblemFileError(data.source, "", f"the fitted K_drag = {K:.6g} N m s^2 is not positive: "
                               "the data do not show drag (current_with should exceed current_without, "
                               "increasingly with speed; are the two current columns swapped?)")  # fmt: skip
    return {
        "data": data.source,
        "method": "Sec. 5.5.2: tau_drag = K_t*(current_with - current_without); "
        "least squares of tau_drag = K_drag*omega^2 through the origin",  # fmt: skip
        **fit,
        "torque_constant": kt,
        "torque_constant_source": kt_src,
        "speed_column": data.speed_column,
        "omega_range": [float(np.min(data.omega)), float(np.max(data.omega))],
        "tau_drag_range": [float(np.min(tau)), float(np.max(tau))],
        "units": {
            "K_drag": "N m s^2",
            "std_err": "N m s^2",
            "ci95": "N m s^2",
            "torque_constant": "N m/A",
            "omega_range": "rad/s",
            "tau_drag_range": "N m",
            "residuals": "N m",
        },  # fmt: skip
    }


def fit_figures(data: BenchData, fit: dict[str, Any], outdir: Path) -> list[Path]:
    """Figs 5.13-5.16 of the fit (thesis colours: with the wheel blue, without red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .results import atomic_savefig

    kt, K = fit["torque_constant"], fit["K_drag"]
    w = data.omega
    tau = kt * (data.current_with - data.current_without)
    wf = np.linspace(0.0, float(np.max(w)) * 1.05, 200)
    out = []

    def save(fig, name):
        fig.tight_layout()
        p = Path(outdir) / name
        atomic_savefig(fig, p)
        plt.close(fig)
        out.append(p)

    for name, title, scale, ylab in (
        ("fig5_13_current.png", "Fig. 5.13: motor current against speed", 1.0, "current [A]"),
        ("fig5_14_torque.png", "Fig. 5.14: motor torque against speed", kt, "torque $K_t I$ [N m]"),
    ):
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(w, scale * data.current_with, "o", ms=4, color="tab:blue", label="with drag wheel")
        ax.plot(
            w, scale * data.current_without, "s", ms=4, color="tab:red", label="without drag wheel"
        )
        ax.set_xlabel(r"speed $\omega$ [rad/s]")
        ax.set_ylabel(ylab)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        save(fig, name)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(w, tau, "o", ms=4, color="tab:blue", label=r"$K_t(I_{with} - I_{without})$")
    ax.plot(
        wf,
        K * wf**2,
        "-",
        color="k",
        lw=1,
        label=rf"$K_{{drag}}\omega^2$, $K_{{drag}}$ = {K:.6g} N m s$^2$",
    )
    ax.set_xlabel(r"speed $\omega$ [rad/s]")
    ax.set_ylabel(r"drag torque $\tau_{drag}$ [N m]")
    ax.set_title("Fig. 5.15: drag torque against speed", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "fig5_15_drag_torque.png")
    fig, ax = plt.subplots(figsize=(6, 4))
    x = wf**2
    lo, hi = fit["ci95"]
    ax.plot(w**2, tau, "o", ms=4, color="tab:blue", label="bench points")
    ax.plot(x, K * x, "-", color="k", lw=1,
            label=rf"fit: $K_{{drag}}$ = {K:.6g} $\pm$ {fit['t_crit'] * fit['std_err']:.2g} N m s$^2$ (95 %), $R^2$ = {fit['r2']:.5f}")  # fmt: skip
    ax.fill_between(
        x, lo * x, hi * x, color="0.8", alpha=0.6, lw=0, label="95 % interval of the slope"
    )
    ax.set_xlabel(r"$\omega^2$ [rad$^2$/s$^2$]")
    ax.set_ylabel(r"drag torque $\tau_{drag}$ [N m]")
    ax.set_title(
        r"Fig. 5.16: drag torque against $\omega^2$: $K_{drag}$ by least squares", fontsize=10
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "fig5_16_drag_fit.png")
    return out


def run_fit_drag(args) -> int:
    """The CLI: ``hopper-opt fit-drag DATA.csv [--torque-constant KT] [--out DIR]``."""
    from .results import atomic_write_text, json_text

    data = read_bench(args.data)
    fit = fit_bench(data, getattr(args, "torque_constant", None))
    outdir = Path(args.out) if getattr(args, "out", None) else Path("results") / "fit_drag"
    figs = fit_figures(data, fit, outdir)
    fit["figures"] = [p.name for p in figs]
    atomic_write_text(outdir / "fit.json", json_text(fit))
    if not getattr(args, "quiet", False):
        lo, hi = fit["ci95"]
        print(f"{data.source}: K_drag = {fit['K_drag']:.6g} N m s^2 (std. error {fit['std_err']:.3g}, "
              f"95 % CI [{lo:.6g}, {hi:.6g}]), R^2 = {fit['r2']:.6f}, n = {fit['n']}, "
              f"K_t = {fit['torque_constant']:g} N m/A ({fit['torque_constant_source']}) -> {outdir}")  # fmt: skip
    return 0
