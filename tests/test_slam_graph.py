"""Pose-graph back end with loop closure (console.gnc.slam_graph; issue 20, docs/slam.md)."""

from __future__ import annotations

import argparse
import json
import math
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from console.apps.slam_offline import add_parser, main
from console.config import LidarConfig, SlamConfig
from console.gnc.grid import OccupancyGrid
from console.gnc.slam import warmup
from console.gnc.slam_graph import (
    GraphConfig,
    GraphSLAM,
    GraphSnapshot,
    between,
    compose,
    optimise_snapshot,
)
from console.gnc.trajectory import ate
from sim.lidar import Lidar

gtsam = pytest.importorskip("gtsam", reason="the pose-graph back end needs gtsam")


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warmup()


# ---------------------------------------------------------------------------- synthetic loop
def loop_world() -> OccupancyGrid:
    """26 × 18 m hall with a 14 × 6 m block in the middle (a corridor loop round it) and
    eight 0.3 m posts, so no stretch of the loop is a featureless corridor."""
    d = np.zeros((260, 180), dtype=np.int8)
    d[:2, :] = d[-2:, :] = d[:, :2] = d[:, -2:] = 100
    d[60:200, 60:120] = 100
    for x, y in ((3, 3), (12, 2.5), (22, 4), (23, 13), (13, 14.5), (3, 12), (8, 9.5), (18, 7.5)):
        i, j = int(x / 0.1), int(y / 0.1)
        d[i - 1:i + 2, j - 1:j + 2] = 100
    return OccupancyGrid(d, 0.1, (0.0, 0.0))


def loop_path(step: float = 0.25) -> np.ndarray:
    """Once round the block and 5 m on past the start; the heading turns at most 0.12 rad
    per scan at the corners."""
    wps = np.array([(3, 3), (22, 3), (22, 13.5), (3, 13.5), (3, 3), (8, 3)], dtype=float)
    pts = []
    for a, b in zip(wps[:-1], wps[1:]):
        n = int(np.linalg.norm(b - a) / step)
        pts += [a + (b - a) * k / n for k in range(n)]
    pts = np.array(pts)
    d = np.diff(pts, axis=0, append=2 * pts[-1:] - pts[-2:-1])
    direction = np.arctan2(d[:, 1], d[:, 0])
    psi = np.empty(len(pts))
    psi[0] = direction[0]
    for k in range(1, len(pts)):
        psi[k] = psi[k - 1] + np.clip(math.remainder(direction[k] - psi[k - 1], 2 * math.pi),
                                      -0.12, 0.12)
    return np.column_stack([pts, psi])


class DriftingGraph(GraphSLAM):
    """The real back end fed a drifting front end: every step 1 % too long and 0.0012 rad
    turned to the left (0.3 rad over the loop; the open loop ends 1.7 m off)."""

    def _motion(self, res):
        rel = super()._motion(res)
        return np.array([1.01 * rel[0], 1.01 * rel[1], rel[2] + 0.0012])


