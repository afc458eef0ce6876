"""The node base class (``GuidanceNode``: QoS checks, watchdog tick, diagnostics publishing, the life cycle of
:mod:`.managed`) and the ``main()`` idiom."""

from __future__ import annotations

import faulthandler
import functools
import os
import signal
import sys
import threading
import time
from typing import Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.qos import QoSPolicyKind, QoSProfile
from rclpy.qos_overriding_options import InvalidQosOverridesError, QoSOverridingOptions, QosCallbackResult
from rclpy.signals import SignalHandlerOptions

from .conventions import DIAGNOSTICS_QOS, qos_mismatch
from .conversions import stamp_ns
from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN, Counters, diagnostic_array, diagnostic_status
from .exit_guard import TeardownGuard
from .graph_checks import SinglePublisherCheck
from .input_checks import StampGate, odom_error
from .managed import ManagedNode
from .params import QOS_OVERRIDE_POLICIES, QOS_OVERRIDE_TOPICS, ParameterError


def _valid_qos(qos) -> QosCallbackResult:
    """An overridden subscription QoS must keep at least one message (keep last with depth >= 1)."""
    res = QosCallbackResult()
    res.successful = not (qos.history.name == "KEEP_LAST" and qos.depth < 1)
    res.reason = "" if res.successful else f"depth {qos.depth}: keep last needs a depth of at least 1"
    return res


