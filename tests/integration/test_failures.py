"""Failures at run time: each with a stated reason, its own exit code, the partial logs
kept, and no result file that could pass for a good one.

| failure | how it is provoked here | exit |
|---|---|---|
| fall | standing, a spring of 50 N/m under 4 kg | 3 |
| chattering | standing, k = 1e13 N/m: the leg rings at ~1 MHz in flight, apex after apex | 5 |
| integrator failure | reltol = abstol = 1e-30: erk's 100000 steps do not reach 1 ms | 6 |
| divergence | pendulum, a positive wheel-speed feedback k_w: the state grows beyond simulation.state_limit, or to Inf within one integrator call | 3 |
| tuning not converged | IPOPT's max_iter 2 on the one-stride locomotion tuning | 4 |
| Ctrl-C | KeyboardInterrupt inside the simulation (in-process), SIGINT (child process) | 130 |
| SIGTERM | as Ctrl-C (child process: a tuning, a simulation) | 143 |

A stopped simulation keeps trajectory.csv and events.csv up to the stop, writes
metrics.json with "ok": false and the stop_reason, prints one line on stderr naming
the case and the reason, and draws no thesis figure from the stopped case (an older
one is removed).  A failed tuning keeps ipopt.log and tune.json ("ok": false, the
reason) and leaves no tuned.yaml (an older one is removed).
"""

from __future__ import annotations

import csv
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import linux_proc
import pytest

import hopper_opt.cli as cli
from hopper_opt import errors
from hopper_opt.cli import main
from hopper_opt.errors import (
    EXIT_CHATTERING,
    EXIT_INTEGRATOR,
    EXIT_INTERRUPTED,
    EXIT_STOPPED,
    EXIT_TERMINATED,
    EXIT_TUNING,
)
from hopper_opt.figures import THESIS_FIGURES

ROOT = Path(__file__).resolve().parents[2]
STANDING = ROOT / "problems" / "standing.yaml"
PENDULUM = ROOT / "problems" / "pendulum.yaml"


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _stale_thesis_figures(out: Path, problem: str, case: str) -> list[Path]:
    """Fake figures of an earlier good run that involve ``case``."""
    paths = [out / s.file for s in THESIS_FIGURES.get(problem, ()) if case in s.cases]
    assert paths, f"{problem} has no thesis figure with {case}"
    out.mkdir(parents=True, exist_ok=True)
    for p in paths:
        p.write_bytes(b"stale")
    return paths


def _stopped_case(out: Path, case: str, horizon: float, prefix: str, figures=True) -> dict:
    """The common checks of a stopped simulation's folder; returns metrics.json."""
    folder = out / case
    m = json.loads((folder / "metrics.json").read_text())
    assert m["ok"] is False
    assert m["stop_reason"].startswith(prefix), m["stop_reason"]
    assert m["t_final"] < horizon
    rows = _rows(folder / "trajectory.csv")  # the partial log
    assert float(rows[0]["t"]) == 0.0 and float(rows[-1]["t"]) == pytest.approx(m["t_final"])
    assert len(rows) >= 2
    assert (folder / "events.csv").exists()
    assert (folder / "overview.png").exists() == figures  # its title holds the stop reason
    assert not list(out.rglob("*.tmp")) and not list(out.rglob(".*.png"))
    return m


