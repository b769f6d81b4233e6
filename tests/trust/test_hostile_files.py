"""Hostile problem files through the command line (tests/data/hostile/).

tests/data/bad/ (tests/unit/test_problem.py) holds the plain mistakes; these are the
ones an adversary or an accident produces: wrong-sign hip gains, a horizon over the
limit given with a unit in a case, a case holding cases, a gait law without its
targets, a sliding stance toe, a leg over twice rho_0, Latin-1 text, an empty file,
YAML bombs, and what this file found (marked xfail: loader bugs in hopper_opt/problem.py
and units.py, reported to the lead with a patch; strict, so a fix shows up here).

Each must give exit code 2, exactly one line on stderr naming the file, the key path
and what is expected, no traceback, and write nothing (the output folder must not
exist afterwards).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from hopper_opt.cli import main
from hopper_opt.errors import ProblemFileError
from hopper_opt.problem import load_problem

ROOT = Path(__file__).resolve().parents[2]
HOSTILE = ROOT / "tests" / "data" / "hostile"

# file -> what the one stderr line must contain (key path, what is expected)
EXPECTED = {
    "hip_negative_gain": ("controllers.hip.k_d", ">= 0"),
    "huge_horizon_in_case": ("cases.long.simulation.horizon", "600 s"),
    "case_with_empty_cases": ("cases.a.cases", "may override only"),
    "gait_without_targets": ("controllers.gait", "apex_height"),
    "stance_toe_moving": ("initial_state.dy_t", "toe at rest"),
    "leg_too_long": ("initial_state", "twice rho_0"),
    "not_utf8": ("not_utf8.yaml", "utf-8"),
    "empty": ("empty.yaml", "mapping"),
    # rejected today because its anchors end in description (not a text); the proposed
    # loader rejects it for its expanded size
    "yaml_bomb": ("yaml_bomb.yaml", ""),
    "yaml_recursive_alias": ("yaml_recursive_alias.yaml", ""),
    "yaml_bomb_merge": ("yaml_bomb_merge.yaml", ""),
    "control_character": ("control_character.yaml", "YAML"),
    "bad_timestamp": ("bad_timestamp.yaml", "YAML"),
    "int_tag_not_int": ("int_tag_not_int.yaml", "YAML"),
    "unit_exponent_overflow": ("parameters.rho_0", "exponent"),
    "dt_underflow": ("simulation.dt", "rows"),
    "dt_tiny": ("simulation.dt", "rows"),
    "window_huge": ("simulation.window", "100000"),
}

FILES = sorted(HOSTILE.glob("*.yaml"))


def test_every_hostile_file_has_an_expectation():
    assert {p.stem for p in FILES} == set(EXPECTED)


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_hostile_file_rejected_by_cli(path, tmp_path, capfd):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    code = main(["simulate", str(path), "--out", str(out)])
    elapsed = time.perf_counter() - t0
    captured = capfd.readouterr()
    err = captured.err
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"error: {path}"), line
    where, what = EXPECTED[path.stem]
    assert where in line and what.lower() in line.lower(), line
    assert "Traceback" not in err + captured.out
    assert not out.exists()
    assert elapsed < 5.0, elapsed  # rejected, not expanded or simulated


@pytest.mark.parametrize("name", ["dt_tiny", "window_huge"])
def test_unbounded_simulation_settings_rejected_on_load(name):
    path = HOSTILE / f"{name}.yaml"
    with pytest.raises(ProblemFileError) as e:
        load_problem(path)
    where, what = EXPECTED[name]
    assert where in str(e.value) and what in str(e.value)


def test_merge_bomb_rejected_quickly(tmp_path):
    """In a child process, killed after 5 s (the case merge would walk 2^40 paths)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hopper_opt.cli", "simulate",
           str(HOSTILE / "yaml_bomb_merge.yaml"), "--out", str(out)]  # fmt: skip
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=5, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail("not rejected within 5 s")
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()


def test_console_script_rejects_latin1_without_traceback(tmp_path):
    """The installed entry point, not only main(): exit 2, one line, nothing written."""
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "hopper_opt.cli", "simulate",
                        str(HOSTILE / "not_utf8.yaml"), "--out", str(out)],
                       capture_output=True, text=True, timeout=60, check=False)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()] and "Traceback" not in r.stderr
    assert "not_utf8.yaml" in r.stderr
    assert not out.exists()
