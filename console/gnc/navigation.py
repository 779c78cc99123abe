"""The navigation chain of the loop: source observers -> fusion -> main observer.

Thesis ch. 6.4.3 and 6.5, DESIGN §4 "Fusion" and "Control"; docs/navigation.md §5::

    mocap pose ──► PassiveObserver (mocap) ──ỹ──┐
                                                ├─► PositionFusion (10 Hz) ──► fused pose
    SLAM pose  ──► PassiveObserver (slam)  ──ỹ──┘            │
                                                             ▼
                       commanded τ ──────────────► PassiveObserver (main, 50 Hz) ──► estimate

* Every control tick each source's own observer (:class:`PassiveObserver`) advances under
  the commanded body force and injects that source's sample when a fresh one came in.  Its
  residual ỹ is the fusion's measure of the source's noise (eq. 6.34).  An exact repeat of
  the previous sample is a zero-order hold (Qualisys freeze) and is not injected; a source
  observer that had no measurement for ``navigation.source_reinit_s`` restarts at the next
  one (with the main observer's velocity), so the drift of the gap does not enter the
  variance window.
* Every fusion period (``fusion.rate_hz``, ch. 6.5.3) the newest sample of each source —
  the held one too, so the fusion's frozen-window test can see the freeze — or ``None``
  when the source sent nothing for ``navigation.source_timeout_s`` goes to
  :class:`PositionFusion` with the residuals of the source observers that injected since
  the previous fusion tick.
* The fused pose is the measurement of the main observer, injected at the fusion tick; the
  controller uses the main observer's pose, velocity and yaw rate.  Past the thesis: the
  fused pose is re-weighted over the sources in use whose sample is *fresh* (new since the
  previous fusion tick and not a zero-order hold), so during the ``frozen_samples`` fusion
  ticks it takes the fusion to switch a frozen source out, the estimate does not lean on
  the held value; with no fresh source in use there is no injection that tick.
* With no fused fix the main observer dead-reckons on the model and the commanded force.
  The estimate stays ``valid`` for ``navigation.dead_reckoning_s`` after the last fix and
  while its position std — the fused σ at the last fix plus
  ``observer.pos_sigma_growth_mps`` · age — stays below ``navigation.max_sigma_m``; after
  that it is invalid and ``failsafe`` is set (the stack stops the motors).  The next fix
  makes it valid again; a fix farther than ``navigation.reinit_jump_m`` from a
  dead-reckoned estimate restarts the main observer there.

:class:`Navigator` implements the loop's estimator interface (``reset()``,
``update(t, eta_meas, tau_body)``) and :meth:`Navigator.update_sources` takes both sources.
Its estimates are :class:`NavigationEstimate`, a :class:`NavEstimate` with the weights, the
health of each source, σ and the dead-reckoning/failsafe flags.  Pure module: no threads,
no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from console.config import Config
from console.gnc.angles import ssa
from console.gnc.estimator import NavEstimate
from console.gnc.fusion import FusionResult, PositionFusion
from console.gnc.observer import PassiveObserver

__all__ = ["NavigationEstimate", "Navigator"]

_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class NavigationEstimate(NavEstimate):
    """A :class:`NavEstimate` with what the fusion and the dead reckoning know."""

    weights: Mapping[str, float] | None = None
    """Position weight of each source at the last fusion tick (eq. 6.32); 0 when out."""
    health: Mapping[str, Mapping] | None = None
    """{source: {"ok": bool, "reason": str, "weight": float, "age_s": float | None}}."""
    sigma_pos_m: float = math.nan
    """Position std of the estimate: fused σ (eq. 6.33) at the last fix + growth · age [m]."""
    dead_reckoning: bool = False
    """No fused fix for ``observer.dead_reckoning_after_s``: the estimate is the model's."""
    failsafe: bool = False
    """Dead reckoning went past its bound (time or σ): the estimate is not to be used."""
    reason: str = ""
    """Why the estimate is dead-reckoned or invalid (empty otherwise)."""
    speed_scale: float = 1.0
    """Fraction of the guidance speed to use: falls linearly while dead reckoning."""


class _Track:
    """What the navigator keeps about one source between control ticks."""

    __slots__ = ("last", "last_t", "prev", "fresh", "held", "injected", "started")

    def __init__(self) -> None:
        self.last: np.ndarray | None = None
        """Newest sample as received (NaN included), for the fusion."""
        self.last_t = -math.inf
        self.prev: np.ndarray | None = None
        """Newest finite sample, to tell a zero-order hold from a fresh value."""
        self.fresh = False
        """A sample came in since the previous fusion tick."""
        self.held = False
        """The newest sample is an exact repeat of the previous finite one."""
        self.injected = False
        """The source observer injected a measurement since the previous fusion tick."""
        self.started = False


