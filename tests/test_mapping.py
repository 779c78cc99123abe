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


# ------------------------------------------------- partially known maps (thesis 6.6.2, 7.4)
def test_region_mask_rectangles_and_polygons():
    from console.gnc.mapping import region_mask

    g = mclab()
    rect = np.array([[9.5, -0.5], [16.5, -0.5], [16.5, 7.0], [9.5, 7.0]])
    m = region_mask(g, [rect])
    assert m[cell_of(g, (12.0, 3.0))] and m[cell_of(g, (9.55, 0.05))]
    assert not m[cell_of(g, (9.45, 3.0))] and not m[cell_of(g, (16.55, 3.0))]
    assert m.sum() == 70 * 75  # cell centres 9.55 .. 16.45 by -0.45 .. 6.95
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    t = region_mask(g, [tri])
    assert t[cell_of(g, (1.0, 1.0))] and not t[cell_of(g, (3.0, 3.0))]  # beyond the hypotenuse
    assert abs(t.sum() * g.resolution ** 2 - 8.0) < 0.3  # area 8 m²
    assert not region_mask(g, []).any()


def cell_of(g, xy):
    c = g.world_to_cell(np.asarray(xy, float))
    return int(c[0]), int(c[1])


def test_slam_cells_reads_a_real_slam_map_within_range_and_outside_tracks():
    from console.config import SlamConfig
    from console.gnc.mapping import slam_cells
    from console.gnc.slam import HectorSLAM

    g = mclab()
    box = Obstacle(kind="box", center=(7.0, 3.2), size=(0.1, 0.4))
    pose = np.array([4.0, 3.2, 0.0])
    slam = HectorSLAM(SlamConfig(), initial_pose=pose)
    r = scan_of([box], pose)
    ang = Lidar(CFG.lidar).beam_angles()
    for _ in range(3):  # three scans: |log-odds| of the crossed water > 1 (3 x 0.405)
        slam.insert(pose, ang, r)
    lo, res0 = slam.level_logodds(0), float(slam._ress[0])
    v = slam_cells(lo, slam.origin, res0, g, 0.0)
    face, water = cell_of(g, (6.95, 3.2)), cell_of(g, (5.5, 3.2))
    assert v[face] == 100 and v[water] == 0
    assert v[cell_of(g, (7.5, 3.2))] == -1  # behind the box: never seen
    assert slam_cells(lo, slam.origin, res0, g, 2.0)[water] == -1  # 1.2 < 2: not yet explored
    near = slam_cells(lo, slam.origin, res0, g, 0.0, pose[:2], 2.0)
    assert near[water] == 0 and near[face] == -2  # 3 m away: beyond the 2 m looked at
    kept = slam_cells(lo, slam.origin, res0, g, 0.0, keep_out=np.array([[7.0, 3.2, 0.4]]))
    assert kept[face] == -1 and kept[water] == 0  # a tracked obstacle is no map evidence


def test_extend_prior_write_once_keeps_a_bad_cell_revisable_clears_it():
    """Thesis 6.6.2: a node is updated "if it is not already marked as explored" — an obstacle
    the SLAM mapped and that moved on stays in the known map; ours follows the SLAM map."""
    g0 = mclab()
    d = g0.data.copy()
    patch = (slice(115, 125), slice(126, 136))  # x 11-12 m, y 3-4 m: water, made unexplored
    d[patch] = -1
    prior = g0.with_data(d)
    bag, known = (120, 130), cell_of(g0, (4.0, 3.0))
    assert prior.data[known] == 0
    for revisable in (False, True):
        w = WorldModel(prior, CFG)
        v = np.full(prior.shape, -2, np.int8)
        v[patch] = 0
        v[bag] = 100          # the bag, mapped where it is now
        v[known] = 100        # a cell known a priori is never changed
        assert w.extend_prior(v, revisable=revisable) == 100
        assert w.prior.data[bag] == 100 and w.occupied()[bag] and w.prior.data[known] == 0
        v2 = np.full(prior.shape, -2, np.int8)
        v2[bag] = 0            # the bag moved on: the SLAM map sees water there now
        v2[121, 130] = -1      # no opinion any more
        v2[122, 130] = 100     # the bag moved here
        n = w.extend_prior(v2, revisable=revisable)
        if revisable:
            assert n == 3 and w.prior.data[bag] == 0 and w.prior.data[121, 130] == -1
            assert w.prior.data[122, 130] == 100
        else:  # explored once, kept for good: the bad obstacle stays, the new one is missed
            assert n == 0 and w.prior.data[bag] == 100 and w.prior.data[122, 130] == 0


def test_windowed_products_equal_the_whole_map_expressions():
    """The kept buffers and boxes (local_blocked, occupied_view, any_sensed, the projected
    layer, the tracker's static mask) give what the whole-map expressions give, tick after
    tick, as the vessel, the obstacles, the movers and the prior change."""
    from console.gnc.inflate import inflate
    from console.gnc.tracking import static_near_mask

    prior = mclab()
    wm = WorldModel(prior, CFG)
    tol = CFG.tracking.static_tolerance_m
    r = wm._r_local_cells
    rng = np.random.default_rng(3)
    for k in range(8):
        pose = np.array([3.0 + 1.1 * k, 3.2 + 0.2 * (k % 3), 0.1 * k])
        obst = [Obstacle(kind="box", center=(pose[0] + 1.5, 3.0 + 0.3 * (k % 2)), size=(0.3, 0.3))]
        vmask = np.zeros(prior.shape, dtype=bool) if k % 3 else None
        if vmask is not None:
            c = cell(wm, (pose[0] + 1.0, 2.5))
            vmask[c[0]:c[0] + 3, c[1]:c[1] + 3] = True
        wm.insert_scan(pose, scan_of(obst, pose), float(k), vmask)
        movers = rng.uniform([2, 1, -0.3, -0.3, 0.1], [12, 5, 0.3, 0.3, 0.3], (k % 3, 5))
        wm.set_projected(movers, 5.0)
        fresh = np.zeros(prior.shape, dtype=bool)
        for m in movers:  # the projected layer as a new array per call
            w = WorldModel.__new__(WorldModel)
            w.__dict__.update(wm.__dict__)
            w.projected = np.zeros(prior.shape, dtype=bool)
            w._proj_boxes = []
            w.set_projected(m[None], 5.0)
            fresh |= w.projected
        np.testing.assert_array_equal(wm.projected, fresh)
        assert wm.projected_any == bool(fresh.any())
        sensed = (wm.sensor > 50) | wm.virtual
        assert wm.any_sensed() == bool(sensed.any())
        np.testing.assert_array_equal(wm.sensed(), sensed)
        np.testing.assert_array_equal(wm.occupied_view(), wm._prior_occ | sensed)
        sx, sy = wm._window(pose[:2], CFG.map.local_range_m + r * prior.resolution)
        want = wm.prior_local.copy()
        if sensed[sx, sy].any():
            want[sx, sy] |= inflate(sensed[sx, sy], r)
        want |= wm.projected
        np.testing.assert_array_equal(wm.local_blocked(pose[:2]), want)
        if k == 4:  # the SLAM map update fills unknown cells: the static mask follows
            vals = np.full(prior.shape, -1, dtype=np.int8)
            vals[(prior.data < 0) & (rng.random(prior.shape) < 0.05)] = 100
            assert wm.extend_prior(vals) > 0
        np.testing.assert_array_equal(wm.static_near(tol), static_near_mask(wm.prior, tol))
