"""The console's runtime: the GNC loop in a worker thread, commands in, snapshots out.

DESIGN.md §1: the loop publishes an immutable :class:`ConsoleSnapshot` after every
guidance tick; the web view and the REST API only *read* the latest snapshot (one atomic
reference, no lock the loop waits on) and *post* commands into a queue the loop drains at the
start of each control tick.  Operator input is validated in the caller's thread against the
latest snapshot, so a bad request gets a clear error and changes nothing.

The only thing that bypasses the queue is :meth:`ConsoleRuntime.stop`: it sets an event the
loop checks every control tick *and* zeroes the backend's thrust command at once.
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from console.config import Config, DWConfig, config_from_dict, dw_preset
from console.gnc.grid import OccupancyGrid
from console.gnc.stack import GNCStack, Mode
from console.gnc.types import Event
from console.loop import GNCLoop, percentiles, set_thread_realtime
from console.recordings import RecordingStore, RecordingStoreError
from console.safety import LoopWatchdog
from sim.obstacles import Obstacle, ObstacleWorld
from sim.scenario import Scenario, load_scenario

SPEEDS = (1.0, 2.0, 5.0, 0.0)
"""Simulation speed factors offered to the operator; 0 = as fast as possible."""
HISTORY_S = 60.0
SWITCH_INTERVAL_S = 0.0005
MESSAGE_S = 15.0
"""How long the refusal of a queued command stays in the snapshot's message [s]."""

log = logging.getLogger("console.runtime")


class CommandError(ValueError):
    """An operator command that cannot be carried out; the message says why."""


# ------------------------------------------------------------------------------ clock
class ConsoleClock:
    """Simulated time that follows wall time at ``speed`` (0 = as fast as possible), and
    stands still while paused.  ``sleep_until`` returns early when ``wake`` is set."""

    def __init__(self, speed: float = 1.0) -> None:
        self._t = 0.0
        self._speed = float(speed)
        self._paused = False
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = 0.0
        self.wake = threading.Event()

    def now(self) -> float:
        return self._t

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def paused(self) -> bool:
        return self._paused

    def set_speed(self, speed: float) -> None:
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = self._t
        self._speed = float(speed)

    def set_paused(self, paused: bool) -> None:
        self._paused = bool(paused)
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = self._t

    def sleep_until(self, t: float) -> None:
        if self._speed > 0:
            while True:
                if self.wake.is_set():
                    return
                # one read of each: the operator may change the speed (even to 0) meanwhile
                speed, anchor_wall, anchor_sim = self._speed, self._anchor_wall, self._anchor_sim
                if speed <= 0:
                    break
                wall_due = anchor_wall + (t - anchor_sim) / speed
                dt = wall_due - time.perf_counter()
                if dt <= 0:
                    break
                time.sleep(min(dt, 0.05))
        else:
            time.sleep(0)  # as fast as possible, but let the web threads run
        if t > self._t:
            self._t = float(t)


# ------------------------------------------------------------------------------ snapshot
@dataclass(frozen=True, eq=False)
class MapLayers:
    """Copies of the map layers, made only when the map changed (``version``)."""

    version: int
    resolution: float
    origin: tuple[float, float]
    prior: np.ndarray      # int8 ROS values
    sensor: np.ndarray     # int8: -1 unseen, 0 seen free, 100 hit
    virtual: np.ndarray    # bool: virtual obstacle cells the LIDAR sees
    inflation_radius_m: float = 0.4
    prior_id: int = 0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.prior.shape  # type: ignore[return-value]

    def occupied(self) -> np.ndarray:
        if "occ" not in self._cache:
            self._cache["occ"] = (self.prior > 50) | (self.sensor > 50) | self.virtual
        return self._cache["occ"]

    def inflated(self) -> np.ndarray:
        """Global inflation (what A* may not enter), computed in the reader's thread."""
        if "infl" not in self._cache:
            from console.gnc.inflate import inflate

            self._cache["infl"] = inflate(self.occupied(), self.inflation_radius_m / self.resolution)
        return self._cache["infl"]


@dataclass(frozen=True)
class ObstacleInfo:
    id: int
    kind: str
    center: tuple[float, float]
    """Position at the snapshot's time."""
    velocity: tuple[float, float]
    radius: float
    size: tuple[float, float]
    heading_rad: float
    polygon: tuple[tuple[float, float], ...]
    """Outline at the snapshot's time (circles as a polygon)."""
    virtual: bool
    in_map: bool
    name: str
    source: str
    """"scenario" or "operator"."""


@dataclass(frozen=True, eq=False)
class ConsoleSnapshot:
    t: float
    wall: float
    seq: int
    scenario: str
    backend: str
    mode: str
    paused: bool
    stopped: bool
    speed: float
    pose: np.ndarray | None            # (3,) estimated pose
    velocity: np.ndarray               # (2,) estimated world velocity
    velocity_cmd: np.ndarray           # (2,) guidance output
    velocity_ref: np.ndarray           # (2,) after the reference filter
    mocap_pose: np.ndarray | None
    slam_pose: np.ndarray | None
    truth_pose: np.ndarray | None      # simulator only
    goal: np.ndarray | None
    waypoints: np.ndarray              # (k, 2)
    path: np.ndarray                   # (n, 2)
    lookahead: np.ndarray | None
    cross_track_m: float
    scan_xy: np.ndarray                # (m, 2) world points of the last scan's returns
    dw_trajectories: np.ndarray | None  # (N, T, 2) float32
    dw_admissible: np.ndarray | None
    dw_best: int
    dw_phase: tuple[int, int, int]     # n_accel, n_const, n_ext
    obstacles: tuple[ObstacleInfo, ...]
    map: MapLayers
    replans: int
    last_replan: str
    events: tuple[Event, ...]
    loop_ms: dict[str, float]
    health: dict[str, Any]
    history: dict[str, np.ndarray]     # t, v_cmd_x, v_cmd_y, v_x, v_y, cross_track
    hull_radius_m: float
    dw: DWConfig
    message: str = ""
    devices: dict[str, dict] = field(default_factory=dict)
    """Hardware backend: {device: {address, state, message, for_s, samples, reconnects}}."""
    faults: tuple[str, ...] = ()
    """Device faults holding the motors at zero (failsafe)."""
    tracks: tuple = ()
    """Confirmed obstacle tracks from the LIDAR (console.gnc.tracking.Track), at their own
    time ``Track.t``."""
    recording: dict = field(default_factory=dict)
    """The Record toggle: ``{on, name, since_t, messages, dropped}`` (console/recordings.py)."""


