"""The hardware backend: RPLIDAR + Arduino thruster board + Qualisys behind one Backend.

Each device lives in its own daemon thread that owns its port, reconnects when the device
comes back, and hands its newest sample over through a one-slot "latest" reference (a tuple
replaced atomically). :meth:`HardwareBackend.read` and :meth:`HardwareBackend.command` only
read or replace those references, so the control loop never waits on a device: a serial
timeout, an ACK retry or a QTM reconnect costs the device's thread, not the loop.

Device faults (a port that vanishes, a LIDAR that stops sending or reports health "error",
a thruster board that stops acknowledging) are listed in ``SensorFrame.faults``; the stack's
failsafe stops the motors on any of them (``console/gnc/stack.py``). The thruster thread has
its own guard too: a command older than 0.25 s (the loop died or hangs) is
replaced by zero thrust, and the board's firmware zeroes the motors when no valid command
arrives for 0.5 s (``firmware/README.md``). See ``docs/hardware.md``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from console.clocks import device_priority, start_thread
from console.config import Config, HardwareConfig
from console.gnc.types import Scan, SensorFrame
from console.io.rplidar import RPLidar, RplidarError, resample_360
from console.io.thrusters import ThrusterLink, ThrusterLinkError

# device states
OFF = "off"            # not configured
CONNECTING = "connecting"
OK = "ok"
LOST = "lost"          # was there, is gone (port vanished, no data, link timeouts)
ERROR = "error"        # answers, but reports a fault (LIDAR health "error", wrong body)

CONNECT_GRACE_S = 5.0
"""A configured device still not connected after this long is a fault."""


class HardwareError(ValueError):
    """Bad device configuration (e.g. a malformed QTM address); the message says which."""


@dataclass(frozen=True)
class DeviceStatus:
    name: str
    address: str
    state: str
    message: str = ""
    since: float = 0.0
    """time.monotonic() of the last state change."""
    samples: int = 0
    reconnects: int = 0

    def as_dict(self) -> dict:
        return {"address": self.address, "state": self.state, "message": self.message,
                "for_s": round(time.monotonic() - self.since, 2), "samples": self.samples,
                "reconnects": self.reconnects}


def parse_qtm_address(addr: str) -> tuple[str, int]:
    """"host:port" or "host" (port 22223) → (host, port)."""
    a = addr.strip()
    if not a:
        raise HardwareError("empty QTM address")
    host, sep, port = a.rpartition(":")
    if not sep:
        return a, 22223
    try:
        p = int(port)
    except ValueError:
        raise HardwareError(f"QTM address {addr!r}: port {port!r} is not a number") from None
    if not 0 < p < 65536 or not host:
        raise HardwareError(f"QTM address {addr!r}: expected HOST:PORT")
    return host, p


class _Device:
    """State bookkeeping shared by the device threads."""

    def __init__(self, name: str, address: str, stop: threading.Event) -> None:
        self.name = name
        self.address = address
        self._stop = stop
        self.status = DeviceStatus(name, address, CONNECTING if address else OFF, "",
                                   time.monotonic())
        self.thread: threading.Thread | None = None

    def _set(self, state: str, message: str = "", *, sample: bool = False,
             reconnect: bool = False) -> None:
        st = self.status
        self.status = DeviceStatus(
            self.name, self.address, state, message,
            time.monotonic() if state != st.state else st.since,
            st.samples + (1 if sample else 0), st.reconnects + (1 if reconnect else 0))

    def fault(self) -> str | None:
        """The device's fault line, or None. Still connecting counts after a grace period."""
        st = self.status
        if st.state in (LOST, ERROR) or (
                st.state == CONNECTING and time.monotonic() - st.since > CONNECT_GRACE_S):
            return f"{self.name}: {st.message or st.state}"
        return None

    def wait(self, s: float) -> bool:
        """Sleep ``s`` unless stopping; True when stopping."""
        return self._stop.wait(s)


