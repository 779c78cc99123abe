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

import gc
import itertools
import logging
import math
import os
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from console.runtime.commands import (
    AddObstacle,
    Command,
    CommandContext,
    CommandCursor,
    CommandError,
    dw_patched,
    LoadScenario,
    MissionControl,
    Teleop,
    Pause,
    PatchDW,
    RemoveObstacle,
    Reset,
    Resume,
    Seek,
    SetMission,
    SetSpeed,
    SetZones,
    Stop,
    SwitchBackend,
    UploadMap,
    apply,
    zones_stack,
    check_free,
    mission_control,
    teleop_stack,
    check_xy,
    validate,
)
from console.config import Config, DWConfig, config_from_dict
from console.gnc.grid import OccupancyGrid
from console.gnc.stack import Mode
from console.gnc.types import Event, Scan
from console.runtime.loop import percentiles, set_thread_realtime
from console.runtime.session import Session, warm_up
from console.recording.store import RecordingStore, RecordingStoreError
from console.runtime.safety import GCPauses, LoopWatchdog, watchdog_priority
from console.missions.obstacles import Obstacle, ObstacleWorld
from console.missions.scenario import Scenario, load_scenario

SPEEDS = (1.0, 2.0, 5.0, 0.0)
"""Simulation speed factors offered to the operator; 0 = as fast as possible."""
HISTORY_S = 60.0
SWITCH_INTERVAL_S = 0.0005
MIN_FREE_BYTES = 16_000_000
"""A recording does not start with less free space than this in its folder (a console
recording writes ~0.1-0.3 MB/s; issue 17 item 9)."""
RECORDED_MAP_CELLS = 1024 * 1024
"""Largest uploaded map a recording's /commands carries (compressed in the loop thread: a
1024² map takes milliseconds, a 4096² one would stall the loop)."""
MESSAGE_S = 15.0
"""How long the refusal of a queued command stays in the snapshot's message [s]."""

log = logging.getLogger("console.live.runtime")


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

    def reset(self) -> None:
        """Back to t = 0 (a new run), speed and pause kept."""
        self._t = 0.0
        self.set_speed(self._speed)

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
    unknown_is_free: bool = True
    """The planner's ``unknown_is_free``: whether unknown cells count as water for A*."""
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

    def blocked(self) -> np.ndarray:
        """The cells A* may not enter: :meth:`inflated`, and unknown cells unless the planner
        takes them as free (console/gnc/stack.py ``blocked_mask``)."""
        if "blocked" not in self._cache:
            b = self.inflated()
            if not self.unknown_is_free:
                from console.gnc.inflate import inflate

                unknown = (self.prior < 0) & (self.sensor < 0)
                b = inflate(self.occupied() | unknown, self.inflation_radius_m / self.resolution)
            self._cache["blocked"] = b
        return self._cache["blocked"]

    def water_components(self) -> np.ndarray:
        """int32 labels of the 4-connected regions of free cells (0 = blocked): A* without
        corner cutting reaches a cell from another only within one region."""
        if "labels" not in self._cache:
            from scipy import ndimage

            self._cache["labels"] = ndimage.label(~self.blocked())[0]
        return self._cache["labels"]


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


