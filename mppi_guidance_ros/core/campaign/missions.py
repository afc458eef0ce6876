"""Random missions: a campaign ``paths`` family that draws one path, start and wind per variation.

A campaign with ``paths: {random: {...}}`` flies every variation on its own mission, drawn from
the variation's generator (``numpy.random.default_rng([master_seed, i])``, after the draws of
:func:`~mppi_guidance_ros.core.campaign.spec.draw_variation`) alone, so any flight can be flown
again alone. Keys (all optional, unknown keys refused, every error names the field and the value)::

    paths:
      random:
        families: [lap, orbit, survey, out_and_back, polyline]   # drawn with equal weight
        path_length: [40, 300]        # [m] total length of the path
        leg_length: [5, 200]          # [m] every leg within this range
        turn_deg: [0, 170]            # [deg] polyline: magnitude of each turn (any sign)
        lap_sides: [3, 8]             # lap: a polygon of this many sides, closed at its first corner
        orbit_sides: [12, 24]         # orbit: a regular polygon of this many sides (fewer where legs would be short)
        survey_lanes: [2, 6]          # survey: lawnmower (90 deg turns) or zigzag lanes
        start_offset: [3, 15]         # [m] the start lies this far off the first leg (beside and behind it)
        heading_offset_deg: [20, 180] # [deg] the start heading differs from the first leg's by this (either side)
        wind_ratio: [0.0, 0.9]        # the wind's peak speed as a fraction of the airspeed (< 1)
        models: [constant, sinusoid, gust]   # the mission's wind model (drawn with equal weight)
        time_factor: 2.5              # the flight's duration: time_factor x the ideal time + time_margin,
        time_margin: 20.0             # [s]  at most the scenario's (or the campaign's) duration

Families: ``lap`` (a random polygon), ``orbit`` (a regular many-sided polygon), ``survey``
(parallel lanes joined by 90 deg turns, or a zigzag), ``out_and_back`` (out, a short crossing leg,
back beside the outward leg), ``polyline`` (random legs and turns). Every path is rotated by a
random angle and starts at the origin; no turn exceeds :data:`MAX_TURN_DEG`.

Winds (direction uniform, the air moving towards it): ``constant`` at ``r V``; ``sinusoid`` with a
mean of ``(1 - a) r V`` and an amplitude ``a r V`` along the direction (``a`` in [0.1, 0.3],
frequency in [0.05, 0.2] Hz); ``gust`` with a mean of ``0.7 r V`` and an intensity (standard
deviation per axis) of ``0.1 r V``; ``r`` is the mission's wind ratio.

The ideal time of a path (:func:`ideal_time`) is the sum over its legs of the leg's length over
the best ground speed along it in a steady wind (crabbing: ``w.d + sqrt(V^2 - (w x d)^2)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..path import Path
from ..validation import ConfigError, check_keys, finite
from ..wind import ConstantWind, GustWind, SinusoidWind

FAMILIES = ("lap", "orbit", "survey", "out_and_back", "polyline")
WIND_MODELS = ("constant", "sinusoid", "gust")
MAX_TURN_DEG = 170.0
MAX_TRIES = 400
MIN_LEG = 1.0          # [m] the shortest leg a campaign may ask for
_RANGES = {            # key: (default, lowest lo, highest hi, integer)
    "path_length": ((40.0, 300.0), MIN_LEG, 1e5, False),
    "leg_length": ((5.0, 200.0), MIN_LEG, 1e5, False),
    "turn_deg": ((0.0, MAX_TURN_DEG), 0.0, MAX_TURN_DEG, False),
    "lap_sides": ((3, 8), 3, 64, True),
    "orbit_sides": ((12, 24), 6, 256, True),
    "survey_lanes": ((2, 6), 2, 64, True),
    "start_offset": ((3.0, 15.0), 0.0, 1e4, False),
    "heading_offset_deg": ((20.0, 180.0), 0.0, 180.0, False),
    "wind_ratio": ((0.0, 0.9), 0.0, 0.95, False),
}
_SCALARS = {"time_factor": (2.5, 1.0, 100.0), "time_margin": (20.0, 0.0, 1e5)}
_LISTS = {"families": FAMILIES, "models": WIND_MODELS}
KEYS = set(_RANGES) | set(_SCALARS) | set(_LISTS)
WIND_KEYS = ("wind_ratio", "models")


@dataclass(frozen=True)
class MissionSettings:
    """The parsed ``paths.random`` mapping (ranges are ``(lo, hi)`` pairs)."""

    families: tuple = FAMILIES
    models: tuple = WIND_MODELS
    path_length: tuple = (40.0, 300.0)
    leg_length: tuple = (5.0, 200.0)
    turn_deg: tuple = (0.0, MAX_TURN_DEG)
    lap_sides: tuple = (3, 8)
    orbit_sides: tuple = (12, 24)
    survey_lanes: tuple = (2, 6)
    start_offset: tuple = (3.0, 15.0)
    heading_offset_deg: tuple = (20.0, 180.0)
    wind_ratio: tuple = (0.0, 0.9)
    time_factor: float = 2.5
    time_margin: float = 20.0
    wind: bool = True          # False: the campaign's vary.wind (or the scenario's wind) flies instead


@dataclass
class Mission:
    """One drawn mission: the path's waypoints, the start, the wind and the labels."""

    family: str
    waypoints: np.ndarray       # (n + 1, 2) [m]
    start: tuple                # (x [m], y [m], heading [deg])
    wind: object = None         # a WindModel, or None (the campaign's wind)
    wind_params: dict = None
    wind_ratio: float | None = None
    duration: float = 0.0       # [s]
    ideal_time: float = 0.0     # [s] in the mission's mean wind
    path: Path = None           # the waypoints as a Path (one object: a flight's cases share it)

    @property
    def n_legs(self) -> int:
        return int(self.waypoints.shape[0] - 1)

    @property
    def length(self) -> float:
        return float(np.hypot(*np.diff(self.waypoints, axis=0).T).sum())


