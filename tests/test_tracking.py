"""Obstacle tracking from the laser scan (console.gnc.tracking; issue 8, docs/tracking.md).

Every scenario test drives the real simulated LIDAR (sim.lidar, ray casting against the
mclab basin and the moving obstacles) with range noise and beam dropouts, at 10 Hz.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from _helpers import data_file

from console.config import ConfigError, LidarConfig, TrackingConfig, config_from_dict
from console.gnc.grid import OccupancyGrid
from console.gnc.tracking import (
    ObstacleTracker,
    Track,
    chi2_gate,
    cluster_points,
    predict_positions,
    tracks_from_ais,
)
from sim.lidar import Lidar
from console.missions.maps import mclab
from console.missions.obstacles import Obstacle, ObstacleWorld

RATE_HZ = 10.0
NOISY = LidarConfig(noise_std_m=0.01, dropout_prob=0.02)  # harsher than the defaults


def _run(obstacles, poses, seed=0, cfg=None, lidar_cfg=NOISY, grid=None, extra=None):
    """Scan at 10 Hz from ``poses`` (K, 3); yields (k, t, confirmed tracks, tracker)."""
    grid = mclab() if grid is None else grid
    lidar = Lidar(lidar_cfg, static=grid, world=ObstacleWorld(obstacles))
    rng = np.random.default_rng(seed)
    tr = ObstacleTracker(cfg)
    for k, pose in enumerate(np.asarray(poses, dtype=float)):
        t = k / RATE_HZ
        pts = lidar.points(pose, lidar.scan(pose, t, rng))
        if extra is not None:
            pts = np.vstack([pts, extra(k, rng)])
        yield k, t, tr.update(t, pts, pose[:2], grid), tr


def _last(gen):
    item = None
    for item in gen:  # noqa: B007 - the last one is the result
        pass
    return item


def _fixed(pose, n):
    return np.tile(np.asarray(pose, dtype=float), (n, 1))


# ------------------------------------------------------------------------------ one box
SETTLE_SCANS = 30  # 3 s at 10 Hz
V_TOL = 0.05  # m/s, per scan after SETTLE_SCANS
P_TOL = 0.08  # m, centre of a 0.5 m box


def _check_single_box(box, poses, seed):
    worst_v = worst_p = 0.0
    ids = set()
    for k, t, conf, tr in _run([box], poses, seed):
        # nothing but the box: no track anywhere else, the walls included
        for x in tr.tracks(include_tentative=True):
            assert np.linalg.norm(x.position - box.position(t)) < 0.5, (k, x)
        if k >= 3:
            assert len(conf) == 1, (k, conf)
        ids.update(x.id for x in conf)
        if k >= SETTLE_SCANS:
            x = conf[0]
            worst_v = max(worst_v, float(np.linalg.norm(x.velocity - box.velocity_at(t))))
            worst_p = max(worst_p, float(np.linalg.norm(x.position - box.position(t))))
            assert 0.25 <= x.radius <= 0.5, x.radius  # 0.5 x 0.5 box: half side .. half diag
    assert len(ids) == 1  # one id for the whole run
    assert worst_v <= V_TOL, worst_v
    assert worst_p <= P_TOL, worst_p
    return worst_v, worst_p


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constant_velocity_box_fixed_sensor(seed):
    """0.5 x 0.5 m box at 0.3 m/s passing 2 m from a fixed sensor: after 30 scans (3 s)
    the velocity is within 0.05 m/s and the centre within 0.08 m at every scan (60 more)."""
    box = Obstacle.box((5.5, 4.5), (0.5, 0.5), velocity=(0.3, 0.0))
    _check_single_box(box, _fixed((8.0, 2.5, 0.0), 90), seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_constant_velocity_box_moving_sensor(seed):
    """Same from a vessel moving at 0.25 m/s and turning: the caller's world points carry
    the vessel's motion, the tracker must not see it as the obstacle's."""
    n = 90
    t = np.arange(n) / RATE_HZ
    poses = np.column_stack([3.0 + 0.2 * t, 3.0 + 0.15 * t, 0.3 * np.sin(0.5 * t)])
    box = Obstacle.box((8.0, 1.2), (0.5, 0.5), velocity=(0.1, 0.28))
    _check_single_box(box, poses, seed)


def test_circle_and_turning_obstacle():
    """A 0.3 m circle that turns from (0.3, 0) to (0, -0.3) m/s at t = 5 s: after 3 s the
    velocity is again within 0.05 m/s, the radius within 0.05 m."""
    c = Obstacle.circle((6.0, 4.0), 0.3, velocity=(0.3, 0.0), changes=((5.0, (0.0, -0.3)),))
    for k, t, conf, _ in _run([c], _fixed((9.0, 2.0, 0.0), 100), seed=3):
        if k in range(30, 50) or k >= 80:
            assert len(conf) == 1
            x = conf[0]
            assert np.linalg.norm(x.velocity - c.velocity_at(t)) <= 0.05, (k, x.velocity)
            assert np.linalg.norm(x.position - c.position(t)) <= 0.05, k
            assert abs(x.radius - 0.3) <= 0.05


def test_no_tracks_on_the_walls():
    """An empty basin seen from a vessel crossing it (near walls and corners): no cluster,
    no track, not even a tentative one."""
    n = 150
    t = np.arange(n) / RATE_HZ
    poses = np.column_stack([0.6 + 0.15 * t, 0.6 + 0.035 * t, 0.2 * t])
    for _, _, conf, tr in _run([], poses, seed=4):
        assert conf == []
        assert tr.tracks(include_tentative=True) == []
        assert tr.clusters == []


def test_mapped_obstacle_is_static_not_tracked():
    """A box that is part of the a-priori map is filtered with the walls; the same box
    not in the map is tracked, with zero velocity."""
    box = Obstacle.box((10.0, 3.0), (0.6, 0.4), in_map=True)
    grid = mclab()
    mapped = grid.with_data(np.where(ObstacleWorld([box]).rasterize(grid, 0.0), 100, grid.data))
    poses = _fixed((8.0, 2.0, 0.0), 20)
    for _, _, _, tr in _run([box], poses, seed=5, grid=mapped):
        assert tr.tracks(include_tentative=True) == []
    last = None
    for _, _, conf, _ in _run([box], poses, seed=5, grid=grid):
        last = conf
    assert len(last) == 1
    assert np.linalg.norm(last[0].velocity) < 0.05
    assert np.linalg.norm(last[0].position - (10.0, 3.0)) < 0.12  # 0.6 x 0.4 box


# ------------------------------------------------------------------------------ crossing
@pytest.mark.parametrize("sensor,offset_s,seed", [
    ((10.0, 1.0), 2.5, 1), ((10.0, 1.0), 2.0, 2), ((12.0, 5.0), 2.5, 3), ((7.0, 3.2), 2.0, 4),
])
def test_crossing_boxes_keep_their_ids(sensor, offset_s, seed):
    """Two 0.4 m boxes on crossing paths (0.3 m/s, 90° apart), through the same point 2-2.5 s
    apart, so that at the closest they are 0.45-0.56 m apart centre to centre, merge into
    one cluster and hide one another: each keeps its id, never strays over 0.3 m from its box
    and no third track is confirmed."""
    cross = np.array([10.0, 3.2])
    va, vb = np.array([0.3, 0.1]), np.array([0.1, -0.3])
    a = Obstacle.box(cross - 6.0 * va, (0.4, 0.4), velocity=tuple(va))
    b = Obstacle.box(cross - (6.0 + offset_s) * vb, (0.4, 0.4), velocity=tuple(vb))
    ts = np.arange(130) / RATE_HZ
    gap = min(np.linalg.norm(a.position(t) - b.position(t)) for t in ts)
    assert 0.44 <= gap <= 0.6  # the set-up really is a close crossing
    ids = None
    for k, t, conf, _ in _run([a, b], _fixed((*sensor, 0.0), ts.size), seed=seed):
        if k == 10:
            ids = {}
            for name, o in (("a", a), ("b", b)):
                near = [x.id for x in conf if np.linalg.norm(x.position - o.position(t)) < 0.15]
                assert len(near) == 1, (name, conf)
                ids[name] = near[0]
            assert ids["a"] != ids["b"]
        if ids is None:
            continue
        byid = {x.id: x for x in conf}
        assert set(byid) == set(ids.values()), (k, sorted(byid))
        for name, o in (("a", a), ("b", b)):
            err = np.linalg.norm(byid[ids[name]].position - o.position(t))
            assert err <= 0.3, (k, name, err)
            if k == 110:  # 2-3 s after the crossing, each velocity is its own box's again
                dv = np.linalg.norm(byid[ids[name]].velocity - o.velocity_at(t))
                assert dv <= 0.05, (name, dv)


# ------------------------------------------------------------------------------ lifecycle
def test_track_dies_after_max_misses_out_of_range():
    """A box driving out of the LIDAR's 6 m: the track coasts with misses = 1 .. M-1 and is
    gone at the M-th consecutive miss."""
    cfg = TrackingConfig(max_misses=6)
    box = Obstacle.box((3.5, 3.2), (0.5, 0.5), velocity=(0.5, 0.0))
    tid = None
    misses_seen = []
    gone_at = None
    last_hit = None
    for k, _, _, tr in _run([box], _fixed((2.0, 3.2, 0.0), 150), seed=6, cfg=cfg):
        alive = {x.id: x for x in tr.tracks(include_tentative=True)}
        if tid is None and alive:
            tid = next(iter(alive))
        if tid is None:
            continue
        if tid in alive:
            m = alive[tid].misses
            if m == 0:
                last_hit = k
                misses_seen.clear()
            else:
                misses_seen.append(m)
        elif gone_at is None:
            gone_at = k
    assert gone_at is not None, "the track never died"
    assert misses_seen == [1, 2, 3, 4, 5]
    assert gone_at == last_hit + cfg.max_misses


def test_spurious_cluster_is_never_confirmed():
    """A 3-point cluster in one scan only becomes a tentative track, is never confirmed
    and is gone after tentative_max_misses scans."""
    cfg = TrackingConfig()
    blob = np.array([[12.0, 2.0], [12.03, 2.02], [12.06, 2.01]])
    seen_tentative = False
    gone_at = None
    for k, _, conf, tr in _run([], _fixed((10.0, 3.0, 0.0), 30), seed=7, cfg=cfg,
                               extra=lambda k, rng: blob if k == 5 else np.zeros((0, 2))):
        assert conf == []
        tent = tr.tracks(include_tentative=True)
        if k == 5:
            assert len(tent) == 1 and not tent[0].confirmed
            seen_tentative = True
        if seen_tentative and gone_at is None and not tent:
            gone_at = k
    assert gone_at == 5 + cfg.tentative_max_misses


def test_random_clutter_confirms_nothing():
    """Each scan adds two close clutter points (a 2-point cluster) at a random place in the
    basin: in 200 scans not one confirmed track."""
    def clutter(k, rng):
        p = rng.uniform((1.0, 1.0), (23.0, 5.5))
        return np.vstack([p, p + rng.normal(0.0, 0.03, 2)])

    n_tentative = 0
    for _, _, conf, tr in _run([], _fixed((12.0, 3.2, 0.0), 200), seed=8, extra=clutter):
        assert conf == []
        n_tentative += len(tr.tracks(include_tentative=True))
    assert n_tentative > 0  # the clutter did reach the tracker


def test_reset_forgets_tracks_ids_keep_counting():
    box = Obstacle.box((6.0, 3.0), (0.5, 0.5))
    *_, tr = _last(_run([box], _fixed((8.0, 2.0, 0.0), 5), seed=9))
    first = tr.tracks()[0].id
    tr.reset()
    assert tr.tracks(include_tentative=True) == []
    pts = np.array([[6.0, 2.75], [6.1, 2.75], [5.9, 2.75]])
    tr.update(10.0, pts, np.array([8.0, 2.0]))
    assert tr.tracks(include_tentative=True)[0].id > first


# ------------------------------------------------------------------------------ prediction
def test_predict_positions_is_constant_velocity():
    a = Track(id=1, t=2.0, position=np.array([1.0, 2.0]), velocity=np.array([0.3, -0.1]),
              covariance=np.eye(4), radius=0.3, hits=5, misses=0, age_s=1.0, confirmed=True)
    b = Track(id=2, t=2.5, position=np.array([-1.0, 0.0]), velocity=np.array([0.0, 0.2]),
              covariance=np.eye(4), radius=0.3, hits=5, misses=0, age_s=1.0, confirmed=True)
    times = np.array([2.0, 3.0, 4.5])
    out = predict_positions([a, b], times)
    assert out.shape == (2, 3, 2)
    for i, tr in enumerate((a, b)):
        for j, tt in enumerate(times):
            np.testing.assert_allclose(out[i, j], tr.position + tr.velocity * (tt - tr.t))
            np.testing.assert_allclose(out[i, j], tr.predict(tt - tr.t))
    rel = predict_positions([a, b], np.array([0.0, 1.0]), relative=True)
    np.testing.assert_allclose(rel[1, 1], b.position + b.velocity)
    assert predict_positions([], times).shape == (0, 3, 2)


def test_predicted_track_matches_the_obstacle_ahead():
    """The tracker's prediction 3 s ahead lands where the box will be (within 0.15 m)."""
    box = Obstacle.box((5.5, 4.5), (0.5, 0.5), velocity=(0.3, 0.0))
    _, t, conf, _ = _last(_run([box], _fixed((8.0, 2.5, 0.0), 40), seed=10))
    fut = predict_positions(conf, t + np.array([1.0, 2.0, 3.0]))
    for j, dt in enumerate((1.0, 2.0, 3.0)):
        assert np.linalg.norm(fut[0, j] - box.position(t + dt)) <= 0.15


