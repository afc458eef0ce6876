"""Declared parameters and their validation: ``ParamSpec`` (unit, range, choices), ``check_value``, ``ParameterSet``."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter


class ParameterError(ValueError):
    """A parameter value a node refuses; the message names the parameter and the value."""


@dataclass
class ParamSpec:
    """A declared parameter: default, unit, limits, and the checks run on every change.

    ``lo``/``hi`` become a ``FloatingPointRange``/``IntegerRange`` (checked by rclpy, and
    by :func:`check_value` for arrays); ``choices`` restricts strings; ``length`` fixes
    the length of an array (``-k`` means a non-empty multiple of ``k``); ``read_only``
    marks structural sizes that cannot change after start.
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    length: int | None = None
    read_only: bool = False
    ptype: Any = None  # a Parameter.Type; inferred from ``default`` when None
    pattern: str | None = None  # strings: a regular expression the whole value must match
    pattern_help: str = ""      # what the pattern means, for the error message
    check: Callable[[Any], str | None] | None = None  # extra rule: why a value is refused, or None

    def type_(self):
        if self.ptype is not None:
            return self.ptype
        d = self.default
        if isinstance(d, bool):
            return Parameter.Type.BOOL
        if isinstance(d, int):
            return Parameter.Type.INTEGER
        if isinstance(d, float):
            return Parameter.Type.DOUBLE
        if isinstance(d, str):
            return Parameter.Type.STRING
        if isinstance(d, (list, tuple)):
            if d and all(isinstance(v, int) and not isinstance(v, bool) for v in d):
                return Parameter.Type.INTEGER_ARRAY
            if d and all(isinstance(v, str) for v in d):
                return Parameter.Type.STRING_ARRAY
            return Parameter.Type.DOUBLE_ARRAY
        raise TypeError(f"{self.name}: unsupported default {d!r}")

    def descriptor(self) -> ParameterDescriptor:
        desc = self.description + (f" [{self.unit}]" if self.unit else "")
        constraints = []
        if self.choices:
            constraints.append("one of: " + ", ".join(self.choices))
        if self.pattern:
            constraints.append(self.pattern_help or f"matches {self.pattern}")
        if self.length is not None:
            constraints.append(f"length {self.length}" if self.length > 0
                               else f"non-empty, length a multiple of {-self.length}")
        d = ParameterDescriptor(name=self.name, type=self.type_().value, description=desc,
                                additional_constraints="; ".join(constraints), read_only=self.read_only)
        t = self.type_()
        if t == Parameter.Type.DOUBLE and self.lo is not None:
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi),
                                                         step=0.0)]
        elif t == Parameter.Type.INTEGER and self.lo is not None:
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        if self.lo is not None and t in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY):
            d.additional_constraints = "; ".join(constraints + [f"each in [{self.lo}, {self.hi}]"])
        return d


def check_value(spec: ParamSpec, value) -> str | None:
    """Why ``value`` is not acceptable for ``spec`` (or ``None``). rclpy already checks type,
    scalar ranges and read-only; this adds finiteness, choices, array lengths and ranges."""
    n = spec.name
    t = spec.type_()
    if t == Parameter.Type.DOUBLE:
        if not math.isfinite(value):
            return f"{n}: must be finite, got {value!r}"
        if spec.lo is not None and not spec.lo <= value <= spec.hi:
            return f"{n}: {value!r} is outside [{spec.lo}, {spec.hi}]"
    elif t == Parameter.Type.INTEGER:
        if spec.lo is not None and not spec.lo <= value <= spec.hi:
            return f"{n}: {value!r} is outside [{spec.lo}, {spec.hi}]"
    elif t == Parameter.Type.STRING:
        if spec.choices and value not in spec.choices:
            return f"{n}: unknown value {value!r} (expected one of {', '.join(spec.choices)})"
        if spec.pattern and not re.fullmatch(spec.pattern, value):
            return f"{n}: {value!r} is not {spec.pattern_help or 'a match of ' + spec.pattern}"
    elif t in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY):
        value = list(value if value is not None else [])
        if spec.length is not None:
            if spec.length > 0 and len(value) != spec.length:
                return f"{n}: expected {spec.length} values, got {len(value)}"
            if spec.length < 0 and (not value or len(value) % -spec.length):
                return f"{n}: expected a non-empty list whose length is a multiple of {-spec.length}, " \
                       f"got {len(value)} values"
        for i, v in enumerate(value):
            if not math.isfinite(v):
                return f"{n}[{i}]: must be finite, got {v!r}"
            if spec.lo is not None and not spec.lo <= v <= spec.hi:
                return f"{n}[{i}]: {v!r} is outside [{spec.lo}, {spec.hi}]"
    if spec.check is not None:
        why = spec.check(value)
        if why:
            return f"{n}: {value!r} {why}"
    return None


