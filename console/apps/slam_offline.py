"""``usv-console slam LOG``: run the SLAM over a recorded laser log off-line.

Reads a CARMEN text log (``.log`` or ``.log.gz``, :mod:`console.logs.carmen`), feeds every
FLASER scan (no odometry: the scan stream alone, with its time stamps for the
constant-velocity prediction) to the pose-graph SLAM of :mod:`console.gnc.slam_graph`
(Hector front end + loop closure + GTSAM; ``--backend hector``: the front end alone;
``--backend corr``: the correlative front end of :mod:`console.gnc.slam_corr`), and
writes

* the map of the finest level as ROS map_server YAML + PGM (``--map-out PREFIX``), rebuilt
  from every scan at its optimised pose, and a PNG preview with the track
  (``PREFIX.png`` or ``--png FILE``; written with zlib, no plotting library needed);
* the pose track, one row per scan: ``t,x,y,psi`` (``--poses-out FILE.csv``);
* a JSON report (``--report FILE.json``, else printed): ``scans``, ``ms_per_scan``
  {p50, p99}, ``wall_s``, ``log_duration_s``, ``speedup`` (log duration / wall),
  ``match_score`` (per-scan front-end score figures), ``loop_closures`` (candidates
  verified, accepted, rejected, overruled by the optimiser), ``quality`` {reliable,
  reasons}, for corr ``corr_quality`` (:meth:`~console.gnc.slam_corr.CorrelativeSLAM.quality_figures`:
  the longest stretch of track under no loop closure, ambiguity and branch figures) and,
  when the log carries reference poses (the corrected logs' FLASER x y theta), ``ate_m``
  {rms, max} and ``rot_err_deg`` {rms} after a rigid alignment of the estimated track to
  the reference (:mod:`console.gnc.trajectory`).

When the figures say the run is unreliable (:func:`quality`; docs/slam.md, "Quality
warning" and "Session 13": for corr, more than :data:`UNCLOSED_PATH_M` of track under no
loop closure) a ``WARNING`` line goes to stderr; the exit status stays 0.

The SLAM starts at the log's first pose (so map and track are in the log's frame; the
alignment still removes any residual offset) and from :data:`LOG_DEFAULTS`, the settings
for logs whose scans lie far apart; ``--config FILE`` ([slam] table) overrides them.

:func:`bench_update_ms` is the figure ``usv-console bench`` reports as ``slam_update_ms``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from console.config import Config, ConfigError, SlamConfig, load_config
from console.gnc.grid import MapError

__all__ = ["LOG_DEFAULTS", "DEFAULT_BACKEND", "BACKENDS", "log_config", "run_log", "OfflineResult",
           "write_poses_csv", "write_png", "map_preview", "quality", "add_parser", "main",
           "bench_update_ms", "UNCLOSED_PATH_M"]

DEFAULT_BACKEND = "corr"
"""Back end of ``usv-console slam`` (docs/slam.md, "Correlative back end"; session 12: the
one setting that meets ATE <= 0.3 m on both CARMEN logs, where ``graph`` gave 5.2 m on ACES)."""
BACKENDS = ("graph", "hector", "corr")
"""graph: Hector front end + pose graph (:mod:`console.gnc.slam_graph`); hector: the front
end alone; corr: the correlative likelihood-field front end + its pose graph
(:mod:`console.gnc.slam_corr`)."""

LOG_DEFAULTS: dict[str, Any] = {
    "search_mode": "always",
    "search_radius_m": 1.2,
    "search_angle_rad": 0.7,
    "search_candidates": 8,
    "max_jump_m": 2.0,
    "max_jump_rad": 1.0,
    "range_min_m": 1.0,
    "rank_contradiction_slack": 0.02,
    "size_m": 100.0,
}
"""SlamConfig overrides for the Radish/CARMEN logs (docs/slam.md, "Off-line runs").