# ------------------------------------------------------------------------------ clustering
def test_cluster_points_separates_and_sizes():
    """Noise-free scans: a 0.5 m square, a 0.3 m circle and a 0.6 x 0.4 box 1 m apart give
    three clusters whatever the point order; square and circle centres within 3 cm, the
    rectangle (taken as a square, docs/tracking.md) within 12 cm."""
    obs = [Obstacle.box((3.0, 1.0), (0.5, 0.5), heading_rad=0.4),
           Obstacle.circle((3.0, 2.3), 0.3),
           Obstacle.box((3.2, -0.6), (0.6, 0.4), heading_rad=-0.2)]
    lidar = Lidar(LidarConfig(), world=ObstacleWorld(obs))
    pose = np.zeros(3)
    pts = lidar.points(pose, lidar.true_ranges(pose, 0.0))
    rng = np.random.default_rng(0)
    for perm in (np.arange(len(pts)), rng.permutation(len(pts))):
        cl = cluster_points(pts[perm], pose[:2])
        assert len(cl) == 3
        assert sum(c.n_points for c in cl) >= len(pts) - 2  # a grazing lone return may go
        for o, tol in zip(obs, (0.03, 0.03, 0.12)):
            d = [np.linalg.norm(c.center - o.position(0.0)) for c in cl]
            assert min(d) <= tol, (o.kind, min(d))
        circ = min(cl, key=lambda c: np.linalg.norm(c.center - (3.0, 2.3)))
        assert abs(circ.radius - 0.3) < 0.03


