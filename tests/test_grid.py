import numpy as np
import pytest

from console.gnc.grid import MapError, OccupancyGrid
from console.missions.maps import MCLAB_WIDTH_M, builtin_map, mclab


def test_world_cell_round_trip():
    g = OccupancyGrid(np.zeros((50, 40), np.int8), 0.1, (-1.0, 2.0))
    cells = np.array([[0, 0], [49, 39], [10, 5]])
    xy = g.cell_to_world(cells)
    assert np.allclose(xy[0], [-0.95, 2.05])
    assert np.array_equal(g.world_to_cell(xy), cells)
    assert not g.contains(np.array([-1.01, 2.5]))
    assert g.contains(np.array([-0.99, 2.01]))
    assert g.extent == (-1.0, 4.0, 2.0, 6.0)


def test_save_load_round_trip_keeps_orientation(tmp_path):
    data = np.full((30, 20), -1, np.int8)
    data[5:25, 3:17] = 0
    data[7, 4] = 100  # asymmetric marker: catches a flipped axis
    data[20, 15] = 100
    g = OccupancyGrid(data, 0.05, (1.5, -2.0))
    yml, pgm = g.save(tmp_path / "m")
    assert yml.exists() and pgm.exists()
    h = OccupancyGrid.load(yml)
    assert h.shape == (30, 20)
    assert h.resolution == pytest.approx(0.05)
    assert h.origin == pytest.approx((1.5, -2.0))
    assert np.array_equal(h.data, g.data)


def test_load_ros_image_convention(tmp_path):
    # A 3 x 2 image: top row (largest y) has a black (occupied) pixel at column 0.
    (tmp_path / "m.pgm").write_bytes(b"P5\n3 2\n255\n" + bytes([0, 254, 205, 254, 254, 254]))
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\n"
                                     "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    g = OccupancyGrid.load(tmp_path / "m.yaml")
    assert g.shape == (3, 2)
    assert g.data[0, 1] == 100  # x = 0.25, y = 0.75 (top-left pixel)
    assert g.data[2, 1] == -1
    assert (g.data[:, 0] == 0).all()


@pytest.mark.parametrize(
    "yaml, pgm, needle",
    [
        (None, None, "map file not found"),
        ("resolution: 0.1\n", b"", "missing key 'image'"),
        ("image: m.pgm\nresolution: abc\n", b"P5\n1 1\n255\n\x00", "'resolution' must be a number"),
        ("image: m.pgm\nresolution: 0.1\n", None, "map image not found"),
        ("image: m.pgm\nresolution: 0.1\n", b"GIF89a", "not a PGM"),
        ("image: m.pgm\nresolution: 0.1\n", b"P5\n4 4\n255\n\x00\x00", "truncated"),
        ("image: m.pgm\nresolution: -1\n", b"P5\n1 1\n255\n\x00", "must be > 0"),
        ("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0.5]\n", b"P5\n1 1\n255\n\x00", "rotated"),
        ("image: m.pgm\nresolution: 0.1\nmode: fancy\n", b"P5\n1 1\n255\n\x00", "unknown mode"),
    ],
)
def test_bad_map_files_are_clear_errors(tmp_path, yaml, pgm, needle):
    if yaml is not None:
        (tmp_path / "m.yaml").write_text(yaml)
    if pgm is not None:
        (tmp_path / "m.pgm").write_bytes(pgm)
    with pytest.raises(MapError) as e:
        OccupancyGrid.load(tmp_path / "m.yaml")
    assert needle in str(e.value)


def test_mclab_map_is_the_basin():
    g = mclab()
    assert g.shape == (256, 256) and g.resolution == pytest.approx(0.1)
    occ = g.occupied()
    # across the basin at x = 10 m: wall, 64 free cells (6.4 m of water), wall
    ix = int(g.world_to_cell(np.array([10.0, 0.0]))[0])
    col = g.data[ix]
    free = np.nonzero(col == 0)[0]
    assert len(free) == int(MCLAB_WIDTH_M / 0.1)  # 64
    assert occ[ix, free[0] - 1] and occ[ix, free[-1] + 1]
    assert (col[: free[0] - 1] == -1).all()  # beyond the wall: unexplored
    # the basin is closed: a flood fill from the middle stays inside the walls
    from scipy.ndimage import label

    lab, _ = label(g.data == 0)
    c = g.world_to_cell(np.array([10.0, 3.0]))
    region = lab == lab[c[0], c[1]]
    assert region.sum() == (g.data == 0).sum()


def test_unknown_builtin_map():
    with pytest.raises(MapError, match="unknown built-in map"):
        builtin_map("atlantis")
