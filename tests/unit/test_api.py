"""The Python API (hopper_opt.api): its docstring example runs, and its pieces hold up."""

from __future__ import annotations

import dataclasses
import doctest
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

import hopper_opt.api as ho  # noqa: E402
from hopper_opt.errors import ProblemFileError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def example():
    """Run the module docstring's example (from the repository root); its
    names (p, sim, t, c, ...) are returned for the checks below."""
    mp = pytest.MonkeyPatch()
    mp.chdir(ROOT)
    try:
        test = doctest.DocTestFinder().find(ho, "hopper_opt.api")[0]
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
        runner.run(test, clear_globs=False)
        results = runner.summarize(verbose=False)
        yield results, test.globs
    finally:
        mp.undo()
        plt.close("all")


def test_docstring_example_runs(example):
    results, _ = example
    assert results.attempted >= 10
    assert results.failed == 0


def test_problem_overrides_by_short_name_and_key_path():
    p = ho.load(ROOT / "problems/standing.yaml", case="no_wheel_control", horizon=0.2)
    assert p.case == "no_wheel_control" and p.controllers["wheel"]["law"] == "none"
    q = p.with_values(wheel_law="pd", k_p="50 N m/rad", K_drag=2e-4, **{"controllers.hip.k_p": 30})
    assert q.controllers["wheel"] == {
        "law": "pd",
        "k_p": 50.0,
        "k_d": 20.0,
        "k_i": 0.0,
        "tau_sat": 0.0,
    }
    assert q.parameters["K_drag"] == 2e-4
    assert q.controllers["hip"]["k_p"] == 30.0
    assert q.simulation.horizon == 0.2
    assert p.controllers["wheel"]["law"] == "none"  # p itself is unchanged
    assert q.origins()["values"]["controllers.hip.k_p"]["origin"] == "override"
    assert "rho_0" in q.describe()


def test_bad_values_raise_problem_file_errors():
    p = ho.load(ROOT / "problems/standing.yaml", horizon=0.2)
    with pytest.raises(ProblemFileError, match="kp_wheel"):
        p.with_values(kp_wheel=3)
    with pytest.raises(ProblemFileError, match="controllers.wheel.k_p"):
        p.with_values(k_p=-1)
    with pytest.raises(ProblemFileError, match="no such file"):
        ho.load(ROOT / "problems/nope.yaml")
    for jobs in (0, 1.5, True):  # refused before anything runs
        with pytest.raises(ProblemFileError, match="whole number of processes"):
            ho.tune(ROOT / "problems/locomotion.yaml", jobs=jobs)


def test_simulation_frame_and_plot(example):
    _, g = example
    sim = g["sim"]
    frame = sim.to_frame()
    cols = list(frame.keys()) if isinstance(frame, dict) else list(frame.columns)
    assert cols[:8] == ["t", "phase", "y_b", "z_b", "y_t", "z_t", "beta", "alpha"]
    t = np.asarray(frame["t"], float)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.5)
    assert set(frame["phase"]) <= {"flight", "stance"}
    assert sim.metrics["alpha_final"] == pytest.approx(float(np.asarray(frame["alpha"])[-1]))
    assert sim.strides == []  # not a gait run
    fig, ax = plt.subplots()
    fig2, ax2 = sim.plot(ax=ax, var="dbeta")
    assert fig2 is fig and ax2 is ax and ax.lines[0].get_label() == "reaction_wheel"
    plt.close("all")


def test_pendulum_short_names():
    sim = ho.simulate(ROOT / "problems/pendulum.yaml", horizon=0.1, k_p=20)
    assert sim.ok and sim.problem.controllers["pendulum"]["k_p"] == 20.0
    assert "tau" in sim.to_frame()


def test_tuning_and_comparison(example):
    _, g = example
    t, c = g["t"], g["c"]
    rep = t.report
    assert rep["ok"] and rep["case"] == "drag_pid" and rep["horizon"]["strides"] == 1
    # the report is tune.json's (one builder for both), with no log file to name
    assert {"gradient", "bound_multipliers", "active", "warnings", "stability", "nlp",
            "starts", "sets", "problem"} <= set(rep)  # fmt: skip
    assert rep["ipopt_log"] is None and rep["problem"] == "locomotion"
    assert rep["warnings"] == t.warnings and set(rep["gradient"]) == set(t.tuned)
    assert rep["criterion_tuned_resimulated"] < rep["criterion_empirical"]
    assert set(t.tuned) == set(rep["bounds"])
    for k, (lo, hi) in rep["bounds"].items():
        assert lo <= t.tuned[k] <= hi
    assert "Tuned by hopper-opt tune" in t.tuned_yaml()
    fig, (a1, a2) = t.plot()
    assert len(a1.lines) == 1 and len(a1.lines[0].get_xdata()) == len(
        t.outcome.solution.history["objective"]
    )
    # the comparison ran over the tuning's horizon and carries the tuned gains
    assert c.report["tuned"]["gains"]["k_p"] == pytest.approx(t.tuned["k_p"], rel=1e-12)
    assert c.report["tuned"]["horizon_s"] == pytest.approx(
        [rep["horizon"]["t0"], rep["horizon"]["t1"]]
    )
    assert "| criterion |" in c.table()
    frame = c.to_frame()
    if isinstance(frame, dict):
        row = list(frame["metric"]).index("criterion")
        assert frame["tuned"][row] == c.report["tuned"]["criterion"]
    else:
        assert frame.loc["criterion", "tuned"] == c.report["tuned"]["criterion"]
    # a dict of gains gives the same comparison
    c2 = ho.compare(t.problem, t.tuned)
    assert c2.report["tuned"]["criterion"] == pytest.approx(
        c.report["tuned"]["criterion"], rel=1e-12
    )
    plt.close("all")


