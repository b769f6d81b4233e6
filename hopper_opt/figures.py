"""Figures in the thesis's style, drawn from results (never from the solver).

Each thesis figure is a row of data: file name, title, kind, variables and the
cases drawn (one line per case where the thesis overlays cases).  Functions
accept ``ax=`` where they draw one panel and return the figure.
"""

from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from .results import atomic_savefig  # noqa: E402
from .runner import CaseResult  # noqa: E402

# variable -> (label, unit, scale)
VARIABLES = {
    "theta_p": (r"pendulum angle $\theta$", "deg", 180 / math.pi),
    "dtheta": (r"pendulum rate $\dot\theta$", "rad/s", 1.0),
    "dbeta": (r"wheel speed $\dot\beta$", "rad/s", 1.0),
    "alpha": (r"body angle $\alpha$", "rad", 1.0),
    "dalpha": (r"body rate $\dot\alpha$", "rad/s", 1.0),
    "theta": (r"leg angle $\theta$", "deg", 180 / math.pi),
    "phi": (r"absolute leg angle $\theta+\alpha$", "deg", 180 / math.pi),
    "tau_rw": (r"wheel torque $\tau_{rw}$", "N m", 1.0),
    "tau_hip": (r"hip torque $\tau_{hip}$", "N m", 1.0),
    "tau": (r"wheel torque $\tau$", "N m", 1.0),
    "z_b": (r"body height $z_b$", "m", 1.0),
    "dy_b": (r"forward speed $\dot y_b$", "m/s", 1.0),
}


@dataclass(frozen=True)
class FigureSpec:
    """One thesis figure: kind 'time' (y against t), 'time2' (two panels),
    'phase' (y against x), 'snapshots' or 'apex' (per-stride apex values)."""

    file: str
    title: str
    kind: str
    y: tuple[str, ...] = ()
    x: str = ""
    cases: tuple[str, ...] = ()