def _range(v, key, where):
    default, lo_min, hi_max, integer = _RANGES[key]
    w = f"{where}.{key}"
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ConfigError(f"{w}: expected [lo, hi], got {v!r}")
    out = []
    for j, x in enumerate(v):
        if integer:
            if isinstance(x, bool) or not isinstance(x, int):
                raise ConfigError(f"{w}[{j}]: expected an integer, got {x!r}")
        else:
            x = finite(x, f"{w}[{j}]")
        if not lo_min <= x <= hi_max:
            raise ConfigError(f"{w}[{j}]: must be in [{lo_min:g}, {hi_max:g}], got {x!r}")
        out.append(x)
    if out[1] < out[0]:
        raise ConfigError(f"{w}: hi {out[1]!r} must be >= lo {out[0]!r}")
    return tuple(out)


def parse_random(d, where: str = "paths.random", airspeed: float = 10.0, wind_varied: bool = False) -> MissionSettings:
    """Validate a ``paths.random`` mapping (``None``: every default). ``wind_varied``: the campaign has
    ``vary.wind``, which then supplies the wind (the mission's wind keys are refused)."""
    d = {} if d is None else d
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected a mapping of the random missions' settings, got {d!r}")
    check_keys(d, KEYS, where)
    kw = {}
    for key, allowed in _LISTS.items():
        if key in d:
            v = d[key]
            if not isinstance(v, list) or not v:
                raise ConfigError(f"{where}.{key}: expected a non-empty list of {', '.join(allowed)}, got {v!r}")
            for j, e in enumerate(v):
                if e not in allowed:
                    raise ConfigError(f"{where}.{key}[{j}]: unknown value {e!r} (expected one of {', '.join(allowed)})")
            if len(set(v)) != len(v):
                raise ConfigError(f"{where}.{key}: repeated values in {v!r}")
            kw[key] = tuple(v)
    for key in _RANGES:
        if key in d:
            kw[key] = _range(d[key], key, where)
    for key, (default, lo, hi) in _SCALARS.items():
        if key in d:
            v = finite(d[key], f"{where}.{key}")
            if not lo <= v <= hi:
                raise ConfigError(f"{where}.{key}: must be in [{lo:g}, {hi:g}], got {v!r}")
            kw[key] = v
    if wind_varied:
        for key in WIND_KEYS:
            if key in d:
                raise ConfigError(f"{where}.{key}: the campaign also varies the wind (vary.wind); "
                                  "give the wind in one place")
        kw["wind"] = False
    ms = MissionSettings(**kw)
    if ms.leg_length[0] > ms.path_length[1]:
        raise ConfigError(f"{where}.leg_length: the shortest leg {ms.leg_length[0]!r} is longer than the longest "
                          f"path {ms.path_length[1]!r}")
    probe = np.random.default_rng(0)
    for fam in ms.families:   # every family must be drawable within the ranges
        _path(fam, probe, ms, where)
    return ms