# ------------------------------------------------------------------------------ runtime
@dataclass
class _Live:
    obstacles: dict[int, tuple[Obstacle, str]] = field(default_factory=dict)


class ConsoleRuntime:
    """Owns the scenario, backend, stack and worker thread of the live console."""

    def __init__(self, scenario: str | Scenario = "open-water", *, config: Config | None = None,
                 seed: int = 0, speed: float = 1.0,
                 hardware_factory: Callable[[Config, Any], Any] | None = None,
                 backend: str = "sim", autostart: bool = True,
                 backend_factory: Callable[[Scenario, Config, Any], Any] | None = None,
                 replay_end: float | None = None,
                 recordings: str | Path | RecordingStore | None = None,
                 commands: list[dict] | None = None, replay_dw: bool = True) -> None:
        """``backend_factory(scenario, config, clock)``: builds the backend on every set-up
        in place of the simulator (a log replay: ``backend="replay"``, console/replay.py);
        ``replay_end``: the log's length [s], where the clock pauses and seeks stop;
        ``recordings``: the folder the Record toggle writes to (default out/recordings);
        ``commands``: a console recording's operator commands (``McapLog.commands()``),
        applied again at their ticks (``replay_dw``: its DW changes too)."""
        self._user_config = config
        self.backend_factory = backend_factory
        self.replay_end = None if replay_end is None else float(replay_end)
        self.seed = int(seed)
        self.hardware_factory = hardware_factory
        self.clock = ConsoleClock(speed)
        self._cmds: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._stop_event = threading.Event()
        self._quit = threading.Event()
        self._thread: threading.Thread | None = None
        self._snapshot: ConsoleSnapshot | None = None
        self._seq = 0
        self._map_cache: MapLayers | None = None
        self._message = ""
        if backend not in ("sim", "hardware") and backend_factory is None:
            raise ValueError("backend must be 'sim' or 'hardware'")
        if backend == "hardware" and hardware_factory is None:
            raise ValueError("backend 'hardware' needs a hardware_factory")
        self.backend_name = backend
        self.backend: Any = None
        self.scheduling = "normal"
        """How the loop thread is scheduled: "fifo:N" (real time) or "normal (why)"."""
        self._autostart = autostart
        self._error: BaseException | None = None
        self._ids = itertools.count(1)  # obstacle ids, unique over the runtime's life
        self._pending_ids: set[int] = set()
        self._pending_config: Config | None = None
        self._watchdog: LoopWatchdog | None = None
        """Zeroes the thrusters when the loop's heartbeat is late (console/safety.py)."""
        self.recordings = recordings if isinstance(recordings, RecordingStore) else \
            RecordingStore(recordings) if recordings is not None else RecordingStore()
        self._rec: Any = None
        """The recorder the loop thread feeds (set and cleared in the loop thread only)."""
        self._rec_active: Any = None
        """The recording the operator started (API side; guarded by _rec_lock)."""
        self._rec_name: str | None = None
        self._rec_t0 = 0.0
        self._rec_last: dict[str, Any] | None = None
        self._rec_from_k = 0
        """The first loop tick the recorder gets (a guidance tick: file time 0)."""
        from console.replay import CommandCursor

        self._replay_cmds = CommandCursor(commands) if commands else None
        self._replay_dw = bool(replay_dw)
        self._replay_ids: dict[int, int] = {}
        self._rec_lock = threading.Lock()
        """Orders start/stop requests of API threads; the loop never takes it."""
        self._setup(scenario if isinstance(scenario, Scenario) else load_scenario(scenario))

    # ----------------------------------------------------------------- set-up
    def _setup(self, sc: Scenario) -> None:
        """Build backend, stack and loop for ``sc`` (worker thread or before it starts)."""
        from sim.backend import SimBackend

        rec = getattr(self, "_rec", None)
        if rec is not None:  # the run restarts at t = 0: that recording ends here
            self._rec = None
            threading.Thread(target=self._end_recording, args=(rec, "the run restarted"),
                             name="mcap-close", daemon=True).start()
        cfg = sc.config
        if self._user_config is not None:
            cfg = config_from_dict({}, self._user_config)
        if self._replay_cmds is not None:  # the timeline starts over: so do its commands
            self._replay_cmds.reset()
            self._replay_ids = {}
        self.scenario = sc
        self.config = cfg
        self.live = _Live()
        for o in sc.obstacles:
            self._add_obstacle_now(o, "scenario")
        self.clock._t = 0.0
        self.clock.set_speed(self.clock.speed)
        if self.backend_factory is not None:
            self.backend = self.backend_factory(sc, cfg, self.clock)
        elif self.backend_name == "hardware":
            self.clock.set_speed(1.0)
            if self.backend is None or getattr(self.backend, "name", "") != "hardware":
                self.backend = self.hardware_factory(cfg, self.clock)
        else:
            self.backend = SimBackend(self._sim_scenario(), cfg, self.clock, seed=self.seed)
        self.stack = GNCStack(cfg, sc.prior_map, virtual_source=self._virtual_mask)
        self.loop = GNCLoop(self.stack, self.backend, self.clock, cfg)
        if self._watchdog is not None:
            self._watchdog.deadline_s = cfg.safety.loop_deadline_s
        self._virtual_world = self._build_virtual_world()
        self._hist = {k: deque(maxlen=int(HISTORY_S * 5) + 1)
                      for k in ("t", "x", "y", "psi", "v_cmd_x", "v_cmd_y", "v_x", "v_y", "cross_track",
                                "w_mocap", "w_slam")}
        self._gms: deque[float] = deque(maxlen=500)
        self._map_cache = None
        if self._autostart:
            self.stack.set_mission(sc.waypoints, 0.0)
        self._publish()

    def _sim_scenario(self) -> Scenario:
        obs = tuple(o for o, _ in self.live.obstacles.values())
        return replace(self.scenario, obstacles=obs)

    def _build_virtual_world(self) -> ObstacleWorld | None:
        virt = [o for o, _ in self.live.obstacles.values() if o.virtual]
        return ObstacleWorld(virt) if virt else None

    def _virtual_mask(self, t: float) -> np.ndarray | None:
        w = self._virtual_world
        if w is None:
            return None
        return w.rasterize(self.stack.world.grid, t, which="virtual")

    def _add_obstacle_now(self, o: Obstacle, source: str) -> int:
        oid = next(self._ids)
        self.live.obstacles[oid] = (o, source)
        return oid

    def _rebuild_world(self) -> None:
        """After the obstacle set changed: the simulator's world and the virtual source."""
        from sim.backend import SimBackend

        if isinstance(self.backend, SimBackend):
            sc = self._sim_scenario()
            self.backend.scenario = sc
            self.backend.world = sc.world()
            self.backend.physical = ObstacleWorld([o for o in sc.obstacles if not o.virtual])
            self.backend.lidar.world = self.backend.physical
        self._virtual_world = self._build_virtual_world()

    # ----------------------------------------------------------------- thread
    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        # The view and the web server share the GIL with the loop; a short switch interval
        # (default 5 ms) bounds how long the loop waits to get it back.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self._quit.clear()
        self.loop.heartbeat = time.monotonic()
        sc = self.config.safety
        if sc.enabled and self._watchdog is None:
            self._watchdog = LoopWatchdog(lambda: self.loop.heartbeat, self._watchdog_stop,
                                          deadline_s=sc.loop_deadline_s,
                                          check_s=sc.watchdog_check_s,
                                          on_trip=self._watchdog_trip)
        self._thread = threading.Thread(target=self._run, name="gnc-loop", daemon=True)
        self._thread.start()
        if self._watchdog is not None:
            self._watchdog.start()

    def _watchdog_stop(self) -> None:
        self.backend.stop()

    def _watchdog_trip(self, age_s: float) -> None:
        self.loop.safety.report_external(
            "watchdog", f"GNC loop missed its deadline: no tick for {age_s:.2f} s "
                        f"(> {self.config.safety.loop_deadline_s:g} s); the watchdog zeroed "
                        "the thrusters")

    def shutdown(self, timeout: float = 5.0) -> None:
        """Motors stopped first, then the worker thread ends."""
        try:
            self.backend.command(np.zeros(3))
            self.backend.stop()
        except Exception:  # noqa: BLE001 - shutting down whatever state it is in
            pass
        if self._watchdog is not None:
            self._watchdog.stop()
            self._watchdog = None
        self._quit.set()
        rec = self._rec_active
        if rec is not None:
            self._rec = None
            self._end_recording(rec, "the console shut down")
        self.clock.wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.clock.wake.clear()
        close = getattr(self.backend, "close", None)
        if close is not None:
            close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        return self._error

    def _drain(self, t: float) -> None:
        while True:
            try:
                fn = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
            except CommandError as e:
                self._message = str(e)
                self._message_wall = time.monotonic()

    def _scheduling(self) -> None:
        """Real-time priority for the loop thread while it runs against the wall clock; normal
        scheduling when it runs as fast as it can (speed 0), so it cannot starve the rest."""
        want = self.config.loop.rt_priority if self.clock.speed > 0 else 0
        if want != self._sched_want:
            self._sched_want = want
            self.scheduling = set_thread_realtime(want)

    def _run(self) -> None:
        self._sched_want = -1
        try:
            while not self._quit.is_set():
                self._scheduling()
                self._drain(self.clock.now())
                if self.replay_end is not None and not self.clock.paused \
                        and self.clock.now() >= self.replay_end:
                    self.clock.set_paused(True)  # end of the log: stop the timeline there
                if self.clock.paused:
                    self.backend.command(np.zeros(3))
                    self.loop.heartbeat = time.monotonic()
                    self._publish()
                    time.sleep(0.05)
                    continue
                self._tick()
        except BaseException as e:  # noqa: BLE001 - the loop must stop the motors on any error
            self._error = e
            self._message = f"GNC loop stopped: {type(e).__name__}: {e}"
            try:
                try:
                    self.backend.command(np.zeros(3))
                except Exception:  # noqa: BLE001 - e.g. the thruster link itself failed
                    self.backend.stop()
            finally:
                why = f"GNC loop raised {type(e).__name__}: {e}; thrusters zeroed, loop ended"
                log.error(why)
                try:
                    self.stack.add_event(self.clock.now(), "safety_stop", why)
                except Exception:  # noqa: BLE001 - reporting must not hide the first error
                    pass
                self._publish()
        finally:
            try:
                self.backend.command(np.zeros(3))
            except Exception:  # noqa: BLE001
                pass

    def _tick(self) -> None:
        if self._replay_cmds is not None:
            self._replay_due()
        t, g_ms = self.loop.step(proceed=lambda: not self._quit.is_set(),
                                 hold=self._stop_event.is_set)
        if self._rec is not None:
            self._record(t, g_ms is not None)
        if g_ms is not None:
            self._gms.append(g_ms)
            self._record_history(t)
            self._publish()

    def _record(self, t: float, guidance: bool) -> None:
        """Hand this tick to the recorder (loop thread; never blocks, see console/recording)."""
        rec = self._rec
        if rec is None or self.loop._k <= self._rec_from_k:  # _k: the tick after this one
            return
        state = getattr(self.backend, "state", None)  # the simulator's truth
        eta = getattr(state, "eta", None)
        rec.record_tick(t, self.loop, guidance=guidance, truth=eta)

    # ----------------------------------------------------------------- snapshot
    def _record_history(self, t: float) -> None:
        st = self.stack
        g = st.guidance
        nav = st.nav
        h = self._hist
        h["t"].append(t)
        vc = g.velocity_xy if g is not None else np.zeros(2)
        h["v_cmd_x"].append(float(vc[0]))
        h["v_cmd_y"].append(float(vc[1]))
        eta = nav.eta if nav is not None and nav.valid else np.full(3, np.nan)
        h["x"].append(float(eta[0]))
        h["y"].append(float(eta[1]))
        h["psi"].append(float(eta[2]))
        w = dict(getattr(nav, "weights", None) or {})
        h["w_mocap"].append(float(w.get("mocap", 1.0 if nav is not None and nav.valid and not w else 0.0)))
        h["w_slam"].append(float(w.get("slam", 0.0)))
        v = nav.v_xy if nav is not None else np.zeros(2)
        h["v_x"].append(float(v[0]))
        h["v_y"].append(float(v[1]))
        e = g.los.cross_track_m if g is not None and g.los is not None else 0.0
        h["cross_track"].append(float(e))

    def _map_layers(self) -> MapLayers:
        w = self.stack.world
        if self._map_cache is not None and self._map_cache.version == w.version \
                and self._map_cache.prior_id == id(w.prior):
            return self._map_cache
        g = w.grid
        m = MapLayers(w.version, g.resolution, g.origin, w.prior.data.copy(), w.sensor.copy(),
                      w.virtual.copy(), self.config.planner.inflation_radius_m, id(w.prior))
        for a in (m.prior, m.sensor, m.virtual):
            a.setflags(write=False)
        self._map_cache = m
        return m

    def _publish(self) -> None:
        st = self.stack
        be = self.backend
        t = self.clock.now()
        nav = st.nav
        g = st.guidance
        frame = self.loop.last_frame
        pose = nav.eta.copy() if nav is not None and nav.valid else None
        scan_xy = np.zeros((0, 2))
        if frame is not None and frame.scan is not None and pose is not None:
            r = frame.scan
            n = r.shape[0]
            ang = pose[2] + self.config.lidar.mount_angle_rad + np.arange(n) * (2 * np.pi / n)
            ok = np.isfinite(r)
            scan_xy = np.stack([pose[0] + r[ok] * np.cos(ang[ok]), pose[1] + r[ok] * np.sin(ang[ok])], 1)
        dw = g.dw if g is not None else None
        route = st.route
        obstacles = []
        for oid, (o, src) in self.live.obstacles.items():
            poly = o.polygon(t)
            obstacles.append(ObstacleInfo(
                id=oid, kind=o.kind, center=tuple(float(v) for v in o.position(t)),  # type: ignore[arg-type]
                velocity=tuple(float(v) for v in o.velocity_at(t)),  # type: ignore[arg-type]
                radius=float(o.radius), size=tuple(float(v) for v in o.size),  # type: ignore[arg-type]
                heading_rad=float(o.heading_rad),
                polygon=tuple((float(p[0]), float(p[1])) for p in poly) if poly is not None else (),
                virtual=o.virtual, in_map=o.in_map, name=o.name, source=src))
        last_replan = next((e.message for e in reversed(st.events) if e.kind in ("replan", "no_path")), "")
        truth = getattr(be, "state", None)
        self._seq += 1
        snap = ConsoleSnapshot(
            t=t, wall=time.time(), seq=self._seq, scenario=self.scenario.name,
            backend=self.backend_name, mode=st.mode.value, paused=self.clock.paused,
            stopped=self._stop_event.is_set(), speed=self.clock.speed,
            pose=pose, velocity=(nav.v_xy.copy() if nav is not None else np.zeros(2)),
            velocity_cmd=(g.velocity_xy.copy() if g is not None else np.zeros(2)),
            velocity_ref=st._v_ref.copy(),
            mocap_pose=(frame.pose.copy() if frame is not None and frame.pose is not None
                        and np.all(np.isfinite(frame.pose)) else None),
            slam_pose=(st.slam_pose.copy() if self.config.navigation.slam == "hector"
                       and st.slam_pose is not None else
                       frame.slam_pose.copy() if frame is not None and frame.slam_pose is not None
                       and self.config.navigation.slam == "backend" else None),
            truth_pose=(truth.eta.copy() if truth is not None else None),
            goal=(st.waypoints[-1].copy() if len(st.waypoints) else None),
            waypoints=st.waypoints.copy(),
            path=(route.points.copy() if route is not None else np.zeros((0, 2))),
            lookahead=(np.asarray(g.los.lookahead).copy() if g is not None and g.los is not None else None),
            cross_track_m=(float(g.los.cross_track_m) if g is not None and g.los is not None else 0.0),
            scan_xy=scan_xy,
            dw_trajectories=(dw.trajectories.astype(np.float32) if dw is not None else None),
            dw_admissible=(dw.admissible.copy() if dw is not None else None),
            dw_best=(dw.best if dw is not None else -1),
            dw_phase=((dw.n_accel, dw.n_const, dw.n_ext) if dw is not None else (0, 0, 0)),
            obstacles=tuple(obstacles), map=self._map_layers(), replans=st.replans,
            last_replan=last_replan, events=tuple(st.events[-30:]),
            loop_ms={k: v for k, v in percentiles(self._gms, 3).items() if k != "max"},
            health=self._health(nav),
            history={k: np.asarray(v, dtype=float) for k, v in self._hist.items()},
            hull_radius_m=self.config.vessel.hull_radius_m, dw=self.config.dw,
            message=self._current_message() or self._safety_message(),
            devices=(be.devices() if hasattr(be, "devices") else {}),
            faults=tuple(getattr(st, "faults", ())),
            tracks=tuple(getattr(st, "tracks", ())),
            recording=self._recording_brief(),
        )
        self._snapshot = snap

    def _safety_message(self) -> str:
        sm = self.loop.safety
        if not sm.latched:
            return ""
        how = "press resume to go on" if sm.cfg.recovery == "operator" else \
            f"resumes after {sm.cfg.healthy_s:g} s healthy, or press resume"
        return f"SAFETY STOP: {sm.latched} ({how})"

    def _current_message(self) -> str:
        """The operator message; a refusal of a queued command fades after MESSAGE_S."""
        t = getattr(self, "_message_wall", None)
        if t is not None and time.monotonic() - t > MESSAGE_S:
            if not self._stop_event.is_set() and self._error is None:
                self._message = ""
            self._message_wall = None
        return self._message

    def _health(self, nav) -> dict[str, Any]:
        """Each position source's health and fusion weight, and the loop's, for the view."""
        out: dict[str, Any] = {}
        weights = dict(getattr(nav, "weights", None) or {})
        health = getattr(nav, "health", None) or {}
        for src in ("mocap", "slam"):
            h = dict(health.get(src, {}))
            if not h:
                ok = src == "mocap" and nav is not None and nav.valid and nav.age_s < 0.5
                h = {"ok": bool(ok), "reason": "" if ok else "no data"}
            h["weight"] = float(weights.get(src, h.get("weight", 1.0 if h.get("ok") and src == "mocap" and not weights else 0.0)) or 0.0)
            out[src] = h
        out["navigation"] = {
            "dead_reckoning": bool(getattr(nav, "dead_reckoning", False)),
            "failsafe": bool(getattr(nav, "failsafe", False)),
            "sigma_pos_m": (round(float(nav.sigma_pos_m), 4)
                            if nav is not None and math.isfinite(getattr(nav, "sigma_pos_m", math.nan)) else None),
            "reason": str(getattr(nav, "reason", "") or ""),
            "failsafe_stops": int(getattr(self.stack, "failsafe_stops", 0)),
        }
        out["loop"] = {"ok": self._error is None,
                       "error": None if self._error is None else str(self._error),
                       "scheduling": self.scheduling}
        safety = self.loop.safety.status()
        wd = self._watchdog
        safety["watchdog"] = wd.status() if wd is not None else {"running": False}
        out["safety"] = safety
        return out

    def snapshot(self) -> ConsoleSnapshot:
        s = self._snapshot
        assert s is not None
        return s

    # ----------------------------------------------------------------- validation
    def _check_xy(self, x: float, y: float, what: str = "goal") -> np.ndarray:
        if not (isinstance(x, (int, float)) and isinstance(y, (int, float))) or isinstance(x, bool):
            raise CommandError(f"{what}: x and y must be numbers")
        p = np.array([float(x), float(y)])
        if not np.all(np.isfinite(p)):
            raise CommandError(f"{what}: x and y must be finite numbers")
        m = self.snapshot().map
        nx, ny = m.shape
        x0, y0 = m.origin
        x1, y1 = x0 + nx * m.resolution, y0 + ny * m.resolution
        if not (x0 <= p[0] < x1 and y0 <= p[1] < y1):
            raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is outside the map "
                               f"x [{x0:g}, {x1:g}), y [{y0:g}, {y1:g})")
        return p

    def _check_free(self, p: np.ndarray, what: str = "goal") -> None:
        m = self.snapshot().map
        c = np.floor((p - np.asarray(m.origin)) / m.resolution).astype(int)
        if m.occupied()[c[0], c[1]]:
            raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is inside an obstacle")
        for o in self.snapshot().obstacles:
            if o.polygon and _inside(p, np.asarray(o.polygon)):
                raise CommandError(f"{what} ({p[0]:g}, {p[1]:g}) is inside obstacle {o.id}")

    # ----------------------------------------------------------------- commands
    def _post(self, fn: Callable[[], None]) -> None:
        self._cmds.put(fn)
        if not self.running:  # not started (tests, or paused set-up): apply now
            self._drain(self.clock.now())
            self._publish()

    def set_goal(self, x: float, y: float) -> np.ndarray:
        p = self._check_xy(x, y)
        self._check_free(p)
        return self.set_mission([p])[0]

    def set_mission(self, waypoints, speed_mps: float | None = None) -> np.ndarray:
        try:
            wps = [tuple(w) for w in waypoints]
        except TypeError:
            raise CommandError("waypoints must be a list of [x, y]") from None
        if not 1 <= len(wps) <= 100:
            raise CommandError("a mission needs 1 to 100 waypoints")
        pts = []
        for i, w in enumerate(wps):
            if len(w) != 2:
                raise CommandError(f"waypoint {i}: expected [x, y]")
            p = self._check_xy(w[0], w[1], f"waypoint {i}")
            self._check_free(p, f"waypoint {i}")
            pts.append(p)
        if speed_mps is not None:
            if isinstance(speed_mps, bool) or not isinstance(speed_mps, (int, float)) \
                    or not math.isfinite(speed_mps) or not 0.01 <= speed_mps <= 1.0:
                raise CommandError("speed_mps must be a number in [0.01, 1.0] m/s")
        arr = np.array(pts)

        def apply() -> None:
            if speed_mps is not None:
                self._apply_config(replace(self.config, los=replace(self.config.los, speed_mps=float(speed_mps))))
            self._stop_event.clear()
            self.stack.set_mission(arr, self.clock.now())
            self._rec_command("mission", {"waypoints": arr.tolist(), "speed_mps": speed_mps})

        self._post(apply)
        self._message = ""
        return arr

    def add_obstacle(self, *, kind: str = "box", center=(0.0, 0.0), size=(0.7, 0.4), radius: float = 0.3,
                     heading_rad: float = 0.0, velocity=(0.0, 0.0), virtual: bool = True,
                     name: str = "") -> int:
        if kind not in ("box", "circle"):
            raise CommandError("kind must be 'box' or 'circle'")
        c = self._check_xy(*_pair(center, "center"), what="obstacle center")
        v = _pair(velocity, "velocity")
        if not all(math.isfinite(x) and abs(x) <= 2.0 for x in v):
            raise CommandError("velocity components must be finite and within ±2 m/s")
        sz = _pair(size, "size")
        if kind == "box" and not all(math.isfinite(s) and 0.05 <= s <= 10.0 for s in sz):
            raise CommandError("box size must be within [0.05, 10] m")
        if kind == "circle" and not (isinstance(radius, (int, float)) and math.isfinite(radius)
                                     and 0.05 <= radius <= 5.0):
            raise CommandError("circle radius must be within [0.05, 5] m")
        if not (isinstance(heading_rad, (int, float)) and math.isfinite(heading_rad)):
            raise CommandError("heading_rad must be a finite number")
        snap = self.snapshot()
        if snap.pose is not None and np.hypot(*(snap.pose[:2] - c)) < snap.hull_radius_m + 0.05 + (
                radius if kind == "circle" else 0.5 * math.hypot(*sz)) and not virtual:
            raise CommandError("a physical obstacle cannot be placed on the vessel")
        if len(self.live.obstacles) + len(self._pending_ids) >= 200:
            raise CommandError("too many obstacles (200)")
        o = Obstacle(kind=kind, center=tuple(c), radius=float(radius) if kind == "circle" else 0.0,
                     size=tuple(sz) if kind == "box" else (0.0, 0.0), heading_rad=float(heading_rad),
                     velocity=tuple(v), virtual=bool(virtual), name=str(name)[:64])
        oid = next(self._ids)  # itertools.count is atomic under the GIL
        self._pending_ids.add(oid)

        def apply() -> None:
            self._pending_ids.discard(oid)
            t = self.clock.now()
            # an obstacle added at time t starts at `center` at time t
            o2 = _shift_to(o, t)
            self.live.obstacles[oid] = (o2, "operator")
            self._rebuild_world()
            dims = f"r {o.radius:g} m" if kind == "circle" else f"{sz[0]:g} x {sz[1]:g} m"
            self._rec_command("obstacle_add", {
                "id": oid, "kind": kind, "center": [float(c[0]), float(c[1])],
                "at_s": t - self._rec_t0, "size": list(o.size), "radius": float(o.radius),
                "heading_rad": float(o.heading_rad), "velocity": list(o.velocity),
                "virtual": bool(o.virtual), "name": o.name})
            self._operator_event(f"obstacle {oid} added: {'virtual' if o.virtual else 'physical'} "
                                 f"{kind} {dims} at ({c[0]:.2f}, {c[1]:.2f}), "
                                 f"v ({v[0]:g}, {v[1]:g}) m/s")

        self._post(apply)
        return oid

    def remove_obstacle(self, oid: int) -> None:
        if oid not in self.live.obstacles and oid not in self._pending_ids:
            raise CommandError(f"no obstacle with id {oid}")
        entry = self.live.obstacles.get(oid)
        if entry is not None and entry[0].in_map:
            raise CommandError(f"obstacle {oid} is part of the a-priori map; load another map to remove it")

        def apply() -> None:  # queued after the add, so a pending obstacle exists by now
            self.live.obstacles.pop(oid, None)
            self._rebuild_world()
            self.stack.world.reset_virtual()
            self._rec_command("obstacle_remove", {"id": oid})
            self._operator_event(f"obstacle {oid} removed")

        self._post(apply)

    def stop(self) -> None:
        """STOP: thrusters to zero at once, and held there until a new mission or resume."""
        self._stop_event.set()
        try:
            self.backend.command(np.zeros(3))
        except Exception:  # noqa: BLE001 - the event still holds the loop's output at zero
            pass
        self._message = "STOP: thrusters zeroed; set a goal or press resume to go on"
        self._post(lambda: (self._rec_command("stop", {}),
                            self._operator_event("STOP pressed: thrusters zeroed and held")))
        self._publish_soon()

    def resume(self) -> None:
        """Clear the operator's STOP and a latched safety stop (console/safety.py)."""
        self._stop_event.clear()
        self.loop.safety.request_clear()
        self._message = ""
        self._post(lambda: (self._rec_command("resume", {}), self._operator_event("resume pressed")))
        self._publish_soon()

    def set_paused(self, paused: bool) -> None:
        if bool(paused) != self.clock.paused:
            self._post(lambda: self._operator_event("paused" if paused else "unpaused"))
        self.clock.set_paused(paused)
        self._publish_soon()

    def set_speed(self, factor: float) -> None:
        if self.backend_name == "hardware":
            raise CommandError("the hardware backend runs in real time: speed is fixed at 1")
        if isinstance(factor, bool) or not isinstance(factor, (int, float)) or not math.isfinite(factor) \
                or not (factor == 0 or 0.1 <= factor <= 50):
            raise CommandError("speed must be 0 (as fast as possible) or a factor in [0.1, 50]")
        self.clock.set_speed(float(factor))
        self._post(lambda: self._operator_event(
            f"speed set to {'as fast as possible' if factor == 0 else f'x{factor:g}'}"))
        self._publish_soon()

    def reset(self) -> None:
        """Restart the current scenario from its start (after a loop error too: a new stack
        and a new loop thread)."""
        sc = self.scenario

        def apply() -> None:
            self._stop_event.clear()
            self._setup(sc)

        self._post(apply)
        self._restart_after_error()

    def _restart_after_error(self) -> None:
        """The loop thread ended on an error and the operator set the run up again: run the
        new stack (the motors were zeroed and stay under the safety layer)."""
        if self._error is None or self.running or self._quit.is_set():
            return
        why = f"{type(self._error).__name__}: {self._error}"
        self._error = None
        self.start()
        self._message = f"loop restarted after: {why}"
        self._message_wall = time.monotonic()

    def seek(self, t: float) -> float:
        """Jump to time ``t`` [s]: back in time, restart the stack at 0 and run it as fast as
        possible up to ``t``; forward, run on from now (deterministic either way: the same
        decisions as playing there).  A back seek keeps the current DW/LOS settings but not
        obstacles added or missions set since the start.  Paused stays paused; of seeks queued
        in a row only the last runs.  Returns ``t``, clamped to the replay's end (a log) or to
        the scenario's ``time_limit_s`` (the simulator), so no request can keep the loop
        thread busy for longer than one whole run."""
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise CommandError("seek: t must be a finite number of seconds >= 0")
        if self.backend_name == "hardware":
            raise CommandError("seek: the hardware backend cannot go back in time")
        sc = self.scenario
        # A simulator seek runs the loop as fast as it can up to t in the loop thread, so t
        # is bounded: by the log's end on a replay, by the scenario's time limit otherwise.
        end = self.replay_end if self.replay_end is not None else float(sc.time_limit_s)
        target = min(float(t), end)
        self._seek_gen = gen = getattr(self, "_seek_gen", 0) + 1

        def apply() -> None:
            if gen != self._seek_gen:
                return  # a newer seek is queued behind this one
            cfg = self.config
            self._stop_event.clear()
            if target < self.clock.now() - 1e-9:
                self._setup(sc)
                if cfg is not self.config:
                    self._apply_config(cfg)
            speed = self.clock.speed
            self.clock.set_speed(0.0)
            try:
                while self.loop._k * self.loop.dt_control <= target + 1e-9 and not self._quit.is_set():
                    if self._replay_cmds is not None:
                        self._replay_due()
                    t_k, g_ms = self.loop.step(hold=self._stop_event.is_set)
                    if self._rec is not None:
                        self._record(t_k, g_ms is not None)
                    if g_ms is not None:
                        self._record_history(t_k)
            finally:
                self.clock.set_speed(speed)
            self._publish()

        self._post(apply)
        return target

    def load_scenario(self, name_or_file: str, *, builtin_only: bool = False) -> str:
        from sim.scenario import ScenarioError, builtin_scenarios

        if self.backend_factory is not None:
            raise CommandError(f"a {self.backend_name} console keeps its scenario")
        if builtin_only and name_or_file not in builtin_scenarios():
            raise CommandError(f"unknown scenario {name_or_file!r} (built-ins: "
                               f"{', '.join(builtin_scenarios())})")
        try:
            sc = load_scenario(name_or_file)
        except ScenarioError as e:
            raise CommandError(str(e)) from None

        def apply() -> None:
            self._stop_event.clear()
            self._setup(sc)

        self._post(apply)
        self._restart_after_error()
        return sc.name

    def set_backend(self, name: str) -> None:
        """Stop → swap → restart with the map (and mission) kept (DESIGN §1)."""
        if self.backend_factory is not None:
            raise CommandError(f"a {self.backend_name} console keeps its backend")
        if name not in ("sim", "hardware"):
            raise CommandError("backend must be 'sim' or 'hardware'")
        if name == "hardware" and self.hardware_factory is None:
            raise CommandError("no hardware devices configured: start with `usv-console serve "
                               "--lidar DEV --thrusters DEV --qtm HOST:PORT` (or [hardware] in "
                               "the config)")
        if name == self.backend_name:
            return

        def apply() -> None:
            from sim.backend import SimBackend

            old = self.backend
            try:
                old.command(np.zeros(3))
                old.stop()
            except Exception:  # noqa: BLE001 - swapping out whatever state it is in
                pass
            if name == "hardware":
                try:
                    new = self.hardware_factory(self.config, self.clock)
                except Exception as e:  # noqa: BLE001 - bad device set-up: refuse, keep the sim
                    raise CommandError(f"hardware backend: {e}") from None
                self.clock.set_speed(1.0)
            else:
                nav = self.stack.nav
                start = nav.eta.copy() if nav is not None and nav.valid else self.scenario.start
                sc = replace(self._sim_scenario(), start=tuple(float(v) for v in start))
                new = SimBackend(sc, self.config, self.clock, seed=self.seed)
                new.t = self.clock.now()
                new._next_scan = new.t
            close = getattr(old, "close", None)
            if close is not None:
                close()
            self.backend = new
            self.loop.backend = new
            self.backend_name = name
            self._operator_event(f"backend switched to {name}")
            self._message = f"backend switched to {name}"
            self._message_wall = time.monotonic()

        self._post(apply)

    def dw_config(self) -> DWConfig:
        """The DW parameters, including a patch the loop has not applied yet."""
        return (self._pending_config or self.config).dw

    def patch_dw(self, changes: dict[str, Any]) -> DWConfig:
        """Change DW parameters live (``preset`` first, then the others); validated like a
        config file."""
        new = dw_patched(self._pending_config or self.config, changes)
        self._pending_config = new

        def apply() -> None:
            # only the DW section changes, on top of whatever the loop's config is now
            self._apply_config(replace(self.config, dw=new.dw))
            if self._pending_config is new:
                self._pending_config = None
            self._rec_command("dw", {"changes": dict(changes)})
            self._operator_event("DW parameters changed: " + ", ".join(
                f"{k}={v}" for k, v in sorted(changes.items())))

        self._post(apply)
        return new.dw

    def _apply_config(self, cfg: Config) -> None:
        self.config = cfg
        self.stack.set_config(cfg, self.clock.now())

    def set_map(self, grid: OccupancyGrid) -> None:
        if grid.shape[0] * grid.shape[1] > 4096 * 4096:
            raise CommandError("map too large (at most 4096 x 4096 cells)")

        def apply() -> None:
            self.stack.set_map(grid)
            self._map_cache = None  # the new map restarts the version count
            self._operator_event(f"a-priori map replaced: {grid.shape[0]} x {grid.shape[1]} "
                                 f"cells of {grid.resolution:g} m")
            if len(self.stack.waypoints):
                self.stack.set_mission(self.stack.waypoints, self.clock.now())

        self._post(apply)

    def _replay_due(self) -> None:
        """A console recording's operator commands due before the next tick (loop thread)."""
        from console.replay import recorded_obstacle

        for c in self._replay_cmds.due(self.loop._k):
            kind, a = c["kind"], c["args"]
            now = self.clock.now()
            if kind == "mission":
                if a.get("speed_mps") is not None:
                    self._apply_config(replace(self.config, los=replace(
                        self.config.los, speed_mps=float(a["speed_mps"]))))
                self._stop_event.clear()
                self.stack.set_mission(np.array(a["waypoints"], dtype=float).reshape(-1, 2), now)
            elif kind == "obstacle_add":
                self._replay_ids[int(a["id"])] = self._add_obstacle_now(recorded_obstacle(a),
                                                                        "operator")
                self._rebuild_world()
            elif kind == "obstacle_remove":
                oid = self._replay_ids.pop(int(a["id"]), None)
                if oid is not None:
                    self.live.obstacles.pop(oid, None)
                    self._rebuild_world()
                    self.stack.world.reset_virtual()
            elif kind == "dw" and self._replay_dw:
                self._apply_config(replace(self.config, dw=dw_patched(self.config, a["changes"]).dw))
            elif kind == "stop":
                self._stop_event.set()
            elif kind == "resume":
                self._stop_event.clear()
                self.loop.safety.request_clear()
            self.stack.add_event(now, "operator", f"replayed from the recording: {kind}")

    def _rec_command(self, kind: str, args: dict[str, Any]) -> None:
        """A command into the running recording's ``/commands`` (loop thread), with the file
        tick it takes effect before: the loop's next tick."""
        rec = self._rec
        if rec is not None:
            rec.record_command(self.clock.now(), self.loop._k - self._rec_from_k, kind, args)

    def _operator_event(self, message: str) -> None:
        """An operator command, as an event of the stack (loop thread): the console's event
        list, the snapshot and a recording's ``/events`` show it (kind ``operator``)."""
        self.stack.add_event(self.clock.now(), "operator", message[:300])

    # ----------------------------------------------------------------- recording
    def _recording_brief(self, *, full: bool = False) -> dict[str, Any]:
        """The snapshot's ``recording`` (every publish: no file stat); ``full`` adds the
        file's size and the writer's error."""
        rec = self._rec_active
        if rec is None:
            return {"on": False, "name": None, "last": self._rec_last}
        c = rec.live_counts(size=full)
        d = {"on": True, "name": self._rec_name, "since_t": round(self._rec_t0, 3),
             "messages": c["total"], "dropped": c["dropped"], "last": self._rec_last}
        if full:
            d.update(bytes=c["bytes"], error=c["error"])
        return d

    def recording_status(self) -> dict[str, Any]:
        """``{on, name, since_t, messages, dropped, bytes, error, last, folder}``; ``last`` is
        the summary of the recording that ended last (None before the first)."""
        return dict(self._recording_brief(full=True), folder=str(self.recordings.folder))

    def start_recording(self) -> dict[str, Any]:
        """The Record toggle on: a new MCAP file in the recordings folder, named by the
        server; every stream of the loop from now on (docs/recording.md).  Refused while a
        recording runs."""
        from console.recording import Recorder, RecordingError

        with self._rec_lock:
            if self._rec_active is not None:
                raise CommandError(f"already recording to {self._rec_name}")
            try:
                path = self.recordings.new_path(self.scenario.name)
            except RecordingStoreError as e:
                raise CommandError(str(e)) from None
            sc = self.scenario
            run = {"scenario": sc.name, "seed": self.seed, "backend": self.backend_name,
                   "source": str(sc.source), "scenario_raw": sc.raw,
                   "time_limit_s": sc.time_limit_s, "console": True}
            t_req = float(self.clock.now())
            try:
                # the file is opened here; its header waits for the loop's first item
                rec = Recorder(path, self.config, run=run, t0=t_req).start(defer_header=True)
            except RecordingError as e:
                raise CommandError(str(e)) from None
            self._rec_active, self._rec_name, self._rec_t0 = rec, path.name, t_req

            def apply() -> None:
                if self._rec_active is not rec:
                    return  # stopped before the loop got here
                # loop thread, before the first item: t = 0 of the file is now, and the
                # mission and pose are the ones the recording starts from
                # t = 0 of the file is the loop's next guidance tick, so the file's ticks
                # fall on the same grid as a re-simulation's (0, 0.2, 0.4 … s)
                lp = self.loop
                k0 = -(-lp._k // lp.guidance_every) * lp.guidance_every
                t0 = k0 * lp.dt_control
                self._rec_from_k = k0
                nav = self.stack.nav
                rec.t0 = t0
                rec.config = self.config
                rec.run_info.update(
                    t0_s=round(t0, 6),
                    mission=np.asarray(self.stack.waypoints, dtype=float).round(6).tolist(),
                    start_pose=(np.asarray(nav.eta, dtype=float).round(6).tolist()
                                if nav is not None and nav.valid else None))
                self._rec_t0 = t0
                rec.skip_events(self.stack)
                self._rec = rec
                self.stack.add_event(t0, "recording", f"recording started: {path.name} "
                                                      f"(console t = {t0:.2f} s is 0 in the file)")

            self._post(apply)
        log.info("recording to %s", path)
        return self.recording_status()

    def stop_recording(self) -> dict[str, Any]:
        """The Record toggle off: the file is finished (summary, indexes) and listed."""
        with self._rec_lock:
            rec = self._rec_active
            if rec is None:
                raise CommandError("not recording")
            done = threading.Event()

            def apply() -> None:
                if self._rec is rec:
                    self.stack.add_event(self.clock.now(), "recording",
                                         f"recording stopped: {self._rec_name}")
                    rec.record_events(self.clock.now(), self.loop)  # carries that event
                    self._rec = None
                done.set()

            self._post(apply)
            done.wait(5.0)  # the loop drains commands at least every 0.05 s, paused or not
            self._end_recording(rec, "")
        return self.recording_status()

    def _end_recording(self, rec: Any, why: str) -> None:
        """Finish ``rec`` (any thread but the loop's: closing drains the writer's queue)."""
        if self._rec is rec:
            self._rec = None
        s = rec.close()
        name = Path(s["path"]).name
        self._rec_last = {"name": name, "messages": s["total"], "dropped": s["dropped"],
                          "bytes": s["bytes"], "error": s["error"], "why": why}
        if self._rec_active is rec:
            self._rec_active = None
            self._rec_name = None
        if why:
            self._message = f"recording {name} ended: {why}"
            self._message_wall = time.monotonic()
        log.info("recording %s finished: %d messages, %d dropped%s", name, s["total"],
                 s["dropped"], f" ({why})" if why else "")

    def _publish_soon(self) -> None:
        if not self.running:
            self._publish()

    def wait_for(self, pred: Callable[[ConsoleSnapshot], bool], timeout: float = 10.0) -> ConsoleSnapshot:
        """Block until a snapshot satisfies ``pred`` (for scripts and tests)."""
        t0 = time.monotonic()
        while True:
            s = self.snapshot()
            if pred(s):
                return s
            if time.monotonic() - t0 > timeout:
                raise TimeoutError("condition not reached")
            time.sleep(0.02)


def _pair(v, what: str) -> tuple[float, float]:
    try:
        a, b = v
    except (TypeError, ValueError):
        raise CommandError(f"{what} must be [x, y]") from None
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in (a, b)):
        raise CommandError(f"{what} must be two numbers")
    a, b = float(a), float(b)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise CommandError(f"{what} must be finite")
    return a, b


