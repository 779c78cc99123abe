"""A recorded run (``usv-console run … --record FILE.mcap``) read back into numpy arrays.

:class:`McapLog` reads the whole file once, keeps every message's JSON text per topic and
decodes a topic the first time it is asked for.  The accessors turn the channels of
docs/recording.md into arrays with the loop clock in seconds:

* :meth:`McapLog.poses` — ``/pose/mocap``, ``/pose/slam``, ``/pose/fused``, ``/pose/truth``
  as ``t`` (n,) and ``pose`` (n, 3) [x, y, ψ] (ψ from the yaw quaternion, 2·atan2(z, w));
* :meth:`McapLog.scans` — ``/scan`` as ``t`` (n,) and ``ranges`` (n, beams), ``inf`` where
  the file has 0 (no return);
* :meth:`McapLog.table` — any topic as a column table ``{field: array}``: nested objects are
  flattened into dotted names (``los.cross_track_m``), lists of numbers become 2-D columns,
  ``null`` becomes NaN; it is what :mod:`console.recording.report` plots from;
* :meth:`McapLog.maps`, :meth:`McapLog.paths`, :meth:`McapLog.dw`, :meth:`McapLog.events`;
* :meth:`McapLog.config` (the run's :class:`~console.config.Config` from ``/config``) and
  :meth:`McapLog.scenario` (the run's scenario rebuilt from the TOML table the recorder kept).

Times: a message's ``log_time`` [ns] is its time; sensor messages carry the sample time, all
others the guidance/control tick time (docs/recording.md, "File layout").
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["LogError", "McapLog", "MapFrame", "PathFrame", "read_log", "yaw_of"]

POSE_TOPICS = ("/pose/mocap", "/pose/slam", "/pose/fused", "/pose/truth")


class LogError(ValueError):
    """The file is missing, not an MCAP, or not a usv-console recording."""


def yaw_of(q: dict) -> float:
    """ψ of a yaw quaternion about the world's down axis: 2·atan2(z, w)."""
    return 2.0 * math.atan2(float(q["z"]), float(q["w"]))


@dataclass(frozen=True, eq=False)
class MapFrame:
    """One ``/map`` message: ``data[ix, iy]`` int8 ROS values (−1 unknown, 100 occupied)."""

    t: float
    data: np.ndarray
    resolution: float
    origin: tuple[float, float]

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) of the grid's outer edges [m]."""
        nx, ny = self.data.shape
        x0, y0 = self.origin
        return x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution


@dataclass(frozen=True, eq=False)
class PathFrame:
    """One ``/path`` message: the route (n, 2) (empty after a deletion) and the waypoints."""

    t: float
    points: np.ndarray
    waypoints: np.ndarray
    length_m: float | None


def _to_s(ns: int) -> float:
    return ns * 1e-9


def _checked(fn):
    """Turn a message that parsed as JSON but does not have the recorder's shape (a missing
    key, a string where a number belongs, a grid whose size does not divide) into
    :class:`LogError`, like every other defect of the file."""
    import functools

    @functools.wraps(fn)
    def wrapper(self, *args, **kwargs):
        try:
            return fn(self, *args, **kwargs)
        except LogError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError,
                OverflowError, base64.binascii.Error) as e:
            what = f" {args[0]}" if args and isinstance(args[0], str) else ""
            raise LogError(f"{self.path}: {fn.__name__}{what}: malformed message "
                           f"({type(e).__name__}: {e})") from None
    return wrapper


