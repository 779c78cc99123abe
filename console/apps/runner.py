"""Headless scenario runs: ``usv-console run SCENARIO`` and the closed-loop tests.

One run = a :class:`sim.backend.SimBackend` in the scenario's world, a
:class:`console.gnc.stack.GNCStack` on the scenario's a-priori map, and the
:class:`console.runtime.loop.GNCLoop` on a simulated clock (or the wall clock with ``realtime``).
The report is the JSON of DESIGN.md §5, plus the navigation figures of issue 4:
``pose_error_m`` ({rms, max} per control tick of the position the controller used against
the simulated truth, over the ticks with a valid estimate), ``source_error_m`` (the same for
each source's raw fresh samples, for comparison), ``source_outages`` ({source: {count,
seconds}} of the fusion switching a source out, from the first fused fix on) and
``failsafe_stops``.  :attr:`RunResult.control_rows` holds a per-control-tick trace of the
navigation (truth, estimate, thrust command, weights, flags).
"""

from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numba
import numpy as np

from console.config import Config
from console.gnc.stack import GNCStack, Mode
from console.runtime.loop import GNCLoop, percentiles
from console.runtime.session import Session
from console.missions.scenario import Scenario

REPORT_VERSION = 1
_F64 = np.dtype(np.float64)


@numba.njit(cache=True)
def _hypot(a: float, b: float) -> float:
    """``float(np.hypot(a, b))`` of two floats: both are the C library's ``hypot`` (numba's
    ``math.hypot`` calls it; CPython's own ``math.hypot`` does not), at a quarter of the cost
    of a ufunc call on Python floats; the runner takes three per control tick."""
    return math.hypot(a, b)


CONTROL_HEADER = ["t", "x", "y", "est_x", "est_y", "f1", "f2", "f3", "w_mocap", "w_slam",
                  "valid", "dead_reckoning", "failsafe"]
"""Columns of :attr:`RunResult.control_rows`: truth x, y; the estimate the controller used
(NaN when invalid); the thrust command the backend holds after the tick; fusion weights;
flags as 0/1 (failsafe = the stack is in Mode.FAILSAFE)."""


@dataclass
class RunResult:
    report: dict[str, Any]
    trace_header: list[str]
    trace_rows: list[list[float]]
    control_header: list[str] = field(default_factory=lambda: list(CONTROL_HEADER))
    control_rows: list[list[float]] = field(default_factory=list)


def _r(x: float, nd: int = 4) -> float | None:
    x = float(x)
    if not np.isfinite(x):
        return None
    return round(x, nd)


