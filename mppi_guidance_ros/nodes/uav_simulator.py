"""``uav_simulator``: the truth simulator (core :class:`Simulator`) on topics.

Subscribes ``cmd/lateral_accel`` (AccelStamped, ``base_link``, ``accel.linear.y`` = a_yB
[m/s^2], positive left) and ``guidance/complete`` (Bool, transient-local); publishes
``odom`` (Odometry: pose in ``map``, child ``base_link``, twist = ground velocity in
``base_link``), ``wind/true`` (Vector3Stamped in ``map``: velocity of the air mass) and,
when ``publish_clock`` is set, ``/clock``.

Time is ``steps * sim_dt`` (integer nanoseconds in the stamps). Modes:

``lockstep``
    After publishing the state of step k (stamp t_k) the simulator waits for a command
    stamped t_k, then advances one ``sim_dt`` under it. Until the first command ever
    arrives it republishes the current state every ``command_timeout`` (wall) seconds
    (late joiners, discovery). After that, a command that does not come within
    ``command_timeout`` wall seconds is replaced by the last good one (for at most
    ``command_hold_time`` of sim time, then zero) with a warning. The first state is
    published once ``odom`` has ``start_subscribers`` subscribers.
``realtime``
    A wall timer steps every ``sim_dt / real_time_factor`` with the latest command,
    once ``odom`` has ``start_subscribers`` subscribers (or ``start_timeout`` wall seconds
    passed: then it starts anyway, with a warning). A command is stale when it was received
    more than ``command_timeout`` (sim time) ago or answers a pose older than
    ``command_max_age`` (stamp time): reused for ``command_hold_time``, then zero; both
    counted and warned. Stamps are sim time when the simulator owns ``/clock``
    (``publish_clock``), else the node clock (a stand-in for a real vehicle). The odom ->
    command latency is measured (last 1000: p50/p95/p99/max in diagnostics).
    ``realtime_start``: owning ``/clock`` (``auto``, ``first_command``), the simulation starts
    with the first command: until it comes the clock stands at 0 and the initial state is
    republished every ``HOLD_REPUBLISH`` wall seconds, so a controller that starts or compiles
    late does not leave the vehicle flying unguided; ``at_once`` (and ``auto`` on the node clock,
    which does not wait, as a vehicle in the air does not): it flies from the start, with zero
    command until one comes.

With ``stop_on_complete`` the simulator stops stepping when ``guidance/complete`` is
true; ``duration`` > 0 stops it at that sim time.
"""

from __future__ import annotations

import math
import time
from collections import deque

from geometry_msgs.msg import AccelStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Bool

from ..core.validation import ConfigError
from ..core.limits import lo_hi
from ..core.runner import step_count
from ..core.simulator import Simulator
from ..core.vehicle import RollDynamics
from ..core.wind import WIND_MODELS, wind_from_config
from .base import GuidanceNode, main_for
from .conventions import BASE_FRAME, CLOCK_QOS, LATCHED_QOS, MAP_FRAME, STREAM_QOS
from .conversions import set_stamp, stamp_ns, yaw_to_quaternion
from .diagnostics import DIAG_ERROR, DIAG_OK, DIAG_WARN
from .markers import WindArrow
from .params import ParameterSet, ParamSpec, frame_spec
from .stats import RollingStats

_WIND_KEYS = {"none": (), "constant": ("x", "y"), "sinusoid": ("mean", "amplitude", "frequency", "phase"),
              "gust": ("mean", "intensity", "f_min", "f_max", "components", "seed")}


