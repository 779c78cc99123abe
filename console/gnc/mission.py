"""Missions: an ordered list of items and the vessel's progress through them (issue 18).

An item is one of

``waypoint``      go to ``xy`` (optional ``speed_mps`` on the leg towards it, optional
                  ``accept_m``: the waypoint counts as reached within that distance);
``station_keep``  go to ``xy`` and hold position there, at ``heading_rad`` (None: the heading
                  of the moment), for ``duration_s`` seconds or, with None, until told
                  (:meth:`MissionState.proceed`);
``heading``       turn on the spot to ``heading_rad`` and keep that heading from then on
                  (the Saucer is omnidirectional: its heading is free of its course);
``wait``          hold position where the vessel is for ``duration_s`` (None: until told).

The stack plans one *leg group* at a time: the consecutive waypoints from the current item
up to and including the next station-keep point (or the end).  A re-plan starts from where the
vessel is and goes through the remaining items of the group only, so a waypoint once passed
is never visited again (the defect of issue 18: after a re-plan the vessel went back to
waypoint 1).  Holding uses a position loop on top of the velocity controller,
``v = k_p e + k_i ∫e`` (saturated, anti-windup), so a steady drift is held off by the integral.

Everything here is pure: arrays in, commands out; the stack owns one :class:`MissionState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from console.gnc.angles import ssa

MAX_ITEMS = 100
MAX_HOLD_S = 24 * 3600.0


class MissionError(ValueError):
    """A mission (item) that cannot be used; the message says which item and why."""


class ItemKind(str, Enum):
    WAYPOINT = "waypoint"
    STATION_KEEP = "station_keep"
    HEADING = "heading"
    WAIT = "wait"


TRAVEL = (ItemKind.WAYPOINT, ItemKind.STATION_KEEP)
"""Item kinds with a position the vessel travels to."""

_FIELDS = {
    ItemKind.WAYPOINT: {"xy", "speed_mps", "accept_m"},
    ItemKind.STATION_KEEP: {"xy", "duration_s", "heading_rad", "speed_mps"},
    ItemKind.HEADING: {"heading_rad"},
    ItemKind.WAIT: {"duration_s"},
}


@dataclass(frozen=True)
class MissionItem:
    """One mission item (see the module docstring); build with :meth:`of` to validate."""

    kind: ItemKind
    xy: tuple[float, float] | None = None
    speed_mps: float | None = None
    accept_m: float | None = None
    duration_s: float | None = None
    heading_rad: float | None = None

    @staticmethod
    def of(d: Any, i: int = 0) -> "MissionItem":
        """The item of a plain ``{"kind": …, …}``; :class:`MissionError` names item ``i``."""
        where = f"mission item {i}"
        if not isinstance(d, dict):
            raise MissionError(f"{where}: expected an object with a 'kind'")
        try:
            kind = ItemKind(d.get("kind"))
        except ValueError:
            raise MissionError(f"{where}: kind must be one of "
                               f"{', '.join(k.value for k in ItemKind)}") from None
        extra = set(d) - _FIELDS[kind] - {"kind"}
        if extra:
            raise MissionError(f"{where} ({kind.value}): unknown key(s) {', '.join(sorted(extra))}"
                               f" (allowed: {', '.join(sorted(_FIELDS[kind]))})")

        def num(key: str, lo: float, hi: float, unit: str) -> float | None:
            v = d.get(key)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not lo <= v <= hi:
                raise MissionError(f"{where} ({kind.value}): {key} must be a number in "
                                   f"[{lo:g}, {hi:g}] {unit}, got {v!r:.40}")
            return float(v)

        xy = None
        if kind in TRAVEL:
            p = d.get("xy")
            if not (isinstance(p, (list, tuple)) and len(p) == 2
                    and all(not isinstance(c, bool) and isinstance(c, (int, float))
                            and math.isfinite(c) and abs(c) <= 1e5 for c in p)):
                raise MissionError(f"{where} ({kind.value}): xy must be [x, y] in metres")
            xy = (float(p[0]), float(p[1]))
        item = MissionItem(kind, xy, speed_mps=num("speed_mps", 0.01, 1.0, "m/s"),
                           accept_m=num("accept_m", 0.05, 20.0, "m"),
                           duration_s=num("duration_s", 0.0, MAX_HOLD_S, "s"),
                           heading_rad=num("heading_rad", -100.0, 100.0, "rad"))
        if kind == ItemKind.HEADING and item.heading_rad is None:
            raise MissionError(f"{where} (heading): heading_rad is required")
        if item.heading_rad is not None:
            item = replace(item, heading_rad=ssa(item.heading_rad))
        return item

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind.value}
        for k in sorted(_FIELDS[self.kind]):
            v = getattr(self, k)
            if v is not None:
                out[k] = list(v) if k == "xy" else v
        return out

    @property
    def holds(self) -> bool:
        """Whether the vessel stops at this item (all kinds but a plain waypoint)."""
        return self.kind != ItemKind.WAYPOINT


def items_of(data: Any) -> tuple[MissionItem, ...]:
    """Validated items of a list of plain items (1 to MAX_ITEMS)."""
    if not isinstance(data, (list, tuple)) or not 1 <= len(data) <= MAX_ITEMS:
        raise MissionError(f"a mission needs 1 to {MAX_ITEMS} items")
    return tuple(MissionItem.of(d, i) for i, d in enumerate(data))


def waypoint_items(waypoints: np.ndarray) -> tuple[MissionItem, ...]:
    """A plain waypoint list as mission items."""
    wps = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    return tuple(MissionItem(ItemKind.WAYPOINT, (float(x), float(y))) for x, y in wps)


def item_points(items: tuple[MissionItem, ...]) -> np.ndarray:
    """(k, 2) positions of the items that have one, in order."""
    pts = [it.xy for it in items if it.xy is not None]
    return np.array(pts, dtype=float).reshape(-1, 2)


class MissionStatus(str, Enum):
    TRANSIT = "transit"    # travelling through a leg group
    HOLDING = "holding"    # at a station-keep, wait or heading item
    PAUSED = "paused"      # told to pause: holding where it was
    BLOCKED = "blocked"    # no progress: holding where it was until the operator acts
    DONE = "done"          # every item done
    ABORTED = "aborted"    # told to abort: the items are kept for the record


@dataclass(frozen=True)
class MissionProgress:
    """Immutable progress of a mission, for the snapshot, telemetry and recordings."""

    items: tuple[MissionItem, ...]
    index: int
    """The current item (``len(items)`` once done)."""
    status: MissionStatus
    item_started_s: float
    hold_left_s: float | None = None
    """Seconds left of the current hold (None: not holding, or until told)."""
    to_go_m: float | None = None
    """Distance from the vessel to the current item's position (None without one)."""
    hold_error_m: float | None = None
    """While holding: distance from the hold point."""
    blocked: str = ""
    """Why the vessel was last found making no progress, and what it did ("" if never on
    this item)."""

    def to_dict(self) -> dict[str, Any]:
        return {"items": [it.to_dict() for it in self.items], "index": self.index,
                "count": len(self.items), "status": self.status.value,
                "item_started_s": round(self.item_started_s, 3),
                "hold_left_s": None if self.hold_left_s is None else round(self.hold_left_s, 2),
                "to_go_m": None if self.to_go_m is None else round(self.to_go_m, 3),
                "hold_error_m": None if self.hold_error_m is None else round(self.hold_error_m, 3),
                "blocked": self.blocked}


