"""What the commands leave behind, read and print: a case folder holds one run's outputs
only, a result folder with a broken metrics.json is refused, and output cut short by a
closed pipe ends the command quietly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hopper_opt import cli
from hopper_opt.cli import main

ROOT = Path(__file__).resolve().parents[2]
STANDING = ROOT / "problems" / "standing.yaml"
LOCOMOTION = ROOT / "problems" / "locomotion.yaml"


def _simulate(problem: Path, case: str, out: Path, *sets: str) -> int:
    args = ["simulate", str(problem), "--case", case, "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    return main(args)


# ------------------------------------------------------------------ one run per case folder


def test_a_case_folder_keeps_no_file_of_an_earlier_run(tmp_path, capsys):
    folder = tmp_path / "reaction_wheel"
    assert _simulate(STANDING, "reaction_wheel", tmp_path, "simulation.horizon=0.05") == 0
    assert main(["animate", str(folder), "--quiet"]) == 0
    assert {"trajectory.csv", "overview.png", "animation.gif"} <= {p.name for p in folder.iterdir()}
    (folder / "notes.txt").write_text("mine\n")  # a user's files are not the run's
    (folder / "stability").mkdir()
    (folder / "stability" / "stability.json").write_text("{}\n")

    assert _simulate(STANDING, "reaction_wheel", tmp_path, "simulation.horizon=0.1",
                     "outputs.trajectory=false", "outputs.figures=false") == 0  # fmt: skip
    names = {p.name for p in folder.iterdir()}
    assert names == {"events.csv", "metrics.json", "notes.txt", "stability"}, names
    assert (folder / "notes.txt").read_text() == "mine\n"
    assert (folder / "stability" / "stability.json").exists()
    assert not list(folder.glob(".*")), "no temporary file is left"
    capsys.readouterr()
    assert main(["animate", str(folder), "--quiet"]) == 2  # nothing stale to animate
    assert "trajectory.csv: no such file" in capsys.readouterr().err


def test_a_run_without_strides_removes_the_strides_of_an_earlier_one(tmp_path):
    folder = tmp_path / "drag_pid"
    assert _simulate(LOCOMOTION, "drag_pid", tmp_path, "simulation.horizon=0.6") == 0
    assert (folder / "strides.csv").exists()
    assert _simulate(LOCOMOTION, "drag_pid", tmp_path, "simulation.horizon=0.6",
                     "parameters.m_b=100") == 3  # falls before its first apex  # fmt: skip
    assert not (folder / "strides.csv").exists()
    assert {"trajectory.csv", "events.csv", "metrics.json", "overview.png"} <= {
        p.name for p in folder.iterdir()
    }


def test_writing_cut_short_leaves_no_file_of_the_earlier_run(tmp_path, capsys, monkeypatch):
    # Ctrl-C while a case folder is written: the earlier run's files are gone before the
    # first new one is written, so the folder holds part of this run, without metrics.json
    folder = tmp_path / "drag_pid"
    assert _simulate(LOCOMOTION, "drag_pid", tmp_path, "simulation.horizon=0.6") == 0
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    from hopper_opt import figures

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(figures, "case_figures", interrupted)  # after the CSV files
    capsys.readouterr()
    assert _simulate(LOCOMOTION, "drag_pid", tmp_path, "simulation.horizon=0.6",
                     "parameters.K_drag=8e-4") == 130  # fmt: skip
    err = capsys.readouterr().err
    assert f"{folder} is incomplete (no metrics.json)" in err
    after = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert set(after) == {"trajectory.csv", "events.csv", "strides.csv"}
    assert all(after[n] != before[n] for n in ("trajectory.csv", "strides.csv"))  # the new run's


def test_a_folder_with_an_output_name_is_not_removed(tmp_path):
    folder = tmp_path / "reaction_wheel"
    (folder / "overview.png").mkdir(parents=True)  # not a file the project wrote
    assert _simulate(STANDING, "reaction_wheel", tmp_path, "simulation.horizon=0.05",
                     "outputs.figures=false") == 0  # fmt: skip
    assert (folder / "overview.png").is_dir() and (folder / "metrics.json").is_file()


# ------------------------------------------------------------------ animate's metrics.json


@pytest.fixture(scope="module")
def standing_case(tmp_path_factory):
    out = tmp_path_factory.mktemp("animate")
    assert _simulate(STANDING, "reaction_wheel", out, "simulation.horizon=0.05",
                     "outputs.figures=false") == 0  # fmt: skip
    return out / "reaction_wheel"


def _copy(case: Path, to: Path, metrics: str | None) -> Path:
    to.mkdir()
    for name in ("trajectory.csv", "events.csv"):
        (to / name).write_bytes((case / name).read_bytes())
    if metrics is not None:
        (to / "metrics.json").write_text(metrics)
    return to


@pytest.mark.parametrize("metrics, says", [
    ('{"case": "reaction_wheel",\n  "ok": tru', "line 2, column 9: is not valid JSON (Expecting value)"),
    ("", "line 1, column 1: is not valid JSON (Expecting value)"),
    ("[1, 2]", "expected a JSON object (the metrics of a case), not a list"),
    ('{"parameters": [0.2]}', "parameters: expected an object of the case's values"),
    ('{"parameters": {"b_l": "wide"}}', "parameters.b_l: expected a drawing size in m (a positive number), not 'wide'"),
    ('{"parameters": {"r_rw": -0.05}}', "parameters.r_rw: expected a drawing size in m"),
    ('{"b_w": NaN}', "b_w: expected a drawing size in m"),
], ids=["truncated", "empty", "list", "parameters", "text", "negative", "nan"])  # fmt: skip
def test_animate_refuses_a_metrics_json_it_cannot_use(standing_case, tmp_path, capsys, metrics,
                                                      says):  # fmt: skip
    folder = _copy(standing_case, tmp_path / "case", metrics)
    assert main(["animate", str(folder), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {folder / 'metrics.json'}: {says}"), err
    assert not (folder / "animation.gif").exists()


def test_animate_without_metrics_json_draws_with_the_default_sizes(standing_case, tmp_path):
    folder = _copy(standing_case, tmp_path / "case", None)
    assert main(["animate", str(folder), "--quiet"]) == 0
    assert (folder / "animation.gif").stat().st_size > 0


def test_animate_reads_the_sizes_of_a_good_metrics_json(standing_case, tmp_path):
    from hopper_opt.animate import _sizes

    given = json.loads((standing_case / "metrics.json").read_text())["parameters"]
    sizes = _sizes(standing_case, "monopod", 0.2)
    assert sizes == {k: given[k] for k in ("b_l", "b_w", "r_rw")}, sizes
    folder = _copy(standing_case, tmp_path / "case", '{"parameters": {"b_l": 0.3, "r_rw": 1}}')
    assert _sizes(folder, "monopod", 0.2) == {"b_l": 0.3, "b_w": 0.2 * 0.2, "r_rw": 1.0}


# ------------------------------------------------------------------ a closed pipe


@pytest.mark.parametrize("args", [["show", str(STANDING), "--json"], ["show", str(STANDING)]],
                         ids=["json", "table"])  # fmt: skip
def test_a_reader_that_stops_reading_ends_the_command_quietly(args):
    """As `hopper-opt show PROBLEM --json | head -1`, with the pipe closed before the
    first write: no traceback, and the exit status of a command killed by SIGPIPE."""
    code = "import sys; from hopper_opt.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert proc.wait(timeout=120) == 141, err
    assert err == "", err


def test_a_broken_pipe_in_any_command_is_its_exit_status(monkeypatch, capsys):
    def write_to_a_closed_pipe(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "cmd_show", write_to_a_closed_pipe)  # the parser takes it
    assert main(["show", str(STANDING)]) == cli.EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""


def test_a_broken_pipe_that_is_not_stdout_is_not_hidden():
    """A BrokenPipeError from another pipe (a worker's, a cluster's) while stdout is
    open is an error of its own, not a reader that stopped reading."""
    code = ("import sys, hopper_opt.cli as cli\n"
            "def boom(args): raise BrokenPipeError(32, 'a worker went away')\n"
            "cli.cmd_show = boom\n"
            "sys.exit(cli.main(sys.argv[1:]))\n")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code, "show", str(STANDING)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode not in (0, cli.EXIT_BROKEN_PIPE)
    assert "a worker went away" in proc.stderr
