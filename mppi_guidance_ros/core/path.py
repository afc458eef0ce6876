"""Polyline path and the look-ahead virtual target (paper section 2.2).

Rule (the same in the truth loop, in every MPPI rollout and in the ROS node):

* the target starts on waypoint 1 (segment 0, arc position 0);
* while the target is *inside* the look-ahead circle of radius ``R_la`` around the
  UAV, it moves forward to the point where the path leaves that circle; if the
  current segment ends inside the circle, the target switches to the next segment
  at the waypoint and continues; it never moves backwards;
* when the UAV is farther than ``R_la`` from the target but its circle meets the
  target's segment ahead of the target (a start off the path that reaches the first
  leg away from waypoint 1), the target moves forward to that crossing in the same way;
* otherwise the target waits;
* the target stops at the final waypoint; the task is complete when the target is
  there and the UAV is within ``R_la`` of it.

The target state is ``(segment, s)``: segment index and arc position [m] along
that segment. The batched update works on NumPy or CuPy arrays alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .backend import get_array_module
from .validation import ConfigError

MIN_SEGMENT_LENGTH = 1e-6  # [m]
# Most waypoints of a path (core, scenario files, node parameters, nav_msgs/Path inputs). The
# cost of an MPPI solve grows linearly with the segments (every rollout step measures the
# distance to every segment; docs/NODES.md, "Limits"); the fused CUDA kernel keeps the path in
# shared memory. A longer path is refused with this limit named: thin it to its corners.
MAX_WAYPOINTS = 1000


class Path:
    """A polyline of waypoints ``(M+1, 2)`` in ``map`` [m] with M >= 1 segments."""

    def __init__(self, waypoints, where: str = "waypoints"):
        try:
            wp = np.asarray(waypoints, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a list of [x, y] pairs, got {waypoints!r}") from None
        if wp.ndim != 2 or wp.shape[1] != 2:
            raise ConfigError(f"{where}: expected a list of [x, y] pairs, got shape {wp.shape}")
        if wp.shape[0] < 2:
            raise ConfigError(f"{where}: need at least 2 waypoints, got {wp.shape[0]}")
        if wp.shape[0] > MAX_WAYPOINTS:
            raise ConfigError(f"{where}: {wp.shape[0]} waypoints is more than the limit of {MAX_WAYPOINTS} "
                              "(thin the path to its corners)")
        bad = np.argwhere(~np.isfinite(wp))
        if bad.size:
            i, j = bad[0]
            raise ConfigError(f"{where}[{i}][{j}]: must be finite, got {wp[i, j]!r}")
        seg = np.diff(wp, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        short = np.flatnonzero(length < MIN_SEGMENT_LENGTH)
        if short.size:
            i = int(short[0])
            raise ConfigError(f"{where}[{i + 1}]: zero-length segment, waypoint {wp[i + 1].tolist()} "
                              f"repeats waypoint {i} {wp[i].tolist()}")
        self.waypoints = wp
        self.start = wp[:-1].copy()                  # A_j  (M, 2)
        self.end = wp[1:].copy()                     # B_j  (M, 2)
        self.length = length                         # L_j  (M,)
        self.direction = seg / length[:, None]       # unit D_j (M, 2)
        self.heading = np.arctan2(seg[:, 1], seg[:, 0])  # path angle of each segment [rad]
        self.arc_start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        self.total_length = float(length.sum())
        self._device_cache = {}

    @property
    def n_segments(self) -> int:
        return self.length.shape[0]

    def arrays(self, xp=np, dtype=np.float64):
        """Path arrays on the device of ``xp`` (cached): start, end, direction, length, heading."""
        key = (xp.__name__, np.dtype(dtype).str)
        if key not in self._device_cache:
            a = [xp.asarray(v, dtype=dtype) for v in (self.start, self.end, self.direction, self.length, self.heading)]
            m = self.n_segments
            self._device_cache[key] = PathArrays(*a, last=m - 1, fx=a[1][m - 1, 0], fy=a[1][m - 1, 1],
                                                 l_last=a[3][m - 1])
        return self._device_cache[key]

    def columns(self, idx=None, repeat: int = 1, xp=np, dtype=np.float64) -> "PathArrays":
        """:meth:`PathBatch.columns` of this one path, flown by every flight: its own arrays (they broadcast
        against any columns)."""
        return self.arrays(xp, dtype)

    def arc_of(self, seg, idx=None):
        """The arc [m] at which segments ``seg`` start (:meth:`PathBatch.arc_of` of this one path)."""
        return self.arc_start[seg]

    def segments(self) -> tuple:
        """``((ax, ay, dx, dy, L), ...)`` per segment as Python floats (cached): :func:`advance_target_one`."""
        got = self._device_cache.get("floats")
        if got is None:
            got = self._device_cache["floats"] = tuple(
                (float(a[0]), float(a[1]), float(d[0]), float(d[1]), float(n))
                for a, d, n in zip(self.start, self.direction, self.length))
        return got

    def point(self, seg, s):
        """Point at arc position ``s`` on segment ``seg`` (scalars or arrays)."""
        seg = np.asarray(seg)
        return (self.start[seg, 0] + s * self.direction[seg, 0],
                self.start[seg, 1] + s * self.direction[seg, 1])

    def locate(self, x: float, y: float, hint: int = 0, tol: float = 1e-3):
        """``(segment, s)`` of a point on the path, searching forward from ``hint``.

        Used to recover the target state from a transported point (ROS). Returns
        the first segment at or after ``hint`` whose distance to the point is
        within ``tol``; otherwise the nearest segment overall.
        """
        best = None
        for j in list(range(max(hint, 0), self.n_segments)) + list(range(0, max(hint, 0))):
            rx, ry = x - self.start[j, 0], y - self.start[j, 1]
            s = min(max(rx * self.direction[j, 0] + ry * self.direction[j, 1], 0.0), self.length[j])
            d = math.hypot(x - (self.start[j, 0] + s * self.direction[j, 0]),
                           y - (self.start[j, 1] + s * self.direction[j, 1]))
            if d <= tol:
                return j, float(s)
            if best is None or d < best[0]:
                best = (d, j, float(s))
        return best[1], best[2]

    def locate_from(self, seg: int, s: float, x: float, y: float, tol: float = 1e-6):
        """``(segment, s)`` of a point reached by monotone progress from ``(seg, s)``, or ``None``.

        The first candidate along the path from ``(seg, s)`` on: the point's projection onto
        segment ``seg`` at or after ``s`` (``- tol``), then onto the segments after it, each
        accepted when the point lies within ``tol`` of the segment. Unlike :meth:`locate`, a
        point where the path overlaps or crosses itself (an out-and-back, a figure-eight)
        resolves to the pass the target is on, never to an earlier one; ``None`` when the
        point is on no segment at or ahead of ``(seg, s)`` (the target went backwards or
        jumped off the path).
        """
        seg = max(int(seg), 0)
        for j in range(seg, self.n_segments):
            rx, ry = x - self.start[j, 0], y - self.start[j, 1]
            sj = min(max(rx * self.direction[j, 0] + ry * self.direction[j, 1], 0.0), float(self.length[j]))
            d = math.hypot(x - (self.start[j, 0] + sj * self.direction[j, 0]),
                           y - (self.start[j, 1] + sj * self.direction[j, 1]))
            if d > tol:
                continue
            if j == seg:
                if sj < s - tol:
                    continue  # behind the target on its own segment
                sj = max(sj, min(float(s), float(self.length[j])))
            return j, float(sj)
        return None

    def distance(self, px, py):
        """Shortest distance from points to the polyline (any array shape)."""
        xp = get_array_module(px)
        pa = self.arrays(xp, px.dtype if hasattr(px, "dtype") else np.float64)
        return path_distance(pa, px, py)


@dataclass(frozen=True)
class PathArrays:
    """The segments of a path as arrays (:meth:`Path.arrays`): ``start``, ``end``, ``direction`` (M, 2),
    ``length``, ``heading`` (M,); ``last`` the last segment's index, ``(fx, fy)`` the final waypoint, ``l_last``
    the last segment's length.

    Paths of several flights (:meth:`PathBatch.columns`) have a trailing axis of columns P, one per value of the
    data they measure (a flight, or a flight's sample): ``start`` (S, 2, P), ``length`` (S, P), ..., ``last``,
    ``fx``, ``fy``, ``l_last`` (P,), and ``cols`` = ``arange(P)``. ``S`` is the longest path's segments; a
    shorter path's segments after its ``last`` repeat its last one and never count (:func:`nearest_segment`
    leaves them out; the target stops at ``last``). The functions below take either form: on columns, the data's
    last axis is P."""

    start: object
    end: object
    direction: object
    length: object
    heading: object
    last: object = None
    fx: object = None
    fy: object = None
    l_last: object = None
    cols: object = None

    def take(self, a, seg):
        """The values of the per-segment array ``a`` (``pa.length``, ``pa.start[:, 0]``, ...) at the segments
        ``seg``: ``a[seg]`` of one path, each column's own path's on columns."""
        if self.cols is None:
            return get_array_module(seg).take(a, seg)
        return a[seg, self.cols]

    def select(self, cols):
        """These arrays for the data columns ``cols`` (an index array), in that order; one path: itself."""
        if self.cols is None:
            return self
        xp = get_array_module(self.length)
        sub = [v[..., cols] for v in (self.start, self.end, self.direction, self.length, self.heading,
                                     self.last, self.fx, self.fy, self.l_last)]
        return PathArrays(*sub, cols=xp.arange(sub[3].shape[-1]))


class PathBatch:
    """The paths of a batch of flights, one per flight (:class:`Path` s, shared where flights fly the same one):
    :meth:`columns` gives the columns' form of :class:`PathArrays` the batched engines measure with (a
    :class:`Path` has the same two methods, for a batch that flies one path)."""

    def __init__(self, paths):
        self.paths = list(paths)
        if not self.paths:
            raise ValueError("path batch: needs at least one path")
        self.n_segments = max(p.n_segments for p in self.paths)
        S, F = self.n_segments, len(self.paths)
        self.last = np.array([p.n_segments - 1 for p in self.paths], dtype=np.int64)
        pad = np.minimum(np.arange(S)[:, None], self.last[None, :])    # (S, F): segment j, or the path's last
        stack = {}
        for name in ("start", "end", "direction", "length", "heading", "arc_start"):
            vals = [getattr(p, name) for p in self.paths]
            stack[name] = np.stack([v[pad[:, i]] for i, v in enumerate(vals)], axis=-1)   # (S, [2,] F)
        self._host = stack
        self.arc_start = stack["arc_start"]            # (S, F)
        self.final = np.array([p.waypoints[-1] for p in self.paths])   # (F, 2)
        self._cache = {}

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i) -> Path:
        return self.paths[i]

    def arc_of(self, seg, idx):
        """The arc [m] at which the flights ``idx``'s segments ``seg`` start."""
        return self.arc_start[seg, idx]

    def columns(self, idx=None, repeat: int = 1, xp=np, dtype=np.float64) -> PathArrays:
        """The columns' :class:`PathArrays` of the flights ``idx`` (default: all, in order), each flight's
        repeated over ``repeat`` columns side by side (its samples: ``(A repeat,)``)."""
        key = None
        if idx is None:
            key = (repeat, xp.__name__, np.dtype(dtype).str)
            if key in self._cache:
                return self._cache[key]
            idx = np.arange(len(self.paths))
        idx = np.asarray(idx, dtype=np.int64)
        cols = np.repeat(idx, repeat) if repeat > 1 else idx
        h = self._host
        fields = [xp.asarray(h[n][..., cols], dtype=dtype) for n in ("start", "end", "direction", "length",
                                                                    "heading")]
        last = self.last[cols]
        fin = self.final[cols]
        pa = PathArrays(*fields, last=xp.asarray(last), fx=xp.asarray(fin[:, 0], dtype=dtype),
                        fy=xp.asarray(fin[:, 1], dtype=dtype),
                        l_last=xp.asarray(h["length"][last, cols], dtype=dtype), cols=xp.arange(cols.size))
        if key is not None:
            self._cache[key] = pa
        return pa


