"""The compiled fast paths of the simulator and the observers (issue 24 item 1) compute the
same bits as straightforward references, and a run is reproducible.

The references below are written independently of the kernels: numpy element-wise
arithmetic over a batch of random cases (no matrix products or sums, whose rounding
depends on BLAS), trigonometry and exp from ``math``; every case must match exactly.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np

from console.apps.runner import run_scenario
from console.config import Config, ObserverConfig, VesselConfig
from console.gnc.grid import OccupancyGrid
from console.gnc.observer import PassiveObserver
from console.missions.scenario import load_scenario
from console.runtime.safety import SafetyMonitor
from sim.backend import WallClearance
from sim.vessel import VesselModel, VesselState

TIMING_KEYS = ("wall_s", "realtime_factor", "loop_ms", "tick_parts_ms")

cos = np.frompyfunc(math.cos, 1, 1)
sin = np.frompyfunc(math.sin, 1, 1)


def _f(a) -> np.ndarray:
    return np.asarray(a, dtype=float)


def _wrap(a: np.ndarray) -> np.ndarray:
    w = np.remainder(a + math.pi, 2.0 * math.pi) - math.pi
    return np.where(w >= math.pi, w - 2.0 * math.pi, w)


def _vessel_rates(cfg: VesselConfig, psi, u, v, r, X, Y, N, cx, cy):
    m, d, c, mc = cfg.mass_kg, cfg.linear_damping, cfg.quadratic_damping, cfg.coriolis_mass_kg
    cp, sp = _f(cos(psi)), _f(sin(psi))
    ur = u - (cp * cx + sp * cy)
    vr = v - (-sp * cx + cp * cy)
    return (cp * u - sp * v, sp * u + cp * v, r,
            (X + mc * r * v - (d[0] + c[0] * np.abs(ur)) * ur) / m[0],
            (Y - mc * r * u - (d[1] + c[1] * np.abs(vr)) * vr) / m[1],
            (N - (d[2] + c[2] * np.abs(r)) * r) / m[2])


def _vessel_step(cfg: VesselConfig, T: np.ndarray, s: np.ndarray, f_cmd: np.ndarray, dt: float,
                 ext: np.ndarray, cx, cy) -> np.ndarray:
    """One RK4 step of a batch of states s (K, 9) = [η, ν, f]: eq. 5.4-5.10, 6.22-6.23."""
    fm = cfg.thrust_max_n
    tgt = np.where(~np.isfinite(f_cmd) | (np.abs(f_cmd) < cfg.thruster_dead_band_n), 0.0, f_cmd)
    tgt = np.clip(tgt, -fm, fm)
    e = math.exp(-dt / cfg.thruster_time_constant_s)
    eh = math.exp(-0.5 * dt / cfg.thruster_time_constant_s)
    fa = s[:, 6:9]
    fh, fb = tgt + (fa - tgt) * eh, tgt + (fa - tgt) * e

    def tau(f):
        return [T[i, 0] * f[:, 0] + T[i, 1] * f[:, 1] + T[i, 2] * f[:, 2] + ext[:, i] for i in range(3)]

    ta, th, tb = tau(fa), tau(fh), tau(fb)
    x0 = [s[:, i] for i in range(6)]
    h2 = 0.5 * dt
    k1 = _vessel_rates(cfg, x0[2], x0[3], x0[4], x0[5], *ta, cx, cy)
    st = [x0[i] + h2 * k1[i] for i in range(6)]
    k2 = _vessel_rates(cfg, st[2], st[3], st[4], st[5], *th, cx, cy)
    st = [x0[i] + h2 * k2[i] for i in range(6)]
    k3 = _vessel_rates(cfg, st[2], st[3], st[4], st[5], *th, cx, cy)
    st = [x0[i] + dt * k3[i] for i in range(6)]
    k4 = _vessel_rates(cfg, st[2], st[3], st[4], st[5], *tb, cx, cy)
    w = dt / 6.0
    out = np.empty_like(s)
    for i in range(6):
        out[:, i] = x0[i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    out[:, 2] = _wrap(out[:, 2])
    out[:, 6:9] = fb
    return out


def _observer_rates(p: dict, s, meas, mpsi, lead, psi0, tau):
    x, y, psi, u, v, r, bx, by, bn = s
    cp, sp = _f(cos(psi)), _f(sin(psi))
    xd, yd = cp * u - sp * v, sp * u + cp * v
    ex = np.where(meas, p["my"][0] - (x + lead * xd), 0.0)
    ey = np.where(meas, p["my"][1] - (y + lead * yd), 0.0)
    en = np.where(meas, mpsi - (psi - psi0 + lead * r), 0.0)
    k2, k3, k4, ti, m, d, c, mc = (p[k] for k in ("k2", "k3", "k4", "ti", "m", "d", "c", "mc"))
    fx, fy, fn = bx + k4[0] * ex, by + k4[1] * ey, bn + k4[2] * en
    X = cp * fx + sp * fy + tau[0]
    Y = -sp * fx + cp * fy + tau[1]
    N = fn + tau[2]
    return [xd + k2[0] * ex, yd + k2[1] * ey, r + k2[2] * en,
            (X + mc * r * v - (d[0] + c[0] * np.abs(u)) * u) / m[0],
            (Y - mc * r * u - (d[1] + c[1] * np.abs(v)) * v) / m[1],
            (N - (d[2] + c[2] * np.abs(r)) * r) / m[2],
            -ti[0] * bx + k3[0] * ex, -ti[1] * by + k3[1] * ey, -ti[2] * bn + k3[2] * en]


def _observer_update(p: dict, x: list, dt: float, n: int, meas: np.ndarray, y: np.ndarray,
                     tau: list) -> list:
    """Fossen's passive observer (observer.py docstring), n RK4 sub-steps of a batch."""
    d0 = _wrap(y[:, 2] - x[2])
    p = dict(p, my=(y[:, 0], y[:, 1]))
    h = dt / n
    psi_start = x[2]
    for i in range(n):
        mpsi = d0 - (x[2] - psi_start)
        lead_end = (n - 1 - i) * h
        psi0 = x[2]
        k1 = _observer_rates(p, x, meas, mpsi, lead_end + h, psi0, tau)
        k2 = _observer_rates(p, [a + 0.5 * h * b for a, b in zip(x, k1)], meas, mpsi,
                             lead_end + 0.5 * h, psi0, tau)
        k3 = _observer_rates(p, [a + 0.5 * h * b for a, b in zip(x, k2)], meas, mpsi,
                             lead_end + 0.5 * h, psi0, tau)
        k4 = _observer_rates(p, [a + h * b for a, b in zip(x, k3)], meas, mpsi, lead_end, psi0, tau)
        x = [a + h / 6.0 * (q1 + 2.0 * q2 + 2.0 * q3 + q4) for a, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4)]
    inside = (x[2] >= -math.pi) & (x[2] < math.pi)
    x[2] = np.where(inside, x[2], _wrap(x[2]))
    return x