def test_cluster_linking_distance_adapts_to_range():
    """Returns 0.2 m apart (one dropped beam at 5.7 m) stay one cluster far away, while the
    same spacing near the sensor splits."""
    far = np.array([[5.7, 0.0], [5.7, 0.2], [5.7, 0.4]])
    assert len(cluster_points(far, np.zeros(2), TrackingConfig(min_points=1))) == 1
    near = far - (4.7, 0.0)
    assert len(cluster_points(near, np.zeros(2), TrackingConfig(min_points=1))) == 3
    assert cluster_points(np.zeros((0, 2))) == []
    assert cluster_points(np.array([[1.0, 1.0]])) == []  # min_points = 2


def test_static_filter_and_outside_map():
    """Points on a mapped wall, within the tolerance of it, or outside the grid are not
    obstacles; a bool mask passed as an OccupancyGrid works the same."""
    grid = mclab()
    sensor = np.array([3.0, 3.0])
    wall = np.column_stack([np.linspace(2.0, 4.0, 30), np.full(30, 6.44)])  # y = 6.45 wall
    inside_tol = wall - (0.0, 0.1)
    outside_map = np.column_stack([np.linspace(40.0, 41.0, 10), np.full(10, 3.0)])
    obstacle = np.column_stack([np.linspace(2.8, 3.2, 10), np.full(10, 5.0)])
    pts = np.vstack([wall, inside_tol, outside_map, obstacle])
    tr = ObstacleTracker()
    tr.update(0.0, pts, sensor, grid)
    assert len(tr.clusters) == 1
    assert abs(tr.clusters[0].centroid[1] - 5.0) < 1e-9
    mask = OccupancyGrid((grid.data > 50).astype(np.int8) * 100, grid.resolution, grid.origin)
    tr2 = ObstacleTracker()
    tr2.update(0.0, pts, sensor, mask)
    assert len(tr2.clusters) == 1
    # without a map the wall and the far points are clusters too
    tr3 = ObstacleTracker()
    tr3.update(0.0, pts, sensor)
    assert len(tr3.clusters) >= 3


