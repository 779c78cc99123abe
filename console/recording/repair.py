"""Recordings cut short (issue 17 item 8): tell a finished MCAP file from one whose writer
died (``kill -9``, power loss), and rebuild a readable file from what reached the disk.

A finished MCAP file ends with its footer record and the magic bytes.  A file whose writer
was killed has neither: everything up to the last whole record is sound (the writer closes
a chunk at least once a second, ``Recorder.flush_s``), the tail is a partial record that the
standard reader stops at with an error.  :func:`recover` reads the file record by record
with ``mcap``'s own stream reader, stops at the first record it cannot read, and writes the
schemas, channels, metadata and messages it got into a new, finished file, with a
``usv-console.recovered`` metadata record that says so.  The damaged original is kept beside
it as ``NAME.broken`` (not a recording name: never listed, never served).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["MAGIC", "RecoveryError", "is_complete", "recover", "recovered_info"]

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts and ends with."""
RECOVERED_KEY = "usv-console.recovered"


class RecoveryError(ValueError):
    """Not an MCAP file at all (no header magic, no readable record): nothing to recover."""


def is_complete(path: str | Path) -> bool:
    """The file starts and ends with the MCAP magic and a footer precedes the end magic
    (what ``Writer.finish`` leaves); False for a file cut short, or any read error."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size < 2 * len(MAGIC) + 29:  # magic, header..., footer (1 + 8 + 20 bytes), magic
            return False
        with open(p, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return False
            f.seek(size - len(MAGIC) - 29)
            tail = f.read(29 + len(MAGIC))
    except OSError:
        return False
    # footer: opcode 0x02, record length 20 (u64 little endian), then 20 bytes
    return tail[-len(MAGIC):] == MAGIC and tail[0] == 0x02 and \
        int.from_bytes(tail[1:9], "little") == 20


def recovered_info(path: str | Path) -> dict[str, Any] | None:
    """The ``usv-console.recovered`` metadata of a finished file, or None."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == RECOVERED_KEY:
                    return dict(m.metadata)
    except Exception:  # noqa: BLE001 - unreadable: not a recovered file
        return None
    return None


def recover(path: str | Path) -> dict[str, Any]:
    """Rebuild ``path`` from its readable records (see the module docstring); returns
    ``{messages, channels, last_log_time_ns, stopped_at, broken}``.  The original moves to
    ``path.broken``; the rebuilt file takes its name (written beside it, then renamed).
    Raises :class:`RecoveryError` when nothing can be read."""
    p = Path(path)
    broken = p.with_name(p.name + ".broken")
    tmp = p.with_name(p.name + ".recovering")
    try:
        src = open(p, "rb")
    except OSError as e:
        raise RecoveryError(f"cannot read {p}: {e.strerror or e}") from None
    try:
        info = _rebuild(src, tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)  # e.g. the disk that cut the recording is still full
        raise
    finally:
        src.close()
    if info is None:
        raise RecoveryError(f"{p.name}: no readable MCAP records")
    info["original_bytes"] = p.stat().st_size
    os.replace(p, broken)
    os.replace(tmp, p)
    return dict(info, broken=str(broken))


def _rebuild(src: Any, tmp: Path) -> dict[str, Any] | None:
    from mcap.records import Channel, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    n = 0
    last = 0
    n_channels = 0
    stopped = "end of the file"
    with open(tmp, "wb") as out:
        w: Writer | None = None
        sch_map: dict[int, int] = {}
        ch_map: dict[int, int] = {}

        def writer(profile: str = "", library: str = "") -> Writer:
            nonlocal w
            if w is None:
                w = Writer(out, compression=CompressionType.ZSTD)
                w.start(profile=profile, library=library or "usv-console (recovered)")
            return w

        try:
            for rec in StreamReader(src, skip_magic=False, emit_chunks=False,
                                    validate_crcs=True).records:
                if isinstance(rec, Header):
                    writer(rec.profile, rec.library)
                elif isinstance(rec, Schema):
                    sch_map[rec.id] = writer().register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    ch_map[rec.id] = writer().register_channel(
                        rec.topic, rec.message_encoding, sch_map.get(rec.schema_id, 0),
                        dict(rec.metadata))
                    n_channels += 1
                elif isinstance(rec, Message):
                    if rec.channel_id in ch_map:
                        writer().add_message(ch_map[rec.channel_id], rec.log_time, rec.data,
                                             rec.publish_time, rec.sequence)
                        n += 1
                        last = max(last, int(rec.log_time))
                elif isinstance(rec, Metadata) and rec.name != RECOVERED_KEY:
                    writer().add_metadata(rec.name, dict(rec.metadata))
        except Exception as e:  # noqa: BLE001 - the cut record: EOF, length, CRC, zstd errors
            stopped = f"{type(e).__name__}: {str(e)[:160]}"
        if w is None:
            out.close()
            tmp.unlink(missing_ok=True)
            return None
        w.add_metadata(RECOVERED_KEY, {
            "messages": str(n), "channels": str(n_channels), "last_log_time_ns": str(last),
            "stopped_at": stopped[:200]})
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    return {"messages": n, "channels": n_channels, "last_log_time_ns": last,
            "stopped_at": stopped}

