"""What the operator reads at a glance: the instrument panel, the alert banners, the event log
and the plots' axes, as pure functions of a :class:`~console.live.runtime.ConsoleSnapshot`.

Nothing here touches viser or the runtime; :class:`console.web.scene.ConsoleView` calls these
from its view thread (≤ 2 Hz for the panels) and sends a panel only when its text changed.

Symbols: only characters the DejaVu/Liberation fonts of Debian's chromium have (no emoji —
"⛔" rendered as an empty box there): ● ▲ ✓ ✗ ⚠ ° and plain text on coloured badges.

The alert rules (:func:`alerts`) are mirrored by the landing page's top bar
(console/web/landing.html, ``alertsOf``), which reads the same facts from ``/api/state``.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["Alert", "alerts", "mode_badge", "readouts", "health_lights", "remaining_path_m",
           "instrument_html", "alerts_html", "events_html", "event_group", "EVENT_FILTERS",
           "nice_range", "fmt", "deg360", "course_deg", "clearance_m", "EventLog",
           "range_bearing_text", "scale_bar", "scale_bar_html", "item_text", "mission_list_html",
           "zone_fields", "zone_label"]

DASH = "–"
"""Shown for a value that does not exist now (no goal, not moving, no position)."""
MOVING_MPS = 0.02
"""Below this speed over ground the course (and the time to goal) are not shown."""

# badge colours: text on background
RED = "#c62828"
ORANGE = "#e07000"
AMBER = "#b58900"
GREEN = "#2e7d32"
BLUE = "#1565c0"
GREY = "#6b7280"
PURPLE = "#7b1fa2"


# ----------------------------------------------------------------------------- numbers
def _finite(v: Any) -> float | None:
    """``v`` as a float, or None when it is missing (float(None) raises) or not finite."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def fmt(v: float | None, digits: int = 2, unit: str = "") -> str:
    """``v`` with ``digits`` decimals and its unit; :data:`DASH` for None/NaN/inf; never "-0"."""
    f = _finite(v)
    if f is None:
        return DASH
    s = f"{f:.{digits}f}"
    if s.lstrip("-").strip("0.") == "":  # -0.00 -> 0.00
        s = s.lstrip("-")
    return f"{s} {unit}".rstrip() if unit else s


def deg360(rad: float | None) -> float | None:
    """A world angle (from north towards east) in degrees, 0 ≤ · < 360; None stays None."""
    r = _finite(rad)
    if r is None:
        return None
    d = math.degrees(r) % 360.0
    return 0.0 if d >= 359.95 else d  # "360°" would read oddly after rounding


def course_deg(v_xy: Sequence[float] | np.ndarray) -> float | None:
    """Course over ground [deg, 0..360] of a world velocity; None while slower than
    :data:`MOVING_MPS` (the direction of a standing vessel is noise)."""
    v = np.asarray(v_xy, dtype=float).reshape(-1)[:2]
    if len(v) < 2 or not np.all(np.isfinite(v)) or float(np.hypot(*v)) < MOVING_MPS:
        return None
    return deg360(math.atan2(float(v[1]), float(v[0])))


