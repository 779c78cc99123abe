"""Occupancy grid of DESIGN.md §2 with world <-> cell conversion and ROS map_server I/O.

Conventions
-----------
* ``data[ix, iy]`` (int8), the first index along world x, the second along world y.
* Cell centre ``x = origin_x + (ix + 0.5) * resolution`` (likewise y).
* Values as ROS ``nav_msgs/OccupancyGrid`` and thesis table 6.1: -1 unknown, 0..100
  occupancy, > 50 occupied.
* ROS map_server YAML + PGM: the image's bottom-left pixel sits at ``origin``; image column
  = ix, image row = (ny - 1 - iy).  A map saved by any ROS SLAM therefore loads with the
  same numbers for its coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

UNKNOWN = -1
FREE = 0
OCCUPIED = 100
OCCUPIED_THRESHOLD = 50


class MapError(ValueError):
    """A map file is missing or malformed; the message says which and why."""


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    data: np.ndarray
    """int8 array [nx, ny] of ROS occupancy values."""
    resolution: float = 0.1
    """Cell edge [m]."""
    origin: tuple[float, float] = (0.0, 0.0)
    """World position of the outer corner of cell (0, 0) [m]."""

    def __post_init__(self) -> None:
        d = np.asarray(self.data)
        if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
            raise MapError(f"grid data must be a non-empty 2-D array, got shape {d.shape}")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"grid resolution must be > 0, got {self.resolution}")
        if d.dtype != np.int8:
            d = np.clip(d, -1, 100).astype(np.int8)
            object.__setattr__(self, "data", d)
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    # ---------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        return self.data.shape  # type: ignore[return-value]

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the grid's outer edges [m]."""
        nx, ny = self.shape
        ox, oy = self.origin
        return ox, ox + nx * self.resolution, oy, oy + ny * self.resolution

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Integer cell indices (…, 2) of world points (…, 2); may be out of bounds."""
        xy = np.asarray(xy, dtype=float)
        o = np.asarray(self.origin)
        return np.floor((xy - o) / self.resolution).astype(np.int64)

    def cell_to_world(self, ij: np.ndarray) -> np.ndarray:
        """World position (…, 2) of the centres of cells (…, 2)."""
        ij = np.asarray(ij, dtype=float)
        return np.asarray(self.origin) + (ij + 0.5) * self.resolution

    def in_bounds(self, ij: np.ndarray) -> np.ndarray:
        ij = np.asarray(ij)
        nx, ny = self.shape
        return (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        return self.in_bounds(self.world_to_cell(xy))

    # ---------------------------------------------------------------- values
    def occupied(self) -> np.ndarray:
        """Boolean mask of occupied cells (value > 50)."""
        return self.data > OCCUPIED_THRESHOLD

    def unknown(self) -> np.ndarray:
        return self.data < 0

    def with_data(self, data: np.ndarray) -> "OccupancyGrid":
        return OccupancyGrid(np.asarray(data), self.resolution, self.origin)

    def copy(self) -> "OccupancyGrid":
        return OccupancyGrid(self.data.copy(), self.resolution, self.origin)

    # ---------------------------------------------------------------- ROS I/O
    def save(self, prefix: str | Path) -> tuple[Path, Path]:
        """Write ``PREFIX.yaml`` and ``PREFIX.pgm`` (map_server 'trinary' convention).

        Occupied -> 0 (black), free -> 254, unknown -> 205, as ``map_saver`` does; cells
        with 0 < value <= 50 are written as free.
        """
        prefix = Path(prefix)
        prefix.parent.mkdir(parents=True, exist_ok=True)
        pgm = prefix.with_suffix(".pgm")
        yml = prefix.with_suffix(".yaml")
        img = np.full(self.data.shape, 254, dtype=np.uint8)
        img[self.data < 0] = 205
        img[self.data > OCCUPIED_THRESHOLD] = 0
        img = np.flipud(img.T)  # row 0 = top = largest y
        h, w = img.shape
        with open(pgm, "wb") as f:
            f.write(f"P5\n# usv-console occupancy grid\n{w} {h}\n255\n".encode("ascii"))
            f.write(img.tobytes())
        yml.write_text(
            f"image: {pgm.name}\n"
            f"resolution: {self.resolution:.6g}\n"
            f"origin: [{self.origin[0]:.6g}, {self.origin[1]:.6g}, 0.0]\n"
            "negate: 0\n"
            "occupied_thresh: 0.65\n"
            "free_thresh: 0.196\n"
            "mode: trinary\n",
            encoding="utf-8",
        )
        return yml, pgm

    @staticmethod
    def load(path: str | Path) -> "OccupancyGrid":
        """Load a ROS map_server YAML (+ the PGM it names). Raises :class:`MapError`."""
        return load_map_yaml(path)


# ------------------------------------------------------------------------------ YAML
def _parse_simple_yaml(text: str, path: Path) -> dict[str, object]:
    """The flat ``key: value`` subset map_server writes (no PyYAML dependency)."""
    out: dict[str, object] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise MapError(f"{path}:{n}: expected 'key: value', got {raw.strip()!r}")
        k, v = line.split(":", 1)
        k, v = k.strip(), v.strip()
        if k in out:  # a reader and a checker must not see two different values
            raise MapError(f"{path}:{n}: {k!r} is given twice")
        if v.startswith("["):
            if not v.endswith("]"):
                raise MapError(f"{path}:{n}: unterminated list for {k!r}")
            try:
                out[k] = [float(x) for x in v[1:-1].split(",") if x.strip()]
            except ValueError:
                raise MapError(f"{path}:{n}: {k!r} must be a list of numbers") from None
        else:
            if len(v) >= 2 and v[0] == v[-1] and v[0] in "'\"":
                v = v[1:-1]
            out[k] = v
    return out


def _num(meta: dict[str, object], key: str, path: Path, default: float | None = None) -> float:
    if key not in meta:
        if default is None:
            raise MapError(f"{path}: missing key {key!r}")
        return default
    try:
        v = float(meta[key])  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise MapError(f"{path}: {key!r} must be a number, got {meta[key]!r}") from None
    if not np.isfinite(v):
        raise MapError(f"{path}: {key!r} must be finite")
    return v


def read_pgm(path: Path) -> np.ndarray:
    """Read a binary (P5) or ASCII (P2) PGM as a uint8/uint16 array [rows, cols]."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise MapError(f"map image not found: {path}") from None
    except OSError as e:
        raise MapError(f"cannot read map image {path}: {e.strerror}") from None
    except ValueError:  # a path the OS cannot take (an embedded NUL byte)
        raise MapError(f"cannot read map image {str(path)!r}: not a valid path") from None
    return parse_pgm(raw, path)


