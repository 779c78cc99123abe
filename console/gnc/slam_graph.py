"""Pose-graph SLAM with loop closure on top of the Hector-style front end (issue 20).

* **Front end** (:class:`console.gnc.slam.HectorSLAM`, unchanged kernels) matches every
  scan against its map: the whole map by default (``local_map_scans = 0``), rebuilt from
  every scan at its optimised pose — and the front end re-anchored at the latest node —
  when an optimisation moved a node by more than ``rebuild_m`` / ``rebuild_rad``; or, with
  ``local_map_scans > 0``, only the last that many scans, rebuilt every submap.
* **Nodes**: one per scan.  **Odometry edges** between consecutive nodes: the front end's
  relative motion, σ growing with the step (``odom_sigma_*``), large when the front end
  rejected the scan.
* **Submaps**: blocks of ``submap_scans`` consecutive nodes; a submap's grid is built on
  demand from its scans at the current graph poses (cached, dropped on optimisation).
* **Loop closure**: every ``loop_every`` scans, submaps that ended at least
  ``loop_min_age_scans`` scans ago and whose centre lies within ``loop_radius_m`` (plus the
  uncertainty grown since the last closure, ``loop_growth`` per metre of path) of the
  current estimate are candidates, nearest first (at most ``loop_candidates``).  The
  current scan stacked with the ``loop_stack - 1`` before it is matched against a candidate
  with the front end's correlative pre-search + Gauss-Newton
  (:meth:`HectorSLAM.match_points`) over a window that also grows with that uncertainty.
  A match passes with score >= ``loop_min_score`` and contradiction fraction <=
  ``loop_max_contradiction``, and becomes a loop edge (submap anchor -> node, Cauchy
  kernel) once a second passed match within ``loop_confirm_scans`` agrees with it.
* **Optimisation**: GTSAM (Pose2, BetweenFactorPose2, Levenberg-Marquardt, two passes) over
  the whole graph, at most every ``optimise_every`` scans after a new closure.
  :meth:`GraphSLAM.snapshot` + :func:`optimise_snapshot` + :meth:`GraphSLAM.apply` split
  it so that the optimisation can run off the loop thread (docs/slam.md, "Online"): with a
  ``submit`` callable (an executor's ``submit``, handed in from outside — this module starts
  no thread), :func:`backend_job` (optimisation and, after a large correction, the front
  end's new map) runs there and :meth:`GraphSLAM.update` takes the result at the first
  scan after it finished; the front end goes on meanwhile.
* **Map**: :meth:`GraphSLAM.global_map` ray-traces every scan at its optimised pose, so a
  closed loop corrects the map.

Pure: no threads, no I/O.  docs/slam.md ("Pose graph and loop closure") has the figures.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from console.config import SlamConfig
from console.gnc.grid import OccupancyGrid
from console.gnc.angles import ssa
from console.gnc.slam import HectorSLAM, SlamResult, scan_points

__all__ = ["GraphConfig", "GraphSLAM", "GraphSnapshot", "optimise_snapshot", "backend_job",
           "compose", "between"]


# ======================================================================================
# SE(2) helpers
# ======================================================================================
def constraint_ratio(px: np.ndarray, py: np.ndarray, span: int = 3, max_gap_m: float = 0.3
                     ) -> float:
    """How well one scan pins down a translation: λ_min / λ_max of Σ n nᵀ over its surface
    normals (0 = a corridor or one wall: sliding along it changes nothing; 1 = normals in
    every direction). ``px, py``: the scan's endpoints in beam order. A normal is taken from
    the chord between the points ``span`` beams either side (a 1-beam chord's direction is
    mostly range noise); a chord whose consecutive gaps exceed ``max_gap_m`` crosses an edge
    between two surfaces and counts for nothing."""
    x = np.asarray(px, dtype=np.float64)
    y = np.asarray(py, dtype=np.float64)
    n = x.shape[0]
    if n < 2 * span + 2:
        return 0.0
    gap = np.hypot(np.diff(x), np.diff(y))
    far = np.concatenate([[0], np.cumsum(gap > max_gap_m)])  # edges crossed up to point i
    i = np.arange(span, n - span)
    ok = far[i + span] == far[i - span]
    tx = x[i + span] - x[i - span]
    ty = y[i + span] - y[i - span]
    ln = np.hypot(tx, ty)
    ok &= ln > 1e-6
    if not ok.any():
        return 0.0
    tx, ty = tx[ok] / ln[ok], ty[ok] / ln[ok]
    a, b, c = float(np.sum(ty * ty)), float(-np.sum(tx * ty)), float(np.sum(tx * tx))
    half = 0.5 * (a + c)
    d = math.sqrt(max(0.0, half * half - (a * c - b * b)))
    return (half - d) / (half + d) if half + d > 0.0 else 0.0


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b: pose ``b`` given in the frame of pose ``a``, expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], ssa(a[2] + b[2])])


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ ⊕ b: pose ``b`` in the frame of pose ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, ssa(b[2] - a[2])])


# ======================================================================================
# configuration
# ======================================================================================
@dataclass(frozen=True)
class GraphConfig:
    """Back-end settings (one default set for every log; docs/slam.md, "Pose graph")."""

    submap_scans: int = 10
    """Scans per submap; the front end's local map is rebuilt at every submap boundary."""
    local_map_scans: int = 0
    """> 0: the front end matches against the last this many scans at their graph poses
    (rebuilt every submap); 0: against the whole map, rebuilt after each optimisation."""
    optimise_every: int = 10
    """Optimise at most every this many scans (when a closure was added since)."""
    rebuild_m: float = 0.5
    """Whole-map front end: its map is rebuilt at the optimised poses (and the front end
    re-anchored) only when the optimisation moved a node more than this [m] ..."""
    rebuild_rad: float = 0.05
    """... or turned one more than this [rad]; smaller corrections go to the graph's
    poses alone (the front end's own map already agrees with them)."""
    odom_sigma_m: float = 0.05
    """Odometry edge σ of x and y at zero motion [m] ..."""
    odom_sigma_per_m: float = 0.1
    """... plus this per metre of the step."""
    odom_sigma_rad: float = 0.01
    """Odometry edge σ of ψ at zero motion [rad] ..."""
    odom_sigma_per_rad: float = 0.05
    """... plus this per radian of the step."""
    odom_covariance_scale: float = 0.0
    """> 0: an odometry edge's σ is at least this times the front end's σ (its match
    covariance in the body frame); 0 = the step rule alone."""
    lost_sigma_m: float = 1.0
    """σ of an odometry edge across a scan the front end rejected [m] (ψ: 0.5 rad)."""
    loop_every: int = 2
    """A loop closure is tried every this many scans."""
    loop_pause_scans: int = 10
    """After an accepted closure, no new search for this many scans (the graph is tied
    down there already; saves the verification matches)."""
    loop_min_age_scans: int = 40
    """Candidate submaps ended at least this many scans ago."""
    loop_radius_m: float = 4.0
    """Candidate when the current estimate is within this of the submap's centre [m] ..."""
    loop_growth: float = 0.03
    """... plus this per metre of path since the last accepted closure (drift)."""
    loop_search_radius_m: float = 1.0
    """Verification window half edge [m], grown by the same drift term ..."""
    loop_search_max_m: float = 3.0
    """... up to this [m]."""
    loop_search_angle_rad: float = 0.35
    """Verification heading half window [rad]."""
    loop_candidates: int = 2
    """Verified submaps per try, nearest first."""
    loop_stack: int = 3
    """Scans stacked (at their graph poses) for the verification match."""
    loop_min_score: float = 0.6
    """Accept a closure only when the match's mean map probability is at least this ..."""
    loop_max_contradiction: float = 0.05
    """... and at most this fraction of the stacked scan contradicts the submap."""
    loop_min_constraint: float = 0.0
    """... and only from a scan whose surfaces pin down both directions: its
    :func:`constraint_ratio` at least this (0 = off). Along a wall every place matches the
    same stretch, with a high score and a small covariance, so neither tells a slide from a
    true closure (docs/survey.md, "Wrong closures along a wall")."""
    loop_confirm_scans: int = 12
    """A verified match waits this many scans for a second one that agrees with it ..."""
    loop_confirm_m: float = 0.3
    """... on the correction of the latest pose within this [m] ..."""
    loop_confirm_rad: float = 0.05
    """... and this [rad]."""
    loop_sigma_m: float = 0.05
    """Loop edge σ of x and y [m] (Cauchy robust kernel on top)."""
    loop_sigma_rad: float = 0.01
    """Loop edge σ of ψ [rad]."""
    robust_k: float = 1.0
    """Cauchy kernel width of loop edges, in σ."""
    submap_size_m: float = 64.0
    """Edge of a submap's grid [m]."""
    submap_cache: int = 8
    """Submap grids kept built."""

    def check(self) -> GraphConfig:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"graph.{f.name} must be a finite number >= 0, got {v!r}")
        for name in ("submap_scans", "optimise_every", "loop_every", "loop_stack",
                     "loop_candidates", "submap_cache"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"graph.{name} must be >= 1")
        if self.loop_min_constraint > 1.0:
            raise ValueError("graph.loop_min_constraint is a ratio in [0, 1], got "
                             f"{self.loop_min_constraint!r}")
        return self