def _one_error_line(err: str, case: str, reason: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, err
    assert case in lines[0] and reason in lines[0] and '"ok": false' in lines[0], lines[0]
    assert "Traceback" not in err


def _simulate(out: Path, *sets: str, case: str = "reaction_wheel") -> int:
    args = ["simulate", str(STANDING), "--case", case, "--out", str(out), "--quiet"]
    for s in sets:
        args += ["--set", s]
    return main(args)


def test_fall(tmp_path, capfd):
    out = tmp_path / "out"
    stale = _stale_thesis_figures(out, "standing", "reaction_wheel")
    code = _simulate(out, "parameters.k=50")
    assert code == EXIT_STOPPED == 3
    m = _stopped_case(out, "reaction_wheel", 5.0, "fall")
    events = _rows(out / "reaction_wheel" / "events.csv")
    assert events[-1]["event"].startswith("fall_")
    assert float(events[-1]["t"]) == pytest.approx(m["t_final"])
    _one_error_line(capfd.readouterr().err, "standing/reaction_wheel", "fall")
    assert not any(p.exists() for p in stale)  # no thesis figure of a fallen robot


def test_chattering(tmp_path, capfd):
    # a leg spring this stiff rings at ~1 MHz against the toe mass in flight: the body's
    # vertical velocity falls through zero (an apex) every half period
    out = tmp_path / "out"
    code = _simulate(out, "parameters.k=1e13", "simulation.horizon=0.5")
    assert code == EXIT_CHATTERING == 5
    m = _stopped_case(out, "reaction_wheel", 0.5, "chattering")
    events = _rows(out / "reaction_wheel" / "events.csv")
    assert len(events) == 20  # chatter_events
    assert float(events[-1]["t"]) - float(events[0]["t"]) < 0.02  # within chatter_window
    assert m["t_final"] == pytest.approx(float(events[-1]["t"]))
    _one_error_line(capfd.readouterr().err, "standing/reaction_wheel", "chattering")


def test_integrator_failure(tmp_path, capfd):
    out = tmp_path / "out"
    stale = _stale_thesis_figures(out, "standing", "reaction_wheel")
    # a leg spring 1e7 times stiffer at the tightest tolerance allowed: the explicit pair cannot
    # cross one output interval of the toe's oscillation within its step budget.  With 10 ms
    # output intervals the budget runs out in the first one (at t ~ 1e-4 s, after a few of the
    # body's fast flight apexes); with the problem's 1 ms it would take 225 intervals of
    # nearly 100000 steps each, two minutes.
    code = _simulate(out, "simulation.reltol=1e-14", "simulation.abstol=1e-14",
                     "simulation.horizon=0.5", "parameters.k=1e11",
                     "simulation.dt=0.01")  # fmt: skip
    assert code == EXIT_INTEGRATOR == 6
    folder = out / "reaction_wheel"
    m = json.loads((folder / "metrics.json").read_text())
    assert m["ok"] is False and m["stop_reason"].startswith("integrator failure at t = ")
    # the reason says why, not only CasADi's "Evaluation failed"
    assert "100000 steps" in m["stop_reason"], m["stop_reason"]
    rows = _rows(folder / "trajectory.csv")
    t_fail = float(m["stop_reason"].split("t = ")[1].split(" s")[0])
    assert (
        1 < len(rows) < 500 and float(rows[-1]["t"]) <= t_fail + 1e-12
    )  # the rows up to the failure
    _one_error_line(capfd.readouterr().err, "standing/reaction_wheel", "integrator failure")
    assert not any(p.exists() for p in stale)


def _diverging_pendulum(out: Path, k_w: float, *sets: str) -> int:
    """The pendulum with the wheel-speed law and k_w > 0: the loop (2.17) feeds the wheel speed
    back positively at the rate ~k_w / I_rw (50 1/s at k_w = 0.01), so the state grows."""
    args = ["simulate", str(PENDULUM), "--case", "pd_wheel_speed", "--out", str(out), "--quiet",
            "--set", f"controllers.pendulum.k_w={k_w}"]  # fmt: skip
    for s in sets:
        args += ["--set", s]
    return main(args)


def _diverged_at(m: dict) -> tuple[float, str, float]:
    """(time, state name, |value|) of a 'diverged by t = T s: |name| = V > L ...' reason."""
    head, rest = m["stop_reason"].split(": |", 1)
    name, value = rest.split("| = ", 1)
    return float(head.split("t = ")[1].split(" s")[0]), name, float(value.split(" >")[0])


def test_diverging_run_stops_at_the_state_limit(tmp_path, capfd):
    # before the limit existed, this run "reached its horizon" with |dbeta| ~ 5e112 rad/s and
    # counted as a good point of a sweep
    out = tmp_path / "out"
    assert _diverging_pendulum(out, 0.01) == EXIT_STOPPED
    m = _stopped_case(out, "pd_wheel_speed", 10.0, "diverged by t = ")
    t_stop, name, value = _diverged_at(m)
    assert name in ("dtheta", "dbeta") and value > 1e6  # the rates: the angles only accumulate
    rows = _rows(out / "pd_wheel_speed" / "trajectory.csv")
    mech = [[abs(float(r[k])) for k in ("dtheta", "dbeta")] for r in rows]
    assert max(max(r) for r in mech) <= 1e6  # every row kept is within the limit ...
    assert float(rows[-1]["t"]) == pytest.approx(t_stop - 1e-3)  # ... up to the row before
    err = capfd.readouterr().err
    _one_error_line(err, "pendulum/pd_wheel_speed", "diverged")
    assert "CasADi" not in err
    # the growth is exponential, dbeta ~ exp(lambda t): a limit 1000x higher is reached
    # ln(1000) / lambda later, lambda measured on the rows of the first run
    dbeta = [abs(float(r["dbeta"])) for r in rows[-101:]]
    lam = (math.log(dbeta[-1]) - math.log(dbeta[0])) / 0.1
    out2 = tmp_path / "out2"
    assert _diverging_pendulum(out2, 0.01, "simulation.state_limit=1e9") == EXIT_STOPPED
    t2, name2, _ = _diverged_at(json.loads((out2 / "pd_wheel_speed" / "metrics.json").read_text()))
    assert name2 == name
    assert t2 - t_stop == pytest.approx(math.log(1000) / lam, abs=2e-3)


def test_a_wheel_spinning_steadily_is_no_divergence(tmp_path):
    # balanced, the wheel at a steady ~3260 rad/s for 600 s: its angle passes 1e6 rad at
    # ~306 s, which is no sign of an unstable loop (the angle only accumulates)
    out = tmp_path / "out"
    args = ["simulate", str(PENDULUM), "--case", "pd", "--out", str(out), "--quiet",
            "--set", "simulation.horizon=600", "--set", "simulation.dt=0.01",
            "--set", "initial_state.dbeta=2000", "--set", "outputs.figures=false"]  # fmt: skip
    assert main(args) == 0
    m = json.loads((out / "pd" / "metrics.json").read_text())
    assert m["ok"] and m["t_final"] == 600.0 and abs(m["alpha_final"]) < 1e-9
    assert m["dbeta_final"] > 3000 and 600 * 3000 > 1e6


@pytest.mark.parametrize("compiled", ["true", "false"])
def test_non_finite_right_hand_side_is_a_divergence_and_says_so_once(tmp_path, capfd, compiled):
    # k_w = 1: ~5000 1/s, Inf within the first 0.1 s integrator call.  CasADi's integrator warns
    # once per rejected step ("Inf detected"): before, hundreds of those lines reached stderr
    out = tmp_path / "out"
    assert _diverging_pendulum(out, 1, f"simulation.compile={compiled}") == EXIT_STOPPED
    m = json.loads((out / "pd_wheel_speed" / "metrics.json").read_text())
    assert m["ok"] is False
    assert m["stop_reason"].startswith("diverged between t = 0 s and 0.1 s"), m["stop_reason"]
    err = capfd.readouterr().err
    _one_error_line(err, "pendulum/pd_wheel_speed", "non-finite")
    assert "CasADi" not in err and "WARNING" not in err


def test_first_stop_gives_the_exit_code_and_every_case_is_written(tmp_path, capfd):
    out = tmp_path / "out"
    # both cases fall; the command goes on to the second case
    code = main(["simulate", str(STANDING), "--out", str(out), "--quiet",
                 "--set", "parameters.k=50"])  # fmt: skip
    assert code == EXIT_STOPPED
    for case in ("reaction_wheel", "no_wheel_control"):
        _stopped_case(out, case, 5.0, "fall")
    assert not list(out.glob("*.png"))  # no thesis figure at all
    assert len([ln for ln in capfd.readouterr().err.splitlines() if ln.startswith("error:")]) == 2


def test_tuning_at_its_iteration_limit(tmp_path, capfd, short_locomotion):
    prob = short_locomotion(ipopt={"max_iter": 2})
    out = tmp_path / "tune"
    out.mkdir()
    (out / "tuned.yaml").write_text("# an older, good tuning\n")
    code = main(["tune", str(prob), "--out", str(out), "--quiet"])
    assert code == EXIT_TUNING == 4
    err = capfd.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("CasADi - ")]
    assert len(lines) == 1 and lines[0].startswith("error: tuning failed"), err
    assert "Maximum_Iterations_Exceeded" in lines[0] and "Traceback" not in err
    rep = json.loads((out / "tune.json").read_text())
    assert rep["ok"] is False and rep["status"] == "Maximum_Iterations_Exceeded"
    assert rep["iterations"] == 2 and "Maximum_Iterations_Exceeded" in rep["message"]
    log = (out / "ipopt.log").read_text()  # the solver's log is kept
    assert "Maximum Number of Iterations Exceeded" in log
    assert not (out / "tuned.yaml").exists()  # nothing that could be taken for a result


