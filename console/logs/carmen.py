"""CARMEN text laser logs (``.log`` or ``.log.gz``), as the Freiburg/Radish 2-D data sets.

Only ``FLASER`` messages (the front laser) are read::

    FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp

* ``n`` ranges [m]; the beams start at −90° (right of the robot's heading) and step
  180°/n counter-clockwise (positive like ψ): beam i at ``−π/2 + i·π/n``, the last at +89°
  for n = 180.  :func:`flaser_angles`; docs/slam.md shows what the data implies.
* ``x y theta``: the pose the log attaches to the scan.  In the "corrected" logs these are
  the poses of a SLAM run (GMapping), usable as a reference trajectory — not ground truth.
* ``ipc_timestamp`` [s] is the scan time.  ``ipc_hostname`` and ``logger_timestamp`` are
  optional (older logs stop after the time stamp).

Comment lines (``#``), blank lines and every other message (``ODOM``, ``PARAM``, ``NEFF``,
``RLASER``, ...) are skipped.  A malformed ``FLASER`` line raises :class:`CarmenError` naming
the file and line.  Values are returned as recorded: the sensor's "no return" value (e.g.
81.83 in the Intel log, 50.0 in ACES) is a plain range, which a consumer with a maximum
range below it (``SlamConfig.range_max_m``) treats as no return.
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

__all__ = ["CarmenError", "CarmenLog", "LaserScan", "flaser_angles", "iter_flaser", "read_carmen"]

FLASER_FOV_RAD = math.pi
"""Angular span of a FLASER scan (the SICK LMS of the Radish logs) [rad]."""


class CarmenError(ValueError):
    """A CARMEN log is missing, unreadable or has a malformed FLASER line."""


def flaser_angles(n: int, fov_rad: float = FLASER_FOV_RAD) -> np.ndarray:
    """Sensor-frame angles of the ``n`` beams of a FLASER message [rad].

    ``−fov/2 + i·fov/n``: the first beam points to the right, consecutive beams fov/n apart
    (1° for the 180-beam Radish logs, the last at +89°).  Matching every scan of the Intel
    and ACES logs against the map their reference poses build scores best with this spacing
    and leaves no mean heading correction; the inclusive spacing π/(n − 1) or a half-beam
    shift score worse and leave a ~0.3° bias (docs/slam.md).
    """
    if n < 2:
        raise ValueError(f"a scan needs at least 2 beams, got {n}")
    return -0.5 * fov_rad + np.arange(n) * (fov_rad / n)


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One FLASER message."""

    t: float
    """ipc_timestamp [s]."""
    ranges: np.ndarray
    """(n,) ranges [m] as recorded."""
    pose: np.ndarray
    """(3,) x, y, theta the log attaches to the scan (corrected logs: the reference)."""
    odom: np.ndarray
    """(3,) odom_x, odom_y, odom_theta."""
    line: int
    """Line number in the file (1-based)."""


@dataclass(frozen=True, eq=False)
class CarmenLog:
    """All FLASER scans of a log."""

    path: Path
    scans: list[LaserScan]

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last scan [s] (0 for fewer than two scans)."""
        if len(self.scans) < 2:
            return 0.0
        return float(self.scans[-1].t - self.scans[0].t)

    def angles(self, fov_rad: float = FLASER_FOV_RAD) -> np.ndarray:
        """Beam angles of the log's scans (all scans must have the same beam count)."""
        if not self.scans:
            raise CarmenError(f"{self.path}: no FLASER scans")
        n = self.scans[0].ranges.shape[0]
        return flaser_angles(n, fov_rad)

    def reference(self) -> np.ndarray:
        """(N, 3) the logged poses of all scans."""
        return np.array([s.pose for s in self.scans]).reshape(-1, 3)

    def times(self) -> np.ndarray:
        return np.array([s.t for s in self.scans], dtype=np.float64)


def _open_text(path: Path):
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="ascii", errors="replace")
    return open(path, encoding="ascii", errors="replace")


def _parse_flaser(tok: list[str], where: str, n_expected: int | None) -> LaserScan:
    if len(tok) < 2:
        raise CarmenError(f"{where}: FLASER line without a beam count")
    try:
        n = int(tok[1])
    except ValueError:
        raise CarmenError(f"{where}: FLASER beam count must be an integer, got {tok[1]!r}") from None
    if n < 2:
        raise CarmenError(f"{where}: FLASER beam count must be >= 2, got {n}")
    if n_expected is not None and n != n_expected:
        raise CarmenError(f"{where}: FLASER has {n} beams, earlier scans had {n_expected}")
    need = 2 + n + 7  # ranges, x y theta, odom x y theta, ipc_timestamp
    if len(tok) < need:
        raise CarmenError(f"{where}: FLASER with {n} beams needs at least {need} fields "
                          f"(ranges, pose, odometry, timestamp), got {len(tok)}")
    try:
        vals = np.array(tok[2:need], dtype=np.float64)
    except ValueError:
        bad = next(t for t in tok[2:need] if not _is_float(t))
        raise CarmenError(f"{where}: FLASER field {bad!r} is not a number") from None
    if not np.all(np.isfinite(vals)):
        raise CarmenError(f"{where}: FLASER has a non-finite value")
    ranges = vals[:n]
    if np.any(ranges < 0.0):
        raise CarmenError(f"{where}: FLASER has a negative range")
    return LaserScan(t=float(vals[n + 6]), ranges=ranges, pose=vals[n:n + 3].copy(),
                     odom=vals[n + 3:n + 6].copy(), line=0)


def _is_float(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def iter_flaser(path: str | Path, max_scans: int | None = None) -> Iterator[LaserScan]:
    """Yield the FLASER scans of a CARMEN log (plain text or gzip, detected by content)."""
    p = Path(path)
    if not p.is_file():
        raise CarmenError(f"log file not found: {p}")
    n_beams: int | None = None
    count = 0
    try:
        with _open_text(p) as f:
            for lineno, line in enumerate(f, 1):
                if max_scans is not None and count >= max_scans:
                    return
                if not line.startswith("FLASER"):
                    continue
                tok = line.split()
                if tok[0] != "FLASER":
                    continue
                sc = _parse_flaser(tok, f"{p}:{lineno}", n_beams)
                n_beams = sc.ranges.shape[0]
                object.__setattr__(sc, "line", lineno)
                count += 1
                yield sc
    except (OSError, EOFError, gzip.BadGzipFile) as e:
        raise CarmenError(f"cannot read log {p}: {e}") from None


def read_carmen(path: str | Path, max_scans: int | None = None) -> CarmenLog:
    """Read every FLASER scan of a CARMEN log (or the first ``max_scans``)."""
    p = Path(path)
    scans = list(iter_flaser(p, max_scans))
    if not scans:
        raise CarmenError(f"{p}: no FLASER scans in the log")
    return CarmenLog(path=p, scans=scans)
