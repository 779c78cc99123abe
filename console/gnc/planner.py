"""Global path planner: A* on an occupancy grid (thesis ch. 3.1.2 and 6.1, DESIGN.md §4).

Conventions
-----------
* ``blocked`` is a bool array ``[nx, ny]`` indexed ``blocked[ix, iy]`` (DESIGN.md §2); cells
  outside the array count as blocked.
* Cells are unit squares centred on integer coordinates; every edge runs from one cell centre
  to another.  An edge is valid only if every cell its segment touches (its *supercover*) is
  free, the end cell included.  A segment through a cell corner touches all four cells at that
  corner, so an 8-neighbour diagonal never cuts a corner.
* Edge cost = Euclidean length in cells, times ``1 + max(weight)`` over the cells of the
  supercover (start cell included) when a weight array is given.  The heuristic is eq. 3.2,
  the Euclidean distance to the goal, which never over-estimates these costs, so the result
  is optimal for the chosen neighbourhood.

Neighbourhoods: 8 = the usual 8; 16 = those plus the knight moves; 32 = every offset with
``max(|dx|, |dy|) <= 3`` and ``gcd(|dx|, |dy|) == 1``.

The expansion loop is compiled with numba (an indexed binary heap with decrease-key over flat
arrays); call :func:`warmup` once to compile (or load from the on-disk cache) before timing
anything.  Edge validity is decided from bit masks rather than cell by cell (issue 24): each
cell carries the free bits of its column window, 2 reach + 1 of them make the
(2 reach + 1)² window around the expanded cell, and one AND per offset against the offset's
supercover bits, together with one comparison of the end cell's g, says which edges to relax,
without changing the order of expansion.  There is one kernel per neighbourhood, its tables
compiled in.  The search arrays are reused between calls on grids of the same size (see
``_WORKSPACE``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit
from numba.cpython.unsafe.numbers import trailing_zeros

__all__ = [
    "PlanningError",
    "PlanResult",
    "neighbour_offsets",
    "supercover",
    "edge_valid",
    "plan",
    "snap_to_free",
    "path_length_cells",
    "warmup",
]

_PAD = 3
"""Blocked border added around the grid: the longest offset reaches 3 cells."""


class PlanningError(ValueError):
    """Bad planner input (cell out of bounds, blocked start/goal without snapping, bad shapes)."""


@dataclass(frozen=True)
class PlanResult:
    found: bool
    cells: np.ndarray
    """(k, 2) int64 cells from start to goal inclusive; (0, 2) when not found."""
    cost: float
    """Path cost in cells (Euclidean length times weights); inf when not found."""
    expanded: int
    """Number of nodes expanded (closed)."""
    start: tuple[int, int]
    """Start cell actually used (after snapping)."""
    goal: tuple[int, int]
    """Goal cell actually used (after snapping)."""
    reason: str
    """Empty when found, else a one-line explanation."""


# --------------------------------------------------------------------------- geometry
def neighbour_offsets(n: int) -> np.ndarray:
    """Neighbour offsets ``(n, 2)`` int64 for ``n`` in {8, 16, 32}, sorted by angle."""
    reach = {8: 1, 16: 2, 32: 3}.get(n) if isinstance(n, (int, np.integer)) else None
    if reach is None:
        raise PlanningError(f"neighbours must be 8, 16 or 32, got {n!r}")
    return _offsets(int(n)).copy()


@lru_cache(maxsize=None)
def _offsets(n: int) -> np.ndarray:
    reach = {8: 1, 16: 2, 32: 3}[n]
    out = []
    for dx in range(-reach, reach + 1):
        for dy in range(-reach, reach + 1):
            if (dx, dy) == (0, 0) or math.gcd(abs(dx), abs(dy)) != 1:
                continue
            # reach 2: king + knight moves ((±2, ±2), (±2, 0), (0, ±2) fail the gcd rule).
            out.append((dx, dy))
    out.sort(key=lambda o: math.atan2(o[1], o[0]))
    arr = np.array(out, dtype=np.int64)
    arr.setflags(write=False)
    return arr


def supercover(dx: int, dy: int) -> np.ndarray:
    """Cells (relative to the start cell) whose closed unit square the segment from (0, 0)
    to (dx, dy) touches, start and end cell included, ordered along the segment.

    Exact (integer arithmetic): a cell (i, j) is touched iff the segment's bounding box
    overlaps the square and ``|2 (dx*j - dy*i)| <= |dx| + |dy|`` (separating axis along the
    segment normal).
    """
    dx, dy = int(dx), int(dy)
    return _supercover(dx, dy).copy()


@lru_cache(maxsize=4096)
def _supercover(dx: int, dy: int) -> np.ndarray:
    lim = abs(dx) + abs(dy)
    cells = []
    for i in range(min(0, dx), max(0, dx) + 1):
        for j in range(min(0, dy), max(0, dy) + 1):
            if abs(2 * (dx * j - dy * i)) <= lim:
                cells.append((i * dx + j * dy, i, j))
    cells.sort()
    arr = np.array([(i, j) for _, i, j in cells], dtype=np.int64).reshape(-1, 2)
    arr.setflags(write=False)
    return arr


def edge_valid(blocked: np.ndarray, a, b) -> bool:
    """True iff every cell the segment from cell ``a`` to cell ``b`` touches is in bounds and
    free (pure numpy; the same rule the planner applies)."""
    blocked = np.asarray(blocked, dtype=bool)
    ax, ay = int(a[0]), int(a[1])
    cov = _supercover(int(b[0]) - ax, int(b[1]) - ay)
    xs = cov[:, 0] + ax
    ys = cov[:, 1] + ay
    nx, ny = blocked.shape
    if xs.min() < 0 or ys.min() < 0 or xs.max() >= nx or ys.max() >= ny:
        return False
    return not bool(blocked[xs, ys].any())


def path_length_cells(cells) -> float:
    """Euclidean length of a cell path [cells]; 0 for fewer than two cells."""
    c = np.asarray(cells, dtype=float).reshape(-1, 2)
    if len(c) < 2:
        return 0.0
    return float(np.hypot(*np.diff(c, axis=0).T).sum())


# --------------------------------------------------------------------------- numba kernel
# Open list: an indexed binary heap (decrease-key) in one float64 array, entry i =
# (f, g, node, h) at [4i .. 4i + 3], 32 bytes, two to a cache line (the node is stored as an
# int64 through an int64 view of the same memory; h is kept so that a decrease-key need not
# recompute it); ``pos[node]`` is the node's heap slot or -1.  Order by f, ties broken towards
# larger g (deeper nodes first, which keeps A* from fanning out over plateaus of equal f on
# open water).
#
# Indices are cast to unsigned (``_u``) where they are known to be in range: numba then skips
# its negative-index wraparound, which is a measurable share of these tight loops.
_u = np.uint64


@njit(cache=True, inline="always")
def _heap_put(h, hi, pos, i, f, g, node, hv):
    """Write the entry (f, g, node, hv) to heap slot i and record the slot in pos."""
    h[_u(4 * i)] = f
    h[_u(4 * i + 1)] = g
    hi[_u(4 * i + 2)] = node
    h[_u(4 * i + 3)] = hv
    pos[_u(node)] = i


@njit(cache=True, inline="always")
def _heap_move(h, hi, pos, dst, src):
    """Copy the entry in heap slot src to slot dst."""
    _heap_put(h, hi, pos, dst, h[_u(4 * src)], h[_u(4 * src + 1)], hi[_u(4 * src + 2)],
              h[_u(4 * src + 3)])


@njit(cache=True, inline="always")
def _no_later(fa, ga, fb, gb):
    """Whether an entry (fa, ga) may stay above (fb, gb): lower f, or equal f and g no lower.
    The sift-up passes the floats, the sift-down their int64 bit patterns (_better_child)."""
    return fa < fb or (fa == fb and ga >= gb)


@njit(cache=True, inline="always")
def _better_child(hi, c):
    """c or c + 1, whichever entry comes first (lower f, then higher g; c on a tie).

    ``hi`` is the heap's int64 view: f and g are non-negative floats (never NaN or -0.0), so
    their bit patterns compare as int64 in the same order as the floats, with an integer
    compare (shorter latency on the sift-down's dependency chain than a float one).  The
    lower f wins without a branch (a branch would mispredict half the time); only an exact
    tie in f, rare and so well predicted, branches to the g comparison."""
    lf = hi[_u(4 * c)]
    rf = hi[_u(4 * c + 4)]
    if rf == lf:  # rare: the same f, g decides
        return c + np.int64(hi[_u(4 * c + 5)] > hi[_u(4 * c + 1)])
    return c + np.int64(rf < lf)


@njit(cache=True, inline="always")
def _heap_up(h, hi, pos, i, f, g, node, hv):
    """Put (f, g, node, hv) at slot i (a new last slot or the node's own slot with a lower f)
    and restore the heap order towards the root."""
    while i > 0:
        p = (i - 1) >> 1
        if _no_later(h[_u(4 * p)], h[_u(4 * p + 1)], f, g):
            break
        _heap_move(h, hi, pos, i, p)
        i = p
    _heap_put(h, hi, pos, i, f, g, node, hv)


@njit(cache=True, inline="always")
def _heuristic(ex, ey, fa, fb):
    """Distance estimate for the offset (ex, ey) to the goal.

    With no facets: eq. 3.2, the Euclidean distance.  With facets: the obstacle-free path
    length in the neighbourhood, max_q(fa[q] * X + fb[q] * Y) with X >= Y the sorted absolute
    offsets (octile distance for 8 neighbours).  Both are consistent with every edge cost.
    """
    ax = abs(ex)
    ay = abs(ey)
    if ay > ax:
        ax, ay = ay, ax
    if fa.shape[0] == 0:
        return math.sqrt(float(ax * ax + ay * ay))
    h = 0.0
    for q in range(fa.shape[0]):
        v = fa[q] * ax + fb[q] * ay
        if v > h:
            h = v
    return h


@njit(cache=True)
def _init_grid(blocked, reach, px, py, g, colmask):
    """Fill the padded, flattened search arrays (length px * py, contents on entry
    irrelevant) for a bool grid ``blocked[nx, ny]``.

    g         float64 [px * py]: +inf on free cells, -inf on blocked and border cells (the
              kernel also sets it to -inf on the cells it expands).
    colmask   uint8 [px * py], the column window of cell c: bit j is set iff cell
              c + j - reach (same column x, row offset j - reach) is free.  Zero in the
              border columns; only read at rows of real cells.
    """
    nx, ny = blocked.shape
    g[:_PAD * py] = -np.inf
    g[(_PAD + nx) * py:] = -np.inf
    colmask[:_PAD * py] = 0
    colmask[(_PAD + nx) * py:] = 0
    free = np.zeros(ny + 2 * _PAD, dtype=np.uint8)  # one column, 0 in its border rows
    for ix in range(nx):
        base = (ix + _PAD) * py
        row = blocked[ix]
        for y in range(_PAD):
            g[_u(base + y)] = -np.inf
            g[_u(base + _PAD + ny + y)] = -np.inf
        # Simple loops over the column that LLVM vectorises (the grid is random-ish:
        # branches on it would mispredict).
        for iy in range(ny):
            g[_u(base + _PAD + iy)] = -np.inf if row[iy] else np.inf
            free[_u(_PAD + iy)] = np.uint8(1) - np.uint8(row[iy])
        # A shift register along the column: the window of row iy is that of row iy - 1
        # shifted down one bit, the cell at row iy + reach entering at the top (rows
        # -reach .. reach - 1 are fed first; the border rows' free bits are 0).
        m = np.int64(0)
        for iy in range(-reach, 0):
            m = (m >> 1) | (np.int64(free[_u(_PAD + iy + reach)]) << (2 * reach))
        for iy in range(ny):
            m = (m >> 1) | (np.int64(free[_u(_PAD + iy + reach)]) << (2 * reach))
            colmask[_u(base + _PAD + iy)] = np.uint8(m)


def _make_kernel(n: int):
    """The A* kernel for the n-neighbourhood, with the neighbourhood's tables compiled in as
    constants (numba freezes a closure's arrays; the loops over the offsets then have a fixed
    trip count, and the cache keeps one entry per neighbourhood: the closure's values are part
    of its key)."""
    offs = _offsets(n)
    REACH = {8: 1, 16: 2, 32: 3}[n]
    W = 2 * REACH + 1
    N_OFF = offs.shape[0]
    ODX = offs[:, 0].copy()
    ODY = offs[:, 1].copy()
    OCOST = np.hypot(offs[:, 0], offs[:, 1]).astype(np.float64)
    # Per offset: the bits, in the W x W window around the expanded cell (bit
    # (i + REACH) * W + j + REACH for cell (i, j)), of the cells the edge's supercover touches
    # besides the start cell; the edge runs over free cells iff all of them are set.
    NEED = np.array([sum(1 << ((int(i) + REACH) * W + int(j) + REACH)
                         for i, j in _supercover(int(dx), int(dy)) if (i, j) != (0, 0))
                     for dx, dy in offs], dtype=np.int64)

    @njit(cache=True)
    def kernel(g, colmask, pos, parent, heap, weight, py, start, goal, off, cstart, cdelta,
               fa, fb):
        """A* over a padded, flattened grid (flat index = ix * py + iy), set up by _init_grid.

        pos       int32 [N], -1 everywhere on entry and again on return
        parent    int32 [N], heap float64 [4 N]: scratch (contents irrelevant)
        weight    float64 [N] node weights, or None (unweighted: numba compiles that case
                  separately, without the weight code)
        off       per offset: flat delta (depends on py)
        cstart/cdelta   CSR lists of the supercover's flat deltas per offset (start cell
                        excluded), read only for the weights
        fa/fb     heuristic facets (empty: Euclidean, eq. 3.2)
        Returns (found, cost, expanded, path as flat indices from start to goal).

        The order of expansion, and so the path, is that of the straightforward loop (for
        each offset in turn: skip expanded or blocked end cells and edges through a blocked
        cell, relax if g drops): the masks below only decide the same skips with fewer
        branches and memory reads.
        """
        # Every node is in the heap at most once (decrease-key), so N entries always
        # suffice.  A fixed array also keeps numba from reference-counting a reassigned one
        # in the loop.
        hi = heap.view(np.int64)
        gx = goal // py
        gy = goal - gx * py
        sx = start // py
        sy = start - sx * py
        g[start] = 0.0
        h0 = _heuristic(gx - sx, gy - sy, fa, fb)
        _heap_up(heap, hi, pos, 0, h0, 0.0, start, h0)
        size = 1
        expanded = 0
        found = False
        cost = np.inf

        while size > 0:
            cur = hi[2]
            gcur = heap[1]
            # Pop the root: sift the last entry down from the root.
            pos[_u(cur)] = -1
            size -= 1
            if size > 0:
                # f and g compared as int64 bit patterns (see _better_child): the same
                # order as the non-negative floats they are.
                f = hi[_u(4 * size)]
                gl = hi[_u(4 * size + 1)]
                i = 0
                done = False
                while 4 * i + 6 < size:
                    # Two levels at a time while all six descendants exist: the better child
                    # of each child is found before the better child itself is known, so the
                    # second level need not wait for the first.  The same decisions as one
                    # level at a time.
                    c = _better_child(hi, 2 * i + 1)
                    ea = _better_child(hi, 4 * i + 3)
                    eb = _better_child(hi, 4 * i + 5)
                    e = ea if c == 2 * i + 1 else eb
                    if _no_later(f, gl, hi[_u(4 * c)], hi[_u(4 * c + 1)]):
                        done = True
                        break
                    _heap_move(heap, hi, pos, i, c)
                    if _no_later(f, gl, hi[_u(4 * e)], hi[_u(4 * e + 1)]):
                        i = c
                        done = True
                        break
                    _heap_move(heap, hi, pos, c, e)
                    i = e
                while not done:
                    c = 2 * i + 1
                    if c >= size:
                        break
                    if c + 1 < size:
                        c = _better_child(hi, c)
                    if _no_later(f, gl, hi[_u(4 * c)], hi[_u(4 * c + 1)]):
                        break
                    _heap_move(heap, hi, pos, i, c)
                    i = c
                _heap_move(heap, hi, pos, i, size)
            g[_u(cur)] = -np.inf
            expanded += 1
            if cur == goal:
                found = True
                cost = gcur
                break
            cx = cur // py
            cy = cur - cx * py
            # The free cells of the W x W window around cur, from W column words.
            mf = np.int64(0)
            for i in range(W):
                mf |= np.int64(colmask[_u(cur + (i - REACH) * py)]) << (W * i)
            # The edges whose cells are all free and whose end cell's g drops (expanded and
            # blocked cells have g = -inf, so they never pass), and which end cells have not
            # been seen yet (g = +inf).  Distinct offsets end in distinct cells and relaxing
            # one changes no other's g, so testing every g first is the same as relaxing the
            # offsets in turn; the weighted cost is never below the unweighted one, so the
            # test is also a safe filter with weights.
            valid = np.int64(0)
            fresh = np.int64(0)
            for k in range(N_OFF):
                nk = NEED[k]
                gk = g[_u(cur + off[k])]
                valid |= np.int64(((mf & nk) == nk) & (gcur + OCOST[k] < gk)) << k
                fresh |= np.int64(gk == np.inf) << k
            while valid != 0:
                k = trailing_zeros(valid)
                valid &= valid - 1
                nb = cur + off[k]
                if weight is None:
                    ng = gcur + OCOST[k]
                else:
                    wmax = weight[_u(cur)]
                    for q in range(cstart[k], cstart[k + 1]):
                        wq = weight[_u(cur + cdelta[q])]
                        if wq > wmax:
                            wmax = wq
                    ng = gcur + OCOST[k] * (1.0 + wmax)
                    if ng >= g[_u(nb)]:
                        continue
                g[_u(nb)] = ng
                parent[_u(nb)] = cur
                if (fresh >> k) & 1 == 0:  # already open: its heuristic is in its entry
                    slot = pos[_u(nb)]
                    hv = heap[_u(4 * slot + 3)]
                    _heap_up(heap, hi, pos, slot, ng + hv, ng, nb, hv)
                else:
                    hv = _heuristic(gx - (cx + ODX[k]), gy - (cy + ODY[k]), fa, fb)
                    _heap_up(heap, hi, pos, size, ng + hv, ng, nb, hv)
                    size += 1

        for i in range(size):  # leave pos all -1 for the next call on this workspace
            pos[_u(hi[_u(4 * i + 2)])] = -1
        if not found:
            return False, np.inf, expanded, np.empty(0, dtype=np.int64)
        length = 1
        c = goal
        while c != start:
            c = parent[c]
            length += 1
        path = np.empty(length, dtype=np.int64)
        c = goal
        for i in range(length - 1, -1, -1):
            path[i] = c
            if i > 0:
                c = parent[c]
        return True, cost, expanded, path

    return kernel


_KERNELS = {n: _make_kernel(n) for n in (8, 16, 32)}
"""One compiled kernel per neighbourhood (compiled, or loaded from the cache, on first use)."""


@lru_cache(maxsize=None)
def _facets(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Linear pieces of the obstacle-free path length in the n-neighbourhood (first octant).

    Between two angularly adjacent offsets u, v the shortest obstacle-free path to a point p
    in their cone is a u-run plus a v-run, of length L(p) = a X + b Y with L(u) = |u| and
    L(v) = |v|; over all cones the length is the maximum of these linear pieces (a polygon
    norm whose vertices are the offsets' unit vectors).  For n = 8 this is the octile distance.
    """
    offs = [(int(dx), int(dy)) for dx, dy in _offsets(n) if dx >= dy >= 0]
    offs.sort(key=lambda o: math.atan2(o[1], o[0]))
    fa, fb = [], []
    for (ux, uy), (vx, vy) in zip(offs[:-1], offs[1:]):
        lu, lv = math.hypot(ux, uy), math.hypot(vx, vy)
        det = ux * vy - uy * vx
        fa.append((lu * vy - lv * uy) / det)
        fb.append((lv * ux - lu * vx) / det)
    out = np.array(fa, dtype=np.float64), np.array(fb, dtype=np.float64)
    for a in out:
        a.setflags(write=False)
    return out


_NO_FACETS = np.zeros(0, dtype=np.float64)
_NO_FACETS.setflags(write=False)  # the same array type as _facets': one compiled signature


@lru_cache(maxsize=64)
def _tables(n: int, py: int):
    """Flat-index tables on a padded grid of row length py: each offset's flat delta and the
    CSR lists of its supercover's flat deltas (see the kernel)."""
    offs = _offsets(n)
    cstart = [0]
    cdelta: list[int] = []
    for dx, dy in offs:
        cdelta.extend(int(i) * py + int(j) for i, j in _supercover(int(dx), int(dy))
                      if (i, j) != (0, 0))
        cstart.append(len(cdelta))
    out = ((offs[:, 0] * py + offs[:, 1]).astype(np.int64), np.array(cstart, dtype=np.int64),
           np.array(cdelta, dtype=np.int64))
    for a in out:
        a.setflags(write=False)
    return out


# Search arrays of the last grid size planned on, reused by the next call of that size:
# fresh pages for a 2048² grid's ~80 MB cost more than the kernel's whole set-up.  A call
# takes the entry out of the dict (atomic under the GIL) and puts it back when done, so
# concurrent calls never share one; the arrays hold no result, only scratch (pos is left all
# -1 by the kernel, everything else is rewritten before it is read).
_WORKSPACE: dict[int, tuple[np.ndarray, ...]] = {}


def _take_workspace(n: int) -> tuple[np.ndarray, ...]:
    try:
        return _WORKSPACE.pop(n)
    except KeyError:
        pass
    _WORKSPACE.clear()  # keep one size only
    return (np.empty(n, dtype=np.float64), np.empty(n, dtype=np.uint8),
            np.full(n, -1, dtype=np.int32), np.empty(n, dtype=np.int32),
            np.empty(4 * n, dtype=np.float64))


# --------------------------------------------------------------------------- public API
def _as_blocked(blocked) -> np.ndarray:
    b = np.asarray(blocked)
    if b.ndim != 2 or b.shape[0] < 1 or b.shape[1] < 1:
        raise PlanningError(f"blocked must be a non-empty 2-D array, got shape {b.shape}")
    return b.astype(bool, copy=False)


def _as_cell(cell, what: str, shape) -> tuple[int, int]:
    try:
        ix, iy = (int(v) for v in cell)
    except (TypeError, ValueError):
        raise PlanningError(f"{what} must be a cell (ix, iy) of integers, got {cell!r}") from None
    nx, ny = shape
    if not (0 <= ix < nx and 0 <= iy < ny):
        raise PlanningError(f"{what} cell ({ix}, {iy}) is outside the {nx} x {ny} grid")
    return ix, iy


def snap_to_free(blocked, cell) -> tuple[int, int]:
    """Nearest free cell to ``cell`` by Euclidean centre distance (ties: lowest ix, then iy).

    ``cell`` itself when it is free; PlanningError when it is out of bounds or no cell is free.
    """
    b = _as_blocked(blocked)
    ix, iy = _as_cell(cell, "snap", b.shape)
    if not b[ix, iy]:
        return ix, iy
    nx, ny = b.shape
    r = 1
    while True:
        x0, x1 = max(ix - r, 0), min(ix + r + 1, nx)
        y0, y1 = max(iy - r, 0), min(iy + r + 1, ny)
        fx, fy = np.nonzero(~b[x0:x1, y0:y1])
        whole = x0 == 0 and y0 == 0 and x1 == nx and y1 == ny
        if len(fx):
            d2 = (fx + x0 - ix) ** 2 + (fy + y0 - iy) ** 2
            best = int(d2.min())
            # Anything nearer than sqrt(best) lies inside a window of that half-width.
            if best <= r * r or whole:
                k = int(np.argmin(d2))  # nonzero() is row-major: lowest ix, then iy, first
                return int(fx[k] + x0), int(fy[k] + y0)
            r = int(math.isqrt(best)) + 1
            continue
        if whole:
            raise PlanningError(f"cannot snap cell ({ix}, {iy}): the grid has no free cell")
        r *= 2


def plan(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int], *,
         neighbours: int = 32, weight: np.ndarray | None = None,
         snap: bool = False, heuristic: str = "neighbourhood") -> PlanResult:
    """Optimal A* path from ``start`` to ``goal`` over the free cells of ``blocked``.

    ``heuristic``: ``"euclidean"`` is the thesis' eq. 3.2; ``"neighbourhood"`` (default) is
    the obstacle-free path length in the chosen neighbourhood (octile distance for 8), which is
    never below eq. 3.2 and never above the true cost, so the result is just as optimal (same
    cost) while far fewer nodes are expanded.

    Raises PlanningError on bad input: start/goal out of bounds, start/goal blocked and
    ``snap`` False, wrong shapes, negative or non-finite weights, unknown neighbourhood.
    An unreachable goal is not an error: ``found`` is False and ``reason`` says why.
    """
    b = _as_blocked(blocked)
    neighbour_offsets(neighbours)  # validates the neighbourhood
    if heuristic == "neighbourhood":
        fa, fb = _facets(int(neighbours))
    elif heuristic == "euclidean":
        fa = fb = _NO_FACETS
    else:
        raise PlanningError(f"heuristic must be 'neighbourhood' or 'euclidean', got {heuristic!r}")
    s = _as_cell(start, "start", b.shape)
    t = _as_cell(goal, "goal", b.shape)
    w = None
    if weight is not None:
        w = np.asarray(weight, dtype=np.float64)
        if w.shape != b.shape:
            raise PlanningError(f"weight shape {w.shape} does not match grid shape {b.shape}")
        if not np.all(np.isfinite(w)) or (w.size and w.min() < 0):
            raise PlanningError("weight must be finite and >= 0 everywhere")
    for name, c in (("start", s), ("goal", t)):
        if b[c]:
            if not snap:
                raise PlanningError(f"{name} cell {c} is blocked (use snap=True to move it "
                                    f"to the nearest free cell)")
    if snap:
        s = snap_to_free(b, s)
        t = snap_to_free(b, t)

    nx, ny = b.shape
    px, py = nx + 2 * _PAD, ny + 2 * _PAD
    if px * py >= 2**31:
        raise PlanningError(f"grid {nx} x {ny} is too large for the planner (int32 parents)")
    off, cstart, cdelta = _tables(int(neighbours), py)
    wflat = None
    if w is not None:
        wp = np.zeros((px, py), dtype=np.float64)
        wp[_PAD:_PAD + nx, _PAD:_PAD + ny] = w
        wflat = wp.ravel()
    sf = (s[0] + _PAD) * py + (s[1] + _PAD)
    tf = (t[0] + _PAD) * py + (t[1] + _PAD)
    ws = _take_workspace(px * py)
    g, colmask, pos, parent, heap = ws
    _init_grid(np.ascontiguousarray(b), {8: 1, 16: 2, 32: 3}[int(neighbours)], px, py, g,
               colmask)
    found, cost, expanded, path = _KERNELS[int(neighbours)](
        g, colmask, pos, parent, heap, wflat, py, sf, tf, off, cstart, cdelta, fa, fb)
    _WORKSPACE[px * py] = ws  # only after a clean return (pos is all -1 again)
    if not found:
        return PlanResult(False, np.empty((0, 2), dtype=np.int64), math.inf, int(expanded),
                          s, t, f"no path from {s} to {t}: goal region unreachable "
                          f"({int(expanded)} cells reachable from the start)")
    cells = np.empty((len(path), 2), dtype=np.int64)
    cells[:, 0] = path // py - _PAD
    cells[:, 1] = path % py - _PAD
    return PlanResult(True, cells, float(cost), int(expanded), s, t, "")


def warmup(neighbours: int | None = None) -> None:
    """Compile (or load from numba's cache) the A* kernels on a tiny grid: for one
    neighbourhood, or all three by default, each unweighted and weighted (the re-planner's)."""
    b = np.zeros((8, 8), dtype=bool)
    b[3, 1:7] = True
    for n in (8, 16, 32) if neighbours is None else (neighbours,):
        plan(b, (0, 0), (7, 7), neighbours=n)
        plan(b, (0, 0), (7, 7), neighbours=n, weight=np.ones((8, 8)), heuristic="euclidean")
