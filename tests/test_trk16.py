"""Session 16's tracker kernels (issue 24 item 1) give the bits of the numpy code they replaced.

Each kernel is run next to the numpy expressions it stands for (kept in tracking.py as the
``*_numpy`` functions, the path for other dtypes) on random inputs: 1 to 20 clusters,
single-point clusters, clusters of more than 128 points (numpy's pairwise sum splits them),
signed zeros, NaN and inf, ties. Every value must match exactly (``tobytes``: the sign of a
zero counts). The whole tracker is then run with the kernels and with the numpy code on
random scenes (births and drops, 0 and 20 tracks, a track on the vessel, NaN state).
"""

from __future__ import annotations

from contextlib import contextmanager
from unittest import mock

import numpy as np
import pytest

from console.config import TrackingConfig
from console.gnc import tracking
from console.gnc.tracking import _DIRS, _KASA_A, _KASA_RIDGE, _N_ORIENT, ObstacleTracker


def _same(a, b, what=""):
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), what


def _segments(rng, k, big=False):
    """Counts (k,) of 1..40 points each (some 1, some > 128 with ``big``), their starts and
    the label of every point."""
    cnt = rng.integers(1, 40, k)
    cnt[rng.random(k) < 0.2] = 1
    cnt[rng.random(k) < 0.15] = 3  # the smallest cluster the round test refuses
    cnt[rng.random(k) < 0.15] = 4  # the smallest it takes
    if big:
        cnt[rng.integers(0, k)] = int(rng.integers(129, 400))
    starts = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)
    return cnt.astype(np.int64), starts, np.repeat(np.arange(k), cnt).astype(np.int64)


def _points(rng, n, k, lab):
    """Points about per-cluster centroids: spread of many scales, some repeated, some
    collinear, sometimes exact zeros."""
    q = rng.normal(0.0, 1.0, (n, 2)) * 10.0 ** rng.integers(-3, 2, (n, 1))
    if n > 3 and rng.random() < 0.3:
        q[1:3] = q[0]
    if rng.random() < 0.2:
        q[:, 1] = 0.0
    if rng.random() < 0.1:
        q[rng.integers(0, n)] = -0.0
    # centred per cluster, as _sort_clusters makes them
    cen = np.zeros((k, 2))
    np.add.at(cen, lab, q)
    cen /= np.bincount(lab, minlength=k)[:, None]
    return q - cen[lab]


# ------------------------------------------------------------------ the pairwise sum
def test_segment_sum_is_numpys_reduceat() -> None:
    rng = np.random.default_rng(16)
    for trial in range(400):
        n = int(rng.integers(1, 600))
        x = rng.normal(0.0, 1.0, n) * 10.0 ** rng.integers(-8, 8, n)
        if trial % 9 == 0:
            x[:] = -0.0
        if trial % 13 == 0:
            x[rng.integers(0, n)] = np.nan
        if trial % 17 == 0:
            x[rng.integers(0, n)] = np.inf
        a = int(rng.integers(0, n))
        m = int(rng.integers(1, n - a + 1))
        got = tracking._segment_sum(x, a, m)
        want = np.add.reduceat(x, [a])[0] if a + m == n else np.add.reduceat(x, [a, a + m])[0]
        _same(np.float64(got), want, (n, a, m))
        # a column of a 2-D C array summed along axis 0 is the same sum
        X = np.column_stack([x, -x, 2.0 * x])
        col = np.add.reduceat(X, [a] if a + m == n else [a, a + m], axis=0)[0, 1]
        _same(np.float64(tracking._segment_sum(np.ascontiguousarray(X[:, 1]), a, m)), col)


