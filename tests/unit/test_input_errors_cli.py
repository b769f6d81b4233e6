"""Bad input at the command line: each refused up front with one ``error:`` line and
exit 2 (nothing computed, nothing written), and a failed tuning that leaves nothing
that could pass for its own result."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import hopper_opt.results as results_mod
from hopper_opt import tune as T
from hopper_opt.cli import build_parser, main
from hopper_opt.errors import ProblemFileError

ROOT = Path(__file__).resolve().parents[2]
STANDING = ROOT / "problems" / "standing.yaml"
LOCOMOTION = ROOT / "problems" / "locomotion.yaml"
SHORT = ["--set", "tune.horizon.time=0.1", "--set", "simulation.horizon=0.5"]

# a tuned.yaml as older versions wrote it (no problem, no sets key)
OLD_TUNED = """\
# Tuned by hopper-opt tune from problems/standing.yaml, case reaction_wheel.
# Criterion 0.711375 (OCP), 0.711375 re-simulated; empirical 9.2199.
# Load with: hopper-opt simulate PROBLEM.yaml --case CASE --gains tuned.yaml
case: reaction_wheel
controllers:
  wheel:
    law: pd
    k_p: 123.0
    k_d: 30.0
    k_i: 0.0
"""
LOCOMOTION_TUNED = """\
# Tuned by hopper-opt tune from problems/locomotion.yaml, case drag_pid.
case: drag_pid
controllers:
  wheel: {law: pid, k_p: 91.7, k_d: 35.6, k_i: 1715.9}
parameters:
  K_drag: 0.001
