"""`hopper-opt sweep` end to end: the rows are the runs `simulate` makes, the same
serially, over two processes and on a Dask cluster; an interrupted sweep resumes
to the table of an uninterrupted one; the drag wheel bounds the wheel speed."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hopper_opt.cli import main
from hopper_opt.problem import load_problem
from hopper_opt.runner import simulate_problem
from hopper_opt.sweep import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[2]
LOCOMOTION = str(ROOT / "problems/locomotion.yaml")
# K_drag = 0 is the plain reaction wheel; 3 s (about 11 strides) lets the drag wheel settle
VALUES = "0,5e-5,1e-4,2e-4,3e-4,4e-4,5e-4,6e-4,7e-4,8e-4,9e-4,1e-3"
HORIZON = "simulation.horizon=3"
SWEEP = ["sweep", LOCOMOTION, "--vary", f"K_drag={VALUES}", "--set", HORIZON, "--quiet"]


def _table(path: Path) -> list[dict[str, str]]:
    """sweep.csv without its timing columns (the only ones that differ between runs)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The sweep computed serially, in this process."""
    out = tmp_path_factory.mktemp("serial")
    assert main(SWEEP + ["--jobs", "1", "--out", str(out)]) == 0
    return out


def test_rows_are_the_simulate_runs_and_the_drag_wheel_bounds_the_speed(reference):
    rows = _table(reference / "sweep.csv")
    assert [r["K_drag"] for r in rows] == VALUES.split(",")[:1] + [
        repr(float(v)) for v in VALUES.split(",")[1:]]  # fmt: skip
    # a row is what `simulate --set` computes for that point (the same loader path)
    prob = load_problem(LOCOMOTION, [HORIZON, "parameters.K_drag=0.0004"]).case("drag_pid")
    res = simulate_problem(prob)
    row = rows[5]
    for k in ("alpha_rms", "alpha_mean_abs_last_2s", "dbeta_peak", "drag_energy", "hip_work"):
        assert float(row[k]) == res.metrics[k]  # deterministic: same inputs, same code
    # mean drag power against K_drag*|alpha' + beta'|^3 averaged over the trajectory; 1 %
    # covers the trapezoid rule on the 1 ms grid
    run = res.run
    grid = ~run.is_event
    t, w = run.t[grid], (run.column("dalpha") + run.column("dbeta"))[grid]
    mean_power = np.trapezoid(4e-4 * np.abs(w) ** 3, t) / t[-1]
    assert float(row["drag_power_mean"]) == pytest.approx(mean_power, rel=0.01)
    # the plain wheel keeps speeding up; every drag wheel settles
    assert row["wheel_speed_settled"] == "true"
    assert rows[0]["wheel_speed_settled"] == "false" and rows[0]["wheel_speed_bounded"] == "false"
    assert float(rows[0]["dbeta_apex_last5_5"]) - float(rows[0]["dbeta_apex_last5_1"]) > 1000
    assert all(r["wheel_speed_settled"] == "true" for r in rows[1:])
    # more drag, lower peak speed (the drag torque grows with the speed squared)
    peaks = [float(r["dbeta_peak"]) for r in rows]
    assert all(np.diff(peaks) < 0)
    # no motor limit by default (the thesis gives none): bounded = settled; the peaks of
    # 5e-5 and 1e-4 are above the 300 rad/s of tune.criterion, 2e-4 and up below
    bounded = [r["wheel_speed_bounded"] == "true" for r in rows]
    assert bounded == [False] + [True] * 11
    assert all(r["wheel_speed_within_limit"] == "" for r in rows)
    assert float(rows[2]["dbeta_peak"]) > 300 > float(rows[3]["dbeta_peak"])
    summary = json.loads((reference / "sweep.json").read_text())
    assert summary["complete"] and summary["bounded"]["ranges"] == [[5e-5, 1e-3]]
    # the plain wheel costs no drag power, the largest K_drag least peak speed and power
    assert summary["pareto"]["indices"] == [0, 11] and summary["pareto"]["bounded_indices"] == [11]
    assert (reference / "sweep.png").stat().st_size > 10_000


def test_two_processes_equal_the_serial_run(reference, tmp_path):
    assert main(SWEEP + ["--jobs", "2", "--out", str(tmp_path)]) == 0
    assert _table(tmp_path / "sweep.csv") == _table(reference / "sweep.csv")


def test_a_truncated_sweep_resumes_to_the_same_table(reference, tmp_path, capsys):
    (tmp_path / "sweep.csv").write_bytes((reference / "sweep.csv").read_bytes())
    (tmp_path / "sweep.json").write_bytes((reference / "sweep.json").read_bytes())
    lines = (tmp_path / "sweep.csv").read_text().splitlines(keepends=True)
    # a kill while the 4th row was written: three rows and half a line remain
    kept = "".join(lines[:4]) + lines[4][: len(lines[4]) // 2]
    (tmp_path / "sweep.csv").write_text(kept)
    assert main(SWEEP[:-1] + ["--jobs", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "(3 already in" in out and "9 to run" in out and "dropped the truncated" in out
    text = (tmp_path / "sweep.csv").read_text()
    assert text.startswith("".join(lines[:4]))  # the rows kept are not redone
    assert _table(tmp_path / "sweep.csv") == _table(reference / "sweep.csv")


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(reference, tmp_path):
    cmd = [sys.executable, "-m", "hopper_opt.cli"] + SWEEP + ["--jobs", "2", "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    csv_path = tmp_path / "sweep.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.exists() and csv_path.read_text().count("\n") >= 2:  # header + a row
            break
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err
    done = _table(csv_path)
    assert 1 <= len(done) < 12
    ref = {r["K_drag"]: r for r in _table(reference / "sweep.csv")}
    assert all(r == ref[r["K_drag"]] for r in done)  # the rows kept are complete and right
    assert not json.loads((tmp_path / "sweep.json").read_text())["complete"]
    assert main(SWEEP + ["--jobs", "2", "--out", str(tmp_path)]) == 0
    assert _table(csv_path) == _table(reference / "sweep.csv")


def test_a_dask_cluster_gives_the_local_results(reference, tmp_path):
    try:
        from distributed import LocalCluster
    except ImportError:
        pytest.skip("dask.distributed is not installed (pip install 'hopper-opt[dask]')")
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:  # fmt: skip
        code = main(SWEEP + ["--scheduler", cluster.scheduler_address, "--out", str(tmp_path)])
    assert code == 0
    assert _table(tmp_path / "sweep.csv") == _table(reference / "sweep.csv")


def test_tune_sweep_holds_the_swept_tune_variable(short_locomotion, tmp_path, capsys):
    path = short_locomotion()
    # a coarse discretisation: this checks the plumbing, the tuner has its own tests
    args = ["sweep", str(path), "--vary", "K_drag=2e-4", "--tune", "--jobs", "1", "--out",
            str(tmp_path), "--set", "tune.discretisation.flight=6",
            "--set", "tune.discretisation.stance=8"]  # fmt: skip
    assert main(args) == 0
    assert "K_drag swept, so held at each point's value" in capsys.readouterr().out
    (row,) = _table(tmp_path / "sweep.csv")
    assert row["tune_status"] == "Solve_Succeeded" and row["tune_ok"] == "true"
    assert row["tuned_K_drag"] == "0.0002"  # held, not tuned
    assert float(row["criterion_tuned"]) < float(row["criterion_empirical"])
    # the metrics are those of the case simulated with the tuned gains
    sets = [f"controllers.wheel.{k}={row[f'tuned_{k}']}" for k in ("k_p", "k_d", "k_i")]
    prob = load_problem(path, sets + ["parameters.K_drag=2e-4"]).case("drag_pid")
    res = simulate_problem(prob)
    assert float(row["dbeta_peak"]) == res.metrics["dbeta_peak"]
    assert float(row["alpha_rms"]) == res.metrics["alpha_rms"]
    assert os.path.getsize(tmp_path / "sweep.png") > 10_000


def test_a_tuning_that_fails_says_so_in_its_row(short_locomotion, tmp_path, capsys):
    """IPOPT stopped after 2 iterations: the tuned values still simulate to the
    horizon, and the row says the tuning, not the simulation, is why it is not ok."""
    path = short_locomotion(ipopt={"max_iter": 2})
    args = ["sweep", str(path), "--vary", "K_drag=2e-4", "--tune", "--jobs", "1", "--out",
            str(tmp_path), "--set", "tune.discretisation.flight=6",
            "--set", "tune.discretisation.stance=8"]  # fmt: skip
    main(args)
    (row,) = _table(tmp_path / "sweep.csv")
    assert row["ok"] == "false" and row["tune_ok"] == "false"
    assert (
        row["stop_reason"].startswith("tuning failed: ")
        and "Maximum_Iterations" in row["stop_reason"]
    )


def test_a_pendulum_sweep_has_a_pareto_front_over_its_own_objectives(tmp_path):
    """The pendulum has no drag power: the front is over alpha_rms and dbeta_peak,
    checked here against the dominance relation written out on the rows."""
    args = ["sweep", str(ROOT / "problems" / "pendulum.yaml"), "--case", "pd", "--vary",
            "k_d=3:5:3", "--out", str(tmp_path), "--quiet"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((tmp_path / "sweep.json").read_text())
    rows = _table(tmp_path / "sweep.csv")
    assert summary["pareto"]["objectives"] == ["alpha_rms", "dbeta_peak"]
    pts = [(float(r["alpha_rms"]), float(r["dbeta_peak"])) for r in rows]

    def beaten(i):
        return any(all(b <= a for a, b in zip(pts[i], q)) and q != pts[i] for q in pts)

    assert summary["pareto"]["indices"] == [i for i in range(len(pts)) if not beaten(i)] != []


def test_a_finer_grid_reuses_the_points_it_shares_whatever_their_writing(tmp_path, capsys):
    """20:60:3 writes its points as whole numbers, 20:60:7 as floats (20.0, 26.666...): the
    second run computes only the 4 new points and the file has each point once, written as
    the second grid writes it."""
    pend = str(ROOT / "problems" / "pendulum.yaml")
    base = ["sweep", pend, "--case", "pd", "--set", "simulation.horizon=1", "--out",
            str(tmp_path), "--jobs", "1"]  # fmt: skip
    assert main(base + ["--vary", "k_p=20:60:3", "--quiet"]) == 0
    first = {float(r["k_p"]): r for r in _table(tmp_path / "sweep.csv")}
    capsys.readouterr()
    assert main(base + ["--vary", "k_p=20:60:7"]) == 0
    assert "7 points (3 already in" in capsys.readouterr().out
    rows = _table(tmp_path / "sweep.csv")
    assert [r["k_p"] for r in rows] == ["20.0", "26.6666666667", "33.3333333333", "40.0",
                                        "46.6666666667", "53.3333333333", "60.0"]  # fmt: skip
    for v, r in first.items():  # the reused rows as computed by the first run
        again = next(q for q in rows if float(q["k_p"]) == v)
        assert {k: x for k, x in again.items() if k != "k_p"} == {
            k: x for k, x in r.items() if k != "k_p"
        }
    meta = json.loads((tmp_path / "sweep.json").read_text())
    assert meta["points_run"] == 4 and meta["rows_outside_grid"] == 0 and meta["done"] == 7


def test_a_point_with_no_first_stride_is_a_stopped_row(tmp_path):
    # rho_0 = 19 m leaves the start apex below every touchdown height: that point's run stops
    # at its start (a row with ok false and the planner's reason), the sweep goes on
    out = tmp_path / "sw"
    assert main(["sweep", LOCOMOTION, "--case", "drag_pid", "--set", "simulation.horizon=0.6",
                 "--vary", "rho_0=0.19,19", "--jobs", "1", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    with open(out / "sweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["ok"] for r in rows] == ["true", "false"]
    assert rows[1]["stop_reason"].startswith("gait planner: no first stride from the initial state")
    assert json.loads((out / "sweep.json").read_text())["complete"] is True
