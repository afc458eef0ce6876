"""Helpers shared by the nodes: frames, QoS, stamps, yaw <-> quaternion, declared and
validated parameters, input synchronisation by stamp, diagnostics counters, and the
``main()`` idiom.

Nothing here does guidance math; it only converts and checks.
"""

from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

MAP_FRAME = "map"            # REP 105: world-fixed ENU frame
BASE_FRAME = "base_link"     # REP 103: body frame, x forward, y left, z up

# Streams of the closed loop: reliable, so lockstep never loses a step; the depth (1 s at 100 Hz)
# lets an observer outside the loop (a recorder, a logger) lag behind without losing messages.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Subscriptions of a recorder: deeper still (it is not in the lockstep handshake).
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Latched state (path, completion): late joiners get the last message.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /clock: rclpy's TimeSource subscribes best-effort depth 1; a reliable publisher matches it.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)

NS_PER_S = 1_000_000_000


# --------------------------------------------------------------------------- conversions
def yaw_to_quaternion(yaw: float) -> tuple[float, float]:
    """``(z, w)`` of the unit quaternion of a rotation by ``yaw`` [rad] about +z (x = y = 0).

    Exactly invertible: starting from the rounded ``(sin(yaw/2), cos(yaw/2))``, ``z`` and
    ``w`` are nudged by at most 4 ulps each (the norm stays 1 within 3e-16) until
    :func:`quaternion_to_yaw` gives ``yaw`` back bit for bit. So the heading crosses a
    topic without rounding, and the ROS engine reproduces the core engine's trajectory
    exactly (the closed loop amplifies even 1e-16 rad). Any other reader just sees a
    valid unit quaternion.
    """
    h = 0.5 * yaw
    z0, w0 = math.sin(h), math.cos(h)
    if 2.0 * math.atan2(z0, w0) == yaw:
        return z0, w0
    zs, ws = [z0], [w0]
    a = b = z0
    c = d = w0
    for _ in range(4):
        a, b = math.nextafter(a, -math.inf), math.nextafter(b, math.inf)
        c, d = math.nextafter(c, -math.inf), math.nextafter(d, math.inf)
        zs += (a, b)
        ws += (c, d)
    for z in zs:
        for w in ws:
            if 2.0 * math.atan2(z, w) == yaw:
                return z, w
    return z0, w0


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] in [-pi, pi] of a quaternion (the rotation about +z of its ZYX Euler angles).

    For a pure yaw rotation (``x = y = 0``) this is ``2 atan2(z, w)``, the exact inverse of
    :func:`yaw_to_quaternion`.
    """
    if x == 0.0 and y == 0.0:
        yaw = 2.0 * math.atan2(z, w)
        return yaw if -math.pi <= yaw <= math.pi else math.remainder(yaw, 2.0 * math.pi)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_error(q) -> str | None:
    """Why a ``geometry_msgs/Quaternion`` is unusable (non-finite or not unit), else ``None``."""
    x, y, z, w = q.x, q.y, q.z, q.w
    n2 = x * x + y * y + z * z + w * w
    if not math.isfinite(n2):
        return f"orientation: non-finite quaternion ({x}, {y}, {z}, {w})"
    if abs(n2 - 1.0) > 1e-3:
        return f"orientation: quaternion norm {math.sqrt(n2):.6g} is not 1"
    return None


def stamp_ns(stamp) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    """Write integer nanoseconds into a ``builtin_interfaces/Time`` in place."""
    stamp.sec, stamp.nanosec = divmod(int(ns), NS_PER_S)


def ns_to_s(ns: int) -> float:
    """Nanoseconds -> seconds (correctly rounded)."""
    return ns / 1e9


def s_to_ns(t: float) -> int:
    return int(round(t * 1e9))


# --------------------------------------------------------------------------- node base
class GuidanceNode(Node):
    """Base of our nodes: endpoints without rclpy's default QoS-event handlers, and a
    periodic QoS compatibility check instead.

    rclpy attaches two event handlers (incompatible QoS, incompatible type) to every
    publisher and subscription by default; a SingleThreadedExecutor rebuilds its wait set
    with all of them on every wake-up, which made a lockstep step ~1.7x slower. Our
    endpoints are created without them, and every ``qos_check_period`` seconds (steady
    clock) the node compares each subscription with the publishers on the graph and warns
    once, naming the topic and the offending publisher, when they cannot match (a
    best-effort publisher for a reliable subscription, a volatile one for a
    transient-local subscription) - the case that silently starves a node of data.
    """

    qos_check_period = 2.0  # [s]
    watchdog_period = 0.05  # [s, steady] staleness checks and the diagnostics fallback
    diagnostics_fallback = 1.0  # [s, steady] shortest gap before the watchdog publishes diagnostics itself

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, **kwargs)
        self._qos_warned = set()
        self.counters = Counters(self)
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.qos_check_period, self._check_qos, clock=self._steady_clock)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._last_diag_ns = None      # stamp of the last data-driven diagnostics
        self._last_diag_wall = time.monotonic()
        self._diag_counts = {}         # counters at the last diagnostics (what is new since)
        self.create_timer(self.watchdog_period, self._on_watchdog_tick, clock=self._steady_clock)

    # -- diagnostics ---------------------------------------------------------
    def health(self) -> tuple[int, str, dict]:
        """``(level, message, values)`` of this node's /diagnostics status (nodes extend it)."""
        return DIAG_OK, "ok", {}

    def publish_diagnostics(self, stamp_ns_: int | None = None) -> None:
        """One /diagnostics status: the node's :meth:`health`, every counter (``count.*``), and
        WARN naming the counters of rejected or odd inputs that grew since the last one."""
        self._last_diag_wall = time.monotonic()
        if not self.diag_pub.get_subscription_count():
            self._diag_counts = dict(self.counters.counts)
            return
        level, message, values = self.health()
        grew = [k for k, v in sorted(self.counters.counts.items())
                if v != self._diag_counts.get(k, 0) and k not in Counters.INFO]
        self._diag_counts = dict(self.counters.counts)
        if grew and level < DIAG_WARN:
            level, message = DIAG_WARN, "inputs rejected or clamped: " + ", ".join(grew)
        elif grew:
            message += "; also " + ", ".join(grew)
        values = dict(values)
        values.update({f"count.{k}": c for k, c in sorted(self.counters.counts.items())})
        self.diag_pub.publish(diagnostic_array(self, stamp_ns_, [diagnostic_status(self, level, message, values)]))

    def maybe_diagnostics(self, ns: int) -> None:
        """Data-driven diagnostics: at most one per ``diagnostics_period`` of stamp time."""
        period = int(self.params["diagnostics_period"] * 1e9)
        if self._last_diag_ns is None or ns - self._last_diag_ns >= period or ns < self._last_diag_ns:
            self._last_diag_ns = ns
            self.publish_diagnostics(ns)

    def _on_watchdog_tick(self) -> None:
        params = getattr(self, "params", None)
        if params is None or not self.context.ok():
            return
        try:
            self.watchdog()
            # No diagnostics for a diagnostics_period (at least 1 s) of wall time (no data, or
            # only bad data): publish one from here, stamped with the node clock.
            if time.monotonic() - self._last_diag_wall >= max(params["diagnostics_period"],
                                                              self.diagnostics_fallback):
                self.publish_diagnostics(None)
        except Exception:  # noqa: BLE001
            if self.context.ok():
                raise
            # SIGINT shut the context down under this tick: not an error (exit code 0)

    def watchdog(self) -> None:
        """Called every ``watchdog_period`` (steady clock); nodes check staleness here."""

    def odom_input(self, msg, last_ns: int | None):
        """Validate an Odometry message (:func:`odom_error`, then :meth:`check_stamp` against
        ``last_ns``): ``(stamp ns, 'new' | 'repeat')``, or ``None`` when rejected (counted, warned)."""
        err = odom_error(msg, self.params["map_frame"])
        if err:
            self.counters.bump("odom_rejected", err + "; ignored")
            return None
        ns = stamp_ns(msg.header.stamp)
        verdict = self.check_stamp("odom", ns, last_ns)
        return None if verdict is None else (ns, verdict)

    def check_stamp(self, name: str, ns: int, last_ns: int | None, allow_old: bool = False) -> str | None:
        """:func:`stamp_verdict` of an input stamp against the last accepted one and the node
        clock (``max_stamp_jump``): ``new`` or ``repeat``; ``None`` for a stamp going backwards
        or jumping ahead, counted (``<name>_stamp_backwards`` / ``_ahead``) and warned."""
        jump = self.params["max_stamp_jump"]
        v = stamp_verdict(ns, last_ns, int(jump * 1e9), self.get_clock().now().nanoseconds)
        if v == "old":
            if allow_old:
                return v
            self.counters.bump(f"{name}_stamp_backwards", f"{name}: header.stamp {ns} ns is older than the last "
                               f"one {last_ns} ns; ignored")
            return None
        if v == "ahead":
            self.counters.bump(f"{name}_stamp_ahead", f"{name}: header.stamp {ns} ns jumps more than "
                               f"max_stamp_jump {jump} s ahead; ignored")
            return None
        return v

    def warn_unknown_parameters(self) -> None:
        """A params-file or ``-p`` name that no parameter has (a typo) is ignored by rclpy: say so."""
        known = set(self._parameters)
        for name in sorted(getattr(self, "_parameter_overrides", {})):
            if name not in known and not name.startswith("qos_overrides."):
                self.counters.bump("parameter_unknown")
                self.get_logger().warning(f"parameter {name!r} is not a parameter of this node; ignored "
                                          "(a typo in a params file?)")

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        kwargs.setdefault("event_callbacks", SubscriptionEventCallbacks(use_default_callbacks=False))
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        return super().create_publisher(msg_type, topic, qos_profile, **kwargs)

    def _check_qos(self) -> None:
        for sub in list(self.subscriptions):
            mine = sub.qos_profile
            try:
                infos = self.get_publishers_info_by_topic(sub.topic_name)
            except Exception:  # noqa: BLE001 - graph query during shutdown
                return
            for info in infos:
                why = qos_mismatch(mine, info.qos_profile)
                key = (sub.topic_name, info.node_namespace, info.node_name, why)
                if why and key not in self._qos_warned:
                    self._qos_warned.add(key)
                    counters = getattr(self, "counters", None)
                    if counters is not None:
                        counters.bump("qos_incompatible")
                    self.get_logger().warning(
                        f"{sub.topic_name}: publisher {info.node_namespace.rstrip('/')}/{info.node_name} "
                        f"offers {why}; this subscription gets nothing from it (QoS incompatible)")


