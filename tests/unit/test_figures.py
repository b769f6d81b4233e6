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
    plt.close(fig)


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
