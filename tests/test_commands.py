"""Typed operator commands (console/runtime/commands.py): one shape from the API to the loop, the
recording, the console replay and re-simulation."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mcap")

import console.live.replay as live_replay  # noqa: E402
import console.recording.replay as replay_mod  # noqa: E402
import console.live.runtime as runtime_mod  # noqa: E402
from console.runtime import commands as C  # noqa: E402
from console.gnc.grid import OccupancyGrid  # noqa: E402
from console.recording.reader import McapLog  # noqa: E402
from console.live.runtime import CommandError, ConsoleRuntime  # noqa: E402
from console.missions.maps import mclab  # noqa: E402
from console.gnc.mission import items_of  # noqa: E402


def _examples() -> list[C.Command]:
    g = OccupancyGrid(np.zeros((30, 20), dtype=np.int8), 0.1, (0.0, 0.0))
    g.data[5:9, 3:4] = 100
    return [
        C.SetMission(((12.0, 4.5), (20.0, 3.2)), 0.3), C.SetMission(((5.0, 1.0),)),
        C.AddObstacle(id=7, kind="circle", center=(8.0, 3.6), radius=0.3, at_s=4.2),
        C.AddObstacle(id=8, kind="box", center=(9.0, 2.0), size=(0.5, 0.4), heading_rad=0.3,
                      velocity=(0.05, -0.02), virtual=False, name="buoy"),
        C.RemoveObstacle(7), C.Stop(), C.Resume(), C.Pause(True), C.SetSpeed(5.0),
        C.PatchDW((("alpha", 0.2), ("gamma", 0.1))), C.UploadMap(g), C.SwitchBackend("sim"),
        C.LoadScenario("open-water"), C.Seek(12.5), C.Reset(),
        C.SetMission(((6.0, 2.0), (9.0, 3.0)), None, items_of(
            [{"kind": "waypoint", "xy": [6.0, 2.0], "speed_mps": 0.3},
             {"kind": "station_keep", "xy": [9.0, 3.0], "duration_s": 20.0},
             {"kind": "heading", "heading_rad": 1.5}, {"kind": "wait"}])),
        C.MissionControl("skip", 2), C.MissionControl("pause"), C.Teleop((0.1, -0.05), 5.0, "body"),
        C.SetZones(({"kind": "keep_out", "polygon": [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0]]},
                    {"kind": "speed_limit", "polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0]],
                     "speed_mps": 0.1, "name": "slow"})),
    ]


def test_every_command_kind_has_an_example_and_round_trips():
    ex = _examples()
    assert {type(c) for c in ex} == set(C.COMMAND_TYPES)
    for c in ex:
        d = c.to_dict()
        assert d["kind"] == c.KIND and isinstance(d["args"], dict)
        back = C.from_dict(d)
        if isinstance(c, C.UploadMap):
            assert np.array_equal(back.grid.data, c.grid.data)
            assert back.grid.resolution == c.grid.resolution and back.grid.origin == c.grid.origin
        else:
            assert back == c, (c, back)


@pytest.mark.parametrize("bad", [
    None, [], {"kind": "mission"}, {"kind": "warp", "args": {}},
    {"kind": "mission", "args": {"waypoints": "x"}}, {"kind": "obstacle_add", "args": {}},
    {"kind": "stop", "args": {"now": True}}, {"kind": "dw", "args": {"changes": [1]}},
    {"kind": "mission", "args": {"waypoints": [[1, 2]], "items": [{"kind": "fly"}]}},
    {"kind": "mission_control", "args": {}},
    {"kind": "map", "args": {"shape": [1 << 20, 1 << 20], "resolution": 0.1,
                             "origin": [0, 0], "data_zlib_b64": ""}},
])
def test_a_bad_recorded_command_is_a_clear_error(bad):
    with pytest.raises(CommandError):
        C.from_dict(bad)


def test_sequence_numbers_and_the_last_applied_in_the_snapshot():
    rt = ConsoleRuntime("open-water", speed=0)  # not started: commands apply at once
    try:
        s1 = rt.submit(C.SetMission(((12.0, 4.5),)))
        s2 = rt.submit(C.Stop())
        assert s2 == s1 + 1 and rt.snapshot().applied_seq == s2
        assert rt.command_outcome(s1) == "applied" and rt.command_outcome(99) is None
        with pytest.raises(CommandError, match="outside the map"):
            rt.submit(C.SetMission(((500.0, 4.5),)))
        assert rt.snapshot().applied_seq == s2  # a refusal in the caller's thread: no number
    finally:
        rt.shutdown()


def test_stop_is_not_undone_by_a_command_queued_before_it():
    """POST /api/goal then POST /api/stop: the goal's queued apply used to clear the STOP at
    the loop's next drain. Sequence numbers order them: only what is sent after the STOP
    goes on from it."""
    rt = ConsoleRuntime("open-water", speed=0)
    rt.start()
    try:
        rt.wait_for(lambda s: s.pose is not None, timeout=60)
        for i in range(20):
            rt.set_paused(True)  # the goal is still queued when the STOP arrives
            rt.set_goal(12.0 + 0.1 * i, 4.5)
            rt.stop()
            rt.set_paused(False)
            last = rt._seq_given
            s = rt.wait_for(lambda s: s.applied_seq >= last, timeout=60)
            assert s.stopped, i
            rt.resume()
            rt.wait_for(lambda s: not s.stopped, timeout=60)
        # a goal sent after the STOP does go on
        rt.stop()
        rt.set_goal(10.0, 3.0)
        last = rt._seq_given
        assert not rt.wait_for(lambda s: s.applied_seq >= last, timeout=60).stopped
    finally:
        rt.shutdown()


def test_a_recorded_session_with_every_command_kind_replays_through_the_same_apply(
        tmp_path, monkeypatch):
    applied: list[tuple[str, str]] = []
    original = C.apply

    def spy(cmd, target, seq=0):
        applied.append((cmd.KIND, type(target).__name__))
        return original(cmd, target, seq)

    monkeypatch.setattr(runtime_mod, "apply", spy)
    monkeypatch.setattr(replay_mod, "apply", spy)
    rt = ConsoleRuntime("open-water", speed=0, recordings=tmp_path / "rec")
    rt.start()
    try:
        rt.wait_for(lambda s: s.t > 2.0, timeout=60)
        name = rt.start_recording()["name"]
        rt.wait_for(lambda s: s.recording.get("on") and s.t > 3.0, timeout=60)
        rt.set_paused(True)
        rt.set_goal(12.0, 4.5)
        oid = rt.add_obstacle(kind="circle", center=(8.0, 1.2), radius=0.3, virtual=True)
        rt.add_obstacle(kind="box", center=(14.0, 5.5), size=(0.4, 0.4), virtual=True)
        rt.patch_dw({"alpha": 0.2})
        rt.stop()
        rt.resume()
        rt.remove_obstacle(oid)
        g = mclab()
        rt.set_map(g)
        rt.set_speed(2.0)
        rt.set_speed(0)
        rt.set_paused(False)
        t1 = rt.snapshot().t + 4.0
        rt.wait_for(lambda s: s.t > t1, timeout=60)
        rt.stop_recording()
    finally:
        rt.shutdown()
    live = {k for k, target in applied if target == "ConsoleRuntime"}
    kinds = [c["kind"] for c in McapLog(tmp_path / "rec" / name).commands()]
    assert set(kinds) == live - {"reset", "scenario", "seek", "backend"}
    assert {"mission", "obstacle_add", "obstacle_remove", "dw", "stop", "resume", "map",
            "pause", "speed"} <= set(kinds)
    # every recorded command decodes into its type, and both replays apply the replayed ones
    log = McapLog(tmp_path / "rec" / name)
    cmds = [C.from_dict(c) for c in log.commands()]
    replayed = sorted(c.KIND for c in cmds if c.REPLAYED)
    applied.clear()
    res = replay_mod.resimulate(log)
    assert sorted(k for k, t in applied if t == "ResimTarget" and k in replayed) == replayed
    assert res.summary["operator_commands"]["map"] == 1
    applied.clear()
    rp = live_replay.replay_runtime(log, speed=0)
    try:
        rp.start()
        rp.wait_for(lambda s: s.paused, timeout=120)
    finally:
        rp.shutdown()
    assert sorted(k for k, t in applied if t == "_ReplayTarget" and k in replayed) == replayed


def test_a_replay_is_read_only_and_no_obstacle_lands_on_the_vessel(tmp_path):
    """Issue 17: a replay console took goals and obstacles and then showed failsafe stops
    that never happened; an obstacle, virtual or not, could be put on the vessel itself (the
    DW then brakes for ever while the mode says "following"). Both are refused with the
    reason, and nothing changes."""
    from _helpers import sim_loop

    from console.missions.scenario import load_scenario
    from console.recording.writer import Recorder

    sc = load_scenario("open-water")
    loop, _st, be, _clock = sim_loop(sc)
    out = tmp_path / "short.mcap"
    rec = Recorder(out, sc.config, run={"scenario": sc.name, "seed": 0,
                                        "source": str(sc.source), "scenario_raw": sc.raw,
                                        "time_limit_s": sc.time_limit_s}).start()
    for _ in range(150):
        t, g_ms = loop.step()
        rec.record_tick(t, loop, guidance=g_ms is not None, truth=be.state.eta)
    rec.close()
    rp = live_replay.replay_runtime(out, speed=0)
    try:
        before = (rp.snapshot().goal.copy(), len(rp.snapshot().obstacles), rp.dw_config())
        refused = {
            "mission": lambda: rp.set_goal(10.0, 3.0),
            "obstacle_add": lambda: rp.add_obstacle(kind="circle", center=(8.0, 1.2),
                                                    radius=0.3, virtual=True),
            "dw": lambda: rp.patch_dw({"alpha": 0.2}),
            "stop": rp.stop, "resume": rp.resume, "map": lambda: rp.set_map(mclab()),
        }
        for kind, call in refused.items():
            with pytest.raises(CommandError, match=f"a replay is read-only: {kind}"):
                call()
        rp.set_paused(True)  # the timeline's own controls still work
        rp.set_speed(2.0)
        rp.wait_for(lambda s: s.paused and s.speed == 2.0, timeout=30)
        s = rp.snapshot()
        assert (s.goal.tolist(), len(s.obstacles), rp.dw_config()) == \
            (before[0].tolist(), before[1], before[2])
    finally:
        rp.shutdown()
    rt = ConsoleRuntime("open-water", speed=1.0, recordings=tmp_path / "rec")
    rt.start()
    try:
        rt.wait_for(lambda s: s.pose is not None, timeout=60)
        pose = rt.snapshot().pose
        n0 = len(rt.snapshot().obstacles)
        for virtual in (True, False):
            with pytest.raises(CommandError, match="cannot be placed on the vessel"):
                rt.add_obstacle(kind="circle", center=(float(pose[0]) + 0.1, float(pose[1])),
                                radius=0.2, virtual=virtual)
        assert len(rt.snapshot().obstacles) == n0
        rt.add_obstacle(kind="circle", center=(float(pose[0]) + 3.0, float(pose[1])),
                        radius=0.2, virtual=True)  # clear of the hull: taken
    finally:
        rt.shutdown()


def test_the_recording_schema_knows_every_command_kind():
    """``usv.OperatorCommand``'s kind enum lists every kind a console records (it lacked
    pause, speed, map, … and the new mission_control)."""
    from console.recording.writer import SCHEMAS

    kinds = set(SCHEMAS["usv.OperatorCommand"]["properties"]["kind"]["enum"])
    assert kinds == {c.KIND for c in C.COMMAND_TYPES}
