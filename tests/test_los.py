"""LOS guidance (thesis ch. 6.1, 6.2, 6.2.1, 6.7) and the ssa helper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.config import LOSConfig
from console.gnc.angles import rot2, rot3, ssa
from console.gnc.los import LOSGuidance, LOSOutput

CFG = LOSConfig()


def densify(corners: list[tuple[float, float]], spacing: float) -> np.ndarray:
    """Polyline through ``corners`` sampled every ~``spacing`` m (like a dense A* path)."""
    pts = [np.asarray(corners[0], dtype=float)]
    for a, b in zip(corners[:-1], corners[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        m = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        for i in range(1, m + 1):
            pts.append(a + (b - a) * i / m)
    return np.array(pts)


def dist_to_polyline(p: np.ndarray, path: np.ndarray) -> float:
    a, b = path[:-1], path[1:]
    d = b - a
    L2 = np.maximum(np.sum(d * d, axis=1), 1e-12)
    t = np.clip(np.sum((p - a) * d, axis=1) / L2, 0.0, 1.0)
    q = a + t[:, None] * d
    return float(np.min(np.linalg.norm(q - p, axis=1)))


def simulate(path: np.ndarray, start, cfg: LOSConfig = CFG, t_end: float = 200.0,
             dt: float = 0.02, guidance_dt: float = 0.1, tau: float = 0.5, **kw):
    """Point mass: ẋ = v, v̇ = (V_cmd − v)/τ; LOS every ``guidance_dt``. Returns a trace."""
    los = LOSGuidance(cfg, **kw)
    los.set_path(path, 0.0)
    x = np.asarray(start, dtype=float).copy()
    v = np.zeros(2)
    cmd = np.zeros(2)
    trace: list[tuple[float, np.ndarray, LOSOutput]] = []
    t = 0.0
    next_g = 0.0
    out = None
    while t < t_end:
        if t >= next_g - 1e-12:
            out = los.update(x, t)
            cmd = out.velocity_xy
            trace.append((t, x.copy(), out))
            next_g += guidance_dt
            if out.reached:
                break
        a = 1.0 - math.exp(-dt / tau)
        v = v + a * (cmd - v)
        x = x + v * dt
        t += dt
    return trace, los


# ------------------------------------------------------------------------------ angles
def test_ssa_basic_values():
    assert ssa(0.0) == 0.0
    assert ssa(math.pi) == pytest.approx(-math.pi)
    assert ssa(-math.pi) == pytest.approx(-math.pi)
    assert ssa(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert -math.pi <= ssa(-1e-20) < math.pi and abs(ssa(-1e-20)) < 1e-15
    assert ssa(np.nextafter(math.pi, 0.0)) < math.pi
    a = ssa(np.array([0.0, 4.0, -4.0, 7.0]))
    assert isinstance(a, np.ndarray) and a.shape == (4,)
    np.testing.assert_allclose(a, [0.0, 4.0 - 2 * math.pi, -4.0 + 2 * math.pi, 7.0 - 2 * math.pi])
    assert isinstance(ssa(1.0), float)


@given(st.floats(-1e4, 1e4, allow_nan=False), st.integers(-50, 50))
def test_ssa_range_and_periodicity(a, k):
    w = ssa(a)
    assert -math.pi <= w < math.pi
    w2 = ssa(a + 2 * math.pi * k)
    assert -math.pi <= w2 < math.pi
    # equal up to the rounding of a + 2πk (compare on the circle, ±π are the same angle)
    assert abs(ssa(w2 - w)) < 1e-9
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_rotations_follow_eq_5_3():
    R = rot3(math.pi / 2)
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.3], [0.0, 1.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(rot2(0.4) @ rot2(-0.4), np.eye(2), atol=1e-12)
    np.testing.assert_allclose(rot3(0.7)[:2, :2], rot2(0.7))


# ------------------------------------------------------------------------------ LOS
def test_cross_track_sign_convention():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[0.0, 0.0], [10.0, 0.0]]))
    # y > 0 is to the right (starboard) of a path along +x in the NED-like frame: e > 0
    right = los.update(np.array([1.0, 0.8]), 0.0)
    assert right.cross_track_m == pytest.approx(0.8)
    assert right.chi_d == pytest.approx(math.atan(-0.8 / CFG.lookahead_m))
    assert right.velocity_xy[1] < 0  # steer back towards the path
    left = los.update(np.array([1.0, -0.8]), 0.1)
    assert left.cross_track_m == pytest.approx(-0.8)
    assert left.velocity_xy[1] > 0
    # DESIGN's formula for an oblique path
    los.set_path(np.array([[1.0, 2.0], [4.0, 6.0]]))
    p = np.array([2.0, 5.0])
    out = los.update(p, 0.0)
    al = math.atan2(4.0, 3.0)
    e = -(p[0] - 1.0) * math.sin(al) + (p[1] - 2.0) * math.cos(al)
    assert out.cross_track_m == pytest.approx(e)
    assert out.alpha_k == pytest.approx(al)
    assert np.linalg.norm(out.velocity_xy) == pytest.approx(CFG.speed_mps)


def test_along_track_is_vessel_to_lookahead():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]]))
    out = los.update(np.array([1.0, 0.4]), 0.0)
    assert out.index == 0
    np.testing.assert_allclose(out.lookahead, [3.0, 0.0])
    assert out.along_track_m == pytest.approx(2.0)


def test_straight_path_cross_track_converges():
    path = densify([(0.0, 0.0), (8.0, 0.0)], 0.2)
    trace, _ = simulate(path, (0.0, 1.5))
    assert trace[-1][2].reached
    e = np.array([o.cross_track_m for _, _, o in trace])
    t = np.array([tt for tt, _, _ in trace])
    assert e[0] == pytest.approx(1.5)
    assert np.max(np.abs(e[t > 20.0])) < 0.02
    # approach is monotone-ish and on one side: no overshoot beyond a few cm
    assert np.min(e) > -0.05


def test_thesis_switching_offset_start():
    path = densify([(0.0, 0.0), (8.0, 0.0)], 0.2)
    # within the circle radius of the path the thesis' circle-only switching works ...
    trace, _ = simulate(path, (0.0, 0.3), switch_on_pass=False)
    assert trace[-1][2].reached
    # ... further off, P_1 never enters the circle: the vessel follows the extension of the
    # first segment and s(t) grows negative (what ch. 6.7's along-track criterion detects)
    trace, los = simulate(path, (0.0, 1.5), t_end=40.0, switch_on_pass=False)
    assert not trace[-1][2].reached and los.index == 0
    assert trace[-1][2].along_track_m < -5.0 and abs(trace[-1][2].cross_track_m) < 0.02


@pytest.mark.parametrize(
    "corners,spacing",
    [
        ([(0.0, 0.0), (5.0, 0.0), (5.0, 5.0)], 0.1),  # L-shaped
        ([(0.0, 0.0), (2.0, 1.0), (4.0, -1.0), (6.0, 1.0), (8.0, 0.0)], 0.32),  # zig-zag
        ([(0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0)], 0.1414),  # U-turn
    ],
)
def test_bent_paths_reach_goal(corners, spacing):
    path = densify(corners, spacing)
    trace, los = simulate(path, (0.0, 0.3))
    final = trace[-1][2]
    assert final.reached
    assert np.linalg.norm(trace[-1][1] - path[-1]) <= CFG.goal_radius_m + 1e-9
    assert final.index == len(los.path) - 2
    # after settling (5 s) the vessel stays near the polyline; corners are cut a little
    dev = [dist_to_polyline(x, path) for t, x, _ in trace if t > 5.0]
    assert max(dev) < 0.3
    # the reported e (to the extended line of segment k) is bounded by about the circle
    # radius: right after a corner switch it is the distance to the new leg
    assert max(abs(o.cross_track_m) for t, _, o in trace if t > 5.0) < CFG.switch_radius_m + 0.05
    # on the straight middle of the first leg it has decayed (~exp(-s/Δ) from 0.3 m)
    first = np.asarray(corners[1]) - np.asarray(corners[0])
    frac = [(np.dot(x, first) / np.dot(first, first), o) for t, x, o in trace if t > 5.0]
    mid = [o for f, o in frac if 0.3 < f < 0.6]
    assert mid and max(abs(o.cross_track_m) for o in mid) < 0.06


def test_waypoint_switching_skips_several_nodes():
    los = LOSGuidance(CFG)
    path = np.column_stack([np.arange(0.0, 5.01, 0.1), np.zeros(51)])
    los.set_path(path, t=1.0)
    assert los.lookahead_since_s == 1.0
    out = los.update(np.array([0.05, 0.0]), 2.0)
    # nodes 1..5 lie within 0.5 m of x = 0.05; node 6 (0.55 m away) is the lookahead
    assert out.index == 5 and los.index == 5
    np.testing.assert_allclose(out.lookahead, path[6])
    assert los.lookahead_since_s == 2.0
    out = los.update(np.array([0.06, 0.0]), 3.0)  # no change -> timestamp kept
    assert out.index == 5 and los.lookahead_since_s == 2.0
    out = los.update(np.array([2.0, 0.1]), 4.0)
    assert out.index == 24 and los.lookahead_since_s == 4.0
    assert np.hypot(*(out.lookahead - [2.0, 0.1])) > CFG.switch_radius_m


def test_switching_never_passes_the_goal():
    los = LOSGuidance(CFG)
    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])
    los.set_path(path)
    out = los.update(np.array([0.0, 0.0]), 0.0)
    assert out.index == 1
    np.testing.assert_allclose(out.lookahead, path[-1])
    assert out.reached  # lookahead is the goal and it is within 0.3 m


def test_goal_reached_flag_and_hold():
    los = LOSGuidance(CFG)
    path = densify([(0.0, 0.0), (2.0, 0.0)], 0.2)
    los.set_path(path)
    far = los.update(np.array([0.0, 0.0]), 0.0)
    assert not far.reached and np.linalg.norm(far.velocity_xy) > 0
    near = los.update(np.array([1.8, 0.1]), 1.0)
    assert near.reached
    np.testing.assert_array_equal(near.velocity_xy, [0.0, 0.0])
    assert near.heading_d == CFG.heading_rad
    # latched until a new path is set
    assert los.update(np.array([1.0, 0.0]), 2.0).reached
    los.set_path(path)
    assert not los.update(np.array([1.0, 0.0]), 3.0).reached


def test_lookahead_goal_but_outside_radius_is_not_reached():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[0.0, 0.0], [2.0, 0.0]]))
    out = los.update(np.array([1.0, 0.0]), 0.0)
    assert not out.reached and out.index == 0


def test_single_point_path():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[1.0, 1.0]]))
    assert los.update(np.array([1.1, 0.9]), 0.0).reached
    los.set_path(np.array([[3.0, 4.0]]))
    out = los.update(np.array([0.0, 0.0]), 0.0)
    assert not out.reached
    np.testing.assert_allclose(out.velocity_xy, CFG.speed_mps * np.array([0.6, 0.8]))
    assert out.along_track_m == pytest.approx(5.0) and out.cross_track_m == 0.0
    trace, _ = simulate(np.array([[3.0, 4.0]]), (0.0, 0.0))
    assert trace[-1][2].reached


def test_goal_slowdown():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[0.0, 0.0], [1.0, 0.0]]))
    out = los.update(np.array([0.55, 0.0]), 0.0)  # 0.45 m from goal, Δ = 0.6
    assert np.linalg.norm(out.velocity_xy) == pytest.approx(CFG.speed_mps * 0.45 / 0.6)
    los2 = LOSGuidance(LOSConfig(goal_radius_m=0.05))
    los2.set_path(np.array([[0.0, 0.0], [1.0, 0.0]]))
    out = los2.update(np.array([0.9, 0.0]), 0.0)  # 0.1/0.6 < 25 % -> floor
    assert np.linalg.norm(out.velocity_xy) == pytest.approx(0.25 * CFG.speed_mps)
    out = los2.update(np.array([0.0, 0.0]), 0.0, speed_mps=0.1)  # override, no slow-down
    assert np.linalg.norm(out.velocity_xy) == pytest.approx(0.1)


def test_passed_goal_turns_back():
    los = LOSGuidance(CFG)
    los.set_path(np.array([[0.0, 0.0], [2.0, 0.0]]))
    out = los.update(np.array([2.5, 0.5]), 0.0)
    assert not out.reached and out.along_track_m < 0
    assert out.chi_d == pytest.approx(-3 * math.pi / 4)


def test_duplicates_dropped_and_errors():
    los = LOSGuidance(CFG)
    with pytest.raises(RuntimeError):
        los.update(np.zeros(2), 0.0)
    los.set_path(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    assert len(los.path) == 2
    with pytest.raises(ValueError):
        los.set_path(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        los.set_path(np.array([[0.0, np.nan]]))
    los.reset()
    assert los.path is None


paths = st.lists(
    st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=2, max_size=8
).map(np.array)
points = st.tuples(st.floats(-15, 15), st.floats(-15, 15)).map(np.array)


@settings(max_examples=200, deadline=None)
@given(paths, st.lists(points, min_size=1, max_size=5), st.floats(0.0, 1.0))
def test_los_properties(path, positions, v_d):
    los = LOSGuidance(LOSConfig(speed_mps=v_d))
    los.set_path(path)
    n = len(los.path)
    t = 0.0
    for p in positions:
        out = los.update(p, t)
        t += 0.2
        assert np.linalg.norm(out.velocity_xy) <= v_d + 1e-12
        assert -math.pi <= out.chi_d < math.pi
        assert 0 <= out.index < max(n - 1, 1)
        if n == 1:
            continue
        passed_goal = out.index + 1 == n - 1 and out.along_track_m <= 0.0
        if not passed_goal:
            assert abs(ssa(out.chi_d - out.alpha_k)) < math.pi / 2