# ------------------------------------------------------------------ the orientation step
def _orient_inputs(rng, k, big=False, nan=False):
    cnt, starts, lab = _segments(rng, k, big)
    q = _points(rng, int(cnt.sum()), k, lab)
    proj = q @ _DIRS.T
    if nan:  # a NaN, or an inf (hi − inf is NaN where proj − lo is inf)
        proj[rng.integers(0, proj.shape[0]), rng.integers(0, 2 * _N_ORIENT)] = \
            rng.choice([np.nan, np.inf, -np.inf])
    hi = np.maximum.reduceat(proj, starts, axis=0)
    lo = np.minimum.reduceat(proj, starts, axis=0)
    return proj, hi, lo, lab, starts, cnt


@pytest.mark.parametrize("k", [1, 2, 5, 20])
def test_orientation_kernel_is_the_numpy_code(k) -> None:
    rng = np.random.default_rng(160 + k)
    n_best = set()
    for trial in range(150):
        args = _orient_inputs(rng, k, big=trial % 10 == 0, nan=trial % 15 == 0)
        with np.errstate(invalid="ignore"):
            got = tracking._orientation(*args)
            want = tracking._orientation_numpy(*args)
        for g, w, what in zip(got, want, ("ext", "best", "res_rect")):
            _same(g, w, what)
        n_best.update(got[1].tolist())
    assert len(n_best) > 5  # many orientations won


def test_orientation_ties_and_single_points() -> None:
    """All points of a cluster on one spot (every orientation ties at 0: the first wins),
    and a NaN sum in any orientation (the first NaN wins, as np.argmin does)."""
    cnt = np.array([1, 3, 4], dtype=np.int64)
    starts = np.array([0, 1, 4], dtype=np.int64)
    lab = np.repeat(np.arange(3), cnt).astype(np.int64)
    q = np.zeros((8, 2))
    q[4:] = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]
    proj = q @ _DIRS.T
    for col, v in ((None, 0.0), (0, np.nan), (7, np.nan), (17, np.nan), (30, np.nan),
                   (3, np.inf), (20, -np.inf)):
        p = proj.copy()
        if col is not None:
            p[5, col] = v
        hi = np.maximum.reduceat(p, starts, axis=0)
        lo = np.minimum.reduceat(p, starts, axis=0)
        with np.errstate(invalid="ignore"):
            got = tracking._orientation(p, hi, lo, lab, starts, cnt)
            want = tracking._orientation_numpy(p, hi, lo, lab, starts, cnt)
        for g, w in zip(got, want):
            _same(g, w, col)
    assert got[1][0] == 0 and got[1][1] == 0


def test_orientation_other_dtypes_take_numpy() -> None:
    rng = np.random.default_rng(7)
    proj, hi, lo, lab, starts, cnt = _orient_inputs(rng, 3)
    f = [a.astype(np.float32) for a in (proj, hi, lo)]
    want = tracking._orientation_numpy(*f, lab, starts, cnt)
    with mock.patch.object(tracking, "_orient_kernel", side_effect=AssertionError):
        got = tracking._orientation(*f, lab, starts, cnt)
    for g, w in zip(got, want):
        _same(g, w)


def test_positive_is_all_counts_above_zero() -> None:
    for c in ([1], [3, 1, 2], [0], [2, 0, 5], [4, -1], []):
        a = np.array(c, dtype=np.int64)
        assert tracking._positive(a) == bool((a > 0).all()), c


# ------------------------------------------------------------------ the round fit
def _kasa_numpy(q, starts, cnt):
    """A and b of _fit_circles before the solve (its numpy code)."""
    n = q.shape[0]
    cols = np.empty((n, 8))
    np.multiply(q[:, tracking._KASA_SQ[0]], q[:, tracking._KASA_SQ[1]], out=cols[:, :3])
    cols[:, 3:5] = q
    np.add(cols[:, 0], cols[:, 2], out=cols[:, 7])
    np.multiply(q, cols[:, 7:8], out=cols[:, 5:7])
    S = np.add.reduceat(cols, starts, axis=0)
    k = cnt.shape[0]
    A = np.empty((k, 9))
    A[:, :8] = S[:, _KASA_A]
    A[:, 8] = cnt
    A = A.reshape(k, 3, 3)
    A += _KASA_RIDGE
    return A, np.ascontiguousarray((-S[:, 5:8])[:, :, None])


