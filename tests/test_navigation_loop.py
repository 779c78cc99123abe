"""Navigation in the closed loop (issue 4): source observers -> fusion -> main observer,
sensor faults from the scenario, dead reckoning and the failsafe stop.

Simulated time, seeded.  The three ``nav-*`` scenarios cross the open MC-lab basin
(2, 3.2) -> (20, 3.2) in about 115 s with a fault in the middle of the run."""

from __future__ import annotations

import numpy as np
import pytest

from console.config import Config, config_from_dict
from console.gnc.estimator import FiniteDifferenceEstimator
from console.gnc.navigation import Navigator
from console.gnc.stack import GNCStack, Mode
from console.gnc.types import SensorFrame
from console.apps.runner import CONTROL_HEADER, run_scenario
from console.missions.scenario import ScenarioError, SensorFaults, load_scenario, scenario_from_dict
from sim.slam_sim import SimulatedSlam, SlamFaults, SlamJump

COL = {k: i for i, k in enumerate(CONTROL_HEADER)}
TICK = 1.0 / Config().loop.control_hz


def _rows(res) -> np.ndarray:
    return np.array(res.control_rows, dtype=float)


@pytest.fixture(scope="module")
def both_lost():
    return run_scenario(load_scenario("nav-both-lost"), seed=1)


# ------------------------------------------------------------------ healthy sources
def test_fused_error_with_both_sources_is_below_either_source_alone():
    res = run_scenario(load_scenario("open-water"), seed=4)
    r = res.report
    assert r["reached_goal"] and not r["collided"]
    pe, se = r["pose_error_m"], r["source_error_m"]
    assert pe["n"] > 4000 and se["mocap"]["n"] > 4000 and se["slam"]["n"] > 800
    # the estimate the controller used, per control tick, against the raw fresh samples
    assert pe["rms"] < se["mocap"]["rms"]
    assert pe["rms"] < se["slam"]["rms"]
    assert pe["max"] < se["mocap"]["max"]
    assert r["source_outages"] == {"mocap": {"count": 0, "seconds": 0.0},
                                   "slam": {"count": 0, "seconds": 0.0}}
    assert r["failsafe_stops"] == 0
    c = _rows(res)
    late = c[:, COL["t"]] > 5.0
    w_slam = c[late, COL["w_slam"]]
    # inverse-variance weights: SLAM (2 cm) is in, but weighs little against mocap (1 mm)
    assert np.all(w_slam > 0.0) and np.all(w_slam < 0.05)
    np.testing.assert_allclose(c[late, COL["w_mocap"]] + w_slam, 1.0, atol=1e-9)


# ------------------------------------------------------------------ mocap freeze
def test_mocap_freeze_mid_run_keeps_the_error_bounded_and_the_mission_completes():
    sc = load_scenario("nav-mocap-freeze")
    assert sc.sensors.mocap_freezes == ((50.0, 60.0),)
    res = run_scenario(sc, seed=1)
    r = res.report
    assert r["reached_goal"] and not r["collided"], r
    assert r["time_s"] > 65.0  # the freeze happened mid-run
    # Bound: 5 cm (a half map cell) on the position the controller used, all run long;
    # measured ≈ 6 mm.  The raw held mocap is off by > 1 m by the end of the freeze.
    assert r["pose_error_m"]["max"] < 0.05
    assert r["source_error_m"]["mocap"]["max"] > 1.0
    assert r["failsafe_stops"] == 0
    out = r["source_outages"]
    assert out["mocap"]["count"] == 1
    assert 10.0 <= out["mocap"]["seconds"] <= 11.6  # frozen window + recover_samples
    assert out["slam"]["count"] == 0
    c = _rows(res)
    t = c[:, COL["t"]]
    during = (t > 50.6) & (t < 60.0)  # past the frozen-window detection (5 updates)
    assert np.all(c[during, COL["w_mocap"]] == 0.0)
    assert np.all(c[during, COL["w_slam"]] == 1.0)
    assert np.all(c[during, COL["valid"]] == 1.0) and not np.any(c[during, COL["dead_reckoning"]])
    back = t > 62.0
    assert np.all(c[back, COL["w_mocap"]] > 0.9)  # mocap taken back in
    kinds = [e["kind"] for e in r["events"]]
    assert "source_out" in kinds and "source_in" in kinds