def test_compiled_paths_are_bit_identical_to_references() -> None:
    rng = np.random.default_rng(24)
    # ---- the vessel: 200 cases x 60 steps, random commands (some NaN, dead band, saturated),
    # external force and current, a heading through the wrap; advance() batches the steps
    cfg = VesselConfig()
    model = VesselModel(cfg)
    K, steps, dt = 200, 60, 0.005
    s = np.zeros((K, 9))
    s[:, 0:2] = rng.normal(0, 3, (K, 2))
    s[:, 2] = rng.uniform(-math.pi, math.pi, K)
    s[:, 3:6] = rng.normal(0, [0.2, 0.1, 1.0], (K, 3))
    s[:, 6:9] = rng.normal(0, 2, (K, 3))
    ext = rng.normal(0, 0.5, (K, 3))
    cur = rng.normal(0, 0.05, (K, 2))
    ref, dist = s.copy(), np.zeros(K)
    got, got_dist = s.copy(), np.zeros(K)
    for k in range(steps // 4):
        f = rng.normal(0, 1.2 * cfg.thrust_max_n, (K, 3))
        f[rng.random((K, 3)) < 0.05] = np.nan
        f[rng.random((K, 3)) < 0.05] *= 1e-3
        t, t_end = k * 0.02, (k + 1) * 0.02
        while t + 1e-12 < t_end:  # the backend's time axis: the last step takes the rest
            h = min(dt, t_end - t)
            nxt = _vessel_step(cfg, model.T, ref, f, h, ext, cur[:, 0], cur[:, 1])
            dist = dist + np.hypot(nxt[:, 0] - ref[:, 0], nxt[:, 1] - ref[:, 1])
            ref, t = nxt, t + h
        for i in range(K):  # one control period: 4 steps in one call
            rows = model.advance(got[i], f[i], k * 0.02, (k + 1) * 0.02, dt, ext[i],
                                 tuple(cur[i]), dist=float(got_dist[i]))
            assert rows.shape == (4, 11)
            got[i], got_dist[i] = rows[-1, :9], rows[-1, 10]
    assert np.array_equal(got, ref), np.max(np.abs(got - ref))
    assert np.array_equal(got_dist, dist)
    one = model.step(VesselState(s[0, :3], s[0, 3:6], s[0, 6:9]), f[0], dt, ext[0], tuple(cur[0]))
    assert np.array_equal(one.row(), _vessel_step(cfg, model.T, s[:1], f[:1], dt, ext[:1],
                                                  cur[:1, 0], cur[:1, 1])[0])

    # ---- the observer: 100 observers x 40 updates at 50 Hz and some long (sub-stepped) ones,
    # measurements missing or NaN at random
    oc = ObserverConfig()
    p = {"m": cfg.mass_kg, "d": cfg.linear_damping, "c": cfg.quadratic_damping,
         "mc": cfg.coriolis_mass_kg, "k2": oc.k2_per_s, "k3": oc.k3_n_per_m_s, "k4": oc.k4_n_per_m,
         "ti": [1.0 / v for v in oc.bias_time_constant_s]}
    K = 100
    obs = [PassiveObserver(cfg, oc) for _ in range(K)]
    eta0 = np.column_stack([rng.normal(0, 2, (K, 2)), rng.uniform(-3.1, 3.1, K)])
    for o, e in zip(obs, eta0):
        o.reset(e)
    x = [eta0[:, 0].copy(), eta0[:, 1].copy(), _wrap(eta0[:, 2])] + [np.zeros(K) for _ in range(6)]
    for k in range(40):
        dt = 0.02 if k % 10 else float(rng.uniform(0.03, 0.2))
        n = max(1, int(math.ceil(dt / oc.max_step_s - 1e-9)))
        y = np.column_stack([x[0] + rng.normal(0, 0.05, K), x[1] + rng.normal(0, 0.05, K),
                             x[2] + rng.normal(0, 0.3, K)])
        meas = rng.random(K) < 0.7
        y[rng.random(K) < 0.05, 1] = np.nan
        meas &= np.isfinite(y).all(axis=1)
        tau = rng.normal(0, 3, 3)
        x = _observer_update(p, x, dt, n, meas, np.nan_to_num(y), list(tau))
        for i, o in enumerate(obs):
            o.update(dt, y[i] if (meas[i] or not np.isfinite(y[i]).all()) else None, tau)
    got = np.array([np.concatenate([o.state.eta, o.state.nu, o.state.b]) for o in obs])
    assert np.array_equal(got, np.column_stack(x))

    # ---- the collision monitor's sweep and the simulator's wall clearance
    sm = SafetyMonitor(Config())
    tau_s = sm._tau
    for _ in range(300):
        pts = rng.normal(0, rng.uniform(0.3, 4.0), (int(rng.integers(1, 300)), 2))
        pos, v = rng.normal(0, 1, 2), rng.normal(0, 0.4, 2)
        acc = rng.normal(0, 0.5, 2)
        sm._points, sm._points_t = pts, 0.0
        path = tau_s[:, None] * v + (0.5 * tau_s * tau_s)[:, None] * acc
        span = math.sqrt(float(np.max(path[:, 0] * path[:, 0] + path[:, 1] * path[:, 1])))
        still = sm.cfg.still_mps * sm.cfg.horizon_s
        rel = pts - pos
        r2 = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]
        reach = span + sm.hull_m + sm.cfg.slow_clearance_m + 0.05
        near = rel[r2 < reach * reach]
        want = (math.inf, math.inf)
        if span >= still and near.shape[0]:
            d2 = (near[:, :1] - path[:, 0]) ** 2 + (near[:, 1:] - path[:, 1]) ** 2
            j = int(np.argmin(d2))
            nearest = math.sqrt(float(d2.flat[j]))
            if nearest <= math.sqrt(float(r2.min())) - still:
                want = (nearest - sm.hull_m, float(tau_s[j % tau_s.shape[0]]))
        assert sm.predicted_clearance(pos, v, 0.0, acc) == want
    occ = np.where(rng.random((60, 40)) < 0.03, 100, 0)
    grid = OccupancyGrid(occ, 0.1, (-1.0, 0.5))
    wc = WallClearance(grid, window_m=0.5)
    cells = np.argwhere(occ > 50)
    centres = grid.cell_to_world(cells)
    for xy in rng.uniform([-2.0, -0.5], [6.0, 5.5], (300, 2)):
        c = grid.world_to_cell(xy)
        inside = np.all(np.abs(cells - c) <= wc.window, axis=1)
        if inside.any():
            dx = np.maximum(np.abs(xy[0] - centres[inside, 0]) - 0.05, 0.0)
            dy = np.maximum(np.abs(xy[1] - centres[inside, 1]) - 0.05, 0.0)
            want = float(np.min(np.hypot(dx, dy)))
        elif 0 <= c[0] < 60 and 0 <= c[1] < 40:
            want = float(wc.edt[c[0], c[1]] - 0.5 * np.sqrt(2) * 0.1)
        else:
            want = wc.window * 0.1
        assert wc.distance(xy) == want


