"""Replay of recorded runs (issue #9, item 2): the log reader, the LogBackend, open-loop
re-simulation, and the console on a log with its timeline (seek, pause, end of log)."""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
import pytest
from _helpers import free_port as _free_port

from console.config import config_from_dict
from console.recording.reader import LogError, McapLog
from console.runtime.loop import SimClock
from console.live.replay import replay_runtime
from console.recording.replay import LogBackend, ReplayStreams, _fill_gaps, resimulate
from console.apps.runner import run_scenario
from console.live.runtime import CommandError
from console.missions.scenario import load_scenario

SCENARIO = "thesis-7.5.1-crossing"
T_LIMIT = 42.0  # the box crosses at ~32 s: the DW has to act before the cut


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    sc = dataclasses.replace(load_scenario(SCENARIO), time_limit_s=T_LIMIT)
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    res = run_scenario(sc, seed=3, record=path)
    assert res.report["record"]["dropped"] == 0
    return path, res.report, sc


@pytest.fixture(scope="module")
def log(recorded):
    return McapLog(recorded[0])


# ------------------------------------------------------------------------------ the reader
def test_log_reads_every_stream(log, recorded):
    _, rep, sc = recorded
    counts = log.topics
    for topic, n in rep["record"]["messages"].items():
        assert counts[topic] == n, topic
    t, p = log.poses("/pose/mocap")
    assert p.shape == (len(t), 3) and np.all(np.diff(t) > 0)
    tt, tp = log.poses("/pose/truth")
    assert abs(tp[-1, 0] - rep["final_pose"][0]) < 1e-4 and abs(tp[-1, 2] - rep["final_pose"][2]) < 1e-4
    st, ranges = log.scans()
    assert ranges.shape == (len(st), sc.config.lidar.beams)
    assert np.isinf(ranges).any() and not (ranges == 0).any()  # 0 in the file = no return
    assert log.config().to_dict() == sc.config.to_dict()
    again = log.scenario()
    assert again.name == SCENARIO and again.time_limit_s == T_LIMIT and again.seed == 3
    np.testing.assert_array_equal(again.prior_map.data, sc.prior_map.data)
    v = log.table("/cmd/velocity")
    assert v["velocity_xy"].shape == (len(v["t"]), 2) and v["los.cross_track_m"].dtype == float
    assert set(v["mode"]) >= {"waiting", "following"}
    m = log.final_map()
    assert m.data.shape == sc.prior_map.shape and (m.data == 100).any()
    assert [p.points.shape[1] for p in log.paths() if len(p.points)] and log.events()[0]["kind"] == "mission"


def test_log_errors(tmp_path):
    with pytest.raises(LogError, match="no such recording"):
        McapLog(tmp_path / "nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not a readable MCAP"):
        McapLog(bad)


