"""Reports of recorded runs (issue #9, item 3): every figure from a seeded run, the HTML page."""

from __future__ import annotations

import dataclasses
import json
import struct
import sys

import pytest

pytest.importorskip("matplotlib", reason="reports need matplotlib (extra 'report')")

from console.recording.report import FIGURES, ReportError, write_report  # noqa: E402
from console.apps.runner import run_scenario  # noqa: E402
from console.missions.scenario import load_scenario  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def _png_size(path) -> tuple[int, int]:
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == PNG, path
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    # the crossing box reaches the vessel's track at ~32 s: the DW acts before the cut
    sc = dataclasses.replace(load_scenario("thesis-7.5.1-crossing"), time_limit_s=45.0)
    path = tmp_path_factory.mktemp("report") / "run.mcap"
    rep = run_scenario(sc, seed=1, record=path).report
    return path, rep


@pytest.fixture(scope="module")
def report(recorded, tmp_path_factory):
    out = tmp_path_factory.mktemp("report-out") / "fig"
    return write_report(recorded[0], out, dpi=60), out


def test_every_figure_is_written(report):
    res, out = report
    assert set(res["figures"]) == set(FIGURES)
    for name in FIGURES:
        p = out / f"{name}.png"
        assert p.is_file() and p.stat().st_size > 5_000, name
        w, h = _png_size(p)
        assert w >= 300 and h >= 200, (name, w, h)
    # the map is north up: taller than wide for the long, narrow basin
    w, h = _png_size(out / "map.png")
    assert h > w


def test_index_and_summary(report, recorded):
    res, out = report
    page = (out / "index.html").read_text(encoding="utf-8")
    for name in FIGURES:
        assert f'src="{name}.png"' in page
    assert "thesis-7.5.1-crossing" in page and "fig. 7.9" in page and "7.21" in page
    summ = json.loads((out / "summary.json").read_text())
    assert summ == res["summary"]
    rep = recorded[1]
    assert summ["seed"] == 1 and summ["duration_s"] == pytest.approx(rep["time_s"], abs=0.05)
    assert summ["dw_ticks"] > 50 and summ["replans"] == rep["replans"]
    # clearance in the true world: the same minimum as the runner measured (5 Hz samples)
    assert summ["min_clearance_world_m"] == pytest.approx(rep["min_clearance_m"], abs=0.03)
    assert 0 <= summ["min_clearance_map_m"] < 5


def test_report_cli(recorded, tmp_path, capsys):
    from console.cli import main

    out = tmp_path / "cli"
    assert main(["report", str(recorded[0]), "--out", str(out), "--dpi", "40"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(doc["figures"]) == sorted(FIGURES) and (out / "index.html").is_file()
    assert main(["report", str(tmp_path / "missing.mcap"), "--out", str(out)]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_report_without_matplotlib_says_how_to_get_it(recorded, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(ReportError, match=r"pip install 'usv-console\[report\]'"):
        write_report(recorded[0], tmp_path / "x")


def test_unknown_figure(recorded, tmp_path):
    with pytest.raises(ReportError, match="unknown figure"):
        write_report(recorded[0], tmp_path / "y", figures=("map", "nope"))


def test_detail_figure_when_the_closest_tick_had_no_admissible_candidate(recorded):
    # a fallback tick (braking / evasive move) has a chosen velocity but no score: the
    # figure says so instead of failing (it did on thesis-7.4 in the default profile)
    from matplotlib.figure import Figure

    from console.recording import report as rp

    d = rp._Data(rp.McapLog(recorded[0]))
    k = rp._closest_tick(d)
    assert k is not None
    t, m = d.dw[k]
    m["chosen"] = {**(m.get("chosen") or {}), "score": None}
    fig = rp.fig_map_detail(d, Figure)
    assert "no admissible candidate" in fig.axes[0].get_title()
