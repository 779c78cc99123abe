"""The writer process's start and close (issue 24 item 2, session 14): what it imports, when
it stands aside, and that the file it writes is still the thread's (docs/recording.md,
"Session 14")."""

from __future__ import annotations

import json
import os
import pickle
import textwrap
import threading
from dataclasses import replace

import pytest

pytest.importorskip("mcap")
from _helpers import masked_messages as _masked  # noqa: E402
from _helpers import sim_loop  # noqa: E402
from mcap.reader import make_reader  # noqa: E402

from console.apps.runner import run_scenario, virtual_source  # noqa: E402
from console.config import Config  # noqa: E402
from console.missions.scenario import load_scenario  # noqa: E402
from console.recording import procwriter as pw  # noqa: E402
from console.recording.writer import Recorder  # noqa: E402

SEED = 3


def _short(t: float = 6.0):
    return replace(load_scenario("thesis-7.2-sim-obstacle", profile="default"), time_limit_s=t)




def _messages(path, topic):
    with open(path, "rb") as f:
        r = make_reader(f)
        meta = [m.metadata for m in r.iter_metadata()]
        return meta, [json.loads(m.data) for _s, ch, m in r.iter_messages() if ch.topic == topic]


# ------------------------------------------------------------------ what the child imports
_WATCH = ("console.config", "console.gnc.dwa", "numba", "console.gnc.stack")

_SITE = """
import sys

LOG = {log!r}
WATCH = {watch!r}


class _Watch:
    def find_spec(self, name, path=None, target=None):
        if name in WATCH:
            with open(LOG, "a") as f:
                f.write(name + "\\n")
        return None


with open(LOG, "a") as f:
    f.write("started\\n")
sys.meta_path.insert(0, _Watch())
"""


def test_the_writer_process_imports_neither_the_config_nor_the_gnc_stack(tmp_path, monkeypatch):
    """The writer process gets the run's config, the DW config and the run info as plain
    stand-ins, redacted on the loop's side: it never imports console.config (~100 ms of its
    start) nor console.gnc's numba modules, and its file is still the thread writer's, byte
    for byte."""
    site = tmp_path / "site"
    site.mkdir()
    log = tmp_path / "imports.log"
    (site / "sitecustomize.py").write_text(textwrap.dedent(_SITE.format(log=str(log),
                                                                        watch=_WATCH)))
    # the child's interpreter sees this directory on its path (spawn keeps PYTHONPATH after
    # the project's root); this process started long ago and never reads it
    monkeypatch.setenv("PYTHONPATH", str(site))
    monkeypatch.delenv("USV_RECORDER_WRITER", raising=False)
    monkeypatch.setattr(Recorder, "writer", "process")
    rep = run_scenario(_short(), seed=SEED, record=tmp_path / "p.mcap").report
    monkeypatch.setattr(Recorder, "writer", "thread")
    run_scenario(_short(), seed=SEED, record=tmp_path / "t.mcap")
    seen = log.read_text().split()
    assert seen and seen[0] == "started"
    assert not set(seen) & set(_WATCH), seen
    assert rep["record"]["dropped"] == 0 and "error" not in rep["record"]
    a, b = _masked(tmp_path / "t.mcap"), _masked(tmp_path / "p.mcap")
    assert len(a) == len(b) > 500 and a == b


# ------------------------------------------------------------------ standing aside
def _steps(rec, loop, backend, n):
    flags = []
    for _ in range(n):
        t, g_ms = loop.step()
        rec.record_tick(t, loop, guidance=g_ms is not None, truth=backend.state.eta)
        flags.append(int(rec._ring.hdr[pw.PACE]))
    return flags


