"""World frame <-> viewer frame: the one place the console flips axes (DESIGN.md §2).

The world frame is the thesis' basin frame, NED-like: x north, y east, z down, heading ψ
measured from x towards y (clockwise seen from above).  viser's scene is z-up.  A world point
(x, y, z) is shown at viser (y, x, -z): east is viser +x, north is viser +y, up is viser +z.
That map is a proper rotation (determinant +1), so nothing is mirrored: looking down on the
scene from +z with north at the top of the screen, east is on the right, as on a chart, and a
positive world turn (north -> east) is a clockwise turn on screen.

Every conversion here is vectorised over leading dimensions.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "world_to_view",
    "view_to_world",
    "heading_to_view",
    "view_to_heading",
    "heading_wxyz",
    "VIEW_FROM_WORLD",
]

VIEW_FROM_WORLD = np.array([[0.0, 1.0, 0.0],
                            [1.0, 0.0, 0.0],
                            [0.0, 0.0, -1.0]])
"""Rotation matrix taking world (x N, y E, z down) vectors to viser (x E, y N, z up)."""


def world_to_view(xy, z: float | np.ndarray = 0.0) -> np.ndarray:
    """World points ``(..., 2)`` (x, y) or ``(..., 3)`` (x, y, z down) -> viser ``(..., 3)``.

    For 2-D input the viser height is ``z`` (metres *up*, default 0: the water plane), so
    layers can be stacked slightly above or below each other.
    """
    p = np.asarray(xy, dtype=float)
    if p.shape[-1] not in (2, 3):
        raise ValueError(f"expected (..., 2) or (..., 3) world points, got shape {p.shape}")
    out = np.empty(p.shape[:-1] + (3,), dtype=float)
    out[..., 0] = p[..., 1]
    out[..., 1] = p[..., 0]
    if p.shape[-1] == 3:
        out[..., 2] = -p[..., 2]
    else:
        out[..., 2] = z
    return out


def view_to_world(p3) -> np.ndarray:
    """viser points ``(..., 3)`` -> world ``(..., 2)`` (x north, y east); the height is dropped."""
    p = np.asarray(p3, dtype=float)
    if p.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) viewer points, got shape {p.shape}")
    return np.stack([p[..., 1], p[..., 0]], axis=-1)


def heading_to_view(psi):
    """World heading ψ (from x/north towards y/east) -> viser yaw θ (counter-clockwise about
    viser +z from viser +x).  The direction (cos ψ, sin ψ) in the world is (cos θ, sin θ) in
    the view with θ = π/2 - ψ."""
    return np.pi / 2 - np.asarray(psi, dtype=float) if np.ndim(psi) else math.pi / 2 - float(psi)


def view_to_heading(theta):
    """Inverse of :func:`heading_to_view` (the map is its own inverse)."""
    return heading_to_view(theta)


def heading_wxyz(psi) -> np.ndarray:
    """Quaternion (w, x, y, z) of a viser node whose local +x axis points along world heading ψ
    (rotation by θ = π/2 - ψ about viser +z).  Vectorised: shape ``(..., 4)``."""
    half = 0.5 * np.asarray(heading_to_view(psi), dtype=float)
    out = np.zeros(np.shape(half) + (4,))
    out[..., 0] = np.cos(half)
    out[..., 3] = np.sin(half)
    return out