def _handmade_log(path, messages: dict[str, list[bytes]]):
    """An MCAP with a valid ``/config`` and the given raw payloads per topic."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("usv.Raw", "jsonschema", b"{}")
        topics = {"/config": [json.dumps({"config": {}, "run": {"scenario": "x"}}).encode()]}
        topics.update(messages)
        for topic, payloads in topics.items():
            cid = w.register_channel(topic, "json", sid)
            for i, data in enumerate(payloads):
                w.add_message(cid, log_time=i, data=data, publish_time=i)
        w.finish()
    return McapLog(path)


def test_log_errors_for_malformed_payloads_in_a_readable_file(tmp_path):
    """A payload that is not JSON, not an object, or JSON of the wrong shape is a LogError
    naming the topic, never a bare json/KeyError/TypeError (found by the fuzz in session 2)."""
    log = _handmade_log(tmp_path / "a.mcap", {"/pose/fused": [b"\xff\xfe{"]})
    with pytest.raises(LogError, match="/pose/fused.*not JSON"):
        log.poses("/pose/fused")
    log = _handmade_log(tmp_path / "b.mcap", {"/events": [b"[1, 2]"]})
    with pytest.raises(LogError, match="not an object"):
        log.events()
    log = _handmade_log(tmp_path / "c.mcap", {"/pose/fused": [b'{"pose": 5}'],
                                              "/map": [b'{"column_count": "x"}'],
                                              "/scan": [b'{"ranges": [1, "a"]}']})
    for access in (lambda: log.poses("/pose/fused"), log.maps, log.scans):
        with pytest.raises(LogError, match="malformed message"):
            access()
    assert log.events() == []  # an absent topic is empty, not an error


# ------------------------------------------------------------------------------ backend
def test_log_backend_delivers_each_sample_once(log):
    clock = SimClock()
    be = LogBackend(log, clock)
    n = {"scan": 0, "pose": 0, "slam": 0}
    k = 0
    while clock.now() <= be.t_end + 1e-9:
        f = be.read()
        n["scan"] += f.scan_new
        n["pose"] += f.pose_new and np.all(np.isfinite(f.pose))
        n["slam"] += f.slam_new and f.slam_pose is not None
        if f.scan_new:
            assert f.scan_t <= f.t + 1e-6 and f.scan.ranges.shape == (360,)
        be.command(np.array([0.1 * k, 0.0, -0.1]))
        k += 1
        clock.sleep_until(k * 0.02)
    assert n["scan"] == log.topics["/scan"]
    assert n["pose"] == log.topics["/pose/mocap"]
    assert n["slam"] == log.topics["/pose/slam"]
    assert len(be.thrust_log) == k and be.thrust_log[3][1][0] == pytest.approx(0.3)
    assert be.state is not None and be.state.eta.shape == (3,)


def test_gap_filling_on_the_sample_grid():
    ns = np.array([0, 20, 80, 100], dtype=np.int64) * 1_000_000  # 50 Hz, 40 and 60 ms missing
    t, v = _fill_gaps(ns, ["a", "b", "c", "d"], 0.02, 0, 140_000_000, None)
    assert (t // 1_000_000).tolist() == [0, 20, 40, 60, 80, 100, 120, 140]
    assert v == ["a", "b", None, None, "c", "d", None, None]
    # a stream that starts late: the missing first slots are filled from t = 0
    t, v = _fill_gaps(np.array([200_000_000]), ["x"], 0.1, 0, 200_000_000, None)
    assert (t // 1_000_000).tolist() == [0, 100, 200] and v == [None, None, "x"]


def test_streams_keep_gaps_only_for_simulator_logs(log):
    assert ReplayStreams(log).gaps == "nan"
    assert ReplayStreams(log, gaps="skip").gaps == "skip"
    with pytest.raises(ValueError):
        ReplayStreams(log, gaps="maybe")


# ------------------------------------------------------------------------------ re-simulation
def test_resim_same_config_gives_the_live_decisions(log):
    res = resimulate(log)
    s = res.summary
    assert s["identical"], s
    assert s["compared"] == s["recorded_ticks"] == log.topics["/cmd/velocity"]
    assert s["agreement"] == {"decision": 1.0, "mode": 1.0, "source": 1.0, "dw_choice": 1.0}
    assert s["velocity_cmd_diff_mps"]["max"] <= 2e-6  # the file keeps 6 decimals
    assert s["thrust_max_diff_n"] is not None and s["thrust_max_diff_n"] <= 1e-5
    assert s["events"]["resim"] == s["events"]["recorded"] and s["replans"]["resim"] == s["replans"]["recorded"]
    assert s["same_config"]
    dw_ticks = [t for t in res.ticks if t["source"] == "dw"]
    assert len(dw_ticks) == log.topics["/dw"] > 50
    assert all(t["dw_best"] == t["rec_dw_best"] and t["match"] for t in dw_ticks)
    json.dumps(res.to_dict())  # JSON-able


def test_resim_other_config_summarises_the_differences(log):
    cfg = config_from_dict({"dw": {"alpha": 0.7, "gamma": 20.0}}, log.config())
    res = resimulate(log, cfg)
    s = res.summary
    assert not s["identical"] and not s["same_config"]
    assert 0.0 < s["agreement"]["dw_choice"] < 1.0
    assert s["first_divergence_s"] is not None and "DW choice" in s["first_divergence"]
    assert s["velocity_cmd_diff_mps"]["max"] > 1e-3
    # open loop: the vessel is where it was, so before the DW had to act nothing differs
    assert s["first_divergence_s"] > 1.0
    assert all(t["match"] for t in res.ticks if t["t"] < s["first_divergence_s"])


def test_replay_cli_resim(recorded, tmp_path, capsys):
    from console.cli import main

    out = tmp_path / "cmp.json"
    assert main(["replay", str(recorded[0]), "--resim", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["summary"]["identical"] and len(doc["ticks"]) == doc["summary"]["ticks"]
    assert "identical decisions" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "missing.mcap"), "--resim"]) == 2


# ------------------------------------------------------------------------------ console replay
def _cmd_at(log: McapLog, t: float) -> np.ndarray:
    """The recorded velocity command of the last guidance tick at or before ``t``."""
    best = None
    for ns, m in log.messages("/cmd/velocity"):
        if ns * 1e-9 <= t + 1e-9:
            best = m
    return np.array(best["velocity_xy"], dtype=float)


def test_console_replay_seek_is_deterministic(log):
    rt = replay_runtime(log, speed=0)
    try:
        assert rt.backend_name == "replay" and rt.replay_end == pytest.approx(T_LIMIT)
        assert rt.seek(36.0) == 36.0
        s = rt.snapshot()
        assert s.t == pytest.approx(36.0) and s.mode == "following"
        np.testing.assert_allclose(s.velocity_cmd, _cmd_at(log, 36.0), atol=2e-6)
        assert s.truth_pose is not None and s.dw_best >= 0
        # back in time: restart at 0 and run up to there
        rt.seek(12.0)
        s = rt.snapshot()
        assert s.t == pytest.approx(12.0)
        np.testing.assert_allclose(s.velocity_cmd, _cmd_at(log, 12.0), atol=2e-6)
        assert rt.seek(1e6) == pytest.approx(T_LIMIT)  # clamped to the log's end
        with pytest.raises(CommandError):
            rt.seek(-1.0)
        with pytest.raises(CommandError):
            rt.seek(float("nan"))
        with pytest.raises(CommandError, match="keeps its backend"):
            rt.set_backend("sim")
        with pytest.raises(CommandError, match="keeps its scenario"):
            rt.load_scenario("open-water")
    finally:
        rt.shutdown()


def test_console_replay_plays_to_the_end_and_pauses(log):
    rt = replay_runtime(log, speed=0)
    rt.seek(T_LIMIT - 3.0)
    rt.start()
    try:
        s = rt.wait_for(lambda s: s.paused, timeout=30.0)
        assert s.t >= T_LIMIT - 0.05 and rt.error is None
        np.testing.assert_allclose(s.velocity_cmd, _cmd_at(log, s.t), atol=2e-6)
        rt.seek(5.0)  # seek while paused: stays paused, at 5 s
        s = rt.wait_for(lambda s: abs(s.t - 5.0) < 0.03, timeout=30.0)
        assert s.paused
    finally:
        rt.shutdown()


def test_api_seek(log):
    from fastapi.testclient import TestClient

    from console.api.app import create_app

    rt = replay_runtime(log, speed=0)
    try:
        with TestClient(create_app(rt)) as c:
            r = c.post("/api/seek", json={"t": 3.0})
            assert r.status_code == 200 and r.json() == {"t": 3.0}
            assert rt.snapshot().t == pytest.approx(3.0)
            assert c.post("/api/seek", json={"t": -2.0}).status_code == 422
            assert c.post("/api/seek", json={"t": "3"}).status_code == 422
            assert c.post("/api/seek", json={}).status_code == 422
    finally:
        rt.shutdown()


def test_api_seek_on_the_simulator_is_bounded():
    """A simulator seek re-runs the loop in its own thread: t beyond the scenario's time limit
    is clamped to it, so one request cannot keep the loop busy for ever."""
    from fastapi.testclient import TestClient

    from console.api.app import create_app
    from console.live.runtime import ConsoleRuntime

    sc = dataclasses.replace(load_scenario("open-water"), time_limit_s=4.0)
    rt = ConsoleRuntime(sc, speed=0)
    rt.start()
    rt.set_paused(True)  # paused stays paused after a seek: the snapshot shows where it went
    try:
        with TestClient(create_app(rt)) as c:
            t0 = time.monotonic()
            r = c.post("/api/seek", json={"t": 1e300})
            assert r.status_code == 200 and r.json() == {"t": 4.0}
            deadline = time.monotonic() + 30.0
            while rt.snapshot().t < 4.0 - 1e-6 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert rt.snapshot().t == pytest.approx(4.0, abs=0.05)
            assert time.monotonic() - t0 < 30.0
    finally:
        rt.shutdown()




def test_viewer_timeline_only_in_replay(log):
    import viser

    from console.web.scene import ConsoleView

    rt = replay_runtime(log, speed=0)
    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        view = ConsoleView(rt, server)
        h = view.handles
        assert "timeline" in h and "play" in h
        # read-only (issue 17): no mission, thruster or scenario controls, a note instead
        assert "read_only" in h and "read-only" in h["read_only"].content
        for key in ("click_mode", "start_mission", "stop", "resume", "scenario", "backend"):
            assert key not in h, key
        assert view.handle_click((5.0, 3.0, 5.0), (0.0, 0.0, -1.0)) is None
        assert "read-only" in view.message
        assert h["timeline"].max == pytest.approx(round(T_LIMIT, 1))
        h["timeline"].value = 8.0  # as if dragged: the callback seeks
        view._cmd_seek(h)
        assert rt.snapshot().t == pytest.approx(8.0)
        view.redraw(force=True)
        view._held = lambda key: False  # type: ignore[method-assign]
        view._sync_panel(h, rt.snapshot())
        assert h["timeline"].value == pytest.approx(8.0)
        assert h["play"].label == "pause"
        view._cmd_play(h)  # pause
        assert rt.snapshot().paused and h["play"].label == "play"
    finally:
        server.stop()
        rt.shutdown()
    # the live console has no timeline
    from console.live.runtime import ConsoleRuntime

    rt2 = ConsoleRuntime("open-water", speed=0)
    server2 = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        v2 = ConsoleView(rt2, server2)
        assert "timeline" not in v2.handles and "play" not in v2.handles
        assert "read_only" not in v2.handles
        assert all(k in v2.handles for k in ("click_mode", "stop", "resume", "scenario"))
    finally:
        server2.stop()
        rt2.shutdown()


def test_sim_console_seek_replays_the_scenario():
    """Seek on the simulator console: the same run up to t (deterministic under the seed)."""
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=0, seed=2)
    try:
        rt.seek(4.0)
        a = rt.snapshot()
        rt.seek(1.0)
        rt.seek(4.0)
        b = rt.snapshot()
        assert a.t == b.t == pytest.approx(4.0)
        np.testing.assert_array_equal(a.pose, b.pose)
        assert not math.isnan(a.pose[0])
    finally:
        rt.shutdown()
    time.sleep(0)  # nothing left running