def test_the_writer_process_stands_aside_over_guidance_ticks_only_when_asked(tmp_path,
                                                                             monkeypatch):
    """By default the loop no longer raises the ring's PACE flag (the process has a core of
    its own and runs at nice 10; standing aside only left it a backlog for close to wait
    for); ``pace_process = True`` brings the old behaviour back."""
    sc = _short()
    got = {}
    for asked in (False, True):
        monkeypatch.setattr(Recorder, "pace_process", asked)
        loop, _stack, backend, _clock = sim_loop(sc, virtual_source=virtual_source(sc))
        rec = Recorder(tmp_path / f"{asked}.mcap", sc.config, writer="process").start()
        assert rec.writer == "process"
        got[asked] = _steps(rec, loop, backend, 60)
        s = rec.close()
        assert s["dropped"] == 0 and s["messages"]["/cmd/thrust"] == 60
    assert not any(got[False])
    every = loop.guidance_every
    # raised after the control tick before each guidance tick, lowered after it
    assert sum(got[True]) == 60 // every
    assert all(got[True][i] == 0 for i in range(60) if got[True][i - 1] == 1)


# ------------------------------------------------------------------ config stand-ins
def test_config_stand_ins_have_what_the_writer_reads_and_compare_equal():
    cfg = Config()
    v = pw.config_view(cfg)
    assert v is not cfg and b"console.config" not in pickle.dumps(v, protocol=5)
    assert v.to_dict() == cfg.to_dict()
    assert v == cfg and cfg == v and v != replace(cfg, dw=replace(cfg.dw, alpha=0.3))
    # what scene.py, Recorder._scan and Recorder._dw read
    assert v.vessel.hull_radius_m == cfg.vessel.hull_radius_m
    assert v.safety.enabled == cfg.safety.enabled
    assert v.safety.stop_clearance_m == cfg.safety.stop_clearance_m
    assert v.lidar.mount_angle_rad == cfg.lidar.mount_angle_rad
    assert v.lidar.blind_sectors_deg == cfg.lidar.blind_sectors_deg
    d = pw.config_view(cfg.dw)
    for k in ("alpha", "gamma", "beta1", "beta2", "d_b_m", "offset_factor", "step_s"):
        assert getattr(d, k) == getattr(cfg.dw, k)
    assert pickle.loads(pickle.dumps(d, protocol=5)) == cfg.dw
    # anything else goes as it is
    raw = {"a": 1}
    assert pw.config_view(raw) is raw and pw.config_view(None) is None


def test_the_writer_process_redacts_the_header_on_the_loops_side(tmp_path):
    """The run info and a plain config come redacted to the writer process (it does not
    import console.config's redact): no token in /config or the metadata, either writer."""
    run = {"scenario": "x", "scenario_raw": {"config": {"server": {"token": "s3cret-token"}}}}
    for writer in ("thread", "process"):
        for config in (Config(), {"server": {"token": "s3cret-token"}, "n": 1}):
            path = tmp_path / f"{writer}-{type(config).__name__}.mcap"
            rec = Recorder(path, config, run=run, writer=writer).start()
            assert rec.writer == writer
            s = rec.close()
            assert s["error"] is None
            assert b"s3cret-token" not in path.read_bytes()
            meta, msgs = _messages(path, "/config")
            assert len(msgs) == 1 and msgs[0]["run"]["scenario_raw"]["config"]["server"] == \
                {"token": ""}
            assert meta and meta[0]["scenario"] == "x"
            if isinstance(config, dict):
                assert msgs[0]["config"] == {"server": {"token": ""}, "n": 1}
            else:
                assert msgs[0]["config"] == json.loads(json.dumps(config.to_dict()))


def test_the_writer_process_exits_at_once_after_the_stop(tmp_path):
    """close() returns with the process gone, exit status 0, the file complete (the child
    ends with os._exit once the file is closed)."""
    rec = Recorder(tmp_path / "e.mcap", Config(), writer="process").start(wait=True)
    proc = rec._proc
    assert sum(rec.record_command(0.02 * i, i, "stop", {"i": i}) for i in range(5)) == 5
    s = rec.close()
    assert proc.poll() == 0 and s["messages"]["/commands"] == 5 and s["error"] is None
    _meta, msgs = _messages(tmp_path / "e.mcap", "/commands")
    assert [m["args"]["i"] for m in msgs] == list(range(5))


