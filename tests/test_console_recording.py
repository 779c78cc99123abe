"""The console's Record toggle (issue #9, item 1): runtime, REST API and what the file holds.

The runtime runs the simulator as fast as it can (speed 0) in its own thread, as in
``usv-console serve``; the recordings go to a temporary folder the server chose.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

pytest.importorskip("mcap")
from fastapi.testclient import TestClient  # noqa: E402

from console.api.app import create_app  # noqa: E402
from console.recording.reader import McapLog  # noqa: E402
from console.recording.store import NAME_RE, RecordingStore, RecordingStoreError  # noqa: E402
from console.live.runtime import CommandError, ConsoleRuntime  # noqa: E402


@pytest.fixture
def rt(tmp_path):
    r = ConsoleRuntime("open-water", speed=0, recordings=tmp_path / "rec")
    r.start()
    yield r
    r.shutdown()


def _run_for(rt, dt: float) -> None:
    t1 = rt.snapshot().t + dt
    rt.wait_for(lambda s: s.t >= t1, timeout=60.0)


def test_record_toggle_writes_a_log_that_starts_at_zero(rt, tmp_path):
    _run_for(rt, 3.0)
    st = rt.start_recording()
    assert st["on"] and NAME_RE.match(st["name"]) and st["folder"] == str(tmp_path / "rec")
    with pytest.raises(CommandError, match="already recording"):
        rt.start_recording()
    t0 = st["since_t"]
    assert t0 >= 3.0
    oid = rt.add_obstacle(kind="circle", center=(14.0, 1.0), radius=0.3, virtual=True)
    rt.patch_dw({"alpha": 0.2})
    _run_for(rt, 6.0)
    # the live count of the writer: a process (USV_RECORDER_WRITER=process) counts once it
    # runs, ~0.5 s of wall time, and a fast loop may run the 6 s in less (paused meanwhile)
    rt.set_paused(True)
    mid = rt.wait_for(lambda s: s.recording["messages"] > 0, timeout=30.0).recording
    rt.set_paused(False)
    assert mid["on"] and mid["messages"] > 0
    rt.remove_obstacle(oid)
    _run_for(rt, 0.5)
    out = rt.stop_recording()
    assert not out["on"] and out["last"]["name"] == st["name"] and out["last"]["dropped"] == 0
    with pytest.raises(CommandError, match="not recording"):
        rt.stop_recording()
    path = tmp_path / "rec" / st["name"]
    log = McapLog(path)
    n = log.topics
    for topic in ("/scan", "/pose/mocap", "/pose/fused", "/pose/truth", "/cmd/thrust",
                  "/cmd/velocity", "/dw", "/map", "/events", "/fusion"):
        assert n[topic] > 0, (topic, n)
    assert n["/cmd/thrust"] >= 5 * n["/cmd/velocity"] > 0
    assert out["last"]["messages"] == sum(n.values())
    # time 0 in the file is the console's t0: a 6.5 s recording, not a 9.5 s one
    t_thrust = log.times("/cmd/thrust")
    assert 6.0 <= log.t_end <= 8.0, log.t_end
    # ... and it starts on a guidance tick: the file's ticks are on a re-simulation's grid
    assert t_thrust[0] == 0.0 and log.times("/cmd/velocity")[0] == 0.0
    tv = np.asarray(log.times("/cmd/velocity"))
    on_grid = np.abs(tv / 0.2 - np.round(tv / 0.2)) < 1e-6
    np.testing.assert_allclose(np.diff(tv[on_grid]), 0.2, atol=1e-6)
    # the virtual obstacle's add and remove each ran one guidance tick at once (issue 24)
    assert (~on_grid).sum() <= 2, tv[~on_grid]
    # t0: when the loop attached the recorder, just after the request
    assert log.run["console"] is True and t0 <= log.run["t0_s"] < t0 + 1.0
    assert len(log.run["mission"]) == 1 and log.run["start_pose"] is not None
    # the rebuilt scenario starts where the recording did, on the console's mission
    sc = log.scenario()
    np.testing.assert_allclose(sc.start, log.run["start_pose"])
    np.testing.assert_allclose(sc.waypoints, log.run["mission"])
    assert [o.name for o in sc.obstacles] == [o.name for o in rt.scenario.obstacles]
    # re-simulation compares tick by tick (the stack starts afresh at the recorded pose)
    from console.recording.replay import resimulate

    res = resimulate(log)
    assert res.summary["compared"] >= 0.9 * n["/cmd/velocity"], res.summary
    # operator commands and the toggle itself are events, at file times
    ev = log.events()
    msgs = [e["message"] for e in ev]
    kinds = [e["kind"] for e in ev]
    assert msgs[0].startswith("recording started") and msgs[-1].startswith("recording stopped")
    assert any(m.startswith(f"obstacle {oid} added: virtual circle") for m in msgs), msgs
    assert any(m.startswith(f"obstacle {oid} removed") for m in msgs), msgs
    assert any("DW parameters changed: alpha=0.2" in m for m in msgs), msgs
    assert kinds.count("operator") >= 3
    assert all(0.0 <= e["t"] <= log.t_end + 1e-6 for e in ev)
    # no event from before the recording (the mission set at t = 0) was copied in
    assert "mission" not in kinds


def test_a_reset_ends_the_recording(rt, tmp_path):
    _run_for(rt, 1.0)
    name = rt.start_recording()["name"]
    _run_for(rt, 1.0)
    rt.reset()
    deadline = time.monotonic() + 10.0
    while rt.recording_status()["on"] and time.monotonic() < deadline:
        time.sleep(0.05)
    st = rt.recording_status()
    assert not st["on"] and st["last"]["name"] == name and "restarted" in st["last"]["why"]
    assert McapLog(tmp_path / "rec" / name).topics["/scan"] > 0
    assert "recording" in rt.snapshot().message


def test_api_record_list_download(rt, tmp_path):
    with TestClient(create_app(rt)) as c:
        assert c.get("/api/recording").json()["on"] is False
        assert c.get("/api/recordings").json() == []
        r = c.post("/api/recording", json={"on": True})
        assert r.status_code == 200, r.text
        name = r.json()["name"]
        assert c.post("/api/recording", json={"on": True}).status_code == 409
        for bad in ({"on": "yes"}, {"on": 1}, {}, {"on": True, "path": "/tmp/x.mcap"}):
            assert c.post("/api/recording", json=bad).status_code == 422, bad
        (row,) = c.get("/api/recordings").json()
        assert row["name"] == name and row["active"] and row["url"] == f"/api/recordings/{name}"
        assert c.get(row["url"]).status_code == 409  # still being written
        assert c.get("/api/state").json()["recording"]["on"] is True
        _run_for(rt, 2.0)
        # the live count of the writer (a process: it counts once it runs)
        rt.wait_for(lambda s: s.recording["messages"] > 0, timeout=30.0)
        r = c.post("/api/recording", json={"on": False})
        assert r.status_code == 200 and r.json()["last"]["name"] == name
        assert c.post("/api/recording", json={"on": False}).status_code == 409
        f = c.get(f"/api/recordings/{name}")
        assert f.status_code == 200 and f.content[:8] == b"\x89MCAP0\r\n"
        assert f.headers["content-disposition"].endswith(f'"{name}"')
        assert len(f.content) == (tmp_path / "rec" / name).stat().st_size
        # only names of the folder's own recordings, never a path
        (tmp_path / "secret.mcap").write_bytes(b"x")
        for bad in ("..%2Fsecret.mcap", "secret.mcap", "%2E%2E", name.replace(".mcap", ".txt"),
                    "20991231-000000-nope.mcap"):
            assert c.get(f"/api/recordings/{bad}").status_code == 404, bad


def test_store_names_and_refusals(tmp_path):
    store = RecordingStore(tmp_path / "a" / "b")
    p1 = store.new_path("Thesis 7.5.1: crossing!", now=0.0)
    assert p1.parent.is_dir() and NAME_RE.match(p1.name) and "thesis-7.5.1-crossing" in p1.name
    p1.write_bytes(b"")
    p2 = store.new_path("Thesis 7.5.1: crossing!", now=0.0)
    assert p2 != p1 and NAME_RE.match(p2.name)
    (store.folder / "link.mcap").symlink_to(p1)
    assert [d["name"] for d in store.list()] == [p1.name]
    for bad in ("link.mcap", "../x.mcap", p2.name, "", 5):
        with pytest.raises(RecordingStoreError):
            store.path_of(bad)  # type: ignore[arg-type]
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(RecordingStoreError, match="cannot make"):
        RecordingStore(blocked / "sub").new_path("x")


@contextlib.contextmanager
def _console(scenario: str, folder):
    """A running console runtime (as fast as possible) recording into ``folder``."""
    rt = ConsoleRuntime(scenario, speed=0, recordings=folder)
    rt.start()
    try:
        yield rt
    finally:
        rt.shutdown()


def test_moving_obstacles_of_a_console_recording_are_where_they_were_at_t0(tmp_path):
    with _console("thesis-7.5.1-crossing", tmp_path) as rt:
        _run_for(rt, 3.0)
        name = rt.start_recording()["name"]
        _run_for(rt, 1.0)
        rt.stop_recording()
        log = McapLog(tmp_path / name)
        t0 = log.run["t0_s"]
        live = [o for o in rt.scenario.obstacles if o.moving]
        rebuilt = [o for o in log.scenario().obstacles if o.moving]
    assert live and len(rebuilt) == len(live)
    for a, b in zip(live, rebuilt):
        for t in (0.0, 0.5, 10.0):
            np.testing.assert_allclose(b.position(t), a.position(t0 + t), atol=1e-9)


def test_operator_commands_are_recorded_and_replayed(tmp_path):
    """Goal, virtual obstacle and DW change made during a recording are in ``/commands``
    with the tick they took effect before; re-simulation and the console replay apply them
    again at those ticks."""
    from console.live.replay import replay_runtime
    from console.recording.replay import resimulate

    with _console("open-water", tmp_path) as rt:
        _run_for(rt, 2.0)
        name = rt.start_recording()["name"]
        _run_for(rt, 3.0)
        rt.set_paused(True)  # the three commands land before one tick
        rt.set_goal(12.0, 4.5)
        oid = rt.add_obstacle(kind="circle", center=(8.0, 3.6), radius=0.3, virtual=True)
        rt.patch_dw({"alpha": 0.2})
        rt.set_paused(False)
        _run_for(rt, 8.0)
        rt.stop_recording()
    log = McapLog(tmp_path / name)
    every = log.commands()
    # every command kind is recorded (console/runtime/commands.py); pause is a timeline control that
    # replay and re-simulation do not apply again
    assert [c["kind"] for c in every] == ["pause", "mission", "obstacle_add", "dw", "pause"]
    assert [c["args"] for c in every if c["kind"] == "pause"] == [{"paused": True},
                                                                  {"paused": False}]
    cmds = [c for c in every if c["kind"] != "pause"]
    # all five took effect before one tick: the unpause too, since the timeline runs on only
    # once it is queued (session 12's flake: set_paused(False) restarted the clock first, and
    # a loop that woke in between ticked before it; console/live/runtime.py _enqueue)
    assert len({c["tick"] for c in every}) == 1 and cmds[0]["tick"] > 100
    assert cmds[0]["args"]["waypoints"] == [[12.0, 4.5]] and cmds[1]["args"]["id"] == oid
    assert cmds[2]["args"] == {"changes": {"alpha": 0.2}}
    t_cmd = cmds[0]["tick"] * 0.02
    # re-simulation: the mission changes at the same tick, the route is re-planned
    res = resimulate(log)
    assert res.summary["operator_commands"] == {"dw": 1, "mission": 1, "obstacle_add": 1,
                                                "pause": 2}
    missions = [e for e in res.events if e["kind"] == "mission"]
    assert len(missions) == 2 and missions[1]["t"] == pytest.approx(t_cmd, abs=1e-6)
    assert "(12.00, 4.50)" in missions[1]["message"]
    assert res.summary["agreement"]["mode"] >= 0.9, res.summary
    # the stack starts afresh but follows the recorded route until the new goal
    before = [tk for tk in res.ticks if 0.5 <= tk["t"] < t_cmd]
    same = [tk["dv"] < 1e-3 for tk in before]
    assert before and sum(same) >= 0.8 * len(same), [(tk["t"], tk["dv"]) for tk in before]
    # the console replay applies them too
    rp = replay_runtime(log, speed=0)
    try:
        rp.start()
        s = rp.wait_for(lambda s: s.paused, timeout=60)
        np.testing.assert_allclose(s.goal, [12.0, 4.5])
        assert any(o.source == "operator" and o.kind == "circle" for o in s.obstacles)
        assert rp.config.dw.alpha == pytest.approx(0.2)
        assert any("replayed from the recording: mission" in e.message for e in s.events)
    finally:
        rp.shutdown()


def test_given_route_is_checked_and_followed():
    from console.config import config_from_dict
    from console.gnc.stack import GNCStack, Mode
    from console.missions.scenario import load_scenario

    sc = load_scenario("open-water")
    st = GNCStack(config_from_dict({}), sc.prior_map)
    for bad in (np.zeros((1, 2)), np.array([[0.0, 0.0], [np.nan, 1.0]])):
        with pytest.raises(ValueError, match="given route"):
            st.set_mission(sc.waypoints, 0.0, route=bad)
    st.set_mission(sc.waypoints, 0.0, route=np.array([[2.0, 3.2], [6.0, 3.2], [20.0, 3.2]]))
    assert st.mode == Mode.WAITING and st.route is None
    st._take_route(0.2, st._given_route)
    assert st.mode == Mode.FOLLOWING and st.route.length_m == pytest.approx(18.0)
    assert st.events[-1].message.startswith("plan (given route): 3 nodes, 18.00 m")


def test_fast_message_path_writes_what_mcap_writes(tmp_path):
    """Recorder's own message writer (writer._FastMessages, issue 24 item 2) against
    mcap-python's add_message: the same messages, statistics, chunks and message indexes,
    over many chunk boundaries and out-of-order times."""
    from mcap.reader import make_reader

    from console.config import Config
    from console.recording.writer import CHANNELS, Recorder

    rng = np.random.default_rng(3)
    topics = [c.topic for c in CHANNELS]
    msgs = [(topics[int(rng.integers(len(topics)))], int(ns), bytes(rng.integers(32, 127, k, np.uint8)))
            for ns, k in zip(np.sort(rng.integers(0, 10**10, 3000)) + rng.integers(0, 10**7, 3000),
                             rng.integers(1, 900, 3000))]
    files = {}
    for fast in (True, False):
        rec = Recorder(tmp_path / f"{fast}.mcap", Config(), chunk_size=8192, writer="thread")
        rec.fast_messages = fast
        rec.flush_s = 1e9          # no time-based chunk ends: the two files chunk alike
        rec.start(defer_header=True)
        assert (rec._fast is not None) == fast
        rec._header_due = False    # no wall-clock metadata: nothing differs but the path
        for topic, ns, data in msgs:
            rec._raw(topic, ns, data)
        rec.close()
        with open(rec.path, "rb") as f:
            r = make_reader(f)
            s = r.get_summary()
            got = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                   for _s, c, m in r.iter_messages(log_time_order=False)]
            files[fast] = (s.statistics, s.chunk_indexes, got)
    (s1, c1, m1), (s0, c0, m0) = files[True], files[False]
    assert s1 == s0 and s1.message_count == len(msgs) and s1.chunk_count > 20
    assert [(c.message_start_time, c.message_end_time, c.chunk_start_offset, c.uncompressed_size,
             c.message_index_offsets) for c in c1] == \
           [(c.message_start_time, c.message_end_time, c.chunk_start_offset, c.uncompressed_size,
             c.message_index_offsets) for c in c0]
    assert m1 == m0 and len(m1) == len(msgs)
    assert (tmp_path / "True.mcap").read_bytes() == (tmp_path / "False.mcap").read_bytes()
