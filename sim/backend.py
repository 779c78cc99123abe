"""The simulator backend: vessel dynamics, LIDAR and motion capture behind ``Backend``.

Physics advances lazily to the clock's time on every ``read()``/``command()``, in fixed
steps of ``loop.sim_dt_s``; sensors sample at their own rates on that time axis.  Under a
:class:`console.runtime.loop.SimClock` a run is deterministic for a seed; under a wall clock the
same code runs in real time for the console.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from console.config import Config
from console.gnc.grid import OccupancyGrid
from console.gnc.types import Scan, SensorFrame
from sim.lidar import Lidar
from sim.mocap import MotionCapture, NormalBlock
from console.missions.obstacles import ObstacleWorld
from console.missions.scenario import Scenario
from sim.slam_sim import SimulatedSlam
from sim.vessel import _P_TAUF, STATE_COLS, VesselModel, VesselState, _rk4, _target


class WallClearance:
    """Exact distance from a point to the nearest occupied cell (a square) of a grid.

    Looks in a window around the point; beyond it, falls back to a precomputed distance
    transform (which is then only a lower bound, but far from any wall).
    """

    def __init__(self, grid: OccupancyGrid, window_m: float = 1.5) -> None:
        from scipy.ndimage import distance_transform_edt

        self.grid = grid
        occ = grid.occupied()
        self.occ = occ
        self.window = int(np.ceil(window_m / grid.resolution))
        if occ.any():
            self.edt = distance_transform_edt(~occ) * grid.resolution
        else:
            self.edt = None

    def distance(self, xy: np.ndarray) -> float:
        g = self.grid
        if self.edt is None:
            return float("inf")
        ox, oy = g.origin
        return float(_wall_distance(self.occ, self.edt, float(xy[0]), float(xy[1]), ox, oy,
                                    float(g.resolution), self.window))

    def distance_xy(self, x: float, y: float) -> float:
        """:meth:`distance` of the point (``x``, ``y``), two floats: the same kernel call
        with the grid's numbers read once (:meth:`kernel_args`)."""
        occ, edt, ox, oy, res, w = self.kernel_args()
        if not occ.size:
            return math.inf
        return _wall_distance(occ, edt, x, y, ox, oy, res, w)

    def kernel_args(self) -> tuple:
        """(occ, edt, origin x, origin y, resolution, window) as :func:`_wall_distance`
        takes them (read once per grid: its origin and resolution do not change); with no
        occupied cell, ``occ`` is empty (the distance is +inf)."""
        a = self.__dict__.get("_args")
        if a is None or a[0] is not self.grid or a[1] is not self.occ or a[2] is not self.edt:
            g = self.grid
            ox, oy = g.origin
            if self.edt is None:
                args = (_NO_WALLS, _NO_EDT, float(ox), float(oy), float(g.resolution), self.window)
            else:
                args = (self.occ, self.edt, float(ox), float(oy), float(g.resolution), self.window)
            a = self._args = (g, self.occ, self.edt, args)
        return a[3]


@numba.njit(cache=True)
def _wall_distance(occ, edt, x, y, ox, oy, res, w):
    """:meth:`WallClearance.distance`: the nearest occupied cell's square within ``w`` cells
    of the point's cell, else the distance transform there (minus half a cell diagonal)."""
    ci = int(math.floor((x - ox) / res))
    cj = int(math.floor((y - oy) / res))
    nx, ny = occ.shape
    i0, i1 = max(0, ci - w), min(nx, ci + w + 1)
    j0, j1 = max(0, cj - w), min(ny, cj + w + 1)
    h = 0.5 * res
    best = math.inf
    found = False
    for i in range(i0, i1):
        for j in range(j0, j1):
            if occ[i, j]:
                # the cell centre as OccupancyGrid.cell_to_world: origin + (index + 0.5) * res
                dx = max(abs(x - (ox + (i + 0.5) * res)) - h, 0.0)
                dy = max(abs(y - (oy + (j + 0.5) * res)) - h, 0.0)
                d = math.hypot(dx, dy)
                if not found or d < best:
                    best = d
                found = True
    if found:
        return best
    if 0 <= ci < nx and 0 <= cj < ny:
        return edt[ci, cj] - 0.5 * math.sqrt(2.0) * res
    return w * res


