"""The thesis profile (issue 19 item 1): the thesis' own system runs chapter 7's scenarios and
shows the thesis' behaviours; the default profile is ours. Closed-loop runs are seeded and in
simulated time; each assertion names the outcome it expects."""

from __future__ import annotations

import dataclasses

import pytest

from console.apps.runner import run_scenario
from console.apps.suite import score_trace
from console.config import (THESIS_PROFILE, Config, ConfigError, apply_profile, config_from_dict,
                            load_config)
from console.missions.scenario import ScenarioError, load_scenario, scenario_from_dict


# ------------------------------------------------------------------ the profile mechanics
def test_thesis_profile_sets_the_thesis_system_and_default_undoes_it():
    th = apply_profile("thesis")
    assert th.profile.name == "thesis"
    assert not th.dw.predict_moving and not th.dw.colregs and not th.dw.evade
    assert not th.replan.blocked_path and not th.los.switch_on_pass
    assert th.dw.preset == "experiments" and th.dw.alpha == pytest.approx(0.09)
    back = apply_profile("default", th)
    assert back == Config()  # every key the thesis profile sets comes back to our default
    # a key outside the profile survives a profile switch
    tuned = dataclasses.replace(th, map=dataclasses.replace(th.map, weigh_max=3.0))
    assert apply_profile("default", tuned).map.weigh_max == 3.0


def test_every_thesis_profile_key_differs_from_the_default():
    d = Config()
    same = [f"{sec}.{k}" for sec, keys in THESIS_PROFILE.items() for k, v in keys.items()
            if getattr(getattr(d, sec), k) == v]
    assert not same, f"thesis profile keys equal to the default: {same}"


def test_preset_keeps_the_profile_keys():
    # the D.1 column sets only the weights: a preset over the thesis profile stays static-frame
    cfg = config_from_dict({"dw": {"preset": "simulations"}}, apply_profile("thesis"))
    assert cfg.dw.preset == "simulations" and cfg.dw.alpha == pytest.approx(0.25)
    assert not cfg.dw.predict_moving and cfg.profile.name == "thesis"


def test_profile_in_a_config_table_and_a_bad_name(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[profile]\nname = "thesis"\n[dw]\ngamma = 10.0\n')
    cfg = load_config(f)
    assert cfg.profile.name == "thesis" and not cfg.dw.predict_moving and cfg.dw.gamma == 10.0
    f.write_text('[profile]\nname = "thesys"\n')
    with pytest.raises(ConfigError, match="profile.name: must be 'default' or 'thesis'"):
        load_config(f)


def test_scenario_profile_and_the_command_line_override():
    assert load_scenario("thesis-7.5.1-crossing").config.profile.name == "thesis"
    assert load_scenario("open-water").config.profile.name == "default"
    ours = load_scenario("thesis-7.5.1-crossing", profile="default").config
    assert ours.profile.name == "default" and ours.dw.predict_moving
    assert ours.dw.preset == "experiments"  # the scenario's own [config] still applies on top
    base = {"map": {"builtin": "mclab"}, "start": {"pose": [2.0, 3.2, 0.0]},
            "goal": {"position": [6.0, 3.2]}}
    with pytest.raises(ScenarioError, match=r"profile\.name: must be"):
        scenario_from_dict({**base, "profile": {"name": "old"}})
    with pytest.raises(ScenarioError, match=r"profile.*unknown key"):
        scenario_from_dict({**base, "profile": {"nmae": "thesis"}})


def test_cli_profile_reaches_the_report(tmp_path, capsys):
    from console.cli import main

    rep = tmp_path / "r.json"
    sc = tmp_path / "s.toml"
    sc.write_text('time_limit_s = 3.0\n[profile]\nname = "thesis"\n[map]\nbuiltin = "mclab"\n'
                  '[start]\npose = [2.0, 3.2, 0.0]\n[goal]\nposition = [6.0, 3.2]\n')
    import json

    assert main(["run", str(sc), "--report", str(rep)]) == 0
    assert json.loads(rep.read_text())["profile"] == "thesis"
    assert main(["run", str(sc), "--report", str(rep), "--profile", "default"]) == 0
    assert json.loads(rep.read_text())["profile"] == "default"
    with pytest.raises(SystemExit):
        main(["run", str(sc), "--profile", "nope"])


# ------------------------------------------------------------------ chapter 7's behaviours
def _run(name: str, profile: str | None, seed: int):
    sc = load_scenario(name, profile=profile)
    return sc, run_scenario(sc, seed=seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 11])