# ======================================================================================
# optimisation (pure: may run on another thread)
# ======================================================================================
@dataclass(frozen=True)
class GraphSnapshot:
    """An immutable copy of the graph: what :func:`optimise_snapshot` needs."""

    poses: np.ndarray
    """(N, 3) initial estimate."""
    edges: np.ndarray
    """(E, 2) int node pairs (i, j)."""
    measurements: np.ndarray
    """(E, 3) relative pose of j in i's frame."""
    sigmas: np.ndarray
    """(E, 3) σ x, y, ψ."""
    robust: np.ndarray
    """(E,) bool: Cauchy kernel (loop edges)."""
    robust_k: float = 1.0


def optimise_snapshot(snap: GraphSnapshot, max_iterations: int = 50) -> np.ndarray:
    """Levenberg-Marquardt over a snapshot with GTSAM; returns the (N, 3) optimised poses.

    Two passes: loop edges first as plain Gaussians with 5 × their σ (a robust kernel
    would all but ignore a true closure that starts 100 σ off after a long drift), then
    with the Cauchy kernel from that result (so a wrong closure that the rest of the graph
    contradicts loses its pull).  Node 0 is held by a tight prior (the map frame).  Pure:
    touches nothing but the snapshot, so it can run on a worker thread while the front end
    goes on.
    """
    n = snap.poses.shape[0]
    if n == 0:
        return snap.poses.copy()
    out = _lm(snap, snap.poses, False, max_iterations)
    if bool(np.any(snap.robust)):
        out = _lm(snap, out, True, max_iterations)
    return out


