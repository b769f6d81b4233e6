"""hopper-opt command line: simulate, reproduce, tune, compare.

Exit codes (hopper_opt.errors):

* 0 success;
* 2 a bad problem file, tuned file, output folder or bad arguments (one line on
  stderr, nothing computed, nothing written);
* 3 a simulation that did not reach its horizon because the hopper fell, its
  state diverged (``simulation.state_limit``) or an event handler stopped it;
* 4 a tuning that failed (IPOPT not converged, a limit violated, or the
  re-simulation disagreeing: ``tune.json`` says why, no ``tuned.yaml``; an
  earlier tuning in the folder is kept whole in its ``previous/``);
* 5 a simulation stopped by the chattering detector;
* 6 a simulation stopped by an integrator failure;
* 130 interrupted (Ctrl-C);
* 143 terminated (SIGTERM, handled as Ctrl-C).

A simulation that stopped (3, 5, 6, 130, 143) keeps what it computed: the case's
``trajectory.csv`` and ``events.csv`` up to the stop and ``metrics.json`` with
``"ok": false`` and the ``stop_reason``; one line on stderr names the case and
the reason.  The thesis figures of the problem are not drawn from a stopped
case (older ones involving it are removed), and Ctrl-C ends the command after
the interrupted case is written.  When several cases stop, the first stop
gives the exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import sys
from pathlib import Path

from .errors import (
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    HopperOptError,
    ProblemFileError,
    command_running,
    exit_code_for_stop,
    record_stop_signal,
    stop_signal,
)

PROBLEMS_DIR = Path("problems")
SHIPPED = ("pendulum", "standing", "constant_angle", "locomotion")


def _say(args, msg: str) -> None:
    if not getattr(args, "quiet", False):
        print(msg, flush=True)


def _progress_printer(args, label: str, horizon: float):
    if getattr(args, "quiet", False) or getattr(args, "json", False):
        return None
    if not (sys.stdout.isatty() or getattr(args, "progress", False)):
        return None

    def show(t: float, strides: int) -> None:
        print(f"\r  {label}: t = {t:6.3f} / {horizon:g} s, strides {strides}", end="", flush=True)

    return show


def simulate_file(
    path: Path, out: Path | None, case: str | None, sets: list[str] | None, args
) -> int:
    """Simulate the cases of one problem file and write their results."""
    from .figures import problem_figures
    from .problem import load_problem
    from .results import check_out_dir, write_case
    from .runner import simulate_problem

    gains = getattr(args, "gains", None)
    if gains:  # the tuned gains, on the case they were tuned for (and only that one)
        from .tune import derived_folder, load_tuned, read_tuned, sets_text, tuned_on_another_case

        tuned = read_tuned(gains)
        _, pf, case = load_tuned(path, tuned, sets, case)
        quiet = getattr(args, "quiet", False)
        if not quiet and tuned_on_another_case(path, tuned, sets or [], case, tuning=False):
            print(f"note: {gains} was tuned with {sets_text(tuned.sets)}, simulated with "
                  f"{sets_text(sets)}", file=sys.stderr)  # fmt: skip
    else:
        pf = load_problem(path, sets, case=case)
    from .tune import check_tune_section

    check_tune_section(pf, str(path), sets)
    cases = [pf.case(case)] if case is not None else list(pf.cases.values())
    # tuned gains go beside their tuned file (the rest of their tuning is there), not over the
    # empirical results
    default = derived_folder(gains, "simulate") if gains else Path("results") / pf.name
    root = Path(out) if out else default
    check_out_dir(root, "--out" if out else "output folder")  # all before any simulation
    for prob in cases:
        check_out_dir(root / prob.case, "output folder")
    results, code = {}, 0
    for prob in cases:
        prog = _progress_printer(args, prob.case, prob.simulation.horizon)
        res = simulate_problem(prob, progress=prog)
        if prog is not None:  # the progress line: cleared on a terminal, ended in a file
            sys.stdout.write("\r\033[K" if sys.stdout.isatty() else "\n")
        try:
            write_case(res, root / prob.case)
        except KeyboardInterrupt:
            print(f"error: {pf.name}/{prob.case}: interrupted while its results were written: "
                  f"{root / prob.case} is incomplete (no metrics.json); simulate it again",
                  file=sys.stderr)  # fmt: skip
            raise
        results[prob.case] = res
        m = res.metrics
        status = "ok" if res.ok else "STOPPED"
        if getattr(args, "json", False):
            from .results import json_text

            line = json_text({"case": prob.case, "out": str(root / prob.case), **m})
            print(json.dumps(json.loads(line)), flush=True)  # one line per case
        elif not getattr(args, "quiet", False):
            _say(args, f"{pf.name}/{prob.case}: {status} ({m['stop_reason']}), "
                       f"{m['t_final']:.3f} s simulated in {m['wall_time_s']:.3f} s, "
                       f"alpha_final {m['alpha_final']:.3g} rad, dbeta_final {m['dbeta_final']:.4g} rad/s "
                       f"-> {root / prob.case}")  # fmt: skip
        if m.get("clipped_commands") and not getattr(args, "quiet", False):
            g = prob.controllers["gait"]
            print(f"note: {pf.name}/{prob.case}: {m['clipped_commands']} stride commands "
                  "were clipped: the gait planner could not reach its targets (apex height "
                  f"{g['apex_height']:g} m, apex speed {g['apex_speed']:g} m/s) from the apexes of "
                  "the run (strides.csv)", file=sys.stderr)  # fmt: skip
        if not res.ok:
            print(f"error: {pf.name}/{prob.case}: stopped, {m['stop_reason']} (partial results, "
                  f"metrics.json has \"ok\": false) -> {root / prob.case}", file=sys.stderr)  # fmt: skip
            code = code or exit_code_for_stop(m["stop_reason"])
            if code == EXIT_INTERRUPTED:
                break
    stopped = {c for c, r in results.items() if not r.ok}
    if stopped:
        # a thesis figure drawn from a run that stopped could pass for a good one
        from .figures import THESIS_FIGURES

        for spec in THESIS_FIGURES.get(pf.name, ()):
            if stopped & set(spec.cases):
                (root / spec.file).unlink(missing_ok=True)
    elif all(r.problem.outputs.get("figures", True) for r in results.values()):
        problem_figures(pf.name, results, root)
        from .figures import undrawn

        for spec, missing in undrawn(pf.name, set(results)):
            if not getattr(args, "quiet", False):
                kept = " (the one there is left as it was)" if (root / spec.file).exists() else ""
                what = f"case {missing[0]}" if len(missing) == 1 else f"cases {', '.join(missing)}"
                print(f"note: {root / spec.file} not drawn: it also shows {what}, which this "
                      f"command did not simulate{kept}",
                      file=sys.stderr)  # fmt: skip
    if code == EXIT_INTERRUPTED:
        raise KeyboardInterrupt  # the interrupted case is written; end the command (main: 130)
    return code


def cmd_simulate(args) -> int:
    """``hopper-opt simulate``: the cases of one problem file; returns the exit code."""
    return simulate_file(Path(args.problem), args.out, args.case, args.set, args)


def cmd_reproduce(args) -> int:
    """Simulate every shipped problem (problems/*.yaml of the repository's root)."""
    paths = [PROBLEMS_DIR / f"{name}.yaml" for name in SHIPPED]
    found = [p for p in paths if p.is_file()]
    if not found:
        raise ProblemFileError(str(PROBLEMS_DIR), "", f"no shipped problem here ({', '.join(p.name for p in paths)}): "
                               "run hopper-opt reproduce from the repository's root")  # fmt: skip
    for p in paths:
        if p not in found and not getattr(args, "quiet", False):
            print(f"note: {p} is missing; reproducing the others", file=sys.stderr)
    from .problem import load_problem
    from .results import check_out_dir

    for p in found:  # every problem file and output folder checked before the first run
        pf = load_problem(p)
        root = Path(args.out) / p.stem if args.out else Path("results") / pf.name
        check_out_dir(root, "output folder")
        for case in pf.cases:
            check_out_dir(root / case, "output folder")
    code = 0
    for path in found:
        out = Path(args.out) / path.stem if args.out else None
        code = max(code, simulate_file(path, out, None, None, args))
    return code


def _lazy(module: str, function: str):
    """A subcommand implemented in hopper_opt.<module>, imported only when run."""

    def run(args) -> int:
        from importlib import import_module

        return getattr(import_module(f".{module}", __package__), function)(args)

    return run


cmd_tune = _lazy("tune", "run_tune")
cmd_compare = _lazy("tune", "run_compare")
cmd_animate = _lazy("animate", "run_animate")
cmd_fit_drag = _lazy("fit_drag", "run_fit_drag")
cmd_show = _lazy("show", "run_show")
cmd_bench = _lazy("bench", "run_bench")
cmd_stability = _lazy("stability", "run_stability")
cmd_sweep = _lazy("sweep", "run_sweep")


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser: every subcommand and its flags."""
    ap = argparse.ArgumentParser(prog="hopper-opt", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate the cases of a problem file")
    s.add_argument("problem")
    s.add_argument("--out", type=Path, help="output folder (default results/<problem>/)")
    s.add_argument("--case", help="simulate only this case")
    s.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a value, e.g. controllers.wheel.k_p=50 (repeatable)")  # fmt: skip
    s.add_argument("--gains", type=Path,
                   help="a tuned.yaml fragment to apply to the case it was tuned for, which alone is "
                   "simulated (default output: simulate/<case>/ in the tuned file's folder)")  # fmt: skip
    s.add_argument("--quiet", action="store_true")
    s.add_argument(
        "--json", action="store_true", help="one line of metrics JSON per case on stdout"
    )
    s.add_argument(
        "--progress", action="store_true", help="show progress even when stdout is not a terminal"
    )
    s.set_defaults(func=cmd_simulate)
    r = sub.add_parser("reproduce", help="simulate every shipped problem")
    r.add_argument("--out", type=Path)
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--json", action="store_true")
    r.add_argument("--progress", action="store_true")
    r.set_defaults(func=cmd_reproduce)
    t = sub.add_parser("tune", help="tune wheel gains and K_drag with IPOPT")
    t.add_argument("problem")
    t.add_argument("--progress", action="store_true",
                   help="a line per IPOPT iteration even when stdout is not a terminal")  # fmt: skip
    t.add_argument("--case")
    t.add_argument("--out", type=Path)
    t.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a value, e.g. tune.stability.max_spectral_radius=0.6")  # fmt: skip
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--json", action="store_true", help="print tune.json to stdout")
    t.add_argument("--jobs", type=int,
                   help="processes solving the starts at once (tune.starts > 1; default: the "
                        "CPUs; the same answer with any number)")  # fmt: skip
    t.set_defaults(func=cmd_tune)
    c = sub.add_parser("compare", help="simulate empirical and tuned gains side by side")
    c.add_argument("problem")
    c.add_argument("--case")
    c.add_argument("--tuned", type=Path,
                   help="the tuned.yaml (default OUT/tuned.yaml); its case is compared")  # fmt: skip
    c.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a value as for tune (the same overrides compare like with like)")  # fmt: skip
    c.add_argument("--out", type=Path, help="output folder (default the tuned file's folder; "
                   "without --tuned, results/<problem>/tune/)")  # fmt: skip
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_compare)
    a = sub.add_parser("animate", help="a GIF of the hopper from a simulated case folder")
    a.add_argument("result_dir", type=Path)
    a.add_argument("--out", type=Path, help="the GIF (default RESULT_DIR/animation.gif)")
    a.add_argument("--fps", type=int, default=25)
    a.add_argument("--speed", type=float, default=0.5, help="playback speed (1 = real time)")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_animate)
    f = sub.add_parser("fit-drag", help="K_drag from motor current against speed (Sec. 5.5)")
    f.add_argument("data", type=Path)
    f.add_argument(
        "--torque-constant",
        help="the motor's torque constant: a number in N m/A, or with its unit ('36.9 mN m/A'); "
        "else the file's",
    )
    f.add_argument("--out", type=Path)
    f.add_argument("--quiet", action="store_true")
    f.set_defaults(func=cmd_fit_drag)
    w = sub.add_parser("show", help="the resolved problem: every value, its unit and its origin")
    w.add_argument("problem")
    w.add_argument("--case")
    w.add_argument("--set", action="append", metavar="KEY.PATH=VALUE")
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_show)
    b = sub.add_parser(
        "bench", help="benchmarks: simulator vs SciPy, tuner vs black-box search, scaling"
    )
    b.add_argument("--quick", action="store_true", help="a short run (for CI)")
    b.add_argument("--out", type=Path, help="output folder (default results/bench/)")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=cmd_bench)
    st = sub.add_parser(
        "stability",
        help="the apex return map: periodic orbit, Floquet multipliers, exact vs FD Jacobian",
    )
    st.add_argument("problem")
    which = st.add_mutually_exclusive_group()
    which.add_argument("--case", help="the case (default: the tune case, or the only one)")
    which.add_argument("--tuned", type=Path, help="a tuned.yaml: analyse the tuned gains")
    st.add_argument("--set", action="append", metavar="KEY.PATH=VALUE")
    st.add_argument("--out", type=Path,
                    help="output folder (default results/<problem>/<case>/stability/, or with "
                    "--tuned the tuned file's folder's stability/)")  # fmt: skip
    st.add_argument("--quiet", action="store_true")
    st.set_defaults(func=cmd_stability)
    sw = sub.add_parser("sweep", help="a design study: one case simulated (or tuned) over a grid")
    sw.add_argument("problem")
    sw.add_argument("--vary", action="append", required=True, metavar="NAME=LO:HI:N",
                    help="N values from LO to HI (also log:LO:HI:N or V1,V2,...); NAME a short "
                    "name (K_drag, k_p, ...) or a key path; repeatable: the full grid")  # fmt: skip
    sw.add_argument("--case", help="the case (default: tune.case, or the only one)")
    sw.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                    help="a fixed override at every point (repeatable)")  # fmt: skip
    sw.add_argument("--tune", action="store_true", help="tune at each point instead of simulating")
    sw.add_argument("--jobs", type=int, help="local worker processes (default: the CPUs)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="run the points on a Dask cluster (needs dask.distributed)")  # fmt: skip
    sw.add_argument("--omega-max", metavar="SPEED",
                    help="a motor limit on the peak wheel speed for wheel_speed_bounded (default: none, as the thesis)")  # fmt: skip
    sw.add_argument("--out", type=Path, help="output folder (default results/<problem>/sweep/)")
    sw.add_argument("--quiet", action="store_true")
    sw.set_defaults(func=cmd_sweep)
    return ap


# the output of each subcommand given --out: a folder, or (animate) a file
OUT_IS_FILE = {"animate"}
# subcommands whose default output folder does not depend on their input
DEFAULT_OUT = {"bench": Path("results") / "bench", "fit-drag": Path("results") / "fit_drag"}


def check_outputs(args) -> None:
    """Refuse (ProblemFileError, exit 2) an output that cannot be written, before any
    work: --out (or a fixed default) that exists and is not a folder, cannot be
    created or is not writable; for animate, a GIF path that is a folder or lies in
    such a folder.  Outputs named after the problem are checked where it is loaded."""
    from .results import check_out_dir, check_out_file

    out = getattr(args, "out", None)
    if args.command in OUT_IS_FILE:
        folder = Path(args.result_dir)
        if out is not None:
            check_out_file(Path(out))
        elif folder.is_dir():
            check_out_file(folder / "animation.gif", "output")
        return
    if out is not None:
        check_out_dir(Path(out))
    elif args.command in DEFAULT_OUT:
        check_out_dir(DEFAULT_OUT[args.command], "output folder")


# stdout closed by its reader (`hopper-opt show --json | head -1`): the exit status of a
# command killed by SIGPIPE, as 130 is SIGINT's
EXIT_BROKEN_PIPE = 128 + 13


def _stdout_closed() -> bool:
    """Whether stdout is a pipe whose reader has gone (poll reports an error on it).
    Where that cannot be asked (stdout not a file descriptor, no poll), True: a
    BrokenPipeError is then taken to be stdout's."""
    try:
        fd = sys.stdout.fileno()
        poller = select.poll()
    except (AttributeError, OSError, ValueError):
        return True
    poller.register(fd, select.POLLOUT)
    return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))


def _stdout_to_devnull() -> None:
    """Point the stdout file descriptor at /dev/null, so that the interpreter's last
    flush of what is still buffered for the closed pipe does not fail again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a file (captured in a test)
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


class _StopSignals:
    """Ctrl-C (SIGINT) and SIGTERM (a batch system's time limit, ``kill``) for the command's
    duration.  Ctrl-C raises KeyboardInterrupt, as Python's own handler does; SIGTERM calls
    the SIGINT handler of the moment (a simulation's or a solve's flag, else that), so that a
    command stops as it does on Ctrl-C (the interrupted case written, an earlier tuning put
    back, no C compiler left running, no temporary files left).  Either is recorded
    (errors.record_stop_signal): the KeyboardInterrupt can be lost inside CasADi, or turned
    into another error there, and the command then ends as interrupted all the same, with
    exit 130 (Ctrl-C) or 143 (SIGTERM).  A second SIGTERM ends the process at once."""

    def __init__(self) -> None:
        self.previous: dict[int, object] = {}

    def __enter__(self) -> _StopSignals:
        command_running(True)
        for sig, handler in ((signal.SIGINT, self._on_sigint), (signal.SIGTERM, self._on_sigterm)):
            try:
                self.previous[sig] = signal.signal(sig, handler)
            except ValueError:  # not the main thread: the signals as they were
                pass
        return self

    @property
    def received(self) -> str | None:
        return stop_signal()

    def _on_sigint(self, signum, frame) -> None:
        record_stop_signal("SIGINT")
        raise KeyboardInterrupt

    def _on_sigterm(self, signum, frame) -> None:
        record_stop_signal("SIGTERM")
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        on_sigint = signal.getsignal(signal.SIGINT)
        if callable(on_sigint):
            on_sigint(signal.SIGINT, frame)
        else:  # SIGINT ignored or left to the system: Ctrl-C's default
            raise KeyboardInterrupt

    def __exit__(self, *exc) -> None:
        command_running(False)
        for sig, handler in self.previous.items():
            if handler is not None:
                signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Run one command line; returns its exit code (errors.py: 2 input error, 3, 5, 6 a run that
    stopped, 4 a failed tuning, 130 interrupted, 143 terminated)."""
    args = build_parser().parse_args(argv)
    with _StopSignals() as stop:
        try:
            stopped = False
            try:
                check_outputs(args)
                code = int(args.func(args) or 0)
            except HopperOptError as e:
                print(f"error: {e}", file=sys.stderr)
                code = e.exit_code
            except KeyboardInterrupt:
                stopped = True
            except Exception:
                if stop.received is None:  # else an error that the interrupt made inside CasADi
                    raise
            if stopped or stop.received is not None:
                terminated = stop.received == "SIGTERM"
                code = EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
                print("\nterminated" if terminated else "\ninterrupted", file=sys.stderr)
            sys.stdout.flush()  # here rather than at exit, so that a closed pipe is caught below
            return code
        except BrokenPipeError:
            if not _stdout_closed():  # another pipe (a worker's, a cluster's): not for us to hide
                raise
            _stdout_to_devnull()  # the reader of stdout has gone: stop quietly
            return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