def _nice_of_threads(pid):
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        out[int(tid)] = int(fields[16])     # field 19 of stat: nice
    return out


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="Linux /proc")
def test_the_writer_thread_runs_niced_and_the_close_finishes_at_the_main_threads_priority(
        tmp_path):
    """While the loop runs, the writer process writes in a thread at nice 10 (its main
    thread, waiting, stays at the loop's priority); close raises CLOSING and the main thread
    writes the backlog and the summary: the file is complete either way."""
    rec = Recorder(tmp_path / "n.mcap", Config(), writer="process").start(wait=True)
    proc = rec._proc
    nice = _nice_of_threads(proc.pid)
    assert nice[proc.pid] == 0 and pw.NICE in nice.values()
    assert sum(rec.record_command(0.02 * i, i, "stop", {"i": i}) for i in range(200)) == 200
    s = rec.close()
    assert proc.poll() == 0 and s["messages"]["/commands"] == 200 and s["error"] is None
    _meta, msgs = _messages(tmp_path / "n.mcap", "/commands")
    assert [m["args"]["i"] for m in msgs] == list(range(200))


def test_the_writer_thread_hands_the_rest_to_the_main_thread_at_close(tmp_path):
    """procwriter._Child.serve(until_closing=True) returns at CLOSING and leaves the ring's
    records to the next serve (the main thread's), which writes them up to STOP."""
    from console.recording import writer as w
    from console.recording.writer import _Command

    ring, fd = pw.Ring.create(1 << 20)
    os.close(fd)
    path = tmp_path / "h.mcap"
    init = {"path": str(path), "config": pw.config_view(Config()), "queue_size": 100,
            "map_period_s": 1.0, "compression": "zstd", "chunk_size": 1 << 20, "pose_every": 5,
            "wall0": 0.0, "attrs": {}, "parent": os.getpid(), "reason_names": None}
    child = pw._Child(ring, init, w, threading.Event())
    assert child.setup() is None and ring.hdr[pw.STATUS] == pw.ST_READY
    put = [ring.put(pw.K_HEADER, pickle.dumps((0.0, {"scenario": "h"})), 100)]
    put += [ring.put(pw.K_PICKLE, pickle.dumps(_Command(0.1 * i, i, "stop", {"i": i})), 100)
            for i in range(5)]
    ring.hdr[pw.CLOSING] = 1
    assert all(put) and child.serve(until_closing=True) == "closing"
    assert ring.hdr[pw.R_ITEMS] == 0                # nothing taken by the niced thread
    assert ring.put(pw.K_STOP, b"", 100)
    assert child.serve(until_closing=False) == "stop" and child.finish(True) == 0
    assert ring.hdr[pw.STATUS] == pw.ST_DONE
    _meta, msgs = _messages(path, "/commands")
    assert [m["args"]["i"] for m in msgs] == list(range(5))
    ring.close()


def test_ctrl_c_at_the_terminal_leaves_a_finished_file_with_the_writer_process(tmp_path):
    """Ctrl-C reaches the whole foreground process group: the writer process used to die of
    it, so the parent's close found no writer and the file had no summary. It now ignores
    SIGINT and finishes the file the parent closes (session 14 review)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "c.mcap"
    env = dict(os.environ, USV_RECORDER_WRITER="process")
    # SIGINT as a terminal's shell leaves it: a test run started in the background (CI)
    # inherits it ignored, and Python then installs no KeyboardInterrupt handler
    p = subprocess.Popen([sys.executable, "-m", "console", "run", "open-water", "--realtime",
                          "--record", str(out)], env=env, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (out.exists() and out.stat().st_size > 20_000):  # under way, writing
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 120, "the recording never grew"
            time.sleep(0.2)
        time.sleep(1.0)
        os.killpg(p.pid, signal.SIGINT)  # what the terminal sends on Ctrl-C
        _o, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130 and "interrupted" in err, err[-2000:]
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, err[-2000:]
    counts = summary.statistics.channel_message_counts
    assert sum(counts.values()) > 100, counts