def path_distance(pa: PathArrays, px, py):
    """Shortest distance from points ``(px, py)`` to the polyline, elementwise."""
    return nearest_segment(pa, px, py, index=False)[0]


# A later segment is the nearest where its squared distance is within this of the best so far: beyond
# the end of a segment and before the start of the next (the outer wedge of a corner) both distances
# are the one to the shared waypoint, and rounding must not pick the segment (float32 kernels, float64
# NumPy and jit agree up to a measure-zero boundary).
NEAR_TIE_REL, NEAR_TIE_ABS = 1e-4, 1e-6  # [-], [m^2]


# The stretch of path that the nearest-leg cost terms measure against (the path distance, its wall, the
# track heading, the cost-to-go term's peak): the virtual target's segment and the segments within
# LEG_WINDOW look-ahead distances of path behind the target (:func:`window_start`). The vehicle flies
# about R_la behind the target, a corner's lag adds about as much; beyond that a leg of the path is
# another part of the mission -- the other lane of a survey, the return leg of an out-and-back, the
# last leg of a closed lap beside the first -- and measuring against it pulls the vehicle there.
LEG_WINDOW = 2.0   # [look-ahead distances]


def window_start(pa: PathArrays, seg, s, back: float):
    """The first segment of the nearest-leg window of targets ``(seg, s)``, elementwise: ``seg`` walked back
    while the path from the segment's start to the target is shorter than ``back`` [m]
    (``LEG_WINDOW x R_la``). The same walk, in the same order of sums, as the jit and the kernels."""
    xp = get_array_module(s)
    lo = seg
    rem = s
    for _ in range(pa.length.shape[0] - 1):
        walk = (lo > 0) & (rem < back)
        if xp is np and not walk.any():
            break
        lo = xp.where(walk, lo - 1, lo)
        rem = xp.where(walk, rem + pa.take(pa.length, lo), rem)
    return lo


