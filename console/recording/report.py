"""Figures of a recorded run (issue #9, item 3): ``usv-console report FILE.mcap --out DIR``.

PNG figures in the spirit of the thesis' chapter 7, and one HTML page that shows them:

=================  ===========================================================  ==========
file               content                                                      thesis
=================  ===========================================================  ==========
map.png            the map the vessel built, the planned (and re-planned) path,  7.9
                   the trail, the chosen DW trajectories (one a second), the
                   scenario's obstacles
map_detail.png     close-up at the tick of the closest approach: every DW        7.10
                   candidate's end point (admissible or not), the chosen
                   trajectory, the obstacle there and then
positions.png      x (north) and y (east) over time: motion capture, SLAM,       7.1, 7.2
                   fused, truth; and each one's distance to the truth
fusion.png         position fusion weights per source (eq. 6.32) and σ_pos       7.3
                   (eq. 6.33); dead reckoning and failsafe stops shaded
velocity.png       velocity command (guidance), reference (filter) and           7.21, 7.22
                   estimate, north and east, and the speed
clearance.png      hull clearance to the nearest obstacle over time: in the      —
                   true world (simulator logs) and in the vessel's own map
index.html         all of the above with a summary table and the events
=================  ===========================================================  ==========

Every map is drawn as the console draws it (console/web/viewframe.py): east (world y) to
the right, north (world x) up.  matplotlib is an optional extra (``pip install
'usv-console[report]'``); it is imported on first use, with the Agg backend.
"""

from __future__ import annotations

import argparse
import html
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from console.recording.reader import LogError, MapFrame, McapLog

__all__ = ["FIGURES", "ReportError", "add_parser", "main", "write_report"]

FIGURES = ("map", "map_detail", "positions", "fusion", "velocity", "clearance")
"""Every figure :func:`write_report` writes, as ``NAME.png``."""

CAPTIONS = {
    "map": ("Map, path, trail and chosen Dynamic Window trajectories (cf. thesis fig. 7.9). "
            "Black: occupied cells of the vessel's map at the end of the run (prior, laser hits, "
            "visible virtual cells); grey: never seen. North up, east right."),
    "map_detail": ("Close-up at the guidance tick of the closest approach (cf. fig. 7.10): the end "
                   "point of every DW candidate (green admissible, red not), the chosen trajectory "
                   "with its acceleration / constant-velocity / extension phases, and the obstacles "
                   "at that time."),
    "positions": ("Raw and fused positions over time (cf. figs. 7.1 and 7.2): motion capture, "
                  "SLAM, the fused estimate the controller used, and the simulator's truth; the "
                  "bottom panel is each one's distance to the truth."),
    "fusion": ("Fusion weights (cf. fig. 7.3): inverse-variance position weight of each source "
               "(eq. 6.32) and the fused position standard deviation (eq. 6.33). Shaded: dead "
               "reckoning (orange) and failsafe stop (red)."),
    "velocity": ("Velocity command against estimate (cf. figs. 7.21 and 7.22): the guidance "
                 "command (DW or LOS), the reference filter's output the controller tracks, and "
                 "the observer's estimate, north and east, and the speeds."),
    "clearance": ("Clearance of the hull to the nearest obstacle over time: in the true world "
                  "(walls and obstacles, moving ones included) and in the vessel's own map of "
                  "the time. Dashed: d_b, the clearance at which the DW's β switches (eq. 6.19)."),
}

C = {"mocap": "#00a0a0", "slam": "#9600c8", "fused": "#1f4fd0", "truth": "#222222",
     "path": "#1a9a35", "replan": "#8fd19e", "dw": "#e07000", "cmd": "#e07000",
     "ref": "#c03060", "est": "#1f4fd0", "goal": "#d02010", "obstacle": "#b03000",
     "ok": "#2ca02c", "bad": "#d62728", "map_clear": "#9600c8"}


class ReportError(ValueError):
    """A report cannot be made (matplotlib missing, bad log, output not writable)."""


def _mpl():
    """matplotlib with the Agg backend, or a clear :class:`ReportError`."""
    try:
        import matplotlib
    except ImportError:
        raise ReportError("reports need matplotlib: pip install 'usv-console[report]' "
                          "(or pip install 'matplotlib>=3.7')") from None
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure


