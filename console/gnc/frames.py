"""Conversions between position reference frames (thesis ch. 5.1.3-5.1.4, eq. 5.5).

Every conversion here has the form of eq. 5.5::

    η = R(Δψ) η' + Δη_o        (xy rotated and shifted; heading ψ = ssa(ψ' + Δψ))

* :func:`align_grid_search` — the off-line alignment of ch. 5.1.4 that brings motion capture
  into the map (basin-relative) frame: for every rotation angle in [0, 2π) in steps of
  0.005 rad, rotate the source track, compensate the mean offset, accumulate the absolute
  x and y error; the angle with the smallest accumulated error wins, and its mean offset
  is Δη_o.  Vectorised over angles (chunks of angles × points), no loop per angle.
* :class:`OnlineFrameConverter` — the on-line conversion of the redeployed SLAM pose into
  the (converted) mocap frame: Δψ is the circular mean of ssa(ψ_ref - ψ_slam) over a
  sliding window of pose pairs and Δη_o = mean(ref_xy - R(Δψ) slam_xy).  Bad pairs are
  filtered out and the parameters are frozen while the reference is unhealthy, so the
  converted SLAM keeps its independence while Qualisys is out (ch. 6.5.2).

Pure module: numpy in, numpy out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from console.gnc.angles import ssa

__all__ = ["Alignment", "align_grid_search", "apply", "invert", "OnlineFrameConverter"]

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Alignment:
    """Parameters of eq. 5.5: ``η = R(rotation_rad) η' + offset``."""

    rotation_rad: float
    """Δψ [rad], in [-π, π)."""
    offset: np.ndarray
    """Δη_o (2,) [m]: the mean offset left after the rotation."""
    error: float = 0.0
    """Accumulated absolute x and y error of the fit, Σ_i |e_x,i| + |e_y,i| [m]
    (0 for parameters that did not come from a fit)."""
    n: int = 0
    """Number of point pairs the fit used."""

    @property
    def mean_abs_error_m(self) -> float:
        """error / (2 n): mean absolute per-axis misfit [m] (NaN without points)."""
        return self.error / (2 * self.n) if self.n else math.nan


def apply(alignment: Alignment, xy_or_eta: ArrayLike) -> np.ndarray:
    """Convert points (…, 2) or poses (…, 3) with eq. 5.5; heading gets ``+ Δψ`` (wrapped)."""
    a = np.asarray(xy_or_eta, dtype=float)
    if a.shape[-1] not in (2, 3):
        raise ValueError(f"expected (..., 2) points or (..., 3) poses, got shape {a.shape}")
    c, s = math.cos(alignment.rotation_rad), math.sin(alignment.rotation_rad)
    off = np.asarray(alignment.offset, dtype=float).reshape(2)
    out = np.empty_like(a)
    out[..., 0] = c * a[..., 0] - s * a[..., 1] + off[0]
    out[..., 1] = s * a[..., 0] + c * a[..., 1] + off[1]
    if a.shape[-1] == 3:
        out[..., 2] = ssa(a[..., 2] + alignment.rotation_rad)
    return out


def invert(alignment: Alignment) -> Alignment:
    """The inverse conversion: ``η' = R(-Δψ)(η - Δη_o)``."""
    c, s = math.cos(alignment.rotation_rad), math.sin(alignment.rotation_rad)
    o = np.asarray(alignment.offset, dtype=float)
    off = -np.array([c * o[0] + s * o[1], -s * o[0] + c * o[1]])
    return Alignment(ssa(-alignment.rotation_rad), off, alignment.error, alignment.n)