def test_loop_closure_corrects_a_simulated_loop_with_injected_drift():
    lid = Lidar(LidarConfig(range_max_m=12.0), static=loop_world())
    truth = loop_path()
    rng = np.random.default_rng(0)
    angles = lid.beam_angles() + lid.cfg.mount_angle_rad
    scans = [lid.scan(p, 0.5 * k, rng) for k, p in enumerate(truth)]
    out = {}
    worker = ThreadPoolExecutor(1, thread_name_prefix="graph-backend")
    ran_on: set[str] = set()

    scans_taken = [0]
    cond = threading.Condition()

    def job(fn, args, at):
        ran_on.add(threading.current_thread().name)
        with cond:  # the job ends only after the front end took a scan past the one that
            # submitted it: a condition, not a race against the optimiser's speed
            cond.wait_for(lambda: scans_taken[0] >= at + 2, timeout=10.0)
        return fn(*args)

    def submit(fn, *args):  # the executor's submit, noting where the job ran
        return worker.submit(job, fn, args, scans_taken[0])

    try:
        for mode in ("open", "inline", "thread"):
            g = GraphConfig() if mode != "open" else GraphConfig(loop_every=10 ** 6)
            slam = DriftingGraph(SlamConfig(), g, initial_pose=truth[0],
                                 submit=submit if mode == "thread" else None)
            for k, r in enumerate(scans):
                slam.update(angles, r, 0.5 * k)
                with cond:
                    scans_taken[0] += 1
                    cond.notify_all()
            with cond:  # the log is over: a job still waiting may end
                scans_taken[0] += 10 ** 6
                cond.notify_all()
            slam.collect(wait=True)
            slam.optimise()
            est = slam.trajectory()
            out[mode] = (ate(est, truth), np.hypot(*(est[-1, :2] - truth[-1, :2])), slam)
    finally:
        worker.shutdown()
    # off the loop thread (issue 20 item 1): the optimisations and the map rebuilds ran on
    # the worker while the front end took scans, and the loop closes as well as inline
    ate_t, end_t, st = out["thread"]
    assert st.stats.background_jobs >= 1 and not st.stats.job_errors
    assert ran_on == {"graph-backend_0"}
    assert max(st.stats.job_lag_scans) >= 1  # scans came in while a job ran
    open_ate, open_end, s0 = out["open"]
    ate1, end1, s1 = out["inline"]
    assert end_t < open_end / 4 and ate_t.rms_m < 0.3, (end_t, ate_t)
    assert s0.stats.accepted == 0 and open_end > 1.2  # the drift is there
    assert s1.stats.accepted >= 4
    # measured (docs/slam.md): end error 1.73 -> 0.27 m, ATE rms 0.76 -> 0.21 m
    assert end1 < open_end / 4
    assert ate1.rms_m < open_ate.rms_m / 2.5 and ate1.rms_m < 0.3
    assert np.all(s1.loop_residuals() < 5.0)  # no closure overruled by the optimiser
    # the map is rebuilt from the corrected poses: the start's post is where it belongs
    m = s1.global_map().map_grid(0)
    i, j = m.world_to_cell(np.array([3.0, 3.0]))
    assert m.data[i - 2:i + 3, j - 2:j + 3].max() > 50


# ---------------------------------------------------------------------------- optimiser
def _square_snapshot(wrong_loop: bool) -> tuple[GraphSnapshot, np.ndarray]:
    """Four 10 m sides, 1 m steps, odometry turning 0.03 rad too far per step; one true
    loop edge end -> start (and optionally a wrong one)."""
    truth = []
    p = np.zeros(3)
    for _side in range(4):
        for _ in range(10):
            truth.append(p.copy())
            p = compose(p, np.array([1.0, 0.0, 0.0]))
        p[2] += math.pi / 2
    truth.append(p.copy())
    truth = np.array(truth)
    meas = [between(truth[i], truth[i + 1]) + np.array([0, 0, 0.03]) for i in range(len(truth) - 1)]
    est = [truth[0]]
    for z in meas:
        est.append(compose(est[-1], z))
    edges = [(i, i + 1) for i in range(len(meas))]
    sig = [(0.1, 0.1, 0.05)] * len(meas)
    robust = [False] * len(meas)
    n = len(truth) - 1
    for i, j in ((0, n), (0, n - 1), (1, n)):  # a confirmed closure: two edges and more
        edges.append((i, j))
        meas.append(between(truth[i], truth[j]))
        sig.append((0.05, 0.05, 0.01))
        robust.append(True)
    if wrong_loop:
        edges.append((5, 25))
        meas.append(np.array([0.5, 0.0, 0.0]))  # "node 25 is next to node 5": false
        sig.append((0.05, 0.05, 0.01))
        robust.append(True)
    snap = GraphSnapshot(np.array(est), np.array(edges), np.array(meas), np.array(sig),
                         np.array(robust), robust_k=GraphConfig().robust_k)
    return snap, truth


def test_optimiser_closes_the_loop_off_thread_and_a_wrong_closure_is_overruled():
    for wrong in (False, True):
        snap, truth = _square_snapshot(wrong)
        before = np.hypot(*(snap.poses[:, :2] - truth[:, :2]).T).max()
        box: dict = {}

        def work(snap=snap, box=box):
            box["p"] = optimise_snapshot(snap)

        th = threading.Thread(target=work)
        th.start()  # the optimisation runs off the calling thread on an immutable snapshot
        th.join(30)
        after = np.hypot(*(box["p"][:, :2] - truth[:, :2]).T).max()
        assert before > 5.0
        assert after < 0.05, (wrong, after)  # measured: 8 mm / 6 mm


