"""Actuation realism and disturbances in the simulator (issue 19 item 4): the thesis' guidance
lag, thruster reversal dead time, rate limit and command drop-outs; a Fossen-style current,
a drift force and seeded gusts from the scenario's ``[disturbance]``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from console.clocks import SimClock
from console.config import Config, VesselConfig, apply_profile
from console.missions.scenario import Disturbance, ScenarioError, scenario_from_dict
from sim.backend import SimBackend
from sim.vessel import VesselModel, VesselState

OPEN = {"name": "act", "time_limit_s": 60.0, "map": {"builtin": "mclab"},
        "start": {"pose": [5.0, 3.0, 0.0]}, "goal": {"position": [12.0, 3.0]}}


def _backend(vessel: VesselConfig | None = None, disturbance: dict | None = None, seed: int = 0):
    d = dict(OPEN)
    if disturbance:
        d["disturbance"] = disturbance
    sc = scenario_from_dict(d)
    cfg = sc.config if vessel is None else sc.config.replace(vessel=vessel)
    clock = SimClock()
    return SimBackend(sc, cfg, clock, seed=seed), clock


# ------------------------------------------------------------------ disturbances
def test_with_no_thrust_the_vessel_drifts_with_the_current():
    m = VesselModel(VesselConfig())
    st = VesselState(np.array([0.0, 0.0, 0.7]), np.zeros(3), np.zeros(3))
    cur = (0.05, -0.03)
    for _ in range(int(120 / 0.01)):
        st = m.step(st, np.zeros(3), 0.01, current=cur)
    c, s = math.cos(st.eta[2]), math.sin(st.eta[2])
    ground = np.array([c * st.nu[0] - s * st.nu[1], s * st.nu[0] + c * st.nu[1]])
    assert np.allclose(ground, cur, atol=1e-3), ground  # Fossen: it moves with the water
    # and without the current it stays where it is
    st0 = VesselState(np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.allclose(m.step(st0, np.zeros(3), 0.01).nu, 0.0)


def test_drift_force_gives_the_speed_where_damping_balances_it():
    vc = VesselConfig()
    b, clock = _backend(disturbance={"drift_force_n": [0.4, 0.0]})
    clock.sleep_until(200.0)
    b.read()
    u = b.state.nu[0]
    d, c = vc.linear_damping[0], vc.quadratic_damping[0]
    assert d * u + c * u * abs(u) == pytest.approx(0.4, rel=0.02), u


def test_gusts_are_seeded_and_have_the_stated_spread():
    dist = {"gust_std_n": 0.5, "gust_tau_s": 2.0}
    a, ca = _backend(disturbance=dist, seed=3)
    b, cb = _backend(disturbance=dist, seed=3)
    c, cc = _backend(disturbance=dist, seed=4)
    g = []
    for k in range(1, 1501):  # 300 s in 0.2 s reads (about 150 correlation times)
        for be, cl in ((a, ca), (b, cb)) if k > 50 else ((a, ca), (b, cb), (c, cc)):
            cl.sleep_until(0.2 * k)
            be.read()
        g.append(a._gust.copy())
        assert np.array_equal(a._gust, b._gust)
        if k == 50:
            assert not np.array_equal(a.state.eta, c.state.eta)  # another seed, other gusts
    assert np.array_equal(a.state.eta, b.state.eta)
    sd = np.std(np.array(g), axis=0)
    assert np.all((sd > 0.4) & (sd < 0.6)), sd


def test_disturbance_table_is_checked():
    sc = scenario_from_dict({**OPEN, "disturbance": {"current_mps": [0.02, 0.0]}})
    assert sc.disturbance == Disturbance(current_mps=(0.02, 0.0))
    for bad, msg in (({"current_mps": [5.0, 0.0]}, "current_mps"),
                     ({"gust_tau_s": 0.0}, "gust_tau_s"),
                     ({"wind": 1.0}, "unknown key")):
        with pytest.raises(ScenarioError, match=msg):
            scenario_from_dict({**OPEN, "disturbance": bad})


@pytest.mark.slow
def test_missions_hold_up_in_a_cross_current_in_both_profiles():
    from console.apps.runner import run_scenario
    from console.missions.scenario import load_scenario

    for profile in ("default", "thesis"):
        base = load_scenario("thesis-7.3-static", profile=profile)
        sc = dataclasses.replace(base, disturbance=Disturbance(current_mps=(0.0, 0.03),
                                                               gust_std_n=0.05))
        r = run_scenario(sc, seed=1).report
        assert r["reached_goal"] and not r["collided"], (profile, r["outcome"])


# ------------------------------------------------------------------ actuation
def test_a_reversing_thruster_gives_no_thrust_for_the_dead_time():
    b, clock = _backend(dataclasses.replace(VesselConfig(), thruster_reversal_s=0.3))
    b.command(np.array([1.0, 0.0, 0.0]))
    clock.sleep_until(1.0)
    b.read()
    assert b._f_act[0] == 1.0
    b.command(np.array([-1.0, 0.0, 0.0]))
    clock.sleep_until(1.25)
    b.read()
    assert b._f_act[0] == 0.0  # reversing
    clock.sleep_until(1.35)
    b.read()
    assert b._f_act[0] == -1.0
    # a command that keeps its sign is applied at once
    b.command(np.array([-2.0, 0.0, 0.0]))
    clock.sleep_until(1.36)
    b.read()
    assert b._f_act[0] == -2.0


def test_rate_limit_and_dropouts():
    b, clock = _backend(dataclasses.replace(VesselConfig(), thruster_rate_n_per_s=2.0))
    b.command(np.array([2.0, 0.0, 0.0]))
    clock.sleep_until(0.5)
    b.read()
    assert b._f_act[0] == pytest.approx(1.0, abs=0.011)  # 2 N/s for 0.5 s
    lost, clock = _backend(dataclasses.replace(VesselConfig(), command_dropout_prob=1.0))
    lost.command(np.array([2.0, 0.0, 0.0]))
    assert np.array_equal(lost.f_cmd, np.zeros(3))  # every frame lost
    half, clock = _backend(dataclasses.replace(VesselConfig(), command_dropout_prob=0.5), seed=9)
    kept = 0
    for k in range(400):
        half.command(np.array([float(k + 1), 0.0, 0.0]))
        kept += half.f_cmd[0] == k + 1
    assert 150 < kept < 250, kept


def test_thesis_profile_guidance_lag_delays_the_first_move():
    from console.apps.runner import run_scenario

    def first_move(cfg: Config) -> float:
        sc = scenario_from_dict({**OPEN, "time_limit_s": 6.0})
        res = run_scenario(dataclasses.replace(sc, config=cfg), seed=0)
        t = np.array(res.trace_rows)
        moving = np.hypot(t[:, 4], t[:, 5]) > 0.005
        return float(t[np.argmax(moving), 0])

    ours = first_move(Config())
    lag = first_move(Config().replace(loop=dataclasses.replace(
        Config().loop, guidance_latency_s=0.56)))
    assert lag - ours >= 0.35, (ours, lag)  # 0.56 s, seen at the 0.2 s trace ticks
    th = apply_profile("thesis")
    assert th.loop.guidance_latency_s == pytest.approx(0.56)
    assert th.vessel.thruster_reversal_s > 0 and Config().vessel.thruster_reversal_s == 0