def test_obstacle_distance_and_fusion_mean_are_numpys_bits() -> None:
    """The simulator's compiled obstacle distance is ``ObstacleWorld.signed_distance`` bit for
    bit (random boxes, polygons and circles, moving, points inside and out), and the
    fusion's window mean is ``np.mean``'s."""
    from collections import deque

    from console.gnc.fusion import _mean
    from console.missions.obstacles import Obstacle, ObstacleWorld
    from console.runtime.loop import SimClock
    from sim.backend import SimBackend

    rng = np.random.default_rng(7)
    sc = load_scenario("three-vessels")
    b = SimBackend(sc, sc.config, SimClock(), seed=0)
    for _ in range(150):
        obs = []
        for _k in range(int(rng.integers(1, 5))):
            kind = rng.choice(["box", "circle", "polygon"])
            c = (float(rng.uniform(0, 10)), float(rng.uniform(0, 6)))
            vel = (float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.2, 0.2)))
            if kind == "box":
                obs.append(Obstacle("box", c, size=tuple(rng.uniform(0.05, 2, 2)),
                                    heading_rad=float(rng.uniform(-3, 3)), velocity=vel))
            elif kind == "circle":
                obs.append(Obstacle("circle", c, radius=float(rng.uniform(0.05, 1)), velocity=vel))
            else:
                a = np.sort(rng.uniform(0, 2 * math.pi, int(rng.integers(3, 8))))
                r = rng.uniform(0.1, 1.5, a.shape[0])
                obs.append(Obstacle("polygon", c, points=tuple(zip(r * np.cos(a), r * np.sin(a)))))
        b.world = world = ObstacleWorld(obs)
        t = float(rng.uniform(0, 50))
        p0 = obs[0].position(t)
        for xy in [*rng.uniform([-2, -2], [12, 8], (6, 2)), *(p0 + rng.uniform(-0.3, 0.3, (6, 2)))]:
            want = float(world.signed_distance(xy[None, :], t, include_virtual=True)[0])
            assert b._obstacle_distance(float(xy[0]), float(xy[1]), t) == want
    for _ in range(2000):
        d = deque(np.abs(rng.normal(0, 10.0 ** rng.uniform(-6, 0), int(rng.integers(1, 40)))))
        assert _mean(d) == float(np.mean(d))