def test_ctrl_c_inside_the_simulation(tmp_path, capfd, monkeypatch):
    """KeyboardInterrupt at the first event of the first case (as Ctrl-C would raise it):
    the simulator returns what it has, the CLI writes it and ends the command with 130
    (the second case is not started)."""

    def interrupting(args, label, horizon):
        def show(t, strides):
            raise KeyboardInterrupt

        return show

    monkeypatch.setattr(cli, "_progress_printer", interrupting)
    out = tmp_path / "out"
    code = main(["simulate", str(STANDING), "--out", str(out), "--quiet"])
    assert code == EXIT_INTERRUPTED == 130
    m = _stopped_case(out, "reaction_wheel", 5.0, "interrupted at t = ")
    assert m["events"] == 1  # stopped right after the first event
    assert not (out / "no_wheel_control").exists()
    err = capfd.readouterr().err
    _one_error_line(err, "standing/reaction_wheel", "interrupted")
    assert err.strip().endswith("interrupted")


def test_sigint_handler_restored_after_a_run():
    """The simulator takes SIGINT over only while it runs (simulate.SigintFlag)."""
    before = signal.getsignal(signal.SIGINT)
    assert _simulate_quietly() == 0
    assert signal.getsignal(signal.SIGINT) is before


def _simulate_quietly() -> int:
    from hopper_opt.problem import load_problem
    from hopper_opt.runner import simulate_problem

    prob = load_problem(STANDING, ["simulation.horizon=0.05"]).case("reaction_wheel")
    return 0 if simulate_problem(prob).ok else 1


