"""console.gnc.frames: off-line grid-search alignment and on-line SLAM conversion
(thesis ch. 5.1.3-5.1.4, eq. 5.5)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.gnc.angles import ssa
from console.gnc.frames import Alignment, OnlineFrameConverter, align_grid_search, apply, invert

STEP = 0.005


def track(n: int, seed: int = 0) -> np.ndarray:
    """A lawn-mower-ish vessel track in a 24 × 6 m basin, (n, 3) poses."""
    t = np.linspace(0.0, 300.0, n)
    x = 12.0 + 10.0 * np.sin(0.021 * t)
    y = 3.0 + 2.5 * np.sin(0.13 * t + 0.5)
    psi = ssa(0.2 * np.sin(0.05 * t) + 0.01 * t)
    return np.c_[x, y, psi]


def transform(eta: np.ndarray, rot: float, off) -> np.ndarray:
    return apply(Alignment(rot, np.asarray(off, float)), eta)


# ------------------------------------------------------------------ apply / invert
def test_apply_is_eq_5_5_and_invert_undoes_it() -> None:
    a = Alignment(math.pi / 2, np.array([1.0, -2.0]))
    np.testing.assert_allclose(apply(a, [1.0, 0.0]), [1.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(apply(a, [1.0, 0.0, 3.0]), [1.0, -1.0, ssa(3.0 + math.pi / 2)],
                               atol=1e-12)
    pts = track(50)
    np.testing.assert_allclose(apply(invert(a), apply(a, pts)), pts, atol=1e-12)
    with pytest.raises(ValueError):
        apply(a, np.zeros((3, 4)))


# ------------------------------------------------------------------ grid search
@pytest.mark.parametrize("rot", [0.0, 0.7, 2.345, math.pi - 0.001, -0.8, -2.9])
def test_grid_search_recovers_rotation_and_offset(rot: float) -> None:
    rng = np.random.default_rng(1)
    src = track(800)[:, :2]
    off = np.array([4.2, -13.1])
    dst = transform(src, rot, off) + rng.normal(0.0, 0.001, src.shape)
    a = align_grid_search(src, dst, STEP)
    assert abs(ssa(a.rotation_rad - rot)) <= STEP / 2 + 1e-9  # the grid point nearest rot
    # The offset error comes from the ≤ step/2 rotation error times the track's distance
    # from the origin (≈ 13 m here) plus noise.
    assert np.linalg.norm(a.offset - off) < 13.0 * STEP / 2 + 0.002
    resid = apply(a, src) - dst
    assert a.mean_abs_error_m == pytest.approx(np.mean(np.abs(resid)), rel=1e-6)
    assert a.n == 800


@settings(max_examples=15, deadline=None)
@given(rot=st.floats(-math.pi, math.pi - 1e-6), ox=st.floats(-20, 20), oy=st.floats(-20, 20))
def test_grid_search_property(rot: float, ox: float, oy: float) -> None:
    src = track(200)[:, :2]
    dst = transform(src, rot, (ox, oy))
    a = align_grid_search(src, dst, STEP)
    assert abs(ssa(a.rotation_rad - rot)) <= STEP / 2 + 1e-9
    # Without noise the converted track is within the rotation-step error of the target.
    assert np.max(np.abs(apply(a, src) - dst)) < 12.0 * STEP


def test_grid_search_drops_nan_pairs_and_rejects_bad_input() -> None:
    src = track(100)[:, :2]
    dst = transform(src, 1.0, (1.0, 2.0))
    src[5] = np.nan
    dst[7, 1] = np.nan
    a = align_grid_search(src, dst)
    assert a.n == 98 and abs(ssa(a.rotation_rad - 1.0)) <= STEP / 2 + 1e-9
    with pytest.raises(ValueError):
        align_grid_search(src[:, :1], dst[:, :1])
    with pytest.raises(ValueError):
        align_grid_search(np.full((3, 2), np.nan), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        align_grid_search(src, dst, step_rad=0.0)


def test_grid_search_is_vectorised_and_fast_for_10k_points() -> None:
    rng = np.random.default_rng(2)
    src = track(10_000)[:, :2]
    dst = transform(src, -1.234, (3.0, 4.0)) + rng.normal(0.0, 0.001, src.shape)
    t0 = time.perf_counter()
    a = align_grid_search(src, dst)
    wall = time.perf_counter() - t0
    assert abs(ssa(a.rotation_rad + 1.234)) <= STEP / 2 + 1e-9
    assert wall < 2.0  # ~0.04 s on a laptop; generous for slow CI machines


# ------------------------------------------------------------------ on-line conversion
def feed(conv: OnlineFrameConverter, slam: np.ndarray, ref: np.ndarray, healthy=None) -> list:
    used = []
    for i in range(len(slam)):
        h = True if healthy is None else bool(healthy[i])
        used.append(conv.update(slam[i], ref[i], h))
    return used


def test_online_converter_learns_mean_heading_and_offset() -> None:
    rng = np.random.default_rng(3)
    ref = track(300)
    rot, off = 0.9, np.array([-3.0, 7.5])
    slam = apply(invert(Alignment(rot, off)), ref)  # slam frame -> ref by (rot, off)
    slam_noisy = slam + rng.normal(0, 1, slam.shape) * [0.02, 0.02, 0.01]
    conv = OnlineFrameConverter(window=100)
    assert not conv.ready and np.all(np.isnan(conv.convert(slam[0])))
    used = feed(conv, slam_noisy, ref + rng.normal(0, 1, ref.shape) * [0.001, 0.001, 0.002])
    assert all(used)
    a = conv.alignment
    assert abs(ssa(a.rotation_rad - rot)) < 0.005
    assert np.linalg.norm(apply(a, slam[-1])[:2] - ref[-1][:2]) < 0.03
    np.testing.assert_allclose(conv.convert(slam[:10]), apply(a, slam[:10]))
    assert conv.n_pairs == 100


def test_online_converter_heading_mean_is_circular() -> None:
    ref = track(60)
    rot = math.pi - 0.01  # δ_i straddle ±π: an arithmetic mean would give ≈ 0
    slam = apply(invert(Alignment(rot, np.zeros(2))), ref)
    slam[::2, 2] = ssa(slam[::2, 2] - 0.015)  # half of the δ_i become π + 0.005 ≡ -π + 0.005
    conv = OnlineFrameConverter(window=60)
    feed(conv, slam, ref)
    assert abs(ssa(conv.alignment.rotation_rad - (math.pi - 0.0025))) < 1e-6


def test_parameters_frozen_while_reference_is_unhealthy_or_frozen() -> None:
    ref = track(2000)  # 0.15 s between samples: a few cm of motion
    slam = apply(invert(Alignment(0.3, np.array([1.0, 1.0]))), ref)
    conv = OnlineFrameConverter(window=50)
    feed(conv, slam[:100], ref[:100])
    a0 = conv.alignment
    # Reference flagged unhealthy by the fusion: nothing changes, conversion still works.
    bad_ref = ref[100:150] + [0.5, 0.0, 0.0]
    used = feed(conv, slam[100:150], bad_ref, healthy=[False] * 50)
    assert not any(used) and conv.last_reason == "ref_unhealthy"
    assert conv.alignment is a0
    np.testing.assert_allclose(conv.convert(slam[149]), ref[149], atol=1e-9)
    # Qualisys zero-order hold: the reference repeats exactly -> frozen, pairs rejected.
    held = np.repeat(ref[150:151], 20, axis=0)
    used = feed(conv, slam[150:170], held)
    # The first two samples of a hold cannot be told from fresh ones (frozen_samples = 3).
    assert used[:2] == [True, True]
    assert not any(used[2:]) and conv.last_reason == "ref_frozen"
    # NaN on either side.
    assert not conv.update([np.nan, 0, 0], ref[170]) and conv.last_reason == "nan"
    assert not conv.update(slam[171], None) and conv.last_reason == "nan"
    # The reference moves again: pairs are accepted again.
    assert conv.update(slam[172], ref[172]) and conv.last_reason == "ok"


def test_outliers_are_gated_and_a_persistent_jump_is_relearnt() -> None:
    ref = track(400)
    slam = apply(invert(Alignment(-0.4, np.array([2.0, 0.0]))), ref)
    conv = OnlineFrameConverter(window=30, gate_m=0.2, relearn_after=40)
    feed(conv, slam[:50], ref[:50])
    a0 = conv.alignment
    spike = slam[50].copy()
    spike[0] += 1.0
    assert not conv.update(spike, ref[50]) and conv.last_reason == "outlier"
    assert conv.alignment is a0
    # SLAM jumps by 0.5 m and stays there: gated for relearn_after pairs, then relearnt.
    jumped = slam[51:200].copy()
    jumped[:, :2] += 0.5
    reasons = []
    for sl, rf in zip(jumped, ref[51:200]):
        conv.update(sl, rf)
        reasons.append(conv.last_reason)
    # The spike counted as the first of 40 consecutive gate rejections.
    assert reasons[:38] == ["outlier"] * 38 and reasons[38] == "relearn"
    assert set(reasons[39:]) == {"ok"}
    assert np.linalg.norm(conv.convert(jumped[-1])[:2] - ref[199][:2]) < 1e-6
    # relearn_after = 0: never relearn.
    conv2 = OnlineFrameConverter(window=30, gate_m=0.2, relearn_after=0)
    feed(conv2, slam[:50], ref[:50])
    assert not any(feed(conv2, jumped, ref[51:200]))


def test_converter_validates_arguments() -> None:
    with pytest.raises(ValueError):
        OnlineFrameConverter(window=3, min_pairs=5)
    with pytest.raises(ValueError):
        OnlineFrameConverter(frozen_samples=1)
