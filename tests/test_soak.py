"""Soak test (issue 10 item 4): many consecutive missions in one long-lived console runtime,
simulated time as fast as possible, random goals and random static and moving obstacles from
a seeded generator. No run may collide, every mission must end (goal reached, or no path),
and memory must stay flat after a warm-up.

Memory is measured at every mission boundary (after a full garbage collection) in two ways:
the number of blocks held by Python's allocator (``sys.getallocatedblocks``, free to read)
over every mission, and the bytes ``tracemalloc`` traces over a window of missions
(tracemalloc slows the loop about five-fold, so the test traces only its last missions; the
long run traces them all).

The test runs a short soak (< 60 s, blocks only). The longer runs of docs/reliability.md are::

    python tests/test_soak.py --missions 300 --seed 1 --trace-from 1000   # blocks only, fast
    python tests/test_soak.py --missions 60 --seed 2 --trace-from 3       # tracemalloc
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
import tracemalloc

import numpy as np
import pytest

from console.live.runtime import CommandError, ConsoleRuntime

BASIN = (1.2, 23.3, 1.0, 5.4)
"""Where goals go: the open MC-lab basin (x 0..24.5, y 0..6.4 m) minus a margin [m]."""
MISSION_LIMIT_S = 300.0
"""A mission that has not ended after min(this, 60 s + 3 × the straight-line time) counts as
"time_limit" (stuck; the planner's business, reported)."""
NO_PATH_GIVE_UP_S = 20.0


def _free_point(rng, rt, avoid, min_d: float) -> np.ndarray | None:
    for _ in range(200):
        p = np.array([rng.uniform(BASIN[0], BASIN[1]), rng.uniform(BASIN[2], BASIN[3])])
        if all(np.hypot(*(p - q)) >= min_d for q in avoid):
            return p
    return None


def _add_obstacles(rng, rt, start: np.ndarray, goal: np.ndarray, duration_s: float) -> list[int]:
    """0-3 obstacles near the straight line start -> goal, away from both ends; movers slow
    and on tracks that stay away from the start and the goal for the whole mission."""
    ids = []
    seg = goal - start
    length = float(np.hypot(*seg))
    if length < 4.0:
        return ids
    for _ in range(int(rng.integers(0, 4))):
        s = rng.uniform(1.8 / length, 1.0 - 1.8 / length)
        off = rng.normal(0.0, 0.4) * np.array([-seg[1], seg[0]]) / length
        c = start + s * seg + off
        # at least ~0.9 m of water to the side walls: no pockets the vessel cannot leave
        if not (BASIN[0] <= c[0] <= BASIN[1] and 1.2 <= c[1] <= 5.2):
            continue
        moving = rng.random() < 0.35
        kw: dict = {"virtual": False, "center": (float(c[0]), float(c[1])), "name": "soak"}
        if moving:
            speed = rng.uniform(0.03, 0.08)
            ang = rng.uniform(0, 2 * np.pi)
            v = speed * np.array([np.cos(ang), np.sin(ang)])
            # the track over the mission must keep clear of both ends
            ts = np.linspace(0.0, duration_s, 60)
            track = c[None, :] + ts[:, None] * v[None, :]
            if min(np.min(np.hypot(*(track - start).T)), np.min(np.hypot(*(track - goal).T))) < 1.8:
                continue
            kw.update(kind="circle", radius=float(rng.uniform(0.12, 0.22)),
                      velocity=(float(v[0]), float(v[1])))
        elif rng.random() < 0.5:
            kw.update(kind="circle", radius=float(rng.uniform(0.1, 0.3)))
        else:
            kw.update(kind="box", size=(float(rng.uniform(0.2, 0.6)), float(rng.uniform(0.2, 0.6))),
                      heading_rad=float(rng.uniform(0, np.pi)))
        try:
            ids.append(rt.add_obstacle(**kw))
        except CommandError:
            pass
    return ids


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096 / 1e6
    except OSError:  # not Linux
        return math.nan


def _slope(v: list[float]) -> float:
    return float(np.polyfit(np.arange(len(v)), np.asarray(v, float), 1)[0]) if len(v) >= 4 else 0.0


def soak(missions: int, seed: int = 0, *, warmup: int = 3, trace_from: int | None = None,
         max_dist_m: float = 30.0, verbose: bool = False) -> dict:
    """Run ``warmup`` + ``missions`` consecutive missions (goals at most ``max_dist_m``
    away); tracemalloc runs from mission ``trace_from`` (counted after the warm-up) on.
    Returns the figures."""
    rng = np.random.default_rng(seed)
    rt = ConsoleRuntime("open-water", speed=0, seed=seed, autostart=False)
    results: list[dict] = []
    mem: list[int] = []
    blocks: list[int] = []
    rss: list[float] = []
    wall0 = time.perf_counter()
    live: list[list[int]] = []
    try:
        for k in range(missions + warmup):
            if trace_from is not None and k == warmup + trace_from:
                gc.collect()
                tracemalloc.start()
            nav = rt.stack.nav
            start = nav.eta[:2].copy() if nav is not None and nav.valid else \
                np.asarray(rt.scenario.start[:2], float)
            avoid = [start] + [np.asarray(o.center) for o in rt.snapshot().obstacles]
            goal = _free_point(rng, rt, avoid, 1.5)
            while goal is not None and not 3.0 <= np.hypot(*(goal - start)) <= max_dist_m:
                goal = _free_point(rng, rt, avoid, 1.5)
            if goal is None:
                continue
            # the obstacles of two missions ago go; new ones come
            if len(live) >= 2:
                for oid in live.pop(0):
                    rt.remove_obstacle(oid)
            dist = float(np.hypot(*(goal - start)))
            live.append(_add_obstacles(rng, rt, start, goal, 3.0 * dist / 0.2 + 30.0))
            try:
                rt.set_goal(float(goal[0]), float(goal[1]))
            except CommandError:  # the goal fell into a new obstacle
                continue
            t0 = rt.clock.now()
            no_path_since = None
            outcome = "time_limit"
            limit = min(MISSION_LIMIT_S, 60.0 + 3.0 * dist / rt.config.los.speed_mps)
            while rt.clock.now() - t0 < limit:
                rt._tick()
                st = rt.stack
                if rt.backend.collided:
                    outcome = "collided"
                    break
                if st.mode.value == "reached":
                    outcome = "reached"
                    break
                if st.mode.value == "no_path":
                    no_path_since = rt.clock.now() if no_path_since is None else no_path_since
                    if rt.clock.now() - no_path_since > NO_PATH_GIVE_UP_S:
                        outcome = "no_path"
                        break
                else:
                    no_path_since = None
            r = {"k": k, "outcome": outcome, "sim_s": round(rt.clock.now() - t0, 2),
                 "dist_m": round(dist, 2), "obstacles": len(rt.live.obstacles),
                 "min_clearance_m": round(float(rt.backend.min_clearance_m), 3)}
            if k >= warmup:
                results.append(r)
                gc.collect()
                blocks.append(sys.getallocatedblocks())
                rss.append(_rss_mb())
                if tracemalloc.is_tracing():
                    mem.append(tracemalloc.get_traced_memory()[0])
            if verbose:
                print(json.dumps(r) + (f" blocks {blocks[-1]} rss {rss[-1]:.1f} MB" if blocks else "")
                      + (f" traced {mem[-1] / 1e6:.3f} MB" if mem else ""), flush=True)
            if outcome == "collided":
                break
        wall = time.perf_counter() - wall0
    finally:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
        rt.shutdown()
    outcomes = [r["outcome"] for r in results]
    sim_s = float(rt.clock.now())
    out = {
        "missions": len(results),
        "reached": outcomes.count("reached"),
        "no_path": outcomes.count("no_path"),
        "time_limit": outcomes.count("time_limit"),
        "collided": outcomes.count("collided") + int(bool(rt.backend.collided)
                                                    and "collided" not in outcomes),
        "sim_hours": round(sim_s / 3600.0, 3),
        "wall_s": round(wall, 1),
        "min_clearance_m": round(float(rt.backend.min_clearance_m), 3),
        "safety": {k: v for k, v in rt.loop.safety.status().items()
                   if k in ("stops", "slows", "invalid_commands", "watchdog_trips")},
        "events": len(rt.stack.events),
    }
    if blocks:
        half = max(1, len(blocks) // 2)
        out["blocks"] = {"first": blocks[0], "last": blocks[-1], "max": max(blocks),
                         "growth_per_mission": round(_slope(blocks), 1),
                         "second_half_growth_per_mission": round(_slope(blocks[half:]), 1)}
        out["rss_mb"] = {"first": round(rss[0], 1), "last": round(rss[-1], 1),
                         "max": round(max(rss), 1)}
    if mem:
        out["traced_mb"] = {"missions": len(mem), "first": round(mem[0] / 1e6, 3),
                            "last": round(mem[-1] / 1e6, 3), "max": round(max(mem) / 1e6, 3),
                            "growth_kb_per_mission": round(_slope(mem) / 1e3, 2)}
    out["results"] = results
    return out


@pytest.mark.slow
def test_soak_many_missions_no_collision_memory_flat():
    # blocks only (free to read): tracemalloc slows the loop five-fold, so the traced soak
    # is the long run of docs/reliability.md (`--trace-from 3`)
    r = soak(missions=10, seed=3, warmup=2, trace_from=None, max_dist_m=6.0)
    summary = {k: v for k, v in r.items() if k != "results"}
    print("\nsoak: " + json.dumps(summary))
    assert r["collided"] == 0, r["results"]
    assert r["missions"] >= 9
    assert r["time_limit"] <= 1, r["results"]  # a stuck planner is reported, not a failure here
    assert r["reached"] >= 0.8 * r["missions"], r["results"]
    assert r["min_clearance_m"] > 0.0
    # flat: no steady growth of Python objects (the events of a mission are ~10 blocks)
    assert abs(r["blocks"]["second_half_growth_per_mission"]) < 200, r["blocks"]
    assert r["blocks"]["last"] - r["blocks"]["first"] < 5000, r["blocks"]


if __name__ == "__main__":  # the long run for docs/reliability.md
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--missions", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--trace-from", type=int, default=3,
                    help="start tracemalloc at this mission (after the warm-up)")
    ap.add_argument("--max-dist", type=float, default=30.0)
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args()
    res = soak(a.missions, a.seed, trace_from=a.trace_from, max_dist_m=a.max_dist,
               verbose=a.verbose)
    print(json.dumps({k: v for k, v in res.items() if k != "results"}, indent=1))
    assert math.isfinite(res["sim_hours"])