def test_gate_and_config():
    assert chi2_gate(0.99) == pytest.approx(9.2103, abs=1e-3)
    cfg = config_from_dict({"tracking": {"max_misses": 7, "gate_probability": 0.95}})
    assert cfg.tracking.max_misses == 7
    assert ObstacleTracker(cfg.tracking).gate == pytest.approx(5.9915, abs=1e-3)
    with pytest.raises(ConfigError, match="tracking.nope"):
        config_from_dict({"tracking": {"nope": 1}})
    with pytest.raises(ConfigError, match="confirm_hits"):
        TrackingConfig(confirm_hits=6, confirm_window=5)
    with pytest.raises(ConfigError, match="gate_probability"):
        TrackingConfig(gate_probability=1.0)


def test_empty_scans_and_time_steps():
    tr = ObstacleTracker()
    assert tr.update(0.0, np.zeros((0, 2)), np.zeros(2)) == []
    pts = np.array([[2.0, 0.0], [2.0, 0.05], [2.0, 0.1]])
    for k in range(4):
        tr.update(0.1 * (k + 1), pts, np.zeros(2))
    (x,) = tr.tracks()
    assert x.confirmed and x.hits == 4 and x.misses == 0
    assert x.age_s == pytest.approx(0.3)
    assert np.all(np.linalg.eigvalsh(x.covariance) > 0)
    tr.update(0.5, np.zeros((0, 2)), np.zeros(2))
    (x,) = tr.tracks()
    assert x.misses == 1 and x.last_update_t == pytest.approx(0.4) and x.t == pytest.approx(0.5)