# ------------------------------------------------------------------------------ data
class _Data:
    """Everything the figures need, extracted once from the log."""

    def __init__(self, log: McapLog) -> None:
        self.log = log
        self.cfg = log.config()
        self.hull = float(self.cfg.vessel.hull_radius_m)
        try:
            self.scenario = log.scenario()
        except LogError:
            self.scenario = None
        self.poses = {k: log.poses(f"/pose/{k}") for k in ("mocap", "slam", "fused", "truth")}
        self.maps = log.maps()
        self.map = self.maps[-1] if self.maps else None
        self.paths = log.paths()
        self.dw = log.dw()
        self.events = log.events()
        self.velocity = log.table("/velocity")
        self.cmd = log.table("/cmd/velocity")
        self.thrust = log.table("/cmd/thrust")
        self.fusion = log.table("/fusion")
        self.t_end = log.t_end
        self.clearance = self._clearance()

    def trail(self) -> tuple[np.ndarray, np.ndarray]:
        """The best trajectory there is: truth (simulator), else the fused estimate."""
        t, p = self.poses["truth"]
        if len(t):
            return t, p
        return self.poses["fused"]

    def _clearance(self) -> dict[str, Any]:
        """Hull clearance at ~5 Hz: in the true world and in the map of the time."""
        t_all, p_all = self.trail()
        out: dict[str, Any] = {"t": np.zeros(0), "world": None, "map": None}
        if not len(t_all):
            return out
        step = max(1, int(round(0.2 / max(1e-3, float(np.median(np.diff(t_all))) if len(t_all) > 1 else 0.2))))
        t, p = t_all[::step], p_all[::step, :2]
        out["t"] = t
        sc = self.scenario
        if sc is not None:
            from sim.backend import WallClearance

            walls = WallClearance(sc.truth_map)
            d = np.array([walls.distance(q) for q in p])
            if sc.obstacles:
                world = sc.world()
                d = np.minimum(d, np.array([float(world.signed_distance(q[None, :], float(ti))[0])
                                            for ti, q in zip(t, p)]))
            out["world"] = d - self.hull
        if self.maps:
            from scipy.ndimage import distance_transform_edt

            times = np.array([m.t for m in self.maps])
            dm = np.full(len(t), np.nan)
            cache: dict[int, np.ndarray] = {}
            for i, (ti, q) in enumerate(zip(t, p)):
                k = int(np.searchsorted(times, ti, side="right")) - 1
                if k < 0:
                    continue
                m = self.maps[k]
                if k not in cache:
                    occ = m.data > 50
                    cache[k] = (distance_transform_edt(~occ) * m.resolution if occ.any()
                                else np.full(occ.shape, np.inf))
                c = np.floor((q - np.asarray(m.origin)) / m.resolution).astype(int)
                if 0 <= c[0] < m.data.shape[0] and 0 <= c[1] < m.data.shape[1]:
                    # cell centre to cell centre, less half a cell: the near edge of the cell
                    dm[i] = cache[k][c[0], c[1]] - 0.5 * m.resolution
            out["map"] = dm - self.hull
        return out

    def closest_time(self) -> float | None:
        """Time of the smallest clearance (true world if known, else the map) [s]."""
        cl = self.clearance
        for key in ("world", "map"):
            v = cl.get(key)
            if v is not None and len(v) and np.isfinite(v).any():
                return float(cl["t"][int(np.nanargmin(v))])
        return None

    def pose_at(self, t: float) -> np.ndarray | None:
        """The trail's pose (truth, else fused) at the last sample at or before ``t``."""
        tt, tp = self.trail()
        if not len(tt):
            return None
        i = max(0, int(np.searchsorted(tt, t, side="right")) - 1)
        return tp[i]

    def tracks_at(self, t: float) -> list[dict]:
        """The ``/tracks`` message of the guidance tick at or before ``t``."""
        msgs = self.log.messages("/tracks")
        best: list[dict] = []
        for ns, m in msgs:
            if ns * 1e-9 > t + 1e-9:
                break
            best = list(m.get("tracks") or [])
        return best

    def outcome(self) -> str:
        kinds = [e["kind"] for e in self.events]
        w = self.clearance.get("world")
        if w is not None and len(w) and np.nanmin(w) < 0:
            k = int(np.nanargmin(w < 0))
            return f"collision at {self.clearance['t'][k]:.1f} s"
        if "goal_reached" in kinds:
            t = next(e["t"] for e in self.events if e["kind"] == "goal_reached")
            return f"goal reached at {t:.1f} s"
        if "no_path" in kinds:
            return "no path"
        return f"log ends at {self.t_end:.1f} s"


# ------------------------------------------------------------------------------ drawing helpers
def _map_rgb(m: MapFrame) -> np.ndarray:
    """RGB image of a map, rows = ix (north), columns = iy (east)."""
    d = m.data
    img = np.empty(d.shape + (3,), dtype=np.uint8)
    img[:] = (217, 217, 217)                  # unknown
    img[(d >= 0) & (d <= 50)] = (255, 255, 255)  # free
    img[d > 50] = (32, 32, 32)                 # occupied
    return img


