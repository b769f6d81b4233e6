"""The user tools end to end: animate, fit-drag, show."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hopper_opt.cli import main

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "data" / "drag_wheel_bench.csv"


def _bench_script():
    spec = importlib.util.spec_from_file_location(
        "make_drag_wheel_bench", ROOT / "scripts/make_drag_wheel_bench.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frames(path: Path) -> int:
    with Image.open(path) as im:
        assert im.format == "GIF"
        return im.n_frames


# ----------------------------------------------------------------------------- animate


@pytest.fixture(scope="module")
def standing_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("standing")
    assert main(["simulate", str(ROOT / "problems/standing.yaml"), "--case", "reaction_wheel", "--out", str(out),
                 "--set", "simulation.horizon=0.4", "--set", "outputs.figures=false", "--quiet"]) == 0  # fmt: skip
    return out / "reaction_wheel"


def test_animate_standing_frame_count(standing_case, tmp_path):
    gif = tmp_path / "a" / "standing.gif"
    assert (
        main(
            [
                "animate",
                str(standing_case),
                "--out",
                str(gif),
                "--fps",
                "20",
                "--speed",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    # 0.4 s every 1/20 s of simulated time: floor(0.4*20/1) + 1 frames
    assert _frames(gif) == 9
    assert not [p for p in gif.parent.iterdir() if p.name != "standing.gif"]  # no temporary left


def test_animate_default_name_and_speed(standing_case):
    assert main(["animate", str(standing_case), "--fps", "10", "--speed", "0.25", "--quiet"]) == 0
    gif = standing_case / "animation.gif"
    assert _frames(gif) == math.floor(0.4 * 10 / 0.25) + 1
    with Image.open(gif) as im:
        assert im.size == (480, 300)
        assert im.info["duration"] == 100  # ms per frame at 10 frames/s


def test_animate_pendulum(tmp_path):
    assert main(["simulate", str(ROOT / "problems/pendulum.yaml"), "--case", "pd", "--out", str(tmp_path),
                 "--set", "simulation.horizon=0.3", "--set", "outputs.figures=false", "--quiet"]) == 0  # fmt: skip
    gif = tmp_path / "pend.gif"
    assert (
        main(
            [
                "animate",
                str(tmp_path / "pd"),
                "--out",
                str(gif),
                "--fps",
                "20",
                "--speed",
                "0.5",
                "--quiet",
            ]
        )
        == 0
    )
    assert _frames(gif) == 13  # floor(0.3*20/0.5) + 1


def test_animate_bad_input(tmp_path, capsys, standing_case):
    assert main(["animate", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["animate", str(tmp_path / "empty")]) == 2
    assert "trajectory.csv" in capsys.readouterr().err
    assert main(["animate", str(standing_case), "--fps", "0"]) == 2
    assert "--fps" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    rows = (standing_case / "trajectory.csv").read_text().splitlines()
    rows[5] = rows[5].replace(rows[5].split(",")[3], "oops", 1)
    (bad / "trajectory.csv").write_text("\n".join(rows) + "\n")
    assert main(["animate", str(bad), "--out", str(tmp_path / "bad.gif")]) == 2
    err = capsys.readouterr().err
    assert "line 6, column z_b" in err and "Traceback" not in err
    assert not (tmp_path / "bad.gif").exists()
    (bad / "trajectory.csv").write_text("t,phase,y_b\n0,flight,0\n")
    assert main(["animate", str(bad)]) == 2
    assert "z_b: missing column" in capsys.readouterr().err


# ----------------------------------------------------------------------------- fit-drag


def test_fit_drag_shipped_data_recovers_k_drag(tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["fit-drag", str(BENCH), "--out", str(out)]) == 0
    assert "K_drag = " in capsys.readouterr().out
    fit = json.loads((out / "fit.json").read_text())
    lo, hi = fit["ci95"]
    assert lo < 1e-4 < hi  # the K_drag the data was made with
    assert fit["n"] == 24 and fit["dof"] == 23
    assert fit["torque_constant"] == 0.0369 and fit["torque_constant_source"] == "file"
    assert fit["r2"] > 0.99  # 0.05 A of noise on currents of up to ~4.4 A
    assert hi - lo == pytest.approx(2 * fit["t_crit"] * fit["std_err"])
    assert fit["t_crit"] == pytest.approx(2.0687, abs=1e-4)  # Student's t, 23 dof, 97.5 %
    for name in (
        "fig5_13_current.png",
        "fig5_14_torque.png",
        "fig5_15_drag_torque.png",
        "fig5_16_drag_fit.png",
    ):
        assert (out / name).stat().st_size > 5000
    assert sorted(fit["figures"]) == sorted(p.name for p in out.glob("*.png"))


def test_shipped_data_is_what_the_script_makes():
    mod = _bench_script()
    assert BENCH.read_text() == mod.csv_text(mod.bench_rows())
    head = BENCH.read_text()
    assert "NOT the thesis's measurement" in head and "scripts/make_drag_wheel_bench.py" in head


def test_fit_drag_noise_free_exact(tmp_path):
    mod = _bench_script()
    rows = mod.bench_rows(noise=0.0)
    path = tmp_path / "exact.csv"
    path.write_text(mod.csv_text(rows, noise=0.0, decimals=None))
    assert main(["fit-drag", str(path), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    fit = json.loads((tmp_path / "a" / "fit.json").read_text())
    assert abs(fit["K_drag"] / mod.K_DRAG - 1) < 1e-12
    assert fit["std_err"] < 1e-12 * mod.K_DRAG
    # the same in rpm, and K_drag scales with a torque constant given on the command line
    rpm = tmp_path / "rpm.csv"
    lines = ["rpm,current_without,current_with"] + [
        f"{w * 60 / (2 * math.pi)!r},{a!r},{b!r}" for w, a, b in rows
    ]
    rpm.write_text("\n".join(lines) + "\n")
    assert (
        main(
            [
                "fit-drag",
                str(rpm),
                "--torque-constant",
                str(2 * mod.K_T),
                "--out",
                str(tmp_path / "b"),
                "--quiet",
            ]
        )
        == 0
    )
    fit = json.loads((tmp_path / "b" / "fit.json").read_text())
    assert abs(fit["K_drag"] / (2 * mod.K_DRAG) - 1) < 1e-12
    assert fit["torque_constant_source"] == "--torque-constant"
    # with its unit, as the file's own line takes it
    kt = f"{2e3 * mod.K_T!r} mN m/A"
    assert (
        main(
            ["fit-drag", str(rpm), "--torque-constant", kt, "--out", str(tmp_path / "c"), "--quiet"]
        )
        == 0
    )
    fit_c = json.loads((tmp_path / "c" / "fit.json").read_text())
    assert fit_c["K_drag"] == pytest.approx(fit["K_drag"], rel=1e-12)


BAD = {
    "missing_column.csv": ("omega,current_without\n1,2\n2,3\n3,4\n", "column current_with"),
    "no_speed.csv": ("speed,current_without,current_with\n1,2,3\n2,3,4\n3,4,5\n", "column omega"),
    "not_a_number.csv": (
        "# torque_constant: 0.0369 N m/A\nomega,current_without,current_with\n50,0.1,6.8\n100,abc,27\n150,0.2,61\n",
        "line 4, column current_without",
    ),
    "negative_speed.csv": (
        "omega,current_without,current_with\n50,0.1,6.8\n-100,0.1,27\n150,0.2,61\n",
        "line 3, column omega",
    ),
    "two_rows.csv": ("omega,current_without,current_with\n50,0.1,6.8\n100,0.1,27\n", "at least 3"),
    "short_row.csv": (
        "omega,current_without,current_with\n50,0.1,6.8\n100,0.1\n150,0.2,61\n",
        "line 3",
    ),
    "no_torque_constant.csv": (
        "omega,current_without,current_with\n50,0.1,6.8\n100,0.1,27\n150,0.2,61\n",
        "torque_constant",
    ),
    "bad_torque_unit.csv": (
        "# torque_constant: 0.0369 V s\nomega,current_without,current_with\n50,0.1,6.8\n100,0.1,27\n150,0.2,61\n",
        "line 1",
    ),
    "nan.csv": (
        "omega,current_without,current_with\n50,0.1,6.8\n100,nan,27\n150,0.2,61\n",
        "line 3, column current_without",
    ),
    "empty.csv": ("# nothing\n", "header"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_fit_drag_bad_files(tmp_path, capsys, name):
    text, expected = BAD[name]
    path = tmp_path / name
    path.write_text(text)
    out = tmp_path / "out"
    kt = (
        []
        if name in ("no_torque_constant.csv", "bad_torque_unit.csv")
        else ["--torque-constant", "0.0369"]
    )
    assert main(["fit-drag", str(path), "--out", str(out), *kt]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and expected in err and "Traceback" not in err
    assert not out.exists()


def test_fit_drag_missing_file(tmp_path, capsys):
    assert main(["fit-drag", str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_fit_drag_bad_torque_constant_option(tmp_path, capsys):
    assert main(["fit-drag", str(BENCH), "--torque-constant", "-1", "--out", str(tmp_path)]) == 2
    assert "--torque-constant" in capsys.readouterr().err


# ----------------------------------------------------------------------------- show


def _show(capsys, *args) -> dict:
    assert main(["show", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_show_origins_standing(capsys):
    info = _show(capsys, str(ROOT / "problems/standing.yaml"))
    v = info["values"]
    assert info["case"] == "reaction_wheel" and info["model"] == "monopod"
    assert v["parameters.rho_0"]["origin"] == "reconstructed"
    assert (
        v["parameters.rho_0"]["value"] == pytest.approx(0.2236068)
        and v["parameters.rho_0"]["unit"] == "m"
    )
    # k and d share one garbled cell of Table 4.4: the file marks them reconstructed
    assert v["parameters.k"] == {
        **v["parameters.k"],
        "origin": "reconstructed",
        "unit": "N/m",
        "value": 15000.0,
    }
    assert v["parameters.m_b"] == {
        **v["parameters.m_b"],
        "origin": "thesis",
        "unit": "kg",
        "value": 3.0,
    }
    assert (
        v["simulation.reltol"]["origin"] == "default" and v["simulation.reltol"]["value"] == 1e-10
    )
    assert v["simulation.dt"]["origin"] == "thesis" and v["simulation.dt"]["value"] == 1e-3
    assert v["initial_state.int_alpha"]["origin"] == "default"
    assert v["initial_state.phase"]["value"] == "flight"
    assert (
        v["controllers.wheel.k_p"]["unit"] == "N m/rad"
        and v["controllers.wheel.k_p"]["origin"] == "thesis"
    )
    # the tune section is hopper-opt's set-up (the thesis leaves the tuning to future work),
    # whatever its comments say: not one of its values is the thesis's
    assert v["tune.criterion.omega_max"]["origin"] == "tuning"
    assert "reconstructed" in v["tune.criterion.omega_max"]["comment"]
    assert v["tune.criterion.tau_max"]["origin"] == "tuning"
    assert not [k for k, r in v.items() if k.startswith("tune.") and r["origin"] == "thesis"]
    assert (
        v["tune.variables.k_p.start"]["origin"] == "default"
        and v["tune.variables.k_p.start"]["value"] == 40.0
    )
    assert v["tune.resimulation.state_tol"]["origin"] == "default"
    # every value of the case is listed, with an origin of the five
    assert {r["origin"] for r in v.values()} <= {"thesis", "reconstructed", "tuning", "default",
                                                 "override"}  # fmt: skip
    assert len([k for k in v if k.startswith("parameters.")]) == 13


def test_show_overrides(capsys):
    info = _show(capsys, str(ROOT / "problems/standing.yaml"), "--case", "no_wheel_control",
                 "--set", "simulation.horizon=3", "--set", "parameters.k=14000")  # fmt: skip
    v = info["values"]
    assert (
        v["controllers.wheel.law"]["origin"] == "override"
        and v["controllers.wheel.law"]["via"] == "case no_wheel_control"
    )
    assert v["controllers.wheel.k_p"]["origin"] == "thesis"  # from the base, under the case's wheel
    assert v["simulation.horizon"] == {
        **v["simulation.horizon"],
        "origin": "override",
        "via": "--set",
        "value": 3.0,
    }
    assert v["parameters.k"]["origin"] == "override" and v["parameters.k"]["value"] == 14000.0
    # a --set of a whole mapping replaces it: what it leaves out is the schema default
    v = _show(
        capsys,
        str(ROOT / "problems/standing.yaml"),
        "--set",
        "controllers.wheel={law: pid, k_i: 5}",
    )["values"]
    assert [v[f"controllers.wheel.{k}"]["origin"] for k in ("law", "k_p", "k_i")] == [
        "override",
        "default",
        "override",
    ]
    assert v["controllers.wheel.k_p"]["value"] == 0.0


def test_show_pendulum_section_comment(capsys):
    v = _show(capsys, str(ROOT / "problems/pendulum.yaml"), "--case", "pd")["values"]
    # the 'Reconstructed' comment under the controllers.pendulum header covers its gains
    assert v["controllers.pendulum.k_p"]["origin"] == "reconstructed"
    assert v["controllers.pendulum.k_w"]["origin"] == "default"
    assert v["parameters.m_p"]["origin"] == "thesis"
    assert v["initial_state.theta"]["value"] == pytest.approx(190 * math.pi / 180)


def test_show_table(capsys):
    assert main(["show", str(ROOT / "problems/standing.yaml")]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("rho_0"))
    assert "reconstructed" in line and " m " in line
    assert "\nparameters\n" in out and "\nsimulation\n" in out and "\ntune.criterion\n" in out


def test_show_bad_input(capsys):
    assert main(["show", str(ROOT / "tests/data/bad/negative_mass.yaml")]) == 2
    assert "parameters.m_b" in capsys.readouterr().err
    assert main(["show", str(ROOT / "problems/standing.yaml"), "--case", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_shipped_bench_columns():
    with open(BENCH, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    assert rows[0] == ["omega", "current_without", "current_with"]
    w = np.array([float(r[0]) for r in rows[1:]])
    assert w.min() == 5 and w.max() == 40


def test_show_a_case_value_marked_reconstructed(capsys):
    # rw_pid's gains are set by the case under a "Reconstructed: ..." comment: they are not
    # the thesis's, and a plain "override" would hide that
    v = _show(capsys, str(ROOT / "problems/locomotion.yaml"), "--case", "rw_pid")["values"]
    k_i = v["controllers.wheel.k_i"]
    assert (k_i["origin"], k_i["via"], k_i["value"]) == ("reconstructed", "case rw_pid", 100.0)
    assert k_i["comment"].startswith("Reconstructed: the gains of the Ch. 4 PID run")
    # drag_pid's K_drag is the case's, from Sec. 5.4: an override, with its comment
    v = _show(capsys, str(ROOT / "problems/locomotion.yaml"), "--case", "drag_pid")["values"]
    assert v["parameters.K_drag"] | {} == {**v["parameters.K_drag"], "origin": "override",
                                           "via": "case drag_pid", "comment": "Sec. 5.4"}  # fmt: skip


@pytest.mark.parametrize(
    "sat, error", [("0", None), ("20", None), ("10", "tune.criterion.tau_max")]
)
def test_show_says_what_tune_would_refuse(capsys, tmp_path, sat, error):
    # a tuning-only check (the torque limit within the motor's saturation) is in tune_error
    # too, as tune refuses the section (show said null where tune exited 2)
    info = _show(capsys, str(ROOT / "problems/locomotion.yaml"), "--case", "drag_pid",
                 "--set", f"controllers.wheel.tau_sat={sat}")  # fmt: skip
    if error is None:
        assert info["tune_error"] is None
    else:
        assert error in info["tune_error"] and "give tau_max <= tau_sat" in info["tune_error"]
        assert main(["tune", str(ROOT / "problems/locomotion.yaml"), "--set",
                     f"controllers.wheel.tau_sat={sat}", "--out", str(tmp_path / "t")]) == 2  # fmt: skip
        assert "give tau_max <= tau_sat" in capsys.readouterr().err


def test_animate_draws_the_moving_parts_in_every_frame(standing_case, tmp_path):
    # the frames are blitted (what does not move drawn once): every frame still shows the
    # body box (black), the wheel (red) and the leg (blue) over an exactly white background,
    # and the label changes from frame to frame
    gif = tmp_path / "s.gif"
    assert main(["animate", str(standing_case), "--out", str(gif), "--fps", "10", "--speed", "1",
                 "--quiet"]) == 0  # fmt: skip
    seen = []
    with Image.open(gif) as im:
        for k in range(im.n_frames):
            im.seek(k)
            a = np.asarray(im.convert("RGB")).astype(int)
            seen.append(a)
            assert tuple(a[5, 5]) == (255, 255, 255)
            black = (a.max(axis=2) < 60).sum()
            red = ((a[..., 0] > 150) & (a[..., 1] < 90) & (a[..., 2] < 90)).sum()
            blue = ((a[..., 2] > 120) & (a[..., 0] < 90)).sum()
            assert black > 200 and red > 20 and blue > 20, (k, black, red, blue)
    assert all((seen[k] != seen[k + 1]).any() for k in range(len(seen) - 1))
