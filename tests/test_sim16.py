"""Session 16's simulator fast paths (issue 24 item 1) give the bits of the code they replaced.

The references are the replaced code itself: :class:`_OldBackend` is ``SimBackend`` with the
session-15 per-tick methods (one ``VesselModel.advance`` call and a Python test per row,
three-copy states, ``MotionCapture.measure`` with a direct draw per sample, the wall
distance through ``WallClearance.distance`` twice, the command's numpy-scalar tests), run
next to the new backend on the same commands; every frame, state and clearance figure must
match exactly (``tobytes`` / ``float.hex``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from console.apps.runner import _hypot
from console.clocks import SimClock
from console.gnc.angles import ssa
from console.gnc.types import SensorFrame
from console.missions.scenario import Disturbance, load_scenario
from sim.backend import SimBackend, WallClearance, _advance_due
from sim.mocap import MotionCapture, NormalBlock
from sim.vessel import STATE_COLS, VesselModel, VesselState


# ------------------------------------------------------------------ the replaced code
def _old_of_row(row: np.ndarray) -> VesselState:
    st = VesselState.__new__(VesselState)
    st.eta, st.nu, st.thrust = row[0:3].copy(), row[3:6].copy(), row[6:9].copy()
    return st


def _old_measure(m: MotionCapture, t, true_eta, rng):
    """MotionCapture.measure before session 16."""
    g = m._grid
    nt = g._next_t
    if nt is not None and t < nt - g._eps:
        return None
    if not g.due(t):
        return None
    rand_frozen = m._random_frozen(t, rng) if m.cfg.freeze_rate_per_s > 0.0 else False
    if m.nan_intervals and m._in(t, m.nan_intervals):
        value = np.full(3, np.nan)
    elif (rand_frozen or (m.freezes and m._in(t, m.freezes))) and m._last is not None:
        value = m._last.copy()
    else:
        e0, e1, e2 = np.asarray(true_eta, dtype=float)[:3].tolist()
        z0, z1, z2 = rng.standard_normal(3).tolist()
        s0, s1, s2 = m._std_f
        value = np.array([e0 + s0 * z0, e1 + s1 * z1, ssa(e2 + s2 * z2)])
    m._last = value
    return value.copy()


class _OldBackend(SimBackend):
    """SimBackend's per-tick path as session 15 left it."""

    def _sample_sensors(self, eta=None):
        t = self.t
        if eta is None:
            eta = self.state.eta
        m = _old_measure(self.mocap, t, eta, self._rng_mocap)
        if m is not None:
            self._pose, self._pose_t, self._pose_new = m, t, True
        sl = self.slam.measure(t, eta, self._rng_slam)
        if sl is not None:
            self._slam, self._slam_t, self._slam_new = sl.pose, sl.t, True
        if t + 1e-12 >= self._next_scan:
            self._scan = self.lidar.read(eta, t, self._rng_lidar)
            self._scan_t = t
            self._scan_pose = np.array(eta, dtype=float)
            self._scan_new = True
            self._next_scan += self._scan_period

    def _advance_to(self, t_target):
        if not self.t + 1e-12 < t_target:
            k = self._clear_key
            if not k or k[0] is not self.state or k[1] != self.t or k[2] is not self.world:
                self._update_clearance()
            return
        model = self.model
        d = self.scenario.disturbance
        if self._act or d.active:
            while self.t + 1e-12 < t_target:
                dt = min(self.dt, t_target - self.t)
                f = self._actuate(dt) if self._act else self.f_cmd
                tau_ext, current = self._disturb(dt)
                rows = model.advance(self.state.row(), f, self.t, t_target, dt, tau_ext, current,
                                     self.distance_m, max_steps=1)
                self._take(rows[0])
        else:
            rows = model.advance(self.state.row(), self.f_cmd, self.t, t_target, self.dt,
                                 dist=self.distance_m)
            k = rows.shape[0] - 1
            if k > 0:
                times = rows[:k, 9].tolist()
                for i in range(k):
                    t = self.t = times[i]
                    if self._sensor_due(t):
                        self._sample_sensors(rows[i, 0:3])
            self._take(rows[-1])
        self._update_clearance()

    def _take(self, row):
        self.state = _old_of_row(row)
        t, self.distance_m = row[9:11].tolist()
        self.t = t
        if self._sensor_due(t):
            self._sample_sensors()

    def _update_clearance(self, dw=None):
        self._clear_key = (self.state, self.t, self.world)
        if self.scenario.obstacles and math.isfinite(self.min_clearance_m):
            xy = self.state.eta[:2]
            x, y = float(xy[0]), float(xy[1])
            hull = self.config.vessel.hull_radius_m
            lb = self.walls.distance(xy)
            for o, r, _loc in self._obstacle_shapes():
                p = o.position(self.t)
                lb = min(lb, math.hypot(x - float(p[0]), y - float(p[1])) - r - 1e-9)
            if lb - hull >= self.min_clearance_m:
                return
        c = self.clearance()
        if c < self.min_clearance_m:
            self.min_clearance_m = c
            self.min_clearance_at_s = self.t
        if c < 0 and not self.collided:
            self.collided = True
            self.collided_at_s = self.t

    def command(self, thrust):
        self._advance_to(self.clock.now())
        f = np.asarray(thrust, dtype=float)
        if f.shape != (3,) or not (math.isfinite(f[0]) and math.isfinite(f[1])
                                   and math.isfinite(f[2])):
            f = np.zeros(3)
        p = self.config.vessel.command_dropout_prob
        if p > 0.0 and self._rng_act.random() < p:
            return
        self.f_cmd = f


