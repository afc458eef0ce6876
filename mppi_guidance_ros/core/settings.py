"""One row per MPPI knob: name, type, default, bounds, unit, description and the engines that fly it.

Three groups of rows:

* ``mppi``: the fields of :class:`~mppi_guidance_ros.core.mppi.MPPIConfig` (the ``mppi:`` keys of a
  scenario file; the node parameters of the same names);
* ``cost``: the cost mapping's knobs that ``mppi_controller`` exposes as ``cost.*`` parameters (the
  :class:`~mppi_guidance_ros.core.costs.CostModel` attribute, the key in the cost mapping, the presets
  the node reads it for);
* ``cost_to_go``: the fields of :class:`~mppi_guidance_ros.core.cost_to_go.CostToGoSettings` (the keys
  of ``cost_to_go: {...}``; the node parameters ``cost.cost_to_go_<name>``).

Derived from these rows: the fields, defaults, validation and YAML keys of ``MPPIConfig`` and
``CostToGoSettings`` (:func:`table_dataclass`), the scenario loader's bounds of the cost weights, the
``mppi_controller`` parameter declarations of every row, how the node builds its cost mapping and how
the ``ros`` engine hands a run's cost to the node, and the settings the batched engines refuse
(:func:`refused_by`). ``test/test_settings_table.py`` checks the fused packers, the kernels' feature
sets and docs/NODES.md against them.

Engines (:data:`ENGINES`): a row flies on every engine except those its ``refused`` names, with the
reason. Bounds are inclusive; where the node's default differs from the core's on purpose the row
has both and says why (``note``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .validation import ConfigError, number
from .limits import LIMITS

MAX_SAMPLES = 1 << 24
MAX_HORIZON = 10000
MAX_PREFIXES = 16
MAX_SAVGOL_WINDOW = 51  # MPPIConfig.savgol_window: the widest filter
MAX_PEAK_SUBSTEPS = 16  # CostToGoSettings.peak_substeps: the most points per step

NODE_COST_TYPES = ("pursuit", "complex", "robust", "weights")   # the node's cost.type
COST_PRESETS = NODE_COST_TYPES + ("wind_track",)                # the core's cost presets
HEADING_REFERENCES = ("path", "los", "course", "track")
HEADING_FORMS = ("abs", "squared")
COMPLETIONS = ("stop", "hold")
PROGRESS_REFERENCES = ("path", "target")

ENGINES = {
    "array": "the MPPI array path (NumPy; CuPy on CUDA)",
    "jit": "the fused CPU kernel (numba, backend jit)",
    "kernel": "the fused CUDA kernel (backend kernel)",
    "batched_cpu": "the CPU campaign engine and the controller's fleet mode on the CPU",
    "batched_cuda": "the CUDA campaign engine and the controller's fleet mode on CUDA",
}
BATCHED = ("batched_cpu", "batched_cuda")
_SAME = object()   # node_default: the core's


def _fmt(v) -> str:
    return str(v) if isinstance(v, (int, np.integer)) else f"{v:g}"


@dataclass(frozen=True)
class Setting:
    """One knob. ``name`` is its key in its group (a YAML key: ``lambda``); ``attr`` the field or
    attribute that holds it (``lambda_``); ``key`` its dotted path in the cost mapping (cost rows:
    ``corridor.width``); ``node`` the ``mppi_controller`` parameter (``None``: the node has none, and
    ``note`` says why)."""

    name: str
    type: type                  # bool, int, float, str (one of ``choices``) or tuple (numbers)
    default: Any
    lo: float | None
    hi: float | None
    unit: str
    description: str
    group: str = "mppi"
    attr: str = ""
    key: str = ""
    node: str | None = ""
    node_default: Any = _SAME
    note: str = ""              # why the node's default differs, why it has no parameter, or where a default comes from
    choices: tuple = ()
    read_only: bool = False     # node: a structural size, fixed at start
    refused: tuple = ()         # ((engine, why), ...): the engines that do not fly it
    presets: tuple = ()         # cost rows: the cost types the node reads it for (empty: every type)
    gate: bool = False          # cost rows: the nested mapping is left out while this one is 0 or empty

    def __post_init__(self):
        prefix = {"mppi": "", "cost": "cost.", "cost_to_go": "cost.cost_to_go_"}[self.group]
        if not self.attr:
            object.__setattr__(self, "attr", self.name)
        if not self.key:
            object.__setattr__(self, "key", self.name if self.group != "cost_to_go" else f"cost_to_go.{self.name}")
        if self.node == "":
            object.__setattr__(self, "node", prefix + self.name)
        for d in (self.default, self.node_value):
            ok = isinstance(d, bool) if self.type is bool else (
                isinstance(d, self.type) and not isinstance(d, bool))
            assert ok, f"settings: {self.name}: default {d!r} is not a {self.type.__name__}"
        assert set(dict(self.refused)) <= set(ENGINES), f"settings: {self.name}: unknown engine"

    @property
    def node_value(self):
        """The node parameter's default."""
        return self.default if self.node_default is _SAME else self.node_default

    @property
    def engines(self) -> tuple:
        """The engines that fly it."""
        no = dict(self.refused)
        return tuple(e for e in ENGINES if e not in no)

    def check(self, v, where: str):
        """``v`` as this knob's type if it is a valid value; else :class:`ConfigError` naming ``where`` and ``v``."""
        if self.type is bool:
            if not isinstance(v, (bool, np.bool_)):
                raise ConfigError(f"{where}: must be true or false, got {v!r}")
            return bool(v)
        if self.type is str:
            if v not in self.choices:
                raise ConfigError(f"{where}: unknown value {v!r} (expected one of {', '.join(self.choices)})")
            return v
        if self.type is tuple:
            if not isinstance(v, (list, tuple)):
                raise ConfigError(f"{where}: expected a list of numbers, got {v!r}")
            return tuple(self._number(x, f"{where}[{i}]", float) for i, x in enumerate(v))
        return self._number(v, where, self.type)

    def _number(self, v, where, kind):
        if kind is int:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ConfigError(f"{where}: expected an integer, got {v!r}")
            v = int(v)
        else:
            v = number(v, where)
            if not math.isfinite(v):
                raise ConfigError(f"{where}: must be finite, got {v!r}")
        if not self.lo <= v <= self.hi:
            u = f" {self.unit}" if self.unit else ""
            raise ConfigError(f"{where}: {v!r} is outside [{_fmt(self.lo)}, {_fmt(self.hi)}]{u}")
        return v


