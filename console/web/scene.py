"""The live console's 3-D view and GUI panels, drawn with viser.

:class:`ConsoleView` only *reads* :meth:`ConsoleRuntime.snapshot` and *calls* the runtime's
command methods (DESIGN.md §1): it never touches the GNC stack or the backend, and it never
blocks the GNC thread.  A daemon thread redraws the scene from the latest snapshot at most
10 times a second; the occupancy-map image (the expensive part) only when the map's
``version`` changed, and at most every :attr:`ConsoleView.MAP_PERIOD_S`.

All world -> viewer conversion goes through :mod:`console.web.viewframe` (north = viser +y,
east = viser +x, up = viser +z).

Map legend (after thesis fig. 7.5b): unknown grey, free white, occupied black, inflated
light red, sensor-added cells blue, virtual obstacle cells magenta; the current laser hits are
drawn on top as cyan points.

Access (docs/security.md): with no token required (a loopback console), every browser gets a
control panel of its own when it connects (what one picks changes no other's; the server's own
panel, hidden, is what the console's code and the server-side tests drive).  Missions on the
map (numbered markers, drag to move, click to insert, delete, the mission list, zones):
docs/console.md.  With a token required, the controls are per client: each viewer first gets a
*token* field and an *unlock* button of its own, and only after the right token its own
control panel; clicks on the scene of a locked client are refused.  Either way the viewer's
*share* button is gone and a WebSocket from a page of another origin is closed.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from typing import Any, Callable

import numpy as np
import viser

from console.api.auth import AuthPolicy
from console.live.runtime import SPEEDS, CommandError, ConsoleRuntime, ConsoleSnapshot, MapLayers
from console.web import instruments as ins
from console.web.viewframe import heading_wxyz, view_to_world, world_to_view

log = logging.getLogger("console.web")

__all__ = ["ConsoleView", "LEGEND", "CLASS_NAMES", "map_classes", "map_rgb", "map_placement",
           "ray_to_world", "CLICK_MODES", "insert_index", "hatch_segments", "mission_of",
           "mission_active", "zone_dicts"]

# ----------------------------------------------------------------------------- map colouring
CLASS_NAMES = ("unknown", "free", "inflated", "occupied", "sensor", "virtual")
"""Map legend classes, in drawing priority (a later class wins a cell)."""
LEGEND: dict[str, tuple[int, int, int]] = {
    "unknown": (170, 170, 170),
    "free": (255, 255, 255),
    "inflated": (255, 190, 190),
    "occupied": (0, 0, 0),
    "sensor": (30, 80, 230),
    "virtual": (230, 0, 230),
}
_LUT = np.array([LEGEND[k] for k in CLASS_NAMES], dtype=np.uint8)

MAX_IMAGE_CELLS = 1024
"""Larger maps are shown max-pooled by class priority (obstacles survive the pooling)."""


def map_classes(m: MapLayers) -> np.ndarray:
    """Legend class index (into :data:`CLASS_NAMES`) of every cell, shape ``m.shape``, uint8.

    unknown: prior -1 and never seen; free: prior 0..50 or seen free by the LIDAR; inflated:
    inside the global inflation (what A* may not enter) but not occupied; occupied: prior > 50;
    sensor: hit by the LIDAR where the prior map is not occupied; virtual: virtual obstacle
    cells (thesis 7.6)."""
    prior = np.asarray(m.prior)
    sensor = np.asarray(m.sensor)
    cls = np.zeros(prior.shape, dtype=np.uint8)
    cls[((prior >= 0) & (prior <= 50)) | (sensor == 0)] = 1
    cls[m.inflated()] = 2
    prior_occ = prior > 50
    cls[prior_occ] = 3
    cls[(sensor > 50) & ~prior_occ] = 4
    cls[np.asarray(m.virtual, dtype=bool)] = 5
    return cls


def _pool_max(cls: np.ndarray, k: int) -> np.ndarray:
    if k <= 1:
        return cls
    nx, ny = cls.shape
    px, py = (-nx) % k, (-ny) % k
    c = np.pad(cls, ((0, px), (0, py)), constant_values=0)
    return c.reshape(c.shape[0] // k, k, c.shape[1] // k, k).max(axis=(1, 3))


def map_rgb(m: MapLayers, max_cells: int = MAX_IMAGE_CELLS) -> np.ndarray:
    """RGB image of the map, ``(rows, cols, 3)`` uint8, laid out for :func:`map_placement`:
    ``img[i, j]`` is cell ``data[i, j]`` (row = world x index, column = world y index), which
    viser's image plane puts at north = row, east = column - no transpose, no flip."""
    cls = map_classes(m)
    k = max(1, math.ceil(max(cls.shape) / max_cells))
    return _LUT[_pool_max(cls, k)]


def map_placement(m: MapLayers) -> tuple[np.ndarray, float, float]:
    """(viewer position of the image centre, render_width, render_height) for ``add_image``.

    viser draws image row r at local +y (growing with r) and column c at local +x; with the
    node unrotated, local +y is north = world x and local +x is east = world y."""
    nx, ny = m.shape
    res = float(m.resolution)
    cx = m.origin[0] + 0.5 * nx * res
    cy = m.origin[1] + 0.5 * ny * res
    return world_to_view(np.array([cx, cy]), z=-0.02), ny * res, nx * res


def ray_to_world(origin, direction) -> np.ndarray | None:
    """Intersect a viewer-frame ray with the water plane (viser z = 0); world (x, y) or None."""
    o = np.asarray(origin, dtype=float)
    d = np.asarray(direction, dtype=float)
    if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        return None
    if abs(d[2]) < 1e-9:
        return None
    s = -o[2] / d[2]
    if s < 0:
        return None
    return view_to_world(o + s * d)


# ----------------------------------------------------------------------------- colours
C_PATH = (20, 20, 140)
C_LOOKAHEAD = (255, 120, 0)
C_GOAL = (0, 160, 0)
C_WAYPOINT = (120, 0, 200)
C_PENDING = (190, 120, 255)
C_VESSEL = (200, 30, 0)
C_MOCAP = (0, 170, 170)
C_SLAM = (150, 0, 200)
C_TRUTH = (110, 110, 110)
C_TRAIL = (90, 90, 220)
C_SCAN = (0, 200, 255)
C_DW_OK = (40, 180, 40)
C_DW_BAD = (245, 150, 150)
C_DW_BEST = (255, 180, 0)
C_OBST = (200, 100, 0)
C_OBST_MAP = (90, 90, 90)
C_VIRTUAL = LEGEND["virtual"]
C_TRACK = (230, 0, 120)
TRACK_PREDICT_S = 4.0
"""A track's velocity arrow shows where it is predicted this many seconds on."""

CLICK_MODES = ("set goal", "add virtual obstacle", "remove obstacle", "waypoints", "edit mission",
               "draw zone", "measure")
"""What a click on the water does: *waypoints* composes a new mission (sent by *start
mission*), *edit mission* inserts a waypoint into the running one (re-sent at once), *draw
zone* clicks a zone's vertices, *measure* is the ruler (two clicks, range and bearing).  In
*waypoints* and *edit mission* a click on a numbered marker selects it (for *delete
selected*); a marker is moved by dragging it, in any click mode."""
C_RULER = (255, 0, 110)
C_MARKER_DONE = (150, 135, 175)
C_MARKER_CURRENT = (255, 120, 0)
C_SELECTED = (21, 101, 192)
C_KEEP_OUT = (215, 25, 25)
C_SPEED_ZONE = (225, 150, 0)
C_ZONE_DRAFT = (255, 0, 110)
MARKER_R = 0.28
"""Radius [m] of a numbered waypoint marker (a flat disc seen from above; its number is
written north-east of it, not over it)."""
PICK_M = 0.3
"""A click within this distance [m] of a marker's centre picks the marker."""
INSERT_NEAR_M = 0.75
"""*edit mission*: a click within this distance [m] of a leg still to come inserts the new
waypoint into that leg; farther away it is appended at the end."""
ZONE_KINDS = {"keep out": "keep_out", "speed limit": "speed_limit"}
ZONES_NA = "zones are not available (this console's runtime has no set_zones)"
LAYERS = (
    ("map", "occupancy map"),
    ("plan", "path, goal, waypoints"),
    ("vessel", "vessel"),
    ("ghosts", "mocap / SLAM / truth ghosts"),
    ("trail", "trail (60 s)"),
    ("scan", "laser hits"),
    ("dw", "DW trajectories"),
    ("obstacles", "obstacles"),
    ("zones", "zones (keep-out, speed limit)"),
    ("axes", "metre grid and world axes"),
)
TRAIL_S = 60.0


def _rgb(c) -> np.ndarray:
    return np.asarray(c, dtype=np.uint8)


def _fade(c, amount: float) -> tuple[int, int, int]:
    """Blend an RGB colour towards white (no alpha on lines)."""
    a = np.asarray(c, dtype=float)
    return tuple(int(round(v)) for v in a + (255.0 - a) * amount)  # type: ignore[return-value]


def _circle(radius: float, n: int = 40, center=(0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], axis=1)


def _polyline_segments(pts3: np.ndarray) -> np.ndarray:
    """(n, 3) polyline -> (n-1, 2, 3) segments."""
    return np.stack([pts3[:-1], pts3[1:]], axis=1)


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd point-in-polygon test, vectorised over the edges."""
    x, y = float(p[0]), float(p[1])
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = (x2 - x1) * (y - y1) / (y2 - y1) + x1
    return bool(np.count_nonzero(crosses & (x < xi)) % 2)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from ``p`` to the segment a-b."""
    ab = b - a
    n2 = float(ab @ ab)
    t = 0.0 if n2 == 0 else min(1.0, max(0.0, float((p - a) @ ab) / n2))
    return float(np.hypot(*(a + t * ab - p)))


def insert_index(points: list[tuple[int, Any]], p: Any, start: Any = None,
                 near: float = INSERT_NEAR_M) -> int | None:
    """Where a click at ``p`` goes into a route: ``points`` are (item index, xy) of the items
    with a position, in order, ``start`` where the first leg begins (the vessel; None: no
    leg before the first point).  Returns the index of the item the new one goes before (the
    end of the nearest leg within ``near``), or None: append at the end."""
    q = np.asarray(p, dtype=float)
    best, best_d = None, float(near)
    prev = None if start is None else np.asarray(start, dtype=float)[:2]
    for idx, xy in points:
        cur = np.asarray(xy, dtype=float)
        if prev is not None:
            d = _seg_dist(q, prev, cur)
            if d < best_d:
                best, best_d = idx, d
        prev = cur
    return best


def hatch_segments(poly: Any, spacing: float) -> np.ndarray:
    """(k, 2, 2) world segments of 45° hatching inside a simple polygon (even-odd pairing of
    each hatch line's crossings with the edges)."""
    P = np.asarray(poly, dtype=float).reshape(-1, 2)
    if len(P) < 3 or not spacing > 0:
        return np.zeros((0, 2, 2))
    a, b = P, np.roll(P, -1, axis=0)
    sa, sb = a[:, 0] - a[:, 1], b[:, 0] - b[:, 1]  # lines x - y = s run along (1, 1)
    out = []
    lo, hi = float(min(sa.min(), sb.min())), float(max(sa.max(), sb.max()))
    for s in np.arange(math.floor(lo / spacing) * spacing + 0.5 * spacing, hi, spacing):
        hit = ((sa <= s) & (s < sb)) | ((sb <= s) & (s < sa))  # half-open: a vertex counts once
        if not hit.any():
            continue
        t = (s - sa[hit]) / (sb[hit] - sa[hit])
        pts = a[hit] + t[:, None] * (b[hit] - a[hit])
        pts = pts[np.argsort(pts[:, 0] + pts[:, 1])]
        for i in range(0, len(pts) - 1, 2):
            out.append(pts[i:i + 2])
    return np.array(out, dtype=float).reshape(-1, 2, 2)


def mission_of(snap: Any) -> tuple[list[dict], int, str]:
    """(items as plain dicts, current index, status) of the snapshot's mission ([] if none)."""
    m = getattr(snap, "mission", None)
    if not isinstance(m, dict) or not m.get("items"):
        return [], 0, ""
    return [dict(it) for it in m["items"]], int(m.get("index", 0)), str(m.get("status", ""))


def mission_active(snap: Any) -> bool:
    """Whether the snapshot's mission still has items to come (not done, not aborted)."""
    items, index, status = mission_of(snap)
    return bool(items) and index < len(items) and status not in ins.MISSION_ENDED


def zone_dicts(zones: Any) -> list[dict]:
    """Zones (objects or dicts) as the plain dicts ``set_zones`` takes."""
    out = []
    for z in zones or ():
        kind, poly, sp, name = ins.zone_fields(z)
        d: dict[str, Any] = {"kind": kind, "polygon": [[float(x), float(y)] for x, y in poly]}
        if sp is not None:
            d["speed_mps"] = sp
        if name:
            d["name"] = name
        out.append(d)
    return out


def _speed_label(s: float) -> str:
    return "max" if s == 0 else f"×{s:g}"


REC_START = "record"
REC_STOP = "stop recording"
RUN_PAUSE = "pause"
"""The Run folder's pause button while the clock runs (a press pauses it) ..."""
RUN_CONTINUE = "continue"
"""... and while it is paused (a press lets it run on): never "start", which read as
"start the mission" next to *start mission*."""

