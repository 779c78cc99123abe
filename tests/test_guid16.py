"""Session 16's guidance-tick fast paths against the code they replaced (bit for bit).

Each kernel or shortcut is compared with the numpy (or plain-loop) code it took the place of,
on random inputs with the edge cases that code had to get right: virtual obstacles, beams on
tracked movers, blind beams, NaN/inf ranges, returns exactly at the range limits, empty and
full maps, points exactly at a mover's limit. Equality is ``tobytes``/``array_equal``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import Config
from console.gnc import inflate as inf_mod
from console.gnc import mapping as M
from console.gnc import stack as S
from console.gnc.grid import OCCUPIED_THRESHOLD, OccupancyGrid
from console.gnc.types import Scan


# ------------------------------------------------------------------ the replaced code
def _trace_beams_old(x0, y0, c, s, reach, valid, step, k_max, ox, oy, res, sensor, vmask,
                     use_virtual, lidar_update, new_virtual, moving):
    """mapping._trace_beams before session 16 (it stored 0 at every free sample)."""
    nx, ny = sensor.shape
    freed = 0
    vhits = 0
    for b in range(c.shape[0]):
        limit = reach[b] - 0.5 * step
        for k in range(k_max):
            r = (k + 1) * step
            if r >= limit:
                break
            ix = int(np.floor((x0 + r * c[b] - ox) / res))
            iy = int(np.floor((y0 + r * s[b] - oy) / res))
            if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                continue
            if use_virtual and vmask[ix, iy]:
                if not moving[b] and not new_virtual[ix, iy]:
                    new_virtual[ix, iy] = True
                    vhits += 1
                valid[b] = False
                break
            if lidar_update:
                if sensor[ix, iy] > 50:
                    freed += 1
                sensor[ix, iy] = 0
    return freed, vhits


def _valid_reach_old(scan: Scan, r_min: float, r_max: float):
    valid = scan.within(r_min, r_max) & scan.seen
    reach = np.where(valid, scan.ranges, r_max)
    reach[~scan.seen] = 0.0
    return valid, reach


def _returns_old(scan: Scan, pose: np.ndarray, r_min: float, r_max: float):
    ok = scan.within(r_min, r_max) & scan.seen
    return np.nonzero(ok)[0], scan.points(pose, ok)


def _dyn_old(pts, idx, n, movers):
    dyn = np.zeros(n, dtype=bool)
    for (px, py), lim in movers:
        d = np.hypot(pts[:, 0] - px, pts[:, 1] - py)
        dyn[idx[d <= lim]] = True
    return dyn


def _occupied_view_old(wm: M.WorldModel) -> np.ndarray:
    return wm.occupied()


def _random_ranges(rng, n, r_max, nan=True):
    r = rng.uniform(0.0, r_max * 1.2, n)
    r[rng.random(n) < 0.15] = np.inf
    if nan:
        r[rng.random(n) < 0.05] = np.nan
    r[rng.random(n) < 0.05] = -np.inf
    k = rng.integers(0, n, 4)
    r[k[:2]] = r_max  # exactly at the limits
    r[k[2:]] = 0.15
    return r


def _blind(rng):
    if rng.random() < 0.4:
        return ()
    a = rng.uniform(-math.pi, math.pi)
    return ((a, a + rng.uniform(0.1, 1.5)),)


# ------------------------------------------------------------------ the map's beam walk
@pytest.mark.parametrize("use_virtual", [False, True])
def test_trace_beams_is_the_old_walk(use_virtual):
    rng = np.random.default_rng(16 + use_virtual)
    for case in range(150):
        nx, ny = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        res = float(rng.choice([0.1, 0.05, 0.25]))
        step = 0.5 * res
        n = int(rng.integers(1, 50))
        ang = rng.uniform(-4, 4) + np.arange(n) * (2 * np.pi / n)
        c, s = np.cos(ang), np.sin(ang)
        reach = rng.uniform(0, 3.0, n)
        reach[rng.random(n) < 0.2] = 0.0  # blind beams
        valid = rng.random(n) < 0.7
        sensor = rng.choice(np.array([-1, 0, 100], dtype=np.int8), (nx, ny))
        if case % 10 == 0:
            sensor[:] = 0 if case % 20 else 100  # empty / full map
        vmask = rng.random((nx, ny)) < (0.05 if case % 3 else 0.5)
        moving = rng.random(n) < 0.3
        x0, y0 = rng.uniform(-0.5, nx * res + 0.5), rng.uniform(-0.5, ny * res + 0.5)
        ox, oy = float(rng.choice([0.0, -0.3])), float(rng.choice([0.0, 0.7]))
        k_max = int(np.ceil(3.0 / step))
        lidar_update = bool(case % 7)
        outs = []
        for f in (_trace_beams_old, M._trace_beams):
            sen, val = sensor.copy(), valid.copy()
            nv = np.zeros((nx, ny), dtype=bool) if use_virtual else np.zeros((1, 1), dtype=bool)
            vm = vmask if use_virtual else np.zeros((1, 1), dtype=bool)
            r = f(x0, y0, c, s, reach, val, step, k_max, ox, oy, res, sen, vm, use_virtual,
                  lidar_update, nv, moving)
            outs.append((tuple(int(v) for v in r), sen.tobytes(), val.tobytes(), nv.tobytes()))
        assert outs[0] == outs[1], case


def test_valid_reach_is_the_numpy_prelude():
    rng = np.random.default_rng(161)
    for case in range(400):
        n = int(rng.integers(0, 60))
        r = _random_ranges(rng, n, 6.0, nan=case % 2 == 0) if n else np.zeros(0)
        sc = Scan(r, 0.0, float(rng.uniform(-3, 3)), blind=_blind(rng))
        r_min, r_max = float(rng.choice([0.15, 0.3])), 6.0
        v0, re0 = _valid_reach_old(sc, r_min, r_max)
        v1, re1 = M._valid_reach(sc, r_min, r_max)
        assert v0.tobytes() == v1.tobytes() and re0.tobytes() == re1.tobytes(), case
    # float32 ranges (a hand-made scan) take the numpy expressions
    sc = Scan.of_parts(np.array([0.2, 5.0, np.inf], dtype=np.float32), 0.0, 0.0, 2.0, ())
    v1, re1 = M._valid_reach(sc, 0.15, 6.0)
    v0, re0 = _valid_reach_old(sc, 0.15, 6.0)
    assert v0.tobytes() == v1.tobytes() and re0.tobytes() == re1.tobytes()


def _world(rng, nx=60, ny=50, decay=0.0):
    cfg = Config()
    cfg = dataclasses.replace(cfg, map=dataclasses.replace(cfg.map, hit_decay_s=decay))
    d = np.zeros((nx, ny), dtype=np.int8)
    d[rng.random((nx, ny)) < 0.02] = 100
    d[rng.random((nx, ny)) < 0.05] = -1
    return M.WorldModel(OccupancyGrid(d, 0.1, (0.0, 0.0)), cfg), cfg


def test_occupied_view_and_any_sensed_follow_every_write():
    """occupied_view's one-pass box and any_sensed's shortcut against occupied() and
    sensed().any() after every write: scans (with virtual obstacles and moving beams),
    decays, frees, resets that shrink the sensed box."""
    for seed in range(6):
        rng = np.random.default_rng(1600 + seed)
        wm, cfg = _world(rng, decay=float(rng.choice([0.0, 0.25])))
        n = 90
        for k in range(60):
            t = 0.1 * k
            pose = np.array([rng.uniform(0.5, 5.5), rng.uniform(0.5, 4.5), rng.uniform(-3, 3)])
            r = rng.uniform(0.1, 4.0, n)
            r[rng.random(n) < 0.3] = np.inf
            sc = Scan.of_parts(r, t, 0.0, 2 * np.pi / n, _blind(rng))
            vm = None
            if k % 4 == 1:
                vm = np.zeros(wm.grid.shape, dtype=bool)
                vm[int(rng.integers(0, 50)), :] = True
            dyn = rng.random(n) < 0.2 if k % 3 == 0 else None
            if k % 9 == 5:
                sc = Scan.of_parts(np.full(n, np.inf), t, 0.0, 2 * np.pi / n, ())  # frees only
            wm.insert_scan(pose, sc, t, vm, dyn)
            if k % 17 == 16:
                wm.reset_sensor()
            if k % 23 == 22:
                wm.reset_virtual()
            assert wm.any_sensed() == bool(wm.sensed().any()), (seed, k)
            assert np.array_equal(wm.occupied_view(), _occupied_view_old(wm)), (seed, k)
            assert np.array_equal(wm.occupied_view(), wm.occupied()), (seed, k)  # cached read


def test_any_sensed_after_a_scan_that_leaves_nothing():
    """A scan that marks nothing while the decay takes the last hits: the shortcut must not
    answer from the scan before."""
    rng = np.random.default_rng(167)
    wm, _ = _world(rng, decay=0.25)
    n = 90
    wm.insert_scan(np.array([3.0, 2.5, 0.0]), Scan.of_parts(np.full(n, 1.0), 0.0, 0.0,
                                                            2 * np.pi / n, ()), 0.0)
    assert wm.any_sensed() and wm.sensed().any()
    wm.insert_scan(np.array([3.0, 2.5, 0.0]), Scan.of_parts(np.full(n, np.inf), 1.0, 0.0,
                                                            2 * np.pi / n, ()), 1.0)
    assert not wm.sensed().any() and not wm.any_sensed()
    assert np.array_equal(wm.occupied_view(), wm.occupied())


def test_occupied_box_kernel():
    rng = np.random.default_rng(162)
    for _ in range(100):
        nx, ny = int(rng.integers(1, 30)), int(rng.integers(1, 30))
        prior = rng.random((nx, ny)) < 0.2
        sensor = rng.choice(np.array([-1, 0, 50, 51, 100], dtype=np.int8), (nx, ny))
        virt = rng.random((nx, ny)) < 0.1
        i0, j0 = int(rng.integers(0, nx)), int(rng.integers(0, ny))
        i1, j1 = int(rng.integers(i0, nx + 1)), int(rng.integers(j0, ny + 1))
        out = rng.random((nx, ny)) < 0.5
        ref = out.copy()
        ref[i0:i1, j0:j1] = prior[i0:i1, j0:j1] | (sensor[i0:i1, j0:j1] > OCCUPIED_THRESHOLD) \
            | virt[i0:i1, j0:j1]
        M._occupied_box(prior, sensor, virt, i0, i1, j0, j1, OCCUPIED_THRESHOLD, out)
        assert np.array_equal(out, ref)


# ------------------------------------------------------------------ the tracker's input
def test_scan_returns_are_within_seen_and_points():
    rng = np.random.default_rng(163)
    for case in range(500):
        n = int(rng.integers(0, 80))
        r = _random_ranges(rng, n, 6.0, nan=case % 2 == 0) if n else np.zeros(0)
        sc = Scan(r, 0.0, float(rng.uniform(-3, 3)), blind=_blind(rng))
        pose = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-7, 7)])
        if case % 25 == 0:
            pose[2] = -0.0
        i0, p0 = _returns_old(sc, pose, 0.15, 6.0)
        i1, p1 = S._returns_of(sc, pose, 0.15, 6.0)
        assert i0.tobytes() == i1.tobytes() and p0.tobytes() == p1.tobytes(), case
        assert p1.shape == (i1.size, 2) and p1.dtype == np.float64
    # float32 pose and ranges take the numpy code
    sc = Scan.of_parts(np.array([0.2, 5.0, np.inf], dtype=np.float32), 0.0, 0.0, 2.0, ())
    pose = np.array([1.0, 2.0, 0.5], dtype=np.float32)
    i0, p0 = _returns_old(sc, pose, 0.15, 6.0)
    i1, p1 = S._returns_of(sc, pose, 0.15, 6.0)
    assert i0.tobytes() == i1.tobytes() and p0.tobytes() == p1.tobytes()


def test_mark_near_is_the_hypot_test():
    rng = np.random.default_rng(164)
    for case in range(400):
        m = int(rng.integers(0, 60))
        n = m + int(rng.integers(0, 20))
        idx = np.sort(rng.choice(n, m, replace=False)).astype(np.int64) if m else np.zeros(0, np.int64)
        pts = rng.uniform(-10, 10, (m, 2))
        if m and case % 5 == 0:
            pts[0] = np.nan
        movers = []
        for _ in range(int(rng.integers(1, 4))):
            c = (float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10)))
            lim = float(rng.uniform(0.2, 4.0))
            if m:  # a return exactly at the limit (the hypot of the stored floats)
                a = int(rng.integers(0, m))
                lim = float(np.hypot(pts[a, 0] - c[0], pts[a, 1] - c[1])) if np.isfinite(pts[a]).all() else lim
            movers.append((c, lim))
        if case % 7 == 0 and m:
            movers.append(((float(pts[-1, 0]), float(pts[-1, 1])), 0.0))  # a track on a return
        ref = _dyn_old(pts, idx, n, movers)
        dyn = np.zeros(n, dtype=bool)
        for (px, py), lim in movers:
            S._mark_near(pts, idx, px, py, lim, dyn)
        assert dyn.tobytes() == ref.tobytes(), case


# ------------------------------------------------------------------ inflation
@pytest.mark.parametrize("r", [0.0, 1.0, math.sqrt(2), 2.5, 5.0, 7.3])
def test_stamp_runs_is_the_transform(r):
    rng = np.random.default_rng(int(165 + 10 * r))
    half, _ = inf_mod._disc_rows(r)
    for case in range(120):
        nx, ny = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        p = [0.0, 0.02, 0.2, 0.7, 1.0][case % 5]
        mask = rng.random((nx, ny)) < p
        if case % 4 == 1:  # walls: long runs along either axis
            mask[int(rng.integers(0, nx)), :] = True
            mask[:, int(rng.integers(0, ny))] = True
        out = np.zeros((nx, ny), dtype=bool)
        inf_mod._stamp_runs(mask, half, out)
        edt = inf_mod._edt(mask) <= r + inf_mod._EPS if mask.any() else np.zeros_like(mask)
        assert np.array_equal(out, edt), case
        # into a window of a larger buffer that already holds cells
        buf = rng.random((nx + 6, ny + 5)) < 0.1
        want = buf.copy()
        want[3:3 + nx, 2:2 + ny] |= inf_mod.inflate(mask, r)
        inf_mod.inflate_into(mask, r, buf[3:3 + nx, 2:2 + ny])
        assert np.array_equal(buf, want), case


def test_inflate_into_checks_its_output():
    with pytest.raises(ValueError):
        inf_mod.inflate_into(np.zeros((3, 3), bool), 1.0, np.zeros((3, 4), bool))
    with pytest.raises(ValueError):
        inf_mod.inflate_into(np.zeros((3, 3), bool), -1.0, np.zeros((3, 3), bool))


def test_local_blocked_buffer_is_prior_local_plus_the_window():
    """The buffer (stamped in place) against the expression it stands for, over a run of
    scans and moving windows, with projected areas."""
    rng = np.random.default_rng(166)
    wm, cfg = _world(rng, 80, 70)
    n = 120
    for k in range(50):
        pose = np.array([rng.uniform(0.5, 7.5), rng.uniform(0.5, 6.5), rng.uniform(-3, 3)])
        r = rng.uniform(0.2, 3.0, n)
        r[rng.random(n) < 0.3] = np.inf
        wm.insert_scan(pose, Scan.of_parts(r, 0.1 * k, 0.0, 2 * np.pi / n, ()), 0.1 * k)
        if k % 3 == 0:
            mv = np.array([[rng.uniform(0, 8), rng.uniform(0, 7), rng.uniform(-1, 1),
                            rng.uniform(-1, 1), 0.4]])
            wm.set_projected(mv if k % 6 else mv[:0], 3.0)
        c = pose[:2] + rng.uniform(-1, 1, 2)
        got = wm.local_blocked(c).copy()
        want = wm.prior_local.copy()
        rr = wm._r_local_cells
        sx, sy = wm._window(c, cfg.map.local_range_m + rr * wm.grid.resolution)
        sub = wm._sensed_in(sx, sy)
        if sub.any():
            want[sx, sy] |= inf_mod.inflate(sub, rr)
        want |= wm.projected
        assert np.array_equal(got, want), k


# ------------------------------------------------------------------ the tracker's gate
def test_gate_kernel_is_the_numpy_gate():
    from console.gnc import tracking as T

    rng = np.random.default_rng(168)
    gate = T.chi2_gate(0.99)
    for case in range(600):
        n, m = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        x = rng.uniform(-20, 20, (n, 4))
        A = rng.normal(0, 0.3, (n, 4, 4))
        P = A @ np.transpose(A, (0, 2, 1)) + 1e-3 * np.eye(4)
        zc = x[rng.integers(0, n, m), :2] + rng.normal(0, [0.05, 0.5, 3.0][case % 3], (m, 2))
        r2 = rng.uniform(1e-4, 0.1, m)
        if case % 11 == 0:
            zc[0] = np.nan  # a NaN centre is gated out
        if case % 13 == 0:
            P[0, :2, :2] = 0.0
            r2[:] = 0.0  # det = 0: inf / NaN costs
            zc[0] = x[0, :2]  # a cluster on the track
        g = gate
        with np.errstate(divide="ignore", invalid="ignore"):
            if case % 4 == 1:  # a pair exactly at the gate
                full = T._gate_costs_numpy(zc, x, P, r2, np.inf)
                fin = full[np.isfinite(full)]
                g = float(fin[0]) if fin.size else gate
            ref = T._gate_costs_numpy(zc, x, P, r2, g)
        got = T._gate_costs(zc, x, P, r2, g)
        assert got.tobytes() == ref.tobytes(), case