def run_scenario(
    scenario: Scenario,
    *,
    seed: int | None = None,
    config: Config | None = None,
    realtime: bool = False,
    progress: Callable[[float, float], None] | None = None,
    record: str | Path | None = None,
) -> RunResult:
    """Run ``scenario`` to its goal, a collision, a dead end or its time limit.

    ``record``: write every stream of the run to this MCAP file (docs/recording.md); its
    directory must exist (:class:`console.recording.writer.RecordingError` before the run starts
    otherwise).  The report then has ``record`` = {path, messages, dropped}.
    """
    cfg = config or scenario.config
    seed = scenario.seed if seed is None else int(seed)
    rec = None
    if record is not None:
        from console.recording.writer import Recorder

        rec = Recorder(record, cfg, run={"scenario": scenario.name, "seed": seed,
                                         "source": str(scenario.source), "scenario_raw": scenario.raw,
                                         "time_limit_s": scenario.time_limit_s})
    session = Session.simulated(scenario, seed=seed, config=cfg, realtime=realtime,
                                virtual_source=virtual_source(scenario))
    backend, stack, loop = session.backend, session.stack, session.loop
    loop.lazy_snapshot = True  # every reader below runs in the loop's thread between ticks

    moving = scenario.moving_obstacles
    header = ["t", "x", "y", "psi", "vx", "vy"]
    for i in range(len(moving)):
        header += [f"obs{i}_x", f"obs{i}_y"]
    rows: list[list[float]] = []
    planned_length: list[float] = []

    def on_guidance(t: float, lp: GNCLoop) -> None:
        eta = backend.state.eta
        v = backend.truth_velocity_world()
        row = [round(t, 4), float(eta[0]), float(eta[1]), float(eta[2]), float(v[0]), float(v[1])]
        for o in moving:
            p = o.position(t)
            row += [float(p[0]), float(p[1])]
        rows.append(row)
        # the route and the tick times the snapshot would hold (the same objects): no
        # snapshot is built for them (the recorder reads the stack too, where it can:
        # Recorder.record_guidance)
        route = stack.route
        if route is not None and not planned_length:
            planned_length.append(route.length_m)
        tt = stack.times
        tick_ms["map_ms"].append(tt.map_ms)
        tick_ms["plan_ms"].append(tt.plan_ms)
        tick_ms["los_ms"].append(tt.los_ms)
        tick_ms["dw_ms"].append(tt.dw_ms)
        if rec is not None:
            rec.record_guidance(t, lp)
        if progress is not None:
            progress(t, scenario.time_limit_s)

    tick_ms: dict[str, list[float]] = {"map_ms": [], "plan_ms": [], "los_ms": [], "dw_ms": []}

    err_sq: list[float] = []
    err_max = [0.0]
    src_err: dict[str, list[float]] = {"mocap": [], "slam": []}
    ctrl_rows: list[list[float]] = []

    hector = cfg.navigation.slam in ("hector", "graph")  # the in-loop SLAM

    def should_stop(t: float) -> bool:
        # called after every control tick: the backend holds the command of this tick
        truth = backend.state.eta
        # The stack as this tick left it. This runs in the loop's thread between ticks, so
        # its state is what the tick's snapshot holds (nav, mode and slam_pose are the same
        # objects/values); reading it here spares building a snapshot per tick
        # (loop.lazy_snapshot).
        nav = stack.nav
        valid = nav is not None and nav.valid
        tx, ty, _ = truth.tolist()  # Python floats: the same values, fewer numpy scalars
        if valid:
            ex, ey, _ = nav.eta.tolist()
            e = _hypot(ex - tx, ey - ty)
            err_sq.append(e * e)
            if e > err_max[0]:
                err_max[0] = e
        else:
            ex = ey = float("nan")
        fr = loop.last_frame
        if fr is not None:
            p = fr.pose
            if fr.pose_new and p is not None:
                p0, p1, p2 = p.tolist()
                if math.isfinite(p0) and math.isfinite(p1) and math.isfinite(p2):
                    src_err["mocap"].append(_hypot(p0 - tx, p1 - ty))
            if hector:
                # the in-loop SLAM's newest pose against the truth at its scan
                slam_pose = stack.slam_pose
                if fr.scan_new and slam_pose is not None and fr.scan_pose is not None:
                    src_err["slam"].append(float(np.hypot(*(slam_pose[:2] - fr.scan_pose[:2]))))
            elif fr.slam_new and fr.slam_pose is not None:
                sp = fr.slam_pose
                if type(sp) is np.ndarray and sp.dtype == _F64 and sp.shape == (3,):
                    s0, s1, _ = sp.tolist()  # arr[:2] - truth[:2]: the same two subtractions
                    src_err["slam"].append(_hypot(s0 - tx, s1 - ty))
                else:
                    src_err["slam"].append(float(np.hypot(*(sp[:2] - truth[:2]))))
        w = getattr(nav, "weights", None) or {}
        f0, f1, f2 = backend.f_cmd.tolist()
        ctrl_rows.append([
            round(t, 4), tx, ty, ex, ey, f0, f1, f2,
            float(w.get("mocap", 0.0)), float(w.get("slam", 0.0)),
            1.0 if valid else 0.0, 1.0 if getattr(nav, "dead_reckoning", False) else 0.0,
            1.0 if stack.mode == Mode.FAILSAFE else 0.0,
        ])
        if rec is not None:
            rec.record_control(t, loop, truth=truth)
        return backend.collided or stack.mode == Mode.REACHED

    rec_summary = None
    if rec is not None:
        rec.start()
    try:
        w0 = time.perf_counter()
        stats = loop.run(scenario.time_limit_s, should_stop=should_stop, on_guidance=on_guidance)
        wall = time.perf_counter() - w0
    finally:
        if rec is not None:
            rec_summary = rec.close()
    t_end = backend.t

    if backend.collided:
        outcome = "collided"
    elif stack.mode == Mode.REACHED:
        outcome = "reached_goal"
    elif stack.mode == Mode.NO_PATH:
        outcome = "no_path"
    elif stack.mode == Mode.FAILSAFE:
        outcome = "failsafe"
    else:
        outcome = "time_limit"
    eta = backend.state.eta
    goal = scenario.goal
    no_path_reason = next((e.message for e in reversed(stack.events) if e.kind == "no_path"), "")
    report: dict[str, Any] = {
        "scenario": scenario.name,
        "profile": stack.config.profile.name,
        "seed": seed,
        "outcome": outcome,
        "reached_goal": outcome == "reached_goal",
        "collided": bool(backend.collided),
        "min_clearance_m": _r(backend.min_clearance_m),
        "min_clearance_at_s": _r(backend.min_clearance_at_s, 3),
        "time_s": _r(t_end, 3),
        "path_length_m": _r(backend.distance_m),
        "planned_path_length_m": _r(planned_length[0]) if planned_length else None,
        "replans": stack.replans,
        "replans_by_trigger": dict(sorted(stack.replans_by_trigger.items())),
        "replan_triggers": [{"t": round(t, 3), "trigger": k, "why": w}
                            for t, k, w in stack.replan_log],
        "loop_ms": stats.guidance_ms_summary(),
        "tick_parts_ms": {k: percentiles(v) for k, v in tick_ms.items()},
        "dw_no_admissible_ticks": stack.dw_none_ticks,
        "dw_evade_ticks": stack.dw_evade_ticks,
        "wall_s": round(wall, 3),
        "realtime_factor": round(t_end / wall, 2) if wall > 0 else None,
        "goal_error_m": _r(float(np.hypot(*(eta[:2] - goal)))),
        "final_pose": [_r(eta[0]), _r(eta[1]), _r(eta[2])],
        "time_limit_s": scenario.time_limit_s,
        "ticks": {"control": stats.control_ticks, "guidance": stats.guidance_ticks},
        "reason": no_path_reason if outcome == "no_path" else "",
        "events": [{"t": round(e.t, 3), "kind": e.kind, "message": e.message} for e in stack.events],
        "pose_error_m": _err_summary(err_sq, err_max[0]),
        "source_error_m": {k: _err_summary([x * x for x in v], max(v) if v else 0.0)
                           for k, v in src_err.items()},
        "source_outages": _outages(stack),
        "failsafe_stops": stack.failsafe_stops,
        "slam": _slam_summary(stack),
        "mission": _mission_summary(stack),
        "report_version": REPORT_VERSION,
    }
    if backend.collided_at_s is not None:
        report["collided_at_s"] = _r(backend.collided_at_s, 3)
    if rec_summary is not None:
        report["record"] = {"path": rec_summary["path"], "messages": rec_summary["messages"],
                            "dropped": rec_summary["dropped"]}
        if rec_summary["error"]:
            report["record"]["error"] = rec_summary["error"]
    return RunResult(report, header, rows, list(CONTROL_HEADER), ctrl_rows)