def simulator_specs() -> list[ParamSpec]:
    return [
        ParamSpec("airspeed", 10.0, "airspeed V", "m/s", *lo_hi("airspeed")),
        ParamSpec("sim_dt", 0.01, "simulation step", "s", *lo_hi("sim_dt"), read_only=True),
        ParamSpec("a_max", 30.0, "lateral-acceleration limit; commands are saturated at it", "m/s^2",
                  *lo_hi("a_max")),
        ParamSpec("vehicle.roll_time_constant", 0.0, "roll loop time constant: the lateral acceleration flown "
                  "follows the command through the bank angle (core/vehicle.py); 0: none, the paper's vehicle "
                  "(typical fixed wing: 0.5)", "s", *lo_hi("roll_time_constant")),
        ParamSpec("vehicle.roll_rate_max_deg", 0.0, "roll-rate limit; 0: none (typical: 60)", "deg/s",
                  *lo_hi("roll_rate_max")),
        ParamSpec("vehicle.roll_max_deg", 0.0, "bank-angle limit, a = g tan(roll); 0: none, a_max alone (typical: "
                  "45)", "deg", *lo_hi("roll_max")),
        ParamSpec("initial.x", 0.0, "initial east position in map", "m", *lo_hi("position"), read_only=True),
        ParamSpec("initial.y", 0.0, "initial north position in map", "m", *lo_hi("position"), read_only=True),
        ParamSpec("initial.yaw", 0.0, "initial heading, CCW from east", "rad", *lo_hi("heading"), read_only=True),
        ParamSpec("wind.model", "none", "wind model", "", choices=WIND_MODELS),
        ParamSpec("wind.x", 0.0, "constant wind, east component", "m/s", *lo_hi("wind_speed")),
        ParamSpec("wind.y", 0.0, "constant wind, north component", "m/s", *lo_hi("wind_speed")),
        ParamSpec("wind.mean", [0.0, 0.0], "sinusoid/gust mean wind [east, north]", "m/s", *lo_hi("wind_speed"),
                  length=2),
        ParamSpec("wind.amplitude", [0.0, 0.0], "sinusoid amplitude [east, north]", "m/s", *lo_hi("wind_speed"),
                  length=2),
        ParamSpec("wind.frequency", [0.0, 0.0], "sinusoid frequency [east, north]", "Hz", *lo_hi("wind_frequency"),
                  length=2),
        ParamSpec("wind.phase", [0.0, 0.0], "sinusoid phase [east, north]", "rad", *lo_hi("wind_phase"), length=2),
        ParamSpec("wind.intensity", 1.0, "gust standard deviation per axis", "m/s", *lo_hi("gust_intensity")),
        ParamSpec("wind.f_min", 0.02, "gust lowest frequency", "Hz", *lo_hi("gust_frequency")),
        ParamSpec("wind.f_max", 2.0, "gust highest frequency", "Hz", *lo_hi("gust_frequency")),
        ParamSpec("wind.components", 16, "gust sinusoids per axis", "", *lo_hi("gust_components")),
        ParamSpec("wind.seed", 0, "gust random seed", "", *lo_hi("gust_seed")),
        ParamSpec("mode", "lockstep", "lockstep: advance when the command of the step arrived; "
                  "realtime: step on a wall timer", "", choices=("lockstep", "realtime"), read_only=True),
        ParamSpec("real_time_factor", 1.0, "realtime mode: sim seconds per wall second", "", 0.01, 100.0),
        ParamSpec("command_timeout", 1.0, "lockstep: wall time to wait for a step's command; realtime: "
                  "age after which a command is stale (sim time)", "s", 1e-3, 3600.0),
        ParamSpec("command_hold_time", 0.5, "how long a stale command is reused before holding zero",
                  "s", 0.0, 3600.0),
        ParamSpec("publish_clock", True, "publish /clock (the simulator owns time)", "", read_only=True),
        ParamSpec("stop_on_complete", True, "stop stepping when guidance/complete is true", ""),
        ParamSpec("duration", 0.0, "stop at this sim time (0: no limit)", "s", *lo_hi("duration")),
        ParamSpec("start_subscribers", 0, "publish the first state (realtime: start the timer) once odom has "
                  "this many subscribers", "", 0, 1000, read_only=True),
        ParamSpec("start_timeout", 10.0, "realtime: start after this long (wall) even without start_subscribers "
                  "(warned); lockstep keeps waiting (warned once)", "s", 0.0, 3600.0, read_only=True),
        ParamSpec("command_max_age", 0.5, "realtime: a command answering a pose older than this (stamp time) is "
                  "stale", "s", 1e-3, 3600.0),
        ParamSpec("realtime_start", "auto", "realtime: first_command (the clock stands at 0, the initial state "
                  "republished, until the first command; needs publish_clock), at_once (fly from the start, zero "
                  "command until one comes) or auto (first_command when the simulator owns /clock, else at_once)",
                  "", choices=("auto", "first_command", "at_once"), read_only=True),
        ParamSpec("command_timing", "arrival", "realtime: arrival (a new command takes effect when it arrives: "
                  "the previous one holds for that part of the step, as on a vehicle) or tick (it acts over the "
                  "whole step it arrived in, from the step's start)", "", choices=("arrival", "tick")),
        frame_spec("map_frame", MAP_FRAME, "world frame (ENU)"),
        frame_spec("base_frame", BASE_FRAME, "body frame (x forward, y left); commands in another frame "
                   "(an empty frame_id is accepted) are refused"),
        ParamSpec("diagnostics_period", 1.0, "period of /diagnostics (sim time)", "s", 0.01, 3600.0),
    ]


