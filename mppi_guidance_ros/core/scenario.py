"""Scenario files: the paper's case studies as data (YAML, safe loader).

Top-level keys (units): ``name``, ``description``, ``duration`` [s], ``sim_dt`` [s],
``airspeed`` [m/s], ``look_ahead`` [m], ``a_max`` [m/s^2] (vehicle limit, the
simulator saturates commands at it), ``vehicle`` (its roll dynamics: ``ideal``, the paper's and the
default, ``realistic`` or ``{roll_time_constant, roll_rate_max_deg, roll_max_deg}``:
:mod:`~mppi_guidance_ros.core.vehicle`), ``initial_state: {x, y, heading_deg}`` (ENU,
heading CCW from east), ``waypoints: [[x, y], ...]`` [m], ``wind: {model, ...}``,
``score: {cost, ...}``, ``ndo: {gain_x, gain_y}`` [1/s], ``pursuit: {gain}``,
``mppi: {...}`` (defaults for every MPPI run), ``presets: {paper: {...}, fast: {...}}``
(overrides of the MPPI settings; ``lambda_scale`` multiplies lambda) and ``runs``:
a list of ``{name, controller: mppi|pursuit|l1|npfg, wind_estimate: none|ndo|truth, wind,
mppi, pursuit, ndo, l1, npfg}``; ``l1: {gain}`` and ``npfg: {period, damping, ...}`` (top level:
defaults for every run) tune the baselines of :mod:`~mppi_guidance_ros.core.l1_guidance` and
:mod:`~mppi_guidance_ros.core.npfg`. Unknown keys are errors.

An MPPI run whose cost is ``robust`` flies the controller ``mppi_controller`` ships: the preset's cost
terms and, beneath the file's own ``mppi`` keys (top level, then the run's), its sampling settings
(:data:`~mppi_guidance_ros.core.settings.ROBUST_MPPI`); the ``paper`` and ``fast`` presets then set the
sizes as for any run. The ``score`` takes stage costs only (not the rollout terms ``cost_to_go`` and ``command_rate``).

Every number is checked against the range of :data:`~mppi_guidance_ros.core.limits.LIMITS`
or, for the MPPI settings and the cost's knobs, of their rows in :mod:`~mppi_guidance_ros.core.settings`:
the tables the ROS nodes' parameters use too, so a scenario that loads flies on both engines.
Files are read with a bounded YAML loader (:func:`safe_yaml_load`): at most
``MAX_SCENARIO_BYTES``, UTF-8, no duplicate keys, aliases and the expanded document bounded.
``heading_deg`` is wrapped into [-180, 180). A run that would be complete at t = 0 (the start
within the look-ahead of the last waypoint, the target there at once) and a path segment
shorter than ``MIN_SEGMENT`` are refused; a segment shorter than one step of flight
(``airspeed * sim_dt``) is kept with a warning (:attr:`Scenario.warnings`).
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field

import yaml

from . import limits as lim
from . import settings
from .validation import ConfigError, check_keys, choice, finite, positive
from .vehicle import IDEAL, RollDynamics, vehicle_from_config
from .costs import CostModel, cost_from_config
from .l1_guidance import L1Config
from .mppi import MPPIConfig
from .npfg import NPFGConfig
from .path import Path
from .wind import WindModel, wind_from_config

CONTROLLERS = ("mppi", "pursuit", "l1", "npfg")
WIND_ESTIMATES = ("none", "ndo", "truth")
PRESETS = ("paper", "fast")
DEFAULT_PRESETS = {"paper": {}, "fast": {"samples": 1024, "horizon": 20, "control_dt": 0.05,
                                         "lambda_scale": 0.2}}
_TOP = {"name", "description", "duration", "sim_dt", "airspeed", "look_ahead", "a_max", "vehicle",
        "initial_state", "waypoints", "wind", "score", "ndo", "pursuit", "mppi", "presets", "runs", "l1", "npfg"}
_RUN = {"name", "controller", "wind_estimate", "wind", "mppi", "pursuit", "ndo", "l1", "npfg"}


def scenario_dir() -> str:
    """Folder of the shipped scenario files (source tree or ament share)."""
    here = os.path.dirname(os.path.abspath(__file__))
    src = os.path.normpath(os.path.join(here, "..", "..", "config", "scenarios"))
    if os.path.isdir(src):
        return src
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

        return os.path.join(get_package_share_directory("mppi_guidance_ros"), "config", "scenarios")
    except Exception:
        return src


def list_scenarios() -> list[str]:
    d = scenario_dir()
    if not os.path.isdir(d):
        return []
    return sorted(f[:-5] for f in os.listdir(d) if f.endswith(".yaml"))


@dataclass
class RunSpec:
    name: str
    controller: str
    wind_estimate: str
    wind: WindModel
    mppi: MPPIConfig | None
    cost: CostModel | None
    pursuit_gain: float
    ndo_gain: tuple
    l1: L1Config = field(default_factory=L1Config)
    npfg: NPFGConfig = field(default_factory=NPFGConfig)


@dataclass
class Scenario:
    name: str
    description: str
    duration: float
    sim_dt: float
    airspeed: float
    look_ahead: float
    a_max: float
    initial_state: tuple          # (x, y, psi [rad])
    path: Path
    wind: WindModel
    score: CostModel
    runs: list = field(default_factory=list)
    preset: str = "paper"
    source: str = ""
    warnings: list = field(default_factory=list)  # accepted, but worth saying (the CLI prints them)
    vehicle: RollDynamics = IDEAL  # the truth vehicle's roll dynamics (core/vehicle.py)

    def run(self, name: str) -> RunSpec:
        for r in self.runs:
            if r.name == name:
                return r
        raise ConfigError(f"run: unknown run {name!r} (scenario {self.name!r} has "
                          f"{', '.join(r.name for r in self.runs)})")


def is_path(name_or_path: str) -> bool:
    """Whether a ``--scenario``-style argument names a file rather than a shipped scenario."""
    return os.sep in name_or_path or "/" in name_or_path or name_or_path.endswith((".yaml", ".yml"))


def read_scenario_data(name_or_path: str):
    """``(data, path)``: the YAML mapping of a shipped scenario (by name) or of a file (by path),
    read once; :func:`parse_scenario` validates it (for any preset)."""
    if not isinstance(name_or_path, str) or not name_or_path or "\x00" in name_or_path:
        raise ConfigError(f"scenario: expected a scenario name or a file path, got {name_or_path!r}")
    path = name_or_path
    if not is_path(name_or_path):
        path = os.path.join(scenario_dir(), name_or_path + ".yaml")
        if not os.path.isfile(path):
            raise ConfigError(f"scenario: unknown scenario {name_or_path!r} "
                              f"(available: {', '.join(list_scenarios())})")
    try:
        with open(path, "rb") as fh:
            raw = fh.read(lim.MAX_SCENARIO_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"scenario file: cannot read {path!r} ({exc.strerror})") from None
    if len(raw) > lim.MAX_SCENARIO_BYTES:
        raise ConfigError(f"scenario file: {path!r} is larger than the limit of {lim.MAX_SCENARIO_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"scenario file: {path!r} is not UTF-8 text (byte {exc.start}: "
                          f"{raw[exc.start:exc.start + 1]!r})") from None
    return safe_yaml_load(text, f"scenario file: {path!r}"), path


def load_scenario(name_or_path: str, preset: str = "paper") -> Scenario:
    """Load a shipped scenario by name, or a scenario file by path."""
    data, path = read_scenario_data(name_or_path)
    scn = parse_scenario(data, preset)
    scn.source = path
    return scn


# --------------------------------------------------------------------------- bounded YAML
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
MAX_YAML_DEPTH = 64


def safe_yaml_load(text: str, where: str = "yaml"):
    """``yaml.safe_load`` with bounds: duplicate keys refused; at most ``MAX_YAML_ALIASES`` alias
    uses, ``MAX_YAML_NODES`` nodes once every alias is expanded and ``MAX_YAML_DEPTH`` levels (an
    "alias bomb" of a few hundred bytes expands to billions of nodes); no recursive aliases.
    The node graph is checked before any Python object is built. Errors: :class:`ConfigError`."""
    loader = _YAML_LOADER(text)
    try:
        try:
            node = loader.get_single_node()
        except yaml.YAMLError as exc:
            raise ConfigError(f"{where} is not valid YAML ({str(exc).splitlines()[0]})") from None
        except RecursionError:
            raise ConfigError(f"{where}: nested deeper than {MAX_YAML_DEPTH} levels") from None
        if node is None:
            return None
        _check_yaml_graph(node, where)
        try:
            return loader.construct_document(node)
        except ValueError as exc:  # e.g. an integer beyond Python's 4300-digit conversion limit
            raise ConfigError(f"{where}: a value cannot be read ({str(exc).splitlines()[0][:120]})") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{where} is not valid YAML ({str(exc).splitlines()[0]})") from None
        except RecursionError:
            raise ConfigError(f"{where}: nested deeper than {MAX_YAML_DEPTH} levels") from None
    finally:
        loader.dispose()


def _yaml_children(node):
    if isinstance(node, yaml.SequenceNode):
        return node.value
    if isinstance(node, yaml.MappingNode):
        return [n for kv in node.value for n in kv]
    return ()


def _check_yaml_graph(root, where: str) -> None:
    size, state, aliases = {}, {}, 0
    stack = [(root, False, 1)]
    while stack:
        node, post, depth = stack.pop()
        i = id(node)
        if post:
            size[i] = 1 + sum(size[id(c)] for c in _yaml_children(node))
            state[i] = 1
            if size[i] > lim.MAX_YAML_NODES:
                raise ConfigError(f"{where}: more than {lim.MAX_YAML_NODES} YAML nodes once aliases are expanded "
                                  f"(line {node.start_mark.line + 1})")
            continue
        if i in state:
            if state[i] == 0:
                raise ConfigError(f"{where}: recursive alias (line {node.start_mark.line + 1})")
            aliases += 1
            if aliases > lim.MAX_YAML_ALIASES:
                raise ConfigError(f"{where}: more than {lim.MAX_YAML_ALIASES} alias uses")
            continue
        if depth > MAX_YAML_DEPTH:
            raise ConfigError(f"{where}: nested deeper than {MAX_YAML_DEPTH} levels "
                              f"(line {node.start_mark.line + 1})")
        state[i] = 0
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for k, _ in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value != "<<":
                    key = (k.tag, k.value)
                    if key in seen:
                        shown = k.value if len(k.value) <= 40 else k.value[:40] + "..."
                        raise ConfigError(f"{where}: duplicate key {shown!r} at line {k.start_mark.line + 1} "
                                          f"(first at line {seen[key]})")
                    seen[key] = k.start_mark.line + 1
        stack.append((node, True, depth))
        stack.extend((c, False, depth + 1) for c in _yaml_children(node))


def _cost_preset(cfg):
    """The preset a cost mapping (or name) names, if any."""
    return cfg if isinstance(cfg, str) else cfg.get("cost") if isinstance(cfg, dict) else None


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "cost" else v
    return out


def parse_scenario(data, preset: str = "paper") -> Scenario:
    """Validate a scenario mapping; raises :class:`ConfigError` naming the field."""
    choice(preset, PRESETS, "preset")
    if not isinstance(data, dict):
        raise ConfigError(f"scenario: expected a mapping at the top level, got {type(data).__name__}")
    check_keys(data, _TOP, "scenario")
    for req in ("name", "duration", "sim_dt", "airspeed", "look_ahead", "waypoints", "runs"):
        if req not in data:
            raise ConfigError(f"{req}: missing (required)")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name: expected a non-empty string, got {name!r}")
    if len(name) > lim.MAX_TEXT or not name.isprintable():
        raise ConfigError(f"name: expected at most {lim.MAX_TEXT} printable characters, got {len(name)} "
                          f"characters{'' if name.isprintable() else ' with control characters'}")
    duration = _ranged(positive(data["duration"], "duration"), "duration")
    sim_dt = _ranged(positive(data["sim_dt"], "sim_dt"), "sim_dt")
    if abs(round(sim_dt * 1e9) / 1e9 - sim_dt) > 1e-12:
        raise ConfigError(f"sim_dt: {sim_dt!r} is not a whole number of nanoseconds (the stamps are integer ns)")
    if duration < sim_dt:
        raise ConfigError(f"duration: {duration!r} s is shorter than one sim_dt ({sim_dt!r} s)")
    airspeed = _ranged(positive(data["airspeed"], "airspeed"), "airspeed")
    look_ahead = _ranged(positive(data["look_ahead"], "look_ahead"), "look_ahead")
    a_max = _ranged(positive(data.get("a_max", 30.0), "a_max"), "a_max")
    vehicle = vehicle_from_config(data.get("vehicle"), "vehicle")
    ist = data.get("initial_state", {})
    if not isinstance(ist, dict):
        raise ConfigError(f"initial_state: expected {{x, y, heading_deg}}, got {ist!r}")
    check_keys(ist, {"x", "y", "heading_deg"}, "initial_state")
    heading_deg = finite(ist.get("heading_deg", 0.0), "initial_state.heading_deg")
    heading_deg = (heading_deg + 180.0) % 360.0 - 180.0  # an angle: any finite value, wrapped
    state = (lim.check("position", finite(ist.get("x", 0.0), "initial_state.x"), "initial_state.x"),
             lim.check("position", finite(ist.get("y", 0.0), "initial_state.y"), "initial_state.y"),
             math.radians(heading_deg))
    path = Path(data["waypoints"], "waypoints")
    warnings = _check_path(path, state, airspeed, sim_dt, look_ahead)
    wind = _wind(data.get("wind"), "wind")
    pursuit = data.get("pursuit", {}) or {}
    if not isinstance(pursuit, dict):
        raise ConfigError(f"pursuit: expected {{gain}}, got {pursuit!r}")
    check_keys(pursuit, {"gain"}, "pursuit")
    gain = lim.check("pursuit_gain", positive(pursuit.get("gain", 2.0), "pursuit.gain"), "pursuit.gain")
    score = cost_from_config(data.get("score", {"cost": "pursuit"}), airspeed, look_ahead, gain, "score")
    if score.cost_to_go:
        raise ConfigError(f"score.cost_to_go: {score.cost_to_go!r}, but the score sums stage costs over the flight "
                          "and the cost-to-go term prices rollouts; set score.cost_to_go: 0 (robust's stage terms) or "
                          "score with wind_track")
    if score.command_rate:
        raise ConfigError(f"score.command_rate: {score.command_rate!r}, but the score sums stage costs of states one "
                          "step at a time and the term prices a rollout's changes of command; the command's smoothness "
                          "is in every run's summary (rms_command_rate, sign_changes_per_s)")
    ndo = _ndo(data.get("ndo", {}), "ndo", (20.0, 20.0))
    presets = copy.deepcopy(DEFAULT_PRESETS)
    pr = data.get("presets", {}) or {}
    if not isinstance(pr, dict):
        raise ConfigError(f"presets: expected a mapping, got {pr!r}")
    check_keys(pr, set(PRESETS), "presets")
    for k, v in pr.items():
        if not isinstance(v, dict):
            raise ConfigError(f"presets.{k}: expected a mapping, got {v!r}")
        check_keys(v, {"samples", "horizon", "control_dt", "lambda_scale", "iterations"}, f"presets.{k}")
        presets[k] = v
    mppi_default = data.get("mppi", {}) or {}
    if not isinstance(mppi_default, dict):
        raise ConfigError(f"mppi: expected a mapping, got {mppi_default!r}")
    runs_data = data["runs"]
    if not isinstance(runs_data, list) or not runs_data:
        raise ConfigError(f"runs: expected a non-empty list, got {runs_data!r}")
    runs, seen = [], set()
    for i, rd in enumerate(runs_data):
        w = f"runs[{i}]"
        if not isinstance(rd, dict):
            raise ConfigError(f"{w}: expected a mapping, got {rd!r}")
        check_keys(rd, _RUN, w)
        rname = rd.get("name")
        if not isinstance(rname, str) or not rname or not all(c.isalnum() or c in "_-." for c in rname):
            raise ConfigError(f"{w}.name: expected a name of letters, digits, '_', '-', '.', got {rname!r}")
        if rname in seen:
            raise ConfigError(f"{w}.name: duplicate run name {rname!r}")
        seen.add(rname)
        ctrl = choice(rd.get("controller", "mppi"), CONTROLLERS, f"{w}.controller")
        west = choice(rd.get("wind_estimate", "none"), WIND_ESTIMATES, f"{w}.wind_estimate")
        rwind = _wind(rd["wind"], f"{w}.wind") if "wind" in rd else wind
        rp = rd.get("pursuit", {}) or {}
        if not isinstance(rp, dict):
            raise ConfigError(f"{w}.pursuit: expected {{gain}}, got {rp!r}")
        check_keys(rp, {"gain"}, f"{w}.pursuit")
        rgain = lim.check("pursuit_gain", positive(rp.get("gain", gain), f"{w}.pursuit.gain"), f"{w}.pursuit.gain")
        rndo = _ndo(rd.get("ndo", {}), f"{w}.ndo", ndo)
        cfg = cost = None
        if ctrl == "mppi":
            md = rd.get("mppi", {}) or {}
            if not isinstance(md, dict):
                raise ConfigError(f"{w}.mppi: expected a mapping, got {md!r}")
            merged = _merge(mppi_default, md)
            cost_cfg = merged.pop("cost", data.get("score", {"cost": "pursuit"}))
            if _cost_preset(cost_cfg) == "robust":   # the shipped controller: its sampling settings underneath
                merged = {**settings.ROBUST_MPPI, **merged}
            merged.setdefault("a_max", a_max)
            cfg = MPPIConfig.from_dict(merged, where=f"{w}.mppi")
            ov = dict(presets[preset])
            lam_scale = positive(ov.pop("lambda_scale", 1.0), f"presets.{preset}.lambda_scale")
            if ov or lam_scale != 1.0:
                ov["lambda"] = cfg.lambda_ * lam_scale
                cfg = MPPIConfig.from_dict(ov, base=cfg, where=f"presets.{preset}")
            cost = cost_from_config(cost_cfg, airspeed, look_ahead, rgain, f"{w}.mppi.cost")
            _check_cost(cost, f"{w}.mppi.cost")
            ratio = cfg.control_dt / sim_dt
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ConfigError(f"{w}.mppi.control_dt: {cfg.control_dt} must be a whole multiple of "
                                  f"sim_dt {sim_dt}")
        rl1 = L1Config.from_dict(_section(data, rd, "l1", w), f"{w}.l1")
        rnpfg = NPFGConfig.from_dict(_section(data, rd, "npfg", w), f"{w}.npfg")
        runs.append(RunSpec(rname, ctrl, west, rwind, cfg, cost, rgain, rndo, rl1, rnpfg))
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError(f"description: expected a string, got {desc!r}")
    if len(desc) > 10 * lim.MAX_TEXT:
        raise ConfigError(f"description: expected at most {10 * lim.MAX_TEXT} characters, got {len(desc)}")
    if duration / sim_dt > 10_000_000:
        raise ConfigError(f"duration: {duration} s is too long for sim_dt {sim_dt} (more than 1e7 steps)")
    return Scenario(name, desc, duration, sim_dt, airspeed, look_ahead, a_max, state, path, wind, score,
                    runs, preset, warnings=warnings, vehicle=vehicle)


def _ranged(v, name: str, where: str | None = None):
    return lim.check(name, v, where or name)


def _check_path(path: Path, state, airspeed: float, sim_dt: float, look_ahead: float) -> list:
    """Refuse a path no run can fly (complete at t = 0, a segment below MIN_SEGMENT); warnings."""
    for i, row in enumerate(path.waypoints):
        for j, v in enumerate(row):
            lim.check("position", float(v), f"waypoints[{i}][{j}]")
    short = [i for i, L in enumerate(path.length) if L < lim.MIN_SEGMENT]
    if short:
        i = short[0]
        raise ConfigError(f"waypoints[{i + 1}]: segment {i} is {path.length[i]:.3g} m long, shorter than the minimum "
                          f"{lim.MIN_SEGMENT:g} m (it has no usable direction; eq. 13's heading reference would "
                          f"follow it): merge the waypoints")
    from .path import VirtualTarget  # noqa: PLC0415

    vt = VirtualTarget(path, look_ahead)
    vt.update(state[0], state[1])
    if vt.complete(state[0], state[1]):
        raise ConfigError(f"waypoints: every run would be complete at t = 0 (the start ({state[0]:g}, {state[1]:g}) "
                          f"is within look_ahead {look_ahead:g} m of the last waypoint, and the target reaches it at "
                          f"once; path length {path.total_length:.3g} m): lead the path farther from the start")
    step = airspeed * sim_dt
    return [f"waypoints[{i + 1}]: segment {i} is {L:.3g} m long, shorter than one step of flight (airspeed * sim_dt"
            f" = {step:.3g} m): the target may skip it in one step" for i, L in enumerate(path.length) if L < step]


def _wind(cfg, where: str):
    """:func:`wind_from_config` within LIMITS (sizes first: a huge gust size must fail before it is built)."""
    if isinstance(cfg, dict) and cfg.get("model") == "gust":
        for k, name in (("components", "gust_components"), ("seed", "gust_seed")):
            v = cfg.get(k)
            if isinstance(v, int) and not isinstance(v, bool):
                lim.check(name, v, f"{where}.{k}")
    model = wind_from_config(cfg, where)
    d = model.describe()
    names = {"x": "wind_speed", "y": "wind_speed", "mean": "wind_speed", "amplitude": "wind_speed",
             "frequency": "wind_frequency", "phase": "wind_phase", "intensity": "gust_intensity",
             "f_min": "gust_frequency", "f_max": "gust_frequency", "components": "gust_components",
             "seed": "gust_seed"}
    for k, v in d.items():
        if k not in names:
            continue
        if isinstance(v, (list, tuple)):
            for i, e in enumerate(v):
                lim.check(names[k], e, f"{where}.{k}[{i}]")
        else:
            lim.check(names[k], v, f"{where}.{k}")
    return model


def _check_cost(cost: CostModel, where: str) -> None:
    """The cost's numbers within their rows' bounds (``core/settings.py``, the node's parameter ranges; the
    cost-to-go grid's settings are checked as they are read)."""
    for s in settings.rows("cost"):
        v = getattr(cost, s.attr)
        if s.type is float:
            s.check(v, f"{where}.{s.key}")
        elif s.type is tuple:
            for i, item in enumerate(v):
                s.check(item, f"{where}.{s.key}[{i}]")


def _section(data: dict, rd: dict, key: str, w: str):
    """A run's ``key`` mapping merged over the scenario's top-level one (both optional)."""
    top, own = data.get(key) or {}, rd.get(key) or {}
    if not isinstance(top, dict):
        raise ConfigError(f"{key}: expected a mapping, got {top!r}")
    if not isinstance(own, dict):
        raise ConfigError(f"{w}.{key}: expected a mapping, got {own!r}")
    return _merge(top, own)


def _ndo(d, where, default):
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: expected {{gain_x, gain_y}}, got {d!r}")
    check_keys(d, {"gain_x", "gain_y"}, where)
    return (lim.check("ndo_gain", positive(d.get("gain_x", default[0]), f"{where}.gain_x"), f"{where}.gain_x"),
            lim.check("ndo_gain", positive(d.get("gain_y", default[1]), f"{where}.gain_y"), f"{where}.gain_y"))



# The paper's three case studies, each a group of scenario files.
STUDIES = {
    "pursuit_cost": ("line_pursuit", "trapezoid_pursuit"),   # section 4.1, Table 2, Figs. 3-4
    "complex_cost": ("trapezoid_complex",),                   # section 4.2, Table 4, Fig. 5
    "wind": ("line_wind", "trapezoid_wind"),                  # section 4.3, Table 6, Figs. 6-8
}
