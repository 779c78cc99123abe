"""Plain data passed between the backend, the GNC stack and the views."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from console.config import LidarConfig


def blind_radians(sectors_deg) -> tuple[tuple[float, float], ...]:
    """``LidarConfig.blind_sectors_deg`` in radians."""
    return tuple((math.radians(a), math.radians(b)) for a, b in sectors_deg)


def in_sectors(angles: np.ndarray, sectors, margin: float = 0.0) -> np.ndarray:
    """(n,) bool: ``angles`` [rad] within any ``(from, to)`` sector (counter-clockwise from
    ``from`` to ``to``), each widened by ``margin`` [rad] on both sides (a number, or one
    per angle)."""
    a = np.asarray(angles, dtype=float)
    out = np.zeros(a.shape, dtype=bool)
    two_pi = 2.0 * math.pi
    for lo, hi in sectors:
        width = (hi - lo) % two_pi + 2.0 * margin
        out |= np.mod(a - (lo - margin), two_pi) <= width
    return out


_OFFSETS: dict[tuple[int, str], np.ndarray] = {}
"""(n, increment hex) -> the beam offsets of :attr:`Scan._offsets`."""
_SEEN: dict[tuple, np.ndarray] = {}
"""(n, increment, start, blind) -> :attr:`Scan.seen`."""


@dataclass(frozen=True, eq=False, repr=False)
class Scan:
    """One LIDAR revolution that knows where its beams point (DESIGN.md §2).

    Beam i points at body angle ``start_rad + i·increment_rad`` (the mounting angle
    ``LidarConfig.mount_angle_rad`` is folded into ``start_rad``), i.e. at world angle
    ``ψ + start_rad + i·increment_rad`` for vessel heading ψ: every consumer takes the angles
    and the world points from here instead of recomputing ``ψ + mount + arange(n)·2π/n``.
    The expressions are the ones those consumers used, so the numbers are bit-identical.

    ``ranges`` [m] (n,): ``inf`` = no return. The array is not copied (the producers hand
    over a fresh one per revolution); do not write into it.

    ``blind``: the LIDAR's blind sectors (ch. 6.6.3, the mount's pillars occluding part of
    the revolution): body-frame sectors ``(from_rad, to_rad)``, counter-clockwise from
    ``from`` to ``to``, whose beams see nothing real. A beam outside :attr:`seen` is neither
    a return nor free space: consumers that treat "no return" as free (the map's
    LidarUpdate, the virtual obstacles) skip those beams, and the tracker does not count a
    track hidden there as missed.
    """

    ranges: np.ndarray
    t: float = math.nan
    """Time of the revolution [s] (the frame's ``scan_t``); NaN when unknown."""
    start_rad: float = 0.0
    """Body-frame angle of beam 0 [rad], positive as ψ: the mounting angle."""
    increment_rad: float = math.nan
    """Angle between neighbouring beams [rad]; NaN (the default) = a full revolution,
    2π/n."""
    blind: tuple[tuple[float, float], ...] = ()
    """Blind sectors (body frame, [rad]; ``LidarConfig.blind_sectors_deg``)."""

    def __post_init__(self) -> None:
        r = np.asarray(self.ranges, dtype=float).reshape(-1)
        object.__setattr__(self, "ranges", r)
        if math.isnan(self.increment_rad):
            n = r.shape[0]
            object.__setattr__(self, "increment_rad", 2 * np.pi / n if n else 0.0)
        object.__setattr__(self, "blind", tuple((float(a), float(b)) for a, b in self.blind))

    @classmethod
    def of(cls, ranges: Scan | np.ndarray, lidar: LidarConfig | None = None,
           t: float = math.nan) -> Scan:
        """``ranges`` as a :class:`Scan` of a full revolution from a LIDAR configured as
        ``lidar`` (its ``mount_angle_rad``; none = 0); a :class:`Scan` is returned as it is.
        For callers that still hold a bare array of ranges."""
        if isinstance(ranges, Scan):
            return ranges
        if lidar is None:
            return cls(ranges, float(t), 0.0)
        return cls(ranges, float(t), float(lidar.mount_angle_rad),
                   blind=blind_radians(lidar.blind_sectors_deg))

    @classmethod
    def of_parts(cls, ranges: np.ndarray, t: float, start_rad: float, increment_rad: float,
                 blind: tuple[tuple[float, float], ...]) -> Scan:
        """``Scan(ranges, t, start_rad, increment_rad, blind)`` for a producer that already
        has every field in its final form — ``ranges`` a 1-D float64 array, ``t``,
        ``start_rad`` and ``increment_rad`` floats, ``blind`` a tuple of float pairs — without
        the frozen dataclass's per-field ``object.__setattr__`` and ``__post_init__``'s
        conversions (which would leave these values as they are)."""
        sc = object.__new__(cls)
        sc.__dict__.update(ranges=ranges, t=t, start_rad=start_rad, increment_rad=increment_rad,
                           blind=blind)
        return sc

    def __repr__(self) -> str:
        return (f"Scan(n={self.n}, returns={int(self.valid.sum())}, t={self.t!r}, "
                f"start_rad={self.start_rad!r}, increment_rad={self.increment_rad!r}"
                + (f", blind={self.blind!r})" if self.blind else ")"))

    @property
    def n(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    @property
    def _offsets(self) -> np.ndarray:
        """``arange(n) · increment_rad``, one read-only array per (n, increment) shared by
        every revolution (the same numbers each time)."""
        key = (self.n, float(self.increment_rad).hex())
        off = _OFFSETS.get(key)
        if off is None:
            off = np.arange(self.n) * self.increment_rad
            off.setflags(write=False)
            if len(_OFFSETS) < 64:
                _OFFSETS[key] = off
        return off

    def angles(self, psi: float | None = None) -> np.ndarray:
        """(n,) beam angles [rad]: in the body frame, or in the world frame for heading
        ``psi`` (``ψ + start + i·increment``, not wrapped)."""
        if psi is None:
            return self.start_rad + self._offsets
        return psi + self.start_rad + self._offsets

    @property
    def seen(self) -> np.ndarray:
        """(n,) bool: beams outside the blind sectors (all of them when ``blind`` is empty).
        A read-only array shared by every caller (and by every revolution of the same beams
        and sectors: it depends on nothing else)."""
        out = self.__dict__.get("_seen")
        if out is not None:
            return out
        # floats as keys: ±0 share one, which is right, as the sector tests compare angles
        key = (self.n, self.increment_rad, self.start_rad, self.blind)
        out = _SEEN.get(key)
        if out is None:
            if not self.blind:
                out = np.ones(self.n, dtype=bool)
            else:
                out = ~in_sectors(self.start_rad + self._offsets, self.blind)
            out.setflags(write=False)
            if len(_SEEN) < 64:
                _SEEN[key] = out
        self.__dict__["_seen"] = out
        return out

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: beams with a return (finite range)."""
        return np.isfinite(self.ranges)

    def within(self, range_min: float, range_max: float) -> np.ndarray:
        """(n,) bool: returns with ``range_min <= r <= range_max``."""
        r = self.ranges
        quiet = self.__dict__.get("_quiet")
        if quiet is None:  # no NaN (numpy's maximum propagates one, and raises nothing)
            quiet = self.__dict__["_quiet"] = \
                r.shape[0] == 0 or not math.isnan(float(np.maximum.reduce(r)))
        if quiet:  # inf compares quietly: no error state to set
            return np.isfinite(r) & (r >= range_min) & (r <= range_max)
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= range_min) & (r <= range_max)

    def trig(self, psi: float) -> tuple[np.ndarray, np.ndarray]:
        """(cos, sin) of :meth:`angles` ``(psi)``, each (n,). The pair of the last ``psi``
        asked for is kept on the scan: the map, the tracker and the safety layer all take
        the same scan at the same heading, so it is computed once per revolution. Shared
        arrays: do not write into them. ``np.cos``/``np.sin`` are element-wise, so
        ``cos(a)[mask]`` has the bits of ``cos(a[mask])`` (tests/test_sim_speed.py)."""
        if type(psi) is not float and type(psi) is not np.float64:  # e.g. float32: its own
            a = self.angles(psi)                                      # arithmetic, not kept
            return np.cos(a), np.sin(a)
        key = float(psi).hex()  # the bits: -0.0 and 0.0 apart, NaN matches NaN
        kept = self.__dict__.get("_trig")
        if kept is not None and kept[0] == key:
            return kept[1], kept[2]
        a = self.angles(psi)
        c, s = np.cos(a), np.sin(a)
        self.__dict__["_trig"] = (key, c, s)  # a frozen dataclass: bypass __setattr__
        return c, s

    def points(self, pose: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(m, 2) world points of the returns in ``mask`` (default :attr:`valid`) of the
        scan taken at vessel pose ``pose`` = [x, y, ψ], in beam order."""
        ok = self.valid if mask is None else mask
        r = self.ranges[ok]
        c, s = self.trig(pose[2])
        out = np.empty((r.shape[0], 2))
        np.add(pose[0], r * c[ok], out=out[:, 0])
        np.add(pose[1], r * s[ok], out=out[:, 1])
        return out


@dataclass(frozen=True)
class SensorFrame:
    """What a backend delivers on one ``read()``; any part may be missing (``None``).

    ``scan``, ``pose`` and ``slam_pose`` are the *newest* samples; ``scan_new``/``pose_new``/
    ``slam_new`` say whether they arrived since the previous read, so a consumer can tell a
    fresh sample from a repeat.  ``slam_new`` with ``slam_pose is None`` is the SLAM saying
    "no pose" at its sample time (a dropout).
    """

    t: float
    pose: np.ndarray | None = None
    """(3,) motion-capture pose [x, y, psi] in the world frame."""
    pose_t: float = float("nan")
    pose_new: bool = False
    scan: Scan | None = None
    """The newest revolution: ranges [m] (``inf`` where the beam saw nothing) and where its
    beams point. Consumers accept a bare (beams,) array too (``Scan.of(scan, config.lidar)``),
    for callers that build frames by hand."""
    scan_t: float = float("nan")
    scan_new: bool = False
    scan_pose: np.ndarray | None = None
    """Pose of the vessel at the time of the scan, where the backend knows it (sim)."""
    slam_pose: np.ndarray | None = None
    """(3,) newest SLAM pose [x, y, psi], converted into the world frame; None before the
    first one and while the SLAM reports no pose (dropout, lost track)."""
    slam_t: float = float("nan")
    slam_new: bool = False
    faults: tuple[str, ...] = ()
    """Device faults the backend reports now (e.g. "lidar: health error 0x8001", "thrusters:
    link lost"); any fault stops the motors (failsafe) until it clears."""

    @classmethod
    def of_fields(cls, t: float, pose: np.ndarray | None, pose_t: float, pose_new: bool,
                  scan: Scan | None, scan_t: float, scan_new: bool,
                  scan_pose: np.ndarray | None, slam_pose: np.ndarray | None, slam_t: float,
                  slam_new: bool, faults: tuple[str, ...] = ()) -> SensorFrame:
        """``SensorFrame(t=t, pose=pose, …)`` with every field given, for a backend that
        makes one per control tick: the same frame (fields, equality, repr) without the
        frozen dataclass's one ``object.__setattr__`` call per field."""
        f = object.__new__(cls)
        f.__dict__.update(t=t, pose=pose, pose_t=pose_t, pose_new=pose_new, scan=scan,
                          scan_t=scan_t, scan_new=scan_new, scan_pose=scan_pose,
                          slam_pose=slam_pose, slam_t=slam_t, slam_new=slam_new, faults=faults)
        return f


@dataclass(frozen=True)
class Event:
    """Something worth a line in the log: a plan, a re-plan and why, goal reached, ..."""

    t: float
    kind: str
    message: str