# ------------------------------------------------------------------------------ AIS
def _need_ais_data() -> Path:
    return data_file("ais", "libais_typeexamples.nmea").parent


def test_ais_matches_libais_decoding():
    """libais' own decoding of its type examples: every valid position report becomes a
    track at the right place (origin = the report itself → (0, 0)), with SOG/COG as
    velocity (x north, y east)."""
    pytest.importorskip("pyais")
    AIS_DIR = _need_ais_data()
    lines = (AIS_DIR / "libais_typeexamples.nmea").read_text().splitlines()
    ref = [json.loads(x) for x in (AIS_DIR / "libais_typeexamples.json").read_text().splitlines()]
    checked = 0
    for line, r in zip(lines, ref):
        if r["type"] not in (1, 2, 3, 18, 19, 27) or abs(r.get("lat", 91)) > 90 \
                or abs(r.get("lon", 181)) > 180:
            continue
        (tr,) = tracks_from_ais([(5.0, line)], (r["lat"], r["lon"]))
        assert tr.id == r["mmsi"] and tr.t == 5.0 and tr.confirmed
        assert np.linalg.norm(tr.position) < 1.0
        v = r["speed"] * 1852.0 / 3600.0
        cog = math.radians(r["course"])
        np.testing.assert_allclose(tr.velocity, [v * math.cos(cog), v * math.sin(cog)],
                                   atol=0.01)
        checked += 1
    assert checked >= 3


def test_ais_real_sample_file():
    pytest.importorskip("pyais")
    AIS_DIR = _need_ais_data()
    lines = (AIS_DIR / "pyais_nmea_data_sample.txt").read_text().splitlines()
    tracks = tracks_from_ais(lines, (50.0, 0.0), t=1.0)
    assert len(tracks) > 100
    assert len({x.id for x in tracks}) == len(tracks)
    for x in tracks:
        assert np.all(np.isfinite(x.position)) and np.all(np.isfinite(x.velocity))
        assert x.speed < 60.0  # m/s; "not available" SOG is not taken as a speed
    near = tracks_from_ais(lines, (tracks[0].position[0] / 111_000 + 50.0, 0.0), t=1.0,
                           max_range_m=1.0)
    assert len(near) <= len(tracks)


