"""Every run recorded to MCAP (console/recording/writer.py, docs/recording.md)."""

from __future__ import annotations

import base64
import json
import math
import re
import subprocess
import sys
import time
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("mcap")
from _helpers import masked_messages as _masked  # noqa: E402
from _helpers import sim_loop  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from console.runtime.loop import GNCLoop  # noqa: E402
from console.recording.writer import CHANNELS, SCHEMAS, Recorder, RecordingError, yaw_quaternion  # noqa: E402
from console.apps.runner import run_scenario, virtual_source  # noqa: E402
from console.missions.scenario import load_scenario  # noqa: E402

SCENARIO = "thesis-7.2-sim-obstacle"
T_LIMIT = 12.0
SEED = 3
EXPECTED = {c.topic: c.schema for c in CHANNELS}
RUN_ONLY = {"wall_s", "loop_ms", "tick_parts_ms", "realtime_factor", "record"}
"""Report keys that depend on the machine or on the recording itself."""


def _short():
    # our profile: the thesis profile's 0.56 s guidance would change the rates counted here
    return replace(load_scenario(SCENARIO, profile="default"), time_limit_s=T_LIMIT)


def _read(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        chans = {cid: (c.topic, s.schemas[c.schema_id], c.message_encoding)
                 for cid, c in s.channels.items()}
        msgs: dict[str, list] = {c.topic: [] for c in s.channels.values()}
        for _schema, channel, message in r.iter_messages():
            msgs[channel.topic].append((message.log_time, json.loads(message.data)))
        stats = {s.channels[cid].topic: n for cid, n in s.statistics.channel_message_counts.items()}
    return chans, msgs, stats


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    # the writer thread (the default, auto, may pick either; the writer process's file is
    # compared with this one below)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    old = Recorder.writer
    Recorder.writer = "thread"
    try:
        with_rec = run_scenario(_short(), seed=SEED, record=path)
    finally:
        Recorder.writer = old
    plain = run_scenario(_short(), seed=SEED)
    chans, msgs, stats = _read(path)
    return {"path": path, "rec": with_rec.report, "plain": plain.report, "chans": chans,
            "msgs": msgs, "stats": stats}


def test_every_channel_with_its_schema(recorded):
    chans = recorded["chans"]
    got = {topic: schema.name for topic, schema, _enc in chans.values()}
    assert got == EXPECTED
    for topic, schema, enc in chans.values():
        assert enc == "json", topic
        assert schema.encoding == "jsonschema", topic
        assert json.loads(schema.data) == SCHEMAS[schema.name]
    for name in ("foxglove.LaserScan", "foxglove.PoseInFrame", "foxglove.Grid",
                 "foxglove.SceneUpdate", "foxglove.FrameTransform"):
        assert name in got.values()


def test_counts_follow_the_rates(recorded):
    rep, n = recorded["rec"], {k: len(v) for k, v in recorded["msgs"].items()}
    t = rep["time_s"]
    ctl, gdc = rep["ticks"]["control"], rep["ticks"]["guidance"]
    assert t == pytest.approx(T_LIMIT, abs=0.05)              # a short run to its time limit
    assert n["/config"] == 1
    assert abs(n["/scan"] - 10 * t) <= 2                      # lidar 10 Hz
    assert abs(n["/pose/mocap"] - 50 * t) <= 2                # mocap 50 Hz
    assert abs(n["/pose/slam"] - 10 * t) <= 2                 # SLAM at the scan rate
    assert n["/cmd/thrust"] == n["/pose/truth"] == ctl        # every control tick (50 Hz)
    # every 5th control tick (Recorder.pose_every: 10 Hz), once the estimate is valid
    assert ctl // 5 - 6 <= n["/pose/fused"] <= ctl // 5 + 1
    assert n["/velocity"] == n["/pose/fused"]
    assert n["/tf"] == n["/pose/fused"] + 1                   # + the static viewer -> world
    assert n["/cmd/velocity"] == gdc and abs(gdc - 5 * t) <= 1  # guidance 5 Hz
    assert gdc - 3 <= n["/dw"] <= gdc                         # the DW runs while following
    assert abs(n["/fusion"] - 10 * t) <= 2                    # fusion 10 Hz
    assert 1 <= n["/map"] <= t / 1.0 + 2                      # on change, at most 1 Hz
    assert n["/path"] >= 1
    assert n["/tracks"] in (0, gdc)                           # every tick, if the stack tracks
    assert n["/events"] == n["/log"] == len(rep["events"])


def test_summary_matches_the_file(recorded):
    rec = recorded["rec"]["record"]
    assert set(rec) == {"path", "messages", "dropped"}
    assert rec["path"] == str(recorded["path"]) and rec["dropped"] == 0
    read = {k: len(v) for k, v in recorded["msgs"].items()}
    assert rec["messages"] == read
    assert {k: v for k, v in recorded["stats"].items()} == {k: v for k, v in read.items() if v}


def _check_required(schema: dict, value, where: str) -> None:
    """Every required field present, recursively through objects and arrays."""
    if schema.get("type") == "object" or "properties" in schema:
        if value is None and "null" in schema.get("type", []):
            return
        assert isinstance(value, dict), where
        for k in schema.get("required", []):
            assert k in value, f"{where}.{k} missing"
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                _check_required(sub, value[k], f"{where}.{k}")
    elif schema.get("type") == "array" and isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value[:3]):
            _check_required(schema["items"], v, f"{where}[{i}]")