def _uniform(rng, pair):
    return pair[0] + (pair[1] - pair[0]) * rng.random()


def _integer(rng, pair):
    return int(pair[0] + min(int(rng.random() * (pair[1] - pair[0] + 1)), pair[1] - pair[0]))


def _shape(fam: str, rng, ms: MissionSettings, L: float):
    """Waypoints of one family before scaling (``None``: no such shape at length ``L``)."""
    if fam == "lap":
        n = _integer(rng, ms.lap_sides)
        ang = np.sort(rng.random(n)) * 2.0 * math.pi
        r = 0.6 + 0.4 * rng.random(n)
        pts = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        return np.vstack([pts, pts[:1]])
    if fam == "orbit":
        n = min(_integer(rng, ms.orbit_sides), int(L // ms.leg_length[0]))
        if n < 6:
            return None
        ang = np.arange(n + 1) * 2.0 * math.pi / n
        return np.stack([np.cos(ang), np.sin(ang)], axis=1)
    if fam == "survey":
        m = _integer(rng, ms.survey_lanes)
        b = 0.1 + 0.4 * rng.random()           # spacing / lane length
        if rng.random() < 0.5:                  # lawnmower
            pts = []
            for i in range(m):
                xs = (0.0, 1.0) if i % 2 == 0 else (1.0, 0.0)
                pts += [(xs[0], i * b), (xs[1], i * b)]
            return np.array(pts)
        return np.array([((i % 2) * 1.0, i * b) for i in range(m + 1)])   # zigzag
    if fam == "out_and_back":
        w = _uniform(rng, (ms.leg_length[0], max(ms.leg_length[0], min(20.0, 0.3 * L)))) / L
        a = 0.5 * (1.0 - w)
        return np.array([(0.0, 0.0), (a, 0.0), (a, w), (0.0, w)])
    n = _integer(rng, (2, 8))                   # polyline
    rel = 0.3 + 0.7 * rng.random(n)
    turns = np.radians([_uniform(rng, ms.turn_deg) for _ in range(n - 1)]) * np.where(rng.random(n - 1) < 0.5, -1, 1)
    head = np.concatenate([[0.0], np.cumsum(turns)])
    steps = rel[:, None] * np.stack([np.cos(head), np.sin(head)], axis=1)
    return np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])