def _lim(name: str) -> tuple:
    lo, hi, _ = LIMITS[name]
    return lo, hi


# ``robust``: the controller mppi_controller ships (config/mppi_controller.yaml) and flies by default, one
# definition for every place that names it (the scenario schema, the node, campaigns, fleet mode, the wind
# envelope). Its cost terms (eq. 13 with the heading error referenced to the course along the nearest leg, the
# progress shortfall along the path and the minimax cost-to-go; the completion hold) and its MPPI sampling
# settings (lambda 1, R 1e-4, the saturated samples and prefixes, the re-warm and the plan margin). A scenario
# run's own ``mppi`` keys and the cost mapping's keys override one setting or term each; the node's parameters
# default to these values, so a parameter given overrides the same term.
ROBUST_COST = {"path_distance": 1.0, "target_distance": 0.5,
               "heading_error": {"weight": 1.0, "reference": "track", "form": "abs"},
               "progress": {"weight": 1.0, "reference": "path"},
               "cost_to_go": {"weight": 3.0}}
ROBUST_MPPI = {"lambda": 1.0, "control_weight": 1e-4, "warmup_iterations": 10, "saturated_samples": True,
               "saturated_prefixes": 3, "rewarm_wind": 0.5, "plan_margin": 0.2}
# ``wind_track`` (core only, a study preset): the stage costs tuned without the cost-to-go term (progress
# towards the target at weight 2) and none of the sampling settings.
WIND_TRACK_COST = {"path_distance": 1.0, "target_distance": 0.5,
                   "heading_error": {"weight": 1.0, "reference": "track", "form": "abs"},
                   "progress": {"weight": 2.0, "reference": "target"}}
COST_PRESET_TERMS = {"robust": ROBUST_COST, "wind_track": WIND_TRACK_COST}