The corrected logs keep one scan per ~0.7 m / ~20° of motion (GMapping's update
thresholds), far beyond what Gauss-Newton alone converges from: every scan gets the
correlative pre-search over ±1.2 m × ±0.7 rad (the largest step in the Intel log is
1.15 m / 0.62 rad).  Returns nearer than 1 m are dropped: in the Intel log people walk
next to the robot, and a person who keeps pace matches "no motion" perfectly."""


def log_config(config_path: str | Path | None = None) -> SlamConfig:
    """:data:`LOG_DEFAULTS` on top of the SlamConfig defaults, then ``[slam]`` of a TOML file."""
    base = Config(slam=dataclasses.replace(SlamConfig(), **LOG_DEFAULTS))
    if config_path is None:
        return base.slam
    return load_config(config_path, base=base).slam


# ======================================================================================
# running a log
# ======================================================================================
@dataclass
class OfflineResult:
    times: np.ndarray
    """(N,) scan times [s]."""
    poses: np.ndarray
    """(N, 3) estimated pose per scan [x, y, ψ]."""
    reference: np.ndarray | None
    """(N, 3) the log's poses, or None."""
    report: dict[str, Any]
    slam: Any
    """The HectorSLAM instance at the end of the run (its map)."""


class _Progress:
    """A one-line progress bar on a terminal (stderr); silent when it is not a TTY."""

    def __init__(self, label: str, total: int, stream=None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)()) and total > 0
        self.label = label
        self.total = total
        self._last = -1

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        pct = int(100 * done / self.total)
        if pct == self._last:
            return
        self._last = pct
        n = pct // 4
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (25 - n)}] {done}/{self.total} scans")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._last >= 0:
            self.stream.write("\r" + " " * (len(self.label) + 60) + "\r")
            self.stream.flush()


