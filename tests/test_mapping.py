"""Map processing (ch. 6.6.2): layers, LidarUpdate, virtual obstacles, inflation, weighing."""

import numpy as np

from console.config import Config
from console.gnc.grid import OccupancyGrid
from console.gnc.mapping import WorldModel
from sim.lidar import Lidar
from console.missions.maps import mclab
from console.missions.obstacles import Obstacle, ObstacleWorld

CFG = Config()


def scan_of(world_obstacles, pose, grid=None, t=0.0):
    grid = grid or mclab()
    lidar = Lidar(CFG.lidar, grid, ObstacleWorld(world_obstacles))
    return lidar.scan(np.asarray(pose, float), t, None)


def cell(wm, xy):
    c = wm.grid.world_to_cell(np.asarray(xy, float))
    return int(c[0]), int(c[1])


def test_scan_hits_go_to_the_sensor_layer_not_the_prior():
    wm = WorldModel(mclab(), CFG)
    box = Obstacle(kind="box", center=(6.0, 3.2), size=(0.4, 0.4))
    pose = np.array([4.0, 3.2, 0.0])
    st = wm.insert_scan(pose, scan_of([box], pose), 0.0)
    assert st.hits > 300  # walls and the box
    assert wm.sensor[cell(wm, (5.85, 3.2))] == 100  # the box's near face
    assert wm.sensor[cell(wm, (5.0, 3.2))] == 0  # beams passed through: free
    assert wm.prior.data[cell(wm, (5.85, 3.2))] == 0  # the prior is untouched
    assert wm.occupied()[cell(wm, (5.85, 3.2))]


def test_lidar_update_clears_a_moved_obstacle_but_never_the_prior():
    wm = WorldModel(mclab(), CFG)
    pose = np.array([4.0, 3.2, 0.0])
    box = Obstacle(kind="box", center=(6.0, 3.2), size=(0.4, 0.4))
    wm.insert_scan(pose, scan_of([box], pose), 0.0)
    c = cell(wm, (5.85, 3.2))
    assert wm.sensor[c] == 100
    st = wm.insert_scan(pose, scan_of([], pose), 1.0)  # the box has gone
    assert wm.sensor[c] == 0 and st.freed > 0
    wall = cell(wm, (10.0, -0.05))
    assert wm.occupied()[wall]  # prior wall still there


def test_mount_angle_rotates_the_insertion():
    cfg = Config().replace(lidar=Config().lidar.__class__(mount_angle_rad=np.pi / 2))
    wm = WorldModel(mclab(), cfg)
    box = Obstacle(kind="box", center=(6.0, 3.2), size=(0.4, 0.4))
    pose = np.array([4.0, 3.2, 0.0])
    lidar = Lidar(cfg.lidar, mclab(), ObstacleWorld([box]))
    wm.insert_scan(pose, lidar.scan(pose, 0.0, None), 0.0)
    assert wm.sensor[cell(wm, (5.85, 3.2))] == 100


def test_virtual_obstacles_appear_only_where_the_lidar_sees_them():
    grid = mclab()
    wm = WorldModel(grid, CFG)
    near = Obstacle(kind="box", center=(6.0, 3.2), size=(0.7, 0.4), virtual=True)
    hidden = Obstacle(kind="box", center=(9.0, 3.2), size=(0.7, 0.4), virtual=True)  # behind the wall
    wall = Obstacle(kind="box", center=(7.5, 3.2), size=(0.2, 3.0))  # physical
    far = Obstacle(kind="box", center=(20.0, 3.2), size=(0.7, 0.4), virtual=True)  # out of range
    pose = np.array([4.0, 3.2, 0.0])
    vmask = ObstacleWorld([near, hidden, far]).rasterize(grid, 0.0, which="virtual")
    # the real LIDAR does not see virtual obstacles; the map processing draws them
    scan = scan_of([wall], pose, grid)
    st = wm.insert_scan(pose, scan, 0.0, vmask)
    assert st.virtual_hits > 0
    assert wm.virtual[cell(wm, (5.65, 3.2))]  # near face of the near one
    assert not wm.virtual[cell(wm, (6.3, 3.2))]  # its far face is hidden by itself
    assert not wm.virtual[cell(wm, (8.7, 3.2))]  # hidden behind the physical wall
    assert not wm.virtual[cell(wm, (19.7, 3.2))]  # out of range
    assert wm.sensor[cell(wm, (6.3, 3.2))] == -1  # nothing beyond a virtual hit is "seen"
    wm.reset_virtual()
    assert not wm.virtual.any() and (wm.sensor > 50).any()  # one layer dropped, not the other