THESIS_FIGURES: dict[str, tuple[FigureSpec, ...]] = {
    "pendulum": (
        FigureSpec("fig2_5_pendulum_angle.png", "Fig. 2.5: pendulum angle (PD)", "time", ("theta_p",), cases=("pd",)),
        FigureSpec("fig2_6_pendulum_rate.png", "Fig. 2.6: pendulum angular velocity (PD)", "time", ("dtheta",), cases=("pd",)),
        FigureSpec("fig2_7_wheel_speed.png", "Fig. 2.7: wheel speed (PD)", "time", ("dbeta",), cases=("pd",)),
        FigureSpec("fig2_8_angle_disturbance.png", "Fig. 2.8: pendulum angle with / without disturbance", "time", ("theta_p",), cases=("pd", "pd_disturbed")),
        FigureSpec("fig2_9_wheel_speed_disturbance.png", "Fig. 2.9: wheel speed with / without disturbance", "time", ("dbeta",), cases=("pd", "pd_disturbed")),
        FigureSpec("fig2_10_angle_methods.png", "Fig. 2.10: pendulum angle, PD vs PD with wheel speed, disturbed", "time", ("theta_p",), cases=("pd_disturbed", "pd_wheel_speed_disturbed", "pd_wheel_speed")),
        FigureSpec("fig2_11_wheel_speed_methods.png", "Fig. 2.11: wheel speed, PD vs PD with wheel speed, disturbed", "time", ("dbeta",), cases=("pd_disturbed", "pd_wheel_speed_disturbed", "pd_wheel_speed")),
    ),
    "standing": (
        FigureSpec("fig4_7_snapshots.png", "Fig. 4.7: snapshots, standing controller", "snapshots", cases=("reaction_wheel",)),
        FigureSpec("fig4_8_leg_angle.png", "Fig. 4.8: leg angle, standing controller", "time", ("theta",), cases=("reaction_wheel",)),
        FigureSpec("fig4_9_body_angle_no_wheel.png", "Fig. 4.9: body angle without wheel control", "time", ("alpha",), cases=("no_wheel_control",)),
        FigureSpec("fig4_10_body_angle_wheel_speed.png", "Fig. 4.10: body angle and wheel speed (wheel PD)", "time2", ("alpha", "dbeta"), cases=("reaction_wheel",)),
        FigureSpec("fig4_11_phase_portrait.png", "Fig. 4.11: body phase portrait", "phase", ("dalpha",), "alpha", ("reaction_wheel",)),
        FigureSpec("fig4_12_torque_speed.png", "Fig. 4.12: wheel torque against wheel speed", "phase", ("tau_rw",), "dbeta", ("reaction_wheel",)),
    ),
    "constant_angle": (
        FigureSpec("fig5_2_snapshots.png", "Fig. 5.2: snapshots, constant leg angle", "snapshots", cases=("drag_wheel",)),
        FigureSpec("fig5_3_leg_angle.png", "Fig. 5.3: absolute leg angle", "time", ("phi",), cases=("reaction_wheel", "drag_wheel")),
        FigureSpec("fig5_4_body_angle.png", "Fig. 5.4: body angle (wheel PID)", "time", ("alpha",), cases=("reaction_wheel", "drag_wheel")),
        FigureSpec("fig5_5_phase_portrait.png", "Fig. 5.5: body phase portrait", "phase", ("dalpha",), "alpha", ("reaction_wheel", "drag_wheel")),
        FigureSpec("fig5_6_wheel_speed.png", "Fig. 5.6: reaction / drag wheel speed", "time", ("dbeta",), cases=("reaction_wheel", "drag_wheel")),
    ),
    "locomotion": (
        FigureSpec("fig4_13_snapshots.png", "Fig. 4.13: snapshots, running", "snapshots", cases=("rw_pd",)),
        FigureSpec("fig4_14_leg_angle.png", "Fig. 4.14: leg angle, running", "time", ("theta",), cases=("rw_pd",)),
        FigureSpec("fig4_15_body_angle_no_wheel.png", "Fig. 4.15: body angle without wheel control", "time", ("alpha",), cases=("no_wheel_control",)),
        FigureSpec("fig4_16_phase_portrait.png", "Fig. 4.16: body phase portrait (wheel PD)", "phase", ("dalpha",), "alpha", ("rw_pd",)),
        FigureSpec("fig4_17_body_angle_wheel_speed.png", "Fig. 4.17: body angle and wheel speed (wheel PD)", "time2", ("alpha", "dbeta"), cases=("rw_pd",)),
        FigureSpec("fig4_18_torque_speed.png", "Fig. 4.18: wheel torque against speed (wheel PD)", "phase", ("tau_rw",), "dbeta", ("rw_pd",)),
        FigureSpec("fig4_19_body_angle_pid.png", "Fig. 4.19: body angle, wheel PD vs PID", "time", ("alpha",), cases=("rw_pd", "rw_pid")),
        FigureSpec("fig5_7_body_angle_wheel_speed_drag.png", "Fig. 5.7: body angle and wheel speed, drag wheel vs reaction wheel (PID)", "time2", ("alpha", "dbeta"), cases=("drag_pid", "rw_pid")),
        FigureSpec("fig5_8_torque_speed_drag.png", "Fig. 5.8: wheel torque against speed, drag wheel", "phase", ("tau_rw",), "dbeta", ("drag_pid",)),
        FigureSpec("apex_per_stride.png", "Apex height and forward speed per stride (the same for every wheel: the translation does not depend on it)", "apex", cases=("rw_pd", "rw_pid", "drag_pid")),
    ),
}  # fmt: skip


def series(res: CaseResult, name: str) -> np.ndarray:
    """A plotted variable of a case, in SI units."""
    run = res.run
    if name == "theta_p":
        return run.column("theta")
    if name == "phi":
        out = run.outputs()
        return out["theta"] + run.column("alpha")
    if name in run.system.state_names:
        return run.column(name)
    return run.outputs()[name]


def _label(name: str) -> str:
    lab, unit, _ = VARIABLES[name]
    return f"{lab} [{unit}]"


def vertical_marks(ax, xs, **style) -> LineCollection:
    """Vertical lines at the data abscissae ``xs`` over the axes' whole height, as one
    collection that neither changes the data limits (matplotlib < 3.8's ``vlines`` in axes
    coordinates stretched them to 0..1) nor joins ax.lines, which holds the data alone."""
    marks = LineCollection([[(x, 0.0), (x, 1.0)] for x in xs],
                           transform=ax.get_xaxis_transform(), **style)  # fmt: skip
    ax.add_collection(marks, autolim=False)
    return marks


