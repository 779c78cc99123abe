"""sim.mocap: Qualisys sampling rate, noise, freezes (zero-order hold) and NaN packets."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from console.config import MocapConfig
from sim.mocap import MotionCapture

CFG = MocapConfig()
ETA = np.array([1.0, 2.0, 0.5])


def run(mc: MotionCapture, seconds: float, dt: float = 0.005, seed: int = 0,
        eta=lambda t: ETA) -> tuple[np.ndarray, np.ndarray]:
    """Call measure every dt (as the 200 Hz simulator does); return sample times, values."""
    rng = np.random.default_rng(seed)
    ts, vs = [], []
    for k in range(int(round(seconds / dt))):
        t = k * dt
        v = mc.measure(t, eta(t), rng)
        if v is not None:
            ts.append(t)
            vs.append(v)
    return np.array(ts), np.array(vs)


def test_rate() -> None:
    ts, vs = run(MotionCapture(CFG), 2.0)
    assert len(ts) == 100  # 50 Hz for 2 s
    np.testing.assert_allclose(np.diff(ts), 0.02, atol=1e-9)
    # called slower than the rate: a sample every call, none skipped twice
    ts, _ = run(MotionCapture(CFG), 1.0, dt=0.05)
    assert len(ts) == 20
    # a late call re-aligns; the next one is not immediately due
    mc = MotionCapture(CFG)
    rng = np.random.default_rng(0)
    assert mc.measure(0.0, ETA, rng) is not None
    assert mc.measure(0.01, ETA, rng) is None
    assert mc.measure(0.25, ETA, rng) is not None
    assert mc.measure(0.255, ETA, rng) is None
    assert mc.measure(0.26, ETA, rng) is not None


def test_noise_std() -> None:
    _, vs = run(MotionCapture(CFG), 40.0, dt=0.02)
    err = vs - ETA
    assert len(vs) == 2000
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=2e-4)
    assert err[:, 0].std() == pytest.approx(CFG.noise_std_m, rel=0.1)
    assert err[:, 1].std() == pytest.approx(CFG.noise_std_m, rel=0.1)
    assert err[:, 2].std() == pytest.approx(CFG.noise_std_rad, rel=0.1)


def test_heading_wrapped() -> None:
    mc = MotionCapture(dataclasses.replace(CFG, noise_std_rad=0.1))
    _, vs = run(mc, 2.0, eta=lambda t: np.array([0.0, 0.0, np.pi]))
    assert np.all(vs[:, 2] > -np.pi) and np.all(vs[:, 2] <= np.pi)
    assert np.any(vs[:, 2] < 0)  # some noisy samples wrapped to just above -π


def test_scripted_freeze_holds_exact_value() -> None:
    mc = MotionCapture(CFG, freezes=[(0.5, 1.0)])
    ts, vs = run(mc, 1.5, eta=lambda t: np.array([t, 0.0, 0.0]))
    frozen = (ts >= 0.5) & (ts < 1.0)
    assert frozen.sum() == 25
    held = vs[np.argmax(ts >= 0.5) - 1]  # the last sample before the freeze
    assert np.all(vs[frozen] == held)
    assert vs[ts >= 1.0][0, 0] == pytest.approx(1.0, abs=0.01)  # live again
    assert len(np.unique(vs[~frozen][:, 0])) == (~frozen).sum()


def test_nan_interval() -> None:
    mc = MotionCapture(CFG, nan_intervals=[(0.2, 0.4)])
    ts, vs = run(mc, 0.6)
    bad = (ts >= 0.2) & (ts < 0.4)
    assert bad.sum() == 10
    assert np.all(np.isnan(vs[bad])) and not np.any(np.isnan(vs[~bad]))


def test_random_freezes_reproducible() -> None:
    cfg = dataclasses.replace(CFG, freeze_rate_per_s=0.5, freeze_mean_s=0.5)
    ramp = lambda t: np.array([t, -t, 0.1])  # noqa: E731
    ts, a = run(MotionCapture(cfg), 60.0, seed=7, eta=ramp)
    _, b = run(MotionCapture(cfg), 60.0, seed=7, eta=ramp)
    _, c = run(MotionCapture(cfg), 60.0, seed=8, eta=ramp)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    repeats = np.all(a[1:] == a[:-1], axis=1)
    # expected frozen fraction = rate·mean / (1 + rate·mean) = 0.2
    assert 0.08 < repeats.mean() < 0.35
    # reset restarts the same schedule
    mc = MotionCapture(cfg)
    _, d1 = run(mc, 10.0, seed=3, eta=ramp)
    mc.reset()
    _, d2 = run(mc, 10.0, seed=3, eta=ramp)
    np.testing.assert_array_equal(d1, d2)


def test_no_random_freezes_by_default() -> None:
    _, vs = run(MotionCapture(CFG), 5.0, eta=lambda t: np.array([t, 0.0, 0.0]))
    assert not np.any(np.all(vs[1:] == vs[:-1], axis=1))
