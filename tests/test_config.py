import dataclasses

import pytest

from console.config import Config, ConfigError, config_from_dict, load_config


def test_defaults_are_thesis_and_design_values():
    c = Config()
    assert c.vessel.mass_kg == (9.51, 9.51, 0.116)
    assert c.vessel.thruster_radius_m == 0.1375
    assert c.vessel.thruster_angles_deg == (90.0, -30.0, -150.0)
    assert c.lidar.beams == 360 and c.lidar.range_max_m == 6.0 and c.lidar.range_min_m == 0.15
    assert c.mocap.rate_hz == 50.0
    assert c.loop.guidance_period_s == 0.2  # table D.1
    assert c.los.goal_radius_m == 0.3  # DESIGN §6


def test_partial_override_keeps_other_defaults(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[los]\nspeed_mps = 0.25\n[planner]\nneighbours = 16\n")
    c = load_config(p)
    assert c.los.speed_mps == 0.25 and c.planner.neighbours == 16
    assert c.los.lookahead_m == Config().los.lookahead_m


def test_int_accepted_for_float_and_lists_for_tuples():
    c = config_from_dict({"los": {"speed_mps": 1}, "vessel": {"mass_kg": [10, 10, 0.2]}})
    assert c.los.speed_mps == 1.0 and isinstance(c.los.speed_mps, float)
    assert c.vessel.mass_kg == (10.0, 10.0, 0.2)


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"los": {"speed": 0.2}}, "los.speed: unknown key"),
        ({"nope": {}}, "nope: unknown key"),
        ({"planner": {"neighbours": "32"}}, "planner.neighbours: expected int, got str"),
        ({"planner": {"neighbours": 12}}, "planner.neighbours: must be 8, 16 or 32"),
        ({"los": {"speed_mps": True}}, "los.speed_mps: expected a number"),
        ({"vessel": {"mass_kg": [1, 2]}}, "vessel.mass_kg: expected 3 values"),
        ({"los": 3}, "los: expected a table"),
        ({"planner": {"unknown_is_free": 1}}, "planner.unknown_is_free: expected bool"),
        ({"los": {"speed_mps": float("nan")}}, "los.speed_mps: must be a finite number"),
    ],
)
def test_bad_config_names_the_key(data, needle):
    with pytest.raises(ConfigError) as e:
        config_from_dict(data)
    assert needle in str(e.value)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[los\nspeed_mps = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_config_is_frozen():
    c = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.los.speed_mps = 3.0  # type: ignore[misc]
