"""The modified Dynamic Window (console/gnc/dwa.py; thesis ch. 6.3, eq. 6.10-6.21; DESIGN §4).

References here are written independently of the module: trajectories by fine Euler
integration of eq. 6.10-6.11, intersections by dense sampling of the predicted polylines,
distances by brute force over every occupied cell of the grid, quadrants from a hand table.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import ndimage

from console.config import DWConfig, dw_preset
from console.gnc.dwa import (
    REASON_CLEARANCE,
    REASON_INTERSECTS,
    REASON_NAMES,
    REASON_OK,
    REASON_WINDOW,
    CRITICS,
    RULE_GIVE_WAY,
    RULE_HEAD_ON,
    RULE_STAND_ON,
    RULE_STAND_ON_ACT,
    DWResult,
    DynamicWindow,
    beta,
    candidate_accelerations,
    quadrant_mask,
    warmup,
)

HULL = 0.274
RES = 0.1
PRESETS = ("simulations", "experiments")


@pytest.fixture(scope="module", autouse=True)
def _compiled():
    warmup()


def cfg_of(name: str) -> DWConfig:
    return dw_preset(name)


def pinned() -> DWConfig:
    """A configuration whose dynamics do not move when the defaults are re-tuned."""
    return dataclasses.replace(DWConfig(), accel_max_mps2=0.05, brake_mps2=0.05,
                               accel_steps=11, accel_phase_s=2.0, const_phase_s=2.0,
                               extension_s=2.0, step_s=0.1, search_cells=60,
                               offset_factor=0.8)


def inflate_disk(mask: np.ndarray, radius_m: float) -> np.ndarray:
    r = int(math.ceil(radius_m / RES))
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disk = (xx * xx + yy * yy) * RES * RES <= radius_m * radius_m
    return ndimage.binary_dilation(mask, structure=disk)


def fine_hits(traj: np.ndarray, blocked: np.ndarray, origin=(0.0, 0.0), per_seg: int = 200):
    """True when any of ``per_seg`` points per polyline segment is blocked or off the grid."""
    a, b = traj[:-1], traj[1:]
    s = np.linspace(0.0, 1.0, per_seg + 1)
    pts = a[:, None, :] + (b - a)[:, None, :] * s[None, :, None]
    ij = np.floor((pts.reshape(-1, 2) - np.asarray(origin)) / RES).astype(int)
    nx, ny = blocked.shape
    out = (ij[:, 0] < 0) | (ij[:, 1] < 0) | (ij[:, 0] >= nx) | (ij[:, 1] >= ny)
    if out.any():
        return True
    return bool(blocked[ij[:, 0], ij[:, 1]].any())


def ev(dw: DynamicWindow, obstacles, blocked=None, *, position, velocity=(0.0, 0.0),
       target, v_d=0.2) -> DWResult:
    return dw.evaluate(position=position, velocity=velocity, target=target, desired_speed=v_d,
                       obstacles=obstacles, blocked=blocked, resolution=RES, origin=(0.0, 0.0))


def angle_deg(u, w) -> float:
    return abs(math.degrees(math.remainder(math.atan2(u[1], u[0]) - math.atan2(w[1], w[0]),
                                           2 * math.pi)))


# ----------------------------------------------------------------------------- candidates
def test_candidate_grid():
    cfg = pinned()
    acc = candidate_accelerations(cfg)
    # lattice points of an 11 x 11 grid inside the unit disc: count by hand
    expected = sum(1 for i in range(-5, 6) for j in range(-5, 6) if i * i + j * j <= 25)
    assert acc.shape == (expected, 2) == (81, 2)
    assert np.all(np.hypot(acc[:, 0], acc[:, 1]) <= cfg.accel_max_mps2 * (1 + 1e-12))
    assert np.any(np.all(acc == 0.0, axis=1))
    assert len({tuple(np.round(a, 12)) for a in acc}) == len(acc)
    # the grid reaches a_max along the axes and is symmetric
    assert np.isclose(acc[:, 0].max(), cfg.accel_max_mps2)
    assert np.isclose(acc[:, 1].min(), -cfg.accel_max_mps2)
    flipped = {tuple(np.round(-a, 12)) for a in acc}
    assert flipped == {tuple(np.round(a, 12)) for a in acc}
    # an even number of steps still holds the "hold" candidate
    even = candidate_accelerations(dataclasses.replace(cfg, accel_steps=6))
    assert np.any(np.all(even == 0.0, axis=1))


# ----------------------------------------------------------------------------- trajectories
@pytest.mark.parametrize("v0", [(0.0, 0.0), (0.12, -0.05)])
def test_trajectory_matches_euler_integration(v0):
    cfg = pinned()
    dw = DynamicWindow(cfg, HULL)
    grid = np.zeros((128, 128), bool)
    r = ev(dw, grid, position=(6.0, 6.0), velocity=v0, target=(9.0, 6.0))
    n_a, n_c, n_e = r.n_accel, r.n_const, r.n_ext
    assert (n_a, n_c, n_e) == (20, 20, 20)
    assert r.trajectories.shape == (len(r.accelerations), 1 + n_a + n_c + n_e, 2)
    assert r.end_index == n_a + n_c and r.mid_index == r.end_index // 2
    h = 1e-4
    t_a = n_a * cfg.step_s
    t_end = (n_a + n_c + n_e) * cfg.step_s
    n_fine = int(round(t_end / h))
    p = np.tile(np.array([6.0, 6.0]), (len(r.accelerations), 1))
    sample_every = int(round(cfg.step_s / h))
    ref = [p.copy()]
    for k in range(n_fine):
        t_mid = (k + 0.5) * h
        v = np.asarray(v0) + r.accelerations * min(t_mid, t_a)
        p = p + v * h
        if (k + 1) % sample_every == 0:
            ref.append(p.copy())
    ref = np.stack(ref, axis=1)
    assert np.abs(ref - r.trajectories).max() < 1e-6
    assert np.allclose(r.velocities, np.asarray(v0) + r.accelerations * t_a)


# ----------------------------------------------------------------------------- quadrants
Q1, Q2, Q3, Q4 = 0, 1, 2, 3
QUAD_CASES = [
    ((1.0, 1.0), {Q1}),
    ((-1.0, 1.0), {Q2}),
    ((-1.0, -1.0), {Q3}),
    ((1.0, -1.0), {Q4}),
    ((1.0, 0.6), {Q1}),                 # 0.6/|v| = 0.51 >= 0.45: one quadrant
    ((-0.6, -1.0), {Q3}),
    ((1.0, 0.0), {Q1, Q4}),
    ((-1.0, 0.0), {Q2, Q3}),
    ((0.0, 1.0), {Q1, Q2}),
    ((0.0, -1.0), {Q3, Q4}),
    ((1.0, 0.3), {Q1, Q4}),             # 0.3/|v| = 0.29 < 0.45: x dominant, in front
    ((1.0, -0.3), {Q1, Q4}),
    ((-1.0, 0.3), {Q2, Q3}),
    ((0.3, -1.0), {Q3, Q4}),            # y dominant
    ((-0.3, 1.0), {Q1, Q2}),
    ((0.0, 0.0), {Q1, Q2, Q3, Q4}),
]


@pytest.mark.parametrize("v,expected", QUAD_CASES)
def test_quadrant_mask_table(v, expected):
    m = quadrant_mask(v[0], v[1], 0.45)
    assert m.shape == (4,)
    assert {i for i in range(4) if m[i]} == expected


def test_quadrant_mask_threshold_and_broadcast():
    c = 0.45
    edge = math.asin(c)                  # |v_y| = C_i |v| exactly at this angle
    inside = quadrant_mask(math.cos(edge + 1e-6), math.sin(edge + 1e-6), c)
    outside = quadrant_mask(math.cos(edge - 1e-6), math.sin(edge - 1e-6), c)
    assert inside.tolist() == [True, False, False, False]
    assert outside.tolist() == [True, False, False, True]
    # C_i above 1/sqrt(2): no direction qualifies for one quadrant; a tie counts as x dominant
    assert quadrant_mask(1.0, 1.0, 0.8).tolist() == [True, False, False, True]
    vx = np.array([[1.0, -1.0, 0.0], [0.0, 1.0, -1.0]])
    vy = np.array([[1.0, 0.0, 0.0], [-1.0, 0.3, -1.0]])
    m = quadrant_mask(vx, vy, c)
    assert m.shape == (2, 3, 4)
    for i in range(2):
        for j in range(3):
            assert np.array_equal(m[i, j], quadrant_mask(vx[i, j], vy[i, j], c))


# ----------------------------------------------------------------------------- beta
@pytest.mark.parametrize("name", PRESETS)
def test_beta_step(name):
    cfg = cfg_of(name)
    d_b, b1, b2 = cfg.d_b_m, cfg.beta1, cfg.beta2
    eps = 1e-9
    assert beta(d_b - eps, cfg) == pytest.approx(b1)
    assert beta(d_b, cfg) == pytest.approx(b1)                 # "dist <= d_b"
    assert beta(d_b + eps, cfg) == pytest.approx(b1 + b2)      # jumps up by beta_2
    assert beta(2 * d_b, cfg) == pytest.approx(b1 / 2 + b2)
    assert beta(1e6, cfg) == pytest.approx(b2, rel=1e-3)
    assert beta(-0.2, cfg) == pytest.approx(b1)
    # beta * dist: continuous from the left, jumps by beta_2 d_b at d_b, then grows
    left = beta(d_b - eps, cfg) * (d_b - eps)
    right = beta(d_b + eps, cfg) * (d_b + eps)
    assert right - left == pytest.approx(b2 * d_b, rel=1e-6)
    d = np.linspace(d_b + 0.01, 5.0, 50)
    assert np.all(np.diff(beta(d, cfg) * d) > 0)
    assert beta(np.array([0.1, 1.0]), cfg).shape == (2,)


# ----------------------------------------------------------------------------- distances
def brute_distances(res: DWResult, obstacles: np.ndarray, v0, cfg: DWConfig):
    """d_v, d_t, dist over every occupied cell, evaluated points (0, mid, end)."""
    ii, jj = np.nonzero(obstacles)
    cells = np.stack([(ii + 0.5) * RES, (jj + 0.5) * RES], axis=1)
    h = cfg.search_cells / 2 * RES
    t_a = res.n_accel * cfg.step_s
    out_v, out_t, out_d = [], [], []
    for n in range(len(res.accelerations)):
        dvs, dts, ds = [], [], []
        for k in (0, res.mid_index, res.end_index):
            p = res.trajectories[n, k]
            v = np.asarray(v0) + res.accelerations[n] * min(k * cfg.step_s, t_a)
            rel = cells - p
            near = (np.abs(rel[:, 0]) <= h) & (np.abs(rel[:, 1]) <= h)
            rel = rel[near]
            d = np.hypot(rel[:, 0], rel[:, 1])
            d_t = min(d.min(), h) if len(d) else h
            q = quadrant_mask(v[0], v[1], cfg.c_i)
            in_q = ((q[0] & (rel[:, 0] >= 0) & (rel[:, 1] >= 0))
                    | (q[1] & (rel[:, 0] <= 0) & (rel[:, 1] >= 0))
                    | (q[2] & (rel[:, 0] <= 0) & (rel[:, 1] <= 0))
                    | (q[3] & (rel[:, 0] >= 0) & (rel[:, 1] <= 0)))
            d_v = min(d[in_q].min(), h) if in_q.any() else h
            dvs.append(d_v)
            dts.append(d_t)
            ds.append(cfg.w_v * d_v + cfg.w_t * d_t - HULL)
        out_v.append(min(dvs))
        out_t.append(min(dts))
        out_d.append(min(ds))
    return np.array(out_v), np.array(out_t), np.array(out_d)


@pytest.mark.parametrize("name", PRESETS)
def test_distance_function_brute_force(name):
    cfg = dataclasses.replace(cfg_of(name), search_cells=30)
    dw = DynamicWindow(cfg, HULL)
    rng = np.random.default_rng(7)
    grid = np.zeros((100, 100), bool)
    grid[60, 20:80] = True                        # a wall ahead
    for _ in range(12):                           # and scattered boxes
        x, y = rng.integers(25, 75, size=2)
        grid[x:x + rng.integers(1, 4), y:y + rng.integers(1, 4)] = True
    grid[45:55, 45:55] = False                    # the vessel's own patch is free
    v0 = (0.1, 0.04)
    r = ev(dw, grid, position=(5.0, 5.0), velocity=v0, target=(8.0, 5.5))
    d_v, d_t, dist = brute_distances(r, grid, v0, cfg)
    assert np.allclose(r.d_v, d_v, atol=1e-9)
    assert np.allclose(r.d_t, d_t, atol=1e-9)
    assert np.allclose(r.dist, dist, atol=1e-9)
    assert np.ptp(r.dist) > 0.05                  # the obstacles do separate the candidates
    # empty search areas give the constant search_cells/2 * res for both distances
    r0 = ev(dw, np.zeros_like(grid), position=(5.0, 5.0), velocity=v0, target=(8.0, 5.5))
    h = cfg.search_cells / 2 * RES
    assert np.allclose(r0.d_t, h) and np.allclose(r0.d_v, h)
    assert np.allclose(r0.dist, h - HULL)


# ----------------------------------------------------------------------------- score
def test_score_parts_recomputed():
    cfg = cfg_of("simulations")
    dw = DynamicWindow(cfg, HULL)
    grid = np.zeros((100, 100), bool)
    grid[70, 30:70] = True
    grid[55:58, 40:44] = True
    v0 = np.array([0.08, -0.03])
    tgt = np.array([9.0, 4.0])
    r = ev(dw, grid, position=(5.0, 5.0), velocity=v0, target=tgt)
    tip = r.trajectories[:, r.end_index]
    for n in range(len(r.speed)):
        v = r.velocities[n]
        sp = float(np.hypot(*v))
        assert r.speed[n] == pytest.approx(sp)
        if sp > 1e-9:
            w = tgt - tip[n]
            cos = np.dot(v, w) / (sp * np.hypot(*w))
            theta = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
            assert r.heading_deg[n] == pytest.approx(180.0 - theta, abs=1e-6)
    assert np.all(r.dist <= r.dist_path + 1e-12)  # dist adds the current position's distance
    d = r.dist_path  # the score uses the trajectory's own points
    b = np.where(d <= cfg.d_b_m, cfg.beta1, cfg.beta1 * cfg.d_b_m / d + cfg.beta2)
    assert np.allclose(r.beta, b)
    g = cfg.alpha * r.heading_deg + b * d + cfg.gamma * r.speed
    assert np.array_equal(np.isfinite(r.score), r.admissible)
    assert np.allclose(r.score[r.admissible], g[r.admissible])
    assert r.best >= 0
    assert r.best == int(np.argmax(np.where(r.admissible, g, -np.inf)))
    assert np.allclose(r.command, r.velocities[r.best] / cfg.offset_factor)
    assert np.array_equal(r.chosen_trajectory(), r.trajectories[r.best])


# ----------------------------------------------------------------------------- critics
CRITIC_NAMES = ("heading", "distance", "velocity", "colregs")


def assert_score_decomposes(r: DWResult, cfg: DWConfig) -> None:
    """G is the weighted sum of the recorded terms for every candidate (admissible or not),
    the score is G masked by ``admissible`` alone, and the choice is its arg-max."""
    assert tuple(r.terms) == CRITIC_NAMES == tuple(c.name for c in CRITICS)
    assert tuple(r.weights) == CRITIC_NAMES
    n = r.n_candidates
    for k in CRITIC_NAMES:
        assert r.terms[k].shape == (n,) and np.all(np.isfinite(r.terms[k])), k
        assert isinstance(r.weights[k], float), k
    rebuilt = sum(r.weights[k] * r.terms[k] for k in CRITIC_NAMES)
    assert np.all(np.isfinite(r.total))              # every candidate scored, none hidden
    assert np.allclose(r.total, rebuilt, rtol=1e-12, atol=1e-12)
    assert np.allclose(sum(r.weighted_terms().values()), r.total, rtol=1e-12, atol=1e-12)
    assert np.array_equal(r.score, np.where(r.admissible, r.total, -np.inf))
    best = int(np.argmax(np.where(r.admissible, rebuilt, -np.inf))) if r.admissible.any() else -1
    if r.fallback == "evade":  # none admissible: the evasive fallback's pick (test_evade.py)
        assert best == -1 and 0 <= r.best < n and r.in_window[r.best]
    else:
        assert r.best == best
    # the terms are what eq. 6.18-6.19 (and the COLREGS penalty) say, weights from cfg
    assert r.weights["heading"] == cfg.alpha and r.weights["velocity"] == cfg.gamma
    assert r.weights["distance"] == 1.0
    assert r.weights["colregs"] == (cfg.colregs_weight if cfg.colregs else 0.0)
    assert np.array_equal(r.terms["distance"], beta(r.dist_path, cfg) * r.dist_path)
    assert np.allclose(r.terms["velocity"], np.hypot(*r.velocities.T))
    assert np.all(r.terms["colregs"] <= 0.0) and np.all(r.terms["colregs"] >= -1.0)
    # bit for bit the expression the window used before the critics
    old = (cfg.alpha * r.heading_deg + r.beta * r.dist_path + cfg.gamma * r.speed
           - (cfg.colregs_weight if cfg.colregs else 0.0) * -r.terms["colregs"])
    assert np.array_equal(r.total, old)


def random_state(rng, grid):
    p = np.array([4.0, 4.0]) + rng.uniform(-0.5, 0.5, size=2)
    ix, iy = np.floor(p / RES).astype(int)
    grid[ix - 4:ix + 5, iy - 4:iy + 5] = False
    blocked = inflate_disk(grid, HULL + 0.05)
    ang = rng.uniform(-math.pi, math.pi)
    v0 = rng.uniform(0.0, 0.15) * np.array([math.cos(ang), math.sin(ang)])
    tgt = p + rng.uniform(0.5, 3.0) * np.array([math.cos(ang + rng.uniform(-2, 2)),
                                                 math.sin(ang + rng.uniform(-2, 2))])
    return p, v0, tgt, blocked


def random_cfg(rng) -> DWConfig:
    return dataclasses.replace(cfg_of(PRESETS[rng.integers(0, 2)]),
                               accel_steps=int(rng.integers(5, 14)),
                               edge_candidates=int(rng.integers(0, 20)))


def test_score_decomposes_static_obstacles():
    admissible = inadmissible = 0
    for seed in range(30):
        rng = np.random.default_rng(seed)
        cfg = random_cfg(rng)
        grid = random_layout(rng)
        p, v0, tgt, blocked = random_state(rng, grid)
        r = DynamicWindow(cfg, HULL).evaluate(
            position=p, velocity=v0, target=tgt, desired_speed=float(rng.uniform(0.05, 0.3)),
            obstacles=grid, blocked=blocked, resolution=RES, origin=(0.0, 0.0),
            escape=bool(seed % 5 == 0))
        assert_score_decomposes(r, cfg)
        assert np.all(np.isposinf(r.dist_moving))    # no movers: no prediction
        assert np.all(r.terms["colregs"] == 0.0)
        admissible += int(r.admissible.sum())
        inadmissible += int((~r.admissible).sum())
    assert admissible > 0 and inadmissible > 0       # both kinds were decomposed


def random_movers(rng, p, k):
    ang = rng.uniform(-math.pi, math.pi, size=k)
    rng_m = rng.uniform(0.8, 2.5, size=k)
    xy = p + rng_m[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    heading = ang + math.pi + rng.uniform(-0.6, 0.6, size=k)      # roughly towards us
    v = rng.uniform(0.05, 0.2, size=k)[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
    return np.column_stack([xy, v, rng.uniform(0.1, 0.3, size=k)])


def test_score_decomposes_with_moving_obstacles():
    bound = 0
    for seed in range(20):
        rng = np.random.default_rng(100 + seed)
        cfg = random_cfg(rng)
        grid = random_layout(rng)
        p, v0, tgt, blocked = random_state(rng, grid)
        mv = random_movers(rng, p, int(rng.integers(1, 4)))
        dw = DynamicWindow(cfg, HULL)
        kw = dict(position=p, velocity=v0, target=tgt, desired_speed=0.2, obstacles=grid,
                  blocked=blocked, resolution=RES, origin=(0.0, 0.0))
        r = dw.evaluate(**kw, movers=mv)
        assert_score_decomposes(r, cfg)
        assert np.all(np.isfinite(r.dist_moving))
        static = dw.evaluate(**kw)
        # the prediction enters the distance critic through dist_path = min(static, moving)
        assert np.array_equal(r.dist_path, np.minimum(static.dist_path, r.dist_moving))
        assert np.array_equal(r.terms["heading"], static.terms["heading"])
        assert np.array_equal(r.terms["velocity"], static.terms["velocity"])
        assert np.all(r.terms["colregs"] == 0.0)     # movers without rules: no COLREGS term
        bound += int((r.dist_moving < static.dist_path).sum())
    assert bound > 0                                 # the movers changed some distance terms


def encounter(rule: int):
    """Own vessel at (5, 5) making 0.12 m/s along +x to a target at (9, 5), one mover."""
    p, v0, tgt = np.array([5.0, 5.0]), np.array([0.12, 0.0]), np.array([9.0, 5.0])
    if rule == RULE_HEAD_ON:
        mv = [7.0, 5.05, -0.12, 0.0, 0.2]        # dead ahead, reciprocal course
    elif rule in (RULE_GIVE_WAY, RULE_STAND_ON_ACT):
        mv = [6.5, 3.5, 0.0, 0.12, 0.2]          # crossing from one side
    else:
        mv = [6.5, 6.5, 0.0, -0.12, 0.2]
    return p, v0, tgt, np.array([mv])


@pytest.mark.parametrize("rule", [RULE_HEAD_ON, RULE_GIVE_WAY, RULE_STAND_ON, RULE_STAND_ON_ACT])
def test_score_decomposes_with_colregs(rule):
    cfg = cfg_of("simulations")
    assert cfg.colregs and cfg.colregs_weight > 0
    p, v0, tgt, mv = encounter(rule)
    grid = np.zeros((140, 100), bool)
    kw = dict(position=p, velocity=v0, target=tgt, desired_speed=0.2, obstacles=grid,
              blocked=grid, resolution=RES, origin=(0.0, 0.0), movers=mv)
    r = DynamicWindow(cfg, HULL).evaluate(**kw, mover_rules=np.array([rule], np.int8))
    assert_score_decomposes(r, cfg)
    c = r.terms["colregs"]
    assert np.any(c < 0.0) and np.any(c == 0.0)      # the term is active for some candidates
    assert r.weights["colregs"] == cfg.colregs_weight
    # the same encounter without the rule: only the COLREGS term moves
    r0 = DynamicWindow(cfg, HULL).evaluate(**kw)
    for k in ("heading", "distance", "velocity"):
        assert np.array_equal(r.terms[k], r0.terms[k]), k
    assert np.allclose(r.total - r0.total, cfg.colregs_weight * c, rtol=1e-12, atol=1e-9)
    # switched off: the critic is still there, with weight 0 and no values
    off = dataclasses.replace(cfg, colregs=False)
    r_off = DynamicWindow(off, HULL).evaluate(**kw, mover_rules=np.array([rule], np.int8))
    assert_score_decomposes(r_off, off)
    assert r_off.weights["colregs"] == 0.0 and np.all(r_off.terms["colregs"] == 0.0)
    assert np.array_equal(r_off.total, r0.total)


# ----------------------------------------------------------------------------- intersections
def random_layout(rng, n=80):
    grid = np.zeros((n, n), bool)
    for _ in range(rng.integers(6, 14)):
        x, y = rng.integers(0, n, size=2)
        w, h = rng.integers(1, 8, size=2)
        grid[x:x + w, y:y + h] = True
    if rng.random() < 0.7:                       # a wall line somewhere
        x = rng.integers(n // 2 + 5, n - 5)
        grid[x, rng.integers(0, n // 2):rng.integers(n // 2, n)] = True
    return grid


def test_never_chooses_an_intersecting_trajectory():
    dw = DynamicWindow(cfg_of("simulations"), HULL)
    chosen = 0
    flagged = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        grid = random_layout(rng)
        p = np.array([4.0, 4.0]) + rng.uniform(-0.5, 0.5, size=2)
        ix, iy = np.floor(p / RES).astype(int)
        grid[ix - 4:ix + 5, iy - 4:iy + 5] = False      # the start is clear water
        blocked = inflate_disk(grid, HULL + 0.05)
        blocked[ix, iy] = False                         # never start inside the inflation
        ang = rng.uniform(-math.pi, math.pi)
        v0 = rng.uniform(0.0, 0.15) * np.array([math.cos(ang), math.sin(ang)])
        tgt = p + 3.0 * np.array([math.cos(ang + rng.uniform(-1, 1)),
                                  math.sin(ang + rng.uniform(-1, 1))])
        if seed % 2:
            # a line only the intersection check knows (the distance function does not see
            # it), 0.4-0.8 m toward the target: only the intersection test keeps us off it
            d = (tgt - p) / np.linalg.norm(tgt - p)
            c = p + rng.uniform(0.4, 0.8) * d
            s = np.linspace(-1.0, 1.0, 80)
            line = c + s[:, None] * np.array([-d[1], d[0]])
            ij = np.floor(line / RES).astype(int)
            ok = (ij >= 0).all(axis=1) & (ij < grid.shape[0]).all(axis=1)
            blocked[ij[ok, 0], ij[ok, 1]] = True
            blocked[ix, iy] = False
        r = ev(dw, grid, blocked, position=p, velocity=v0, target=tgt)
        flagged += int(r.intersects.sum())
        # every candidate the module calls clear is clear under dense sampling
        for n in np.nonzero(~r.intersects)[0]:
            assert not fine_hits(r.trajectories[n], blocked), (seed, n)
        tr = r.chosen_trajectory()
        if tr is not None:
            chosen += 1
            assert not r.intersects[r.best]
            assert not fine_hits(tr, blocked), seed
    assert chosen >= 20 and flagged > 100         # the check is not vacuous


def test_segments_between_samples_are_checked():
    # 0.25 m between samples: the samples jump over a one-cell wall, the segments do not
    cfg = dataclasses.replace(pinned(), step_s=0.5)
    dw = DynamicWindow(cfg, HULL)
    grid = np.zeros((120, 120), bool)
    grid[70, :] = True                            # wall at x in [7.0, 7.1)
    r = ev(dw, grid, position=(6.02, 6.0), velocity=(0.5, 0.0), target=(10.0, 6.0))
    cells = np.floor(r.trajectories[..., 0] / RES).astype(int)
    sample_hit = (cells == 70).any(axis=1)
    assert not sample_hit.all()                   # some candidates step over the wall
    assert r.intersects.all()
    assert all(fine_hits(tr, grid) for tr in r.trajectories)


def test_leaving_the_grid_intersects():
    dw = DynamicWindow(pinned(), HULL)
    grid = np.zeros((60, 60), bool)
    r = ev(dw, grid, position=(5.0, 3.0), velocity=(0.1, 0.0), target=(9.0, 3.0))
    ends_x = r.trajectories[:, -1, 0]
    assert np.array_equal(r.intersects, (r.trajectories[..., 0] >= 6.0).any(axis=1))
    assert r.intersects[ends_x > 6.0].all() and (~r.intersects).any()
    assert r.best == -1 or r.trajectories[r.best, :, 0].max() < 6.0


# ----------------------------------------------------------------------------- free water
@pytest.mark.parametrize("name", PRESETS)
def test_free_water_heads_for_the_target(name):
    cfg = cfg_of(name)
    dw = DynamicWindow(cfg, HULL)
    grid = np.zeros((256, 256), bool)
    grid[5, :] = True                             # far outside every search area
    p = np.array([12.8, 12.8])
    step = 2 * cfg.accel_max_mps2 * dw.t_accel / (cfg.accel_steps - 1)
    v_lim = cfg.offset_factor * 0.2
    starts = [(0.0, 0.0, ang) for ang in np.radians(np.arange(0, 360, 15))]
    for ang0 in np.radians([0, 70, 200, 315]):    # moving starts, target within 45 deg
        for rel in np.radians([-45, -20, 0, 10, 30, 45]):
            starts.append((0.1 * math.cos(ang0), 0.1 * math.sin(ang0), ang0 + rel))
    for vx, vy, phi in starts:
        d = np.array([math.cos(phi), math.sin(phi)])
        r = ev(dw, grid, position=p, velocity=(vx, vy), target=p + 10.0 * d)
        assert r.best >= 0
        assert not r.intersects.any() and r.admissible.sum() == r.in_window.sum()
        assert angle_deg(r.command, d) < 15.0, (vx, vy, math.degrees(phi))
        # as fast as the window allows (offset_factor * v_d), within one grid step
        fastest = r.speed[r.in_window].max()
        assert fastest >= v_lim - step - 1e-12
        assert fastest - step - 1e-12 <= r.speed[r.best] <= v_lim + 1e-12
        assert np.hypot(*r.command) == pytest.approx(r.speed[r.best] / cfg.offset_factor)


# ----------------------------------------------------------------------------- eq. 6.16
def test_wall_ahead_fast_candidates_excluded():
    cfg = pinned()
    dw = DynamicWindow(cfg, HULL)
    grid = np.zeros((120, 120), bool)
    grid[60, :] = True                            # wall at x = 6.0 .. 6.1
    blocked = inflate_disk(grid, HULL + 0.05)
    p = (5.0, 6.0)                                # 1 m from the wall
    r = ev(dw, grid, blocked, position=p, velocity=(0.1, 0.0), target=(9.0, 6.0))
    v = r.velocities
    # the fastest candidates toward the wall (their extensions end within 0.1 m of the
    # inflated wall, or beyond it)
    fast = r.in_window & (v[:, 0] >= 0.14 - 1e-9)
    assert fast.sum() >= 5
    assert np.isin(r.reason[fast], (REASON_CLEARANCE, REASON_INTERSECTS)).all()
    assert (r.reason == REASON_CLEARANCE).any()   # eq. 6.16 bites before an intersection
    # braking (slowing toward the wall, stopping) and turning candidates stay in
    away = r.in_window & (v[:, 0] <= 0.08 + 1e-9)
    assert away.sum() >= 20 and (away & (np.abs(v[:, 1]) >= 0.06)).sum() >= 6
    assert r.admissible[away].all()
    assert r.best >= 0 and r.velocities[r.best, 0] < 0.1
    # eq. 6.16 as printed, from the result's own distances
    lim = np.sqrt(2 * np.maximum(r.dist, 0) * cfg.brake_mps2)
    expect = (np.abs(v[:, 0]) <= lim + 1e-9) & (np.abs(v[:, 1]) <= lim + 1e-9)
    assert np.array_equal(r.safe_speed, expect)


def test_reason_codes():
    assert REASON_NAMES[REASON_OK] == "ok" and len(REASON_NAMES) == 5
    assert (REASON_OK, REASON_WINDOW, REASON_CLEARANCE, REASON_INTERSECTS) == (0, 1, 2, 3)
    dw = DynamicWindow(pinned(), HULL)
    grid = np.zeros((120, 120), bool)
    grid[60, :] = True
    r = ev(dw, grid, inflate_disk(grid, HULL), position=(5.0, 6.0), velocity=(0.12, 0.0),
           target=(9.0, 6.0))
    assert r.reason.dtype == np.int8
    expect = np.where(~r.in_window, 1, np.where(~r.safe_speed, 2, np.where(r.intersects, 3, 0)))
    assert np.array_equal(r.reason, expect)
    assert np.array_equal(r.admissible, r.reason == 0)
    assert set(np.unique(r.reason)) >= {0, 1}


# ----------------------------------------------------------------------------- the window
@pytest.mark.parametrize("name", PRESETS)
def test_window_holds_for_every_admissible_candidate(name):
    cfg = cfg_of(name)
    dw = DynamicWindow(cfg, HULL)
    rng = np.random.default_rng(3)
    grid = random_layout(rng, 100)
    grid[40:60, 40:60] = False
    seen_outside = False
    for _ in range(30):
        ang = rng.uniform(-math.pi, math.pi)
        v0 = rng.uniform(0, 0.3) * np.array([math.cos(ang), math.sin(ang)])
        v_d = rng.uniform(0.05, 0.3)
        r = ev(dw, grid, position=(5.0, 5.0), velocity=v0, target=(8.0, 7.0), v_d=v_d)
        a = np.hypot(r.accelerations[:, 0], r.accelerations[:, 1])
        s = np.hypot(r.velocities[:, 0], r.velocities[:, 1])
        ok = (a <= cfg.accel_max_mps2 + 1e-12) & (s <= cfg.offset_factor * v_d + 1e-9)
        assert np.array_equal(r.in_window, ok)
        assert np.all(a[r.admissible] <= cfg.accel_max_mps2 + 1e-12)
        assert np.all(s[r.admissible] <= cfg.offset_factor * v_d + 1e-9)
        seen_outside |= bool((~r.in_window).any())
        if r.best >= 0:
            assert np.hypot(*r.command) <= v_d + 1e-9
    assert seen_outside


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name", PRESETS)
def test_presets_shapes_and_determinism(name):
    cfg = cfg_of(name)
    grid = np.zeros((256, 256), bool)
    grid[150, 60:200] = True
    grid[120:124, 110:114] = True
    kw = dict(position=(12.5, 12.0), velocity=(0.1, 0.05), target=(16.0, 12.5))
    r1 = ev(DynamicWindow(cfg, HULL), grid, inflate_disk(grid, 0.1), **kw)
    r2 = ev(DynamicWindow(cfg, HULL), grid, inflate_disk(grid, 0.1), **kw)
    n = len(DynamicWindow(cfg, HULL).candidates(kw["velocity"], cfg.offset_factor * 0.2))
    assert n > len(candidate_accelerations(cfg))  # the grid plus the window-edge candidates
    t = 1 + r1.n_accel + r1.n_const + r1.n_ext
    assert r1.trajectories.shape == (n, t, 2)
    for f in ("accelerations", "velocities"):
        assert getattr(r1, f).shape == (n, 2)
    for f in ("d_v", "d_t", "dist", "heading_deg", "speed", "beta", "score", "in_window",
              "safe_speed", "intersects", "admissible", "reason", "dist_moving", "total"):
        assert getattr(r1, f).shape == (n,), f
    for k, v in r1.terms.items():
        assert v.shape == (n,), k
    assert r1.command.shape == (2,)
    assert r1.admissible.dtype == np.bool_
    for f in dataclasses.fields(DWResult):
        a, b = getattr(r1, f.name), getattr(r2, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        elif isinstance(a, dict):  # terms (arrays) and weights (floats) per critic
            assert list(a) == list(b), f.name
            for k in a:
                assert np.array_equal(a[k], b[k]), (f.name, k)
        elif isinstance(a, float) and math.isnan(a):  # fallback clearances: not computed
            assert math.isnan(b), f.name
        else:
            assert a == b, f.name
    assert np.all(r1.trajectories[:, 0] == np.array(kw["position"]))
    assert np.all(r1.d_v >= r1.d_t - 1e-12)       # fewer quadrants never get nearer


# ----------------------------------------------------------------------------- head-on
@pytest.mark.parametrize("name", PRESETS)
def test_head_on_wall_gives_no_admissible_candidate(name):
    cfg = cfg_of(name)
    dw = DynamicWindow(cfg, HULL)
    v0 = cfg.offset_factor * 0.2                  # cruising at the window's speed limit
    stop = v0 * v0 / (2 * cfg.accel_max_mps2)     # the shortest stop any candidate makes
    p = np.array([5.01, 6.0])
    edge_ix = max(int(p[0] / RES) + 1, int(math.floor((p[0] + 0.5 * stop) / RES)))
    assert edge_ix * RES - p[0] < stop            # the inflated wall is inside the stop
    grid = np.zeros((120, 120), bool)
    grid[edge_ix + 3:edge_ix + 5, :] = True       # a wall across the whole map ...
    blocked = inflate_disk(grid, 0.305)           # ... inflated by about the hull radius
    assert blocked[edge_ix, 60] and not blocked[edge_ix - 1, 60]
    assert not blocked[int(p[0] / RES), int(p[1] / RES)]
    r = ev(dw, grid, blocked, position=p, velocity=(v0, 0.0), target=(9.0, 6.0))
    assert r.intersects.all() or not r.admissible.any()
    assert not r.admissible.any()
    assert r.best == -1
    assert np.array_equal(r.command, np.zeros(2))
    assert r.chosen_trajectory() is None
    assert np.all(np.isneginf(r.score))


def test_bad_inputs():
    dw = DynamicWindow(pinned(), HULL)
    g = np.zeros((20, 20), bool)
    with pytest.raises(ValueError):
        ev(dw, g, np.zeros((10, 10), bool), position=(1, 1), target=(2, 2))
    with pytest.raises(ValueError):
        ev(dw, g, position=(1, 1, 0), target=(2, 2))
    with pytest.raises(ValueError):
        ev(dw, g, position=(float("nan"), 1), target=(2, 2))
    with pytest.raises(ValueError):
        dw.evaluate(position=(1, 1), velocity=(0, 0), target=(2, 2), desired_speed=0.2,
                    obstacles=g, resolution=0.0, origin=(0, 0))


def test_edge_candidates_reach_the_window_speed():
    # without them the grid's velocity step caps the cruise speed below offset_factor * v_d
    cfg = cfg_of("simulations")
    dw = DynamicWindow(cfg, HULL)
    v_lim = cfg.offset_factor * 0.2
    v0 = (0.142, 0.0)
    acc = dw.candidates(v0, v_lim)
    v_end = np.asarray(v0) + acc * dw.t_accel
    speeds = np.hypot(v_end[:, 0], v_end[:, 1])
    grid_only = np.asarray(v0) + candidate_accelerations(cfg) * dw.t_accel
    grid_speeds = np.hypot(grid_only[:, 0], grid_only[:, 1])
    along = np.abs(np.arctan2(grid_only[:, 1], grid_only[:, 0])) < np.radians(5)
    assert grid_speeds[along & (grid_speeds <= v_lim + 1e-9)].max() < v_lim - 0.01
    straight = np.abs(np.arctan2(v_end[:, 1], v_end[:, 0])) < 1e-9
    assert np.isclose(speeds[straight], v_lim).any()
    assert np.all(np.hypot(acc[:, 0], acc[:, 1]) <= cfg.accel_max_mps2 + 1e-12)
    off = dataclasses.replace(cfg, edge_candidates=0)
    assert len(DynamicWindow(off, HULL).candidates(v0, v_lim)) == len(candidate_accelerations(off))
