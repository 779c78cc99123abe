"""console.gnc.fusion: inverse-variance position fusion with loss-of-signal detection
(thesis ch. 6.5, eq. 6.32-6.36)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import Config, ConfigError, FusionConfig
from console.gnc.angles import ssa
from console.gnc.control import thrust_matrix
from console.gnc.fusion import PositionFusion
from console.gnc.observer import PassiveObserver
from sim.vessel import VesselModel

CFG = Config()
FC = CFG.fusion
DT = 0.02
MODEL = VesselModel(CFG.vessel)
T = thrust_matrix(CFG.vessel)


def true_step(eta: np.ndarray, nu: np.ndarray, tau: np.ndarray, dt: float):
    a1, b1 = MODEL.derivatives(eta, nu, tau)
    a2, b2 = MODEL.derivatives(eta + 0.5 * dt * a1, nu + 0.5 * dt * b1, tau)
    a3, b3 = MODEL.derivatives(eta + 0.5 * dt * a2, nu + 0.5 * dt * b2, tau)
    a4, b4 = MODEL.derivatives(eta + dt * a3, nu + dt * b3, tau)
    eta = eta + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    nu = nu + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    eta[2] = ssa(eta[2])
    return eta, nu


def observed_run(seconds: float, seed: int, sig_q: float, sig_h: float, sign: float = 1.0):
    """Vessel + mocap (50 Hz) + SLAM (10 Hz), one observer per source, fusion at 10 Hz.

    Returns the RMS xy error of mocap alone, SLAM alone and the fused pose (after 5 s),
    and the mean SLAM position weight.  ``sign`` flips the SLAM noise sequence.
    """
    rng_q, rng_h = np.random.default_rng(seed), np.random.default_rng(seed + 1000)
    eta, nu = np.array([1.0, 2.0, 0.3]), np.zeros(3)
    obs = {n: PassiveObserver(CFG.vessel, CFG.observer) for n in ("mocap", "slam")}
    for o in obs.values():
        o.reset(eta)
    fus = PositionFusion(FC)
    err = {"mocap": [], "slam": [], "fused": []}
    w_slam = []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        tau = T @ np.array([1.2 * math.sin(0.31 * t), 0.9 * math.cos(0.17 * t + 0.4),
                            0.7 * math.sin(0.23 * t + 1.0)])
        eta, nu = true_step(eta, nu, tau, DT)
        yq = eta + rng_q.normal(0, 1, 3) * [sig_q, sig_q, 0.002]
        rq = obs["mocap"].update(DT, yq, tau).residual
        slam_tick = k % 5 == 4
        yh = eta + sign * rng_h.normal(0, 1, 3) * [sig_h, sig_h, 0.02] if slam_tick else None
        rh = obs["slam"].update(DT, yh, tau).residual
        if slam_tick:  # the 10 Hz fusion tick (ch. 6.5.3)
            res = fus.update({"mocap": yq, "slam": yh}, {"mocap": rq, "slam": rh})
            if t > 5.0:
                assert res.eta is not None and all(h["ok"] for h in res.health.values())
                err["mocap"].append(yq[:2] - eta[:2])
                err["slam"].append(yh[:2] - eta[:2])
                err["fused"].append(res.eta[:2] - eta[:2])
                w_slam.append(res.weights["slam"])
    mse = {n: float(np.mean(np.square(v))) for n, v in err.items()}
    return mse, float(np.mean(w_slam))


# ------------------------------------------------------------------ fusion quality
def test_fused_error_is_below_either_source_mocap_1mm_slam_2cm() -> None:
    """With σ 1 mm vs 2 cm the optimal gain over mocap alone is only ~0.25 % of its MSE,
    while the zero-mean cross term between the two noises spreads a single short run by
    about as much.  Pairing each SLAM noise sequence with its negative (antithetic runs)
    cancels that term exactly and leaves the expected gain."""
    a, w1 = observed_run(30.0, seed=11, sig_q=0.001, sig_h=0.02)
    b, w2 = observed_run(30.0, seed=11, sig_q=0.001, sig_h=0.02, sign=-1.0)
    mse = {n: 0.5 * (a[n] + b[n]) for n in a}
    assert mse["fused"] < mse["mocap"] < mse["slam"]
    assert mse["fused"] < 0.999 * mse["mocap"]
    # The residual-based weights are near the inverse-variance optimum σq²/(σq² + σh²).
    w_opt = 0.001 ** 2 / (0.001 ** 2 + 0.02 ** 2)
    assert 0.4 * w_opt < 0.5 * (w1 + w2) < 2.5 * w_opt


def test_fused_error_is_clearly_below_both_for_comparable_noise() -> None:
    mse, w = observed_run(30.0, seed=4, sig_q=0.01, sig_h=0.02)
    assert mse["fused"] < 0.9 * mse["mocap"] < 0.9 * mse["slam"]
    assert 0.1 < w < 0.35  # optimum 0.2


# ------------------------------------------------------------------ synthetic streams
def stream(n: int, seed: int = 0, sig=(0.001, 0.02)):
    """Synthetic 10 Hz poses and residuals: truth moving at 0.2 m/s, per-source noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.1
    truth = np.c_[0.2 * t, 3.0 + 0.5 * np.sin(0.1 * t), np.full(n, 0.1)]
    out = {}
    for name, s in zip(("mocap", "slam"), sig):
        noise = rng.normal(0, 1, (n, 3)) * [s, s, 2 * s]
        out[name] = (truth + noise, noise)
    return truth, out