class LidarDevice(_Device):
    def __init__(self, address: str, hw: HardwareConfig, beams: int, stop: threading.Event) -> None:
        super().__init__("lidar", address, stop)
        self.hw = hw
        self.beams = beams
        self.latest: tuple[float, np.ndarray, int] | None = None
        """(time.monotonic(), ranges (beams,), sequence number)."""
        self.info = None
        self.health = None
        self._seq = 0

    def run(self) -> None:
        hw = self.hw
        first = True
        while not self._stop.is_set():
            lid = None
            try:
                lid = RPLidar(self.address, baudrate=hw.lidar_baudrate, timeout=hw.lidar_timeout_s)
                self.health = lid.get_health()
                if self.health.status == 2:
                    self._set(ERROR, f"health error, code 0x{self.health.error_code:04X}")
                    lid.reset()
                    lid.close()
                    if self.wait(hw.reconnect_s):
                        break
                    continue
                self.info = lid.get_info()
                lid.start_motor(hw.lidar_motor, hw.lidar_motor_pwm)
                lid.start_scan()
                self._set(OK, "", reconnect=not first)
                first = False
                for rev in lid.iter_revolutions():
                    if self._stop.is_set():
                        break
                    scan = resample_360(rev, 0.0, self.beams)
                    self._seq += 1
                    self.latest = (time.monotonic(), scan, self._seq)
                    self._set(OK, sample=True)
            except RplidarError as e:
                if self._stop.is_set():
                    break
                self._set(CONNECTING if first else LOST, str(e))
            except Exception as e:  # noqa: BLE001 - whatever a dying port raises, it is lost
                if self._stop.is_set():
                    break
                self._set(CONNECTING if first else LOST, f"{type(e).__name__}: {e}")
            finally:
                if lid is not None:
                    try:
                        lid.close()
                    except Exception:  # noqa: BLE001 - a vanished port may fail any way
                        pass
            if self.wait(hw.reconnect_s):
                break


class ThrusterDevice(_Device):
    def __init__(self, address: str, hw: HardwareConfig, stop: threading.Event) -> None:
        super().__init__("thrusters", address, stop)
        self.hw = hw
        self.command: tuple[float, np.ndarray] = (time.monotonic(), np.zeros(3))
        """(time.monotonic(), thrust (3,) N): replaced by the loop, read by the thread."""
        self.sent_thrust = np.zeros(3)
        self.stale_zeroed = 0
        self.link: ThrusterLink | None = None

    def run(self) -> None:
        hw = self.hw
        period = 1.0 / hw.command_hz
        stale_s = max(0.25, 3.0 * period)
        first = True
        while not self._stop.is_set():
            link = ThrusterLink(self.address, baudrate=hw.thrusters_baudrate,
                                table=hw.thrust_table)
            try:
                link.open()
                link.angles_deg = tuple(float(a) for a in hw.thruster_angles_deg)
                self.link = link
                self._set(OK, "", reconnect=not first)
                first = False
                nxt = time.monotonic()
                while not self._stop.is_set():
                    t_cmd, f = self.command
                    if time.monotonic() - t_cmd > stale_s:
                        if np.any(f != 0.0):
                            self.stale_zeroed += 1
                        f = np.zeros(3)
                    link.send_thrust(f)
                    self.sent_thrust = f
                    self._set(OK, sample=True)
                    nxt += period
                    dt = nxt - time.monotonic()
                    if dt < -period:
                        nxt = time.monotonic()
                    elif dt > 0 and self.wait(dt):
                        break
            except ThrusterLinkError as e:
                if not self._stop.is_set():
                    self._set(CONNECTING if first else LOST, str(e))
            except Exception as e:  # noqa: BLE001 - whatever a dying port raises, it is lost
                if not self._stop.is_set():
                    self._set(CONNECTING if first else LOST, f"{type(e).__name__}: {e}")
            finally:
                self.link = None
                self.sent_thrust = np.zeros(3)
                try:
                    link.close()  # sends neutral pulses first (best effort)
                except Exception:  # noqa: BLE001 - a vanished port may fail any way
                    pass
            if self.wait(hw.reconnect_s):
                break


class MocapDevice(_Device):
    """Qualisys through the official SDK; the client runs its own asyncio thread."""

    def __init__(self, address: str, hw: HardwareConfig, stop: threading.Event) -> None:
        super().__init__("qtm", address, stop)
        self.hw = hw
        self.host, self.port = parse_qtm_address(address)
        self.client = None
        self.latest: tuple[float, np.ndarray, int] | None = None
        self._seq = 0
        o = hw.mocap_to_world
        c, s = math.cos(o[2]), math.sin(o[2])
        self._R = np.array([[c, -s], [s, c]])
        self._o = np.array(o, dtype=float)

    def start(self, rt_priority: int = 0) -> None:
        from console.io.qualisys import QualisysClient

        self.client = QualisysClient(self.host, self.port, self.hw.qtm_body,
                                     reconnect_s=self.hw.reconnect_s, rt_priority=rt_priority)
        self.client.start()

    def poll(self) -> None:
        """Take the newest tracked sample from the client (called from read())."""
        c = self.client
        if c is None:
            return
        samples = c.drain()
        for smp in reversed(samples):
            if smp.pose is not None and np.all(np.isfinite(smp.pose)):
                p = np.asarray(smp.pose, dtype=float)
                xy = self._R @ p[:2] + self._o[:2]
                eta = np.array([xy[0], xy[1], math.remainder(p[2] + self._o[2], 2 * math.pi)])
                self._seq += 1
                self.latest = (smp.t_host, eta, self._seq)
                break
        h = c.health()
        if h.get("connected"):
            self._set(OK, "" if samples or self.latest else "connected, no frame yet",
                      sample=bool(samples))
        else:
            err = h.get("error") or "not connected"
            self._set(LOST if self.status.samples else CONNECTING, str(err))

    def stop(self) -> None:
        if self.client is not None:
            self.client.stop()


