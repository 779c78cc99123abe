"""Hector-style SLAM (console.gnc.slam; thesis 3.3.1, 5.1.4, 6.6.2; DESIGN §4)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import ConfigError, LidarConfig, SlamConfig, config_from_dict
from console.gnc.angles import ssa
from console.gnc.grid import OccupancyGrid
from console.gnc.slam import HectorSLAM, _accumulate, scan_points, warmup
from sim.lidar import Lidar
from console.missions.maps import mclab

LIDAR = LidarConfig()  # RPLIDAR: 360 beams, 0.15-6 m, 5 mm noise
BAGS = [(4.0, 3.2), (8.0, 0.4), (12.0, 3.2), (16.0, 6.0), (20.0, 3.2)]
"""Static obstacles (0.3 m squares, like the bags of thesis 7.3) that the a-priori map does
not hold: without them the middle of the basin is a 6.45 m wide corridor whose end walls
are beyond the RPLIDAR's 6 m, and no scan matcher can tell where along it it is."""


def basin_with_bags() -> OccupancyGrid:
    g = mclab()
    d = g.data.copy()
    for x, y in BAGS:
        i, j = g.world_to_cell(np.array([x, y]))
        d[i:i + 3, j:j + 3] = 100
    return g.with_data(d)


def lidar(world: OccupancyGrid | None = None) -> Lidar:
    return Lidar(LIDAR, static=world if world is not None else basin_with_bags())


def angles_of(lid: Lidar) -> np.ndarray:
    return lid.beam_angles() + lid.cfg.mount_angle_rad


def path(waypoints, step=0.02, sway=0.25) -> np.ndarray:
    """Poses every ``step`` metres along the waypoints, heading swaying by ±sway rad."""
    wps = np.asarray(waypoints, dtype=float)
    pts = []
    for a, b in zip(wps[:-1], wps[1:]):
        n = int(np.linalg.norm(b - a) / step)
        pts += [a + (b - a) * k / n for k in range(n)]
    pts = np.array(pts)
    psi = sway * np.sin(0.01 * np.arange(len(pts)))
    return np.column_stack([pts, psi])


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warmup()


# ---------------------------------------------------------------------------- matching
def test_jacobian_matches_finite_differences_of_the_cost():
    """g = Σ Jᵀ(1 - M) is minus half the gradient of Σ(1 - M)² (eq. 3.13-3.18) with the
    2 × 3 ∂S/∂ξ of DESIGN §4."""
    lid = lidar()
    pose = np.array([3.0, 2.0, 0.4])
    r = lid.scan(pose, 0.0, None)
    slam = HectorSLAM(initial_pose=pose)
    slam.update(angles_of(lid), r)
    sx, sy, _ok = scan_points(angles_of(lid), r, 0.15, 30.0)
    lev = 1  # a smooth enough level for finite differences
    args = (slam._buf, int(slam._offs[lev]), int(slam._nxs[lev]), int(slam._nys[lev]),
            1.0 / float(slam._ress[lev]), slam.origin[0], slam.origin[1])
    at = pose + np.array([0.013, -0.021, 0.011])
    H = np.zeros((3, 3))
    g = np.zeros(3)
    _accumulate(at, sx, sy, *args, H, g)

    def cost(p):
        _n, sse, _m = _accumulate(p, sx, sy, *args, np.zeros((3, 3)), np.zeros(3))
        return sse

    num = np.zeros(3)
    for k, h in enumerate((1e-5, 1e-5, 1e-6)):
        e = np.zeros(3)
        e[k] = h
        num[k] = (cost(at + e) - cost(at - e)) / (2 * h)
    np.testing.assert_allclose(-0.5 * num, g, rtol=2e-3, atol=1e-6 * np.abs(g).max())
    assert np.all(np.linalg.eigvalsh(H) > 0)


@pytest.mark.parametrize("offset", [(0.04, -0.03, math.radians(3.0)),
                                    (-0.05, 0.02, math.radians(-2.0)),
                                    (0.0, 0.06, math.radians(4.0))])