class McapLog:
    """Every message of one recording, decoded per topic on demand."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            from mcap.reader import make_reader
        except ImportError as e:  # pragma: no cover - mcap is a dependency
            raise LogError("reading MCAP needs the 'mcap' package (pip install mcap)") from e
        if not self.path.is_file():
            raise LogError(f"no such recording: {self.path}")
        raw: dict[str, list[tuple[int, bytes]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        try:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                if summary is not None:
                    for ch in summary.channels.values():
                        raw.setdefault(ch.topic, [])
                for _schema, channel, message in reader.iter_messages(log_time_order=True):
                    raw.setdefault(channel.topic, []).append((int(message.log_time), message.data))
                f.seek(0)
                for m in make_reader(f).iter_metadata():
                    self.metadata[m.name] = dict(m.metadata)
        except LogError:
            raise
        except Exception as e:  # noqa: BLE001 - any reader failure is a bad file
            raise LogError(f"{self.path}: not a readable MCAP file ({type(e).__name__}: {e})") from None
        self._raw = raw
        self._decoded: dict[str, list[tuple[int, dict]]] = {}
        if not raw.get("/config"):
            raise LogError(f"{self.path}: no /config message: not a usv-console recording")
        # a recording made before secrets were left out may carry a token: never handed on
        from console.config import redact

        self.header: dict = redact(self.messages("/config")[0][1])
        run = self.header.get("run")
        self.run: dict = dict(run) if isinstance(run, dict) else {}
        self._config = None
        ends = [v[-1][0] for v in raw.values() if v]
        self.t_end = _to_s(max(ends)) if ends else 0.0
        """Time of the last message [s] (the run's length)."""

    # ------------------------------------------------------------------ generic
    @property
    def topics(self) -> dict[str, int]:
        """Topic -> number of messages (registered channels with none included)."""
        return {k: len(v) for k, v in self._raw.items()}

    def messages(self, topic: str) -> list[tuple[int, dict]]:
        """``[(log_time_ns, message), ...]`` of one topic in time order (empty if absent)."""
        if topic not in self._decoded:
            out: list[tuple[int, dict]] = []
            for i, (ns, data) in enumerate(self._raw.get(topic, ())):
                try:
                    msg = json.loads(data)
                except (UnicodeDecodeError, ValueError) as e:  # JSONDecodeError is a ValueError
                    raise LogError(
                        f"{self.path}: message {i} on {topic} is not JSON ({type(e).__name__}: {e})"
                    ) from None
                if not isinstance(msg, dict):
                    raise LogError(
                        f"{self.path}: message {i} on {topic} is a JSON {type(msg).__name__}, "
                        "not an object"
                    )
                out.append((ns, msg))
            self._decoded[topic] = out
        return self._decoded[topic]

    def times(self, topic: str) -> np.ndarray:
        """Log times of a topic [s]."""
        return np.array([ns for ns, _ in self._raw.get(topic, ())], dtype=np.int64) * 1e-9

    @_checked
    def table(self, topic: str) -> dict[str, np.ndarray]:
        """A topic as columns: ``t`` [s] plus one array per (flattened) field.

        Numbers and booleans become float arrays (NaN for ``null`` or a missing field), fixed
        length number lists become (n, k) arrays, strings become object arrays.  Fields whose
        values are lists of objects (``/dw`` candidates are lists of lists, fine; ``/path``
        entities are not) are kept as object arrays of the raw values.
        """
        msgs = self.messages(topic)
        rows = [_flatten(m) for _, m in msgs]
        keys = list(dict.fromkeys(k for r in rows for k in r))  # first-seen order
        out: dict[str, np.ndarray] = {"t": np.array([ns for ns, _ in msgs], dtype=np.int64) * 1e-9}
        for k in keys:
            out[k] = _column([r.get(k) for r in rows])
        return out

    # ------------------------------------------------------------------ config, scenario
    @_checked
    def config(self):
        """The run's :class:`~console.config.Config` (from ``/config``)."""
        if self._config is None:
            from console.config import config_from_dict

            self._config = config_from_dict(self.header.get("config") or {})
        return self._config

    @property
    def scenario_name(self) -> str:
        return str(self.run.get("scenario", "") or self.path.stem)

    @property
    def seed(self) -> int | None:
        s = self.run.get("seed")
        return int(s) if isinstance(s, (int, float)) and not isinstance(s, bool) else None

    @_checked
    def scenario(self):
        """The run's scenario, rebuilt from the TOML table in ``/config`` (relative paths
        resolved against the original scenario file), with the run's time limit and config.
        Falls back to loading it by name.  Raises :class:`LogError` when neither works."""
        from dataclasses import replace

        from console.missions.scenario import (
            ScenarioError,
            builtin_scenario_dir,
            load_scenario,
            scenario_from_dict,
        )

        raw = self.run.get("scenario_raw")
        source = str(self.run.get("source", "") or "")
        try:
            if isinstance(raw, dict) and raw:
                p = Path(source)
                base = p.parent if p.suffix == ".toml" else builtin_scenario_dir()
                sc = scenario_from_dict(raw, source=source or "<log>", base_dir=base)
            else:
                sc = load_scenario(source or self.scenario_name)
        except (ScenarioError, OSError) as e:
            raise LogError(f"{self.path}: cannot rebuild the run's scenario: {e}") from None
        tl = self.run.get("time_limit_s")
        kw: dict[str, Any] = {"config": self.config()}
        if isinstance(tl, (int, float)) and tl > 0:
            kw["time_limit_s"] = float(tl)
        if self.seed is not None:
            kw["seed"] = self.seed
        # a console recording starts mid-run: the mission and pose at its start replace the
        # scenario's own, and its t = 0 is the console's t0_s (moving obstacles are where
        # they were then)
        t0 = self.run.get("t0_s")
        if isinstance(t0, (int, float)) and not isinstance(t0, bool) and math.isfinite(t0) and t0 > 0:
            kw["obstacles"] = tuple(o.shifted(float(t0)) for o in sc.obstacles)
        mission = self.run.get("mission")
        if isinstance(mission, list) and mission:
            wps = np.array(mission, dtype=float).reshape(-1, 2)
            if np.all(np.isfinite(wps)):
                kw["waypoints"] = wps
        start = self.run.get("start_pose")
        if isinstance(start, list) and len(start) == 3:
            p0 = np.array(start, dtype=float)
            if np.all(np.isfinite(p0)):
                kw["start"] = p0
        return replace(sc, **kw)

    # ------------------------------------------------------------------ sensors, poses
    @_checked
    def poses(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t (n,), pose (n, 3))`` of a ``foxglove.PoseInFrame`` topic; ψ from the quaternion."""
        msgs = self.messages(topic)
        t = np.array([ns for ns, _ in msgs], dtype=np.int64) * 1e-9
        p = np.empty((len(msgs), 3))
        for i, (_, m) in enumerate(msgs):
            pos, q = m["pose"]["position"], m["pose"]["orientation"]
            p[i, 0] = _num(pos.get("x"))
            p[i, 1] = _num(pos.get("y"))
            p[i, 2] = yaw_of(q) if q.get("z") is not None and q.get("w") is not None else math.nan
        return t, p

    @_checked
    def scans(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t (n,), ranges (n, beams))`` of ``/scan``: 0 in the file (no return) is ``inf``."""
        msgs = self.messages("/scan")
        t = np.array([ns for ns, _ in msgs], dtype=np.int64) * 1e-9
        if not msgs:
            return t, np.zeros((0, 0))
        n = max(len(m["ranges"]) for _, m in msgs)
        r = np.full((len(msgs), n), np.inf)
        for i, (_, m) in enumerate(msgs):
            a = np.array([math.nan if v is None else v for v in m["ranges"]], dtype=float)
            a[~(a > 0)] = np.inf
            r[i, :len(a)] = a
        return t, r

    # ------------------------------------------------------------------ world model
    @_checked
    def maps(self) -> list[MapFrame]:
        """Every ``/map`` message decoded (base64 int8, rows along y) into ``data[ix, iy]``."""
        out = []
        for ns, m in self.messages("/map"):
            nx = int(m["column_count"])
            cells = np.frombuffer(base64.b64decode(m["data"]), np.int8).reshape(-1, nx).T.copy()
            pos = m["pose"]["position"]
            out.append(MapFrame(_to_s(ns), cells, float(m["cell_size"]["x"]),
                                (float(pos["x"]), float(pos["y"]))))
        return out

    @_checked
    def final_map(self) -> MapFrame | None:
        """The last ``/map`` message (the recorder adds the final state at close)."""
        ms = self.messages("/map")
        if not ms:
            return None
        ns, m = ms[-1]
        nx = int(m["column_count"])
        cells = np.frombuffer(base64.b64decode(m["data"]), np.int8).reshape(-1, nx).T.copy()
        pos = m["pose"]["position"]
        return MapFrame(_to_s(ns), cells, float(m["cell_size"]["x"]), (float(pos["x"]), float(pos["y"])))

    @_checked
    def paths(self) -> list[PathFrame]:
        """Every ``/path`` message: the route's points and the waypoints (goal last)."""
        out = []
        wps = np.zeros((0, 2))
        for ns, m in self.messages("/path"):
            pts = None
            length = None
            for e in m.get("entities", ()):
                if e.get("id") == "path" and e.get("lines"):
                    pts = np.array([[p["x"], p["y"]] for p in e["lines"][0]["points"]], dtype=float)
                    md = {kv["key"]: kv["value"] for kv in e.get("metadata", ())}
                    length = float(md["length_m"]) if "length_m" in md else None
                elif e.get("id") == "waypoints":
                    wps = np.array([[s["pose"]["position"]["x"], s["pose"]["position"]["y"]]
                                    for s in e.get("spheres", ())], dtype=float).reshape(-1, 2)
            out.append(PathFrame(_to_s(ns), pts if pts is not None else np.zeros((0, 2)), wps, length))
        return out

    def dw(self) -> list[tuple[float, dict]]:
        """``[(t, /dw message), ...]``."""
        return [(_to_s(ns), m) for ns, m in self.messages("/dw")]

    @_checked
    @_checked
    def commands(self) -> list[dict]:
        """``/commands`` (console recordings): ``{t, tick, kind, args}`` in file order, the
        operator's commands as re-simulation applies them again (console/recording/replay.py)."""
        out = []
        for ns, m in self.messages("/commands"):
            tick, kind, args = m["tick"], m["kind"], m["args"]
            if isinstance(tick, bool) or not isinstance(tick, int) or tick < 0 \
                    or not isinstance(kind, str) or not isinstance(args, dict):
                raise ValueError(f"bad /commands message {m!r:.120}")
            out.append({"t": _to_s(ns), "tick": tick, "kind": kind, "args": args})
        return out

    @_checked
    def events(self) -> list[dict]:
        """``/events`` as ``{t, kind, message, reason, mode, replans}``."""
        return [dict(m, t=_to_s(ns)) for ns, m in self.messages("/events")]

    def summary(self) -> dict[str, Any]:
        """What a report header shows: scenario, seed, length, message counts."""
        return {"path": str(self.path), "scenario": self.scenario_name, "seed": self.seed,
                "t_end_s": round(self.t_end, 3), "messages": self.topics,
                "started_unix_s": self.metadata.get("usv-console.run", {}).get("started_unix_s")}


def read_log(path: str | Path) -> McapLog:
    """Open a recording (:class:`McapLog`)."""
    return McapLog(path)


# ------------------------------------------------------------------------------ helpers
def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def _flatten(m: dict, prefix: str = "", out: dict | None = None) -> dict:
    out = {} if out is None else out
    for k, v in m.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            if set(v) == {"sec", "nsec"}:
                out[key] = v["sec"] + 1e-9 * v["nsec"]
            else:
                _flatten(v, key + ".", out)
        else:
            out[key] = v
    return out


def _is_num(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, str))


def _column(values: Iterable[Any]) -> np.ndarray:
    vals = list(values)
    if all(_is_num(v) for v in vals):
        return np.array([math.nan if v is None else float(v) for v in vals], dtype=float)
    if all(v is None or isinstance(v, list) for v in vals):
        lens = {len(v) for v in vals if v is not None}
        if len(lens) == 1:
            k = lens.pop()
            flat = [v for v in vals if v is not None]
            if all(all(_is_num(x) for x in v) for v in flat):
                a = np.full((len(vals), k), np.nan)
                for i, v in enumerate(vals):
                    if v is not None:
                        a[i] = [math.nan if x is None else float(x) for x in v]
                return a
    o = np.empty(len(vals), dtype=object)
    for i, v in enumerate(vals):
        o[i] = v
    return o