def _lm(snap: GraphSnapshot, init: np.ndarray, robust: bool, max_iterations: int) -> np.ndarray:
    import gtsam

    n = init.shape[0]
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for i, p in enumerate(init):
        values.insert(i, gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])))
    p0 = snap.poses[0]
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(float(p0[0]), float(p0[1]), float(p0[2])),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))))
    cauchy = gtsam.noiseModel.mEstimator.Cauchy.Create(float(snap.robust_k))
    for (i, j), z, sg, rb in zip(snap.edges, snap.measurements, snap.sigmas, snap.robust):
        sg = np.asarray(sg, dtype=np.float64)
        if rb and not robust:
            noise = gtsam.noiseModel.Diagonal.Sigmas(5.0 * sg)
        else:
            noise = gtsam.noiseModel.Diagonal.Sigmas(sg)
            if rb:
                noise = gtsam.noiseModel.Robust.Create(cauchy, noise)
        graph.add(gtsam.BetweenFactorPose2(int(i), int(j),
                                           gtsam.Pose2(float(z[0]), float(z[1]), float(z[2])),
                                           noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = np.empty((n, 3))
    for i in range(n):
        q = result.atPose2(i)
        out[i] = (q.x(), q.y(), q.theta())
    return out


# ======================================================================================
# the SLAM
# ======================================================================================
@dataclass
class LoopClosure:
    submap: int
    anchor: int
    node: int
    measurement: np.ndarray
    score: float
    contradiction: float


@dataclass
class GraphStats:
    candidates: int = 0
    """Verification matches run."""
    accepted: int = 0
    optimisations: int = 0
    rebuilds: int = 0
    rejected_score: int = 0
    rejected_contradiction: int = 0
    rejected_degenerate: int = 0
    """Loop searches not run: the scan did not pin down both directions
    (``loop_min_constraint``)."""
    loops: list[LoopClosure] = field(default_factory=list)
    trials: list[tuple[int, int, float, float]] = field(default_factory=list)
    """(node, submap, score, contradiction) of every verification match."""
    background_jobs: int = 0
    """Back-end jobs (:func:`backend_job`) handed to ``submit``."""
    job_ms: list[float] = field(default_factory=list)
    """Wall time of each finished back-end job, measured inside it [ms]."""
    job_lag_scans: list[int] = field(default_factory=list)
    """Scans the front end took while each job ran (submitted → applied)."""
    job_errors: list[str] = field(default_factory=list)
    """Back-end jobs that raised (the graph goes on without their result)."""


@dataclass(frozen=True)
class JobResult:
    """What :func:`backend_job` returns."""

    poses: np.ndarray
    """(N, 3) optimised poses of the snapshot's nodes."""
    front_end: HectorSLAM | None
    """The front end's new map (the snapshot's scans at the optimised poses) when the
    correction was large, else None."""
    ms: float


def moved_far(before: np.ndarray, after: np.ndarray, rebuild_m: float, rebuild_rad: float) -> bool:
    """Some node of ``after`` (N, 3) lies more than ``rebuild_m`` / ``rebuild_rad`` from its
    pose in ``before``: the front end's map must be rebuilt."""
    if before.shape[0] == 0:
        return False
    moved = np.hypot(after[:, 0] - before[:, 0], after[:, 1] - before[:, 1])
    turned = np.abs(ssa(after[:, 2] - before[:, 2]))
    return bool(moved.max() > rebuild_m or turned.max() > rebuild_rad)


def map_of(cfg: SlamConfig, initial_pose: np.ndarray, poses, angles, ranges, matched,
           prior: OccupancyGrid | None = None, first: int = 0, count: int | None = None
           ) -> HectorSLAM:
    """A map of the scans ``first .. count - 1`` (default: all) ray-traced at ``poses``: the
    matched ones, and scan 0 always; the grid placed by ``initial_pose``, as HectorSLAM
    places it."""
    hs = HectorSLAM(cfg, initial_pose=initial_pose, prior=prior)
    for j in range(first, len(poses) if count is None else count):
        if matched[j] or j == 0:
            hs.insert(poses[j], angles[j], ranges[j])
    return hs


def backend_job(snap: GraphSnapshot, cfg: SlamConfig, prior: OccupancyGrid | None,
                scans: tuple[list, list, list], rebuild_m: float, rebuild_rad: float,
                max_iterations: int = 50) -> JobResult:
    """The back end's work on a snapshot, off the loop thread: optimise, and when a node
    moved more than ``rebuild_m`` / ``rebuild_rad``, build the front end's new map from
    every scan (``scans`` = (angles, ranges, matched) per node, shallow copies of lists
    whose arrays nobody writes) at its optimised pose. Pure: touches only its arguments."""
    t0 = time.perf_counter()
    poses = optimise_snapshot(snap, max_iterations)
    fe = None
    if moved_far(snap.poses, poses, rebuild_m, rebuild_rad):
        angles, ranges, matched = scans
        fe = map_of(cfg, poses[0], poses, angles, ranges, matched, prior)
    return JobResult(poses, fe, (time.perf_counter() - t0) * 1e3)


class GraphSLAM:
    """Hector front end + pose graph + loop closure; see the module docstring."""

    def __init__(self, cfg: SlamConfig | None = None, graph: GraphConfig | None = None, *,
                 initial_pose=(0.0, 0.0, 0.0), prior: OccupancyGrid | None = None,
                 submit: Callable[..., Any] | None = None) -> None:
        """``prior``: the front end starts on this map (redeployed, as HectorSLAM);
        ``submit(fn, *args)`` → a future (``done()``, ``result()``): where the back end's
        optimisation runs (an executor's ``submit``, e.g. a one-worker thread pool);
        None = here, inside :meth:`update` (off-line, headless: deterministic)."""
        self.cfg = cfg if cfg is not None else SlamConfig()
        self.gcfg = (graph if graph is not None else GraphConfig()).check()
        p0 = np.asarray(initial_pose, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(p0)):
            raise ValueError(f"initial pose must be finite, got {initial_pose!r}")
        p0[2] = ssa(p0[2])
        self._sub_cfg = dataclasses.replace(self.cfg, size_m=float(self.gcfg.submap_size_m))
        self._prior = prior
        self.submit = submit
        self._job: tuple[GraphSnapshot, Any, int] | None = None
        self.fe = HectorSLAM(self.cfg, initial_pose=p0, prior=prior)
        self._fe_last = p0.copy()
        self.poses: list[np.ndarray] = []
        self.times: list[float | None] = []
        self._angles: list[np.ndarray] = []
        self._ranges: list[np.ndarray] = []
        self._pts: list[tuple[np.ndarray, np.ndarray]] = []
        self.matched: list[bool] = []
        self.scores: list[float] = []
        self._edges: list[tuple[int, int]] = []
        self._meas: list[np.ndarray] = []
        self._sig: list[np.ndarray] = []
        self._robust: list[bool] = []
        self._submap_centres: list[np.ndarray] = []
        self._submap_ratio: list[float] = []
        """Each submap's best :func:`constraint_ratio` over its scans (``loop_min_constraint``
        on: a submap of a stretch of side wall is no loop candidate either)."""
        self._cache: OrderedDict[int, HectorSLAM] = OrderedDict()
        self._path_since_closure = 0.0
        self._pending: list[tuple[LoopClosure, np.ndarray]] = []
        self._dirty = False
        self._last_opt = 0
        self._last_closure: int | None = None
        self._added: list[LoopClosure] = []
        self.stats = GraphStats()

    # ------------------------------------------------------------------ properties
    @property
    def n_nodes(self) -> int:
        return len(self.poses)

    @property
    def has_prior(self) -> bool:
        return self.fe.has_prior

    @property
    def scans(self) -> int:
        return int(self.fe.scans)

    @property
    def map_updates(self) -> int:
        return int(self.fe.map_updates)

    @property
    def busy(self) -> bool:
        """A back-end job is running (submitted, its result not taken yet)."""
        return self._job is not None

    @property
    def pose(self) -> np.ndarray:
        """The graph's estimate of the latest scan's pose (a copy)."""
        return self.poses[-1].copy() if self.poses else self._fe_last.copy()

    def trajectory(self) -> np.ndarray:
        return np.array(self.poses).reshape(-1, 3)

    # ------------------------------------------------------------------ update
    def update(self, angles: np.ndarray, ranges: np.ndarray, t: float | None = None,
               guess: np.ndarray | None = None) -> SlamResult:
        """One scan: front-end match (``guess``: as :meth:`HectorSLAM.update`), odometry
        edge, submap bookkeeping, loop closure and (after an accepted closure) optimisation
        — here, or handed to ``submit`` and taken at the first scan after it finished.
        Returns the front end's result with the pose replaced by the graph's estimate."""
        g = self.gcfg
        self.collect()
        a = np.array(angles, dtype=np.float64).ravel()  # copies: the graph keeps them
        r = np.array(ranges, dtype=np.float64).ravel()
        if self._angles and self._angles[-1].shape == a.shape and np.array_equal(self._angles[-1], a):
            a = self._angles[-1]  # a LIDAR's beams are the same every revolution: one array
        k = self.n_nodes
        if guess is not None and k > 0:
            # the guess is in the graph's frame; the front end's frame differs by what the
            # optimisations moved since its last re-anchoring
            guess = compose(self._fe_last, between(self.poses[-1], np.asarray(guess, float)))
        res = self.fe.update(a, r, t, guess=guess)
        if k == 0:
            # where the front end put the first scan: the initial pose on an empty map, the
            # match on a prior map
            pose = res.pose.copy() if res.matched else self._fe_last.copy()
        else:
            rel = self._motion(res)
            pose = compose(self.poses[-1], rel)
            step = math.hypot(rel[0], rel[1])
            if res.matched:
                st = g.odom_sigma_m + g.odom_sigma_per_m * step
                sr = g.odom_sigma_rad + g.odom_sigma_per_rad * abs(rel[2])
                sig = np.array([st, st, sr])
                if g.odom_covariance_scale > 0.0:
                    # the match's covariance in the previous body frame: a corridor's
                    # unconstrained direction gets a large σ, so a closure can stretch it
                    c, s_ = math.cos(self._fe_last[2]), math.sin(self._fe_last[2])
                    R = np.array([[c, s_], [-s_, c]])
                    cb = R @ res.covariance[:2, :2] @ R.T
                    fe_sig = g.odom_covariance_scale * np.sqrt(np.maximum(
                        [cb[0, 0], cb[1, 1], res.covariance[2, 2]], 0.0))
                    sig = np.minimum(np.maximum(sig, fe_sig), [g.lost_sigma_m, g.lost_sigma_m, 0.5])
            else:
                sig = np.array([g.lost_sigma_m, g.lost_sigma_m, 0.5])
            self._add_edge(k - 1, k, rel, sig, False)
            self._path_since_closure += step
        self._fe_last = res.pose.copy()
        self.poses.append(pose)
        self.times.append(None if t is None else float(t))
        self._angles.append(a)
        self._ranges.append(r)
        sx, sy, _ok = scan_points(a, r, self.cfg.range_min_m, self.cfg.range_max_m)
        self._pts.append((sx, sy))
        self.matched.append(bool(res.matched))
        self.scores.append(float(res.score))
        n = k + 1
        if n % g.submap_scans == 0:
            idx = np.arange(n - g.submap_scans, n)
            self._submap_centres.append(np.mean(np.array(self.poses)[idx, :2], axis=0))
            self._submap_ratio.append(max(constraint_ratio(*self._pts[j]) for j in idx)
                                      if g.loop_min_constraint > 0.0 else 1.0)
        closed = False
        if k > 0 and k % g.loop_every == 0:
            closed = self._try_loop(k)
        if closed:
            self._dirty = True
        if self._dirty and n - self._last_opt >= g.optimise_every and self._job is None:
            if self.submit is None:
                self.optimise()
            else:
                self._start_job()
        elif g.local_map_scans > 0 and n % g.submap_scans == 0:
            self._rebuild_local()
        return dataclasses.replace(res, pose=self.poses[-1].copy())

    def _motion(self, res: SlamResult) -> np.ndarray:
        """The front end's motion since the last scan, in the last scan's frame (the
        odometry measurement; a simulation may corrupt it here to inject drift)."""
        return between(self._fe_last, res.pose)

    def _add_edge(self, i: int, j: int, z: np.ndarray, sig: np.ndarray, robust: bool) -> None:
        self._edges.append((i, j))
        self._meas.append(np.asarray(z, dtype=np.float64).copy())
        self._sig.append(np.asarray(sig, dtype=np.float64).copy())
        self._robust.append(bool(robust))

    # ------------------------------------------------------------------ maps
    def _rebuild_local(self) -> None:
        """Front end's map := the last ``local_map_scans`` scans at their graph poses; the
        front end is re-anchored at the latest node (velocity kept)."""
        n = self.n_nodes
        lo = max(0, n - int(self.gcfg.local_map_scans)) if self.gcfg.local_map_scans else 0
        self._adopt(map_of(self.cfg, self.poses[-1], self.poses, self._angles, self._ranges,
                           self.matched, self._prior, first=lo))

    def _adopt(self, fe: HectorSLAM) -> None:
        """``fe`` becomes the front end, re-anchored at the latest node, velocity kept."""
        n = self.n_nodes
        prev = (self.poses[-2], self.times[-2]) if n >= 2 else None
        fe.reset_pose(self.poses[-1], t=self.times[-1], previous=prev)
        fe.scans = self.fe.scans
        fe.map_updates = self.fe.map_updates
        self.fe = fe
        self._fe_last = self.poses[-1].copy()
        self.stats.rebuilds += 1

    def _submap(self, s: int) -> HectorSLAM:
        hs = self._cache.get(s)
        if hs is not None:
            self._cache.move_to_end(s)
            return hs
        g = self.gcfg
        lo = s * g.submap_scans
        hs = map_of(self._sub_cfg, self.poses[lo], self.poses, self._angles, self._ranges,
                    self.matched, first=lo, count=lo + g.submap_scans)
        self._cache[s] = hs
        while len(self._cache) > g.submap_cache:
            self._cache.popitem(last=False)
        return hs

    def global_map(self, cfg: SlamConfig | None = None) -> HectorSLAM:
        """Every scan ray-traced at its optimised pose into one map (``cfg`` default: the
        front end's; the grid is centred on the first pose)."""
        return map_of(cfg if cfg is not None else self.cfg,
                      self.poses[0] if self.poses else self._fe_last,
                      self.poses, self._angles, self._ranges, self.matched)

    # ------------------------------------------------------------------ loop closure
    def _stack(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Points of scan k and the ``loop_stack - 1`` before it, in scan k's frame."""
        xs, ys = [self._pts[k][0]], [self._pts[k][1]]
        for j in range(max(0, k - int(self.gcfg.loop_stack) + 1), k):
            if not self.matched[j]:
                continue
            rel = between(self.poses[k], self.poses[j])
            c, s = math.cos(rel[2]), math.sin(rel[2])
            px, py = self._pts[j]
            xs.append(rel[0] + c * px - s * py)
            ys.append(rel[1] + s * px + c * py)
        return np.concatenate(xs), np.concatenate(ys)

    def _try_loop(self, k: int) -> bool:
        g = self.gcfg
        if not self.matched[k] or not self._submap_centres:
            return False
        if self._last_closure is not None and k - self._last_closure < g.loop_pause_scans:
            return False
        drift = g.loop_growth * self._path_since_closure
        radius = g.loop_radius_m + drift
        last_ok = (k - int(g.loop_min_age_scans)) // g.submap_scans  # submaps ending before
        ns = min(len(self._submap_centres), max(0, last_ok))
        if ns == 0:
            return False
        cen = np.array(self._submap_centres[:ns])
        d = np.hypot(cen[:, 0] - self.poses[k][0], cen[:, 1] - self.poses[k][1])
        order = [int(s) for s in np.argsort(d) if d[s] <= radius
                 and self._submap_ratio[s] >= g.loop_min_constraint][: int(g.loop_candidates)]
        if not order:
            return False
        if g.loop_min_constraint > 0.0:
            ratio = constraint_ratio(*self._pts[k])
            if ratio < g.loop_min_constraint:
                self.stats.rejected_degenerate += 1
                return False
        sx, sy = self._stack(k)
        win = min(g.loop_search_radius_m + drift, g.loop_search_max_m)
        accepted = False
        for s in order:
            hs = self._submap(s)
            self.stats.candidates += 1
            pose, score, contra = hs.match_points(sx, sy, self.poses[k], win,
                                                  g.loop_search_angle_rad)
            self.stats.trials.append((k, s, score, contra))
            if score < g.loop_min_score:
                self.stats.rejected_score += 1
                continue
            if contra > g.loop_max_contradiction:
                self.stats.rejected_contradiction += 1
                continue
            anchor = s * g.submap_scans
            z = between(self.poses[anchor], pose)
            hyp = LoopClosure(s, anchor, k, z, score, contra)
            if self._confirm(hyp, pose):
                accepted = True
        return accepted

    def _confirm(self, hyp: LoopClosure, at: np.ndarray) -> bool:
        """Pairwise consistency: a verified match becomes a loop edge only once another
        verified match within ``loop_confirm_scans`` (a different scan, or submap) implies
        the same correction of the latest pose (within ``loop_confirm_m`` /
        ``loop_confirm_rad``); then both are added.  A single wrong match in a
        self-similar corridor is not enough to bend the graph."""
        g = self.gcfg
        k = hyp.node
        keep = []
        confirmed = []
        for old, old_at in self._pending:
            if k - old.node > g.loop_confirm_scans:
                continue
            keep.append((old, old_at))
            # where the old match puts node k, carried along the odometry chain
            pred = compose(old_at, between(self.poses[old.node], self.poses[k]))
            if (math.hypot(pred[0] - at[0], pred[1] - at[1]) <= g.loop_confirm_m
                    and abs(ssa(pred[2] - at[2])) <= g.loop_confirm_rad
                    and (old.node != k or old.submap != hyp.submap)):
                confirmed.append(old)
        self._pending = keep + [(hyp, at.copy())]
        if not confirmed:
            return False
        self._last_closure = k
        sig = np.array([g.loop_sigma_m, g.loop_sigma_m, g.loop_sigma_rad])
        for h in confirmed + [hyp]:
            if any(h is e for e in self._added):
                continue
            self._add_edge(h.anchor, h.node, h.measurement, sig, True)
            self._added.append(h)
            self.stats.accepted += 1
            self.stats.loops.append(h)
        return True

    # ------------------------------------------------------------------ optimisation
    def snapshot(self) -> GraphSnapshot:
        """An immutable copy of the graph for :func:`optimise_snapshot` (cheap: arrays)."""
        return GraphSnapshot(
            poses=np.array(self.poses).reshape(-1, 3),
            edges=np.array(self._edges, dtype=np.int64).reshape(-1, 2),
            measurements=np.array(self._meas).reshape(-1, 3),
            sigmas=np.array(self._sig).reshape(-1, 3),
            robust=np.array(self._robust, dtype=bool),
            robust_k=float(self.gcfg.robust_k))

    def apply(self, snap: GraphSnapshot, optimised: np.ndarray,
              front_end: HectorSLAM | None = None) -> None:
        """Take the poses :func:`optimise_snapshot` returned for ``snap``.

        Nodes added after the snapshot move rigidly with the snapshot's last node; the
        submap cache is dropped and, after a large correction, the front end re-anchored
        on a map rebuilt at the new poses (``front_end``: that map built already, by
        :func:`backend_job`; the scans that came meanwhile are added to it here)."""
        m = snap.poses.shape[0]
        if optimised.shape != (m, 3):
            raise ValueError(f"optimised poses must be ({m}, 3), got {optimised.shape}")
        if m == 0:
            return
        big = moved_far(snap.poses, optimised, self.gcfg.rebuild_m, self.gcfg.rebuild_rad)
        for i in range(m):
            self.poses[i] = np.array([optimised[i, 0], optimised[i, 1], ssa(optimised[i, 2])])
        corr_old, corr_new = snap.poses[-1], self.poses[m - 1]
        for j in range(m, self.n_nodes):
            self.poses[j] = compose(corr_new, between(corr_old, self.poses[j]))
        g = self.gcfg
        for s in range(len(self._submap_centres)):
            idx = np.arange(s * g.submap_scans, (s + 1) * g.submap_scans)
            self._submap_centres[s] = np.mean(np.array(self.poses)[idx, :2], axis=0)
        self._cache.clear()
        self._path_since_closure = 0.0
        self._pending = []
        # a loop edge accepted while a back-end job ran is not in its snapshot
        self._dirty = any(self._robust[snap.edges.shape[0]:])
        self._last_opt = self.n_nodes
        self.stats.optimisations += 1
        if front_end is not None and big and self.gcfg.local_map_scans == 0:
            self._swap_front_end(front_end, m)
        elif big or self.gcfg.local_map_scans > 0:
            self._rebuild_local()

    def _swap_front_end(self, fe: HectorSLAM, m: int) -> None:
        """``fe`` (the first ``m`` scans at their optimised poses) becomes the front end:
        the scans after them are added at their moved poses, then it is re-anchored at
        the latest node, velocity kept."""
        for j in range(m, self.n_nodes):
            if self.matched[j]:
                fe.insert(self.poses[j], self._angles[j], self._ranges[j])
        self._adopt(fe)

    def _start_job(self) -> None:
        snap = self.snapshot()
        scans = (list(self._angles), list(self._ranges), list(self.matched))
        fut = self.submit(backend_job, snap, self.cfg, self._prior, scans,
                          float(self.gcfg.rebuild_m), float(self.gcfg.rebuild_rad))
        self._job = (snap, fut, self.n_nodes)
        self.stats.background_jobs += 1

    def collect(self, wait: bool = False) -> bool:
        """Take a finished back-end job's result (``wait``: block until it is finished —
        the end of a run, never the loop); True when one was applied."""
        job = self._job
        if job is None:
            return False
        snap, fut, n_at = job
        if not (wait or fut.done()):
            return False
        self._job = None
        try:
            out: JobResult = fut.result()
        except Exception as e:  # noqa: BLE001 - the graph goes on without this result
            self.stats.job_errors.append(f"{type(e).__name__}: {e}")
            return False
        self.stats.job_ms.append(float(out.ms))
        self.stats.job_lag_scans.append(self.n_nodes - n_at)
        self.apply(snap, out.poses, front_end=out.front_end)
        return True

    def optimise(self) -> None:
        """Snapshot, optimise and apply, on this thread (the off-line runner)."""
        if self.n_nodes < 2:
            return
        snap = self.snapshot()
        self.apply(snap, optimise_snapshot(snap))

    def loop_residuals(self) -> np.ndarray:
        """Whitened residual norm of every loop edge at the current poses (a closure the
        optimiser overruled has a large one)."""
        out = []
        for (i, j), z, sg, rb in zip(self._edges, self._meas, self._sig, self._robust):
            if not rb:
                continue
            e = between(z, between(self.poses[i], self.poses[j]))
            out.append(float(np.linalg.norm(e / sg)))
        return np.array(out)
