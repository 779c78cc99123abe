"""Import contracts of the layers (docs/architecture.md), checked on the source: every
``import`` and ``from … import`` of ``console/`` and ``sim/``, those inside functions too.

A contract names the modules it governs (a dotted prefix), and what they may or may not
import of the project. Third-party and standard-library imports are not the contracts'
business. The checker is tried on a made-up tree with a forbidden import, so it can fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from _helpers import REPO_ROOT

PACKAGES = ("console", "sim")

# (governed prefix, "only" | "not", prefixes, why)
CONTRACTS: tuple[tuple[str, str, tuple[str, ...], str], ...] = (
    ("console.gnc", "only", ("console.gnc", "console.config"),
     "the GNC core is pure: arrays and config in, results out"),
    ("console.missions", "only", ("console.missions", "console.gnc", "console.config"),
     "the mission and obstacle model is shared by the simulator, the hardware and the "
     "console: it builds on the core only"),
    ("console.clocks", "only", ("console.clocks",),
     "the clocks are a leaf the simulator and the drivers may use"),
    ("console.runtime", "not", ("console.apps", "console.api", "console.web", "console.io",
                                "console.live", "console.recording"),
     "the run-time layer gets its backend handed in; recordings and the console build on it"),
    ("console.live", "not", ("console.apps", "console.api", "console.web", "console.io"),
     "the live console gets its device backend from the application (a factory)"),
    *(("console.runtime." + m, "not", ("sim",),
       "the loop, its safety layer and the commands run the same on every backend; only the "
       "session's simulator shortcut and the live console (whose default backend is the "
       "simulator) name the simulator")
      for m in ("loop", "safety", "commands")),
    ("console.recording", "not", ("console.apps", "console.api", "console.web",
                                  "console.io", "console.live"),
     "recording, replay and reports work on logs, not on devices or the web"),
    ("console.io", "only", ("console.io", "console.gnc", "console.config",
                            "console.clocks"),
     "the device drivers build on the core's types and the clocks only"),
    ("console.api", "not", ("console.io", "console.apps"),
     "the API does not drive devices or start applications"),
    ("console.web", "not", ("console.io", "console.apps"), "the view does not drive devices"),
    ("sim", "only", ("sim", "console.config", "console.clocks", "console.gnc",
                     "console.io", "console.missions"),
     "the simulator builds on the core, the missions and the device protocols, never on "
     "the runtime"),
)


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, dict[str, int]]:
    """``{module: {imported project module: first line}}`` for every module of ``root``'s
    packages; relative imports resolved, ``from pkg import mod`` taken as ``pkg.mod`` when
    that module exists."""
    files = {_module_name(root, p): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}
    graph: dict[str, dict[str, int]] = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        out: dict[str, int] = {}

        def add(name: str, line: int) -> None:
            while name and name not in files:
                name = name.rpartition(".")[0]
            if name and name != mod:
                out.setdefault(name, line)

        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] in PACKAGES:
                        add(a.name, node.lineno)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")
                    base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                if target.split(".")[0] not in PACKAGES:
                    continue
                for a in node.names:
                    full = f"{target}.{a.name}"
                    add(full if full in files else target, node.lineno)
        graph[mod] = out
    return graph


EXCEPTIONS: dict[tuple[str, str], str] = {
    ("console.missions.scenario", "sim.slam_survey"):
        "a scenario with [map] survey = true has its prior map made by a simulated survey "
        "run (inside a function, only for such scenarios); the hardware has no use for it",
}
"""(module, import) pairs a contract lets through, each with its reason (keep this short)."""


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations(graph: dict[str, dict[str, int]]) -> list[str]:
    out = []
    for gov, rule, prefixes, why in CONTRACTS:
        for mod, deps in graph.items():
            if not _under(mod, gov):
                continue
            for dep, line in deps.items():
                if (mod, dep) in EXCEPTIONS:
                    continue
                hit = any(_under(dep, p) for p in prefixes)
                if (rule == "only" and not hit) or (rule == "not" and hit):
                    out.append(f"{mod}:{line} imports {dep} ({gov}: {why})")
    return out


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, {}):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_layers_keep_their_import_contracts():
    graph = import_graph(REPO_ROOT)
    assert "console.gnc.dwa" in graph and "sim.backend" in graph
    assert violations(graph) == []


def test_no_import_cycles_in_console_and_sim():
    assert cycles(import_graph(REPO_ROOT)) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
    return tmp_path


@pytest.mark.parametrize("files, expect", [
    # an import inside a function of the core
    ({"console/gnc/dwa.py": "def f():\n    from sim.backend import SimBackend\n",
      "sim/backend.py": ""}, "console.gnc.dwa:2 imports sim.backend"),
    # the core reaching the runtime through a relative import
    ({"console/gnc/__init__.py": "", "console/gnc/stack.py": "from .. import runtime\n",
      "console/runtime.py": ""}, "console.gnc.stack:1 imports console.runtime"),
    # the view importing a device driver
    ({"console/web/scene.py": "import console.io.rplidar\n", "console/io/__init__.py": "",
      "console/io/rplidar.py": ""}, "console.web.scene:1 imports console.io.rplidar"),
    # the simulator importing the runtime
    ({"sim/emulators/world.py": "from console.runtime.loop import WallClock\n",
      "console/runtime/loop.py": ""}, "sim.emulators.world:1 imports console.runtime.loop"),
    # the mission model importing the simulator
    ({"console/missions/scenario.py": "from sim.slam_sim import SlamFaults\n",
      "sim/slam_sim.py": ""}, "console.missions.scenario:1 imports sim.slam_sim"),
    # the loop reaching for the simulator inside a function
    ({"console/runtime/loop.py": "def f():\n    from sim.backend import SimBackend\n",
      "sim/backend.py": ""}, "console.runtime.loop:2 imports sim.backend"),
    # the live runtime importing a device driver
    ({"console/live/runtime.py": "from console.io.hardware import HardwareBackend\n",
      "console/io/hardware.py": ""}, "console.live.runtime:1 imports console.io.hardware"),
])
def test_a_forbidden_import_is_caught(tmp_path, files, expect):
    found = violations(import_graph(_tree(tmp_path, files)))
    assert any(v.startswith(expect) for v in found), found


def test_an_import_cycle_is_caught(tmp_path):
    root = _tree(tmp_path, {
        "console/runtime.py": "def f():\n    from console import replay\n",
        "console/replay.py": "from console.server import X\n",
        "console/server.py": "import console.runtime\n",
        "console/cli.py": "from console import runtime\n",
    })
    assert cycles(import_graph(root)) == [["console.replay", "console.runtime", "console.server"]]


# ------------------------------------------------------------------ one session assembly
ASSEMBLED_IN = "console/runtime/session.py"
ASSEMBLY = ("GNCStack", "GNCLoop")


def assembly_sites(root: Path) -> list[str]:
    """``file:line Name(`` for every call that builds a stack or a loop outside
    ``console/runtime/session.py`` (the one place a run is put together, issue 16 item 2)."""
    out = []
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            rel = p.relative_to(root).as_posix()
            if rel == ASSEMBLED_IN:
                continue
            for node in ast.walk(ast.parse(p.read_text(), str(p))):
                if isinstance(node, ast.Call):
                    f = node.func
                    name = f.id if isinstance(f, ast.Name) else \
                        f.attr if isinstance(f, ast.Attribute) else None
                    if name in ASSEMBLY:
                        out.append(f"{rel}:{node.lineno} {name}(")
    return out


def test_stack_and_loop_are_built_only_by_the_session():
    assert (REPO_ROOT / ASSEMBLED_IN).exists()
    assert assembly_sites(REPO_ROOT) == []


def test_a_second_assembly_is_caught(tmp_path):
    root = _tree(tmp_path, {
        ASSEMBLED_IN: "def build():\n    return GNCLoop(GNCStack(cfg), be, clock, cfg)\n",
        "console/runner.py": "import console.gnc.stack as s\n\ndef run():\n    st = s.GNCStack(c)\n",
    })
    assert assembly_sites(root) == ["console/runner.py:4 GNCStack("]
