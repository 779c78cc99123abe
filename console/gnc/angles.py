"""Angle wrapping and planar rotations (DESIGN.md §2, thesis eq. 5.3).

Conventions
-----------
* World frame = the basin-relative, NED-like frame of the thesis: ψ is positive from the
  world x-axis towards the world y-axis (clockwise seen from above, z down).
* :func:`ssa` is the project's *one* angle-wrapping helper (DESIGN §2); every module that
  needs to wrap an angle imports it from here.
"""

from __future__ import annotations

import math
from typing import overload

import numba
import numpy as np
from numpy.typing import ArrayLike

_TWO_PI = 2.0 * math.pi

__all__ = ["ssa", "ssa_nb", "rot2", "rot3"]


def _ssa_float(angle: float) -> float:
    """:func:`ssa` of one float; the same arithmetic interpreted and compiled (:data:`ssa_nb`)."""
    w = (angle + math.pi) % _TWO_PI - math.pi   # float % == np.remainder (fmod, sign of divisor)
    return w - _TWO_PI if w >= math.pi else w


ssa_nb = numba.njit(cache=True, inline="always")(_ssa_float)
""":func:`ssa` of one float inside numba kernels (numba's float ``%`` keeps Python's
semantics, so the result is bit-identical to :func:`ssa`)."""


@overload
def ssa(angle: float) -> float: ...
@overload
def ssa(angle: np.ndarray) -> np.ndarray: ...


def ssa(angle: ArrayLike) -> float | np.ndarray:
    """Smallest signed angle: ``angle`` wrapped into ``[-π, π)`` [rad].

    Vectorised: a scalar (Python or 0-d numpy) gives a Python ``float``, an array gives an
    array of the same shape.  NaN stays NaN.  ``ssa(a + 2πk) == ssa(a)`` up to the rounding
    of ``a + 2πk`` itself.
    """
    if type(angle) is float:  # the hot path (scalars at 200 Hz): same arithmetic as below
        return _ssa_float(angle)
    a = np.asarray(angle, dtype=float)
    w = np.remainder(a + math.pi, _TWO_PI) - math.pi
    # np.remainder may round up to exactly 2π for tiny negative arguments; keep [-π, π).
    w = np.where(w >= math.pi, w - _TWO_PI, w)
    if w.ndim == 0:
        return float(w)
    return w


def rot2(psi: float) -> np.ndarray:
    """2 × 2 rotation ``R_p(ψ) = [[cos ψ, -sin ψ], [sin ψ, cos ψ]]`` (eq. 6.5).

    Maps body-frame (or path-frame) xy vectors into the world frame.
    """
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def rot3(psi: float) -> np.ndarray:
    """3 × 3 rotation ``R(ψ)`` of eq. 5.3: ``η̇ = R(ψ) ν``, body ν = [u, v, r] -> world."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
