"""Mission files (issue 18 item 4): JSON with a published schema, QGroundControl .plan
import/export through the basin origin, round trips without loss, and clear refusals."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from console.gnc.mission import ItemKind, items_of
from console.missions import files as mf

REPO = Path(__file__).resolve().parents[1]
ORIGIN = mf.Origin(63.4206, 10.4037)

ITEMS = [
    {"kind": "waypoint", "xy": [5.0, 3.2]},
    {"kind": "waypoint", "xy": [9.5, 1.25], "speed_mps": 0.15, "accept_m": 0.4},
    {"kind": "station_keep", "xy": [12.0, 3.0], "duration_s": 30.0, "heading_rad": 0.5},
    {"kind": "heading", "heading_rad": -1.2},
    {"kind": "wait", "duration_s": 5.0},
    {"kind": "wait"},
    {"kind": "station_keep", "xy": [3.0, 4.0], "speed_mps": 0.1},
    {"kind": "station_keep", "xy": [2.0, 2.0], "heading_rad": 3.0},
]
ZONES = [{"kind": "keep_out", "polygon": [[6.0, 1.0], [7.0, 1.0], [7.0, 2.0], [6.0, 2.0]]}]


def _mission() -> mf.MissionFile:
    return mf.MissionFile(items_of(ITEMS), tuple(ZONES), ORIGIN)


def _close(a: mf.MissionFile, b: mf.MissionFile, tol: float = 1e-6) -> None:
    assert len(a.items) == len(b.items)
    for x, y in zip(a.items, b.items):
        assert x.kind == y.kind
        for k in ("speed_mps", "accept_m", "duration_s", "heading_rad"):
            u, v = getattr(x, k), getattr(y, k)
            assert (u is None) == (v is None), (k, x, y)
            if u is not None:
                assert abs(u - v) < 1e-9, (k, u, v)
        if x.xy is not None:
            assert math.dist(x.xy, y.xy) < tol, (x.xy, y.xy)
    assert len(a.zones) == len(b.zones)
    for za, zb in zip(a.zones, b.zones):
        assert all(math.dist(p, q) < tol for p, q in zip(za["polygon"], zb["polygon"]))


def test_json_round_trip_and_the_published_schema(tmp_path):
    m = _mission()
    p = mf.save(tmp_path / "m.mission.json", m)
    back = mf.load(p)
    assert back.items == m.items and back.zones == m.zones and back.origin == m.origin
    # the schema in docs/ is the one the code publishes, and the file validates against it
    published = json.loads((REPO / "docs" / "mission.schema.json").read_text())
    assert published == mf.MISSION_SCHEMA
    # an independent validator (jsonschema_rs comes with the test extra's schemathesis)
    jsonschema_rs = pytest.importorskip("jsonschema_rs")
    jsonschema_rs.validate(mf.MISSION_SCHEMA, json.loads(p.read_text()))
    bad = json.loads(p.read_text())
    bad["items"][0]["speed_mps"] = 7.0
    with pytest.raises(jsonschema_rs.ValidationError):
        jsonschema_rs.validate(mf.MISSION_SCHEMA, bad)
    with pytest.raises(mf.MissionFileError, match="speed_mps"):
        mf.loads(json.dumps(bad))


def test_plan_round_trip_is_lossless(tmp_path):
    m = _mission()
    p = mf.save_plan(tmp_path / "m.plan", m, ORIGIN)
    plan = json.loads(p.read_text())
    assert plan["fileType"] == "Plan" and plan["mission"]["plannedHomePosition"][:2] == [
        ORIGIN.lat_deg, ORIGIN.lon_deg]
    cmds = [it["command"] for it in plan["mission"]["items"]]
    assert cmds == [16, 178, 16, 16, 115, 93, 93, 178, 17, 17]
    assert all(len(it["params"]) == 7 for it in plan["mission"]["items"])
    assert "NaN" not in p.read_text()          # strict JSON: QGroundControl writes null
    back = mf.load_plan(p)                      # origin: the plan's home position
    _close(m, back)
    assert back.origin == ORIGIN
    # and through a different origin given explicitly, the same again
    o2 = mf.Origin(-33.9, 151.2)
    _close(m, mf.mission_from_plan(mf.plan_from_mission(m, o2), o2))


def test_origin_conversion_against_the_ellipsoid():
    # one hundredth of a degree at 63.42 N: 1114.7 m of latitude, 499.4 m of longitude
    # (WGS84 tables: 111.47 km and 49.94 km per degree there)
    x, y = ORIGIN.to_xy(ORIGIN.lat_deg + 0.01, ORIGIN.lon_deg)
    assert abs(x - 1114.66) < 1.0 and abs(y) < 1e-9
    x, y = ORIGIN.to_xy(ORIGIN.lat_deg, ORIGIN.lon_deg + 0.01)
    assert abs(y - 499.35) < 1.0 and abs(x) < 1e-9
    lat, lon = ORIGIN.to_latlon(12.345, -6.789)
    assert math.dist(ORIGIN.to_xy(lat, lon), (12.345, -6.789)) < 1e-9
    with pytest.raises(mf.MissionFileError):
        mf.Origin(95.0, 0.0)


def test_a_qgroundcontrol_plan_is_read_as_the_operator_meant_it():
    lat0, lon0 = ORIGIN.lat_deg, ORIGIN.lon_deg
    d = 1e-5  # ~1.1 m of latitude, ~0.5 m of longitude
    plan = {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 12, "vehicleType": 11,
                    "plannedHomePosition": [lat0, lon0, 0],
                    "items": [
                        {"type": "SimpleItem", "command": 178, "params": [1, 0.12, -1, 0, 0, 0, 0]},
                        {"type": "SimpleItem", "command": 16,
                         "params": [0, 0, 0, None, lat0 + 4 * d, lon0, 0]},
                        {"type": "SimpleItem", "command": 16,
                         "params": [0, 0, 0, None, lat0 + 8 * d, lon0 + 4 * d, 0]},
                        {"type": "SimpleItem", "command": 17,
                         "params": [0, 0, 0, 90, lat0 + 8 * d, lon0 + 8 * d, 0]},
                        {"type": "SimpleItem", "command": 115, "params": [270, 0, 0, 0, 0, 0, 0]},
                        {"type": "SimpleItem", "command": 93, "params": [12, -1, -1, -1, 0, 0, 0]},
                    ]},
        "geoFence": {"version": 2, "circles": [], "polygons": [
            {"inclusion": True, "polygon": [[lat0, lon0], [lat0 + d, lon0], [lat0, lon0 + d]]},
            {"inclusion": False, "polygon": [[lat0 + 2 * d, lon0], [lat0 + 3 * d, lon0],
                                             [lat0 + 3 * d, lon0 + d]]}]},
        "rallyPoints": {"version": 2, "points": []},
    }
    m = mf.mission_from_plan(plan)
    kinds = [it.kind for it in m.items]
    assert kinds == [ItemKind.WAYPOINT, ItemKind.WAYPOINT, ItemKind.STATION_KEEP,
                     ItemKind.HEADING, ItemKind.WAIT]
    assert m.items[0].speed_mps == pytest.approx(0.12) and m.items[1].speed_mps is None
    assert m.items[0].xy == pytest.approx((4.459, 0.0), abs=0.01)
    assert m.items[2].duration_s is None and m.items[2].heading_rad == pytest.approx(math.pi / 2)
    assert m.items[3].heading_rad == pytest.approx(-math.pi / 2)
    assert m.items[4].duration_s == 12
    assert len(m.zones) == 1        # the inclusion fence is an operating region, not a zone


@pytest.mark.parametrize("mutate, msg", [
    (lambda p: p.update(fileType="Mission"), "not a QGroundControl plan"),
    (lambda p: p["mission"]["items"].append(
        {"type": "SimpleItem", "command": 20, "params": [0] * 7}), "command 20"),
    (lambda p: p["mission"]["items"].append(
        {"type": "ComplexItem", "complexItemType": "survey"}), "only SimpleItem"),
    (lambda p: p["mission"]["items"][0].update(params=[0, 0]), "params must be a list of 7"),
    (lambda p: p["mission"]["items"][0]["params"].__setitem__(4, None), "latitude"),
    (lambda p: p["mission"]["items"][0]["params"].__setitem__(0, "x"), "param 1"),
    (lambda p: p["mission"].update(items=[]), "1 to 100 items"),
])
def test_bad_plans_are_refused_with_the_reason(mutate, msg):
    plan = mf.plan_from_mission(mf.MissionFile(items_of(ITEMS[:2])), ORIGIN)
    mutate(plan)
    with pytest.raises(mf.MissionFileError, match=msg):
        mf.mission_from_plan(plan)


@pytest.mark.parametrize("text, msg", [
    ("{", "not JSON"),
    ('{"format": "x"}', "not a usv-console mission"),
    ('{"format": "usv-console.mission", "version": 2, "items": []}', "version 2"),
    ('{"format": "usv-console.mission", "version": 1, "items": [{"kind": "fly"}]}', "kind"),
    ('{"format": "usv-console.mission", "version": 1, "items": [{"kind": "wait"}], '
     '"zones": [{"kind": "keep_out", "polygon": [[0, 0], [1, 1]]}]}', "3 to 256 points"),
    ('{"format": "usv-console.mission", "version": 1, "items": [{"kind": "wait"}], "x": 1}',
     "unknown key"),
])
def test_bad_mission_files_are_refused_with_the_reason(text, msg):
    with pytest.raises(mf.MissionFileError, match=msg):
        mf.loads(text)


def test_cli_convert_round_trip_and_errors(tmp_path):
    src = mf.save(tmp_path / "a.mission.json", _mission())

    def cli(*argv):
        return subprocess.run([sys.executable, "-m", "console", "mission", *argv],
                              capture_output=True, text=True, timeout=120)

    r = cli("convert", str(src), str(tmp_path / "a.plan"))
    assert r.returncode == 0, r.stderr
    assert "8 item(s), 1 zone(s)" in r.stderr
    r = cli("convert", str(tmp_path / "a.plan"), str(tmp_path / "b.mission.json"))
    assert r.returncode == 0, r.stderr
    _close(_mission(), mf.load(tmp_path / "b.mission.json"))
    r = cli("convert", str(tmp_path / "missing.plan"), str(tmp_path / "c.json"))
    assert r.returncode == 2 and "not a file" in r.stderr and "Traceback" not in r.stderr
    r = cli("convert", str(src), str(tmp_path / "x.plan"), "--origin", "abc")
    assert r.returncode == 2 and "--origin" in r.stderr
    r = cli("schema")
    assert r.returncode == 0 and json.loads(r.stdout) == mf.MISSION_SCHEMA
