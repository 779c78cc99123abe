"""Session 16's estimate, control and safety fast paths (issue 24 item 1) give the bits of
the code they replaced.

Each reference below is the replaced code (numpy's reduce, the matmul, the interpreted
observer glue, the array conversions), run on random inputs next to the new path; every
case must match exactly (``tobytes`` / ``float.hex``: the sign of a zero counts).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from console.config import Config, ControlConfig, ObserverConfig
from console.gnc import control, fusion
from console.gnc.angles import rot3, ssa
from console.gnc.control import ReferenceFilter, ThrustAllocator, VelocityHeadingController
from console.gnc.fusion import PositionFusion
from console.gnc.navigation import Navigator
from console.gnc.observer import PassiveObserver, _integrate, _wrap
from console.gnc.types import Scan, SensorFrame
from console.runtime.safety import OK, SafetyMonitor


def _hex(v) -> str:
    return float(v).hex()


# ---------------------------------------------------------------- fusion's window mean
def test_window_mean_is_numpys_reduce_on_every_length() -> None:
    """``_mean`` (numpy's pairwise sum, written out) against ``np.add.reduce`` of the array,
    for every window length to 1000 and values that cancel, zeros of both signs, inf."""
    assert fusion._pairwise_matches_numpy()
    rng = np.random.default_rng(16)
    lengths = list(range(1, 300)) + [383, 384, 385, 511, 512, 513, 640, 999, 1000]
    for k in lengths:
        for kind in range(5):
            if kind == 0:
                v = rng.normal(size=k) * 10.0 ** rng.uniform(-8, 8, size=k)
            elif kind == 1:
                v = np.abs(rng.normal(size=k)) * 1e-3  # what the windows hold: |ỹ|
            elif kind == 2:
                v = rng.choice([0.0, -0.0, 1e-300, -1e-300, 1.0, -1.0, 1e16, 3.0], size=k)
            elif kind == 3:
                v = np.full(k, -0.0)
            else:
                v = rng.uniform(0, 1, size=k)
                v[int(rng.integers(0, k))] = float(rng.choice([np.inf, 1e308]))
            d = deque(v.tolist())
            want = float(np.add.reduce(np.fromiter(d, float, k))) / k
            assert _hex(fusion._mean(d)) == _hex(want), (k, kind)


def test_window_mean_falls_back_to_numpy(monkeypatch) -> None:
    monkeypatch.setattr(fusion, "_PAIRWISE_OK", [False])
    d = deque([0.1, 0.2, 0.3] * 4)
    assert _hex(fusion._mean(d)) == _hex(float(np.add.reduce(np.array(d))) / 12)


def test_fusion_windows_hold_the_old_values_and_results_match_list_inputs() -> None:
    """Residuals are taken as floats now (the windows held numpy scalars); poses and
    residuals given as lists take the general conversion (the old code's), arrays the
    fast one: the same windows, results and health, tick by tick, with drop-outs, NaN,
    a frozen source and a source off the reference."""
    rng = np.random.default_rng(3)
    cfg = Config().fusion
    fa, fb = PositionFusion(cfg), PositionFusion(cfg)
    frozen = np.array([1.0, 2.0, 0.5])
    for k in range(600):
        base = np.array([1.0, 2.0, 0.3]) + rng.normal(size=3) * 1e-3
        poses, res = {}, {}
        for i, n in enumerate(cfg.sources):
            p = base + rng.normal(size=3) * (1e-3 if i == 0 else 1e-2)
            if 100 < k < 160 and i == 1:
                p = frozen
            if 300 < k < 330 and i == 0:
                p = None
            if k % 97 == 5:
                p = np.array([np.nan, 1.0, 0.0])
            if 400 < k < 420 and i == 1:
                p = p + 0.5  # off the reference
            poses[n] = p
            r = rng.normal(size=3) * 1e-3 * (1 + 50 * (k % 53 == 0))
            res[n] = None if k % 7 == 3 else (np.array([np.nan, 0, 0]) if k % 31 == 1 else r)
        ra = fa.update(poses, res)
        rb = fb.update({n: None if p is None else list(p) for n, p in poses.items()},
                       {n: None if r is None else list(r) for n, r in res.items()})
        assert ra.health == rb.health and ra.weights == rb.weights
        assert ra.heading_weights == rb.heading_weights
        assert (ra.eta is None) == (rb.eta is None)
        if ra.eta is not None:
            assert ra.eta.tobytes() == rb.eta.tobytes()
            assert ra.sigma.tobytes() == rb.sigma.tobytes()
        for n in cfg.sources:
            assert ra.source_sigma[n].tobytes() == rb.source_sigma[n].tobytes()
        # the |ỹ| window: the numpy-scalar expression the old code appended
        for n in cfg.sources:
            r = res[n]
            if r is not None and np.all(np.isfinite(r)) and ra.health[n]["reason"] in ("ok", "recovering"):
                a = np.asarray(r, dtype=float)
                assert _hex(fa._src[n].res_pos[-1]) == _hex(0.5 * (abs(a[0]) + abs(a[1])))
                assert _hex(fa._src[n].res_psi[-1]) == _hex(abs(a[2]))
    with pytest.raises(ValueError, match="unknown fusion source"):
        fa.update({"gps": np.zeros(3)})
    with pytest.raises(ValueError, match="unknown fusion source"):
        fa.update({}, {"gps": np.zeros(3)})


# ---------------------------------------------------------------- control
def _controller_ref(ctl, vd, psi_d, eta, vh, r_hat):
    err = np.array([vd[0] - vh[0], vd[1] - vh[1], ssa(float(psi_d) - float(eta[2]))])
    return rot3(float(eta[2])).T @ (ctl.Kp @ err) - ctl.Kd @ np.array([0.0, 0.0, float(r_hat)])


def test_controller_rotation_is_the_matmul() -> None:
    """The controller's scalar ``rot3(ψ)ᵀ w`` against the two matrix products, with errors
    that are exactly zero (rows of ±0: the matmul's own), ψ = 0 and ±π, a zero gain,
    non-finite parts, and inputs as lists (the general conversion)."""
    assert control._plain_matches_matmul()
    rng = np.random.default_rng(11)
    for i in range(6000):
        cfg = replace(ControlConfig(), kd_heading=float(rng.choice([0.0, rng.uniform(0, 50)])),
                      kp_velocity=float(rng.choice([0.0, rng.uniform(0, 50)])),
                      kp_heading=float(rng.choice([0.0, rng.uniform(0, 50)])))
        ctl = VelocityHeadingController(cfg)
        vh = rng.normal(0, 1, 2) * rng.choice([1.0, 1e-300, 0.0])
        vd = vh.copy() if rng.random() < 0.3 else rng.normal(0, 1, 2)
        if rng.random() < 0.3:
            vd[int(rng.integers(0, 2))] = vh[int(rng.integers(0, 2))]
        if rng.random() < 0.05:
            vd[int(rng.integers(0, 2))] = float(rng.choice([np.inf, np.nan, -0.0]))
        eta = rng.normal(0, 4, 3)
        eta[2] = float(rng.choice([eta[2], 0.0, -0.0, math.pi, -math.pi, 1e-300]))
        psi_d = float(eta[2]) if rng.random() < 0.2 else float(rng.uniform(-7, 7))
        r_hat = float(rng.choice([rng.normal(0, 1), 0.0, -0.0, np.nan]))
        with np.errstate(invalid="ignore"):
            want = _controller_ref(ctl, vd, psi_d, eta, vh, r_hat)
            got = ctl.update(vd, psi_d, eta, vh, r_hat) if i % 3 else \
                ctl.update(vd.tolist(), psi_d, eta.tolist(), vh.tolist(), r_hat)
        assert got.tobytes() == want.tobytes(), (vd, psi_d, eta, vh, r_hat)
    assert control._rotate_back_plain(0.3, 0.0, -0.0, 1.0) is None  # a ±0 row: the matmul
    assert control._rotate_back_plain(0.3, math.inf, 1.0, 1.0) is None


def test_reference_filter_keeps_exp_of_the_same_dt_only() -> None:
    rng = np.random.default_rng(5)
    for _ in range(100):
        rf = ReferenceFilter(float(rng.uniform(0.1, 5.0)), dim=2)
        y = [0.0, 0.0]
        for _ in range(40):
            u = rng.normal(0, 1, 2) * rng.choice([1.0, 0.0, 1e-300])
            dt = float(rng.choice([0.02, 0.02, 0.0, -0.0, 0.02 + 1e-17, rng.uniform(0, 0.1)]))
            a = math.exp(-rf.cutoff_rad_s * dt)
            y = [a * yi + (1.0 - a) * ui for yi, ui in zip(y, u.tolist())]
            out = rf.update(u if rng.random() < 0.7 else u.tolist(), dt)
            assert out.tobytes() == np.array(y).tobytes()
    rf = ReferenceFilter(1.0)
    rf.update(np.ones(2), 0.02)
    assert np.isnan(rf.update(np.ones(2), math.nan)).all()  # NaN dt: never a kept one


def test_allocator_fast_conversion_is_the_general_one() -> None:
    rng = np.random.default_rng(8)
    al = ThrustAllocator(Config().vessel)
    for _ in range(3000):
        tau = rng.normal(0, 1, 3) * 10.0 ** rng.uniform(-3, 3, 3)
        if rng.random() < 0.05:
            tau[int(rng.integers(0, 3))] = float(rng.choice([np.nan, np.inf, -0.0]))
        a = al.allocate(tau)
        sa = (al.last_saturated, al.last_scale, al.last_nonfinite)
        b = al.allocate(tau.tolist())
        assert a.tobytes() == b.tobytes() and sa == (al.last_saturated, al.last_scale,
                                                    al.last_nonfinite)


# ---------------------------------------------------------------- the observer's step
def _advance_ref(o: PassiveObserver, dt, has_y, y0, y1, y2, tx, ty, tn) -> None:
    """PassiveObserver.advance before session 16: the interpreted glue around _integrate."""
    dt = float(dt)
    if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tn)):
        tx = ty = tn = 0.0
    meas = False
    mx = my = 0.0
    d0 = 0.0
    x = o._x
    if has_y and math.isfinite(y0) and math.isfinite(y1) and math.isfinite(y2):
        meas = True
        mx, my = y0, y1
        x0, x1, x2, x3, x4, x5 = x[:6].tolist()
        d0 = ssa(y2 - x2)
        c, sn = math.cos(x2), math.sin(x2)
        px = x0 + dt * (c * x3 - sn * x4)
        py = x1 + dt * (sn * x3 + c * x4)
        o._res3 = (mx - px, my - py, _wrap(d0 - dt * x5))
        o._residual = None
    if dt > 0.0:
        n = max(1, int(math.ceil(dt / o.cfg.max_step_s - 1e-9)))
        _integrate(o.params, x, n, dt / n, meas, mx, my, d0, tx, ty, tn)
    if meas and dt > 0.0:
        o._age = 0.0
    else:
        o._age += dt
    o._state = None


def test_observer_step_kernel_is_the_interpreted_glue() -> None:
    """One kernel call (residual, step count, RK4) against the interpreted code, from random
    states: headings about ±π (the wraps), dt of 0, one and several sub-steps, NaN and
    missing measurements, non-finite force."""
    rng = np.random.default_rng(4)
    for case in range(300):
        cfg = replace(ObserverConfig(), max_step_s=float(rng.choice([0.02, 0.005, 0.013, 0.01])))
        a, b = PassiveObserver(cfg=cfg), PassiveObserver(cfg=cfg)
        x = rng.normal(0, 1, 9)
        x[2] = float(rng.choice([rng.uniform(-math.pi, math.pi), math.pi - 1e-12, -math.pi]))
        a._x[:] = x
        b._x[:] = x
        a._age = b._age = float(rng.choice([0.0, 0.3, math.inf]))
        for _ in range(30):
            dt = float(rng.choice([0.0, 0.02, 0.1, 0.07, 0.14, rng.uniform(0, 0.2)]))
            has_y = bool(rng.random() < 0.7)
            y = (x[:3] + rng.normal(0, 0.05, 3)).tolist()
            y[2] = float(rng.choice([y[2], y[2] + 2 * math.pi, -y[2] - math.pi]))
            if rng.random() < 0.1:
                y[int(rng.integers(0, 3))] = math.nan
            tau = rng.normal(0, 5, 3).tolist()
            if rng.random() < 0.05:
                tau[0] = math.inf
            a.advance(dt, has_y, *y, *tau)
            _advance_ref(b, dt, has_y, *y, *tau)
            assert a._x.tobytes() == b._x.tobytes(), case
            assert [_hex(v) for v in a._res3] == [_hex(v) for v in b._res3]
            assert _hex(a._age) == _hex(b._age)
            assert a.state.residual.tobytes() == b.state.residual.tobytes()
    with pytest.raises(ValueError):
        PassiveObserver().advance(-0.1, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- the navigator
def test_navigator_fast_conversions_are_the_general_ones() -> None:
    """Poses and τ as float64 arrays take the new fast paths, as lists the general
    conversion (the old code's): the same estimates tick by tick, through drop-outs, NaN
    poses, a frozen mocap, a SLAM off the reference and a long gap (re-initialisation)."""
    rng = np.random.default_rng(9)
    cfg = Config()
    na, nb = Navigator(cfg), Navigator(cfg)
    truth = np.array([1.0, 1.0, 0.2])
    held = None
    for k in range(1500):
        t = k * 0.02
        truth = truth + np.array([0.004, 0.002, 0.001])
        m = truth + rng.normal(0, 1e-3, 3) if k % 2 == 0 else None
        if 200 < k < 300 and m is not None:
            held = held if held is not None else m
            m = held  # frozen (zero-order hold)
        if 500 < k < 700:
            m = None  # mocap drop-out
        if m is not None and k % 61 == 0:
            m = np.array([np.nan, np.nan, np.nan])
        s = truth + rng.normal(0, 1e-2, 3) if k % 5 == 0 else None
        if s is not None and 900 < k < 950:
            s = s + 0.4
        if 1100 < k < 1300:
            m = s = None  # both out: dead reckoning, then re-initialisation
        tau = rng.normal(0, 2, 3)
        ea = na.update_sources(t, m, s, tau)
        eb = nb.update_sources(t, None if m is None else m.tolist(),
                               None if s is None else s.tolist(), tau.tolist())
        assert ea.eta.tobytes() == eb.eta.tobytes() and ea.v_xy.tobytes() == eb.v_xy.tobytes()
        assert (ea.r, ea.valid, ea.age_s, ea.source, ea.weights, ea.health, ea.sigma_pos_m,
                ea.reason, ea.speed_scale) == (eb.r, eb.valid, eb.age_s, eb.source,
                                               eb.weights, eb.health, eb.sigma_pos_m,
                                               eb.reason, eb.speed_scale)
    with pytest.raises(ValueError, match="unknown position source"):
        na.update_poses(31.0, {"gps": None}, np.zeros(3))


# ---------------------------------------------------------------- safety
class _Nav:
    def __init__(self, eta, v_xy, valid=True):
        self.eta, self.v_xy, self.valid = eta, v_xy, valid


def test_safety_filter_fast_paths_are_the_general_ones() -> None:
    """The filter with float64 arrays (fast paths) and with lists (the general conversion)
    on the same scans, poses, velocities and commands: the same thrust, state, latch and
    events, through slow zones, stops (collision and invalid thrust), NaN velocity and
    recovery. A command it passes is returned as the same object (the loop tests that)."""
    rng = np.random.default_rng(12)
    cfg = Config()
    cfg = replace(cfg, safety=replace(cfg.safety, healthy_s=0.1))
    ma, mb = SafetyMonitor(cfg), SafetyMonitor(cfg)
    n = 360
    for k in range(3000):
        near = (0.55, 0.9, 1.5, 4.0)[(k // 100) % 4]  # a block of ticks per scene
        t = k * 0.02
        eta = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(-4, 4)])
        v = rng.normal(0, 0.3, 2)
        if k % 97 == 0:
            v[0] = math.nan
        f = np.clip(rng.normal(0, 0.8, 3), -2.0, 2.0)
        if k % 211 == 100:
            f[1] = 1e6  # out of range: invalid thrust
        frame = None
        if k % 5 == 0:
            r = np.full(n, np.inf)
            sel = rng.random(n) < 0.3
            r[sel] = rng.uniform(near, near + 1.0, int(sel.sum()))
            if k % 15 == 0:
                r[3] = np.nan
            sc = Scan(r, t)
            frame = SensorFrame(t, scan=sc, scan_t=t, scan_new=True)
        ga = ma.filter(t, f, _Nav(eta, v), frame)
        gb = mb.filter(t, f.tolist(), _Nav(eta.tolist(), v.tolist()), frame)
        assert np.asarray(ga).tobytes() == np.asarray(gb, dtype=float).tobytes(), k
        assert (ma.state, ma.latched, ma.stops, ma.slows, ma.invalid_commands) == \
            (mb.state, mb.latched, mb.stops, mb.slows, mb.invalid_commands)
        assert _hex(ma.predicted_clearance_m) == _hex(mb.predicted_clearance_m)
        assert [(e.kind, e.message) for e in ma.pop_events()] == \
            [(e.kind, e.message) for e in mb.pop_events()]
        if ma.state == OK and np.all(np.isfinite(v)) and f[1] < 1e5:
            assert ga is f
    assert ma.stops > 0 and ma.slows > 0 and ma.invalid_commands > 0