@numba.njit(cache=True)
def _advance_due(p, s, f_cmd, t, t_end, dt_max, dist, cap, scan_at, mocap_at, slam_at, out,
                 occ, edt, gx, gy, res, w):
    """:func:`sim.vessel.advance` without a force or current (``eps`` = 1e-12) that also
    stops after the first step whose time ``t`` has a sensor due — ``t + 1e-12 >= scan_at
    or not t < mocap_at or not t < slam_at``, the first tests of
    ``SimBackend._sensor_due`` with their thresholds precomputed — so that the caller
    samples the sensors there and goes on from that row. At most ``cap`` steps. The steps
    are the very steps of ``advance`` (the same :func:`sim.vessel._rk4`): stopping and going
    on from a row's values gives the bits of one call.

    Returns (n, d): the number of steps (row ``n - 1`` of ``out`` is the state after the
    last), and, when that step ends the run (``t_end`` reached or ``cap`` steps),
    :func:`_wall_distance` ``(occ, edt, x, y, gx, gy, res, w)`` at its position (+inf with
    ``occ`` empty: no walls), else NaN. One compiled call per control tick, not one per
    step and sensor test plus one for the walls."""
    tg0, tg1, tg2 = _target(p, f_cmd[0]), _target(p, f_cmd[1]), _target(p, f_cmd[2])
    x, y, psi, u, v, r = s[0], s[1], s[2], s[3], s[4], s[5]
    fa0, fa1, fa2 = s[6], s[7], s[8]
    tf = p[_P_TAUF]
    n = 0
    while t + 1e-12 < t_end and n < cap:
        x, y, psi, u, v, r, fa0, fa1, fa2, t, dist = _rk4(
            p, tg0, tg1, tg2, 0.0, 0.0, 0.0, 0.0, 0.0, x, y, psi, u, v, r, fa0, fa1, fa2, t,
            t_end, dt_max, dist, tf)
        o = out[n]
        o[0], o[1], o[2], o[3], o[4], o[5] = x, y, psi, u, v, r
        o[6], o[7], o[8], o[9], o[10] = fa0, fa1, fa2, t, dist
        n += 1
        if t + 1e-12 >= scan_at or not t < mocap_at or not t < slam_at:
            break
    if n == cap or not t + 1e-12 < t_end:
        if occ.size == 0:
            return n, math.inf
        return n, _wall_distance(occ, edt, x, y, gx, gy, res, w)
    return n, math.nan


@numba.njit(cache=True)
def _obstacle_distance(px, py, verts, starts, circ):
    """``ObstacleWorld.signed_distance`` of one point (px, py), bit for bit: the minimum of
    ``hypot(p - c) - r`` over the circles ``circ`` (C, 3) and of the signed point-polygon
    distance over the polygons whose vertices are ``verts[starts[q]:starts[q + 1]]`` (the
    same expressions element by element as ``_polygons_signed_distance``: the clamped
    point-segment distance per edge, the sign from the even-odd crossing count); NaN
    propagates as in numpy's minimum; +inf with no obstacle."""
    cmin = math.inf
    for j in range(circ.shape[0]):
        d = math.hypot(px - circ[j, 0], py - circ[j, 1]) - circ[j, 2]
        if (d < cmin or math.isnan(d)) and not math.isnan(cmin):
            cmin = d
    best = cmin
    npoly = starts.shape[0] - 1
    if npoly > 0:
        pmin = math.inf
        for q in range(npoly):
            i0, i1 = starts[q], starts[q + 1]
            dmin = math.inf
            cross = 0
            for k in range(i0, i1):
                kb = k + 1 if k + 1 < i1 else i0  # np.roll(v, -1): the next vertex
                a0, a1 = verts[k, 0], verts[k, 1]
                b0, b1 = verts[kb, 0], verts[kb, 1]
                e0, e1 = b0 - a0, b1 - a1
                ee = e0 * e0 + e1 * e1
                if not ee > 0.0:
                    ee = 1.0
                wx, wy = px - a0, py - a1
                sg = (wx * e0 + wy * e1) / ee
                if sg < 0.0:
                    sg = 0.0
                elif sg > 1.0:
                    sg = 1.0
                d = math.hypot(wx - sg * e0, wy - sg * e1)
                if (d < dmin or math.isnan(d)) and not math.isnan(dmin):
                    dmin = d
                if (a1 > py) != (b1 > py) and px < a0 + (py - a1) * e0 / e1:
                    cross += 1
            v = -dmin if cross % 2 == 1 else dmin
            if (v < pmin or math.isnan(v)) and not math.isnan(pmin):
                pmin = v
        if (pmin < best or math.isnan(pmin)) and not math.isnan(best):
            best = pmin
    return best


