"""Foxglove in every recording and live (issue 21 item 7).

* Every ``foxglove.*`` message of a short recording validates against Foxglove's published
  JSON Schemas (console/recording/foxglove_schemas/, from the ``@foxglove/schemas`` package;
  checked with jsonschema_rs, not our own code), and ``/scene`` holds the DW candidates
  coloured by admissible/chosen, the obstacles, the tracks with their velocity arrows, the hull
  and the safety zones.
* ``serve --foxglove PORT`` (a real ``usv-console serve`` process): the console's address is
  the last line it prints, after viser's box, and a plain ``websockets`` client speaking
  ``foxglove.sdk.v1`` (foxglove.websocket.v1's successor) gets the ``/scene`` channel's advertisement and messages on it.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from mcap.reader import make_reader

from console.apps.runner import run_scenario
from console.missions.scenario import load_scenario
from console.recording.scene import ADMISSIBLE, CHOSEN, ENTITY_IDS, REFUSED
from console.recording.writer import FOXGLOVE_SCHEMAS, foxglove_schema
from tests._helpers import free_port

jsonschema_rs = pytest.importorskip("jsonschema_rs")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def crossing(tmp_path_factory):
    """12 s of the crossing encounter (first tracked at about 10 s): a moving obstacle, tracked, and the DW at work."""
    path = tmp_path_factory.mktemp("fox") / "crossing.mcap"
    sc = replace(load_scenario("thesis-7.5.1-crossing", profile="default"), time_limit_s=12.0)
    run_scenario(sc, seed=1, record=path)
    msgs: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            msgs.setdefault(channel.topic, []).append(
                (schema.name, schema.data, json.loads(message.data)))
    return sc, msgs


def test_every_foxglove_message_validates_against_the_published_schemas(crossing):
    _sc, msgs = crossing
    validators = {n: jsonschema_rs.validator_for(foxglove_schema(n)) for n in FOXGLOVE_SCHEMAS}
    checked: dict[str, int] = {}
    bad = []
    for topic, items in msgs.items():
        for name, data, m in items:
            if not name.startswith("foxglove."):
                continue
            # the file carries the published schema itself, not a variant of it
            assert json.loads(data) == foxglove_schema(name), topic
            err = next(iter(validators[name].iter_errors(m)), None)
            if err is not None and len(bad) < 5:
                bad.append(f"{topic}: {err}")
            checked[topic] = checked.get(topic, 0) + 1
    assert not bad, bad
    for topic in ("/tf", "/scan", "/pose/fused", "/map", "/path", "/scene", "/log"):
        assert checked.get(topic, 0) >= 1, (topic, checked)
    # the validator is not a pushover: a scene entity without its required lists fails
    broken = json.loads(json.dumps(msgs["/scene"][-1][2]))
    del broken["entities"][0]["arrows"]
    assert not validators["foxglove.SceneUpdate"].is_valid(broken)


def test_scene_shows_dw_obstacles_tracks_hull_and_zones(crossing):
    sc, msgs = crossing
    scenes = [m for _n, _d, m in msgs["/scene"]]
    assert len(scenes) == len(msgs["/cmd/velocity"])          # one per guidance tick
    assert all([e["id"] for e in s["entities"]] == list(ENTITY_IDS) for s in scenes)
    ent = [{e["id"]: e for e in s["entities"]} for s in scenes]
    # hull and zones ride with the vessel; the hull's disc has the configured radius
    hull = ent[-1]["hull"]
    assert hull["frame_id"] == "vessel" and hull["frame_locked"]
    d = 2 * sc.config.vessel.hull_radius_m
    assert hull["cylinders"][0]["size"]["x"] == pytest.approx(d) and hull["arrows"]
    stop, slow = (c["size"]["x"] / 2 for c in ent[-1]["zones"]["cylinders"])
    assert stop - d / 2 == pytest.approx(sc.config.safety.stop_clearance_m)
    assert slow - d / 2 == pytest.approx(sc.config.safety.slow_clearance_m)

    def at(m):
        return (m["timestamp"]["sec"], m["timestamp"]["nsec"])

    # DW: one segment per candidate, green when admissible, red when not; the chosen one whole
    dw_at = {at(m): m for _n, _d, m in msgs["/dw"]}
    dws = [(e, dw_at[at(e["dw"])]) for e in ent if e["dw"]["lines"]]
    assert len(dws) == len(dw_at)                               # a DW fan for every DW tick
    mixed = [(e, m) for e, m in dws if 0 < sum(m["candidates"]["admissible"]) < m["n_candidates"]]
    assert mixed, "no tick with both admissible and refused candidates"
    e, dw = mixed[-1]
    ok = dw["candidates"]["admissible"]
    green, red = e["dw"]["lines"]
    assert (green["color"], red["color"]) == (ADMISSIBLE, REFUSED)
    assert len(green["points"]) == 1 + sum(ok) and len(red["points"]) == 1 + len(ok) - sum(ok)
    assert green["indices"][::2] == [0] * sum(ok) and green["indices"][1::2] == [
        *range(1, sum(ok) + 1)]
    assert [green["points"][0]["x"], green["points"][0]["y"]] == pytest.approx(
        dw["chosen"]["trajectory"][0], abs=2e-4)                # from the vessel...
    tips = [(p["x"], p["y"]) for p in green["points"][1:]]     # ...to each tip
    want = [tuple(round(v, 4) for v in tip) for tip, a in zip(dw["candidates"]["tip"], ok) if a]
    assert tips == pytest.approx(want, abs=2e-4)
    chosen = e["dw_chosen"]["lines"][0]
    assert chosen["color"] == CHOSEN
    assert len(chosen["points"]) == len(dw["chosen"]["trajectory"])
    assert [chosen["points"][-1]["x"], chosen["points"][-1]["y"]] == pytest.approx(
        dw["chosen"]["trajectory"][-1], abs=2e-4)
    # obstacles: every scenario obstacle, the moving one where it is at that time
    t_last = msgs["/scene"][-1][2]["entities"][0]["timestamp"]
    t_s = t_last["sec"] + t_last["nsec"] * 1e-9
    obs = ent[-1]["obstacles"]
    shapes = obs["cylinders"] + obs["cubes"] + obs["lines"]
    assert len(shapes) == len(sc.obstacles) >= 1
    mover = next(o for o in sc.obstacles if o.moving)
    assert mover.kind == "box"
    cube = obs["cubes"][[o for o in sc.obstacles if o.kind == "box"].index(mover)]
    assert [cube["pose"]["position"]["x"], cube["pose"]["position"]["y"]] == pytest.approx(
        mover.position(t_s), abs=1e-3)
    assert [cube["size"]["x"], cube["size"]["y"]] == pytest.approx(mover.size)
    # tracks: a cylinder and a velocity arrow along the tracked velocity
    tr_at = {at(m): m for _n, _d, m in msgs["/tracks"]}
    tracked = [(e, tr_at[at(e["tracks"])]) for e in ent
               if tr_at[at(e["tracks"])]["tracks"] and e["tracks"]["arrows"]]
    assert tracked, "the crossing vessel was never tracked with a velocity"
    e, tr = tracked[-1]
    assert len(e["tracks"]["cylinders"]) == len(tr["tracks"])
    v = tr["tracks"][0]["velocity"]
    q = e["tracks"]["arrows"][0]["pose"]["orientation"]
    import math
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(math.atan2(v[1], v[0]), abs=1e-3)


def _read_until(proc, pred, timeout_s: float) -> list[str]:
    """Lines of ``proc``'s output up to the first one ``pred`` accepts (a reader thread)."""
    import queue
    import threading

    q: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [q.put(x.rstrip("\n")) for x in proc.stdout] + [q.put(None)],
                     daemon=True).start()
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            x = q.get(timeout=0.2)
        except queue.Empty:
            continue
        if x is None:
            break
        lines.append(x)
        if pred(x):
            return lines
    raise AssertionError(f"not printed in {timeout_s} s: {lines[-10:]}")