# ------------------------------------------------------------------ helpers
def _key(b: SimBackend, f: SensorFrame) -> list:
    out = []
    for v in (f.t, f.pose, f.pose_t, f.pose_new, None if f.scan is None else f.scan.ranges,
              f.scan_t, f.scan_new, f.scan_pose, f.slam_pose, f.slam_t, f.slam_new,
              b.state.eta, b.state.nu, b.state.thrust, b.t, b.distance_m, b.min_clearance_m,
              b.min_clearance_at_s, b.collided, b.collided_at_s, b.f_cmd):
        if isinstance(v, np.ndarray):
            out.append(v.tobytes())
        elif isinstance(v, float):
            out.append(v.hex())
        else:
            out.append(repr(v))
    return out


def _faulty(name: str, rng: np.random.Generator, *, freeze_rate: float = 0.0):
    """``name`` with sensor faults, odd rates and (sometimes) no walls' distance map."""
    sc = load_scenario(name)
    faults = replace(sc.sensors, mocap_freezes=((1.0, 1.5),), mocap_nan=((2.0, 2.3),),
                     slam=replace(sc.sensors.slam, dropouts=((0.5, 0.9),),
                                  enabled=bool(rng.random() < 0.8)))
    cfg = replace(sc.config,
                  mocap=replace(sc.config.mocap, freeze_rate_per_s=freeze_rate,
                                rate_hz=float(rng.choice([50.0, 37.0, 200.0, 13.0]))),
                  lidar=replace(sc.config.lidar, rate_hz=float(rng.choice([10.0, 7.0])),
                                dropout_prob=0.05),
                  vessel=replace(sc.config.vessel, command_dropout_prob=0.1))
    return replace(sc, sensors=faults), cfg


def _drive(cls, sc, cfg, seed, ticks, dts, cmds, meddle=None):
    clock = SimClock()
    b = cls(sc, cfg, clock, seed=seed)
    b.start_at(0.0371)
    keys = []
    t = 0.0371
    for k in range(ticks):
        t += dts[k]
        clock.sleep_until(t)
        if meddle is not None:
            meddle(k, b)
        keys.append(_key(b, b.read()))
        b.command(cmds[k])
    return keys


def _commands(rng, n):
    out = []
    for _ in range(n):
        c = rng.normal(0.0, 8.0, 3)
        u = rng.random()
        if u < 0.05:
            c[int(rng.integers(3))] = np.nan
        elif u < 0.08:
            c = np.zeros(4)  # not a (3,) command: zero thrust
        elif u < 0.12:
            c = np.arange(6.0)[::2] * rng.normal()  # not contiguous
        out.append(c)
    return out


# ------------------------------------------------------------------ the backend
@pytest.mark.parametrize("name,seed,freeze", [("open-water", 3, 0.0), ("three-vessels", 4, 0.0),
                                              ("open-water", 5, 0.7), ("thesis-7.3-static", 6, 0.0)])
