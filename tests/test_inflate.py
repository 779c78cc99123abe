"""Tests for global inflation and the obstacle distance field (console/gnc/inflate.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.gnc.inflate import distance_field, inflate


def brute_distance(occupied: np.ndarray) -> np.ndarray:
    """Centre-to-centre distance [cells] to the nearest occupied cell, by brute force."""
    occ = np.argwhere(occupied)
    ix, iy = np.indices(occupied.shape)
    if len(occ) == 0:
        return np.full(occupied.shape, np.inf)
    d2 = (ix[..., None] - occ[:, 0]) ** 2 + (iy[..., None] - occ[:, 1]) ** 2
    return np.sqrt(d2.min(axis=-1))


@pytest.mark.parametrize("r", [0.5, 1.0, math.sqrt(2), 1.5, 2.0, math.sqrt(5), 2.9, 3.0, 4.3])
def test_single_cell_gives_exact_disk(r):
    occ = np.zeros((21, 17), dtype=bool)
    occ[10, 8] = True
    got = inflate(occ, r)
    ix, iy = np.indices(occ.shape)
    # integer squared distances: exact comparison, no rounding in the expectation
    expect = (ix - 10) ** 2 + (iy - 8) ** 2 <= r * r + 1e-12
    assert got.dtype == bool and got.shape == occ.shape
    assert np.array_equal(got, expect)


def test_disk_cell_counts():
    occ = np.zeros((15, 15), dtype=bool)
    occ[7, 7] = True
    assert inflate(occ, 1.0).sum() == 5      # plus sign
    assert inflate(occ, math.sqrt(2)).sum() == 9
    assert inflate(occ, 2.0).sum() == 13
    assert inflate(occ, 0.99).sum() == 1


def test_radius_zero_is_a_copy():
    rng = np.random.default_rng(0)
    occ = rng.random((9, 12)) < 0.2
    got = inflate(occ, 0)
    assert np.array_equal(got, occ) and got is not occ
    got[0, 0] = not got[0, 0]
    assert got[0, 0] != occ[0, 0]  # no shared memory


def test_inflate_matches_brute_force_and_keeps_occupied():
    rng = np.random.default_rng(1)
    occ = rng.random((40, 33)) < 0.03
    d = brute_distance(occ)
    for r in (1.0, 2.5, 3.2):
        got = inflate(occ, r)
        assert np.array_equal(got, d <= r + 1e-12)
        assert got[occ].all()


def test_inflate_border_and_empty():
    occ = np.zeros((6, 6), dtype=bool)
    assert not inflate(occ, 3.0).any()
    occ[0, 0] = True
    got = inflate(occ, 1.0)
    assert set(map(tuple, np.argwhere(got))) == {(0, 0), (1, 0), (0, 1)}


def test_inflate_accepts_int_grids_and_rejects_bad_radius():
    occ = np.zeros((5, 5), dtype=np.int8)
    occ[2, 2] = 1
    assert inflate(occ, 1.0).sum() == 5
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            inflate(occ, bad)
    with pytest.raises(ValueError):
        inflate(np.zeros(5, dtype=bool), 1.0)


def test_distance_field_values():
    occ = np.zeros((10, 8), dtype=bool)
    occ[2, 3] = True
    occ[7, 7] = True
    got = distance_field(occ, 0.1)
    assert got[2, 3] == 0.0 and got[7, 7] == 0.0
    assert got[2, 4] == pytest.approx(0.1)
    assert got[3, 4] == pytest.approx(0.1 * math.sqrt(2))
    assert got[5, 0] == pytest.approx(0.1 * math.hypot(3, 3))
    assert got[9, 7] == pytest.approx(0.2)
    assert np.allclose(got, 0.1 * brute_distance(occ), rtol=0, atol=1e-12)


def test_distance_field_random_against_brute_force():
    rng = np.random.default_rng(2)
    occ = rng.random((30, 25)) < 0.05
    occ[0, 0] = True
    assert np.allclose(distance_field(occ, 0.05), 0.05 * brute_distance(occ), atol=1e-12)


def test_distance_field_without_obstacles_is_inf():
    got = distance_field(np.zeros((4, 3), dtype=bool), 0.1)
    assert got.shape == (4, 3) and np.all(np.isinf(got))
    with pytest.raises(ValueError):
        distance_field(np.zeros((4, 3), dtype=bool), 0.0)


def test_sparse_stamping_gives_the_transforms_cells_exactly():
    """A sparse mask is inflated by stamping discs (issue 24: the DW window's few hundred
    sensed cells); the cells must be the exact distance transform's, on random masks and
    radii, including non-contiguous masks and the radii at the disc's rounding edges."""
    from console.gnc import inflate as inf

    rng = np.random.default_rng(0)
    stamped = 0
    for trial in range(400):
        nx, ny = (int(v) for v in rng.integers(1, 50, 2))
        m = rng.random((nx, ny)) < rng.choice([0.002, 0.01, 0.05, 0.3])
        if trial % 3 == 0:
            m = m.T
        r = float(rng.choice([0.5, 1.0, math.sqrt(2), 2.0, 2.5, math.sqrt(5), 3.74, 7.3,
                              12 * rng.random()]))
        ref = (inf._edt(m) <= r + inf._EPS) if m.any() else m.copy()
        half, _ = inf._disc_rows(r)
        out = np.zeros(m.shape, dtype=bool)
        inf._stamp_runs(np.ascontiguousarray(m), half, out)
        assert np.array_equal(out, ref), (nx, ny, r)
        assert np.array_equal(inflate(m, r), ref), (nx, ny, r)
        R = math.floor(r + inf._EPS)
        stamped += m.any() and (2 * R + 1) ** 2 * m.sum() <= inf._STAMP_FACTOR * m.size
    assert stamped > 50  # inflate() took the stamping path often
