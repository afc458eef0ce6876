"""Failure detectors of one flight: pure functions over its trajectory, the same in every engine.

A trajectory is a mapping of equal-length arrays sampled every ``sample_dt`` seconds from t = 0
(the sim steps ``0, stride, 2 stride, ...`` until the flight ends; :func:`decimate`): ``t`` [s],
``x``, ``y`` [m], ``heading`` [rad], ``arc`` (the virtual target's arc position along the path
[m]) and the true wind ``wind_x``, ``wind_y`` [m/s]. The values are rounded to float32 first, so
two engines whose trajectories agree to float64 round-off give the same detectors.

"Acquired": from the first sample at which the target has advanced (the start lies off the path;
the approach to it is no failure). Detectors (:data:`DETECTOR_METRICS`):

``loops``
    Extra full turns: the largest distance of the flown net heading change (unwrapped) from the
    turn the path requires by then, plus :data:`LOOP_TOLERANCE_DEG`, over 360 deg, rounded down
    (a corner gentler than :data:`HAIRPIN` taken the long way round is one). What the path
    requires is in *heading*: each leg's heading is its course less the crab angle that holds it in
    the sample's true wind (``asin`` of the cross wind over the airspeed, at most 90 deg), and a
    corner's turn is either heading change from one leg's heading to the next: the shorter one, and
    the one in the course's direction where a strong cross wind makes them differ (a 117-deg left
    corner in a 0.9 V wind is a 148-deg right or a 212-deg left turn of the heading), and either
    one at a hairpin (a heading turn of :data:`HAIRPIN`, 135 deg, or more, whose long way round
    turns at most the tolerance more: 30 deg more at 165 deg); the wind is its mean over
    :data:`WIND_MEAN_S` around the sample (a gust does not flip a hairpin's shorter way). The
    requirement at a sample is the range of these summed turns over the stretch
    ``[arc - 3 look_ahead, arc]`` (the aircraft lags the target through a corner), plus the
    initial alignment onto the first leg's heading, straight or by the target's first point (the
    heading towards it, then onto the leg: a start behind the path's start turns towards it
    first), either way round where a turn from the start's heading is 90 deg or more; a corner's
    overshoot is a fraction of a turn, so a clean flight counts 0.
``stalled``, ``stall_time``
    After acquisition, the target advanced less than ``stall_rate x stall_window`` over the
    last ``stall_window`` seconds: whether, and for how many seconds [s].
``turned_around``, ``against_time``
    After acquisition, the ground velocity along the nearest leg of the stretch was below
    ``-against_speed x airspeed`` for ``against_time`` seconds or more in a row: whether, and
    the longest such spell [s].
``time_over_ideal``
    Completion time over the ideal time of the path in the flight's mean true wind
    (:func:`~mppi_guidance_ros.core.campaign.missions.ideal_time`); ``None`` if not completed.
``max_excursion``, ``excursion_exceeded``
    After acquisition, the largest distance [m] from the aircraft to the stretch of path behind
    the target, and whether it exceeded ``excursion_limit``.
``acquired``, ``max_tracking_error``
    Whether the target ever advanced (``False``: the flight never reached the path's start, the
    virtual target stayed on the first waypoint); the largest distance to that stretch once the
    aircraft has reached the path [m]: from the first sample after acquisition within ``track_tol``
    of it at which the distance stops falling (the path-following error, without the approach from an
    off-path start, however steep; ``None`` if it never came that close).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from ..validation import ConfigError, check_keys, finite
from .missions import ideal_time, turn_angles

DETECTOR_METRICS = ("loops", "stalled", "stall_time", "turned_around", "against_time", "time_over_ideal",
                    "max_excursion", "excursion_exceeded", "acquired", "max_tracking_error")
TRAJECTORY_KEYS = ("t", "x", "y", "heading", "arc", "wind_x", "wind_y")
TWO_PI = 2.0 * math.pi
LOOP_TOLERANCE_DEG = 90.0   # an excess of 270 deg or more is one extra turn, 630 two, ...
# [rad] a heading turn this sharp or sharper may be taken either way round: the long way turns 360 - 2 |turn| deg more,
# at most the tolerance (a 165-deg hairpin's teardrop to the outside is 30 deg longer, no extra turn)
HAIRPIN = math.radians(180.0 - 0.5 * LOOP_TOLERANCE_DEG)
WIND_MEAN_S = 2.0   # [s] the legs' headings are those of the true wind's mean over this window (gusts move no leg)


def _running_mean(v, w: int):
    """The mean of ``v`` over ``w`` samples centred on each (fewer at the ends)."""
    c = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(v.size)
    lo, hi = np.maximum(i - w // 2, 0), np.minimum(i + w - w // 2, v.size)
    return (c[hi] - c[lo]) / (hi - lo)


def _wrap(a):
    return np.remainder(a + math.pi, TWO_PI) - math.pi


def leg_headings(path, wind_x, wind_y, airspeed: float) -> np.ndarray:
    """``(n, M)`` [rad]: the heading that flies each leg's course in each of ``n`` winds at ``airspeed``, the course
    less the crab angle ``asin(w_cross / V)`` (``w_cross`` the wind's component to the leg's left; clipped to 90 deg
    where the wind across exceeds the airspeed)."""
    return course_heading(np.asarray(path.heading, dtype=float)[None, :], np.asarray(wind_x, float)[:, None],
                          np.asarray(wind_y, float)[:, None], airspeed)


def course_heading(course, wind_x, wind_y, airspeed: float):
    """[rad] The heading that flies ``course`` [rad] in the wind at ``airspeed``: the course less the crab angle
    ``asin(w_cross / V)`` (clipped to 90 deg); arrays broadcast."""
    cross = -wind_x * np.sin(course) + wind_y * np.cos(course)
    return course - np.arcsin(np.clip(cross / float(airspeed), -1.0, 1.0))


@dataclass(frozen=True)
class DetectorSettings:
    """The detectors' thresholds (the campaign key ``detectors: {...}``)."""

    sample_dt: float = 0.1        # [s] trajectory sampling (a whole number of sim steps)
    stall_rate: float = 0.3       # [m/s]
    stall_window: float = 3.0     # [s]
    against_speed: float = 0.25   # fraction of the airspeed
    against_time: float = 2.0     # [s]
    excursion_limit: float = 10.0  # [m]
    track_tol: float = 1.0        # [m] tracking: from the end of the approach, within this of the path