class GuidanceNode(ManagedNode, Node):
    """Base of our nodes: lifecycle nodes (:mod:`.managed`: the ``lifecycle`` parameter; the node's subscriptions,
    timers and publishers do nothing unless active, ``/diagnostics`` and the base's own timers excepted),
    endpoints without rclpy's default QoS-event handlers, and a periodic QoS compatibility check instead.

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
    time_base_warn_s = 5.0  # [s, steady] /diagnostics stays WARN this long after a time-base reset
    watchdog_period = 0.05  # [s, steady] staleness checks and the diagnostics fallback
    diagnostics_fallback = 1.0  # [s, steady] shortest gap before the watchdog publishes diagnostics itself
    clock_idle_warn_s = 1.0     # [s, steady] node clock still while inputs arrive: not running; WARN (sim time)
    clock_idle_error_s = 3.0    # [s, steady] ... ERROR

    def __init_subclass__(cls, **kwargs):
        """A node whose ``__init__`` raises (a refused parameter, an unusable device) destroys its
        endpoints at once. Left to the garbage collector, its DDS entities went at a random later
        moment - once, inside another test, as the last node of a shut-down context, where Fast DDS's
        participant teardown waited forever for a listener that needed the GIL (a hung CI run)."""
        super().__init_subclass__(**kwargs)
        init = cls.__dict__.get("__init__")
        if init is None:
            return

        @functools.wraps(init)
        def guarded(self, *args, **kw):
            try:
                init(self, *args, **kw)
            except BaseException:
                if type(self) is cls:  # the outermost constructor cleans up, once
                    self._destroy_after_failed_init()
                raise
            if type(self) is cls:
                self._warn_untaken_qos_overrides()
                if not self.managed:
                    self.activate_unmanaged()

        cls.__init__ = guarded

    def _warn_untaken_qos_overrides(self) -> None:
        """A QoS override of a topic this node does not subscribe to (the simulator's ``odom``) is ignored: say so."""
        for name in sorted(getattr(self, "_parameter_overrides", {})):
            if name.startswith("qos_overrides.") and name not in self._parameters:
                counters = getattr(self, "counters", None)
                if counters is not None:
                    counters.bump("parameter_unknown")
                self.get_logger().warning(f"parameter {name!r}: this node has no such subscription; ignored")

    def _destroy_after_failed_init(self) -> None:
        try:
            self.destroy_node()
        except Exception:  # noqa: BLE001 - half-built: destroy what exists, keep the original error
            try:
                Node.destroy_node(self)
            except Exception:  # noqa: BLE001
                pass

    def __init__(self, node_name: str, **kwargs):
        Node.__init__(self, node_name, **kwargs)
        self._init_lifecycle()
        self._qos_warned = set()
        self.publisher_check = SinglePublisherCheck(self)  # one simulator per namespace (odom)
        self.counters = Counters(self)
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.qos_check_period, self._check_qos, clock=self._steady_clock, always=True)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS, always=True)
        self._last_diag_ns = None      # stamp of the last data-driven diagnostics
        self._last_diag_wall = time.monotonic()
        self._diag_counts = {}         # counters at the last diagnostics (what is new since)
        self.create_timer(self.watchdog_period, self._on_watchdog_tick, clock=self._steady_clock, always=True)
        self.stamp_gate = StampGate()  # the time-base rules of this node's inputs
        self._clock_ns = None          # node clock at the last look, and the steady time it last moved
        self._clock_moved = time.monotonic()
        self._poll = time.monotonic()  # steady time of the last watchdog poll (the first one: now)
        self.poll_late = False         # that poll came late (the executor was blocked): decide nothing
        self._unblocked = None         # steady time of the last late poll (input ages count from it)
        self._last_input = None        # steady time of the last input message (valid, any stamp)
        self.time_base_resets = 0
        self._time_base_note = None    # (steady time, why) of the last time-base reset
        # A node clock that jumps back (a restarted simulator's /clock, a replayed bag) starts a new
        # time base at once: every stamp seen so far belongs to the old one.
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=False),
            post_callback=self._on_clock_jump)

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
        if self.managed:
            values = {**values, "lifecycle": self.lifecycle_state}
            if not self.active:   # nothing is commanded or updated: the inputs' ages mean nothing yet
                level, message = DIAG_OK, f"{self.lifecycle_state} (lifecycle): inputs and outputs off"
        grew = [k for k, v in sorted(self.counters.counts.items())
                if v != self._diag_counts.get(k, 0) and k not in Counters.INFO]
        self._diag_counts = dict(self.counters.counts)
        if grew and level < DIAG_WARN:
            level, message = DIAG_WARN, "inputs rejected or clamped: " + ", ".join(grew)
        elif grew:
            message += "; also " + ", ".join(grew)
        values = dict(values)
        if self._time_base_note is not None:
            age = time.monotonic() - self._time_base_note[0]
            if age < self.time_base_warn_s:  # a moved time base stays visible for a while
                values["time_base_reset"] = self._time_base_note[1]
                if level < DIAG_WARN:
                    level, message = DIAG_WARN, f"time base changed {age:.1f} s ago: state reset"
            else:
                self._time_base_note = None
        level, message = self.publisher_check.apply(level, message, values)
        level, message = self._clock_check(level, message, values)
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
            tick = time.monotonic()
            last, self._poll = self._poll, tick
            self.poll_late = last is not None and tick - last > 2.0 * self.watchdog_period + 0.05
            if self.poll_late:
                self._unblocked = tick
            self.clock_now()
            if self.active:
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

    # -- clocks --------------------------------------------------------------
    def clock_now(self) -> int:
        """The node clock [ns], noting when it last moved (steady time)."""
        now = self.get_clock().now().nanoseconds
        if now != self._clock_ns:
            self._clock_ns = now
            self._clock_moved = time.monotonic()
        return now

    def clock_idle(self) -> float:
        """[s, steady] since the node clock last moved; 0 right after a late poll (the node itself
        was busy: the clock of a lockstep run waits for this node)."""
        t = time.monotonic()
        since = self._clock_moved if self._unblocked is None else max(self._clock_moved, self._unblocked)
        return max(0.0, t - since)

    def clock_running(self, now: int | None = None) -> bool:
        """The node clock (``now``: as just read) moved within ``clock_idle_warn_s``: a reference for stamps."""
        return (self.clock_now() if now is None else now) > 0 and self.clock_idle() < self.clock_idle_warn_s

    def input_age(self, rx_clock_ns: int, rx_steady: float) -> float:
        """[s] age of an input received at node-clock time ``rx_clock_ns`` and steady time ``rx_steady``,
        on a clock that always moves: the node clock's age, or, while the node clock stands still (sim
        time without ``/clock``, or a ``/clock`` that stopped), the steady time since the input came
        (counted from the last late poll at most, so the node's own blocking work is not age)."""
        now = self.clock_now()
        node_age = (now - rx_clock_ns) / 1e9 if rx_clock_ns > 0 else 0.0
        since = rx_steady if self._unblocked is None else max(rx_steady, self._unblocked)
        steady_age = time.monotonic() - since
        return max(node_age, min(steady_age, self.clock_idle()))

    def note_input(self) -> None:
        """A valid input message came (whatever its stamp): for the clock check of :meth:`publish_diagnostics`."""
        self._last_input = time.monotonic()

    def _clock_check(self, level: int, message: str, values: dict) -> tuple[int, str]:
        """``use_sim_time`` while the node clock stands still and inputs keep coming: nothing drives
        sim time (no ``/clock``, or its source stopped): WARN, then ERROR, naming the fix."""
        if self._last_input is None or time.monotonic() - self._last_input > self.clock_idle_warn_s:
            return level, message
        try:
            sim = bool(self.get_parameter("use_sim_time").value)
        except Exception:  # noqa: BLE001 - not declared (shutdown)
            return level, message
        idle = self.clock_idle()
        if not sim or idle < self.clock_idle_warn_s:
            return level, message
        now = self.clock_now()
        what = "has not started (no /clock message yet)" if now == 0 else \
            f"has stood at {now / 1e9:.3f} s for {idle:.1f} s (its /clock source stopped?)"
        text = (f"use_sim_time is true but the node clock {what} while inputs arrive: start the /clock source, "
                "or set use_sim_time:=false (give config/vehicle.yaml after the node's params file)")
        values["clock"] = text
        lv = DIAG_ERROR if idle >= self.clock_idle_error_s else DIAG_WARN
        if lv > level:
            return lv, text
        return level, message + "; " + text

    def watchdog(self) -> None:
        """Called every ``watchdog_period`` (steady clock); nodes check staleness here."""

    def odom_input(self, msg, last_ns: int | None):
        """Validate an Odometry message (:func:`odom_error`, then :meth:`check_stamp` against
        ``last_ns``): ``(stamp ns, 'new' | 'repeat')``, or ``None`` when rejected (counted, warned)."""
        err = odom_error(msg, self.params["map_frame"])
        if err:
            self.counters.bump("odom_rejected", err + "; ignored")
            return None
        self.note_input()
        ns = stamp_ns(msg.header.stamp)
        verdict = self.check_stamp("odom", ns, last_ns)
        return None if verdict is None else (ns, verdict)

    def check_stamp(self, name: str, ns: int, last_ns: int | None, allow_old: bool = False) -> str | None:
        """The stamp rules (:class:`StampGate`, ``max_stamp_jump``) for an input stamp against the last
        accepted one and the node clock: ``new`` or ``repeat``; ``None`` for a stamp going backwards,
        jumping ahead or leading the clock, counted (``<name>_stamp_backwards`` / ``_ahead``) and warned.

        A rejected stamp may show that the time base changed (the last accepted stamp was an outlier
        far from the node clock, or rejected stamps keep agreeing with each other after the stream
        went quiet): then :meth:`reset_time_base` resets the node's state, WARNs, and the stamp is
        ``new``. A lone outlier, and a burst from another source while the stream is live, are rejected.
        """
        return self.stamp_check(self.stamp_gate, name, ns, last_ns, allow_old, self.counters, self.reset_time_base,
                                contested=bool(self.publisher_check.problems) and name.endswith("odom"))

    def stamp_check(self, gate, name, ns, last_ns, allow_old, counters, reset, contested=False) -> str | None:
        """:meth:`check_stamp` on ``gate`` (a fleet vehicle's, or this node's), counting on ``counters``
        and resetting with ``reset(why)``."""
        jump = self.params["max_stamp_jump"]
        jump_ns = int(jump * 1e9)
        now = self.clock_now()
        v, why = gate.check(name, ns, last_ns, jump_ns, now, time.monotonic(), self.clock_running(now), allow_old,
                            contested)
        if v == "new" or v == "repeat" or (v == "old" and allow_old):
            return v
        if why is not None:
            prev = "none" if last_ns is None else f"{last_ns / 1e9:.9f} s"
            reset(f"{name}: header.stamp {ns / 1e9:.9f} s after {prev} "
                  f"({'near the node clock' if why == 'clock' else 'consistent stamps in a row'})")
            return "new"
        if v == "old":
            counters.bump(f"{name}_stamp_backwards", f"{name}: header.stamp {ns} ns is older than the last "
                          f"one {last_ns} ns; ignored")
        elif v == "lead":
            counters.bump(f"{name}_stamp_ahead", f"{name}: header.stamp {ns} ns leads the node clock {now} ns by "
                          f"more than its stream has (another source?); ignored")
        else:
            counters.bump(f"{name}_stamp_ahead", f"{name}: header.stamp {ns} ns jumps more than "
                          f"max_stamp_jump {jump} s ahead; ignored")
        return None

    def reset_time_base(self, why: str) -> None:
        """The inputs' time base changed: forget every stamp, reset the node's state
        (:meth:`on_time_base_reset`), count ``time_base_reset`` (so /diagnostics WARNs) and log."""
        self.time_base_resets += 1
        self.note_time_base(why)
        self.stamp_gate.reset()
        self.counters.bump("time_base_reset")
        self.get_logger().warning(f"time base changed ({why}): state reset, following the new stamps")
        self.on_time_base_reset()

    def note_time_base(self, why: str) -> None:
        """/diagnostics WARNs for ``time_base_warn_s``, naming ``why`` (a reset of the node or of one fleet vehicle)."""
        self._time_base_note = (time.monotonic(), why)

    def on_time_base_reset(self) -> None:
        """Nodes forget their stamp-bound state here (last stamps, observer, target, MPPI); the
        controllers' :class:`GuidanceInputs` (``self.inputs``) by default."""
        inputs = getattr(self, "inputs", None)
        if inputs is not None:
            inputs.reset_time_base()

    def _on_clock_jump(self, jump) -> None:
        if self.context.ok() and getattr(self, "params", None) is not None:
            self.reset_time_base(f"node clock jumped back by {-jump.delta.nanoseconds / 1e9:.9f} s")

    def warn_unknown_parameters(self) -> None:
        """A params-file or ``-p`` name that no parameter has (a typo) is ignored by rclpy: say so. (The QoS
        overrides are declared with their subscription, later: :meth:`_warn_untaken_qos_overrides`.)"""
        known = set(self._parameters)
        for name in sorted(getattr(self, "_parameter_overrides", {})):
            if name not in known and not name.startswith("qos_overrides."):
                self.counters.bump("parameter_unknown")
                self.get_logger().warning(f"parameter {name!r} is not a parameter of this node; ignored "
                                          "(a typo in a params file?)")

    def on_cleaned_up(self) -> None:
        self.on_time_base_reset()

    def create_timer(self, timer_period_sec, callback, *args, always: bool = False, **kwargs):
        """``always``: the base's own timers (QoS check, watchdog and diagnostics), which run in every state."""
        return super().create_timer(timer_period_sec, callback if always else self.gate_timer(callback), *args,
                                    **kwargs)

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        callback = self.gate_subscription(callback, qos_profile, topic)
        kwargs.setdefault("event_callbacks", SubscriptionEventCallbacks(use_default_callbacks=False))
        if topic not in QOS_OVERRIDE_TOPICS:
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        # qos_overrides.<topic>.subscription.{history,depth,reliability} (rclpy's QoSOverridingOptions, which
        # writes the overrides into the profile it is given: a copy, not the shared conventions profile)
        q = qos_profile
        qos_profile = QoSProfile(history=q.history, depth=q.depth, reliability=q.reliability, durability=q.durability,
                                 lifespan=q.lifespan, deadline=q.deadline, liveliness=q.liveliness,
                                 liveliness_lease_duration=q.liveliness_lease_duration,
                                 avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)
        kwargs.setdefault("qos_overriding_options", QoSOverridingOptions(
            [QoSPolicyKind[p.upper()] for p in QOS_OVERRIDE_POLICIES], callback=_valid_qos))
        try:
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        except (InvalidQosOverridesError, InvalidParameterValueException, RuntimeError, ValueError, KeyError) as exc:
            raise ParameterError(f"qos_overrides.{self.resolve_topic_name(topic)}.subscription.*: {exc}") from None

    def create_publisher(self, msg_type, topic, qos_profile, *, always: bool = False, **kwargs):
        """``always``: /diagnostics, which publishes in every state."""
        kwargs.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        return pub if always else self.gate_publisher(pub, qos_profile)

    def _check_qos(self) -> None:
        self.publisher_check.poll()
        for sub in list(self.subscriptions):
            if id(sub) in getattr(self, "_qos_paired", ()):
                continue  # transient-local twin of a volatile subscription (nodes/path_input.py)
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