def run_log(path: str | Path, cfg: SlamConfig | None = None, *, fmt: str = "carmen",
            max_scans: int | None = None, use_reference: bool = True,
            progress: Callable[[int], None] | None = None, backend: str | None = None,
            graph: Any = None, first_scan: int = 0, reverse: bool = False,
            corr: Any = None) -> OfflineResult:
    """Run the SLAM over a log; raises CarmenError / ValueError on bad input.

    ``backend``: "corr" (:data:`DEFAULT_BACKEND`: correlative likelihood-field front end +
    its own pose graph, :mod:`console.gnc.slam_corr`; ``cfg`` then only shapes the saved
    map, ``corr`` is its :class:`~console.gnc.slam_corr.CorrConfig`), "graph" (Hector front
    end + pose graph with loop closure, :mod:`console.gnc.slam_graph`) or "hector" (the
    front end alone on one global map).  ``graph``: a
    :class:`~console.gnc.slam_graph.GraphConfig` (default: its defaults).  ``first_scan`` / ``reverse``: run on the scans from that index on / in
    reverse order (the generalisation checks of docs/slam.md); ``max_scans`` counts from
    the start of the file.
    """
    from console.gnc.slam import HectorSLAM, warmup
    from console.gnc.trajectory import ate
    from console.logs.carmen import read_carmen

    if fmt != "carmen":
        raise ValueError(f"unknown log format {fmt!r} (known: carmen)")
    backend = DEFAULT_BACKEND if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (known: {', '.join(BACKENDS)})")
    if backend == "graph" or (backend == "corr" and (corr is None or corr.loop_closure)):
        try:
            import gtsam  # noqa: F401
        except ImportError:
            raise ValueError("the graph back end needs gtsam (pip install 'usv-console[slam]'); "
                             "or run with --backend hector") from None
    cfg = cfg if cfg is not None else log_config()
    warmup()  # compile (or load) the kernels before the clock starts
    if backend == "corr":
        from console.gnc.slam_corr import warmup as corr_warmup

        corr_warmup()
    t_start = time.perf_counter()
    log = read_carmen(path, max_scans=max_scans)
    scans = log.scans[int(first_scan):]
    if reverse:
        scans = scans[::-1]
    if len(scans) < 2:
        raise ValueError(f"{path}: fewer than 2 scans to run on (first scan {first_scan})")
    angles = log.angles()
    ref = np.array([sc.pose for sc in scans]).reshape(-1, 3)
    times = np.array([sc.t for sc in scans], dtype=np.float64)
    if reverse:
        times = -times  # time runs forward for the constant-velocity prediction
    init = ref[0] if use_reference else np.zeros(3)
    if backend == "graph":
        from console.gnc.slam_graph import GraphSLAM

        slam: Any = GraphSLAM(cfg, graph, initial_pose=init)
    elif backend == "corr":
        from console.gnc.slam_corr import CorrelativeSLAM

        slam = CorrelativeSLAM(corr, initial_pose=init, map_cfg=cfg)
    else:
        slam = HectorSLAM(cfg, initial_pose=init)
    n = len(scans)
    poses = np.empty((n, 3))
    dt_ms = np.empty(n)
    scores = np.empty(n)
    matched = searched = 0
    t_loop = time.perf_counter()
    for k, sc in enumerate(scans):
        t0 = time.perf_counter()
        res = slam.update(angles, sc.ranges, times[k])
        dt_ms[k] = (time.perf_counter() - t0) * 1e3
        poses[k] = res.pose
        scores[k] = res.score
        matched += bool(res.matched)
        searched += bool(res.searched)
        if progress is not None:
            progress(k + 1)
    if backend in ("graph", "corr"):
        t0 = time.perf_counter()
        slam.optimise()
        dt_ms[-1] += (time.perf_counter() - t0) * 1e3
        poses = slam.trajectory()
        map_slam = slam.global_map()
    else:
        map_slam = slam
    slam_s = time.perf_counter() - t_loop
    wall = time.perf_counter() - t_start
    dur = float(abs(times[-1] - times[0]))
    report: dict[str, Any] = {
        "log": str(path),
        "format": fmt,
        "backend": backend,
        "scans": n,
        "first_scan": int(first_scan),
        "reverse": bool(reverse),
        "beams": int(angles.shape[0]),
        "matched": matched,
        "rejected": n - matched,
        "searched": searched,
        "map_updates": map_slam.map_updates,
        "ms_per_scan": {"p50": round(float(np.percentile(dt_ms, 50)), 3),
                        "p99": round(float(np.percentile(dt_ms, 99)), 3),
                        "max": round(float(dt_ms.max()), 3)},
        "slam_s": round(slam_s, 3),
        "wall_s": round(wall, 3),
        "log_duration_s": round(dur, 3),
        "speedup": round(dur / wall, 1) if wall > 0 else None,
        "match_score": score_stats(scores[1:]),
    }
    if backend in ("graph", "corr"):
        report["loop_closures"] = loop_report(slam)
    if backend == "corr":
        report["corr_quality"] = slam.quality_figures()
    report["quality"] = quality(report)
    if use_reference and n >= 2:
        a = ate(poses, ref)
        d = a.to_dict()
        report["reference"] = "FLASER x y theta of the log (corrected logs: GMapping's poses)"
        report["ate_m"] = d["ate_m"]
        report["rot_err_deg"] = d["rot_err_deg"]
        report["alignment"] = d["alignment"]
    report["config"] = dataclasses.asdict(cfg)  # the SLAM section only: no secret in it
    if backend == "graph":
        report["graph_config"] = dataclasses.asdict(slam.gcfg)
    elif backend == "corr":
        report["corr_config"] = dataclasses.asdict(slam.cfg)
    return OfflineResult(times=times, poses=poses, reference=ref if use_reference else None,
                         report=report, slam=map_slam)


# ======================================================================================
# quality figures
# ======================================================================================
SCORE_LOW = 0.5
"""A front-end match scoring below this (mean map probability at the endpoints) is "low"."""
UNRELIABLE_LOW_FRACTION = 0.03
"""The run is flagged unreliable when more than this fraction of the scans scored low ..."""
UNRELIABLE_REJECTED_FRACTION = 0.02
"""... or more than this fraction was rejected by the front end ..."""
UNRELIABLE_OVERRULED_FRACTION = 0.25
"""... or the optimiser overruled more than this fraction of the accepted loop closures
(whitened residual above :data:`OVERRULED_SIGMA` after optimisation)."""
OVERRULED_SIGMA = 5.0
UNRELIABLE_LOOP_RATE = 0.1
"""... or fewer than this fraction of at least :data:`LOOP_RATE_MIN_CANDIDATES` verified
loop-closure candidates was accepted (the track came back to mapped places, by its own
estimate, and the map did not agree)."""
LOOP_RATE_MIN_CANDIDATES = 20
UNCLOSED_PATH_M = 15.0
"""corr only (its ``corr_quality`` figures, :meth:`CorrelativeSLAM.quality_figures`): ... or
a stretch of the track longer than this [m] lies under no accepted loop closure (no loop
edge spans it).  Nothing bounds the drift there: corr's open-loop drift is ~1 % of the path
(ACES scans 0-219, no loop: 1.74 m ATE over 153 m), so ~15-30 m use up the 0.3 m goal.
Calibrated on 10 runs (docs/slam.md, "Session 13"): the passes have at most 10.2 m, the
failures at least 18 m."""