def _robust(key: str):
    """The node's default of a knob: its value in :data:`ROBUST_MPPI` / :data:`ROBUST_COST` (``key``: the row's
    name or dotted cost key)."""
    if key in ROBUST_MPPI:
        return ROBUST_MPPI[key]
    head, _, sub = key.partition(".")
    v = ROBUST_COST[head]
    return v[sub or "weight"] if isinstance(v, dict) else v


_ROBUST_NOTE = "the node flies the shipped controller (the robust preset) unless told; the core's default is off"
_RW = ("robust", "weights")
_PAPER = ("the node flies the paper's sizes (K = 4096, N = 100 at 0.01 s: a 1-s horizon); the core's are the fast "
          "preset's")

SETTINGS: tuple[Setting, ...] = (
    # ------------------------------------------------------------------ mppi: MPPIConfig
    Setting("samples", int, 1024, 1, MAX_SAMPLES, "", "number of sampled control sequences K (structural)",
            node_default=4096, note=_PAPER, read_only=True),
    Setting("horizon", int, 20, 1, MAX_HORIZON, "", "prediction steps N (structural)",
            node_default=100, note=_PAPER, read_only=True),
    Setting("control_dt", float, 0.05, 1e-4, 10.0, "s", "control period and rollout step",
            node_default=0.01, note=_PAPER),
    Setting("lambda", float, 1000.0, 1e-9, 1e12, "cost", "temperature lambda", attr="lambda_",
            node_default=_robust("lambda"), note="the core's default is the paper's case study 4.1 (eq. 12); "
            + _ROBUST_NOTE.split(";")[0]),
    Setting("noise_sigma", float, 10.0, 1e-6, 1e4, "m/s^2", "std of the sampled lateral acceleration"),
    Setting("nu", float, 1000.0, 1e-6, 1e12, "", "exploration variance nu"),
    Setting("control_weight", float, 0.01, 0.0, 1e6, "1/(m/s^2)^2", "control cost R",
            node_default=_robust("control_weight"), note="the core's default is the paper's case study 4.1 (eq. 12); "
            + _ROBUST_NOTE.split(";")[0]),
    Setting("a_max", float, 30.0, *_lim("a_max"), "m/s^2", "lateral-acceleration limit"),
    Setting("iterations", int, 1, 1, 100, "", "MPPI updates per control step"),
    Setting("warmup_iterations", int, 1, 1, 1000, "", "MPPI updates on the first step after a reset (cold start)",
            node_default=_robust("warmup_iterations"), note="the paper's initial control sequence of Algorithm 1 (10 updates at the "
            "first step, as its scenarios set it); the core's default is one"),
    Setting("saturated_samples", bool, False, None, None, "", "samples 0 and 1 are the constant full-left and "
            "full-right turn (+-a_max over the horizon) instead of Gaussian draws",
            node_default=_robust("saturated_samples"), note=_ROBUST_NOTE),
    Setting("saturated_prefixes", int, 0, 0, MAX_PREFIXES, "", "P: 2 P more deterministic samples after those, "
            "the full-left and full-right turn for the first j N // (P + 1) steps (j = 1 .. P), then the current "
            "plan (0: none)", node_default=_robust("saturated_prefixes"), note=_ROBUST_NOTE),
    Setting("rewarm_wind", float, 0.0, 0.0, 100.0, "m/s", "a step whose wind estimate is more than this from the "
            "estimate of the last warm-up runs warmup_iterations again (in real time within 60 % of control_dt); "
            "0: only after a reset", node_default=_robust("rewarm_wind"), note=_ROBUST_NOTE),
    Setting("plan_margin", float, 0.0, 0.0, 1.0, "", "the plan may exceed a_max by this fraction of a_max (the "
            "samples and the command are clipped to a_max): a plan at the limit flies the limit, not the mean of "
            "clipped samples just inside it; 0: the plan stays within a_max", node_default=_robust("plan_margin"),
            note=_ROBUST_NOTE),
    Setting("roll_time_constant", float, 0.0, *_lim("roll_time_constant"), "s", "the rollouts' model of the "
            "vehicle's roll loop (core/vehicle.py): the lateral acceleration flown follows the command through the "
            "bank angle with this time constant, from the one flown now (0 with the two below: the paper's vehicle, "
            "the command flown at once)"),
    Setting("roll_rate_max_deg", float, 0.0, *_lim("roll_rate_max"), "deg/s", "the rollouts' model of the "
            "vehicle's roll-rate limit (0: none)"),
    Setting("roll_max_deg", float, 0.0, *_lim("roll_max"), "deg", "the rollouts' model of the vehicle's bank "
            "limit (0: a_max alone)"),
    Setting("noise_correlation", float, 0.0, 0.0, 0.99, "", "smoothed sampling: each sample's noise is a first-order "
            "autoregression over the horizon, e_t = c e_(t-1) + sqrt(1 - c^2) n_t (the same variance, correlated over "
            "about 1 / (1 - c) steps; 0: white noise, the paper's)"),
    Setting("savgol_window", int, 0, 0, MAX_SAVGOL_WINDOW, "", "smoothing of the plan after each update (core/"
            "smoothing.py): the Savitzky-Golay filter over this many values (odd, >= 3) of the commands given and the "
            "plan, which then flies and is the warm start (0: off, the paper's)"),
    Setting("savgol_order", int, 2, 0, MAX_SAVGOL_WINDOW - 1, "", "the degree of the Savitzky-Golay filter's "
            "polynomial (< savgol_window)"),
    # ------------------------------------------------------------------ cost: the cost mapping's knobs
    Setting("cost", str, "weights", None, None, "", "cost preset: pursuit (eq. 12), complex (eq. 13), robust "
            "(the shipped controller: the cost.* weights below default to its terms, and a weight given overrides "
            "that term) or weights (the cost.* weights below, the completion stop)", group="cost", attr="name",
            node="cost.type", node_default="robust", choices=NODE_COST_TYPES,
            note="the node flies the shipped controller (robust) unless told; a core cost mapping without 'cost' "
            "is a list of weights, and the core also takes wind_track (a study preset)"),
    Setting("gain", float, 2.0, *_lim("pursuit_gain"), "", "pursuit gain k in the pursuit-effort term",
            group="cost", attr="pursuit_gain",
            note="the core's default is the scenario's pursuit.gain (2.0, eq. 9), which a mapping without "
            "'gain' takes; CostModel's own field default (1.0) is never flown"),
    Setting("terminal_weight", float, 0.0, *_lim("cost_weight"), "", "weight of the last stage cost (phi)",
            group="cost"),
    Setting("completion", str, "preset", None, None, "", "a rollout's costs once it completes the task inside "
            "the horizon: stop (the paper's), hold (the completing step's cost repeats) or preset (robust: hold; "
            "pursuit, complex, weights: stop)", group="cost", choices=("preset",) + COMPLETIONS,
            note="preset: a core cost mapping says so by leaving the key out"),
    Setting("path_distance", float, 0.0, *_lim("cost_weight"), "1/m", "robust, weights: distance to the path",
            group="cost", presets=_RW, node_default=_robust("path_distance"), note=_ROBUST_NOTE),
    Setting("target_distance", float, 0.0, *_lim("cost_weight"), "1/m", "robust, weights: distance to the virtual target",
            group="cost", presets=_RW, node_default=_robust("target_distance"), note=_ROBUST_NOTE),
    Setting("heading_error", float, 0.0, *_lim("cost_weight"), "1/rad", "robust, weights: heading error", group="cost",
            key="heading_error.weight", presets=_RW,
            node_default=_robust("heading_error.weight"), note=_ROBUST_NOTE),
    Setting("heading_reference", str, "path", None, None, "", "robust, weights: heading reference", group="cost",
            key="heading_error.reference", choices=HEADING_REFERENCES, presets=_RW,
            node_default=_robust("heading_error.reference"), note=_ROBUST_NOTE),
    Setting("heading_form", str, "abs", None, None, "", "robust, weights: |e| or e^2", group="cost",
            key="heading_error.form", choices=HEADING_FORMS, presets=_RW),
    Setting("pursuit_effort", float, 0.0, *_lim("cost_weight"), "", "robust, weights: pursuit effort (eq. 12)",
            group="cost", presets=_RW),
    Setting("control_effort", float, 0.0, *_lim("cost_weight"), "1/(m/s^2)^2", "robust, weights: a^2", group="cost",
            presets=_RW),
    Setting("command_rate", float, 0.0, *_lim("cost_weight"), "1/(m/s^2)^2", "robust, weights: (a_t - a_(t-1))^2 "
            "per step, a_(-1) the command given last (smooth commands)", group="cost", presets=_RW),
    Setting("progress", float, 0.0, *_lim("cost_weight"), "", "robust, weights: progress shortfall max(0, 1 - v_along / V) "
            "per step", group="cost", key="progress.weight", presets=_RW,
            node_default=_robust("progress.weight"), note=_ROBUST_NOTE),
    Setting("progress_reference", str, "path", None, None, "", "robust, weights: progress along the path's segment (path) "
            "or towards the virtual target (target)", group="cost", key="progress.reference",
            choices=PROGRESS_REFERENCES, presets=_RW),
    Setting("corridor", float, 0.0, *_lim("cost_weight"), "1/m^2", "robust, weights: w max(0, d - corridor_width)^2 "
            "beyond a half-width around the path", group="cost", key="corridor.weight", presets=_RW),
    Setting("corridor_width", float, 1.0, *_lim("cost_weight"), "m", "robust, weights: the corridor's half-width",
            group="cost", key="corridor.width", presets=_RW),
    Setting("cost_to_go", float, 0.0, 0.0, 1e6, "1/m", "robust and weights (the paper presets take none): weight "
            "w of the minimax cost-to-go term w N max(peak path distance, J(x_N)); its grid is computed in a worker "
            "process for the path and the wind estimate; until it is ready the term prices the rollouts' peak path "
            "distance alone (0: off)", group="cost", key="cost_to_go.weight", presets=_RW, gate=True,
            node_default=_robust("cost_to_go.weight"), note=_ROBUST_NOTE),
    # ------------------------------------------------------------------ cost_to_go: CostToGoSettings
    Setting("cell", float, 0.5, 0.05, 100.0, "m", "cost-to-go grid cell in x and y", group="cost_to_go",
            presets=_RW),
    Setting("heading_cell", float, 15.0, 1.0, 45.0, "deg", "cost-to-go grid cell in heading (must divide 360 into "
            ">= 8 cells)", group="cost_to_go", presets=_RW),
    Setting("margin", float, 6.0, 0.1, 1000.0, "m", "cost-to-go: the grid extends this far beyond the path's "
            "bounding box (and a state off the grid is worth this much)", group="cost_to_go", presets=_RW),
    Setting("distance_weight", float, 0.015, 0.0, 10.0, "", "cost-to-go: metres of value per metre flown over the "
            "ground to the end (keeps a loop from looking free; a window of reach metres adds up to this times the "
            "reach, which must stay below the path distances the term ranks)", group="cost_to_go", presets=_RW),
    Setting("wind_tolerance", float, 0.5, 0.0, 100.0, "m/s", "cost-to-go: recompute the grid when the wind "
            "estimate moves this far", group="cost_to_go", presets=_RW),
    Setting("max_cells", int, 1_000_000, 1000, 1 << 30, "", "cost-to-go: the largest grid (x * y * heading cells); "
            "a larger path leaves the term off, with a WARN", group="cost_to_go", presets=_RW),
    Setting("max_time", float, 120.0, 0.1, 3600.0, "s", "cost-to-go: the value iteration's limit, in seconds of "
            "flight", group="cost_to_go", presets=_RW),
    Setting("reach", float, 100.0, 1.0, 100000.0, "m", "cost-to-go: a grid covers at most this much of the path "
            "ahead of the virtual target, and ends before the path comes back to itself (a shorter path that does "
            "not is covered whole)", group="cost_to_go", presets=_RW),
    Setting("delay", float, 1.0, 0.0, 3600.0, "s", "cost-to-go, lockstep runner: a grid is used this long after "
            "its request", group="cost_to_go", node=None,
            note="the nodes compute the grid in a worker process and use it when it arrives"),
    Setting("settle", float, 0.25, 0.0, 60.0, "s", "cost-to-go: request a grid once the wind estimate has held "
            "within wind_tolerance / 2 this long (or after 4 times this long)", group="cost_to_go", presets=_RW),
    Setting("stall_window", float, 3.0, 0.01, 3600.0, "s", "cost-to-go: the term is suspended when the target "
            "advanced less than stall_rate times this over the last this long", group="cost_to_go", presets=_RW),
    Setting("stall_rate", float, 0.3, 0.0, 100.0, "m/s", "cost-to-go: the progress rate below which the target "
            "has stalled (0: never)", group="cost_to_go", presets=_RW),
    Setting("stall_hold", float, 5.0, 0.0, 3600.0, "s", "cost-to-go: a stall suspends the term for this long (the "
            "stage costs alone then fly)", group="cost_to_go", presets=_RW),
    Setting("stall_policy", float, 2.0, 0.0, 5.0, "s", "cost-to-go: from a stall the grid's own policy flies "
            "for this long (at most stall_hold; then MPPI without the term until stall_hold); 0: the suspension "
            "alone", group="cost_to_go", presets=_RW),
    Setting("peak_substeps", int, 4, 1, MAX_PEAK_SUBSTEPS, "", "cost-to-go: the peak path distance of a step is the "
            "largest at this many points along it (the corner's kink falls between samples; 1: at the samples "
            "alone)", group="cost_to_go", presets=_RW),
    # ------------------------------------------------------------------ cost: keep-out zones
    Setting("keep_out_penalty", float, 1e4, *_lim("keep_out_penalty"), "", "robust, weights: cost per step inside a "
            "keep-out zone", group="cost", key="keep_out.penalty", node="cost.keep_out.penalty", presets=_RW),
    Setting("keep_out_zones", tuple, (), *_lim("position"), "m", "robust, weights: keep-out circles, flat [x, y, r, ...] "
            "in map", group="cost", key="keep_out.zones", node="cost.keep_out.zones", presets=_RW, gate=True),
)