def _mission_summary(stack: GNCStack) -> dict[str, Any] | None:
    """Where the mission ended: current item, item count, status (console/gnc/mission.py)."""
    m = stack.mission
    if m is None:
        return None
    return {"index": m.index, "count": len(m.items), "status": m.status.value}


def _slam_summary(stack: GNCStack) -> dict[str, Any]:
    """Which SLAM fed the fusion and, for the in-loop one, its counters."""
    mode = stack.config.navigation.slam
    out: dict[str, Any] = {"source": mode}
    sl = stack.slam
    if sl is not None:
        out.update({"scans": int(sl.scans), "map_updates": int(sl.map_updates),
                    "redeployed": bool(sl.has_prior),
                    "known_map_updates": int(stack.slam_map_updates),
                    "known_map_writes": list(stack.known_map_writes)})
        st = getattr(sl, "stats", None)
        if st is not None:  # the pose graph's loop closures (navigation.slam = "graph")
            out["graph"] = {"nodes": int(sl.n_nodes), "loop_candidates": int(st.candidates),
                            "loop_closures": int(st.accepted),
                            "optimisations": int(st.optimisations), "rebuilds": int(st.rebuilds),
                            "background_jobs": int(st.background_jobs),
                            "job_ms_max": round(max(st.job_ms), 1) if st.job_ms else None}
    return out


def _err_summary(sq: list[float], mx: float) -> dict[str, float | None]:
    if not sq:
        return {"rms": None, "max": None, "n": 0}
    return {"rms": _r(float(np.sqrt(np.mean(sq))), 5), "max": _r(mx, 5), "n": len(sq)}


def _outages(stack: GNCStack) -> dict[str, dict[str, float]]:
    nav = stack.navigator
    if nav is None:  # finite-difference estimator: no fusion, nothing switched
        return {"mocap": {"count": 0, "seconds": 0.0}, "slam": {"count": 0, "seconds": 0.0}}
    return {n: {"count": int(v["count"]), "seconds": round(float(v["seconds"]), 3)}
            for n, v in nav.outages.items()}


def virtual_source(scenario: Scenario):
    """The scenario's virtual obstacles as the stack's ``f(t) -> bool mask`` (or None)."""
    from console.missions.obstacles import ObstacleWorld

    virt = [o for o in scenario.obstacles if o.virtual]
    if not virt:
        return None
    world = ObstacleWorld(virt)
    grid = scenario.prior_map
    return lambda t: world.rasterize(grid, t, which="virtual")


def write_trace(path: str | Path, result: RunResult) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(result.trace_header)
        for row in result.trace_rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])


class ProgressBar:
    """A one-line progress bar on a terminal; silent when stderr is not a TTY."""

    def __init__(self, label: str, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label = label
        self._last = -1

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled or total <= 0:
            return
        pct = int(100 * min(1.0, done / total))
        if pct == self._last:
            return
        self._last = pct
        n = pct // 4
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (25 - n)}] {done:6.1f}/{total:.0f} s sim")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._last >= 0:
            self.stream.write("\r" + " " * (len(self.label) + 50) + "\r")
            self.stream.flush()


def emit_report(path: str | None, text: str) -> int:
    """A command's JSON report: into ``path`` (its folder made, "-> path" on stderr) or, with
    no path, on stdout. Returns the exit status 0."""
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n", encoding="utf-8")
        print(f"-> {p}", file=sys.stderr)
    else:
        print(text)
    return 0
