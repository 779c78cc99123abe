"""sim.lidar: exact ray casting against the static grid and the scenario obstacles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import LidarConfig
from console.gnc.grid import OccupancyGrid
from sim.lidar import Lidar, warmup
from console.missions.obstacles import Obstacle, ObstacleWorld

CFG = LidarConfig()


@pytest.fixture(scope="module", autouse=True)
def _compile() -> None:
    warmup()


def walled_grid(
    n: int = 40, res: float = 0.1, origin: tuple[float, float] = (0.0, 0.0)
) -> OccupancyGrid:
    """n × n cells, the border ring solid: free interior = [ox + res, ox + (n-1) res]²."""
    d = np.zeros((n, n), dtype=np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[5, 5] = 50  # not > 50: free
    return OccupancyGrid(d, res, origin)


def box_exit(p: np.ndarray, ang: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along each ray from p (inside the box [lo, hi]) to the box boundary."""
    dx, dy = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (hi[0] - p[0]) / dx, np.where(dx < 0, (lo[0] - p[0]) / dx, np.inf))
        ty = np.where(dy > 0, (hi[1] - p[1]) / dy, np.where(dy < 0, (lo[1] - p[1]) / dy, np.inf))
    return np.minimum(tx, ty)


def test_beam_angles() -> None:
    a = Lidar(CFG).beam_angles()
    assert a.shape == (360,)
    assert a[0] == 0.0 and a[90] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("psi", [0.0, 0.3, -2.0])
@pytest.mark.parametrize("origin", [(0.0, 0.0), (-2.03, 1.1)])
def test_walls_at_exact_cell_boundaries(psi: float, origin: tuple[float, float]) -> None:
    g = walled_grid(origin=origin)
    lidar = Lidar(CFG, g, None)
    o = np.asarray(origin)
    pose = np.array([o[0] + 1.234, o[1] + 2.071, psi])
    r = lidar.scan(pose, 0.0)
    want = box_exit(pose[:2], lidar.world_angles(pose), o + 0.1, o + 3.9)
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r, want, atol=1e-9)
    # the four principal beams for ψ = 0
    if psi == 0.0:
        np.testing.assert_allclose(r[[0, 90, 180, 270]], [2.666, 1.829, 1.134, 1.971], atol=1e-9)
    # the hit points lie on the walls' inner faces
    pts = lidar.points(pose, r) - o
    on_face = np.minimum.reduce([np.abs(pts[:, 0] - 0.1), np.abs(pts[:, 0] - 3.9),
                                 np.abs(pts[:, 1] - 0.1), np.abs(pts[:, 1] - 3.9)])
    assert np.all(on_face < 1e-9)


def test_circle_obstacle_at_known_distance() -> None:
    world = ObstacleWorld([Obstacle.circle((3.0, 0.0), 0.5)])
    lidar = Lidar(CFG, None, world)
    r = lidar.scan(np.array([0.0, 0.0, 0.0]), 0.0)
    assert r[0] == pytest.approx(2.5, abs=1e-12)
    th = lidar.beam_angles()
    d, rad = 3.0, 0.5
    disc = rad**2 - (d * np.sin(th)) ** 2
    hit = (disc >= 0) & (np.cos(th) > 0)
    want = np.where(hit, d * np.cos(th) - np.sqrt(np.where(hit, disc, 0.0)), np.inf)
    np.testing.assert_allclose(r, want, atol=1e-9)
    assert np.isfinite(r).sum() == hit.sum() > 10


def test_obstacle_in_front_of_wall_and_virtual_invisible() -> None:
    g = walled_grid()
    pose = np.array([1.0, 2.0, 0.0])
    box = Obstacle.box((2.0, 2.0), (0.2, 0.6))
    ghost = Obstacle.box((1.0, 3.0), (0.4, 0.4), virtual=True)
    r = Lidar(CFG, g, ObstacleWorld([box, ghost])).scan(pose, 0.0)
    assert r[0] == pytest.approx(0.9, abs=1e-12)  # box face at x = 1.9
    assert r[90] == pytest.approx(1.9, abs=1e-12)  # the virtual box is not seen: the wall is
    r_none = Lidar(CFG, g, ObstacleWorld([ghost])).scan(pose, 0.0)
    np.testing.assert_array_equal(r_none, Lidar(CFG, g, None).scan(pose, 0.0))