_WARM = [False]
_NO_WALLS = np.zeros((0, 0), dtype=bool)
_NO_EDT = np.zeros((0, 0))


def warmup() -> None:
    """Compile (or load from numba's disk cache) :func:`_obstacle_distance` with the argument
    types of :meth:`SimBackend._obstacle_distance`; the first backend of a process does it
    when it is made, so no run compiles it mid-loop."""
    if not _WARM[0]:
        _WARM[0] = True
        _obstacle_distance(0.0, 0.0, np.array([[1.0, 0.0], [2.0, 0.0], [2.0, 1.0]]),
                           np.array([0, 3], dtype=np.int64), np.array([[0.0, 1.0, 0.2]]))
        for occ in (np.zeros((2, 2), dtype=bool), _NO_WALLS):
            _advance_due(np.ones(22), np.zeros(9), np.zeros(3), 0.0, 0.01, 0.005, 0.0, 3,
                         math.inf, -math.inf, math.inf, np.empty((3, STATE_COLS)), occ,
                         np.zeros((2, 2)), 0.0, 0.0, 0.1, 2)


class SimBackend:
    """A simulated C/S Saucer in the scenario's world."""

    name = "sim"

    def __init__(self, scenario: Scenario, config: Config, clock, seed: int = 0) -> None:
        self.scenario = scenario
        self.config = config
        self.clock = clock
        ss = np.random.SeedSequence(seed)
        # spawn(n) keeps the first streams of spawn(n - 1): old seeds give the same runs
        (self._rng_lidar, self._rng_mocap, self._rng_misc, self._rng_slam, self._rng_act,
         self._rng_gust) = (np.random.default_rng(s) for s in ss.spawn(6))
        self.model = VesselModel(config.vessel)
        self.world: ObstacleWorld = scenario.world()
        self.physical = ObstacleWorld([o for o in scenario.obstacles if not o.virtual])
        self.lidar = Lidar(config.lidar, scenario.truth_map, self.physical)
        faults = scenario.sensors
        self.mocap = MotionCapture(config.mocap, freezes=faults.mocap_freezes,
                                   nan_intervals=faults.mocap_nan)
        self.slam = SimulatedSlam(faults.slam, rate_hz=config.lidar.rate_hz)
        self.walls = WallClearance(scenario.truth_map)
        self._bounds: list[tuple[object, float, np.ndarray | None]] = []
        self._bounds_of: tuple | None = None
        self._clear_key: tuple = ()
        self._dist_of: object = None
        self._dist_active = False
        self.dt = config.loop.sim_dt_s
        self._rows = np.empty((8, STATE_COLS))  # _advance_free's output rows, reused
        self._state_of: VesselState | None = None
        self._state_row: np.ndarray | None = None
        self._mocap_normals = NormalBlock(self._rng_mocap)
        warmup()
        self.reset()

    def reset(self) -> None:
        s = self.scenario
        self.state = VesselState(eta=np.array(s.start, dtype=float), nu=np.zeros(3), thrust=np.zeros(3))
        self.t = 0.0
        self.f_cmd = np.zeros(3)
        vc = self.config.vessel
        self._act = vc.thruster_rate_n_per_s > 0 or vc.thruster_reversal_s > 0
        self._f_act = np.zeros(3)  # the command after the rate limit and reversal dead time
        self._sign = np.zeros(3)
        self._rev_until = np.full(3, -np.inf)
        self._gust = np.zeros(2)
        self.mocap.reset()
        self.slam.reset()
        self._slam: np.ndarray | None = None
        self._slam_t = float("nan")
        self._slam_new = False
        self._scan_period = 1.0 / self.config.lidar.rate_hz
        self._next_scan = 0.0
        self._pose: np.ndarray | None = None
        self._pose_t = float("nan")
        self._pose_new = False
        self._scan: Scan | None = None
        self._scan_t = float("nan")
        self._scan_new = False
        self._scan_pose: np.ndarray | None = None
        self.distance_m = 0.0
        self.min_clearance_m = float("inf")
        self.min_clearance_at_s = 0.0
        self.collided = False
        self.collided_at_s: float | None = None
        self._sample_sensors()
        self._update_clearance()

    def set_obstacles(self, scenario: Scenario) -> None:
        """The operator changed the obstacle set: ``scenario``'s obstacles are the world from
        now on (the LIDAR sees the physical ones); the vessel's state is kept."""
        self.scenario = scenario
        self.world = scenario.world()
        self.physical = ObstacleWorld([o for o in scenario.obstacles if not o.virtual])
        self.lidar.world = self.physical

    def start_at(self, t: float) -> None:
        """Continue a run from time ``t`` (a backend swapped in mid-run): the simulator's
        clock and its next LIDAR scan start there."""
        self.t = float(t)
        self._next_scan = self.t

    # ----------------------------------------------------------------- physics
    def _sample_sensors(self, eta: np.ndarray | None = None) -> None:
        """The sensors at ``self.t`` with the vessel at ``eta`` (default: the current state)."""
        t = self.t
        if eta is None:
            eta = self.state.eta
        # each sensor is asked only past the first "not due" test its own call would do first
        mo = self.mocap
        g = mo._grid
        nt = g._next_t
        if nt is None or not t < nt - g._eps:
            # not copied: _pose is only handed out copied; only the motion capture draws
            # from _rng_mocap, so its normals come in blocks
            nb = self._mocap_normals
            if nb.rng is not self._rng_mocap:  # a generator set from outside: its own block
                nb = self._mocap_normals = NormalBlock(self._rng_mocap)
            m = mo._sample(t, eta, self._rng_mocap, nb)
            if m is not None:
                self._pose = m
                self._pose_t = t
                self._pose_new = True
        sl = self.slam
        if sl.faults.enabled:
            g = sl._grid
            nt = g._next_t
            if nt is None or not t < nt - g._eps:
                s = sl.measure(t, eta, self._rng_slam)
                if s is not None:
                    self._slam = s.pose
                    self._slam_t = s.t
                    self._slam_new = True
        if t + 1e-12 >= self._next_scan:
            self._scan = self.lidar.read(eta, t, self._rng_lidar)
            self._scan_t = t
            self._scan_pose = np.array(eta, dtype=float)
            self._scan_new = True
            self._next_scan += self._scan_period

    def _actuate(self, dt: float) -> np.ndarray:
        """The command the thrusters act on: the rate limit, then no thrust for
        ``thruster_reversal_s`` after a thruster's command changes sign."""
        vc = self.config.vessel
        f = self.f_cmd
        sign = np.sign(f)
        flip = (sign != 0) & (self._sign != 0) & (sign != self._sign)
        if vc.thruster_reversal_s > 0 and flip.any():
            self._rev_until[flip] = self.t + vc.thruster_reversal_s
        self._sign = np.where(sign != 0, sign, self._sign)
        tgt = np.where(self.t < self._rev_until, 0.0, f)
        if vc.thruster_rate_n_per_s > 0:
            step = vc.thruster_rate_n_per_s * dt
            tgt = self._f_act + np.clip(tgt - self._f_act, -step, step)
        self._f_act = tgt
        return tgt

    def _disturb(self, dt: float) -> tuple[np.ndarray | None, tuple[float, float]]:
        """(body-frame force [X, Y, 0], world current) of ``[disturbance]`` over one step."""
        d = self.scenario.disturbance
        if not d.active:
            return None, (0.0, 0.0)
        fw = np.asarray(d.drift_force_n, dtype=float)
        if d.gust_std_n > 0.0:  # first-order Gauss-Markov, exact discretisation
            a = math.exp(-dt / d.gust_tau_s)
            self._gust = a * self._gust + d.gust_std_n * math.sqrt(1.0 - a * a) \
                * self._rng_gust.standard_normal(2)
            fw = fw + self._gust
        c, s = math.cos(self.state.eta[2]), math.sin(self.state.eta[2])
        return np.array([c * fw[0] + s * fw[1], -s * fw[0] + c * fw[1], 0.0]), \
            (float(d.current_mps[0]), float(d.current_mps[1]))

    def _advance_to(self, t_target: float) -> None:
        """Physics steps of ``loop.sim_dt_s`` up to ``t_target``, the sensors sampled after
        each.  Without actuator limits and disturbances (which change from step to step) all
        the steps are one compiled call (sim/vessel.py); the arithmetic is the same."""
        if not self.t + 1e-12 < t_target:
            k = self._clear_key
            if not k or k[0] is not self.state or k[1] != self.t or k[2] is not self.world:
                self._update_clearance()  # else: the clearance of this very state is counted
            return
        model = self.model
        d = self.scenario.disturbance
        if d is not self._dist_of:  # Disturbance is frozen: its ``active`` is kept per object
            self._dist_of, self._dist_active = d, d.active
        if self._act or self._dist_active:
            while self.t + 1e-12 < t_target:
                dt = min(self.dt, t_target - self.t)
                f = self._actuate(dt) if self._act else self.f_cmd
                tau_ext, current = self._disturb(dt)
                rows = model.advance(self.state.row(), f, self.t, t_target, dt, tau_ext, current,
                                     self.distance_m, max_steps=1)
                self._take(rows[0])
        else:  # the wall distance of the new state comes with the steps
            self._update_clearance(self._advance_free(t_target))
            return
        self._update_clearance()

    def _advance_free(self, t_target: float) -> None:
        """The steps without actuator limits or disturbances, with the sensor tests inside the
        compiled steps (:func:`_advance_due`): it stops only at a step where a sensor may be due
        (usually the tick's last), so one compiled call and one sample per tick, and the
        same steps, samples and state (the cap of ``advance``'s rows is kept)."""
        out = self._rows
        cap = int((t_target - self.t) / self.dt) + 2  # VesselModel.advance's row count
        if cap > out.shape[0]:
            out = self._rows = np.empty((cap, out.shape[1]))
        st = self.state
        s = self._state_row
        if st is not self._state_of or st.eta.base is not s or st.nu.base is not s \
                or st.thrust.base is not s:
            s = st.row()  # a state set from outside: its own values
        f = self.f_cmd
        if type(f) is not np.ndarray or not f.flags.c_contiguous:  # as VesselModel.advance's
            f = np.ascontiguousarray(f, dtype=float)                # ascontiguousarray
        p, dt, t, dist = self.model.params, self.dt, self.t, self.distance_m
        occ, edt, gx, gy, res, w = self.walls.kernel_args()
        while True:
            n, dw = _advance_due(p, s, f, t, t_target, dt, dist, cap, *self._due_at(), out,
                                 occ, edt, gx, gy, res, w)
            cap -= n
            row = out[n - 1]
            t, dist = row[9:11].tolist()
            if cap == 0 or not t + 1e-12 < t_target:  # the last step: _take(row)
                self.state = st = VesselState.of_row(row)
                self._state_of, self._state_row = st, st.eta.base
                self.t, self.distance_m = t, dist
                if self._sensor_due(t):
                    self._sample_sensors()
                return dw
            self.t = t  # a step inside the tick with a sensor due: sample its state
            if self._sensor_due(t):
                self._sample_sensors(row[0:3])
            s = row[0:9]  # read by the next call before it writes out[0]

    def _due_at(self) -> tuple[float, float, float]:
        """The thresholds of :meth:`_sensor_due`'s tests for :func:`_advance_due`: the next
        scan, and ``next_t - eps`` of the motion capture's and the SLAM's sample grids
        (-inf: due at once; +inf: the SLAM is off)."""
        g = self.mocap._grid
        nt = g._next_t
        m = -math.inf if nt is None else nt - g._eps
        sl = self.slam
        if sl.faults.enabled:
            g = sl._grid
            nt = g._next_t
            c = -math.inf if nt is None else nt - g._eps
        else:
            c = math.inf
        return self._next_scan, m, c

    def _sensor_due(self, t: float) -> bool:
        """Would :meth:`_sample_sensors` at ``t`` take any sample? False only when every
        sensor's own first test says "not due" (the tests ``measure`` and the scan do first,
        which change nothing), so skipping the call then changes nothing."""
        if t + 1e-12 >= self._next_scan:
            return True
        g = self.mocap._grid
        nt = g._next_t
        if nt is None or not t < nt - g._eps:
            return True
        sl = self.slam
        if sl.faults.enabled:
            g = sl._grid
            nt = g._next_t
            if nt is None or not t < nt - g._eps:
                return True
        return False

    def _take(self, row: np.ndarray) -> None:
        """A physics step's output row becomes the state; the sensors sample it."""
        self.state = st = VesselState.of_row(row)
        self._state_of, self._state_row = st, st.eta.base  # the row the state's arrays view
        t, self.distance_m = row[9:11].tolist()
        self.t = t
        if self._sensor_due(t):
            self._sample_sensors()

    def clearance(self, t: float | None = None, xy: np.ndarray | None = None) -> float:
        """Hull clearance [m] to the nearest wall or obstacle (virtual ones included)."""
        t = self.t if t is None else t
        xy = self.state.eta[:2] if xy is None else xy
        hull = self.config.vessel.hull_radius_m
        d = self.walls.distance(xy)
        if self.scenario.obstacles:
            d = min(d, self._obstacle_distance(float(xy[0]), float(xy[1]), t))
        return d - hull

    def _obstacle_distance(self, x: float, y: float, t: float) -> float:
        """``self.world.signed_distance([[x, y]], t, include_virtual=True)[0]``, the same
        number, from the compiled :func:`_obstacle_distance` and the cached local shapes
        (the world vertices ``local + position(t)`` = ``polygon(t)`` written into fresh
        buffers, so concurrent callers do not share them)."""
        self._obstacle_shapes()
        verts, starts, circ, where = self._shape_buf
        verts, circ = np.empty_like(verts), circ.copy()  # circ holds the radii
        for o, _r, loc, k in where:
            p = o.position(t)
            if loc is None:
                circ[k, 0], circ[k, 1] = p[0], p[1]
            else:
                np.add(loc, p, out=verts[starts[k]:starts[k + 1]])
        return float(_obstacle_distance(x, y, verts, starts, circ))

    def _obstacle_shapes(self) -> list[tuple[object, float, np.ndarray | None]]:
        """(obstacle, radius of a circle about its position that holds it, its
        ``local_polygon()`` or None for a circle) of every obstacle of the world:
        |p - position(t)| - radius is a lower bound of its signed distance (the shapes move
        rigidly with their position), and ``local + position(t)`` is ``polygon(t)``."""
        obs = self.world.obstacles  # a tuple: a new one whenever the set changes
        if self._bounds_of is not obs:
            out = []
            for o in obs:
                loc = o.local_polygon()
                r = float(o.radius) if loc is None else float(np.max(np.hypot(loc[:, 0], loc[:, 1])))
                out.append((o, r, None if o.kind == "circle" else loc))
            self._bounds, self._bounds_of = out, obs
            # the buffers of _obstacle_distance: polygons in order, circles in order
            polys = [loc for _o, _r, loc in out if loc is not None]
            starts = np.zeros(len(polys) + 1, dtype=np.int64)
            np.cumsum([len(v) for v in polys], out=starts[1:])
            verts = np.zeros((int(starts[-1]), 2))
            circ = np.array([[0.0, 0.0, float(o.radius)] for o, _r, loc in out if loc is None],
                            dtype=float).reshape(-1, 3)
            where, kp, kc = [], 0, 0
            for o, r, loc in out:
                if loc is None:
                    where.append((o, r, None, kc))
                    kc += 1
                else:
                    where.append((o, r, loc, kp))
                    kp += 1
            self._shape_buf = (verts, starts, circ, where)
        return self._bounds

    def _update_clearance(self, dw: float | None = None) -> None:
        """The minimum clearance, its time and the collision flag with the current state;
        ``dw``: the wall distance at its position, if already known."""
        self._clear_key = (self.state, self.t, self.world)
        eta = self.state.eta
        x, y = float(eta[0]), float(eta[1])
        hull = self.config.vessel.hull_radius_m
        if dw is None:
            dw = self.walls.distance_xy(x, y)  # clearance()'s wall distance, computed once
        if self.scenario.obstacles:
            if math.isfinite(self.min_clearance_m):
                # Skip the exact obstacle distance when even a lower bound of it cannot give
                # a new minimum: the minimum, its time and the collision flag come out the same.
                lb = dw
                for o, r, _loc in self._obstacle_shapes():
                    p = o.position(self.t)
                    lb = min(lb, math.hypot(x - float(p[0]), y - float(p[1])) - r - 1e-9)
                if lb - hull >= self.min_clearance_m:
                    return
            c = min(dw, self._obstacle_distance(x, y, self.t)) - hull  # = clearance()
        else:
            c = dw - hull
        if c < self.min_clearance_m:
            self.min_clearance_m = c
            self.min_clearance_at_s = self.t
        if c < 0 and not self.collided:
            self.collided = True
            self.collided_at_s = self.t

    # ----------------------------------------------------------------- Backend
    def read(self) -> SensorFrame:
        self._advance_to(self.clock.now())
        f = SensorFrame.of_fields(
            self.t, None if self._pose is None else self._pose.copy(), self._pose_t,
            self._pose_new, self._scan, self._scan_t, self._scan_new, self._scan_pose,
            None if self._slam is None else self._slam.copy(), self._slam_t, self._slam_new,
        )
        self._pose_new = False
        self._slam_new = False
        self._scan_new = False
        return f

    def command(self, thrust: np.ndarray) -> None:
        self._advance_to(self.clock.now())
        f = np.asarray(thrust, dtype=float)
        if f.shape != (3,):
            f = np.zeros(3)
        else:
            f0, f1, f2 = f.tolist()
            if not (math.isfinite(f0) and math.isfinite(f1) and math.isfinite(f2)):
                f = np.zeros(3)
        p = self.config.vessel.command_dropout_prob
        if p > 0.0 and self._rng_act.random() < p:
            return  # lost on the way: the thrusters keep the previous command
        self.f_cmd = f

    def stop(self) -> None:
        self.f_cmd = np.zeros(3)

    # ----------------------------------------------------------------- truth
    def truth_velocity_world(self) -> np.ndarray:
        psi = self.state.eta[2]
        u, v = self.state.nu[:2]
        c, s = np.cos(psi), np.sin(psi)
        return np.array([c * u - s * v, s * u + c * v])

    def moving_obstacle_positions(self, t: float | None = None) -> list[np.ndarray]:
        t = self.t if t is None else t
        return [o.position(t) for o in self.scenario.obstacles if o.moving]