def _arcs(rng, k, big=False):
    """Clusters on arcs of circles (round ones), on lines and at random, centred."""
    cnt, starts, lab = _segments(rng, k, big)
    n = int(cnt.sum())
    q = _points(rng, n, k, lab)
    for j in range(k):
        a, m = starts[j], cnt[j]
        kind = rng.integers(0, 3)
        if kind == 0:  # an arc
            r = rng.uniform(0.1, 3.0)
            ang = rng.uniform(0.0, rng.uniform(0.5, 6.0), m)
            q[a:a + m] = r * np.column_stack([np.cos(ang), np.sin(ang)])
            q[a:a + m] += rng.normal(0.0, 0.003, (m, 2))
        elif kind == 1:  # a line
            q[a:a + m, 1] = 0.5 * q[a:a + m, 0]
        q[a:a + m] -= q[a:a + m].mean(axis=0)
    return q, lab, starts, cnt


def test_kasa_kernel_is_the_numpy_sums() -> None:
    rng = np.random.default_rng(61)
    for trial in range(200):
        q, lab, starts, cnt = _arcs(rng, int(rng.integers(1, 21)), big=trial % 8 == 0)
        k = cnt.shape[0]
        if trial % 5 == 0:  # x·y all -0.0: the ridge's +0.0 makes the sum +0.0
            q[:, 0] = np.abs(q[:, 0]) + 0.1
            q[:, 1] = -0.0
        A, b = np.empty((k, 3, 3)), np.empty((k, 3, 1))
        tracking._kasa_kernel(np.ascontiguousarray(q), starts, cnt, _KASA_RIDGE, A, b)
        wa, wb = _kasa_numpy(q, starts, cnt)
        _same(A, wa, "A")
        _same(b, wb, "b")


def test_round_clusters_are_the_numpy_code() -> None:
    rng = np.random.default_rng(62)
    cfg = TrackingConfig()
    n_round = 0
    for trial in range(400):
        k = int(rng.choice([1, 2, 4, 20]))
        q, lab, starts, cnt = _arcs(rng, k, big=trial % 10 == 0)
        cen = rng.uniform(-5.0, 5.0, (k, 2))
        s = rng.uniform(-1.0, 1.0, 2)
        if trial % 11 == 0:
            s = cen[0].copy()  # a cluster on the sensor: not behind
        proj = q @ _DIRS.T
        hi = np.maximum.reduceat(proj, starts, axis=0)
        lo = np.minimum.reduceat(proj, starts, axis=0)
        ext, _best, res_rect = tracking._orientation_numpy(proj, hi, lo, lab, starts, cnt)
        if trial % 13 == 0:
            ext[0, 3] = np.nan
        if trial % 17 == 0:
            q[0, 0] = np.nan
        center = rng.normal(0.0, 1.0, (k, 2))
        rad = rng.uniform(0.05, 1.0, k)
        c1, r1, c2, r2 = center.copy(), rad.copy(), center.copy(), rad.copy()
        with np.errstate(invalid="ignore"):
            tracking._round_clusters(q, lab, starts, cnt, cen, s, ext, res_rect, cfg, c1, r1)
            tracking._round_clusters_numpy(q, lab, starts, cnt, cen, s, ext, res_rect, cfg, c2,
                                           r2)
        _same(c1, c2, "center")
        _same(r1, r2, "rad")
        n_round += int((r1 != rad).sum())
    assert n_round > 40  # the round branch was taken often


