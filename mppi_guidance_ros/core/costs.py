"""Cost model: the paper's two costs (eqs. 12, 13) as presets of one weighted sum.

A stage cost is ``sum_i w_i * term_i`` over named terms:

``path_distance``      shortest distance to the polyline [m]; in the rollouts to the nearest-leg
                       window, the target's segment and those within ``LEG_WINDOW`` R_la of path
                       behind the target (:func:`~mppi_guidance_ros.core.path.window_start`; the
                       corridor, the track heading and the cost-to-go peak too)
``corridor``           ``max(0, d - width)^2`` [m^2], ``d`` the path distance: nothing inside a
                       corridor of half-width ``width`` around the polyline, a quadratic wall
                       outside it (not in the paper: makes the planner turn early into a corner
                       rather than overshoot it; ``{corridor: {weight: w, width: d0}}``)
``target_distance``    distance to the virtual target [m]
``heading_error``      ``|psi_e|`` or ``psi_e^2`` [rad, rad^2], ``psi_e = wrap(psi - psi_ref)``
                       with ``psi_ref`` the *path* direction of the target's segment or the
                       *LOS* angle to the target; with ``reference: course`` the error is
                       ``wrap(chi - psi_path)``, ``chi = atan2(V sin psi + w_y, V cos psi + w_x)``
                       the *course* (direction of the predicted ground velocity, eqs. 1-2
                       with the rollout's wind estimate) against the path direction of the
                       target's segment; ``reference: track`` is the same course error against
                       the direction of the segment *nearest to the vehicle* (where the
                       cross-track error is measured): it does not ask for the next leg's
                       course as soon as the virtual target has turned a corner, R_la ahead
``progress``           ``max(0, 1 - v_g . D / V)`` [-]: the shortfall of the ground speed made
                       good along ``D`` below the airspeed, per step; ``D`` the unit direction
                       of the target's segment (``reference: path``, the along-track ground
                       speed) or the unit line of sight to the virtual target
                       (``reference: target``: progress towards the target, which also
                       penalises running along the polyline away from a target that waits);
                       zero once the vehicle makes good airspeed, ``1`` with no headway
``pursuit_effort``     eq. 12: ``(1/t_go) (k V / t_go * wrap(sigma - psi))^2``, ``t_go = R_la / V``
``control_effort``     ``a^2`` [(m/s^2)^2]
``keep_out``           ``penalty`` for every step spent inside any circular zone ``(x, y, r)``

and ``terminal_weight`` multiplies the stage cost of the last rollout state (phi of eq. 5).

One term prices a whole rollout rather than its steps: ``cost_to_go`` (not in the paper)
adds ``w N max(max_t d_t, J(x_N))``, ``d_t`` the path distance of step ``t`` (up to the completing
step), ``J`` the minimax cost-to-go of the path in the wind estimate
(:mod:`~mppi_guidance_ros.core.cost_to_go`: the least largest path distance still to come, plus a
small charge per metre flown to the end) at the rollout's last state (zero once the rollout has
completed the mission). It prices the peak of the mission, which the goal measures and a sum of stage costs
does not, and it sees past the horizon: the swing-out before a sharp corner in a tail wind.
``{cost_to_go: {weight: w, cell: 0.5, heading_cell: 15, ...}}`` (the grid's settings:
:class:`~mppi_guidance_ros.core.cost_to_go.CostToGoSettings`); until a grid for the
current path is ready the term prices the rollout's peak alone (``J = 0``, ``MPPI.cost_to_go``).

``completion`` says what a rollout costs once it completes the task inside the horizon (the
virtual target on the final waypoint and the vehicle within R_la of it): ``stop`` (the paper's
presets and ``weights``) ends its costs there, as the truth loop ends the run; ``hold`` (the
``robust`` and ``wind_track`` presets) charges the completing step's stage cost for every remaining step (the
final state absorbing), so a rollout that reaches the R_la circle sideways, off the line or
heading away pays for the state it stops in, and the quickest entry no longer wins by
zeroing the rest of its horizon (docs/RESULTS.md, "End of the mission").

Presets: ``pursuit`` (eq. 12) = ``{pursuit_effort: 1}``; ``complex`` (eq. 13) =
``{path_distance: 1, target_distance: 0.1, heading_error: {weight: 1, reference: path, form: abs}}``
(both exactly the paper's); ``robust`` (not in the paper) = :data:`ROBUST_PRESET`, the cost terms of
the controller the node ships (:data:`~mppi_guidance_ros.core.settings.ROBUST_COST`; a scenario run
with it also takes the shipped sampling settings, ``ROBUST_MPPI``): eq. 13 with the heading error
referenced to the *course* along the nearest segment (``track``), the progress shortfall along the
path and the cost-to-go term, so that holding the track in a cross wind (a crab angle of
``asin(w / V)``, 64 deg at 0.9 V) costs nothing and loitering does; ``wind_track`` the same stage
terms with the progress towards the target at weight 2 and no cost-to-go term (the stage costs
tuned alone, a study preset).

Heading reference of eq. 13: the **path direction** of the segment that carries the
virtual target. The paper explains its section 4.2 result by "the drastic change in
path angle" at a corner (the LOS angle changes smoothly there; the path angle jumps
when the target switches segment), and its section 4.3 result by the gap between
heading and flight-path angle in wind while "the flight path angle follows the path"
- both only make sense with the path direction as the reference. The heading is the
air-relative heading psi of eq. 3, not the course.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .backend import get_array_module
from .validation import ConfigError, check_keys, choice, non_negative, number
from .cost_to_go import CostToGoSettings
from .dynamics import wrap_angle
from .path import PathArrays, nearest_segment
from .settings import (COMPLETIONS, COST_PRESET_TERMS, COST_PRESETS, HEADING_FORMS, HEADING_REFERENCES,  # noqa: F401
                       PROGRESS_REFERENCES, ROBUST_COST)

# The presets not in the paper, as the weights of the ``weights`` form (core/settings.py: ``robust``, the
# shipped controller's cost terms; ``wind_track``, the stage costs tuned without the cost-to-go term).
ROBUST_PRESET = ROBUST_COST
PRESET_TERMS = COST_PRESET_TERMS
# The completion rule of each preset when the configuration names none (``completion`` above).
PRESET_COMPLETION = {"pursuit": "stop", "complex": "stop", "weights": "stop", "robust": "hold", "wind_track": "hold"}


@dataclass
class CostModel:
    """Weights and parameters of the stage cost. All weights >= 0."""

    path_distance: float = 0.0
    corridor: float = 0.0
    corridor_width: float = 1.0
    target_distance: float = 0.0
    heading_error: float = 0.0
    heading_reference: str = "path"
    heading_form: str = "abs"
    pursuit_effort: float = 0.0
    control_effort: float = 0.0
    command_rate: float = 0.0   # weight of (a_t - a_{t-1})^2, a_{-1} the command given last
    progress: float = 0.0
    progress_reference: str = "path"
    terminal_weight: float = 0.0
    completion: str = "stop"  # stop | hold: a rollout's costs after it completes the task (see above)
    keep_out_penalty: float = 0.0
    keep_out_zones: list = field(default_factory=list)  # [(x, y, r), ...]
    cost_to_go: float = 0.0  # weight of w N max(peak distance, J(x_N)) (see above)
    cost_to_go_settings: CostToGoSettings = field(default_factory=CostToGoSettings)
    # Parameters of the pursuit-effort term (eq. 12).
    airspeed: float = 1.0
    look_ahead: float = 1.0
    pursuit_gain: float = 1.0
    name: str = "weights"

    @property
    def t_go(self) -> float:
        return self.look_ahead / self.airspeed

    @property
    def pursuit_scale(self) -> float:
        """``k V / t_go``: the pursuit gain on the heading error [m/s^2/rad]."""
        return self.pursuit_gain * self.airspeed / self.t_go

    def term_names(self):
        return [n for n in ("path_distance", "corridor", "target_distance", "heading_error", "pursuit_effort",
                            "control_effort", "command_rate", "progress", "cost_to_go")
                if getattr(self, n) != 0.0] + (
            ["keep_out"] if self.keep_out_penalty and self.keep_out_zones else [])

    def features(self) -> frozenset:
        """What a backend must implement to evaluate this cost: the term names in use, with
        the heading error as ``heading_error:<reference>`` (``path``, ``los``, ``course`` or ``track``), the progress term as
        ``progress`` (path reference) or ``progress:target``, and
        ``terminal_weight`` when set. :class:`~mppi_guidance_ros.core.mppi.MPPI` compares this
        with a fused kernel's feature set and runs the array path when the kernel lacks one."""
        out = {("heading_error:" + self.heading_reference) if n == "heading_error" else
               ("progress:target" if n == "progress" and self.progress_reference == "target" else n)
               for n in self.term_names()}
        if self.terminal_weight:
            out.add("terminal_weight")
        if self.completion != "stop":
            out.add("completion:" + self.completion)
        return frozenset(out)

    def complete_mask(self, q, done, xp=np):
        """Stage costs ``q`` (N, ...) after the in-rollout completion rule, ``done`` (N, ...) the
        steps at which the task is complete: ``stop`` zeroes the completing step and all later
        ones; ``hold`` keeps the completing step's cost and repeats it for the later ones."""
        after = xp.cumsum(done, axis=0) > 0
        if self.completion == "stop":
            return q * ~after
        first = xp.argmax(done, axis=0)[None]  # the completing step (0 where never: masked off)
        held = xp.take_along_axis(q, first, axis=0)
        return xp.where(after, held, q)

    def describe(self) -> dict:
        d = {"cost": self.name}
        for n in ("path_distance", "target_distance", "pursuit_effort", "control_effort", "command_rate",
                  "terminal_weight"):
            if getattr(self, n):
                d[n] = getattr(self, n)
        if self.completion != PRESET_COMPLETION.get(self.name, "stop"):
            d["completion"] = self.completion
        if self.corridor:
            d["corridor"] = {"weight": self.corridor, "width": self.corridor_width}
        if self.heading_error:
            d["heading_error"] = {"weight": self.heading_error, "reference": self.heading_reference,
                                  "form": self.heading_form}
        if self.progress:
            d["progress"] = {"weight": self.progress, "reference": self.progress_reference}
        if self.cost_to_go:
            d["cost_to_go"] = {"weight": self.cost_to_go, **self.cost_to_go_settings.to_dict()}
        if self.keep_out_zones:
            d["keep_out"] = {"penalty": self.keep_out_penalty, "zones": [list(z) for z in self.keep_out_zones]}
        return d

    def stage(self, pa: PathArrays, px, py, psi, tx, ty, seg, accel, wind=(0.0, 0.0), lo=None, accel_prev=None):
        """Stage cost at states ``(px, py, psi)`` with target ``(tx, ty)`` on segment ``seg``.

        ``wind`` ``(w_x, w_y)`` [m/s] (scalars, the estimate held over the horizon) enters the
        course-referenced heading error and the progress term. ``lo``: the first segment of the
        nearest-leg window (:func:`~mppi_guidance_ros.core.path.window_start`; the rollouts'): the
        path distance, the corridor and the track heading measure against segments ``lo..seg``
        only; ``None``: against the whole path (a flight's score). ``accel`` is time-major where the
        command-rate term is on: it prices ``(a_t - a_{t-1})^2`` along axis 0, ``a_{-1}`` being
        ``accel_prev`` (the command given last: a number or a step's shape; ``None``: the first step
        unpriced). Any broadcastable shapes; NumPy or CuPy.
        """
        xp = get_array_module(px)
        cost = xp.zeros_like(px)
        los = None
        track = self.heading_error and self.heading_reference == "track"
        near = None
        if self.path_distance or self.corridor or track:
            d, near = nearest_segment(pa, px, py, index=track, lo=lo, hi=None if lo is None else seg)
            if self.path_distance:
                cost = cost + self.path_distance * d
            if self.corridor:
                out = xp.maximum(d - self.corridor_width, 0.0)
                cost = cost + self.corridor * (out * out)
        if self.target_distance:
            cost = cost + self.target_distance * xp.sqrt((tx - px) ** 2 + (ty - py) ** 2)
        if self.heading_error or self.pursuit_effort:
            los = xp.arctan2(ty - py, tx - px)
        vgx = vgy = None
        if (self.heading_error and self.heading_reference in ("course", "track")) or self.progress:
            wx, wy = wind[0], wind[1]                 # scalars, or arrays per flight (the batched engines)
            vgx = self.airspeed * xp.cos(psi) + wx   # eqs. 1-2: ground velocity
            vgy = self.airspeed * xp.sin(psi) + wy
        if self.heading_error:
            if self.heading_reference in ("course", "track"):
                err = wrap_angle(xp.arctan2(vgy, vgx) - pa.take(pa.heading, near if track else seg))
            else:
                ref = pa.take(pa.heading, seg) if self.heading_reference == "path" else los
                err = wrap_angle(psi - ref)
            cost = cost + self.heading_error * (xp.abs(err) if self.heading_form == "abs" else err * err)
        if self.pursuit_effort:
            u = self.pursuit_scale * wrap_angle(los - psi)
            cost = cost + (self.pursuit_effort / self.t_go) * u * u
        if self.control_effort:
            cost = cost + self.control_effort * accel * accel
        if self.command_rate:
            da = xp.empty_like(accel)
            da[1:] = accel[1:] - accel[:-1]
            da[0] = 0.0 if accel_prev is None else accel[0] - accel_prev
            cost = cost + self.command_rate * da * da
        if self.progress:
            if self.progress_reference == "target":
                dx, dy = tx - px, ty - py
                inv = 1.0 / xp.maximum(xp.sqrt(dx * dx + dy * dy), 1e-9)
                along = (vgx * dx + vgy * dy) * inv
            else:
                along = vgx * pa.take(pa.direction[:, 0], seg) + vgy * pa.take(pa.direction[:, 1], seg)
            cost = cost + self.progress * xp.maximum(1.0 - along / self.airspeed, 0.0)
        if self.keep_out_penalty:
            for zx, zy, zr in self.keep_out_zones:
                cost = cost + self.keep_out_penalty * (((px - zx) ** 2 + (py - zy) ** 2) < zr * zr)
        return cost