def _run_on_a_pty_and_interrupt(
    cmd: list[str],
    ready: bytes,
    children: list[int] | None = None,
    wait_for_children: int = 0,
    delay: float = 0.0,
    sig: int = signal.SIGINT,
) -> tuple[int, str]:
    """Run cmd with stdout on a pseudo-terminal, send SIGINT (or ``sig``) once ``ready`` is
    printed; the exit code and stderr.  With wait_for_children, cmd runs in a process group of its
    own and SIGINT goes to the whole group, as a terminal's Ctrl-C does, as soon as cmd
    has that many child processes (which are put in ``children``), and ``delay`` s later."""
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdout=slave, stderr=subprocess.PIPE, text=True,
                            start_new_session=wait_for_children > 0)  # fmt: skip
    os.close(slave)
    seen, t0 = b"", time.monotonic()
    try:
        while ready not in seen and time.monotonic() - t0 < 120:
            seen += os.read(master, 1024)
        assert ready in seen, seen
        while (
            len(linux_proc.children(proc.pid)) < wait_for_children and time.monotonic() - t0 < 120
        ):
            time.sleep(0.05)
        time.sleep(delay)
        if children is not None:
            children.extend(linux_proc.children(proc.pid))
        if wait_for_children:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        while proc.poll() is None and time.monotonic() - t0 < 180:  # keep the pty drained
            if select.select([master], [], [], 0.1)[0]:
                try:
                    os.read(master, 4096)
                except OSError:  # the child closed its end
                    break
        err = proc.communicate(timeout=60)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    return proc.returncode, err