def test_local_blocked_inflates_sensed_obstacles_by_the_hull():
    wm = WorldModel(OccupancyGrid(np.zeros((100, 100), np.int8), 0.1, (0, 0)), CFG)
    pose = np.array([2.0, 5.0, 0.0])
    box = Obstacle(kind="circle", center=(4.0, 5.0), radius=0.1)
    wm.insert_scan(pose, scan_of([box], pose, wm.grid), 0.0)
    b = wm.local_blocked(pose[:2])
    r = CFG.vessel.hull_radius_m + CFG.map.local_inflation_m
    assert b[cell(wm, (3.9 - r + 0.1, 5.0))]
    assert not b[cell(wm, (3.9 - r - 0.15, 5.0))]


def test_local_weight_falls_with_distance_from_the_vessel():
    wm = WorldModel(OccupancyGrid(np.zeros((120, 120), np.int8), 0.1, (0, 0)), CFG)
    pose = np.array([1.0, 6.0, 0.0])
    near = Obstacle(kind="circle", center=(2.5, 6.0), radius=0.1)
    far = Obstacle(kind="circle", center=(5.5, 7.5), radius=0.1)
    wm.insert_scan(pose, scan_of([near, far], pose, wm.grid), 0.0)
    w = wm.local_weight(pose[:2])
    assert w is not None
    w_near = w[cell(wm, (2.5, 6.3))]
    w_far = w[cell(wm, (5.5, 7.8))]
    assert w_near > w_far > 0
    assert w[cell(wm, (3.8, 9.0))] == 0  # far from any sensed obstacle


def test_global_blocked_contains_sensed_obstacles():
    wm = WorldModel(mclab(), CFG)
    pose = np.array([4.0, 3.2, 0.0])
    box = Obstacle(kind="box", center=(6.0, 3.2), size=(0.4, 0.4))
    wm.insert_scan(pose, scan_of([box], pose), 0.0)
    g = wm.global_blocked()
    assert g[cell(wm, (5.85 - CFG.planner.inflation_radius_m + 0.05, 3.2))]
    assert g[cell(wm, (10.0, 0.2))]  # the inflated prior wall
    assert not g[cell(wm, (4.0, 3.2))]


def test_every_return_becomes_one_hit():
    wm = WorldModel(mclab(), CFG)
    pose = np.array([12.0, 3.2, 0.4])
    scan = scan_of([], pose)
    st = wm.insert_scan(pose, scan, 0.0)
    # mid-basin the side walls are in range for about 2 x 116 beams; the ends are not
    assert st.hits == np.isfinite(scan).sum()
    assert 200 < st.hits < 260


def test_projected_areas_follow_the_predicted_motion():
    """Thesis 2.2.2: a moving track's area grows along its motion over dw.projection_s;
    the DW's local inflation includes it, the hull-only escape check does not, and the
    re-planner's node weighing sees it."""
    cfg = Config()
    g = OccupancyGrid(np.zeros((200, 80), dtype=np.int8), 0.1, (0.0, 0.0))
    wm = WorldModel(g, cfg)
    mover = np.array([[10.0, 4.0, 0.0, -0.5, 0.3]])  # moving -y at 0.5 m/s
    wm.set_projected(mover, 3.0)
    grow = 0.3 + cfg.vessel.hull_radius_m + cfg.map.local_inflation_m

    def cell(x, y):
        return tuple(g.world_to_cell(np.array([x, y])))

    # along the predicted track, up to 1.5 m ahead (+ the grown radius), and not behind it
    for y in (4.0, 3.0, 2.5, 2.5 - grow + 0.05):
        assert wm.projected[cell(10.0, y)]
    assert not wm.projected[cell(10.0, 2.5 - grow - 0.15)]
    assert not wm.projected[cell(10.0, 4.0 + grow + 0.15)]
    assert not wm.projected[cell(10.0 + grow + 0.15, 3.0)]
    assert wm.local_blocked(np.array([10.0, 1.0]))[cell(10.0, 2.5)]
    assert not wm.local_blocked(np.array([10.0, 1.0]), margin_m=0.0)[cell(10.0, 2.5)]
    w = wm.local_weight(np.array([10.0, 1.0]))
    assert w is not None and w[cell(10.0, 2.0)] > 0
    wm.set_projected(np.zeros((0, 5)), 3.0)
    assert not wm.projected.any() and wm.local_weight(np.array([10.0, 1.0])) is None