def nearest_segment(pa: PathArrays, px, py, index=True, lo=None, hi=None):
    """``(distance, segment)``: the shortest distance from points ``(px, py)`` to the polyline and the
    segment that has it, elementwise (on a tie, :data:`NEAR_TIE_REL`, the later one: past the end of a
    segment the next one is the track); with ``index=False`` the segment is ``None`` (not computed);
    ``index="first"``: the first segment at the exact minimum (the peak's chords, as the fused backends).
    ``lo``, ``hi`` (int arrays broadcastable to ``px``, both or neither): only segments ``lo..hi`` count
    (the nearest-leg window: :func:`window_start` and the target's segment)."""
    xp = get_array_module(px)
    best = seg = None
    m = pa.length.shape[0]
    if m > 1 and xp.ndim(px) == 1:   # one point per flight: all segments at once, O(M K) memory
        return _nearest_rows(pa, px, py, index, lo, hi, xp)
    for j in range(m):  # M is small; loop keeps memory at O(K N)
        rx = px - pa.start[j, 0]
        ry = py - pa.start[j, 1]
        s = xp.clip(rx * pa.direction[j, 0] + ry * pa.direction[j, 1], 0.0, pa.length[j])
        d2 = (rx - s * pa.direction[j, 0]) ** 2 + (ry - s * pa.direction[j, 1]) ** 2
        if lo is not None and m > 1:
            d2 = xp.where((lo <= j) & (j <= hi), d2, xp.inf)
        elif pa.cols is not None and j:
            d2 = xp.where(j <= pa.last, d2, xp.inf)   # past a shorter path's last segment
        if best is None:
            best = d2
            seg = xp.zeros(xp.shape(d2), dtype=xp.int64) if index else None
        else:
            if index == "first":
                seg = xp.where(d2 < best, j, seg)
            elif index:
                seg = xp.where(d2 <= best * (1.0 + NEAR_TIE_REL) + NEAR_TIE_ABS, j, seg)
            best = xp.minimum(best, d2)
    return xp.sqrt(best), seg