def dw_patched(base: Config, changes: Any) -> Config:
    """``base`` with DW parameters changed (``preset`` first, then the others), validated
    like a config file (bounds and relational rules of console.config); :class:`CommandError`
    names the field (``dw.extension_s``), the value and the allowed range."""
    from console.config import ConfigError

    if not isinstance(changes, dict):
        raise CommandError("expected an object of DW parameters")
    if "preset" in changes:
        try:
            base = replace(base, dw=dw_preset(changes["preset"]))
        except ConfigError as e:
            raise CommandError(str(e)) from None
    try:
        new = config_from_dict({"dw": {k: v for k, v in changes.items() if k != "preset"}}, base)
    except ConfigError as e:
        raise CommandError(str(e)) from None
    if "preset" in changes:
        new = replace(new, dw=replace(new.dw, preset=changes["preset"]))
    return new


def _shift_to(o: Obstacle, t0: float) -> Obstacle:
    """The obstacle placed at ``o.center`` at time ``t0`` with constant velocity."""
    if t0 <= 0 or not o.moving:
        return o
    c = np.asarray(o.center) - np.asarray(o.velocity) * t0
    return replace(o, center=(float(c[0]), float(c[1])))


def _inside(p: np.ndarray, poly: np.ndarray) -> bool:
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        x1, y1 = poly[i]
        x2, y2 = poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < (x2 - x1) * (y - y1) / (y2 - y1) + x1:
            inside = not inside
    return inside


__all__ = ["CommandError", "ConsoleClock", "ConsoleRuntime", "ConsoleSnapshot", "MapLayers",
           "ObstacleInfo", "SPEEDS", "Mode"]
