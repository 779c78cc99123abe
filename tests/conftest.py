"""Suite-wide set-up.

* Numba's kernels are compiled once, in the controlling process, before the xdist workers
  start: they then load them from numba's on-disk cache instead of each compiling them in the
  middle of its first tests (a fresh clone has no cache; compiling under load took long
  enough to make the first real-time tests of a worker miss their deadlines).
* Tests marked ``slow`` (tens of seconds each: the soak, the browser tests, closed-loop
  suites) are collected first, so the two workers start them early and the suite does not
  end with one worker running a long test alone.
"""

from __future__ import annotations

import os
import time


def _warm_numba() -> float:
    from dataclasses import replace

    from console.gnc import slam
    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    t0 = time.perf_counter()
    # a short closed-loop run with a moving obstacle: planner, DW, map processing, the
    # LIDAR's ray caster and the tracker, with the argument types the tests use
    sc = load_scenario("thesis-7.5.1-crossing")
    run_scenario(replace(sc, time_limit_s=4.0), seed=0)
    slam.warmup()
    from console.gnc import planner

    planner.warmup()  # the weighted (re-planning) A* kernel too, into numba's on-disk cache
    return time.perf_counter() - t0


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: a test of tens of seconds; scheduled first (tests/conftest.py)")
    if not hasattr(config, "workerinput") and not os.environ.get("USV_TEST_NO_WARMUP"):
        config._usv_warmup_s = _warm_numba()


def pytest_report_header(config):
    s = getattr(config, "_usv_warmup_s", None)
    return None if s is None else f"numba kernels compiled or loaded in {s:.1f} s"


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable
