"""Problem files: the shipped ones load; every kind of bad file is rejected clearly."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hopper_opt.errors import ProblemFileError
from hopper_opt.problem import load_problem
from hopper_opt.units import UnitError, to_si

ROOT = Path(__file__).resolve().parents[2]
BAD = sorted((ROOT / "tests" / "data" / "bad").glob("*.yaml"))

# file -> a word the message must contain (the key path or what is expected)
EXPECTED = {
    "syntax_error": "YAML",
    "unknown_top_key": "modle_extra",
    "unknown_parameter": "parameters.kk",
    "wrong_type": "parameters.k",
    "wrong_unit": "N/m",
    "negative_mass": "parameters.m_b",
    "rho0_zero": "parameters.rho_0",
    "toe_below_ground": "z_t",
    "stance_toe_in_air": "z_t",
    "nan_value": "finite",
    "inf_value": "finite",
    "negative_gain": "controllers.wheel.k_p",
    "empty_cases": "cases",
    "huge_horizon": "simulation.horizon",
    "wrong_version": "version",
    "missing_parameters": "parameters",
    "missing_value": "parameters.k",
    "unknown_law": "lqr",
    "horizon_not_multiple": "multiple",
    "case_bad_section": "cases.a.tune",
    "not_a_mapping": "mapping",
}


@pytest.mark.parametrize("name", ["pendulum", "standing", "constant_angle"])
def test_shipped_problems_load(name):
    pf = load_problem(ROOT / "problems" / f"{name}.yaml")
    assert pf.name == name
    assert pf.cases


def test_bad_files_are_all_covered():
    assert {p.stem for p in BAD} == set(EXPECTED)


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_file_rejected_with_path(path):
    with pytest.raises(ProblemFileError) as e:
        load_problem(path)
    msg = str(e.value)
    assert msg.startswith(str(path)), msg
    assert EXPECTED[path.stem] in msg, msg
    assert "\n" not in msg


def test_units_converted():
    pf = load_problem(ROOT / "problems" / "constant_angle.yaml")
    p = pf.case("reaction_wheel")
    assert p.controllers["hip"]["angle"] == pytest.approx(-math.pi / 6, rel=1e-15)
    assert pf.case("drag_wheel").parameters["K_drag"] == pytest.approx(4e-4, rel=1e-15)
    assert to_si("190 deg", "rad") == pytest.approx(190 * math.pi / 180, rel=1e-15)
    assert to_si("1 ms", "s") == pytest.approx(1e-3, rel=1e-15)
    assert to_si("60 rpm", "rad/s") == pytest.approx(2 * math.pi, rel=1e-15)
    with pytest.raises(UnitError):
        to_si("3 kg", "m")


@pytest.mark.parametrize("text, expected, si", [
    ("0.5 mN m", "N m", 5e-4), ("20 kN/m", "N/m", 2e4), ("36.9 mN m/A", None, None),
    ("2 kJ", "J", 2e3), ("1.5 kW", "W", 1.5e3), ("250 um", "m", 2.5e-4), ("3 mrad", "rad", 3e-3),
    ("500 g cm^2", "kg m^2", 5e-5), ("2 mm", "m", 2e-3), ("1 min", "s", 60.0),  # the table's own
])  # fmt: skip
def test_si_prefixes(text, expected, si):
    if expected is None:  # (no ampere in problem files: an unknown unit, the prefixes named)
        with pytest.raises(UnitError, match=r"unknown unit 'A'.*with a prefix n, u, m, k, M"):
            to_si(text, "N m")
        return
    assert to_si(text, expected) == pytest.approx(si, rel=1e-15)


def test_a_prefixed_hertz_is_refused_for_an_angle_rate_too():
    with pytest.raises(UnitError, match=r"ambiguous.*\(1000 rev/s = 6283.19 rad/s\)"):
        to_si("1 kHz", "rad/s")


def test_hertz_is_refused_for_an_angle_rate():
    # rad is dimensionless, so Hz (1/s) has the dimension of rad/s: 10 Hz would have passed as
    # 10 rad/s, where 10 revolutions per second are 20 pi rad/s
    assert to_si("1 rev/s", "rad/s") == pytest.approx(2 * math.pi, rel=1e-15)
    with pytest.raises(UnitError, match="ambiguous.*rad/s, rpm or rev/s.*62.8319 rad/s"):
        to_si("10 Hz", "rad/s")
    with pytest.raises(UnitError, match="ambiguous"):
        to_si("2 rad Hz", "rad/s")
    with pytest.raises(ProblemFileError, match="initial_state.dbeta.*ambiguous"):
        load_problem(ROOT / "problems" / "standing.yaml", ["initial_state.dbeta=10 Hz"])


def test_an_integer_beyond_a_float_is_an_input_error_everywhere(tmp_path):
    # YAML reads 400 nines as a Python int, and float() of it raises OverflowError
    huge = "9" * 400
    with pytest.raises(UnitError, match="an integer of 400 digits is too large"):
        to_si(int(huge), "s")
    assert to_si(10**308, "s") == 1e308
    text = (ROOT / "problems" / "standing.yaml").read_text()
    path = tmp_path / "huge.yaml"
    path.write_text(text.replace("horizon: 5 s", f"horizon: {huge}", 1))
    with pytest.raises(ProblemFileError, match="simulation.horizon: an integer of 400 digits"):
        load_problem(path)
    with pytest.raises(ProblemFileError, match="--set parameters.k: an integer of 400 digits"):
        load_problem(ROOT / "problems" / "standing.yaml", [f"parameters.k={huge}"])


def test_set_overrides_and_unknown_case():
    good = ROOT / "tests" / "data" / "good_minimal.yaml"
    pf = load_problem(good, ["controllers.wheel.k_p=55", "parameters.K_drag=1e-4"])
    p = pf.case(None)
    assert p.controllers["wheel"]["k_p"] == 55
    assert p.parameters["K_drag"] == 1e-4
    with pytest.raises(ProblemFileError, match="no case"):
        pf.case("nope")
    with pytest.raises(ProblemFileError, match="key.path=value"):
        load_problem(good, ["nonsense"])
    with pytest.raises(ProblemFileError, match="controllers.wheel.k_x"):
        load_problem(good, ["controllers.wheel.k_x=1"])


def test_missing_file():
    with pytest.raises(ProblemFileError, match="no such file"):
        load_problem(ROOT / "problems" / "does_not_exist.yaml")


def test_stiff_modes():
    good = ROOT / "tests" / "data" / "good_minimal.yaml"
    assert load_problem(good).case(None).simulation.stiff_modes == ()
    p = load_problem(good, ["simulation.stiff_modes=[stance, stance]"]).case(None)
    assert p.simulation.stiff_modes == ("stance",)
    assert load_problem(good, ["simulation.stiff_modes=stance"]).case(
        None
    ).simulation.stiff_modes == ("stance",)
    with pytest.raises(
        ProblemFileError, match=r"simulation\.stiff_modes.*'stanse' is not a mode.*flight, stance"
    ):
        load_problem(good, ["simulation.stiff_modes=[stanse]"])
    with pytest.raises(ProblemFileError, match=r"simulation\.stiff_modes.*list of mode names"):
        load_problem(good, ["simulation.stiff_modes=3"])


def test_an_initial_state_beyond_the_state_limit_is_refused():
    with pytest.raises(ProblemFileError, match="initial_state.dbeta: 2e.06 is beyond simulation"):
        load_problem(ROOT / "problems" / "standing.yaml", ["initial_state.dbeta=2e6"])
    # a limit given higher lets it run; the wheel's angle only accumulates and is not bounded
    load_problem(ROOT / "problems" / "standing.yaml",
                 ["initial_state.dbeta=2e6", "simulation.state_limit=1e7"])  # fmt: skip
    load_problem(ROOT / "problems" / "standing.yaml", ["initial_state.beta=2e6"])


def test_a_parenthesised_denominator_is_the_same_unit():
    assert to_si("100 N m/(rad s)", "N m/rad s") == 100.0
    assert to_si("100 N m/rad s", "N m/(rad s)") == 100.0
    assert to_si("2 1/(W)", "1/W") == 2.0
    for bad in ("1 N (m)/s", "1 (N m)/s", "1 N m/(rad s"):
        with pytest.raises(UnitError, match="parentheses"):
            to_si(bad, "N/s")


def test_criterion_weights_take_their_units():
    from hopper_opt.tune import parse_tune_of

    path = ROOT / "problems" / "locomotion.yaml"
    sets = ["tune.criterion.w_alpha=3 1/deg^2", "tune.criterion.w_drag=0.1 1/W"]
    spec = parse_tune_of(load_problem(path, sets), str(path), sets)
    assert spec.w_alpha == pytest.approx(3 * (180 / math.pi) ** 2, rel=1e-15)
    assert spec.w_drag == 0.1
    with pytest.raises(ProblemFileError, match="1/W"):
        bad = ["tune.criterion.w_drag=0.1 1/J"]
        parse_tune_of(load_problem(path, bad), str(path), bad)