def turn_angles(wp) -> np.ndarray:
    """Signed turns [rad] at the inner waypoints of a polyline (left positive)."""
    d = np.diff(np.asarray(wp, dtype=float), axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.remainder(np.diff(h) + math.pi, 2.0 * math.pi) - math.pi


def _path(fam: str, rng, ms: MissionSettings, where: str = "paths.random"):
    """A family's path within the length, leg and turn ranges (rejection; a fixed number of draws)."""
    for _ in range(MAX_TRIES):
        L = _uniform(rng, ms.path_length)
        pts = _shape(fam, rng, ms, L)
        if pts is None:
            continue
        legs = np.hypot(*np.diff(pts, axis=0).T)
        if legs.min() <= 0:
            continue
        pts = pts * (L / legs.sum())
        legs = legs * (L / legs.sum())
        if legs.min() < ms.leg_length[0] or legs.max() > ms.leg_length[1]:
            continue
        if pts.shape[0] > 2 and np.degrees(np.abs(turn_angles(pts))).max() > MAX_TURN_DEG:
            continue
        rot = 2.0 * math.pi * rng.random()
        c, s = math.cos(rot), math.sin(rot)
        pts = pts - pts[0]
        return pts @ np.array([[c, s], [-s, c]])
    raise ConfigError(f"{where}: no {fam} mission within path_length {list(ms.path_length)}, leg_length "
                      f"{list(ms.leg_length)} after {MAX_TRIES} draws: widen the ranges")


def ground_speed(airspeed: float, wind, direction) -> float:
    """The best ground speed along the unit ``direction`` in the steady ``wind`` (crabbing) [m/s]."""
    wa = wind[0] * direction[0] + wind[1] * direction[1]
    wc = wind[0] * direction[1] - wind[1] * direction[0]
    return wa + math.sqrt(max(airspeed * airspeed - wc * wc, 0.0))


def ideal_time(waypoints, airspeed: float, wind=(0.0, 0.0)) -> float:
    """Sum over the legs of length / best ground speed along the leg in ``wind`` [s] (``inf`` where a leg
    cannot be flown: the wind at or above the airspeed against it)."""
    d = np.diff(np.asarray(waypoints, dtype=float), axis=0)
    total = 0.0
    for dx, dy in d:
        L = math.hypot(dx, dy)
        g = ground_speed(airspeed, wind, (dx / L, dy / L))
        if g <= 1e-9:
            return math.inf
        total += L / g
    return total


def draw_wind(ms: MissionSettings, rng, airspeed: float):
    """``(model, params, ratio, mean (x, y))`` of a mission's wind."""
    ratio = _uniform(rng, ms.wind_ratio)
    model = ms.models[min(int(rng.random() * len(ms.models)), len(ms.models) - 1)]
    direction = 360.0 * rng.random()
    a = 0.1 + 0.2 * rng.random()
    freq = 0.05 + 0.15 * rng.random()
    phase = 2.0 * math.pi * rng.random()
    gust_seed = int(rng.integers(0, 2 ** 31 - 1))
    peak = ratio * airspeed
    ux, uy = math.cos(math.radians(direction)), math.sin(math.radians(direction))
    p = {"direction_deg": direction}
    if model == "constant":
        p["speed"] = peak
        wind = ConstantWind(peak * ux, peak * uy)
    elif model == "sinusoid":
        p.update(speed=(1.0 - a) * peak, amplitude=a * peak, frequency=freq, phase=phase)
        wind = SinusoidWind((p["speed"] * ux, p["speed"] * uy), (a * peak * ux, a * peak * uy), (freq, freq),
                            (phase, phase))
    else:
        p.update(speed=0.7 * peak, intensity=0.1 * peak, gust_seed=gust_seed)
        wind = GustWind((p["speed"] * ux, p["speed"] * uy), p["intensity"], seed=gust_seed)
    return wind, p, ratio, (p["speed"] * ux, p["speed"] * uy)


def draw_mission(ms: MissionSettings, rng, airspeed: float, sim_dt: float, max_duration: float,
                 where: str = "paths.random") -> Mission:
    """One mission from ``rng`` (a fixed order of draws: family, path, start, wind)."""
    fam = ms.families[min(int(rng.random() * len(ms.families)), len(ms.families) - 1)]
    wp = _path(fam, rng, ms, where)
    d0 = (wp[1] - wp[0]) / np.hypot(*(wp[1] - wp[0]))
    n0 = np.array([-d0[1], d0[0]])
    off = _uniform(rng, ms.start_offset)
    side = -1.0 if rng.random() < 0.5 else 1.0
    back = off * rng.random()
    x0, y0 = wp[0] - back * d0 + side * off * n0
    dh = math.radians(_uniform(rng, ms.heading_offset_deg)) * (-1.0 if rng.random() < 0.5 else 1.0)
    h0 = math.degrees(math.remainder(math.atan2(d0[1], d0[0]) + dh, 2.0 * math.pi))
    wind, params, ratio, mean = draw_wind(ms, rng, airspeed)
    if not ms.wind:
        wind, params, ratio, mean = None, {}, None, (0.0, 0.0)
    ideal = ideal_time(wp, airspeed, mean)
    dur = ms.time_factor * ideal + ms.time_margin if math.isfinite(ideal) else max_duration
    dur = min(max_duration, max(sim_dt, round(dur / sim_dt) * sim_dt))
    return Mission(fam, wp, (float(x0), float(y0), float(h0)), wind, params, ratio, float(dur), float(ideal),
                   Path(wp, where))
