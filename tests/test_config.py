import dataclasses
import re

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


# ------------------------------------------------------------------------------ declared bounds
import math  # noqa: E402
import typing  # noqa: E402

from console import config as C  # noqa: E402


def _number_leaves():
    """Every number of the Config tree: (path, section, field, position, type, field metadata).

    Walks the dataclass fields, so a field added later is covered (and fails
    test_every_number_declares_a_bound until it declares one)."""
    for sec in dataclasses.fields(C.Config):
        cls = typing.get_type_hints(C.Config)[sec.name]
        hints = typing.get_type_hints(cls)
        default = cls()
        for f in dataclasses.fields(cls):
            tp, path = hints[f.name], f"{sec.name}.{f.name}"
            if typing.get_origin(tp) in (typing.Union, getattr(__import__("types"), "UnionType")):
                (tp,) = [a for a in typing.get_args(tp) if a is not type(None)]
            if tp in (int, float):
                yield path, sec.name, f.name, None, tp, f.metadata
            elif typing.get_origin(tp) is tuple:
                value = getattr(default, f.name)
                args = typing.get_args(tp)
                for i, item in enumerate(value):
                    a = args[0] if args[-1] is Ellipsis else args[i]
                    if a in (int, float):
                        yield path, sec.name, f.name, (i,), a, f.metadata
                    elif typing.get_origin(a) is tuple:
                        for j, b in enumerate(typing.get_args(a)):
                            if b in (int, float):
                                yield path, sec.name, f.name, (i, j), b, f.metadata


LEAVES = list(_number_leaves())


def _bound_of(md, pos):
    if pos is not None and len(pos) == 2:
        return md["items"][pos[1]]
    return md.get("bound")


@pytest.mark.parametrize("path, sec, name, pos, tp, md", LEAVES, ids=[
    f"{p}{'' if pos is None else list(pos)}" for p, _, _, pos, _, _ in LEAVES])
def test_every_number_declares_a_bound(path, sec, name, pos, tp, md):
    b = _bound_of(md, pos)
    assert isinstance(b, C.Bound), f"{path} declares no bound (use bounded(default, lo, hi))"
    assert math.isfinite(b.lo) and math.isfinite(b.hi) and b.lo < b.hi


def _outside(b: "C.Bound", tp):
    """Values just outside ``b`` on either side, plus NaN and ±inf."""
    if tp is int:
        lo = int(b.lo) if b.excl in ("lo", "both") else int(b.lo) - 1
        hi = int(b.hi) if b.excl in ("hi", "both") else int(b.hi) + 1
        return [lo, hi, float("nan"), float("inf")]
    lo = b.lo if b.excl in ("lo", "both") else math.nextafter(b.lo, -math.inf)
    hi = b.hi if b.excl in ("hi", "both") else math.nextafter(b.hi, math.inf)
    return [lo, hi, float("nan"), float("inf"), -float("inf")]


def _with(default_value, pos, x):
    if pos is None:
        return x
    v = [list(p) if isinstance(p, tuple) else p for p in default_value]
    if len(pos) == 1:
        v[pos[0]] = x
    else:
        v[pos[0]][pos[1]] = x
    return v


@pytest.mark.parametrize("path, sec, name, pos, tp, md", LEAVES, ids=[
    f"{p}{'' if pos is None else list(pos)}" for p, _, _, pos, _, _ in LEAVES])
def test_every_number_outside_its_bound_is_refused_with_its_path(path, sec, name, pos, tp, md):
    b = _bound_of(md, pos)
    default = getattr(getattr(C.Config(), sec), name)
    if default is None:  # an optional number (colregs.release_horizon_s): test a real one
        default = b.hi
    for x in _outside(b, tp):
        value = _with(default, pos, x)
        with pytest.raises(C.ConfigError) as e:  # the TOML / API path
            C.config_from_dict({sec: {name: value}})
        msg = str(e.value)
        assert msg.startswith(path), msg
        assert "\n" not in msg
        if isinstance(x, float) and math.isfinite(x) or tp is int and isinstance(x, int):
            assert str(b) in msg, msg  # names the allowed range
        cls = type(getattr(C.Config(), sec))  # direct construction checks the same
        direct = tuple(tuple(p) if isinstance(p, list) else p for p in value) \
            if isinstance(value, list) else value
        with pytest.raises(C.ConfigError, match=re.escape(path)):
            cls(**{name: direct})


def test_defaults_lie_inside_their_bounds_and_are_unchanged():
    c = C.Config()
    C.validate(c)
    for sec in dataclasses.fields(C.Config):
        C.validate(getattr(c, sec.name))
    assert c.dw.extension_s == 2.0 and c.dw.accel_steps == 11 and c.loop.control_hz == 50.0
    assert c.vessel.thrust_max_n == 2.5 and c.lidar.beams == 360


