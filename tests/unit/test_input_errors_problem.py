"""Bad input to the problem loader: --set reaches only what a case holds, every error
names where the bad value was given (the file's top level, a case or a --set), and
the schema holds the gait planner's and the integrator's own limits."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import yaml

from hopper_opt.cli import main
from hopper_opt.errors import ProblemFileError
from hopper_opt.problem import load_problem, parse_set, resolve

ROOT = Path(__file__).resolve().parents[2]
PENDULUM = ROOT / "problems" / "pendulum.yaml"
LOCOMOTION = ROOT / "problems" / "locomotion.yaml"
GOOD = ROOT / "tests" / "data" / "good_minimal.yaml"


def _error(path, sets=None) -> str:
    with pytest.raises(ProblemFileError) as e:
        load_problem(path, sets)
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------ what --set may address


@pytest.mark.parametrize("assignment, says", [
    ("simulaton.horizon=0.1", "--set simulaton.horizon: unknown section 'simulaton'; the sections are"),
    ("foo.bar=1", "--set foo.bar: unknown section 'foo'"),
    ("cases.pd.simulation.horizon=1", "--set cases.pd.simulation.horizon: cases is not a value of a case"),
    ("name=../x", "--set name: name is not a value of a case"),
    ("version=2", "--set version: version is not a value of a case"),
    ("model=monopod", "--set model: model is not a value of a case"),
    ("controllers..k_p=1", "--set controllers..k_p: expected key.path=value"),
])  # fmt: skip
def test_set_outside_the_case_sections_is_refused(assignment, says):
    msg = _error(PENDULUM, [assignment])
    assert msg.startswith(says), msg
    assert "simulation, outputs, tune" in msg or "key.path=value" in msg


@pytest.mark.parametrize("command", [
    ["simulate", str(PENDULUM), "--case", "pd"],
    ["tune", str(LOCOMOTION)],
    ["show", str(PENDULUM), "--case", "pd"],
    ["stability", str(LOCOMOTION), "--case", "drag_pid"],
    ["sweep", str(LOCOMOTION), "--vary", "K_drag=1e-4,2e-4"],
], ids=["simulate", "tune", "show", "stability", "sweep"])  # fmt: skip
def test_every_command_refuses_a_mistyped_set(command, tmp_path, capsys):
    out = tmp_path / "out"
    extra = [] if command[0] == "show" else ["--out", str(out)]
    assert main([*command, "--set", "simulaton.horizon=0.1", *extra]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: --set simulaton.horizon: unknown section 'simulaton'"), line
    assert not out.exists()


def test_set_still_reaches_the_case_sections_and_tune():
    p = load_problem(LOCOMOTION, ["tune.discretisation.flight=6", "simulation.horizon=2",
                                  "controllers.gait.loss_gain=1"]).case("drag_pid")  # fmt: skip
    assert p.tune["discretisation"]["flight"] == 6
    assert p.simulation.horizon == 2.0 and p.controllers["gait"]["loss_gain"] == 1.0


def test_parsed_assignments_unpack_and_pickle_as_pairs():
    (a,) = parse_set(["controllers.wheel.k_p=50"])
    keys, value = a
    assert (keys, value) == (["controllers", "wheel", "k_p"], 50)
    assert tuple(pickle.loads(pickle.dumps(a))) == (keys, value)


def test_plain_pairs_given_to_resolve_are_checked_too():
    data = yaml.safe_load(GOOD.read_text())
    with pytest.raises(ProblemFileError, match=r"^--set name: name is not a value of a case"):
        resolve(data, str(GOOD), [(["name"], "x")])


# ------------------------------------------------------------------ where an error points


def _two_cases(tmp_path: Path, top_sim: dict, case_b: dict) -> Path:
    data = yaml.safe_load(GOOD.read_text())
    data["simulation"] = {**data.get("simulation", {}), **top_sim}
    data["cases"] = {"a": {}, "b": case_b}
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_top_level_typo_is_named_at_the_top_level(tmp_path):
    path = _two_cases(tmp_path, {"horizn": 1}, {})
    msg = _error(path)
    assert msg.startswith(f"{path}: simulation.horizn: unknown key; the keys of simulation are "), (
        msg
    )
    assert "cases." not in msg and "(in case a)" in msg


def test_a_case_typo_is_named_in_the_case(tmp_path):
    path = _two_cases(tmp_path, {}, {"simulation": {"horizn": 1}})
    assert _error(path).startswith(f"{path}: cases.b.simulation.horizn: unknown key")


def test_a_top_level_value_a_case_also_overrides_is_named_in_the_case(tmp_path):
    path = _two_cases(tmp_path, {}, {"simulation": {"horizon": "abc"}})
    assert _error(path).startswith(f"{path}: cases.b.simulation.horizon: 'abc' is not a number")


@pytest.mark.parametrize("assignment, says", [
    ("simulation.horizon=abc", "--set simulation.horizon: 'abc' is not a number"),
    ("controllers.wheel.k_x=1", "--set controllers.wheel.k_x: unknown key; the keys of controllers.wheel are"),
    ("controllers.whel.k_p=1", "--set controllers.whel.k_p: controllers.whel: unknown controller"),
    ("controllers.wheel={k_p: 5}", "--set controllers.wheel: controllers.wheel.law: missing value"),
    ("simulation.dt=0.3", "--set simulation.dt: simulation.horizon: must be a whole multiple of dt"),
    ("parameters.K_drag=-1", "--set parameters.K_drag: must be >= 0"),
])  # fmt: skip
def test_a_bad_set_value_is_blamed_on_the_set(assignment, says):
    msg = _error(GOOD, [assignment])
    assert msg.startswith(says), msg
    assert str(GOOD) not in msg


def test_a_bad_set_in_a_file_of_cases_names_the_case():
    msg = _error(PENDULUM, ["simulation.horizon=abc"])
    assert msg.startswith("--set simulation.horizon: ") and msg.endswith("(in case pd)"), msg


def test_the_cli_blames_the_set(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", str(PENDULUM), "--case", "pd", "--set", "simulation.horizon=abc",
                 "--out", str(out)]) == 2  # fmt: skip
    assert _one_error_line(capsys).startswith("error: --set simulation.horizon: 'abc'")
    assert not out.exists()


# ------------------------------------------------------------------ the gait planner's limits


@pytest.mark.parametrize("value", ["0", "1.5", "-0.1"])
def test_loss_gain_outside_0_1_is_refused(value):
    msg = _error(LOCOMOTION, [f"controllers.gait.loss_gain={value}"])
    assert msg.startswith("--set controllers.gait.loss_gain: must be in (0, 1]"), msg


def test_loss_gain_in_the_file_is_refused_at_its_key(tmp_path):
    data = yaml.safe_load(LOCOMOTION.read_text())
    data["controllers"]["gait"]["loss_gain"] = 2
    path = tmp_path / "loc.yaml"
    path.write_text(yaml.safe_dump(data))
    assert _error(path).startswith(f"{path}: controllers.gait.loss_gain: must be in (0, 1], got 2")


def test_a_sweep_over_a_bad_loss_gain_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(LOCOMOTION), "--case", "rw_pd", "--vary", "loss_gain=0.5,1.5",
                 "--set", "simulation.horizon=0.1", "--out", str(out), "--quiet"]) == 2  # fmt: skip
    line = _one_error_line(capsys)
    assert "loss_gain" in line and "(0, 1]" in line, line
    assert not out.exists()


def test_a_gait_run_must_start_in_flight():
    msg = _error(LOCOMOTION, ["initial_state={phase: stance, y_b: 0, z_b: 0.15, y_t: 0, z_t: 0}"])
    assert (
        msg.startswith("--set initial_state: initial_state.phase: ") and "starts in flight" in msg
    ), msg


# ------------------------------------------------------------------ integrator tolerances


@pytest.mark.parametrize("key", ["reltol", "abstol"])
@pytest.mark.parametrize("value", ["10", "1e-30", "1e5", "0.1", "1e-15"])
def test_tolerances_outside_their_range_are_refused(key, value):
    msg = _error(GOOD, [f"simulation.{key}={value}"])
    assert msg.startswith(f"--set simulation.{key}: must be from 1e-14 to 0.01"), msg


@pytest.mark.parametrize("value", [1e-2, 1e-4, 1e-8, 1e-10, 1e-12, 1e-14])
def test_tolerances_the_benchmarks_use_are_accepted(value):
    p = load_problem(GOOD, [f"simulation.reltol={value}", f"simulation.abstol={value}"]).case(None)
    assert p.simulation.reltol == value and p.simulation.abstol == value


def test_an_empty_case_name_is_no_case():
    pf = load_problem(PENDULUM)
    with pytest.raises(ProblemFileError, match="no case ''; the cases are pd, "):
        pf.case("")


def test_overrides_read_from_a_file_are_blamed_on_that_file():
    sets = parse_set(["controllers.wheel.k_p=-3"], src="tuned.yaml")
    msg = _error(GOOD, sets)
    assert msg.startswith("tuned.yaml: controllers.wheel.k_p: gains are magnitudes"), msg
    good = parse_set(["controllers.wheel.k_p=30"], src="tuned.yaml")
    assert _error(GOOD, [*good, "simulation.horizon=abc"]).startswith("--set simulation.horizon: ")


# ------------------------------------------------------------------ a key given twice

TWICE = """\
version: 1
name: twice
model: monopod
parameters:
  k: 15000
  d: 100
  m_rw: 1
  m_b: 3 kg
  m_b: 4 kg
  m_t: 0.2
  I_rw: 0.002
  I_b: 0.013
  rho_0: 0.2236068
