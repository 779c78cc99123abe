import textwrap

import numpy as np
import pytest

from console.missions.scenario import ScenarioError, builtin_scenarios, load_scenario

BASE = """
name = "t"
time_limit_s = 60.0
[map]
builtin = "mclab"
[start]
pose = [2.0, 3.0, 0.0]
[goal]
position = [10.0, 3.0]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_every_builtin_loads():
    names = builtin_scenarios()
    for required in ("open-water", "known-static", "thesis-7.3-static"):
        assert required in names
    for name in names:
        sc = load_scenario(name)
        assert sc.name == name
        assert sc.time_limit_s > 0


def test_design_example_keys(tmp_path):
    p = write(tmp_path, BASE + """
[[obstacles]]
kind = "circle"
center = [12.0, 5.0]
radius = 0.3
velocity = [0.0, -0.1]
in_map = false
virtual = false
[[obstacles.changes]]
at_s = 30.0
velocity = [0.1, 0.0]
[[obstacles]]
kind = "box"
center = [6.0, 1.0]
size = [0.7, 0.4]
heading = 0.3
in_map = true
[[obstacles]]
kind = "polygon"
points = [[15.0, 1.0], [16.0, 1.0], [15.5, 2.0]]
virtual = true
""")
    sc = load_scenario(p)
    assert len(sc.obstacles) == 3
    circ, box, poly = sc.obstacles
    assert circ.moving and circ.changes[0].at_s == 30.0
    assert np.allclose(circ.position(40.0), [12.0 + 1.0, 5.0 - 3.0])
    assert box.in_map and box.heading_rad == 0.3
    assert poly.virtual and np.allclose(poly.center, [15.5, 4 / 3])
    # in_map obstacles are drawn into the a-priori map, others are not
    c = sc.prior_map.world_to_cell(np.array([6.0, 1.0]))
    assert sc.prior_map.data[c[0], c[1]] == 100
    c = sc.prior_map.world_to_cell(np.array([12.0, 5.0]))
    assert sc.prior_map.data[c[0], c[1]] == 0


def test_waypoints_and_relative_map_file(tmp_path):
    from console.missions.maps import mclab

    mclab().save(tmp_path / "maps" / "lab")
    p = write(tmp_path, BASE.replace('builtin = "mclab"', 'file = "maps/lab.yaml"\nknown = false')
              .replace("position = [10.0, 3.0]", "waypoints = [[8.0, 3.0], [8.0, 5.0]]"))
    sc = load_scenario(p)
    assert sc.waypoints.shape == (2, 2) and np.allclose(sc.goal, [8.0, 5.0])
    assert not sc.map_known and (sc.prior_map.data == -1).all()
    assert sc.truth_map.occupied().any()


def test_config_overrides(tmp_path):
    p = write(tmp_path, BASE + "[config.los]\nspeed_mps = 0.3\n")
    assert load_scenario(p).config.los.speed_mps == 0.3


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda s: s + "colour = 'red'\n", "colour: unknown key"),
        (lambda s: s.replace("[start]", "[start]\nspeed = 1"), "start.speed: unknown key"),
        (lambda s: s.replace("position = [10.0, 3.0]", "position = [99.0, 3.0]"), "goal.position: (99, 3) is outside the map"),
        (lambda s: s.replace("pose = [2.0, 3.0, 0.0]", "pose = [-0.05, 3.0, 0.0]"), "start.pose"),
        (lambda s: s + "[[obstacles]]\nkind = 'circle'\ncenter = [2.1, 3.0]\nradius = 0.5\n", "start.pose: (2, 3) is inside an obstacle"),
        (lambda s: s + "[[obstacles]]\nkind = 'circle'\ncenter = [2.6, 3.0]\nradius = 0.5\n", "within the hull radius"),
        (lambda s: s + "[[obstacles]]\nkind = 'box'\ncenter = [10.0, 3.0]\nsize = [1, 1]\n", "goal.position: (10, 3) is inside a static obstacle"),
        (lambda s: s + "[[obstacles]]\nkind = 'hexagon'\ncenter = [5.0, 3.0]\n", "obstacles[0].kind"),
        (lambda s: s + "[[obstacles]]\nkind = 'circle'\ncenter = [5.0, 3.0]\n", "obstacles[0].radius"),
        (lambda s: s + "[[obstacles]]\nkind = 'circle'\ncenter = [5.0, 3.0]\nradius = 0.2\nspin = 1\n", "obstacles[0].spin: unknown key"),
        (lambda s: s.replace("time_limit_s = 60.0", "time_limit_s = -1"), "time_limit_s: must be > 0"),
        (lambda s: s.replace('builtin = "mclab"', 'builtin = "atlantis"'), "unknown built-in map"),
        (lambda s: s.replace('builtin = "mclab"', 'file = "nope.yaml"'), "map file not found"),
        (lambda s: s.replace("[goal]\nposition = [10.0, 3.0]", "[goal]"), "give exactly one of position"),
        (lambda s: s + "[config.los]\nspeed = 1\n", "config: los.speed: unknown key"),
        (lambda s: s.replace("pose = [2.0, 3.0, 0.0]", "pose = [2.0, 3.0]"), "start.pose: expected a list of 3"),
        (lambda s: s.replace("[map]", "[map]\nknown = 'yes'"), "map.known: expected true or false"),
    ],
)
def test_bad_scenarios_name_the_problem(tmp_path, mutate, needle):
    p = write(tmp_path, mutate(textwrap.dedent(BASE)))
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert needle in msg, msg
    assert "\n" not in msg


def test_not_toml_and_unknown_name(tmp_path):
    p = write(tmp_path, "name = [")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("no-such-scenario")


def _polygon(n):
    pts = ", ".join(f"[{5.0 + 0.5 * np.cos(2 * np.pi * i / n):.3f}, {1.5 + 0.5 * np.sin(2 * np.pi * i / n):.3f}]"
                    for i in range(n))
    return f"[[obstacles]]\nkind = 'polygon'\npoints = [{pts}]\n"


_CIRCLE = "[[obstacles]]\nkind = 'circle'\ncenter = [5.0, 1.5]\nradius = 0.2\n"


@pytest.mark.parametrize("mutate, needle", [
    (lambda s: s.replace("time_limit_s = 60.0", "time_limit_s = 1e9"),
     "time_limit_s: must be <= 86400 (allowed range (0, 86400]), got 1000000000.0"),
    (lambda s: s + _polygon(20_000), "obstacles[0].points: needs 3 to 256 [x, y] points, got 20000"),
    (lambda s: s + _CIRCLE * 257, "obstacles: at most 256 entries, got 257"),
    (lambda s: s + _CIRCLE.replace("0.2", "1e308"), "obstacles[0].radius: must be <= 100"),
    (lambda s: s + _CIRCLE.replace("[5.0, 1.5]", "[5.0, 1e308]"), "obstacles[0].center[1]: must be <= 10000"),
    (lambda s: s + _CIRCLE + "velocity = [1e9, 0.0]\n", "obstacles[0].velocity[0]: must be <= 10"),
    (lambda s: s + _CIRCLE + "[[obstacles.changes]]\nat_s = -1.0\nvelocity = [0.0, 0.0]\n",
     "obstacles[0].changes[0].at_s: must be >= 0"),
    (lambda s: s.replace("pose = [2.0, 3.0, 0.0]", "pose = [2.0, 3.0, 1e300]"), "start.pose[2]: must be <= 2pi"),
    (lambda s: s.replace("position = [10.0, 3.0]", "waypoints = [" + "[10.0, 3.0], " * 1001 + "]"),
     "goal.waypoints: needs 1 to 1000 [x, y], got 1001"),
    (lambda s: s + "[sensors]\nmocap_freezes = [" + "[1.0, 2.0], " * 1001 + "]\n",
     "sensors.mocap_freezes: at most 1000 entries, got 1001"),
    (lambda s: s + "[sensors.slam]\nnoise_m = 1e308\n", "sensors.slam.noise_m: must be <= 10"),
    (lambda s: s + "[sensors.slam]\ndrift_mps = [0.0, nan]\n", "sensors.slam.drift_mps[1]: must be a finite number"),
    (lambda s: s + "[config.dw]\nextension_s = 1e9\n", "config: dw.extension_s: must be <= 10"),
    (lambda s: s + "[config.loop]\ncontrol_hz = 1e9\n", "config: loop.control_hz: must be <= 200"),
    (lambda s: s + "[config.vessel]\nthrust_max_n = 1e308\n", "config: vessel.thrust_max_n: must be <= 100"),
    (lambda s: s + "x = " + "[" * 100_000 + "]" * 100_000 + "\n", "not valid TOML: nested deeper than 16"),
])
def test_scenario_numbers_are_bounded(tmp_path, mutate, needle):
    import time

    p = write(tmp_path, mutate(textwrap.dedent(BASE)))
    t0 = time.process_time()
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg, msg
    # no hang; the 3 MB polygon file is the slowest: tomllib needs 1-3 s of CPU for it, the
    # checks after it a few ms. CPU time, so a loaded machine's waiting does not count.
    assert time.process_time() - t0 < 15.0
