"""The survey as a console mode (issue 20 item 3): started, watched, driven and saved
through the REST API on a running console; bad requests refused with the reason."""

from __future__ import annotations

import time
import tomllib
import warnings

import numpy as np
import pytest

from console.apps.survey import map_quality, water_mask
from console.gnc.grid import OccupancyGrid
from console.live.runtime import ConsoleRuntime

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient


@pytest.fixture
def console(tmp_path):
    from console.api.app import create_app

    rt = ConsoleRuntime("open-water", speed=0, recordings=str(tmp_path / "rec"))
    rt.start()
    try:
        with TestClient(create_app(rt)) as c:
            yield rt, c, tmp_path / "rec" / "surveys"
    finally:
        rt.shutdown()


def _wait(c, pred, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = c.get("/api/survey").json()
        if pred(st):
            return st
        time.sleep(0.1)
    raise AssertionError(f"survey never got there: {st}")


def test_a_console_survey_explores_saves_and_refuses_bad_requests(console):
    rt, c, folder = console
    assert c.get("/api/survey").json()["active"] is False
    assert c.post("/api/survey", json={"action": "stop"}).status_code == 409
    r = c.post("/api/survey", json={"action": "save", "name": "x"})
    assert r.status_code == 409 and "start one first" in r.json()["detail"]
    assert c.post("/api/survey", json={"action": "start", "drive": "boat"}).status_code == 422

    r = c.post("/api/survey", json={"action": "start"})
    assert r.status_code == 200 and r.json()["active"] and r.json()["drive"] == "explore"
    assert rt.scenario.prior_map.data.max() == -1  # every cell unknown
    st = _wait(c, lambda s: (s["coverage"] or 0) >= 0.5)
    assert st["targets"] >= 1 and st["pose_pairs"] > 20
    kinds = [e.kind for e in rt.stack.events]
    assert "survey" in kinds  # its frontier targets are events

    for bad in ("../up", "/abs", "Name", "a" * 65, ""):
        r = c.post("/api/survey", json={"action": "save", "name": bad})
        assert r.status_code == 422, (bad, r.text)
    assert not folder.exists() or not any(folder.iterdir())
    assert c.post("/api/survey", json={"action": "save"}).status_code == 422

    r = c.post("/api/survey", json={"action": "save", "name": "basin-1"})
    assert r.status_code == 200, r.text
    files = {p.rsplit(".", 2)[-1] if p.endswith(".mocap.toml") else p.rsplit(".", 1)[-1]
             for p in r.json()["files"]}
    assert {"yaml", "pgm", "toml", "json"} <= files
    saved = OccupancyGrid.load(str(folder / "basin-1.yaml"))
    truth = rt._survey_base.truth_map
    assert saved.shape == truth.shape
    walls = map_quality(saved, truth, water_mask(truth, rt._survey_base.start))
    assert walls["wall_matched"] > 0.3, walls  # half the basin seen: its walls are there
    mtw = tomllib.loads((folder / "basin-1.mocap.toml").read_text())["hardware"]["mocap_to_world"]
    assert np.hypot(mtw[0], mtw[1]) < 0.1  # the simulator's mocap frame is the map's
    r = c.post("/api/survey", json={"action": "save", "name": "basin-1"})
    assert r.status_code == 409 and "exists already" in r.json()["detail"]

    assert c.post("/api/survey", json={"action": "stop"}).json()["exploring"] is False
    assert c.post("/api/survey", json={"action": "stop"}).status_code == 409

    # driven by the operator: no targets of its own, the teleop commands move it
    r = c.post("/api/survey", json={"action": "start", "drive": "teleop"})
    assert r.status_code == 200 and r.json()["drive"] == "teleop"
    x0 = rt.wait_for(lambda s: s.pose is not None, 10).pose[0]
    for _ in range(30):
        c.post("/api/teleop", json={"velocity": [0.2, 0.0]})
        time.sleep(0.05)
    st = _wait(c, lambda s: s["coverage"] is not None)
    assert st["targets"] == 0 and rt.snapshot().pose[0] > x0 + 0.2

    # a reset ends the survey and brings the scenario's own map back
    assert c.post("/api/reset").status_code == 200
    _wait(c, lambda s: not s["active"])
    assert rt.scenario.prior_map.data.max() > 0


def test_no_survey_while_recording(console):
    rt, c, _ = console
    assert c.post("/api/recording", json={"on": True}).status_code == 200
    r = c.post("/api/survey", json={"action": "start"})
    assert r.status_code == 409 and "recording" in r.json()["detail"]
    assert c.get("/api/survey").json()["active"] is False