@pytest.mark.skipif(os.name != "posix", reason="needs a pseudo-terminal and SIGINT")
def test_sigint_to_a_tuning(tmp_path, short_locomotion):
    """A real SIGINT while IPOPT iterates (its live line on a pty) ends ``hopper-opt tune``
    as interrupted (130), at once and with nothing written.

    Regression: the KeyboardInterrupt was raised inside CasADi's iteration callback,
    IPOPT ended with NonIpopt_Exception_Thrown, and the command went on to re-simulate
    and reported a failed tuning (exit 4) with its tune.json.
    """
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "hopper_opt.cli",
        "tune",
        str(short_locomotion()),
        "--out",
        str(out),
    ]
    t0 = time.monotonic()
    code, err = _run_on_a_pty_and_interrupt(cmd, b"iter ")
    assert code == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and err.strip().endswith("interrupted")
    assert not (out / "tune.json").exists() and not (out / "tuned.yaml").exists()
    # IPOPT's log up to the interrupt is kept apart, where it cannot pass for a tuning's
    assert "note: the interrupted tuning's IPOPT logs are in" in err
    assert (out / "interrupted" / "ipopt.log").stat().st_size > 0
    assert not (out / "ipopt.log").exists()
    assert time.monotonic() - t0 < 100


@pytest.mark.skipif(os.name != "posix", reason="needs a pseudo-terminal and SIGTERM")
def test_sigterm_to_a_tuning_is_an_interrupt(tmp_path, short_locomotion):
    """SIGTERM (a batch system's time limit) while IPOPT iterates ends ``hopper-opt tune`` as
    Ctrl-C does, with exit 143: the earlier tuning in the folder put back as it was, the
    interrupted run's IPOPT log kept apart.  (Python's default would end the process where
    it stands, the earlier tuning left set aside in previous/.)"""
    out = tmp_path / "out"
    out.mkdir()
    earlier = {name: f"the earlier tuning's {name}\n" for name in ("tuned.yaml", "tune.json")}
    for name, text in earlier.items():
        (out / name).write_text(text)
    cmd = [sys.executable, "-m", "hopper_opt.cli", "tune", str(short_locomotion()),
           "--out", str(out)]  # fmt: skip
    code, err = _run_on_a_pty_and_interrupt(cmd, b"iter ", sig=signal.SIGTERM)
    assert code == EXIT_TERMINATED == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and err.strip().endswith("terminated")
    assert {n: (out / n).read_text() for n in earlier} == earlier
    assert not (out / "previous").exists()
    assert (out / "interrupted" / "ipopt.log").stat().st_size > 0


def _signal_lost_inside(sig: int = signal.SIGTERM) -> None:
    """sig to this process, its KeyboardInterrupt swallowed as CasADi can swallow it."""
    try:
        os.kill(os.getpid(), sig)
        time.sleep(2)  # the handler runs here
    except KeyboardInterrupt:
        pass


@pytest.mark.parametrize("sig, code, said", [(signal.SIGTERM, EXIT_TERMINATED, "terminated"),
                                             (signal.SIGINT, EXIT_INTERRUPTED, "interrupted")])  # fmt: skip