def test_range_limits() -> None:
    far = ObstacleWorld([Obstacle.circle((7.0, 0.0), 0.5)])  # 6.5 m > 6 m
    assert np.all(np.isinf(Lidar(CFG, None, far).scan(np.zeros(3), 0.0)))
    edge = ObstacleWorld([Obstacle.circle((6.4, 0.0), 0.5)])  # 5.9 m: seen
    assert Lidar(CFG, None, edge).scan(np.zeros(3), 0.0)[0] == pytest.approx(5.9)
    near = ObstacleWorld([Obstacle.circle((0.3, 0.0), 0.2)])  # 0.1 m < 0.15 m
    r = Lidar(CFG, None, near).scan(np.zeros(3), 0.0)
    assert np.isinf(r[0])
    assert np.all(np.isinf(Lidar(CFG, None, None).scan(np.zeros(3), 0.0)))
    assert Lidar(CFG, None, None).points(np.zeros(3), np.full(360, np.inf)).shape == (0, 2)


def test_mount_angle_rotates_scan() -> None:
    g = walled_grid()
    world = ObstacleWorld([Obstacle.circle((2.5, 3.0), 0.3)])
    pose = np.array([1.3, 1.7, 0.2])
    r0 = Lidar(CFG, g, world).scan(pose, 0.0)
    mounted = Lidar(dataclasses.replace(CFG, mount_angle_rad=math.pi / 2), g, world)
    r90 = mounted.scan(pose, 0.0)
    np.testing.assert_allclose(r90, np.roll(r0, -90), atol=1e-9)
    # same world points either way
    np.testing.assert_allclose(mounted.points(pose, r90), np.roll(
        Lidar(CFG, g, world).points(pose, r0), -90, axis=0), atol=1e-9)


def test_heading_rotates_scan() -> None:
    world = ObstacleWorld([Obstacle.circle((2.0, 0.0), 0.3)])
    r0 = Lidar(CFG, None, world).scan(np.array([0.0, 0.0, 0.0]), 0.0)
    r = Lidar(CFG, None, world).scan(np.array([0.0, 0.0, math.radians(30)]), 0.0)
    np.testing.assert_allclose(r, np.roll(r0, -30), atol=1e-9)  # beam i now looks where i+30 did
    assert np.isfinite(r[330])


def test_noise_and_dropout_statistics() -> None:
    cfg = dataclasses.replace(CFG, noise_std_m=0.01, dropout_prob=0.2)
    lidar = Lidar(cfg, walled_grid(), None)
    pose = np.array([2.0, 2.0, 0.0])
    truth = lidar.scan(pose, 0.0)
    rng = np.random.default_rng(42)
    scans = np.array([lidar.scan(pose, 0.0, rng) for _ in range(100)])
    ok = np.isfinite(scans)
    assert abs(1.0 - ok.mean() - 0.2) < 0.01
    err = (scans - truth)[ok]
    assert abs(err.mean()) < 1e-3
    assert err.std() == pytest.approx(0.01, rel=0.03)
    again = np.array([lidar.scan(pose, 0.0, np.random.default_rng(42)) for _ in range(1)])
    np.testing.assert_array_equal(again[0], scans[0])


def test_moving_obstacle_where_position_says() -> None:
    moving = Obstacle.box((4.0, -3.0), (0.4, 0.4), velocity=(0.0, 0.1))
    world = ObstacleWorld([moving])
    lidar = Lidar(CFG, None, world)
    r = lidar.scan(np.zeros(3), 30.0)  # box now centred at (4, 0)
    np.testing.assert_allclose(moving.position(30.0), [4.0, 0.0], atol=1e-12)
    assert r[0] == pytest.approx(3.8, abs=1e-9)
    pts = lidar.points(np.zeros(3), r)
    np.testing.assert_allclose(world.signed_distance(pts, 30.0), 0.0, atol=1e-9)
    assert np.all(np.isinf(lidar.scan(np.zeros(3), 0.0)[:20]))  # not there at t = 0


def test_vessel_outside_grid_and_inside_wall() -> None:
    g = walled_grid()
    lidar = Lidar(CFG, g, None)
    r = lidar.scan(np.array([-1.0, 2.0, 0.0]), 0.0)  # west of the map, looking east
    assert r[0] == pytest.approx(1.0, abs=1e-9)
    assert np.isinf(r[180])
    r = lidar.scan(np.array([0.05, 2.0, 0.0]), 0.0)  # inside a wall cell: range 0 -> no return
    assert np.all(np.isinf(r))