# ------------------------------------------------------------------ SLAM jump
def test_slam_jump_is_rejected_within_the_fusion_window():
    sc = load_scenario("nav-slam-jump")
    jump = sc.sensors.slam.jumps[0]
    assert jump.at_s == 40.0 and jump.offset == (0.5, 0.0, 0.0)
    res = run_scenario(sc, seed=2)
    r = res.report
    assert r["reached_goal"] and not r["collided"], r
    c = _rows(res)
    t = c[:, COL["t"]]
    window_s = sc.config.fusion.window_samples / sc.config.fusion.rate_hz
    before = (t > 5.0) & (t < 40.0)
    assert np.all(c[before, COL["w_slam"]] > 0.0)
    after = t >= 40.0 + window_s
    assert np.all(c[after, COL["w_slam"]] == 0.0)
    first_zero = t[(t >= 40.0) & (c[:, COL["w_slam"]] == 0.0)][0]
    assert first_zero <= 40.0 + window_s
    e = np.hypot(c[:, COL["est_x"]] - c[:, COL["x"]], c[:, COL["est_y"]] - c[:, COL["y"]])
    assert np.nanmax(e[t >= 39.0]) < 0.01  # the 0.5 m jump never reaches the estimate
    assert r["source_outages"]["slam"]["count"] == 1
    assert r["source_outages"]["mocap"]["count"] == 0
    assert r["source_error_m"]["slam"]["max"] > 0.45
    assert any(e["kind"] == "source_out" and "slam" in e["message"] for e in r["events"])


# ------------------------------------------------------------------ both sources lost
def test_both_sources_lost_motors_stop_within_the_bound(both_lost):
    sc = load_scenario("nav-both-lost")
    nav = sc.config.navigation
    t_loss, t_back = 50.0, 58.0
    assert sc.sensors.mocap_nan == ((t_loss, t_back),)
    assert sc.sensors.slam.dropouts == ((t_loss, t_back),)
    r = both_lost.report
    assert r["failsafe_stops"] == 1
    c = _rows(both_lost)
    t = c[:, COL["t"]]
    fs = c[:, COL["failsafe"]] == 1.0
    t_stop = t[fs][0]
    assert t_loss < t_stop <= t_loss + nav.dead_reckoning_s + TICK + 1e-9
    # from the stop until the mission resumes, every thrust command is zero
    stop_span = (t >= t_stop) & fs
    f = c[:, [COL["f1"], COL["f2"], COL["f3"]]]
    assert np.all(f[stop_span] == 0.0)
    assert np.all(f[(t >= t_loss + nav.dead_reckoning_s + TICK) & (t < t_back)] == 0.0)
    assert np.any(np.abs(f[(t > t_loss) & (t < t_stop)]) > 0.0)  # dead reckoning drove on
    # dead reckoning slowed the vessel before the stop
    dr = (t > t_loss) & (t < t_stop)
    assert np.all(c[dr & (t > t_loss + 0.3), COL["dead_reckoning"]] == 1.0)
    gt = np.array(both_lost.trace_rows)
    speed = np.hypot(gt[:, 4], gt[:, 5])
    v_at = lambda s: float(speed[np.argmin(np.abs(gt[:, 0] - s))])  # noqa: E731
    assert v_at(t_stop - 0.1) < 0.8 * v_at(t_loss)
    stop_event = next(e for e in r["events"] if e["kind"] == "failsafe_stop")
    assert "dead-reckoning bound" in stop_event["message"]


def test_both_sources_lost_no_collision_and_the_mission_resumes(both_lost):
    r = both_lost.report
    assert not r["collided"] and r["min_clearance_m"] > 0.5
    assert r["reached_goal"], r
    c = _rows(both_lost)
    t = c[:, COL["t"]]
    fs = c[:, COL["failsafe"]] == 1.0
    t_resume = t[(t > 58.0) & ~fs][0]
    assert t_resume < 58.0 + 2.0  # recover_samples (1 s) + one guidance tick
    resume = [e for e in r["events"] if e["kind"] == "failsafe_resume"]
    assert len(resume) == 1 and 58.0 < resume[0]["t"] < 60.0
    assert any(e["kind"] == "replan" and "failsafe" in e["message"] for e in r["events"])
    after = t > t_resume + 2.0
    f = c[:, [COL["f1"], COL["f2"], COL["f3"]]]
    assert np.any(np.abs(f[after]) > 0.1)  # driving again
    out = r["source_outages"]
    for n in ("mocap", "slam"):
        assert out[n]["count"] == 1 and 8.0 <= out[n]["seconds"] <= 9.6
    # while valid, the dead-reckoned estimate stayed within a few centimetres
    assert r["pose_error_m"]["max"] < 0.05


# ------------------------------------------------------------------ scenario parsing
def _sc(sensors):
    return scenario_from_dict({
        "name": "s", "map": {"builtin": "mclab"}, "start": {"pose": [2.0, 3.2, 0.0]},
        "goal": {"position": [6.0, 3.2]}, "sensors": sensors,
    })