class CommandConflict(CommandError):
    """A command the loop refused because of the state it found ("not now": HTTP 409)."""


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
    """The Record toggle: ``{on, name, since_t, messages, dropped}`` (console/recording/store.py)."""
    applied_seq: int = 0
    """The sequence number of the last operator command the loop applied (or refused):
    a script that sent command n waits until this is >= n (console/runtime/commands.py)."""
    mission: dict | None = None
    """The mission's items, current item and progress (``MissionProgress.to_dict``)."""
    heading_ref: float | None = None
    """The guidance's heading to hold ψ_d [rad] (``GuidanceOutput.heading_d``; None without
    guidance): the console's heading plot draws the heading against it."""
    zones: tuple = ()
    """The active keep-out and speed-limit zones (console/gnc/zones.py ``Zone``; docs/zones.md)."""
    dw_terms: dict[str, float] | None = None
    """The chosen DW candidate's weighted score terms (heading, distance, velocity, colregs:
    weight × term, summing to G of eq. 6.18); None without a choice."""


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
                 commands: list[dict] | None = None, replay_dw: bool = True,
                 profile: str | None = None) -> None:
        """``backend_factory(scenario, config, clock)``: builds the backend on every set-up
        in place of the simulator (a log replay: ``backend="replay"``, console/recording/replay.py);
        ``replay_end``: the log's length [s], where the clock pauses and seeks stop;
        ``recordings``: the folder the Record toggle writes to (default out/recordings);
        ``commands``: a console recording's operator commands (``McapLog.commands()``),
        applied again at their ticks (``replay_dw``: its DW changes too); ``profile``: every
        scenario is loaded in this profile (``serve --profile``; None: each scenario's own)."""
        self.profile = profile
        self._user_config = config
        self.backend_factory = backend_factory
        self.replay_end = None if replay_end is None else float(replay_end)
        self.seed = int(seed)
        self.hardware_factory = hardware_factory
        self.clock = ConsoleClock(speed)
        self._cmds: queue.SimpleQueue[tuple[int, Command | Callable[[], None]]] = queue.SimpleQueue()
        self._stop_event = threading.Event()
        self._quit = threading.Event()
        self._slam_pool: Any = None
        """One worker thread for the pose graph's optimisation (``navigation.slam =
        "graph"``), started at its first job: the loop thread never waits for it."""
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
        self.warmup_s: float | None = None
        """Seconds the start-up warm-up took (0: this process was warm; None: not started)."""
        self._autostart = autostart
        self._error: BaseException | None = None
        self._ids = itertools.count(1)  # obstacle ids, unique over the runtime's life
        self._pending_ids: set[int] = set()
        self._pending_config: Config | None = None
        self._submit_lock = threading.Lock()
        """Orders submitting API threads (sequence number = queue order); never the loop's."""
        self._seq_given = 0
        self.applied_seq = 0
        """The sequence number of the last command the loop has applied (or refused)."""
        self._stop_seq = 0
        self._preview: np.ndarray | None = None  # a paused mission's route, shown until a tick
        self._seek_gen = 0
        self._refused: dict[int, str] = {}
        self._watchdog: LoopWatchdog | None = None
        """Zeroes the thrusters when the loop's heartbeat is late (console/runtime/safety.py)."""
        self.recordings = recordings if isinstance(recordings, RecordingStore) else \
            RecordingStore(recordings) if recordings is not None else RecordingStore()
        try:  # recordings whose writer was killed (kill -9, power loss): rebuilt now
            self.recovered_recordings: list[dict[str, Any]] = self.recordings.recover()
        except OSError as e:
            self.recovered_recordings = [{"name": str(self.recordings.folder), "error": str(e)}]
        self._rec: Any = None
        """The recorder the loop thread feeds (set and cleared in the loop thread only)."""
        self._rec_active: Any = None
        """The recording the operator started (API side; guarded by _rec_lock)."""
        self._rec_name: str | None = None
        self._rec_t0 = 0.0
        self._rec_last: dict[str, Any] | None = None
        self._rec_from_k = 0
        """The first loop tick the recorder gets (a guidance tick: file time 0)."""
        self._replay_cmds = CommandCursor(commands) if commands else None
        self._replay_target = _ReplayTarget(self)
        self._replay_dw = bool(replay_dw)
        self._replay_ids: dict[int, int] = {}
        self._rec_lock = threading.Lock()
        """Orders start/stop requests of API threads; the loop never takes it."""
        self._setup(scenario if isinstance(scenario, Scenario)
                    else load_scenario(scenario, profile=profile))

    # ----------------------------------------------------------------- set-up
    def _setup(self, sc: Scenario, adapt: Callable[[Config], Config] | None = None) -> None:
        """Build backend, stack and loop for ``sc`` (worker thread or before it starts);
        ``adapt`` changes the configuration the run uses (a survey's)."""
        from sim.backend import SimBackend

        if adapt is None and sc is getattr(self, "_survey_sc", None):
            sc = self._survey_base  # a reset ends a survey: back to what it surveyed
        self._survey = self._survey_sc = self._survey_base = None

        rec = getattr(self, "_rec", None)
        if rec is not None:  # the run restarts at t = 0: that recording ends here
            self._rec = None
            threading.Thread(target=self._end_recording, args=(rec, "the run restarted"),
                             name="mcap-close", daemon=True).start()
        cfg = sc.config
        if self._user_config is not None:
            cfg = config_from_dict({}, self._user_config)
        if adapt is not None:
            cfg = adapt(cfg)
        if self._replay_cmds is not None:  # the timeline starts over: so do its commands
            self._replay_cmds.reset()
            self._replay_ids = {}
        self.scenario = sc
        self.config = cfg
        self.live = _Live()
        for o in sc.obstacles:
            self._add_obstacle_now(o, "scenario")
        self.clock.reset()
        if self.backend_factory is not None:
            self.backend = self.backend_factory(sc, cfg, self.clock)
        elif self.backend_name == "hardware":
            self.clock.set_speed(1.0)
            if self.backend is None or getattr(self.backend, "name", "") != "hardware":
                self.backend = self.hardware_factory(cfg, self.clock)
        else:
            self.backend = SimBackend(self._sim_scenario(), cfg, self.clock, seed=self.seed)
        # the mission is set below, once the virtual world the stack asks exists
        session = Session.build(sc, backend=self.backend, clock=self.clock, config=cfg,
                                virtual_source=self._virtual_mask, mission=False,
                                slam_submit=self._slam_submit)
        self.stack, self.loop = session.stack, session.loop
        if self._watchdog is not None:
            self._watchdog.deadline_s = cfg.safety.loop_deadline_s
            self._watchdog.min_rate = cfg.safety.loop_min_rate
            self._watchdog.rate_window_s = cfg.safety.loop_rate_window_s
            self.loop.watchdog = self._watchdog
        self._virtual_world = self._build_virtual_world()
        self._hist = {k: deque(maxlen=int(HISTORY_S * 5) + 1)
                      for k in ("t", "x", "y", "psi", "v_cmd_x", "v_cmd_y", "v_x", "v_y", "cross_track",
                                "w_mocap", "w_slam")}
        self._gms: deque[float] = deque(maxlen=500)
        self._map_cache = None
        if self._autostart and adapt is None:  # a survey picks its own goals
            self.stack.set_mission(sc.waypoints, 0.0, items=sc.items)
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
            self.backend.set_obstacles(sc)
        self._virtual_world = self._build_virtual_world()

    # ----------------------------------------------------------------- thread
    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        # The view and the web server share the GIL with the loop; a short switch interval
        # (default 5 ms) bounds how long the loop waits to get it back.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        # A full garbage collection stops every thread, the loop's too, for as long as it
        # scans: what is alive at start-up (modules, the stack, compiled code) goes to the
        # permanent generation, so a collection scans only what came after (and is timed).
        GCPauses.install()
        # the kernels compiled before the first real tick (once per process and config)
        self.warmup_s = warm_up(self.scenario, self.config)
        gc.freeze()
        self._quit.clear()
        self.loop.heartbeat = time.monotonic()
        sc = self.config.safety
        if sc.enabled and self._watchdog is None:
            self._watchdog = LoopWatchdog(lambda: self.loop.heartbeat, self._watchdog_stop,
                                          deadline_s=sc.loop_deadline_s,
                                          check_s=sc.watchdog_check_s,
                                          on_trip=self._watchdog_trip,
                                          rt_priority=watchdog_priority(
                                              self.config.loop.rt_priority),
                                          ticks=lambda: self.loop._k,
                                          expected_hz=self._expected_hz,
                                          min_rate=sc.loop_min_rate,
                                          rate_window_s=sc.loop_rate_window_s)
        self._thread = threading.Thread(target=self._run, name="gnc-loop", daemon=True)
        if self._watchdog is not None:
            # running before the loop's first tick: the loop holds zero thrust without it
            self._watchdog.watched = self._thread
            self._watchdog.start()
            self.loop.watchdog = self._watchdog
        self._thread.start()

    def _expected_hz(self) -> float:
        """The ticks per wall second the loop owes now (the watchdog's rate check): the
        control rate at the clock's speed, at most real time; 0 (no check) while paused or
        running as fast as possible."""
        c = self.clock
        if c.paused or not c.speed > 0:
            return 0.0
        return self.config.loop.control_hz * min(c.speed, 1.0)

    def _watchdog_stop(self) -> None:
        self.backend.stop()

    def _watchdog_trip(self, age_s: float) -> None:
        self.loop.safety.report_external("watchdog", self._watchdog.trip_message())

    def shutdown(self, timeout: float = 5.0) -> None:
        """Motors stopped first, then the worker thread ends."""
        try:
            self.backend.command(np.zeros(3))
            self.backend.stop()
        except Exception:  # noqa: BLE001 - shutting down whatever state it is in
            pass
        if self._watchdog is not None:
            self.loop.watchdog = None  # stopped on purpose: not a dead watchdog to stop for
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
        if self._slam_pool is not None:
            self._slam_pool.shutdown(wait=False, cancel_futures=True)
            self._slam_pool = None

    def _slam_submit(self, fn: Any, *args: Any) -> Any:
        """The pose graph's back end on the SLAM worker thread (a future)."""
        if self._slam_pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._slam_pool = ThreadPoolExecutor(1, thread_name_prefix="slam-graph")
        return self._slam_pool.submit(fn, *args)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        return self._error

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
        sv = self._survey
        if sv is not None:
            lp = self.loop
            truth = getattr(self.backend, "state", None)
            sv.tick(t, g_ms is not None, lp.last_frame, lp.snapshot,
                    truth.eta if truth is not None else getattr(self.stack.nav, "eta", None))
        if g_ms is not None:
            self._gms.append(g_ms)
            self._record_history(t)
            self._publish(after_tick=True)

    def _record(self, t: float, guidance: bool) -> None:
        """Hand this tick to the recorder (loop thread; never blocks, see console/recording)."""
        rec = self._rec
        if rec is None or self.loop._k <= self._rec_from_k:  # _k: the tick after this one
            return
        if rec.failed is not None:  # a full disk: end it now, and say so everywhere
            self._rec = None
            why = f"recording FAILED: {rec.failed}"
            self.stack.add_event(t, "recording", why)
            self._message = f"⚠ {why}"
            self._message_wall = time.monotonic()
            log.error("%s", why)
            # closing drains the writer thread: not in the loop's thread
            threading.Thread(target=self._end_recording, args=(rec, why),
                             name="recording-failed", daemon=True).start()
            return
        state = getattr(self.backend, "state", None)  # the simulator's truth
        eta = getattr(state, "eta", None)
        rec.record_tick(t, self.loop, guidance=guidance, truth=eta)

    # ----------------------------------------------------------------- snapshot
    def _record_history(self, t: float) -> None:
        st = self.loop.snapshot  # published by the tick just run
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
                      w.virtual.copy(), self.config.planner.inflation_radius_m, id(w.prior),
                      self.config.planner.unknown_is_free)
        for a in (m.prior, m.sensor, m.virtual):
            a.setflags(write=False)
        self._map_cache = m
        return m

    def _publish(self, *, after_tick: bool = False) -> None:
        # the stack as one immutable snapshot: right after a tick, the one the loop just
        # published; otherwise a new one (commands may have changed the stack since the last
        # tick, and a paused timeline has none). Everything below reads that, not the stack.
        st = self.loop.snapshot if after_tick else self.loop.publish()
        be = self.backend
        t = self.clock.now()
        nav = st.nav
        g = st.guidance
        frame = self.loop.last_frame
        pose = nav.eta.copy() if nav is not None and nav.valid else None
        scan_xy = np.zeros((0, 2))
        if frame is not None and frame.scan is not None and pose is not None:
            scan_xy = Scan.of(frame.scan, self.config.lidar).points(pose)
        dw = g.dw if g is not None else None
        route = st.route
        path = route.points.copy() if route is not None else np.zeros((0, 2))
        if route is None and self._preview is not None and self.clock.paused \
                and st.mode == Mode.WAITING:
            path = self._preview.copy()  # set while paused: what the first tick will plan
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
            velocity_ref=st.velocity_ref,
            mocap_pose=(frame.pose.copy() if frame is not None and frame.pose is not None
                        and np.all(np.isfinite(frame.pose)) else None),
            slam_pose=(st.slam_pose if self.config.navigation.slam in ("hector", "graph")
                       and st.slam_pose is not None else
                       frame.slam_pose.copy() if frame is not None and frame.slam_pose is not None
                       and self.config.navigation.slam == "backend" else None),
            truth_pose=(truth.eta.copy() if truth is not None else None),
            goal=(st.waypoints[-1].copy() if len(st.waypoints) else None),
            waypoints=st.waypoints,
            path=path,
            lookahead=(np.asarray(g.los.lookahead).copy() if g is not None and g.los is not None else None),
            cross_track_m=(float(g.los.cross_track_m) if g is not None and g.los is not None else 0.0),
            scan_xy=scan_xy,
            dw_trajectories=(dw.trajectories.astype(np.float32) if dw is not None else None),
            dw_admissible=(dw.admissible.copy() if dw is not None else None),
            dw_best=(dw.best if dw is not None else -1),
            dw_phase=((dw.n_accel, dw.n_const, dw.n_ext) if dw is not None else (0, 0, 0)),
            dw_terms=({k: float(dw.weights[k] * dw.terms[k][dw.best]) for k in dw.terms}
                      if dw is not None and dw.best >= 0 else None),
            obstacles=tuple(obstacles), map=self._map_layers(), replans=st.replans,
            last_replan=last_replan, events=tuple(st.events[-30:]),
            loop_ms={k: v for k, v in percentiles(self._gms, 3).items() if k != "max"},
            health=self._health(nav),
            history={k: np.asarray(v, dtype=float) for k, v in self._hist.items()},
            hull_radius_m=self.config.vessel.hull_radius_m, dw=self.config.dw,
            message=self._current_message() or self._safety_message(),
            devices=(be.devices() if hasattr(be, "devices") else {}),
            faults=tuple(st.faults),
            tracks=st.tracks,
            recording=self._recording_brief(), applied_seq=self.applied_seq,
            mission=(st.mission.to_dict() if getattr(st, "mission", None) is not None else None),
            heading_ref=(float(g.heading_d) if g is not None and math.isfinite(g.heading_d) else None),
            zones=st.zones,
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
    # ----------------------------------------------------------------- commands
    def _context(self) -> CommandContext:
        live = self.live.obstacles
        return CommandContext(
            snapshot=self.snapshot(), backend=self.backend_name,
            fixed_backend=self.backend_factory is not None,
            hardware_available=self.hardware_factory is not None,
            known_obstacles=frozenset(live) | frozenset(self._pending_ids),
            removable=frozenset(k for k, (o, _) in live.items() if not o.in_map)
            | frozenset(self._pending_ids),
            obstacles_live=len(live) + len(self._pending_ids),
            read_only=self.backend_name == "replay")

    def submit(self, cmd: Command) -> int:
        """Check ``cmd`` against the latest snapshot (a refusal raises :class:`CommandError`
        and changes nothing), give it the next sequence number and queue it for the loop;
        returns the number. STOP also zeroes the thrusters at once, from this thread."""
        return self._enqueue(validate(cmd, self._context()))

    def _enqueue(self, cmd: Command) -> int:
        """Queue an already validated ``cmd`` under the next sequence number."""
        with self._submit_lock:  # numbers in queue order
            seq = self._seq_given + 1
            self._accepted(cmd, seq)  # a refusal here takes no number
            self._seq_given = seq
            self._cmds.put((seq, cmd))
            if isinstance(cmd, Pause) and not cmd.paused:
                # the timeline runs on only once the command is queued: a loop that woke in
                # between would tick before it applies (and records) the unpause
                self.clock.set_paused(False)
        if not self.running:  # not started (tests, or paused set-up): apply now
            self._drain(self.clock.now())
            self._publish()
        return seq

    def _accepted(self, cmd: Command, seq: int) -> None:
        """What a command does in the caller's thread, before the loop applies it."""
        if isinstance(cmd, Stop):
            self._stop_seq = seq
            self._stop_event.set()
            try:
                self.backend.command(np.zeros(3))
            except Exception:  # noqa: BLE001 - the event still holds the loop's output at zero
                pass
            self._message = "STOP: thrusters zeroed; set a goal or press resume to go on"
        elif isinstance(cmd, Resume):
            self._stop_event.clear()
            self.loop.safety.request_clear()
            self._message = ""
        elif isinstance(cmd, SetMission):
            self._message = ""
        elif isinstance(cmd, AddObstacle):
            self._pending_ids.add(cmd.id)
        elif isinstance(cmd, Pause) and cmd.paused:
            self.clock.set_paused(True)  # (an unpause: in _enqueue, after the queueing)
        elif isinstance(cmd, SetSpeed):
            self.clock.set_speed(cmd.factor)
        elif isinstance(cmd, Seek):
            self._seek_gen = seq
        elif isinstance(cmd, PatchDW):
            self._pending_config = dw_patched(self._pending_config or self.config,
                                              dict(cmd.changes))
        if isinstance(cmd, (Stop, Resume, Pause, SetSpeed)):
            self._publish_soon()

    # ----------------------------------------------------------------- survey
    def survey_status(self) -> dict[str, Any]:
        """``GET /api/survey``: the survey now (``{"active": False}`` without one)."""
        sv = self._survey
        return dict(sv.status) if sv is not None else {"active": False, "done": False}

    def _in_loop(self, fn: Callable[[], Any], timeout: float = 10.0) -> Any:
        """Run ``fn`` on the loop thread and wait for its result (or its CommandError)."""
        box: dict[str, Any] = {}
        done = threading.Event()

        def step() -> None:
            try:
                box["out"] = fn()
            except Exception as e:  # noqa: BLE001 - handed to the caller
                box["err"] = e
            finally:
                done.set()

        self._post(step)
        if not done.wait(timeout):
            raise CommandError("the loop did not answer in time")
        if "err" in box:
            raise box["err"]
        return box.get("out")

    def start_survey(self, drive: str = "explore") -> dict[str, Any]:
        """Restart the run on this console's scenario as a survey (console/live/survey.py);
        refused on hardware, on a replay and while recording."""
        from console.missions.survey import SurveyError, survey_config, survey_scenario
        from console.live.survey import DRIVES, ConsoleSurvey

        if drive not in DRIVES:
            raise CommandError(f"drive must be one of {', '.join(DRIVES)}, got {drive!r}")
        if self.backend_name != "sim" or self.backend_factory is not None:
            raise CommandError(f"a survey runs on the simulator (this console runs "
                               f"{self.backend_name}); on the boat, drive it from /teleop "
                               "with SLAM on and `usv-console align` the logged poses")
        if self._rec_active is not None:
            raise CommandError("stop the recording first: a survey restarts the run")

        def go() -> None:
            base = self._survey_base or self.scenario
            if base.truth_map is None:
                raise CommandError("the scenario has no map to survey")
            sc = survey_scenario(base)
            self._setup(sc, adapt=survey_config)
            self._survey_sc, self._survey_base = sc, base

            def goal(xy: np.ndarray, t: float) -> None:
                self.stack.set_mission(np.asarray(xy, float).reshape(1, 2), t)
                self._rec_command(SetMission(((float(xy[0]), float(xy[1])),)))
                self.stack.add_event(t, "survey", f"survey: frontier target ({xy[0]:.2f}, "
                                                  f"{xy[1]:.2f})")

            try:
                self._survey = ConsoleSurvey(self.stack, base, drive, self.clock.now(), goal,
                                             self._operator_event)
            except SurveyError as e:
                raise CommandError(f"survey: {e}") from None
            self._operator_event(f"survey started on {base.name} ({drive})")
            self._publish()

        self._in_loop(go)
        return self.survey_status()

    def stop_survey(self) -> dict[str, Any]:
        """End the exploring; the vessel holds where it is; the data stays for saving."""
        def go() -> None:
            sv = self._survey
            if sv is None or not sv.status.get("active"):
                raise CommandError("no survey is running")
            t = self.clock.now()
            sv.stop(t)
            if self.stack.mission is not None and self.stack.mode == Mode.FOLLOWING:
                self.stack.abort_mission(t)  # hold where it is

        self._in_loop(go)
        return self.survey_status()

    def save_survey(self, name: str) -> dict[str, Any]:
        """Write the survey's products as ``<recordings folder>/surveys/NAME.*`` (the maps
        are taken on the loop thread, the files written on this one)."""
        from console.live.survey import check_name, save

        try:
            check_name(name)
        except ValueError as e:
            raise CommandError(str(e)) from None

        def take() -> Any:
            sv = self._survey
            if sv is None:
                raise CommandError("no survey to save: start one first")
            return sv, sv.take(self.clock.now(), {"seed": self.seed})

        sv, res = self._in_loop(take)
        try:
            paths = save(res, Path(self.recordings.folder) / "surveys", name)
        except FileExistsError as e:
            raise CommandError(str(e)) from None
        except OSError as e:
            raise CommandError(f"cannot write the survey: {e.strerror or e}") from None
        sv.saved.extend(str(p) for p in paths)
        sv._publish(self.clock.now(), force=True)
        return dict(self.survey_status(), files=[str(p) for p in paths])

    def _post(self, fn: Callable[[], None]) -> None:
        """An internal step for the loop thread (recording start/stop), queued in order."""
        self._cmds.put((0, fn))
        if not self.running:
            self._drain(self.clock.now())
            self._publish()

    def _drain(self, t: float) -> None:
        while True:
            try:
                seq, item = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                if isinstance(item, Command):
                    apply(item, self, seq)
                else:
                    item()
            except CommandError as e:
                self._message = str(e)
                self._message_wall = time.monotonic()
                if seq:
                    self._refused[seq] = str(e)
                    while len(self._refused) > 100:
                        self._refused.pop(next(iter(self._refused)))
            finally:
                if seq:
                    self.applied_seq = seq

    def command_outcome(self, seq: int) -> str | None:
        """``"queued"``, ``"applied"`` or ``"refused: why"`` for command ``seq`` (the last 100
        refusals are kept); None for a number never given out."""
        if not 0 < seq <= self._seq_given:
            return None
        if seq > self.applied_seq:
            return "queued"
        why = self._refused.get(seq)
        return "applied" if why is None else f"refused: {why}"

    # the console's command methods: the API and the view call these
    def set_goal(self, x: float, y: float) -> np.ndarray:
        return self.submit_goal(x, y)[1]

    def submit_goal(self, x: float, y: float) -> tuple[int, np.ndarray]:
        """A one-point mission; returns (sequence number, the checked goal)."""
        p = check_xy(self.snapshot(), x, y)
        check_free(self.snapshot(), p)
        seq, wps = self.submit_mission([p])
        return seq, wps[0]

    def set_mission(self, waypoints, speed_mps: float | None = None) -> np.ndarray:
        return self.submit_mission(waypoints, speed_mps)[1]

    def submit_mission(self, waypoints, speed_mps: float | None = None) -> tuple[int, np.ndarray]:
        """A waypoint mission; returns (sequence number, the checked waypoints)."""
        try:
            wps = tuple(tuple(w) for w in waypoints)
        except TypeError:
            raise CommandError("waypoints must be a list of [x, y]") from None
        cmd = validate(SetMission(wps, speed_mps), self._context())
        return self._enqueue(cmd), np.array(cmd.waypoints)

    def set_mission_items(self, items: list) -> tuple[int, np.ndarray]:
        """A mission of items (console/gnc/mission.py); returns (sequence number, positions)."""
        cmd = validate(SetMission((), None, tuple(items)), self._context())
        return self._enqueue(cmd), np.array(cmd.waypoints, dtype=float).reshape(-1, 2)

    def mission_control(self, action: str, index: int | None = None,
                        timeout_s: float = 2.0) -> int:
        """Pause, resume, skip to ``index``, proceed or abort, and wait (at most ``timeout_s``)
        for the loop's verdict: the loop's refusal ("the mission is not paused") raises
        :class:`CommandError` like a refusal in this thread. Returns the sequence number."""
        seq = self.submit(MissionControl(action, index))
        outcome = self.wait_applied(seq, timeout_s)
        if outcome is not None and outcome.startswith("refused: "):
            raise CommandConflict(outcome[len("refused: "):])
        return seq

    def wait_applied(self, seq: int, timeout_s: float = 2.0) -> str | None:
        """Wait (polling, the loop never waits for this) until command ``seq`` is applied or
        refused; returns :meth:`command_outcome` ("queued" on a timeout)."""
        deadline = time.monotonic() + timeout_s
        while True:
            out = self.settled(seq)
            if out is not None or time.monotonic() >= deadline or not self.running:
                return out if out is not None else self.command_outcome(seq)
            time.sleep(0.005)

    def settled(self, seq: int) -> str | None:
        """:meth:`command_outcome` of ``seq`` once the loop has applied (or refused) it and
        the published snapshot shows it (what a script reads next); None until then."""
        out = self.command_outcome(seq)
        return out if out != "queued" and self.snapshot().applied_seq >= seq else None

    def add_obstacle(self, *, kind: str = "box", center=(0.0, 0.0), size=(0.7, 0.4), radius: float = 0.3,
                     heading_rad: float = 0.0, velocity=(0.0, 0.0), virtual: bool = True,
                     name: str = "") -> int:
        cmd = AddObstacle(id=0, kind=kind, center=center, size=size, radius=radius,
                          heading_rad=heading_rad, velocity=velocity, virtual=virtual, name=name)
        cmd = validate(cmd, self._context())
        oid = next(self._ids)  # itertools.count is atomic under the GIL
        self._enqueue(replace(cmd, id=oid))
        return oid

    def remove_obstacle(self, oid: int) -> None:
        self.submit(RemoveObstacle(oid))

    def set_zones(self, zones: list[dict]) -> int:
        """Replace every keep-out and speed-limit zone (plain ``{"kind", "polygon",
        "speed_mps"?, "name"?}``; [] = none; docs/zones.md). Bad input raises
        :class:`CommandError` with the reason and changes nothing. Returns the sequence number."""
        if not isinstance(zones, (list, tuple)):
            raise CommandError("zones must be a list of zones")
        return self.submit(SetZones(tuple(zones)))

    def stop(self) -> None:
        """STOP: thrusters to zero at once, and held there until a new mission or resume
        sent after it (a command queued before the STOP does not undo it)."""
        self.submit(Stop())

    def resume(self) -> None:
        """Clear the operator's STOP and a latched safety stop (console/runtime/safety.py)."""
        self.submit(Resume())

    def set_paused(self, paused: bool) -> None:
        if bool(paused) != self.clock.paused:
            self.submit(Pause(bool(paused)))

    def set_speed(self, factor: float) -> None:
        self.submit(SetSpeed(factor))

    def reset(self) -> None:
        """Restart the current scenario from its start (after a loop error too: a new stack
        and a new loop thread)."""
        self.submit(Reset())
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
        cmd = validate(Seek(t), self._context())
        # A simulator seek runs the loop as fast as it can up to t in the loop thread, so t
        # is bounded: by the log's end on a replay, by the scenario's time limit otherwise.
        end = self.replay_end if self.replay_end is not None else float(self.scenario.time_limit_s)
        target = min(cmd.t, end)
        self._enqueue(Seek(target))
        return target

    def load_scenario(self, name_or_file: str, *, builtin_only: bool = False,
                      wait_s: float = 0.0) -> str:
        """Queue the scenario; with ``wait_s`` > 0 wait that long for the loop to have set it
        up (the published state shows it), and raise :class:`CommandConflict` when the loop
        refused it."""
        seq, name = self.queue_scenario(name_or_file, builtin_only=builtin_only)
        self._verdict(seq, wait_s)
        return name

    def queue_scenario(self, name_or_file: str, *, builtin_only: bool = False) -> tuple[int, str]:
        """Load and check the scenario in this thread and queue it: (sequence number, name)."""
        from console.missions.scenario import ScenarioError, builtin_scenarios

        if self.backend_factory is not None:
            raise CommandError(f"a {self.backend_name} console keeps its scenario")
        if builtin_only and name_or_file not in builtin_scenarios():
            raise CommandError(f"unknown scenario {name_or_file!r} (built-ins: "
                               f"{', '.join(builtin_scenarios())})")
        try:
            sc = load_scenario(name_or_file, profile=self.profile)
        except ScenarioError as e:
            raise CommandError(str(e)) from None
        seq = self.submit(LoadScenario(sc.name, sc))
        self._restart_after_error()
        return seq, sc.name

    def _verdict(self, seq: int, wait_s: float) -> None:
        if wait_s > 0:
            out = self.wait_applied(seq, wait_s)
            if out is not None and out.startswith("refused: "):
                raise CommandConflict(out[len("refused: "):])

    def set_backend(self, name: str, *, wait_s: float = 0.0) -> int:
        """Stop → swap → restart with the map (and mission) kept (DESIGN §1). With ``wait_s``
        > 0, waits for the loop's verdict (:class:`CommandConflict` when it refused: the
        devices could not be opened). Returns the sequence number (0: already on it)."""
        cmd = validate(SwitchBackend(name), self._context())
        if cmd.name == self.backend_name:
            return 0
        seq = self._enqueue(cmd)
        self._verdict(seq, wait_s)
        return seq

    def dw_config(self) -> DWConfig:
        """The DW parameters, including a patch the loop has not applied yet."""
        return (self._pending_config or self.config).dw

    def patch_dw(self, changes: dict[str, Any]) -> DWConfig:
        """Change DW parameters live (``preset`` first, then the others); validated like a
        config file."""
        if not isinstance(changes, dict):
            raise CommandError("expected an object of DW parameters")
        self.submit(PatchDW(tuple(changes.items())))  # checked when accepted: refusal, no queue
        return self.dw_config()

    def _apply_config(self, cfg: Config) -> None:
        self.config = cfg
        self.stack.set_config(cfg, self.clock.now())

    def set_map(self, grid: OccupancyGrid) -> None:
        self.submit(UploadMap(grid))

    # CommandTarget (console/runtime/commands.py): how the live console carries a command out (loop
    # thread); a console replay uses _ReplayTarget below, a re-simulation console/recording/replay.py
    replaying = False

    def now(self) -> float:
        return self.clock.now()

    def _clear_stop(self, seq: int) -> None:
        """A mission, reset, seek or new scenario goes on from a STOP only if it was sent after
        the STOP (a command queued before it must not undo it)."""
        if seq > self._stop_seq:
            self._stop_event.clear()

    def do_mission(self, waypoints: np.ndarray, speed_mps: float | None, seq: int,
                   items: tuple = ()) -> None:
        if speed_mps is not None:
            self._apply_config(replace(self.config, los=replace(self.config.los,
                                                                speed_mps=float(speed_mps))))
        self._clear_stop(seq)
        self.stack.set_mission(waypoints, self.clock.now(), items=items or None)
        self._rec_command(SetMission(tuple(map(tuple, waypoints.tolist())), speed_mps, items))
        # no tick runs while paused: plan a preview so the operator sees the route now
        self._preview = self.stack.preview_route() if self.clock.paused else None

    def do_mission_control(self, cmd: MissionControl, seq: int) -> None:
        mission_control(self.stack, cmd, self.clock.now())
        self._rec_command(cmd)

    def do_add_obstacle(self, cmd: AddObstacle) -> None:
        oid = cmd.id
        self._pending_ids.discard(oid)
        t = self.clock.now()
        # an obstacle added at time t starts at `center` at time t
        o = cmd.obstacle(t_center=t)
        self.live.obstacles[oid] = (o, "operator")
        self._rebuild_world()
        dims = f"r {o.radius:g} m" if o.kind == "circle" else f"{o.size[0]:g} x {o.size[1]:g} m"
        self._rec_command(replace(cmd, at_s=t - self._rec_t0))
        c, v = cmd.center, cmd.velocity
        self._operator_event(f"obstacle {oid} added: {'virtual' if o.virtual else 'physical'} "
                             f"{o.kind} {dims} at ({c[0]:.2f}, {c[1]:.2f}), "
                             f"v ({v[0]:g}, {v[1]:g}) m/s")

    def map_changed(self) -> None:
        """commands.apply after a map change: the loop reacts at its next control tick."""
        self.loop.map_changed()

    def do_teleop(self, cmd: Teleop) -> None:
        teleop_stack(self.stack, cmd, self.clock.now())
        self._rec_command(cmd)

    def do_zones(self, cmd: SetZones) -> None:
        zones_stack(self.stack, self.loop, cmd, self.clock.now())
        self._rec_command(cmd)
        self._operator_event(f"zones replaced: {len(cmd.zones)} zone(s)")

    def do_remove_obstacle(self, oid: int) -> None:  # queued after the add: it exists by now
        self.live.obstacles.pop(oid, None)
        self._rebuild_world()
        self.stack.world.reset_virtual()
        self._rec_command(RemoveObstacle(oid))
        self._operator_event(f"obstacle {oid} removed")

    def do_patch_dw(self, changes: dict[str, Any]) -> None:
        # only the DW section changes, on top of whatever the loop's config is now
        new = dw_patched(self.config, changes)
        self._apply_config(replace(self.config, dw=new.dw))
        pending = self._pending_config
        if pending is not None and pending.dw == new.dw:
            self._pending_config = None
        self._rec_command(PatchDW(tuple(sorted(changes.items()))))
        self._operator_event("DW parameters changed: " + ", ".join(
            f"{k}={v}" for k, v in sorted(changes.items())))

    def do_stop(self, seq: int) -> None:
        self._rec_command(Stop())
        self._operator_event("STOP pressed: thrusters zeroed and held")

    def do_resume(self) -> None:
        self._rec_command(Resume())
        self._operator_event("resume pressed")

    def do_map(self, grid: OccupancyGrid) -> None:
        self.stack.set_map(grid)
        self._map_cache = None  # the new map restarts the version count
        if grid.data.size <= RECORDED_MAP_CELLS:
            self._rec_command(UploadMap(grid))
        elif self._rec is not None:
            self._operator_event(f"map upload not recorded: {grid.shape[0]} x {grid.shape[1]} "
                                 f"cells is over the {RECORDED_MAP_CELLS} cells a recording takes")
        self._operator_event(f"a-priori map replaced: {grid.shape[0]} x {grid.shape[1]} "
                             f"cells of {grid.resolution:g} m")
        self.stack.replan_mission(self.clock.now())

    def do_control(self, cmd: Command, seq: int) -> None:
        if isinstance(cmd, Pause):
            self._rec_command(cmd)
            self._operator_event("paused" if cmd.paused else "unpaused")
        elif isinstance(cmd, SetSpeed):
            self._rec_command(cmd)
            f = cmd.factor
            self._operator_event(f"speed set to {'as fast as possible' if f == 0 else f'x{f:g}'}")
        elif isinstance(cmd, Reset):
            self._clear_stop(seq)
            self._setup(self.scenario)
        elif isinstance(cmd, LoadScenario):
            self._clear_stop(seq)
            self._setup(cmd.scenario if cmd.scenario is not None
                        else load_scenario(cmd.name, profile=self.profile))
        elif isinstance(cmd, Seek):
            self._do_seek(cmd.t, seq)
        elif isinstance(cmd, SwitchBackend):
            self._do_backend(cmd.name)

    def _do_seek(self, target: float, seq: int) -> None:
        if seq != self._seek_gen:
            return  # a newer seek is queued behind this one
        cfg = self.config
        self._clear_stop(seq)
        if target < self.clock.now() - 1e-9:
            self._setup(self.scenario)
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

    def _do_backend(self, name: str) -> None:
        from sim.backend import SimBackend

        if name == self.backend_name:
            return
        old = self.backend
        try:
            old.command(np.zeros(3))
        except Exception:  # noqa: BLE001 - swapping out whatever state it is in
            pass
        if name == "hardware":
            try:
                new = self.hardware_factory(self.config, self.clock)
            except Exception as e:  # noqa: BLE001 - bad device set-up: refuse, keep the sim
                raise CommandError(f"hardware backend: {e}") from None  # the old one runs on
            self.clock.set_speed(1.0)
        else:
            nav = self.stack.nav
            start = nav.eta.copy() if nav is not None and nav.valid else self.scenario.start
            sc = replace(self._sim_scenario(), start=tuple(float(v) for v in start))
            new = SimBackend(sc, self.config, self.clock, seed=self.seed)
            new.start_at(self.clock.now())
        try:  # only now that the new one exists: a refused switch keeps the old one running
            old.stop()
        except Exception:  # noqa: BLE001
            pass
        close = getattr(old, "close", None)
        if close is not None:
            close()
        self.backend = new
        self.loop.backend = new
        self.backend_name = name
        self._rec_command(SwitchBackend(name))
        self._operator_event(f"backend switched to {name}")
        self._message = f"backend switched to {name}"
        self._message_wall = time.monotonic()

    def _replay_due(self) -> None:
        """A console recording's operator commands due before the next tick (loop thread),
        through the same :func:`console.runtime.commands.apply` as the live ones."""
        target = self._replay_target
        for cmd in self._replay_cmds.due(self.loop._k):
            apply(cmd, target)
            if cmd.REPLAYED:
                self.stack.add_event(self.clock.now(), "operator",
                                     f"replayed from the recording: {cmd.KIND}")

    def _rec_command(self, cmd: Command) -> None:
        """A command into the running recording's ``/commands`` (loop thread), with the file
        tick it takes effect before: the loop's next tick."""
        rec = self._rec
        if rec is not None:
            d = cmd.to_dict()
            rec.record_command(self.clock.now(), self.loop._k - self._rec_from_k, d["kind"],
                               d["args"])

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
        """``{on, name, since_t, messages, dropped, bytes, error, last, folder,
        recovered_at_start}``; ``last`` is the summary of the recording that ended last (None
        before the first); ``recovered_at_start``: the recordings cut short that the console
        rebuilt when it started (``{name, messages, stopped_at}`` or ``{name, error}``)."""
        return dict(self._recording_brief(full=True), folder=str(self.recordings.folder),
                    recovered_at_start=self.recovered_recordings)

    def start_recording(self) -> dict[str, Any]:
        """The Record toggle on: a new MCAP file in the recordings folder, named by the
        server; every stream of the loop from now on (docs/recording.md).  Refused while a
        recording runs."""
        from console.recording.writer import Recorder, RecordingError

        with self._rec_lock:
            if self._rec_active is not None:
                raise CommandError(f"already recording to {self._rec_name}")
            try:
                path = self.recordings.new_path(self.scenario.name)
            except RecordingStoreError as e:
                raise CommandError(str(e)) from None
            free = self.recordings.free_bytes()
            if free is not None and free < MIN_FREE_BYTES:
                raise CommandError(f"not recording: {free / 1e6:.1f} MB free in "
                                   f"{self.recordings.folder} (needs {MIN_FREE_BYTES / 1e6:.0f} MB)")
            sc = self.scenario
            run = {"scenario": sc.name, "seed": self.seed, "backend": self.backend_name,
                   "source": str(sc.source), "scenario_raw": sc.raw,
                   "time_limit_s": sc.time_limit_s, "console": True}
            t_req = float(self.clock.now())
            try:
                # the file is opened here; its header waits for the loop's first item
                # the thread writer unless USV_RECORDER_WRITER says otherwise: in real time
                # it has the loop's idle time and costs nothing, and its message count (the
                # REC indicator) starts at once
                rec = Recorder(path, self.config, run=run, t0=t_req,
                               writer=os.environ.get("USV_RECORDER_WRITER") or "thread"
                               ).start(defer_header=True)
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
                if self.stack.zones != tuple(getattr(self.scenario, "zones", ())):
                    # zones set before the recording: its re-simulation starts with them
                    self._rec_command(SetZones(tuple(z.to_dict() for z in self.stack.zones)))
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
        s = rec.close()  # harmless a second time (the operator stopped it as it failed)
        name = Path(s["path"]).name
        if s["bytes"] == 0:  # nothing reached the disk: no empty file in the listing
            rec.path.unlink(missing_ok=True)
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


