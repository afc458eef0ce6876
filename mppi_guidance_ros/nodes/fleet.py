"""Fleet mode of ``mppi_controller``: one node serves several namespaced vehicles, one batched solve per tick.

With ``vehicles: [uav1, uav2, ...]`` the controller subscribes, for each vehicle ``v``, the topics a
single controller in namespace ``v`` would (``v/odom``, ``v/virtual_target``, ``v/wind/estimate``,
``v/path``, ``v/guidance/complete``) and publishes ``v/cmd/lateral_accel`` (and, with
``publish_setpoints``, ``v/cmd/yaw_rate``, ``v/cmd/bank_angle``, ``v/cmd/roll_setpoint``) and
``v/<node name>/optimal_path``. Each vehicle (:mod:`.fleet_vehicle`) has its own :class:`GuidanceInputs`
(stamp pairing, staleness, the command output), created on a :class:`VehicleView` of the node that puts the
vehicle's name in front of every relative topic name.

The solve is the campaign engine's batched MPPI step (``core/campaign``): on the CPU
:class:`~mppi_guidance_ros.core.campaign.engine.CpuBatchedMPPI` (the array backend's float64
arithmetic with a vehicle axis), on CUDA
:class:`~mppi_guidance_ros.core.campaign.batched_cuda.CudaBatchedMPPI` (one fused launch over
vehicles x K samples). Vehicle ``i`` (0-based, in the order of ``vehicles``) has seed ``seed + i``,
its own control sequence and noise stream, so its commands are those of a single controller
with that seed (CPU: ``backend: array``, bit for bit: one array engine, core/array_engine.py; CUDA: the
fused kernel with ``MPPI_CUDA_GROUP=1``, as the campaign tests).

Real time (``mode: realtime``, or ``auto`` without ``use_sim_time``; :mod:`.fleet_realtime`): as soon as a
due pose is in and the worker is idle, the newest due pose of every vehicle goes to one worker thread for one
batched solve (the poses that come meanwhile, in the batch right after), each from its pose predicted forward
by its recent latency.

Pairing (lockstep): a vehicle's pose that is due for a new solution (``control_dt`` since its
last one; between ticks it gets its held command at once) waits; the waiting poses are solved in
one batched call as soon as every *live* vehicle (a path, odometry seen and not stale, mission
not complete) has delivered its inputs of the oldest waiting stamp (or a later one), or once the
oldest has waited ``fleet_max_wait`` (steady clock): then the vehicles that are in are solved
without the others. Vehicles on different paths are one call (each flight reads its own path, a
:class:`~mppi_guidance_ros.core.path.PathBatch`; equal waypoints share one); vehicles in their first step after a
cold start (``warmup_iterations``) are solved in a call of their own in the same tick.

On the CPU with ``backend: auto`` (numba importable) or ``jit``, each vehicle runs its own MPPI on the
fused CPU kernel, one after the other within the tick (one vehicle's kernel already uses every
core); vehicle ``i`` then flies exactly the commands of a single jit controller with seed ``i``, every
setting included (the cost-to-go term with a grid worker per vehicle, the re-warm, the plan's margin, the roll
model and both smoothings). The batched solves (``backend: array`` on the CPU, the fused kernel on CUDA) refuse
those by name (``core/settings.py``, the rows' ``refused``).

Refused at start, with the reason (docs/NODES.md, "Fleet"): ``deadline_policy: adapt`` (the batch
does not shrink its work), ``on_complete: loiter``, ``publish_candidates``, backend ``array`` on CUDA,
vehicle names that are not single ROS name tokens or repeat.
"""

from __future__ import annotations

import os
import time
import traceback

import numpy as np

from ..core.backend import resolve_device
from ..core.validation import ConfigError
from ..core.limits import lo_hi
from ..core.mppi import resolve_backend
from ..core.mppi_result import predict_trajectory
from ..core.path import PathBatch
from .conventions import LOCATE_TOL
from .diagnostics import DIAG_OK
from .fleet_health import FleetHealth
from .fleet_sequences import FleetSequences
from .fleet_inputs import InputDrain, drain_enabled
from .fleet_jit import JitVehicles
from .fleet_realtime import FleetRealtime
from .fleet_vehicle import Vehicle
from .inputs import PENDING

