"""A simulated world behind the three device emulators (``usv-console emulate``).

The scenario's vessel and obstacles run in wall time (a :class:`sim.backend.SimBackend` on its
own clock, stepped by a physics thread). The devices see it through the real protocols:

* the RPLIDAR emulator (pty) streams the simulated LIDAR's scans as 5-byte nodes;
* the Arduino emulator (pty) receives the host's pulse commands; the world turns its three
  pulses back into thrust through the configured table and applies them (with the sketch's
  0.5 s watchdog: no command → neutral pulses → zero thrust);
* the QTM RT server (loopback TCP) publishes the simulated motion-capture pose (noise and
  freezes of the scenario's ``[sensors]``) as body ``hardware.qtm_body``, 50 Hz.

A host driving these through ``--backend hardware`` drives the simulated boat exactly as it
would drive the real one. ``unplug(device)`` / ``replug(device)`` inject the faults of issue 7
item 5 (the pty pair is closed: the host's port read fails as with a pulled USB cable).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from console.config import Config
from console.io.thrusters import pulse_to_thrust
from console.clocks import WallClock, device_priority, start_thread
from sim.backend import SimBackend
from sim.emulators.arduino import ArduinoEmulator
from sim.emulators.rplidar import RplidarEmulator
from console.missions.scenario import Scenario

PHYSICS_HZ = 200.0


class EmulatedWorld:
    """Scenario world + RPLIDAR, Arduino and QTM emulators, in wall time."""

    def __init__(self, scenario: Scenario, config: Config | None = None, *, seed: int = 0,
                 qtm_port: int = 0, link_dir: str | Path | None = None,
                 qtm_frame: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """``qtm_frame``: where the emulated QTM's lab frame lies in the map frame, ``[dx, dy,
        dψ]`` (m, m, rad; thesis 5.1.3: the cameras are calibrated to the basin, not to the
        map): a map pose η is published as the lab-frame pose R(-dψ)(η - d), so the host
        needs ``hardware.mocap_to_world = qtm_frame`` (found by ``usv-console align``)."""
        from console.gnc.frames import Alignment, apply, invert
        from sim.emulators.qtm import QTMServer

        self._to_lab = invert(Alignment(float(qtm_frame[2]), np.asarray(qtm_frame[:2], float)))
        self._apply = apply

        self.scenario = scenario
        self.config = cfg = config or scenario.config
        self.clock = WallClock()
        self.sim = SimBackend(scenario, cfg, self.clock, seed=seed)
        self.body = cfg.hardware.qtm_body
        self.rt_priority = device_priority(cfg.loop.rt_priority)
        """The emulators' and the physics thread's SCHED_FIFO priority (0: normal): the world
        behind the devices keeps its time while the host under test is overloaded, as a
        real basin does."""
        self._lock = threading.Lock()  # guards self.sim between the physics and pty threads
        self._stop = threading.Event()
        self._scan = np.full(cfg.lidar.beams, np.inf)
        # stable paths: a symlink per serial device, re-pointed by replug()
        self.link_dir = Path(link_dir) if link_dir else Path(tempfile.mkdtemp(prefix="usv-emu-"))
        self.lidar_emu: RplidarEmulator | None = None
        self.arduino: ArduinoEmulator | None = None
        self._make_lidar()
        self._make_arduino()
        self.qtm = QTMServer([self.body], port=qtm_port, rt_priority=self.rt_priority)
        self.qtm_address = self.qtm.start()
        self.published = 0
        self.thrust = np.zeros(3)
        self._thread = start_thread(self._run, name="emulated-world", rt_priority=self.rt_priority)

    # ---------------------------------------------------------------- devices
    def _link(self, name: str, target: str) -> str:
        p = self.link_dir / name
        tmp = self.link_dir / f".{name}.tmp"
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        os.symlink(target, tmp)
        os.replace(tmp, p)
        return str(p)

    def _make_lidar(self) -> None:
        self.lidar_emu = RplidarEmulator(scan_source=self._scan_source,
                                         rate_hz=self.config.lidar.rate_hz, jitter_deg=0.0,
                                         rt_priority=self.rt_priority)
        self._link("lidar", self.lidar_emu.port)

    def _make_arduino(self) -> None:
        self.arduino = ArduinoEmulator(boot_delay=0.1, rt_priority=self.rt_priority)
        self._link("thrusters", self.arduino.port)

    @property
    def lidar_port(self) -> str:
        return str(self.link_dir / "lidar")

    @property
    def thrusters_port(self) -> str:
        return str(self.link_dir / "thrusters")

    def addresses(self) -> dict[str, str]:
        """What ``usv-console emulate`` prints: the pty paths and the QTM server."""
        host, port = self.qtm_address
        return {"lidar": self.lidar_emu.port if self.lidar_emu else "",
                "thrusters": self.arduino.port if self.arduino else "",
                "qtm": f"{host}:{port}",
                "lidar_link": self.lidar_port, "thrusters_link": self.thrusters_port}

    def unplug(self, device: str) -> None:
        """Pull the cable: close the device's pty pair (the stable link then dangles)."""
        if device == "lidar" and self.lidar_emu is not None:
            emu, self.lidar_emu = self.lidar_emu, None
            emu.close()
        elif device == "thrusters" and self.arduino is not None:
            emu, self.arduino = self.arduino, None
            emu.close()
        elif device == "qtm":
            self.qtm.drop_clients()
            self.qtm.stop()
        elif device not in ("lidar", "thrusters"):
            raise ValueError(f"unknown device {device!r}: lidar, thrusters or qtm")

    def replug(self, device: str) -> None:
        """Plug it back: a new pty behind the same link path (or the QTM server again)."""
        if device == "lidar" and self.lidar_emu is None:
            self._make_lidar()
        elif device == "thrusters" and self.arduino is None:
            self._make_arduino()
        elif device == "qtm":
            self.qtm_address = self.qtm.start()  # listens again on the same port

    # ---------------------------------------------------------------- world
    def _scan_source(self) -> np.ndarray:
        return self._scan

    def _run(self) -> None:
        period = 1.0 / PHYSICS_HZ
        table = self.config.hardware.thrust_table
        nxt = time.monotonic()
        while not self._stop.is_set():
            ard = self.arduino
            pulses = ard.pulses if ard is not None else [1500, 1500, 1500]
            f = pulse_to_thrust(np.asarray(pulses, dtype=float), table)
            with self._lock:
                self.sim.command(f)
                fr = self.sim.read()
            self.thrust = f
            if fr.scan_new and fr.scan is not None:
                self._scan = fr.scan.ranges.copy()  # sensor frame, as the RPLIDAR sends
            if fr.pose_new:
                pose = None if fr.pose is None or not np.all(np.isfinite(fr.pose)) else \
                    tuple(float(v) for v in self._apply(self._to_lab, fr.pose))
                try:
                    self.qtm.publish(fr.pose_t, {self.body: pose})
                    self.published += 1
                except Exception:  # noqa: BLE001 - a stopped server (unplugged) takes nothing
                    pass
            nxt += period
            dt = nxt - time.monotonic()
            if dt < -0.1:
                nxt = time.monotonic()
            elif dt > 0:
                self._stop.wait(dt)

    # ---------------------------------------------------------------- truth
    def truth(self) -> dict:
        with self._lock:
            s = self.sim
            return {"t": s.t, "eta": s.state.eta.copy(), "collided": s.collided,
                    "min_clearance_m": s.min_clearance_m, "distance_m": s.distance_m,
                    "clearance_m": s.clearance()}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for emu in (self.lidar_emu, self.arduino):
            if emu is not None:
                emu.close()
        try:
            self.qtm.stop()
        except Exception:  # noqa: BLE001
            pass
        for name in ("lidar", "thrusters"):
            p = self.link_dir / name
            if p.is_symlink():
                p.unlink()

    def __enter__(self) -> "EmulatedWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
