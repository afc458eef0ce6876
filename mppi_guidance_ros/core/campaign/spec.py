"""Campaign files: a base scenario, what varies from flight to flight, and how many flights.

A campaign flies ``flights`` *variations* of a base scenario; every variation is flown by every
selected run of the scenario (and, for MPPI runs, at every value of the sweep). Keys (YAML,
unknown keys refused, every error names the field and the value)::

    name: trapezoid_mc               # letters, digits, '_', '-', '.'
    scenario: trapezoid_pursuit      # a shipped scenario name or a scenario file path
    preset: fast                     # paper | fast (the scenario's MPPI preset)
    runs: [mppi_lambda_1000, pursuit]   # runs of the scenario flown for every variation (default: all)
    baseline: pursuit                # the run the others are compared with (optional)
    flights: 1000                    # number of variations M (>= 1)
    master_seed: 0                   # variation i is drawn from (master_seed, i) alone
    duration: 10.0                   # [s] optional, overrides the scenario's
    vary:                            # optional; each value: a number (fixed), [lo, hi] (uniform),
                                     # {uniform: [lo, hi]}, {log_uniform: [lo, hi]} or {choice: [a, b, ...]}
      wind:                          # replaces the wind of every run that inherits the scenario's
        model: constant              # constant | sinusoid | gust
        speed: [0.0, 6.0]            # [m/s] mean wind speed
        direction_deg: [0, 360]      # [deg] direction the air moves TOWARDS, CCW from east (ENU)
        amplitude: [0.0, 1.0]        # [m/s] sinusoid: amplitude along the mean direction
        frequency: [0.05, 0.2]       # [Hz]  sinusoid: frequency (phase uniform in [0, 2 pi))
        intensity: [0.0, 1.5]        # [m/s] gust: standard deviation per axis (gust seed drawn)
      initial_state:                 # offsets added to the scenario's initial state
        x: [-2.0, 2.0]               # [m]
        y: [-2.0, 2.0]               # [m]
        heading_deg: [-20, 20]       # [deg]
      mppi:                          # per flight, MPPI runs only
        lambda: {log_uniform: [0.5, 50]}
        noise_sigma: [5, 15]         # [m/s^2]
        nu: 1000.0
    sweep:                           # grid: every variation flown at every value (MPPI runs only)
      lambda: [1, 10, 100]
    paths:                           # optional: every variation flown on every path (all runs), in
      turn_60: [[0, 0], [30, 0], [45, 26]]    # place of the scenario's waypoints [m]
      turn_120: [[0, 0], [30, 0], [15, 26]]
    # or random missions: a path, start and wind per variation (:mod:`.missions` lists the keys)
    # paths: {random: {families: [lap, survey], path_length: [40, 300], wind_ratio: [0, 0.9]}}
    detectors: {excursion_limit: 10.0}      # optional: the failure detectors' thresholds (:mod:`.detectors`)

Every run of the scenario is accepted: the batched engines fly ``mppi``, ``pursuit``, ``l1`` and ``npfg`` runs
without the settings they refuse (:func:`batched_refusal`), the per-flight engine
(:mod:`.perflight`) flies everything.

Reproducibility: variation ``i`` (its draws, its mission and its MPPI noise seed) comes from
``numpy.random.default_rng([master_seed, i])`` with the draws in a fixed order, so any flight
can be flown alone (:func:`flight_case`) and a shard holds exactly the flights the whole
campaign would.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, replace

import numpy as np
import yaml

from ..validation import ConfigError, check_keys, choice, finite, positive, positive_int
from ..mppi import MAX_SAMPLES, MPPIConfig
from ..path import Path
from ..scenario import PRESETS, RunSpec, Scenario, load_scenario
from ..vehicle import vehicle_from_config
from ..settings import refused_by, refused_values
from ..wind import ConstantWind, GustWind, SinusoidWind
from .detectors import DetectorSettings, parse_detectors
from .missions import draw_mission, parse_random

MAX_FLIGHTS = 10_000_000
BATCHED_CONTROLLERS = ("mppi", "pursuit", "l1", "npfg")   # what the batched engine implements (.baselines)


def batched_refusal(run: RunSpec, engine: str = "batched_cuda") -> str | None:
    """Why the batched ``engine`` (``batched_cpu`` or ``batched_cuda``, :data:`~..settings.ENGINES`) cannot fly
    ``run`` (``None``: it can): its controller, or a cost term or MPPI setting the engine refuses
    (core/settings.py), named with the reason."""
    if run.controller not in BATCHED_CONTROLLERS:
        return (f"run {run.name!r} uses controller {run.controller!r}; the batched engine flies "
                f"{', '.join(BATCHED_CONTROLLERS)}")
    if run.controller != "mppi":
        return None
    what = "the CUDA batched engine" if engine == "batched_cuda" else "the CPU batched engine"
    for key, why in refused_by(engine, "cost").items():
        value = getattr(run.cost, key)
        if value:
            return f"run {run.name!r} sets cost {key} {value!r}, which {what} does not fly ({why})"
    for key, why in refused_values(run.mppi, engine).items():
        value = getattr(run.mppi, key)
        return f"run {run.name!r} sets mppi.{key} {value!r}, which {what} does not fly ({why})"
    return None
_TOP = {"name", "scenario", "preset", "runs", "baseline", "flights", "master_seed", "duration", "vary", "sweep",
        "description", "paths", "detectors", "vehicle"}
_VARY = {"wind", "initial_state", "mppi"}
WIND_VARY_MODELS = ("constant", "sinusoid", "gust")
_WIND_KEYS = {"model", "speed", "direction_deg", "amplitude", "frequency", "intensity"}
_STATE_KEYS = ("x", "y", "heading_deg")
MPPI_KEYS = ("lambda", "noise_sigma", "nu", "samples")   # what may vary or be swept per flight
_DIST_KINDS = ("uniform", "log_uniform", "choice")


@dataclass(frozen=True)
class Dist:
    """A scalar distribution: ``fixed`` | ``uniform`` | ``log_uniform`` | ``choice``."""

    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator) -> float:
        """One value; every kind consumes exactly one uniform draw (a fixed draw order)."""
        u = rng.random()
        if self.kind == "fixed":
            return self.args[0]
        if self.kind == "uniform":
            lo, hi = self.args
            return lo + (hi - lo) * u
        if self.kind == "log_uniform":
            lo, hi = self.args
            return math.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * u)
        return self.args[min(int(u * len(self.args)), len(self.args) - 1)]

    def describe(self):
        return self.args[0] if self.kind == "fixed" else {self.kind: list(self.args)}


def parse_dist(v, where: str, positive_only: bool = False, integer: bool = False) -> Dist:
    def num(x, w):
        if integer:
            if isinstance(x, bool) or not isinstance(x, int):
                raise ConfigError(f"{w}: expected an integer, got {x!r}")
            x = int(x)
            if x <= 0:
                raise ConfigError(f"{w}: must be > 0, got {x!r}")
            return x
        x = finite(x, w)
        if positive_only and x <= 0:
            raise ConfigError(f"{w}: must be > 0, got {x!r}")
        return x

    def pair(p, w):
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise ConfigError(f"{w}: expected [lo, hi], got {p!r}")
        lo, hi = num(p[0], f"{w}[0]"), num(p[1], f"{w}[1]")
        if hi < lo:
            raise ConfigError(f"{w}: hi {hi!r} must be >= lo {lo!r}")
        return lo, hi

    if isinstance(v, dict):
        if len(v) != 1 or next(iter(v)) not in _DIST_KINDS:
            raise ConfigError(f"{where}: expected one of {{uniform: [lo, hi]}}, {{log_uniform: [lo, hi]}}, "
                              f"{{choice: [...]}}, got {v!r}")
        kind, arg = next(iter(v.items()))
        if kind == "choice":
            if not isinstance(arg, list) or not arg:
                raise ConfigError(f"{where}.choice: expected a non-empty list, got {arg!r}")
            return Dist("choice", tuple(num(a, f"{where}.choice[{i}]") for i, a in enumerate(arg)))
        if integer:
            raise ConfigError(f"{where}: an integer setting takes a number or {{choice: [...]}}, got {v!r}")
        lo, hi = pair(arg, f"{where}.{kind}")
        if kind == "log_uniform" and lo <= 0:
            raise ConfigError(f"{where}.log_uniform: needs lo > 0, got {lo!r}")
        return Dist(kind, (lo, hi))
    if isinstance(v, list):
        if integer:
            raise ConfigError(f"{where}: an integer setting takes a number or {{choice: [...]}}, got {v!r}")
        return Dist("uniform", pair(v, where))
    return Dist("fixed", (num(v, where),))


@dataclass
class CampaignSpec:
    name: str
    scenario: Scenario
    scenario_ref: str
    preset: str
    runs: list                      # RunSpec of the selected runs
    baseline: str | None
    flights: int
    master_seed: int
    wind_model: str | None          # varied wind model or None (the scenario's wind)
    wind: dict = field(default_factory=dict)      # name -> Dist
    initial: dict = field(default_factory=dict)   # x, y, heading_deg -> Dist
    mppi: dict = field(default_factory=dict)      # lambda, noise_sigma, nu, samples -> Dist
    sweep: dict = field(default_factory=dict)     # name -> tuple of values (grid)
    description: str = ""
    paths: list = field(default_factory=list)     # [(name, Path)]; empty: the scenario's path
    raw: dict = field(default_factory=dict, repr=False)
    missions: object = None       # MissionSettings of ``paths: {random: ...}`` (a path per variation), or None
    detectors: DetectorSettings = field(default_factory=DetectorSettings)
    source: str = ""              # the campaign file (or shipped name) as given, for replay commands

    @property
    def digest(self) -> str:
        """A short hash of the campaign's content (shards of one campaign share it)."""
        return hashlib.sha256(json.dumps(self.raw, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def path_names(self) -> list:
        """Names of the campaign's paths (``[""]``: the scenario's own path only)."""
        return [n for n, _ in self.paths] or [""]

    def sweep_points(self) -> list:
        """Every combination of the sweep values, as dicts (``[{}]`` without a sweep)."""
        pts = [{}]
        for k, vals in self.sweep.items():
            pts = [dict(p, **{k: v}) for p in pts for v in vals]
        return pts


def _name(v, where):
    if not isinstance(v, str) or not v or not all(c.isalnum() or c in "_-." for c in v):
        raise ConfigError(f"{where}: expected a name of letters, digits, '_', '-', '.', got {v!r}")
    return v


def campaign_dir() -> str:
    """Folder of the shipped campaign files (source tree or ament share)."""
    from ..scenario import scenario_dir  # noqa: PLC0415

    return os.path.join(os.path.dirname(scenario_dir()), "campaigns")


def list_campaigns() -> list:
    d = campaign_dir()
    return sorted(f[:-5] for f in os.listdir(d) if f.endswith(".yaml")) if os.path.isdir(d) else []


def load_campaign(path: str, preset: str | None = None, flights: int | None = None,
                  vehicle: str | None = None) -> CampaignSpec:
    """Read and validate a campaign file, or a shipped campaign by name (``preset``/``flights``/``vehicle``
    override the file's)."""
    if not isinstance(path, str) or not path or "\x00" in path:
        raise ConfigError(f"campaign file: expected a file path or a shipped campaign name, got {path!r}")
    given = path
    if not (os.sep in path or path.endswith((".yaml", ".yml"))):
        named = os.path.join(campaign_dir(), path + ".yaml")
        if not os.path.isfile(named):
            raise ConfigError(f"campaign file: no shipped campaign {path!r} (available: "
                              f"{', '.join(list_campaigns())})")
        path = named
    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f"campaign file: cannot read {path!r} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"campaign file: {path!r} is not valid YAML ({str(exc).splitlines()[0]})") from None
    ref = None
    if isinstance(data, dict):
        data = dict(data)
        if preset is not None:
            data["preset"] = preset
        if flights is not None:
            data["flights"] = flights
        if vehicle is not None:
            data["vehicle"] = vehicle
        ref = scn = data.get("scenario")
        if isinstance(scn, str) and (os.sep in scn or scn.endswith((".yaml", ".yml"))) and not os.path.isabs(scn):
            # a relative scenario file is relative to the campaign file
            data["scenario"] = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path)), scn))
    spec = parse_campaign(data)
    spec.raw["scenario"] = ref  # as written: the digest does not depend on where the checkout lives
    spec.source = given
    return spec