async def _foxglove_client(port: int, token: str | None = None) -> tuple[dict, list]:
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}" + (f"/?token={token}" if token else "")
    async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        chans: dict = {}
        while "/scene" not in chans:
            m = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if m["op"] == "advertise":
                chans.update({c["topic"]: c for c in m["channels"]})
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": chans["/scene"]["id"]}]}))
        got = []
        while len(got) < 2:
            m = await asyncio.wait_for(ws.recv(), 30)
            if isinstance(m, bytes) and m[0] == 1 and int.from_bytes(m[1:5], "little") == 7:
                got.append(json.loads(m[13:]))
        return chans["/scene"], got


SUBPROTOCOL = "foxglove.sdk.v1"
"""foxglove-sdk 0.30's name for the Foxglove WebSocket protocol (foxglove.websocket.v1's
successor; its server refuses the old name with 400)."""


@pytest.mark.slow  # a browser / a console process: scheduled first (conftest.py)
def test_serve_foxglove_streams_the_scene(tmp_path):
    pytest.importorskip("foxglove")
    port, fport = free_port(), free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", "COLUMNS": "100"}
    env.pop("USV_CONSOLE_TOKEN", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "console", "serve", "--port", str(port), "--foxglove", str(fport),
         "--recordings", str(tmp_path)], cwd=tmp_path, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        want = f"usv-console: open http://127.0.0.1:{port}/"
        lines = _read_until(proc, lambda x: x == want, 120)
        text = [x for x in lines if x.strip()]
        assert text[-1] == want                      # the console's address comes last
        box = next(i for i, x in enumerate(text) if f":{port + 1}" in x)  # viser's box
        assert box < len(text) - 1
        assert any(f"ws://127.0.0.1:{fport}" in x for x in text)
        adv, scenes = asyncio.run(_foxglove_client(fport))
        assert adv["schemaName"] == "foxglove.SceneUpdate" and adv["encoding"] == "json"
        assert json.loads(adv["schema"]) == foxglove_schema("foxglove.SceneUpdate")
        v = jsonschema_rs.validator_for(foxglove_schema("foxglove.SceneUpdate"))
        assert all(v.is_valid(s) for s in scenes)
        assert [e["id"] for e in scenes[-1]["entities"]] == list(ENTITY_IDS)
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_foxglove_off_loopback_needs_the_token():
    """Off loopback the SDK's server listens on 127.0.0.1 only; the gate on the address asked
    for relays a client only with the console's token (401 without)."""
    pytest.importorskip("foxglove")
    from websockets.exceptions import InvalidStatus

    from console.api.auth import AuthPolicy
    from console.apps.foxglove_live import FoxgloveError, FoxgloveLive
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=1.0, autostart=False)
    try:
        with pytest.raises(FoxgloveError, match="token"):
            FoxgloveLive(rt, host="0.0.0.0", port=0, auth=AuthPolicy())
        token = "t0ken-for-the-foxglove-gate"
        live = FoxgloveLive(rt, host="0.0.0.0", port=0, auth=AuthPolicy(token=token)).start()
        try:
            assert live.server.port != live.port
            with pytest.raises(InvalidStatus) as e:
                asyncio.run(_foxglove_client(live.port, "wrong"))
            assert e.value.response.status_code == 401
            rt.start()
            adv, scenes = asyncio.run(_foxglove_client(live.port, token))
            assert adv["topic"] == "/scene" and scenes
        finally:
            live.stop()
    finally:
        rt.shutdown()


def test_layout_file_plots_what_a_recording_has(crossing):
    """docs/foxglove-layout.json is what console.recording.layout builds, and every topic it
    shows and every field it plots is in a recording (a renamed field would plot nothing)."""
    pytest.importorskip("foxglove")
    from console.recording.layout import PLOTS, SCENE_TOPICS, foxglove_layout

    layout = foxglove_layout()
    assert json.loads((ROOT / "docs" / "foxglove-layout.json").read_text("utf-8")) == layout
    _sc, msgs = crossing
    text = json.dumps(layout)
    for topic in SCENE_TOPICS:
        assert msgs.get(topic) and f'"{topic}"' in text, topic
    for _title, series in PLOTS:
        for path, _label in series:
            assert f'"{path}"' in text
            topic, *fields = path.split(".")
            values = []
            for _n, _d, m in msgs[topic]:
                for f in fields:
                    m = m.get(f) if isinstance(m, dict) else None
                values.append(m)
            assert any(isinstance(v, (int, float)) for v in values), path