def test_scan_against_its_own_map_recovers_a_known_offset(offset):
    lid = lidar()
    truth = np.array([3.0, 2.2, 0.3])
    rng = np.random.default_rng(3)
    cfg = SlamConfig(search_mode="never")
    slam = HectorSLAM(cfg, initial_pose=truth)
    slam.update(angles_of(lid), lid.scan(truth, 0.0, rng))  # the map: one scan
    slam.reset_pose(truth + np.array(offset))
    res = slam.update(angles_of(lid), lid.scan(truth, 0.1, rng))
    err = res.pose - truth
    assert res.matched and not res.searched
    assert math.hypot(err[0], err[1]) < 0.015
    assert abs(ssa(err[2])) < math.radians(0.5)
    assert res.iterations <= 2 * cfg.iterations_coarse + cfg.iterations_fine
    assert res.score > 0.6
    cov = res.covariance
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_simulated_mclab_run_stays_near_the_truth():
    """A 40 m lawn-mower pass through the basin on noisy simulated scans alone.

    Bound (docs/slam.md): position within 0.2 m and heading within 1.5° of the truth at
    every scan, 0.1 m rms.  (Measured: ≤ 0.1 m, ≤ 0.8° over four seeds.)"""
    lid = lidar()
    truth = path([(2.0, 1.5), (14.0, 1.5), (14.0, 5.0), (2.0, 5.0), (2.0, 3.0)])
    rng = np.random.default_rng(1)
    slam = HectorSLAM(initial_pose=truth[0])
    a = angles_of(lid)
    errs = []
    for k, p in enumerate(truth):
        res = slam.update(a, lid.scan(p, 0.1 * k, rng), 0.1 * k)
        assert res.matched, f"scan {k} rejected"
        errs.append((math.hypot(*(res.pose[:2] - p[:2])), abs(ssa(res.pose[2] - p[2]))))
    e = np.array(errs)
    assert e[:, 0].max() < 0.2
    assert math.degrees(e[:, 1].max()) < 1.5
    assert math.sqrt(np.mean(e[:, 0] ** 2)) < 0.1
    assert slam.map_updates > 100


def test_covariance_is_large_along_a_featureless_corridor():
    """Mid-basin without obstacles the end walls are out of the RPLIDAR's range: x is
    unobservable there, and the covariance says so; near the end wall it does not."""
    lid = lidar(mclab())
    sd = {}
    for name, pose in (("corridor", (12.0, 3.2, 0.0)), ("corner", (2.0, 2.0, 0.3))):
        pose = np.array(pose)
        slam = HectorSLAM(SlamConfig(search_mode="never"), initial_pose=pose)
        r = lid.scan(pose, 0.0, None)
        slam.update(angles_of(lid), r)
        res = slam.update(angles_of(lid), r)
        assert res.matched
        assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
        sd[name] = np.sqrt(np.diag(res.covariance))
    assert sd["corridor"][0] > 5 * sd["corridor"][1]
    assert sd["corridor"][0] > 5 * sd["corner"][0]
    assert sd["corner"][0] < 0.03 and sd["corner"][1] < 0.03


# ---------------------------------------------------------------------------- map
def test_map_grid_uses_ros_values_and_geometry():
    lid = lidar(mclab())
    pose = np.array([2.0, 3.2, 0.0])
    slam = HectorSLAM(initial_pose=pose)
    res = slam.update(angles_of(lid), lid.scan(pose, 0.0, None))
    assert res.map_updated
    for lev in range(slam.levels):
        g = slam.map_grid(lev)
        assert g.data.dtype == np.int8
        assert g.resolution == pytest.approx(0.05 * 2 ** lev)
        assert set(np.unique(g.data)) <= set(range(-1, 101))

        def val(x, y, g=g):
            i, j = g.world_to_cell(np.array([x, y]))
            return int(g.data[i, j])

        # the basin's end wall behind the vessel: the returns end on its face at x = 0
        assert max(val(-0.01, 3.2), val(0.01, 3.2)) > 50
        assert val(1.0, 3.2) < 50  # water the beams crossed
        assert val(-3.0, 3.2) == -1  # beyond the wall: never seen
    # the initial pose sits in the middle of the map (map_start 0.5, 0.5)
    g = slam.map_grid(0)
    x0, x1, y0, y1 = g.extent
    assert (x0 + x1) / 2 == pytest.approx(pose[0], abs=0.2)
    assert (y0 + y1) / 2 == pytest.approx(pose[1], abs=0.2)


def test_map_update_waits_for_the_distance_and_angle_thresholds():
    lid = lidar()
    cfg = SlamConfig(map_update_distance_m=0.2, map_update_angle_rad=0.1, search_mode="never")
    slam = HectorSLAM(cfg, initial_pose=(3.0, 2.0, 0.0))
    a = angles_of(lid)
    updated = []
    for k in range(16):  # 16 scans 2 cm apart
        p = np.array([3.0 + 0.02 * k, 2.0, 0.0])
        updated.append(slam.update(a, lid.scan(p, 0.1 * k, None), 0.1 * k).map_updated)
    assert updated[0]  # the first scan always
    assert sum(updated) == 2  # ... and once 0.2 m later
    assert updated.index(True, 1) in (9, 10, 11)  # 0.18-0.22 m: the estimate, not the truth
    slam2 = HectorSLAM(cfg, initial_pose=(3.0, 2.0, 0.0))
    slam2.update(a, lid.scan(np.array([3.0, 2.0, 0.0]), 0.0, None))
    turned = slam2.update(a, lid.scan(np.array([3.0, 2.0, 0.15]), 0.1, None))
    assert turned.map_updated  # 0.15 rad > 0.1 rad