def test_apply_moves_later_nodes_rigidly():
    slam = GraphSLAM(SlamConfig(size_m=20.0))
    a = np.linspace(-math.pi, math.pi, 90, endpoint=False)
    for k in range(3):
        slam.update(a, np.full(90, 3.0 + 0.0 * k), 0.1 * k)
    snap = slam.snapshot()
    slam.update(a, np.full(90, 3.0), 0.3)  # a scan arrives while the optimiser runs
    rel = between(slam.poses[2], slam.poses[3])
    shifted = snap.poses + np.array([1.0, -0.5, 0.1])
    slam.apply(snap, shifted)
    np.testing.assert_allclose(slam.poses[2], shifted[2], atol=1e-9)
    np.testing.assert_allclose(between(slam.poses[2], slam.poses[3]), rel, atol=1e-9)
    with pytest.raises(ValueError, match="optimised poses"):
        slam.apply(snap, shifted[:2])
    with pytest.raises(ValueError, match="graph.loop_every"):
        GraphConfig(loop_every=0).check()


# ---------------------------------------------------------------------------- command line
def _args(tmp_path, log, *extra):
    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers(dest="command", required=True))
    return p.parse_args(["slam", str(log), "--map-out", str(tmp_path / "m" / "map"),
                         "--poses-out", str(tmp_path / "p.csv"), *extra])


def _flaser(ranges, t):
    r = " ".join(f"{v:.3f}" for v in ranges)
    return f"FLASER {len(ranges)} {r} 0 0 0 0 0 0 {t} host {t}"


