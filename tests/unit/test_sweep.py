"""hopper_opt.sweep: --vary parsing, the grid, the bounded and Pareto verdicts,
sweep.csv resume logic and the command's bad-input errors (exit 2, nothing written)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from hopper_opt.cli import main
from hopper_opt.errors import ProblemFileError
from hopper_opt.problem import load_problem
from hopper_opt.sweep import (
    PARETO_RTOL,
    csv_line,
    format_value,
    grid,
    metric_columns,
    pareto_front,
    parse_cell,
    parse_vary,
    read_existing,
    settled_from_apexes,
    settled_from_drift,
    summarise,
)

ROOT = Path(__file__).resolve().parents[2]
LOCOMOTION = ROOT / "problems/locomotion.yaml"


# --------------------------------------------------------------------------- --vary


def test_linear_values_are_written_as_typed():
    a = parse_vary("K_drag=1e-4:1e-3:10", "monopod")
    assert a.name == "K_drag" and a.key == "parameters.K_drag" and a.spacing == "linear"
    assert a.texts == ("0.0001", "0.0002", "0.0003", "0.0004", "0.0005", "0.0006", "0.0007",
                       "0.0008", "0.0009", "0.001")  # fmt: skip
    # within round-off of the evenly spaced values (rounding to 12 digits moves them < 1e-15)
    np.testing.assert_allclose(a.values, np.linspace(1e-4, 1e-3, 10), rtol=0, atol=1e-15)
    assert a.assignments[2] == "parameters.K_drag=0.0003"


def test_log_and_list_forms():
    a = parse_vary("K_drag=log:1e-5:1e-3:3", "monopod")
    assert a.spacing == "log" and a.values == (1e-5, 1e-4, 1e-3)
    b = parse_vary("K_drag=0,4e-4,1e-3", "monopod")
    assert (
        b.spacing == "list" and b.values == (0, 4e-4, 1e-3) and b.texts == ("0", "0.0004", "0.001")
    )
    c = parse_vary("controllers.wheel.k_p=40", "monopod")
    assert c.key == "controllers.wheel.k_p" and c.values == (40,) and c.texts == ("40",)


def test_whole_numbers_stay_whole_and_fractions_do_not():
    a = parse_vary("window=50:200:4", "monopod")
    assert a.key == "simulation.window" and a.values == (50, 100, 150, 200)
    assert all(isinstance(v, int) for v in a.values) and a.texts[1] == "100"
    b = parse_vary("k_p=1:2:3", "monopod")
    assert b.values == (1.0, 1.5, 2.0) and b.texts == ("1.0", "1.5", "2.0")


def test_units_are_converted_and_left_to_the_loader():
    a = parse_vary("rho_0=19 cm:21 cm:3", "monopod")
    np.testing.assert_allclose(a.values, [0.19, 0.20, 0.21], rtol=1e-15)
    assert a.assignments == ("parameters.rho_0=19.0 cm", "parameters.rho_0=20.0 cm",
                             "parameters.rho_0=21.0 cm")  # fmt: skip
    # the loader reads the assignment with its unit (0.2 m, not 20 m)
    pf = load_problem(LOCOMOTION, [a.assignments[1]])
    assert pf.case("drag_pid").parameters["rho_0"] == pytest.approx(0.2, rel=1e-15)


@pytest.mark.parametrize("text, says", [
    ("K_drag", "expected NAME=LO:HI:N"),
    ("K_drag=", "expected NAME=LO:HI:N"),
    ("=1:2:3", "expected NAME=LO:HI:N"),
    ("K_drag=1:2", "three fields"),
    ("K_drag=1:2:3:4", "three fields"),
    ("K_drag=1e-4:1e-3:0", "at least one point"),
    ("K_drag=1e-4:1e-3:-2", "at least one point"),
    ("K_drag=1e-4:1e-3:2.5", "not a whole number"),
    ("K_drag=a:1e-3:3", "is not a number"),
    ("K_drag=1e-4:nan:3", "is not a number"),
    ("K_drag=1e-4:1e-3:1", "N = 1 gives one point"),
    ("K_drag=1e-4:1e-4:3", "equal points"),
    ("K_drag=log:0:1e-3:3", "LO > 0"),
    ("K_drag=1,1", "repeats"),
    ("rho_0=19 cm:0.21:3", "same unit"),
    ("rho_0=19 furlong:21 furlong:3", "unknown unit"),
    ("no_such=1:2:3", "unknown name"),
    ("outputs.figures=0:1:2", "a key path starts with"),
    ("controllers..k_p=0:1:2", "a key path starts with"),
])  # fmt: skip
def test_malformed_vary_says_what_to_fix(text, says):
    with pytest.raises(ProblemFileError, match="--vary") as e:
        parse_vary(text, "monopod")
    assert says in str(e.value) and "\n" not in str(e.value)


def test_grid_is_the_cartesian_product_first_axis_slowest():
    a = parse_vary("K_drag=1e-4,2e-4", "monopod")
    b = parse_vary("k_p=10:30:3", "monopod")
    assert grid([a, b]) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert len(grid([a, b, parse_vary("k_d=1:4:4", "monopod")])) == 2 * 3 * 4


# --------------------------------------------------------------------------- verdicts


def test_settled_from_apexes():
    assert settled_from_apexes([38.4115, 38.4102, 38.4088, 38.4076, 38.4070])  # drag wheel
    # the plain wheel in the locomotion run: +853 rad/s per stride at ~22000 rad/s
    assert not settled_from_apexes([20627.6, 21480.4, 22333.1, 23185.9, 24038.6])
    assert not settled_from_apexes([38.4, 38.4, 38.4, 38.4])  # four apexes cannot tell
    # a wheel at rest: 0.005 rad/s of spread is within 1 % of the 1 rad/s floor
    assert settled_from_apexes([0.0, 0.005, -0.005, 0.0, 0.001])
    assert not settled_from_apexes([0.0, 0.02, -0.005, 0.0, 0.001])
    assert not settled_from_apexes([1.0, 1.0, math.nan, 1.0, 1.0])


def test_settled_from_drift():
    assert settled_from_drift(0.5, 100.0)  # 0.5 rad/s in a second of 100 rad/s
    assert not settled_from_drift(2.0, 100.0)
    assert settled_from_drift(0.009, 0.0)  # the 1 rad/s floor
    assert not settled_from_drift(math.nan, 10.0)


def test_pareto_front_by_hand():
    pts = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 3.0], [2.0, 2.0, 3.0], [1.0, 2.0, 2.0]])
    # row 3 dominates rows 0 and 2; row 1 is better than it in the second objective
    assert pareto_front(pts) == [1, 3]
    # differences within the tolerance are ties: neither of two equal points dominates
    assert pareto_front(np.array([[1.0, 1.0], [1.0, 1.0]])) == [0, 1]
    near = np.array([[1.0, 1.0], [1.0 + 0.1 * PARETO_RTOL, 0.5]])
    assert pareto_front(near) == [1]  # equal in the first, better in the second
    apart = np.array([[1.0, 1.0], [1.0 + 10 * PARETO_RTOL, 0.5]])
    assert pareto_front(apart) == [0, 1]  # a real conflict


def test_summary_bounded_ranges_and_front():
    a = parse_vary("K_drag=0,1e-4,2e-4,4e-4,1e-3", "monopod")
    # peak speed and drag power fall with K_drag; K_drag = 0 has no drag power
    rows = [
        {"K_drag": 0.0, "ok": True, "wheel_speed_bounded": False, "alpha_rms": 0.01,
         "dbeta_peak": 9000.0, "drag_power_mean": 0.0, "point_time_s": 0.2},
        {"K_drag": 1e-4, "ok": True, "wheel_speed_bounded": False, "alpha_rms": 0.01,
         "dbeta_peak": 348.0, "drag_power_mean": 569.0, "point_time_s": 0.1},
        {"K_drag": 2e-4, "ok": True, "wheel_speed_bounded": True, "alpha_rms": 0.01,
         "dbeta_peak": 256.0, "drag_power_mean": 439.0, "point_time_s": 0.1},
        {"K_drag": 4e-4, "ok": True, "wheel_speed_bounded": True, "alpha_rms": 0.01,
         "dbeta_peak": 185.0, "drag_power_mean": 330.0, "point_time_s": 0.1},
        {"K_drag": 1e-3, "ok": False, "wheel_speed_bounded": False, "alpha_rms": 0.01,
         "dbeta_peak": 1.0, "drag_power_mean": 1.0, "point_time_s": 0.1},
    ]  # fmt: skip
    s = summarise([a], rows)
    assert s["bounded"]["ranges"] == [[2e-4, 4e-4]] and s["bounded"]["contiguous"]
    assert s["bounded"]["indices"] == [2, 3]
    # the stopped run is no design; K_drag = 0 costs no drag power: a real conflict
    assert s["pareto"]["indices"] == [0, 3] and s["pareto"]["conflict"]
    assert s["pareto"]["bounded_indices"] == [3]
    assert s["point_time_s"]["sum"] == pytest.approx(0.6, rel=1e-12)


def test_a_tumbling_body_is_not_on_the_front():
    # with a 2 N m motor the body turns through many revolutions while the wheel stays slow:
    # low dbeta_peak and drag power, but no design
    a = parse_vary("tau_sat=2,5,15", "monopod")
    rows = [
        {"tau_sat": 2.0, "ok": True, "body_upright": False, "wheel_speed_bounded": True,
         "alpha_rms": 22.0, "dbeta_peak": 40.0, "drag_power_mean": 50.0},
        {"tau_sat": 5.0, "ok": True, "body_upright": True, "wheel_speed_bounded": True,
         "alpha_rms": 0.02, "dbeta_peak": 150.0, "drag_power_mean": 300.0},
        {"tau_sat": 15.0, "ok": True, "body_upright": True, "wheel_speed_bounded": True,
         "alpha_rms": 0.01, "dbeta_peak": 180.0, "drag_power_mean": 330.0},
    ]  # fmt: skip
    s = summarise([a], rows)
    assert s["pareto"]["indices"] == [1, 2] and s["pareto"]["bounded_indices"] == [1, 2]
    # the dominance relation alone would put it there
    assert 0 in summarise([a], [dict(r, body_upright=True) for r in rows])["pareto"]["indices"]


def test_bounded_ranges_are_runs_in_value_order_whatever_the_list_order():
    # a list in another order than its values: 2e-4 and 4e-4 are neighbours in value, and
    # the bounded range is [2e-4, 4e-4] however the list gave them
    a = parse_vary("K_drag=4e-4,0,2e-4,1e-4", "monopod")
    flags = {4e-4: True, 0.0: False, 2e-4: True, 1e-4: False}
    rows = [{"K_drag": v, "ok": True, "wheel_speed_bounded": flags[v], "alpha_rms": 0.01,
             "dbeta_peak": 1.0, "drag_power_mean": 1.0} for v in a.values]  # fmt: skip
    s = summarise([a], rows)
    assert s["bounded"]["ranges"] == [[2e-4, 4e-4]] and s["bounded"]["contiguous"]
    assert s["bounded"]["indices"] == [0, 2]  # rows of sweep.csv, in grid (list) order
    flags[1e-4] = True  # 1e-4, 2e-4, 4e-4 bounded, 0 not: one run from 1e-4
    rows = [dict(r, wheel_speed_bounded=flags[r["K_drag"]]) for r in rows]
    assert summarise([a], rows)["bounded"]["ranges"] == [[1e-4, 4e-4]]
    flags[2e-4], flags[0.0] = False, True  # 0 and 1e-4, then 4e-4: two runs
    rows = [dict(r, wheel_speed_bounded=flags[r["K_drag"]]) for r in rows]
    s = summarise([a], rows)
    assert s["bounded"]["ranges"] == [[0.0, 1e-4], [4e-4, 4e-4]] and not s["bounded"]["contiguous"]


# --------------------------------------------------------------------------- sweep.csv


def test_cells_round_trip():
    for v in (1e-4, 0.1 + 0.2, -3.5e-300, 184.60387221469588):
        assert parse_cell(format_value(v)) == v
    assert format_value(True) == "true" and parse_cell("false") is False
    assert format_value(None) == "" and parse_cell("") is None
    assert format_value(float("inf")) == "nan" and math.isnan(parse_cell("nan"))
    assert format_value(7) == "7" and format_value("fall: body\nbelow") == "fall: body below"
    assert csv_line(["a", "b,c"]) == 'a,"b,c"\n'


def _write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode())
    return path


def test_read_existing_drops_a_truncated_last_line(tmp_path):
    cols = ("K_drag", "ok", "dbeta_peak")
    text = "K_drag,ok,dbeta_peak\n0.0001,true,348.3\n0.0002,true,25"
    ex = read_existing(_write(tmp_path / "sweep.csv", text), cols, 1)
    assert list(ex.lines) == [(0.0001,)] and ex.truncated
    assert ex.size_ok == len("K_drag,ok,dbeta_peak\n0.0001,true,348.3\n")
    ex = read_existing(_write(tmp_path / "sweep.csv", text + "6.2\n"), cols, 1)
    assert list(ex.lines) == [(0.0001,), (0.0002,)] and not ex.truncated
    assert ex.lines[(0.0002,)] == "0.0002,true,256.2\n"
    assert read_existing(tmp_path / "none.csv", cols, 1) is None
    ex = read_existing(_write(tmp_path / "sweep.csv", "K_drag,o"), cols, 1)
    assert ex.lines == {} and ex.size_ok == 0  # even the header was cut


def test_read_existing_refuses_other_columns_and_broken_lines(tmp_path):
    cols = ("K_drag", "ok", "dbeta_peak")
    p = _write(tmp_path / "sweep.csv", "k_p,ok,dbeta_peak\n40,true,1.0\n")
    with pytest.raises(ProblemFileError, match="other columns.*another --out or delete"):
        read_existing(p, cols, 1)
    # the first column that differs is named, not only the varied ones (which may agree)
    p = _write(tmp_path / "sweep.csv", "K_drag,ok,tune_status\n40,true,x\n")
    with pytest.raises(ProblemFileError, match="column 3 is 'tune_status' there, 'dbeta_peak'"):
        read_existing(p, cols, 1)
    p = _write(tmp_path / "sweep.csv", "K_drag,ok,dbeta_peak\n0.0001,true\n0.0002,true,1.0\n")
    with pytest.raises(ProblemFileError, match=r"sweep.csv:2: has 2 fields, expected 3"):
        read_existing(p, cols, 1)


def test_metric_columns_hold_every_scalar_metric_of_a_run():
    from hopper_opt.runner import simulate_problem
    from hopper_opt.sweep import point_row

    prob = load_problem(LOCOMOTION, ["simulation.horizon=2"]).case("drag_pid")
    res = simulate_problem(prob)
    cols = metric_columns(prob)
    scalars = [k for k, v in res.metrics.items() if not isinstance(v, (dict, list))]
    missing = [k for k in scalars if k not in cols and k not in ("problem", "case")]
    assert missing == []
    row = point_row(res, omega_max=300.0)
    assert [k for k in row if k not in cols and k not in ("problem", "case")] == []
    assert row["drag_power_mean"] == res.metrics["drag_energy"] / 2.0
    assert row["dbeta_apex_last5_5"] == res.metrics["dbeta_apex_last5"][-1]
    assert row["body_upright"] is True
    # without wheel control the body tumbles (the thesis's Fig. 4.15 case): 100 rad in 1 s
    tumbling = simulate_problem(load_problem(ROOT / "problems/standing.yaml", [
        "simulation.horizon=1"]).case("no_wheel_control"))  # fmt: skip
    assert tumbling.ok and point_row(tumbling, None)["body_upright"] is False
    pend = load_problem(ROOT / "problems/pendulum.yaml", ["simulation.horizon=0.2"]).case("pd")
    res = simulate_problem(pend)
    cols = metric_columns(pend)
    assert [k for k, v in res.metrics.items() if not isinstance(v, (dict, list))
            and k not in cols and k not in ("problem", "case")] == []  # fmt: skip


# --------------------------------------------------------------------------- the command


def _sweep(tmp_path, *args) -> int:
    return main(["sweep", str(LOCOMOTION), "--out", str(tmp_path / "out"), "--quiet", *args])


@pytest.mark.parametrize("args, says", [
    (["--vary", "K_drag=1e-4:1e-3"], "three fields"),
    (["--vary", "K_drag=1e-4:1e-3:0"], "at least one point"),
    (["--vary", "nope=1:2:3"], "unknown name"),
    (["--vary", "K_drag=-1e-4:1e-3:3"], "K_drag=-0.0001"),
    (["--vary", "K_drag=1e-4:1e-3:3", "--case", "nope"], "no case 'nope'"),
    (["--vary", "K_drag=1e-4:1e-3:3", "--jobs", "0"], "--jobs"),
    (["--vary", "K_drag=1e-4:1e-3:3", "--set", "parameters.K_drag=1e-4"], "also given by --set"),
    (["--vary", "K_drag=1e-4:1e-3:3", "--vary", "parameters.K_drag=1e-4,2e-4"], "as --vary K_drag"),
    (["--vary", "tune.criterion.w_alpha=1:2:2"], "without --tune"),
    (["--vary", "horizon=1:700:2"], "longer than the 600 s"),
    (["--vary", "K_drag=1e-4,2e-4", "--omega-max", "3 m"], "--omega-max"),
    (["--tune", "--vary", "K_drag=4e-4", "--vary", "k_p=40", "--vary", "k_d=20",
      "--vary", "k_i=100"], "nothing is left to tune"),
])  # fmt: skip
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, capsys, args, says):
    assert _sweep(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert says in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_a_value_the_loader_rejects_is_named(tmp_path, capsys):
    assert _sweep(tmp_path, "--vary", "K_drag=-1e-4:1e-3:3") == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --vary K_drag=-0.0001: ") and "K_drag: must be >= 0" in err


def test_scheduler_without_distributed_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--scheduler", "tcp://127.0.0.1:1") == 2
    err = capsys.readouterr().err
    assert "pip install 'hopper-opt[dask]'" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_an_other_sweep_in_out_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    text = "k_p,ok\n40,true\n"
    (out / "sweep.csv").write_text(text)
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4") == 2
    assert "another --out or delete the file" in capsys.readouterr().err
    assert (out / "sweep.csv").read_text() == text and sorted(p.name for p in out.iterdir()) == [
        "sweep.csv"
    ]


def _one_second_plan(tmp_path):
    """The plan of a 1 s K_drag sweep into tmp_path/out (made, empty), and that folder."""
    from hopper_opt.sweep import plan_sweep

    class Args:
        problem, vary, case, set, tune, jobs, scheduler, omega_max = (
            str(LOCOMOTION), ["K_drag=1e-4,2e-4"], None, ["simulation.horizon=1"], False,
            None, None, None)  # fmt: skip
        out = tmp_path / "out"

    plan = plan_sweep(Args)
    Args.out.mkdir()
    return plan, Args.out


def test_a_sweep_of_other_values_is_refused(tmp_path, capsys):
    # the same columns, but begun with a 1 s horizon: its rows are not this sweep's
    plan, out = _one_second_plan(tmp_path)
    (out / "sweep.csv").write_text(",".join(plan.columns) + "\n")
    (out / "sweep.json").write_text(json.dumps({"identity": plan.identity}))
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--set", "simulation.horizon=2") == 2
    err = capsys.readouterr().err
    assert "simulation.horizon: 1.0 there, 2.0 now" in err and "another --out" in err
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--set", "simulation.horizon=1",
                  "--case", "rw_pid") == 2  # fmt: skip
    assert "case 'drag_pid', not 'rw_pid'" in capsys.readouterr().err


def test_a_sweep_of_the_other_mode_is_refused_by_its_mode(tmp_path, capsys):
    # a tune sweep has other columns too; the refusal names what differs first: the mode
    plan, out = _one_second_plan(tmp_path)
    (out / "sweep.csv").write_text(",".join(plan.columns) + "\n")
    (out / "sweep.json").write_text(json.dumps({"identity": dict(plan.identity, mode="tune")}))
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--set", "simulation.horizon=1") == 2
    err = capsys.readouterr().err
    assert "mode 'tune', not 'simulate'" in err and "another --out" in err


def test_rows_are_matched_on_their_values_as_numbers():
    from hopper_opt.sweep import point_key

    whole = parse_vary("k_p=20:60:3", "monopod")  # 20, 40, 60: written whole
    finer = parse_vary("k_p=20:60:7", "monopod")  # 20.0, 26.66..., 33.33..., 40.0, ...
    assert whole.texts == ("20", "40", "60") and finer.texts[0] == "20.0"
    assert {point_key((t,)) for t in whole.texts} < {point_key((t,)) for t in finer.texts}
    cm = parse_vary("rho_0=19 cm:21 cm:3", "monopod")
    assert point_key(cm.texts[:1]) == point_key(("0.19",)) == (0.19,)
    assert point_key(("x", "1e-4")) == ("x", 1e-4)


def test_rows_without_their_sweep_json_are_refused(tmp_path, capsys):
    """sweep.json is written before the first row; without it the rows' values (the
    --set, the case) cannot be checked, and reusing them could mix two sweeps."""
    plan, out = _one_second_plan(tmp_path)
    row = ["0.0001"] + [""] * (len(plan.columns) - 1)
    (out / "sweep.csv").write_text(",".join(plan.columns) + "\n" + ",".join(row) + "\n")
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--set", "simulation.horizon=2") == 2
    err = capsys.readouterr().err
    assert "holds 1 row but" in err and "sweep.json is gone" in err and "another --out" in err


def test_no_speed_limit_unless_given():
    from hopper_opt.sweep import plan_sweep

    def plan(tmp_path, omega_max):
        class Args:
            problem, vary, case, set, tune, jobs, scheduler = (
                str(LOCOMOTION), ["K_drag=1e-4,2e-4"], None, None, False, None, None)  # fmt: skip
            out = tmp_path

        Args.omega_max = omega_max
        return plan_sweep(Args)

    p = plan(Path("unused"), None)  # the thesis gives none; tune.criterion's is not used
    assert p.omega_max is None and p.omega_max_origin == "none"
    assert plan(Path("unused"), "none").omega_max is None
    assert plan(Path("unused"), "3000 rpm").omega_max == pytest.approx(100 * math.pi, rel=1e-15)
    assert not Path("unused").exists()  # planning writes nothing


def test_the_case_is_given_or_tune_case_or_the_only_one(tmp_path, capsys):
    # pendulum.yaml has several cases and no tune section: the command must be told
    code = main(["sweep", str(ROOT / "problems/pendulum.yaml"), "--vary", "k_p=1,2",
                 "--out", str(tmp_path / "out"), "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "give --case, one of pd, pd_disturbed, pd_wheel_speed" in err
    assert not (tmp_path / "out").exists()
    from hopper_opt.sweep import _choose_case

    assert _choose_case(load_problem(LOCOMOTION), None) == "drag_pid"  # tune.case
    assert _choose_case(load_problem(LOCOMOTION), "rw_pd") == "rw_pd"
    assert _choose_case(load_problem(ROOT / "tests/data/good_minimal.yaml"), None) == "default"


def test_the_raw_text_names_the_case_the_loaded_file_does(tmp_path):
    # _case_of_text (before validation, to place a shared error) and _choose_case (after it)
    # are one rule: on every problem file they agree, or the text says nothing
    from hopper_opt.sweep import _case_of_text, _choose_case

    files = sorted((ROOT / "problems").glob("*.yaml")) + [ROOT / "tests/data/good_minimal.yaml"]
    for path in files:
        text = path.read_text(encoding="utf-8")
        pf = load_problem(path)
        try:
            chosen = _choose_case(pf, None)
        except Exception:
            chosen = None
        # a file without a cases section has one case, "default", that its text does not name
        expected = chosen if "cases" in yaml.safe_load(text) else None
        assert _case_of_text(text, str(path)) == expected, path.name
    assert _case_of_text("cases: [", "broken.yaml") is None  # not YAML: the loader says so
    assert _case_of_text("cases: {a: {}, b: {}}\ntune: {case: c}", "x.yaml") is None
    assert _case_of_text("cases: {a: {}, b: {}}\ntune: {case: b}", "x.yaml") == "b"


def test_an_error_every_case_shares_is_named_in_the_swept_case(tmp_path, capsys):
    # without --case the sweep works on tune.case (drag_pid), not on the file's first case
    assert _sweep(tmp_path, "--vary", "K_drag=1e-4,2e-4", "--set", "parameters.m_b=-1") == 2
    err = capsys.readouterr().err
    assert "--set parameters.m_b" in err and "(in case drag_pid)" in err, err
    assert not (tmp_path / "out").exists()


def test_trade_off_labels_sit_on_no_marker_and_no_other_label():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hopper_opt.sweep import MARKER_PT, RING_PT, _label_where_free

    # a curve whose end is dense (the K_drag sweep's): points 5-9 within 3 % of the ranges
    px = [570, 440, 370, 330, 300, 280, 262, 248, 236, 225]
    py = [348, 255, 212, 184, 165, 151, 140, 131, 124, 117]
    fig, ax = plt.subplots(figsize=(5, 3.3))
    ax.scatter(px, py, s=30)
    ax.margins(0.1)
    fig.tight_layout()
    xy = np.column_stack([px, py]).astype(float)
    radii = np.array([MARKER_PT] * 9 + [RING_PT])  # the last point is the front, ringed
    order = [9, *range(9)]
    kept = _label_where_free(ax, xy, [f"{i}e-4" for i in range(10)], order, radii, always=1)
    assert kept[0] == 9 and {0, 1, 2, 3}.issubset(kept)  # the front point, the spread ones
    # the geometry, measured on the drawn figure independently of the placement's own test
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(renderer) for t in ax.texts]
    assert len(boxes) == len(kept)
    centres = ax.transData.transform(xy)
    frame = ax.get_window_extent(renderer)
    for n, bb in enumerate(boxes):
        assert frame.x0 <= bb.x0 and bb.x1 <= frame.x1 and frame.y0 <= bb.y0 and bb.y1 <= frame.y1
        assert not any(bb.overlaps(other) for other in boxes[n + 1 :])
        for (cx, cy), r in zip(centres, radii * fig.dpi / 72):
            nearest = (min(max(cx, bb.x0), bb.x1), min(max(cy, bb.y0), bb.y1))
            assert math.hypot(cx - nearest[0], cy - nearest[1]) > r  # off every marker
    plt.close(fig)
    # a crowded front point is labelled all the same, where no other label is
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.scatter([1.0, 1.001], [2.0, 2.001], s=30)
    ax.set_xlim(0.0, 2.0)
    ax.set_ylim(1.0, 3.0)  # the two markers on one spot: no free place beside either
    fig.tight_layout()
    two = np.array([[1.0, 2.0], [1.001, 2.001]])
    assert _label_where_free(ax, two, ["a", "b"], [0, 1], np.array([RING_PT, MARKER_PT]), 1) == [0]
    plt.close(fig)
