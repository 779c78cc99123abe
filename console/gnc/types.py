"""Plain data passed between the backend, the GNC stack and the views."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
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

    def __repr__(self) -> str:
        return (f"Scan(n={self.n}, returns={int(self.valid.sum())}, t={self.t!r}, "
                f"start_rad={self.start_rad!r}, increment_rad={self.increment_rad!r}"
                + (f", blind={self.blind!r})" if self.blind else ")"))

    @property
    def n(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    @cached_property
    def _offsets(self) -> np.ndarray:
        return np.arange(self.n) * self.increment_rad

    def angles(self, psi: float | None = None) -> np.ndarray:
        """(n,) beam angles [rad]: in the body frame, or in the world frame for heading
        ``psi`` (``ψ + start + i·increment``, not wrapped)."""
        if psi is None:
            return self.start_rad + self._offsets
        return psi + self.start_rad + self._offsets

    @cached_property
    def seen(self) -> np.ndarray:
        """(n,) bool: beams outside the blind sectors (all of them when ``blind`` is empty).
        A read-only array shared by every caller."""
        if not self.blind:
            out = np.ones(self.n, dtype=bool)
        else:
            out = ~in_sectors(self.start_rad + self._offsets, self.blind)
        out.setflags(write=False)
        return out

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: beams with a return (finite range)."""
        return np.isfinite(self.ranges)

    def within(self, range_min: float, range_max: float) -> np.ndarray:
        """(n,) bool: returns with ``range_min <= r <= range_max``."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= range_min) & (r <= range_max)

    def points(self, pose: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(m, 2) world points of the returns in ``mask`` (default :attr:`valid`) of the
        scan taken at vessel pose ``pose`` = [x, y, ψ], in beam order."""
        ok = self.valid if mask is None else mask
        r = self.ranges[ok]
        a = self.angles(pose[2])[ok]
        return np.stack([pose[0] + r * np.cos(a), pose[1] + r * np.sin(a)], 1)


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


@dataclass(frozen=True)
class Event:
    """Something worth a line in the log: a plan, a re-plan and why, goal reached, ..."""

    t: float
    kind: str
    message: str