def _nearest_rows(pa: PathArrays, px, py, index, lo, hi, xp):
    """:func:`nearest_segment` of points ``(K,)``: the segments' squared distances as rows ``(M, K)``, then the same
    rule (and the same arithmetic) as its loop."""
    one = pa.cols is None
    col = (lambda a: a[:, None]) if one else (lambda a: a)   # (M,) -> (M, 1) of one path; (M, K) already
    sx, sy = col(pa.start[:, 0]), col(pa.start[:, 1])
    dx, dy = col(pa.direction[:, 0]), col(pa.direction[:, 1])
    rx, ry = px[None, :] - sx, py[None, :] - sy
    s = xp.clip(rx * dx + ry * dy, 0.0, col(pa.length))
    d2 = (rx - s * dx) ** 2 + (ry - s * dy) ** 2
    j = xp.arange(d2.shape[0])[:, None]
    if lo is not None:
        d2 = xp.where((lo <= j) & (j <= hi), d2, xp.inf)
    elif not one:
        d2 = xp.where(j <= pa.last, d2, xp.inf)
    if not index:
        return xp.sqrt(d2.min(axis=0)), None
    best, seg = d2[0], xp.zeros(d2.shape[1], dtype=xp.int64)
    for k in range(1, d2.shape[0]):
        if index == "first":
            seg = xp.where(d2[k] < best, k, seg)
        else:
            seg = xp.where(d2[k] <= best * (1.0 + NEAR_TIE_REL) + NEAR_TIE_ABS, k, seg)
        best = xp.minimum(best, d2[k])
    return xp.sqrt(best), seg