_BY_GROUP = {}
for _s in SETTINGS:
    _BY_GROUP.setdefault(_s.group, {})[_s.name] = _s


def rows(group: str) -> tuple[Setting, ...]:
    """The rows of ``group`` (``mppi``, ``cost``, ``cost_to_go``), in table order."""
    return tuple(_BY_GROUP[group].values())


def row(group: str, name: str) -> Setting:
    return _BY_GROUP[group][name]


def node_rows() -> tuple[Setting, ...]:
    """The rows with an ``mppi_controller`` parameter, in the node's order."""
    return tuple(s for s in SETTINGS if s.node is not None)


def refused_by(engine: str, group: str = "mppi") -> dict:
    """``{attr: why}`` of the rows of ``group`` that ``engine`` refuses: a non-zero value is refused by name."""
    return {s.attr: dict(s.refused)[engine] for s in rows(group) if engine in dict(s.refused)}


def refused_values(obj, engine: str, group: str = "mppi") -> dict:
    """``{name: why}`` of the rows of ``group`` that ``engine`` refuses and ``obj`` (a :func:`table_dataclass`)
    sets away from their default."""
    return {s.name: dict(s.refused)[engine] for s in rows(group)
            if engine in dict(s.refused) and getattr(obj, s.attr) != s.default}