_BOUNDS = {"sample_dt": (1e-3, 10.0), "stall_rate": (0.0, 100.0), "stall_window": (0.01, 3600.0),
           "against_speed": (0.0, 10.0), "against_time": (0.0, 3600.0), "excursion_limit": (0.0, 1e6),
           "track_tol": (1e-3, 1e3)}


def parse_detectors(d, where: str = "detectors") -> DetectorSettings:
    """Validate a ``detectors`` mapping (``None``: the defaults)."""
    if d is None:
        return DetectorSettings()
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping of detector thresholds, got {d!r}")
    check_keys(d, {f.name for f in fields(DetectorSettings)}, where)
    kw = {}
    for k, v in d.items():
        v = finite(v, f"{where}.{k}")
        lo, hi = _BOUNDS[k]
        if not lo <= v <= hi:
            raise ConfigError(f"{where}.{k}: must be in [{lo:g}, {hi:g}], got {v!r}")
        kw[k] = float(v)
    return replace(DetectorSettings(), **kw)


def stride(settings: DetectorSettings, sim_dt: float) -> int:
    """Sim steps per trajectory sample."""
    return max(1, int(round(settings.sample_dt / sim_dt)))


def decimate(series: dict, path, n_stride: int) -> dict:
    """The trajectory of a :class:`~mppi_guidance_ros.core.runner.RunResult` ``series``: every
    ``n_stride``-th row, the target's arc position recovered from its point by monotone progress
    (:meth:`~mppi_guidance_ros.core.path.Path.locate_from`: a lap's end is not its start)."""
    tx, ty = series["target_x"], series["target_y"]
    arc = np.empty(len(tx))
    seg, s = 0, 0.0
    for i in range(len(tx)):
        got = path.locate_from(seg, s, float(tx[i]), float(ty[i]), 1e-6)
        if got is None:
            got = path.locate(float(tx[i]), float(ty[i]), hint=seg)
        seg, s = got
        arc[i] = path.arc_start[seg] + s
    out = {k: np.asarray(series[k])[::n_stride] for k in ("t", "x", "y", "heading", "wind_x", "wind_y")}
    out["arc"] = arc[::n_stride]
    return out