def test_751_thesis_profile_crosses_ahead_of_the_box(seed):
    """Thesis 7.5.1 (fig. 7.17 c-d): the static-frame DW brings the vessel into the box's
    course and crosses ahead of it; the collision is avoided and the path re-planned."""
    _, res = _run("thesis-7.5.1-crossing", None, seed)
    r = res.report
    assert r["profile"] == "thesis"
    assert r["reached_goal"] and not r["collided"], r["outcome"]
    s = score_trace(res.trace_header, res.trace_rows, ["crossing_give_way"], report=r)
    assert any(x.startswith("crossed ahead") for x in s["encounters"][0]["reasons"]), s
    assert r["replans"] >= 1 and "blocked_path" not in r["replans_by_trigger"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])
def test_73_thesis_profile_replans_on_cross_track_error(seed):
    """Thesis 7.3 (fig. 7.9): avoiding the second box drives the vessel off the path, and the
    cross-track error makes the re-planner act; the goal is reached."""
    _, res = _run("thesis-7.3-static", None, seed)
    r = res.report
    assert r["reached_goal"] and not r["collided"], r["outcome"]
    assert r["replan_triggers"], "no re-plan"
    assert r["replan_triggers"][0]["trigger"] == "cross_track", r["replan_triggers"]
    assert r["replan_triggers"][0]["why"].startswith("cross-track error")


@pytest.mark.slow
def test_76_default_profile_tracks_the_virtual_box():
    """Thesis 7.6 in our profile: the moving virtual box is tracked like a real obstacle, so
    it is predicted instead of being re-drawn as a static wall every scan (11 re-plans and
    0.21 m before the virtual returns reached the tracker)."""
    _, res = _run("thesis-7.6-virtual", "default", 0)
    r = res.report
    assert r["profile"] == "default"
    assert r["reached_goal"] and not r["collided"]
    assert r["replans"] <= 2, r["replans_by_trigger"]
    assert r["min_clearance_m"] > 0.4


def test_suite_thesis_command_prints_both_profiles(tmp_path, capsys, monkeypatch):
    # the command's plumbing on two short runs (the six full runs: docs/thesis-comparison.md)
    import json

    from console.apps import thesis_suite
    from console.cli import main

    monkeypatch.setattr(thesis_suite, "THESIS_SCENARIOS", ("thesis-7.5.1-crossing",))
    real = thesis_suite.run_one

    def short(name, profile, seed, figures=None):
        import console.missions.scenario as ms

        orig = ms.load_scenario
        monkeypatch.setattr(ms, "load_scenario", lambda n, profile=None: dataclasses.replace(
            orig(n, profile=profile), time_limit_s=8.0))
        try:
            return real(name, profile, seed, figures)
        finally:
            monkeypatch.setattr(ms, "load_scenario", orig)

    monkeypatch.setattr(thesis_suite, "run_one", short)
    out = tmp_path / "t.json"
    assert main(["suite", "thesis", "--report", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert [(r["scenario"], r["profile"]) for r in rep["runs"]] == [
        ("thesis-7.5.1-crossing", "thesis"), ("thesis-7.5.1-crossing", "default")]
    err = capsys.readouterr().err
    assert "| 7.5.1-crossing | thesis | time_limit |" in err
    assert "| 7.5.1-crossing | default | time_limit |" in err


def test_profile_named_in_a_config_file_keeps_the_scenario_config(tmp_path):
    # a --config file that names a profile: the scenario is built in that profile, its own
    # [config] on top, the file's keys last; --profile on the command line wins
    from console.cli import _load

    f = tmp_path / "c.toml"
    f.write_text('[profile]\nname = "default"\n[dw]\ngamma = 30.0\n')
    sc = _load("thesis-7.3-static", str(f))
    assert sc.config.profile.name == "default" and sc.config.dw.predict_moving
    assert sc.config.dw.preset == "experiments"  # the scenario's [config.dw] survives
    assert sc.config.dw.gamma == 30.0
    th = _load("thesis-7.3-static", str(f), "thesis")
    assert th.config.profile.name == "thesis" and not th.config.dw.predict_moving
    assert th.config.dw.gamma == 30.0


def test_serve_profile_applies_to_every_scenario_loaded_later():
    from console.live.runtime import ConsoleRuntime

    rt = ConsoleRuntime("open-water", speed=0, autostart=False, profile="thesis")
    try:
        assert rt.config.profile.name == "thesis"
        assert rt.config.lidar.blind_sectors_deg == ()  # open-water's own lidar, not 7.2's
        rt.load_scenario("thesis-7.5.1-crossing", wait_s=0.0)  # queued: loaded in "thesis"
    finally:
        rt.shutdown()