def test_backend_tick_is_the_per_row_loop_it_replaced(name, seed, freeze) -> None:
    """Random tick lengths (some with several sensor samples inside one tick, some shorter
    than a step), NaN and non-contiguous commands, lost commands, mocap freezes (scripted and
    random), NaN packets, SLAM drop-outs or no SLAM, LIDAR drop-outs: the same frames, states
    and clearance figures as the replaced per-row loop."""
    rng = np.random.default_rng(seed)
    sc, cfg = _faulty(name, rng, freeze_rate=freeze)
    n = 260
    dts = rng.choice([0.02, 0.02, 0.0173, 0.051, 0.003, 0.0], n).tolist()
    cmds = _commands(rng, n)
    new = _drive(SimBackend, sc, cfg, seed, n, dts, cmds)
    old = _drive(_OldBackend, sc, cfg, seed, n, dts, cmds)
    assert new == old


def test_backend_tick_takes_a_state_changed_from_outside() -> None:
    """A state written into in place, or replaced, between ticks (tests, the console's
    re-simulation) is what the next steps start from, as with the replaced code."""
    rng = np.random.default_rng(8)
    sc, cfg = _faulty("open-water", rng)
    n = 120
    dts = [0.02] * n
    cmds = _commands(rng, n)

    def meddle(k, b):
        if k % 17 == 5:
            b.state.eta[0] += 0.25  # in place: the kept row is the state's own
        elif k % 17 == 11:
            b.state = VesselState(eta=[3.0, 2.0, 0.5], nu=[0.1, 0.0, 0.0])
        elif k % 17 == 14:
            b.state.nu = np.array([0.2, 0.1, 0.0])  # one array replaced
    assert _drive(SimBackend, sc, cfg, 1, n, dts, cmds, meddle) == \
        _drive(_OldBackend, sc, cfg, 1, n, dts, cmds, meddle)


def test_backend_with_disturbances_and_actuator_limits_is_unchanged() -> None:
    """The per-step path (actuators, current, gusts) keeps its own code: same bits."""
    rng = np.random.default_rng(9)
    sc, cfg = _faulty("open-water", rng)
    sc = replace(sc, disturbance=Disturbance(current_mps=(0.02, -0.01), drift_force_n=(0.3, 0.1),
                                             gust_std_n=0.2, gust_tau_s=1.5))
    cfg = replace(cfg, vessel=replace(cfg.vessel, thruster_rate_n_per_s=40.0,
                                      thruster_reversal_s=0.1))
    n = 150
    dts = rng.choice([0.02, 0.0173], n).tolist()
    cmds = _commands(rng, n)
    assert _drive(SimBackend, sc, cfg, 2, n, dts, cmds) == _drive(_OldBackend, sc, cfg, 2, n, dts, cmds)


def test_advance_due_stopping_and_going_on_is_one_advance_call() -> None:
    """Steps cut at random "sensor due" thresholds and resumed from the row: the rows of one
    ``advance`` call, bit for bit; the wall distance comes only with the last step."""
    rng = np.random.default_rng(10)
    model = VesselModel()
    occ = np.zeros((4, 4), dtype=bool)
    occ[0, :] = True
    wc_edt = np.full((4, 4), 0.7)
    from sim.backend import _wall_distance
    for _ in range(400):
        s = rng.normal(0, 1, 9)
        f = rng.normal(0, 10, 3)
        t0 = float(rng.uniform(0, 100))
        t1 = t0 + float(rng.choice([0.02, 0.0173, 0.051, 0.004, 1e-13]))
        ref = model.advance(s, f, t0, t1, 0.005)
        out = np.empty((int((t1 - t0) / 0.005) + 2, STATE_COLS))
        cap = out.shape[0]
        rows, t, dist, src = [], t0, 0.0, s
        while t + 1e-12 < t1 and cap > 0:
            thr = (t + float(rng.uniform(0, 0.03)), t + float(rng.uniform(-0.01, 0.03)),
                   math.inf if rng.random() < 0.5 else t + float(rng.uniform(0, 0.03)))
            n, dw = _advance_due(model.params, src, f, t, t1, 0.005, dist, cap, *thr, out,
                                 occ, wc_edt, -0.1, 0.0, 0.1, 1)
            assert n >= 1
            cap -= n
            rows.extend(out[i].copy() for i in range(n))
            t, dist = out[n - 1, 9:11].tolist()
            src = out[n - 1, 0:9].copy()
            if cap == 0 or not t + 1e-12 < t1:
                x, y = out[n - 1, 0:2].tolist()
                assert dw.hex() == _wall_distance(occ, wc_edt, x, y, -0.1, 0.0, 0.1, 1).hex()
            else:
                assert math.isnan(dw)
        got = np.array(rows).reshape(-1, STATE_COLS)
        assert got.tobytes() == ref.tobytes()


