"""``usv-console slam LOG``: run the Hector-style SLAM over a recorded laser log off-line.

Reads a CARMEN text log (``.log`` or ``.log.gz``, :mod:`console.logs.carmen`), feeds every
FLASER scan to :class:`console.gnc.slam.HectorSLAM` (no odometry: the scan stream alone,
with its time stamps for the constant-velocity prediction), and writes

* the map of the finest level as ROS map_server YAML + PGM (``--map-out PREFIX``);
* the pose track, one row per scan: ``t,x,y,psi`` (``--poses-out FILE.csv``);
* a JSON report (``--report FILE.json``, else printed): ``scans``, ``ms_per_scan``
  {p50, p99}, ``wall_s``, ``log_duration_s``, ``speedup`` (log duration / wall) and, when
  the log carries reference poses (the corrected logs' FLASER x y theta), ``ate_m``
  {rms, max} and ``rot_err_deg`` {rms} after a rigid alignment of the estimated track to
  the reference (:mod:`console.gnc.trajectory`).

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

__all__ = ["LOG_DEFAULTS", "log_config", "run_log", "OfflineResult", "write_poses_csv",
           "add_parser", "main", "bench_update_ms"]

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
            progress: Callable[[int], None] | None = None) -> OfflineResult:
    """Run the SLAM over a log; raises CarmenError / ValueError on bad input."""
    from console.gnc.slam import HectorSLAM, warmup
    from console.gnc.trajectory import ate
    from console.logs.carmen import read_carmen

    if fmt != "carmen":
        raise ValueError(f"unknown log format {fmt!r} (known: carmen)")
    cfg = cfg if cfg is not None else log_config()
    warmup()  # compile (or load) the kernels before the clock starts
    t_start = time.perf_counter()
    log = read_carmen(path, max_scans=max_scans)
    angles = log.angles()
    ref = log.reference()
    init = ref[0] if use_reference else np.zeros(3)
    slam = HectorSLAM(cfg, initial_pose=init)
    n = len(log)
    poses = np.empty((n, 3))
    times = log.times()
    dt_ms = np.empty(n)
    matched = searched = 0
    t_loop = time.perf_counter()
    for k, sc in enumerate(log.scans):
        t0 = time.perf_counter()
        res = slam.update(angles, sc.ranges, sc.t)
        dt_ms[k] = (time.perf_counter() - t0) * 1e3
        poses[k] = res.pose
        matched += bool(res.matched)
        searched += bool(res.searched)
        if progress is not None:
            progress(k + 1)
    slam_s = time.perf_counter() - t_loop
    wall = time.perf_counter() - t_start
    dur = log.duration_s
    report: dict[str, Any] = {
        "log": str(path),
        "format": fmt,
        "scans": n,
        "beams": int(angles.shape[0]),
        "matched": matched,
        "rejected": n - matched,
        "searched": searched,
        "map_updates": slam.map_updates,
        "ms_per_scan": {"p50": round(float(np.percentile(dt_ms, 50)), 3),
                        "p99": round(float(np.percentile(dt_ms, 99)), 3),
                        "max": round(float(dt_ms.max()), 3)},
        "slam_s": round(slam_s, 3),
        "wall_s": round(wall, 3),
        "log_duration_s": round(dur, 3),
        "speedup": round(dur / wall, 1) if wall > 0 else None,
    }
    if use_reference and n >= 2:
        a = ate(poses, ref)
        d = a.to_dict()
        report["reference"] = "FLASER x y theta of the log (corrected logs: GMapping's poses)"
        report["ate_m"] = d["ate_m"]
        report["rot_err_deg"] = d["rot_err_deg"]
        report["alignment"] = d["alignment"]
    report["config"] = dataclasses.asdict(cfg)  # the SLAM section only: no secret in it
    return OfflineResult(times=times, poses=poses, reference=ref if use_reference else None,
                         report=report, slam=slam)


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
        description="Run the scan-matching SLAM over a laser log off-line (no odometry) and "
                    "write the map, the pose track and a JSON report.")
    s.add_argument("log", help="CARMEN text log (.log or .log.gz)")
    s.add_argument("--format", choices=["carmen"], default="carmen", help="log format")
    s.add_argument("--map-out", required=True, metavar="PREFIX",
                   help="write PREFIX.yaml + PREFIX.pgm (ROS map_server)")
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
        bar = _Progress(f"slam {Path(args.log).name}", total or 0)
        res = run_log(args.log, cfg, fmt=args.format, max_scans=args.max_scans,
                      use_reference=not args.no_reference, progress=bar)
        bar.close()
        yml, _pgm = res.slam.map_grid(0).save(args.map_out)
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