"""


def _one_error(capsys) -> str:
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err
    lines = [ln for ln in cap.err.splitlines() if not ln.startswith(("CasADi - ", "note: "))]
    assert len(lines) == 1 and lines[0].startswith("error: "), cap.err  # one line, nothing else
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    """Make any simulation fail the test: what is checked must be checked before."""

    def refuse(*a, **k):
        raise AssertionError("a simulation ran before the input was checked")

    import hopper_opt.runner as runner

    monkeypatch.setattr(runner, "simulate_problem", refuse)
    monkeypatch.setattr(T, "simulate_problem", refuse)
    for mod, fn in (("bench", "run_bench"), ("sweep", "run_sweep"), ("fit_drag", "run_fit_drag"),
                    ("animate", "run_animate"), ("stability", "analyse")):  # fmt: skip
        module = __import__(f"hopper_opt.{mod}", fromlist=[fn])
        monkeypatch.setattr(module, fn, refuse)


# ------------------------------------------------------------------ 1. stale results


def _old_tuning(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "tuned.yaml").write_text(OLD_TUNED)
    (out / "tune.json").write_text('{"ok": true}\n')
    (out / "ipopt.1.log").write_text("an earlier re-solve\n")


def test_a_crashed_tune_leaves_no_stale_result(tmp_path, monkeypatch):
    out = tmp_path / "tune"
    _old_tuning(out)

    def crash(pf, spec, progress=None, note=None, jobs=1):
        Path(spec.ipopt["output_file"]).write_text("this run's log\n")
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(T, "tune", crash)
    with pytest.raises(RuntimeError):
        main(["tune", str(STANDING), *SHORT, "--out", str(out), "--quiet"])
    assert not (out / "tuned.yaml").exists() and not (out / "tune.json").exists()
    assert (out / "ipopt.log").read_text() == "this run's log\n"  # this run's log is kept
    prev = out / "previous"  # the earlier tuning is kept, whole, where it cannot pass for this one
    assert (prev / "tuned.yaml").read_text() == OLD_TUNED
    assert (prev / "tune.json").exists() and (prev / "ipopt.1.log").exists()


@pytest.mark.parametrize(
    "stop, code",
    [
        (
            lambda: ProblemFileError(
                "p.yaml", "tune.stability.max_spectral_radius", "below the gait's"
            ),
            2,
        ),
        (lambda: KeyboardInterrupt(), 130),
    ],
)
def test_input_refused_mid_tuning_or_ctrl_c_leave_the_folder_as_it_was(
    tmp_path, monkeypatch, capsys, stop, code
):
    # the stability bound is checked against the gait's own radius once the start has been
    # simulated, after the earlier tuning was set aside: it is put back, the folder as it was
    out = tmp_path / "tune"
    _old_tuning(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def refused(pf, spec, progress=None, note=None, jobs=1):
        Path(spec.ipopt["output_file"]).write_text("this run's log\n")
        (out / "ipopt.start2.log").write_text("another start's log\n")
        raise stop()

    monkeypatch.setattr(T, "tune", refused)
    assert main(["tune", str(STANDING), *SHORT, "--out", str(out)]) == code
    err = capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert "previous" not in err
    # Ctrl-C keeps the partial logs, apart, where they cannot pass for a tuning's
    kept = out / "interrupted"
    if code == 130:
        assert {p.name: p.read_text() for p in kept.iterdir()} == {
            "ipopt.log": "this run's log\n",
            "ipopt.start2.log": "another start's log\n",
        }
        assert f"note: the interrupted tuning's IPOPT logs are in {kept}" in err
        # the next tuning supersedes them
        monkeypatch.setattr(T, "tune", lambda *a, **k: (_ for _ in ()).throw(stop()))
        assert main(["tune", str(STANDING), *SHORT, "--out", str(out), "--quiet"]) == code
        assert not kept.exists() or not list(kept.iterdir())
    else:
        assert not kept.exists()


def test_a_crashed_tune_into_a_fresh_folder_leaves_no_folder(tmp_path, monkeypatch):
    def crash(pf, spec, progress=None, note=None, jobs=1):
        raise RuntimeError("solver crashed")

    monkeypatch.setattr(T, "tune", crash)
    with pytest.raises(RuntimeError):
        main(["tune", str(STANDING), *SHORT, "--out", str(tmp_path / "new" / "tune"), "--quiet"])
    assert not (tmp_path / "new" / "tune").exists()


def test_failed_then_good_tune(tmp_path, capsys):
    out = tmp_path / "tune"
    _old_tuning(out)
    code = main(["tune", str(STANDING), *SHORT, "--set", "tune.ipopt.max_iter=1", "--out", str(out),
                 "--quiet"])  # fmt: skip
    assert code == 4
    line = _one_error(capsys)
    assert "previous" in line
    assert (
        not (out / "tuned.yaml").exists()
        and json.loads((out / "tune.json").read_text())["ok"] is False
    )
    assert (out / "previous" / "tuned.yaml").read_text() == OLD_TUNED
    # compare by default finds no tuned.yaml, and says where the last good one is
    assert main(["compare", str(STANDING), *SHORT, "--out", str(out), "--quiet"]) == 2
    assert "previous" in _one_error(capsys)
    # a good tuning replaces both
    assert main(["tune", str(STANDING), *SHORT, "--out", str(out), "--quiet"]) == 0
    assert (out / "tuned.yaml").exists() and not (out / "previous").exists()


def test_a_new_tuning_sets_the_old_comparison_aside_with_its_tuning(tmp_path):
    out = tmp_path / "tune"
    assert main(["tune", str(STANDING), *SHORT, "--out", str(out), "--quiet"]) == 0
    assert main(["compare", str(STANDING), *SHORT, "--out", str(out), "--quiet"]) == 0
    assert (out / "compare.md").is_file()
    # a failed tuning keeps the old one and its comparison together in previous/
    assert main(["tune", str(STANDING), *SHORT, "--set", "tune.ipopt.max_iter=1", "--out", str(out),
                 "--quiet"]) == 4  # fmt: skip
    assert not any((out / f).exists() for f in ("compare.md", "compare.json", "compare.png"))
    assert (out / "previous" / "compare.md").is_file() and (
        out / "previous" / "tuned.yaml"
    ).is_file()


# ------------------------------------------------------------------ 2. IPOPT options


@pytest.mark.parametrize("option, words", [
    ("max_iterr=5", ["tune.ipopt.max_iterr", "not an IPOPT option", "max_iter"]),
    ("tol=abc", ["tune.ipopt.tol", "expected a number"]),
    ("max_iter=-3", ["tune.ipopt.max_iter", "-3", "0 <= max_iter"]),
    ("max_iter=2.5", ["tune.ipopt.max_iter", "whole number"]),
    ("hessian_approximation=foo", ["tune.ipopt.hessian_approximation", "limited-memory"]),
    ("mu_strategy=3", ["tune.ipopt.mu_strategy", "text setting"]),
    ("linear_solver=ma27", ["tune.ipopt", "Invalid_Option"]),
    # C ints: 3e19 wrapped around to a max_iter that stopped the tuning at once
    ("max_iter=30000000000000000000", ["tune.ipopt.max_iter", "too large", "2147483647"]),
    ("max_iter=3000000000", ["tune.ipopt.max_iter", "too large", "2147483647"]),
    ("max_itr=30000000000000000000", ["tune.ipopt.max_itr", "not an IPOPT option", "max_iter"]),
    ("acceptable_obj_change_tol=" + "9" * 400, ["acceptable_obj_change_tol", "too large"]),
])  # fmt: skip
def test_bad_ipopt_options_are_refused_up_front(tmp_path, capsys, no_work, option, words):
    out = tmp_path / "t"
    code = main(["tune", str(STANDING), *SHORT, "--set", f"tune.ipopt.{option}", "--out", str(out)])
    assert code == 2
    line = _one_error(capsys)
    assert line.startswith("error: --set tune.ipopt.")  # the value came from the --set
    assert all(w in line for w in words), line
    assert not out.exists()


def test_good_ipopt_options_pass_and_yaml_booleans_become_yes_no():
    got = T.check_ipopt("p.yaml", {"max_iter": 5, "tol": 1e-6, "warm_start_init_point": True,
                                   "hessian_approximation": "limited-memory", "output_file": "x.log"})  # fmt: skip
    assert got["warm_start_init_point"] == "yes" and got["max_iter"] == 5
    # a whole number beyond a C int for a real option is taken as a float
    assert T.check_ipopt("p.yaml", {"acceptable_obj_change_tol": 10**20}) == {
        "acceptable_obj_change_tol": 1e20
    }
    with pytest.raises(ProblemFileError, match="tune.ipopt"):
        T.check_ipopt("p.yaml", [1])


# ------------------------------------------------------------------ 3./7. tuned files


@pytest.fixture
def tuned_file(tmp_path):
    def make(text: str, name: str = "tuned.yaml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return make


def test_gains_apply_to_their_case_only(tmp_path, tuned_file):
    f = tuned_file(OLD_TUNED)
    tg = T.read_tuned(f)
    assert tg.case == "reaction_wheel" and tg.problem == "standing" and tg.sets == ()
    _, pf, case = T.load_tuned(STANDING, tg)
    assert case == "reaction_wheel"
    assert pf.cases["reaction_wheel"].controllers["wheel"]["k_p"] == 123.0
    assert pf.cases["no_wheel_control"].controllers["wheel"]["law"] == "none"


def test_simulate_gains_runs_the_tuned_case(tmp_path, tuned_file):
    f = tuned_file(OLD_TUNED)
    out = tmp_path / "sim"
    assert main(["simulate", str(STANDING), "--gains", str(f), "--set", "simulation.horizon=0.2",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert (out / "reaction_wheel" / "metrics.json").exists()
    assert not (out / "no_wheel_control").exists()  # no wheel controller switched on there


@pytest.mark.parametrize("cmd", ["simulate", "compare"])
def test_gains_of_another_case_are_refused(tmp_path, capsys, no_work, tuned_file, cmd):
    f = tuned_file(OLD_TUNED)
    flag = "--gains" if cmd == "simulate" else "--tuned"
    args = [
        cmd,
        str(STANDING),
        flag,
        str(f),
        "--case",
        "no_wheel_control",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args) == 2
    line = _one_error(capsys)
    assert f"{f}: tuned for case 'reaction_wheel' of standing, not 'no_wheel_control'" in line


@pytest.mark.parametrize("cmd", ["simulate", "compare"])
def test_gains_of_another_problem_are_refused(tmp_path, capsys, no_work, tuned_file, cmd):
    f = tuned_file(LOCOMOTION_TUNED)
    flag = "--gains" if cmd == "simulate" else "--tuned"
    assert main([cmd, str(STANDING), flag, str(f), "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert f"{f}: tuned for problem 'locomotion', not 'standing' ({STANDING})" in line


@pytest.mark.parametrize("cmd", ["simulate", "compare", "stability"])
def test_gains_of_another_problem_with_the_same_case_name_are_refused(tmp_path, capsys, no_work,
                                                                     cmd):  # fmt: skip
    """standing and constant_angle both have a case reaction_wheel: the recorded
    problem name tells them apart (the error gives the gains as --set, to try them
    there deliberately)."""
    f = ROOT / "results" / "standing" / "tune" / "tuned.yaml"
    flag = "--gains" if cmd == "simulate" else "--tuned"
    args = [
        cmd,
        str(ROOT / "problems" / "constant_angle.yaml"),
        flag,
        str(f),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args) == 2
    line = _one_error(capsys)
    assert f"{f}: tuned for problem 'standing', not 'constant_angle'" in line
    assert "--set: controllers.wheel.law=pd controllers.wheel.k_p=" in line


BAD_TUNED = {
    "controllers_list": ("controllers: [1]\n", "controllers"),
    "wheel_number": ("controllers: {wheel: 5}\n", "controllers.wheel"),
    "parameters_number": ("parameters: 3\n", "parameters"),
    "bad_int_tag": ("case: drag_pid\nparameters: {K_drag: !!int abc}\n", "not valid YAML"),
    "yaml_syntax": ("case: [\n", "not valid YAML"),
    "hip": ("case: drag_pid\ncontrollers: {hip: {k_p: 3}}\n", "controllers.hip"),
    "negative_gain": ("case: drag_pid\ncontrollers: {wheel: {k_p: -1}}\n", "controllers.wheel.k_p"),
    "case_list": ("case: [1, 2]\ncontrollers: {wheel: {k_p: 1}}\n", "case"),
    "unknown_key": ("case: drag_pid\ngains: {}\n", "gains"),
    # the motor's limit is the problem's: --gains would switch a limit of the problem off
    "motor_limit": (
        "case: drag_pid\ncontrollers: {wheel: {law: pid, k_p: 1, tau_sat: 0.0}}\n",
        "controllers.wheel.tau_sat: a tuned file gives the wheel law and its gains",
    ),
    "directory": (None, "cannot be read"),
}


@pytest.mark.parametrize("cmd", ["simulate", "compare", "stability"])
@pytest.mark.parametrize("bad", list(BAD_TUNED))
def test_a_malformed_tuned_file_is_one_error_naming_it(tmp_path, capsys, no_work, cmd, bad):
    text, words = BAD_TUNED[bad]
    f = tmp_path / "tuned.yaml"
    if text is None:
        f.mkdir()
    else:
        f.write_text(text)
    flag = "--gains" if cmd == "simulate" else "--tuned"
    assert main([cmd, str(LOCOMOTION), flag, str(f), "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert line.startswith(f"error: {f}:") and words in line, line
    assert not (tmp_path / "o").exists()


def test_new_tuned_files_record_problem_and_sets(tmp_path, tuned_file):
    f = tuned_file("case: reaction_wheel\nproblem: standing\nsets: [simulation.horizon=0.5]\n"
                   "controllers: {wheel: {law: pd, k_p: 1.0e-5, k_d: 2}}\n")  # fmt: skip
    tg = T.read_tuned(f)
    assert tg.sets == ("simulation.horizon=0.5",) and tg.problem == "standing"
    assert "controllers.wheel.k_p=1.0e-05" in tg.as_sets()  # read back by YAML as a number


# ------------------------------------------------------------------ 4./5. the tune section


@pytest.mark.parametrize("args, words", [
    (["--case", "no_wheel_control"], ["--case", "no wheel controller"]),
    (["--set", "tune.case=no_wheel_control"], ["tune.case", "no wheel controller"]),
    (["--set", "tune.case=[1,2]"], ["tune.case", "expected a case name"]),
    (["--set", "tune.criterion=[1]"], ["tune.criterion:", "expected a mapping"]),
    (["--set", "tune.resimulation.state_tol=-1"], ["tune.resimulation.state_tol", "positive"]),
    (["--set", "tune.resimulation.duration_tol=0"], ["tune.resimulation.duration_tol", "positive"]),
    # a value of the wrong kind is not read as "the defaults"
    (["--set", "tune.discretisation=[]"], ["tune.discretisation", "expected a mapping"]),
    (["--set", "tune.resimulation=0"], ["tune.resimulation", "expected a mapping"]),
    (["--set", "tune.horizon=[]"], ["tune.horizon", "expected exactly one"]),
    (["--set", "tune.variables.k_p=0"], ["tune.variables.k_p", "expected a mapping"]),
    # a misspelt key is named, with the keys there are
    (["--set", "tune.variables.k_p={uper: 400}"],
     ["tune.variables.k_p.uper: unknown key", "lower, upper, start"]),
    (["--set", "tune.horizon={stride: 6}"], ["tune.horizon.stride: unknown key", "strides, time"]),
    (["--set", "simulation.stiff_mode=[stance]"],
     ["simulation.stiff_mode: unknown key", "state_limit, stiff_modes"]),
    (["--jobs", "0"], ["--jobs", "0: at least one process is needed"]),
])  # fmt: skip
def test_bad_tune_sections_are_refused_up_front(tmp_path, capsys, no_work, args, words):
    out = tmp_path / "t"
    assert main(["tune", str(STANDING), *SHORT, *args, "--out", str(out)]) == 2
    line = _one_error(capsys)
    assert all(w in line for w in words), line
    assert not out.exists()


# ------------------------------------------------------------------ 6. output folders


OUT_COMMANDS = {
    "simulate": ["simulate", str(STANDING)],
    "reproduce": ["reproduce"],
    "tune": ["tune", str(STANDING), *SHORT],
    "compare": ["compare", str(STANDING)],
    "bench": ["bench", "--quick"],
    "stability": ["stability", str(LOCOMOTION)],
    "sweep": ["sweep", str(STANDING), "--vary", "k_p=1:2:2"],
    "fit-drag": ["fit-drag", "data.csv"],
}


@pytest.mark.parametrize("cmd", list(OUT_COMMANDS))
def test_an_out_that_is_a_file_is_refused_before_any_work(
    tmp_path, capsys, monkeypatch, no_work, cmd
):
    monkeypatch.chdir(ROOT)
    f = tmp_path / "afile"
    f.write_text("keep me\n")
    assert main([*OUT_COMMANDS[cmd], "--out", str(f)]) == 2
    assert _one_error(capsys) == f"error: --out {f}: exists and is not a folder"
    assert main([*OUT_COMMANDS[cmd], "--out", str(f / "sub")]) == 2
    assert "cannot be created" in _one_error(capsys)
    assert f.read_text() == "keep me\n"


@pytest.mark.parametrize("cmd", ["simulate", "tune", "bench"])
def test_an_unwritable_out_is_refused(tmp_path, capsys, monkeypatch, no_work, cmd):
    monkeypatch.chdir(ROOT)
    ro = tmp_path / "ro"
    ro.mkdir()
    real = results_mod.tempfile.mkstemp

    def mkstemp(
        *a, dir=None, **k
    ):  # permission bits do not stop root: refuse as a read-only folder would
        if dir is not None and Path(dir) == ro:
            raise PermissionError(13, "Permission denied")
        return real(*a, dir=dir, **k)

    monkeypatch.setattr(results_mod.tempfile, "mkstemp", mkstemp)
    assert main([*OUT_COMMANDS[cmd], "--out", str(ro)]) == 2
    assert _one_error(capsys) == f"error: --out {ro}: is not writable: Permission denied"
    assert main([*OUT_COMMANDS[cmd], "--out", str(ro / "new")]) == 2
    assert "is not writable" in _one_error(capsys) and not (ro / "new").exists()


def test_a_case_folder_that_is_a_file_is_refused_before_any_case_runs(tmp_path, capsys, no_work):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "no_wheel_control").write_text("")
    assert main(["simulate", str(STANDING), "--out", str(out)]) == 2
    assert (
        _one_error(capsys)
        == f"error: output folder {out / 'no_wheel_control'}: exists and is not a folder"
    )
    assert not (out / "reaction_wheel").exists()


def test_animate_out_checks(tmp_path, capsys, no_work):
    case = tmp_path / "case"
    case.mkdir()
    (tmp_path / "x.gif").mkdir()
    assert main(["animate", str(case), "--out", str(tmp_path / "x.gif")]) == 2
    assert (
        _one_error(capsys)
        == f"error: --out {tmp_path / 'x.gif'}: is a folder (expected a file name)"
    )
    (tmp_path / "f").write_text("")
    assert main(["animate", str(case), "--out", str(tmp_path / "f" / "a.gif")]) == 2
    assert "is not a folder" in _one_error(capsys)


# ------------------------------------------------------------------ 9. reproduce


def test_reproduce_outside_the_repository_root_is_an_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["reproduce", "--quiet"]) == 2
    line = _one_error(capsys)
    assert "problems" in line and "repository's root" in line
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ 8./10. JSON, --set records


def test_compare_takes_set():
    assert build_parser().parse_args(["compare", "p.yaml", "--set", "a.b=1"]).set == ["a.b=1"]


def test_tune_json_is_pure_json_and_the_overrides_are_recorded(tmp_path, capsys):
    out = tmp_path / "tune"
    # a child process: IPOPT prints its banner once per process, so only a fresh one shows it
    proc = subprocess.run([sys.executable, "-m", "hopper_opt.cli", "tune", str(STANDING), *SHORT,
                           "--out", str(out), "--json"], capture_output=True, text=True,
                          cwd=tmp_path, env={**__import__("os").environ, "MPLBACKEND": "Agg"})  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)  # nothing but the report on stdout
    sets = SHORT[1::2]
    assert rep["sets"] == sets and rep["problem"] == "standing"
    assert json.loads((out / "tune.json").read_text())["sets"] == sets
    frag = yaml.safe_load((out / "tuned.yaml").read_text())
    assert (
        frag["sets"] == sets and frag["case"] == "reaction_wheel" and frag["problem"] == "standing"
    )
    quiet = subprocess.run([sys.executable, "-m", "hopper_opt.cli", "tune", str(STANDING), *SHORT,
                            "--out", str(tmp_path / "q"), "--quiet"], capture_output=True, text=True,
                           cwd=tmp_path)  # fmt: skip
    assert quiet.returncode == 0 and quiet.stdout == ""
    # compare with the same overrides: like for like, recorded, no note
    assert main(["compare", str(STANDING), *SHORT, "--out", str(out)]) == 0
    cmp_ = json.loads((out / "compare.json").read_text())
    assert cmp_["sets"] == sets and cmp_["tuned_sets"] == sets and cmp_["case"] == "reaction_wheel"
    assert "note:" not in capsys.readouterr().err


def test_reproduce_checks_every_output_before_the_first_run(tmp_path, capsys, monkeypatch, no_work):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "r"
    out.mkdir()
    (out / "standing").write_text("")
    assert main(["reproduce", "--out", str(out), "--quiet"]) == 2
    assert (
        _one_error(capsys) == f"error: output folder {out / 'standing'}: exists and is not a folder"
    )
    assert sorted(p.name for p in out.iterdir()) == ["standing"]  # pendulum (the first) not run


SETS_TUNED = """\
problem: locomotion
case: drag_pid
sets: ["parameters.m_b=6.5", "tune.horizon.strides=1"]
controllers:
  wheel: {law: pid, k_p: 91.7, k_d: 35.6, k_i: 1715.9}