_WEIGHT_KEYS = {"path_distance", "corridor", "target_distance", "heading_error", "pursuit_effort",
                "control_effort", "command_rate", "progress", "terminal_weight", "keep_out", "cost_to_go"}


def cost_from_config(cfg, airspeed: float, look_ahead: float, pursuit_gain: float,
                     where: str = "cost") -> CostModel:
    """Build a :class:`CostModel` from ``{cost: pursuit|complex|robust|wind_track|weights, ...}``.

    ``gain`` in the mapping overrides ``pursuit_gain`` for the pursuit-effort term. ``robust`` and
    ``wind_track`` take the ``weights`` keys as overrides of their terms (:data:`PRESET_TERMS`, e.g.
    ``{cost: robust, progress: 2}``: a number is the term's weight, a mapping is merged into the
    preset's, so the preset's reference and form stay unless named); ``pursuit`` and ``complex`` take
    none (they are the paper's).
    """
    if isinstance(cfg, str):
        cfg = {"cost": cfg}
    if not isinstance(cfg, dict):
        raise ConfigError(f"{where}: expected a mapping like {{cost: pursuit}}, got {cfg!r}")
    kind = choice(cfg.get("cost", "weights"), COST_PRESETS, f"{where}.cost")
    common = {"gain", "terminal_weight", "completion"}
    gain = cfg.get("gain", pursuit_gain)
    gain = number(gain, f"{where}.gain")
    if not (gain > 0 and math.isfinite(gain)):
        raise ConfigError(f"{where}.gain: must be > 0, got {gain!r}")
    base = dict(airspeed=airspeed, look_ahead=look_ahead, pursuit_gain=gain, name=kind)
    term = non_negative(cfg.get("terminal_weight", 0.0), f"{where}.terminal_weight")
    base["completion"] = choice(cfg.get("completion", PRESET_COMPLETION[kind]), COMPLETIONS, f"{where}.completion")
    if kind == "pursuit":
        check_keys(cfg, {"cost"} | common, where)
        return CostModel(pursuit_effort=1.0, terminal_weight=term, **base)
    if kind == "complex":
        check_keys(cfg, {"cost"} | common, where)
        return CostModel(path_distance=1.0, target_distance=0.1, heading_error=1.0,
                         heading_reference="path", heading_form="abs", terminal_weight=term, **base)
    check_keys(cfg, {"cost"} | common | _WEIGHT_KEYS, where)
    if kind in PRESET_TERMS:
        preset = PRESET_TERMS[kind]
        over = {k: v for k, v in cfg.items() if k in _WEIGHT_KEYS}
        for key in ("heading_error", "progress", "corridor", "cost_to_go"):
            base_term = preset.get(key)
            if isinstance(base_term, dict) and isinstance(over.get(key), dict):
                over[key] = {**base_term, **over[key]}
            elif isinstance(base_term, dict) and key in over and not isinstance(over[key], dict):
                # a number is the term's weight: the preset's reference and form stay (``progress: 1``
                # must not silently measure progress along the path instead of towards the target)
                over[key] = {**base_term, "weight": over[key]}
        cfg = {**cfg, **preset, **over}
    kw = {}
    for n in ("path_distance", "target_distance", "pursuit_effort", "control_effort", "command_rate"):
        kw[n] = non_negative(cfg.get(n, 0.0), f"{where}.{n}")
    he = cfg.get("heading_error", 0.0)
    if isinstance(he, dict):
        check_keys(he, {"weight", "reference", "form"}, f"{where}.heading_error")
        kw["heading_error"] = non_negative(he.get("weight", 1.0), f"{where}.heading_error.weight")
        kw["heading_reference"] = choice(he.get("reference", "path"), HEADING_REFERENCES,
                                         f"{where}.heading_error.reference")
        kw["heading_form"] = choice(he.get("form", "abs"), HEADING_FORMS, f"{where}.heading_error.form")
    else:
        kw["heading_error"] = non_negative(he, f"{where}.heading_error")
    co = cfg.get("corridor", 0.0)
    if isinstance(co, dict):
        check_keys(co, {"weight", "width"}, f"{where}.corridor")
        kw["corridor"] = non_negative(co.get("weight", 1.0), f"{where}.corridor.weight")
        kw["corridor_width"] = non_negative(co.get("width", 1.0), f"{where}.corridor.width")
    else:
        kw["corridor"] = non_negative(co, f"{where}.corridor")
    pr = cfg.get("progress", 0.0)
    if isinstance(pr, dict):
        check_keys(pr, {"weight", "reference"}, f"{where}.progress")
        kw["progress"] = non_negative(pr.get("weight", 1.0), f"{where}.progress.weight")
        kw["progress_reference"] = choice(pr.get("reference", "path"), PROGRESS_REFERENCES,
                                          f"{where}.progress.reference")
    else:
        kw["progress"] = non_negative(pr, f"{where}.progress")
    ctg = cfg.get("cost_to_go", 0.0)
    if isinstance(ctg, dict):
        kw["cost_to_go"] = non_negative(ctg.get("weight", 1.0), f"{where}.cost_to_go.weight")
        kw["cost_to_go_settings"] = CostToGoSettings.from_dict(ctg, f"{where}.cost_to_go")
    else:
        kw["cost_to_go"] = non_negative(ctg, f"{where}.cost_to_go")
    ko = cfg.get("keep_out")
    if ko is not None:
        if not isinstance(ko, dict):
            raise ConfigError(f"{where}.keep_out: expected {{penalty, zones}}, got {ko!r}")
        check_keys(ko, {"penalty", "zones"}, f"{where}.keep_out")
        kw["keep_out_penalty"] = non_negative(ko.get("penalty", 1e4), f"{where}.keep_out.penalty")
        zones = ko.get("zones", [])
        if not isinstance(zones, list):
            raise ConfigError(f"{where}.keep_out.zones: expected a list of [x, y, radius], got {zones!r}")
        parsed = []
        for i, z in enumerate(zones):
            zw = f"{where}.keep_out.zones[{i}]"
            if not isinstance(z, (list, tuple)) or len(z) != 3:
                raise ConfigError(f"{zw}: expected [x, y, radius], got {z!r}")
            zx, zy, zr = (number(v, zw) for v in z)
            if not all(math.isfinite(v) for v in (zx, zy, zr)) or zr <= 0:
                raise ConfigError(f"{zw}: expected finite [x, y, radius > 0], got {z!r}")
            parsed.append((zx, zy, zr))
        kw["keep_out_zones"] = parsed
    model = CostModel(terminal_weight=term, **kw, **base)
    if not model.term_names():
        raise ConfigError(f"{where}: all weights are zero; give at least one term a positive weight")
    return model


def score_sum(costs) -> float:
    """Sum of per-step costs, as in the paper's Tables 2, 4 and 6."""
    return float(np.sum(costs))