@pytest.mark.parametrize("then", ["returns", "fails"])
def test_a_signal_lost_inside_a_command_still_ends_it_as_interrupted(
    then, sig, code, said, monkeypatch, capsys
):
    def command(args):
        _signal_lost_inside(sig)
        if then == "fails":  # the error the lost interrupt made (a CVODES right-hand side)
            raise RuntimeError('CVode returned "CV_RHSFUNC_FAIL"')
        return 0

    monkeypatch.setattr(cli, "cmd_show", command)
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    assert main(["show", str(STANDING)]) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().endswith(said)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    assert errors.stop_signal() is None


def test_a_tuning_failing_after_a_sigterm_puts_the_earlier_one_back(
    tmp_path, short_locomotion, monkeypatch, capsys
):
    # the set-up's or the report's CasADi calls can turn SIGTERM's KeyboardInterrupt into
    # another error: the tuning still ends as interrupted, the earlier one as it was
    import hopper_opt.tune as T

    out = tmp_path / "out"
    out.mkdir()
    earlier = {name: f"the earlier tuning's {name}\n" for name in ("tuned.yaml", "tune.json")}
    for name, text in earlier.items():
        (out / name).write_text(text)

    def tune_and_write(args, pf, spec, path, outdir, sets):
        (outdir / "ipopt.log").write_text("iterations up to the signal\n")
        (outdir / "tune.json").write_text("{}")  # half a tuning
        _signal_lost_inside()
        raise RuntimeError('CVode returned "CV_RHSFUNC_FAIL"')

    monkeypatch.setattr(T, "_tune_and_write", tune_and_write)
    assert main(["tune", str(short_locomotion()), "--out", str(out)]) == EXIT_TERMINATED
    assert capsys.readouterr().err.strip().endswith("terminated")
    assert {n: (out / n).read_text() for n in earlier} == earlier
    assert not (out / "previous").exists()
    assert (out / "interrupted" / "ipopt.log").read_text() == "iterations up to the signal\n"