def test_lazy_snapshot_is_the_published_one() -> None:
    """The headless runner's lazy snapshot (built when read) holds what the eager one,
    published at the end of the tick, holds."""
    from console.runtime.session import Session

    sc = replace(load_scenario("open-water"), time_limit_s=3.0)
    loops = []
    for lazy in (False, True):
        lp = Session.simulated(sc, seed=0, config=sc.config).loop
        lp.lazy_snapshot = lazy
        loops.append(lp)
    for _ in range(120):
        for lp in loops:
            lp.step()
        a, b = (lp.snapshot for lp in loops)
        assert (a.t, a.mode, a.replans, a.events_total, a.fusion_ticks) == \
            (b.t, b.mode, b.replans, b.events_total, b.fusion_ticks)
        assert np.array_equal(a.nav.eta, b.nav.eta) and a.nav.weights == b.nav.weights
        assert np.array_equal(a.thrust, b.thrust) and a.mission == b.mission
        assert a.nav.health == b.nav.health


def test_same_seed_same_report() -> None:
    """Two runs of a short encounter (a moving vessel, the LIDAR, the tracker, the safety
    layer) with one seed give the same report and traces, timing fields aside."""
    sc = replace(load_scenario("thesis-7.5.1-crossing"), time_limit_s=8.0)

    def run():
        r = run_scenario(sc, seed=3)
        rep = {k: v for k, v in r.report.items() if k not in TIMING_KEYS}
        # a plan's message carries its wall time ("..., 0.6 ms")
        rep["events"] = [re.sub(r"[\d.]+ ms\b", "", e["message"]) for e in rep["events"]]
        return rep, r.trace_rows, r.control_rows

    (ra, ta, ca), (rb, tb, cb) = run(), run()
    assert ra["ticks"]["control"] == 401 and len(ca) == 401
    assert ra == rb and ta == tb
    assert np.array_equal(np.array(ca), np.array(cb), equal_nan=True)  # NaN: no estimate yet


