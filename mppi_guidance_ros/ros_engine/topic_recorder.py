""":class:`TopicRecorder`: one run rebuilt from the topics and scored with the core :class:`Recorder`."""

from __future__ import annotations

import time

from geometry_msgs.msg import AccelStamped, Vector3Stamped
from nav_msgs.msg import Odometry

from ..core.path import VirtualTarget
from ..core.runner import Recorder, RunResult, step_count
from ..core.scenario import RunSpec, Scenario
from ..nodes.base import GuidanceNode
from ..nodes.conventions import RECORD_QOS
from ..nodes.conversions import quaternion_to_yaw


class TopicRecorder(GuidanceNode):
    """Records one run from the topics and scores it with the core :class:`Recorder`.

    Subscribes ``odom``, ``cmd/lateral_accel``, ``wind/true`` and (``wind_estimate``
    ``ndo``) ``wind/estimate``. Rows are indexed by step ``k = stamp / sim_dt``. The
    target column and the completion test come from a core :class:`VirtualTarget` fed
    with the recorded poses in order (the same update the ``virtual_target`` node runs).
    The run is over at completion (rows ``0..k_done-1``, as the core engine) or after
    ``duration``; :attr:`done` turns true once every row up to there is complete.
    ``strict=False`` (realtime mode) fills a missing command or estimate with the last one.

    Memory is bounded by the result itself: a row is scored into the core :class:`Recorder`
    (96 bytes) as soon as it is complete (strict) or :attr:`FILL_LAG` steps old (not strict),
    and its messages are dropped; of the MPPI results only the solve time, the ESS and every
    ``keep_predictions``-th predicted trajectory are kept.
    """

    FILL_LAG = 200  # steps: not strict, a row this old is filled with the last command / estimate

    def __init__(self, scn: Scenario, run: RunSpec, node_name: str = "recorder", strict: bool = True,
                 progress=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self.scn, self.run_spec, self.strict, self.progress = scn, run, strict, progress
        self.dt_ns = int(round(scn.sim_dt * 1e9))
        self.n_steps = step_count(scn.duration, scn.sim_dt)
        self.target = VirtualTarget(scn.path, scn.look_ahead)
        self.poses, self.targets, self.cmds, self.winds, self.ests = {}, {}, {}, {}, {}
        self.mppi = []                 # (k, solve_time_s, ess, trajectory or None), from the controller's hook
        self.keep_predictions = 10
        self.rec = Recorder(scn.score, scn.path, scn.sim_dt)
        self.row_k = 0                 # rows 0..row_k-1 are scored into self.rec, their messages dropped
        self._fill = (0.0, (0.0, 0.0), (0.0, 0.0))  # last accel, wind, estimate (the fill of missing ones)
        self.next_k = 0                # next pose the virtual target takes
        self.k_end = None
        self.completed = False
        self.gaps = 0
        self.last_progress = time.perf_counter()
        self.create_subscription(Odometry, "odom", self._on_odom, RECORD_QOS)
        self.create_subscription(AccelStamped, "cmd/lateral_accel", self._on_cmd, RECORD_QOS)
        self.create_subscription(Vector3Stamped, "wind/true", self._on_wind, RECORD_QOS)
        if run.wind_estimate == "ndo":
            self.create_subscription(Vector3Stamped, "wind/estimate", self._on_est, RECORD_QOS)
        self.done = False
        self.on_done = None            # called once when the run is complete
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

    def _set_done(self) -> None:
        self.done = True
        if self.on_done is not None:
            self.on_done()

    def _k(self, stamp) -> int:
        ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        return (ns + self.dt_ns // 2) // self.dt_ns

    def _on_odom(self, msg: Odometry) -> None:
        k = self._k(msg.header.stamp)
        if k < self.next_k or self.k_end is not None:
            return  # a republished state
        if k > self.next_k:
            self.gaps += 1  # lost poses: the target column can't follow; flagged in the result
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        x, y = p.x, p.y
        self.poses[k] = (x, y, quaternion_to_yaw(q.x, q.y, q.z, q.w))
        self.next_k = k + 1
        self.last_progress = time.perf_counter()
        if k >= self.n_steps:
            self.k_end = self.n_steps
        else:
            ts = self.target.update(x, y)
            if self.target.complete(x, y):
                self.k_end, self.completed = k, True
            else:
                self.targets[k] = ts
        if self.progress is not None and k % 50 == 0:
            self.progress(min(1.0, (k + 1) / max(1, self.n_steps)))
        self._check()

    def _on_cmd(self, msg: AccelStamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:            # (a command for a row already scored is a republish)
            self.cmds[k] = msg.accel.linear.y
            self._check()

    def _on_wind(self, msg: Vector3Stamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:
            self.winds[k] = (msg.vector.x, msg.vector.y)
            self._check()

    def _on_est(self, msg: Vector3Stamped) -> None:
        k = self._k(msg.header.stamp)
        if k >= self.row_k:
            self.ests[k] = (msg.vector.x, msg.vector.y)
            self._check()

    def _estimate(self, k):
        west = self.run_spec.wind_estimate
        if west == "truth":
            return self.winds.get(k)
        if west == "ndo":
            return self.ests.get(k)
        return (0.0, 0.0)

    def missing(self, upto: int | None = None) -> list[str]:
        """What is still missing for rows ``0..upto-1`` (default: up to the end)."""
        n = self.k_end if upto is None else upto
        if n is None:
            return [f"end of run (last pose k={self.next_k - 1})"]
        out = []
        for k in range(self.row_k, n):  # rows before row_k are complete (scored)
            for name, have in (("odom", k in self.poses), ("cmd", k in self.cmds), ("wind/true", k in self.winds),
                               ("wind/estimate", self._estimate(k) is not None)):
                if not have:
                    out.append(f"{name}@k={k}")
        return out

    def _score_rows(self, final: bool = False) -> None:
        """Score every row that is complete (or, not strict, old enough / the run over) and drop its
        messages. A row waits for its pose, command, true wind and estimate; a gap in the poses
        (never filled: poses arrive in order) is skipped only at the end (``final``)."""
        scn = self.scn
        end = self.k_end if self.k_end is not None else self.next_k
        accel, wind, west = self._fill
        while self.row_k < end:
            k = self.row_k
            if k not in self.poses:
                if not final:
                    return
                self.row_k += 1
                continue
            have = k in self.cmds and k in self.winds and self._estimate(k) is not None
            if not have and not (final or (not self.strict and k < self.next_k - self.FILL_LAG)):
                break
            accel = self.cmds.pop(k, accel)
            accel = max(-scn.a_max, min(scn.a_max, float(accel)))
            e = self._estimate(k)
            wind = self.winds.pop(k, wind)
            west = e if e is not None else west
            self.ests.pop(k, None)
            self.rec.record(k * scn.sim_dt, self.poses.pop(k), accel, self.targets.pop(k), wind, west)
            self.row_k += 1
        self._fill = (accel, wind, west)

    def _check(self) -> None:
        if self.done:
            return
        self._score_rows()
        if self.k_end is None:
            return
        if not self.strict:
            if all(k in self.poses for k in range(self.row_k, self.k_end)):
                self._set_done()
            return
        if self.row_k >= self.k_end:
            self._set_done()

    def on_mppi_result(self, ns: int, res) -> None:
        """In-process hook of the MPPI node: solve times, ESS and predictions per control call."""
        k = (ns + self.dt_ns // 2) // self.dt_ns
        keep = self.keep_predictions and len(self.mppi) % max(1, self.keep_predictions) == 0
        self.mppi.append((k, res.solve_time_s, res.ess, res.optimal_trajectory if keep else None))

    def result(self, wall_time_s: float, keep_predictions: int = 10) -> RunResult:
        scn, run = self.scn, self.run_spec
        if self.gaps:
            self.get_logger().warning(f"{self.gaps} gap(s) in the recorded poses: the target and cost columns "
                                      "after a gap are approximate")
        self._score_rows(final=True)
        rec = self.rec
        n = self.k_end if self.k_end is not None else self.next_k
        # Solves at steps the core engine would not reach (after the end) are dropped.
        rec.mppi_times, rec.ess, rec.predictions = [], [], []
        for k, solve_time, ess, traj in sorted(self.mppi, key=lambda e: e[0]):
            if k >= n:
                continue
            rec.mppi_times.append(solve_time)
            rec.ess.append(ess)
            if traj is not None:
                rec.predictions.append((k * scn.sim_dt, traj))
        t_done = self.k_end * scn.sim_dt if self.completed else None
        return rec.result(run.name, run.controller, self.completed, t_done, wall_time_s)