def _mark_events(ax, res: CaseResult) -> None:
    """The touchdowns as vertical lines over the axes' height: one collection (a line
    each took 2 ms to make and draw: 9 s for the 4400 touchdowns of a 300 s run)."""
    t = [e.t for e in res.run.events if e.name == "touchdown"]
    if t:
        vertical_marks(ax, t, colors="0.85", lw=0.6, zorder=0)


# matplotlib's "best" legend place costs ~4 us per plotted point and legend (1.2 s per
# panel of a 300 s run at 1 ms); with more points than this the legend goes upper right
BEST_LEGEND_POINTS = 50_000


def legend(ax, **kwargs):
    """ax.legend at the best place (the fewest plotted points under it), or in the upper
    right corner for axes with more than BEST_LEGEND_POINTS points."""
    n = sum(len(line.get_xdata()) for line in ax.lines)
    kwargs.setdefault("loc", "best" if n <= BEST_LEGEND_POINTS else "upper right")
    return ax.legend(**kwargs)


OVERLAY_STYLES = ("-", "--", "-.", ":")


def overlay_style(k: int) -> str:
    """The line style of the k-th case of an overlay: solid, then dashed, dash-dotted, dotted,
    so that a case that coincides with an earlier one (the drag wheel's body angle is the
    plain wheel's in Fig. 5.7) still shows."""
    return OVERLAY_STYLES[k % len(OVERLAY_STYLES)]


def plot_time(results: dict[str, CaseResult], var: str, ax=None, events: bool = True):
    """One variable against time, one line per case; touchdowns marked."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(7, 3.4))
    scale = VARIABLES[var][2]
    for k, (case, res) in enumerate(results.items()):
        one = len(res.run.t) == 1  # a run stopped at its start: a point, not an empty line
        ax.plot(res.run.t, scale * series(res, var), lw=1.1, ls=overlay_style(k), label=case,
                marker="o" if one else None)  # fmt: skip
    if events and len(results) == 1:
        _mark_events(ax, next(iter(results.values())))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(_label(var))
    ax.grid(alpha=0.3)
    legend(ax, fontsize=8)
    return fig, ax


def plot_phase(results: dict[str, CaseResult], y: str, x: str, ax=None):
    """y against x (phase portrait, torque-speed plot), one line per case."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(5.2, 4.2))
    for k, (case, res) in enumerate(results.items()):
        ax.plot(VARIABLES[x][2] * series(res, x), VARIABLES[y][2] * series(res, y), lw=0.9,
                ls=overlay_style(k), label=case)  # fmt: skip
        ax.plot(
            VARIABLES[x][2] * series(res, x)[-1], VARIABLES[y][2] * series(res, y)[-1], "o", ms=4
        )
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    ax.grid(alpha=0.3)
    legend(ax, fontsize=8)
    return fig, ax


def draw_hopper(ax, res: CaseResult, row: int) -> None:
    """Body (box), wheel (circle with an angle mark), leg spring, toe, at one row."""
    run, p = res.run, res.problem.parameters
    c = {n: run.column(n)[row] for n in ("y_b", "z_b", "y_t", "z_t", "alpha", "beta")}
    bl, bw, r = p.get("b_l", 0.2), p.get("b_w", 0.05), p.get("r_rw", 0.05)
    ca, sa = math.cos(c["alpha"]), math.sin(c["alpha"])
    box = np.array(
        [
            [-bl / 2, -bw / 2],
            [bl / 2, -bw / 2],
            [bl / 2, bw / 2],
            [-bl / 2, bw / 2],
            [-bl / 2, -bw / 2],
        ]
    )
    rot = np.array([[ca, -sa], [sa, ca]])
    pts = box @ rot.T + [c["y_b"], c["z_b"]]
    ax.plot(pts[:, 0], pts[:, 1], color="k", lw=1)
    wheel = plt.Circle((c["y_b"], c["z_b"]), r * 0.5, fill=False, color="tab:red", lw=1)
    ax.add_patch(wheel)
    ang = c["alpha"] + c["beta"]
    ax.plot(
        [c["y_b"], c["y_b"] + 0.5 * r * math.cos(ang)],
        [c["z_b"], c["z_b"] + 0.5 * r * math.sin(ang)],
        color="tab:red",
        lw=1,
    )
    # leg as a zig-zag spring from body to toe
    n = 12
    s = np.linspace(0, 1, n + 1)
    dy, dz = c["y_t"] - c["y_b"], c["z_t"] - c["z_b"]
    L = math.hypot(dy, dz) or 1.0
    wig = np.where((np.arange(n + 1) % 2 == 1) & (s > 0.15) & (s < 0.85), 0.012, 0.0) * np.where(
        np.arange(n + 1) % 4 == 1, 1, -1
    )
    ys = c["y_b"] + s * dy + wig * (-dz / L)
    zs = c["z_b"] + s * dz + wig * (dy / L)
    ax.plot(ys, zs, color="tab:blue", lw=1)
    ax.plot(c["y_t"], c["z_t"], "o", color="tab:blue", ms=3)