def qos_mismatch(sub, pub) -> str | None:
    """Why a publisher's QoS cannot serve a subscription's, or ``None``."""
    if sub.reliability == ReliabilityPolicy.RELIABLE and pub.reliability == ReliabilityPolicy.BEST_EFFORT:
        return "best-effort reliability to a reliable subscription"
    if sub.durability == DurabilityPolicy.TRANSIENT_LOCAL and pub.durability == DurabilityPolicy.VOLATILE:
        return "volatile durability to a transient-local subscription"
    return None


# --------------------------------------------------------------------------- parameters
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


def stamp_verdict(ns: int, last_ns: int | None, max_jump_ns: int, now_ns: int = 0) -> str:
    """``new``, ``repeat`` (same stamp), ``old`` (before the last accepted one) or ``ahead``
    (more than ``max_jump_ns`` after the last accepted stamp, or after the node clock when
    that is running)."""
    if last_ns is not None:
        if ns == last_ns:
            return "repeat"
        if ns < last_ns:
            return "old"
        if ns - last_ns > max_jump_ns:
            return "ahead"
    if now_ns > 0 and ns - now_ns > max_jump_ns:
        return "ahead"
    return "new"


def _finite_fields(prefix: str, obj, names) -> str | None:
    for n in names:
        v = getattr(obj, n)
        if not math.isfinite(v):
            return f"{prefix}.{n}={v!r} is not finite"
    return None