def advance_target(pa: PathArrays, px, py, seg, s, look_ahead: float):
    """One update of the virtual target for a batch of UAV positions.

    ``px, py, s``: float arrays (K,); ``seg``: int array (K,). Returns new ``(seg, s)``.

    With ``r = p - A_j``, ``b = r . D_j`` and ``c = |r|^2 - R^2``, the squared distance
    from the UAV to the point at arc ``s`` is ``s^2 - 2 s b + c + R^2``, and the segment's
    line crosses the circle at ``s_entry, s_exit = b -/+ sqrt(b^2 - c)``. The target moves
    to ``min(s_exit, L_j)`` when the circle meets the segment ahead of it (``b^2 > c``,
    ``s_exit > s`` and ``s_entry <= L_j``): always when it is inside the circle (the
    paper's rule), and also when the UAV reaches the segment ahead of a target it never
    came near (a start off the path, away from the first waypoint), which would
    otherwise wait for good. Outside those cases it waits; it never moves backwards. A
    segment switch happens when ``s_exit`` lies beyond the segment's end; each pass
    handles one switch, so the loop runs at most M times and usually once.
    """
    xp = get_array_module(px)
    m = pa.length.shape[0]
    r2 = look_ahead * look_ahead
    s_new = s
    active = None
    for _ in range(m):
        ax, ay = pa.take(pa.start[:, 0], seg), pa.take(pa.start[:, 1], seg)
        dx, dy = pa.take(pa.direction[:, 0], seg), pa.take(pa.direction[:, 1], seg)
        length = pa.take(pa.length, seg)
        rx, ry = px - ax, py - ay
        b = rx * dx + ry * dy
        c = rx * rx + ry * ry - r2
        disc = b * b - c
        root = xp.sqrt(xp.maximum(disc, 0.0))
        s_exit = b + root
        if active is None:  # first pass: the circle meets the segment ahead of the target (never backwards)
            active = (disc > 0.0) & (s_exit > s_new) & (b - root <= length)
        s_new = xp.where(active, xp.minimum(xp.maximum(s_exit, s_new), length), s_new)
        switch = active & (s_exit > length) & (seg < pa.last)
        # NumPy: stop once no sample switches (usually after one pass). CuPy: run all M
        # passes rather than wait for the device on every step to test ``any``.
        if m == 1 or (xp is np and not switch.any()):
            break
        seg = xp.where(switch, seg + 1, seg)
        s_new = xp.where(switch, 0.0, s_new)
        active = switch
    return seg, s_new


def advance_target_one(segments, px: float, py: float, seg: int, s: float, look_ahead: float):
    """:func:`advance_target` for one position, on Python floats (``segments``: :meth:`Path.segments`): the same
    operations in the same order, so the same ``(seg, s)`` bit for bit, without NumPy's per-call cost (the truth
    loop's and the nodes' one vehicle per call)."""
    m = len(segments)
    r2 = look_ahead * look_ahead
    active = None
    for _ in range(m):
        ax, ay, dx, dy, length = segments[seg]
        rx, ry = px - ax, py - ay
        b = rx * dx + ry * dy
        c = rx * rx + ry * ry - r2
        disc = b * b - c
        root = math.sqrt(disc if disc > 0.0 else 0.0)
        s_exit = b + root
        if active is None:
            active = disc > 0.0 and s_exit > s and b - root <= length
        if active:
            s = min(s_exit if s_exit > s else s, length)
        if not (active and s_exit > length and seg < m - 1):
            break
        seg += 1
        s = 0.0
    return seg, s