GRIDS_ENV = "MPPI_FLEET_GRIDS"   # "worker": a real-time CUDA fleet's grids in a worker process per vehicle


class FleetControl(FleetHealth, FleetSequences):
    """Fleet mode of an ``MppiControllerNode`` (see the module docstring). The node hands it its
    ``watchdog``, ``health`` and ``on_time_base_reset``."""

    def __init__(self, node, vehicles):
        self.node = node
        self.locate_tol = LOCATE_TOL
        p = node.params
        self.max_wait = float(node.get_parameter("fleet_max_wait").value)
        why = self._unsupported(p, node)
        if why:
            raise ConfigError(f"vehicles: fleet mode {why}")
        hi = lo_hi("seed")[1]
        if int(p["seed"]) + len(vehicles) - 1 > hi:
            raise ConfigError(f"seed: {p['seed']} + {len(vehicles) - 1} (vehicle i has seed + i) exceeds {hi}")
        notes = []
        self.device = resolve_device(p["device"], log=notes.append)
        self.device_note = notes[-1] if notes else ""
        backend = resolve_backend(p["backend"], self.device)  # auto: jit on the CPU when numba imports
        # CPU: each vehicle's own fused CPU kernel (jit), one after the other in the tick (one vehicle's
        # kernel already uses every core: batching them buys nothing), or the batched NumPy solver (array).
        self.jit = self.device == "cpu" and backend == "jit"
        self.jit_vehicles = JitVehicles(self, len(vehicles)) if self.jit else None   # jit: each vehicle's MPPI
        if self.device == "cuda" and backend not in ("auto", "kernel"):
            raise ConfigError(f"backend: fleet mode on CUDA runs the batched fused kernel; {p['backend']!r} is not "
                              "supported (use auto or kernel)")
        if not self.jit:   # the per-vehicle jit path and the CPU batched solve fly every setting; the kernel refuses
            from ..core.settings import refused_by, refused_values  # noqa: PLC0415

            engine = "batched_cuda" if self.device == "cuda" else "batched_cpu"
            for key, why in refused_by(engine, "cost").items():
                value = getattr(node.cost, key)
                if value:
                    raise ConfigError(f"cost.{key}: fleet mode's batched solve ({backend} on {self.device}) does not "
                                      f"fly it ({why}), got {value!r}; set it to 0, or fly the fleet on the CPU")
            for key, why in refused_values(node.config, engine).items():
                raise ConfigError(f"{key}: fleet mode's batched solve ({backend} on {self.device}) does not fly "
                                  f"it ({why}), got {getattr(node.config, key)!r}; set it to 0, or fly the fleet on "
                                  "the CPU")
        if self.device == "cuda":
            from ..core.mppi import missing_features  # noqa: PLC0415

            missing = missing_features(node.cost, "kernel")
            if missing:
                raise ConfigError(f"cost.type: fleet mode on CUDA runs the batched fused kernel, which lacks the cost "
                                  f"terms {', '.join(missing)} of cost {p['cost.type']!r} (use device cpu)")
        self.last_split = None       # the last tick's batched calls: (steps before, device, steps after) [s]
        self.solvers = {}            # path key -> batched solver over every vehicle
        self._shared = None          # CPU: (U, rngs) of every vehicle; CUDA: the device U
        self._steps = None           # every vehicle's per-step state (core/mppi_steps.py FlightSteps), any path
        self._flow_level = DIAG_OK   # flow_health's level at the last watchdog
        self._key = None             # (config, cost, airspeed, look_ahead) the solvers were built for
        self.n_vehicles = len(vehicles)
        if self.jit:  # compile (or load) the CPU kernel before any vehicle's topic exists (nodes/mppi_controller.py)
            node.compile_backend("jit")
        self.rt = None               # real time (nodes/fleet_realtime.py)
        self._optimal_later = []     # real time: the optimal paths to publish once the worker's batch is done
        use_sim_time = bool(node.get_parameter("use_sim_time").value)
        self.realtime = p["mode"] == "realtime" or (p["mode"] == "auto" and not use_sim_time)
        self.drain = InputDrain(node) if self.realtime and drain_enabled() else None   # inputs read at the tick
        try:
            self._build(node, p, vehicles)
        except BaseException:
            if self.drain is not None:
                self.drain.close()
            raise

    def _build(self, node, p, vehicles) -> None:
        self.vehicles = [Vehicle(self, i, n) for i, n in enumerate(vehicles)]
        self.pending = {}            # index -> (ns, state, TargetState, wind, steady time)
        self.ticks = 0               # batched calls
        self.partial_ticks = 0       # calls made while a live vehicle was not in (fleet_max_wait)
        self.solve_times = []        # [s] per tick, every call of the tick together
        self.last_batch = 0
        self.solver_errors = 0
        self.fallback_reason = None
        self._failing = False
        node.device, node.backend = self.device, ("per-vehicle jit" if self.jit else
                                                  "batched " + ("kernel" if self.device == "cuda" else "array"))
        if self.realtime:
            self.rt = FleetRealtime(self)
        if p["device"] == "auto" and self.device == "cpu":
            node.get_logger().warning(f"{self.device_note}: falling back to the CPU")
        node.get_logger().info(f"fleet of {len(vehicles)} ({', '.join(vehicles)}): MPPI K={p['samples']} "
                               f"N={p['horizon']} control_dt={p['control_dt']} s, one solve per tick on "
                               f"{self.device} ({node.backend}), seeds {p['seed']}..{int(p['seed']) + len(vehicles) - 1}, "
                               + ("realtime" if self.realtime else "lockstep"))

    @staticmethod
    def _unsupported(p, node) -> str | None:
        if p["deadline_policy"] == "adapt":
            return ("does not shrink its work to a deadline, got deadline_policy 'adapt'; set deadline_policy: none "
                    "and size K x N for the fleet (the tick's solve time is on /diagnostics)")
        if p["on_complete"] == "loiter":
            return ("does not loiter after guidance/complete (the batch flies the vehicles' paths), got on_complete "
                    "'loiter'; set on_complete: zero or stop")
        if p["publish_candidates"]:
            return "keeps no sampled rollouts, got publish_candidates true; set it false"
        return None

    # ---------------------------------------------------------------- solvers
    def _sync_config(self) -> None:
        """New tunables (the node's ``_apply`` built them): rebuild the solvers, keep each vehicle's state
        (its sequence clipped to the new ``a_max``, as ``MPPI.update_config``)."""
        n = self.node
        key = (n.config, n.cost, n.params["airspeed"], n.params["look_ahead"])
        if self._key is not None and all(a is b for a, b in zip(key, self._key)):
            return
        self._key = key
        self.solvers.clear()
        if self.jit:   # as the single controller's _apply
            self.jit_vehicles.update_config(n.config, n.cost, n.params["airspeed"], n.params["look_ahead"])
        if self._shared is not None:
            if self.device == "cpu":
                np.clip(self._shared[0], -n.config.a_plan, n.config.a_plan, out=self._shared[0])
            else:
                self._shared[:] = self._shared.clip(-n.config.a_plan, n.config.a_plan)
        if self._steps is not None:
            self._steps.update_config(n.config, n.cost)
        for v in self.vehicles:
            if v.tracker is not None:
                v.tracker.look_ahead = n.params["look_ahead"]

    def solver_for(self, key, path):
        """The per-vehicle jit's group of ``path`` (keyed by its waypoints ``key``)."""
        self._sync_config()
        s = self.solvers.get(key)
        if s is None:
            s = self.solvers[key] = self.jit_vehicles.group(path)
        return s

    def accept_path(self, v: Vehicle, key, path) -> None:
        """Whether vehicle ``v`` can fly ``path`` (raises the reason: e.g. the kernel's shared memory); the batched
        solver over every vehicle's path with this one is built now (executor thread), not in a tick."""
        if self.jit:
            self.solver_for(key, path)
        else:
            self.batch_solver({v.index: (key, path)})

    def batch_solver(self, override=None):
        """The batched solver over every vehicle's path (one call per tick whatever the paths: each flight reads
        its own, a :class:`~mppi_guidance_ros.core.path.PathBatch`); ``override`` ``{index: (key, path)}``: in
        place of those vehicles' own. A vehicle without a path has a row on another vehicle's (never solved)."""
        self._sync_config()
        rows = self._batch_rows(override)
        if rows is None:
            raise ConfigError("fleet: no vehicle has a path yet")
        key = tuple(k for k, _ in rows)
        s = self.solvers.get(key)
        if s is not None:
            return s
        one = {}
        paths = [one.setdefault(k, p) for k, p in rows]   # one Path a key: its geometry once in the batch
        path = paths[0] if len(one) == 1 else PathBatch(paths)
        n, F = self.node, self.n_vehicles
        args = ([n.config] * F, [int(n.params["seed"]) + i for i in range(F)], n.cost, path, n.params["airspeed"],
                n.params["look_ahead"])
        if self.device == "cuda":
            from ..core.campaign.batched_cuda import CudaBatchedMPPI  # noqa: PLC0415

            s = CudaBatchedMPPI(*args, block=128, cost_to_go_mode=self.cost_to_go_mode)
            if self._shared is None:
                self._shared = s.device_sequences
            s.use_sequences(self._shared)
            self._share_steps(s)
        else:
            from ..core.campaign.engine import CpuBatchedMPPI  # noqa: PLC0415

            s = CpuBatchedMPPI(*args, cost_to_go_mode=self.cost_to_go_mode)
            if self._shared is None:
                self._shared = (s.U, s.rngs)
            s.U, s.rngs = self._shared   # (the vehicles' plans and noise, on any path)
            self._share_steps(s)
        self.solvers[key] = s
        return s

    def prepare_device(self) -> None:
        """CUDA: build the batched kernel of the node's cost (and the GPU grid thread's sweep) at configure (unmanaged:
        as the node is made), before any vehicle's input is read (a first start compiles them: a flying fleet would
        wait for its first commands)."""
        if self.device != "cuda" or self.jit:
            return
        from ..core.campaign.batched_cuda import prepare  # noqa: PLC0415

        n, log = self.node, self.node.get_logger()
        log.info("preparing the batched kernel (a first start on this machine compiles it, later ones load it)")
        grids = bool(n.cost.cost_to_go) and self.cost_to_go_mode == "device"
        try:
            took = prepare(n.config, n.cost, n.params["airspeed"], n.params["look_ahead"], value_grids=grids)
        except Exception as exc:  # noqa: BLE001 - as a failed solve: the fleet flies on the CPU
            self._to_cpu(exc, " building its kernel")
            return
        log.info(f"batched kernel{' and the grid sweep' if grids else ''} ready in {took:.2f} s")

    @property
    def cost_to_go_mode(self) -> str:
        """The batched solves' grids: in the tick in lockstep (deterministic); in real time (a grid takes longer than
        a control period) on CUDA the process's GPU grid thread, every vehicle's requests batched
        (core/value_service.py), on the CPU a worker process per vehicle."""
        if not self.realtime:
            return "lockstep"
        if os.environ.get(GRIDS_ENV, "").strip().lower() == "worker":   # (a comparison: benchmarks/fleet_flight.py)
            return "worker"
        return "device" if self.device == "cuda" else "worker"

    def _share_steps(self, s) -> None:
        """Solver ``s`` (of one path) uses the vehicles' one per-step state (their warm-up rule, filter, grids)."""
        if self._steps is None:
            self._steps = s.steps
        s.steps = self._steps

    def _batch_rows(self, override=None):
        """Each vehicle's ``(path key, path)`` in the batch (``override``'s in place of those vehicles' own; one
        without a path on the first vehicle's that has one), or ``None`` while none has a path."""
        rows = [(override or {}).get(v.index, (v.path_key, v.path)) for v in self.vehicles]
        given = [r for r in rows if r[1] is not None]
        return [r if r[1] is not None else given[0] for r in rows] if given else None

    def prune_solvers(self) -> None:
        """Drop the solvers of paths no vehicle flies (jit: its path groups; batched: all but the current one's)."""
        if self.jit:
            used = {v.path_key for v in self.vehicles}
        else:
            rows = self._batch_rows()
            used = {tuple(k for k, _ in rows)} if rows is not None else set()
        for k in [k for k in self.solvers if k not in used]:
            del self.solvers[k]

    def cold_start(self, v: Vehicle) -> None:
        """Forget vehicle ``v``'s warm start: zero sequence, its noise stream from its seed (as ``MPPI.reset``);
        realtime while the worker solves: before its next solve."""
        v.last_solve_ns = None
        worker = self.rt.worker if self.rt is not None else None
        if worker is not None and worker.busy and not worker.on_worker_thread():
            v.reset_requested = True
            return
        v.reset_requested = False
        v.steps, v.iters, v.job_ns = 0, 0, None
        if self.jit:
            self.jit_vehicles.reset(v.index)
        if self._steps is not None:
            self._steps.reset(v.index)
        if self._shared is None:
            return
        if self.device == "cpu":
            U, rngs = self._shared
            U[v.index] = 0.0
            rngs[v.index] = np.random.default_rng(v.seed)
        else:
            N = self.node.config.horizon
            self._shared[v.index * N:(v.index + 1) * N] = 0.0

    # ---------------------------------------------------------------- pairing
    def on_inputs(self, v: Vehicle, ns, pose, target, wind):
        if v.path is None:
            v.pending_path = (ns, [pose, target, wind])
            v.view.counters.bump("waiting_for_path")
            return None
        v.seen_ns = ns if v.seen_ns is None else max(v.seen_ns, ns)
        ts, how = v.tracker.follow(pose[0], pose[1], target[0], target[1])
        if how == "relocated":
            v.view.counters.bump("target_relocated", f"virtual_target: ({target[0]}, {target[1]}) is not ahead of "
                                 f"the tracked target on the path; relocated to the nearest path point (segment "
                                 f"{ts.seg}, s={ts.s:.3f} m)")
        ctrl_ns = int(round(self.node.config.control_dt * 1e9))
        if self.realtime:
            # between this vehicle's control ticks (a pose up to a quarter period early takes the tick): hold
            if v.last_solve_ns is not None and 0 <= ns - v.last_solve_ns < ctrl_ns - ctrl_ns // 4:
                return v.accel
            if v.index in self.pending:
                v.inputs.poses_dropped += 1  # the newest due pose replaces the one waiting for the tick
            self.pending[v.index] = (ns, np.array(pose, dtype=float), ts, (float(wind[0]), float(wind[1])),
                                     time.monotonic())
            return PENDING
        if v.last_solve_ns is not None and 0 <= ns - v.last_solve_ns < ctrl_ns - 1000:
            accel = v.accel  # between this vehicle's control ticks: hold
        else:
            self.pending[v.index] = (ns, np.array(pose, dtype=float), ts, (float(wind[0]), float(wind[1])),
                                     time.monotonic())
            if not self._all_in():
                v.inputs.busy = True   # the command follows with the batch; a newer pose waits as the newest
                return PENDING
            accel = self._solve_pending(caller=v)
        self._maybe_solve()  # this pose may have been the one the waiting vehicles waited for
        return accel

    def _all_in(self) -> bool:
        if not self.pending:
            return False
        t = min(e[0] for e in self.pending.values())
        # a vehicle whose newest stamp is on another time base (more than max_stamp_jump before t: its
        # source restarted, or it was reset alone) is not waited for by stamp
        jump = int(self.node.params["max_stamp_jump"] * 1e9)
        return all(v.index in self.pending or (v.seen_ns is not None and (v.seen_ns >= t or t - v.seen_ns > jump))
                   for v in self.vehicles if v.live)

    def _maybe_solve(self, timeout: bool = False) -> None:
        if not self.pending or self.realtime:
            return
        if self._all_in():
            self._solve_pending()
        elif timeout and time.monotonic() - min(e[4] for e in self.pending.values()) >= self.max_wait:
            self.partial_ticks += 1
            self._solve_pending()

    def drop_pending(self, v: Vehicle) -> None:
        """``v``'s waiting pose is answered with the held command (a new path or time base came meanwhile)."""
        e = self.pending.pop(v.index, None)
        if e is not None and self.realtime:
            v.inputs.publish_command(e[0], v.accel)
        elif e is not None:
            v.inputs.busy = False
            v.inputs.publish_command(e[0], v.accel)
            v.inputs.resume()

    def _solve_pending(self, caller: Vehicle | None = None):
        """One batched solve of every waiting pose (one call, two where vehicles start cold); publishes
        the commands (the caller's is returned instead)."""
        items = self.take_pending()
        t0 = time.perf_counter()
        out = self.solve(items)
        self.count_tick(len(items), time.perf_counter() - t0)
        mine = None
        for (i, e), accel in zip(items, out):
            v = self.vehicles[i]
            if v is caller:
                mine = accel
                continue
            v.inputs.busy = False
            v.setpoints.publish(e[0], accel, e[1][2])
            v.inputs.publish_command(e[0], accel)
            v.inputs.resume()
        return mine

    def take_pending(self) -> list:
        """The waiting poses ``[(index, (ns, state, target, wind, t))]`` by vehicle index; none wait any more."""
        items, self.pending = sorted(self.pending.items()), {}
        return items

    def count_tick(self, batch: int, took: float) -> None:
        """Book-keeping of one tick's solve of ``batch`` poses that took ``took`` [s]."""
        self.solve_times.append(took)
        if len(self.solve_times) > 1000:
            del self.solve_times[:500]
        self.ticks += 1
        self.last_batch = batch

    def worker_failed(self, exc: Exception) -> None:
        """Real time, executor thread: the worker's batched solve raised."""
        self._failing = True
        self.node.counters.bump("solver_error", f"fleet MPPI worker failed ({type(exc).__name__}: {exc}); "
                                "commanding zero", level="error")

    def solve(self, items, publish: bool = True) -> list:
        """Commands of the waiting poses ``items`` ``[(index, (ns, state, target, wind, t))]``; ``publish``
        False (real time, the worker): the optimal paths wait for :meth:`publish_optimal_later`."""
        try:
            return self._solve_groups(items, publish)
        except Exception as exc:  # noqa: BLE001 - a device error must not kill the node
            why = f"{type(exc).__name__}: {exc}"
            self.solver_errors += 1
            self.node.counters.bump("solver_error")
            if self.device != "cuda":
                self._failing = True
                self.node.get_logger().error(f"fleet MPPI failed ({why}); commanding zero")
                return [0.0] * len(items)
            self._to_cpu(exc)
            try:
                return self._solve_groups(items, publish)
            except Exception as exc2:  # noqa: BLE001
                self._failing = True
                self.node.get_logger().error(f"fleet MPPI failed on the CPU too ({type(exc2).__name__}: {exc2}); "
                                             "commanding zero")
                return [0.0] * len(items)

    def _to_cpu(self, exc, when: str = "") -> None:
        """A device error: the fleet flies on on the CPU (the batched array engine), every vehicle from a cold start."""
        why = self.fallback_reason = f"{type(exc).__name__}: {exc}"
        where = "".join(traceback.format_exception(exc)[-6:]).rstrip()   # the device call that raised
        self.node.get_logger().error(f"fleet MPPI failed on cuda{when}: {why}; switching to the CPU, cold start\n{where}")
        self.device, self.node.device, self.node.backend = "cpu", "cpu", "batched array"
        self.jit = False
        self.solvers.clear()
        if self._steps is not None:
            self._steps.close()
        self._shared = self._steps = None
        for v in self.vehicles:
            self.cold_start(v)

    def _solve_groups(self, items, publish: bool = True) -> list:
        self._sync_config()
        cfg = self.node.config
        groups = {}   # the vehicles in their first step after a cold start (warm-up iterations) apart; jit: by path
        for j, (i, e) in enumerate(items):
            v = self.vehicles[i]
            key = (v.path_key if self.jit else None, v.steps == 0)
            groups.setdefault(key, []).append(j)
        out = [0.0] * len(items)
        want_opt = []
        self.last_split = None   # [s] the batched calls' steps before, device (or solve), steps after, summed
        for (pkey, first), js in groups.items():
            vs = [self.vehicles[items[j][0]] for j in js]
            s = self.solver_for(pkey, vs[0].path) if self.jit else self.batch_solver()
            idx = np.array([v.index for v in vs])
            es = [items[j][1] for j in js]
            state = np.stack([e[1] for e in es])
            seg = np.array([e[2].seg for e in es], dtype=np.int64)
            ss = np.array([e[2].s for e in es], dtype=float)
            wind = np.array([e[3] for e in es], dtype=float)
            if self.jit:
                accel, ess = s.command(idx, state, seg, ss, wind, first=first)
            else:   # the cost-to-go's clock: each pose's stamp
                accel, ess = s.command(idx, state, seg, ss, wind, first=first,
                                       now=np.array([e[0] for e in es], dtype=float) * 1e-9)
                if s.split is not None:
                    self.last_split = s.split if self.last_split is None else tuple(
                        a + b for a, b in zip(self.last_split, s.split))
            n_it = cfg.warmup_iterations if first else cfg.iterations
            for k, (j, v) in enumerate(zip(js, vs)):
                a = float(accel[k])
                out[j] = a
                v.accel, v.last_solve_ns, v.ess = a, es[k][0], float(ess[k])
                v.steps += 1
                v.iters = int(self._steps.iters[v.index]) if self._steps is not None else v.iters + n_it
                v.solves += 1
                if v.opt_pub.get_subscription_count():
                    want_opt.append((v, s, es[k], a))
        self._failing = False
        if not publish:  # realtime: from the executor thread when the worker is done
            self._optimal_later = [(v, s, e, a, self.sequence_of(v)) for v, s, e, a in want_opt]
            return out
        for v, s, e, a in want_opt:
            self._publish_optimal(v, s, e, a)
        return out

    def publish_optimal_later(self) -> None:
        """Real time, executor thread: the optimal paths of the worker's last batch."""
        later, self._optimal_later = self._optimal_later, []
        for v, s, e, a, seq in later:
            self._publish_optimal(v, s, e, a, seq)

    def _publish_optimal(self, v: Vehicle, solver, e, accel, shifted=None) -> None:
        if self.jit and v.index in self.jit_vehicles.results:
            traj = self.jit_vehicles.results[v.index].optimal_trajectory
        else:
            if shifted is None:
                shifted = np.asarray(self._shared[0][v.index] if self.device == "cpu" else solver.U[v.index],
                                     dtype=float)
            seq = np.concatenate([[accel], shifted[:-1]])  # the updated sequence before the warm-start shift
            traj = predict_trajectory(e[1], e[3], seq, self.node.params["airspeed"], self.node.config.control_dt)
        v.publish_optimal(e[0], traj)

    # ---------------------------------------------------------------- node hooks
    def stop(self) -> None:
        if self.rt is not None:
            self.rt.stop()
        if self.drain is not None:
            self.drain.close()
        if self.jit:
            self.jit_vehicles.close()   # the vehicles' cost-to-go workers
        if self._steps is not None:
            self._steps.close()

    def watchdog(self) -> None:
        for v in self.vehicles:
            v.inputs.watchdog()
            if v.inputs.odom_stale and v.index in self.pending:
                self.pending.pop(v.index)
                v.inputs.busy = False
        self._maybe_solve(timeout=True)
        flow = self.flow_health()[0]
        if (self.rt is not None and self.rt.level()[0] > self.rt.last_level) or flow > self._flow_level:
            self.node.publish_diagnostics(None)  # a real-time WARN/ERROR, or commands that stopped, go out now
        self._flow_level = flow

    def command_zero(self) -> None:
        """One zero command to every vehicle (the node is being deactivated)."""
        for v in self.vehicles:
            v.inputs.command_zero()

    def reset_time_base(self) -> None:
        """The node clock jumped back (every vehicle's time base changed): reset every vehicle."""
        for v in self.vehicles:
            v.view.stamp_gate.reset()
            self.reset_vehicle(v)

    def reset_vehicle(self, v: Vehicle) -> None:
        """Vehicle ``v``'s time base changed: its pending pose answered with its held command, its stamps
        and warm start forgotten; the other vehicles' poses and solver state are not touched."""
        self.drop_pending(v)
        v.seen_ns = None
        v.inputs.reset_time_base()
        self._maybe_solve()  # the others may have waited for v's pose