def test_sensors_table_parses_into_sensor_faults():
    sc = _sc({"mocap_freezes": [[30, 40]], "mocap_nan": [[50.0, 52.0], [10.0, 11.0]],
              "slam": {"enabled": False, "noise_m": 0.05, "noise_rad": 0.02,
                       "drift_mps": [0.01, -0.02], "dropouts": [[1.0, 2.0]],
                       "jumps": [{"at_s": 20.0, "offset": [0.5, 0.0, 0.1]},
                                 {"at_s": 5.0, "offset": [0.0, 0.2, 0.0]}]}})
    s = sc.sensors
    assert s.mocap_freezes == ((30.0, 40.0),)
    assert s.mocap_nan == ((10.0, 11.0), (50.0, 52.0))
    assert s.slam == SlamFaults(False, 0.05, 0.02, (0.01, -0.02), ((1.0, 2.0),),
                                (SlamJump(5.0, (0.0, 0.2, 0.0)), SlamJump(20.0, (0.5, 0.0, 0.1))))
    default = scenario_from_dict({"map": {"builtin": "mclab"}, "start": {"pose": [2.0, 3.2, 0.0]},
                                  "goal": {"position": [6.0, 3.2]}})
    assert default.sensors == SensorFaults() and default.sensors.slam.enabled
    assert default.sensors.slam.noise_m == 0.02 and default.sensors.slam.noise_rad == 0.01


@pytest.mark.parametrize("sensors, key", [
    ({"mocap_freeze": [[1, 2]]}, "sensors.mocap_freeze: unknown key"),
    ({"slam": {"noise": 0.1}}, "sensors.slam.noise: unknown key"),
    ({"slam": {"jumps": [{"at_s": 1.0, "offset": [0, 0, 0], "persistent": True}]}},
     "sensors.slam.jumps[0].persistent: unknown key"),
    ({"slam": {"jumps": [{"at_s": 1.0}]}}, "sensors.slam.jumps[0]: needs at_s and offset"),
    ({"slam": {"jumps": [{"at_s": 1.0, "offset": [0.5, 0.0]}]}}, "sensors.slam.jumps[0].offset"),
    ({"mocap_nan": [[5.0, 2.0]]}, "sensors.mocap_nan[0]: need 0 <= t0 < t1"),
    ({"mocap_freezes": [1.0, 2.0]}, "sensors.mocap_freezes[0]"),
    ({"slam": {"enabled": 1}}, "sensors.slam.enabled"),
    ({"slam": {"drift_mps": [0.1]}}, "sensors.slam.drift_mps"),
    ({"slam": {"noise_m": -0.1}}, "sensors.slam.noise_m: must be >= 0"),
    ({"slam": 3}, "sensors.slam: expected a table"),
])
def test_sensors_table_bad_keys_give_a_clear_error(sensors, key):
    with pytest.raises(ScenarioError) as ei:
        _sc(sensors)
    msg = str(ei.value)
    assert key in msg, msg
    assert "\n" not in msg


def test_builtin_nav_scenarios_load_with_descriptions():
    for name in ("nav-mocap-freeze", "nav-slam-jump", "nav-both-lost"):
        sc = load_scenario(name)
        assert sc.description and sc.sensors != SensorFaults()


# ------------------------------------------------------------------ pieces
def test_simulated_slam_rate_noise_drift_jumps_and_dropouts():
    f = SlamFaults(noise_m=0.0, noise_rad=0.0, drift_mps=(0.01, 0.0),
                   dropouts=((1.0, 1.5),), jumps=(SlamJump(2.0, (0.5, 0.0, 0.1)),))
    s = SimulatedSlam(f, rate_hz=10.0)
    rng = np.random.default_rng(0)
    eta = np.array([1.0, 2.0, 0.0])
    out = [(k * 0.005, s.measure(k * 0.005, eta, rng)) for k in range(int(3.0 / 0.005))]
    samples = [x for _, x in out if x is not None]
    assert len(samples) == 30  # 10 Hz for 3 s
    np.testing.assert_allclose(np.diff([x.t for x in samples]), 0.1, atol=1e-9)
    for x in samples:
        if 1.0 <= x.t < 1.5:
            assert x.pose is None
        else:
            want = eta + [0.01 * x.t, 0.0, 0.0] + ([0.5, 0.0, 0.1] if x.t >= 2.0 else 0.0)
            np.testing.assert_allclose(x.pose, want, atol=1e-12)
    noisy = SimulatedSlam(SlamFaults(), 10.0)
    rng = np.random.default_rng(1)
    p = np.array([noisy.measure(k * 0.1, eta, rng).pose for k in range(2000)])
    assert np.std(p[:, 0]) == pytest.approx(0.02, rel=0.1)
    assert np.std(p[:, 2]) == pytest.approx(0.01, rel=0.1)
    assert SimulatedSlam(SlamFaults(enabled=False)).measure(0.0, eta, rng) is None