# ------------------------------------------------------------------ the Kalman update
def _tracker_state(rng, n):
    tr = ObstacleTracker()
    tr._x = rng.normal(0.0, 3.0, (n, 4))
    L = rng.normal(0.0, 1.0, (n, 4, 4)) * 10.0 ** rng.integers(-3, 1, (n, 1, 1))
    tr._P = L @ np.transpose(L, (0, 2, 1)) + 1e-6 * np.eye(4)
    return tr


@pytest.mark.parametrize("n", [1, 3, 20])
def test_correct_is_the_numpy_code(n) -> None:
    rng = np.random.default_rng(600 + n)
    for trial in range(100):
        a = _tracker_state(rng, n)
        if trial % 9 == 0:
            a._x[0, 2] = np.nan
            a._P[0, 1, 1] = np.nan
        b = _tracker_state(rng, 0)
        b._x, b._P = a._x.copy(), a._P.copy()
        k = int(rng.integers(1, n + 1))
        rows = rng.permutation(n)[:k].astype(np.int64)
        if trial % 7 == 0 and k > 1:
            rows[-1] = rows[0]  # a repeated row: the last write wins, as in numpy
        z = a._x[rows, :2] + rng.normal(0.0, 0.3, (k, 2))
        r2 = rng.choice([0.01, 0.09, 0.0], k)
        with np.errstate(invalid="ignore", divide="ignore"):
            a._correct(rows, z, r2)
            b._correct_numpy(rows, z, r2)
        _same(a._x, b._x, "x")
        _same(a._P, b._P, "P")


def test_correct_other_layouts_take_numpy() -> None:
    rng = np.random.default_rng(3)
    a = _tracker_state(rng, 4)
    b = _tracker_state(rng, 0)
    b._x, b._P = a._x.copy(), a._P.copy()
    a._x = np.asfortranarray(a._x)
    rows = np.array([2, 0], dtype=np.int64)
    z = rng.normal(0.0, 1.0, (2, 2))
    r2 = np.array([0.01, 0.04])
    with mock.patch.object(tracking, "_innovate", side_effect=AssertionError):
        a._correct(rows, z, r2)
    b._correct_numpy(rows, z, r2)
    _same(np.ascontiguousarray(a._x), b._x)
    _same(a._P, b._P)


# ------------------------------------------------------------------ the whole tracker
def _scene(rng, n_obst, steps, on_vessel=False):
    pos = rng.uniform(-5.0, 5.0, (n_obst, 2))
    vel = rng.uniform(-0.5, 0.5, (n_obst, 2))
    size = rng.uniform(0.1, 0.4, n_obst)
    life = np.sort(rng.integers(0, steps + 10, (n_obst, 2)), axis=1)
    sensor = rng.uniform(-1.0, 1.0, 2)
    t = 0.0
    for k in range(steps):
        t += 0.1
        parts = []
        for i in range(n_obst):
            if life[i, 0] <= k < life[i, 1] or n_obst <= 2:
                c = sensor if (on_vessel and i == 0) else pos[i] + vel[i] * 0.1 * k
                m = int(rng.integers(3, 30))
                ang = rng.uniform(-np.pi, np.pi, m)
                pts = c + size[i] * np.column_stack([np.cos(ang), np.sin(ang)])
                if i % 2:
                    pts = c + size[i] * np.clip(1.5 * np.column_stack([np.cos(ang),
                                                                        np.sin(ang)]), -1, 1)
                parts.append(pts + rng.normal(0.0, 0.01, pts.shape))
        if rng.random() < 0.3:
            parts.append(rng.uniform(-6.0, 6.0, (int(rng.integers(1, 4)), 2)))
        pts = np.concatenate(parts) if parts else np.zeros((0, 2))
        if pts.shape[0] and rng.random() < 0.2:
            pts[rng.integers(0, pts.shape[0])] = np.nan
        yield t, pts, sensor.copy()


def _numpy_paths():
    return (mock.patch.object(tracking, "_orientation", tracking._orientation_numpy),
            mock.patch.object(tracking, "_round_clusters", tracking._round_clusters_numpy),
            mock.patch.object(ObstacleTracker, "_correct", ObstacleTracker._correct_numpy))