def score_stats(scores: np.ndarray) -> dict[str, Any]:
    """Per-scan match-score figures of a run (the first scan, written blind, excluded)."""
    s = np.asarray(scores, dtype=np.float64)
    if s.size == 0:
        return {"n": 0}
    return {"n": int(s.size), "mean": round(float(s.mean()), 4),
            "min": round(float(s.min()), 4),
            "p5": round(float(np.percentile(s, 5)), 4),
            "p50": round(float(np.percentile(s, 50)), 4),
            "low_threshold": SCORE_LOW,
            "low_fraction": round(float(np.mean(s < SCORE_LOW)), 4)}


def loop_report(slam: Any) -> dict[str, Any]:
    """Loop-closure figures of a :class:`~console.gnc.slam_graph.GraphSLAM` run."""
    st = slam.stats
    res = slam.loop_residuals()
    return {"candidates": st.candidates, "accepted": st.accepted,
            "rejected_score": st.rejected_score,
            "rejected_contradiction": st.rejected_contradiction,
            "overruled": int(np.sum(res > OVERRULED_SIGMA)) if res.size else 0,
            "optimisations": st.optimisations,
            "local_map_rebuilds": st.rebuilds}


def quality(report: dict[str, Any]) -> dict[str, Any]:
    """``{"reliable": bool, "reasons": [...]}`` from a run's figures (docs/slam.md)."""
    reasons = []
    ms = report.get("match_score", {})
    if ms.get("n", 0) and ms["low_fraction"] > UNRELIABLE_LOW_FRACTION:
        reasons.append(f"{100 * ms['low_fraction']:.0f}% of the scans matched with a score "
                       f"below {SCORE_LOW} (limit {100 * UNRELIABLE_LOW_FRACTION:.0f}%)")
    n = max(int(report.get("scans", 0)) - 1, 1)
    if report.get("rejected", 0) / n > UNRELIABLE_REJECTED_FRACTION:
        reasons.append(f"{report['rejected']} of {n + 1} scans rejected by the front end "
                       f"(limit {100 * UNRELIABLE_REJECTED_FRACTION:.0f}%)")
    lc = report.get("loop_closures")
    if (lc and lc["candidates"] >= LOOP_RATE_MIN_CANDIDATES
            and lc["accepted"] < UNRELIABLE_LOOP_RATE * lc["candidates"]):
        reasons.append(f"only {lc['accepted']} of {lc['candidates']} loop-closure candidates "
                       f"matched the map (limit {100 * UNRELIABLE_LOOP_RATE:.0f}%)")
    if lc and lc["accepted"] and lc["overruled"] / lc["accepted"] > UNRELIABLE_OVERRULED_FRACTION:
        reasons.append(f"{lc['overruled']} of {lc['accepted']} loop closures contradict the "
                       f"optimised graph (limit {100 * UNRELIABLE_OVERRULED_FRACTION:.0f}%)")
    cq = report.get("corr_quality")
    if cq and cq["unclosed_path_m"] > UNCLOSED_PATH_M:
        reasons.append(f"{cq['unclosed_path_m']:.0f} m of the track lie under no loop closure "
                       f"(limit {UNCLOSED_PATH_M:.0f} m): nothing bounds the drift there")
    return {"reliable": not reasons, "reasons": reasons}