def _draw_map(ax: Any, m: MapFrame | None) -> None:
    if m is None:
        return
    x0, x1, y0, y1 = m.extent()
    # imshow rows run along world x (north, up), columns along world y (east, right)
    ax.imshow(_map_rgb(m), origin="lower", extent=(y0, y1, x0, x1), interpolation="nearest",
              zorder=0)


def _ne(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World (x north, y east) points -> plot (horizontal east, vertical north)."""
    a = np.asarray(xy, dtype=float).reshape(-1, 2)
    return a[:, 1], a[:, 0]


def _hull(pose: np.ndarray, r: float) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, 60)
    return np.column_stack([pose[0] + r * np.cos(a), pose[1] + r * np.sin(a)])


def _obstacle_outlines(ax: Any, sc: Any, t: float, *, label: str | None, ls: str = "-",
                       lw: float = 1.6, alpha: float = 1.0) -> None:
    if sc is None:
        return
    first = True
    for o in sc.obstacles:
        poly = o.polygon(t)
        e, n = _ne(np.vstack([poly, poly[:1]]))
        col = "#7a7a7a" if o.virtual else C["obstacle"]
        ax.plot(e, n, ls, color=col, lw=lw, alpha=alpha, zorder=4,
                label=label if first and label else None)
        first = False


def _bounds(d: _Data, margin: float = 1.0) -> tuple[float, float, float, float]:
    """Plot window (east0, east1, north0, north1): trail, paths, goal; inside the map."""
    pts = [d.trail()[1][:, :2]]
    for pf in d.paths:
        pts.append(pf.points)
        pts.append(pf.waypoints)
    if d.scenario is not None:
        pts.append(np.asarray(d.scenario.start[:2])[None, :])
        pts.append(d.scenario.waypoints)
        for o in d.scenario.obstacles:
            pts.append(o.polygon(0.0))
    a = np.vstack([p.reshape(-1, 2) for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 2))
    lo, hi = a.min(axis=0) - margin, a.max(axis=0) + margin
    if d.map is not None:
        # widen to the basin's free area across the track, so the walls are in view
        free = (d.map.data >= 0) & (d.map.data <= 50)
        idx = np.argwhere(free)
        if len(idx):
            res, o = d.map.resolution, np.asarray(d.map.origin)
            flo, fhi = o + idx.min(axis=0) * res - 0.3, o + (idx.max(axis=0) + 1) * res + 0.3
            if fhi[1] - flo[1] < 12.0:
                lo[1], hi[1] = min(lo[1], flo[1]), max(hi[1], fhi[1])
            lo, hi = np.maximum(lo, flo), np.minimum(hi, fhi)
    return float(lo[1]), float(hi[1]), float(lo[0]), float(hi[0])


def _axes_ne(ax: Any, box: tuple[float, float, float, float]) -> None:
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.set_xlabel("y (east) [m]")
    ax.set_ylabel("x (north) [m]")
    ax.grid(True, color="#bbbbbb", lw=0.4, alpha=0.6)


def _spans(ax: Any, t: np.ndarray, flag: np.ndarray, color: str, label: str) -> None:
    """Shade the time spans where ``flag`` is set."""
    if not len(t):
        return
    f = np.asarray(flag, dtype=float) > 0.5
    first = True
    i = 0
    n = len(f)
    while i < n:
        if f[i]:
            j = i
            while j + 1 < n and f[j + 1]:
                j += 1
            ax.axvspan(t[i], t[min(j + 1, n - 1)], color=color, alpha=0.18, lw=0,
                       label=label if first else None)
            first = False
            i = j + 1
        else:
            i += 1


def _gapped(t: np.ndarray, y: np.ndarray, gap_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN where samples are more than ``gap_s`` apart, so a line is not drawn across
    an outage (no valid estimate during a failsafe stop)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) < 2:
        return t, y
    cut = np.nonzero(np.diff(t) > gap_s)[0] + 1
    if not len(cut):
        return t, y
    return np.insert(t, cut, np.nan), np.insert(y, cut, np.nan, axis=0)


def _save(fig: Any, path: Path, dpi: int) -> None:
    fig.savefig(path, dpi=dpi)


# ------------------------------------------------------------------------------ figures
def fig_map(d: _Data, Figure: Any) -> Any:
    box = _bounds(d)
    w, h = box[1] - box[0], box[3] - box[2]
    height = 9.0
    width = min(16.0, max(6.0, height * w / max(h, 1e-3) + 3.0))
    fig = Figure(figsize=(width, height), layout="constrained")
    ax = fig.add_subplot()
    _draw_map(ax, d.map)
    sc = d.scenario
    # obstacles: outline at the start (dashed) and, moving ones, where they ended, with tracks
    if sc is not None and sc.obstacles:
        _obstacle_outlines(ax, sc, 0.0, label="obstacle at t = 0", ls="--", lw=1.2)
        t_cl = d.closest_time()
        if any(o.moving for o in sc.obstacles) and t_cl is not None:
            _obstacle_outlines(ax, sc, t_cl, label=f"obstacle at closest approach ({t_cl:.1f} s)",
                               lw=1.6)
            ts = np.linspace(0.0, d.t_end, 200)
            first = True
            for o in sc.obstacles:
                if o.moving:
                    e, n = _ne(np.array([o.position(float(x)) for x in ts]))
                    ax.plot(e, n, ":", color=C["obstacle"], lw=1.0, zorder=3,
                            label="obstacle track" if first else None)
                    first = False
    # paths: the first plan, re-plans lighter, the last one on top
    plans = [p for p in d.paths if len(p.points)]
    for i, pf in enumerate(plans):
        e, n = _ne(pf.points)
        if i == 0:
            ax.plot(e, n, "-", color=C["path"], lw=2.0, zorder=5, label="planned path (A*)")
        else:
            ax.plot(e, n, "-", color=C["replan"], lw=1.2, zorder=5,
                    label=f"re-planned paths ({len(plans) - 1})" if i == 1 else None)
    # chosen DW trajectories, one a second
    if d.dw:
        every = max(1, int(round(1.0 / max(1e-3, d.cfg.loop.guidance_period_s))))
        first = True
        for k, (_t, m) in enumerate(d.dw):
            ch = m.get("chosen")
            if k % every or not ch or not ch.get("trajectory"):
                continue
            tr = np.array([[np.nan if v is None else v for v in row] for row in ch["trajectory"]])
            e, n = _ne(tr)
            ax.plot(e, n, "-", color=C["dw"], lw=0.8, alpha=0.7, zorder=6,
                    label="chosen DW trajectory (1 per s)" if first else None)
            first = False
    # trails
    tt, tp = d.poses["truth"]
    if len(tt):
        e, n = _ne(tp[:, :2])
        ax.plot(e, n, "-", color=C["truth"], lw=1.0, zorder=7, label="trail (truth)")
    ft, fp = d.poses["fused"]
    if len(ft):
        _, xy = _gapped(ft, fp[:, :2])
        e, n = _ne(xy)
        ax.plot(e, n, "--", color=C["fused"], lw=1.4, zorder=8, label="trail (fused estimate)")
    # the hull at the closest approach
    t_cl = d.closest_time()
    if t_cl is not None:
        q = d.pose_at(t_cl)
        if q is not None:
            e, n = _ne(_hull(q, d.hull))
            ax.plot(e, n, "-", color=C["fused"], lw=1.6, zorder=8,
                    label=f"hull at closest approach ({t_cl:.1f} s)")
    # start, goal, waypoints
    if sc is not None:
        ax.plot(sc.start[1], sc.start[0], "^", color="#1060c0", ms=9, zorder=9, label="start")
        wps = sc.waypoints
    else:
        wps = plans[-1].waypoints if plans else np.zeros((0, 2))
    if len(wps):
        if len(wps) > 1:
            e, n = _ne(wps[:-1])
            ax.plot(e, n, "o", color="#ff9900", ms=6, zorder=9, label="waypoints")
        ax.plot(wps[-1][1], wps[-1][0], "*", color=C["goal"], ms=15, zorder=9, label="goal")
    _axes_ne(ax, box)
    ax.set_title(f"{d.log.scenario_name}: map, path, trail, DW trajectories")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    return fig


def _closest_tick(d: _Data) -> int | None:
    """Index into ``d.dw`` of the tick nearest the closest approach."""
    if not d.dw:
        return None
    cl = d.clearance
    key = "world" if cl.get("world") is not None else "map"
    vals = cl.get(key)
    times = np.array([t for t, _ in d.dw])
    if vals is None or not len(vals) or not np.isfinite(vals).any():
        return len(d.dw) // 2
    t_min = float(cl["t"][int(np.nanargmin(vals))])
    return int(np.argmin(np.abs(times - t_min)))


def fig_map_detail(d: _Data, Figure: Any) -> Any:
    fig = Figure(figsize=(10.0, 5.6), layout="constrained")
    ax = fig.add_subplot()
    k = _closest_tick(d)
    if k is None:
        ax.text(0.5, 0.5, "no Dynamic Window ticks in this log", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return fig
    t, m = d.dw[k]
    mt = np.array([mf.t for mf in d.maps]) if d.maps else np.zeros(0)
    j = int(np.searchsorted(mt, t, side="right")) - 1 if len(mt) else -1
    _draw_map(ax, d.maps[j] if j >= 0 else d.map)
    ft, fp = d.poses["fused"]
    i = int(np.searchsorted(ft, t, side="right")) - 1 if len(ft) else -1
    pos = fp[i, :2] if i >= 0 else np.zeros(2)
    cand = m["candidates"]
    tips = np.array([[np.nan if v is None else v for v in row] for row in cand["tip"]], dtype=float)
    adm = np.asarray(cand["admissible"], dtype=bool)
    if len(tips):
        e, n = _ne(tips[adm])
        ax.plot(e, n, "o", color=C["ok"], ms=3.5, zorder=6, label=f"admissible end points ({adm.sum()})")
        e, n = _ne(tips[~adm])
        ax.plot(e, n, "x", color=C["bad"], ms=4, zorder=6, label=f"inadmissible end points ({(~adm).sum()})")
    ch = m.get("chosen")
    ph = m.get("phases", {})
    if ch and ch.get("trajectory"):
        tr = np.array([[np.nan if v is None else v for v in row] for row in ch["trajectory"]])
        na, nc = int(ph.get("n_accel", 0)), int(ph.get("n_const", 0))
        segs = [(0, na + 1, "-", "acceleration phase"), (na, na + nc + 1, "--", "constant velocity"),
                (na + nc, len(tr), ":", "extension (checked only)")]
        for a, b, ls, lab in segs:
            if b - a >= 2:
                e, n = _ne(tr[a:b])
                ax.plot(e, n, ls, color=C["dw"], lw=2.2, zorder=7, label=f"chosen: {lab}")
    # trail so far, path in force, obstacles then
    if i >= 0:
        e, n = _ne(fp[: i + 1, :2])
        ax.plot(e, n, "-", color=C["fused"], lw=1.3, zorder=5, label="trail (fused)")
    plans = [p for p in d.paths if len(p.points) and p.t <= t + 1e-9]
    if plans:
        e, n = _ne(plans[-1].points)
        ax.plot(e, n, "-", color=C["path"], lw=1.6, zorder=4, label="path in force")
    _obstacle_outlines(ax, d.scenario, t, label=f"obstacle at t = {t:.1f} s (truth)")
    first = True
    for tr in d.tracks_at(t):
        c = np.asarray([np.nan if v is None else v for v in tr.get("position", (None, None))], float)
        v = np.asarray([0.0 if x is None else x for x in tr.get("velocity", (0, 0))], float)
        rad = float(tr.get("radius") or 0.2)
        if not np.all(np.isfinite(c)):
            continue
        e, n = _ne(_hull(c, rad))
        ax.plot(e, n, "-", color=C["slam"], lw=1.2, zorder=6,
                label="tracked obstacle (arrow: 4 s ahead)" if first else None)
        if np.hypot(*v) > 1e-3:
            ax.annotate("", xy=(c[1] + 4 * v[1], c[0] + 4 * v[0]), xytext=(c[1], c[0]),
                        arrowprops=dict(arrowstyle="->", color=C["slam"], lw=1.2), zorder=6)
        first = False
    e, n = _ne(_hull(pos, d.hull))
    ax.plot(e, n, "-", color=C["fused"], lw=2.0, zorder=8, label="hull")
    r = 2.0
    box = (pos[1] - r * 1.6, pos[1] + r * 1.6, pos[0] - r, pos[0] + r)
    _axes_ne(ax, box)
    score = ch.get("score") if ch else None
    parts = ""
    if ch and score is None:  # no admissible candidate: braking or the evasive fallback
        parts = " — no admissible candidate (fallback)"
    elif ch:
        parts = (f" — G = {score:.1f} = heading {ch.get('heading_term', 0):.1f} + dist "
                 f"{ch.get('dist_term', 0):.1f} + speed {ch.get('speed_term', 0):.1f}")
        if ch.get("colregs_term"):            # recordings before the critics have none
            parts += f" + COLREGS {ch['colregs_term']:.1f}"
    ax.set_title(f"Dynamic Window at t = {t:.1f} s (closest approach){parts}", fontsize=10)
    fig.legend(*ax.get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    return fig


def fig_positions(d: _Data, Figure: Any) -> Any:
    truth_t, truth_p = d.poses["truth"]
    has_truth = len(truth_t) > 1
    fig = Figure(figsize=(10.0, 8.5 if has_truth else 6.0), layout="constrained")
    axes = fig.subplots(3 if has_truth else 2, 1, sharex=True)
    styles = {"mocap": dict(ls="none", marker=".", ms=2.0), "slam": dict(ls="none", marker=".", ms=2.5),
              "fused": dict(ls="-", lw=1.3), "truth": dict(ls="--", lw=1.0)}
    names = {"mocap": "motion capture", "slam": "SLAM", "fused": "fused", "truth": "truth"}
    for col, (ax, lab) in enumerate(zip(axes[:2], ("x (north) [m]", "y (east) [m]"))):
        for k in ("mocap", "slam", "fused", "truth"):
            t, p = d.poses[k]
            if len(t):
                ax.plot(*_gapped(t, p[:, col]), color=C[k], label=names[k], **styles[k])
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.4)
    axes[0].legend(loc="best", fontsize=8, markerscale=4)
    axes[0].set_title(f"{d.log.scenario_name}: raw and fused positions")
    if has_truth:
        ax = axes[2]
        for k in ("mocap", "slam", "fused"):
            t, p = d.poses[k]
            if len(t):
                ex = np.interp(t, truth_t, truth_p[:, 0])
                ey = np.interp(t, truth_t, truth_p[:, 1])
                err = np.hypot(p[:, 0] - ex, p[:, 1] - ey)
                ax.plot(*_gapped(t, err), color=C[k], label=names[k], **styles[k])
        ax.set_yscale("log")
        ax.set_ylabel("distance to truth [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize=8, markerscale=4)
    axes[-1].set_xlabel("time [s]")
    return fig


def fig_fusion(d: _Data, Figure: Any) -> Any:
    fig = Figure(figsize=(10.0, 6.0), layout="constrained")
    ax, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    f = d.fusion
    t = f.get("t", np.zeros(0))
    if not len(t):
        ax.text(0.5, 0.5, "no /fusion messages (finite-difference estimator)", ha="center",
                va="center", transform=ax.transAxes)
    else:
        for k, lab in (("mocap", "motion capture"), ("slam", "SLAM")):
            w = f.get(f"weights.{k}")
            if w is not None:
                ax.plot(t, w, color=C[k], lw=1.5, label=f"{lab} (position)")
            hw = f.get(f"heading_weights.{k}")
            if hw is not None:
                ax.plot(t, hw, color=C[k], lw=0.9, ls="--", label=f"{lab} (heading)")
        _spans(ax, t, f.get("dead_reckoning", np.zeros(len(t))), "#ff9900", "dead reckoning")
        _spans(ax, t, f.get("failsafe", np.zeros(len(t))), "#d00000", "failsafe stop")
        sig = f.get("sigma_pos_m")
        if sig is not None and np.isfinite(sig).any():
            ax2.plot(t, sig, color=C["fused"], lw=1.2)
            if (sig[np.isfinite(sig)] > 0).all():
                ax2.set_yscale("log")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("fusion weight [–]")
    ax.set_title(f"{d.log.scenario_name}: fusion weights (eq. 6.32)")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize=8)
    ax2.set_ylabel("σ_pos fused [m]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, which="both", alpha=0.3)
    return fig


def fig_velocity(d: _Data, Figure: Any) -> Any:
    fig = Figure(figsize=(10.0, 8.0), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    c, v, th = d.cmd, d.velocity, d.thrust
    ct, cv = c.get("t", np.zeros(0)), c.get("velocity_xy")
    vt, vv = v.get("t", np.zeros(0)), v.get("v_xy")
    rt, rv = th.get("t", np.zeros(0)), th.get("velocity_ref")
    for col, (ax, lab) in enumerate(zip(axes[:2], ("v_x (north) [m/s]", "v_y (east) [m/s]"))):
        if cv is not None and len(ct):
            ax.step(ct, cv[:, col], where="post", color=C["cmd"], lw=1.3, label="command (guidance)")
        if rv is not None and len(rt):
            ax.plot(rt, rv[:, col], color=C["ref"], lw=1.0, label="reference (filter)")
        if vv is not None and len(vt):
            ax.plot(*_gapped(vt, vv[:, col]), color=C["est"], lw=1.0, label="estimate (observer)")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.4)
    ax = axes[2]
    if cv is not None and len(ct):
        ax.step(ct, np.hypot(cv[:, 0], cv[:, 1]), where="post", color=C["cmd"], lw=1.3, label="|command|")
    if vv is not None and len(vt):
        ax.plot(*_gapped(vt, np.hypot(vv[:, 0], vv[:, 1])), color=C["est"], lw=1.0, label="|estimate|")
    tt, tp = d.poses["truth"]
    if len(tt) > 2:
        dt = np.diff(tt)
        ok = dt > 0
        sp = np.hypot(np.diff(tp[:, 0])[ok] / dt[ok], np.diff(tp[:, 1])[ok] / dt[ok])
        k = 5
        if len(sp) > k:
            sp = np.convolve(sp, np.ones(k) / k, mode="same")
        ax.plot(tt[1:][ok], sp, color=C["truth"], lw=0.8, ls="--", label="|truth| (smoothed)")
    mode = c.get("mode")
    if mode is not None and len(ct):
        for mname, col in (("failsafe", "#d00000"), ("no_path", "#ff9900")):
            _spans(ax, ct, np.array([m == mname for m in mode]), col, mname)
    ax.set_ylabel("speed [m/s]")
    ax.set_xlabel("time [s]")
    ax.grid(True, alpha=0.4)
    for a in axes:
        a.legend(loc="best", fontsize=8)
    axes[0].set_title(f"{d.log.scenario_name}: velocity command vs estimate (world frame)")
    return fig


def fig_clearance(d: _Data, Figure: Any) -> Any:
    fig = Figure(figsize=(10.0, 4.5), layout="constrained")
    ax = fig.add_subplot()
    cl = d.clearance
    t = cl["t"]
    lines = []
    for key, lab, col in (("world", "true world (walls + obstacles)", C["truth"]),
                          ("map", "vessel's map of the time (static cells)", C["map_clear"])):
        vals = cl.get(key)
        if vals is None or not len(vals) or not np.isfinite(vals).any():
            continue
        ax.plot(t, vals, color=col, lw=1.3, label=lab)
        i = int(np.nanargmin(vals))
        ax.plot(t[i], vals[i], "o", color=col, ms=6)
        ax.annotate(f"min {vals[i]:.2f} m at {t[i]:.1f} s", (t[i], vals[i]), textcoords="offset points",
                    xytext=(10, 10) if key == "world" else (10, -14), fontsize=8, color=col)
        lines.append(key)
    ax.axhline(0.0, color="#d00000", lw=1.0, label="contact (clearance 0)")
    ax.axhline(float(d.cfg.dw.d_b_m), color="#555555", lw=0.9, ls="--", label=f"d_b = {d.cfg.dw.d_b_m:g} m")
    finite = np.concatenate([v[np.isfinite(v)] for k in lines if (v := cl.get(k)) is not None] or [np.zeros(1)])
    top = min(float(np.percentile(finite, 95)) * 1.2 + 0.2, 8.0) if len(finite) else 3.0
    ax.set_ylim(min(-0.1, float(finite.min()) - 0.1) if len(finite) else -0.1, max(top, d.cfg.dw.d_b_m * 2))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("hull clearance [m]")
    ax.set_title(f"{d.log.scenario_name}: clearance to the nearest obstacle "
                 f"(hull radius {d.hull:.3f} m subtracted)")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize=8)
    return fig


_DRAW = {"map": fig_map, "map_detail": fig_map_detail, "positions": fig_positions,
         "fusion": fig_fusion, "velocity": fig_velocity, "clearance": fig_clearance}


# ------------------------------------------------------------------------------ report
def summary(d: _Data) -> dict[str, Any]:
    """Numbers for the report's header table (also written as summary.json)."""
    t, p = d.trail()
    travelled = float(np.sum(np.hypot(*np.diff(p[:, :2], axis=0).T))) if len(p) > 1 else 0.0
    cl = d.clearance
    out: dict[str, Any] = {
        "scenario": d.log.scenario_name, "seed": d.log.seed, "file": str(d.log.path),
        "duration_s": round(d.t_end, 2), "outcome": d.outcome(),
        "travelled_m": round(travelled, 2),
        "replans": sum(1 for e in d.events if e["kind"] == "replan"),
        "dw_ticks": len(d.dw),
        "dw_no_admissible": sum(1 for _, m in d.dw if int(m.get("best", 0)) < 0),
        "failsafe_stops": sum(1 for e in d.events if e["kind"] == "failsafe_stop"),
        "dw_preset": d.cfg.dw.preset,
    }
    for k in ("world", "map"):
        v = cl.get(k)
        if v is not None and len(v) and np.isfinite(v).any():
            out[f"min_clearance_{k}_m"] = round(float(np.nanmin(v)), 3)
    ft, fp = d.poses["fused"]
    tt, tp = d.poses["truth"]
    if len(ft) and len(tt) > 1:
        e = np.hypot(fp[:, 0] - np.interp(ft, tt, tp[:, 0]), fp[:, 1] - np.interp(ft, tt, tp[:, 1]))
        out["fused_error_rms_m"] = round(float(np.sqrt(np.mean(e ** 2))), 4)
    return out


def write_report(log: McapLog | str | Path, out_dir: str | Path, *, dpi: int = 110,
                 figures: tuple[str, ...] = FIGURES) -> dict[str, Any]:
    """Write every figure of ``figures`` as ``out_dir/NAME.png``, ``summary.json`` and
    ``index.html``; returns ``{"figures": {name: path}, "index": path, "summary": {...}}``."""
    Figure = _mpl()
    if not isinstance(log, McapLog):
        try:
            log = McapLog(log)
        except LogError as e:
            raise ReportError(str(e)) from None
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ReportError(f"cannot create {out}: {e.strerror}") from None
    unknown = [f for f in figures if f not in _DRAW]
    if unknown:
        raise ReportError(f"unknown figure(s) {', '.join(unknown)} (known: {', '.join(FIGURES)})")
    d = _Data(log)
    written: dict[str, str] = {}
    for name in figures:
        fig = _DRAW[name](d, Figure)
        path = out / f"{name}.png"
        _save(fig, path, dpi)
        written[name] = str(path)
    summ = summary(d)
    (out / "summary.json").write_text(json.dumps(summ, indent=2) + "\n", encoding="utf-8")
    index = out / "index.html"
    index.write_text(_html(summ, written, d), encoding="utf-8")
    return {"figures": written, "index": str(index), "summary": summ}


def _html(summ: dict[str, Any], figs: dict[str, str], d: _Data) -> str:
    esc = html.escape
    rows = "".join(f"<tr><th>{esc(str(k))}</th><td>{esc(str(v))}</td></tr>" for k, v in summ.items())
    cards = []
    for name, path in figs.items():
        fn = Path(path).name
        cards.append(f'<figure id="{esc(name)}"><a href="{esc(fn)}"><img src="{esc(fn)}" '
                     f'alt="{esc(name)}"></a><figcaption><b>{esc(name)}</b> — '
                     f'{esc(CAPTIONS.get(name, ""))}</figcaption></figure>')
    ev = "".join(f"<tr><td>{e['t']:.2f}</td><td>{esc(str(e.get('kind', '')))}</td>"
                 f"<td>{esc(str(e.get('message', '')))}</td></tr>" for e in d.events[:200])
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>usv-console report: {esc(str(summ['scenario']))}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.9em; margin-bottom: 1em; }}
th, td {{ border: 1px solid #ccc; padding: 2px 8px; text-align: left; vertical-align: top; }}
th {{ background: #f3f3f3; }}
.grid {{ display: grid; grid-template-columns: 1fr 1fr; gap: 1em; }}
figure {{ margin: 0; }} img {{ width: 100%; border: 1px solid #ddd; }}
figcaption {{ font-size: 0.85em; color: #444; }}
</style></head><body>
<h1>{esc(str(summ['scenario']))} — run report</h1>
<p>From <code>{esc(str(d.log.path))}</code>. Maps: north up, east right, as in the console.</p>
<table>{rows}</table>
<div class="grid">{''.join(cards)}</div>
<h2>Events</h2>
<table><tr><th>t [s]</th><th>kind</th><th>message</th></tr>{ev}</table>
</body></html>
"""


# ------------------------------------------------------------------------------ CLI
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("report", help="PNG figures (map, positions, fusion weights, "
                                             "velocity, clearance) and an HTML page of a recording")
    p.add_argument("file", metavar="FILE.mcap", help="a recording (usv-console run … --record)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--dpi", type=int, default=110, help="figure resolution (default 110)")
    p.set_defaults(func=main)
    return p


def main(args: argparse.Namespace) -> int:
    from console.errors import CLIError

    if not 30 <= args.dpi <= 600:
        raise CLIError("--dpi must be in [30, 600]")
    try:
        res = write_report(args.file, args.out, dpi=args.dpi)
    except ReportError as e:
        raise CLIError(str(e)) from None
    s = res["summary"]
    print(f"usv-console: report of {s['scenario']} ({s['outcome']}): {len(res['figures'])} figures "
          f"-> {res['index']}", file=sys.stderr)
    print(json.dumps(res, indent=2))
    return 0