@contextmanager
def _kernels_only():
    with mock.patch.object(tracking, "_orientation_numpy", side_effect=AssertionError("numpy")), \
            mock.patch.object(tracking, "_round_clusters_numpy",
                              side_effect=AssertionError("numpy")), \
            mock.patch.object(ObstacleTracker, "_correct_numpy",
                              side_effect=AssertionError("numpy")):
        yield


def _run_pair(rng, n_obst, steps, cfg=None, on_vessel=False):
    cfg = cfg if cfg is not None else TrackingConfig()
    new, ref = ObstacleTracker(cfg), ObstacleTracker(cfg)
    born = dropped = most = 0
    p1, p2, p3 = _numpy_paths()
    for t, pts, s in _scene(rng, n_obst, steps, on_vessel):
        before = set(new._id.tolist())
        with _kernels_only():  # the tracker's own arrays take the kernels, never numpy
            new.update(t, pts, s)
        with p1, p2, p3:
            ref.update(t, pts, s)
        after = set(new._id.tolist())
        born, dropped = born + len(after - before), dropped + len(before - after)
        most = max(most, len(new))
        for f in ("_x", "_P", "_id", "_hits", "_miss", "_score", "_hist", "_rad", "_conf"):
            _same(getattr(new, f), getattr(ref, f), f)
        _same(new.cut, ref.cut, "cut")
        assert len(new.clusters) == len(ref.clusters)
        for c, d in zip(new.clusters, ref.clusters):
            for f in ("center", "centroid", "indices", "direction", "extent"):
                _same(getattr(c, f), getattr(d, f), f)
            assert repr((c.radius, c.heading_rad, c.split)) == repr((d.radius, d.heading_rad,
                                                                     d.split))
    return born, dropped, most


def test_tracker_with_kernels_is_the_tracker_with_numpy() -> None:
    rng = np.random.default_rng(1616)
    born = dropped = 0
    for _ in range(8):
        b, d, _m = _run_pair(rng, int(rng.integers(1, 6)), 40)
        born, dropped = born + b, dropped + d
    assert born > 10 and dropped > 3
    assert _run_pair(rng, 0, 20)[2] == 0  # clutter only: no track
    assert _run_pair(rng, 20, 20, cfg=TrackingConfig(confirm_hits=1))[2] >= 15
    _run_pair(rng, 2, 30, cfg=TrackingConfig(min_range_m=0.2, confirm_hits=1), on_vessel=True)


_WARM_CHECK = """
import numpy as np
from console.gnc import tracking
from console.gnc.tracking import ObstacleTracker
names = ["_orient_kernel", "_kasa_kernel", "_round_kernel", "_positive", "_gain_prep",
         "_innovate", "_ikh_of", "_joseph_finish"]
tr = ObstacleTracker()  # warms the kernels
sig = {n: len(getattr(tracking, n).signatures) for n in names}
rng = np.random.default_rng(0)
for k in range(12):
    ang = rng.uniform(-3.1, 3.1, 20)
    pts = np.concatenate([np.array([3.0 + 0.05 * k, 1.0]) + 0.3 * np.column_stack(
        [np.cos(ang), np.sin(ang)]), np.array([[-2.0, -2.0 + 0.01 * k]]) + 0.2 * rng.random((8, 2))])
    tr.update(0.2 * k, pts, np.zeros(2))
assert len(tr) >= 1
after = {n: len(getattr(tracking, n).signatures) for n in names}
assert all(sig[n] == 1 for n in names), sig
assert after == sig, (sig, after)
print("ok")
"""


def test_warm_kernels_compile_every_new_kernel_once() -> None:
    """A fresh process: making the first tracker compiles (or loads) each new kernel with the
    types of the tracker's calls, so no update compiles one."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _WARM_CHECK], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