MAX_POSITION = 1e7  # [m] |x|, |y| of any position we take (the waypoint range; far beyond any flight)


def _position_error(prefix: str, p) -> str | None:
    err = _finite_fields(prefix, p, ("x", "y"))
    if err:
        return err
    for n in ("x", "y"):
        v = getattr(p, n)
        if abs(v) > MAX_POSITION:
            return f"{prefix}.{n}={v!r} is beyond {MAX_POSITION:g} m"
    return None


def odom_error(msg, frame: str, where: str = "odom") -> str | None:
    """Why an Odometry message is unusable (frame, non-finite or absurd position, non-finite
    velocity, bad quaternion), or ``None``."""
    if msg.header.frame_id != frame:
        return f"{where}: header.frame_id {msg.header.frame_id!r} is not {frame!r}"
    err = _position_error(f"{where}: pose.pose.position", msg.pose.pose.position)
    if err:
        return err
    err = quaternion_error(msg.pose.pose.orientation)
    if err:
        return f"{where}: pose.pose.{err}"
    t = msg.twist.twist
    return (_finite_fields(f"{where}: twist.twist.linear", t.linear, ("x", "y", "z"))
            or _finite_fields(f"{where}: twist.twist.angular", t.angular, ("x", "y", "z")))


def xy_error(where: str, field: str, v, frame_id: str, frame: str, max_norm: float | None = None) -> str | None:
    """Why a stamped 2-D point/vector (``v.x, v.y``) is unusable, or ``None``."""
    if frame_id != frame:
        return f"{where}: header.frame_id {frame_id!r} is not {frame!r}"
    err = _finite_fields(f"{where}: {field}", v, ("x", "y")) if max_norm is not None else \
        _position_error(f"{where}: {field}", v)
    if err:
        return err
    if max_norm is not None and math.hypot(v.x, v.y) > max_norm:
        return f"{where}: |{field}| = {math.hypot(v.x, v.y):.6g} m/s is above {max_norm:.6g} m/s"
    return None