def parse_campaign(data) -> CampaignSpec:
    """Validate a campaign mapping; raises :class:`ConfigError` naming the field."""
    if not isinstance(data, dict):
        raise ConfigError(f"campaign: expected a mapping at the top level, got {type(data).__name__}")
    check_keys(data, _TOP, "campaign")
    for req in ("scenario", "flights"):
        if req not in data:
            raise ConfigError(f"{req}: missing (required)")
    raw = copy.deepcopy(data)
    preset = choice(data.get("preset", "paper"), PRESETS, "preset")
    ref = data["scenario"]
    if not isinstance(ref, str) or not ref:
        raise ConfigError(f"scenario: expected a scenario name or file path, got {ref!r}")
    scn = load_scenario(ref, preset=preset)
    name = _name(data.get("name", scn.name + "_campaign"), "name")
    if "duration" in data:
        dur = positive(data["duration"], "duration")
        if dur / scn.sim_dt > 10_000_000:
            raise ConfigError(f"duration: {dur} s is too long for sim_dt {scn.sim_dt} (more than 1e7 steps)")
        scn = replace(scn, duration=dur)
    if "vehicle" in data:   # the flights' vehicle instead of the scenario's (core/vehicle.py)
        scn = replace(scn, vehicle=vehicle_from_config(data["vehicle"], "vehicle"))
    flights = positive_int(data["flights"], "flights", MAX_FLIGHTS)
    seed = data.get("master_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ConfigError(f"master_seed: expected an integer in [0, 2^63), got {seed!r}")
    run_names = data.get("runs", [r.name for r in scn.runs])
    if not isinstance(run_names, list) or not run_names:
        raise ConfigError(f"runs: expected a non-empty list of run names, got {run_names!r}")
    runs = []
    for i, rn in enumerate(run_names):
        if not isinstance(rn, str):
            raise ConfigError(f"runs[{i}]: expected a run name, got {rn!r}")
        if rn in (r.name for r in runs):
            raise ConfigError(f"runs[{i}]: duplicate run {rn!r}")
        try:
            runs.append(scn.run(rn))
        except ConfigError as exc:
            raise ConfigError(f"runs[{i}]: {exc}") from None
    baseline = data.get("baseline")
    if baseline is not None and baseline not in run_names:
        raise ConfigError(f"baseline: {baseline!r} is not one of the runs ({', '.join(run_names)})")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(f"description: expected a string, got {desc!r}")
    vary = data.get("vary", {}) or {}
    if not isinstance(vary, dict):
        raise ConfigError(f"vary: expected a mapping, got {vary!r}")
    check_keys(vary, _VARY, "vary")
    wind_model, wind = None, {}
    if "wind" in vary:
        w = vary["wind"]
        if not isinstance(w, dict):
            raise ConfigError(f"vary.wind: expected a mapping, got {w!r}")
        check_keys(w, _WIND_KEYS, "vary.wind")
        wind_model = choice(w.get("model", "constant"), WIND_VARY_MODELS, "vary.wind.model")
        allowed = {"constant": {"speed", "direction_deg"}, "sinusoid": {"speed", "direction_deg", "amplitude",
                                                                        "frequency"},
                   "gust": {"speed", "direction_deg", "intensity"}}[wind_model]
        for k in w:
            if k != "model" and k not in allowed:
                raise ConfigError(f"vary.wind.{k}: not used by wind model {wind_model!r} "
                                  f"(it takes {', '.join(sorted(allowed))})")
        defaults = {"speed": 0.0, "direction_deg": 0.0, "amplitude": 0.0, "frequency": 0.1, "intensity": 0.0}
        for k in sorted(allowed):
            wind[k] = parse_dist(w.get(k, defaults[k]), f"vary.wind.{k}")
            lo = min(wind[k].args)
            if k in ("speed", "amplitude", "intensity") and lo < 0:
                raise ConfigError(f"vary.wind.{k}: must be >= 0, got {w.get(k)!r}")
            if k == "frequency" and lo <= 0:
                raise ConfigError(f"vary.wind.frequency: must be > 0, got {w.get(k)!r}")
    initial = {}
    if "initial_state" in vary:
        st = vary["initial_state"]
        if not isinstance(st, dict):
            raise ConfigError(f"vary.initial_state: expected a mapping, got {st!r}")
        check_keys(st, set(_STATE_KEYS), "vary.initial_state")
        for k in _STATE_KEYS:
            if k in st:
                initial[k] = parse_dist(st[k], f"vary.initial_state.{k}")
    mppi = {}
    has_mppi = any(r.controller == "mppi" for r in runs)
    if "mppi" in vary:
        mv = vary["mppi"]
        if not isinstance(mv, dict):
            raise ConfigError(f"vary.mppi: expected a mapping, got {mv!r}")
        check_keys(mv, set(MPPI_KEYS), "vary.mppi")
        if not has_mppi:
            raise ConfigError("vary.mppi: none of the runs is an MPPI run")
        for k in MPPI_KEYS:
            if k in mv:
                mppi[k] = parse_dist(mv[k], f"vary.mppi.{k}", positive_only=True, integer=k == "samples")
    sweep = {}
    sw = data.get("sweep", {}) or {}
    if not isinstance(sw, dict):
        raise ConfigError(f"sweep: expected a mapping like {{lambda: [1, 10, 100]}}, got {sw!r}")
    check_keys(sw, set(MPPI_KEYS), "sweep")
    if sw and not has_mppi:
        raise ConfigError("sweep: none of the runs is an MPPI run")
    for k, vals in sw.items():
        if k in mppi:
            raise ConfigError(f"sweep.{k}: also under vary.mppi; sweep it or vary it, not both")
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"sweep.{k}: expected a non-empty list of values, got {vals!r}")
        parsed = tuple(parse_dist(v, f"sweep.{k}[{i}]", positive_only=True, integer=k == "samples").args[0]
                       for i, v in enumerate(vals))
        if len(set(parsed)) != len(parsed):
            raise ConfigError(f"sweep.{k}: repeated values in {vals!r}")
        sweep[k] = parsed
    n_points = 1
    for vals in sweep.values():
        n_points *= len(vals)
    if flights * len(runs) * n_points > MAX_FLIGHTS:
        raise ConfigError(f"flights: {flights} variations x {len(runs)} runs x {n_points} sweep points is more "
                          f"than {MAX_FLIGHTS} flights")
    for k in ("samples",):
        vals = list(sweep.get(k, ())) + (list(mppi[k].args) if k in mppi else [])
        for v in vals:
            positive_int(v, f"{'sweep' if k in sweep else 'vary.mppi'}.{k}", MAX_SAMPLES)
    paths, missions = [], None
    pd = data.get("paths")
    if isinstance(pd, dict) and "random" in pd and (pd["random"] is None or isinstance(pd["random"], dict)):
        if len(pd) > 1:
            raise ConfigError(f"paths: random missions fly alone, got other paths too "
                              f"({', '.join(repr(k) for k in pd if k != 'random')})")
        missions = parse_random(pd["random"], "paths.random", scn.airspeed, wind_varied=wind_model is not None)
    elif pd is not None:
        if not isinstance(pd, dict) or not pd:
            raise ConfigError(f"paths: expected a mapping of names to waypoint lists or {{random: {{...}}}}, "
                              f"got {pd!r}")
        for pname, wp in pd.items():
            _name(pname, "paths: name")
            paths.append((pname, Path(wp, f"paths.{pname}")))
    n_paths = max(1, len(paths))
    if flights * len(runs) * n_points * n_paths > MAX_FLIGHTS:
        raise ConfigError(f"flights: {flights} variations x {len(runs)} runs x {n_points} sweep points x {n_paths} "
                          f"paths is more than {MAX_FLIGHTS} flights")
    spec = CampaignSpec(name, scn, ref, preset, runs, baseline, flights, int(seed), wind_model, wind, initial, mppi,
                        sweep, description=desc, raw=raw, paths=paths, missions=missions,
                        detectors=parse_detectors(data.get("detectors"), "detectors"))
    # Every MPPI setting a flight can get must pass MPPIConfig's own validation: check the bounds now.
    for r in runs:
        if r.controller != "mppi":
            continue
        for pt in spec.sweep_points():
            for corner in (0, 1):
                over = {k: (d.args[0] if corner == 0 else d.args[-1]) for k, d in mppi.items()}
                over.update(pt)
                mppi_config(r.mppi, over, where=f"runs {r.name!r}: vary.mppi/sweep")
    return spec