# ======================================================================================
# PNG preview (no dependency: zlib + struct)
# ======================================================================================
def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as an 8-bit RGB PNG (row 0 at the top)."""
    import struct
    import zlib

    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise ValueError(f"write_png needs an (H, W, 3) image, got {img.shape}")
    h, w = img.shape[:2]
    raw = np.concatenate([np.zeros((h, 1), dtype=np.uint8), img.reshape(h, w * 3)], axis=1)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)))
        f.write(chunk(b"IEND", b""))
    return p


def map_preview(grid: Any, poses: np.ndarray | None = None, crop: bool = True) -> np.ndarray:
    """(H, W, 3) preview of an occupancy grid: occupied black, free white, unknown grey,
    the pose track red; cropped to the known part (plus a margin)."""
    d = np.asarray(grid.data)
    img = np.full(d.shape + (3,), 205, dtype=np.uint8)
    img[(d >= 0) & (d <= 50)] = 254
    img[d > 50] = 0
    if poses is not None and len(poses):
        ij = np.floor((np.asarray(poses)[:, :2] - np.asarray(grid.origin)) / grid.resolution)
        ij = ij.astype(np.int64)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < d.shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < d.shape[1])
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ii = np.clip(ij[ok, 0] + di, 0, d.shape[0] - 1)
                jj = np.clip(ij[ok, 1] + dj, 0, d.shape[1] - 1)
                img[ii, jj] = (220, 30, 30)
    if crop:
        known = np.argwhere(d >= 0)
        if known.size:
            m = 20
            i0, j0 = np.maximum(known.min(axis=0) - m, 0)
            i1, j1 = np.minimum(known.max(axis=0) + m + 1, d.shape)
            img = img[i0:i1, j0:j1]
    return np.ascontiguousarray(np.flipud(img.transpose(1, 0, 2)))  # row 0 = largest y


def write_poses_csv(path: str | Path, times: np.ndarray, poses: np.ndarray) -> Path:
    """One row per scan: ``t,x,y,psi`` [s, m, m, rad]."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w", encoding="utf-8", newline="\n") as f:
        f.write("t,x,y,psi\n")
        for t, (x, y, psi) in zip(times, poses):
            f.write(f"{t:.6f},{x:.6f},{y:.6f},{psi:.6f}\n")
    return p