def _plain(value):
    """rclpy hands arrays as array.array; the core wants lists."""
    if value is None:
        return None
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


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
        for s in specs:
            default = s.default
            if isinstance(default, (list, tuple)) and not default:
                p = node.declare_parameter(s.name, s.type_(), s.descriptor())
            else:
                p = node.declare_parameter(s.name, default, s.descriptor())
            v = _plain(p.value)
            if v is None and s.type_() in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY):
                v = []
            err = check_value(s, v)
            if err:
                raise ParameterError(err)
            self.values[s.name] = v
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
            v = _plain(p.value)
            if v is None and spec.type_() in (Parameter.Type.DOUBLE_ARRAY, Parameter.Type.INTEGER_ARRAY):
                v = []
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


# --------------------------------------------------------------------------- inputs
class StampSync:
    """Pairs inputs by exact stamp: ``push(i, ns, value)`` returns the full list of values
    once every required input ``i`` has arrived for stamp ``ns`` (else ``None``).

    Older incomplete stamps are dropped when a newer stamp completes; at most ``keep``
    stamps are buffered.
    """

    def __init__(self, n: int, keep: int = 64):
        self.n = n
        self.keep = keep
        self._slots: dict[int, list] = {}
        self.dropped = 0

    def push(self, i: int, ns: int, value):
        slot = self._slots.get(ns)
        if slot is None:
            if len(self._slots) >= self.keep:
                self._slots.pop(min(self._slots))
                self.dropped += 1
            slot = self._slots[ns] = [None] * self.n
        slot[i] = value
        for v in slot:
            if v is None:
                return None
        for k in [k for k in self._slots if k <= ns]:
            if k != ns:
                self.dropped += 1
            del self._slots[k]
        return slot

    def peek(self, ns: int):
        """The (partial) slot of stamp ``ns`` or ``None``."""
        return self._slots.get(ns)

    def take(self, ns: int):
        """Remove and return the slot of ``ns`` (older slots are dropped)."""
        slot = self._slots.pop(ns)
        for k in [k for k in self._slots if k < ns]:
            self.dropped += 1
            del self._slots[k]
        return slot

    def pending(self):
        """Buffered stamps (oldest first) and their partial slots."""
        return sorted(self._slots.items())

    def clear(self):
        self._slots.clear()


class Counters:
    """Named counters of rejected/odd inputs, with a warning naming field and value that is
    throttled per counter (``throttle_s``, steady time): one noisy input cannot hide another."""

    # Counters of normal events (they do not turn /diagnostics to WARN).
    INFO = frozenset({"waiting_for_path", "waiting_for_first_command", "cmd_other_step", "odom_recovered",
                      "wind_recovered", "path_received"})

    def __init__(self, node, throttle_s: float = 2.0):
        self.node = node
        self.throttle_s = throttle_s
        self.counts: dict[str, int] = {}
        self._last_warn: dict[str, float] = {}

    def bump(self, key: str, message: str | None = None, level: str = "warning") -> None:
        n = self.counts[key] = self.counts.get(key, 0) + 1
        if message:
            now = time.monotonic()
            last = self._last_warn.get(key)
            if last is None or now - last >= self.throttle_s:
                self._last_warn[key] = now
                getattr(self.node.get_logger(), level)(f"{message} (x{n})")

    def key_values(self) -> list[KeyValue]:
        return [KeyValue(key=f"count.{k}", value=str(v)) for k, v in sorted(self.counts.items())]


