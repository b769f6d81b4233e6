"""The local worker pool of `sweep` and of a multi-start `tune` (hopper_opt.workers)."""

from __future__ import annotations

import math
import os

import pytest

from hopper_opt.errors import HopperOptError
from hopper_opt.workers import default_jobs, run_pool


def test_results_reach_the_parent_by_their_index():
    got: dict[int, float] = {}
    run_pool(2, [(math.sqrt, float(v)) for v in (4, 9, 16)], got.__setitem__, HopperOptError("x"))
    assert got == {0: 2.0, 1: 3.0, 2: 4.0}


def test_an_error_of_a_call_is_raised_in_the_parent_as_it_was():
    with pytest.raises(ValueError, match="math domain error"):
        run_pool(1, [(math.sqrt, -1.0)], lambda i, r: None, HopperOptError("x"))


def test_a_worker_that_dies_is_the_given_error():
    with pytest.raises(HopperOptError, match="a worker died"):
        run_pool(1, [(os._exit, 3)], lambda i, r: None, HopperOptError("a worker died"))


def test_default_jobs_is_at_least_one():
    assert default_jobs() >= 1