class ConsoleView:
    """The viser scene + GUI of the live console for one :class:`ConsoleRuntime`."""

    FRAME_PERIOD_S = 0.1
    """Scene redraw period (≤ 10 Hz, DESIGN.md §1)."""
    MAP_PERIOD_S = 0.5
    """The map image is re-sent at most this often (and only when its version changed)."""
    PANEL_PERIOD_S = 0.5
    """Status text and plots refresh period (~2 Hz)."""
    HOLD_OFF_S = 2.0
    """A control the operator just changed is not synced back from the snapshot for this
    long (commands reach the loop's snapshot a tick later; no flicker back to old values)."""
    DW_STEP = 2
    """DW trajectories are drawn with every DW_STEP-th sample at least (phase boundaries kept)."""
    DW_MAX_SEGMENTS = 720
    """...and with a coarser step when the fan would have more segments than this: a browser
    without a GPU (SwiftShader) renders the console at ~2 fps with the full ~1700-segment fan
    of 87 candidates, and the fan is redrawn at every guidance tick."""

    def __init__(self, runtime: ConsoleRuntime, server: viser.ViserServer,
                 auth: AuthPolicy | None = None) -> None:
        self.runtime = runtime
        self.server = server
        self.auth = auth if auth is not None else AuthPolicy()
        """Who may use the controls (default: anyone — the loopback console)."""
        self.api_url = ""
        """The REST API's base URL (the server sets it): download links of recordings."""
        self._panels: list[dict[str, Any]] = []
        """Every control panel: the server's own (no token) and one per browser (no token:
        each connected one; with a token: each unlocked one)."""
        self._unlocked: dict[int, dict[str, Any]] = {}
        self._own: dict[int, dict[str, Any]] = {}
        """Without a token: client id -> that browser's own control panel."""
        self._gates: dict[int, dict[str, Any]] = {}
        self._order0 = 0.0
        self._wrong_token_at: dict[int, float] = {}
        """Client id -> time of its last wrong token: the retry delay is per client, so a
        stranger guessing cannot lock the operator out (issue 17 item 5; a token has at
        least 16 characters, so guessing from many clients at once gets nowhere either)."""
        self._dw_sliders: dict[str, Any] = {}
        self.unlock_refusals = 0
        self.refused_origins = 0
        self.handles: dict[str, Any] = {}
        self.layers: dict[str, Any] = {}
        self.layer_checkboxes: dict[str, Any] = {}
        self.message = ""
        self.map_redraws = 0
        self.map_redraw_versions: list[int] = []
        self.map_versions_seen: set[int] = set()
        self.frames = 0
        self.frame_ms: collections.deque[float] = collections.deque(maxlen=200)
        self.pending_waypoints: list[tuple[float, float]] = []
        self.selected: tuple[str, int] | None = None
        """The marker a click picked: ("mission", item index) or ("draft", waypoint index)."""
        self.zone_draft: list[tuple[float, float]] = []
        """Vertices clicked in click mode *draw zone*, not sent yet."""
        self.edits = 0
        """Mission edits (move, insert, delete) re-sent to the runtime."""
        self._markers: dict[str, tuple] = {}
        self._zone_labels: dict[str, tuple] = {}
        self._lock = threading.RLock()
        self._sync = threading.local()
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_seq = -1
        self._last_map_key: tuple | None = None
        self._last_map_version: int | None = None
        self._last_map_wall = -math.inf
        self._last_panel_wall = -math.inf
        self._last_t = -math.inf
        self._hull_r: float | None = None
        self._trail: collections.deque[tuple[float, float, float]] = collections.deque()
        self._dirty = True
        self._last_dw_cfg = None
        self._click_cb: Callable | None = None
        self._sent: dict[str, tuple[np.ndarray, ...]] = {}
        self._touched: dict[str, float] = {}
        self._epoch = 0
        self._views: dict[int, dict[str, Any]] = {}
        self._controller: int | None = None
        """With a token required: the client id of the browser in control (None: nobody)."""
        """Client id -> that browser's View folder (camera lock, follow, reset)."""
        self._grid_steps = (1.0, 5.0)
        self._grid_key: tuple | None = None
        self.events = ins.EventLog()
        self._events_shown: tuple | None = None
        self._series: collections.deque[tuple[float, ...]] = collections.deque()
        """(t, SOG, commanded speed, heading, heading ref [rad], cross-track, LIDAR
        clearance, predicted clearance) at each new snapshot time, for the plots."""
        self._yrange: dict[str, tuple[float, float]] = {}
        self._plotted_t = math.nan
        self._message_wall = -math.inf
        self.ruler: tuple[tuple[float, float] | None, tuple[float, float] | None] = (None, None)
        """The ruler's two world points (click mode *measure*)."""
        self._message_scenario = ""
        self._stop_seen = False
        self._shown: dict[str, str] = {}

        snap = runtime.snapshot()
        self.home_xy = self._home_of(snap.map)
        self._camera_height = self._height_of(snap.map)
        self._harden_viewer()
        self._build_scene(snap)
        self._build_gui(snap)
        self._set_camera()
        self._register_click()

    # ----------------------------------------------------------------- camera
    @staticmethod
    def _free_box(m: MapLayers) -> tuple[np.ndarray, np.ndarray]:
        """World (lower, upper) corners of the bounding box of the map's free cells (the
        whole map when it has none)."""
        prior = np.asarray(m.prior)
        free = ((prior >= 0) & (prior <= 50)) | (np.asarray(m.sensor) == 0)
        idx = np.argwhere(free)
        res = float(m.resolution)
        o = np.asarray(m.origin, dtype=float)
        if len(idx) == 0:
            return o, o + np.asarray(m.shape) * res
        return o + idx.min(axis=0) * res, o + (idx.max(axis=0) + 1) * res

    def _home_of(self, m: MapLayers) -> np.ndarray:
        lo, hi = self._free_box(m)
        return 0.5 * (lo + hi)

    def _height_of(self, m: MapLayers) -> float:
        lo, hi = self._free_box(m)
        ext = hi - lo  # world x (north: screen vertical), world y (east: screen horizontal)
        half_fov = 0.5 * float(self.server.initial_camera.fov)
        # fit north-south into the vertical field of view, east-west assuming a 4:3 canvas
        h = max(0.5 * ext[0] / math.tan(half_fov), 0.5 * ext[1] / (math.tan(half_fov) * 4 / 3))
        return max(2.0, 1.1 * h)

    def _set_camera(self) -> None:
        """Top view centred on :attr:`home_xy`, north up.  The camera sits a hair south of
        straight above the look-at point so the orbit controls know which way is up; the ray
        through the canvas centre still ends exactly at the look-at point on z = 0."""
        cam = self.server.initial_camera
        look = world_to_view(self.home_xy)
        h = self._camera_height
        cam.look_at = tuple(look)
        cam.position = (look[0], look[1] - 1e-3 * h, h)
        cam.up = (0.0, 0.0, 1.0)

    # ----------------------------------------------------------------- scene set-up
    def _build_scene(self, snap: ConsoleSnapshot) -> None:
        sc = self.server.scene
        # No shadow maps: a chart seen from above casts none worth drawing, and without a GPU
        # (SwiftShader) the default lights' shadow pass is a large part of every frame
        sc.configure_default_lights(enabled=True, cast_shadow=False)
        for key, _label in LAYERS:
            self.layers[key] = sc.add_frame(f"/{key}", show_axes=False)
        self.handles["vessel"] = sc.add_frame("/vessel/body", show_axes=False)
        for g in ("mocap", "slam", "truth"):
            self.handles[f"ghost_{g}"] = sc.add_frame(f"/ghosts/{g}", show_axes=False, visible=False)
        self._draw_hull(snap.hull_radius_m)
        # world axes at the origin: x (north) and y (east), labelled
        o = world_to_view(np.zeros(2), z=0.03)
        ax = np.stack([np.stack([o, world_to_view(np.array([1.0, 0.0]), z=0.03)]),
                       np.stack([o, world_to_view(np.array([0.0, 1.0]), z=0.03)])])
        sc.add_arrows("/axes/xy", ax, np.array([[220, 0, 0], [0, 170, 0]], dtype=np.uint8),
                      shaft_radius=0.02, head_radius=0.06, head_length=0.15)
        sc.add_label("/axes/x", "x (north)", position=tuple(world_to_view(np.array([1.15, 0.0]), z=0.03)))
        sc.add_label("/axes/y", "y (east)", position=tuple(world_to_view(np.array([0.0, 1.15]), z=0.03)))

    def _draw_hull(self, r: float) -> None:
        """Hull circle and heading arrow in the vessel's body node (local +x = heading)."""
        self._hull_r = float(r)
        sc = self.server.scene
        circ = np.column_stack([_circle(r), np.full(41, 0.05)])
        self.handles["hull"] = sc.add_line_segments(
            "/vessel/body/hull", _polyline_segments(circ), _rgb(C_VESSEL), thickness=3.0,
            thickness_units="screen")
        self.handles["heading"] = sc.add_arrows(
            "/vessel/body/heading", np.array([[[0.0, 0.0, 0.05], [1.8 * r, 0.0, 0.05]]]),
            _rgb(C_VESSEL), shaft_radius=0.025, head_radius=0.07, head_length=0.14)
        for g, col in (("mocap", C_MOCAP), ("slam", C_SLAM), ("truth", C_TRUTH)):
            sc.add_line_segments(f"/ghosts/{g}/hull", _polyline_segments(circ), _rgb(col),
                                 thickness=1.5, thickness_units="screen")
            sc.add_line_segments(f"/ghosts/{g}/heading",
                                 np.array([[[0.0, 0.0, 0.05], [1.5 * r, 0.0, 0.05]]]), _rgb(col),
                                 thickness=1.5, thickness_units="screen")

    # ----------------------------------------------------------------- GUI set-up
    def _build_gui(self, snap: ConsoleSnapshot) -> None:
        """Shared part: message line, instrument panel, plots, event log, details.  The
        controls (everything that changes anything) go into one shared panel when no token is
        needed; with a token required, each client gets a token field + *unlock* of its own,
        and its own controls once it has unlocked them (docs/security.md).  Every client gets
        its own *View* folder (reset view, follow vessel, 2-D/3-D): camera state is per
        browser."""
        gui = self.server.gui
        h = self.handles
        h["message"] = gui.add_markdown("")
        self._order0 = float(h["message"].order)  # per-client items sort in right below
        if not self.auth.required:
            # the server's own panel: what the console's code and the tests drive; hidden,
            # each browser gets a panel of its own when it connects (issue 21 item 5)
            with gui.add_folder("server controls", visible=False):
                self._build_controls(gui, snap, h)
            self.layer_checkboxes = h["layers"]
            self._dw_sliders = h["dw_sliders"]
            self._panels.append(h)
        self._last_dw_cfg = snap.dw
        with gui.add_folder("Details", expand_by_default=False):
            h["status"] = gui.add_markdown("starting …")
        self._build_instruments(snap)
        if self.auth.required:
            with gui.add_folder("Legend", expand_by_default=False):
                gui.add_html(self._legend_html())
        self.server.on_client_connect(self._on_client_connect)
        self.server.on_client_disconnect(self._on_client_disconnect)

    PLOTS = (
        # key, title, series (label, colour), min y span, y floor
        ("plot_speed", "speed over ground [m/s]", (("SOG", "#1f4fd0"), ("commanded", "#e07000")),
         0.1, 0.0),
        ("plot_heading", "heading [deg] vs reference", (("heading", "#1f4fd0"),
                                                       ("reference", "#e07000")), 20.0, None),
        ("plot_xte", "cross-track error [m]", (("e", "#b00020"),), 0.1, None),
        ("plot_clear", "min clearance [m]", (("LIDAR", "#008080"), ("predicted", "#9600c8")),
         0.5, 0.0),
        # eq. 6.18's terms of the candidate the DW chose, each times its weight (their sum
        # is the score G): which critic decided
        ("plot_dw", "DW score of the chosen candidate", (("heading", "#1f4fd0"),
                                                         ("distance", "#008080"),
                                                         ("velocity", "#e07000"),
                                                         ("COLREGS", "#b00020")), 1.0, None),
    )
    PLOT_WINDOW_S = 60.0
    """Every plot shows the same last PLOT_WINDOW_S seconds."""

    def _build_instruments(self, snap: ConsoleSnapshot) -> None:
        """The left column: the instrument panel (always open) over a Plots / Events panel."""
        gui = self.server.gui
        h = self.handles
        top = gui.add_panel()
        with top.add_tab("Instruments", viser.Icon.GAUGE):
            h["alerts"] = gui.add_html("")
            h["instruments"] = gui.add_html(ins.instrument_html(snap))
            h["recent"] = gui.add_html(ins.events_html([], limit=self.RECENT_EVENTS,
                                                       title="latest events"))
        low = gui.add_panel()
        with low.add_tab("Plots", viser.Icon.CHART_LINE):
            z = (np.zeros(1),)
            for key, title, series, _span, _floor in self.PLOTS:
                h[key] = gui.add_uplot(
                    z * (1 + len(series)),
                    ({"label": "t [s]"},) + tuple({"label": lab, "stroke": col, "width": 1.5}
                                                  for lab, col in series),
                    title=title, aspect=2.2, legend={"live": False},
                    axes=({}, {"size": 46}), padding=(12, 8, 0, 0))
        with low.add_tab("Events", viser.Icon.LIST):
            h["event_filter"] = gui.add_dropdown("show", ins.EVENT_FILTERS, initial_value="all",
                                                 hint="which events the log lists")
            h["event_filter"].on_update(lambda ev: self._mark_events())
            h["events"] = gui.add_html(ins.events_html([]))
        try:
            top.dock_left()
            top.set_width(self.LEFT_WIDTH_PX)
            low.dock_below(top)
            gui.main_panel.dock_right()  # the controls beside the map, not over its east side
        except Exception:  # noqa: BLE001 - placement is cosmetic
            pass
        self._left = (top, low)

    LEFT_WIDTH_PX = 340
    RECENT_EVENTS = 3
    """Events under the instruments (the whole log: the Events tab)."""

    def _build_controls(self, gui: Any, snap: ConsoleSnapshot, ctl: dict[str, Any],
                        order: Callable[[], float | None] = lambda: None) -> dict[str, Any]:
        """Every control that changes anything, into ``gui`` (the server's or one client's);
        the handles go into ``ctl`` and its callbacks act through ``ctl`` only."""

        def on(fn: Callable[[], None]) -> Callable[[Any], None]:
            return self._guarded(lambda ev: fn(), ctl)

        end = getattr(self.runtime, "replay_end", None)
        replay = end is not None
        if replay:  # a replay is read-only: no mission, thruster or world controls
            ctl["read_only"] = gui.add_markdown(
                "**Replay of a recording — read-only.** The timeline, play/pause, speed and "
                "reset work; missions, obstacles, STOP and the DW are the recording's.",
                order=order())
        else:
            ctl["stop"] = gui.add_button("STOP", color="red", icon=viser.Icon.HAND_STOP,
                                         hint="zero the thrusters now (held until resume or a "
                                              "new goal)", order=order())
            # STOP works from every panel, whoever is in control
            ctl["stop"].on_click(self._guarded(lambda ev: self._cmd_stop(), ctl, command=False))
            ctl["resume"] = gui.add_button("resume", color="green", order=order())
            ctl["resume"].on_click(on(self._cmd_resume))

        if replay:  # log replay (console/recording/replay.py): a timeline
            with gui.add_folder("Timeline", order=order()):
                ctl["timeline"] = gui.add_slider("t [s]", 0.0, max(0.1, round(float(end), 1)), 0.1,
                                                 0.0, hint="drag to seek (re-runs the stack up to there)")
                ctl["timeline"].on_update(on(lambda: self._cmd_seek(ctl)))
                ctl["play"] = gui.add_button("play" if snap.paused else "pause")
                ctl["play"].on_click(on(lambda: self._cmd_play(ctl)))

        if not replay:
            with gui.add_folder("Mission", order=order()):
                ctl["click_mode"] = gui.add_dropdown("click mode", CLICK_MODES, initial_value=CLICK_MODES[0],
                                                     hint="what a click on the water does")
                ctl["click_mode"].on_update(on(self._mark_dirty))
                ctl["start_mission"] = gui.add_button("start mission", hint="send the clicked waypoints")
                ctl["start_mission"].on_click(on(self._cmd_start_mission))
                ctl["clear"] = gui.add_button("clear", hint="forget the clicked waypoints")
                ctl["clear"].on_click(on(self._cmd_clear))
                ctl["mission_list"] = gui.add_html(ins.mission_list_html(snap.mission))
                ctl["delete_wp"] = gui.add_button(
                    "delete selected", icon=viser.Icon.TRASH,
                    hint="delete the waypoint whose marker a click picked (click mode "
                         "'waypoints' or 'edit mission'); a running mission is re-sent")
                ctl["delete_wp"].on_click(on(self._cmd_delete_selected))
                ctl["abort_mission"] = gui.add_button("abort mission",
                                                      hint="end the running mission (hold)")
                ctl["abort_mission"].on_click(on(self._cmd_abort))
                ctl["obs_w"] = gui.add_number("obstacle size x (N) [m]", 0.7, min=0.05, max=10.0, step=0.05)
                ctl["obs_h"] = gui.add_number("obstacle size y (E) [m]", 0.4, min=0.05, max=10.0, step=0.05)
                ctl["obs_vx"] = gui.add_number("obstacle v_x (N) [m/s]", 0.0, min=-2.0, max=2.0, step=0.01)
                ctl["obs_vy"] = gui.add_number("obstacle v_y (E) [m/s]", 0.0, min=-2.0, max=2.0, step=0.01)

        if not replay:
            with gui.add_folder("Zones", expand_by_default=False, order=order()):
                ctl["zone_kind"] = gui.add_dropdown("zone kind", tuple(ZONE_KINDS),
                                                    initial_value="keep out")
                ctl["zone_speed"] = gui.add_number("zone speed limit [m/s]", 0.2, min=0.01,
                                                   max=1.0, step=0.01)
                ctl["zone_close"] = gui.add_button(
                    "close zone", hint="send the vertices clicked in click mode 'draw zone' "
                                       "as a new zone (at least 3)")
                ctl["zone_close"].on_click(on(lambda: self._cmd_close_zone(ctl)))
                ctl["zone_clear"] = gui.add_button("clear zones",
                                                   hint="remove every zone (and the vertices "
                                                        "clicked so far)")
                ctl["zone_clear"].on_click(on(self._cmd_clear_zones))

        if not replay and hasattr(self.runtime, "start_survey"):
            # the map-generation phase (docs/survey.md, "In the console")
            with gui.add_folder("Survey", expand_by_default=False, order=order()):
                ctl["survey_drive"] = gui.add_dropdown(
                    "drive", ("explore", "teleop"), initial_value="explore",
                    hint="explore: the vessel goes to the frontiers by itself; teleop: you "
                         "drive it from /teleop")
                ctl["survey_start"] = gui.add_button(
                    "start survey", hint="restart the run as a survey of this basin: every "
                                         "cell unknown, SLAM on")
                ctl["survey_start"].on_click(on(lambda: self._cmd_survey(ctl, "start")))
                ctl["survey_stop"] = gui.add_button("stop survey", hint="the vessel holds; "
                                                    "what was gathered stays for saving")
                ctl["survey_stop"].on_click(on(lambda: self._cmd_survey(ctl, "stop")))
                ctl["survey_name"] = gui.add_text("name", "basin-1",
                                                  hint="a-z 0-9 - _: the saved files' name")
                ctl["survey_save"] = gui.add_button(
                    "save survey", hint="the SLAM map, the motion-capture transform, a PNG "
                                        "and the report, in <recordings>/surveys/")
                ctl["survey_save"].on_click(on(lambda: self._cmd_survey(ctl, "save")))

        with gui.add_folder("Run", order=order()):
            ctl["pause"] = gui.add_button(RUN_CONTINUE if snap.paused else RUN_PAUSE,
                                          hint="pause or continue the run's clock (the "
                                               "mission is kept)")
            ctl["pause"].on_click(on(lambda: self._cmd_pause(ctl)))
            ctl["reset"] = gui.add_button("reset scenario")
            ctl["reset"].on_click(on(self._cmd_reset))
            from console.missions.scenario import builtin_scenarios

            names = list(builtin_scenarios())
            if snap.scenario not in names:
                names.append(snap.scenario)
            if not replay:
                ctl["scenario"] = gui.add_dropdown("scenario", names, initial_value=snap.scenario)
                ctl["scenario"].on_update(on(lambda: self._cmd_scenario(ctl)))
                backends = ("sim", "hardware") if snap.backend in ("sim", "hardware") \
                    else (snap.backend,)
                ctl["backend"] = gui.add_dropdown("backend", backends, initial_value=snap.backend)
                ctl["backend"].on_update(on(lambda: self._cmd_backend(ctl)))
            speeds = [_speed_label(s) for s in SPEEDS]
            cur = _speed_label(snap.speed)
            if cur not in speeds:
                speeds.append(cur)
            ctl["speed"] = gui.add_dropdown("speed", speeds, initial_value=cur)
            ctl["speed"].on_update(on(lambda: self._cmd_speed(ctl)))

        with gui.add_folder("Recording", order=order()):
            rec_on = bool(snap.recording.get("on"))
            ctl["record"] = gui.add_button(REC_STOP if rec_on else REC_START,
                                           color="red" if rec_on else None,
                                           icon=viser.Icon.PLAYER_RECORD,
                                           hint="record every stream of the loop to an MCAP file "
                                                "(Foxglove, usv-console replay/report)")
            ctl["record"].on_click(on(lambda: self._cmd_record(ctl)))
            ctl["rec_note"] = gui.add_markdown(self.recording_markdown(snap.recording))

        dw = snap.dw
        with gui.add_folder("Dynamic Window", expand_by_default=False, order=order()):
            ctl["dw_preset"] = gui.add_dropdown("preset", ("simulations", "experiments"),
                                                initial_value=dw.preset if dw.preset in
                                                ("simulations", "experiments") else "simulations")
            ctl["dw_preset"].on_update(on(lambda: self._cmd_dw_preset(ctl)))
            sliders = {
                "alpha": gui.add_slider("α (heading)", 0.0, 1.0, 0.01, float(dw.alpha)),
                "beta1": gui.add_slider("β1 (dist ≤ d_b)", 0.0, 400.0, 1.0, float(dw.beta1)),
                "beta2": gui.add_slider("β2 (dist > d_b)", 0.0, 100.0, 0.1, float(dw.beta2)),
                "gamma": gui.add_slider("γ (speed)", 0.0, 150.0, 1.0, float(dw.gamma)),
                "w_v": gui.add_slider("w_v", 0.0, 1.0, 0.01, float(dw.w_v)),
                "w_t": gui.add_slider("w_t = 1 − w_v", 0.0, 1.0, 0.01, float(dw.w_t), disabled=True),
            }
            ctl["dw_sliders"] = sliders
            for key, s in sliders.items():
                if key != "w_t":
                    s.on_update(self._guarded(self._make_dw_cb(key, ctl), ctl))

        with gui.add_folder("Layers", expand_by_default=False, order=order()):
            ctl["layers"] = {}
            for key, label in LAYERS:
                cb = gui.add_checkbox(label, bool(self.layers[key].visible))
                cb.on_update(self._guarded(self._make_layer_cb(key, ctl), ctl))
                ctl["layers"][key] = cb
            gui.add_html(self._legend_html())
        return ctl

    # ----------------------------------------------------------------- per-client unlock
    LOCK_NOTE = ("**Controls locked.** This console needs its token to change anything: "
                 "type it below and press *unlock* (scripts: REST API with "
                 "`Authorization: Bearer <token>`).")
    LOCKED = "locked: type the console token and press 'unlock' first"
    UNLOCK_RETRY_S = 1.0
    """After a wrong token, every client waits this long before the next try (brute force
    gets one guess a second, whatever the number of connections)."""

    def _on_client_connect(self, client: Any) -> None:
        own = (self._add_gate,) if self.auth.required else (self._add_own_panel,)
        for add in own + (self._add_view_controls,):
            try:
                add(client)
            except Exception as e:  # noqa: BLE001 - a client's panel must not take the view down
                self._notify(f"internal error: {type(e).__name__}: {e}", client, shared=False)

    def _add_own_panel(self, client: Any) -> dict[str, Any]:
        with self._lock:
            if client.client_id in self._own:
                return self._own[client.client_id]
        return self._client_panel(client, control=False)

    def _on_client_disconnect(self, client: Any) -> None:
        with self._lock:
            own = self._own.pop(client.client_id, None)
            if own is not None:
                self._panels = [p for p in self._panels if p is not own]
            self._views.pop(client.client_id, None)
            if self._controller == client.client_id:
                self._controller = None  # the next command of an unlocked browser takes it
            self._gates.pop(client.client_id, None)
            self._wrong_token_at.pop(client.client_id, None)
            ctl = self._unlocked.pop(client.client_id, None)
            if ctl is not None:
                self._panels = [p for p in self._panels if p is not ctl]

    # ----------------------------------------------------------------- per-client view
    TILT_MAX = 0.005
    """2-D lock: a camera whose horizontal offset from its look-at point exceeds this
    fraction of its height (≈ 0.3°) is put back straight above it, north up."""
    FOLLOW_PERIOD_S = 0.2

    def _add_view_controls(self, client: Any) -> dict[str, Any]:
        """This browser's *View* folder: reset view, follow vessel, 3-D, the grid's scale.
        Camera only — no token needed, nothing shared with other browsers."""
        o = self._order0
        v: dict[str, Any] = {"client": client, "follow_wall": -math.inf, "armed": False}
        gui = client.gui
        with gui.add_folder("View", order=o + 0.0004):
            v["reset"] = gui.add_button("reset view", icon=viser.Icon.HOME,
                                        hint="north-up top view of the whole map")
            v["follow"] = gui.add_checkbox("follow vessel", False,
                                           hint="keep the vessel in the middle of the view")
            v["3d"] = gui.add_checkbox("3-D (tilt)", False,
                                       hint="off: the map stays a north-up 2-D chart")
            v["scale"] = gui.add_markdown(self._grid_note())
            v["bar"] = gui.add_html(ins.scale_bar_html(math.nan))
            v["cursor"] = gui.add_markdown(self.CURSOR_NOTE)
        v["reset"].on_click(lambda ev: self._view_safely(client, lambda: self.reset_view(client)))
        v["3d"].on_update(lambda ev: self._view_safely(
            client, lambda: None if v["3d"].value else self.reset_view(client)))
        cam = getattr(client, "camera", None)  # (a test's stand-in client has none)
        if cam is not None:
            cam.on_update(lambda c: self._view_safely(client, lambda: self._lock_2d(v)))
        with self._lock:
            self._views[client.client_id] = v
        return v

    CURSOR_NOTE = "last click: – (click the map: its coordinates show here)"
    """viser 1.1 reports clicks and drags, never the pointer hovering: the View folder shows
    the coordinates of this browser's last click on the water instead of the cursor's."""

    def show_click(self, client: Any, p: Any) -> str:
        """``client``'s View folder: the world coordinates of its last click."""
        text = f"last click: x {float(p[0]):.2f} N · y {float(p[1]):.2f} E m"
        v = self._views.get(getattr(client, "client_id", None))
        if v is not None and "cursor" in v:
            try:
                v["cursor"].content = text
            except Exception:  # noqa: BLE001 - the client may have gone
                pass
        return text

    def _view_safely(self, client: Any, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as e:  # noqa: BLE001 - never raise into viser's threads
            log.debug("view control of client %s: %s", getattr(client, "client_id", "?"), e)

    def _home_camera(self, look: np.ndarray | None = None,
                     height: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(position, look-at) of the north-up top view over ``look`` (viewer frame)."""
        lk = world_to_view(self.home_xy) if look is None else np.asarray(look, dtype=float)
        h = self._camera_height if height is None else float(height)
        return np.array([lk[0], lk[1] - 1e-3 * h, lk[2] + h]), lk

    def _place_camera(self, cam: Any, pos: np.ndarray, look: np.ndarray) -> None:
        cam.position = tuple(pos)
        cam.look_at = tuple(look)  # after the position: position moves the look-at too
        if not np.allclose(cam.up_direction, (0.0, 0.0, 1.0)):
            cam.up_direction = (0.0, 0.0, 1.0)

    def reset_view(self, client: Any) -> None:
        """``client``'s camera back to the north-up top view of the map."""
        cam = getattr(client, "camera", None)
        if cam is None or cam.update_timestamp == 0.0:  # no camera message from it yet
            return
        pos, look = self._home_camera()
        self._place_camera(cam, pos, look)

    @classmethod
    def tilted(cls, position, look_at) -> bool:
        """Whether a camera is off the north-up top view (tilted or turned)."""
        d = np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float)
        hgt = -d[2]
        if hgt <= 0:
            return True
        off = -d[:2] / hgt  # horizontal offset of the camera from its look-at, per height
        return bool(abs(off[0]) > cls.TILT_MAX or not (-cls.TILT_MAX <= off[1] <= 0.0))

    def _lock_2d(self, v: dict[str, Any]) -> None:
        """2-D lock: put a tilted or turned camera back straight above its look-at point,
        at the same distance (a left-drag then cannot tip the chart into an oblique view)."""
        cam = v["client"].camera
        if v["3d"].value:
            self._scale_bar(v, cam, np.asarray(cam.position, float), np.asarray(cam.look_at, float))
            return
        pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
        self._scale_bar(v, cam, pos, look)
        if not self.tilted(pos, look):
            v["armed"] = True
            return
        if not v["armed"]:  # the browser's default camera, before the console's initial one
            return
        dist = float(np.linalg.norm(look - pos))
        look = np.array([look[0], look[1], 0.0])
        p, lk = self._home_camera(look, max(dist, 0.5))
        self._place_camera(cam, p, lk)

    def _scale_bar(self, v: dict[str, Any], cam: Any, pos: np.ndarray, look: np.ndarray) -> None:
        """The View folder's scale bar from this browser's camera (its height over the water
        at the look-at point, vertical field of view and canvas height)."""
        h = max(1e-6, float(np.linalg.norm(look - pos)))
        rows = float(getattr(cam, "image_height", 0) or 0)
        fov = float(getattr(cam, "fov", 0.0) or 0.0)
        m_px = 2.0 * h * math.tan(0.5 * fov) / rows if rows > 0 and fov > 0 else math.nan
        html = ins.scale_bar_html(m_px)
        if v.get("bar_html") != html:
            v["bar_html"] = html
            v["bar"].content = html

    def _follow(self, snap: ConsoleSnapshot) -> None:
        """Browsers with *follow vessel* on: their look-at point moves onto the vessel."""
        if snap.pose is None:
            return
        target = world_to_view(np.asarray(snap.pose[:2], dtype=float))
        now = time.monotonic()
        with self._lock:
            views = list(self._views.values())
        for v in views:
            if not v["follow"].value or now - v["follow_wall"] < self.FOLLOW_PERIOD_S:
                continue
            v["follow_wall"] = now
            try:
                cam = v["client"].camera
                if cam.update_timestamp == 0.0:
                    continue
                shift = target - np.asarray(cam.look_at, dtype=float)
                shift[2] = 0.0
                if float(np.hypot(shift[0], shift[1])) > 0.02:
                    cam.position = tuple(np.asarray(cam.position, dtype=float) + shift)
            except Exception:  # noqa: BLE001 - the client may have gone
                pass

    def _grid_note(self) -> str:
        cell, section = self._grid_steps
        return (f"grid: {cell:g} m squares, labelled lines every {section:g} m "
                f"(x north, y east)")

    def _add_gate(self, client: Any) -> dict[str, Any]:
        """The token field and *unlock* button of one (locked) client."""
        with self._lock:
            if client.client_id in self._unlocked or client.client_id in self._gates:
                return self._gates.get(client.client_id, {})
            gate: dict[str, Any] = {}
            self._gates[client.client_id] = gate
        o = self._order0
        gate["note"] = client.gui.add_markdown(self.LOCK_NOTE, order=o + 0.001)
        gate["token"] = client.gui.add_text("token", "", order=o + 0.002,
                                            hint="the console token (printed when it started)")
        gate["unlock"] = client.gui.add_button("unlock", icon=viser.Icon.LOCK_OPEN, order=o + 0.003)

        def on_unlock(ev: Any) -> None:
            try:
                self.try_unlock(client, str(gate["token"].value))
            except Exception as e:  # noqa: BLE001 - never raise into viser's threads
                self._notify(f"internal error: {type(e).__name__}: {e}", client, shared=False)

        gate["unlock"].on_click(on_unlock)
        return gate

    def try_unlock(self, client: Any, text: str) -> bool:
        """Check ``text`` against the token; right: give ``client`` its controls."""
        gate = self._gates.get(client.client_id)
        if gate is not None and "token" in gate:
            self._set_quiet(gate["token"], "value", "")  # the token does not stay in the field
        now = time.monotonic()
        with self._lock:
            if client.client_id in self._unlocked:
                return True
            last = self._wrong_token_at.get(client.client_id, -math.inf)
            wait = last + self.UNLOCK_RETRY_S - now
            ok = wait <= 0 and self.auth.check(text.strip() or None)
            if wait <= 0 and not ok:
                self._wrong_token_at[client.client_id] = now
        if not ok:
            self.unlock_refusals += 1
            self._notify("wrong token" if wait <= 0 else
                         f"wait {max(wait, 0.1):.1f} s before the next try", client, shared=False)
            return False
        self.unlock(client)
        return True

    def unlock(self, client: Any) -> dict[str, Any]:
        """Replace ``client``'s token field by its own control panel."""
        with self._lock:
            gate = self._gates.pop(client.client_id, None) or {}
        for handle in gate.values():
            try:
                handle.remove()
            except Exception:  # noqa: BLE001 - the client may have gone
                pass
        ctl = self._client_panel(client, control=True)
        try:
            client.add_notification("unlocked", "the controls of this viewer work now",
                                    color="green", auto_close_seconds=4.0)
        except Exception:  # noqa: BLE001
            pass
        return ctl

    def _client_panel(self, client: Any, control: bool) -> dict[str, Any]:
        """``client``'s own control panel (its GUI only: what it picks changes no other
        browser).  ``control``: with the token's *take control* button and note."""
        k = [0]

        def order() -> float:
            k[0] += 1
            return self._order0 + 0.001 * k[0]

        ctl: dict[str, Any] = {"client_id": client.client_id}
        o = self._order0
        if control:
            ctl["take"] = client.gui.add_button("take control", icon=viser.Icon.STEERING_WHEEL,
                                                order=o + 0.0006,
                                                hint="make this browser the one whose commands "
                                                     "are carried out")
            ctl["take"].on_click(self._guarded(lambda ev: self.take_control(client), ctl,
                                               command=False))
            ctl["control_note"] = client.gui.add_markdown("", order=o + 0.0007)
        self._build_controls(client.gui, self.runtime.snapshot(), ctl, order)
        if not control and "click_mode" in ctl and "click_mode" in self.handles:
            # the server's own (hidden) panel follows the last browser's choice: the console's
            # own code and the tests read it; no other browser sees it
            ctl["click_mode"].on_update(lambda ev: self._set_quiet(
                self.handles["click_mode"], "value", ctl["click_mode"].value))
        with self._lock:
            (self._unlocked if control else self._own)[client.client_id] = ctl
            self._panels.append(ctl)
        if control:
            ctl["control_note"].content = self.control_note(ctl)
        self._sync_dw_sliders(self.runtime.dw_config(), [ctl])
        for key, cb in ctl.get("layers", {}).items():  # the scene's layers are shared
            self._set_quiet(cb, "value", bool(self.layers[key].visible))
        return ctl

    def panel_of(self, client: Any) -> dict[str, Any] | None:
        """The control panel of ``client`` (its own; the server's for None)."""
        return self._panel_for(client)

    def _panel_for(self, client: Any) -> dict[str, Any] | None:
        """The control panel a click of ``client`` acts through; None while it is locked.
        Without a token every browser has its own panel (from its connection on; until
        then, and for the server's own calls, the server's hidden one)."""
        if not self.auth.required:
            with self._lock:
                own = self._own.get(getattr(client, "client_id", None)) if client is not None else None
            return own if own is not None else (self._panels[0] if self._panels else None)
        if client is None:
            return None
        with self._lock:
            return self._unlocked.get(getattr(client, "client_id", None))

    def _may_use(self, ctl: dict[str, Any] | None, client: Any) -> bool:
        """May ``client`` act through panel ``ctl``?  Without a token: anyone.  With one: only
        the client that unlocked it; ``client`` None is the server's own code (tests)."""
        if ctl is None or not self.auth.required or client is None:
            return True
        with self._lock:
            return self._unlocked.get(getattr(client, "client_id", None)) is ctl

    # ----------------------------------------------------------------- one operator in control
    def _in_control(self, client: Any) -> bool:
        """With a token required, one unlocked browser is in control: only its commands are
        carried out (STOP is not a command here: it works from every panel).  Nobody in control
        (at the start, or after the controller left): the first command takes control.
        Without a token (a loopback console, one shared panel) and for the server's own
        calls (``client`` None): always."""
        if not self.auth.required or client is None:
            return True
        cid = getattr(client, "client_id", None)
        with self._lock:
            if self._controller is None or self._controller not in self._unlocked:
                if cid not in self._unlocked:
                    return False
                self._controller = cid
            return self._controller == cid

    def _not_in_control(self) -> str:
        return (f"browser #{self._controller} is in control: press 'take control' first "
                "(STOP always works)")

    def take_control(self, client: Any) -> None:
        """``client`` (unlocked) becomes the one browser whose commands are carried out."""
        cid = getattr(client, "client_id", None)
        with self._lock:
            if cid not in self._unlocked:
                raise CommandError(self.LOCKED)
            before, self._controller = self._controller, cid
        if before != cid:
            self._notify(f"browser #{cid} took control", error=False)
            old = self.server.get_clients().get(before) if before is not None else None
            if old is not None:
                try:
                    old.add_notification("control taken", f"browser #{cid} is in control now; "
                                         "this one watches (STOP still works)", color="yellow",
                                         auto_close_seconds=6.0)
                except Exception:  # noqa: BLE001 - the client may have gone
                    pass
        self._last_panel_wall = -math.inf  # every panel's note at the next frame

    def control_note(self, ctl: dict[str, Any]) -> str:
        c = self._controller
        if c is not None and c == ctl.get("client_id"):
            return "**you are in control**"
        if c is None or c not in self._unlocked:
            return "nobody in control: the first command takes it"
        return f"browser #{c} is in control — press *take control* to command (STOP always works)"

    # ----------------------------------------------------------------- viewer hardening
    def _harden_viewer(self) -> None:
        """What viser offers every client that the console must not: the *share* button (a
        public tunnel to this viewer, on any client's request) goes, and a WebSocket from a
        page of another origin is closed before it gets anything (code 1008)."""
        try:
            self.server.gui.configure_theme(show_share_button=False)
        except Exception:  # noqa: BLE001 - cosmetic
            pass
        ws = getattr(self.server, "_websock_server", None)
        try:
            from viser import _messages

            ws.unregister_handler(_messages.ShareUrlRequest)  # type: ignore[union-attr]
        except Exception:  # noqa: BLE001 - not registered in this viser version
            pass
        if ws is None or not hasattr(ws, "on_client_connect") or not hasattr(ws, "_live_connections"):
            log.warning("this viser version gives no access to the viewer's WebSocket "
                        "handshake: its Origin is not checked")
            return
        ws.on_client_connect(self._check_origin)

    async def _check_origin(self, conn: Any) -> None:
        raw = self.server._websock_server._live_connections.get(conn.client_id)
        request = getattr(raw, "request", None)
        if raw is None or request is None:
            return
        origin = request.headers.get("Origin")
        if self.auth.origin_allowed(origin, request.headers.get("Host"), "http"):
            return
        self.refused_origins += 1
        log.warning("viewer: refused a WebSocket from Origin %r", origin)
        await raw.close(1008, "cross-origin connection refused")

    @staticmethod
    def _legend_html() -> str:
        def sw(rgb, label):
            return (f'<span style="display:inline-block;width:0.9em;height:0.9em;margin-right:4px;'
                    f'border:1px solid #888;background:rgb{tuple(rgb)}"></span>{label}')

        items = [sw(LEGEND[k], k) for k in CLASS_NAMES] + [
            sw(C_SCAN, "laser hits"), sw(C_PATH, "path"), sw(C_LOOKAHEAD, "lookahead"),
            sw(C_GOAL, "goal"), sw(C_DW_OK, "DW admissible"), sw(C_DW_BAD, "DW inadmissible"),
            sw(C_DW_BEST, "DW chosen"), sw(C_VESSEL, "vessel"), sw(C_MOCAP, "mocap"),
            sw(C_TRUTH, "truth"), sw(C_TRACK, "tracked obstacle (arrow: 4 s ahead)")]
        return '<div style="font-size:0.8em;line-height:1.5">' + "<br>".join(items) + "</div>"

    # ----------------------------------------------------------------- GUI callbacks
    def _guarded(self, fn: Callable[[Any], None], ctl: dict[str, Any] | None = None,
                 command: bool = True) -> Callable[[Any], None]:
        """GUI callbacks: skip programmatic syncs, refuse a client that may not use panel
        ``ctl`` (or, for a ``command``, that another browser is in control), turn refusals
        into a visible message, and never let an exception escape into viser's threads."""

        def cb(event: Any) -> None:
            if getattr(self._sync, "on", False):
                return
            client = getattr(event, "client", None)
            try:
                if not self._may_use(ctl, client):
                    self._notify(self.LOCKED, client, shared=False)
                    return
                if command and not self._in_control(client):
                    self._notify(self._not_in_control(), client, shared=False)
                    return
                fn(event)
            except CommandError as e:
                self._notify(str(e), client)
            except Exception as e:  # noqa: BLE001 - the server thread must survive
                self._notify(f"internal error: {type(e).__name__}: {e}", client)

        return cb

    def _set_quiet(self, handle: Any, attr: str, value: Any) -> None:
        """Set a GUI handle's attribute without triggering our own callbacks."""
        self._sync.on = True
        try:
            setattr(handle, attr, value)
        finally:
            self._sync.on = False

    def _notify(self, text: str, client: Any = None, *, error: bool = True,
                shared: bool = True) -> None:
        """Show a command outcome in the panel (and as a client notification when known);
        ``shared=False``: only to ``client`` (a locked client cannot write into everyone's
        message line)."""
        msg = ("⚠ " if error else "✓ ") + text
        try:
            if shared:
                with self._lock:
                    self.message = msg
                    self._message_wall = time.monotonic()
                    self._stop_seen = False
                    s = self.runtime.snapshot()
                    self._message_scenario = s.scenario
                self.handles["message"].content = msg
            if client is not None and error:
                client.add_notification("refused", text, color="red", auto_close_seconds=6.0)
        except Exception:  # noqa: BLE001 - a message must never take the view down
            pass

    def _touch(self, key: str) -> None:
        self._touched[key] = time.monotonic()

    def _held(self, key: str) -> bool:
        return time.monotonic() - self._touched.get(key, -math.inf) < self.HOLD_OFF_S

    def _mark_dirty(self) -> None:
        self._dirty = True

    def _panels_now(self) -> list[dict[str, Any]]:
        with self._lock:
            return list(self._panels)

    def _make_layer_cb(self, key: str, ctl: dict[str, Any]) -> Callable[[Any], None]:
        def cb(ev: Any) -> None:
            value = bool(ctl["layers"][key].value)
            self.layers[key].visible = value  # the scene is shared: so are its layers
            for other in self._panels_now():
                if other is not ctl:
                    self._set_quiet(other["layers"][key], "value", value)
        return cb

    def _cmd_stop(self) -> None:
        self.runtime.stop()
        self._notify("STOP: thrusters zeroed", error=False)

    def _cmd_resume(self) -> None:
        self.runtime.resume()
        self._notify("resumed", error=False)

    def _cmd_pause(self, ctl: dict[str, Any]) -> None:
        paused = ctl["pause"].label == RUN_PAUSE  # the label shows what a press does
        self._touch("pause")
        self.runtime.set_paused(paused)
        for p in self._panels_now():
            self._set_quiet(p["pause"], "label", RUN_CONTINUE if paused else RUN_PAUSE)

    def _cmd_seek(self, ctl: dict[str, Any]) -> None:
        t = float(ctl["timeline"].value)
        self._touch("seek")
        self.runtime.seek(t)
        self._clear_view_state()
        for p in self._panels_now():
            if p is not ctl and "timeline" in p:
                self._set_quiet(p["timeline"], "value", t)

    def _cmd_play(self, ctl: dict[str, Any]) -> None:
        paused = ctl["play"].label == "pause"  # the label shows what a press does
        rt = self.runtime
        if not paused and rt.replay_end is not None and rt.snapshot().t >= rt.replay_end - 1e-6:
            rt.seek(0.0)  # play at the end: from the start again
            self._clear_view_state()
        self._touch("pause")
        rt.set_paused(paused)
        for p in self._panels_now():
            self._set_quiet(p["pause"], "label", RUN_CONTINUE if paused else RUN_PAUSE)
            if "play" in p:
                self._set_quiet(p["play"], "label", "play" if paused else "pause")

    def _cmd_record(self, ctl: dict[str, Any]) -> None:
        start = ctl["record"].label == REC_START  # the label shows what a press does
        self._touch("record")
        st = self.runtime.start_recording() if start else self.runtime.stop_recording()
        for p in self._panels_now():
            self._set_quiet(p["record"], "label", REC_STOP if start else REC_START)
            self._set_quiet(p["record"], "color", "red" if start else None)
            p["rec_note"].content = self.recording_markdown(st)
        if start:
            self._notify(f"recording to {st.get('name')}", error=False)
        else:
            last = st.get("last") or {}
            self._notify(f"recording {last.get('name')} saved: {last.get('messages', 0)} messages, "
                         f"{last.get('dropped', 0)} dropped", error=False)

    def recording_markdown(self, rec: dict[str, Any]) -> str:
        """The Recording folder's note: what is being written, or a link to the last file."""
        if rec.get("on"):
            return (f"● **REC** `{rec.get('name')}`  \n{rec.get('messages', 0)} messages, "
                    f"{rec.get('dropped', 0)} dropped")
        last = rec.get("last")
        if not last:
            return "not recording"
        name = str(last.get("name", ""))
        link = f"[{name}]({self.api_url}/api/recordings/{name})" if self.api_url else f"`{name}`"
        why = f" — ended: {last['why']}" if last.get("why") else ""
        return (f"last: {link}  \n{last.get('messages', 0)} messages, {last.get('dropped', 0)} "
                f"dropped, {last.get('bytes', 0) / 1e6:.1f} MB{why}")

    def _cmd_reset(self) -> None:
        self.runtime.reset()
        self._clear_view_state()
        self._notify("scenario reset", error=False)

    def _cmd_scenario(self, ctl: dict[str, Any]) -> None:
        name = str(ctl["scenario"].value)
        self._touch("scenario")
        try:
            # built-in names only: a client can send any string as the dropdown's value
            self.runtime.load_scenario(name, builtin_only=True)
        except CommandError:
            self._set_quiet(ctl["scenario"], "value", self.runtime.snapshot().scenario)
            raise
        for p in self._panels_now():
            if p is not ctl:
                self._set_quiet(p["scenario"], "value", name)
        self._clear_view_state()
        self._notify(f"scenario {name} loaded", error=False)

    def _cmd_backend(self, ctl: dict[str, Any]) -> None:
        name = str(ctl["backend"].value)
        try:
            self.runtime.set_backend(name)
        except CommandError:
            self._set_quiet(ctl["backend"], "value", self.runtime.snapshot().backend)
            raise
        self._notify(f"backend {name}", error=False)

    def _cmd_speed(self, ctl: dict[str, Any]) -> None:
        label = str(ctl["speed"].value)
        self._touch("speed")
        factor = next((s for s in SPEEDS if _speed_label(s) == label), None)
        if factor is None:
            try:
                factor = 0.0 if label == "max" else float(label.lstrip("×"))
            except ValueError:
                raise CommandError(f"unknown speed {label!r}") from None
        self.runtime.set_speed(factor)

    def _cmd_dw_preset(self, ctl: dict[str, Any]) -> None:
        self._touch("dw")
        cfg = self.runtime.patch_dw({"preset": ctl["dw_preset"].value})
        self._sync_dw_sliders(cfg)

    def _make_dw_cb(self, key: str, ctl: dict[str, Any]) -> Callable[[Any], None]:
        def cb(ev: Any) -> None:
            v = float(ctl["dw_sliders"][key].value)
            self._touch("dw")
            changes: dict[str, Any] = {key: v}
            if key == "w_v":
                changes["w_t"] = 1.0 - v
            try:
                cfg = self.runtime.patch_dw(changes)
            except CommandError:
                self._sync_dw_sliders(self.runtime.snapshot().dw)
                raise
            self._sync_dw_sliders(cfg)
        return cb

    def _sync_dw_sliders(self, cfg: Any, panels: list[dict[str, Any]] | None = None) -> None:
        self._last_dw_cfg = cfg
        for p in self._panels_now() if panels is None else panels:
            for key, s in p["dw_sliders"].items():
                self._set_quiet(s, "value", float(getattr(cfg, key)))
            if cfg.preset in ("simulations", "experiments"):
                self._set_quiet(p["dw_preset"], "value", cfg.preset)

    def _cmd_start_mission(self) -> None:
        with self._lock:
            wps = list(self.pending_waypoints)
        if not wps:
            raise CommandError("no waypoints: choose click mode 'waypoints' and click on the water")
        self.runtime.set_mission(wps)
        with self._lock:
            self.pending_waypoints.clear()
            self.selected = None
        self._dirty = True
        self._notify(f"mission with {len(wps)} waypoint(s) sent", error=False)

    def _cmd_clear(self) -> None:
        with self._lock:
            self.pending_waypoints.clear()
            if self.selected is not None and self.selected[0] == "draft":
                self.selected = None
        self._dirty = True
        self._notify("waypoints cleared", error=False)

    # ----------------------------------------------------------------- mission editing
    EDIT_WAIT_S = 2.0
    """An edit of a running mission waits this long for the loop's verdict (a refusal there
    is shown like one in this thread)."""

    def _running_items(self, i: int | None = None) -> tuple[list[dict], int]:
        """The running mission's items and current index; with ``i``, check that item ``i``
        is still to come and has a position.  :class:`CommandError` says why not."""
        snap = self.runtime.snapshot()
        if not mission_active(snap):
            raise CommandError("no mission is running: click mode 'waypoints' composes one")
        items, index, _status = mission_of(snap)
        if i is not None:
            if not 0 <= i < len(items):
                raise CommandError(f"the mission has no item {i + 1} (it has {len(items)})")
            if i < index:
                raise CommandError(f"item {i + 1} is done: only items {index + 1}..{len(items)} "
                                   "are still to come and can be edited")
            if items[i].get("xy") is None:
                raise CommandError(f"item {i + 1} ({items[i].get('kind')}) has no position")
        return items, index

    def _resend(self, new: list[dict], what: str) -> None:
        """Send the edited items still to come as the mission; wait for the loop's verdict."""
        seq, _pts = self.runtime.set_mission_items(new)
        self._verdict(seq)
        with self._lock:
            self.selected = None
            self.edits += 1
        self._dirty = True
        self._last_panel_wall = -math.inf
        self._notify(f"{what}: mission re-sent with the {len(new)} item(s) still to come",
                     error=False)

    def _verdict(self, seq: Any) -> None:
        """Wait (at most EDIT_WAIT_S) for the loop's verdict on command ``seq``; its refusal
        raises :class:`CommandError` with the loop's reason."""
        wait = getattr(self.runtime, "wait_applied", None)
        out = wait(seq, self.EDIT_WAIT_S) if wait is not None and isinstance(seq, int) else None
        if isinstance(out, str) and out.startswith("refused: "):
            raise CommandError(out[len("refused: "):])

    def _check_draft_point(self, x: float, y: float) -> None:
        from console.runtime.commands import check_free, check_reachable, check_xy

        snap = self.runtime.snapshot()  # refused at the click, not at "start mission"
        q = check_xy(snap, x, y, "waypoint")
        check_free(snap, q, "waypoint")
        check_reachable(snap, [(x, y)], ["waypoint"])

    def move_waypoint(self, which: tuple[str, int], x: float, y: float) -> None:
        """Move a draft waypoint, or an item of the running mission (then re-sent)."""
        src, i = which
        x, y = float(x), float(y)
        if src == "draft":
            self._check_draft_point(x, y)
            with self._lock:
                if not 0 <= i < len(self.pending_waypoints):
                    raise CommandError(f"the draft has no waypoint {i + 1}")
                self.pending_waypoints[i] = (x, y)
            self._dirty = True
            self._notify(f"draft waypoint {i + 1} moved to ({x:.2f}, {y:.2f})", error=False)
            return
        items, index = self._running_items(i)
        new = items[index:]
        new[i - index] = dict(new[i - index], xy=[x, y])
        self._resend(new, f"item {i + 1} moved to ({x:.2f}, {y:.2f})")

    def insert_waypoint(self, x: float, y: float) -> None:
        """*edit mission*: a waypoint into the nearest leg still to come (within
        INSERT_NEAR_M; else at the end) of the running mission, or of the draft."""
        x, y = float(x), float(y)
        snap = self.runtime.snapshot()
        if not mission_active(snap):
            self._check_draft_point(x, y)
            with self._lock:
                pts = list(enumerate(self.pending_waypoints))
            k = insert_index(pts, (x, y))
            self._append_point(self.pending_waypoints, (x, y),
                               "a mission needs 1 to 100 waypoints", at=k)
            self._notify(f"draft waypoint {len(pts) + 1 if k is None else k + 1} inserted at "
                         f"({x:.2f}, {y:.2f}); press 'start mission'", error=False)
            return
        items, index = self._running_items()
        pts = [(k, it["xy"]) for k, it in enumerate(items) if k >= index and it.get("xy")]
        start = None if snap.pose is None else snap.pose[:2]
        k = insert_index(pts, (x, y), start)
        new = items[index:]
        at = len(new) if k is None else k - index
        new.insert(at, {"kind": "waypoint", "xy": [x, y]})
        self._resend(new, f"waypoint inserted at ({x:.2f}, {y:.2f}) as item {index + at + 1}")

    def _cmd_delete_selected(self) -> None:
        with self._lock:
            sel = self.selected
        if sel is None:
            raise CommandError("nothing selected: click a waypoint's marker first (click mode "
                               "'waypoints' or 'edit mission')")
        src, i = sel
        if src == "draft":
            with self._lock:
                if not 0 <= i < len(self.pending_waypoints):
                    raise CommandError(f"the draft has no waypoint {i + 1}")
                self.pending_waypoints.pop(i)
                self.selected = None
            self._dirty = True
            self._notify(f"draft waypoint {i + 1} deleted", error=False)
            return
        items, index = self._running_items(i)
        new = items[index:]
        new.pop(i - index)
        if not any(it.get("xy") is not None for it in new):
            raise CommandError(f"item {i + 1} is the last place still to come: 'abort mission' "
                               "ends the mission")
        self._resend(new, f"item {i + 1} deleted")

    def _cmd_survey(self, ctl: dict[str, Any], action: str) -> None:
        """The Survey folder's buttons (console/live/survey.py); a refusal is the message."""
        rt = self.runtime
        if action == "start":
            st = rt.start_survey(str(ctl["survey_drive"].value))
            self._clear_view_state()
            self._notify(f"survey started ({st['drive']})", error=False)
        elif action == "stop":
            st = rt.stop_survey()
            cov = st.get("coverage")
            self._notify("survey stopped" + ("" if cov is None else
                                             f" at {100 * cov:.1f} % of the water"), error=False)
        else:
            st = rt.save_survey(str(ctl["survey_name"].value).strip())
            files = st.get("files") or []
            self._notify(f"survey saved: {len(files)} files, "
                         f"{files[0] if files else ''}", error=False)

    def _cmd_abort(self) -> None:
        self.runtime.mission_control("abort")
        self._notify("mission aborted", error=False)

    def marker_at(self, p: Any) -> tuple[str, int] | None:
        """The numbered marker under world point ``p`` (within PICK_M): draft waypoints first,
        then the running mission's items still to come."""
        q = np.asarray(p, dtype=float)[:2]
        with self._lock:
            cands = [(("draft", k), xy) for k, xy in enumerate(self.pending_waypoints)]
        snap = self.runtime.snapshot()
        if mission_active(snap):
            items, index, _ = mission_of(snap)
            cands += [(("mission", k), it["xy"]) for k, it in enumerate(items)
                      if k >= index and it.get("xy") is not None]
        best, best_d = None, PICK_M
        for which, xy in cands:
            d = float(np.hypot(*(np.asarray(xy, dtype=float) - q)))
            if d < best_d:
                best, best_d = which, d
        return best

    def _select(self, which: tuple[str, int]) -> str:
        with self._lock:
            self.selected = which
        self._dirty = True
        self._last_panel_wall = -math.inf  # the list shows the selection at the next frame
        what = "draft waypoint" if which[0] == "draft" else "mission item"
        return f"selected {what} {which[1] + 1}: drag it to move it, 'delete selected' deletes it"

    def _marker_name(self, which: tuple[str, int]) -> str:
        return f"/plan/{which[0]}/m{which[1]}"

    def drag_marker(self, which: tuple[str, int], phase: str, end_position: Any,
                    client: Any = None) -> np.ndarray | None:
        """A drag of a numbered marker (viser's scene-node drag, viewer frame): while it lasts
        the marker follows the pointer; at its end the waypoint moves there (a running
        mission is re-sent; a refusal puts the marker back and says why).  Returns the world
        point of the drop."""
        name = self._marker_name(which)
        end = np.asarray(end_position, dtype=float)
        p = self._drop_point(end, client)
        if phase != "end":
            h = self.handles.get(name)
            if h is not None and p is not None:
                h.position = tuple(world_to_view(p, z=0.06))
            return None
        ctl = self._panel_for(client)
        # refusals of who may drag are this browser's business only (a locked client writes
        # nothing into the shared feedback line); the marker goes back either way
        why = self.LOCKED if ctl is None else (
            "a replay is read-only: waypoints cannot be moved" if "click_mode" not in ctl else (
                None if self._in_control(client) else self._not_in_control()))
        try:
            if why is not None:
                self._notify(why, client, shared=client is None)
            elif p is None:
                raise CommandError("the drop did not hit the water plane")
            else:
                self.move_waypoint(which, float(p[0]), float(p[1]))
                return p
        except CommandError as e:
            self._notify(str(e), client)
        self._markers.pop(name, None)  # redrawn where the waypoint still is
        self._dirty = True
        return p

    @staticmethod
    def _drop_point(end: np.ndarray, client: Any) -> np.ndarray | None:
        """World point under the pointer of a drag: viser gives the pointer on a plane
        through the grab point facing the camera; the ray from this browser's camera through
        it meets the water plane there (without a camera: straight down)."""
        cam = getattr(client, "camera", None)
        try:
            pos = None if cam is None else np.asarray(cam.position, dtype=float)
        except Exception:  # noqa: BLE001 - a client without camera state yet
            pos = None
        if pos is not None and pos.shape == (3,) and pos[2] > end[2] + 1e-6:
            hit = ray_to_world(pos, end - pos)
            if hit is not None:
                return hit
        return view_to_world(end) if end.shape == (3,) and np.all(np.isfinite(end)) else None

    # ----------------------------------------------------------------- zones
    def _zones_api(self) -> Callable[[list], Any]:
        fn = getattr(self.runtime, "set_zones", None)
        if fn is None:
            raise CommandError(ZONES_NA)
        return fn

    def _cmd_close_zone(self, ctl: dict[str, Any]) -> None:
        set_zones = self._zones_api()
        with self._lock:
            pts = list(self.zone_draft)
        if len(pts) < 3:
            raise CommandError(f"a zone needs at least 3 vertices, {len(pts)} clicked (click "
                               "mode 'draw zone')")
        kind = ZONE_KINDS.get(str(ctl["zone_kind"].value), "keep_out")
        new: dict[str, Any] = {"kind": kind, "polygon": [[x, y] for x, y in pts]}
        if kind == "speed_limit":
            new["speed_mps"] = float(ctl["zone_speed"].value)
        zones = zone_dicts(getattr(self.runtime.snapshot(), "zones", ()))
        self._verdict(set_zones(zones + [new]))
        with self._lock:
            self.zone_draft.clear()
        self._dirty = True
        self._notify(f"{kind.replace('_', '-')} zone with {len(pts)} vertices sent "
                     f"({len(zones) + 1} zone(s))", error=False)

    def _cmd_clear_zones(self) -> None:
        set_zones = self._zones_api()
        self._verdict(set_zones([]))
        with self._lock:
            self.zone_draft.clear()
        self._dirty = True
        self._notify("zones cleared", error=False)

    def _append_point(self, points: list, p: tuple[float, float], full: str,
                      at: int | None = None) -> int:
        """Put ``p`` into a clicked list (draft waypoints, zone vertices) at ``at`` (None: the
        end), at most 100 points (else ``full`` is the refusal); returns the new length."""
        with self._lock:
            if len(points) >= 100:
                raise CommandError(full)
            points.insert(len(points) if at is None else at, p)
            n = len(points)
        self._dirty = True
        return n

    def _zone_vertex(self, x: float, y: float) -> str:
        self._zones_api()
        from console.runtime.commands import check_xy

        check_xy(self.runtime.snapshot(), x, y, "zone vertex")
        n = self._append_point(self.zone_draft, (x, y), "a zone has at most 100 vertices")
        return (f"zone vertex {n} at ({x:.2f}, {y:.2f})"
                + ("; press 'close zone' (Zones folder) to send it" if n >= 3 else ""))

    def _clear_view_state(self) -> None:
        with self._lock:
            self._trail.clear()
            self._series.clear()
            self.pending_waypoints.clear()
            self.selected = None
            self.zone_draft.clear()
            self._last_t = -math.inf
            self._epoch += 1
        self._dirty = True

    # ----------------------------------------------------------------- clicks
    def _register_click(self) -> None:
        sc = self.server.scene

        def on_click(event: Any) -> None:
            try:
                self.handle_click(event.ray_origin, event.ray_direction, client=event.client)
            except Exception as e:  # noqa: BLE001 - never raise into viser's threads
                self._notify(f"internal error: {type(e).__name__}: {e}", getattr(event, "client", None))

        if hasattr(sc, "on_click") and hasattr(sc, "remove_click_callback"):
            sc.on_click()(on_click)  # viser >= 1.1; on_pointer_event is deprecated there
        else:  # pragma: no cover - older viser
            sc.on_pointer_event(event_type="click")(on_click)
        self._click_cb = on_click

    def handle_click(self, ray_origin, ray_direction, client: Any = None) -> np.ndarray | None:
        """A click on the canvas: intersect the ray (viewer frame) with the water plane and act
        by the click mode.  Returns the clicked world point (None if the ray misses)."""
        ctl = self._panel_for(client)
        if ctl is None:  # a locked client writes nothing into the shared message line
            self._notify(self.LOCKED, client, shared=False)
            return None
        p = ray_to_world(ray_origin, ray_direction)
        if p is None:  # a miss is this client's business only
            self._notify("click did not hit the water plane", client, shared=client is None)
            return None
        x, y = float(p[0]), float(p[1])
        if client is not None:
            self.show_click(client, p)
        if "click_mode" not in ctl:  # a replay: read-only
            self._notify("a replay is read-only: clicks do not set goals or obstacles", client,
                         shared=client is None)
            return None
        mode = ctl["click_mode"].value
        if mode != "measure" and not self._in_control(client):  # the ruler changes nothing
            self._notify(self._not_in_control(), client, shared=False)
            return None
        try:
            if mode == "set goal":
                g = self.runtime.set_goal(x, y)
                self._notify(f"goal set to ({g[0]:.2f}, {g[1]:.2f})", error=False)
            elif mode == "add virtual obstacle":
                oid = self.runtime.add_obstacle(
                    kind="box", center=(x, y),
                    size=(float(ctl["obs_w"].value), float(ctl["obs_h"].value)),
                    velocity=(float(ctl["obs_vx"].value), float(ctl["obs_vy"].value)),
                    virtual=True)
                self._notify(f"virtual obstacle {oid} added at ({x:.2f}, {y:.2f})", error=False)
            elif mode == "remove obstacle":
                oid = self._obstacle_at(p)
                if oid is None:
                    raise CommandError(f"no obstacle at ({x:.2f}, {y:.2f})")
                self.runtime.remove_obstacle(oid)
                self._notify(f"obstacle {oid} removed", error=False)
            elif mode in ("waypoints", "edit mission") and (hit := self.marker_at(p)) is not None:
                self._notify(self._select(hit), error=False)
            elif mode == "edit mission":
                self.insert_waypoint(x, y)
            elif mode == "draw zone":
                self._notify(self._zone_vertex(x, y), error=False)
            elif mode == "waypoints":
                self._check_draft_point(x, y)
                n = self._append_point(self.pending_waypoints, (x, y),
                                       "a mission needs 1 to 100 waypoints")
                self._notify(f"waypoint {n} at ({x:.2f}, {y:.2f}); press 'start mission'", error=False)
            elif mode == "measure":
                self._notify(self._measure((x, y)), error=False)
        except CommandError as e:
            self._notify(str(e), client)
        return p

    def _measure(self, p: tuple[float, float]) -> str:
        """The ruler: a first click starts it, the second ends it (range and bearing from the
        first point to the second); a third starts a new one."""
        with self._lock:
            a, b = self.ruler
            if a is None or b is not None:
                self.ruler = (p, None)
            else:
                self.ruler = (a, p)
            a, b = self.ruler
        self._dirty = True
        if b is None:
            return f"ruler from ({p[0]:.2f}, {p[1]:.2f}): click the second point"
        return "ruler: " + ins.range_bearing_text(a, b)

    def _draw_ruler(self) -> None:
        with self._lock:
            a, b = self.ruler
        if a is None:
            self._lines("/plan/ruler", np.zeros((0, 2, 3)), _rgb(C_RULER), 2.5)
            self._drop("/plan/ruler_label")
            return
        pts = np.array([a, b if b is not None else a], dtype=float)
        ring = _polyline_segments(world_to_view(_circle(0.12, 16, a), z=0.06))
        segs = np.concatenate([ring, world_to_view(pts, z=0.06).reshape(1, 2, 3)]) \
            if b is not None else ring
        self._lines("/plan/ruler", segs, _rgb(C_RULER), 2.5)
        name = "/plan/ruler_label"
        if b is None:
            self._drop(name)
        elif not self._unchanged(name, pts) or name not in self.handles:
            self.handles[name] = self.server.scene.add_label(
                name, ins.range_bearing_text(a, b, short=True),
                position=tuple(world_to_view(pts.mean(axis=0), z=0.07)), anchor="bottom-center")

    def _obstacle_at(self, p: np.ndarray) -> int | None:
        """The obstacle under ``p`` (inside its outline), else the nearest centre within 1 m;
        operator-placed obstacles first."""
        obs = sorted(self.runtime.snapshot().obstacles, key=lambda o: o.source != "operator")
        for o in obs:
            if o.polygon and _inside(p, np.asarray(o.polygon, dtype=float)):
                return o.id
        best, best_d = None, 1.0
        for o in obs:
            d = float(np.hypot(*(np.asarray(o.center, dtype=float) - p)))
            if d < best_d:
                best, best_d = o.id, d
        return best

    # ----------------------------------------------------------------- thread
    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._quit.clear()
        self._thread = threading.Thread(target=self._run, name="console-view", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._quit.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._thread = None
        try:
            if self._click_cb is not None and hasattr(self.server.scene, "remove_click_callback"):
                self.server.scene.remove_click_callback(self._click_cb)
        except Exception:  # noqa: BLE001 - the server may already be gone
            pass

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        next_due = time.monotonic()
        while not self._quit.is_set():
            t0 = time.perf_counter()
            try:
                self.redraw()
            except Exception as e:  # noqa: BLE001 - keep drawing; say what went wrong
                self._notify(f"view error: {type(e).__name__}: {e}")
            self.frame_ms.append((time.perf_counter() - t0) * 1e3)
            next_due += self.FRAME_PERIOD_S
            now = time.monotonic()
            if next_due < now:
                next_due = now + self.FRAME_PERIOD_S
            self._quit.wait(max(0.0, next_due - now))

    # ----------------------------------------------------------------- drawing
    def redraw(self, force: bool = False) -> None:
        """One frame from the latest snapshot (called by the view thread)."""
        snap = self.runtime.snapshot()
        now = time.monotonic()
        self.map_versions_seen.add(snap.map.version)
        self._collect(snap)
        if force or snap.seq != self._last_seq or self._dirty:
            self._last_seq = snap.seq
            self._dirty = False
            with self.server.atomic():
                self._draw_dynamic(snap)
            self._yield()
        if self._map_due(snap, now, force):
            self._draw_map(snap)
            self._yield()
        if force or now - self._last_panel_wall >= self.PANEL_PERIOD_S:
            self._last_panel_wall = now
            self._update_panels(snap)
        if self._views:
            self._follow(snap)
        self.frames += 1

    def _collect(self, snap: ConsoleSnapshot) -> None:
        """Trail, plot series and event log kept by the view, one sample per new snapshot
        time (≤ 10 Hz: the view's frame rate)."""
        with self._lock:
            if snap.t < self._last_t:  # reset / new scenario: a new map, whatever its version
                self._epoch += 1
                self._trail.clear()
                self._series.clear()
            if snap.t > self._last_t:
                self._last_t = snap.t
                if snap.pose is not None:
                    self._trail.append((snap.t, float(snap.pose[0]), float(snap.pose[1])))
                self._series.append(self._sample(snap))
            while self._trail and self._trail[0][0] < snap.t - TRAIL_S:
                self._trail.popleft()
            while self._series and self._series[0][0] < snap.t - self.PLOT_WINDOW_S:
                self._series.popleft()
        self.events.feed(snap.events, snap.t)

    @staticmethod
    def _sample(snap: ConsoleSnapshot) -> tuple[float, ...]:
        nan = math.nan
        v = np.asarray(snap.velocity, dtype=float)
        vc = np.asarray(snap.velocity_cmd, dtype=float)
        have = snap.pose is not None
        pc = (snap.health or {}).get("safety", {}).get("predicted_clearance_m")
        clr = ins.clearance_m(snap.scan_xy, snap.pose, snap.hull_radius_m)
        dt = getattr(snap, "dw_terms", None) or {}
        return (float(snap.t),
                float(np.hypot(*v[:2])) if have else nan,
                0.0 if ins.motion_held(snap) else float(np.hypot(*vc[:2])),
                float(snap.pose[2]) if have else nan,
                nan if snap.heading_ref is None else float(snap.heading_ref),
                float(snap.cross_track_m) if snap.mode == "following" else nan,
                nan if clr is None else clr,
                nan if pc is None else float(pc),
                *(float(dt[k]) if k in dt else nan
                  for k in ("heading", "distance", "velocity", "colregs")))

    def _map_due(self, snap: ConsoleSnapshot, now: float, force: bool) -> bool:
        m = snap.map
        key = (m.shape, float(m.resolution), tuple(m.origin), self._epoch)
        if key != self._last_map_key:
            return True  # a new map (scenario): draw at once
        if m.version == self._last_map_version:
            return False
        return force or now - self._last_map_wall >= self.MAP_PERIOD_S

    def _draw_map(self, snap: ConsoleSnapshot) -> None:
        m = snap.map
        img = map_rgb(m)
        pos, w, h = map_placement(m)
        self.handles["map"] = self.server.scene.add_image(
            "/map/grid", img, render_width=w, render_height=h, format="png",
            position=tuple(pos), cast_shadow=False, receive_shadow=False)
        key = (m.shape, float(m.resolution), tuple(m.origin), self._epoch)
        if key[:3] != self._grid_key:
            self._draw_grid(m)
        if self._last_map_key is not None and key[:3] != self._last_map_key[:3]:
            self.home_xy = self._home_of(m)
            self._camera_height = self._height_of(m)
            self._set_camera()  # "reset view" goes to the new map
        self._last_map_key = key
        self._last_map_version = m.version
        self._last_map_wall = time.monotonic()
        self.map_redraws += 1
        self.map_redraw_versions.append(m.version)

    @staticmethod
    def grid_steps(extent_m: float) -> tuple[float, float]:
        """(cell, labelled section) sizes [m] of the metre grid for a map ``extent_m`` wide."""
        for cell, section in ((0.5, 2.0), (1.0, 5.0), (2.0, 10.0), (5.0, 25.0), (10.0, 50.0)):
            if extent_m <= 12 * section:
                return cell, section
        return 50.0, 250.0

    def _draw_grid(self, m: MapLayers) -> None:
        """The labelled metre grid over the map: thin lines every cell, darker ones every
        section, labelled along the south (east coordinate y) and west (north coordinate x)
        edges of the free water (what the home view frames: a map's own edges can lie
        outside it)."""
        nx, ny = m.shape
        res = float(m.resolution)
        lo = np.asarray(m.origin, dtype=float)[:2]
        hi = lo + np.array([nx, ny]) * res
        cell, sec = self.grid_steps(float(max(hi - lo)))
        self._grid_steps = (cell, sec)
        self._grid_key = (m.shape, float(m.resolution), tuple(m.origin))
        centre = np.round(0.5 * (lo + hi) / sec) * sec  # lines fall on multiples of sec
        half = np.ceil(np.maximum(hi - centre, centre - lo) / sec) * sec
        sc = self.server.scene
        self.handles["grid"] = sc.add_grid(
            "/axes/grid", width=float(2 * half[1]), height=float(2 * half[0]), plane="xy",
            cell_size=cell, section_size=sec, cell_color=(200, 205, 215),
            section_color=(120, 130, 150), cell_thickness=0.6, section_thickness=1.2,
            position=tuple(world_to_view(centre, z=0.001)), shadow_opacity=0.0,
            fade_distance=1e4)
        for old in [k for k in self.handles if k.startswith("/axes/grid_label")]:
            self.handles.pop(old).remove()
        flo, fhi = self._free_box(m)
        xs = np.arange(math.ceil(flo[0] / sec) * sec, fhi[0] + 1e-9, sec)
        ys = np.arange(math.ceil(flo[1] / sec) * sec, fhi[1] + 1e-9, sec)
        for i, x in enumerate(xs):  # north coordinates, at the west edge
            name = f"/axes/grid_label_x{i}"
            self.handles[name] = sc.add_label(name, f"x {x:g} m", position=tuple(
                world_to_view(np.array([x, flo[1]]), z=0.05)), anchor="center-right",
                font_screen_scale=0.8)
        for j, y in enumerate(ys):  # east coordinates, at the south edge
            name = f"/axes/grid_label_y{j}"
            self.handles[name] = sc.add_label(name, f"y {y:g} m", position=tuple(
                world_to_view(np.array([flo[0], y]), z=0.05)), anchor="top-center",
                font_screen_scale=0.8)
        with self._lock:
            views = list(self._views.values())
        for v in views:
            try:
                v["scale"].content = self._grid_note()
            except Exception:  # noqa: BLE001 - the client may have gone
                pass

    def _unchanged(self, name: str, *arrays: Any) -> bool:
        """True when ``arrays`` equal what was last sent for node ``name`` (then nothing is
        re-sent); otherwise remember them."""
        arrs = tuple(np.asarray(a) for a in arrays)
        old = self._sent.get(name)
        if old is not None and len(old) == len(arrs) and all(
                a.shape == b.shape and np.array_equal(a, b) for a, b in zip(old, arrs)):
            return True
        self._sent[name] = tuple(a.copy() for a in arrs)
        return False

    def _drop(self, name: str) -> None:
        self._sent.pop(name, None)
        old = self.handles.pop(name, None)
        if old is not None:
            old.remove()

    def _lines(self, name: str, segs: np.ndarray, colors: Any, thickness: float) -> None:
        """(Re)draw a line-segment node when its content changed; an empty set removes it."""
        if len(segs) == 0:
            self._drop(name)
            return
        segs = np.asarray(segs, dtype=np.float32)
        ok = np.all(np.isfinite(segs.reshape(len(segs), -1)), axis=1)
        if not ok.all():  # never send NaN geometry to the browser
            segs = segs[ok]
            if isinstance(colors, np.ndarray) and colors.ndim >= 2 and colors.shape[0] == len(ok):
                colors = colors[ok]
            if len(segs) == 0:
                self._drop(name)
                return
        if self._unchanged(name, segs, colors, thickness) and name in self.handles:
            return
        self.handles[name] = self.server.scene.add_line_segments(
            name, segs, colors, thickness=thickness, thickness_units="screen")

    def _points(self, name: str, pts3: np.ndarray, color: Any, size: float) -> None:
        if len(pts3) == 0:
            self._drop(name)
            return
        pts3 = np.asarray(pts3, dtype=np.float32)
        if self._unchanged(name, pts3, color, size) and name in self.handles:
            return
        self.handles[name] = self.server.scene.add_point_cloud(
            name, pts3, _rgb(color), point_size=size,
            point_shape="circle", precision="float32", point_shading="flat")

    def _yield(self) -> None:
        """Between drawing steps in the view thread: hand the GIL to the GNC thread now rather
        than after the interpreter's switch interval (5 ms)."""
        if threading.current_thread() is self._thread:
            time.sleep(0)

    def _draw_dynamic(self, snap: ConsoleSnapshot) -> None:
        h = self.handles
        # --- plan: path, lookahead, goal, waypoints, pending waypoints
        path = np.asarray(snap.path, dtype=float).reshape(-1, 2)
        self._lines("/plan/path", _polyline_segments(world_to_view(path, z=0.01)) if len(path) > 1
                    else np.zeros((0, 2, 3)), _rgb(C_PATH), 3.0)
        la = np.zeros((0, 3)) if snap.lookahead is None else world_to_view(
            np.asarray(snap.lookahead, dtype=float).reshape(1, 2), z=0.04)
        self._points("/plan/lookahead", la, C_LOOKAHEAD, 0.12)
        if snap.goal is not None:
            g = np.asarray(snap.goal, dtype=float)
            ring = world_to_view(_circle(0.3, 32, g), z=0.03)
            cross = world_to_view(np.array([[g[0] - 0.2, g[1]], [g[0] + 0.2, g[1]],
                                            [g[0], g[1] - 0.2], [g[0], g[1] + 0.2]]), z=0.03)
            segs = np.concatenate([_polyline_segments(ring), cross.reshape(2, 2, 3)])
        else:
            segs = np.zeros((0, 2, 3))
        self._lines("/plan/goal", segs, _rgb(C_GOAL), 3.0)
        with self._lock:
            pend = np.array(self.pending_waypoints, dtype=float).reshape(-1, 2)
        p3 = world_to_view(pend, z=0.035)
        self._lines("/plan/pending_route", _polyline_segments(p3) if len(p3) > 1 else np.zeros((0, 2, 3)),
                    _rgb(C_PENDING), 2.0)
        self._draw_mission(snap)
        self._draw_ruler()
        self._draw_zones(snap)

        self._yield()
        # --- vessel and ghosts
        if snap.hull_radius_m != self._hull_r:
            self._draw_hull(snap.hull_radius_m)
        body = h["vessel"]
        if snap.pose is not None:
            body.position = tuple(world_to_view(snap.pose[:2]))
            body.wxyz = tuple(heading_wxyz(float(snap.pose[2])))
            body.visible = True
        else:
            body.visible = False
        for g, pose in (("mocap", snap.mocap_pose), ("slam", snap.slam_pose), ("truth", snap.truth_pose)):
            node = h[f"ghost_{g}"]
            if pose is not None and np.all(np.isfinite(pose[:3])):
                node.position = tuple(world_to_view(np.asarray(pose[:2], dtype=float), z=0.01))
                node.wxyz = tuple(heading_wxyz(float(pose[2])))
                node.visible = True
            else:
                node.visible = False

        self._yield()
        # --- trail
        hist = snap.history
        if "x" in hist and "y" in hist and len(hist["x"]) > 1:
            tr = np.column_stack([hist["x"], hist["y"]])
            tr = tr[np.all(np.isfinite(tr), axis=1)]  # no pose while no source was left
        else:
            with self._lock:
                tr = np.array([(x, y) for _, x, y in self._trail], dtype=float).reshape(-1, 2)
        self._lines("/trail/line", _polyline_segments(world_to_view(tr, z=0.005)) if len(tr) > 1
                    else np.zeros((0, 2, 3)), _rgb(C_TRAIL), 1.5)

        self._yield()
        # --- laser hits
        scan = np.asarray(snap.scan_xy, dtype=float).reshape(-1, 2)
        self._points("/scan/hits", world_to_view(scan, z=0.02), C_SCAN, 0.06)

        self._yield()
        # --- DW candidates
        self._draw_dw(snap)

        self._yield()
        # --- obstacles
        self._draw_obstacles(snap)
        self._draw_tracks(snap)

    def _draw_mission(self, snap: ConsoleSnapshot) -> None:
        """Numbered markers: the mission's items with a position (done ones faded, the current
        one orange, the selected one blue) and the draft waypoints; every marker still to come
        can be dragged.  A marker is re-sent only when its place, colour or number changed."""
        items, index, status = mission_of(snap)
        ended = status in ins.MISSION_ENDED
        with self._lock:
            pend = list(self.pending_waypoints)
            sel = self.selected
        want: dict[str, tuple] = {}
        route = []
        for k, it in enumerate(items):
            xy = it.get("xy")
            if xy is None:
                continue
            done = k < index or ended
            col = C_MARKER_DONE if done else (C_MARKER_CURRENT if k == index else C_WAYPOINT)
            if k >= index - 1 and not ended:  # the legs still to come (and the current one)
                route.append(xy)
            want[f"/plan/mission/m{k}"] = (("mission", k), tuple(round(float(c), 4) for c in xy),
                                           C_SELECTED if sel == ("mission", k) and not done else col,
                                           str(k + 1), not done)
        for k, xy in enumerate(pend):
            want[f"/plan/draft/m{k}"] = (("draft", k), tuple(round(float(c), 4) for c in xy),
                                         C_SELECTED if sel == ("draft", k) else C_PENDING,
                                         str(k + 1), True)
        r = np.asarray(route, dtype=float).reshape(-1, 2)
        self._lines("/plan/mission_route", _polyline_segments(world_to_view(r, z=0.008))
                    if len(r) > 1 and not ended else np.zeros((0, 2, 3)), _rgb(_fade(C_WAYPOINT, 0.45)), 1.5)
        if not items:  # a snapshot without mission items (an old recording): plain dots
            wps = np.asarray(snap.waypoints, dtype=float).reshape(-1, 2)
            self._points("/plan/waypoints", world_to_view(wps, z=0.03), C_WAYPOINT, 0.2)
        else:
            self._drop("/plan/waypoints")
        sc = self.server.scene
        for name in [n for n in self._markers if n not in want]:
            self._markers.pop(name)
            self._drop(name)
        for name, key in want.items():
            if self._markers.get(name) == key:
                continue
            which, xy, col, label, draggable = key
            h = sc.add_icosphere(name, radius=MARKER_R, color=col, subdivisions=2,
                                 scale=(1.0, 1.0, 0.3), material="toon3", cast_shadow=False,
                                 receive_shadow=False,
                                 position=tuple(world_to_view(np.array(xy), z=0.06)))
            sc.add_label(f"{name}/n", label, position=(0.8 * MARKER_R, 0.8 * MARKER_R, 0.05),
                         anchor="bottom-left", font_screen_scale=0.9)
            if draggable:
                try:
                    h.on_drag(self._drag_cb(which))
                except RuntimeError:  # replaced meanwhile (a forced redraw of another thread)
                    continue
            self.handles[name] = h
            self._markers[name] = key

    def _drag_cb(self, which: tuple[str, int]) -> Callable[[Any], Any]:
        """viser's drag callback of one marker: ``async`` so its phases arrive in order (a
        plain callback runs in a thread pool, out of order); the drop itself (validation and
        the wait for the loop's verdict) runs in a worker thread, off viser's event loop."""
        import asyncio

        async def cb(ev: Any) -> None:
            client = getattr(ev, "client", None)
            if ev.phase != "end":
                try:
                    self.drag_marker(which, ev.phase, ev.end_position, client)
                except Exception:  # noqa: BLE001 - a visual only
                    pass
                return

            def drop() -> None:
                try:
                    self.drag_marker(which, "end", ev.end_position, client)
                except Exception as e:  # noqa: BLE001 - never raise into viser's threads
                    self._notify(f"internal error: {type(e).__name__}: {e}", client)

            asyncio.get_running_loop().run_in_executor(None, drop)

        return cb

    def _draw_zones(self, snap: ConsoleSnapshot) -> None:
        """Zones (``snapshot.zones``, when the stack has them): keep-out red, outlined and
        hatched; speed-limit amber, outlined, labelled with the limit; the vertices clicked in
        click mode *draw zone* as a magenta line, closed faintly back to the first."""
        zones = tuple(getattr(snap, "zones", ()) or ())
        ko, sp_segs, labels = [], [], {}
        for i, z in enumerate(zones):
            kind, poly, _sp, _name = ins.zone_fields(z)
            if len(poly) < 3:
                continue
            outline = _polyline_segments(world_to_view(np.vstack([poly, poly[:1]]), z=0.012))
            ext = float(np.max(np.ptp(poly, axis=0)))
            if kind == "keep_out":
                hatch = hatch_segments(poly, max(0.15, min(1.0, ext / 12.0)))
                ko.append(outline)
                if len(hatch):
                    ko.append(world_to_view(hatch, z=0.011))
            else:
                sp_segs.append(outline)
            # inside the zone, under its north edge (its middle is where waypoints often sit)
            c = np.array([poly[:, 0].max() - 0.04 * np.ptp(poly[:, 0]), poly[:, 1].mean()])
            labels[f"/zones/label{i}"] = (ins.zone_label(z), tuple(world_to_view(c, z=0.08)))
        self._lines("/zones/keep_out", np.concatenate(ko) if ko else np.zeros((0, 2, 3)),
                    _rgb(C_KEEP_OUT), 2.0)
        self._lines("/zones/speed_limit", np.concatenate(sp_segs) if sp_segs else np.zeros((0, 2, 3)),
                    _rgb(C_SPEED_ZONE), 3.0)
        sc = self.server.scene
        for name in [n for n in self._zone_labels if n not in labels]:
            self._zone_labels.pop(name)
            self._drop(name)
        for name, key in labels.items():
            if self._zone_labels.get(name) != key:
                self.handles[name] = sc.add_label(name, key[0], position=key[1],
                                                  anchor="top-center", font_screen_scale=0.8)
                self._zone_labels[name] = key
        with self._lock:
            d = np.array(self.zone_draft, dtype=float).reshape(-1, 2)
        d3 = world_to_view(d, z=0.05)
        segs = _polyline_segments(d3) if len(d3) > 1 else np.zeros((0, 2, 3))
        self._lines("/zones/draft", segs, _rgb(C_ZONE_DRAFT), 2.5)
        self._lines("/zones/draft_close", np.stack([d3[-1:], d3[:1]], axis=1) if len(d3) > 2
                    else np.zeros((0, 2, 3)), _rgb(_fade(C_ZONE_DRAFT, 0.6)), 1.5)
        self._points("/zones/draft_vertices", d3, C_ZONE_DRAFT, 0.12)

    def _draw_tracks(self, snap: ConsoleSnapshot) -> None:
        """Tracked obstacles (LIDAR only): a ring of the estimated size, an arrow to the
        position predicted TRACK_PREDICT_S ahead, and the id as a label."""
        segs, arrows = [], []
        for tr in snap.tracks:
            c = np.asarray(tr.position, dtype=float) + np.asarray(tr.velocity) * max(0.0, snap.t - tr.t)
            segs.append(_polyline_segments(world_to_view(_circle(max(tr.radius, 0.1), 24, c), z=0.045)))
            v = np.asarray(tr.velocity, dtype=float)
            if np.hypot(*v) > 0.02:
                arrows.append(world_to_view(np.stack([c, c + v * TRACK_PREDICT_S]), z=0.05))
        self._lines("/tracks/outlines", np.concatenate(segs) if segs else np.zeros((0, 2, 3)),
                    _rgb(C_TRACK), 2.0)
        name = "/tracks/velocity"
        if not arrows:
            self._drop(name)
            return
        pts = np.stack(arrows).astype(np.float32)
        col = np.broadcast_to(_rgb(C_TRACK), (len(arrows), 3)).copy()
        if self._unchanged(name, pts, col) and name in self.handles:
            return
        self.handles[name] = self.server.scene.add_arrows(
            name, pts, col, shaft_radius=0.015, head_radius=0.05, head_length=0.12)

    def _draw_dw(self, snap: ConsoleSnapshot) -> None:
        tr = snap.dw_trajectories
        # thrusters held at zero (STOP, failsafe, safety stop): the fan would draw a choice
        # nothing carries out
        if tr is None or len(tr) == 0 or tr.shape[1] < 2 or ins.motion_held(snap):
            self._lines("/dw/candidates", np.zeros((0, 2, 3)), _rgb(C_DW_OK), 1.0)
            self._lines("/dw/best", np.zeros((0, 2, 3)), _rgb(C_DW_BEST), 4.0)
            return
        n, T = tr.shape[0], tr.shape[1]
        n_a, n_c, _n_e = snap.dw_phase
        main_end = min(T - 1, max(0, int(n_a) + int(n_c)))
        step = max(self.DW_STEP, -(-n * (T - 1) // max(1, self.DW_MAX_SEGMENTS)))
        idx = np.unique(np.concatenate([np.arange(0, T, step),
                                        [min(T - 1, int(n_a)), main_end, T - 1]]))
        pts = world_to_view(np.asarray(tr[:, idx], dtype=float), z=0.015)  # (n, K, 3)
        segs = np.stack([pts[:, :-1], pts[:, 1:]], axis=2)  # (n, K-1, 2, 3)
        adm = np.zeros(n, dtype=bool) if snap.dw_admissible is None else np.asarray(snap.dw_admissible, bool)
        base = np.where(adm[:, None], _rgb(C_DW_OK)[None, :], _rgb(C_DW_BAD)[None, :]).astype(float)
        ext = idx[:-1] >= main_end  # segment starts in the second extension
        faded = base + (255.0 - base) * 0.45
        col = np.where(ext[None, :, None], faded[:, None, :], base[:, None, :])  # (n, K-1, 3)
        col = np.repeat(col[:, :, None, :], 2, axis=2).astype(np.uint8)
        best = int(snap.dw_best)
        keep = np.ones(n, dtype=bool)
        if 0 <= best < n:
            keep[best] = False
        # admissible candidates drawn last so they sit on top of the faded ones
        order = np.argsort(adm[keep], kind="stable")
        s_keep, c_keep = segs[keep][order], col[keep][order]
        self._lines("/dw/candidates", s_keep.reshape(-1, 2, 3), c_keep.reshape(-1, 2, 3), 1.5)
        if 0 <= best < n:
            bpts = world_to_view(np.asarray(tr[best, : main_end + 1], dtype=float), z=0.025)
            bext = world_to_view(np.asarray(tr[best, main_end:], dtype=float), z=0.025)
            bs = np.concatenate([_polyline_segments(bpts), _polyline_segments(bext)])
            bc = np.empty((len(bs), 2, 3), dtype=np.uint8)
            bc[: len(bpts) - 1] = _rgb(C_DW_BEST)
            bc[len(bpts) - 1:] = _rgb(_fade(C_DW_BEST, 0.5))
            self._lines("/dw/best", bs, bc, 4.0)
        else:
            self._lines("/dw/best", np.zeros((0, 2, 3)), _rgb(C_DW_BEST), 4.0)

    def _draw_obstacles(self, snap: ConsoleSnapshot) -> None:
        segs, cols, arrows, acols = [], [], [], []
        for o in snap.obstacles:
            if not o.polygon:
                continue
            poly = np.asarray(o.polygon, dtype=float)
            loop = world_to_view(np.vstack([poly, poly[:1]]), z=0.03)
            s = _polyline_segments(loop)
            c = C_VIRTUAL if o.virtual else (C_OBST_MAP if o.in_map else C_OBST)
            segs.append(s)
            cols.append(np.broadcast_to(_rgb(c), s.shape).copy())
            v = np.asarray(o.velocity, dtype=float)
            sp = float(np.hypot(*v))
            if sp > 1e-3:
                c0 = np.asarray(o.center, dtype=float)
                length = max(0.4, 4.0 * sp)  # 4 s of motion, at least 0.4 m so it is seen
                arrows.append(world_to_view(np.stack([c0, c0 + v / sp * length]), z=0.04))
                acols.append(_rgb(c))
        if segs:
            self._lines("/obstacles/outlines", np.concatenate(segs), np.concatenate(cols), 2.5)
        else:
            self._lines("/obstacles/outlines", np.zeros((0, 2, 3)), _rgb(C_OBST), 2.5)
        sc = self.server.scene
        name = "/obstacles/velocity"
        if not arrows:
            self._drop(name)
            return
        pts, acol = np.stack(arrows).astype(np.float32), np.stack(acols)
        if self._unchanged(name, pts, acol) and name in self.handles:
            return
        self.handles[name] = sc.add_arrows(name, pts, acol, shaft_radius=0.02, head_radius=0.07,
                                           head_length=0.15)

    # ----------------------------------------------------------------- panels
    MESSAGE_S = 10.0
    """The feedback line under the title clears this long after its command (and at once
    when the scenario changed under it, or after resume for a STOP's line)."""

    def _update_panels(self, snap: ConsoleSnapshot) -> None:
        """Text panels and plots (≤ 2 Hz); a panel is sent only when its content changed."""
        h = self.handles
        self._show("status", self.status_markdown(snap))
        self._show("alerts", ins.alerts_html(ins.alerts(snap)))
        self._show("instruments", ins.instrument_html(snap))
        self._expire_message(snap)
        key = (self.events.version, str(h["event_filter"].value))
        if key != self._events_shown:
            self._events_shown = key
            self._show("events", ins.events_html(self.events.items, key[1]))
            self._show("recent", ins.events_html(self.events.items, limit=self.RECENT_EVENTS,
                                                 title="latest events"))
        for ctl in self._panels_now():
            try:
                self._sync_panel(ctl, snap)
            except Exception:  # noqa: BLE001 - a client gone between listing and syncing
                pass
        if snap.dw != self._last_dw_cfg and not self._held("dw"):
            self._sync_dw_sliders(snap.dw)
        self._update_plots()

    def _show(self, key: str, content: str) -> None:
        if self._shown.get(key) != content:
            self._shown[key] = content
            self.handles[key].content = content

    def _mark_events(self) -> None:
        self._events_shown = None
        self._last_panel_wall = -math.inf  # the log follows the filter at the next frame

    def _expire_message(self, snap: ConsoleSnapshot) -> None:
        with self._lock:
            msg = self.message
            stop_msg = msg.startswith("✓ STOP")
            if stop_msg and snap.stopped:
                self._stop_seen = True
            # "STOP sent" goes once the stop has been seen and then lifted (resume) — not
            # while the loop has yet to apply it (the snapshot still says "not stopped")
            stale = bool(msg) and (
                time.monotonic() - self._message_wall > self.MESSAGE_S
                or snap.scenario != self._message_scenario
                or (stop_msg and self._stop_seen and not snap.stopped))
            if stale:
                self.message = ""
        if stale:
            self.handles["message"].content = ""

    def plot_data(self) -> dict[str, tuple[tuple[np.ndarray, ...], tuple[float, float]]]:
        """Each plot's (x, y...) arrays over the shared window and its y range."""
        with self._lock:
            a = np.array(self._series, dtype=float).reshape(-1, 12)
        t = a[:, 0]
        psi, ref = a[:, 3], a[:, 4]
        hdg = np.full(len(t), np.nan)
        ok = np.isfinite(psi)
        if ok.any():
            u = np.unwrap(psi[ok])
            # the newest heading within -90..270°: north-ish headings read -10..10, not 350..370
            u -= 2 * np.pi * np.floor((u[-1] + 0.5 * np.pi) / (2 * np.pi))
            hdg[ok] = u
        refu = np.where(np.isfinite(hdg), hdg + (ref - hdg + np.pi) % (2 * np.pi) - np.pi, ref)
        ys = {"plot_speed": (a[:, 1], a[:, 2]),
              "plot_heading": (np.degrees(hdg), np.degrees(refu)),
              "plot_xte": (a[:, 5],),
              "plot_clear": (a[:, 6], a[:, 7]),
              "plot_dw": (a[:, 8], a[:, 9], a[:, 10], a[:, 11])}
        out = {}
        for key, _title, _series, span, floor in self.PLOTS:
            y = ys[key]
            lo_hi = ins.nice_range(list(y), span, self._yrange.get(key), floor=floor)
            out[key] = ((t,) + tuple(y), lo_hi)
        return out

    def _update_plots(self) -> None:
        with self._lock:
            if len(self._series) < 2 or self._series[-1][0] == self._plotted_t:
                return  # nothing new (paused): nothing sent
            self._plotted_t = self._series[-1][0]
        h = self.handles
        for key, (data, lo_hi) in self.plot_data().items():
            if self._yrange.get(key) != lo_hi:
                self._yrange[key] = lo_hi
                h[key].scales = {"x": {"time": False, "auto": True},
                                 "y": {"auto": False, "range": lo_hi}}
            h[key].data = data

    def _sync_panel(self, ctl: dict[str, Any], snap: ConsoleSnapshot) -> None:
        """One control panel follows the snapshot (unless the operator just changed it)."""
        if "control_note" in ctl:
            note = self.control_note(ctl)
            if ctl["control_note"].content != note:
                ctl["control_note"].content = note
        if not self._held("pause"):
            self._set_quiet(ctl["pause"], "label", RUN_CONTINUE if snap.paused else RUN_PAUSE)
            if "play" in ctl:
                self._set_quiet(ctl["play"], "label", "play" if snap.paused else "pause")
        if "timeline" in ctl and not self._held("seek"):
            hi = float(ctl["timeline"].max)
            self._set_quiet(ctl["timeline"], "value", min(hi, round(float(snap.t), 1)))
        if "scenario" in ctl and ctl["scenario"].value != snap.scenario \
                and not self._held("scenario"):
            if snap.scenario not in ctl["scenario"].options:
                ctl["scenario"].options = tuple(ctl["scenario"].options) + (snap.scenario,)
            self._set_quiet(ctl["scenario"], "value", snap.scenario)
        if "record" in ctl and not self._held("record"):
            on = bool(snap.recording.get("on"))
            if ctl["record"].label != (REC_STOP if on else REC_START):
                self._set_quiet(ctl["record"], "label", REC_STOP if on else REC_START)
                self._set_quiet(ctl["record"], "color", "red" if on else None)
            note = self.recording_markdown(snap.recording)
            if ctl["rec_note"].content != note:
                ctl["rec_note"].content = note
        if "mission_list" in ctl:
            html = self.mission_list(snap)
            if ctl.get("mission_list_html") != html:
                ctl["mission_list_html"] = html
                ctl["mission_list"].content = html
        sp = _speed_label(snap.speed)
        if ctl["speed"].value != sp and not self._held("speed"):
            if sp not in ctl["speed"].options:
                ctl["speed"].options = tuple(ctl["speed"].options) + (sp,)
            self._set_quiet(ctl["speed"], "value", sp)

    def mission_list(self, snap: ConsoleSnapshot) -> str:
        """The Mission folder's list (instruments.mission_list_html) for this snapshot."""
        with self._lock:
            draft, sel = list(self.pending_waypoints), self.selected
        return ins.mission_list_html(snap.mission, draft, sel)

    @staticmethod
    def status_markdown(snap: ConsoleSnapshot) -> str:
        run = "**paused**" if snap.paused else "running"
        stop = " · **STOPPED**" if snap.stopped else ""
        badge = ins.mode_badge(snap)[0]
        mode = f"**{badge}**" + (f" (guidance: {snap.mode})" if badge != snap.mode.upper() else "")
        lines = [
            f"**{snap.scenario}** · backend **{snap.backend}** · mode {mode}",
            f"t = {snap.t:.1f} s · speed {_speed_label(snap.speed)} · {run}{stop}",
            f"re-plans: {snap.replans}" + (f" — last: {snap.last_replan}" if snap.last_replan else ""),
            f"guidance tick p50 / p99: {snap.loop_ms.get('p50', 0):.2f} / {snap.loop_ms.get('p99', 0):.2f} ms",
        ]
        hl = snap.health or {}
        parts = []
        for key, label in (("mocap", "mocap"), ("slam", "SLAM"), ("loop", "loop")):
            d = hl.get(key)
            if not isinstance(d, dict):
                continue
            s = f"{label} {'✓' if d.get('ok') else '✗'}"
            extra = []
            if d.get("age_s") is not None:
                extra.append(f"age {d['age_s']:.2f} s")
            if d.get("weight") is not None:
                extra.append(f"w {d['weight']:.2f}")
            if d.get("reason"):
                extra.append(str(d["reason"]))
            if d.get("error"):
                extra.append(str(d["error"]))
            if extra:
                s += f" ({', '.join(extra)})"
            parts.append(s)
        if parts:
            lines.append("health: " + " · ".join(parts))
        nv = hl.get("navigation")
        if isinstance(nv, dict) and (nv.get("dead_reckoning") or nv.get("failsafe") or nv.get("failsafe_stops")):
            state = "FAILSAFE STOP" if nv.get("failsafe") else ("dead reckoning" if nv.get("dead_reckoning") else "ok")
            sig = nv.get("sigma_pos_m")
            lines.append(f"navigation: {state}" + (f" (σ {sig:.3f} m)" if sig is not None else "")
                         + (f" · {nv['reason']}" if nv.get("reason") else "")
                         + f" · failsafe stops {nv.get('failsafe_stops', 0)}")
        if snap.tracks:
            lines.append(f"tracks: {len(snap.tracks)} — " + ", ".join(
                f"#{tr.id} {np.hypot(*tr.velocity):.2f} m/s" for tr in snap.tracks[:4]))
        if snap.devices:
            lines.append("devices: " + " · ".join(
                f"{n} {'✓' if d.get('state') == 'ok' else '✗ ' + str(d.get('state'))}"
                for n, d in snap.devices.items()))
        if snap.recording.get("on"):
            lines.append(f"● REC {snap.recording.get('name')} ({snap.recording.get('messages', 0)} "
                         f"messages, {snap.recording.get('dropped', 0)} dropped)")
        for f in snap.faults:
            lines.append(f"✗ **fault**: {f}")
        if snap.mode == "blocked":  # issue 18 item 2: the operator's alert, with the reason
            why = next((e.message for e in reversed(snap.events) if e.kind == "blocked"),
                       "no progress along the mission")
            lines.append(f"⚠ **BLOCKED** — {why}; resume, skip or abort the mission")
        if snap.message:
            lines.append(f"⚠ {snap.message}")
        return "  \n".join(lines)