# ======================================================================================
# command line
# ======================================================================================
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``slam`` subcommand to an argparse sub-parser collection."""
    s = subparsers.add_parser(
        "slam", help="run the Hector-style SLAM over a recorded laser log (CARMEN)",
        description="Run the scan-matching SLAM with loop closure over a laser log off-line "
                    "(no odometry) and write the map (+ PNG preview), the pose track and a "
                    "JSON report; a WARNING line on stderr when the match scores say the "
                    "result is unreliable.")
    s.add_argument("log", help="CARMEN text log (.log or .log.gz)")
    s.add_argument("--format", choices=["carmen"], default="carmen", help="log format")
    s.add_argument("--map-out", required=True, metavar="PREFIX",
                   help="write PREFIX.yaml + PREFIX.pgm (ROS map_server) and PREFIX.png")
    s.add_argument("--poses-out", required=True, metavar="FILE.csv",
                   help="write the pose track, one row per scan: t,x,y,psi")
    s.add_argument("--report", metavar="FILE.json", help="write the JSON report here "
                   "(default: print it)")
    s.add_argument("--config", metavar="FILE", help="TOML configuration; its [slam] table "
                   "overrides the log defaults")
    s.add_argument("--max-scans", type=int, default=None, metavar="N",
                   help="process only the first N scans")
    s.add_argument("--no-reference", action="store_true",
                   help="the log's poses are not a reference (raw odometry): start at 0 and "
                        "report no ATE")
    s.add_argument("--backend", choices=list(BACKENDS), default=DEFAULT_BACKEND,
                   help="graph: Hector front end + pose graph with loop closure (GTSAM); "
                        "hector: the front end alone on one map; corr: correlative "
                        "likelihood-field front end + pose graph (default: %(default)s)")
    s.add_argument("--png", metavar="FILE.png", help="write the map preview here "
                   "(default: PREFIX.png)")
    s.add_argument("--first-scan", type=int, default=0, metavar="K",
                   help="start at scan K (0-based) of the log")
    s.add_argument("--reverse", action="store_true", help="run the scans in reverse order")
    s.set_defaults(func=main)
    return s


def _fail(msg: str) -> int:
    print(f"usv-console: error: {msg}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    """Run ``usv-console slam``; 0 on success, 2 with a one-line message on bad input."""
    from console.logs.carmen import CarmenError

    if args.max_scans is not None and args.max_scans < 2:
        return _fail("--max-scans must be >= 2")
    if args.first_scan < 0:
        return _fail("--first-scan must be >= 0")
    try:
        cfg = log_config(args.config)
    except ConfigError as e:
        return _fail(str(e))
    bar: _Progress | None = None
    try:
        from console.logs.carmen import iter_flaser

        total = args.max_scans
        if total is None and sys.stderr.isatty():
            total = sum(1 for _ in iter_flaser(args.log))
        if total is not None:
            total = max(total - args.first_scan, 0)
        bar = _Progress(f"slam {Path(args.log).name}", total or 0)
        res = run_log(args.log, cfg, fmt=args.format, max_scans=args.max_scans,
                      use_reference=not args.no_reference, progress=bar,
                      backend=args.backend, first_scan=args.first_scan, reverse=args.reverse)
        bar.close()
        grid = res.slam.map_grid(0)
        yml, _pgm = grid.save(args.map_out)
        png = write_png(args.png or Path(str(args.map_out) + ".png"),
                        map_preview(grid, res.poses))
        csv = write_poses_csv(args.poses_out, res.times, res.poses)
    except (CarmenError, MapError, ValueError) as e:
        if bar is not None:
            bar.close()
        return _fail(str(e))
    except OSError as e:
        if bar is not None:
            bar.close()
        return _fail(f"{getattr(e, 'filename', '') or ''}: {e.strerror or e}".lstrip(": "))
    rep = res.report
    rep["map"] = str(yml)
    rep["png"] = str(png)
    rep["poses"] = str(csv)
    text = json.dumps(rep, indent=2)
    if args.report:
        p = Path(args.report)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text + "\n", encoding="utf-8")
        except OSError as e:
            return _fail(f"cannot write report {p}: {e.strerror or e}")
        ate_txt = ""
        if "ate_m" in rep:
            ate_txt = (f", ATE {rep['ate_m']['rms']} m rms / {rep['ate_m']['max']} m max, "
                       f"heading {rep['rot_err_deg']['rms']}° rms")
        print(f"slam {Path(args.log).name}: {rep['scans']} scans in {rep['wall_s']} s "
              f"(x{rep['speedup']} real time, {rep['ms_per_scan']['p50']} ms/scan){ate_txt} "
              f"-> {p}", file=sys.stderr)
    else:
        print(text)
    if not rep["quality"]["reliable"]:
        print(f"usv-console: WARNING: slam {Path(args.log).name}: the result is unreliable: "
              + "; ".join(rep["quality"]["reasons"]), file=sys.stderr)
    return 0


# ======================================================================================
# benchmark
# ======================================================================================
def bench_update_ms(repeat: int = 300, seed: int = 0) -> float:
    """Median wall time [ms] of one :meth:`HectorSLAM.update` with a 360-beam scan.

    Simulated RPLIDAR scans (sim.lidar, 5 mm noise) along a slow pass through the ``mclab``
    basin (2 cm per scan, heading swaying), default SlamConfig, map updates included as they
    come (every 0.05 m).  Compilation is done before timing.
    """
    from console.config import LidarConfig
    from console.gnc.slam import HectorSLAM, warmup
    from sim.lidar import Lidar
    from console.missions.maps import mclab

    warmup()
    lid = Lidar(LidarConfig(), static=mclab())
    lid.warmup()
    rng = np.random.default_rng(seed)
    n = int(repeat) + 20
    k = np.arange(n)
    truth = np.column_stack([1.0 + 0.02 * k, 1.5 + 0.3 * np.sin(0.01 * k), 0.3 * np.sin(0.02 * k)])
    scans = [lid.read(p, 0.1 * i, rng) for i, p in enumerate(truth)]
    angles = scans[0].angles()  # the same beams every revolution
    slam = HectorSLAM(initial_pose=truth[0])
    ts = []
    for i, scan in enumerate(scans):
        t0 = time.perf_counter()
        slam.update(angles, scan.ranges, 0.1 * i)
        if i >= 20:
            ts.append((time.perf_counter() - t0) * 1e3)
    return round(float(np.median(ts)), 4)


if __name__ == "__main__":  # pragma: no cover
    p = argparse.ArgumentParser(prog="python -m console.apps.slam_offline")
    add_parser(p.add_subparsers(dest="command", required=True))
    a = p.parse_args()
    sys.exit(a.func(a))