@dataclass
class TargetState:
    """The virtual target: segment index and arc position [m] on it."""

    seg: int = 0
    s: float = 0.0


class VirtualTarget:
    """Stateful virtual target for one vehicle (truth loop, ROS node). Its point and the completion test are
    computed on the path's floats (:meth:`Path.segments`): :meth:`Path.point`'s arithmetic, without NumPy."""

    def __init__(self, path: Path, look_ahead: float):
        if not (look_ahead > 0 and math.isfinite(look_ahead)):
            raise ConfigError(f"look_ahead: must be > 0, got {look_ahead!r}")
        self.path = path
        self.look_ahead = float(look_ahead)
        self.state = TargetState()
        self._pa = path.arrays(np)
        self._segments = path.segments()
        self._last = path.n_segments - 1
        self._final = tuple(float(v) for v in path.waypoints[-1])

    def reset(self):
        self.state = TargetState()

    def update(self, x: float, y: float) -> TargetState:
        seg, s = advance_target_one(self._segments, float(x), float(y), self.state.seg, self.state.s,
                                    self.look_ahead)
        self.state = TargetState(seg, s)
        return self.state

    @property
    def point(self) -> tuple[float, float]:
        st = self.state
        ax, ay, dx, dy, _ = self._segments[st.seg]
        s = float(st.s)
        return ax + s * dx, ay + s * dy

    @property
    def at_final_waypoint(self) -> bool:
        st = self.state
        return st.seg == self._last and st.s >= self._segments[self._last][4]

    def complete(self, x: float, y: float) -> bool:
        """Target on the final waypoint and the UAV within the look-ahead distance of it."""
        fx, fy = self._final
        return self.at_final_waypoint and math.hypot(x - fx, y - fy) <= self.look_ahead


class TargetTracker:
    """The target state ``(segment, s)`` recovered from transported target points (ROS).

    A node that receives the virtual target as a point (the controller) must know which
    segment and arc position that point stands for: on a path that overlaps or crosses
    itself one point lies on several segments. :meth:`follow` takes the UAV position and the
    target point of the same step and tries, in order:

    ``rule``
        the section 2.2 update (:func:`advance_target`, the code the target node runs) from
        the last recovered state with this UAV position; taken when it lands on the point
        (within ``tol``): the state is then exactly the target node's;
    ``forward``
        monotone progress, :meth:`Path.locate_from` the last state (a skipped update, a
        different ``look_ahead``, a target node that joined at the nearest point);
    ``relocated``
        the nearest path point (:meth:`Path.locate`): the point is behind the last state or
        off the path (a restarted target node on its first waypoint); the caller says so.
    """

    def __init__(self, path: Path, look_ahead: float, tol: float = 1e-6):
        self.path = path
        self.look_ahead = float(look_ahead)
        self.tol = float(tol)
        self.state = TargetState()
        self._pa = path.arrays(np)

    def reset(self) -> None:
        self.state = TargetState()

    def follow(self, uav_x: float, uav_y: float, tx: float, ty: float) -> tuple[TargetState, str]:
        st = self.state
        segs = self.path.segments()
        seg, s = advance_target_one(segs, float(uav_x), float(uav_y), st.seg, float(st.s), self.look_ahead)
        ax, ay, dx, dy, _ = segs[seg]
        if math.hypot(ax + s * dx - tx, ay + s * dy - ty) <= self.tol:
            how = "rule"
        else:
            got = self.path.locate_from(st.seg, st.s, tx, ty, self.tol)
            if got is not None:
                (seg, s), how = got, "forward"
            else:
                (seg, s), how = self.path.locate(tx, ty, hint=0, tol=self.tol), "relocated"
        self.state = TargetState(seg, s)
        return self.state, how
