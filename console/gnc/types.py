"""Plain data passed between the backend, the GNC stack and the views."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    scan: np.ndarray | None = None
    """(beams,) ranges [m], ``inf`` where the beam saw nothing."""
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
