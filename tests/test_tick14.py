"""Session 14's per-tick fast paths (issue 24 item 1) give the bits of the code they replaced.

Each reference below is the replaced code itself (numpy arrays, the loop over segments, the
dataclass constructors), run on random inputs next to the new path; every case must match
exactly (``tobytes`` / ``float.hex``: the sign of a zero counts).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace

import numpy as np

from console.config import Config, ControlConfig
from console.gnc.control import ReferenceFilter, VelocityHeadingController
from console.gnc.grid import OccupancyGrid
from console.gnc.los import LOSGuidance, _clip, _walk
from console.gnc.navigation import NavigationEstimate, Navigator, _estimate_of
from console.gnc.stack import _first_blocked_sample
from console.gnc.types import Scan
from console.missions.scenario import load_scenario
from console.runtime.session import Session
from sim.lidar import Lidar


def _path_blocked_ref(pts, index, lookahead, grid, blocked, prior_local, projected):
    """GNCStack._path_blocked before session 14 (the numpy code), returning the point."""
    pts = pts[max(0, index):]
    if len(pts) < 2:
        return None
    seg = np.diff(pts, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    pts = pts[cum <= lookahead]
    if len(pts) < 2:
        return None
    seg = np.diff(pts, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / (0.25 * grid.resolution)).astype(int))
    seg_of = np.repeat(np.arange(len(seg)), n)
    k = np.arange(seg_of.size) - np.repeat(np.cumsum(n) - n, n)
    samples = pts[seg_of] + (k / n[seg_of])[:, None] * seg[seg_of]
    cells = grid.world_to_cell(samples)
    inb = grid.in_bounds(cells)
    cells = cells[inb]
    ci, cj = cells[:, 0], cells[:, 1]
    hit = blocked[ci, cj] & ~prior_local[ci, cj] & ~projected[ci, cj]
    if hit.any():
        return samples[inb][np.argmax(hit)]
    return None


def test_path_blocked_kernel_is_the_numpy_code() -> None:
    rng = np.random.default_rng(14)
    hits = 0
    for _ in range(1500):
        nx, ny = (int(v) for v in rng.integers(5, 60, 2))
        res = float(rng.choice([0.05, 0.1, 0.137]))
        grid = OccupancyGrid(np.zeros((nx, ny), dtype=np.int8), res,
                             (float(rng.normal(0, 1)), float(rng.normal(0, 1))))
        blocked = rng.random((nx, ny)) < rng.uniform(0, 0.2)
        prior_local = rng.random((nx, ny)) < rng.uniform(0, 0.5)
        projected = rng.random((nx, ny)) < rng.uniform(0, 0.3)
        n = int(rng.integers(1, 60))
        step = rng.normal(0, rng.choice([0.02, 0.1, 0.4]), (n, 2))
        if rng.random() < 0.2:
            step[rng.random(n) < 0.3] = 0.0  # repeated points: zero-length segments
        pts = np.ascontiguousarray(grid.origin + rng.uniform(-0.5, 1.2) * np.array([nx, ny]) * res
                                   * rng.random(2) + np.cumsum(step, axis=0))
        index = int(rng.integers(-2, n + 1))
        look = float(rng.choice([0.0, 0.3, 3.0, 50.0, -1.0]))
        want = _path_blocked_ref(pts, index, look, grid, blocked, prior_local, projected)
        found, x, y = _first_blocked_sample(pts, max(0, index), look, *grid.origin, res,
                                            blocked, prior_local, projected)
        assert found == (want is not None)
        if found:
            hits += 1
            assert (x.hex(), y.hex()) == (float(want[0]).hex(), float(want[1]).hex())
    assert hits > 100  # the test exercises the hits, not only the misses


def _carrot_ref(path, k, left):
    """LOSGuidance.carrot's walk before session 14."""
    last = len(path) - 1
    i = k
    while i < last:
        seg = path[i + 1] - path[i]
        L = float(np.hypot(seg[0], seg[1]))
        if left <= L and L > 0:
            return path[i] + seg * (left / L)
        left -= L
        i += 1
    return path[last].copy()