def plot_snapshots(res: CaseResult, n: int = 6):
    """Snapshots like Figs 4.7, 4.13 and 5.2, with the ground and the time."""
    run = res.run
    # the first second holds the touchdowns and the transient
    last = int(np.searchsorted(run.t, min(run.t[-1], 1.0)))
    rows = np.linspace(0, min(max(last, n), len(run.t)) - 1, n).astype(int)  # short runs too
    fig, axes = plt.subplots(1, n, figsize=(2.1 * n, 2.6), sharey=True)
    zmax = max(0.35, float(np.max(run.column("z_b"))) + 0.08)
    for ax, row in zip(np.atleast_1d(axes), rows):
        y0 = run.column("y_b")[row]
        ax.axhline(0, color="0.3", lw=1.2)
        draw_hopper(ax, res, row)
        ax.set_xlim(y0 - 0.25, y0 + 0.25)
        ax.set_ylim(-0.03, zmax)
        ax.set_aspect("equal")
        ax.set_title(f"t = {run.t[row]:.3f} s", fontsize=8)
        ax.set_xlabel("y [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    np.atleast_1d(axes)[0].set_ylabel("z [m]", fontsize=8)
    return fig, axes


def plot_apex(results: dict[str, CaseResult]):
    """Apex height and forward speed against stride number, with the targets."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    target = None
    for case, res in results.items():
        if not res.strides:
            continue
        k = [s["stride"] for s in res.strides]
        a1.plot(k, [s["apex_height"] for s in res.strides], "o-", ms=3, label=case)
        a2.plot(k, [s["apex_speed"] for s in res.strides], "o-", ms=3, label=case)
        target = res.problem.controllers.get("gait")
    if target:
        a1.axhline(target["apex_height"], color="k", ls="--", lw=0.8, label="target")
        a2.axhline(target["apex_speed"], color="k", ls="--", lw=0.8, label="target")
    a1.set_ylabel("apex height $z_b$ [m]")
    a2.set_ylabel(r"apex speed $\dot y_b$ [m/s]")
    a2.set_xlabel("stride")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        if target:
            legend(a, fontsize=8)
    if not target:  # a run shorter than its first stride
        a1.text(0.5, 0.5, "no complete stride", ha="center", va="center", transform=a1.transAxes)
    return fig, (a1, a2)


def _positive(values) -> np.ndarray:
    """values with the zeros (and anything not positive) as nan: left out of a log axis (an
    exactly feasible start point, infeasibility 0, drew the axis down to 1e-300)."""
    v = np.asarray(values, dtype=float)
    return np.where(v > 0, v, np.nan)


def plot_convergence(history: dict[str, list[float]], status: str, axes=None,
                     solves: list[dict] | None = None, start: str = ""):  # fmt: skip
    """IPOPT's objective and infeasibility per iteration; returns (fig, (ax1, ax2)).

    ``solves``: tune's records of the solves (``resimulation.limit_refinements``); the
    warm-started re-solves that fit the limit back-off are marked where they start.
    ``start``: which start of a multi-start tuning this is (the title says it).
    """
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(6.5, 4.5), sharex=True)
    a1, a2 = axes
    for a, values in ((a1, np.abs(history["objective"])), (a2, history["infeasibility"])):
        shown = _positive(values)
        a.semilogy(shown, ".-")
        if len(shown) and np.isnan(shown).all():  # nothing to draw on a log axis
            a.text(0.5, 0.5, "0 at every iterate", ha="center", va="center",
                   transform=a.transAxes, color="0.35")  # fmt: skip
    a1.set_ylabel("objective")
    a2.set_ylabel("infeasibility")
    a2.set_xlabel("IPOPT iteration (every solve's iterate 0 included)")
    n = 0
    for k, r in enumerate(solves or []):
        if k:
            for a in (a1, a2):
                vertical_marks(a, [n - 0.5], colors="0.5", linestyles="--", lw=0.8)
            a1.annotate(f"re-solve {k}", (n - 0.5, 1), xycoords=("data", "axes fraction"),
                        xytext=(-2, -3), textcoords="offset points", fontsize=7, color="0.35",
                        rotation=90, ha="right", va="top")  # fmt: skip
        n += r["iterations"] + 1
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.set_title(f"IPOPT convergence: {status}" + (f" ({start})" if start else ""), fontsize=10)
    return a1.figure, (a1, a2)


def draw(spec: FigureSpec, results: dict[str, CaseResult]):
    """Draw one FigureSpec from the results of its cases."""
    if spec.kind == "time":
        fig, _ = plot_time(results, spec.y[0])
    elif spec.kind == "time2":
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        plot_time(results, spec.y[0], ax=a1)
        plot_time(results, spec.y[1], ax=a2)
        a1.set_xlabel("")
    elif spec.kind == "phase":
        fig, _ = plot_phase(results, spec.y[0], spec.x)
    elif spec.kind == "snapshots":
        fig, _ = plot_snapshots(next(iter(results.values())))
    elif spec.kind == "apex":
        fig, _ = plot_apex(results)
    else:
        raise ValueError(f"unknown figure kind {spec.kind!r}")
    # wrapped to the figure's width (~11 characters of 10 pt per inch)
    fig.suptitle(textwrap.fill(spec.title, int(11 * fig.get_figwidth())), fontsize=10)
    fig.tight_layout()
    return fig


def problem_figures(name: str, results: dict[str, CaseResult], outdir: Path) -> list[Path]:
    """The thesis figures of one problem whose cases were all simulated (``results``); a
    figure that also shows a case not in ``results`` is not drawn (see :func:`undrawn`)."""
    written = []
    for spec in THESIS_FIGURES.get(name, ()):
        if not all(c in results for c in spec.cases):
            continue
        fig = draw(spec, {c: results[c] for c in spec.cases})
        atomic_savefig(fig, Path(outdir) / spec.file)
        plt.close(fig)
        written.append(Path(outdir) / spec.file)
    return written


def undrawn(name: str, cases: set[str]) -> list[tuple[FigureSpec, list[str]]]:
    """The thesis figures of a problem that show some of ``cases`` and others besides, with
    the others: a run of only ``cases`` leaves them as they were (an overlay redrawn from part
    of its cases would replace the comparison it exists for)."""
    out = []
    for spec in THESIS_FIGURES.get(name, ()):
        missing = [c for c in spec.cases if c not in cases]
        if missing and len(missing) < len(spec.cases):
            out.append((spec, missing))
    return out


def case_figures(res: CaseResult, outdir: Path) -> list[Path]:
    """An overview of one case: the main signals against time."""
    if res.problem.model == "pendulum":
        ys = ("theta_p", "dbeta", "tau")
    else:
        ys = ("alpha", "dbeta", "tau_rw", "phi")
    fig, axes = plt.subplots(len(ys), 1, figsize=(7, 2.2 * len(ys)), sharex=True)
    for ax, y in zip(axes, ys):
        plot_time({res.problem.case: res}, y, ax=ax)
        ax.yaxis.label.set_size(9)  # the long labels (leg angle) within their panel's height
    fig.align_ylabels(axes)
    for ax in axes[:-1]:
        ax.set_xlabel("")
    title = f"{res.problem.name} / {res.problem.case}: {res.run.stop_reason}"
    # wrapped to the figure's width (a stop reason can be a sentence)
    fig.suptitle(textwrap.fill(title, int(11 * fig.get_figwidth())), fontsize=10)
    fig.tight_layout()
    path = Path(outdir) / "overview.png"
    atomic_savefig(fig, path)
    plt.close(fig)
    return [path]