def diagnostic_array(node, stamp_source_ns: int | None, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    arr = DiagnosticArray()
    if stamp_source_ns is None:
        arr.header.stamp = node.get_clock().now().to_msg()
    else:
        set_stamp(arr.header.stamp, stamp_source_ns)
    arr.status = statuses
    return arr


def diagnostic_status(node, level: int, message: str, values: dict) -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = bytes([level]) if isinstance(level, int) else level
    st.name = f"{node.get_fully_qualified_name()}"
    st.message = message
    st.hardware_id = node.get_namespace()
    st.values = [KeyValue(key=k, value=(f"{v:.6g}" if isinstance(v, float) else str(v)))
                 for k, v in values.items()]
    return st


DIAG_OK = 0     # DiagnosticStatus.OK (as an int: levels compare)
DIAG_WARN = 1   # DiagnosticStatus.WARN
DIAG_ERROR = 2  # DiagnosticStatus.ERROR


# --------------------------------------------------------------------------- main()
def run_node(node_cls, args=None) -> int:
    """The ros2/examples ``main()`` idiom on a ``SingleThreadedExecutor``.

    Returns the process exit code: 0 after SIGINT / external shutdown, 1 when the node
    refuses to start (bad parameter, unusable device); the reason goes to the log.
    """
    name = getattr(node_cls, "NODE_NAME", node_cls.__name__)
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - unparsable --ros-args (e.g. '-p name:=' without a value)
        print(f"[FATAL] {name}: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return 1
    node = None
    executor = SingleThreadedExecutor()
    rc = 0
    try:
        node = node_cls()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # refuse to start / fatal: say why, exit non-zero
        rclpy.logging.get_logger(name).fatal(f"{name}: {type(exc).__name__}: {exc}")
        rc = 1
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def main_for(node_cls) -> Callable:
    def main(args=None):
        sys.exit(run_node(node_cls, args))
    return main


# --------------------------------------------------------------------------- controllers
class GuidanceInputs:
    """Validated, stamp-synchronised inputs of a guidance node (odom, virtual_target and,
    optionally, wind/estimate), and the command output.

    A command for the pose stamped t is published (stamped t) only once the target and,
    if used, the wind estimate stamped t have arrived as well: the controller always uses
    the target and estimate of the same step as the pose. A repeated stamp republishes the
    last command; an older stamp is ignored (and counted); a stamp more than
    ``max_stamp_jump`` ahead is rejected. After ``guidance/complete`` nothing is published
    until it is cleared. ``on_inputs(ns, pose, target, wind) -> accel | None`` is the node's
    call into the core.

    Staleness (issue 5):

    * odometry: :meth:`watchdog` (steady-clock poll) measures the time since the last
      accepted odometry on the *node* clock (sim time under ``use_sim_time``, so a lockstep
      run, whose clock only moves with the odometry, never goes stale). Past
      ``odom_timeout`` the node commands zero (a zero command stamped with the node clock
      on every poll), diagnostics go ERROR, until fresh odometry arrives; ``on_recover``
      is then called (the MPPI controller cold-starts).
    * wind estimate: decided in stamp time, so lockstep stays deterministic. The node waits
      for the estimate of a pose's stamp, unless poses spanning ``wind_timeout`` came
      without any estimate: then it flies on, with the last estimate while it is younger
      than ``wind_hold_time``, then with no wind, and says so, until an estimate arrives.
    """

    def __init__(self, node, on_inputs, use_wind: bool, map_frame: str, base_frame: str,
                 max_wind: Callable[[], float], on_recover: Callable[[], None] | None = None):
        from geometry_msgs.msg import AccelStamped, PointStamped, Vector3Stamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from std_msgs.msg import Bool  # noqa: PLC0415

        self.node = node
        self.params = node.params
        self.on_inputs = on_inputs
        self.on_recover = on_recover
        self.use_wind = use_wind
        self.map_frame = map_frame
        self.max_wind = max_wind
        self.counters = node.counters
        self.sync = StampSync(3 if use_wind else 2)
        self.complete = False
        self.last_ns = None          # stamp of the last published command
        self.last_input_ns = [None, None, None]  # newest accepted stamp per input
        self.last_rx_ns = [None, None, None]     # node-clock time of the newest accepted message per input
        self.odom_stale = False
        self.wind_stale = False
        self._last_wind = None       # value of the newest accepted estimate
        self._first_unanswered = None  # first pose stamp after the newest estimate's
        self._wind_mode = None       # None | "hold" | "zero" while stale (for the log)
        self.pub = node.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self._cmd = AccelStamped()
        self._cmd.header.frame_id = base_frame
        self._zero = AccelStamped()
        self._zero.header.frame_id = base_frame
        node.create_subscription(Odometry, "odom", self._on_odom, STREAM_QOS)
        node.create_subscription(PointStamped, "virtual_target", self._on_target, STREAM_QOS)
        if use_wind:
            node.create_subscription(Vector3Stamped, "wind/estimate", self._on_wind, STREAM_QOS)
        node.create_subscription(Bool, "guidance/complete", self._on_complete, LATCHED_QOS)

    NAMES = ("odom", "virtual_target", "wind_estimate")

    # -- inputs --------------------------------------------------------------
    def _stamp_ok(self, i: int, stamp) -> int | None:
        """The stamp in ns if it may be used, else ``None`` (counted). A target or estimate
        older than the newest one may still pair with a pending pose (the sync matches by stamp)."""
        ns = stamp.sec * NS_PER_S + stamp.nanosec
        v = self.node.check_stamp(self.NAMES[i], ns, self.last_input_ns[i], allow_old=i > 0)
        return None if v is None else ns

    def _accept(self, i: int, ns: int) -> None:
        if self.last_input_ns[i] is None or ns > self.last_input_ns[i]:
            self.last_input_ns[i] = ns
        self.last_rx_ns[i] = self.node.get_clock().now().nanoseconds

    def _on_odom(self, msg) -> None:
        err = odom_error(msg, self.map_frame)
        if err:
            self.counters.bump("odom_rejected", err + "; ignored")
            return
        ns = self._stamp_ok(0, msg.header.stamp)
        if ns is None:
            return
        self._accept(0, ns)
        if self.odom_stale:
            self.odom_stale = False
            self.counters.bump("odom_recovered")
            self.node.get_logger().info("odom: fresh odometry again; commanding resumes")
            if self.on_recover is not None:
                self.on_recover()
        if self.use_wind and self._first_unanswered is None and (
                self.last_input_ns[2] is None or ns > self.last_input_ns[2]):
            self._first_unanswered = ns
        q = msg.pose.pose.orientation
        p = msg.pose.pose.position
        self._push(0, ns, (p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    def _on_target(self, msg) -> None:
        err = xy_error("virtual_target", "point", msg.point, msg.header.frame_id, self.map_frame)
        if err:
            self.counters.bump("target_rejected", err + "; ignored")
            return
        ns = self._stamp_ok(1, msg.header.stamp)
        if ns is None:
            return
        self._accept(1, ns)
        self._push(1, ns, (msg.point.x, msg.point.y))

    def _on_wind(self, msg) -> None:
        err = xy_error("wind/estimate", "vector", msg.vector, msg.header.frame_id, self.map_frame, self.max_wind())
        if err:
            self.counters.bump("wind_rejected", err + "; ignored")
            return
        ns = self._stamp_ok(2, msg.header.stamp)
        if ns is None:
            return
        self._accept(2, ns)
        value = (msg.vector.x, msg.vector.y)
        self._last_wind = value
        self._first_unanswered = None
        if self.wind_stale:
            self.wind_stale = False
            self._wind_mode = None
            self.counters.bump("wind_recovered")
            self.node.get_logger().info("wind/estimate: estimates arrive again; waiting for them")
        self._push(2, ns, value)

    def _on_complete(self, msg) -> None:
        was, self.complete = self.complete, bool(msg.data)
        if was and not self.complete:  # a new path after completion: start afresh
            self.sync.clear()
            self.last_ns = None

    def _push(self, i: int, ns: int, value) -> None:
        if self.last_ns is not None and ns <= self.last_ns:
            if ns == self.last_ns and i == 0:
                self.pub.publish(self._cmd)  # a republished state: same command again
            return
        got = self.sync.push(i, ns, value)
        if got is None and self.use_wind and i < 2:
            got = self._without_wind(ns)
        if got is not None:
            self.process(ns, got)

    def _without_wind(self, ns: int):
        """The inputs of stamp ``ns`` with the fallback wind, if the estimate is stale and the
        pose and target of ``ns`` are in; else ``None``."""
        slot = self.sync.peek(ns)
        if slot is None or slot[0] is None or slot[1] is None:
            return None
        if not self.wind_stale:
            f = self._first_unanswered
            if f is None or ns - f < int(self.params["wind_timeout"] * 1e9):
                return None
            self.wind_stale = True
        last_ns = self.last_input_ns[2]
        hold = last_ns is not None and ns - last_ns <= int(self.params["wind_hold_time"] * 1e9)
        mode = "hold" if hold else "zero"
        wind = self._last_wind if hold else (0.0, 0.0)
        self.counters.bump(f"wind_stale_{mode}")
        if mode != self._wind_mode:
            self._wind_mode = mode
            since = "ever" if last_ns is None else f"{(ns - last_ns) / 1e9:.3f} s"
            what = (f"reusing the last estimate ({wind[0]:.3f}, {wind[1]:.3f}) m/s" if hold
                    else "flying with no wind (0, 0)")
            self.node.get_logger().warning(f"wind/estimate: none for {since} (wind_timeout "
                                           f"{self.params['wind_timeout']} s): {what}")
        slot = self.sync.take(ns)
        slot[2] = wind
        return slot

    def process(self, ns: int, got) -> bool:
        """Compute and publish the command of stamp ``ns``; False when the node can't yet."""
        if self.complete:
            return True
        accel = self.on_inputs(ns, got[0], got[1], got[2] if self.use_wind else (0.0, 0.0))
        if accel is None:
            return False
        if not math.isfinite(accel):  # defence in depth: never command a non-finite value
            self.counters.bump("cmd_nonfinite", f"cmd/lateral_accel: computed {accel!r}; commanding zero",
                               level="error")
            accel = 0.0
        m = self._cmd
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, NS_PER_S)
        m.accel.linear.y = float(accel)
        self.pub.publish(m)
        self.last_ns = ns
        self.node.maybe_diagnostics(ns)
        return True

    # -- staleness -----------------------------------------------------------
    def watchdog(self) -> None:
        """Odometry staleness on the node clock (called from the node's steady poll)."""
        rx = self.last_rx_ns[0]
        if rx is None or self.complete:
            return
        now = self.node.get_clock().now().nanoseconds
        if rx == 0 and now > 0:
            # received before the clock ran (sim time, no /clock yet): count from now instead
            # of from time zero, or a node joining a run late would go stale at once
            self.last_rx_ns[0] = now
            return
        age = (now - rx) / 1e9
        if age <= self.params["odom_timeout"]:
            return
        if not self.odom_stale:
            self.odom_stale = True
            self.sync.clear()
            self.node.get_logger().error(f"odom: no odometry for {age:.3f} s (odom_timeout "
                                         f"{self.params['odom_timeout']} s): commanding zero until fresh "
                                         "odometry arrives")
        self.counters.bump("odom_stale")
        z = self._zero
        set_stamp(z.header.stamp, now)
        self.pub.publish(z)

    def health(self) -> tuple[int, str, dict]:
        values = self.ages()
        values["wind_mode"] = ("stale: " + (self._wind_mode or "?")) if self.wind_stale else \
            ("fresh" if self.use_wind else "unused")
        if self.odom_stale:
            return DIAG_ERROR, "odometry stale: commanding zero", values
        if self.last_rx_ns[0] is None:
            return DIAG_WARN, "no odometry yet", values
        if self.wind_stale:
            return DIAG_WARN, f"wind estimate stale: {'last estimate' if self._wind_mode == 'hold' else 'no wind'}", \
                values
        return DIAG_OK, "ok", values

    def ages(self) -> dict:
        """Time [s, node clock] since the newest accepted odom / target / wind message."""
        now = self.node.get_clock().now().nanoseconds
        return {f"age.{self.NAMES[i]}": (now - ns) / 1e9 for i, ns in enumerate(self.last_rx_ns)
                if ns is not None}
