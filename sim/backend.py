"""The simulator backend: vessel dynamics, LIDAR and motion capture behind ``Backend``.

Physics advances lazily to the clock's time on every ``read()``/``command()``, in fixed
steps of ``loop.sim_dt_s``; sensors sample at their own rates on that time axis.  Under a
:class:`console.runtime.loop.SimClock` a run is deterministic for a seed; under a wall clock the
same code runs in real time for the console.
"""

from __future__ import annotations

import math

import numpy as np

from console.config import Config
from console.gnc.grid import OccupancyGrid
from console.gnc.types import Scan, SensorFrame
from sim.lidar import Lidar
from sim.mocap import MotionCapture
from console.missions.obstacles import ObstacleWorld
from console.missions.scenario import Scenario
from sim.slam_sim import SimulatedSlam
from sim.vessel import VesselModel, VesselState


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
        c = g.world_to_cell(xy)
        nx, ny = g.shape
        w = self.window
        i0, i1 = max(0, c[0] - w), min(nx, c[0] + w + 1)
        j0, j1 = max(0, c[1] - w), min(ny, c[1] + w + 1)
        if i0 < i1 and j0 < j1:
            sub = self.occ[i0:i1, j0:j1]
            if sub.any():
                ii, jj = np.nonzero(sub)
                centres = g.cell_to_world(np.stack([ii + i0, jj + j0], axis=1))
                h = 0.5 * g.resolution
                dx = np.maximum(np.abs(xy[0] - centres[:, 0]) - h, 0.0)
                dy = np.maximum(np.abs(xy[1] - centres[:, 1]) - h, 0.0)
                return float(np.min(np.hypot(dx, dy)))
        if 0 <= c[0] < nx and 0 <= c[1] < ny:
            return float(self.edt[c[0], c[1]] - 0.5 * np.sqrt(2) * g.resolution)
        return float(w * g.resolution)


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
        self.dt = config.loop.sim_dt_s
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
    def _sample_sensors(self) -> None:
        t = self.t
        m = self.mocap.measure(t, self.state.eta, self._rng_mocap)
        if m is not None:
            self._pose = m
            self._pose_t = t
            self._pose_new = True
        sl = self.slam.measure(t, self.state.eta, self._rng_slam)
        if sl is not None:
            self._slam = sl.pose
            self._slam_t = sl.t
            self._slam_new = True
        if t + 1e-12 >= self._next_scan:
            self._scan = self.lidar.read(self.state.eta, t, self._rng_lidar)
            self._scan_t = t
            self._scan_pose = self.state.eta.copy()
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
        while self.t + 1e-12 < t_target:
            dt = min(self.dt, t_target - self.t)
            prev = self.state.eta[:2].copy()
            f = self._actuate(dt) if self._act else self.f_cmd
            tau_ext, current = self._disturb(dt)
            self.state = self.model.step(self.state, f, dt, tau_ext, current)
            self.t += dt
            self.distance_m += float(np.hypot(*(self.state.eta[:2] - prev)))
            self._sample_sensors()
        self._update_clearance()

    def clearance(self, t: float | None = None, xy: np.ndarray | None = None) -> float:
        """Hull clearance [m] to the nearest wall or obstacle (virtual ones included)."""
        t = self.t if t is None else t
        xy = self.state.eta[:2] if xy is None else xy
        hull = self.config.vessel.hull_radius_m
        d = self.walls.distance(xy)
        if self.scenario.obstacles:
            d = min(d, float(self.world.signed_distance(xy[None, :], t, include_virtual=True)[0]))
        return d - hull

    def _update_clearance(self) -> None:
        c = self.clearance()
        if c < self.min_clearance_m:
            self.min_clearance_m = c
            self.min_clearance_at_s = self.t
        if c < 0 and not self.collided:
            self.collided = True
            self.collided_at_s = self.t

    # ----------------------------------------------------------------- Backend
    def read(self) -> SensorFrame:
        self._advance_to(self.clock.now())
        f = SensorFrame(
            t=self.t,
            pose=None if self._pose is None else self._pose.copy(), pose_t=self._pose_t,
            pose_new=self._pose_new,
            scan=self._scan, scan_t=self._scan_t, scan_new=self._scan_new,
            scan_pose=self._scan_pose,
            slam_pose=None if self._slam is None else self._slam.copy(), slam_t=self._slam_t,
            slam_new=self._slam_new,
        )
        self._pose_new = False
        self._slam_new = False
        self._scan_new = False
        return f

    def command(self, thrust: np.ndarray) -> None:
        self._advance_to(self.clock.now())
        f = np.asarray(thrust, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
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