# ---------------------------------------------------------------------------- guards
def test_too_few_points_and_huge_jumps_are_rejected():
    lid = lidar()
    p0 = np.array([3.0, 2.0, 0.0])
    a = angles_of(lid)
    slam = HectorSLAM(SlamConfig(search_mode="never"), initial_pose=p0)
    slam.update(a, lid.scan(p0, 0.0, None))
    empty = np.full(a.shape, np.inf)
    empty[:5] = 1.0
    res = slam.update(a, empty)
    assert not res.matched and not res.map_updated and res.n_points == 5
    np.testing.assert_array_equal(res.pose, p0)
    assert np.all(np.diag(res.covariance) >= 1e5)
    # NaN, inf, zero and negative ranges are no returns
    r = lid.scan(p0, 0.2, None)
    r[::4] = np.nan
    r[1::4] = -1.0
    r[2::4] = 0.0
    res = slam.update(a, r)
    assert res.matched and res.n_points == np.isfinite(lid.scan(p0, 0.2, None)[3::4]).sum()
    # a scan taken 2 m away and turned 90°: plain Gauss-Newton (no pre-search) lands
    # somewhere wrong; the guard (max_jump_m, min_score) rejects it and the pose stays
    slam = HectorSLAM(SlamConfig(search_mode="never"), initial_pose=p0)
    slam.update(a, lid.scan(p0, 0.0, None))
    res = slam.update(a, lid.scan(np.array([5.0, 4.5, 1.6]), 0.1, None))
    assert not res.matched and not res.map_updated
    np.testing.assert_array_equal(res.pose, p0)
    np.testing.assert_array_equal(slam.pose, p0)


# ---------------------------------------------------------------------------- redeployment
def test_redeployment_on_a_saved_map_localises_from_a_wrong_guess(tmp_path):
    """Thesis 5.1.4 / 6.6.2: map a stretch, save (ROS YAML+PGM), load as the prior of a new
    SLAM started from a wrong pose, re-localise, then keep tracking and extending the map.

    Stated radius: a guess up to 0.5 m and 15° off is recovered to within 5 cm and 1°."""
    lid = lidar()
    a = angles_of(lid)
    rng = np.random.default_rng(7)
    cfg = SlamConfig(size_m=40.0)
    truth = path([(2.0, 1.5), (9.0, 1.5), (9.0, 4.5), (3.0, 4.5)])
    slam = HectorSLAM(cfg, initial_pose=truth[0])
    for k, p in enumerate(truth):
        slam.update(a, lid.scan(p, 0.1 * k, rng), 0.1 * k)
    yml, pgm = slam.map_grid(0).save(tmp_path / "basin")
    assert yml.exists() and pgm.exists()
    prior = OccupancyGrid.load(yml)

    start = np.array([6.0, 3.0, 0.2])
    for wrong in [(0.4, -0.3, math.radians(12.0)), (-0.35, 0.35, math.radians(-15.0))]:
        guess = start + np.array(wrong)
        re = HectorSLAM(cfg, initial_pose=guess, prior=prior)
        res = re.localize(a, lid.scan(start, 0.0, rng), guess, 0.5, math.radians(15.0))
        assert res.matched and not res.map_updated
        assert math.hypot(*(res.pose[:2] - start[:2])) < 0.05
        assert abs(ssa(res.pose[2] - start[2])) < math.radians(1.0)
        np.testing.assert_allclose(re.pose, res.pose)

    # keep going on the prior: into the unmapped part of the basin (x > 9.5 m) and back
    drive = path([(6.0, 3.0), (13.0, 3.0), (13.0, 5.0), (8.0, 5.0)])
    drive[:, 2] += 0.2
    before = int((re.map_grid(0).data >= 0).sum())
    re.reset_pose(drive[0])
    errs = []
    for k, p in enumerate(drive):
        res = re.update(a, lid.scan(p, 0.1 * k, rng), 0.1 * k)
        errs.append(math.hypot(*(res.pose[:2] - p[:2])))
    assert max(errs) < 0.15
    assert int((re.map_grid(0).data >= 0).sum()) > before * 1.2  # the map was extended