def _ways(turn: float, either: bool) -> tuple:
    """The range [rad] of a heading turn taken the shorter way (``turn``), or either way round where ``either``."""
    if not either:
        return turn, turn
    return min(turn, turn - math.copysign(TWO_PI, turn)), max(turn, turn - math.copysign(TWO_PI, turn))


def _initial_turns(path, arc0: float, x0: float, y0: float, h0: float, head0: float, wx: float, wy: float,
                   airspeed: float):
    """The range [rad] of the heading turn from the start onto leg 0 (heading ``head0``): straight onto the leg's
    heading, or by the target's first point on the path (arc ``arc0`` on leg 0: the heading that flies the course
    towards it, then the turn from there onto the leg, as at a corner); either way round where a turn from the
    start's heading is 90 deg or more."""
    a0 = math.remainder(head0 - h0, TWO_PI)
    lo, hi = _ways(a0, abs(a0) >= 0.5 * math.pi)
    px, py = path.point(0, min(max(arc0, 0.0), float(path.length[0])))
    dx, dy = float(px) - x0, float(py) - y0
    if math.hypot(dx, dy) > 1e-6:
        c = math.atan2(dy, dx)
        app = float(course_heading(c, wx, wy, airspeed))
        a = math.remainder(app - h0, TWO_PI)
        t = math.remainder(head0 - app, TWO_PI)
        flip = t * math.remainder(float(path.heading[0]) - c, TWO_PI) < 0
        (a_lo, a_hi), (t_lo, t_hi) = _ways(a, abs(a) >= 0.5 * math.pi), _ways(t, flip or abs(t) >= HAIRPIN)
        lo, hi = min(lo, a_lo + t_lo), max(hi, a_hi + t_hi)
    return lo, hi


def _nearest_on_stretch(path, arc, back: float, x, y):
    """``(distance, segment)`` (n,) from the points ``(x, y)`` (n,) to the nearest part of the stretch of path
    ``[arc - back, arc]`` of each (the segments overlapping it, each clipped to its part of it; on a tie the
    first segment)."""
    a0 = (arc - back)[:, None] - path.arc_start[None, :]          # (n, M) along each segment
    lo = np.maximum(a0, 0.0)
    hi = np.minimum(arc[:, None] - path.arc_start[None, :], path.length[None, :])
    sx, sy = path.start[None, :, 0], path.start[None, :, 1]
    dx, dy = path.direction[None, :, 0], path.direction[None, :, 1]
    xs, ys = x[:, None], y[:, None]
    s = np.minimum(np.maximum((xs - sx) * dx + (ys - sy) * dy, lo), hi)
    d = np.where(hi >= lo, np.hypot(xs - sx - s * dx, ys - sy - s * dy), np.inf)
    j = np.argmin(d, axis=1)
    return d[np.arange(d.shape[0]), j], j


def _tracking_error(d, tol: float):
    """The largest of the distances ``d`` (n,) [m] once the approach is over, ``None`` if ``d`` never comes within
    ``tol``: from the first sample within ``tol`` at which the distance stops falling (the approach ends where the
    aircraft reaches the path; an overshoot beyond it counts, the last metre of a steep approach does not)."""
    near = np.flatnonzero(d <= tol)
    if near.size == 0:
        return None
    rest = d[near[0]:]
    up = np.flatnonzero(np.diff(rest) >= 0.0)
    return float(rest[up[0] if up.size else rest.size - 1:].max())


def _longest_run(flags) -> int:
    """The most consecutive ``True`` of a boolean array."""
    if not flags.any():
        return 0
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return int((np.flatnonzero(edges < 0) - np.flatnonzero(edges > 0)).max())