def parse_pgm(raw: bytes, path: Path | str = "map.pgm") -> np.ndarray:
    """A binary (P5) or ASCII (P2) PGM's bytes as a uint8/uint16 array [rows, cols] in 0..1;
    ``path`` only names it in errors."""
    magic = raw[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(f"{path}: not a PGM image (expected P5 or P2 header)")
    # Tokenise the header, skipping comments.
    tokens: list[bytes] = []
    i = 2
    while len(tokens) < 3:
        while i < len(raw) and raw[i : i + 1].isspace():
            i += 1
        if i >= len(raw):
            raise MapError(f"{path}: truncated PGM header")
        if raw[i : i + 1] == b"#":
            while i < len(raw) and raw[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < len(raw) and not raw[j : j + 1].isspace():
            j += 1
        tokens.append(raw[i:j])
        i = j
    try:
        w, h, maxval = (int(t) for t in tokens)
    except ValueError:
        raise MapError(f"{path}: malformed PGM header") from None
    if w <= 0 or h <= 0 or not (0 < maxval < 65536):
        raise MapError(f"{path}: bad PGM size {w}x{h} or maxval {maxval}")
    if w * h > 64_000_000:
        raise MapError(f"{path}: PGM of {w}x{h} is too large")
    if magic == b"P5":
        body = raw[i + 1 :]
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = w * h * dtype.itemsize
        if len(body) < need:
            raise MapError(f"{path}: PGM data truncated ({len(body)} of {need} bytes)")
        img = np.frombuffer(body[:need], dtype=dtype).reshape(h, w)
    else:
        try:
            vals = np.array(raw[i:].split(), dtype=np.int64)
        except ValueError:
            raise MapError(f"{path}: malformed ASCII PGM data") from None
        if vals.size < w * h:
            raise MapError(f"{path}: PGM data truncated ({vals.size} of {w * h} values)")
        img = vals[: w * h].reshape(h, w)
    return img.astype(np.float64) / maxval


def load_map_yaml(path: str | Path) -> OccupancyGrid:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"map file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"cannot read map file {path}: {e}") from None
    except ValueError:  # a path the OS cannot take (an embedded NUL byte)
        raise MapError(f"cannot read map file {str(path)!r}: not a valid path") from None
    def image(name: str) -> np.ndarray:
        img_path = Path(name)
        if not img_path.is_absolute():
            img_path = path.parent / img_path
        return read_pgm(img_path)

    return map_from_yaml(text, image, path)


def map_from_bytes(yaml_text: str, pgm: bytes, pgm_name: str | None = None,
                   path: str = "map.yaml") -> OccupancyGrid:
    """A map_server map made of its two files' contents, never of a server path: the YAML's
    ``image`` must be the bare name of the PGM given (``pgm_name``, when known); nothing is
    read from the file system (an upload, issue 17 item 4)."""

    def image(name: str) -> np.ndarray:
        if Path(name).name != name or name in ("", ".", ".."):
            raise MapError(f"{path}: 'image: {name}' must be the bare file name of the PGM, "
                           "not a path")
        if pgm_name is not None and name != pgm_name:
            raise MapError(f"{path}: names image {name!r} but the PGM is {pgm_name!r}")
        return parse_pgm(pgm, name)

    return map_from_yaml(yaml_text, image, Path(path))


def map_from_yaml(text: str, image: Callable[[str], np.ndarray],
                  path: Path) -> OccupancyGrid:
    """A map_server YAML's text, with ``image(name)`` giving the PGM it names as 0..1."""
    meta = _parse_simple_yaml(text, path)
    if "image" not in meta or not isinstance(meta["image"], str) or not meta["image"]:
        raise MapError(f"{path}: missing key 'image'")
    res = _num(meta, "resolution", path)
    if res <= 0:
        raise MapError(f"{path}: 'resolution' must be > 0")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not isinstance(origin, list) or len(origin) < 2:
        raise MapError(f"{path}: 'origin' must be a list [x, y, yaw]")
    if len(origin) >= 3 and abs(origin[2]) > 1e-9:
        raise MapError(f"{path}: rotated map origins (yaw != 0) are not supported")
    negate = int(_num(meta, "negate", path, 0.0))
    occ_t = _num(meta, "occupied_thresh", path, 0.65)
    free_t = _num(meta, "free_thresh", path, 0.196)
    mode = str(meta.get("mode", "trinary"))
    if mode not in ("trinary", "scale", "raw"):
        raise MapError(f"{path}: unknown mode {mode!r} (trinary, scale or raw)")
    frac = image(str(meta["image"]))  # [rows, cols] in 0..1
    if mode == "raw":
        vals = np.rint(frac * 255).astype(np.int64)
        data = np.where(vals > 100, -1, vals)
    else:
        p = frac if negate else 1.0 - frac  # occupancy probability
        data = np.full(p.shape, -1, dtype=np.int64)
        if mode == "trinary":
            data[p > occ_t] = 100
            data[p < free_t] = 0
        else:
            data[p > occ_t] = 100
            data[p < free_t] = 0
            mid = (p >= free_t) & (p <= occ_t)
            data[mid] = np.rint(99 * (p[mid] - free_t) / max(occ_t - free_t, 1e-9)).astype(np.int64)
            # a 'scale' map keeps unknown only for exact mid-grey 205
            data[np.isclose(frac, 205 / 255, atol=0.5 / 255)] = -1
    grid = np.flipud(data).T  # rows (top = max y) -> data[ix, iy]
    return OccupancyGrid(np.ascontiguousarray(grid).astype(np.int8), res, (origin[0], origin[1]))