@pytest.mark.xdist_group("slam_corr")  # the default back end's kernels: one worker compiles them
def test_command_writes_png_and_report_and_warns_on_garbage(tmp_path, capsys):
    # 16 scans of random ranges: nothing matches anything; the run completes (exit 0)
    # but the report says unreliable and stderr carries one WARNING line (16, not 40: the
    # corr back end's branch and bound cannot prune on random points, ~0.5 s a scan)
    rng = np.random.default_rng(2)
    log = tmp_path / "noise.log"
    log.write_text("\n".join(_flaser(rng.uniform(1.5, 8.0, 180), 3.0 * k) for k in range(16))
                   + "\n")
    rep_path = tmp_path / "r.json"
    assert main(_args(tmp_path, log, "--report", str(rep_path))) == 0
    err = capsys.readouterr().err
    warn = [ln for ln in err.splitlines() if "WARNING" in ln]
    assert len(warn) == 1 and "unreliable" in warn[0]
    rep = json.loads(rep_path.read_text())
    assert rep["quality"]["reliable"] is False and rep["quality"]["reasons"]
    assert set(rep["match_score"]) >= {"mean", "p5", "p50", "min", "low_fraction"}
    assert set(rep["loop_closures"]) >= {"candidates", "accepted", "overruled"}
    png = (tmp_path / "m" / "map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and b"IHDR" in png[:16] and png.endswith(b"IEND\xaeB`\x82")
    assert (tmp_path / "m" / "map.yaml").exists() and (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("content", [b"", b"\x00\x01garbage\xff\n" * 50, b"\x1f\x8bnot gzip"],
                         ids=["empty", "garbage", "bad-gzip"])
def test_empty_or_garbage_log_is_one_line_and_exit_2(tmp_path, capsys, content):
    log = tmp_path / "bad.log"
    log.write_bytes(content)
    assert main(_args(tmp_path, log)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("usv-console: error:") and "\n" not in err and str(log) in err
    assert not (tmp_path / "m").exists() and not (tmp_path / "p.csv").exists()
    assert main(_args(tmp_path, log, "--first-scan", "-1")) == 2


# ---------------------------------------------------------------------------- in the loop
def test_graph_slam_in_the_loop_and_its_worker_thread_in_the_console():
    """``navigation.slam = "graph"`` (issue 20 item 1): the loop's SLAM step is the pose
    graph, in the world frame from the first scan (its front end redeployed on the known
    map), as close to the truth as the Hector front end alone; headless it optimises in the
    step (deterministic), the console hands the back end to its own worker thread."""
    import dataclasses

    from console.apps.runner import run_scenario
    from console.live.runtime import ConsoleRuntime
    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    sc = dataclasses.replace(sc, time_limit_s=12.0)
    errs, g = {}, None
    for mode in ("hector", "graph"):
        cfg = sc.config.replace(navigation=dataclasses.replace(sc.config.navigation, slam=mode))
        r = run_scenario(sc, seed=0, config=cfg).report
        assert r["slam"]["source"] == mode and r["slam"]["redeployed"]
        errs[mode] = r["source_error_m"]["slam"]
        g = r["slam"].get("graph")
    assert g["nodes"] == errs["graph"]["n"] > 80 and g["background_jobs"] == 0
    assert errs["graph"]["rms"] < 0.1 and errs["graph"]["max"] < 1.5 * errs["hector"]["max"] + 0.02

    cfg = sc.config.replace(navigation=dataclasses.replace(sc.config.navigation, slam="graph"))
    rt = ConsoleRuntime(sc, config=cfg, speed=0)
    try:
        assert rt.stack.slam_submit == rt._slam_submit
        fut = rt.stack.slam_submit(lambda: threading.current_thread().name)
        assert fut.result(timeout=10) == "slam-graph_0"
    finally:
        rt.shutdown()
    assert rt._slam_pool is None


# ---------------------------------------------------------------- closures along a wall
def test_constraint_ratio_tells_a_stretch_of_side_wall_from_an_end_of_the_basin():
    """In the middle of the MC-lab basin a 6 m LIDAR sees two parallel side walls: sliding
    along them changes nothing, and the ratio is ~0. Within range of an end wall it is not."""
    from console.gnc.slam import scan_points
    from console.gnc.slam_graph import constraint_ratio
    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    lc = sc.config.lidar
    lid = Lidar(lc, sc.truth_map)
    rng = np.random.default_rng(3)
    a = lid.beam_angles() + lc.mount_angle_rad

    def ratio(x, y, psi):
        px, py, _ = scan_points(a, lid.scan(np.array([x, y, psi]), 0.0, rng), 0.2, lc.range_max_m)
        return constraint_ratio(px, py)

    mid = [ratio(x, y, psi) for x in (9.0, 12.0, 15.0) for y in (1.5, 3.2, 5.0) for psi in (0.0, 1.2)]
    ends = [ratio(x, y, psi) for x in (1.0, 2.5, 22.0, 24.0) for y in (1.5, 3.2, 5.0) for psi in (0.0, 2.0)]
    assert max(mid) < 0.03 and min(ends) > 0.3, (mid, ends)
    # a corridor of one wall, points in beam order, and a corner
    t = np.linspace(-3.0, 3.0, 200)
    assert constraint_ratio(t, np.full_like(t, 2.0)) < 1e-9
    corner = (np.concatenate([t, np.full_like(t, 3.0)]), np.concatenate([np.full_like(t, -3.0), t]))
    assert 0.9 < constraint_ratio(*corner) <= 1.0
    assert constraint_ratio(t[:5], t[:5]) == 0.0  # too few points
    with pytest.raises(ValueError, match="loop_min_constraint"):
        GraphConfig(loop_min_constraint=1.5).check()


def test_in_loop_graph_survey_of_the_basin_takes_no_closure_along_a_side_wall():
    """Session 11 measured the in-loop graph's survey of the basin at 0.83 of the wall cells
    matched and a 2 m slide: every closure it took along a side wall was wrong (each of 83
    by 0.1–2.4 m against the true relative pose). With the constraint gate (the scan and the
    candidate submap must pin down both directions) its map is as good as the Hector front
    end's alone (docs/survey.md, "Wrong closures along a wall")."""
    import dataclasses

    from console.apps.survey import run_survey
    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    cfg = sc.config.replace(navigation=dataclasses.replace(sc.config.navigation, slam="graph"))
    res = run_survey(dataclasses.replace(sc, config=cfg), seed=0)
    q = res.report["map_quality"]
    assert res.report["outcome"] == "complete" and not res.report["collided"]
    assert q["wall_matched"] >= 0.95 and q["wall_offset_m"]["max"] <= 0.2, q