def detect(traj: dict, path, airspeed: float, look_ahead: float, time_to_complete,
           settings: DetectorSettings = DetectorSettings()) -> dict:
    """The :data:`DETECTOR_METRICS` of one flight's trajectory (see the module docstring)."""
    tr = {k: np.asarray(traj[k], dtype=np.float32).astype(np.float64) for k in TRAJECTORY_KEYS}
    n = tr["t"].size
    out = {"loops": 0, "stalled": False, "stall_time": 0.0, "turned_around": False, "against_time": 0.0,
           "time_over_ideal": None, "max_excursion": 0.0, "excursion_exceeded": False, "acquired": False,
           "max_tracking_error": None}
    if n == 0:
        return out
    dt = round(float(tr["t"][1] - tr["t"][0]), 6) if n > 1 else settings.sample_dt   # [s] (float32 t: to 1 us)
    arc, x, y = tr["arc"], tr["x"], tr["y"]
    back = 3.0 * look_ahead
    # loops
    corner_arc = path.arc_start[1:]
    w = max(1, int(round(WIND_MEAN_S / dt)))
    head = leg_headings(path, _running_mean(tr["wind_x"], w), _running_mean(tr["wind_y"], w), airspeed)   # (n, M)
    short = _wrap(np.diff(head, axis=1))                                         # (n, M - 1): the shorter way
    course = turn_angles(path.waypoints)[None, :] if path.n_segments > 1 else np.zeros((1, 0))
    # the other way round too: in the course's direction where the cross wind reverses the shorter turn, and at a
    # hairpin, whose two ways round differ by no more than the overshoot LOOP_TOLERANCE_DEG allows
    either = (np.sign(short) * np.sign(course) < 0) | (np.abs(short) >= HAIRPIN)
    other = np.where(either, short - np.copysign(TWO_PI, short), short)
    zero, drift = np.zeros((n, 1)), head[:, :1] - head[:1, :1]   # (leg 0's heading moves with the wind)
    cum_lo = np.concatenate([zero, np.cumsum(np.minimum(short, other), axis=1)], axis=1) + drift
    cum_hi = np.concatenate([zero, np.cumsum(np.maximum(short, other), axis=1)], axis=1) + drift
    init = _initial_turns(path, float(arc[0]), x[0], y[0], tr["heading"][0], float(head[0, 0]), float(_running_mean(
        tr["wind_x"], w)[0]), float(_running_mean(tr["wind_y"], w)[0]), airspeed)
    flown = np.unwrap(tr["heading"]) - tr["heading"][0]
    i_lo = np.searchsorted(corner_arc, arc - back, side="right")
    i_hi = np.searchsorted(corner_arc, arc, side="right")
    cols = np.arange(cum_lo.shape[1])[None, :]
    span = (cols >= i_lo[:, None]) & (cols <= i_hi[:, None])   # the corners of each sample's stretch
    lo = np.where(span, cum_lo, np.inf).min(axis=1) + init[0]
    hi = np.where(span, cum_hi, -np.inf).max(axis=1) + init[1]
    excess = max(0.0, float((lo - flown).max()), float((flown - hi).max()))
    out["loops"] = int(math.floor((math.degrees(excess) + LOOP_TOLERANCE_DEG) / 360.0))
    moved = np.flatnonzero(arc > arc[0] + 1e-9)
    if moved.size == 0:
        return out
    k0 = int(moved[0])
    out["acquired"] = True
    # stalls
    w = max(1, int(round(settings.stall_window / dt)))
    if n - k0 > w:
        adv = arc[k0 + w:] - arc[k0:n - w]
        stall = adv < settings.stall_rate * settings.stall_window
        out["stall_time"] = float(np.count_nonzero(stall) * dt)
        out["stalled"] = bool(stall.any())
    # excursion and direction
    if n > 1:
        vx, vy = np.gradient(x, dt), np.gradient(y, dt)
    else:
        vx = vy = np.zeros(n)
    d, j = _nearest_on_stretch(path, arc[k0:], back, x[k0:], y[k0:])
    exc = max(0.0, float(d.max()))
    track = _tracking_error(d, settings.track_tol)
    along = vx[k0:] * path.direction[j, 0] + vy[k0:] * path.direction[j, 1]
    longest = _longest_run(along < -settings.against_speed * airspeed)
    out["max_excursion"] = float(exc)
    out["max_tracking_error"] = None if track is None else float(track)
    out["excursion_exceeded"] = bool(exc > settings.excursion_limit)
    out["against_time"] = float(longest * dt)
    out["turned_around"] = bool(longest > 0 and longest * dt >= settings.against_time)
    if time_to_complete is not None:
        ideal = ideal_time(path.waypoints, airspeed, (float(tr["wind_x"].mean()), float(tr["wind_y"].mean())))
        out["time_over_ideal"] = float(time_to_complete / ideal) if math.isfinite(ideal) and ideal > 0 else None
    return out
