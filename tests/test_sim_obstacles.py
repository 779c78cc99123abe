"""console.missions.obstacles: motion, signed distance and rasterisation of scenario obstacles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.gnc.grid import OccupancyGrid
from console.missions.obstacles import Obstacle, ObstacleWorld, VelocityChange


def grid(n: int = 100, res: float = 0.1, origin: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    return OccupancyGrid(np.zeros((n, n), dtype=np.int8), res, origin)


def test_position_with_velocity_changes() -> None:
    o = Obstacle.box((1.0, 2.0), (0.7, 0.4), velocity=(-0.1, 0.1),
                     changes=(VelocityChange(20.0, (0.0, 0.5)), VelocityChange(10.0, (0.2, 0.0))))
    assert [c.at_s for c in o.changes] == [10.0, 20.0]  # sorted
    np.testing.assert_allclose(o.position(0.0), [1.0, 2.0])
    np.testing.assert_allclose(o.position(5.0), [0.5, 2.5])
    np.testing.assert_allclose(o.position(10.0), [0.0, 3.0])
    np.testing.assert_allclose(o.position(15.0), [1.0, 3.0])
    np.testing.assert_allclose(o.position(30.0), [2.0, 8.0])
    np.testing.assert_allclose(o.velocity_at(9.99), [-0.1, 0.1])
    np.testing.assert_allclose(o.velocity_at(10.0), [0.2, 0.0])
    np.testing.assert_allclose(o.velocity_at(25.0), [0.0, 0.5])
    assert o.moving
    assert not Obstacle.circle((0, 0), 1.0).moving
    assert Obstacle.circle((0, 0), 1.0, changes=(VelocityChange(3.0, (0.1, 0.0)),)).moving
    # polygon translates with the obstacle
    np.testing.assert_allclose(o.polygon(30.0).mean(axis=0), [2.0, 8.0])


@pytest.mark.parametrize("dt", [0.0, 4.0, 10.0, 12.5, 25.0])
def test_shifted_is_the_same_motion_on_a_later_clock(dt: float) -> None:
    o = Obstacle.box((1.0, 2.0), (0.7, 0.4), velocity=(-0.1, 0.1),
                     changes=(VelocityChange(20.0, (0.0, 0.5)), VelocityChange(10.0, (0.2, 0.0))))
    s = o.shifted(dt)
    for t in (0.0, 1.0, 7.5, 9.99, 10.0, 14.0, 30.0):
        np.testing.assert_allclose(s.position(t), o.position(t + dt), atol=1e-12)
        np.testing.assert_allclose(s.velocity_at(t + 1e-9), o.velocity_at(t + dt + 1e-9))
    assert all(c.at_s > 0 for c in s.changes)
    still = Obstacle.circle((3.0, 3.0), 0.5)
    assert still.shifted(dt) is still


def test_box_polygon_heading() -> None:
    o = Obstacle.box((0.0, 0.0), (2.0, 1.0), heading_rad=math.pi / 2)
    v = o.polygon(0.0)
    np.testing.assert_allclose(np.sort(np.abs(v[:, 0])), [0.5] * 4, atol=1e-12)
    np.testing.assert_allclose(np.sort(np.abs(v[:, 1])), [1.0] * 4, atol=1e-12)


def test_from_points_centroid() -> None:
    o = Obstacle.from_points([(1.0, 1.0), (3.0, 1.0), (3.0, 2.0), (1.0, 2.0)], name="r")
    assert o.kind == "polygon" and o.name == "r"
    assert o.center == pytest.approx((2.0, 1.5))
    np.testing.assert_allclose(o.polygon(0.0), [(1, 1), (3, 1), (3, 2), (1, 2)])
    with pytest.raises(ValueError):
        Obstacle.from_points([(0, 0), (1, 1)])
    with pytest.raises(ValueError):
        Obstacle(kind="blob", center=(0, 0))


def test_signed_distance_box() -> None:
    w = ObstacleWorld([Obstacle.box((0.0, 0.0), (2.0, 1.0))])
    pts = np.array([[3.0, 0.0], [0.0, 2.0], [2.0, 1.5], [0.0, 0.0], [0.9, 0.0], [1.0, 0.2]])
    want = [2.0, 1.5, math.hypot(1.0, 1.0), -0.5, -0.1, 0.0]
    np.testing.assert_allclose(w.signed_distance(pts, 0.0), want, atol=1e-12)


def test_signed_distance_rotated_box() -> None:
    w = ObstacleWorld([Obstacle.box((1.0, 1.0), (2.0, 1.0), heading_rad=math.pi / 4)])
    # along the box's own y-axis (world direction 135°) the face is 0.5 from the centre
    d = np.array([-math.sqrt(0.5), math.sqrt(0.5)])
    pts = np.array([1.0, 1.0]) + np.outer([1.5, 0.25], d)
    np.testing.assert_allclose(w.signed_distance(pts, 0.0), [1.0, -0.25], atol=1e-12)


def test_signed_distance_circle_and_moving() -> None:
    w = ObstacleWorld([Obstacle.circle((1.0, 1.0), 0.5, velocity=(1.0, 0.0))])
    pts = np.array([[1.0, 3.0], [1.0, 1.0], [4.0, 1.0]])
    np.testing.assert_allclose(w.signed_distance(pts, 0.0), [1.5, -0.5, 2.5])
    np.testing.assert_allclose(w.signed_distance(pts, 3.0), [math.hypot(3, 2) - 0.5, 2.5, -0.5])


def test_signed_distance_concave_polygon() -> None:
    # An L shape: the notch [1,2]x[1,2] is outside.
    L = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]
    w = ObstacleWorld([Obstacle.from_points(L)])
    pts = np.array([[0.5, 0.5], [1.5, 1.5], [1.5, 0.5], [0.5, 1.5], [3.0, 0.5], [-1, -1]])
    want = [-0.5, 0.5, -0.5, -0.5, 1.0, math.sqrt(2)]
    np.testing.assert_allclose(w.signed_distance(pts, 0.0), want, atol=1e-12)


def test_signed_distance_many_obstacles_and_filters() -> None:
    obs = [
        Obstacle.box((0.0, 0.0), (1.0, 1.0), name="a"),
        Obstacle.circle((5.0, 0.0), 1.0, virtual=True, name="v"),
        Obstacle.from_points([(10, -1), (12, -1), (11, 1)], name="tri"),
    ]
    w = ObstacleWorld(obs)
    p = np.array([[4.5, 0.0], [2.0, 0.0], [11.0, 0.0]])
    np.testing.assert_allclose(w.signed_distance(p, 0.0)[:2], [-0.5, 1.5])
    assert w.signed_distance(p, 0.0)[2] < 0
    np.testing.assert_allclose(w.signed_distance(p, 0.0, include_virtual=False)[:2], [4.0, 1.5])
    np.testing.assert_allclose(w.signed_distance(p, 0.0, only="v"), [-0.5, 2.0, 5.0])
    np.testing.assert_allclose(w.signed_distance(p, 0.0, only="virtual"), [-0.5, 2.0, 5.0])
    assert np.all(np.isinf(ObstacleWorld([]).signed_distance(p, 0.0)))
    with pytest.raises(ValueError):
        w.signed_distance(p, 0.0, only="nope")


def test_rasterize_thesis_7x4_box() -> None:
    g = grid()
    # aligned with the grid lines: exactly 7 × 4 cells
    w = ObstacleWorld([Obstacle.box((2.35, 3.2), (0.7, 0.4))])
    m = w.rasterize(g, 0.0)
    assert m.sum() == 28
    ix, iy = np.nonzero(m)
    assert (ix.min(), ix.max(), iy.min(), iy.max()) == (20, 26, 30, 33)
    # arbitrary placement: 7-8 × 4-5 cells, always covering the centre-inside cells
    w2 = ObstacleWorld([Obstacle.box((2.333, 3.217), (0.7, 0.4))])
    m2 = w2.rasterize(g, 0.0)
    ix, iy = np.nonzero(m2)
    assert 7 <= ix.max() - ix.min() + 1 <= 8 and 4 <= iy.max() - iy.min() + 1 <= 5
    centres = g.cell_to_world(np.argwhere(np.ones(g.shape, bool)))
    inside = (w2.signed_distance(centres, 0.0) < 0).reshape(g.shape)
    assert np.all(m2[inside])


def test_rasterize_thin_and_moving() -> None:
    g = grid()
    thin = Obstacle.box((5.02, 5.0), (0.01, 1.0), velocity=(0.0, 1.0))  # 1 cm wide
    w = ObstacleWorld([thin])
    m = w.rasterize(g, 0.0)
    assert m.sum() == 10 and np.all(np.nonzero(m)[0] == 50)
    m = w.rasterize(g, 2.0)
    assert set(np.nonzero(m)[1]) == set(range(65, 75))


def test_rasterize_circle_and_categories() -> None:
    g = grid(origin=(-5.0, -5.0))
    w = ObstacleWorld([
        Obstacle.circle((0.0, 0.0), 0.3),
        Obstacle.box((2.0, 2.0), (0.4, 0.4), virtual=True),
        Obstacle.box((-2.0, -2.0), (0.4, 0.4), in_map=True),
    ])
    phys = w.rasterize(g, 0.0)
    virt = w.rasterize(g, 0.0, which="virtual")
    in_map = w.rasterize(g, 0.0, which="in_map")
    allm = w.rasterize(g, 0.0, which="all")
    # radius 0.3 centred on a grid node: the 6×6 block (far corners at 0.283 m < 0.3 m)
    circ = phys[40:60, 40:60]
    assert circ.sum() == 36 and np.all(phys[47:53, 47:53])
    assert not phys[70, 70] and virt[70, 70] and in_map[70, 70] and allm[70, 70]
    assert phys[30, 30] and in_map[30, 30] and not virt[30, 30]
    assert allm.sum() == phys.sum() + virt.sum()
    with pytest.raises(ValueError):
        w.rasterize(g, 0.0, which="bogus")


def test_rasterize_polygon_inside_outside_and_clipping() -> None:
    g = grid()
    L = [(1, 1), (3, 1), (3, 2), (2, 2), (2, 3), (1, 3)]
    m = ObstacleWorld([Obstacle.from_points(L)]).rasterize(g, 0.0)
    assert m[15, 15] and m[25, 15] and m[15, 25]
    assert not m[25, 25]  # the notch
    assert m.sum() == 300
    # obstacle partly outside the grid is clipped, not an error
    m = ObstacleWorld([Obstacle.box((0.0, 0.0), (1.0, 1.0))]).rasterize(g, 0.0)
    assert m.sum() == 25
    m = ObstacleWorld([Obstacle.box((-5.0, 0.0), (1.0, 1.0))]).rasterize(g, 0.0)
    assert m.sum() == 0