FRAME_PATTERN = r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*"


def frame_spec(name: str, default: str, description: str, read_only: bool = False) -> ParamSpec:
    """A tf frame name: non-empty, letters, digits, ``_`` and inner ``/`` (REP 103/105 style)."""
    return ParamSpec(name, default, description, "", read_only=read_only, pattern=FRAME_PATTERN,
                     pattern_help="a frame name (letters, digits, '_', inner '/'; not empty)")


def timeout_specs(use_wind: bool) -> list[ParamSpec]:
    """Staleness and stamp-sanity parameters of the guidance inputs (both controllers)."""
    specs = [
        ParamSpec("odom_timeout", 0.5, "no odometry for this long (node clock): command zero, diagnostics ERROR, "
                  "until fresh odometry arrives", "s", 1e-3, 3600.0),
        ParamSpec("max_stamp_jump", 10.0, "reject an input stamped this far ahead of the last accepted one or of "
                  "the node clock", "s", 1e-3, 1e7),
    ]
    if use_wind:
        specs += [
            ParamSpec("wind_timeout", 0.2, "stop waiting for wind/estimate once poses spanning this long (stamp "
                      "time) came without it; then fly on the fallback", "s", 1e-3, 3600.0),
            ParamSpec("wind_hold_time", 1.0, "fallback: reuse the last estimate while it is younger than this "
                      "(stamp time), then assume no wind", "s", 0.0, 3600.0),
        ]
    return specs


def _plain(value):
    """rclpy hands arrays as array.array; the core wants lists."""
    if value is None:
        return None
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


_ARRAYS = (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY)


def _is_dynamic(spec: ParamSpec) -> bool:
    """An array parameter whose default is empty: declared with ``dynamic_typing``.

    rclpy cannot declare a statically typed array with an empty value (``[]`` infers
    BYTE_ARRAY), and a typed declaration *without* a value leaves the parameter
    uninitialized, which makes every batched ``get_parameters`` (``ros2 param dump``, ``get``)
    answer nothing. ``[]`` also arrives untyped from ``-p``/``ros2 param set`` (NOT_SET or
    BOOL_ARRAY), so a statically typed parameter could never be cleared. Dynamic typing with
    :func:`_array_value` normalising the value (numbers of the spec's type; any empty array is
    ``[]``) fixes both.
    """
    return spec.type_() in _ARRAYS and isinstance(spec.default, (list, tuple)) and not spec.default


def _array_value(spec: ParamSpec, p: Parameter):
    """``(value, None)``: the list of a dynamic array parameter in the spec's element type, or
    ``(None, reason)`` when the value is not a list of numbers."""
    v = _plain(p.value)
    if p.type_ == Parameter.Type.NOT_SET or (isinstance(v, list) and not v):
        return [], None
    if p.type_ in _ARRAYS:
        if spec.type_() == Parameter.Type.INTEGER_ARRAY:
            if p.type_ != Parameter.Type.INTEGER_ARRAY:
                return None, f"{spec.name}: expected a list of integers, got {v!r}"
            return [int(x) for x in v], None
        return [float(x) for x in v], None
    return None, f"{spec.name}: expected a list of numbers (e.g. [] or [1.0, 2.0, 3.0]), got {p.type_.name} {v!r}"


