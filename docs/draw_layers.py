"""Draw docs/architecture-layers.png from the code's imports: ``python docs/draw_layers.py``.

Each box is a package (or a top-level module) of ``console/`` and ``sim/``, its width its
lines of code; each box stands on the floor above everything it imports (the longest import
chain below it); an arrow is "imports". The import graph is the one
``tests/test_architecture.py`` checks, so the picture and the contracts cannot disagree.
Needs matplotlib (the ``report`` extra).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from test_architecture import EXCEPTIONS, import_graph  # noqa: E402

PACKAGES = ("gnc", "api", "web", "io", "runtime", "recording", "apps", "missions", "logs", "live")


def box(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "sim":
        return "sim/emulators" if len(parts) > 1 and parts[1] == "emulators" else "sim"
    if len(parts) >= 2 and parts[1] in PACKAGES:
        return "/".join(parts[:2])
    return "/".join(parts) + ".py"


def boxes() -> tuple[dict[str, int], dict[str, set[str]]]:
    graph = import_graph(ROOT)
    lines: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        if mod == "console":  # the empty package marker
            continue
        rel = mod.replace(".", "/")
        p = ROOT / (rel + ".py")
        if not p.exists():
            p = ROOT / rel / "__init__.py"
        b = box(mod)
        lines[b] = lines.get(b, 0) + len(p.read_text().splitlines())
        for dep in deps:
            if (mod, dep) in EXCEPTIONS:
                continue
            d = box(dep)
            if d != b:
                edges.setdefault(b, set()).add(d)
    return lines, edges


def floors(lines: dict[str, int], edges: dict[str, set[str]]) -> dict[str, int]:
    memo: dict[str, int] = {}

    def floor(b: str, seen: tuple[str, ...] = ()) -> int:
        if b in memo:
            return memo[b]
        if b in seen:
            raise SystemExit(f"import cycle between packages: {' -> '.join(seen + (b,))}")
        below = [floor(d, seen + (b,)) for d in edges.get(b, ())]
        memo[b] = 1 + max(below, default=-1)
        return memo[b]

    return {b: floor(b) for b in lines}


def draw(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, Rectangle

    lines, edges = boxes()
    fl = floors(lines, edges)
    top = max(fl.values())
    rows: dict[int, list[str]] = {}
    for b in sorted(lines, key=lambda b: -lines[b]):
        rows.setdefault(fl[b], []).append(b)
    width = 10.0
    pos: dict[str, tuple[float, float, float]] = {}
    for f, bs in rows.items():
        total = sum(max(lines[b], 400) for b in bs)
        gap = 0.15
        scale = (width - gap * (len(bs) - 1)) / total
        x = 0.0
        for b in bs:
            w = max(lines[b], 400) * scale
            pos[b] = (x, f * 1.0, w)
            x += w + gap
    fig, ax = plt.subplots(figsize=(12, 1.0 + 0.9 * (top + 1)))
    for b, (x, y, w) in pos.items():
        core = b.startswith("console/gnc")
        simu = b.startswith("sim")
        colour = "#c9dcef" if not simu else "#f3d3d8"
        if core:
            colour = "#b7d7b0"
        ax.add_patch(Rectangle((x, y), w, 0.55, facecolor=colour, edgecolor="#33475b"))
        ax.text(x + 0.05, y + 0.36, b, fontsize=9, weight="bold", va="center")
        ax.text(x + 0.05, y + 0.14, f"{lines[b]} lines", fontsize=7, va="center", color="#555")
    for b, ds in edges.items():
        x0, y0, w0 = pos[b]
        for d in ds:
            x1, y1, w1 = pos[d]
            ax.add_patch(FancyArrowPatch((x0 + w0 / 2, y0), (x1 + w1 / 2, y1 + 0.55),
                                         arrowstyle="-|>", mutation_scale=7, color="#8899aa",
                                         lw=0.5, alpha=0.6, connectionstyle="arc3,rad=0.05"))
    ax.set_xlim(-0.1, width + 0.1)
    ax.set_ylim(-0.2, top + 0.8)
    ax.axis("off")
    ax.set_title("usv-console: packages by floor (a box stands above all it imports; "
                 "arrow = imports)", fontsize=10, loc="left")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    target = ROOT / "docs" / "architecture-layers.png"
    draw(target)
    print(target)
