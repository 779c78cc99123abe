"""Replay a recorded run (issue #9, item 2): ``usv-console replay FILE.mcap``.

Two uses of one backend:

* **Console replay.**  :class:`LogBackend` implements the ``Backend`` protocol of
  :mod:`console.runtime.loop` on a recording: ``read()`` returns the log's ``/scan``, ``/pose/mocap``
  and ``/pose/slam`` samples as they were delivered at the clock's time, ``command()``
  records the thrust.  ``usv-console replay FILE.mcap`` opens the usual console
  (:class:`console.apps.replay.ReplayServer`) with this backend in place of the simulator and a timeline (play,
  pause, speed, seek).  The GNC stack runs live on the recorded sensors, so the console shows
  the decisions the stack makes now, over the sensor data of then.

* **Re-simulation.**  :func:`resimulate` feeds a log's sensor streams through a GNC stack
  built with another (or the same) configuration on a simulated clock and compares, per
  guidance tick, the mode, the velocity command and the Dynamic Window's choice with the
  recorded ``/cmd/velocity`` and ``/dw``.  It is open loop: the vessel moves as it moved in
  the log whatever the new stack decides, so only the decisions are compared, not the
  trajectory.  For the recording's own configuration the decisions are the same
  (``tests/test_replay.py``); for another one the differences are summarised.

What the recording cannot give back (docs/replay-report-sweep.md): a motion-capture sample
that was NaN and a SLAM "no pose" are not in the file.  For a simulator log, whose sensors
sample on a fixed grid, :class:`ReplayStreams` puts them back: a missing slot of that grid
is a NaN sample (``gaps="nan"``, the default for simulator logs).  Device faults reported by
a hardware backend are not recorded either.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from console.runtime.commands import CommandCursor, apply, dw_patched
from console.gnc.types import Scan, SensorFrame
from console.recording.reader import McapLog

if TYPE_CHECKING:
    from console.config import LidarConfig

__all__ = ["LogBackend", "ReplayStreams", "ResimResult", "ResimTarget", "VirtualObstacles",
           "compare_ticks", "resimulate"]

TOL_NS = 1000
"""A sample is delivered at the first control tick at or after its time, within 1 µs (the
simulator's sample times carry float round-off from summing its physics steps)."""


# ------------------------------------------------------------------------------ streams
@dataclass(frozen=True, eq=False)
class _Stream:
    t_ns: np.ndarray           # (n,) int64 sample times
    values: list               # (n,) sample arrays, or None for a "no sample" (NaN / dropout)


def _fill_gaps(t_ns: np.ndarray, vals: list, period_s: float, t0_ns: int, t_last_ns: int,
               nan: Any) -> tuple[np.ndarray, list]:
    """Slots of the sample grid t0 + k·period with no recorded sample get ``nan``."""
    if period_s <= 0 or len(t_ns) == 0:
        return t_ns, vals
    p = period_s * 1e9
    out_t: list[int] = []
    out_v: list = []
    prev = None
    for tn, v in zip(t_ns.tolist(), vals):
        start = t0_ns if prev is None else prev
        n_missing = int(round((tn - start) / p)) - (0 if prev is None else 1)
        for j in range(n_missing):
            out_t.append(int(round(start + (j + (0 if prev is None else 1)) * p)))
            out_v.append(nan)
        out_t.append(int(tn))
        out_v.append(v)
        prev = tn
    k = 1
    while prev is not None and prev + k * p <= t_last_ns + TOL_NS:
        out_t.append(int(round(prev + k * p)))
        out_v.append(nan)
        k += 1
    return np.array(out_t, dtype=np.int64), out_v


class ReplayStreams:
    """The sensor streams of a log, ready to be delivered tick by tick (shared, read-only).

    ``gaps``: ``"nan"`` puts a NaN mocap sample / a SLAM "no pose" into every empty slot of
    the sensor's sample grid (mocap at ``mocap.rate_hz``, SLAM at ``lidar.rate_hz``, from
    t = 0, as the simulator samples); ``"skip"`` delivers only what is in the file; ``"auto"``
    (default) is ``"nan"`` for a simulator log and ``"skip"`` otherwise.
    """

    def __init__(self, log: McapLog, *, gaps: str = "auto") -> None:
        if gaps not in ("auto", "nan", "skip"):
            raise ValueError("gaps must be 'auto', 'nan' or 'skip'")
        self.log = log
        cfg = log.config()
        if gaps == "auto":
            gaps = "nan" if str(log.run.get("backend", "sim")) == "sim" else "skip"
        self.gaps = gaps
        thr = log.messages("/cmd/thrust")
        self.t_end_ns = int(thr[-1][0]) if thr else int(round(log.t_end * 1e9))
        """Time of the last recorded control tick [ns]."""
        self.thrust_t_ns = np.array([ns for ns, _ in thr], dtype=np.int64)
        self.thrust = np.array([[math.nan if v is None else v for v in m["thrust_n"]] for _, m in thr],
                               dtype=float).reshape(-1, 3)
        self.lidar = cfg.lidar
        """The recording's LIDAR configuration (its mounting angle)."""
        st, ranges = log.scans()
        self.scan = _Stream((np.round(st * 1e9)).astype(np.int64), [r for r in ranges])
        mt, mp = log.poses("/pose/mocap")
        m_ns = np.array([ns for ns, _ in log.messages("/pose/mocap")], dtype=np.int64)
        s_ns = np.array([ns for ns, _ in log.messages("/pose/slam")], dtype=np.int64)
        _, sp = log.poses("/pose/slam")
        mvals: list = [p for p in mp]
        svals: list = [p for p in sp]
        if gaps == "nan":
            m_ns, mvals = _fill_gaps(m_ns, mvals, 1.0 / cfg.mocap.rate_hz, 0, self.t_end_ns,
                                     np.full(3, np.nan))
            s_ns, svals = _fill_gaps(s_ns, svals, 1.0 / cfg.lidar.rate_hz, 0, self.t_end_ns, None)
        self.mocap = _Stream(m_ns, mvals)
        self.slam = _Stream(s_ns, svals)
        tt, tp = log.poses("/pose/truth")
        self.truth = _Stream(np.array([ns for ns, _ in log.messages("/pose/truth")], dtype=np.int64),
                             [p for p in tp])

    @property
    def t_end(self) -> float:
        return self.t_end_ns * 1e-9


@dataclass
class _TruthState:
    eta: np.ndarray


class LogBackend:
    """A ``Backend`` (console/runtime/loop.py) that plays a recording back on the loop's clock.

    ``read()`` delivers, for each of ``/scan``, ``/pose/mocap`` and ``/pose/slam``, the
    newest sample whose time is at or before the clock's time and that was not delivered yet
    (``*_new`` True), else repeats the last one (``*_new`` False), as the simulator does.
    ``command(f)`` records ``(t, f)`` in :attr:`thrust_log`.  :attr:`state` is the recorded
    ground truth at the clock's time (simulator logs), for the console's truth ghost.
    The scans are :class:`Scan` s of a LIDAR mounted as ``lidar`` says (default: the
    recording's configuration; a re-simulation passes the configuration it runs with).
    """

    name = "replay"

    def __init__(self, log: McapLog | ReplayStreams, clock: Any, *, gaps: str = "auto",
                 lidar: LidarConfig | None = None) -> None:
        self.streams = log if isinstance(log, ReplayStreams) else ReplayStreams(log, gaps=gaps)
        self.lidar = lidar if lidar is not None else self.streams.lidar
        self.clock = clock
        self.thrust_log: list[tuple[float, np.ndarray]] = []
        self.f_cmd = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        self._i = {"scan": 0, "mocap": 0, "slam": 0, "truth": 0}
        self._last: dict[str, tuple[int, Any]] = {}
        self.thrust_log.clear()
        self.f_cmd = np.zeros(3)
        self.t = 0.0

    @property
    def t_end(self) -> float:
        return self.streams.t_end

    @property
    def finished(self) -> bool:
        return self.t * 1e9 > self.streams.t_end_ns + TOL_NS

    def _advance(self, key: str, stream: _Stream, now_ns: int) -> bool:
        i = self._i[key]
        n = len(stream.t_ns)
        j = i
        while j < n and stream.t_ns[j] <= now_ns + TOL_NS:
            j += 1
        if j == i:
            return False
        self._i[key] = j
        ns, value = int(stream.t_ns[j - 1]), stream.values[j - 1]
        if key == "scan":
            value = Scan.of(value, self.lidar, ns * 1e-9)
        self._last[key] = (ns, value)
        return True

    def read(self) -> SensorFrame:
        t = float(self.clock.now())
        self.t = t
        now = int(round(t * 1e9))
        s = self.streams
        scan_new = self._advance("scan", s.scan, now)
        pose_new = self._advance("mocap", s.mocap, now)
        slam_new = self._advance("slam", s.slam, now)
        self._advance("truth", s.truth, now)
        sc = self._last.get("scan")
        mo = self._last.get("mocap")
        sl = self._last.get("slam")
        return SensorFrame(
            t=t,
            pose=None if mo is None else np.array(mo[1], dtype=float), pose_t=_s(mo),
            pose_new=pose_new,
            scan=None if sc is None else sc[1], scan_t=_s(sc), scan_new=scan_new,
            slam_pose=None if sl is None or sl[1] is None else np.array(sl[1], dtype=float),
            slam_t=_s(sl), slam_new=slam_new)

    def command(self, thrust: np.ndarray) -> None:
        f = np.asarray(thrust, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            f = np.zeros(3)
        self.f_cmd = f.copy()
        self.thrust_log.append((float(self.clock.now()), self.f_cmd))

    def stop(self) -> None:
        self.f_cmd = np.zeros(3)

    @property
    def state(self) -> _TruthState | None:
        tr = self._last.get("truth")
        return None if tr is None else _TruthState(np.array(tr[1], dtype=float))


def _s(entry: tuple[int, Any] | None) -> float:
    return math.nan if entry is None else entry[0] * 1e-9


# ------------------------------------------------------------------------------ re-simulation
@dataclass
class ResimResult:
    """Per guidance tick: the re-simulated decision next to the recorded one."""

    ticks: list[dict[str, Any]]
    summary: dict[str, Any]
    events: list[dict[str, Any]] = field(default_factory=list)
    thrust_max_diff_n: float | None = None

    @property
    def identical(self) -> bool:
        return bool(self.summary.get("identical"))

    def to_dict(self, *, with_ticks: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {"summary": self.summary, "events": self.events}
        if with_ticks:
            d["ticks"] = self.ticks
        return d


def _dw_choice(dw: Any) -> tuple[int, list[float] | None]:
    if dw is None or dw.best < 0:
        return (-1 if dw is not None else -2), None
    return int(dw.best), [float(v) for v in dw.accelerations[dw.best]]


def resimulate(log: McapLog | str | Path, config: Any = None, *, gaps: str = "auto",
               tol_v: float = 1e-3, progress: Callable[[float, float], None] | None = None
               ) -> ResimResult:
    """Run the GNC stack on ``log``'s sensor streams with ``config`` (default: the log's own)
    and compare its decisions with the recorded ones, guidance tick by guidance tick.

    Returns a :class:`ResimResult`: ``ticks`` = one dict per re-simulated guidance tick
    (``t``, ``mode``, ``source``, ``velocity_xy``, ``heading_d``, ``dw_best``,
    ``dw_acceleration``, ``reason``, and the recorded ``rec_*`` values with ``dv`` =
    |Δ velocity command| and ``match``); ``summary`` = counts, agreement fractions, the
    largest differences and the first time the decisions part (see :func:`compare_ticks`).
    """
    from console.runtime.loop import GNCLoop, SimClock
    from console.runtime.session import Session

    if not isinstance(log, McapLog):
        log = McapLog(log)
    cfg = config if config is not None else log.config()
    sc = log.scenario()
    streams = ReplayStreams(log, gaps=gaps)
    clock = SimClock()
    backend = LogBackend(streams, clock, lidar=cfg.lidar)
    virtual = VirtualObstacles(sc)
    session = Session.build(sc, backend=backend, clock=clock, config=cfg,
                            virtual_source=virtual, route=start_route(log))
    stack, loop = session.stack, session.loop
    # a console recording's operator commands, at the ticks they took effect before; the
    # operator's DW changes only on the recorded configuration (another one is the question)
    cursor = CommandCursor(log.commands())
    target = ResimTarget(stack, loop, virtual, dw=config is None)

    def drain(t: float) -> None:
        target.t = t
        for cmd in cursor.due(loop._k):
            apply(cmd, target)
    ticks: list[dict[str, Any]] = []
    t_end = streams.t_end

    def on_guidance(t: float, lp: GNCLoop) -> None:
        out = stack.guidance
        if out is None:
            return
        v = np.asarray(out.velocity_xy, dtype=float)
        src = "dw" if out.dw is not None else ("los" if out.los is not None and np.any(v) else "hold")
        best, acc = _dw_choice(out.dw)
        ticks.append({"t": round(float(t), 6), "mode": stack.mode.value, "source": src,
                      "velocity_xy": [float(v[0]), float(v[1])], "heading_d": float(out.heading_d),
                      "dw_best": best, "dw_acceleration": acc,
                      "dw_n": int(out.dw.accelerations.shape[0]) if out.dw is not None else 0,
                      "reason": str(out.reason or "")})
        if progress is not None:
            progress(t, t_end)

    w0 = time.perf_counter()
    loop.run(t_end, on_guidance=on_guidance, drain=drain, hold=lambda: target.held)
    wall = time.perf_counter() - w0
    summary = compare_ticks(ticks, log, tol_v=tol_v)
    summary["operator_commands"] = _kinds(c.KIND for _, c in cursor.items)
    summary["wall_s"] = round(wall, 3)
    summary["same_config"] = config is None or _same_config(config, log.config())
    summary["replans"] = {"resim": stack.replans,
                          "recorded": _last_replans(log)}
    # thrust: the backend's log against /cmd/thrust at the same tick times
    rec = dict(zip(streams.thrust_t_ns.tolist(), streams.thrust))
    diffs = [float(np.max(np.abs(f - rec[k]))) for tt, f in backend.thrust_log[:-1]
             if (k := int(round(tt * 1e9))) in rec]
    thr = max(diffs) if diffs else None
    summary["thrust_max_diff_n"] = None if thr is None else round(thr, 6)
    events = [{"t": round(e.t, 3), "kind": e.kind, "message": e.message} for e in stack.events]
    summary["events"] = {"resim": _kinds(e["kind"] for e in events),
                         "recorded": _kinds(e["kind"] for e in log.events())}
    return ResimResult(ticks, summary, events, thr)


# ------------------------------------------------------------------------------ commands
def start_route(log: McapLog) -> np.ndarray | None:
    """A console recording starts mid-mission: the route the vessel was following then
    (the file's first ``/path``, written at t = 0), for the re-simulated stack to follow
    instead of planning a new one from where the vessel happened to be.  None for a
    recording that starts with its mission (a headless run)."""
    if not log.run.get("console"):
        return None
    paths = log.paths()
    if not paths or paths[0].t > 1e-6 or len(paths[0].points) < 2:
        return None
    return paths[0].points


class VirtualObstacles:
    """The stack's ``virtual_source``: the scenario's virtual obstacles plus those the
    recording's operator added (physical ones are in the recorded scans already)."""

    def __init__(self, scenario: Any) -> None:
        self.grid = scenario.prior_map
        self.fixed = [o for o in scenario.obstacles if o.virtual]
        self.added: dict[int, Any] = {}
        self._world: Any = None
        self._rebuild()

    def _rebuild(self) -> None:
        from console.missions.obstacles import ObstacleWorld

        obs = self.fixed + list(self.added.values())
        self._world = ObstacleWorld(obs) if obs else None

    def add(self, oid: int, o: Any) -> None:
        self.added[int(oid)] = o
        self._rebuild()

    def remove(self, oid: int) -> None:
        self.added.pop(int(oid), None)
        self._rebuild()

    def __call__(self, t: float) -> np.ndarray | None:
        w = self._world
        return None if w is None else w.rasterize(self.grid, t, which="virtual")


class ResimTarget:
    """How re-simulation carries out a recorded command (console/runtime/commands.py ``apply``) on a
    bare stack: virtual obstacles through :class:`VirtualObstacles` (physical ones are in
    the recorded scans), STOP as a held output, DW changes only on the recorded
    configuration (``dw``); timeline controls are not re-simulated."""

    replaying = True

    def __init__(self, stack: Any, loop: Any, virtual: VirtualObstacles, *, dw: bool) -> None:
        self.stack, self.loop, self.virtual, self.dw = stack, loop, virtual, dw
        self.held = False
        self.t = 0.0

    def map_changed(self) -> None:
        self.loop.map_changed()  # as the live loop did at this tick

    def now(self) -> float:
        return self.t

    def do_mission(self, waypoints: np.ndarray, speed_mps: float | None, seq: int,
                   items: tuple = ()) -> None:
        from dataclasses import replace

        st = self.stack
        if speed_mps is not None:
            st.set_config(replace(st.config, los=replace(st.config.los,
                                                         speed_mps=float(speed_mps))), self.t)
        self.held = False
        st.set_mission(waypoints, self.t, items=items or None)

    def do_mission_control(self, cmd: Any, seq: int) -> None:
        from console.runtime.commands import CommandError, mission_control

        try:
            mission_control(self.stack, cmd, self.t)
        except CommandError:
            pass  # refused in the recorded run too

    def do_teleop(self, cmd: Any) -> None:
        from console.runtime.commands import CommandError, teleop_stack

        try:
            teleop_stack(self.stack, cmd, self.t)
        except CommandError:
            pass  # refused in the recorded run too

    def do_zones(self, cmd: Any) -> None:
        from console.runtime.commands import CommandError, zones_stack

        try:
            zones_stack(self.stack, self.loop, cmd, self.t)
        except CommandError:
            pass  # refused in the recorded run too

    def do_add_obstacle(self, cmd: Any) -> None:
        if cmd.virtual:
            self.virtual.add(cmd.id, cmd.obstacle(t_center=cmd.at_s or 0.0))

    def do_remove_obstacle(self, oid: int) -> None:
        if int(oid) in self.virtual.added:
            self.virtual.remove(oid)
            self.stack.world.reset_virtual()

    def do_patch_dw(self, changes: dict[str, Any]) -> None:
        from dataclasses import replace


        if self.dw:
            st = self.stack
            st.set_config(replace(st.config, dw=dw_patched(st.config, changes).dw), self.t)

    def do_stop(self, seq: int) -> None:
        self.held = True

    def do_resume(self) -> None:
        self.held = False
        self.loop.safety.request_clear()

    def do_map(self, grid: Any) -> None:
        st = self.stack
        st.set_map(grid)
        st.replan_mission(self.t)

    def do_control(self, cmd: Any, seq: int) -> None:  # pragma: no cover - apply() skips
        pass


def _same_config(a: Any, b: Any) -> bool:
    try:
        return a.to_dict() == b.to_dict()
    except AttributeError:
        return False


def _kinds(kinds) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in kinds:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items()))


def _last_replans(log: McapLog) -> int:
    ev = log.messages("/events")
    return int(ev[-1][1].get("replans", 0)) if ev else 0


def compare_ticks(ticks: list[dict[str, Any]], log: McapLog, *, tol_v: float = 1e-3) -> dict[str, Any]:
    """Fill each tick's ``rec_*``, ``dv`` and ``match`` from the log; return the summary.

    A tick *matches* when the recorded tick at the same time has the same mode and source,
    the velocity commands differ by at most ``tol_v`` [m/s], and — both from the Dynamic
    Window — the same candidate was chosen (same index over the same candidate set, or the
    same acceleration within 1e-5 m/s² when the sets differ).
    """
    cmd = {ns: m for ns, m in log.messages("/cmd/velocity")}
    dws = {ns: m for ns, m in log.messages("/dw")}
    n = compared = n_match = mode_ok = src_ok = dw_ok = dw_both = 0
    dvs: list[float] = []
    first_div: float | None = None
    first_why = ""
    modes_resim: dict[str, float] = {}
    modes_rec: dict[str, float] = {}
    speeds = {"resim": [], "recorded": []}
    period = None
    for i, tk in enumerate(ticks):
        n += 1
        if i and period is None:
            period = tk["t"] - ticks[i - 1]["t"]
        ns = int(round(tk["t"] * 1e9))
        rc = cmd.get(ns)
        if rc is None:
            tk.update(rec_mode=None, match=None)
            continue
        compared += 1
        rv = np.array([math.nan if x is None else x for x in rc["velocity_xy"]], dtype=float)
        v = np.asarray(tk["velocity_xy"], dtype=float)
        dv = float(np.hypot(*(v - rv)))
        dvs.append(dv)
        rd = dws.get(ns)
        rbest = int(rd["best"]) if rd is not None else -2
        racc = rd["chosen"]["acceleration"] if rd is not None and rd.get("chosen") else None
        tk.update(rec_mode=rc["mode"], rec_source=rc["source"], rec_velocity_xy=rv.tolist(),
                  rec_dw_best=rbest, rec_dw_acceleration=racc, dv=round(dv, 9))
        m_ok = rc["mode"] == tk["mode"]
        s_ok = rc["source"] == tk["source"]
        mode_ok += m_ok
        src_ok += s_ok
        d_ok = True
        if rd is not None and tk["dw_best"] > -2:
            dw_both += 1
            if rd.get("n_candidates") == tk["dw_n"]:
                d_ok = rbest == tk["dw_best"]
            elif racc is not None and tk["dw_acceleration"] is not None:
                d_ok = float(np.hypot(*(np.asarray(racc) - tk["dw_acceleration"]))) <= 1e-5
            else:
                d_ok = (racc is None) == (tk["dw_acceleration"] is None)
            dw_ok += d_ok
        elif (rd is None) != (tk["dw_best"] == -2):
            d_ok = False
        ok = m_ok and s_ok and d_ok and dv <= tol_v
        tk["match"] = bool(ok)
        n_match += ok
        if not ok and first_div is None:
            first_div = tk["t"]
            why = [w for w, bad in (("mode", not m_ok), ("source", not s_ok), ("DW choice", not d_ok),
                                    (f"velocity command by {dv:.4f} m/s", dv > tol_v)) if bad]
            first_why = ", ".join(why)
        dt = period or 0.0
        modes_resim[tk["mode"]] = modes_resim.get(tk["mode"], 0.0) + dt
        modes_rec[rc["mode"]] = modes_rec.get(rc["mode"], 0.0) + dt
        speeds["resim"].append(float(np.hypot(*v)))
        speeds["recorded"].append(float(np.hypot(*np.nan_to_num(rv))))
    a = np.asarray(dvs) if dvs else np.zeros(1)

    def frac(k: int, of: int) -> float | None:
        return round(k / of, 4) if of else None

    return {
        "ticks": n, "compared": compared, "matching": n_match,
        "identical": compared > 0 and n_match == compared and compared == len(cmd),
        "recorded_ticks": len(cmd),
        "agreement": {"decision": frac(n_match, compared), "mode": frac(mode_ok, compared),
                      "source": frac(src_ok, compared), "dw_choice": frac(dw_ok, dw_both)},
        "velocity_cmd_diff_mps": {"max": round(float(a.max()), 6), "mean": round(float(a.mean()), 6),
                                  "rms": round(float(np.sqrt(np.mean(a ** 2))), 6)},
        "first_divergence_s": first_div, "first_divergence": first_why,
        "mode_time_s": {"resim": {k: round(v, 3) for k, v in sorted(modes_resim.items())},
                        "recorded": {k: round(v, 3) for k, v in sorted(modes_rec.items())}},
        "mean_speed_cmd_mps": {k: round(float(np.mean(v)), 4) if v else None for k, v in speeds.items()},
        "tolerance_mps": tol_v,
    }


# ------------------------------------------------------------------------------ console replay
