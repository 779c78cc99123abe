"""What every device emulator shares: a raw pty pair, a worker thread, a clean close."""

from __future__ import annotations

import os
import threading
import tty

from console.clocks import start_thread


class PtyDevice:
    """A device on a pseudo-terminal: the host opens :attr:`port` like a serial device.

    Subclasses implement ``_run`` (the device's loop on the non-blocking master fd
    ``_master``, ending when ``_stop`` is set) and call :meth:`_start_pty` at the end of
    their ``__init__``.
    """

    _thread_name = "pty-device"
    rt_priority = 0
    """SCHED_FIFO priority of the device thread (0: normal); set before ``_start_pty``."""

    def _start_pty(self) -> None:
        self._stop = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._thread = start_thread(self._run, name=self._thread_name,
                                    rt_priority=self.rt_priority)

    def _run(self) -> None:  # pragma: no cover - always overridden
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