class HardwareBackend:
    """The real boat (or the emulators of ``usv-console emulate``) as a GNC Backend."""

    name = "hardware"

    def __init__(self, config: Config, clock, *, lidar: str | None = None,
                 thrusters: str | None = None, qtm: str | None = None) -> None:
        hw = config.hardware
        self.config = config
        self.clock = clock
        self._stop = threading.Event()
        lidar = hw.lidar if lidar is None else lidar
        thrusters = hw.thrusters if thrusters is None else thrusters
        qtm = hw.qtm if qtm is None else qtm
        if not (lidar or thrusters or qtm):
            raise HardwareError("no device given: set --lidar, --thrusters and --qtm (or "
                                "[hardware] lidar/thrusters/qtm in the config)")
        self.lidar = LidarDevice(lidar, hw, config.lidar.beams, self._stop) if lidar else None
        self.thrusters = ThrusterDevice(thrusters, hw, self._stop) if thrusters else None
        self.mocap = MocapDevice(qtm, hw, self._stop) if qtm else None
        self._last_scan_seq = 0
        self._scan: tuple[tuple, Scan] | None = None
        """(the lidar's ``latest`` it was made of, the Scan): one Scan per revolution."""
        self._last_pose_seq = 0
        self._started = False
        self.rt_priority = device_priority(config.loop.rt_priority)
        """The device threads' SCHED_FIFO priority: one below the loop's (0: normal)."""
        self.start()

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        if self._started:
            return
        self._started = True
        for dev in (self.lidar, self.thrusters):
            if dev is not None:
                dev.thread = start_thread(dev.run, name=f"hw-{dev.name}",
                                          rt_priority=self.rt_priority)
        if self.mocap is not None:
            self.mocap.start(rt_priority=self.rt_priority)

    def close(self) -> None:
        """Zero thrust, stop every device thread and close the ports."""
        if self.thrusters is not None:
            self.thrusters.command = (time.monotonic(), np.zeros(3))
            time.sleep(2.0 / self.config.hardware.command_hz)
        self._stop.set()
        for dev in (self.lidar, self.thrusters):
            if dev is not None and dev.thread is not None:
                dev.thread.join(timeout=3.0)
        if self.mocap is not None:
            self.mocap.stop()

    def wait_ready(self, timeout_s: float = 10.0) -> bool:
        """Block until every configured device is OK (for scripts and tests)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.mocap is not None:
                self.mocap.poll()
            if all(d.status.state == OK for d in self.devices_list()) and \
                    (self.lidar is None or self.lidar.latest is not None) and \
                    (self.mocap is None or self.mocap.latest is not None):
                return True
            time.sleep(0.05)
        return False

    def devices_list(self) -> list[_Device]:
        return [d for d in (self.lidar, self.thrusters, self.mocap) if d is not None]

    def devices(self) -> dict[str, dict]:
        """{name: status dict} for the snapshot."""
        return {d.name: d.status.as_dict() for d in self.devices_list()}

    # ---------------------------------------------------------------- Backend
    def _loop_time(self, t_mono: float) -> float:
        return self.clock.now() - (time.monotonic() - t_mono)

    def read(self) -> SensorFrame:
        t = self.clock.now()
        pose = None
        pose_t = float("nan")
        pose_new = False
        if self.mocap is not None:
            self.mocap.poll()
            lt = self.mocap.latest
            if lt is not None:
                pose = lt[1].copy()
                pose_t = self._loop_time(lt[0])
                pose_new = lt[2] != self._last_pose_seq
                self._last_pose_seq = lt[2]
        scan = None
        scan_t = float("nan")
        scan_new = False
        if self.lidar is not None:
            ls = self.lidar.latest
            if ls is not None:
                scan_t = self._loop_time(ls[0])
                scan_new = ls[2] != self._last_scan_seq
                self._last_scan_seq = ls[2]
                if self._scan is None or self._scan[0] is not ls:
                    # resampled in the sensor frame (resample_360): mounted as configured
                    self._scan = (ls, Scan.of(ls[1], self.config.lidar, scan_t))
                scan = self._scan[1]
        faults = tuple(f for f in (d.fault() for d in (self.lidar, self.thrusters)
                                   if d is not None) if f)
        return SensorFrame(t=t, pose=pose, pose_t=pose_t, pose_new=pose_new, scan=scan,
                           scan_t=scan_t, scan_new=scan_new, faults=faults)

    def command(self, thrust: np.ndarray) -> None:
        if self.thrusters is None:
            return
        f = np.asarray(thrust, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            f = np.zeros(3)
        self.thrusters.command = (time.monotonic(), f.copy())

    def stop(self) -> None:
        if self.thrusters is not None:
            self.thrusters.command = (time.monotonic(), np.zeros(3))
