"""The part of a path that a cost-to-go grid covers: :func:`path_window`.

The grid's value (:mod:`~mppi_guidance_ros.core.cost_to_go`) depends on the position and heading alone, not
on how far along the path the vehicle is: it prices the cheapest way to the grid's exit set from every state.
Where the path comes back to itself, the way along the path and a short cut across to a later part of it
reach the same exit, and the value takes the short cut: on a closed lap (the last waypoint on the first) the
exit is next to the start, so along the first legs the value is lowest behind the vehicle, and the term and
the grid's policy turn it round. A grid therefore covers a *window* of the path ahead of the virtual target,
one that never comes back to itself:

* it starts ``2 R_la`` behind the target (the vehicle is within ``R_la`` of a target that moves, and the grid
  is used while the target advances further), at the path's start at the latest -- or, once the target is within
  ``2 R_la`` of the point where a window from there would end because the path comes back to itself (a hairpin's
  vertex, an out-and-back's turn), at that point: a window that ends at a hairpin is of no use past it, and the one
  after it must not wait for the target to be ``2 R_la`` past the vertex (the gap between the two grids is where the
  hairpin is flown, and a target stalled in it would never get a grid);
* it ends at the first of: the path's end; ``reach`` metres of path after its start; the last point before the
  path comes back to itself. A point at arc ``u`` *comes back* to an earlier point of the window at arc ``v``
  when their distance ``c`` is less than both ``(u - v) / 4`` (the path between them turned by more than
  about 150 deg: the corners of a triangle, 120 deg, do not count) and ``2 (R_la + epsilon (u - v))``: a flight
  across the gap flies about ``c / 2`` from the path and needs to reach only the exit's look-ahead circle,
  while the value charges ``epsilon`` (``distance_weight``) per metre of the way round, so a gap this narrow
  is a cheaper way than the path (the charge of a ``reach`` of 100 m is 1.5 m at the shipped 0.015);
* its exit set is a circle about its end point: the look-ahead circle where that is the path's end (the mission's
  completion rule), a smaller one (:func:`exit_radius`) before it.

A window that ends where the path comes back (before the path's end) is a *turn* window: the one after it
(:func:`next_window`) does not depend on where the target is, and takes over at the turn window's ``handover``,
``2 R_la`` before its end (:class:`PathWindow`; the provider computes its grid as soon as the turn window's is in).

A path at most ``reach`` long that does not come back to itself is its own window, whatever the target's
position: its grid is the whole path's. The windows of a lap, an out-and-back or a lawnmower survey whose
legs are closer than about ``2 R_la`` end before the path passes the vehicle's part again, and a long path
(hundreds of metres) gets a grid of its window where its whole grid would exceed ``max_cells``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STEP = 0.5          # [m] the spacing of the points at which the window's end is searched
_EDGE = 1e-3        # [m] a waypoint this close to a window's end is that end (no zero-length segment)


@dataclass(frozen=True)
class PathWindow:
    """A window of a path: its ``waypoints`` (K, 2), the arcs ``start`` and ``end`` [m] along the path it
    covers, whether it ends at the path's end (``final``: its exit is the mission's) and whether it is the
    whole path (``whole``: ``waypoints`` is the path's own array). ``handover`` [m]: for a window that ends
    where the path comes back to itself (before the path's end), the target's arc from which the window after
    it prices the rollouts (``2 R_la`` before this one's end, where :func:`path_window` starts the next window
    at that end); ``inf`` for the others, whose next window is the one at the target once it is due."""

    waypoints: np.ndarray
    start: float
    end: float
    final: bool
    whole: bool
    handover: float = float("inf")

    @property
    def length(self) -> float:
        return self.end - self.start

    @property
    def turn(self) -> bool:
        """Whether the window ends where the path comes back to itself (a hairpin's vertex, an out-and-back's
        turn, a survey's next leg), before the path's end: the window after it does not depend on where the
        target is, so it is computed at once (:func:`next_window`)."""
        return self.handover != float("inf")

    def due(self, arc: float) -> bool:
        """Whether the next window should be computed with the target at ``arc``: past the middle of a
        window that ends before the path's end; at once where the window ends at a turn."""
        return not self.final and (self.turn or arc >= self.start + 0.5 * self.length)

    def covers(self, arc: float) -> bool:
        """Whether the window's grid still prices the rollouts with the target at ``arc``: a window that ends
        before the path's end does up to three quarters of its length (beyond, the rollouts' ends reach past
        its exit, where its value points back to it), one that ends at a turn also up to its ``handover``."""
        return self.final or arc <= self.cover

    @property
    def cover(self) -> float:
        """The arc [m] up to which a window that ends before the path's end prices the rollouts (:meth:`covers`)."""
        three_quarters = self.start + 0.75 * self.length
        return max(three_quarters, self.handover) if self.turn else three_quarters


def _points(path, a: float, b: float, step: float):
    """Arcs from ``a`` to ``b`` about ``step`` apart (both ends, and the waypoints between) and their points."""
    n = max(1, int(np.ceil((b - a) / step)))
    s = np.linspace(a, b, n + 1)
    s = np.union1d(s, path.arc_start[(path.arc_start > a) & (path.arc_start < b)])
    seg = np.clip(np.searchsorted(path.arc_start, s, side="right") - 1, 0, path.n_segments - 1)
    u = np.minimum(s - path.arc_start[seg], path.length[seg])
    return s, np.stack([path.start[seg, 0] + u * path.direction[seg, 0],
                        path.start[seg, 1] + u * path.direction[seg, 1]], axis=1)


def come_back(path, a: float, b: float, look_ahead: float, distance_weight: float, step: float = STEP):
    """``(u, s)``: ``u`` the first arc in ``(a, b]`` at which the path comes back to itself (module docstring),
    or ``None``; ``s`` the arcs searched (about ``step`` apart, the waypoints among them)."""
    s, p = _points(path, a, b, step)
    ds = s[:, None] - s[None, :]                                   # u - v, u the row
    c = np.hypot(p[:, None, 0] - p[None, :, 0], p[:, None, 1] - p[None, :, 1])
    back = (ds > 0) & (c < 0.25 * ds) & (c < 2.0 * (look_ahead + distance_weight * ds))
    rows = np.flatnonzero(back.any(axis=1))
    return None if rows.size == 0 else float(s[rows[0]]), s


def path_window(path, arc: float, reach: float, look_ahead: float, distance_weight: float,
                step: float = STEP) -> PathWindow:
    """The window of ``path`` (a :class:`~mppi_guidance_ros.core.path.Path`) for a target at arc ``arc``
    [m] (module docstring)."""
    total = path.total_length
    if total <= reach and _never_comes_back(path, look_ahead, distance_weight, step):
        return PathWindow(path.waypoints, 0.0, total, True, True)
    arc = float(arc)
    a = min(max(0.0, arc - 2.0 * look_ahead), total)
    while True:
        b = min(a + reach, total)
        u, s = come_back(path, a, b, look_ahead, distance_weight, step)
        if u is None:
            turn = False
            break
        before = s[s < u]
        b = float(before[-1]) if before.size > 1 else float(s[min(1, s.size - 1)])   # at least one step
        turn = b < total - _EDGE
        if not turn or arc < b - 2.0 * look_ahead:
            break
        a = b   # the target is within 2 R_la of where the path comes back: the window after that point
    final = b >= total - _EDGE
    return PathWindow(_waypoints(path, a, b), a, b, final, False,
                      b - 2.0 * look_ahead if turn and not final else float("inf"))


INNER_EXIT = 0.3    # the exit radius of a window that ends before the path's end, in look-ahead distances


def exit_radius(window: PathWindow, look_ahead: float, cell: float) -> float:
    """The radius [m] of ``window``'s exit set about its end point: the look-ahead (the mission's completion rule)
    where it ends at the path's end; :data:`INNER_EXIT` look-aheads where it ends before it, at least the grid's
    ``cell`` (a smaller circle may hold none of the grid's points, and no flight would reach it). A window's end is an
    arbitrary point of the path, and a look-ahead circle about it reaches across to any part of the window that
    runs within ``R_la`` of it (an out-and-back's first leg beside its return leg): the value would fly back along
    that part and step into the circle, a short cut that the target, waiting at the turn, never takes."""
    if window.final:
        return float(look_ahead)
    return min(float(look_ahead), max(INNER_EXIT * float(look_ahead), float(cell)))


def next_window(path, window: PathWindow, reach: float, look_ahead: float, distance_weight: float,
                step: float = STEP) -> PathWindow:
    """The window after ``window``, one that ends at a turn (:attr:`PathWindow.turn`): :func:`path_window` with the
    target at its end (a window from that end on where it is a hairpin's vertex or an out-and-back's turn; from
    ``2 R_la`` before it where a survey's legs run alongside). It prices the rollouts from ``window.handover`` on,
    and is computed as soon as ``window`` is: a window at a turn is often shorter than a grid's compute delay."""
    return path_window(path, window.end, reach, look_ahead, distance_weight, step)


_WHOLE = {}        # (waypoints, look_ahead, distance_weight, step) -> whether the whole path never comes back
_WHOLE_MAX = 4096  # entries kept (a campaign's paths; cleared when full)


def _never_comes_back(path, look_ahead: float, distance_weight: float, step: float) -> bool:
    """Whether ``path`` never comes back to itself (:func:`come_back` over its whole length), remembered per path:
    every grid request of a path asks it again, and the search compares every pair of its points."""
    wp = np.ascontiguousarray(path.waypoints, dtype=float)
    key = (wp.shape, wp.tobytes(), float(look_ahead), float(distance_weight), float(step))
    hit = _WHOLE.get(key)
    if hit is None:
        hit = come_back(path, 0.0, path.total_length, look_ahead, distance_weight, step)[0] is None
        if len(_WHOLE) >= _WHOLE_MAX:
            _WHOLE.clear()
        _WHOLE[key] = hit
    return hit


def _waypoints(path, a: float, b: float) -> np.ndarray:
    """The polyline of ``path`` from arc ``a`` to ``b``: its points there and the waypoints between."""
    ends = _points(path, a, b, max(b - a, 1.0))[1]
    inner = (path.arc_start > a + _EDGE) & (path.arc_start < b - _EDGE)
    wp = [ends[0], *path.start[inner], ends[-1]]
    if b >= path.total_length - _EDGE:
        wp[-1] = path.waypoints[-1]
    return np.array(wp, dtype=float)