def test_of_row_copies_the_row_once() -> None:
    row = np.arange(11.0)
    st = VesselState.of_row(row)
    row[:] = -1.0
    assert st.eta.tolist() == [0.0, 1.0, 2.0] and st.nu.tolist() == [3.0, 4.0, 5.0]
    assert st.thrust.tolist() == [6.0, 7.0, 8.0]
    assert st.row().tobytes() == np.arange(9.0).tobytes()


def test_wall_distance_of_two_floats_is_distance() -> None:
    sc = load_scenario("thesis-7.3-static")
    rng = np.random.default_rng(12)
    for grid in (sc.truth_map,):
        wc = WallClearance(grid)
        for _ in range(3000):
            xy = rng.uniform(-3, 45, 2)
            assert wc.distance_xy(float(xy[0]), float(xy[1])).hex() == wc.distance(xy).hex()
    empty = replace(sc.truth_map, data=np.zeros_like(sc.truth_map.data))
    wc = WallClearance(empty)
    assert wc.edt is None and wc.distance_xy(1.0, 2.0) == math.inf == wc.distance(np.array([1.0, 2.0]))


# ------------------------------------------------------------------ the motion capture
def test_normal_block_gives_the_draws_of_standard_normal_3() -> None:
    for seed in range(40):
        rng = np.random.default_rng(seed)
        a, b = np.random.default_rng(seed + 1000), np.random.default_rng(seed + 1000)
        nb = NormalBlock(b, size=int(rng.choice([3, 6, 96, 99])))
        for _ in range(int(rng.integers(1, 200))):
            if rng.random() < 0.1:  # a direct draw in between: sync first
                nb.sync()
                assert b.bit_generator.state == a.bit_generator.state
                assert a.exponential(2.0) == b.exponential(2.0)
            want = tuple(a.standard_normal(3).tolist())
            got = nb.take3()
            assert [x.hex() for x in got] == [x.hex() for x in want]
        nb.sync()
        assert b.bit_generator.state == a.bit_generator.state


def test_mocap_sample_is_measure_with_or_without_the_block() -> None:
    rng = np.random.default_rng(13)
    for case in range(30):
        rate = float(rng.choice([0.0, 0.0, 0.8]))
        cfg = replace(MotionCapture().cfg, freeze_rate_per_s=rate, freeze_mean_s=0.3)
        kw = dict(freezes=((0.4, 0.7),), nan_intervals=((1.1, 1.3),))
        m_old, m_new, m_ref = (MotionCapture(cfg, **kw) for _ in range(3))
        g_old, g_new, g_ref = (np.random.default_rng(case) for _ in range(3))
        nb = NormalBlock(g_new, size=9)
        t = 0.0
        for _ in range(150):
            t += float(rng.choice([0.02, 0.013, 0.05]))
            eta = rng.normal(0, 5, 3) if rng.random() < 0.8 else [1, 2, 3]
            want = _old_measure(m_old, t, eta, g_old)
            got = m_new._sample(t, eta, g_new, nb)
            got2 = m_ref.measure(t, eta, g_ref)
            for g in (got, got2):
                assert (g is None) == (want is None)
                if want is not None:
                    assert g.tobytes() == want.tobytes()
        nb.sync()
        assert g_new.bit_generator.state == g_old.bit_generator.state


# ------------------------------------------------------------------ the runner
def test_runner_hypot_is_numpy_hypot() -> None:
    rng = np.random.default_rng(14)
    with np.errstate(over="ignore"):
        a = rng.normal(0, 1, 50000) * 10.0 ** rng.integers(-310, 309, 50000)
        b = rng.normal(0, 1, 50000) * 10.0 ** rng.integers(-310, 309, 50000)
    special = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 1.7976931348623157e308, 1.0]
    pairs = list(zip(a.tolist(), b.tolist())) + [(x, y) for x in special for y in special]
    pairs += [(1.0 + k * 2.0 ** -52, 1e-8 * k) for k in range(2000)]
    with np.errstate(over="ignore"):
        for x, y in pairs:
            assert _hypot(x, y).hex() == float(np.hypot(x, y)).hex()
