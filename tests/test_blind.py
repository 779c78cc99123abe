"""The LIDAR's blind sectors (thesis 6.6.3, issue 19 item 2): the simulated LIDAR sees the
mount's pillars, the map neither clears nor marks behind them, the tracker does not lose a
track hidden there, and the default profile slows down towards them (the thesis does not)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from console.config import BLIND_SECTORS_SAUCER, Config, LidarConfig, TrackingConfig
from console.gnc.mapping import WorldModel
from console.gnc.tracking import ObstacleTracker
from console.gnc.types import Scan
from console.missions.maps import mclab
from console.missions.obstacles import Obstacle, ObstacleWorld
from sim.lidar import PILLAR_RANGE_M, Lidar

BLIND = LidarConfig(blind_sectors_deg=((55.0, 65.0), (175.0, 185.0), (295.0, 305.0)))


def _cell(wm, xy):
    c = wm.grid.world_to_cell(np.asarray(xy, float))
    return int(c[0]), int(c[1])


def test_simulated_lidar_sees_the_pillars_and_nothing_behind_them():
    box = Obstacle(kind="box", center=(5.0, 3.2 + 1.0 * np.tan(np.radians(60.0))), size=(0.3, 0.3))
    pose = np.array([4.0, 3.2, 0.0])
    clear = Lidar(LidarConfig(), mclab(), ObstacleWorld([box])).scan(pose, 0.0)
    hidden = Lidar(BLIND, mclab(), ObstacleWorld([box])).scan(pose, 0.0)
    assert np.isfinite(clear[60]) and clear[60] < 2.5  # the box at 60°
    assert hidden[60] == PILLAR_RANGE_M < BLIND.range_min_m  # the pillar instead
    blind = ~Scan.of(hidden, BLIND).seen
    assert blind.sum() == 33 and np.all(hidden[blind] == PILLAR_RANGE_M)
    assert np.array_equal(hidden[~blind], clear[~blind])  # the rest is the same scan


def test_map_neither_clears_nor_marks_inside_a_blind_sector():
    cfg = Config().replace(lidar=BLIND)
    wm = WorldModel(mclab(), cfg)
    pose = np.array([4.0, 3.2, 0.0])
    ahead, beside = (6.0, 3.2), (5.0, 3.2 + np.tan(np.radians(60.0)))  # 0° and 60°
    for xy in (ahead, beside):
        wm.sensor[_cell(wm, xy)] = 100  # an earlier hit
    empty = np.full(360, np.inf)  # nothing seen anywhere
    wm.insert_scan(pose, Scan.of(empty, BLIND, 1.0), 1.0)
    assert wm.sensor[_cell(wm, ahead)] == 0  # LidarUpdate cleared the visible one
    assert wm.sensor[_cell(wm, beside)] == 100  # the hidden one is still unknown, not free
    # without the sectors the same scan clears both (the test can fail)
    wm2 = WorldModel(mclab(), Config())
    wm2.sensor[_cell(wm2, beside)] = 100
    wm2.insert_scan(pose, Scan.of(empty, LidarConfig(), 1.0), 1.0)
    assert wm2.sensor[_cell(wm2, beside)] == 0
    # a return inside a blind sector (a pillar seen too far) is not drawn either
    r = np.full(360, np.inf)
    r[60] = 1.5
    wm.insert_scan(pose, Scan.of(r, BLIND, 2.0), 2.0)
    hit = pose[:2] + 1.501 * np.array([np.cos(np.radians(60)), np.sin(np.radians(60))])
    assert wm.sensor[_cell(wm, hit)] != 100  # still unknown (-1), not a hit


def test_virtual_obstacle_behind_a_pillar_is_not_drawn():
    cfg = Config().replace(lidar=BLIND)
    wm = WorldModel(mclab(), cfg)
    pose = np.array([4.0, 3.2, 0.0])
    v = np.zeros(wm.grid.shape, dtype=bool)
    for xy in ((5.0, 3.2 + np.tan(np.radians(60.0))), (6.0, 3.2)):
        v[_cell(wm, xy)] = True
    scan = Scan.of(np.full(360, np.inf), BLIND, 0.0)
    wm.insert_scan(pose, scan, 0.0, virtual_mask=v)
    assert wm.virtual[_cell(wm, (6.0, 3.2))]
    assert not wm.virtual[_cell(wm, (5.0, 3.2 + np.tan(np.radians(60.0))))]
    r = wm.virtual_returns(pose, scan, v)
    assert np.isfinite(r[0]) and not np.isfinite(r[60])


@pytest.mark.parametrize("seed", [0, 1])
def test_a_track_hidden_by_a_pillar_is_kept(seed):
    """A box crossing the 175-185° sector astern of a fixed sensor: with the sectors passed to
    the tracker its track survives the passage; without them it is deleted and re-born."""
    box = Obstacle(kind="box", center=(2.0, 5.0), size=(0.3, 0.3), velocity=(0.0, -0.1))
    pose = np.array([4.0, 3.2, 0.0])  # box passes 2 m astern, bearing 180° at t = 18 s
    cfg = TrackingConfig()
    ids = {}
    for use in (True, False):
        lidar = Lidar(BLIND, mclab(), ObstacleWorld([box]))
        rng = np.random.default_rng(seed)
        tr = ObstacleTracker(cfg)
        seen_ids = set()
        for k in range(300):
            t = k / 10.0
            scan = lidar.read(pose, t, rng)
            ok = scan.within(BLIND.range_min_m, BLIND.range_max_m)
            blind = tuple((a, b) for a, b in scan.blind) if use else ()
            conf = tr.update(t, scan.points(pose, ok), pose[:2], mclab(), blind=blind)
            seen_ids.update(c.id for c in conf)
        ids[use] = seen_ids
    assert len(ids[True]) == 1, ids
    assert len(ids[False]) >= 2, ids  # lost in the sector, then a new track


def _open_run(factor: float):
    from console.apps.runner import run_scenario
    from console.missions.scenario import scenario_from_dict

    # goal 60° off the bow while the heading is held at 0: the vessel moves into the sector
    sc = scenario_from_dict({
        "name": "blind-heading", "time_limit_s": 12.0,
        "map": {"builtin": "mclab"}, "start": {"pose": [3.0, 1.0, 0.0]},
        "goal": {"position": [6.0, 1.0 + 3.0 * np.tan(np.radians(60.0))]},
        "config": {"lidar": {"blind_sectors_deg": [list(s) for s in BLIND_SECTORS_SAUCER]},
                   "dw": {"blind_speed_factor": factor}},
    })
    return run_scenario(sc, seed=0).report


def test_default_profile_slows_down_towards_a_blind_sector_and_the_thesis_does_not():
    slow, full = _open_run(0.5), _open_run(1.0)
    assert full["path_length_m"] > 1.3 * slow["path_length_m"], (full["path_length_m"],
                                                                 slow["path_length_m"])
    assert Config().dw.blind_speed_factor < 1.0
    from console.config import apply_profile

    assert apply_profile("thesis").dw.blind_speed_factor == 1.0


def test_bad_sectors_are_refused():
    from console.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match="blind_sectors_deg"):
        config_from_dict({"lidar": {"blind_sectors_deg": [[10.0, 10.0]]}})
    with pytest.raises(ConfigError, match="blind_sectors_deg"):
        config_from_dict({"lidar": {"blind_sectors_deg": [[10.0, 400.0]]}})
    assert dataclasses.replace(BLIND).blind_sectors_deg == BLIND.blind_sectors_deg
