"""Rigid 2-D alignment of trajectories and the absolute trajectory error (ATE).

:func:`align_rigid` finds the rotation R and translation t (no scale) that minimise
``Σ |R p_i + t − q_i|²`` in closed form (Horn 1987 / Umeyama 1991 without the scale, via
the SVD of the 2 × 2 cross-covariance, with the reflection guard).  :func:`ate` aligns an
estimated pose track to a reference and reports the position error (rms, max) and the
heading error after the alignment.  Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from console.gnc.angles import ssa

__all__ = ["RigidTransform", "align_rigid", "apply_rigid", "ate", "AteResult"]


@dataclass(frozen=True)
class RigidTransform:
    """q = R(theta) p + t."""

    theta: float
    """Rotation [rad], positive as ψ."""
    t: tuple[float, float]
    """Translation [m]."""

    @property
    def R(self) -> np.ndarray:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.array([[c, -s], [s, c]])


def align_rigid(p: np.ndarray, q: np.ndarray, weights: np.ndarray | None = None) -> RigidTransform:
    """The rigid transform that maps points ``p`` (N, 2) onto ``q`` (N, 2) in least squares."""
    p = np.asarray(p, dtype=np.float64)[:, :2]
    q = np.asarray(q, dtype=np.float64)[:, :2]
    if p.shape != q.shape or p.shape[0] < 1:
        raise ValueError(f"need two equally long, non-empty point sets, got {p.shape} and {q.shape}")
    w = np.ones(p.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mp = w @ p
    mq = w @ q
    P = p - mp
    Q = q - mq
    S = (P * w[:, None]).T @ Q  # 2 × 2 cross-covariance Σ w p qᵀ
    U, _sv, Vt = np.linalg.svd(S)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, d]) @ U.T
    theta = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(theta), math.sin(theta)
    Rr = np.array([[c, -s], [s, c]])
    t = mq - Rr @ mp
    return RigidTransform(theta=float(theta), t=(float(t[0]), float(t[1])))


def apply_rigid(tf: RigidTransform, poses: np.ndarray) -> np.ndarray:
    """Transform poses (N, 3) [x, y, ψ] (or points (N, 2)) by ``tf``."""
    a = np.asarray(poses, dtype=np.float64)
    out = a.copy()
    out[:, :2] = a[:, :2] @ tf.R.T + np.asarray(tf.t)
    if a.shape[1] >= 3:
        out[:, 2] = ssa(a[:, 2] + tf.theta)
    return out


@dataclass(frozen=True)
class AteResult:
    rms_m: float
    max_m: float
    mean_m: float
    rot_rms_deg: float
    rot_max_deg: float
    transform: RigidTransform
    errors_m: np.ndarray
    """(N,) position error of every pose after the alignment [m]."""

    def to_dict(self) -> dict:
        return {
            "ate_m": {"rms": round(self.rms_m, 4), "max": round(self.max_m, 4),
                      "mean": round(self.mean_m, 4)},
            "rot_err_deg": {"rms": round(self.rot_rms_deg, 3), "max": round(self.rot_max_deg, 3)},
            "alignment": {"theta_rad": round(self.transform.theta, 6),
                          "t_m": [round(self.transform.t[0], 4), round(self.transform.t[1], 4)]},
        }


def ate(est: np.ndarray, ref: np.ndarray) -> AteResult:
    """Absolute trajectory error of ``est`` (N, 3) against ``ref`` (N, 3), matched by index,
    after the rigid alignment of the estimated positions onto the reference's."""
    est = np.asarray(est, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if est.shape != ref.shape or est.ndim != 2 or est.shape[1] < 2:
        raise ValueError(f"est and ref must be equal (N, 3) arrays, got {est.shape} and {ref.shape}")
    tf = align_rigid(est[:, :2], ref[:, :2])
    al = apply_rigid(tf, est)
    e = np.hypot(al[:, 0] - ref[:, 0], al[:, 1] - ref[:, 1])
    if est.shape[1] >= 3:
        de = np.degrees(np.abs(ssa(al[:, 2] - ref[:, 2])))
        rot_rms, rot_max = float(np.sqrt(np.mean(de ** 2))), float(de.max())
    else:
        rot_rms = rot_max = float("nan")
    return AteResult(rms_m=float(np.sqrt(np.mean(e ** 2))), max_m=float(e.max()),
                     mean_m=float(e.mean()), rot_rms_deg=rot_rms, rot_max_deg=rot_max,
                     transform=tf, errors_m=e)