def test_carrot_walk_and_clip_are_the_numpy_code() -> None:
    rng = np.random.default_rng(1414)
    for _ in range(3000):
        n = int(rng.integers(2, 40))
        step = rng.normal(0, rng.choice([0.05, 0.3, 2.0]), (n, 2))
        step[rng.random(n) < 0.1] = 0.0
        path = np.cumsum(step, axis=0)
        path.setflags(write=False)
        k = int(rng.integers(0, n - 1))
        left = float(rng.uniform(-1, 6))
        want = _carrot_ref(path, k, left)
        got = _walk(path, k, left)
        assert np.array(got).tobytes() == want.tobytes()
    # the whole carrot against the old expression, on LOSGuidance itself
    cfg = Config()
    for _ in range(500):
        los = LOSGuidance(cfg.los)
        path = np.cumsum(rng.normal(0, 0.2, (int(rng.integers(2, 30)), 2)), axis=0)
        los.set_path(path)
        p = los.path
        pos = rng.normal(0, 1, 2) + p[0]
        dist = float(rng.uniform(0, 4))
        last = len(p) - 1
        k = min(los.index, last - 1)
        a, b = p[k], p[k + 1]
        seg = b - a
        L = float(np.hypot(seg[0], seg[1]))
        s = 0.0 if L == 0 else float(np.clip(np.dot(np.asarray(pos) - a, seg) / L, 0.0, L))
        assert los.carrot(pos, dist).tobytes() == _carrot_ref(p, k, dist + s).tobytes()
    # _clip: numpy's clip for every value, the signed zeros and NaN included
    vals = np.concatenate([rng.normal(0, 2, 5000), [0.0, -0.0, np.inf, -np.inf, np.nan,
                                                      5e-324, -5e-324, 1.0, 2.0, 3.0]])
    for hi in (1.0, 2.0, 5e-324, 0.3, np.inf):
        for v in vals.tolist():
            want = float(np.clip(v, 0.0, hi))
            got = _clip(v, hi)
            assert got.hex() == want.hex() or (math.isnan(got) and math.isnan(want))


def test_reference_filter_and_controller_are_the_array_expressions() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        rf = ReferenceFilter(float(rng.uniform(0.1, 5.0)), dim=2)
        y = np.zeros(2)
        if rng.random() < 0.5:
            y0 = rng.normal(0, 1, 2)
            rf.reset(y0)
            y = y0.astype(float)
        for _ in range(20):
            u = rng.normal(0, 1, 2) * rng.choice([1.0, 0.0, 1e-300])
            dt = float(rng.choice([0.0, 0.02, rng.uniform(0, 0.1)]))
            a = math.exp(-rf.cutoff_rad_s * dt)
            y = np.array([a * yi + (1.0 - a) * ui for yi, ui in zip(y.tolist(), u.tolist())])
            out = rf.update(u, dt)
            assert out.tobytes() == y.tobytes() and rf.value.tobytes() == y.tobytes()
            out[0] = 99.0  # a copy: the filter's state is its own
            assert rf.value.tobytes() == y.tobytes()
    # the controller with errors that are exactly zero (the diagonal's fallback), -0.0 and
    # non-finite parts, against the two matrix products it must equal
    from console.gnc.angles import rot3, ssa
    for _ in range(4000):
        cfg = replace(ControlConfig(), kd_heading=float(rng.uniform(0, 50)),
                      kp_velocity=float(rng.choice([0.0, rng.uniform(0, 50)])),
                      kp_heading=float(rng.uniform(0, 50)))
        ctl = VelocityHeadingController(cfg)
        vh = rng.normal(0, 1, 2)
        vd = vh.copy() if rng.random() < 0.3 else rng.normal(0, 1, 2)
        if rng.random() < 0.1:
            vd[int(rng.integers(0, 2))] = float(rng.choice([np.inf, np.nan, -0.0]))
        eta = rng.normal(0, 4, 3)
        psi_d = float(eta[2]) if rng.random() < 0.2 else float(rng.uniform(-7, 7))
        r_hat = float(rng.normal(0, 1))
        err = np.array([vd[0] - vh[0], vd[1] - vh[1], ssa(psi_d - float(eta[2]))])
        with np.errstate(invalid="ignore"):
            want = rot3(float(eta[2])).T @ (ctl.Kp @ err) - ctl.Kd @ np.array([0.0, 0.0, r_hat])
            got = ctl.update(vd, psi_d, eta, vh, r_hat)
        assert got.tobytes() == want.tobytes()


def test_fast_constructors_make_the_dataclasses() -> None:
    names = [f.name for f in dataclasses.fields(NavigationEstimate)]
    vals = [1.25, np.array([1.0, 2.0, 0.5]), np.array([0.1, 0.2]), 0.01, True, 0.0, "fused",
            {"mocap": 0.5}, {"mocap": {"ok": True}}, 0.02, False, False, "", 1.0]
    a = _estimate_of(*vals)
    b = NavigationEstimate(*vals)
    assert list(a.__dict__) == names == list(b.__dict__)
    assert all(x is y for x, y in zip(a.__dict__.values(), b.__dict__.values()))
    assert repr(a) == repr(b) and type(a) is NavigationEstimate
    try:
        a.t = 3.0
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("the fast estimate is not frozen")
    # the navigator's estimates: health ages (rounded, cached) as round() gives them
    nv = Navigator(Config())
    rng = np.random.default_rng(3)
    for k in range(400):
        t = k * 0.02 + (1e-13 * k if k % 7 else 0.0)
        m = np.array([0.01 * t, 0.0, 0.1]) + 0.001 * rng.standard_normal(3) if k % 3 else None
        e = nv.update_sources(t, m, None if k % 5 else np.array([0.01 * t, 0.0, 0.1]),
                              np.array([1.0, 0.0, 0.0]))
        for n, h in e.health.items():
            lt = nv._tracks[n].last_t
            want = round(float(t - lt), 3) if math.isfinite(lt) else None
            assert (h["age_s"] is None and want is None) or h["age_s"].hex() == want.hex()
        assert e.weights == {n: e.health[n]["weight"] for n in nv.names}
    # the LIDAR's scans: Scan.of_parts gives what Scan.of gave
    cfg = Config()
    lidar = Lidar(cfg.lidar, None, None)
    s = lidar.read(np.array([0.0, 0.0, 0.3]), 1.5, np.random.default_rng(0))
    ref = Scan.of(s.ranges.copy(), cfg.lidar, 1.5)
    for f in dataclasses.fields(Scan):
        x, y = getattr(s, f.name), getattr(ref, f.name)
        if isinstance(x, np.ndarray):
            assert x.tobytes() == y.tobytes() and x.dtype == y.dtype and x.shape == y.shape
        else:
            assert repr(x) == repr(y) and type(x) is type(y)
    assert s.seen.tobytes() == ref.seen.tobytes()


