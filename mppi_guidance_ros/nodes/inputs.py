"""Guidance inputs: pairing odom, target and wind by stamp (``StampSync``), deciding when an input is stale, and the command output."""

from __future__ import annotations

import math
import time
from typing import Callable

from .conventions import LATCHED_QOS, STREAM_QOS
from .conversions import NS_PER_S, quaternion_to_yaw, set_stamp
from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN
from .input_checks import odom_error, xy_error
from .stats import RollingStats

PENDING = object()  # on_inputs' answer "a worker is solving this pose; the command follows" (realtime)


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


class GuidanceInputs:
    """Validated, stamp-synchronised inputs of a guidance node (odom, virtual_target and,
    optionally, wind/estimate), and the command output. With ``drain`` (a real-time fleet's
    :class:`~.fleet_inputs.InputDrain`) the three streams are not executor callbacks: the fleet's
    control tick reads them and calls the same handlers.

    A command for the pose stamped t is published (stamped t) only once the target and,
    if used, the wind estimate stamped t have arrived as well: the controller always uses
    the target and estimate of the same step as the pose. A repeated stamp republishes the
    last command; an older stamp is ignored (and counted); a stamp more than
    ``max_stamp_jump`` ahead is rejected. After ``guidance/complete`` nothing is published
    until it is cleared. ``on_inputs(ns, pose, target, wind) -> accel | None`` is the node's
    call into the core.

    Staleness (docs/RELIABILITY.md, "Staleness"):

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
                 max_wind: Callable[[], float], on_recover: Callable[[], None] | None = None,
                 input_depth: int | None = None, drain=None, subscribe: bool = True):
        from geometry_msgs.msg import AccelStamped  # noqa: PLC0415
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
        self.last_cmd_steady = None  # steady time of the same
        self.first_odom_steady = None  # steady time of the first odometry (since the last time-base reset)
        self.last_input_ns = [None, None, None]  # newest accepted stamp per input
        self.last_rx_ns = [None, None, None]     # node-clock time of the newest accepted message per input
        self.last_rx_steady = [None, None, None]  # steady time of the same
        self.odom_stale = False
        self.yaw_rate = math.nan     # [rad/s] the newest odometry's twist.angular.z (NaN: none yet, or not finite)
        self.wind_stale = False
        self._last_wind = None       # value of the newest accepted estimate
        self._first_unanswered = None  # first pose stamp after the newest estimate's
        self._wind_mode = None       # None | "hold" | "zero" while stale (for the log)
        # Real time (docs/NODES.md, "Real time"): while ``busy`` (the node's worker is solving),
        # a pose whose inputs are complete is kept as the newest one; a newer one replaces it
        # (``poses_dropped``). Lockstep never sets ``busy``: every pose is answered in order.
        self.realtime = False
        self.busy = False
        self._latest = None          # (ns, inputs) of the newest complete pose while busy
        self.poses_dropped = 0
        self.latency = RollingStats(1000)  # pose stamp -> command publish [s, node clock]
        self.answered = 0            # commands published for poses
        self.latency_other_base = 0  # commands whose pose is more than max_stamp_jump behind the node clock
        # Lockstep detection (mode auto under sim time): a lockstep simulator's clock passes a pose
        # before its command went out only after its ``command_timeout`` (an input of the pose came
        # late: a target node or estimator down or restarting), and it then waits at its new step
        # while the late poses are answered. A second late command after the node clock moved on
        # meanwhile means the odometry source does not wait for the commands (_check_lockstep).
        self.on_not_lockstep = None  # callable(reason), set by a node that wants to know
        self._late_clock = None      # node clock at the last late command (None: the last one was on time)
        self.pub = node.create_publisher(AccelStamped, "cmd/lateral_accel", STREAM_QOS)
        self._cmd = AccelStamped()
        self._cmd.header.frame_id = base_frame
        self._zero = AccelStamped()
        self._zero.header.frame_id = base_frame
        # Real time: a shallow input history (``input_depth``), so a node that falls behind finds the
        # newest messages, not a backlog of 100 (the DDS reader drops the oldest; nothing queues).
        qos = STREAM_QOS
        if input_depth is not None:
            from rclpy.qos import QoSProfile  # noqa: PLC0415

            qos = QoSProfile(history=STREAM_QOS.history, depth=int(input_depth), reliability=STREAM_QOS.reliability,
                             durability=STREAM_QOS.durability)
        self._qos, self._drain, self.subscribed = qos, drain, False
        if subscribe:
            self.subscribe()
        node.create_subscription(Bool, "guidance/complete", self._on_complete, LATCHED_QOS)

    def subscribe(self) -> None:
        """Create the odometry, target and estimate subscriptions (once; ``subscribe=False`` leaves them to the
        caller: a fleet vehicle subscribes when its path arrives, so that a simulator waiting for its odometry's
        subscribers (``start_subscribers``) does not start the vehicle before its controller can guide it)."""
        if self.subscribed:
            return
        from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415

        node, qos, drain = self.node, self._qos, self._drain
        if drain is None:
            node.create_subscription(Odometry, "odom", self._on_odom, qos)
            node.create_subscription(PointStamped, "virtual_target", self._on_target, qos)
            if self.use_wind:
                node.create_subscription(Vector3Stamped, "wind/estimate", self._on_wind, qos)
        else:  # real-time fleet: read at the control tick, raw, into the same handlers (nodes/fleet_inputs.py)
            from . import cdr  # noqa: PLC0415

            streams = [(Odometry, "odom", self._on_odom, cdr.odometry, "odom_rejected"),
                       (PointStamped, "virtual_target", self._on_target, cdr.point_stamped, "target_rejected")]
            if self.use_wind:
                streams.append((Vector3Stamped, "wind/estimate", self._on_wind, cdr.vector3_stamped, "wind_rejected"))
            drain.add(node, streams, qos)
        self.subscribed = True

    NAMES = ("odom", "virtual_target", "wind_estimate")

    # -- inputs --------------------------------------------------------------
    def _stamp_ok(self, i: int, stamp) -> int | None:
        """The stamp in ns if it may be used, else ``None`` (counted). A target or estimate
        older than the newest one may still pair with a pending pose (the sync matches by stamp)."""
        self.node.note_input()
        ns = stamp.sec * NS_PER_S + stamp.nanosec
        # A target or estimate pairs with a pose: its "too far ahead" reference is the newest
        # pose once there is one (its own last stamp may belong to an outlier or an old base).
        ref = self.last_input_ns[0] if i > 0 and self.last_input_ns[0] is not None else self.last_input_ns[i]
        v = self.node.check_stamp(self.NAMES[i], ns, ref, allow_old=i > 0)
        return None if v is None else ns

    def reset_time_base(self) -> None:
        """A new time base (see ``GuidanceNode.check_stamp``): forget every stamp, pending input
        and wind estimate of the old one, and cold-start the controller (``on_recover``)."""
        self.sync.clear()
        self._latest = None
        self.last_ns = None
        self.first_odom_steady = None
        self._late_clock = None
        self.last_input_ns = [None, None, None]
        self._last_wind = None
        self._first_unanswered = None
        self.wind_stale = False
        self._wind_mode = None
        if self.on_recover is not None:
            self.on_recover()

    def _accept(self, i: int, ns: int) -> None:
        if self.last_input_ns[i] is None or ns > self.last_input_ns[i]:
            self.last_input_ns[i] = ns
        self.last_rx_ns[i] = self.node.clock_now()
        self.last_rx_steady[i] = time.monotonic()

    def _on_odom(self, msg) -> None:
        err = odom_error(msg, self.map_frame)
        if err:
            self.counters.bump("odom_rejected", err + "; ignored")
            return
        ns = self._stamp_ok(0, msg.header.stamp)
        if ns is None:
            return
        self._accept(0, ns)
        if self.first_odom_steady is None or self.odom_stale:
            self.first_odom_steady = self.last_rx_steady[0]   # odometry flows (again) from now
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
        r = msg.twist.twist.angular.z
        self.yaw_rate = r if math.isfinite(r) else math.nan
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
            self._latest = None
            self.last_ns = None

    def _push(self, i: int, ns: int, value) -> None:
        if self.last_ns is not None and ns <= self.last_ns:
            if ns == self.last_ns and i == 0 and not self.busy:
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
        """Compute and publish the command of stamp ``ns``; False when the node can't yet.

        Real time, while the node's worker is busy: keep it as the newest complete pose
        (replacing, and counting as dropped, an older one); :meth:`resume` answers it."""
        if self.complete:
            return True
        if self.busy:
            if self._latest is not None:
                self.poses_dropped += 1
            self._latest = (ns, got)
            return True
        accel = self.on_inputs(ns, got[0], got[1], got[2] if self.use_wind else (0.0, 0.0))
        if accel is None:
            return False
        if accel is PENDING:
            self.last_ns = ns  # taken: older poses are not answered any more
            return True
        self.publish_command(ns, accel)
        return True

    def resume(self) -> None:
        """The worker is free again: answer the newest pose that completed meanwhile."""
        latest, self._latest = self._latest, None
        if latest is not None and not self.busy and (self.last_ns is None or latest[0] > self.last_ns):
            self.process(*latest)

    def publish_command(self, ns: int, accel: float) -> None:
        """Publish the command answering the pose stamped ``ns`` (stamped ``ns``)."""
        if self.complete:
            return
        if not math.isfinite(accel):  # defence in depth: never command a non-finite value
            self.counters.bump("cmd_nonfinite", f"cmd/lateral_accel: computed {accel!r}; commanding zero",
                               level="error")
            accel = 0.0
        m = self._cmd
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, NS_PER_S)
        m.accel.linear.y = float(accel)
        self.pub.publish(m)
        self.last_ns = ns
        self.last_cmd_steady = time.monotonic()
        self.answered += 1
        lat = self.node.get_clock().now().nanoseconds - ns
        if lat > int(self.params["max_stamp_jump"] * 1e9):
            self.latency_other_base += 1  # stamps of another time base than the node clock: no latency
        else:
            self.latency.add(max(0, lat) / 1e9)
            if self.on_not_lockstep is not None:
                self._check_lockstep(ns, lat)
        self.node.maybe_diagnostics(ns)

    def _check_lockstep(self, ns: int, lat: int) -> None:
        """Mode auto under sim time: a command that goes out after the node clock passed its pose,
        twice in a row with the clock moved on in between, means the odometry source does not wait
        for the commands. One late command alone does not: a lockstep simulator that reused its last
        command after ``command_timeout`` (an input of the pose came late: a restarted target node
        or estimator) waits at its step while the late poses are answered."""
        if lat <= 0:
            self._late_clock = None
            return
        now = ns + lat
        prev, self._late_clock = self._late_clock, now
        if prev is None or now <= prev:
            return
        cb, self.on_not_lockstep = self.on_not_lockstep, None
        cb(f"the command for the pose stamped {ns / 1e9:.3f} s went out {lat / 1e6:.1f} ms after it (node clock), "
           f"and the clock moved on by {(now - prev) / 1e6:.1f} ms since the previous late command")

    # -- staleness -----------------------------------------------------------
    def watchdog(self) -> None:
        """Odometry staleness (called from the node's steady poll), on a clock that always moves
        (``GuidanceNode.input_age``: the node clock, or steady time while the node clock stands still).

        A poll that comes late (the executor was blocked by the node's own work: a solve in
        lockstep, building the solver) decides nothing: the messages that queued meanwhile are
        taken first, so the node's own computation never makes its inputs look stale."""
        if self.node.poll_late:
            return
        rx = self.last_rx_ns[0]
        if rx is None or self.complete:
            return
        now = self.node.clock_now()
        if rx == 0 and now > 0:
            # received before the clock ran (sim time, no /clock yet): count from now instead
            # of from time zero, or a node joining a run late would go stale at once
            self.last_rx_ns[0] = now
            return
        age = self.node.input_age(rx, self.last_rx_steady[0])
        if age <= self.params["odom_timeout"]:
            return
        if not self.odom_stale:
            self.odom_stale = True
            self.sync.clear()
            self._latest = None
            self.node.get_logger().error(f"odom: no odometry for {age:.3f} s (odom_timeout "
                                         f"{self.params['odom_timeout']} s): commanding zero until fresh "
                                         "odometry arrives")
            self.node.publish_diagnostics(None)  # the ERROR goes out now, not at the next period
        self.counters.bump("odom_stale")
        self.command_zero(now, age)

    def command_zero(self, now: int | None = None, age: float | None = None) -> None:
        """Publish a zero command, stamped with the node clock; while it stands still, on the inputs' base (the
        last pose's stamp plus the steady time since it came), never 0."""
        now = self.node.clock_now() if now is None else now
        base = self.last_input_ns[0]
        if age is None:
            rx = self.last_rx_ns[0]
            age = 0.0 if rx is None else self.node.input_age(rx, self.last_rx_steady[0])
        z = self._zero
        set_stamp(z.header.stamp, now if self.node.clock_running() or base is None else base + int(age * 1e9))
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
        """Time [s] since the newest accepted odom / target / wind message (``GuidanceNode.input_age``)."""
        return {f"age.{self.NAMES[i]}": self.node.input_age(ns, self.last_rx_steady[i])
                for i, ns in enumerate(self.last_rx_ns) if ns is not None}
