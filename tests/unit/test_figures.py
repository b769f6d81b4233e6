"""The time plots of a run: event marks and legends that stay cheap on long runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hopper_opt import figures  # noqa: E402
from hopper_opt.problem import load_problem  # noqa: E402
from hopper_opt.runner import simulate_problem  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def test_touchdowns_are_one_collection_and_the_lines_are_the_data():
    prob = load_problem(ROOT / "problems/locomotion.yaml").cases["drag_pid"]
    prob = dataclasses.replace(prob, simulation=dataclasses.replace(prob.simulation, horizon=1.5))
    res = simulate_problem(prob)
    touchdowns = [e.t for e in res.run.events if e.name == "touchdown"]
    assert len(touchdowns) >= 4
    fig, ax = figures.plot_time({"drag_pid": res}, "alpha")
    (marks,) = ax.collections
    segments = marks.get_segments()
    assert [s[0][0] for s in segments] == touchdowns
    assert all(s[0][1] == 0 and s[1][1] == 1 for s in segments)  # the axes' whole height
    assert len(ax.lines) == 1 and len(ax.lines[0].get_xdata()) == len(res.run.t)
    bare, bx = figures.plot_time({"drag_pid": res}, "alpha", events=False)
    assert ax.get_ylim() == bx.get_ylim()  # the marks leave the data limits alone
    plt.close(fig)
    plt.close(bare)


def test_the_legend_of_many_points_goes_upper_right_without_a_search():
    codes = []
    for n in (1000, figures.BEST_LEGEND_POINTS + 1):
        fig, ax = plt.subplots()
        t = np.linspace(0, 1, n)
        ax.plot(t, np.sin(50 * t), label="x")
        codes.append(figures.legend(ax)._loc)
        fig.canvas.draw()  # placed and drawn
        plt.close(fig)
    assert codes == [0, 1]  # matplotlib's codes of "best" and "upper right"


def test_a_zero_infeasibility_does_not_stretch_the_log_axis():
    # IPOPT's iterate 0 of a feasible start has inf_pr = 0: left out, the axis spans the
    # decades the solve went through (it ran down to 1e-300 when zeros were offset by it)
    history = {"objective": [4.9, 1.2, 0.51, 0.0], "infeasibility": [0.0, 8.9, 1e-3, 2e-12]}
    fig, (a1, a2) = figures.plot_convergence(history, "Solve_Succeeded")
    assert 1e-14 < a2.get_ylim()[0] < 2e-12 and 8.9 < a2.get_ylim()[1] < 1e2
    assert 1e-2 < a1.get_ylim()[0] < 0.51
    assert len(a2.lines[0].get_xdata()) == 4  # every iterate keeps its place
    plt.close(fig)


def test_an_infeasibility_of_zero_throughout_is_said_not_drawn_empty():
    fig, (a1, a2) = figures.plot_convergence({"objective": [1.0, 0.5], "infeasibility": [0.0, 0.0]},
                                             "Solve_Succeeded")  # fmt: skip
    assert [t.get_text() for t in a2.texts] == ["0 at every iterate"] and len(a1.texts) == 0
    plt.close(fig)


def test_a_run_stopped_at_its_start_is_a_point_under_a_wrapped_title(tmp_path):
    prob = load_problem(ROOT / "problems/locomotion.yaml", ["parameters.rho_0=19"]).cases[
        "drag_pid"
    ]
    res = simulate_problem(prob)
    assert len(res.run.t) == 1 and res.run.stop_reason.startswith("gait planner")
    fig, ax = figures.plot_time({"drag_pid": res}, "alpha")
    assert ax.lines[0].get_marker() == "o"
    plt.close(fig)
    (path,) = figures.case_figures(res, tmp_path)
    assert path.exists()  # (the title's lines: checked by eye; here that it is drawn at all)