def run_stream(fus: PositionFusion, data: dict, n: int):
    results = []
    for i in range(n):
        poses = {k: (None if v[0][i] is None else v[0][i]) for k, v in data.items()}
        res = {k: v[1][i] for k, v in data.items()}
        results.append(fus.update(poses, res))
    return results


def test_startup_admission_and_weights() -> None:
    truth, data = stream(40)
    r = run_stream(PositionFusion(FC), data, 40)
    # Admitted after frozen_samples healthy updates (a signal frozen from the start is caught).
    assert r[FC.frozen_samples - 2].eta is None
    assert r[FC.frozen_samples - 2].health["mocap"] == {"ok": False, "reason": "recovering"}
    assert r[FC.frozen_samples - 1].eta is not None
    last = r[-1]
    assert last.health == {"mocap": {"ok": True, "reason": "ok"},
                           "slam": {"ok": True, "reason": "ok"}}
    assert last.weights["mocap"] + last.weights["slam"] == pytest.approx(1.0)
    assert last.weights["mocap"] > 0.99
    # eq. 6.33: the fused std is below the smaller source std.
    s_q = last.source_sigma["mocap"]
    assert last.sigma[0] < s_q[0] and last.sigma[2] < s_q[1]
    np.testing.assert_allclose(1 / last.sigma[0] ** 2,
                               sum(1 / s[0] ** 2 for s in last.source_sigma.values()))


def test_frozen_mocap_is_switched_out_within_the_window_and_back_in() -> None:
    n = 200
    truth, data = stream(n, seed=1)
    q = data["mocap"][0]
    q[80:130] = q[80]  # Qualisys zero-order hold for 5 s (ch. 6.5.2)
    r = run_stream(PositionFusion(FC), data, n)
    frozen_at = next(i for i in range(n) if r[i].health["mocap"]["reason"] == "frozen")
    assert 80 < frozen_at <= 80 + FC.frozen_samples - 1
    for i in range(frozen_at, 130):
        assert r[i].health["mocap"] == {"ok": False, "reason": "frozen"}
        assert r[i].weights == {"mocap": 0.0, "slam": 1.0}
        np.testing.assert_array_equal(r[i].eta, data["slam"][0][i])  # the remaining signal
    back = next(i for i in range(130, n) if r[i].health["mocap"]["ok"])
    assert back == 130 + FC.recover_samples - 1
    assert r[back - 1].health["mocap"]["reason"] == "recovering"
    assert r[-1].weights["mocap"] > 0.99
    # SLAM kept its independence: it was never switched out meanwhile.
    assert all(x.health["slam"]["ok"] for x in r[10:])


def test_slam_jump_is_rejected_at_once_by_the_instantaneous_limit() -> None:
    n = 150
    truth, data = stream(n, seed=2)
    data["slam"][0][60:, 0] += 0.5  # scan-matching jump with a persistent offset
    r = run_stream(PositionFusion(FC), data, n)
    assert r[59].health["slam"]["ok"]
    for i in range(60, n):
        assert r[i].health["slam"] == {"ok": False, "reason": "instant_deviation"}
        assert r[i].weights["slam"] == 0.0
        assert np.linalg.norm(r[i].eta[:2] - truth[i, :2]) < 0.01
    assert FC.instant_deviation_limit_m < 0.5


def test_slow_slam_drift_is_switched_out_by_the_mean_limit() -> None:
    n = 300
    truth, data = stream(n, seed=3)
    t = np.arange(n) * 0.1
    drift = np.clip(t - 5.0, 0.0, None) * 0.03  # 3 cm/s from t = 5 s
    data["slam"][0][:, 1] += drift
    r = run_stream(PositionFusion(FC), data, n)
    out_at = next(i for i in range(10, n) if not r[i].health["slam"]["ok"])
    assert r[out_at].health["slam"]["reason"] == "mean_deviation"  # eq. 6.35-6.36
    # The window mean crosses the limit roughly half a window after the drift itself does.
    cross = 5.0 + FC.mean_deviation_limit_m / 0.03
    assert cross <= t[out_at] <= cross + 0.1 * FC.window_samples + 0.3
    assert drift[out_at] < FC.instant_deviation_limit_m
    # Later the instantaneous limit takes over; SLAM never comes back while drifting.
    assert not any(x.health["slam"]["ok"] for x in r[out_at:])
    assert r[-1].health["slam"]["reason"] == "instant_deviation"


