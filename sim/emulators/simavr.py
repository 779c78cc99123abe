"""The thruster board as its real firmware on a simulated ATmega2560 (issue #22).

:class:`SimavrBoard` runs ``firmware/build/simavr_harness`` (simavr, the compiled
``firmware/thruster_link`` sketch) behind a pty that this side owns: it opens the pair, hands
the master end to the harness and keeps the slave open, and :attr:`port` is the path a host
opens like ``/dev/ttyACM0``. The harness reports on stdout, each line stamped with the
simulated MCU clock (cycles at 16 MHz):

* ``P <cycle> <pin> <width>``: the pulse width (cycles) on an RC pin, when it changes;
* ``T``/``R <cycle> <hex>``: each byte the firmware sends / each byte its UART receives;
* ``C <cycle>``: the clock, every 10 ms of MCU time.

So :attr:`pulses` (ESC µs, pins 9, 10, 11), :attr:`servo_us` (pins 3, 5, 6) and the STATUS
notices the firmware sent (:attr:`timeouts`) come from the firmware itself, and every
timing can be read on the MCU clock rather than the wall clock (:attr:`pulse_log`,
:attr:`tx_log`, :meth:`frames_sent`).

:class:`FirmwareWorld` is :class:`sim.emulators.world.EmulatedWorld` with this board in place
of the Python emulator: host driver → real firmware → pulse widths → thrust table → vessel
(``usv-console emulate --firmware simavr``).

:func:`firmware_unavailable` says why the board cannot run here (no AVR toolchain, no
Arduino core, no simavr), or builds it (``make -C firmware``) and returns ``None``.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import threading
import time
import tty
from pathlib import Path

from console.io.thrusters import NEUTRAL_US, T_ACK, T_STATUS, FrameDecoder
from sim.emulators.world import EmulatedWorld

REPO = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = REPO / "firmware"
BUILD_DIR = FIRMWARE_DIR / "build"
HARNESS = BUILD_DIR / "simavr_harness"
ELF = BUILD_DIR / "thruster_link.elf"
ARDUINO_CORE = Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h")
SIMAVR_HEADER = Path("/usr/include/simavr/sim_avr.h")

F_CPU = 16_000_000
SERVO_PINS = (3, 5, 6)
ESC_PINS = (9, 10, 11)
# the sketch's placeholder servo map: -180…180° ↔ SERVO_MIN_US…SERVO_MAX_US
SERVO_MIN_US, SERVO_MAX_US = 544, 2400

_build_lock = threading.Lock()


class FirmwareError(RuntimeError):
    """The firmware could not be built or the harness died."""


def toolchain_missing() -> str | None:
    """What is missing to build and run the firmware in simavr (``None``: nothing)."""
    need = []
    if shutil.which("avr-g++") is None:
        need.append("gcc-avr avr-libc")
    if not ARDUINO_CORE.exists():
        need.append("arduino-core-avr")
    if not SIMAVR_HEADER.exists():
        need.append("simavr libsimavr-dev libsimavrparts1")
    if shutil.which("make") is None or shutil.which("cc") is None:
        need.append("make gcc")
    if need:
        return "firmware-in-the-loop needs Debian packages: apt-get install " + " ".join(need)
    return None


def build(timeout_s: float = 300.0) -> None:
    """``make -C firmware`` (a no-op when the image and harness are up to date). Serialised
    between processes (two pytest workers) by a lock file in the build directory."""
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with _build_lock, open(BUILD_DIR / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        r = subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), "all"], capture_output=True,
                           text=True, timeout=timeout_s)
    if r.returncode != 0 or not HARNESS.exists() or not ELF.exists():
        raise FirmwareError(f"make -C firmware failed ({r.returncode}):\n"
                            f"{r.stdout[-2000:]}{r.stderr[-4000:]}")


def firmware_unavailable() -> str | None:
    """``None`` when the board can run (built now if it was not), else the reason."""
    why = toolchain_missing()
    if why:
        return why
    try:
        build()
    except (FirmwareError, OSError, subprocess.SubprocessError) as e:
        return f"the firmware did not build: {e}"
    return None


def servo_us_to_cdeg(us: float) -> int:
    """Inverse of the sketch's placeholder servo map (µs → centi-degrees)."""
    return int(round((us - SERVO_MIN_US) * 36000.0 / (SERVO_MAX_US - SERVO_MIN_US) - 18000.0))