def test_compare_checks_a_tuning_as_the_command_checks_a_tuned_file(example, tmp_path):
    _, g = example
    t, c = g["t"], g["c"]
    L = t.problem.path
    with pytest.raises(ProblemFileError, match="tuned for case 'drag_pid', not 'rw_pd'"):
        ho.compare(L, t, case="rw_pd")
    with pytest.raises(ProblemFileError, match="tuned for problem 'locomotion', not 'standing'"):
        ho.compare(ROOT / "problems" / "standing.yaml", t)
    failed = dataclasses.replace(t, outcome=dataclasses.replace(t.outcome, ok=False, message="no"))
    with pytest.raises(ProblemFileError, match="the tuning did not succeed"):
        ho.compare(L, failed)
    # a loaded problem of the same file compares over the tuning's own horizon, as the path
    c3 = ho.compare(t.problem, t)
    assert c3.report["tuned"]["criterion"] == c.report["tuned"]["criterion"]
    assert {"bounds", "robustness"} <= set(c3.report)  # as compare.json
    assert "Robustness:" in c3.table()


def test_plot_and_save_errors_are_one_line(example, tmp_path):
    _, g = example
    c = g["c"]
    sim = c.simulations["tuned"]
    with pytest.raises(
        ProblemFileError, match="theta_p: not a variable of this run; its variables are"
    ):
        sim.plot(var="theta_p")  # the pendulum's angle, on a monopod run
    with pytest.raises(ProblemFileError, match="alpah: not a variable of this run"):
        c.plot(var="alpah")
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(ProblemFileError, match="exists and is not a folder"):
        sim.save(f)
    plt.close("all")


def test_stability_is_the_commands(tmp_path):
    # the shipped tuned gains' analysis, as `hopper-opt stability --tuned` wrote it
    shipped = json.loads((ROOT / "results/locomotion/tune/stability/stability.json").read_text())
    tuned = yaml.safe_load((ROOT / "results/locomotion/tune/tuned.yaml").read_text())
    gains = {**tuned["controllers"]["wheel"], **tuned.get("parameters", {})}
    gains = {k: v for k, v in gains.items() if k in ("k_p", "k_d", "k_i", "K_drag")}
    s = ho.stability(ho.load(ROOT / "problems/locomotion.yaml", case="drag_pid"), tuned=gains)
    assert s.spectral_radius == pytest.approx(shipped["spectral_radius"], rel=1e-6)
    assert max(abs(s.multipliers)) == pytest.approx(s.spectral_radius, rel=1e-12)
    written = s.save(tmp_path / "st")
    assert {p.name for p in written} == {"stability.json", "stability.png"}
    assert json.loads((tmp_path / "st" / "stability.json").read_text())["case"] == "drag_pid"
    fig, ax = s.plot()
    assert ax.get_xlabel() == "Re"
    plt.close(fig)
    with pytest.raises(ProblemFileError, match="stability needs a running gait"):
        ho.stability(ROOT / "problems/standing.yaml")


def test_stability_takes_the_commands_case_and_the_tuned_gains_case():
    loco = ROOT / "problems/locomotion.yaml"
    tuned_file = ROOT / "results/locomotion/tune/tuned.yaml"
    shipped = json.loads((ROOT / "results/locomotion/tune/stability/stability.json").read_text())
    # no case named: the command's (the tune section's drag_pid), not the file's first
    assert ho.stability(loco).report["case"] == "drag_pid"
    # a tuned.yaml: its case, whatever case the loaded problem defaulted to
    s = ho.stability(ho.load(loco), tuned=tuned_file)
    assert s.report["case"] == "drag_pid" and s.report["gains"] == str(tuned_file)
    assert s.spectral_radius == pytest.approx(shipped["spectral_radius"], rel=1e-6)
    with pytest.raises(
        ProblemFileError, match="tuned for case 'drag_pid' of locomotion, not 'rw_pid'"
    ):
        ho.stability(loco, tuned=tuned_file, case="rw_pid")
    with pytest.raises(ProblemFileError, match="unknown tuned value"):
        ho.stability(loco, tuned={"horizon": 1})


def test_sweep_is_the_commands(tmp_path):
    from hopper_opt.cli import main

    loco = ROOT / "problems/locomotion.yaml"
    sw = ho.sweep(loco, "K_drag=1e-4,1e-3", tmp_path / "api", case="drag_pid", horizon=0.6)
    assert main(["sweep", str(loco), "--vary", "K_drag=1e-4,1e-3", "--case", "drag_pid",
                 "--set", "simulation.horizon=0.6", "--jobs", "1", "--quiet",
                 "--out", str(tmp_path / "cli")]) == 0  # fmt: skip
    cli = json.loads((tmp_path / "cli" / "sweep.json").read_text())
    assert [r["K_drag"] for r in sw.rows] == [1e-4, 1e-3] and all(r["ok"] for r in sw.rows)
    from hopper_opt.sweep import read_table

    _, rows = read_table(tmp_path / "cli" / "sweep.csv")
    timing = {"wall_time_s", "realtime_factor", "point_time_s"}
    assert [{k: v for k, v in r.items() if k not in timing} for r in sw.rows] == [
        {k: v for k, v in r.items() if k not in timing} for r in rows
    ]
    assert sw.summary["pareto"] == cli["pareto"] and (sw.out / "sweep.png").exists()
    with pytest.raises(ProblemFileError, match="--vary"):
        ho.sweep(loco, "K_drag=", tmp_path / "bad", case="drag_pid")