class _ReplayTarget:
    """How a console replay carries out a recorded command (console/runtime/commands.py ``apply``):
    obstacles on the file's clock under ids of this console, DW changes only while the
    replay runs the recorded configuration, timeline controls not at all."""

    replaying = True

    def __init__(self, rt: ConsoleRuntime) -> None:
        self.rt = rt

    def now(self) -> float:
        return self.rt.clock.now()

    def map_changed(self) -> None:
        self.rt.loop.map_changed()

    def do_mission(self, waypoints: np.ndarray, speed_mps: float | None, seq: int,
                   items: tuple = ()) -> None:
        rt = self.rt
        if speed_mps is not None:
            rt._apply_config(replace(rt.config, los=replace(rt.config.los,
                                                            speed_mps=float(speed_mps))))
        rt._stop_event.clear()
        rt.stack.set_mission(waypoints, rt.clock.now(), items=items or None)

    def do_mission_control(self, cmd: MissionControl, seq: int) -> None:
        try:
            mission_control(self.rt.stack, cmd, self.rt.clock.now())
        except CommandError:
            pass  # as in the recording: it was refused there too

    def do_teleop(self, cmd: Teleop) -> None:
        try:
            teleop_stack(self.rt.stack, cmd, self.rt.clock.now())
        except CommandError:
            pass  # as in the recording: it was refused there too

    def do_zones(self, cmd: SetZones) -> None:
        try:
            zones_stack(self.rt.stack, self.rt.loop, cmd, self.rt.clock.now())
        except CommandError:
            pass  # as in the recording: it was refused there too

    def do_add_obstacle(self, cmd: AddObstacle) -> None:
        rt = self.rt
        rt._replay_ids[cmd.id] = rt._add_obstacle_now(cmd.obstacle(t_center=cmd.at_s or 0.0),
                                                      "operator")
        rt._rebuild_world()

    def do_remove_obstacle(self, oid: int) -> None:
        rt = self.rt
        mine = rt._replay_ids.pop(oid, None)
        if mine is not None:
            rt.live.obstacles.pop(mine, None)
            rt._rebuild_world()
            rt.stack.world.reset_virtual()

    def do_patch_dw(self, changes: dict[str, Any]) -> None:
        rt = self.rt
        if rt._replay_dw:
            rt._apply_config(replace(rt.config, dw=dw_patched(rt.config, changes).dw))

    def do_stop(self, seq: int) -> None:
        self.rt._stop_event.set()

    def do_resume(self) -> None:
        self.rt._stop_event.clear()
        self.rt.loop.safety.request_clear()

    def do_map(self, grid: OccupancyGrid) -> None:
        rt = self.rt
        rt.stack.set_map(grid)
        rt._map_cache = None
        rt.stack.replan_mission(rt.clock.now())

    def do_control(self, cmd: Command, seq: int) -> None:  # pragma: no cover - apply() skips
        pass


__all__ = ["CommandError", "ConsoleClock", "ConsoleRuntime", "ConsoleSnapshot", "MapLayers",
           "ObstacleInfo", "SPEEDS", "Mode"]