def remaining_path_m(path: np.ndarray, pos: Sequence[float] | np.ndarray) -> float | None:
    """Length [m] from ``pos`` along the polyline ``path`` (n, 2) to its end: from the point
    of the path nearest to ``pos`` on, plus the distance to that point.  None without a path
    of two points or a finite position."""
    pts = np.asarray(path, dtype=float).reshape(-1, 2)
    p = np.asarray(pos, dtype=float).reshape(-1)[:2]
    if len(pts) < 2 or len(p) < 2 or not np.all(np.isfinite(p)) or not np.all(np.isfinite(pts)):
        return None
    a, b = pts[:-1], pts[1:]
    ab = b - a
    L2 = np.einsum("ij,ij->i", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(L2 > 0, np.einsum("ij,ij->i", p - a, ab) / L2, 0.0)
    s = np.clip(s, 0.0, 1.0)
    q = a + s[:, None] * ab
    d = np.hypot(*(q - p).T)
    k = int(np.argmin(d))
    seg = np.sqrt(L2)
    return float(d[k] + (1.0 - s[k]) * seg[k] + seg[k + 1:].sum())


def clearance_m(scan_xy: np.ndarray, pos: Sequence[float] | np.ndarray | None,
                hull_radius_m: float) -> float | None:
    """Distance [m] from the hull (a circle of ``hull_radius_m`` at ``pos``) to the nearest
    laser hit; None without hits or position."""
    if pos is None:
        return None
    hits = np.asarray(scan_xy, dtype=float).reshape(-1, 2)
    p = np.asarray(pos, dtype=float).reshape(-1)[:2]
    if len(hits) == 0 or not np.all(np.isfinite(p)):
        return None
    d = np.hypot(*(hits - p).T)
    d = d[np.isfinite(d)]
    return float(d.min() - hull_radius_m) if len(d) else None


def range_bearing_text(a: Sequence[float], b: Sequence[float], short: bool = False) -> str:
    """Range [m] and bearing [deg, from north towards east] from world point ``a`` to ``b``."""
    d = np.asarray(b, dtype=float)[:2] - np.asarray(a, dtype=float)[:2]
    rng = float(np.hypot(*d))
    brg = _deg(deg360(math.atan2(d[1], d[0]))) if rng > 1e-9 else DASH
    if short:
        return f"{rng:.2f} m · {brg}"
    return (f"{rng:.2f} m, bearing {brg} from ({a[0]:.2f}, {a[1]:.2f}) to "
            f"({b[0]:.2f}, {b[1]:.2f})")


def scale_bar(m_per_px: float, lo_px: float = 50.0, hi_px: float = 160.0) -> tuple[float, float]:
    """(length [m], length [px]) of a round-numbered scale bar between ``lo_px`` and
    ``hi_px`` long at ``m_per_px`` metres a pixel."""
    if not (m_per_px > 0 and math.isfinite(m_per_px)):
        return 0.0, 0.0
    target = 0.5 * (lo_px + hi_px) * m_per_px
    mag = 10.0 ** math.floor(math.log10(target))
    best = min((m * mag for m in (1.0, 2.0, 5.0, 10.0)),
               key=lambda L: abs(math.log(L / m_per_px / (0.5 * (lo_px + hi_px)))))
    return best, best / m_per_px


def scale_bar_html(m_per_px: float) -> str:
    """A scale bar for the View folder (true to the map's pixels in a top view)."""
    L, px = scale_bar(m_per_px)
    if px <= 0:
        return '<div data-usv="scale" style="font-size:0.8em;color:#666">scale: –</div>'
    return (f'<div data-usv="scale" style="font-size:0.8em;color:#333">'
            f'<div style="width:{px:.0f}px;height:6px;border:2px solid #222;border-top:0"></div>'
            f'{L:g} m &nbsp;<span style="color:#666">(1 px = {m_per_px * 100:.1f} cm)</span></div>')


# ----------------------------------------------------------------------------- alerts / mode
@dataclass(frozen=True)
class Alert:
    key: str
    """STOP, FAILSAFE, SAFETY, BLOCKED, REC, REC_ERROR, LOOP"""
    text: str
    colour: str
    detail: str = ""


def _nav(snap: Any) -> dict:
    nv = (snap.health or {}).get("navigation")
    return nv if isinstance(nv, dict) else {}


def _safety(snap: Any) -> dict:
    sf = (snap.health or {}).get("safety")
    return sf if isinstance(sf, dict) else {}


def loop_late(snap: Any) -> str:
    """Why the GNC loop counts as late or broken now ("" when it is fine): the watchdog
    tripped or its heartbeat is older than the deadline, or the loop raised."""
    lp = (snap.health or {}).get("loop")
    if isinstance(lp, dict) and lp.get("error"):
        return f"loop error: {lp['error']}"
    wd = _safety(snap).get("watchdog")
    if isinstance(wd, dict) and wd.get("running"):
        age, dl = wd.get("heartbeat_age_s"), wd.get("deadline_s")
        if wd.get("tripped"):
            return f"watchdog tripped ({wd.get('last_trip_where') or 'late heartbeat'})"
        if age is not None and dl and not snap.paused and float(age) > float(dl):
            return f"heartbeat {float(age):.2f} s old (deadline {float(dl):.2f} s)"
    return ""


def alerts(snap: Any) -> list[Alert]:
    """The banners of the top bar, most severe first; each one exists exactly while its cause
    does (STOP until resume or a new goal, FAILSAFE while the navigation's failsafe or a
    device fault holds the motors, SAFETY STOP while the collision monitor's stop is latched,
    BLOCKED while the mission is blocked, REC while recording, REC ERROR after a recording
    ended by a failure until the next one starts, LOOP LATE while the watchdog says so)."""
    out: list[Alert] = []
    if snap.stopped:
        out.append(Alert("STOP", "STOP", RED, "thrusters held at zero: press resume or set a goal"))
    nv = _nav(snap)
    if nv.get("failsafe") or snap.faults or snap.mode == "failsafe":
        why = "; ".join(snap.faults) or str(nv.get("reason") or "no position source")
        out.append(Alert("FAILSAFE", "FAILSAFE", RED, why))
    sf = _safety(snap)
    if sf.get("latched"):
        out.append(Alert("SAFETY", "SAFETY STOP", RED, str(sf.get("reason") or "")))
    if snap.mode == "blocked":
        why = next((e.message for e in reversed(snap.events) if e.kind == "blocked"),
                   "no progress along the mission")
        out.append(Alert("BLOCKED", "BLOCKED", ORANGE, why))
    late = loop_late(snap)
    if late:
        out.append(Alert("LOOP", "LOOP LATE", ORANGE, late))
    rec = snap.recording or {}
    if rec.get("on"):
        drop = int(rec.get("dropped", 0) or 0)
        out.append(Alert("REC", "REC", RED if drop else "#a31515",
                         f"{rec.get('name')}: {rec.get('messages', 0)} messages"
                         + (f", {drop} dropped" if drop else "")))
    else:
        last = rec.get("last") or {}
        err = last.get("error") or (last.get("why") if "FAIL" in str(last.get("why", "")).upper()
                                    or "error" in str(last.get("why", "")).lower() else "")
        if err:
            out.append(Alert("REC_ERROR", "REC ERROR", ORANGE, f"{last.get('name')}: {err}"))
    return out


MODE_COLOURS = {
    "following": GREEN, "reached": BLUE, "holding": BLUE, "idle": GREY, "waiting": GREY,
    "paused": AMBER, "no_path": ORANGE, "blocked": ORANGE, "aborted": GREY, "failsafe": RED,
    "teleop": AMBER,
}


def mode_badge(snap: Any) -> tuple[str, str]:
    """(text, colour) of the mode badge.  An operator STOP, the failsafe and a latched safety
    stop win over the stack's mode (the stack may still say ``following`` while the thrusters
    are held at zero: the badge must not)."""
    if snap.stopped:
        return "STOPPED", RED
    if _nav(snap).get("failsafe") or snap.faults or snap.mode == "failsafe":
        return "FAILSAFE", RED
    if _safety(snap).get("latched"):
        return "SAFETY STOP", RED
    mode = str(snap.mode)
    text = mode.replace("_", " ").upper()
    if snap.paused:
        text += " · PAUSED"
    return text, MODE_COLOURS.get(mode, PURPLE)


def motion_held(snap: Any) -> bool:
    """Whether the thrusters are held at zero whatever the guidance computes (STOP, failsafe,
    latched safety stop): the view then does not draw the DW fan as if it steered."""
    return bool(snap.stopped or _nav(snap).get("failsafe") or snap.faults
                or _safety(snap).get("latched") or snap.mode == "failsafe")


# ----------------------------------------------------------------------------- readouts
def _mission_item(snap: Any) -> str:
    m = snap.mission
    if not isinstance(m, dict) or not m.get("count"):
        return DASH
    i, n = int(m.get("index", 0)), int(m.get("count", 0))
    items = m.get("items") or []
    status = str(m.get("status", ""))
    if i >= n:
        return f"{n}/{n} done" + (f" · {status}" if status and status != "complete" else "")
    it = items[i] if 0 <= i < len(items) else {}
    kind = str(it.get("kind", "item")).replace("_", " ")
    xy = it.get("xy")
    where = f" ({float(xy[0]):.1f}, {float(xy[1]):.1f})" if xy is not None else ""
    extra = ""
    if m.get("hold_left_s") is not None:
        extra = f" · {float(m['hold_left_s']):.0f} s left"
    return f"{i + 1}/{n} {kind}{where}" + (f" · {status}" if status else "") + extra


def readouts(snap: Any) -> list[tuple[str, str]]:
    """(label, value with unit) rows of the instrument panel."""
    pose = snap.pose
    pos = None if pose is None else np.asarray(pose, dtype=float)
    v = np.asarray(snap.velocity, dtype=float)
    sog = float(np.hypot(*v[:2])) if len(v) >= 2 and np.all(np.isfinite(v[:2])) else None
    if pos is None:
        sog = None
    rows: list[tuple[str, str]] = []
    rows.append(("position", DASH if pos is None else
                 f"x {fmt(pos[0], 2)} N · y {fmt(pos[1], 2)} E m"))
    rows.append(("speed (SOG)", fmt(sog, 2, "m/s")))
    cog = course_deg(v) if pos is not None else None
    hdg = deg360(float(pos[2])) if pos is not None else None
    rows.append(("course / heading", f"{_deg(cog)} / {_deg(hdg)}"))
    dist = None
    if snap.goal is not None and pos is not None:
        dist = remaining_path_m(snap.path, pos[:2])
        if dist is None:
            dist = float(np.hypot(*(np.asarray(snap.goal, dtype=float)[:2] - pos[:2])))
    eta = None
    if dist is not None and sog is not None and sog >= MOVING_MPS and snap.mode == "following":
        eta = dist / sog
    rows.append(("to goal", f"{fmt(dist, 2, 'm')} · {_duration(eta)}"))
    xte = snap.cross_track_m if snap.mode == "following" else None
    rows.append(("cross-track", fmt(xte, 2, "m")))
    rows.append(("mission item", _mission_item(snap)))
    return rows


def _deg(v: float | None) -> str:
    return DASH if v is None else f"{round(v) % 360:03d}°"  # 053°, as on a compass


def _duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return DASH
    s = max(0.0, float(s))
    if s < 60:
        return f"{s:.0f} s"
    m, r = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {r:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


def health_lights(snap: Any) -> list[tuple[str, str, str]]:
    """(name, colour, detail) of each health light: position sources, navigation, loop,
    safety monitor and (hardware) devices."""
    hl = snap.health or {}
    out: list[tuple[str, str, str]] = []
    for key, label in (("mocap", "mocap"), ("slam", "SLAM")):
        d = hl.get(key)
        if not isinstance(d, dict):
            continue
        w = d.get("weight")
        colour = GREEN if d.get("ok") else RED
        bits = []
        if w is not None:
            bits.append(f"weight {float(w):.2f}")
        if d.get("age_s") is not None:
            bits.append(f"age {float(d['age_s']):.2f} s")
        if d.get("reason") and d.get("reason") != "ok":
            bits.append(str(d["reason"]))
        out.append((label, colour, ", ".join(bits)))
    nv = _nav(snap)
    if nv:
        if nv.get("failsafe"):
            out.append(("nav", RED, "failsafe: " + str(nv.get("reason") or "")))
        elif nv.get("dead_reckoning"):
            out.append(("nav", AMBER, "dead reckoning"))
        else:
            sig = nv.get("sigma_pos_m")
            out.append(("nav", GREEN, f"σ {float(sig):.3f} m" if sig is not None else "ok"))
    late = loop_late(snap)
    p99 = (snap.loop_ms or {}).get("p99")
    out.append(("loop", ORANGE if late else GREEN,
                late or (f"tick p99 {float(p99):.1f} ms" if p99 is not None else "")))
    sf = _safety(snap)
    if sf:
        st = str(sf.get("state", ""))
        colour = RED if sf.get("latched") else (AMBER if st.lower() == "slow" else GREEN)
        out.append(("safety", colour, str(sf.get("reason") or st)))
    for name, d in (snap.devices or {}).items():
        state = str(d.get("state", "")) if isinstance(d, dict) else str(d)
        out.append((str(name), GREEN if state == "ok" else RED, state))
    return out


def _e(s: Any) -> str:
    return html.escape(str(s), quote=True)


def _badge(text: str, colour: str, title: str = "", cls: str = "") -> str:
    return (f'<span class="{cls}" title="{_e(title)}" style="display:inline-block;'
            f'padding:1px 7px;margin:1px 3px 1px 0;border-radius:4px;background:{colour};'
            f'color:#fff;font-weight:700;font-size:0.85em;letter-spacing:0.03em">{_e(text)}</span>')


def alerts_html(items: Iterable[Alert]) -> str:
    """The banners as badges (hover: the detail); an empty string when all is well."""
    items = list(items)
    if not items:
        return ""
    return ('<div data-usv="alerts" style="line-height:1.9">'
            + "".join(_badge(a.text, a.colour, a.detail, "usv-alert") for a in items) + "</div>")


def instrument_html(snap: Any) -> str:
    """The instrument panel: mode badge, readouts table and health lights."""
    text, colour = mode_badge(snap)
    head = (f'<div style="margin-bottom:4px">{_badge(text, colour, snap.mode, "usv-mode")}'
            f'<span style="font-size:0.8em;color:#555">t {snap.t:.1f} s · {_e(snap.scenario)} · '
            f'{_e(snap.backend)}</span></div>')
    rows = "".join(
        f'<tr><td style="color:#555;padding:0 8px 0 0;white-space:nowrap">{_e(k)}</td>'
        f'<td data-usv="{_e(k)}" style="font-family:\'DejaVu Sans Mono\',monospace;'
        f'font-size:0.9em">{_e(v)}</td></tr>'
        for k, v in readouts(snap))
    table = f'<table style="border-collapse:collapse;font-size:0.85em;line-height:1.45">{rows}</table>'
    lights = "".join(
        f'<span title="{_e(detail)}" style="white-space:nowrap;margin-right:8px">'
        f'<span style="color:{c};font-size:1.05em">●</span> {_e(name)}</span>'
        for name, c, detail in health_lights(snap))
    return (f'<div data-usv="instruments" style="font-size:0.95em">{head}{table}'
            f'<div style="font-size:0.8em;margin-top:4px;line-height:1.6">{lights}</div></div>')


# ----------------------------------------------------------------------------- mission list
MISSION_ENDED = ("done", "aborted")
"""Mission statuses after which nothing of it is still to come."""


def item_text(it: dict) -> str:
    """One mission item (``MissionItem.to_dict``) in a few words: kind, place, its numbers."""
    kind = str(it.get("kind", "item"))
    xy = it.get("xy")
    where = f" ({float(xy[0]):.1f}, {float(xy[1]):.1f})" if xy is not None else ""
    extra = []
    if it.get("speed_mps") is not None:
        extra.append(f"{float(it['speed_mps']):.2f} m/s")
    if it.get("accept_m") is not None:
        extra.append(f"±{float(it['accept_m']):.2f} m")
    if kind in ("station_keep", "wait"):
        d = it.get("duration_s")
        extra.append("until told" if d is None else _duration(float(d)))
    if it.get("heading_rad") is not None:
        extra.append(f"heading {_deg(deg360(float(it['heading_rad'])))}")
    return kind.replace("_", " ") + where + (" · " + ", ".join(extra) if extra else "")


def mission_list_html(mission: dict | None, draft: Sequence[Sequence[float]] = (),
                      selected: tuple[str, int] | None = None, max_rows: int = 40) -> str:
    """The mission list: every item numbered from 1, the current one highlighted (▶ on amber),
    the done ones grey with ✓, the selected one (a click on its marker) outlined; then the
    draft waypoints of click mode *waypoints* that *start mission* would send."""
    rows = []
    items = list((mission or {}).get("items") or []) if isinstance(mission, dict) else []
    if items:
        index = int(mission.get("index", 0))  # type: ignore[union-attr]
        status = str(mission.get("status", ""))  # type: ignore[union-attr]
        ended = status in MISSION_ENDED
        rows.append(f'<div style="font-weight:600;margin-bottom:2px">mission · {_e(status)} · '
                    f'item {min(index + 1, len(items))}/{len(items)}</div>')
        cells = []
        for k, it in enumerate(items[:max_rows]):
            done = k < index or (ended and status == "done")
            cur = k == index and not ended
            style = "padding:1px 4px;"
            mark = "✓" if done else ("▶" if cur else "")
            if cur:
                style += "background:#ffe08a;font-weight:600;"
            elif done:
                style += "color:#888;"
            if selected == ("mission", k):
                style += "outline:2px solid #1565c0;"
            cells.append(f'<tr data-usv-item="{k}" data-usv-state='
                         f'"{"current" if cur else ("done" if done else "todo")}" style="{style}">'
                         f'<td style="text-align:right;padding-right:4px">{k + 1}</td>'
                         f'<td style="width:1em">{mark}</td><td>{_e(item_text(it))}</td></tr>')
        if len(items) > max_rows:
            cells.append(f'<tr><td></td><td></td><td>… {len(items) - max_rows} more</td></tr>')
        rows.append('<table data-usv="mission-list" style="border-collapse:collapse;'
                    f'font-size:0.85em;line-height:1.4;width:100%">{"".join(cells)}</table>')
    else:
        rows.append('<div style="color:#555">no mission</div>')
    if len(draft):
        pts = "".join(
            f'<li style="{"outline:2px solid #1565c0;" if selected == ("draft", k) else ""}">'
            f'({float(p[0]):.1f}, {float(p[1]):.1f})</li>' for k, p in enumerate(draft[:max_rows]))
        rows.append(f'<div style="margin-top:4px;font-size:0.85em">draft ({len(draft)} '
                    f'waypoint{"s" if len(draft) != 1 else ""}, not sent: press <i>start '
                    f'mission</i>)<ol data-usv="draft-list" style="margin:0;padding-left:1.6em">'
                    f'{pts}</ol></div>')
    return '<div style="font-size:0.95em">' + "".join(rows) + "</div>"


def zone_fields(z: Any) -> tuple[str, np.ndarray, float | None, str]:
    """(kind, (n, 2) polygon, speed limit or None, name) of a zone object or plain dict."""
    def get(key: str) -> Any:
        return z.get(key) if isinstance(z, dict) else getattr(z, key, None)

    kind = get("kind")
    kind = str(getattr(kind, "value", kind) or "")
    poly = np.asarray(get("polygon") if get("polygon") is not None else (), dtype=float)
    sp = _finite(get("speed_mps"))
    return kind, poly.reshape(-1, 2), sp, str(get("name") or "")


def zone_label(z: Any) -> str:
    """What the map writes on a zone: "keep out" or the speed limit, and its name."""
    kind, _poly, sp, name = zone_fields(z)
    text = "keep out" if kind == "keep_out" else (
        f"≤ {sp:.2f} m/s" if sp is not None else kind.replace("_", " "))
    return f"{text} · {name}" if name else text


# ----------------------------------------------------------------------------- events
EVENT_GROUPS: dict[str, tuple[str, ...]] = {
    "alerts": ("safety_stop", "failsafe_stop", "blocked", "no_path", "device_fault",
               "dead_reckoning", "dw_none", "recording", "source_out", "teleop_deadman"),
    "mission": ("mission", "mission_pause", "mission_resume", "mission_skip", "mission_proceed",
                "mission_abort", "goal_reached", "holding", "plan", "replan", "path_found",
                "teleop", "teleop_deadman"),
    "navigation": ("source_in", "source_out", "dead_reckoning", "position_back", "slam_start",
                   "known_map_update", "known_map_held"),
    "safety": ("safety_stop", "safety_resume", "safety_slow", "failsafe_stop", "failsafe_resume",
               "device_fault", "device_ok", "dw_none", "dw_evade"),
    "operator": ("operator",),
}
EVENT_FILTERS = ("all", "alerts", "mission", "navigation", "safety", "operator")
"""The event log's filter choices: every event, or one group of kinds."""
ALERT_KINDS = frozenset(EVENT_GROUPS["alerts"])


def event_group(kind: str, group: str) -> bool:
    """Whether an event of ``kind`` passes the filter ``group`` (one of :data:`EVENT_FILTERS`,
    or a single kind)."""
    if group == "all":
        return True
    return kind in EVENT_GROUPS.get(group, (group,))


class EventLog:
    """The events the view has seen, oldest first, at most ``keep`` (the snapshot carries
    only the stack's last 30).  Fed from each snapshot; a run that starts over (the
    snapshot's time goes back) starts the log over too."""

    def __init__(self, keep: int = 300) -> None:
        self.keep = int(keep)
        self.items: list[Any] = []
        self._seen: set[tuple] = set()
        self.version = 0

    def feed(self, events: Sequence[Any], t_now: float) -> bool:
        """Add the events not seen yet; True when the log changed."""
        changed = False
        if self.items and t_now + 1e-9 < self.items[-1].t and not any(
                (e.t, e.kind, e.message) in self._seen for e in events):
            self.clear()
            changed = True
        for e in events:
            key = (e.t, e.kind, e.message)
            if key in self._seen:
                continue
            self._seen.add(key)
            self.items.append(e)
            changed = True
        if len(self.items) > self.keep:
            for e in self.items[: len(self.items) - self.keep]:
                self._seen.discard((e.t, e.kind, e.message))
            self.items = self.items[-self.keep:]
        if changed:
            self.version += 1
        return changed

    def clear(self) -> None:
        self.items.clear()
        self._seen.clear()
        self.version += 1


def events_html(events: Sequence[Any], group: str = "all", limit: int = 60,
                title: str = "") -> str:
    """The event log, newest first, filtered by ``group``; alert kinds in red."""
    rows = [e for e in reversed(events) if event_group(e.kind, group)][:limit]
    head = (f'<div style="font-size:0.75em;color:#666;margin-top:6px;border-top:1px solid #ddd;'
            f'padding-top:3px">{_e(title)}</div>') if title else ""
    if not rows:
        return (f'{head}<div data-usv="events" style="font-size:0.8em;color:#666">'
                f'no events yet</div>')
    body = "".join(
        f'<tr><td style="color:#666;padding:0 6px 0 0;vertical-align:top;white-space:nowrap">'
        f'{e.t:.1f} s</td><td style="padding:0 6px 0 0;vertical-align:top;white-space:nowrap;'
        f'color:{RED if e.kind in ALERT_KINDS else "#333"};font-weight:600">{_e(e.kind)}</td>'
        f'<td style="vertical-align:top">{_e(e.message)}</td></tr>'
        for e in rows)
    return (f'{head}<div data-usv="events" style="font-size:0.78em;line-height:1.35;'
            f'max-height:420px;overflow-y:auto"><table style="border-collapse:collapse">{body}'
            f'</table></div>')


# ----------------------------------------------------------------------------- plot axes
def _nice_step(span: float, ticks: int = 4) -> float:
    raw = max(span, 1e-12) / ticks
    mag = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * mag >= raw:
            return m * mag
    return 10.0 * mag


def nice_range(values: Iterable[np.ndarray] | np.ndarray, min_span: float,
               current: tuple[float, float] | None = None, *,
               floor: float | None = None) -> tuple[float, float]:
    """A y-axis range holding every finite value, at least ``min_span`` wide, its ends on a
    round tick step (so the tick labels read e.g. 0, 0.05, 0.1 — never "0, 0, -0").  With
    ``current`` given and still fitting (holding the data, at most 4× wider than needed) it
    is kept: the axis does not jump at every update.  ``floor``: the axis starts there (a
    speed or a clearance axis starts at 0; values below it are cut off)."""
    arrs = [np.asarray(v, dtype=float).ravel() for v in
            (values if isinstance(values, (list, tuple)) else [values])]
    data = np.concatenate(arrs) if arrs else np.zeros(0)
    data = data[np.isfinite(data)]
    if len(data) == 0:
        lo, hi = 0.0, 0.0
    else:
        lo, hi = float(data.min()), float(data.max())
    if floor is not None:
        lo, hi = float(floor), max(hi, float(floor))
    if current is not None:
        c0, c1 = current
        need = max(hi - lo, min_span)
        if c0 <= lo and hi <= c1 and (c1 - c0) <= 4.0 * need + 1e-12:
            return current
    span = max(hi - lo, min_span)
    mid = 0.5 * (lo + hi)
    lo, hi = min(lo, mid - 0.5 * span), max(hi, mid + 0.5 * span)
    if floor is not None:
        lo, hi = float(floor), max(hi, float(floor) + span)
    step = _nice_step(hi - lo)
    a, b = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step
    if floor is not None:
        a = max(a, floor)
    if b - a < 1e-12:
        b = a + step
    return (round(a, 10) + 0.0, round(b, 10) + 0.0)