def run_node(node_cls, args=None, restore_signals: bool = True) -> int:
    """The ros2/examples ``main()`` idiom on a ``SingleThreadedExecutor``.

    Returns the process exit code: 0 after SIGINT / SIGTERM / external shutdown, 1 when the
    node refuses to start (bad parameter, unusable device); the reason goes to the log.

    SIGINT and SIGTERM only set a flag that the spin loop checks between callbacks (rclpy's
    own handler is off): rclpy's handler shuts the context down at once, under a callback
    that may be publishing, and the callback then died with ``RCLError: publisher's context
    is invalid`` or ``RuntimeError: Unable to convert call argument '0'`` (FATAL, exit 1).
    Now a callback always completes; the executor and node are torn down after it. A process
    (``main``) keeps the flag handler to its exit (``restore_signals=False``): a second SIGINT
    during the teardown (a double Ctrl-C, a launcher escalating) changes nothing.

    SIGUSR1 prints every thread's Python stack to stderr (``faulthandler``) and changes nothing else:
    ``kill -USR1 <pid>`` shows where a node that does not stop, or does not answer, is stuck.
    """
    name = getattr(node_cls, "NODE_NAME", node_cls.__name__)
    stop = threading.Event()
    constructing = [False]

    def on_signal(*_):
        stop.set()
        if constructing[0]:
            # No callback runs yet: interrupt the constructor (a first start's jit compile takes ~10 s);
            # the guard of GuidanceNode.__init_subclass__ destroys what it built.
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    if hasattr(faulthandler, "register") and sys.stderr is not None:
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - unparsable --ros-args (e.g. '-p name:=' without a value)
        print(f"[FATAL] {name}: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        return 1
    node = None
    executor = SingleThreadedExecutor()
    rc = 0
    try:
        try:
            constructing[0] = True
            node = node_cls()
        finally:
            constructing[0] = False
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # refuse to start / fatal: say why, exit non-zero
        rclpy.logging.get_logger(name).fatal(f"{name}: {type(exc).__name__}: {exc}")
        rc = 1
    finally:
        # The middleware's teardown of a node (Fast DDS deleting its participant) was seen to hang, rarely, on a
        # loaded machine when every node of a flight stopped at once, in a call that holds the GIL: a node
        # process (``main``) exits TEARDOWN_S after the stop anyway, with its code and its threads' stacks in
        # the log, rather than leave a stopped node running (nodes/exit_guard.py).
        guard = None if restore_signals else TeardownGuard(name, rc, TEARDOWN_S)
        executor.shutdown(timeout_sec=TEARDOWN_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if guard is not None:
            guard.done()
        if restore_signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return rc


TEARDOWN_S = 5.0   # [s] the longest a stopping node waits for the middleware to release it


def main_for(node_cls) -> Callable:
    def main(args=None):
        sys.exit(run_node(node_cls, args, restore_signals=False))
    return main
