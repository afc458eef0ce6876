"""Closed-loop scenario runner (the ``core`` engine).

Per sim step at ``t = k * sim_dt``:

1. the virtual target advances from the true pose; if the task is complete the run ends;
2. on a control tick (every ``control_dt / sim_dt`` steps) the controller computes a
   command from the pose, the target state and the wind estimate of this step; the
   command is held until the next tick;
3. the row ``t, pose, command, target, score cost, true wind, estimate`` is recorded;
4. the simulator advances one ``sim_dt`` and the NDO (if any) takes the new pose.

The score is the scenario's score cost summed over the recorded sim steps (paper
Tables 2, 4, 6). The ROS engine reproduces this order over topics and records with
the same :class:`Recorder`.
"""

from __future__ import annotations

import math
import struct
import time
from array import array
from dataclasses import dataclass, field

import numpy as np

from .costs import CostModel
from .l1_guidance import L1Guidance
from .mppi import MPPI
from .npfg import NPFG
from .observer import DisturbanceObserver
from .smoothness import command_smoothness
from .path import Path, TargetState, VirtualTarget
from .stall_watchdog import ERROR, arc_position
from .pursuit import PursuitGuidance
from .scenario import RunSpec, Scenario
from .simulator import Simulator

COLUMNS = ("t", "x", "y", "heading", "accel_cmd", "target_x", "target_y", "cost",
           "wind_x", "wind_y", "wind_est_x", "wind_est_y")