def _frame_key(f):
    out = []
    for v in (f.t, f.pose, f.pose_t, f.pose_new, None if f.scan is None else f.scan.ranges,
              f.scan_t, f.scan_new, f.scan_pose, f.slam_pose, f.slam_t, f.slam_new):
        out.append(v.tobytes() if isinstance(v, np.ndarray) else repr(v))
    return out


def test_backend_skips_only_sensor_calls_that_would_do_nothing() -> None:
    """The simulator samples its sensors only at steps where one is due (SimBackend
    ._sensor_due); a backend that calls them at every step, as before, gives the same frames,
    with mocap freezes, NaN packets, random freezes and SLAM faults on."""
    sc = load_scenario("open-water")
    faults = replace(sc.sensors, mocap_freezes=((1.0, 1.5),), mocap_nan=((2.0, 2.3),),
                     slam=replace(sc.sensors.slam, dropouts=((0.5, 0.9),)))
    cfg = replace(sc.config, mocap=replace(sc.config.mocap, freeze_rate_per_s=0.5,
                                           rate_hz=37.0),
                  lidar=replace(sc.config.lidar, rate_hz=7.0, dropout_prob=0.05))
    sc = replace(sc, sensors=faults)
    runs = []
    for always in (False, True):
        s = Session.simulated(sc, seed=5, config=cfg)
        b, clock = s.backend, s.loop.clock
        if always:
            b._sensor_due = lambda t: True  # the old behaviour: every step samples
            b._due_at = lambda: (-math.inf, -math.inf, -math.inf)  # ... and stops there
        # the SLAM samples on the LIDAR's rate: start the scans off its grid, so that some
        # steps have only a SLAM sample due
        b.start_at(0.0371)
        keys = []
        f = np.array([3.0, -2.0, 1.0])
        for k in range(300):
            clock.sleep_until(0.0371 + k * 0.0173)
            keys.append(_frame_key(b.read()))
            b.command(f * math.sin(0.05 * k))
        keys.append(b.state.row().tobytes())
        runs.append(keys)
    assert runs[0] == runs[1]


def test_simulated_slam_and_world_segments_are_the_array_expressions() -> None:
    from console.gnc.angles import ssa
    from console.missions.scenario import SlamFaults, SlamJump
    from sim.slam_sim import SimulatedSlam

    rng = np.random.default_rng(11)
    for _ in range(60):
        faults = SlamFaults(noise_m=float(rng.uniform(0, 0.1)), noise_rad=float(rng.uniform(0, 0.1)),
                            drift_mps=(float(rng.normal(0, 0.01)), int(rng.integers(-1, 2))),
                            dropouts=((1.0, 1.3),) if rng.random() < 0.5 else (),
                            jumps=tuple(SlamJump(float(rng.uniform(0, 3)),
                                                 tuple(rng.normal(0, 0.3, 3).tolist()))
                                        for _ in range(int(rng.integers(0, 3)))))
        sl = SimulatedSlam(faults, rate_hz=10.0)
        g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
        for k in range(40):
            t = 0.1 * k
            eta = rng.normal(0, 3, 3)
            got = sl.measure(t, eta, g1)
            noise = sl._std * g2.standard_normal(3)  # the old expressions
            if sl.in_dropout(t):
                assert got.pose is None
                continue
            want = np.asarray(eta, dtype=float)[:3] + sl.error(t) + noise
            want[2] = ssa(float(want[2]))
            assert got.t == t and got.pose.tobytes() == want.tobytes()

    from console.missions.scenario import load_scenario as _load
    for name in ("three-vessels", "open-water"):
        world = _load(name).world()
        for t in (0.0, 3.7, 41.2):
            for which in ("physical", "all"):
                obs, edges, eown, rad, cown, _mv = world._packed(which)
                segs, circ = world.segments(t, which)
                if not obs:
                    continue
                pos = np.array([o.position(t) for o in obs]).reshape(-1, 2)
                want_s = edges + np.tile(pos[eown], 2) if len(edges) else edges
                want_c = np.column_stack([pos[cown], rad]) if len(rad) else np.zeros((0, 3))
                assert segs.tobytes() == want_s.tobytes() and segs.shape == want_s.shape
                assert circ.tobytes() == want_c.tobytes() and circ.shape == want_c.shape