def test_ais_projection_and_static_report():
    """One nautical mile north is 1852 m of x; a static report (type 5, two sentences)
    gives the ship's size."""
    pyais = pytest.importorskip("pyais")
    pos = pyais.encode_dict({"type": 1, "mmsi": 257000001, "lat": 63.4 + 1 / 60, "lon": 10.4,
                             "speed": 10.0, "course": 90.0, "accuracy": 1}, radio_channel="A")
    stat = pyais.encode_dict({"type": 5, "mmsi": 257000001, "to_bow": 30, "to_stern": 10,
                              "to_port": 4, "to_starboard": 5, "shipname": "TEST"},
                             radio_channel="A")
    assert len(stat) == 2
    (x,) = tracks_from_ais(list(stat) + list(pos), (63.4, 10.4))
    assert x.position[0] == pytest.approx(1852.0, rel=0.01)  # 1' of latitude ≈ 1 nmi
    assert abs(x.position[1]) < 1e-6
    np.testing.assert_allclose(x.velocity, [0.0, 10.0 * 1852 / 3600], atol=1e-6)
    assert x.radius == pytest.approx(0.5 * math.hypot(40, 9))
    assert x.covariance[0, 0] == pytest.approx(25.0)  # accuracy flag: σ = 5 m


def _regroup_reference(pts, lab, c, rad, margin, min_points):
    """``ObstacleTracker._regroup`` as numpy expressions (before its numba kernel)."""
    L = int(lab.max()) + 1
    flags = np.zeros(L, dtype=bool)
    d = np.hypot(pts[:, None, 0] - c[None, :, 0], pts[:, None, 1] - c[None, :, 1])
    d -= rad[None, :]
    claim = d <= margin
    counts = np.stack([np.bincount(lab[claim[:, i]], minlength=L) for i in range(c.shape[0])],
                      axis=1)
    size = np.bincount(lab, minlength=L)
    lab = lab.copy()
    owner = np.argmax(counts, axis=1)
    frag = (((counts > 0).sum(axis=1) == 1) & (2 * counts[np.arange(L), owner] > size)
            & (size >= min_points))
    if frag.sum() >= 2:
        relabel = np.arange(L)
        for w in np.unique(owner[frag]):
            group = np.nonzero(frag & (owner == w))[0]
            relabel[group] = group[0]
        lab = relabel[lab]
    claimants = counts >= min_points
    nxt = L
    for lj in np.nonzero(claimants.sum(axis=1) >= 2)[0]:
        sel = np.nonzero(lab == lj)[0]
        who = np.nonzero(claimants[lj])[0]
        nearest = who[np.argmin(d[np.ix_(sel, who)], axis=1)]
        for q, w in enumerate(who):
            part = sel[nearest == w]
            if q == 0:
                lab[part] = lj
            else:
                lab[part] = nxt
                nxt += 1
        flags[lj] = True
    return lab, np.concatenate([flags, np.ones(nxt - L, dtype=bool)])


def test_regroup_kernel_matches_the_numpy_expressions():
    """The numba regroup gives the labels and flags of the numpy version, splits and joins
    included (random clusters around 1-4 tracks)."""
    from console.gnc.tracking import _regroup_kernel

    rng = np.random.default_rng(0)
    kinds = set()
    for k in range(400):
        R = int(rng.integers(1, 5))
        c = rng.uniform(0, 3, (R, 2))
        rad = rng.uniform(0.1, 0.6, R)
        n = int(rng.integers(1, 60))
        pts = c[rng.integers(0, R, n)] + rng.normal(0, 0.4, (n, 2))
        lab = rng.integers(0, int(rng.integers(1, 8)), n).astype(np.int64)
        want = _regroup_reference(pts, lab, c, rad, 0.1, 3)
        got = _regroup_kernel(pts[:, 0].copy(), pts[:, 1].copy(), lab, c[:, 0].copy(),
                              c[:, 1].copy(), rad, 0.1, 3)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        kinds.add("split" if want[1].any() else "join" if not np.array_equal(want[0], lab) else "-")
    assert kinds == {"split", "join", "-"}