def step_count(duration: float, sim_dt: float) -> int:
    """The number of sim steps of a run of ``duration`` [s]: ``duration / sim_dt`` to the nearest
    whole number, ties up, computed in integer nanoseconds (the stamps' unit).

    The one definition used by the core engine, the ROS engine's recorder and the
    ``uav_simulator`` node (which stops after this many steps): a duration that is not a whole
    number of steps (2.015 s at 0.01 s) gives the same count everywhere.
    """
    dt_ns = int(round(float(sim_dt) * 1e9))
    dur_ns = int(round(float(duration) * 1e9))
    if dt_ns <= 0:
        raise ValueError(f"sim_dt: must be >= 1 ns, got {sim_dt!r}")
    return (dur_ns + dt_ns // 2) // dt_ns


class Recorder:
    """Collects per-step rows and turns them into a :class:`RunResult`.

    Rows go into a float64 array grown by doubling: 96 bytes a step (12 columns), the least
    a run's result holds (a list of tuples of Python floats took ~0.5 KiB a step); a row is packed into it as
    C doubles (``struct``: each value's ``float``, what assigning the row to the array stores, without NumPy's
    cost per call). The score's stage cost of a row (column ``cost``) is computed when the rows are read, for
    every row not yet priced at once (the score's own array arithmetic, each row's value the one a row alone
    gets): a step records numbers only.
    """

    _ROW = struct.Struct(f"={len(COLUMNS)}d")

    def __init__(self, score: CostModel, path: Path, sim_dt: float | None = None):
        self.score = score
        self.path = path
        self.sim_dt = sim_dt   # [s] the step of the rows (the command's smoothness); None: from the rows' times
        self._segments = path.segments()
        self._data = np.empty((256, len(COLUMNS)))
        self._seg = array("q")  # each row's target segment (the stage cost's)
        self.n_rows = 0
        self._priced = 0       # rows whose cost is computed
        self.mppi_times = []
        self.ess = []
        self.predictions = []  # (t, (N+1, 3)) every few control steps, for plots

    def record(self, t, state, accel, target: TargetState, wind, wind_est):
        seg = target.seg
        ax, ay, dx, dy, _ = self._segments[seg]
        s = float(target.s)
        n = self.n_rows
        if n == self._data.shape[0]:
            grown = np.empty((2 * n, len(COLUMNS)))
            grown[:n] = self._data
            self._data = grown
        self._ROW.pack_into(self._data, n * self._ROW.size, t, state[0], state[1], state[2], accel, ax + s * dx,
                            ay + s * dy, 0.0, wind[0], wind[1], wind_est[0], wind_est[1])
        self._seg.append(seg)
        self.n_rows = n + 1

    @property
    def rows(self) -> np.ndarray:
        """The recorded rows, ``(n, len(COLUMNS))``."""
        n, k = self.n_rows, self._priced
        if k < n:
            d = self._data[k:n]
            c = {name: d[:, i] for i, name in enumerate(COLUMNS)}
            cost = self.score.stage(self.path.arrays(np), c["x"], c["y"], c["heading"], c["target_x"], c["target_y"],
                                    np.frombuffer(self._seg[k:n], dtype=np.int64), c["accel_cmd"],
                                    wind=(c["wind_x"], c["wind_y"]))
            d[:, COLUMNS.index("cost")] = np.broadcast_to(cost, (n - k,))
            self._priced = n
        return self._data[:self.n_rows]

    def result(self, name, controller, completed, time_to_complete, wall_time_s) -> "RunResult":
        data = self.rows.copy()
        series = {c: data[:, i] for i, c in enumerate(COLUMNS)}
        xte = self.path.distance(series["x"], series["y"]) if len(data) else np.zeros(0)
        dt = self.sim_dt or (float(series["t"][1] - series["t"][0]) if len(data) > 1 else 1.0)
        return RunResult(
            name=name, controller=controller, cost_sum=float(series["cost"].sum()),
            completed=bool(completed), time_to_complete=time_to_complete,
            max_cross_track_error=float(xte.max()) if len(xte) else 0.0,
            mean_cross_track_error=float(xte.mean()) if len(xte) else 0.0,
            max_abs_accel=float(np.abs(series["accel_cmd"]).max()) if len(data) else 0.0,
            wall_time_s=float(wall_time_s),
            mppi_ms_per_iteration=(float(np.median(self.mppi_times)) * 1e3 if self.mppi_times else None),
            series=series, ess=np.array(self.ess), predictions=self.predictions,
            smoothness=command_smoothness(series["accel_cmd"], dt))


@dataclass
class RunResult:
    name: str
    controller: str
    cost_sum: float
    completed: bool
    time_to_complete: float | None
    max_cross_track_error: float
    mean_cross_track_error: float
    max_abs_accel: float
    wall_time_s: float
    mppi_ms_per_iteration: float | None
    series: dict = field(repr=False, default_factory=dict)
    ess: np.ndarray = field(repr=False, default=None)
    predictions: list = field(repr=False, default_factory=list)
    cost_to_go: dict | None = field(repr=False, default=None)  # the grids of the cost_to_go term, if any
    smoothness: dict = field(repr=False, default_factory=dict)  # core.smoothness.SMOOTHNESS_METRICS of the command
    loop_time_s: float | None = field(repr=False, default=None)  # of wall_time_s: the steps alone (run_closed_loop;
    # the rest is the controller's construction, its first solve's compilation and set-up, and the scoring)

    SUMMARY_KEYS = ("name", "controller", "cost_sum", "completed", "time_to_complete", "max_cross_track_error",
                    "mean_cross_track_error", "max_abs_accel", "wall_time_s", "mppi_ms_per_iteration")

    def summary(self) -> dict:
        return {**{k: getattr(self, k) for k in self.SUMMARY_KEYS}, **self.smoothness}


def make_controller(scn: Scenario, run: RunSpec, device: str = "cpu", seed: int = 0, backend: str = "auto"):
    """The controller object of a run: :class:`MPPI`, :class:`PursuitGuidance`, :class:`L1Guidance`
    or :class:`NPFG`."""
    if run.controller == "mppi":
        return MPPI(run.mppi, run.cost, scn.path, scn.airspeed, scn.look_ahead, device=device, seed=seed,
                    backend=backend)
    if run.controller == "l1":
        return L1Guidance(scn.airspeed, scn.a_max, run.l1)
    if run.controller == "npfg":
        return NPFG(scn.path, scn.airspeed, scn.a_max, run.npfg, look_ahead=scn.look_ahead)
    return PursuitGuidance(run.pursuit_gain, scn.airspeed, scn.look_ahead, scn.a_max)


def control_period_steps(scn: Scenario, run: RunSpec) -> int:
    """Sim steps per control period (1 for the guidance laws: pursuit, L1, NPFG)."""
    if run.controller != "mppi":
        return 1
    return max(1, int(round(run.mppi.control_dt / scn.sim_dt)))


def compute_command(controller, state, target: TargetState, target_point, wind_est, flown: float = 0.0):
    """``(accel, mppi_result_or_None)`` for any controller type (L1 and NPFG use the wind estimate; MPPI the
    acceleration ``flown`` now as well, the roll state of its rollouts' vehicle)."""
    if isinstance(controller, MPPI):
        res = controller.command((state[0], state[1], state[2], flown), target, wind_est)
        return res.accel, res
    if isinstance(controller, L1Guidance):
        return controller.command(state[0], state[1], state[2], target_point[0], target_point[1], wind_est), None
    if isinstance(controller, NPFG):
        return controller.command(state[0], state[1], state[2], target.seg, wind_est, target.s), None
    return controller.command(state[0], state[1], state[2], target_point[0], target_point[1]), None


def run_closed_loop(scn: Scenario, run: RunSpec, device: str = "cpu", seed: int = 0, backend: str = "auto",
                    progress=None, keep_predictions: int = 10, watchdog=None) -> RunResult:
    """Fly one run of a scenario in the core engine and score it.

    ``watchdog`` (optional, a :class:`~mppi_guidance_ros.core.stall_watchdog.StallWatchdog`) is fed the
    virtual target's arc position every sim step; when it reaches ERROR the run ends there, not
    completed (``watchdog.status`` says why): a stalled mission is not flown to ``duration``."""
    wall0 = time.perf_counter()
    sim = Simulator(scn.airspeed, scn.sim_dt, scn.initial_state, run.wind, scn.a_max, scn.vehicle)
    target = VirtualTarget(scn.path, scn.look_ahead)
    ndo = DisturbanceObserver(scn.airspeed, *run.ndo_gain) if run.wind_estimate == "ndo" else None
    if ndo:
        ndo.reset(*sim.pose, t=0.0)
    controller = make_controller(scn, run, device, seed, backend)
    period = control_period_steps(scn, run)
    rec = Recorder(scn.score, scn.path, scn.sim_dt)
    n_steps = step_count(scn.duration, scn.sim_dt)
    if progress is not None:
        progress(0.0)
    accel, completed, t_done = 0.0, False, None
    ctrl_calls = 0
    wind, truth = run.wind, run.wind_estimate == "truth"
    # MPPI takes the pose as an array (sim.state), its elements NumPy float64 scalars: with float32 arrays these
    # promote to float64 where Python floats do not (NEP 50); the guidance laws compute on floats alone
    pose_array = isinstance(controller, MPPI)
    loop0 = time.perf_counter()
    for k in range(n_steps):
        t = sim.t
        x, y, _ = state = sim.pose
        ts = target.update(x, y)
        if target.complete(x, y):
            completed, t_done = True, t
            break
        if watchdog is not None and watchdog.update(t, arc_position(scn.path, ts)).level >= ERROR:
            break
        wind_true = wind(t)
        if truth:
            west = wind_true
        elif ndo is not None:
            west = ndo.estimate()
        else:
            west = (0.0, 0.0)
        if k % period == 0:
            accel, res = compute_command(controller, np.array(state) if pose_array else state, ts, target.point, west,
                                         sim.accel)
            if res is not None:
                rec.mppi_times.append(res.solve_time_s)
                rec.ess.append(res.ess)
                if keep_predictions and ctrl_calls % max(1, keep_predictions) == 0:
                    rec.predictions.append((t, res.optimal_trajectory))
            ctrl_calls += 1
        accel = sim.saturate(accel)
        rec.record(t, state, accel, ts, wind_true, west)
        sim.step(accel)
        new = sim.pose
        if ndo is not None:
            ndo.update(new[0], new[1], new[2], sim.t)
        if progress is not None and k % 50 == 0:
            progress((k + 1) / n_steps)
    loop_s = time.perf_counter() - loop0
    if progress is not None:
        progress(1.0)
    res = rec.result(run.name, run.controller, completed, t_done, time.perf_counter() - wall0)
    res.loop_time_s = loop_s
    if isinstance(controller, MPPI) and controller.cost_to_go is not None:
        res.cost_to_go = controller.cost_to_go.report()
    return res


def run_scenario(scn: Scenario, device: str = "cpu", seed: int = 0, backend: str = "auto", progress=None,
                 runs=None) -> list[RunResult]:
    """Every run of a scenario (or those named in ``runs``)."""
    out = []
    for r in scn.runs:
        if runs and r.name not in runs:
            continue
        cb = (lambda f, name=r.name: progress(name, f)) if progress else None
        out.append(run_closed_loop(scn, r, device, seed, backend, cb))
    return out


def finite_or_none(v):
    return None if v is None or not math.isfinite(v) else v
