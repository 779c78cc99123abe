"""Suite-wide set-up.

* Numba's kernels are compiled once, by the controlling process (two child processes side
  by side), before the xdist workers start: they then load them from numba's on-disk cache
  instead of each compiling them in the middle of its first tests (a fresh clone has no
  cache; compiling under load took long enough to make the first real-time tests of a worker
  miss their deadlines).
* Tests marked ``slow`` (tens of seconds each: the soak, the browser tests, closed-loop
  suites) are collected first, so the two workers start them early and the suite does not
  end with one worker running a long test alone.
"""

from __future__ import annotations

import os
import time

import pytest


# Two groups of about the same compile time on an empty cache (CPU seconds measured on the
# 2-core EPYC, session 16: 53 and 50 s): a short closed-loop run with a moving obstacle
# (planner 32, DW, map processing, the LIDAR's ray caster, tracker, observers, vessel: ~46 s)
# plus the rest of the 32-neighbour A* (~5 s), and the frontier search (~6 s), the other A*
# neighbourhoods (~10 s each) and the SLAM front ends (Hector ~8 s, corr ~15 s).  Each runs in its own process, at once, into numba's on-disk
# cache; the workers then load from it.
_WARM_GROUPS = (
    "from dataclasses import replace\n"
    "from console.apps.runner import run_scenario\n"
    "from console.missions.scenario import load_scenario\n"
    "from console.gnc import planner\n"
    "sc = load_scenario('thesis-7.5.1-crossing')\n"
    "run_scenario(replace(sc, time_limit_s=4.0), seed=0)\n"
    "planner.warmup(32)\n",
    "from console.gnc import explore, planner, slam, slam_corr\n"
    "explore.warmup()\n"
    "planner.warmup(8)\n"
    "planner.warmup(16)\n"
    "slam.warmup()\n"
    "slam_corr.warmup()\n",
)


def _warm_numba() -> float:
    """Compile numba's kernels into its on-disk cache, the groups side by side in their own
    processes (about half the time of one process on two cores); a group that fails stops
    the session with its error."""
    import subprocess
    import sys
    from pathlib import Path

    t0 = time.perf_counter()
    root = Path(__file__).resolve().parent.parent
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=root, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for code in _WARM_GROUPS]
    for p, code in zip(procs, _WARM_GROUPS):
        out, _ = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"numba warm-up failed (exit {p.returncode}):\n{code}\n"
                               f"{out[-3000:]}")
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


@pytest.fixture(scope="session")
def carmen_slam_cli(tmp_path_factory):
    """``usv-console slam LOG --report ...`` with the default settings on a whole public
    CARMEN log, run once per log and worker: the ATE goal (tests/test_slam_corr.py) and the
    command's outputs (tests/test_carmen.py) are checked on the same run (both files are in
    the ``slam_corr`` xdist group, so one worker runs them). Returns
    ``run(name) -> (exit status, report, output folder)``."""
    import argparse
    import json

    from _helpers import data_file

    runs: dict = {}

    def run(name: str):
        if name not in runs:
            from console.apps.slam_offline import add_parser, main

            log = data_file("carmen", name)  # skips when the public data is absent
            out = tmp_path_factory.mktemp(name.split("-")[0])
            p = argparse.ArgumentParser()
            add_parser(p.add_subparsers(dest="command"))
            args = p.parse_args(["slam", str(log), "--map-out", str(out / "map" / "log"),
                                 "--poses-out", str(out / "poses.csv"),
                                 "--report", str(out / "report.json")])
            rc = main(args)
            rep = json.loads((out / "report.json").read_text()) if rc == 0 else {}
            runs[name] = (rc, rep, out)
        return runs[name]

    return run