def keys(group: str) -> tuple:
    """The YAML keys of ``group``."""
    return tuple(s.name for s in rows(group))


def table_dataclass(group: str, **kw):
    """Class decorator: a frozen dataclass whose fields are the rows of ``group`` (the row's ``attr``, its
    default), in table order, ahead of any the class declares itself."""

    def wrap(cls):
        own = dict(cls.__dict__.get("__annotations__", {}))
        ann = {}
        for s in rows(group):
            ann[s.attr] = s.type
            setattr(cls, s.attr, s.default)
        cls.__annotations__ = {**ann, **own}
        return dataclass(frozen=True, **kw)(cls)

    return wrap


def validate(obj, group: str, where: str) -> None:
    """Every field of ``obj`` (a :func:`table_dataclass`) within its row's type and bounds."""
    for s in rows(group):
        s.check(getattr(obj, s.attr), f"{where}.{s.name}")


def parse(d: dict, group: str, where: str) -> dict:
    """``{attr: value}`` of the keys of ``d`` that are rows of ``group``, checked; a whole number given as a
    float (``2.0e6``) counts as an integer where the row is one."""
    kw = {}
    for s in rows(group):
        if s.name in d:
            v = d[s.name]
            if s.type is int and isinstance(v, float) and v.is_integer():
                v = int(v)
            kw[s.attr] = s.check(v, f"{where}.{s.name}")
    return kw

