"""Item functions for tests/robots/test_parallel.py, in a module of their own: spawned workers import it, so it
imports nothing heavy (a worker starts in a fraction of a second)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np


def seeded(i: int) -> tuple[int, np.ndarray, int]:
    """A seeded item that finishes in reverse order (early items sleep longest): order must come from the engine."""
    time.sleep(0.02 * (8 - i))
    return i, np.random.default_rng([5, i]).normal(size=4), os.getpid()


def start_cost(_i: int) -> tuple[int, float]:
    """This worker's pid and the CPU time its process has used so far (s): its start-up, imports included."""
    return os.getpid(), time.process_time()


def fails_at_3(i: int) -> int:
    return fails_at(i, 3)


def fails_at(i: int, bad: int) -> int:
    if i == bad:
        raise ValueError(f"bad item {i}")
    return i


def dies_at_2(i: int) -> int:
    if i == 2:
        os._exit(3)  # the worker process vanishes (an OOM kill, a segfault)
    time.sleep(0.05)
    return i


def pid_then_sleep(i: int) -> int:
    """The first two items report their worker's pid once both have started (a barrier of files in the folder
    ``SEAGRASP_TEST_BARRIER``: one worker cannot hold both, so the two pids are the two workers'); the others
    keep their worker busy for 30 s."""
    if i >= 2:
        time.sleep(30)
        return os.getpid()
    folder = os.environ["SEAGRASP_TEST_BARRIER"]
    open(os.path.join(folder, f"started-{i}"), "w").close()
    deadline = time.monotonic() + 120  # s: the other worker may still be starting on a loaded machine
    while not all(os.path.exists(os.path.join(folder, f"started-{k}")) for k in (0, 1)):
        if time.monotonic() > deadline:
            raise TimeoutError("the other worker never started its item")
        time.sleep(0.01)
    return os.getpid()


def closure() -> Callable[[int], int]:
    """A local function: it cannot pickle."""

    def inner(i: int) -> int:
        return i

    return inner


def module_file(_i: int) -> str:
    """The file this module was imported from, in the worker that runs the item."""
    return __file__
