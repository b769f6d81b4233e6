"""Bad requests to stability, fit-drag and animate: a clear error (exit 2, one line),
not a numpy exception or an overflowed result, and nothing written."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hopper_opt import stability as S
from hopper_opt.animate import MAX_FRAMES, frame_count, frame_times
from hopper_opt.cli import main
from hopper_opt.errors import ProblemFileError, SimulationError
from hopper_opt.fit_drag import fit_k_drag, read_bench
from hopper_opt.problem import load_problem

ROOT = Path(__file__).resolve().parents[2]
LOCOMOTION = ROOT / "problems" / "locomotion.yaml"
BENCH = ROOT / "data" / "drag_wheel_bench.csv"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


# ----------------------------------------------------------------------------- stability


def test_stability_of_a_case_without_wheel_control_is_refused_at_once(tmp_path, capsys):
    out = tmp_path / "st"
    assert (
        main(["stability", str(LOCOMOTION), "--case", "no_wheel_control", "--out", str(out)]) == 2
    )
    line = _one_error_line(capsys)
    assert "cases.no_wheel_control" in line and "needs a wheel controller" in line, line
    assert "law none" in line and "no isolated periodic orbit" in line
    assert not out.exists()


def test_stability_with_every_wheel_gain_zero_is_refused():
    pf = load_problem(LOCOMOTION, ["controllers.wheel.k_p=0", "controllers.wheel.k_d=0"])
    with pytest.raises(ProblemFileError, match=r"every gain of the pd law zero \(k_p, k_d\)"):
        S.check_gait_problem(pf.case("rw_pd"))
    S.check_gait_problem(pf.case("rw_pd"), {"wheel.k_p": 40.0})  # the tuner's gains count
    S.check_gait_problem(pf.case("rw_pid"))  # k_i alone still regulates


class _SingularMap:
    """A return map whose coordinate b has multiplier 1 but feeds a: dP/ds - I is singular
    on the free coordinates."""

    states = ("a", "b")

    def stride(self, s, keep_rows=False):
        s = np.asarray(s, float)
        return SimpleNamespace(s=s, s_next=s + np.array([0.0, 0.1]))

    def scale(self, st):
        return np.ones(2)

    def jacobian(self, st):
        return np.array([[1.0, 0.5], [0.0, 1.0]])  # a is cyclic; b is free with multiplier 1


def test_a_singular_newton_step_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(S, "ReturnMap", lambda problem, overrides=None: _SingularMap())
    monkeypatch.setattr(S, "initial_apex", lambda rmap: (np.zeros(2), 3, 1.0))
    with pytest.raises(SimulationError, match="Newton matrix dP/ds - I is singular at iteration 0"):
        S.analyse(None)


def test_a_singular_event_time_jacobian_is_a_clear_error():
    rmap = object.__new__(S.ReturnMap)
    n = 2
    outs = [np.zeros(n), np.zeros(1), np.eye(n), np.zeros((n, 1)), np.zeros((n, 1)),
            np.ones((1, n)), np.zeros((1, 1)), np.zeros((1, 1))]  # dG/dT = 0  # fmt: skip
    rmap._chain = lambda key, Dx, Dp: lambda x0, p, T: outs
    rmap.system = SimpleNamespace(guards=[SimpleNamespace(name="touchdown")], param_names=["p"])
    rmap.names = ["x0", "x1"]
    st = SimpleNamespace(segments=[("flight", 0, 0.1)], x0=np.zeros(n), pvec=np.zeros(1))
    with pytest.raises(SimulationError, match="singular dG/dT.*events touchdown"):
        rmap.flow_jacobian(st)
    # directions of the wrong shape are refused before any integration
    shape_msg = (
        r"Dx must be a finite matrix with one row per state \(2 states\), got shape \(3, 1\)"
    )
    with pytest.raises(SimulationError, match=shape_msg):
        rmap.flow_jacobian(st, Dx=np.ones((3, 1)))
    with pytest.raises(SimulationError, match=r"Dp must be a finite matrix .* got shape \(1,\)"):
        rmap.flow_jacobian(st, Dp=np.ones(1))


# ----------------------------------------------------------------------------- fit-drag

HEADER = "omega,current_without,current_with\n"
DRAG = "10,0.1,0.5\n20,0.1,1.5\n30,0.1,3.0\n"


@pytest.mark.parametrize("rows, option, says", [
    ("10,1,1\n20,2,2\n30,3,3\n", ["--torque-constant", "0.0369"], "the drag torque is zero in every row"),
    (DRAG, ["--torque-constant", "1e-320"], "--torque-constant: torque constant"),
    (DRAG, ["--torque-constant", "5000"], "outside 1e-06 to 1000 N m/A"),
    ("# torque_constant: 1e-9 N m/A\n" + HEADER + DRAG, [], "line 1: torque constant 1e-09 N m/A is outside"),
    ("1e100,0.1,0.5\n2e100,0.1,1.5\n3e100,0.1,3.0\n", ["--torque-constant", "0.0369"],
     "line 2, column omega: the speed 1e100 is faster than any motor"),
    ("10,0.5,0.1\n20,1.5,0.1\n30,3.0,0.1\n", ["--torque-constant", "0.0369"],
     "is not positive: the data do not show drag"),
    ("10,0.1,1e306\n20,0.1,1.5e306\n30,0.1,3e306\n", ["--torque-constant", "100"], "overflows"),
])  # fmt: skip
def test_fit_drag_refuses_data_it_cannot_fit(tmp_path, capsys, rows, option, says):
    path = tmp_path / "bench.csv"
    path.write_text(rows if rows.startswith("#") else HEADER + rows)
    out = tmp_path / "out"
    assert main(["fit-drag", str(path), "--out", str(out), *option]) == 2
    line = _one_error_line(capsys)
    assert says in line, line
    assert not out.exists()


def test_the_scaled_fit_is_the_least_squares_slope():
    data = read_bench(BENCH)
    w, tau = data.omega, 0.0369 * (data.current_with - data.current_without)
    fit = fit_k_drag(w, tau)
    x = w**2
    assert fit["K_drag"] == pytest.approx(np.sum(x * tau) / np.sum(x * x), rel=1e-13)
    res = tau - fit["K_drag"] * x
    assert fit["residuals"]["rms"] == pytest.approx(np.sqrt(np.mean(res**2)), rel=1e-12)
    assert fit["residuals"]["rms_relative"] == pytest.approx(
        np.sqrt(np.mean(res**2)) / np.sqrt(np.mean(tau**2)), rel=1e-12)  # fmt: skip
    # the same data in other units: only the scale of K_drag changes
    tiny = fit_k_drag(w * 1e3, tau * 1e-250)
    assert tiny["K_drag"] == pytest.approx(fit["K_drag"] * 1e-256, rel=1e-12)
    assert tiny["std_err"] == pytest.approx(fit["std_err"] * 1e-256, rel=1e-10)


def test_fit_drag_result_is_written_as_before(tmp_path):
    out = tmp_path / "fit"
    assert main(["fit-drag", str(BENCH), "--out", str(out), "--quiet"]) == 0
    fit = json.loads((out / "fit.json").read_text())
    assert fit["K_drag"] > 0 and fit["residuals"]["rms_relative"] > 0


# ----------------------------------------------------------------------------- animate


def _pendulum_case(tmp_path: Path) -> Path:
    folder = tmp_path / "pendulum" / "pd"
    folder.mkdir(parents=True)
    (folder / "trajectory.csv").write_text("t,theta,beta\n0,3.0,0\n0.5,3.1,0.2\n1,3.14,0.4\n")
    return folder


@pytest.mark.parametrize("speed", ["1e-300", "1e-320", "1e-3"])
def test_animate_with_a_tiny_speed_hits_the_frame_cap(tmp_path, capsys, speed):
    folder = _pendulum_case(tmp_path)
    gif = tmp_path / "a.gif"
    assert main(["animate", str(folder), "--out", str(gif), "--speed", speed]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: --speed: ") and f"more than {MAX_FRAMES}" in line, line
    assert not gif.exists()


def test_frame_count_needs_no_frames():
    assert frame_count(0.0, 5.0, 25, 0.5) == len(frame_times(0.0, 5.0, 25, 0.5)) == 251
    assert frame_count(0.0, 5.0, 25, 1e-320) == float("inf")
    assert frame_count(0.0, 0.0, 25, 1e-300) == 1
    with pytest.raises(ValueError, match="frames, more than 3000"):
        frame_times(0.0, 5.0, 25, 1e-300)