@pytest.mark.parametrize("data, needle", [
    ({"dw": {"extension_s": 1e9}}, "dw.extension_s: must be <= 10 (allowed range [0, 10]), got"),
    ({"dw": {"alpha": -5}}, "dw.alpha: must be >= 0"),
    ({"dw": {"gamma": 1e12}}, "dw.gamma: must be <= "),
    ({"dw": {"accel_steps": 2}}, "dw.accel_steps: must be >= 3 (allowed range [3, 41])"),
    ({"dw": {"accel_phase_s": 10.0, "const_phase_s": 10.0, "extension_s": 10.0, "step_s": 0.02}},
     "dw.extension_s: (accel_phase_s + const_phase_s + extension_s) / step_s must be <= 1000"),
    ({"dw": {"w_v": 0.5}}, "dw.w_t: w_v + w_t must be 1 (eq. 6.15)"),
    ({"dw": {"beta2": 300.0}}, "dw.beta2: beta1 must be >= beta2"),
    ({"dw": {"preset": "fast"}}, "dw.preset: must be 'simulations' or 'experiments', got 'fast'"),
    ({"loop": {"control_hz": 1e9}}, "loop.control_hz: must be <= 200"),
    ({"lidar": {"beams": 100_000_000}}, "lidar.beams: must be <= 2048"),
    ({"lidar": {"beams": 360.0}}, "lidar.beams: expected int, got float"),
    ({"lidar": {"range_min_m": 7.0}}, "lidar.range_min_m: must be < range_max_m"),
    ({"vessel": {"mass_kg": [1e-300, 9.51, 0.116]}}, "vessel.mass_kg[0]: must be >= 0.01"),
    ({"vessel": {"thrust_max_n": 1e308}}, "vessel.thrust_max_n: must be <= 100"),
    ({"planner": {"inflation_radius_m": 1e308}}, "planner.inflation_radius_m: must be <= 5"),
    ({"navigation": {"slam": "gps"}}, "navigation.slam: must be 'backend', 'hector', 'graph' or 'off'"),
    ({"hardware": {"thrust_table": [[0.0, 1500.0]] * 65}}, "hardware.thrust_table: needs 2 to 64"),
    ({"hardware": {"thrust_table": [[0.0, 1500.0], [-1.0, 1600.0]]}}, "strictly increasing thrust"),
    ({"hardware": {"thrust_table": [[0.0, 1500.0], [1.0, 3000.0]]}}, "hardware.thrust_table[1][1]"),
    ({"fusion": {"sources": ["a"] * 9}}, "fusion.sources: needs 1 to 8 values, got 9"),
    ({"slam": {"size_m": 200.0, "resolution_m": 0.01}}, "slam.size_m: size_m / resolution_m"),
    ({"vessel": {"mass_kg": [0.01, 0.01, 0.01]}, "loop": {"sim_dt_s": 0.05}},
     "loop.sim_dt_s: sim_dt_s * vessel.linear_damping / vessel.mass_kg must be <= 1"),
])
def test_reported_cases_and_rules_name_the_field(data, needle):
    with pytest.raises(ConfigError) as e:
        config_from_dict(data)
    assert needle in str(e.value), str(e.value)


def test_literal_modes_and_ints_are_checked_on_direct_construction():
    with pytest.raises(ConfigError, match=r"planner\.neighbours: must be 8, 16 or 32"):
        C.PlannerConfig(neighbours=12)
    with pytest.raises(ConfigError, match=r"dw\.accel_steps: expected int"):
        C.DWConfig(accel_steps=11.0)
    with pytest.raises(ConfigError, match=r"safety\.stop_action"):
        dataclasses.replace(C.SafetyConfig(), stop_action="coast")
    assert C.DWConfig(preset="experiments").preset == "experiments"


@pytest.mark.parametrize("text", [
    "x = " + "[" * 100_000 + "]" * 100_000 + "\n",
    "x = " + "{a = " * 100_000 + "1" + "}" * 100_000 + "\n",
    "[" + ".".join(["a"] * 100_000) + "]\n",
    "[dw]\nx." + ".".join(["a"] * 100_000) + " = 1\n",
])
def test_deep_toml_nesting_is_refused_quickly(tmp_path, text):
    import time

    p = tmp_path / "deep.toml"
    p.write_text(text)
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="nested deeper than 16"):
        load_config(p)
    assert time.monotonic() - t0 < 3.0


def test_nesting_scan_skips_strings_and_comments():
    text = ('a = "x.y.z.a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q" # [[[[[[[[[[[[[[[[[[[[[ a.b.c.d.e.f.g.h\n'
            "b = '''[[[[[[[[[[[[[[[[[[[[[[[[\n'''\n"
            'c = """[[[[[[[[[[[[[[[[[[[[[[[[[[ \\""" {{{{{{{{{{{{{{{{{{{{{{{{{{ """\n'
            "d = 'C:\\[[[[[[[[[[[[[[[[[[[[[[[[[['\n"
            "points = [[1.5, 2.5], [3.5, 4.5]]\n")
    d = C.parse_toml(text, "t")
    assert d["a"].count(".") == 19 and d["b"].startswith("[[[") and d["points"][1] == [3.5, 4.5]


def test_huge_toml_file_is_refused_before_parsing(tmp_path):
    p = tmp_path / "huge.toml"
    p.write_text("# " + "x" * C.MAX_TOML_CHARS + "\n")
    with pytest.raises(ConfigError, match=r"too large \(4\.0 MiB; at most 4 MiB\)"):
        load_config(p)