@dataclass
class HoldGains:
    kp: float = 0.4
    """[1/s] position error -> velocity command."""
    ki: float = 0.04
    """[1/s²] integral of the position error -> velocity command (drift)."""
    max_speed_mps: float = 0.12
    heading_tol_rad: float = 0.05
    """A heading item is done within this of its heading (for 1 s)."""
    i_limit_mps: float = 0.08
    """Anti-windup: the integral's contribution is clipped to this."""
    pass_radius_m: float = 1.0
    """A waypoint within this distance counts as passed once the vessel is beyond the
    bisector of its incoming and outgoing legs (it turned the corner): the Dynamic Window
    cuts corners by more than the LOS circle of acceptance, and a re-plan through a waypoint
    just missed would make the route double back to it."""


@dataclass
class MissionState:
    """The mission's mutable progress (owned by the stack, loop thread only)."""

    items: tuple[MissionItem, ...]
    index: int = 0
    status: MissionStatus = MissionStatus.TRANSIT
    item_started_s: float = 0.0
    hold_point: np.ndarray | None = None
    hold_heading: float | None = None
    heading: float | None = None
    """The heading kept while travelling (set by a heading item; None: the config's)."""
    _group: list[int] = field(default_factory=list)
    _route_idx: list[int] = field(default_factory=list)
    _los_path: np.ndarray | None = None
    _integral: np.ndarray = field(default_factory=lambda: np.zeros(2))
    _heading_ok_since: float | None = None
    _paused_from: MissionStatus | None = None
    blocked: str = ""
    """The last "no progress" finding on the current item and the action taken."""

    # ------------------------------------------------------------------ queries
    @property
    def current(self) -> MissionItem | None:
        return self.items[self.index] if self.index < len(self.items) else None

    @property
    def finished(self) -> bool:
        return self.status in (MissionStatus.DONE, MissionStatus.ABORTED)

    def group(self) -> list[int]:
        """Indices of the next leg group from the current item: the consecutive waypoints and
        the station-keep that ends them ([] when the current item holds without travelling)."""
        out: list[int] = []
        for i in range(self.index, len(self.items)):
            it = self.items[i]
            if it.kind not in TRAVEL:
                break
            out.append(i)
            if it.kind == ItemKind.STATION_KEEP:
                break
        return out

    def targets(self) -> np.ndarray:
        """(k, 2) the points a plan goes through from where the vessel is (remaining items of
        the current leg group only)."""
        return np.array([self.items[i].xy for i in self.group()], dtype=float).reshape(-1, 2)

    def leg_speed(self) -> float | None:
        it = self.current
        return it.speed_mps if it is not None and it.kind in TRAVEL else None

    # ------------------------------------------------------------------ planning
    def planned(self, route_points: np.ndarray, los_path: np.ndarray) -> None:
        """A route through :meth:`targets` was taken; ``los_path`` the LOS's (de-duplicated)
        path. Remembers, per item of the group, the LOS vertex nearest to its end point."""
        self._group = self.group()
        self._los_path = np.asarray(los_path, float)
        self._route_idx = []
        j = 0
        for i in self._group:
            p = np.asarray(self.items[i].xy)
            d = np.hypot(*(los_path[j:] - p).T)
            j = j + int(np.argmin(d))
            self._route_idx.append(j)
        self.status = MissionStatus.TRANSIT

    def _turned(self, k: int, pos: np.ndarray, radius: float) -> bool:
        """Within ``radius`` of LOS vertex ``k`` and beyond the bisector of the legs there."""
        path = self._los_path
        if path is None or not 0 < k < len(path) - 1:
            return False
        w = path[k]
        rel = np.asarray(pos, float) - w
        if float(np.hypot(*rel)) > radius:
            return False
        u_in, u_out = w - path[k - 1], path[k + 1] - w
        n_in, n_out = float(np.hypot(*u_in)), float(np.hypot(*u_out))
        if n_in == 0 or n_out == 0:
            return False
        nrm = u_in / n_in + u_out / n_out
        if float(np.hypot(*nrm)) < 0.2:  # the route doubles back here: it must get there
            return False
        return float(rel @ nrm) >= 0.0

    def passed(self, t: float, pos: np.ndarray, los_index: int,
               pass_radius_m: float = 1.0) -> int | None:
        """Advance past every waypoint of the group the vessel has passed: the LOS has switched
        beyond its vertex, it is within the item's ``accept_m``, or it is within
        ``pass_radius_m`` and beyond the bisector of the legs there (:class:`HoldGains`). The
        group's last item is left to :meth:`arrived`.  Returns the LOS index to skip to, or
        None."""
        skip = None
        while self._group and len(self._group) > 1 and self._group[0] == self.index:
            it = self.items[self.index]
            k = self._route_idx[0]
            d = float(np.hypot(*(np.asarray(it.xy) - pos)))
            near = (it.accept_m is not None and d <= it.accept_m) or \
                (los_index < k and self._turned(k, pos, pass_radius_m))
            if los_index >= k or near:
                if near and los_index < k:
                    skip = k
                self._group.pop(0)
                self._route_idx.pop(0)
                self._next(t)
            else:
                break
        return skip

    def arrived(self, t: float, pos: np.ndarray, psi: float) -> None:
        """The LOS reached the end of the group."""
        last = self._group[-1] if self._group else self.index
        self.index = max(self.index, last)
        it = self.current
        self._group, self._route_idx = [], []
        if it is not None and it.kind == ItemKind.STATION_KEEP:
            self._hold(t, np.asarray(it.xy, float), it.heading_rad if it.heading_rad is not None
                       else psi)
            self.item_started_s = float(t)
            return
        self._next(t)
        self._enter_current(t, pos, psi)

    def _next(self, t: float) -> None:
        self.blocked = ""
        self.index += 1
        self.item_started_s = float(t)
        if self.index >= len(self.items):
            self.status = MissionStatus.DONE

    def _hold(self, t: float, point: np.ndarray, heading: float) -> None:
        self.status = MissionStatus.HOLDING
        self.hold_point = np.asarray(point, float).copy()
        self.hold_heading = float(heading)
        self._integral = np.zeros(2)
        self._heading_ok_since = None

    def _enter_current(self, t: float, pos: np.ndarray, psi: float) -> None:
        """After an item is done: hold for a heading/wait item, or go on travelling."""
        it = self.current
        if it is None:
            self.status = MissionStatus.DONE
            return
        if it.kind == ItemKind.HEADING:
            self.heading = it.heading_rad
            self._hold(t, pos, float(it.heading_rad))
        elif it.kind == ItemKind.WAIT:
            self._hold(t, pos, psi if self.heading is None else self.heading)
        else:
            self.status = MissionStatus.TRANSIT

    # ------------------------------------------------------------------ holding
    def hold_command(self, t: float, pos: np.ndarray, psi: float, dt: float,
                     gains: HoldGains) -> tuple[np.ndarray, float, bool]:
        """(velocity_xy, heading_d, done) while holding (station keep, wait, heading, pause)."""
        assert self.hold_point is not None and self.hold_heading is not None
        e = self.hold_point - np.asarray(pos, float)[:2]
        if dt > 0:
            self._integral = self._integral + e * dt
            lim = gains.i_limit_mps / max(gains.ki, 1e-9)
            n = float(np.hypot(*self._integral))
            if n > lim:
                self._integral *= lim / n
        v = gains.kp * e + gains.ki * self._integral
        s = float(np.hypot(*v))
        if s > gains.max_speed_mps:
            v = v * (gains.max_speed_mps / s)
        done = False
        it = self.current
        if self.status == MissionStatus.HOLDING and it is not None:
            if it.kind == ItemKind.HEADING:
                if abs(ssa(self.hold_heading - psi)) <= gains.heading_tol_rad:
                    if self._heading_ok_since is None:
                        self._heading_ok_since = t
                    done = t - self._heading_ok_since >= 1.0
                else:
                    self._heading_ok_since = None
            elif it.duration_s is not None:
                done = t - self.item_started_s >= it.duration_s
        return v, self.hold_heading, done

    def hold_done(self, t: float, pos: np.ndarray, psi: float) -> None:
        """The current hold item is over: next item."""
        self._next(t)
        self._enter_current(t, pos, psi)

    # ------------------------------------------------------------------ operator
    def pause(self, t: float, pos: np.ndarray, psi: float) -> None:
        if self.finished or self.status == MissionStatus.PAUSED:
            return
        self._paused_from = self.status
        keep = (self.hold_point, self.hold_heading) if self.status == MissionStatus.HOLDING else None
        self._hold(t, pos if keep is None else keep[0], psi if keep is None else keep[1])
        self.status = MissionStatus.PAUSED

    def block(self, t: float, pos: np.ndarray, psi: float, why: str) -> None:
        """No progress and nothing more to try: hold where it is until told."""
        self._paused_from = MissionStatus.TRANSIT
        self._hold(t, pos, psi)
        self.status = MissionStatus.BLOCKED
        self.blocked = why

    def resume(self, t: float) -> MissionStatus:
        """Back from a pause (or a blocked hold); returns the status it goes back to
        (TRANSIT: re-plan)."""
        if self.status not in (MissionStatus.PAUSED, MissionStatus.BLOCKED):
            return self.status
        self.status = self._paused_from or MissionStatus.TRANSIT
        self._paused_from = None
        return self.status

    def skip_to(self, t: float, k: int, pos: np.ndarray, psi: float) -> None:
        if not 0 <= k < len(self.items):
            raise MissionError(f"no mission item {k} (the mission has {len(self.items)})")
        self.index = int(k)
        self.item_started_s = float(t)
        self._group, self._route_idx = [], []
        self._paused_from = None
        self._enter_current(t, pos, psi)

    def proceed(self, t: float, pos: np.ndarray, psi: float) -> bool:
        """End a hold that lasts until told; False when not holding."""
        if self.status != MissionStatus.HOLDING:
            return False
        self.hold_done(t, pos, psi)
        return True

    def abort(self, t: float) -> None:
        self.status = MissionStatus.ABORTED
        self.item_started_s = float(t)

    def progress(self, t: float, pos: np.ndarray | None) -> MissionProgress:
        it = self.current
        to_go = err = left = None
        if it is not None and it.xy is not None and pos is not None:
            to_go = float(np.hypot(*(np.asarray(it.xy) - pos[:2])))
        if self.status in (MissionStatus.HOLDING, MissionStatus.PAUSED, MissionStatus.BLOCKED) \
                and pos is not None \
                and self.hold_point is not None:
            err = float(np.hypot(*(self.hold_point - pos[:2])))
            if self.status == MissionStatus.HOLDING and it is not None \
                    and it.kind != ItemKind.HEADING and it.duration_s is not None:
                left = max(0.0, it.duration_s - (t - self.item_started_s))
        return MissionProgress(self.items, self.index, self.status, self.item_started_s,
                               left, to_go, err, self.blocked)