parameters:
  K_drag: 0.001
"""


@pytest.mark.parametrize("sets, noted", [
    ([], True),  # m_b is the file's 6 kg, not the tuned 6.5 kg
    (["parameters.m_b=6500 g"], False),  # the same value, written otherwise
    (["parameters.m_b=6.5", "simulation.horizon=0.2"], False),  # the same system
])  # fmt: skip
def test_simulate_gains_notes_a_system_other_than_the_tuned_one(tmp_path, capsys, tuned_file,
                                                                sets, noted):  # fmt: skip
    f = tuned_file(SETS_TUNED)
    args = ["simulate", str(LOCOMOTION), "--gains", str(f), "--out", str(tmp_path / "o")]
    args += [a for s in sets + ["simulation.horizon=0.2"] for a in ("--set", s)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert (f"note: {f} was tuned with --set parameters.m_b=6.5" in err) == noted, err


def test_compare_names_an_unknown_case_before_looking_for_the_tuned_file(tmp_path, capsys,
                                                                         no_work):  # fmt: skip
    assert main(["compare", str(LOCOMOTION), "--case", "nope", "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert "no case 'nope'; the cases are rw_pd, rw_pid, drag_pid" in line


def test_compare_names_the_tuned_file_that_chose_a_case_the_tune_section_does_not_fit(
    tmp_path, capsys, no_work, tuned_file
):
    f = tuned_file(LOCOMOTION_TUNED.replace("case: drag_pid", "case: rw_pd"))
    assert main(["compare", str(LOCOMOTION), "--tuned", str(f), "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert "tune.variables.k_i: k_i needs the wheel law pid (case rw_pd has pd)" in line
    assert line.endswith(f"the case rw_pd is the one {f} was tuned for"), line
    assert not (tmp_path / "o").exists()


def test_tuning_a_plain_wheel_case_says_how(tmp_path, capsys, no_work):
    assert main(["tune", str(LOCOMOTION), "--case", "rw_pid", "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert (
        "tune.variables.K_drag: the start, case rw_pid's parameters.K_drag = 0, is outside" in line
    )
    assert "leave K_drag out of tune.variables" in line


def test_more_strides_than_the_simulation_holds_is_an_input_error(tmp_path, capsys):
    out = tmp_path / "o"
    args = ["tune", str(LOCOMOTION), "--set", "tune.horizon.strides=100", "--set",
            "simulation.horizon=1", "--out", str(out)]  # fmt: skip
    assert main(args) == 2
    line = _one_error(capsys)
    assert f"{LOCOMOTION}: tune.horizon.strides: 100 strides, but the case's 1 s" in line
    assert "hold 3 complete ones: ask fewer, or lengthen simulation.horizon" in line
    assert not out.exists() or not any(out.iterdir())


def test_a_tuned_file_giving_a_key_twice_is_refused(tmp_path, capsys, no_work, tuned_file):
    f = tuned_file(LOCOMOTION_TUNED + "parameters:\n  K_drag: 0.0005\n")
    assert main(["simulate", str(LOCOMOTION), "--gains", str(f), "--out", str(tmp_path / "o")]) == 2
    line = _one_error(capsys)
    assert f"{f}: line 7, column 1: duplicate key parameters (first given at line 5)" in line


@pytest.mark.parametrize("cmd", [
    ["simulate", str(STANDING)],
    ["show", str(STANDING)],
    ["stability", str(LOCOMOTION), "--case", "drag_pid"],
    ["sweep", str(LOCOMOTION), "--vary", "K_drag=1e-4:1e-3:2"],
])  # fmt: skip
@pytest.mark.parametrize("bad, words", [
    ("tune.foo=1", "tune.foo: unknown key; the keys of tune are case,"),
    ("tune.case=nope", "tune.case: no case 'nope'; the cases are"),
    ("tune.criterion.omega_max=12000 kg", "tune.criterion.omega_max: unit 'kg' is not a unit of rad/s"),
])  # fmt: skip
def test_every_command_checks_the_tune_section(tmp_path, capsys, cmd, bad, words):
    args = cmd + ["--set", bad] + (["--out", str(tmp_path / "o")] if cmd[0] != "show" else [])
    assert main(args) == 2
    line = _one_error(capsys)
    assert (
        line.startswith(f"error: --set {bad.split('=')[0]}: ") and words.split(": ", 1)[1] in line
    )


def test_a_tune_section_is_not_held_to_a_case_it_does_not_tune(tmp_path, capsys):
    """What the tune section asks of its case (a wheel controller to tune) binds tune and
    compare only: the same file still simulates with the wheel switched off."""
    args = ["simulate", str(STANDING), "--case", "reaction_wheel", "--set", "controllers.wheel.law=none",
            "--set", "simulation.horizon=0.05", "--out", str(tmp_path / "o"), "--quiet"]  # fmt: skip
    assert main(args) == 0
    args = [
        "tune",
        str(STANDING),
        "--set",
        "controllers.wheel.law=none",
        "--out",
        str(tmp_path / "t"),
    ]
    assert main(args) == 2
    assert "has no wheel controller" in _one_error(capsys)


@pytest.mark.parametrize("cmd, case", [
    (["simulate", str(STANDING), "--case", "no_wheel_control"], "no_wheel_control"),
    (["simulate", str(STANDING), "--case", "reaction_wheel"], "reaction_wheel"),
    (["sweep", str(LOCOMOTION), "--case", "rw_pid", "--vary", "K_drag=1e-4:1e-3:2"], "rw_pid"),
])  # fmt: skip
def test_an_error_every_case_shares_is_named_in_the_case_worked_on(tmp_path, capsys, cmd, case):
    args = cmd + ["--set", "controllers.wheel.k_p=-1", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    line = _one_error(capsys)
    assert (
        "--set controllers.wheel.k_p: gains are magnitudes" in line and f"(in case {case})" in line
    )


def test_a_bad_sweep_point_is_named_in_the_swept_case(tmp_path, capsys):
    """The sweep's case is tune.case (drag_pid), not the file's first case (rw_pd)."""
    args = ["sweep", str(LOCOMOTION), "--vary", "K_drag=-1e-4:1e-3:2", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    line = _one_error(capsys)
    assert line.startswith("error: --vary K_drag=-0.0001: --set parameters.K_drag: must be >= 0")
    assert line.endswith("(in case drag_pid)")


@pytest.mark.parametrize("now, differs", [
    (["tune.criterion.tau_max=15 N m"], False),  # the tuned 15, written with its unit
    (["tune.criterion.tau_max=14"], True),
    (["tune.criterion.tau_max=15", "parameters.m_b=6 kg"], False),  # the file's own m_b
])  # fmt: skip
def test_another_tuning_is_told_by_its_values(now, differs):
    tuned = T.TunedGains(source="tuned.yaml", case="drag_pid", problem="locomotion",
                         wheel={"k_p": 1.0}, parameters={}, sets=("tune.criterion.tau_max=15",))  # fmt: skip
    assert T.tuned_on_another_case(LOCOMOTION, tuned, now, "drag_pid") is differs


@pytest.mark.parametrize("command", ["tune", "compare"])
@pytest.mark.parametrize(
    "assignment, says",
    [
        ("tune.ipopt.max_itr=10", "not an IPOPT option"),
        ("tune.criterion.tau_max=15 kg", "unit 'kg' is not a unit of N m"),
    ],
)
def test_a_bad_tune_value_of_a_set_is_named_as_that_set(
    tmp_path, capsys, no_work, command, assignment, says
):
    code = main([command, str(LOCOMOTION), "--set", assignment, "--out", str(tmp_path / "o")])
    assert code == 2
    line = _one_error(capsys)
    key = assignment.split("=")[0]
    assert line.startswith(f"error: --set {key}: ") and says in line, line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command, code", [("simulate", 3), ("tune", 4), ("stability", 3)])
def test_a_leg_in_the_wrong_unit_ends_the_run_at_its_start_with_the_reason(
    tmp_path, capsys, command, code
):
    # rho_0: 19 (centimetres meant, metres read): no first stride is possible from the
    # initial apex: the run stops at its start with the planner's reason (a stopped case, as
    # a fall; a sweep's point of such a value is a row with ok false), not a traceback
    bad = tmp_path / "locomotion.yaml"
    bad.write_text(LOCOMOTION.read_text().replace("rho_0: 0.19 m", "rho_0: 19"))
    args = [command, str(bad), "--out", str(tmp_path / "o")]
    if command != "tune":
        args += ["--case", "drag_pid"]
    assert main(args) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "gait planner: no first stride from the initial state (apex height 0.266" in err
    assert "below the lowest touchdown height" in err and "parameters.rho_0" in err


def test_an_apex_with_no_stride_possible_ends_the_run_with_the_reason():
    from hopper_opt.gait_loop import GaitLoop
    from hopper_opt.problem import load_problem
    from hopper_opt.runner import _system, laws_of
    from hopper_opt.simulate import Event, SimulationResultBuilder, StopRun

    prob = load_problem(LOCOMOTION).cases["drag_pid"]
    system = _system(prob.model, laws_of(prob))
    x = system.state_vector({"z_b": 0.05, "dy_b": 1.5})  # an apex below any touchdown
    evt = Event(t=1.25, name="apex", stride=3, x_pre=x, x_post=x, mode_before="flight",
                mode_after="flight")  # fmt: skip
    with pytest.raises(StopRun, match=r"^gait planner: no stride possible from the apex at "
                                      r"t = 1.25 s \(apex height .* is below"):  # fmt: skip
        GaitLoop(prob).on_apex(evt, SimulationResultBuilder(system=system, params={}))
