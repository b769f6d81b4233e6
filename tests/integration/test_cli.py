"""The command line end to end: files, columns, exit codes, nothing left half-written."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hopper_opt.cli import main
from hopper_opt.results import MONOPOD_COLUMNS, PENDULUM_COLUMNS

ROOT = Path(__file__).resolve().parents[2]


def _header(path: Path) -> list[str]:
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_simulate_standing_writes_every_file(tmp_path):
    code = main(["simulate", str(ROOT / "problems/standing.yaml"), "--out", str(tmp_path),
                 "--case", "reaction_wheel", "--set", "simulation.horizon=0.5", "--quiet"])  # fmt: skip
    assert code == 0
    case = tmp_path / "reaction_wheel"
    assert _header(case / "trajectory.csv") == list(MONOPOD_COLUMNS)
    assert _header(case / "events.csv") == ["t", "event", "stride"]
    m = json.loads((case / "metrics.json").read_text())
    for key in ("alpha_final", "alpha_peak", "alpha_rms", "dbeta_final", "dbeta_peak",
                "dbeta_drift", "strides", "stop_reason", "wall_time_s"):  # fmt: skip
        assert key in m
    assert m["stop_reason"] == "horizon"
    rows = _rows(case / "trajectory.csv")
    # uniform 1 ms grid (501 rows over 0.5 s) plus one row per event
    events = _rows(case / "events.csv")
    assert len(rows) == 501 + len(events)
    assert {r["phase"] for r in rows} == {"flight", "stance"}
    assert (tmp_path / "fig4_10_body_angle_wheel_speed.png").stat().st_size > 1000
    assert not list(tmp_path.rglob("*.tmp"))


def test_a_case_alone_does_not_redraw_a_figure_of_several_cases(tmp_path, capsys):
    # Fig. 5.7 compares drag_pid with rw_pid: drawn from drag_pid alone it would replace the
    # comparison; Fig. 5.8 shows drag_pid only and is drawn
    (tmp_path / "fig5_7_body_angle_wheel_speed_drag.png").write_bytes(b"earlier overlay")
    code = main(["simulate", str(ROOT / "problems/locomotion.yaml"), "--out", str(tmp_path),
                 "--case", "drag_pid", "--set", "simulation.horizon=0.3", "--quiet"])  # fmt: skip
    assert code == 0
    assert (tmp_path / "fig5_7_body_angle_wheel_speed_drag.png").read_bytes() == b"earlier overlay"
    assert (tmp_path / "fig5_8_torque_speed_drag.png").stat().st_size > 1000
    assert not (tmp_path / "apex_per_stride.png").exists()
    code = main(["simulate", str(ROOT / "problems/locomotion.yaml"), "--out", str(tmp_path),
                 "--case", "drag_pid", "--set", "simulation.horizon=0.3"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 0
    assert "fig5_7_body_angle_wheel_speed_drag.png not drawn: it also shows case rw_pid" in err
    assert "(the one there is left as it was)" in err
    assert "apex_per_stride.png not drawn: it also shows cases rw_pd, rw_pid" in err


def test_progress_in_a_file_ends_before_the_summary(tmp_path, capsys):
    # stdout is not a terminal here: --progress frames, then the summary on a line of its own
    code = main(["simulate", str(ROOT / "problems/standing.yaml"), "--out", str(tmp_path),
                 "--case", "reaction_wheel", "--set", "simulation.horizon=0.3", "--progress"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "reaction_wheel: t = " in out
    assert any(ln.startswith("standing/reaction_wheel: ok") for ln in out.split("\n")), out


def test_tune_progress_off_a_terminal_is_a_line_per_iteration(capsys):
    import argparse

    from hopper_opt.tune import _progress

    assert _progress(argparse.Namespace(quiet=False, json=False, progress=False)) is None
    assert _progress(argparse.Namespace(quiet=True, json=False, progress=True)) is None
    show = _progress(argparse.Namespace(quiet=False, json=False, progress=True))
    show(0, 4.9, 1e-6, {"k_p": 40.0})
    show(1, 3.2, 2e-3, {"k_p": 41.5})
    assert capsys.readouterr().out.splitlines() == [
        "  iter   0  objective 4.9  infeasibility 1.00e-06  k_p=40",
        "  iter   1  objective 3.2  infeasibility 2.00e-03  k_p=41.5",
    ]


def test_simulate_pendulum_columns(tmp_path):
    code = main(["simulate", str(ROOT / "problems/pendulum.yaml"), "--out", str(tmp_path),
                 "--case", "pd", "--set", "simulation.horizon=0.2", "--quiet"])  # fmt: skip
    assert code == 0
    assert _header(tmp_path / "pd" / "trajectory.csv") == list(PENDULUM_COLUMNS)


def test_bad_problem_exit_2_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["simulate", str(ROOT / "tests/data/bad/negative_mass.yaml"), "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert "parameters.m_b" in err and "Traceback" not in err
    assert not out.exists()


def test_fall_exit_3_with_reason(tmp_path):
    # a spring far too soft for the body: the leg collapses and the body hits the toe
    code = main(["simulate", str(ROOT / "problems/standing.yaml"), "--out", str(tmp_path),
                 "--case", "reaction_wheel", "--set", "parameters.k=50", "--quiet"])  # fmt: skip
    assert code == 3
    m = json.loads((tmp_path / "reaction_wheel" / "metrics.json").read_text())
    assert m["ok"] is False and m["stop_reason"].startswith("fall")


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "hopper_opt.cli", "--help"],
                       capture_output=True, text=True, check=False)  # fmt: skip
    assert r.returncode == 0 and "simulate" in r.stdout


@pytest.mark.parametrize("args", [["simulate"], ["frobnicate"]])
def test_bad_arguments_exit_2(args):
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 2


def test_simulate_json_lines(tmp_path, capsys):
    code = main(["simulate", str(ROOT / "problems/pendulum.yaml"), "--out", str(tmp_path),
                 "--set", "simulation.horizon=0.1", "--json"])  # fmt: skip
    assert code == 0
    lines = capsys.readouterr().out.strip().splitlines()
    rows = [json.loads(line) for line in lines]  # one JSON object per case, nothing else
    assert [r["case"] for r in rows] == [
        "pd",
        "pd_disturbed",
        "pd_wheel_speed",
        "pd_wheel_speed_disturbed",
    ]
    assert all(r["ok"] and r["stop_reason"] == "horizon" for r in rows)


@pytest.mark.parametrize("speed, clipped", [("1.5", False), ("50", True)])
def test_clipped_stride_commands_are_said(tmp_path, capsys, speed, clipped):
    # a target the planner cannot reach still runs (exit 0), and the command says so
    code = main(["simulate", str(ROOT / "problems/locomotion.yaml"), "--case", "drag_pid",
                 "--set", "simulation.horizon=2", "--set", f"controllers.gait.apex_speed={speed}",
                 "--out", str(tmp_path)])  # fmt: skip
    assert code == 0
    metrics = json.loads((tmp_path / "drag_pid" / "metrics.json").read_text())
    assert (metrics["clipped_commands"] > 0) is clipped
    said = [ln for ln in capsys.readouterr().err.splitlines() if "stride commands" in ln]
    assert said == ([f"note: locomotion/drag_pid: {metrics['clipped_commands']} stride commands "
                     "were clipped: the gait planner could not reach its targets (apex height "
                     "0.23 m, apex speed 50 m/s) from the apexes of the run (strides.csv)"]
                    if clipped else [])  # fmt: skip