def align_grid_search(src_xy: ArrayLike, dst_xy: ArrayLike, step_rad: float = 0.005,
                      chunk_elements: int = 250_000) -> Alignment:
    """Off-line alignment of ch. 5.1.4: ``dst ≈ R(Δψ) src + Δη_o`` by a grid over Δψ.

    ``src_xy`` and ``dst_xy`` are (n, 2) tracks of the same moments (pairs with a NaN are
    dropped; at least 2 must remain).  Angles are ``k·step_rad`` for k = 0 … ⌈2π/step⌉ - 1;
    for each, the offset is the mean of ``dst - R src`` and the cost is the accumulated
    absolute x and y error Σ |dst - R src - offset|.  The returned angle is the grid angle
    with the lowest cost (ties: the first), wrapped to [-π, π); the result is within half a
    grid step of the least-absolute-error angle.  Work is done ``chunk_elements`` angle-point
    products at a time, so memory stays bounded for long tracks.
    """
    src = np.asarray(src_xy, dtype=float)
    dst = np.asarray(dst_xy, dtype=float)
    if src.ndim != 2 or src.shape[1] != 2 or dst.shape != src.shape:
        raise ValueError(f"need two (n, 2) tracks of equal length, got {src.shape} and {dst.shape}")
    if not (step_rad > 0.0) or not math.isfinite(step_rad):
        raise ValueError(f"step_rad must be > 0, got {step_rad}")
    ok = np.all(np.isfinite(src), axis=1) & np.all(np.isfinite(dst), axis=1)
    src, dst = src[ok], dst[ok]
    n = len(src)
    if n < 2:
        raise ValueError(f"need at least 2 finite point pairs, got {n}")
    # Mean-offset compensation: dst - R src - mean(dst - R src) = dst_c - R src_c.
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    sx, sy = src[:, 0] - src_mean[0], src[:, 1] - src_mean[1]
    dx, dy = dst[:, 0] - dst_mean[0], dst[:, 1] - dst_mean[1]
    angles = np.arange(int(math.ceil(_TWO_PI / step_rad - 1e-9))) * step_rad
    cost = np.empty(len(angles))
    per = max(1, int(chunk_elements) // n)
    for a0 in range(0, len(angles), per):
        th = angles[a0:a0 + per]
        c = np.cos(th)[:, None]
        s = np.sin(th)[:, None]
        e = np.multiply(c, sx)            # x residual: dx - (c sx - s sy)
        e -= s * sy
        np.subtract(dx, e, out=e)
        np.abs(e, out=e)
        acc = e.sum(axis=1)
        np.multiply(s, sx, out=e)         # y residual: dy - (s sx + c sy)
        e += c * sy
        np.subtract(dy, e, out=e)
        np.abs(e, out=e)
        acc += e.sum(axis=1)
        cost[a0:a0 + per] = acc
    k = int(np.argmin(cost))
    th = float(angles[k])
    c, s = math.cos(th), math.sin(th)
    offset = dst_mean - np.array([c * src_mean[0] - s * src_mean[1],
                                  s * src_mean[0] + c * src_mean[1]])
    return Alignment(ssa(th), offset, float(cost[k]), n)


def fit_poses(src: ArrayLike, ref: ArrayLike, step_rad: float = 0.005) -> tuple[Alignment, dict]:
    """:func:`align_grid_search` on (n, 3) pose pairs [x, y, ψ] (``src`` in the frame to
    be moved, ``ref`` the target frame) and how well it fits: ``pairs``,
    ``mocap_to_world`` [dx, dy, dψ], ``rotation_deg``, ``mean_abs_error_m`` (per axis),
    ``max_error_m``, ``heading_error_deg`` {mean, max} and ``span_m`` (the larger side of
    the reference track's box) — the report of ``usv-console align`` and of a survey."""
    src = np.asarray(src, dtype=float).reshape(-1, 3)
    ref = np.asarray(ref, dtype=float).reshape(-1, 3)
    a = align_grid_search(src[:, :2], ref[:, :2], step_rad=step_rad)
    fit = apply(a, src)
    pos_err = np.hypot(*(fit[:, :2] - ref[:, :2]).T)
    head_err = ssa(ref[:, 2] - fit[:, 2])
    return a, {
        "pairs": int(len(src)),
        "mocap_to_world": [float(a.offset[0]), float(a.offset[1]), float(a.rotation_rad)],
        "rotation_deg": math.degrees(a.rotation_rad),
        "mean_abs_error_m": float(a.mean_abs_error_m),
        "max_error_m": float(pos_err.max()),
        "heading_error_deg": {"mean": float(np.degrees(np.mean(head_err))),
                              "max": float(np.degrees(np.max(np.abs(head_err))))},
        "span_m": float(np.max(np.ptp(ref[:, :2], axis=0))),
    }


# --------------------------------------------------------------------------------------
# On-line conversion of the redeployed SLAM pose (ch. 5.1.4, 6.5.2)
# --------------------------------------------------------------------------------------
@dataclass
class _Pair:
    slam: np.ndarray
    ref: np.ndarray


@dataclass
class OnlineFrameConverter:
    """Sliding-window mean-heading / mean-offset conversion of SLAM into the reference frame.

    Feed every fusion tick with :meth:`update` (``slam_eta``, ``ref_eta``, optionally the
    fusion's verdict on the reference).  A pair enters the window only if

    * both poses are finite;
    * the reference is healthy: ``ref_healthy`` is true and the reference is not frozen —
      its last ``frozen_samples`` values are not all exactly equal (Qualisys zero-order
      hold, ch. 6.5.2);
    * it is not an outlier: once :attr:`ready`, the pair's misfit under the current
      parameters, |ref_xy - convert(slam)_xy| and |ssa(ψ_ref - convert(slam)_ψ)|, is within
      ``gate_m`` and ``gate_rad``.

    Each accepted pair updates the parameters from the window (``window`` newest pairs):
    Δψ = atan2(Σ sin δ_i, Σ cos δ_i) with δ_i = ssa(ψ_ref,i - ψ_slam,i) (circular mean), and
    Δη_o = mean_i(ref_xy,i - R(Δψ) slam_xy,i) (eq. 5.5, offset after the rotation).  While
    pairs are rejected the parameters stay as they were, so :meth:`convert` keeps working on
    SLAM alone.  If ``relearn_after`` > 0 and that many consecutive pairs failed only the
    outlier gate while the reference was healthy (SLAM has jumped and stayed, ch. 6.5.2),
    the window is emptied and the conversion is learnt afresh.
    """

    window: int = 50
    gate_m: float = 0.3
    gate_rad: float = 0.3
    min_pairs: int = 5
    """:attr:`ready` (and :meth:`convert` finite) once the window holds this many pairs."""
    frozen_samples: int = 3
    relearn_after: int = 100
    _pairs: deque = field(init=False, repr=False)
    _refs: deque = field(init=False, repr=False)
    _params: Alignment | None = field(init=False, default=None, repr=False)
    _gate_rejects: int = field(init=False, default=0, repr=False)

    def __post_init__(self) -> None:
        if self.window < 1 or self.min_pairs < 1 or self.min_pairs > self.window:
            raise ValueError("need 1 <= min_pairs <= window")
        if self.frozen_samples < 2:
            raise ValueError("frozen_samples must be >= 2")
        self.reset()

    def reset(self) -> None:
        """Forget all pairs and the parameters."""
        self._pairs = deque(maxlen=int(self.window))
        self._refs = deque(maxlen=int(self.frozen_samples))
        self._params = None
        self._gate_rejects = 0
        self.last_reason = "empty"

    # ------------------------------------------------------------------ queries
    @property
    def ready(self) -> bool:
        return self._params is not None

    @property
    def alignment(self) -> Alignment | None:
        """Current parameters (Δψ, Δη_o) or None before :attr:`ready`."""
        return self._params

    @property
    def n_pairs(self) -> int:
        return len(self._pairs)

    def convert(self, slam_eta: ArrayLike) -> np.ndarray:
        """SLAM pose(s) (…, 3) in the reference frame (eq. 5.5); NaN before :attr:`ready`."""
        a = np.asarray(slam_eta, dtype=float)
        if self._params is None:
            return np.full(a.shape, np.nan)
        return apply(self._params, a)

    # ------------------------------------------------------------------ update
    def update(self, slam_eta: ArrayLike | None, ref_eta: ArrayLike | None,
               ref_healthy: bool = True) -> bool:
        """Offer one (SLAM, reference) pair; True if it was used.  ``last_reason`` says why
        not: ``"nan"``, ``"ref_unhealthy"``, ``"ref_frozen"``, ``"outlier"`` (or ``"ok"``,
        ``"relearn"``)."""
        ref = None if ref_eta is None else np.asarray(ref_eta, dtype=float).reshape(3)
        slam = None if slam_eta is None else np.asarray(slam_eta, dtype=float).reshape(3)
        if ref is not None and np.all(np.isfinite(ref)):
            self._refs.append(ref.copy())
        if ref is None or slam is None or not (np.all(np.isfinite(ref)) and np.all(np.isfinite(slam))):
            return self._reject("nan")
        if not ref_healthy:
            return self._reject("ref_unhealthy")
        if len(self._refs) == self._refs.maxlen and all(
                np.array_equal(self._refs[0], r) for r in self._refs):
            return self._reject("ref_frozen")
        if self._params is not None:
            conv = apply(self._params, slam)
            dxy = math.hypot(ref[0] - conv[0], ref[1] - conv[1])
            dpsi = abs(ssa(ref[2] - conv[2]))
            if dxy > self.gate_m or dpsi > self.gate_rad:
                self._gate_rejects += 1
                if self.relearn_after > 0 and self._gate_rejects >= self.relearn_after:
                    self._pairs.clear()
                    self._params = None
                    self._gate_rejects = 0
                    self._accept(slam, ref)
                    self.last_reason = "relearn"
                    return True
                self.last_reason = "outlier"
                return False
        self._accept(slam, ref)
        self.last_reason = "ok"
        return True

    def _reject(self, reason: str) -> bool:
        self.last_reason = reason
        return False

    def _accept(self, slam: np.ndarray, ref: np.ndarray) -> None:
        self._gate_rejects = 0
        self._pairs.append(_Pair(slam.copy(), ref.copy()))
        if len(self._pairs) < self.min_pairs:
            return
        S = np.array([p.slam for p in self._pairs])
        Q = np.array([p.ref for p in self._pairs])
        d = ssa(Q[:, 2] - S[:, 2])
        dpsi = math.atan2(float(np.sin(d).sum()), float(np.cos(d).sum()))
        c, s = math.cos(dpsi), math.sin(dpsi)
        ox = float(np.mean(Q[:, 0] - (c * S[:, 0] - s * S[:, 1])))
        oy = float(np.mean(Q[:, 1] - (s * S[:, 0] + c * S[:, 1])))
        self._params = Alignment(ssa(dpsi), np.array([ox, oy]), 0.0, len(S))