def test_estimator_is_selectable_and_failsafe_mode_gives_zero_thrust():
    sc = load_scenario("open-water")
    fd = config_from_dict({"navigation": {"estimator": "finite_difference"}})
    assert isinstance(GNCStack(fd, sc.prior_map).estimator, FiniteDifferenceEstimator)
    st = GNCStack(Config(), sc.prior_map)
    assert isinstance(st.estimator, Navigator) and st.navigator is st.estimator
    assert Mode.FAILSAFE.value == "failsafe"
    snap = st.snapshot()
    assert snap.failsafe_stops == 0 and snap.weights == {}


def test_navigator_dead_reckons_then_fails_safe_and_recovers():
    cfg = Config()
    nv = Navigator(cfg)
    eta = np.array([1.0, 2.0, 0.0])
    rng = np.random.default_rng(0)
    noisy = lambda s: eta + rng.normal(0.0, s, 3)  # noqa: E731  (exact repeats read as frozen)
    dt = 0.02
    k = 0
    e = None
    for k in range(100):  # 2 s of both sources
        e = nv.update_sources(k * dt, noisy(0.001), noisy(0.02) if k % 5 == 0 else None, np.zeros(3))
    assert e.valid and not e.dead_reckoning and e.source == "fused"
    assert set(e.weights) == {"mocap", "slam"} and e.weights["mocap"] > 0.9
    t_last = k * dt
    nan = np.full(3, np.nan)
    seen = []
    for k in range(100, 400):  # 6 s of nothing: NaN mocap, SLAM "no pose"
        e = nv.update_sources(k * dt, nan, nan if k % 5 == 0 else None, np.zeros(3))
        seen.append((k * dt, e.valid, e.dead_reckoning, e.speed_scale))
    first_invalid = next(t for t, v, _, _ in seen if not v)
    assert first_invalid <= t_last + cfg.navigation.dead_reckoning_s + dt + 1e-9
    scales = [s for t, v, d, s in seen if v and d]
    assert scales and scales[-1] == pytest.approx(cfg.navigation.slow_speed_fraction, abs=0.02)
    assert all(a >= b for a, b in zip(scales, scales[1:]))  # falls monotonically
    assert e.failsafe and "dead-reckoning bound" in e.reason
    assert e.health["mocap"]["reason"] == "nan" and e.health["slam"]["reason"] == "nan"
    eta = eta + [0.8, 0.0, 0.0]  # mocap back, farther than reinit_jump_m from the estimate
    first_valid = None
    for k in range(400, 500):
        e = nv.update_sources(k * dt, noisy(0.001), None, np.zeros(3))
        if e.valid and first_valid is None:
            first_valid = e
    assert e.valid and not e.failsafe and e.source == "mocap"
    # the main observer restarts at the fix instead of being pulled over 0.8 m
    np.testing.assert_allclose(first_valid.eta[:2], eta[:2], atol=5e-3)
    np.testing.assert_allclose(e.eta, eta, atol=3e-3)
    assert nv.outages["mocap"]["count"] == 1 and nv.outages["slam"]["count"] == 1


def test_stack_failsafe_zero_thrust_one_count_per_outage_and_resume():
    sc = load_scenario("open-water")
    st = GNCStack(Config(), sc.prior_map)
    st.set_mission(np.array([[10.0, 3.2]]))
    rng = np.random.default_rng(3)
    eta = np.array([2.0, 3.2, 0.0])
    nan = np.full(3, np.nan)

    def tick(k: int, ok: bool) -> np.ndarray:
        t = k * TICK
        m = eta + rng.normal(0.0, 0.001, 3) if ok else nan
        s = (eta + rng.normal(0.0, 0.02, 3) if ok else None) if k % 5 == 0 else None
        fr = SensorFrame(t=t, pose=m, pose_t=t, pose_new=True, slam_pose=s, slam_t=t,
                         slam_new=k % 5 == 0)
        st.estimate(t, fr)
        if k % 10 == 0:
            st.guidance_tick(t)
        return st.control(t)

    for k in range(100):
        tick(k, True)
    assert st.mode == Mode.FOLLOWING
    for k in range(100, 400):
        f = tick(k, False)
    assert st.mode == Mode.FAILSAFE and st.failsafe_stops == 1
    assert np.all(f == 0.0) and st.snapshot().failsafe_stops == 1
    st.set_mission(np.array([[12.0, 3.2]]), 8.0)  # the operator sets a goal meanwhile
    for k in range(400, 450):
        f = tick(k, False)
    assert st.mode == Mode.FAILSAFE and st.failsafe_stops == 1 and np.all(f == 0.0)
    for k in range(450, 600):
        f = tick(k, True)
    assert st.mode == Mode.FOLLOWING and np.any(f != 0.0)
    assert st.snapshot().health["mocap"]["ok"] and st.snapshot().weights["mocap"] > 0.5
    kinds = [e.kind for e in st.events]
    assert kinds.count("failsafe_stop") == 1 and kinds.count("failsafe_resume") == 1