def test_scan_trig_points_and_hit_kernels_are_the_numpy_expressions() -> None:
    """Session 13: a scan's cos/sin kept per heading and the points from them, the map's hit
    kernels, the tracker's keep mask, the fusion's column means, the controller's Kd term
    and the DW's prediction and distance kernels give the bits of the numpy expressions they
    replaced (random cases, every element compared)."""
    from console.config import ControlConfig
    from console.gnc.angles import rot3, ssa
    from console.gnc.control import VelocityHeadingController
    from console.gnc.dwa import _distance_kernel, _obstacle_centres, _predict_kernel
    from console.gnc.fusion import _column_means
    from console.gnc.mapping import _decay_hits, _mark_hits
    from console.gnc.tracking import _keep_mask
    from console.gnc.types import Scan

    rng = np.random.default_rng(13)
    for _ in range(300):
        n = int(rng.integers(1, 720))
        r = rng.uniform(0.0, 8.0, n)
        r[rng.random(n) < 0.2] = np.inf
        if rng.random() < 0.2:
            r[rng.random(n) < 0.05] = np.nan
        sc = Scan(r, 0.0, float(rng.uniform(-3, 3)))
        pose = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-9, 9)])
        mask = sc.within(0.1, 6.0)
        with np.errstate(invalid="ignore"):
            assert np.array_equal(mask, np.isfinite(r) & (r >= 0.1) & (r <= 6.0))
        for m in (mask, None, rng.random(n) < 0.5):
            ok = np.isfinite(r) if m is None else m
            a = (pose[2] + sc.start_rad + np.arange(n) * (2 * np.pi / n))[ok]
            want = np.stack([pose[0] + r[ok] * np.cos(a), pose[1] + r[ok] * np.sin(a)], 1)
            assert sc.points(pose, m).tobytes() == want.tobytes()
        c, s = sc.trig(float(pose[2]))  # a Python float heading: the same pair
        assert c is sc.trig(pose[2])[0] and s.tobytes() == np.sin(sc.angles(pose[2])).tobytes()

        # the map's hit marking and decay against the numpy code they replaced
        nx, ny = int(rng.integers(5, 60)), int(rng.integers(5, 60))
        sensor = rng.choice(np.array([-1, 0, 100], dtype=np.int8), (nx, ny))
        sensor_t = rng.uniform(0, 10, (nx, ny))
        valid = mask & (rng.random(n) < 0.9)
        moving = rng.random(n) < 0.1
        ox, oy, res, t = float(rng.uniform(-6, 0)), float(rng.uniform(-6, 0)), 0.1, 10.0
        s1, t1 = sensor.copy(), sensor_t.copy()
        rv = np.where(valid, r, 0.0) + 1e-3
        hx = np.floor((pose[0] + rv * c - ox) / res).astype(np.int64)
        hy = np.floor((pose[1] + rv * s - oy) / res).astype(np.int64)
        hit = valid & (hx >= 0) & (hx < nx) & (hy >= 0) & (hy < ny) & ~moving
        s1[hx[hit], hy[hit]] = 100
        t1[hx[hit], hy[hit]] = t
        got = _mark_hits(float(pose[0]), float(pose[1]), c, s, r, valid, moving, ox, oy, res,
                         sensor, sensor_t, t)
        assert got[0] == int(hit.sum()) and np.array_equal(sensor, s1)
        assert np.array_equal(sensor_t, t1)
        if got[0]:
            assert got[1:] == (hx[hit].min(), hx[hit].max(), hy[hit].min(), hy[hit].max())
        i0, j0 = int(rng.integers(0, nx)), int(rng.integers(0, ny))
        sub = s1[i0:, j0:]
        sub[(sub > 50) & (t1[i0:, j0:] < t - 4.0)] = 0
        _decay_hits(sensor, sensor_t, i0, nx, j0, ny, 50, t - 4.0)
        assert np.array_equal(sensor, s1)

        # the tracker's keep mask
        pts = sc.points(pose, mask)
        if pts.shape[0]:
            pts[rng.random(pts.shape[0]) < 0.05, int(rng.integers(0, 2))] = np.nan
        grid = OccupancyGrid(np.where(rng.random((nx, ny)) < 0.3, 100, 0).astype(np.int8), res,
                             (ox, oy))
        near = rng.random((nx, ny)) < 0.3
        xy = pose[:2] + rng.normal(0, 0.2, 2)
        for g, nr in ((grid, near), (None, None)):
            d = pts - xy
            keep = np.einsum("ij,ij->i", d, d) >= 0.3 * 0.3
            keep &= np.isfinite(pts).all(axis=1)
            if g is not None:
                ij = np.floor((pts - np.asarray(g.origin)) / g.resolution)
                inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
                keep &= inside
                ii = np.where(keep, ij[:, 0], 0).astype(int), np.where(keep, ij[:, 1], 0).astype(int)
                keep &= ~nr[ii]
            assert np.array_equal(_keep_mask(pts, xy, g, nr, 0.3), keep)

    # the fusion's deviation means: numpy reduces (k, 3) over axis 0 row after row
    for _ in range(400):
        k = int(rng.integers(1, 1001))
        rows = np.abs(rng.normal(0, 10.0 ** rng.uniform(-6, 1), (k, 3)))
        want = np.add.reduce(rows, axis=0) / k
        assert _column_means([tuple(x) for x in rows.tolist()]) == tuple(want.tolist())

    # the controller's Kd @ [0, 0, r] as kd·r + 0.0 (finite r), against the matrix products
    for _ in range(5000):
        cfg = replace(ControlConfig(), kd_heading=float(rng.uniform(0, 50)),
                      kp_velocity=float(rng.uniform(0, 50)), kp_heading=float(rng.uniform(0, 50)))
        ctl = VelocityHeadingController(cfg)
        vd, vh, eta = rng.normal(0, 1, 2), rng.normal(0, 1, 2), rng.normal(0, 4, 3)
        psi_d = float(rng.uniform(-7, 7))
        r_hat = float(rng.normal(0, 1) * rng.choice([1.0, 1e-300, 0.0, -0.0, 1e12]))
        err = np.array([vd[0] - vh[0], vd[1] - vh[1], ssa(psi_d - float(eta[2]))])
        want = rot3(float(eta[2])).T @ (ctl.Kp @ err) - ctl.Kd @ np.array([0.0, 0.0, r_hat])
        assert ctl.update(vd, psi_d, eta, vh, r_hat).tobytes() == want.tobytes()

    # the DW's prediction, obstacle list and windowed distance
    for _ in range(200):
        nc, nt = int(rng.integers(1, 120)), int(rng.integers(2, 80))
        acc, gain, tt = rng.normal(0, 0.3, (nc, 2)), rng.uniform(0, 5, nt), rng.uniform(0, 6, nt)
        p0, v0 = rng.normal(0, 5, 2), rng.normal(0, 0.5, 2)
        want = np.empty((nc, nt, 2))
        for k in range(2):
            np.multiply(acc[:, k:k + 1], gain[None, :], out=want[:, :, k])
            want[:, :, k] += p0[k] + v0[k] * tt
        traj = np.empty((nc, nt, 2))
        _predict_kernel(acc, gain, tt, float(p0[0]), float(p0[1]), float(v0[0]), float(v0[1]), traj)
        assert traj.tobytes() == want.tobytes()

        obs = rng.random((int(rng.integers(1, 80)), int(rng.integers(1, 80)))) < rng.uniform(0, 0.3)
        nx, ny = obs.shape
        ox, oy, res = float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)), float(rng.choice([0.05, 0.1, 0.25]))
        i0, j0 = int(rng.integers(0, nx)), int(rng.integers(0, ny))
        i1, j1 = int(rng.integers(i0 + 1, nx + 1)), int(rng.integers(j0 + 1, ny + 1))
        ii, jj = np.nonzero(obs[i0:i1, j0:j1])
        obx, oby, rows = _obstacle_centres(obs, i0, i1, j0, j1, ox, oy, res)
        assert obx.tobytes() == (ox + (ii + (i0 + 0.5)) * res).tobytes()
        assert oby.tobytes() == (oy + (jj + (j0 + 0.5)) * res).tobytes()
        m = int(rng.integers(1, 60))
        px = ox + rng.uniform(i0 - 10, i1 + 10, m) * res
        py = oy + rng.uniform(j0 - 10, j1 + 10, m) * res
        px[rng.random(m) < 0.05] = np.nan
        qm = rng.random((m, 4)) < 0.5
        half = float(rng.integers(1, 40)) * res
        dt_pts, dv_pts = np.empty(m), np.empty(m)
        _distance_kernel(px, py, qm, obx, oby, rows, ox, i0, res, half, dt_pts, dv_pts)
        for k in range(m):  # the minimum over every obstacle within ±half
            dx, dy = obx - px[k], oby - py[k]
            inb = ~((dx > half) | (dx < -half) | (dy > half) | (dy < -half))
            d2 = dx * dx + dy * dy
            q = ((qm[k, 0] & (dx >= 0) & (dy >= 0)) | (qm[k, 1] & (dx <= 0) & (dy >= 0))
                 | (qm[k, 2] & (dx <= 0) & (dy <= 0)) | (qm[k, 3] & (dx >= 0) & (dy <= 0)))
            h2 = half * half
            at = d2[inb & (d2 < h2)]
            av = d2[inb & q & (d2 < h2)]
            assert dt_pts[k] == math.sqrt(min(h2, at.min()) if at.size else h2)
            assert dv_pts[k] == math.sqrt(min(h2, av.min()) if av.size else h2)