def mppi_config(base: MPPIConfig, over: dict, where: str = "mppi") -> MPPIConfig:
    """``base`` with the campaign's per-flight MPPI values (``lambda``, ``noise_sigma``, ``nu``, ``samples``)."""
    kw = {}
    for k, v in over.items():
        kw["lambda_" if k == "lambda" else k] = int(v) if k == "samples" else float(v)
    return replace(base, **kw).validated(where)


@dataclass
class Variation:
    """What one variation draws: the offsets, the wind, the per-flight MPPI values and the seed."""

    index: int
    seed: int                     # MPPI noise seed (shared by the variation's runs: common random numbers)
    dx: float = 0.0
    dy: float = 0.0
    dheading_deg: float = 0.0
    wind: object = None           # a WindModel, or None (the scenario's)
    wind_params: dict = field(default_factory=dict)
    mppi: dict = field(default_factory=dict)
    mission: object = None        # a :class:`~.missions.Mission` (random missions), or None


def draw_variation(spec: CampaignSpec, index: int) -> Variation:
    """Variation ``index`` from ``(master_seed, index)`` alone."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < spec.flights:
        raise ConfigError(f"variation: index must be an integer in [0, {spec.flights}), got {index!r}")
    rng = np.random.default_rng([spec.master_seed, int(index)])
    seed = int(rng.integers(0, 2 ** 31 - 1))
    var = Variation(int(index), seed)
    # fixed order: initial state, wind, mppi (each key always draws, present or not)
    off = {k: (spec.initial[k].draw(rng) if k in spec.initial else (rng.random(), 0.0)[1]) for k in _STATE_KEYS}
    var.dx, var.dy, var.dheading_deg = off["x"], off["y"], off["heading_deg"]
    if spec.wind_model is not None:
        p = {k: spec.wind[k].draw(rng) for k in sorted(spec.wind)}
        phase = 2.0 * math.pi * rng.random()
        gust_seed = int(rng.integers(0, 2 ** 31 - 1))
        d = math.radians(p["direction_deg"])
        ux, uy = math.cos(d), math.sin(d)
        mean = (p["speed"] * ux, p["speed"] * uy)
        if spec.wind_model == "constant":
            var.wind = ConstantWind(*mean)
        elif spec.wind_model == "sinusoid":
            a, f = p["amplitude"], p["frequency"]
            var.wind = SinusoidWind(mean, (a * ux, a * uy), (f, f), (phase, phase))
            p["phase"] = phase
        else:
            var.wind = GustWind(mean, p["intensity"], seed=gust_seed)
            p["gust_seed"] = gust_seed
        var.wind_params = p
    var.mppi = {k: spec.mppi[k].draw(rng) for k in MPPI_KEYS if k in spec.mppi}
    if spec.missions is not None:   # last: the other draws are those of a campaign without missions
        scn = spec.scenario
        var.mission = draw_mission(spec.missions, rng, scn.airspeed, scn.sim_dt, scn.duration)
        if var.mission.wind is not None:
            var.wind, var.wind_params = var.mission.wind, dict(var.mission.wind_params)
    return var


@dataclass
class FlightCase:
    """One flight: the scenario as this variation sees it, the run, the MPPI seed and its labels."""

    variation: Variation
    run_index: int
    sweep_index: int
    sweep: dict
    scenario: Scenario
    run: RunSpec
    seed: int


def flight_case(spec: CampaignSpec, index: int, run: str | int = 0, sweep_index: int = 0,
                var: Variation | None = None, path: str | int = 0) -> FlightCase:
    """The scenario, run and seed of one flight: ``run_closed_loop(case.scenario, case.run,
    seed=case.seed)`` flies it alone (the campaign engine must give the same result)."""
    ri = run if isinstance(run, int) else [r.name for r in spec.runs].index(run)
    base_run = spec.runs[ri]
    pts = spec.sweep_points()
    pt = pts[sweep_index]
    var = var if var is not None else draw_variation(spec, index)
    scn = spec.scenario
    pi = path if isinstance(path, int) else spec.path_names().index(path)
    if spec.paths:
        scn = replace(scn, path=spec.paths[pi][1])
    if var.mission is not None:
        m = var.mission
        scn = replace(scn, name=f"{spec.name}_{index}", path=m.path, duration=m.duration,
                      initial_state=mission_start(m, var))
    x0, y0, h0 = scn.initial_state
    new_scn = scn if var.mission is not None else replace(
        scn, initial_state=(x0 + var.dx, y0 + var.dy, h0 + math.radians(var.dheading_deg)))
    wind = base_run.wind
    if var.wind is not None and base_run.wind is spec.scenario.wind:   # the run inherits the scenario's wind
        wind = var.wind
    if var.wind is not None:
        new_scn = replace(new_scn, wind=var.wind)
    run_spec = replace(base_run, wind=wind)
    if base_run.controller == "mppi":
        over = dict(var.mppi)
        over.update(pt)
        if over:
            run_spec = replace(run_spec, mppi=mppi_config(base_run.mppi, over))
    case = FlightCase(var, ri, sweep_index, pt if base_run.controller == "mppi" else {}, new_scn, run_spec, var.seed)
    case.path_index, case.path_name = pi, spec.path_names()[pi]
    return case


def mission_start(mission, var: Variation) -> tuple:
    """The start ``(x, y, heading [rad])`` of a mission with the variation's offsets: the heading in
    degrees wrapped and converted as a scenario file's ``initial_state.heading_deg`` is, so a
    written scenario (:mod:`.replay`) starts exactly there."""
    x, y, deg = mission.start
    deg = deg + var.dheading_deg
    return (x + var.dx, y + var.dy, math.radians((deg + 180.0) % 360.0 - 180.0))


def campaign_from_scenario(scenario: str, flights: int, preset: str = "paper", sweep: dict | None = None,
                           master_seed: int = 0, runs=None) -> CampaignSpec:
    """A campaign over a scenario without variations (seeds only), optionally with a sweep."""
    data = {"scenario": scenario, "flights": flights, "preset": preset, "master_seed": master_seed}
    if sweep:
        data["sweep"] = sweep
    if runs:
        data["runs"] = list(runs)
    spec = parse_campaign(data)
    if spec.baseline is None:
        purs = [r.name for r in spec.runs if r.controller == "pursuit"]
        if purs:
            spec.baseline = purs[0]
            spec.raw["baseline"] = purs[0]
    return spec