# The subscriptions whose QoS a ``qos_overrides.<topic>.subscription.<policy>`` parameter may set (rclpy's
# QoSOverridingOptions: history, depth, reliability): the odometry, which a best-effort driver (a PX4 bridge,
# most sensor drivers) publishes. Every other topic's QoS is part of the node's contract (docs/NODES.md, QoS).
QOS_OVERRIDE_TOPICS = ("odom",)
QOS_OVERRIDE_POLICIES = ("history", "depth", "reliability")


def qos_override_error(node) -> str | None:
    """Why the node refuses to start with its ``qos_overrides.*`` parameters (or ``None``): an override of a
    topic or policy other than those of :data:`QOS_OVERRIDE_TOPICS` / :data:`QOS_OVERRIDE_POLICIES` (rclpy would
    ignore it silently), named with its value."""
    names = sorted(n for n in getattr(node, "_parameter_overrides", {}) if n.startswith("qos_overrides."))
    allowed = set()
    for topic in QOS_OVERRIDE_TOPICS:
        full = node.resolve_topic_name(topic)
        allowed |= {f"qos_overrides.{full}.subscription.{p}" for p in QOS_OVERRIDE_POLICIES}
    bad = [n for n in names if n not in allowed]
    if not bad:
        return None
    v = _plain(node._parameter_overrides[bad[0]].value)
    more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
    ok = ", ".join(sorted(allowed))
    return (f"{bad[0]}={v!r}{more}: not a QoS override this node offers; it takes {ok} (docs/NODES.md, QoS); "
            "the other topics' QoS are fixed")


class ParameterSet:
    """Declares a node's parameters and guards every later change.

    ``apply(values, changed)`` is the node's function that builds core objects from the
    full value dict (raising :class:`ConfigError`/``ValueError`` for inconsistent sets) and
    swaps them in; it runs once at start (an error there makes the node refuse to start,
    naming the parameter) and on every accepted ``set_parameters`` (an error rejects the
    whole change with the reason, and the node keeps its old values and objects).
    """

    def __init__(self, node, specs: list[ParamSpec], apply: Callable[[dict, set], None]):
        self.node = node
        self.specs = {s.name: s for s in specs}
        self._apply = apply
        self.values = {}
        err = qos_override_error(node)
        if err:
            raise ParameterError(err)
        normalise = []
        for s in specs:
            if _is_dynamic(s):
                d = s.descriptor()
                d.dynamic_typing = True
                p = node.declare_parameter(s.name, list(s.default), d)
                v, err = _array_value(s, p)
                if err is None and p.type_ != s.type_():
                    normalise.append(Parameter(s.name, s.type_(), v))  # [] as the spec's type, not BYTE_ARRAY
            else:
                p = node.declare_parameter(s.name, s.default, s.descriptor())
                v = _plain(p.value)
            err = err if _is_dynamic(s) else None
            err = err or check_value(s, v)
            if err:
                raise ParameterError(err)
            self.values[s.name] = v
        if normalise:
            node.set_parameters(normalise)
        self._apply(dict(self.values), set(self.values))
        self.rejected = 0
        node.add_on_set_parameters_callback(self._on_set)

    def __getitem__(self, name):
        return self.values[name]

    def _on_set(self, params) -> SetParametersResult:
        new = dict(self.values)
        changed = set()
        for p in params:
            if p.name not in self.specs:
                continue  # use_sim_time and the like: rclpy handles them
            spec = self.specs[p.name]
            if spec.read_only:
                return self._reject(f"{p.name}: read-only (structural), fixed at start")
            if _is_dynamic(spec):
                if p.type_ == Parameter.Type.NOT_SET:
                    return self._reject(f"{p.name}: cannot be deleted; set [] to clear it")
                v, err = _array_value(spec, p)
                if err:
                    return self._reject(err)
            else:
                v = _plain(p.value)
            err = check_value(spec, v)
            if err:
                return self._reject(err)
            new[p.name] = v
            changed.add(p.name)
        if not changed:
            return SetParametersResult(successful=True)
        try:
            self._apply(new, changed)
        except (ValueError, TypeError) as exc:  # ConfigError is a ValueError
            return self._reject(str(exc))
        self.values = new
        return SetParametersResult(successful=True)

    def _reject(self, reason: str) -> SetParametersResult:
        self.rejected += 1
        self.node.get_logger().warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=False, reason=reason)