def test_nan_missing_and_recovery() -> None:
    n = 60
    truth, data = stream(n, seed=4)
    data["slam"][0][20:25] = np.nan
    data["mocap"][1][30] = np.nan  # a NaN residual is simply not logged
    fus = PositionFusion(FC)
    r = run_stream(fus, data, n)
    for i in range(20, 25):
        assert r[i].health["slam"] == {"ok": False, "reason": "nan"}
        assert r[i].weights["slam"] == 0.0 and np.all(np.isfinite(r[i].eta))
    assert r[25].health["slam"]["reason"] == "recovering"
    assert r[25 + FC.recover_samples - 1].health["slam"]["ok"]
    assert r[30].health["mocap"]["ok"]
    res = fus.update({"mocap": truth[-1]}, None)  # slam key missing
    assert res.health["slam"] == {"ok": False, "reason": "missing"}
    assert res.weights["mocap"] == 1.0


def test_no_source_gives_none() -> None:
    fus = PositionFusion(FC)
    res = fus.update({"mocap": None, "slam": [np.nan, 1.0, 0.0]})
    assert res.eta is None and res.sigma is None and not res.ok
    assert res.weights == {"mocap": 0.0, "slam": 0.0}
    assert res.health["mocap"]["reason"] == "missing" and res.health["slam"]["reason"] == "nan"
    # Both frozen: both out.
    truth, data = stream(30, seed=5)
    for k in data:
        data[k][0][10:] = data[k][0][10]
    r = run_stream(PositionFusion(FC), data, 30)
    assert r[-1].eta is None
    assert {h["reason"] for h in r[-1].health.values()} == {"frozen"}


def test_slam_alone_is_not_deviation_checked_while_the_reference_is_out() -> None:
    n = 80
    truth, data = stream(n, seed=6)
    data["mocap"][0][30:] = np.nan
    data["slam"][0][40:, 0] += 0.5  # undetectable without the reference (thesis limitation)
    r = run_stream(PositionFusion(FC), data, n)
    assert all(x.health["slam"]["ok"] for x in r[30:])
    assert r[-1].weights == {"mocap": 0.0, "slam": 1.0}


def test_heading_is_fused_on_the_circle() -> None:
    fus = PositionFusion(dataclasses.replace(FC, frozen_samples=2))
    a = np.array([0.0, 0.0, math.pi - 0.01])
    b = np.array([0.0, 0.0, -math.pi + 0.01])  # 0.02 rad apart across the wrap
    res_ = {"mocap": [0.001, 0.001, 0.01], "slam": [0.001, 0.001, 0.01]}
    fus.update({"mocap": a + [1e-6, 0, 0], "slam": b + [1e-6, 0, 0]}, res_)
    res = fus.update({"mocap": a, "slam": b}, res_)
    assert res.heading_weights["mocap"] == pytest.approx(0.5)
    assert abs(ssa(res.eta[2] - math.pi)) < 1e-9


def test_residual_gate_and_thesis_variance_option() -> None:
    cfg = dataclasses.replace(FC, frozen_samples=2)
    p = np.array([1.0, 1.0, 0.0])

    def two(f: PositionFusion, res: dict):
        f.update({"mocap": p - 1e-4, "slam": p + 0.01 - 1e-4}, res)
        return f.update({"mocap": p, "slam": p + 0.01}, res)

    res = two(PositionFusion(cfg), {"mocap": [0.001] * 3, "slam": [0.4, 0, 0]})
    assert res.health["slam"] == {"ok": False, "reason": "residual"}
    # mean|r| as the variance (thesis wording) weighs less sharply than σ = sqrt(π/2) mean|r|.
    w = {}
    for lit in (False, True):
        f = PositionFusion(dataclasses.replace(cfg, residual_is_variance=lit))
        w[lit] = two(f, {"mocap": [0.001] * 3, "slam": [0.02] * 3}).weights["slam"]
    assert w[True] > w[False]
    assert w[True] == pytest.approx(0.001 / (0.001 + 0.02))


def test_bad_input_and_config_validation() -> None:
    fus = PositionFusion(FC)
    with pytest.raises(ValueError):
        fus.update({"gps": [0, 0, 0]})
    with pytest.raises(ValueError):
        fus.update({"mocap": [0, 0]})
    with pytest.raises(ConfigError):
        FusionConfig(sources=("a", "a"), prior_sigma_m=(1, 1), prior_sigma_rad=(1, 1))
    with pytest.raises(ConfigError):
        FusionConfig(prior_sigma_m=(0.001,))
    with pytest.raises(ConfigError):
        FusionConfig(frozen_samples=1)