def test_dw_mover_terms_are_the_full_arrays_minimum() -> None:
    """The DW's mover terms (hit, path and start clearance), computed without the (N, K, T)
    array, equal the reductions of that array: random movers, some grazing the margin,
    ties, and a NaN (which takes the array path)."""
    from console.config import DWConfig
    from console.gnc.dwa import DynamicWindow

    rng = np.random.default_rng(24)
    dw = DynamicWindow(DWConfig(), 0.3)
    upto = dw.end_index + 1
    margin = dw.cfg.moving_margin_m
    hits = 0
    for case in range(400):
        p0, v0 = rng.normal(0, 2, 2), rng.normal(0, 0.3, 2)
        vel, traj = dw.predict(p0, v0, dw.candidates(v0, 0.5))
        k = int(rng.integers(1, 5))
        mv = np.column_stack([p0 + rng.normal(0, 2, (k, 2)), rng.normal(0, 0.4, (k, 2)),
                              rng.uniform(0.1, 1.0, k)])
        if case % 4 == 0:  # a mover on a trajectory point at exactly the margin
            i, j = int(rng.integers(0, traj.shape[0])), int(rng.integers(0, traj.shape[1]))
            mv[0, :2] = traj[i, j] - mv[0, 2:4] * dw._t[j] + [margin + mv[0, 4] + 0.3, 0.0]
        if case % 50 == 7:
            mv[-1, 0] = np.nan
        d = dw._mover_clearance(traj, mv)
        want = ((d < margin).any(axis=(1, 2)), d[:, :, 1:upto].min(axis=(1, 2)),
                d[:, :, 0].min(axis=1))
        got = dw._mover_terms(traj, mv)
        hits += int(want[0].sum())
        for a, b in zip(got, want):
            assert a.tobytes() == b.tobytes()
    assert hits > 0

    # beta (eq. 6.19) of an (N,) array: the compiled pass against the array expression
    from console.gnc.dwa import beta
    for _ in range(200):
        cfg = replace(DWConfig(), d_b_m=float(rng.choice([0.0, 0.5, rng.uniform(0, 3)])))
        d = rng.normal(0.5, 2.0, int(rng.integers(1, 200)))
        d[rng.random(d.shape[0]) < 0.05] = rng.choice([0.0, -0.0, np.inf, np.nan, cfg.d_b_m])
        with np.errstate(divide="ignore", invalid="ignore"):
            far = cfg.beta1 * cfg.d_b_m / d + cfg.beta2
        want = np.where(d <= cfg.d_b_m, float(cfg.beta1), far)
        assert beta(d, cfg).tobytes() == want.tobytes()
