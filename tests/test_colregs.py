"""COLREGS encounter classification (console/gnc/colregs.py, docs/colregs.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.gnc.colregs import (
    ACTIONS,
    ENCOUNTER_TYPES,
    ColregsConfig,
    Encounter,
    EncounterTracker,
    classify,
    cpa,
)

NORTH = (0.2, 0.0)  # own vessel making 0.2 m/s along world x ("north")


def polar(r: float, bearing_deg: float, course: float = 0.0) -> np.ndarray:
    """A point at range r and relative bearing (0 ahead, +90 starboard) from the origin."""
    a = course + math.radians(bearing_deg)
    return np.array([r * math.cos(a), r * math.sin(a)])


def collision_velocity(own_vel, tgt_pos, closing: float) -> np.ndarray:
    """Target velocity that keeps a constant bearing and closes at ``closing`` m/s."""
    u = np.asarray(tgt_pos, float) / np.linalg.norm(tgt_pos)
    return np.asarray(own_vel, float) - closing * u


# ------------------------------------------------------------------------------ CPA
def test_cpa_head_on_offset():
    dcpa, tcpa = cpa((0, 0), (1, 0), (10, 2), (-1, 0))
    assert tcpa == pytest.approx(5.0)
    assert dcpa == pytest.approx(2.0)


def test_cpa_perpendicular_collision():
    dcpa, tcpa = cpa((0, 0), (0.2, 0), (5, 5), (0, -0.2))
    assert tcpa == pytest.approx(25.0)
    assert dcpa == pytest.approx(0.0, abs=1e-12)


def test_cpa_past_and_no_relative_motion():
    dcpa, tcpa = cpa((0, 0), (0.2, 0), (-3, 1), (-0.1, 0))   # target astern, opening
    assert tcpa < 0
    assert dcpa == pytest.approx(1.0)
    dcpa, tcpa = cpa((1, 1), (0.3, 0.1), (4, 5), (0.3, 0.1))  # same velocity
    assert tcpa == 0.0
    assert dcpa == pytest.approx(5.0)


def test_cpa_general_case_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(20):
        po, vo, pt, vt = (rng.uniform(-5, 5, 2) for _ in range(4))
        dcpa, tcpa = cpa(po, vo, pt, vt)
        ts = np.linspace(tcpa - 5, tcpa + 5, 20001)
        d = np.linalg.norm((pt - po)[None] + (vt - vo)[None] * ts[:, None], axis=1)
        assert d.min() >= dcpa - 1e-9
        assert ts[np.argmin(d)] == pytest.approx(tcpa, abs=1e-3)


# ------------------------------------------------------------------------------ types
def test_head_on():
    e = classify((0, 0), NORTH, 0.0, (8.0, 0.1), (-0.2, 0.0))
    assert e.type == "head_on"
    assert e.action == "starboard"
    assert e.tcpa_s == pytest.approx(20.0)
    assert e.dcpa_m == pytest.approx(0.1)
    assert e.range_m == pytest.approx(math.hypot(8.0, 0.1))
    assert abs(e.bearing_deg) < 1.0
    assert abs(abs(e.course_diff_deg) - 180.0) < 1e-6


def test_crossing_from_starboard_is_give_way():
    p = polar(5.0, 50.0)
    e = classify((0, 0), NORTH, 0.0, p, collision_velocity(NORTH, p, 0.25))
    assert e.type == "crossing_give_way"
    assert e.action == "starboard"
    assert e.bearing_deg == pytest.approx(50.0)
    assert e.dcpa_m == pytest.approx(0.0, abs=1e-9)
    assert e.tcpa_s == pytest.approx(20.0)


def test_crossing_from_port_is_stand_on():
    p = polar(5.0, -50.0)
    e = classify((0, 0), NORTH, 0.0, p, collision_velocity(NORTH, p, 0.25))
    assert e.type == "crossing_stand_on"
    assert e.action == "keep"
    assert e.bearing_deg == pytest.approx(-50.0)


def test_overtaking_a_slower_vessel_ahead():
    e = classify((0, 0), NORTH, 0.0, (3.0, 0.3), (0.05, 0.0))
    assert e.type == "overtaking"
    assert e.action == "clear"
    assert abs(e.aspect_deg) > 112.5


def test_being_overtaken():
    e = classify((0, 0), (0.08, 0.0), 0.0, (-3.0, -0.8), (0.2, 0.0))
    assert e.type == "overtaken"
    assert e.action == "keep"
    assert e.bearing_deg < -112.5


def test_overtaking_sector_is_22_5_deg_abaft_the_beam():
    # the own vessel closes on a target from a given aspect (seen from the target)
    for aspect, kind in ((-115.0, "overtaking"), (115.0, "overtaking"),
                         (-110.0, "crossing_give_way"), (110.0, "crossing_stand_on")):
        tgt_course = 0.5
        p_own_from_tgt = polar(4.0, aspect, tgt_course)
        vt = 0.1 * np.array([math.cos(tgt_course), math.sin(tgt_course)])
        tgt_pos = -p_own_from_tgt                # own at the origin
        vo = vt + 0.2 * tgt_pos / np.linalg.norm(tgt_pos)  # closing straight on
        e = classify((0, 0), vo, 0.0, tgt_pos, vt)
        assert e.aspect_deg == pytest.approx(aspect, abs=1e-6)
        assert e.type == kind, (aspect, e)


def test_none_cases():
    # far: TCPA beyond the horizon
    assert classify((0, 0), NORTH, 0.0, (20.0, 0.0), (-0.2, 0.0)).type == "none"
    # passes wide: DCPA above the threshold
    assert classify((0, 0), NORTH, 0.0, (8.0, 2.0), (-0.2, 0.0)).type == "none"
    # opening: CPA in the past
    e = classify((0, 0), NORTH, 0.0, (-2.0, 0.5), (-0.2, 0.0))
    assert e.type == "none" and e.tcpa_s < 0
    # a target not making way has no aspect: an obstacle (rule 8), not an encounter
    e = classify((0, 0), NORTH, 0.0, (3.0, 0.0), (0.0, 0.0))
    assert e.type == "none" and math.isnan(e.aspect_deg)


def test_thresholds_are_configurable():
    cfg = ColregsConfig(horizon_s=60.0, dcpa_max_m=3.0)
    assert classify((0, 0), NORTH, 0.0, (20.0, 0.0), (-0.2, 0.0), cfg).type == "head_on"
    assert classify((0, 0), NORTH, 0.0, (8.0, 2.0), (-0.2, 0.0), cfg).type == "head_on"  # 14 deg
    assert classify((0, 0), NORTH, 0.0, (8.0, 2.5), (-0.2, 0.0), cfg).type == "crossing_give_way"
    narrow = ColregsConfig(head_on_bearing_deg=1.0)
    e = classify((0, 0), NORTH, 0.0, (8.0, 0.5), (-0.2, 0.0), narrow)
    assert e.type == "crossing_give_way"  # 3.6 deg to starboard: no longer "nearly ahead"


def test_bearing_convention_on_another_course():
    # own vessel making way east (psi = +90 deg): starboard is south (world -x)
    own_v = (0.0, 0.2)
    e = classify((0, 0), own_v, 0.0, (-5.0, 5.0), (0.2, 0.0))
    assert e.bearing_deg == pytest.approx(45.0)
    assert e.type == "crossing_give_way"
    assert e.course_diff_deg == pytest.approx(-90.0)


def test_course_over_ground_versus_heading():
    # the Saucer holds psi = 0 while moving east: its course, not its heading, counts
    e = classify((0, 0), (0.0, 0.2), 0.0, (0.1, 6.0), (0.0, -0.2))
    assert e.type == "head_on"
    e = classify((0, 0), (0.0, 0.2), 0.0, (0.1, 6.0), (0.0, -0.2), ColregsConfig(use_course=False))
    assert e.type == "crossing_give_way"  # heading north: the target is on the starboard beam
    # at rest the heading is the reference
    e = classify((0, 0), (0.0, 0.0), math.pi / 2, (0.1, 4.0), (0.0, -0.2))
    assert e.type == "head_on"
    assert e.bearing_deg == pytest.approx(-math.degrees(math.atan2(0.1, 4.0)), abs=1e-6)


def test_encounter_dataclass():
    assert set(ACTIONS) == set(ENCOUNTER_TYPES)
    e = Encounter("crossing_stand_on", 7, -40.0, 0.2, 12.0, 4.0)
    assert e.action == "keep" and e.active and e.target_id == 7
    d = Encounter("none").as_dict()
    assert d["type"] == "none" and d["action"] == "none" and d["dcpa_m"] is None
    with pytest.raises(ValueError):
        Encounter("crossing")


def test_config_validation():
    with pytest.raises(ValueError):
        ColregsConfig(horizon_s=0.0)
    with pytest.raises(ValueError):
        ColregsConfig(overtaking_half_sector_deg=95.0)
    with pytest.raises(ValueError):
        ColregsConfig(horizon_s=60.0, release_horizon_s=45.0)


# ------------------------------------------------------------------------------ tracker
def _approach(bearing_deg: float, noise_deg: float, seed: int = 0, steps: int = 60,
              closing: float = 0.2, r0: float = 5.0, dt: float = 0.2):
    """Own vessel north at 0.2 m/s; a target on a collision course at a constant bearing,
    its observed position jittered in bearing by +-noise_deg. Yields (t, own, tgt, vel)."""
    rng = np.random.default_rng(seed)
    own_v = np.array(NORTH)
    u = polar(1.0, bearing_deg)
    tgt_v = own_v - closing * u
    for k in range(steps):
        t = k * dt
        own = own_v * t
        r = r0 - closing * t
        jitter = rng.uniform(-noise_deg, noise_deg)
        tgt = own + polar(r, bearing_deg + jitter)
        yield t, own, tgt, tgt_v


@pytest.mark.parametrize("boundary", [112.5, 15.0])
def test_tracker_does_not_flicker_on_a_sector_boundary(boundary):
    cfg = ColregsConfig()
    trk = EncounterTracker(cfg)
    raw_types, kept = set(), []
    for t, own, tgt, vel in _approach(boundary, 2.0):
        if boundary == 15.0:  # a head-on target: reciprocal course, jittered across +-15 deg
            vel = np.array([-0.2, 0.0])
            tgt = np.array([tgt[0], tgt[1]])
        raw_types.add(classify(own, NORTH, 0.0, tgt, vel, cfg).type)
        kept.append(trk.update(t, own, NORTH, 0.0, [("a", tgt, vel)])["a"].type)
    assert len(raw_types - {"none"}) >= 2, raw_types   # the raw classification flickers
    runs = [k for i, k in enumerate(kept) if i == 0 or kept[i - 1] != k]
    assert runs in (["none", runs[-1]], [runs[0]]) and runs[-1] != "none", runs  # the tracker does not


def test_tracker_keeps_type_through_own_manoeuvre_and_releases_after_cpa():
    trk = EncounterTracker()
    dt = 0.2
    own = np.array([0.0, 0.0])
    tgt = np.array([8.0, 0.1])
    tv = np.array([-0.2, 0.0])
    kinds = []
    for k in range(300):
        t = k * dt
        # own vessel: north, then a bold turn to starboard at t = 10 s, back north at 30 s
        ov = np.array([0.2, 0.0]) if t < 10 or t >= 30 else 0.2 * np.array([math.cos(0.8), math.sin(0.8)])
        e = trk.update(t, own, ov, 0.0, [(1, tgt, tv)])[1]
        raw = classify(own, ov, 0.0, tgt, tv)
        kinds.append((t, e.type, raw.type, e.tcpa_s))
        own = own + ov * dt
        tgt = tgt + tv * dt
    on = [k for k in kinds if k[1] == "head_on"]
    assert on[0][0] == 0.0
    # during the turn the raw geometry is no longer head-on, the kept encounter is
    assert any(k[2] != "head_on" for k in kinds if 10 <= k[0] < 15 and k[1] == "head_on")
    # it ends once the CPA is past (TCPA < -pass_margin_s) and stays ended
    end = max(k[0] for k in on)
    after = [k for k in kinds if k[0] > end]
    assert after and all(k[1] == "none" for k in after)
    assert after[0][3] < -ColregsConfig().pass_margin_s
    assert e.since_s is None


def test_tracker_reclassifies_when_the_target_turns():
    trk = EncounterTracker()
    own_v = np.array(NORTH)
    e = trk.update(0.0, (0, 0), own_v, 0.0, [("x", (8.0, 0.1), (-0.2, 0.0))])["x"]
    assert e.type == "head_on" and e.since_s == 0.0
    # small course change (20 deg): kept, even though it would classify differently now
    v20 = 0.2 * np.array([-math.cos(math.radians(20)), -math.sin(math.radians(20))])
    e = trk.update(1.0, (0.2, 0), own_v, 0.0, [("x", (7.8, 0.1), v20)])["x"]
    assert e.type == "head_on" and e.since_s == 0.0
    # the target turns onto a crossing course from starboard (collision course): new encounter
    p = np.array([6.0, 2.0])
    v = collision_velocity(own_v, p - (0.4, 0.0), 0.25)
    e = trk.update(2.0, (0.4, 0), own_v, 0.0, [("x", p, v)])["x"]
    assert e.type == "crossing_give_way" and e.since_s == 2.0


def test_tracker_several_targets_and_forgetting():
    trk = EncounterTracker(ColregsConfig(forget_s=1.0))
    out = trk.update(0.0, (0, 0), NORTH, 0.0, [(1, (8.0, 0.1), (-0.2, 0.0)),
                                               (2, (3.0, 0.2), (0.05, 0.0)),
                                               (3, (3.0, 4.0), (0.0, 0.0))])
    assert {k: e.type for k, e in out.items()} == {1: "head_on", 2: "overtaking", 3: "none"}
    assert trk.active == {1: "head_on", 2: "overtaking"}
    trk.update(0.5, (0.1, 0), NORTH, 0.0, [(1, (7.8, 0.1), (-0.2, 0.0))])
    assert 2 in trk.active                       # not seen for 0.5 s: kept
    trk.update(2.0, (0.4, 0), NORTH, 0.0, [(1, (7.4, 0.1), (-0.2, 0.0))])
    assert trk.active == {1: "head_on"}          # not seen for 2 s: dropped
    trk.reset()
    assert trk.active == {}


def test_tracker_slow_pass_abeam_does_not_drop_and_re_enter():
    # overtaking at 0.05 m/s relative with noisy own velocity: TCPA hovers about 0 abeam
    rng = np.random.default_rng(1)
    trk = EncounterTracker()
    own = np.array([0.0, 0.0])
    tgt = np.array([1.2, 1.0])
    tv = np.array([0.05, 0.0])
    kept, raw = [], []
    for k in range(1000):
        t = k * 0.2
        ov = np.array([0.1 + rng.uniform(-0.015, 0.015), rng.uniform(-0.01, 0.01)])
        kept.append(trk.update(t, own, ov, 0.0, [(0, tgt, tv)])[0].type)
        raw.append(classify(own, ov, 0.0, tgt, tv).type)
        own = own + ov * 0.2
        tgt = tgt + tv * 0.2
    flips = sum(a != b for a, b in zip(raw, raw[1:]))
    assert flips > 4                                   # raw: in and out around the CPA
    runs = [k for i, k in enumerate(kept) if i == 0 or kept[i - 1] != k]
    assert runs == ["overtaking", "none"], runs        # kept: one encounter, then clear
