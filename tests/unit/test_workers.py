"""The local worker pool of `sweep` and of a multi-start `tune` (hopper_opt.workers)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
from linux_proc import alive, children, ignores_sigint, is_spawned_worker, needs_proc

from hopper_opt.errors import HopperOptError, ProblemFileError
from hopper_opt.workers import default_jobs, run_pool


def test_results_reach_the_parent_by_their_index():
    got: dict[int, float] = {}
    run_pool(2, [(math.sqrt, float(v)) for v in (4, 9, 16)], got.__setitem__, HopperOptError("x"))
    assert got == {0: 2.0, 1: 3.0, 2: 4.0}


def test_an_error_of_a_call_is_raised_in_the_parent_as_it_was():
    with pytest.raises(ValueError, match="math domain error"):
        run_pool(1, [(math.sqrt, -1.0)], lambda i, r: None, HopperOptError("x"))


def test_an_error_with_its_own_arguments_reaches_the_parent_whole():
    # ProblemFileError(source, path, expected) is rebuilt from its parts, not reported as a
    # dead worker (its unpickling failed and broke the pool)
    from hopper_opt.problem import load_problem

    with pytest.raises(ProblemFileError, match="no such file") as err:
        run_pool(1, [(load_problem, Path("no/such/problem.yaml"))], lambda i, r: None,
                 HopperOptError("a worker died"))  # fmt: skip
    assert err.value.source.endswith("problem.yaml") and err.value.exit_code == 2


def test_problem_file_errors_pickle():
    import pickle

    e = pickle.loads(pickle.dumps(ProblemFileError("a.yaml", "tune.k_p", "expected a number")))
    assert (e.source, e.path, e.expected) == ("a.yaml", "tune.k_p", "expected a number")
    assert str(e) == "a.yaml: tune.k_p: expected a number"


def test_a_worker_that_dies_is_the_given_error():
    with pytest.raises(HopperOptError, match="a worker died"):
        run_pool(1, [(os._exit, 3)], lambda i, r: None, HopperOptError("a worker died"))


def test_default_jobs_is_at_least_one():
    assert default_jobs() >= 1


@needs_proc
def test_workers_end_when_their_parent_is_killed(tmp_path):
    """A pool's parent killed (SIGKILL: no clean-up of its own) leaves no worker behind."""
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "pool.py"
    path.write_text(_SLEEPING_POOL)
    # (stderr: its resource tracker's note of the semaphores the kill left)
    proc = subprocess.Popen([sys.executable, str(path)], stderr=subprocess.DEVNULL)
    try:
        t0, kids = time.monotonic(), []
        while len(kids) < 2 and time.monotonic() - t0 < 60:
            time.sleep(0.1)
            kids = [p for p in children(proc.pid) if is_spawned_worker(p)]
        assert len(kids) == 2
        time.sleep(1.0)  # the workers are in their tasks
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        t0 = time.monotonic()
        while any(alive(p) for p in kids) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert not any(alive(p) for p in kids)
    finally:
        if proc.poll() is None:
            proc.kill()


@needs_proc
def test_workers_ignore_sigint_from_their_first_instant(tmp_path):
    """A Ctrl-C to the process group must not reach a worker still starting up (before
    its initializer could ignore SIGINT, it died with a traceback): the workers are born
    with SIGINT ignored, as /proc shows the moment they appear."""
    import subprocess
    import sys
    import time

    path = tmp_path / "pool.py"
    path.write_text(_SLEEPING_POOL)
    proc = subprocess.Popen([sys.executable, str(path)], stderr=subprocess.DEVNULL)
    seen: dict[int, bool] = {}
    try:
        t0 = time.monotonic()
        while len(seen) < 2 and time.monotonic() - t0 < 60:
            for k in children(proc.pid):
                if k not in seen and is_spawned_worker(k):
                    seen[k] = ignores_sigint(k)
            time.sleep(0.002)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert len(seen) == 2 and all(seen.values()), seen


_SLEEPING_POOL = (
    "import time\n"
    "from hopper_opt.errors import HopperOptError\n"
    "from hopper_opt.workers import run_pool\n"
    "if __name__ == '__main__':\n"
    "    run_pool(2, [(time.sleep, 60), (time.sleep, 60)], lambda i, r: None,"
    " HopperOptError('x'))\n"
)