class SimavrBoard:
    """The real thruster_link firmware in simavr, on a pty (``with`` closes it).

    ``speed``: MCU time per wall time, 1 = real time (for a host with wall-clock timeouts),
    0 = as fast as the simulator goes (for tests that read every time on the MCU clock).
    ``trace_uart`` logs every byte with its cycle (needed for :meth:`frames_sent`,
    :attr:`timeouts`). ``tolerance_cycles``: a pulse is reported when its width moves by more
    than that from the last one reported (0: every pulse).
    """

    def __init__(self, *, speed: float = 1.0, trace_uart: bool = True,
                 tolerance_cycles: int = 8, rt_priority: int = 0,
                 harness: Path | str = HARNESS, elf: Path | str = ELF) -> None:
        for f in (harness, elf):
            if not Path(f).exists():
                raise FirmwareError(f"{f} is missing: run `make -C firmware` "
                                    f"({toolchain_missing() or 'toolchain present'})")
        self.speed = float(speed)
        self.cycle = 0
        """The newest MCU cycle the harness reported."""
        self.widths_us: dict[int, float] = {}
        """Latest pulse width per pin [µs] (absent until the pin's first pulse)."""
        self.pulse_log: list[tuple[int, int, float]] = []
        """(cycle of the falling edge, pin, width µs), one per reported pulse."""
        self.tx_log: list[tuple[int, int]] = []
        self.rx_log: list[tuple[int, int]] = []
        self.tx = bytearray()
        self.notices: list[tuple[int, bytes]] = []
        """(cycle of its first byte, payload) of each STATUS frame the firmware sent."""
        self.acks = 0
        self.timeouts = 0
        self.timeout_times: list[float] = []
        """time.monotonic() when each STATUS notice was parsed (wall, for old callers)."""
        self.exited: str | None = None
        self._decoder = FrameDecoder()
        self._cond = threading.Condition()
        master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        cmd = [str(harness), "--fd", str(master), "--speed", f"{self.speed:g}",
               "--tolerance", str(int(tolerance_cycles)), "--clock-ms", "10", str(elf)]
        if trace_uart:
            cmd.insert(-1, "--trace-uart")
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, pass_fds=(master,))
        finally:
            os.close(master)  # the harness holds the master end now
        if rt_priority > 0 and self.speed > 0:  # a real-time board sleeps most of each ms
            try:
                os.sched_setscheduler(self._proc.pid, os.SCHED_FIFO,
                                      os.sched_param(int(rt_priority)))
            except (OSError, AttributeError):
                pass
        self.stderr_tail = b""
        """The harness's last 4 KiB of stderr (simavr's own errors), drained so it never
        blocks on a full pipe."""
        self._reader = threading.Thread(target=self._read, name="simavr-board", daemon=True)
        self._reader.start()
        self._err_reader = threading.Thread(target=self._drain_stderr, name="simavr-stderr",
                                            daemon=True)
        self._err_reader.start()

    # ---------------------------------------------------------------- what the board does
    @property
    def pulses(self) -> list[int]:
        """ESC pulse widths [µs] on pins 9, 10, 11 (neutral until their first pulse)."""
        return [int(round(self.widths_us.get(p, NEUTRAL_US))) for p in ESC_PINS]

    @property
    def servo_us(self) -> list[float]:
        return [self.widths_us.get(p, float("nan")) for p in SERVO_PINS]

    @property
    def angles_cdeg(self) -> list[int]:
        return [servo_us_to_cdeg(u) if u == u else 0 for u in self.servo_us]

    def mcu_time(self) -> float:
        """The simulated MCU clock [s]."""
        return self.cycle / F_CPU

    def frames_sent(self) -> list[tuple[int, object]]:
        """(cycle, Frame) for every frame the firmware sent so far; the cycle is that of the
        frame's first byte, which the firmware writes to the UART as it decides to send
        (the rest follow at the line rate)."""
        dec = FrameDecoder()
        out = []
        with self._cond:
            log = list(self.tx_log)
        for i, (_, b) in enumerate(log):
            for fr in dec.feed(bytes([b])):
                first = i - (6 + len(fr.payload) - 1)  # a frame's bytes are sent back to back
                out.append((log[max(first, 0)][0], fr))
        return out

    def widths_after(self, pin: int, cycle: int) -> list[tuple[int, float]]:
        with self._cond:
            return [(c, w) for c, p, w in self.pulse_log if p == pin and c > cycle]

    def wait_for(self, pred, timeout: float = 20.0) -> bool:
        """Wait (wall ``timeout``, generous) until ``pred()`` holds; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0 or self.exited:
                    return bool(pred())
                self._cond.wait(min(left, 0.1))
        return True

    def wait_mcu(self, seconds: float, timeout: float = 60.0) -> bool:
        """Wait until the MCU clock has run ``seconds`` on from now."""
        target = self.cycle + int(seconds * F_CPU)
        return self.wait_for(lambda: self.cycle >= target, timeout)

    # ---------------------------------------------------------------- harness output
    def _read(self) -> None:
        for raw in self._proc.stdout:
            parts = raw.split()
            if len(parts) < 2:
                continue
            kind = parts[0]
            if kind not in (b"P", b"T", b"R", b"C", b"X"):
                continue  # the header, "Loaded N .text …" from simavr itself
            try:
                cyc = int(parts[1])
            except ValueError:
                continue
            with self._cond:
                self.cycle = max(self.cycle, cyc)
                if kind == b"P" and len(parts) == 4:
                    pin, us = int(parts[2]), int(parts[3]) / (F_CPU / 1e6)
                    self.widths_us[pin] = us
                    self.pulse_log.append((cyc, pin, us))
                elif kind == b"T" and len(parts) == 3:
                    b = int(parts[2], 16)
                    self.tx_log.append((cyc, b))
                    self.tx.append(b)
                    for fr in self._decoder.feed(bytes([b])):
                        if fr.ftype == T_STATUS:  # stamped with its first byte's cycle
                            k = max(len(self.tx_log) - (6 + len(fr.payload)), 0)
                            self.notices.append((self.tx_log[k][0], fr.payload))
                            self.timeouts += 1
                            self.timeout_times.append(time.monotonic())
                        elif fr.ftype == T_ACK:
                            self.acks += 1
                elif kind == b"R" and len(parts) == 3:
                    self.rx_log.append((cyc, int(parts[2], 16)))
                elif kind == b"X":
                    self.exited = raw.decode(errors="replace").strip()
                self._cond.notify_all()
        with self._cond:
            if self.exited is None:
                self.exited = f"harness ended (rc {self._proc.poll()})"
            self._cond.notify_all()

    def _drain_stderr(self) -> None:
        for line in self._proc.stderr:
            self.stderr_tail = (self.stderr_tail + line)[-4096:]

    # ---------------------------------------------------------------- life cycle
    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._reader.join(timeout=5.0)
        self._err_reader.join(timeout=5.0)
        for f in (self._proc.stdout, self._proc.stderr):
            if f is not None:
                f.close()
        if self._slave is not None:
            try:
                os.close(self._slave)
            except OSError:
                pass
            self._slave = None

    def __enter__(self) -> "SimavrBoard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FirmwareWorld(EmulatedWorld):
    """:class:`~sim.emulators.world.EmulatedWorld` whose thruster board is the real firmware
    in simavr (real time): the world's thrust comes from the ESC pulses the firmware makes."""

    def _make_arduino(self) -> None:
        self.arduino = SimavrBoard(speed=1.0, trace_uart=True, rt_priority=self.rt_priority)
        self._link("thrusters", self.arduino.port)