@linux_proc.needs_proc
def test_sigint_to_a_tuning_with_starts_in_processes(tmp_path, short_locomotion):
    """Ctrl-C (SIGINT to the process group) as the worker processes of the starts start:
    interrupted (130), nothing written, no worker's traceback, none left running.

    Regression: a worker that got the SIGINT while still starting up (before it ignores
    SIGINT) died with "Fatal Python error" and tracebacks on stderr (3 runs in 9, SIGINT
    up to 0.5 s after the workers appeared; tests/unit/test_workers.py checks the cause,
    SIGINT ignored from the workers' first instant, deterministically)."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hopper_opt.cli", "tune", str(short_locomotion()),
           "--out", str(out), "--set", "tune.starts=2", "--jobs", "2"]  # fmt: skip
    workers: list[int] = []
    code, err = _run_on_a_pty_and_interrupt(cmd, b"start 2/2: ", workers, 2, 0.2)
    assert code == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and "Fatal" not in err, err
    assert err.strip().endswith("interrupted")
    assert not (out / "tune.json").exists() and not (out / "tuned.yaml").exists()
    assert len(workers) >= 2
    t0 = time.monotonic()
    while any(linux_proc.alive(p) for p in workers) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    assert not any(linux_proc.alive(p) for p in workers)


@pytest.mark.skipif(os.name != "posix", reason="needs a pseudo-terminal and SIGINT")
def test_sigint_to_the_command(tmp_path):
    """A real SIGINT to ``hopper-opt simulate`` once it reports progress (on a pty).

    Regression: before simulate.SigintFlag, about 1 run in 4 ignored the SIGINT (it
    was raised inside CasADi's wrapper and lost: exit 0 after the whole horizon) or
    reported it as "integrator failure ... You have: '(Function,str:np.array(float))'"
    (exit 6).
    """
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hopper_opt.cli", "simulate", str(ROOT / "problems/locomotion.yaml"),
           "--case", "drag_pid", "--out", str(out), "--set", "simulation.horizon=600",
           "--set", "outputs.figures=false"]  # fmt: skip
    code, err = _run_on_a_pty_and_interrupt(cmd, b"t = ")  # the progress line: it runs
    assert code == EXIT_INTERRUPTED, err
    assert "Traceback" not in err and err.strip().endswith("interrupted")
    m = _stopped_case(out, "drag_pid", 600.0, "interrupted at t = ", figures=False)
    assert m["t_final"] > 0


@pytest.mark.skipif(os.name != "posix", reason="needs a pseudo-terminal and SIGTERM")
def test_sigterm_to_a_simulation_is_an_interrupt(tmp_path):
    """SIGTERM while ``hopper-opt simulate`` runs: the run stops as on Ctrl-C, its partial
    case written and marked interrupted, exit 143."""
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "hopper_opt.cli", "simulate", str(ROOT / "problems/locomotion.yaml"),
           "--case", "drag_pid", "--out", str(out), "--set", "simulation.horizon=600",
           "--set", "outputs.figures=false"]  # fmt: skip
    code, err = _run_on_a_pty_and_interrupt(cmd, b"t = ", sig=signal.SIGTERM)
    assert code == EXIT_TERMINATED, err
    assert "Traceback" not in err and err.strip().endswith("terminated")
    m = _stopped_case(out, "drag_pid", 600.0, "interrupted at t = ", figures=False)
    assert m["t_final"] > 0


@pytest.mark.parametrize("how", ["error", "run"])
def test_ctrl_c_inside_the_stability_analysis_is_an_interrupt_and_prints_nothing(
    how, monkeypatch, capsys
):
    # Ctrl-C inside CVODES comes back as an integrator failure, CasADi printing the failing
    # function's inputs first; inside a stride's simulation as an "interrupted" run: both
    # are an interrupt, with nothing of CasADi's printed (before: 14-127 lines of inputs,
    # or "error: the stride did not reach the next apex: interrupted at t = ...")
    from hopper_opt import stability
    from hopper_opt.problem import load_problem

    prob = load_problem(ROOT / "problems" / "locomotion.yaml").cases["drag_pid"]
    if how == "error":

        def chain(self, key, Dx, Dp):
            def cut(*args):
                sys.stderr.write("rhs failed: KeyboardInterrupt\nInput 0 (x0): [0.25, ...]\n")
                raise RuntimeError("Error in Function::call for 'stride_chain': KeyboardInterrupt")

            return cut

        monkeypatch.setattr(stability.ReturnMap, "_chain", chain)
    else:
        real = stability.Simulator.run

        def run(self, *args, **kwargs):
            res = real(self, *args, **kwargs)
            if kwargs.get("on_start") is None:  # a stride's run (the case's own ran first)
                res.stop_reason = "interrupted at t = 0.1 s"
            return res

        monkeypatch.setattr(stability.Simulator, "run", run)
    capsys.readouterr()
    with pytest.raises(KeyboardInterrupt):
        stability.analyse(prob)
    assert capsys.readouterr().err == ""


def test_what_the_analysis_prints_is_kept_unless_interrupted(capsys):
    from hopper_opt.errors import stderr_unless_interrupted

    with stderr_unless_interrupted():
        sys.stderr.write("a warning\n")
    with pytest.raises(ValueError), stderr_unless_interrupted():
        sys.stderr.write("before the error\n")
        raise ValueError
    assert capsys.readouterr().err == "a warning\nbefore the error\n"


def test_a_ctrl_c_outside_a_command_is_not_recorded():
    # a Ctrl-C of an API call (a notebook's simulation) is that call's: left recorded, it
    # would turn a later real failure into an interrupt (errors.stop_signal)
    from hopper_opt.simulate import SigintFlag

    flag = SigintFlag()
    try:
        flag._handler(signal.SIGINT, None)
        assert flag.raised and errors.stop_signal() is None
    finally:
        flag.restore()