def wind_config(values: dict) -> dict:
    """The core's wind mapping from the ``wind.*`` parameters of the selected model."""
    model = values["wind.model"]
    cfg = {"model": model}
    for k in _WIND_KEYS[model]:
        cfg[k] = values[f"wind.{k}"]
    return cfg


class UavSimulatorNode(GuidanceNode):
    NODE_NAME = "uav_simulator"

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.sim: Simulator | None = None
        self.finished = False
        self.completed = False
        self._accel = 0.0             # command applied over the last step (saturated)
        self._have_cmd = False        # a command was ever received
        self._fresh_cmd_step = 0      # step of the last fresh command
        self._waiting_ticks = 0
        self._fallback = None         # what the simulator does without a fresh command (diagnostics)
        self._unguided = False        # the fallback holds zero: the vehicle flies unguided (ERROR)
        self._rt_cmd = None           # realtime: (accel, receive step, stamp ns, arrival [s, steady])
        self._tick_wall = None        # realtime: steady time of the last step
        self._pub_wall = {}           # stamp ns -> wall time of its publish (the newest 256)
        self.latencies = deque(maxlen=100000)  # odom -> command [s, wall] over the run
        self.latency = RollingStats(1000)      # the same, last 1000 (diagnostics)
        self._stamp_ns = 0            # stamp of the last published state
        self._start_wall = time.monotonic()
        self._start_warned = False
        self.params = ParameterSet(self, simulator_specs(), self._apply)
        self.warn_unknown_parameters()
        p = self.params
        self._dt_ns = int(round(p["sim_dt"] * 1e9))
        if abs(self._dt_ns / 1e9 - p["sim_dt"]) > 1e-12:
            raise ConfigError(f"sim_dt: {p['sim_dt']} is not a whole number of nanoseconds")
        self.mode = p["mode"]
        if p["realtime_start"] == "first_command" and not p["publish_clock"]:
            raise ConfigError("realtime_start: first_command needs publish_clock true (the simulator's own clock, "
                              "which can wait); on the node clock a pause would be a gap in the odometry's time "
                              "that the wind observer reads as the vehicle standing still: use at_once or auto")
        self.hold_start = self.mode == "realtime" and p["realtime_start"] != "at_once" and p["publish_clock"]
        self._hold_wall = None        # realtime hold: steady time of the last republished initial state
        self.odom_pub = self.create_publisher(Odometry, "odom", STREAM_QOS)
        self.wind_pub = self.create_publisher(Vector3Stamped, "wind/true", STREAM_QOS)
        self.wind_arrow = WindArrow(self, "wind/true_marker", (0.2, 0.5, 1.0), "wind_true")
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS) if p["publish_clock"] else None
        # Realtime without /clock of its own: stamp with the node clock (sim time = node clock only
        # when this node owns /clock). Lockstep keeps steps x sim_dt (its handshake matches stamps).
        self.node_clock_stamps = self.mode == "realtime" and self.clock_pub is None
        self._cmd_sub = self.create_subscription(AccelStamped, "cmd/lateral_accel", self._on_cmd_queue,
                                                STREAM_QOS)
        self.create_subscription(Bool, "guidance/complete", self._on_complete, LATCHED_QOS)
        self._odom = Odometry()
        self._wind = Vector3Stamped()
        self._clock_msg = ClockMsg()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.started = False
        if self.mode == "lockstep":
            self._start_timer = self.create_timer(0.01, self._try_start, clock=self._steady)
            self._watchdog = self.create_timer(self._watchdog_period(), self._on_watchdog, clock=self._steady)
        else:
            self._start_timer = None
            self._step_timer = self.create_timer(p["sim_dt"] / p["real_time_factor"], self._on_rt_tick,
                                                 clock=self._steady)
        self.get_logger().info(f"{self.mode} simulator: V={p['airspeed']} m/s, sim_dt={p['sim_dt']} s, "
                               f"wind {wind_config(p.values)['model']}")

    # ---------------------------------------------------------------- parameters
    def _apply(self, v: dict, changed: set) -> None:
        if not v["wind.f_max"] > v["wind.f_min"]:
            raise ConfigError(f"wind.f_max: {v['wind.f_max']} must exceed wind.f_min {v['wind.f_min']}")
        if 0 < v["duration"] < v["sim_dt"]:
            raise ConfigError(f"duration: {v['duration']} s is shorter than one sim_dt ({v['sim_dt']} s); "
                              "use 0 for no limit")
        wind = wind_from_config(wind_config(v), "wind")
        roll = RollDynamics(v["vehicle.roll_time_constant"], v["vehicle.roll_rate_max_deg"],
                            v["vehicle.roll_max_deg"])
        if self.sim is None:
            self.sim = Simulator(v["airspeed"], v["sim_dt"], (v["initial.x"], v["initial.y"], v["initial.yaw"]),
                                 wind, v["a_max"], roll)
            return
        self.sim.airspeed = v["airspeed"]
        self.sim.a_max = v["a_max"]
        self.sim.wind = wind
        self.sim.roll = roll
        if "real_time_factor" in changed and self.mode == "realtime":
            self._step_timer.cancel()
            self._step_timer = self.create_timer(v["sim_dt"] / v["real_time_factor"], self._on_rt_tick,
                                                 clock=self._steady)
        if "command_timeout" in changed and self.mode == "lockstep":
            self._watchdog.cancel()
            self.params.values["command_timeout"] = v["command_timeout"]
            self._watchdog = self.create_timer(self._watchdog_period(), self._on_watchdog, clock=self._steady)

    def _watchdog_period(self) -> float:
        return min(max(self.params["command_timeout"] / 4.0, 1e-3), 0.25)

    def _timeout_ticks(self) -> int:
        return max(2, int(math.ceil(self.params["command_timeout"] / self._watchdog_period() - 1e-9)))

    # ---------------------------------------------------------------- state
    @property
    def step_ns(self) -> int:
        return self.sim.steps * self._dt_ns

    def _next_stamp(self) -> int:
        if not self.node_clock_stamps:
            return self.sim.steps * self._dt_ns
        now = self.get_clock().now().nanoseconds
        return now if now > self._stamp_ns else self._stamp_ns + 1

    def publish_state(self) -> None:
        sim = self.sim
        ns = self._next_stamp()
        self._stamp_ns = ns
        x, y, psi = float(sim.state[0]), float(sim.state[1]), float(sim.state[2])
        if self.clock_pub is not None:
            set_stamp(self._clock_msg.clock, ns)
            self.clock_pub.publish(self._clock_msg)
        m = self._odom
        set_stamp(m.header.stamp, ns)
        m.header.frame_id = self.params["map_frame"]
        m.child_frame_id = self.params["base_frame"]
        m.pose.pose.position.x = x
        m.pose.pose.position.y = y
        qz, qw = yaw_to_quaternion(psi)
        m.pose.pose.orientation.z = qz
        m.pose.pose.orientation.w = qw
        vx, vy = sim.ground_velocity()
        c, s = math.cos(psi), math.sin(psi)
        m.twist.twist.linear.x = c * vx + s * vy      # ground velocity in base_link
        m.twist.twist.linear.y = -s * vx + c * vy
        m.twist.twist.angular.z = sim.accel / sim.airspeed  # yaw rate over the last step (the acceleration flown)
        wx, wy = sim.wind(sim.t)
        w = self._wind
        w.header.stamp = m.header.stamp
        w.header.frame_id = m.header.frame_id
        w.vector.x = float(wx)
        w.vector.y = float(wy)
        self._pub_wall[ns] = time.perf_counter()
        if len(self._pub_wall) > 256:
            del self._pub_wall[next(iter(self._pub_wall))]
        self.odom_pub.publish(m)
        self.wind_pub.publish(w)
        self.wind_arrow.publish(m.header, x, y, wx, wy)

    def _advance(self, accel: float, split: float = 0.0) -> None:
        """One step under ``accel``; with ``0 < split < 1`` the last step's command holds for that
        fraction of it first (``command_timing: arrival``)."""
        sim = self.sim
        a = sim.saturate(accel)
        if a != accel:
            self.counters.bump("cmd_saturated", f"cmd/lateral_accel: accel.linear.y={accel!r} m/s^2 is beyond "
                               f"a_max {sim.a_max} m/s^2; saturated to {a!r}")
        before, self._accel = self._accel, a
        sim.step(a, before, split)
        self._waiting_ticks = 0
        dur = self.params["duration"]
        if dur > 0 and sim.steps >= step_count(dur, sim.sim_dt):  # the engines' definition (core.runner)
            self.finished = True
        self.publish_state()
        self._maybe_diagnostics()

    # ---------------------------------------------------------------- inputs
    HOLD_REPUBLISH = 0.05  # [s, steady] realtime_start: the held initial state this often
    CMD_DRAIN = 1000  # most commands taken per executor wake-up (10 queues of depth 100; ~10 ms)

    def _on_cmd_queue(self, msg: AccelStamped) -> None:
        """The command subscription's callback: this command, then up to ``CMD_DRAIN - 1`` more
        already queued behind it, taken here directly. Under a flood of commands (wrongly
        stamped ones) the executor's per-message cost (a wait-set cycle and a task per
        message) is paid once per queue, not once per message, and the queued ones are taken
        serialized: in lockstep a command is dropped on the stamp read from its first 12
        bytes, deserialized only when it is the step's (benchmarks/cmd_flood.py)."""
        self._on_cmd(msg)
        sub = self._cmd_sub
        try:
            for _ in range(self.CMD_DRAIN - 1):
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, True)  # serialized: the stamp is read unparsed
                if got is None:
                    return
                raw = got[0]
                if self.mode == "lockstep" and not self.finished and len(raw) >= 12 and raw[1] in (0, 1):
                    order = "little" if raw[1] else "big"
                    ns = (int.from_bytes(raw[4:8], order, signed=True) * 1_000_000_000
                          + int.from_bytes(raw[8:12], order))
                    if ns != self.step_ns:
                        self.counters.bump("cmd_other_step")
                        continue
                self._on_cmd(deserialize_message(raw, AccelStamped))
        except Exception:  # noqa: BLE001 - the subscription destroyed under us (shutdown)
            if self.context.ok():
                raise

    def _on_cmd(self, msg: AccelStamped) -> None:
        ns = stamp_ns(msg.header.stamp)
        if self.mode == "lockstep" and ns != self.step_ns and not self.finished:
            # a command of another step (a duplicate after a republish, a late one, a flood of
            # wrongly stamped ones): dropped first, for one comparison (benchmarks/cmd_flood.py)
            self.counters.bump("cmd_other_step")
            return
        a = msg.accel.linear.y
        if not math.isfinite(a):
            self.counters.bump("cmd_rejected", f"cmd/lateral_accel: accel.linear.y={a!r} is not finite; ignored")
            return
        frame = msg.header.frame_id
        if frame not in ("", self.params["base_frame"]):
            self.counters.bump("cmd_rejected", f"cmd/lateral_accel: header.frame_id {frame!r} is not "
                               f"{self.params['base_frame']!r}; ignored")
            return
        wall = self._pub_wall.get(ns)
        if wall is not None and (not self._have_cmd or ns != self._last_latency_ns):
            lat = time.perf_counter() - wall
            self.latencies.append(lat)
            self.latency.add(lat)
            self._last_latency_ns = ns
        if self.finished:
            return
        if self.mode == "lockstep":
            if ns != self.step_ns:
                self.counters.bump("cmd_other_step")  # duplicates after a republish, late commands
                return
            self._have_cmd = True
            self._fresh_cmd_step = self.sim.steps
            self._fallback = None
            self._advance(a)
        else:
            self._have_cmd = True
            self._rt_cmd = (a, self.sim.steps, ns, time.monotonic())

    _last_latency_ns = None

    def _on_complete(self, msg: Bool) -> None:
        self.completed = bool(msg.data)
        if self.completed and self.params["stop_on_complete"] and not self.finished:
            self.finished = True
            self.get_logger().info(f"guidance complete: stopped at t={self.sim.t:.3f} s")
        elif not self.completed and self.finished and self.params["stop_on_complete"]:
            dur = self.params["duration"]
            if not (dur > 0 and self.sim.steps >= step_count(dur, self.sim.sim_dt)):
                self.finished = False  # a new path: fly on
                if self.mode == "lockstep" and self.started:
                    self.publish_state()

    # ---------------------------------------------------------------- lockstep
    def _ready_to_start(self) -> bool:
        """``start_subscribers`` odom subscribers are there (realtime: or ``start_timeout`` passed)."""
        need = self.params["start_subscribers"]
        have = self.odom_pub.get_subscription_count()
        if not need or have >= need:
            if need:
                self.get_logger().info(f"odom has {have} subscriber(s) (start_subscribers {need}): starting")
            return True
        waited = time.monotonic() - self._start_wall
        if waited < self.params["start_timeout"]:
            return False
        if self.mode == "realtime":
            self.counters.bump("start_timeout", f"odom has {have} of start_subscribers {need} subscriber(s) after "
                               f"start_timeout {self.params['start_timeout']} s: starting anyway")
            return True
        if not self._start_warned:
            self._start_warned = True
            self.get_logger().warning(f"odom has {have} of start_subscribers {need} subscriber(s) after "
                                      f"{waited:.1f} s: still waiting (lockstep)")
        return False

    def _try_start(self) -> None:
        if not self._ready_to_start():
            return
        self._start_timer.cancel()
        self.started = True
        self.publish_state()

    def _on_watchdog(self) -> None:
        if not self.started or self.finished:
            return
        # Count watchdog ticks without progress: a long callback elsewhere in this process
        # delays the ticks too, so a command that is already queued is not overtaken.
        self._waiting_ticks += 1
        if self._waiting_ticks < self._timeout_ticks():
            return
        self._waiting_ticks = 0
        if not self._have_cmd:
            if not self.counters.counts.get("waiting_for_first_command"):  # said once, at INFO
                self.get_logger().info(f"no command for t={self.sim.t:.3f} s yet: republishing the state every "
                                       "command_timeout until one comes")
            self.counters.bump("waiting_for_first_command")
            self.publish_state()
            return
        self._advance(self._fallback_command("cmd/lateral_accel: no command for "
                                             f"t={self.sim.t:.3f} s within command_timeout"))

    def _fallback_command(self, why: str) -> float:
        held = (self.sim.steps - self._fresh_cmd_step) * self.sim.sim_dt
        if held <= self.params["command_hold_time"]:
            self._fallback = f"reusing the last command {self._accel:.3f} m/s^2 ({held:.3f} s)"
            self._unguided = False
            self.counters.bump("cmd_timeout_reused", f"{why}: reusing the last command {self._accel:.3f} m/s^2")
            return self._accel
        self._fallback = f"holding zero (stale for {held:.3f} s): flying unguided"
        self._unguided = True
        self.counters.bump("cmd_timeout_zero", f"{why}: stale for {held:.3f} s, holding zero")
        return 0.0

    # ---------------------------------------------------------------- realtime
    def _on_rt_tick(self) -> None:
        if self.finished:
            return
        if not self.started:
            if not self._ready_to_start():
                return
            self.started = True
            self.publish_state()
            return
        now = time.monotonic()
        if self.hold_start and not self._have_cmd:   # the simulation starts with the first command
            if self._hold_wall is None or now - self._hold_wall >= self.HOLD_REPUBLISH:
                if self._hold_wall is None:
                    self.get_logger().info("holding the initial state until the first command (realtime_start)")
                self._hold_wall = now
                self.publish_state()
            return
        why = "cmd/lateral_accel: stale command"
        prev_tick, self._tick_wall = self._tick_wall, now
        if self._rt_cmd is not None:
            a, step, ns, arrival = self._rt_cmd
            age = (self.sim.steps - step) * self.sim.sim_dt
            pose_age = (self._stamp_ns - ns) / 1e9
            if age <= self.params["command_timeout"] and pose_age <= self.params["command_max_age"]:
                self._fresh_cmd_step = self.sim.steps  # the hold counts from the last fresh use
                self._fallback = None
                split = 0.0
                if self.params["command_timing"] == "arrival" and prev_tick is not None and now > prev_tick:
                    split = min(1.0, max(0.0, (arrival - prev_tick) / (now - prev_tick)))
                self._advance(a, split)
                return
            if age <= self.params["command_timeout"]:
                self.counters.bump("cmd_stale")
                why = (f"cmd/lateral_accel: answers the pose stamped {ns / 1e9:.3f} s, {pose_age:.3f} s old "
                       f"(command_max_age {self.params['command_max_age']} s): stale")
        if not self._have_cmd:
            self._advance(0.0)
            return
        self._advance(self._fallback_command(why))

    # ---------------------------------------------------------------- diagnostics
    def _maybe_diagnostics(self) -> None:
        period_steps = max(1, int(round(self.params["diagnostics_period"] / self.sim.sim_dt)))
        if self.sim.steps % period_steps:
            return
        self.publish_diagnostics(self._stamp_ns)

    def health(self):
        values = {"mode": self.mode, "t": self.sim.t, "steps": self.sim.steps, "finished": self.finished,
                  "applied_accel": self._accel, "started": self.started}
        values.update(self.latency.values("latency"))  # the last 1000 odom -> command latencies [ms, wall]
        if not self.started and not self.finished:
            return DIAG_WARN, (f"waiting for {self.params['start_subscribers']} odom subscriber(s) "
                               f"(has {self.odom_pub.get_subscription_count()})"), values
        if self._fallback is not None and not self.finished:
            return (DIAG_ERROR if self._unguided else DIAG_WARN), f"no fresh command: {self._fallback}", values
        if (self.mode == "realtime" and self.started and not self.finished and not self._have_cmd
                and not self.hold_start and self.sim.t > self.params["command_timeout"]):
            return DIAG_ERROR, (f"no command yet: flying unguided for {self.sim.t:.2f} s since the start "
                                f"(command_timeout {self.params['command_timeout']} s)"), values
        return DIAG_OK, "ok", values

    def latency_stats(self) -> dict:
        """Odom -> command latency (wall) over the run: count, median (= p50), p95, p99, max [s]."""
        st = RollingStats(len(self.latencies) or 1)
        for v in self.latencies:
            st.add(v)
        out = st.summary()
        if out["count"]:
            out["median"] = out["p50"]
        return out


main = main_for(UavSimulatorNode)

if __name__ == "__main__":
    main()