class Navigator:
    """Source observers, fusion and the main observer (module docstring)."""

    def __init__(self, cfg: Config | None = None) -> None:
        self.config = cfg = cfg if cfg is not None else Config()
        self.nc = cfg.navigation
        self.names: tuple[str, ...] = tuple(cfg.fusion.sources)
        self.fusion = PositionFusion(cfg.fusion)
        self.source_observers = {n: PassiveObserver(cfg.vessel, cfg.observer) for n in self.names}
        self.main = PassiveObserver(cfg.vessel, cfg.observer)
        self.fusion_period_s = 1.0 / float(cfg.fusion.rate_hz)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.fusion.reset()
        self.main.reset()
        for o in self.source_observers.values():
            o.reset()
        self._tracks = {n: _Track() for n in self.names}
        self._t: float | None = None
        self._tau_lag = (0.0, 0.0, 0.0)
        self._next_fusion: float | None = None
        self._last_fusion_t: float | None = None
        self._started = False
        self._fix_sigma = float(self.config.observer.pos_sigma0_m)
        self.last_fusion: FusionResult | None = None
        self._rounded: dict[float, float] = {}
        """age -> round(age, 3) for the estimates' ``health[...]["age_s"]`` (the same few
        ages come back tick after tick)."""
        self._health_of: tuple | None = None
        """(the FusionResult, [(source, ok, reason, weight)]) that :meth:`_estimate` made."""
        self.fusion_ticks = 0
        self.fixes = 0
        self._counting = False
        self._out = {n: False for n in self.names}
        self.outages: dict[str, dict[str, float]] = {n: {"count": 0, "seconds": 0.0}
                                                     for n in self.names}
        self.latest: NavigationEstimate = self._estimate(0.0)

    # ------------------------------------------------------------------ interface
    def update(self, t: float, eta_meas: np.ndarray | None, tau_body: np.ndarray) -> NavigationEstimate:
        """The estimator interface: ``eta_meas`` is a new sample of the first (reference)
        source, or None."""
        return self.update_poses(t, {self.names[0]: eta_meas}, tau_body)

    def update_sources(self, t: float, mocap: np.ndarray | None, slam: np.ndarray | None,
                       tau_body: np.ndarray) -> NavigationEstimate:
        """One control tick with the new motion-capture and SLAM samples (None: no new
        sample this tick; a NaN pose: the source sent "no pose")."""
        poses = {}
        if "mocap" in self._tracks:
            poses["mocap"] = mocap
        if "slam" in self._tracks:
            poses["slam"] = slam
        return self.update_poses(t, poses, tau_body)

    def update_poses(self, t: float, poses: Mapping[str, np.ndarray | None],
                     tau_body: np.ndarray) -> NavigationEstimate:
        """One control tick with ``poses`` = {source: new sample or None}."""
        tracks = self._tracks
        if not poses.keys() <= tracks.keys():
            unknown = set(poses) - set(tracks)
            raise ValueError(f"unknown position source(s) {sorted(unknown)}; known: {list(self.names)}")
        t = float(t)
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t if self._t is None else max(t, self._t)
        if type(tau_body) is np.ndarray and tau_body.dtype == _F64 and tau_body.shape == (3,):
            c0, c1, c2 = tau_body.tolist()
        else:
            c0, c1, c2 = np.asarray(tau_body, dtype=float).reshape(3).tolist()
        tau = self._produced_force(c0, c1, c2, dt)
        for n in self.names:
            self._source_tick(n, poses.get(n), dt, tau, t)
        y_main: np.ndarray | None = None
        if self._next_fusion is None:
            self._next_fusion = t
        if t >= self._next_fusion - 1e-9:
            self._next_fusion += self.fusion_period_s
            if self._next_fusion <= t + 1e-9:  # called late: re-align ahead
                k = math.floor((t - self._next_fusion) / self.fusion_period_s + 1e-9) + 1
                self._next_fusion += k * self.fusion_period_s
            y_main = self._fusion_tick(t)
        self._main_tick(dt, y_main, tau)
        self.latest = self._estimate(t)
        return self.latest

    # ------------------------------------------------------------------ parts
    def _produced_force(self, c0: float, c1: float, c2: float,
                        dt: float) -> tuple[float, float, float]:
        """The body force the thrusters produce on average over the last ``dt`` under the
        command ``tau_cmd`` = (c0, c1, c2) held over it: the first-order thruster lag of the
        vessel model (DESIGN §3, ``vessel.thruster_time_constant_s``; linear, so it acts on
        τ = T f as on f).  Without it the observers see every thrust change 0.1 s early,
        which is ~1 cm of position error while the vessel accelerates.  Scalar arithmetic,
        the same IEEE operations in the same order as the 3-vector expressions it replaced."""
        if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
            c0 = c1 = c2 = 0.0
        tf = float(self.config.vessel.thruster_time_constant_s)
        if not self.nc.model_thruster_lag or tf <= 0.0 or dt <= 0.0:
            self._tau_lag = (c0, c1, c2)
            return c0, c1, c2
        a = math.exp(-dt / tf)
        k = tf / dt
        b = 1.0 - a
        l0, l1, l2 = self._tau_lag
        mean = (c0 + (l0 - c0) * k * b, c1 + (l1 - c1) * k * b, c2 + (l2 - c2) * k * b)
        self._tau_lag = (c0 + (l0 - c0) * a, c1 + (l1 - c1) * a, c2 + (l2 - c2) * a)
        return mean

    def _source_tick(self, n: str, y, dt: float, tau: tuple[float, float, float], t: float) -> None:
        tr = self._tracks[n]
        obs = self.source_observers[n]
        inject = None
        if y is not None:
            if type(y) is np.ndarray and y.dtype == _F64 and y.shape == (3,):
                tr.last = ya = y.copy()  # = np.asarray(y, dtype=float).reshape(3).copy()
            else:
                ya = np.asarray(y, dtype=float).reshape(3)
                tr.last = ya.copy()
            tr.last_t = t
            tr.fresh = True
            v = tuple(ya.tolist())
            if math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2]):
                # (tr.prev holds finite floats: == is numpy's array_equal on them)
                tr.held = tr.prev is not None and v == tr.prev
                tr.prev = v
                if not tr.held:
                    inject = v
            else:
                tr.held = False
        if not tr.started:
            if inject is not None:
                obs.reset(np.array(inject), self.main.state.nu if self._started else None)
                tr.started = True
            return
        if inject is not None and obs.age_s + dt > self.nc.source_reinit_s:
            obs.reset(np.array(inject), self.main.state.nu if self._started else obs.state.nu)
            return
        if inject is None:
            obs.advance(dt, False, 0.0, 0.0, 0.0, tau[0], tau[1], tau[2])
        else:
            obs.advance(dt, True, inject[0], inject[1], inject[2], tau[0], tau[1], tau[2])
        if inject is not None and dt > 0.0:
            tr.injected = True

    def _fusion_tick(self, t: float) -> np.ndarray | None:
        poses: dict[str, np.ndarray | None] = {}
        residuals: dict[str, np.ndarray | None] = {}
        for n, tr in self._tracks.items():
            ok = tr.last is not None and t - tr.last_t <= self.nc.source_timeout_s
            poses[n] = tr.last if ok else None
            residuals[n] = self.source_observers[n].residual if tr.injected else None
            tr.injected = False
        fr = self.fusion.update(poses, residuals)
        self.last_fusion = fr
        self.fusion_ticks += 1
        period = self.fusion_period_s if self._last_fusion_t is None else t - self._last_fusion_t
        self._last_fusion_t = t
        # outage accounting, from the first fused fix on
        if fr.ok:
            self._counting = True
        if self._counting:
            for n in self.names:
                out = not fr.health[n]["ok"]
                if out and not self._out[n]:
                    self.outages[n]["count"] += 1
                if out:
                    self.outages[n]["seconds"] += period
                self._out[n] = out
        y = None
        if fr.eta is not None:
            used = [n for n in self.names if fr.health[n]["ok"]]
            fresh = [n for n in used if self._tracks[n].fresh and not self._tracks[n].held]
            if len(fresh) == len(used):
                y = np.array(fr.eta)
            elif fresh:
                y = self._subset(fr, poses, fresh)
            if y is not None and fr.sigma is not None:
                self._fix_sigma = float(fr.sigma[0])
        for tr in self._tracks.values():
            tr.fresh = False
        return y

    @staticmethod
    def _subset(fr: FusionResult, poses: Mapping[str, np.ndarray | None], names: list[str]) -> np.ndarray:
        """The fused pose over ``names`` only: eq. 6.32 with the weights renormalised."""
        wp = np.array([fr.weights[n] for n in names])
        wh = np.array([fr.heading_weights.get(n, fr.weights[n]) for n in names])
        P = np.array([poses[n] for n in names], dtype=float)
        wp = wp / wp.sum() if wp.sum() > 0 else np.full(len(names), 1.0 / len(names))
        wh = wh / wh.sum() if wh.sum() > 0 else np.full(len(names), 1.0 / len(names))
        xy = wp @ P[:, :2]
        psi0 = float(P[int(np.argmax(wh)), 2])
        psi = ssa(psi0 + float(sum(w * ssa(float(p) - psi0) for w, p in zip(wh, P[:, 2]))))
        return np.array([xy[0], xy[1], psi])

    def _main_tick(self, dt: float, y: np.ndarray | None, tau: tuple[float, float, float]) -> None:
        obs = self.main
        if not self._started:
            if y is not None:
                obs.reset(y)
                self._started = True
                self.fixes += 1
            return
        if y is not None and obs.dead_reckoning:
            st = obs.state
            if math.hypot(float(y[0] - st.eta[0]), float(y[1] - st.eta[1])) > self.nc.reinit_jump_m:
                obs.reset(y, st.nu)
                self.fixes += 1
                return
        if y is None:
            obs.advance(dt, False, 0.0, 0.0, 0.0, tau[0], tau[1], tau[2])
        else:
            y0, y1, y2 = np.asarray(y, dtype=float).reshape(3).tolist()
            obs.advance(dt, True, y0, y1, y2, tau[0], tau[1], tau[2])
        if y is not None:
            self.fixes += 1

    def _estimate(self, t: float) -> NavigationEstimate:
        oc = self.config.observer
        nc = self.nc
        fr = self.last_fusion
        static = self._health_of
        if static is None or static[0] is not fr:  # what depends on the fusion tick only
            parts = []
            for n in self._tracks:
                h = fr.health[n] if fr is not None else {"ok": False, "reason": "missing"}
                parts.append((n, bool(h["ok"]), str(h["reason"]),
                              float(fr.weights[n]) if fr is not None else 0.0))
            by_name = {n: (ok, w) for n, ok, _why, w in parts}
            weights0 = {n: by_name[n][1] for n in self.names}
            used = [n for n in self.names if by_name[n][0]]
            self._health_of = static = (fr, parts, weights0, used)
        health: dict[str, dict] = {}
        rounded = self._rounded
        for (n, ok, why, w), tr in zip(static[1], self._tracks.values()):
            lt = tr.last_t
            if math.isfinite(lt):
                d = float(t - lt)
                if d == 0.0:
                    age_s = d  # round(±0.0, 3) is the same zero
                else:
                    age_s = rounded.get(d)
                    if age_s is None:  # round() of a float is deterministic: kept per value
                        if len(rounded) > 512:
                            rounded.clear()
                        age_s = rounded[d] = round(d, 3)
            else:
                age_s = None
            health[n] = {"ok": ok, "reason": why, "weight": w, "age_s": age_s}
        weights = dict(static[2])  # {n: health[n]["weight"] for n in self.names}
        if not self._started:
            return NavigationEstimate(t, np.zeros(3), np.zeros(2), 0.0, False, math.inf, "none",
                                      weights=weights, health=health, sigma_pos_m=math.inf,
                                      reason="no position yet", speed_scale=0.0)
        eta, v_xy, r, age, dr = self.main.estimate_parts()  # = main.state's, no snapshot
        sigma = self._fix_sigma + oc.pos_sigma_growth_mps * age
        reason = ""
        failsafe = False
        if age > nc.dead_reckoning_s:
            failsafe = True
            reason = f"no position for {age:.1f} s > dead-reckoning bound {nc.dead_reckoning_s:g} s"
        elif sigma > nc.max_sigma_m:
            failsafe = True
            reason = f"position std {sigma:.3f} m > {nc.max_sigma_m:g} m while dead reckoning"
        elif dr:
            reason = "no position source: dead reckoning"
        scale = 1.0
        if dr:
            frac = min(1.0, age / nc.dead_reckoning_s)
            scale = 1.0 - (1.0 - nc.slow_speed_fraction) * frac
        used = static[3]  # the sources whose health is ok
        if dr:
            source = "dead_reckoning"
        elif len(used) == 1:
            source = used[0]
        elif used:
            source = "fused"
        else:
            source = "observer"
        return _estimate_of(t, eta, v_xy, r, not failsafe, age, source, weights, health,
                            float(sigma), dr, failsafe, reason, 0.0 if failsafe else scale)


def _estimate_of(t, eta, v_xy, r, valid, age_s, source, weights, health, sigma_pos_m,
                 dead_reckoning, failsafe, reason, speed_scale) -> NavigationEstimate:
    """``NavigationEstimate(t, eta, …, speed_scale=…)`` with every field given: the same
    object (fields, equality, repr, frozen) without the frozen dataclass's one
    ``object.__setattr__`` per field (one is made per control tick)."""
    e = object.__new__(NavigationEstimate)
    e.__dict__.update(t=t, eta=eta, v_xy=v_xy, r=r, valid=valid, age_s=age_s, source=source,
                      weights=weights, health=health, sigma_pos_m=sigma_pos_m,
                      dead_reckoning=dead_reckoning, failsafe=failsafe, reason=reason,
                      speed_scale=speed_scale)
    return e
