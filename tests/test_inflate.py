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