initial_state: {phase: flight, y_b: 0, z_b: 0.3, y_t: 0.1, z_t: 0.1}
controllers: {wheel: {law: pd, k_p: 40, k_d: 20}, hip: {law: standing_pd, k_p: 40, k_d: 1}}
simulation: {horizon: 1}
"""


def test_a_key_given_twice_is_refused_naming_the_file_line_and_key(tmp_path, capsys):
    path = tmp_path / "twice.yaml"
    path.write_text(TWICE)
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"error: {path}: line 9, column 3: duplicate key parameters.m_b "
                           "(first given at line 8); each key may be given once"), line  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize("text, says", [
    ("cases:\n  a: {}\n  b: {}\n  a: {}\n", "line 4, column 3: duplicate key cases.a (first given at line 2)"),
    ("cases:\n  a:\n    simulation: {horizon: 1, horizon: 2}\n",
     "line 3, column 30: duplicate key cases.a.simulation.horizon (first given at line 3)"),
    ("simulation: {horizon: 1}\nsimulation: {horizon: 2}\n", "line 2, column 1: duplicate key simulation "),
    ("cases:\n  a: {simulation: {stiff_modes: [{x: 1, x: 2}]}}\n",
     "line 2, column 41: duplicate key cases.a.simulation.stiff_modes[0].x (first given at line 2)"),
])  # fmt: skip
def test_a_key_given_twice_anywhere_is_refused(tmp_path, text, says):
    path = tmp_path / "twice.yaml"
    path.write_text(text + GOOD.read_text().replace("simulation: {horizon: 1}\n", ""))
    msg = _error(path)
    assert msg.startswith(f"{path}: {says}"), msg


def test_a_merge_key_may_still_be_overridden(tmp_path):
    path = tmp_path / "merge.yaml"
    path.write_text(GOOD.read_text().replace("simulation: {horizon: 1}\n", "")
                    + "simulation: &sim {horizon: 1, dt: 1 ms}\n"
                    + "cases:\n  a: {simulation: {<<: *sim, horizon: 2}}\n")  # fmt: skip
    assert load_problem(path).case("a").simulation.horizon == 2.0


def test_a_key_given_twice_in_an_anchored_mapping_is_named_where_it_is_written(tmp_path):
    path = tmp_path / "anchor.yaml"
    path.write_text(GOOD.read_text().replace("simulation: {horizon: 1}\n", "")
                    + "simulation: &sim {horizon: 1, horizon: 2}\n"
                    + "cases:\n  a: {simulation: *sim}\n")  # fmt: skip
    msg = _error(path)
    assert "duplicate key simulation.horizon (first given at line" in msg, msg


def test_a_set_value_giving_a_key_twice_is_refused():
    msg = _error(GOOD, ["controllers.wheel={law: pd, k_p: 40, k_p: 50}"])
    assert msg.startswith("--set controllers.wheel: duplicate key k_p in the value"), msg