def test_messages_decode_to_their_schemas(recorded):
    chans = recorded["chans"]
    jsonschema = None
    try:
        import jsonschema  # type: ignore[no-redef]
    except ImportError:  # pragma: no cover - the hand check below still runs
        pass
    for topic, schema, _enc in chans.values():
        msgs = recorded["msgs"][topic]
        if not msgs:
            continue
        js = json.loads(schema.data)
        for _t, m in (msgs[0], msgs[len(msgs) // 2], msgs[-1]):
            _check_required(js, m, topic)
            if jsonschema is not None:
                jsonschema.validate(m, js)


def test_message_contents(recorded):
    msgs, rep = recorded["msgs"], recorded["rec"]
    cfg = _short().config
    # /config: the whole Config, once, at t = 0
    t0, c = msgs["/config"][0]
    assert t0 == 0 and c["config"]["dw"]["alpha"] == cfg.dw.alpha
    assert c["run"]["scenario"] == SCENARIO and c["run"]["seed"] == SEED
    # /scan: one range per beam, in the vessel frame, stamped with the scan time
    t, s = msgs["/scan"][3]
    assert s["frame_id"] == "vessel" and len(s["ranges"]) == cfg.lidar.beams
    assert t == s["timestamp"]["sec"] * 10**9 + s["timestamp"]["nsec"]
    # 0 = no return; the mount's pillars (the scenario's blind sectors) read below range_min
    from console.gnc.types import Scan as _Scan

    seen = _Scan.of(np.zeros(len(s["ranges"])), cfg.lidar).seen
    assert (~seen).sum() > 0
    assert all(r == 0 or cfg.lidar.range_min_m <= r <= cfg.lidar.range_max_m + 0.1
               or (not ok and 0 < r < cfg.lidar.range_min_m) for r, ok in zip(s["ranges"], seen))
    # poses: world frame, unit yaw quaternion; the last fused pose is near the final truth
    _, p = msgs["/pose/fused"][-1]
    q = p["pose"]["orientation"]
    assert p["frame_id"] == "world" and q["x"] == q["y"] == 0.0
    assert math.isclose(q["z"] ** 2 + q["w"] ** 2, 1.0, abs_tol=1e-5)
    psi = 2 * math.atan2(q["z"], q["w"])
    fx, fy = rep["final_pose"][:2]
    assert math.hypot(p["pose"]["position"]["x"] - fx, p["pose"]["position"]["y"] - fy) < 0.1
    assert abs(math.remainder(psi - rep["final_pose"][2], 2 * math.pi)) < 0.1
    # /tf: the static viewer -> world first, then world -> vessel
    assert msgs["/tf"][0][1]["parent_frame_id"] == "viewer"
    assert msgs["/tf"][1][1]["parent_frame_id"] == "world"
    assert msgs["/tf"][1][1]["child_frame_id"] == "vessel"
    # /map: base64 int8 cells, rows along y
    _, g = msgs["/map"][-1]
    grid = _short().prior_map
    raw = np.frombuffer(base64.b64decode(g["data"]), dtype=np.int8)
    nx, ny = grid.shape
    assert g["column_count"] == nx and raw.size == nx * ny and g["row_stride"] == nx
    cells = raw.reshape(ny, nx).T                      # back to data[ix, iy]
    known = grid.data >= 0
    assert np.all(cells[known & (grid.data > 50)] == 100)   # the prior's walls stay
    # /path: a line strip through the route, and the goal
    assert msgs["/path"][0][1]["deletions"][0]["id"] == "path"   # no route before the plan
    u = next(m for _, m in msgs["/path"] if any(e["id"] == "path" for e in m["entities"]))
    ents = {e["id"]: e for e in u["entities"]}
    pts = ents["path"]["lines"][0]["points"]
    assert ents["path"]["lines"][0]["type"] == 0 and len(pts) >= 2
    goal = ents["waypoints"]["spheres"][-1]["pose"]["position"]
    assert (goal["x"], goal["y"]) == pytest.approx(tuple(_short().goal), abs=1e-6)
    # /dw: candidates, score parts, the choice
    _, d = msgs["/dw"][-1]
    n = d["n_candidates"]
    assert len(d["candidates"]["score"]) == n and len(d["candidates"]["tip"]) == n
    if d["best"] >= 0:
        ch = d["chosen"]
        assert ch["score"] == pytest.approx(ch["heading_term"] + ch["dist_term"] + ch["speed_term"],
                                            abs=1e-2)
        assert ch["score"] == pytest.approx(ch["heading_term"] + ch["dist_term"] + ch["speed_term"]
                                            + ch["colregs_term"], abs=1e-2)
        assert ch["colregs_term"] == pytest.approx(
            d["weights"]["colregs_weight"] * d["candidates"]["colregs"][d["best"]], abs=1e-3)
        assert d["candidates"]["admissible"][d["best"]]
    # /events: the stack's events in order
    assert [m["kind"] for _, m in msgs["/events"]] == [e["kind"] for e in rep["events"]]
    assert msgs["/events"][0][1]["kind"] == "mission"
    # /fusion: weights and health of each source
    _, fu = msgs["/fusion"][-1]
    assert set(fu["weights"]) == {"mocap", "slam"} and set(fu["health"]) == {"mocap", "slam"}


def _outcome(report: dict) -> dict:
    out = {k: v for k, v in report.items() if k not in RUN_ONLY}
    # event messages carry the planner's wall time ("..., 4.6 ms")
    out["events"] = [{**e, "message": re.sub(r"[\d.]+ ms", "ms", e["message"])}
                     for e in report["events"]]
    return out


def test_recording_does_not_change_the_run(recorded):
    assert _outcome(recorded["rec"]) == _outcome(recorded["plain"])


def test_dw_message_rebuilds_every_score_with_colregs():
    """/dw keeps the COLREGS critic: each admissible candidate's score is the sum of its
    recorded parts in a head-on encounter, where the COLREGS term is not zero."""
    from console.config import DWConfig
    from console.gnc.dwa import RULE_HEAD_ON, DynamicWindow

    cfg = DWConfig()
    grid = np.zeros((140, 100), bool)
    r = DynamicWindow(cfg, 0.274).evaluate(
        position=(5.0, 5.0), velocity=(0.12, 0.0), target=(9.0, 5.0), desired_speed=0.2,
        obstacles=grid, blocked=grid, resolution=0.1, origin=(0.0, 0.0),
        movers=np.array([[7.0, 5.05, -0.12, 0.0, 0.2]]),
        mover_rules=np.array([RULE_HEAD_ON], np.int8))
    out = []

    class _Sink:
        def _write(self, topic, ns, msg):
            out.append((topic, json.loads(json.dumps(msg, allow_nan=False))))

    Recorder._dw(_Sink(), 0, r, cfg)
    (topic, d), = out
    assert topic == "/dw" and d["best"] == r.best >= 0
    _check_required(SCHEMAS["usv.DWResult"], d, topic)
    c, w = d["candidates"], d["weights"]
    assert w["colregs_weight"] == cfg.colregs_weight
    assert any(v < 0 for v in c["colregs"])
    rebuilt = [w["alpha"] * h + b * dp + w["gamma"] * sp + w["colregs_weight"] * cr
               for h, b, dp, sp, cr in zip(c["heading_deg"], c["beta"], c["dist_path"], c["speed"],
                                          c["colregs"])]
    for n, ok in enumerate(c["admissible"]):
        assert (c["score"][n] is None) == (not ok)
        if ok:
            assert c["score"][n] == pytest.approx(rebuilt[n], abs=0.05), n
    ch = d["chosen"]
    assert ch["score"] == pytest.approx(ch["heading_term"] + ch["dist_term"] + ch["speed_term"]
                                        + ch["colregs_term"], abs=1e-2)


def test_yaw_quaternion():
    q = yaw_quaternion(math.pi / 2)  # heading east: +90° about the world's down axis
    assert (q["x"], q["y"]) == (0.0, 0.0)
    assert q["z"] == pytest.approx(math.sqrt(0.5)) and q["w"] == pytest.approx(math.sqrt(0.5))


def test_close_twice_is_harmless(tmp_path):
    cfg = _short().config
    r = Recorder(tmp_path / "a.mcap", cfg).start()
    s1 = r.close()
    s2 = r.close()
    assert s1 == s2 and s1["messages"]["/config"] == 1 and s1["dropped"] == 0
    with open(tmp_path / "a.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None  # a finished, readable file
    never = Recorder(tmp_path / "b.mcap", cfg)
    assert never.close()["total"] == 0 and never.close() == never.close()
    assert not never.record_control(0.0, None)  # not started: nothing taken


def test_missing_directory_fails_before_the_run(tmp_path, monkeypatch):
    def no_run(*a, **k):  # pragma: no cover - must not be reached
        raise AssertionError("the run started")

    monkeypatch.setattr(GNCLoop, "run", no_run)
    bad = tmp_path / "nope" / "run.mcap"
    with pytest.raises(RecordingError, match="does not exist"):
        run_scenario(_short(), record=bad)
    assert not bad.parent.exists()
    with pytest.raises(RecordingError, match="directory"):
        Recorder(tmp_path, _short().config)


def _live_loop():
    sc = _short()
    loop, *_ = sim_loop(sc, virtual_source=virtual_source(sc))
    for _ in range(3):
        loop.step()
    return loop


def test_full_queue_drops_and_counts(tmp_path, monkeypatch):
    loop = _live_loop()
    slow = Recorder._handle

    def handle(self, item):
        time.sleep(0.02)
        slow(self, item)

    monkeypatch.setattr(Recorder, "_handle", handle)
    r = Recorder(tmp_path / "q.mcap", loop.config, queue_size=4, writer="thread").start()
    r.pace = False
    taken = sum(r.record_control(0.04, loop) for _ in range(60))  # never waits: drops
    s = r.close()
    assert s["dropped"] == 60 - taken > 0 and s["dropped_by_kind"] == {"control": s["dropped"]}
    assert s["messages"]["/cmd/thrust"] == taken


def test_events_stay_bounded_and_the_recorder_misses_none(tmp_path, monkeypatch):
    """The stack trims its event list (a console runs for days); the recorder's cursor is
    the stack's running total, so events trimmed between two ticks are still not lost and
    none is written twice."""
    import console.gnc.stack as stack_mod

    monkeypatch.setattr(stack_mod, "EVENTS_KEPT", 10)
    loop = _live_loop()
    st = loop.stack
    r = Recorder(tmp_path / "e.mcap", loop.config).start()
    base = st.events_total
    assert r.record_guidance(0.0, loop)
    written = 0
    for k in range(6):  # 6 ticks of 7 events: the list trims itself from 21 to 10 on the way
        for j in range(7):
            st.add_event(0.2 * k, "replan", f"e{k}.{j}")
        written += 7
        loop.publish()  # as a tick would: the recorder reads what the loop published
        assert r.record_guidance(0.2 * (k + 1), loop)
        assert len(st.events) <= 20
    assert st.events_total == base + written
    r.close()
    _chans, msgs, _stats = _read(tmp_path / "e.mcap")
    got = [m["message"] for _, m in msgs["/events"] if m["message"].startswith("e")]
    assert got == [f"e{k}.{j}" for k in range(6) for j in range(7)]


def test_tracks_when_the_stack_has_them(tmp_path):
    loop = _live_loop()
    loop.stack.tracks = [{"id": 7, "position": np.array([5.0, 2.0]),
                          "velocity": np.array([0.1, -0.1]), "radius": 0.3, "confirmed": True}]
    loop.publish()
    r = Recorder(tmp_path / "t.mcap", loop.config).start()
    assert r.record_guidance(0.0, loop)
    assert r.close()["messages"]["/tracks"] == 1
    _chans, msgs, _stats = _read(tmp_path / "t.mcap")
    (_, m), = msgs["/tracks"]
    assert m["tracks"] == [{"id": 7, "position": [5.0, 2.0], "velocity": [0.1, -0.1],
                            "radius": 0.3, "confirmed": True}]


def test_cli_record(tmp_path):
    sc = tmp_path / "short.toml"
    sc.write_text('name = "short"\ntime_limit_s = 3.0\n[map]\nbuiltin = "mclab"\n'
                  '[start]\npose = [2.0, 3.2, 0.0]\n[goal]\nposition = [10.0, 3.2]\n')
    out, rep = tmp_path / "run.mcap", tmp_path / "r.json"
    p = subprocess.run([sys.executable, "-m", "console", "run", str(sc), "--record", str(out),
                        "--report", str(rep)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    r = json.loads(rep.read_text())
    assert r["record"]["path"] == str(out) and r["record"]["messages"]["/scan"] >= 29
    with open(out, "rb") as f:
        counts = Counter(ch.topic for _s, ch, _m in make_reader(f).iter_messages())
    assert {k: v for k, v in r["record"]["messages"].items() if v} == dict(counts)
    p = subprocess.run([sys.executable, "-m", "console", "run", str(sc), "--record",
                        str(tmp_path / "missing" / "x.mcap")], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not exist" in lines[0], p.stderr


# ------------------------------------------------------------------ the writer process


def test_the_writer_process_writes_what_the_thread_writes(recorded, tmp_path, monkeypatch):
    """The writer process (fed through shared memory) and the default writer, the thread:
    the same messages, byte for byte, in the same order (docs/benchmarks.md "Session 12")."""
    monkeypatch.delenv("USV_RECORDER_WRITER", raising=False)
    assert Recorder(tmp_path / "d.mcap", None).writer == "auto"
    monkeypatch.setattr(Recorder, "writer", "process")
    path = tmp_path / "process.mcap"
    rep = run_scenario(_short(), seed=SEED, record=path).report
    a, b = _masked(recorded["path"]), _masked(path)
    assert len(a) == len(b) > 1000 and a == b
    assert rep["record"]["messages"] == recorded["rec"]["record"]["messages"]
    assert recorded["rec"]["record"]["dropped"] == 0


def _commands(rec, n):
    return sum(rec.record_command(0.02 * i, i, "stop", {"i": i}) for i in range(n))


def test_no_writer_process_falls_back_to_the_thread(tmp_path, monkeypatch, caplog):
    from console.config import Config
    from console.recording import procwriter

    def fail(*a, **k):
        raise OSError("no process today")

    monkeypatch.setattr(procwriter, "spawn", fail)
    rec = Recorder(tmp_path / "f.mcap", Config(), writer="process").start()
    assert rec.writer == "thread" and "cannot start" in caplog.text
    assert _commands(rec, 5) == 5
    assert rec.close()["messages"]["/commands"] == 5
    assert len(_read(tmp_path / "f.mcap")[1]["/commands"]) == 5


def test_a_writer_process_that_never_runs_hands_its_ring_to_the_thread(tmp_path, monkeypatch,
                                                                       caplog):
    from console.config import Config
    from console.recording import procwriter

    monkeypatch.setattr(procwriter.sys, "executable", "/bin/false")   # exits at once
    rec = Recorder(tmp_path / "n.mcap", Config(), writer="process").start()
    assert rec.writer == "process" and _commands(rec, 7) == 7
    s = rec.close()
    assert rec.writer == "thread" and "using the writer thread" in caplog.text
    assert s["messages"]["/commands"] == 7 and s["dropped"] == 0
    _chans, msgs, _stats = _read(tmp_path / "n.mcap")
    assert [m["args"]["i"] for _, m in msgs["/commands"]] == list(range(7))
    assert len(msgs["/config"]) == 1


def test_a_full_ring_drops_and_counts_and_close_leaves_no_process(tmp_path, monkeypatch):
    from console.config import Config
    from console.recording import procwriter

    monkeypatch.setattr(Recorder, "ring_bytes", 16_384)
    rec = Recorder(tmp_path / "r.mcap", Config(), writer="process").start()
    proc = rec._proc
    big = {"pad": "x" * 2000}
    taken = sum(rec.record_command(0.0, 0, "stop", big) for _ in range(40))  # never waits
    assert 0 < taken < 40 and rec.dropped == 40 - taken
    s = rec.close()
    assert s["dropped"] == 40 - taken and s["dropped_by_kind"] == {"command": 40 - taken}
    assert s["messages"]["/commands"] == taken and s["error"] is None
    assert rec._proc is None and proc.poll() == 0          # joined, exit status 0
    assert not hasattr(procwriter, "_leak")


def test_the_writer_process_stand_ins_have_what_the_writer_reads():
    """The writer process gets console.gnc values as stand-ins (it does not import numba):
    a DW result's view has every property of DWResult, and a dataclass's stand-in its
    fields, its properties' values and its ``to_dict()``."""
    import pickle
    from dataclasses import dataclass

    from console.gnc.dwa import DWResult
    from console.gnc.mission import MissionProgress
    from console.recording import procwriter

    props = {k for k in dir(DWResult) if isinstance(getattr(DWResult, k), property)}
    methods = {k for k, v in vars(DWResult).items() if callable(v) and not k.startswith("_")}
    assert props | methods <= set(dir(procwriter._DWView)), (props | methods) - set(dir(procwriter._DWView))

    @dataclass(frozen=True)
    class _P:
        a: float

        @property
        def twice(self):
            return 2 * self.a

    _P.__module__ = "console.gnc.fake"
    o = pickle.loads(procwriter.dumps({"x": _P(1.5)}))["x"]
    assert type(o) is procwriter._Obj and (o.a, o.twice) == (1.5, 3.0)
    assert hasattr(MissionProgress, "to_dict")


def test_the_writer_process_is_x86_only_and_elsewhere_the_thread_writes(tmp_path, monkeypatch,
                                                                       caplog):
    """The ring publishes records with plain stores (safe to read from another process only
    under x86's store order): on an ARM board the recorder uses the thread, and says so."""
    import platform

    from console.config import Config

    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    rec = Recorder(tmp_path / "a.mcap", Config(), writer="process").start()
    assert rec.writer == "thread" and "x86" in caplog.text and rec._proc is None
    assert _commands(rec, 3) == 3
    assert rec.close()["messages"]["/commands"] == 3


def test_auto_picks_the_process_only_with_a_core_to_spare(tmp_path, monkeypatch, caplog):
    """``writer="auto"`` (the default): the process on an x86 machine with >= 2 cores and a
    1-minute load below cores - 0.5 (this run's own loop counts ~1), else the thread; an
    ARM board always gets the thread."""
    import logging
    import os
    import platform

    from console.config import Config
    from console.recording import writer as w

    monkeypatch.delenv("USV_RECORDER_WRITER", raising=False)
    monkeypatch.setattr(platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    for load, want in ((0.2, "process"), (1.3, "process"), (1.5, "thread"), (3.8, "thread")):
        monkeypatch.setattr(os, "getloadavg", lambda load=load: (load, 0.0, 0.0))
        assert w.auto_writer()[0] == want, load
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert w.auto_writer() == ("thread", "one core")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)))
    assert w.auto_writer()[0] == "process"
    # start() resolves it, says why, and the process writes
    with caplog.at_level(logging.INFO, logger="console.recording.writer"):
        rec = Recorder(tmp_path / "p.mcap", Config(), writer="auto").start()
    assert rec.writer == "process" and rec._proc is not None and "process writer" in caplog.text
    assert _commands(rec, 3) == 3 and rec.close()["messages"]["/commands"] == 3
    monkeypatch.setattr(platform, "machine", lambda: "aarch64")
    assert w.auto_writer()[0] == "thread"
    rec = Recorder(tmp_path / "a.mcap", Config()).start()      # the default: auto
    assert rec.writer == "thread" and rec._proc is None and "aarch64" in rec.writer_why
    assert _commands(rec, 2) == 2 and rec.close()["messages"]["/commands"] == 2
    with pytest.raises(RecordingError, match="'auto', 'process' or 'thread'"):
        Recorder(tmp_path / "x.mcap", Config(), writer="fork")


def test_the_lazy_snapshot_run_records_what_the_published_one_does(tmp_path):
    """In a headless run (``lazy_snapshot``) the recorder reads a control tick's estimate,
    thrust and fusion from the stack instead of building a snapshot every tick
    (``Recorder._control_parts``): the same messages as from the published snapshots."""
    sc = replace(load_scenario("open-water"), time_limit_s=4.0)
    files = []
    for lazy in (True, False):
        loop, _stack, backend, _clock = sim_loop(sc, sc.config)
        loop.lazy_snapshot = lazy
        path = tmp_path / f"{lazy}.mcap"
        rec = Recorder(path, sc.config, writer="thread", run={"scenario": sc.name}).start()
        assert rec._stack_parts_ok(loop.stack)
        for _ in range(200):
            t, g_ms = loop.step()
            rec.record_tick(t, loop, guidance=g_ms is not None, truth=backend.state.eta)
        rec.close()
        files.append(_masked(path))
    a, b = files
    assert len(a) == len(b) > 600 and a == b
    n = Counter(topic for topic, *_ in a)
    assert n["/cmd/thrust"] == 200 and n["/fusion"] > 0 and 30 <= n["/velocity"] <= 40


def test_guidance_records_send_the_dw_config_and_obstacles_only_when_they_change():
    """procwriter.pack_guidance leaves out what the previous record had (the 5 Hz ticks'
    DW config and the scenario's obstacles) and the reader puts it back."""
    from types import SimpleNamespace

    from console.config import Config
    from console.recording import procwriter as pw
    from console.recording.writer import _Guidance

    cfg = Config().dw
    item = _Guidance(1.0, "following", None, cfg, None, (), 0, None, (), None, ())
    last = [None, None]
    sizes, st, got = [], {}, []
    for it in (item, replace(item, t=1.2), replace(item, t=1.4, obstacles=()),
               replace(item, t=1.6, dw_cfg=replace(cfg, alpha=0.3))):
        data, last = pw.pack_guidance(it, last)
        sizes.append(len(data))
        got.append(pw.unpack_guidance(data, st, _Guidance))
    assert sizes[1] < sizes[0] - 200 and sizes[3] > sizes[1] + 200
    assert [g.dw_cfg for g in got] == [cfg, cfg, cfg, replace(cfg, alpha=0.3)]
    assert all(g.obstacles == () and g.tracks == () and g.events == () for g in got)
    assert [g.t for g in got] == [1.0, 1.2, 1.4, 1.6]
    # a changed obstacle tuple is sent again (identity of each element)
    data, last = pw.pack_guidance(replace(item, obstacles=(SimpleNamespace(),)), last)
    assert not pickle_flags(data) & pw.G_SAME_OBST
    data, last = pw.pack_guidance(replace(item, obstacles=last[1]), last)
    assert pickle_flags(data) & pw.G_SAME_OBST


def pickle_flags(data):
    import pickle

    return pickle.loads(data)[2]
