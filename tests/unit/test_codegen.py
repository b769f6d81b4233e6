"""The compiled mode integrators against the interpreted ones, and the compile cache.

Reference: CasADi's own (interpreted) evaluation of the same integrators.  The
generated C performs the same operations in the same order, so the two runs
agree to the last bit: grid states, event times and resets alike.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import casadi as ca
import linux_proc
import numpy as np
import pytest

from hopper_opt import codegen, simulate
from hopper_opt.codegen import CompileError, compiled, compiled_all
from hopper_opt.problem import load_problem
from hopper_opt.runner import _system, laws_of, simulate_problem

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
needs_cc = pytest.mark.skipif(codegen.c_compiler() is None, reason="no C compiler")


def _case(file: str, case: str, **sim):
    prob = load_problem(PROBLEMS / file).cases[case]
    return dataclasses.replace(prob, simulation=dataclasses.replace(prob.simulation, **sim))


def _toy() -> ca.Function:
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    return ca.Function("toy_square", [x, p], [p * x * x])


@needs_cc
@pytest.mark.parametrize(
    ("file", "case", "sim"),
    [
        ("locomotion.yaml", "drag_pid", {"horizon": 1.5}),  # gait planner, every guard
        ("standing.yaml", "reaction_wheel", {"horizon": 1.0, "stiff_modes": ("stance",)}),
    ],
)
def test_compiled_run_is_the_interpreted_run_bit_for_bit(file, case, sim):
    runs = [simulate_problem(_case(file, case, compile=c, **sim)).run for c in (False, True)]
    interp, comp = runs
    assert interp.ok and comp.ok
    assert len(interp.events) == len(comp.events) > 0
    np.testing.assert_array_equal(interp.t, comp.t)
    np.testing.assert_array_equal(interp.X, comp.X)
    assert [e.t for e in interp.events] == [e.t for e in comp.events]
    # the outputs (torques, forces) by compiled C and by CasADi's interpreter: the same bits
    assert comp.compile_outputs and not interp.compile_outputs
    np.testing.assert_array_equal(interp.evaluate_outputs(), comp.evaluate_outputs())
    rows = comp.t > 0.5
    np.testing.assert_array_equal(interp.output("tau_rw", rows), comp.output("tau_rw", rows))


@needs_cc
def test_compiled_simulator_uses_libraries_and_the_option_turns_it_off():
    prob = _case("locomotion.yaml", "drag_pid")
    sim_c = simulate.Simulator(_system(prob.model, laws_of(prob)), simulate.SimulationOptions())
    sim_i = simulate.Simulator(sim_c.system, simulate.SimulationOptions(compile=False))
    assert all(F.class_name() == "External" for F in sim_c.F.values())
    assert all(F.class_name() != "External" for F in sim_i.F.values())


@needs_cc
def test_cache_hit_runs_no_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    f = compiled(_toy())
    assert float(f([2.0, 3.0], 0.5)[1]) == 4.5
    libs = list(tmp_path.iterdir())
    assert len(libs) == 1 and libs[0].suffix == ".so"

    def no_compiler(*args, **kwargs):
        raise AssertionError("the compiler ran on a cache hit")

    monkeypatch.setattr(codegen.subprocess, "Popen", no_compiler)
    g = compiled(_toy())
    assert float(g([1.0, 2.0], 2.0)[0]) == 2.0
    assert list(tmp_path.iterdir()) == libs


def _toys(n: int) -> list[ca.Function]:
    x = ca.SX.sym("x")
    return [ca.Function(f"toy_power_{k}", [x], [x ** (k + 1)]) for k in range(n)]


@needs_cc
def test_several_libraries_compile_side_by_side_at_most_one_per_core(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen.os, "cpu_count", lambda: 2)
    real, live, peak = codegen.subprocess.Popen, [], [0]

    class Counted(real):  # counts the compilers running at once
        def __init__(self, *args, **kwargs):
            live[:] = [p for p in live if p.poll() is None]
            super().__init__(*args, **kwargs)
            live.append(self)
            peak[0] = max(peak[0], len(live))

    monkeypatch.setattr(codegen.subprocess, "Popen", Counted)
    fs = compiled_all(_toys(5) + _toys(1))  # the last one is the first again: one library
    assert [float(f(2.0)) for f in fs] == [2.0, 4.0, 8.0, 16.0, 32.0, 2.0]
    assert len(list(tmp_path.glob("*.so"))) == 5
    assert 1 <= peak[0] <= 2
    assert [p for p in tmp_path.iterdir() if p.suffix != ".so"] == []  # no temporary left


def test_one_failing_library_of_several_is_an_error_and_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    with pytest.raises(CompileError, match="failed on toy_power_0"):
        compiled_all(_toys(3))
    assert list(tmp_path.iterdir()) == []


@linux_proc.needs_proc
def test_an_interrupt_while_waiting_kills_every_compiler_and_its_children(tmp_path, monkeypatch):
    # a compiler driver runs its own programs (cc1, as): an interrupt ends them all, not only
    # the driver, and leaves nothing in the cache
    cache, pids = tmp_path / "cache", tmp_path / "pids"
    pids.mkdir()
    cc = tmp_path / "slow-cc"
    cc.write_text(f'#!/bin/sh\nsleep 60 &\necho $! > "{pids}/$$"\nwait\n')
    cc.chmod(0o755)
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(cache))
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setattr(codegen.os, "cpu_count", lambda: 2)
    started = []

    class Interrupted(subprocess.Popen):  # Ctrl-C while waiting, once every child runs
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(self)

        def communicate(self, *args, **kwargs):
            t0 = time.monotonic()
            while len(list(pids.iterdir())) < len(started) and time.monotonic() - t0 < 20:
                time.sleep(0.02)
            raise KeyboardInterrupt

    monkeypatch.setattr(codegen.subprocess, "Popen", Interrupted)
    with pytest.raises(KeyboardInterrupt):
        compiled_all(_toys(3))
    assert len(started) == 2  # at most one per core
    grandchildren = [int(p.read_text()) for p in pids.iterdir()]
    assert len(grandchildren) == 2
    t0 = time.monotonic()
    while any(map(linux_proc.alive, grandchildren)) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert not any(linux_proc.alive(pid) for pid in grandchildren + [p.pid for p in started])
    assert list(cache.iterdir()) == []


def test_a_damaged_library_in_the_cache_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    compiled(_toy())
    (lib,) = tmp_path.glob("toy_square_*.so")
    lib.write_bytes(b"")  # a truncated file, as a full disk could leave outside this cache
    with pytest.raises(CompileError, match="cannot be loaded.*delete it"):
        compiled(_toy())
    monkeypatch.setattr(codegen, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="simulation.compile: the cached library"):
        (f,) = codegen.compiled_or_interpreted([_toy()], "simulation.compile", "it")
    assert f.class_name() != "External"
    lib.unlink()
    assert compiled(_toy()).class_name() == "External"


def test_one_warning_per_setting_and_cause(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(codegen, "_WARNED", set())
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        for setting in ("simulation.compile", "tune.compile", "simulation.compile"):
            codegen.compiled_or_interpreted([_toy()], setting, "it")
    assert [str(w.message).split(":")[0] for w in seen] == ["simulation.compile", "tune.compile"]


def test_a_failing_compiler_warns_once_whatever_the_function(tmp_path, monkeypatch):
    # its message names the function (which varies); the warning is once per setting and cause
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    monkeypatch.setattr(codegen, "_WARNED", set())
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        for f in _toys(3):
            assert codegen.compiled_or_interpreted([f], "simulation.compile", "it") == [f]
    assert len(seen) == 1 and "false failed on toy_power_0 (1)" in str(seen[0].message)


def test_a_failing_compiler_is_a_clear_error_and_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")  # exits 1 whatever it is given
    with pytest.raises(CompileError, match="failed on toy_square"):
        compiled(_toy())
    assert list(tmp_path.iterdir()) == []


def test_no_compiler_falls_back_to_the_interpreted_integrators(tmp_path, monkeypatch):
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(codegen, "_WARNED", set())
    prob = _case("locomotion.yaml", "drag_pid", horizon=0.5, compile=True, window=37)
    with pytest.warns(RuntimeWarning, match="integrators run interpreted"):
        sim = simulate.Simulator(_system(prob.model, laws_of(prob)), prob.simulation)
    assert all(F.class_name() != "External" for F in sim.F.values())
    assert not any(tmp_path.iterdir())


def test_casadis_event_notice_is_dropped_and_other_output_kept(capsys):
    with simulate._without_event_notice():
        print('CasADi - WARNING("Event support is experimental") [integrator.cpp]', file=sys.stderr)
        print("something else went wrong", file=sys.stderr)
    err = capsys.readouterr().err
    assert simulate.EVENT_NOTICE not in err
    assert "something else went wrong" in err


def test_a_cache_that_cannot_be_written_is_a_clear_error(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("HOPPER_OPT_CACHE", str(blocker / "cache"))
    with pytest.raises(CompileError, match="cannot write the compiled library"):
        compiled(_toy())


def test_the_sweep_removes_build_folders_of_dead_owners_on_this_host_only(tmp_path):
    import fcntl

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a process id that no longer runs
    name = f"{codegen._tmp_prefix(dead.pid)}abc_12"
    stale = tmp_path / name
    live = tmp_path / f"{codegen._tmp_prefix()}live_1"  # this process: still compiling
    other_host = tmp_path / f"tmp-{codegen.socket.gethostname()}-x-{dead.pid}-abc_12"
    # the same host name and a process id not running here, but its lock held: a live owner
    # in another PID namespace
    elsewhere = tmp_path / f"{codegen._tmp_prefix(dead.pid)}other_1"
    no_lock = tmp_path / f"{codegen._tmp_prefix(dead.pid)}new_1"  # its lock not in place yet
    for folder in (stale, live, other_host, elsewhere, no_lock):
        (folder / "0").mkdir(parents=True)
        (folder / "0" / "f.c").write_text("int x;\n")
        if folder is not no_lock:
            (folder / codegen.OWNER_LOCK).write_text("")
    held = os.open(elsewhere / codegen.OWNER_LOCK, os.O_RDWR)
    fcntl.flock(held, fcntl.LOCK_EX)
    (tmp_path / "toy_1234.so").write_text("")
    try:
        assert codegen.sweep_stale(tmp_path) == [stale]
    finally:
        os.close(held)
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {live.name, other_host.name, elsewhere.name, no_lock.name, "toy_1234.so"}


def test_the_sweep_never_raises(tmp_path, monkeypatch):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{codegen._tmp_prefix(dead.pid)}abc_12"
    (stale / "0").mkdir(parents=True)
    (stale / codegen.OWNER_LOCK).write_text("")

    def raced(build):  # another sweep removes the folder meanwhile
        import shutil

        shutil.rmtree(stale)

    monkeypatch.setattr(codegen, "_end_compiler", raced)
    codegen.sweep_stale(tmp_path)
    assert not stale.exists()
    assert codegen.sweep_stale(tmp_path / "no such cache") == []

    def no_home():
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(codegen, "cache_dir", no_home)
    assert codegen.sweep_stale() == []


def test_a_build_folder_holds_its_lock_while_it_compiles(tmp_path, monkeypatch):
    import fcntl

    seen = []
    real = codegen._build_all

    def check(cc, items, tmp, flags):
        fd = os.open(tmp / codegen.OWNER_LOCK, os.O_RDWR)
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held by its owner
        os.close(fd)
        seen.append(tmp.name)
        return real(cc, items, tmp, flags)

    monkeypatch.setenv("HOPPER_OPT_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen, "_build_all", check)
    if codegen.c_compiler() is None:
        pytest.skip("no C compiler")
    compiled(_toy())
    assert len(seen) == 1 and seen[0].startswith(codegen._tmp_prefix())
    assert [p.suffix for p in tmp_path.iterdir()] == [".so"]  # the folder gone after


@linux_proc.needs_proc
def test_a_pool_worker_ended_while_it_compiles_leaves_no_folder_and_no_compiler(tmp_path):
    # stop_pool ends the workers with SIGTERM, which runs none of their clean-up: their
    # parent sweeps what they left, and ends the compilers they had started
    cache, pids = tmp_path / "cache", tmp_path / "pids"
    pids.mkdir()
    cc = tmp_path / "slow-cc"
    cc.write_text(f'#!/bin/sh\nsleep 60 &\necho $! > "{pids}/$$"\nwait\n')
    cc.chmod(0o755)
    script = tmp_path / "pool.py"
    script.write_text(_COMPILING_POOL)
    env = dict(os.environ, HOPPER_OPT_CACHE=str(cache), CC=str(cc))
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.stdout.strip() == "stopped", out.stderr
    drivers = [int(p.name) for p in pids.iterdir()]
    grandchildren = [int(p.read_text()) for p in pids.iterdir()]
    assert len(drivers) == 1
    t0 = time.monotonic()
    while any(map(linux_proc.alive, drivers + grandchildren)) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    assert not any(map(linux_proc.alive, drivers + grandchildren))
    assert list(cache.iterdir()) == []


_COMPILING_POOL = """\
import os, time
from pathlib import Path
import casadi as ca
from hopper_opt import codegen
from hopper_opt.errors import HopperOptError
from hopper_opt.workers import run_pool

def compile_slowly():
    x = ca.SX.sym("x")
    codegen.compiled(ca.Function("slow", [x], [2 * x]))

def fail_while_compiling(cache, pids):
    t0 = time.monotonic()
    while not list(Path(pids).iterdir()) and time.monotonic() - t0 < 60:
        time.sleep(0.05)
    raise ValueError("an error elsewhere")

if __name__ == "__main__":
    try:
        run_pool(2, [(compile_slowly,), (fail_while_compiling, os.environ["HOPPER_OPT_CACHE"],
                 str(Path(os.environ["CC"]).parent / "pids"))], lambda i, r: None,
                 HopperOptError("a worker died"))
    except ValueError:
        print("stopped")
"""
