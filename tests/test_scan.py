"""The scan type (console/gnc/types.py ``Scan``, architecture issue #16 item 3): a LIDAR
revolution that owns its beams' angles, used wherever a beam angle is needed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.config import Config, LidarConfig
from console.gnc.types import Scan, SensorFrame
from sim.lidar import Lidar

MOUNTS = (0.0, -0.0, math.pi / 2, -0.3, 1e-3, math.radians(-15.0), 1.9 * math.pi)
BEAMS = (1, 7, 90, 360, 720, 1000)


def old_world(psi: float, mount: float, n: int) -> np.ndarray:
    """The formula the consumers used before the type (mapping, stack, safety, runtime)."""
    return psi + mount + np.arange(n) * (2 * np.pi / n)


def old_body(mount: float, n: int) -> np.ndarray:
    """... and the in-loop SLAM's / the survey's sensor angles."""
    return mount + np.arange(n) * (2 * np.pi / n)


def ranges(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.05, 7.0, n)
    r[rng.random(n) < 0.3] = np.inf
    return r


# ------------------------------------------------------------------------------ angles
@pytest.mark.parametrize("n", BEAMS)
@pytest.mark.parametrize("mount", MOUNTS)
def test_angles_are_bit_identical_to_the_old_formula(n, mount):
    s = Scan.of(ranges(n), LidarConfig(mount_angle_rad=mount))
    assert s.n == n and s.start_rad == mount and s.increment_rad == 2 * np.pi / n
    for psi in (0.0, 1.234, -2.9, np.float64(0.7), 40.0):
        np.testing.assert_array_equal(s.angles(psi), old_world(psi, mount, n))
        assert s.angles(psi).tobytes() == old_world(psi, mount, n).tobytes()
    assert s.angles().tobytes() == old_body(mount, n).tobytes()
    assert s.angles(0.0).tobytes() == old_body(mount, n).tobytes()  # ψ = 0 adds nothing


def test_sim_lidar_angles_and_points_are_the_scans():
    cfg = LidarConfig(mount_angle_rad=0.4)
    lid = Lidar(cfg)
    pose = np.array([1.0, 2.0, -0.8])
    # the formula sim.lidar used before
    old = float(pose[2]) + cfg.mount_angle_rad + lid.beam_angles()
    assert lid.world_angles(pose).tobytes() == old.tobytes()
    r = ranges(cfg.beams, 3)
    ok = np.isfinite(r)
    want = np.column_stack([pose[0] + r[ok] * np.cos(old[ok]), pose[1] + r[ok] * np.sin(old[ok])])
    assert lid.points(pose, r).tobytes() == want.tobytes()
    s = lid.read(pose, 1.5)
    assert isinstance(s, Scan) and s.t == 1.5 and s.start_rad == 0.4 and s.n == cfg.beams
    np.testing.assert_array_equal(s.ranges, lid.scan(pose, 1.5))


def test_a_mounted_beam_points_where_the_mount_says():
    s = Scan.of(np.full(4, 1.0), LidarConfig(mount_angle_rad=math.pi / 2))
    # beam 0 along body y; at ψ = π/2 that is world −x
    np.testing.assert_allclose(s.points(np.array([5.0, 2.0, math.pi / 2]))[0], [4.0, 2.0],
                               atol=1e-12)


# ------------------------------------------------------------------------------ points
def test_points_are_the_finite_returns_only_in_beam_order():
    n, mount = 360, -0.3
    r = ranges(n, 1)
    r[5] = np.nan
    r[6] = -np.inf
    s = Scan(r, 2.0, mount)
    pose = np.array([3.0, -1.0, 0.9])
    ok = np.isfinite(r)
    assert s.valid.tolist() == ok.tolist() and s.valid.sum() < n
    a = old_world(pose[2], mount, n)
    want = np.stack([pose[0] + r[ok] * np.cos(a[ok]), pose[1] + r[ok] * np.sin(a[ok])], 1)
    got = s.points(pose)
    assert got.shape == (ok.sum(), 2) and got.tobytes() == want.tobytes()
    # a range window and an explicit mask (the tracker's / safety's / the map's filters)
    w = s.within(0.15, 6.0)
    assert w.tolist() == (ok & (r >= 0.15) & (r <= 6.0)).tolist()
    assert s.points(pose, w).tobytes() == want[(r[ok] >= 0.15) & (r[ok] <= 6.0)].tobytes()
    assert Scan(np.full(8, np.inf)).points(pose).shape == (0, 2)


def test_of_keeps_a_scan_and_wraps_an_array():
    s = Scan(np.ones(10), 1.0, 0.2)
    assert Scan.of(s, LidarConfig(mount_angle_rad=1.0)) is s
    b = Scan.of([1.0, np.inf, 2.0])
    assert b.start_rad == 0.0 and math.isnan(b.t) and b.ranges.dtype == float and b.n == 3
    assert b.increment_rad == 2 * np.pi / 3
    e = Scan.of(np.zeros(0))
    assert e.n == 0 and e.angles(1.0).shape == (0,) and e.points(np.zeros(3)).shape == (0, 2)
    assert Scan(np.ones((1, 5))).n == 5  # one row of ranges
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.t = 3.0  # type: ignore[misc]


def test_blind_sectors_mark_the_hidden_beams():
    s = Scan.of(ranges(360))
    assert s.blind == () and s.seen.shape == (360,) and s.seen.all()
    # body-frame sectors; beam i at mount + i degrees
    b = Scan(np.ones(360), start_rad=0.0, blind=((np.radians(175.0), np.radians(185.0)),))
    hidden = np.nonzero(~b.seen)[0]
    assert hidden.tolist() == list(range(175, 186))
    # a sector across 0 wraps; the mounting angle turns the beams, not the sectors
    w = Scan(np.ones(360), start_rad=np.radians(10.0),
             blind=((np.radians(355.0), np.radians(5.0)),))
    assert np.nonzero(~w.seen)[0].tolist() == list(range(345, 356))
    from console.config import LidarConfig

    c = Scan.of(np.ones(360), LidarConfig(blind_sectors_deg=((55.0, 65.0), (295.0, 305.0))))
    assert (~c.seen).sum() == 22 and not c.seen[60] and not c.seen[300] and c.seen[0]
    with pytest.raises(ValueError):
        c.seen[0] = False  # shared, read-only


# ------------------------------------------------------------------------------ consumers
def test_a_bare_array_and_a_scan_build_the_same_map():
    from console.gnc.mapping import WorldModel
    from console.missions.maps import builtin_map

    grid = builtin_map("mclab")
    cfg = Config().replace(lidar=LidarConfig(mount_angle_rad=0.7))
    pose = np.array([4.0, 3.0, 0.3])
    r = Lidar(cfg.lidar, grid).scan(pose, 0.0, np.random.default_rng(2))
    a, b = WorldModel(grid, cfg), WorldModel(grid, cfg)
    sa = a.insert_scan(pose, r, 0.0)
    sb = b.insert_scan(pose, Scan.of(r, cfg.lidar, 0.0), 0.0)
    assert sa == sb and sa.hits > 0
    np.testing.assert_array_equal(a.sensor, b.sensor)


def test_sensor_frames_carry_scans_from_the_simulator():
    from console.runtime.loop import SimClock
    from sim.backend import SimBackend
    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    cfg = sc.config.replace(lidar=dataclasses.replace(sc.config.lidar, mount_angle_rad=0.25))
    clock = SimClock()
    be = SimBackend(sc, cfg, clock, seed=1)
    f = be.read()
    assert f.scan_new and isinstance(f.scan, Scan)
    assert f.scan.start_rad == 0.25 and f.scan.t == f.scan_t and f.scan.n == cfg.lidar.beams
    assert isinstance(SensorFrame(t=0.0, scan=f.scan).scan, Scan)


# ------------------------------------------------------------------------------ recording
def _scan_messages(cfg: Config, frame: SensorFrame, tmp_path) -> list[dict]:
    from console.recording.writer import Recorder

    rec = Recorder(tmp_path / "unused.mcap", cfg)
    out: list[dict] = []
    rec._write = lambda topic, ns, msg: out.append({"topic": topic, "ns": ns, **msg})  # type: ignore[method-assign]
    rec._scan(frame)
    return out


def test_the_recorded_scan_format_is_unchanged(tmp_path):
    from console.recording.writer import yaw_quaternion

    mount = math.radians(30.0)
    cfg = Config().replace(lidar=LidarConfig(mount_angle_rad=mount))
    r = ranges(360, 4)
    bare = SensorFrame(t=1.0, scan=r, scan_t=1.0, scan_new=True)
    typed = SensorFrame(t=1.0, scan=Scan.of(r, cfg.lidar, 1.0), scan_t=1.0, scan_new=True)
    old = {  # what the recorder wrote before the type
        "topic": "/scan", "ns": 1_000_000_000,
        "timestamp": {"sec": 1, "nsec": 0}, "frame_id": "vessel",
        "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": yaw_quaternion(mount)},
        "start_angle": 0.0, "end_angle": 359 * 2.0 * math.pi / 360,
        "ranges": np.round(np.where(np.isfinite(r), r, 0.0), 4).tolist(), "intensities": []}
    assert _scan_messages(cfg, typed, tmp_path) == [old]
    assert _scan_messages(cfg, bare, tmp_path) == [old]


def test_scans_round_trip_through_a_recording(tmp_path):
    pytest.importorskip("mcap")
    from console.recording.reader import McapLog
    from console.runtime.loop import SimClock
    from console.recording.replay import LogBackend
    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    sc = load_scenario("thesis-7.3-static")
    cfg = sc.config.replace(lidar=dataclasses.replace(sc.config.lidar, mount_angle_rad=-0.6))
    sc = dataclasses.replace(sc, config=cfg, time_limit_s=2.0)
    path = tmp_path / "run.mcap"
    run_scenario(sc, seed=1, record=path)
    log = McapLog(path)
    st, rr = log.scans()
    assert len(st) >= 15 and np.isfinite(rr).any()
    clock = SimClock()
    be = LogBackend(log, clock)
    got = []
    k = 0
    while clock.now() <= be.t_end + 1e-9:
        f = be.read()
        if f.scan_new:
            assert isinstance(f.scan, Scan) and f.scan.t == f.scan_t
            got.append(f.scan)
        k += 1
        clock.sleep_until(k * 0.02)
    assert len(got) == len(st)
    for s, t, r in zip(got, st, rr):
        assert s.start_rad == -0.6 and s.t == t
        np.testing.assert_array_equal(s.ranges, r)
        assert s.angles(0.5).tobytes() == old_world(0.5, -0.6, 360).tobytes()
    # a re-simulation with another mounting angle sees the beams where that one says
    other = LogBackend(log, SimClock(), lidar=LidarConfig(mount_angle_rad=0.1))
    assert other.read().scan.start_rad == 0.1


def test_repr_is_short():
    s = Scan(np.array([1.0, np.inf, 2.0]), 0.5, 0.1)
    assert repr(s) == f"Scan(n=3, returns=2, t=0.5, start_rad=0.1, increment_rad={2 * np.pi / 3!r})"