def test_localize_on_the_builtin_basin_map_and_guard():
    """The a-priori mclab map as the prior (resampled to 0.05/0.1/0.2 m)."""
    lid = lidar(mclab())
    a = angles_of(lid)
    truth = np.array([3.0, 2.0, -0.4])
    prior = mclab()
    slam = HectorSLAM(initial_pose=(3.4, 2.3, -0.2), prior=prior)
    for lev in range(slam.levels):  # the one-cell walls survive on every level
        g = slam.map_grid(lev)
        i, j = g.world_to_cell(np.array([-0.05, 3.0]))
        assert g.data[i, j] > 50
    r = lid.scan(truth, 0.0, np.random.default_rng(0))
    res = slam.localize(a, r, (3.4, 2.3, -0.2), 0.6, 0.4)
    assert res.matched
    # within one cell of the 0.1 m prior: its walls are whole cells just outside the water,
    # so the returns (on their faces) sit on the edge of the occupied cells
    assert math.hypot(*(res.pose[:2] - truth[:2])) < 0.1
    assert abs(ssa(res.pose[2] - truth[2])) < math.radians(1.0)
    # too few returns: no localisation, the pose stays
    bad = np.full(a.shape, np.inf)
    res = slam.localize(a, bad, (1.0, 1.0, 0.0), 0.5, 0.3)
    assert not res.matched
    with pytest.raises(ValueError):
        slam.localize(a, r, (np.nan, 0.0, 0.0), 0.5, 0.3)


# ---------------------------------------------------------------------------- config
def test_slam_config_from_toml_tables_and_checks():
    cfg = config_from_dict({"slam": {"levels": 2, "resolution_m": 0.1, "search_mode": "always",
                                     "map_start": [0.2, 0.3]}})
    assert cfg.slam.levels == 2 and cfg.slam.map_start == (0.2, 0.3)
    assert dataclasses.replace(cfg.slam, levels=3).levels == 3
    for bad in ({"levels": 0}, {"search_mode": "sometimes"}, {"p_hit": 0.4},
                {"p_miss": 0.6}, {"range_min_m": 40.0}, {"resolution_m": 0.0}):
        with pytest.raises(ConfigError, match="slam"):
            config_from_dict({"slam": bad})
    with pytest.raises(ConfigError, match="slam.bogus"):
        config_from_dict({"slam": {"bogus": 1}})
    slam = HectorSLAM(SlamConfig(levels=2, resolution_m=0.1, size_m=10.0))
    assert slam.levels == 2 and slam.map_grid(1).shape == (50, 50)
    with pytest.raises(ValueError):
        slam.map_grid(2)


def test_match_points_and_insert_leave_the_tracking_state_alone():
    """The back end's helpers (slam_graph): ``insert`` writes a scan at a given pose,
    ``match_points`` verifies a scan against the map without moving the SLAM, and
    ``reset_pose(previous=...)`` keeps the constant-velocity prediction."""
    lid = lidar()
    truth = np.array([3.0, 2.2, 0.3])
    a = angles_of(lid)
    slam = HectorSLAM(initial_pose=(9.0, 4.0, 0.0))
    assert slam.insert(truth, a, lid.scan(truth, 0.0, None))
    assert slam.map_updates == 1 and np.allclose(slam.pose, (9.0, 4.0, 0.0))
    sx, sy, _ok = scan_points(a, lid.scan(truth, 0.1, None), 0.15, 30.0)
    pose, score, contra = slam.match_points(sx, sy, truth + (0.25, -0.2, 0.08), 0.5, 0.2)
    assert math.hypot(*(pose[:2] - truth[:2])) < 0.03 and abs(ssa(pose[2] - truth[2])) < 0.01
    assert score > 0.7 and contra < 0.02
    assert np.allclose(slam.pose, (9.0, 4.0, 0.0)) and slam.map_updates == 1
    # from far off with no search window it does not get there: the result can fail
    far, _s, _c = slam.match_points(sx, sy, truth + (1.5, 0.0, 0.0), 0.0, 0.0)
    assert math.hypot(*(far[:2] - truth[:2])) > 0.3
    slam.reset_pose(truth, t=1.0, previous=(truth - (0.1, 0.0, 0.0), 0.0))
    assert np.allclose(slam._predict(2.0), truth + (0.1, 0.0, 0.0), atol=1e-9)
    slam.reset_pose(truth)
    assert np.allclose(slam._predict(2.0), truth)
