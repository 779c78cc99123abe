"""The console's recordings folder: where the Record toggle writes, what the API lists and serves.

The server chooses every path. A client starts and stops a recording and downloads a
finished one *by name*; a name is only ever looked up in :attr:`RecordingStore.folder`'s
listing (same pattern as the names this module makes, a regular file, not a link), so no
request can read or write any other file (docs/security.md).

Names: ``YYYYmmdd-HHMMSS-<scenario>.mcap`` (UTC), with ``-2``, ``-3`` … when a second
recording starts within the same second.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_FOLDER", "NAME_RE", "RecordingStore", "RecordingStoreError"]

DEFAULT_FOLDER = Path("out") / "recordings"
"""Relative to the directory the console was started in."""

NAME_RE = re.compile(r"^\d{8}-\d{6}(?:-\d{1,3})?-[a-z0-9][a-z0-9_.-]{0,63}\.mcap$")
"""What :meth:`RecordingStore.new_path` makes, and all that :meth:`RecordingStore.path_of`
accepts."""


class RecordingStoreError(ValueError):
    """A name that is not a recording of this folder, or a folder that cannot be made."""


def _slug(name: str) -> str:
    s = re.sub(r"[^a-z0-9_.-]+", "-", str(name).lower()).strip("-.")
    return (s or "run")[:64]


class RecordingStore:
    """One folder of ``*.mcap`` recordings made by the console."""

    def __init__(self, folder: str | Path = DEFAULT_FOLDER) -> None:
        self.folder = Path(folder)
        self._status: dict[str, tuple[tuple[int, int], str]] = {}

    def free_bytes(self) -> int | None:
        """Free space of the folder's file system [bytes] (None when it cannot be read)."""
        import shutil

        try:
            return int(shutil.disk_usage(self.folder if self.folder.is_dir()
                                         else self.folder.parent).free)
        except OSError:
            return None

    def status(self, name: str, active: str | None = None) -> str:
        """``recording`` (being written), ``complete``, ``recovered`` (rebuilt from a file cut
        short, console/recording/repair.py) or ``broken`` (cut short, not rebuilt: never
        served).  Cached per (size, mtime)."""
        if name == active:
            return "recording"
        p = self.folder / name
        try:
            st = p.stat()
        except OSError:
            return "broken"
        key = (int(st.st_size), int(st.st_mtime_ns))
        hit = self._status.get(name)
        if hit is not None and hit[0] == key:
            return hit[1]
        from console.recording.repair import is_complete, recovered_info

        if not is_complete(p):
            val = "broken"
        else:
            val = "recovered" if recovered_info(p) is not None else "complete"
        self._status[name] = (key, val)
        return val

    def recover(self, active: str | None = None) -> list[dict[str, Any]]:
        """Rebuild every recording of the folder that was cut short (its writer killed),
        except ``active``; one ``{name, messages, stopped_at}`` or ``{name, error}`` each.
        The console calls this at start."""
        from console.recording.repair import RecoveryError, is_complete, recover

        out: list[dict[str, Any]] = []
        if not self.folder.is_dir():
            return out
        for p in sorted(self.folder.iterdir()):
            if (not NAME_RE.match(p.name) or p.is_symlink() or not p.is_file()
                    or p.name == active or is_complete(p)):
                continue
            try:
                r = recover(p)
                out.append({"name": p.name, "messages": r["messages"],
                            "stopped_at": r["stopped_at"]})
            except (RecoveryError, OSError) as e:
                out.append({"name": p.name, "error": str(e)})
        return out

    def new_path(self, scenario: str, now: float | None = None) -> Path:
        """A fresh file name for a recording of ``scenario`` (the folder is made if needed)."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RecordingStoreError(f"cannot make the recordings folder {self.folder}: "
                                      f"{e.strerror or e}") from None
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now is None else now))
        slug = _slug(scenario)
        for k in range(1, 1000):
            name = f"{stamp}-{slug}.mcap" if k == 1 else f"{stamp}-{k}-{slug}.mcap"
            p = self.folder / name
            if not p.exists():
                return p
        raise RecordingStoreError("too many recordings started within one second")

    def list(self, active: str | None = None) -> list[dict[str, Any]]:
        """The folder's recordings, newest first: ``{name, bytes, modified_unix_s, active,
        status}`` (:meth:`status`)."""
        if not self.folder.is_dir():
            return []
        out = []
        for p in self.folder.iterdir():
            if not NAME_RE.match(p.name) or p.is_symlink() or not p.is_file():
                continue
            st = p.stat()
            out.append({"name": p.name, "bytes": int(st.st_size),
                        "modified_unix_s": round(st.st_mtime, 3), "active": p.name == active,
                        "status": self.status(p.name, active)})
        out.sort(key=lambda d: (d["modified_unix_s"], d["name"]), reverse=True)
        return out

    def path_of(self, name: str) -> Path:
        """The file of recording ``name``; :class:`RecordingStoreError` for anything else."""
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise RecordingStoreError(f"no recording named {str(name)[:80]!r}: names look like "
                                      "20261216-093000-open-water.mcap")
        p = self.folder / name
        if p.is_symlink() or not p.is_file():
            raise RecordingStoreError(f"no recording named {name!r}")
        return p
