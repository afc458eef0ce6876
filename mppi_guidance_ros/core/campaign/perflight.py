"""The per-flight campaign engine: every flight flown alone by the scenario runner, in a process pool (and the
pool that flies the batched CPU engine's batches side by side, :func:`batch_pool`).

Each flight is :func:`~mppi_guidance_ros.core.runner.run_closed_loop` of its case's scenario, run
and seed (:func:`~mppi_guidance_ros.core.campaign.spec.flight_case`) on the CPU, backend ``jit``
where Numba imports (else ``array``): every controller (``mppi``, ``pursuit``, ``l1``, ``npfg``)
and every MPPI setting, the cost-to-go term included. A flight depends on its case alone, so the
rows are the same for any number of jobs and any shard split. Each worker runs the jit backend on one
thread (``MPPI_JIT_THREADS=1`` unless set; the jit result does not depend on it). Workers rebuild their cases from
the campaign (the spec is handed to each worker once) and return one row of
:data:`~mppi_guidance_ros.core.campaign.engine.FLIGHT_METRICS` per flight, in the plan's order.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal

import numpy as np

from ..mppi import auto_backend
from ..runner import run_closed_loop
from .detectors import DetectorSettings, decimate, detect, stride
from .spec import flight_case

_WORKER = {}


def runner_backend() -> str:
    """The CPU backend the per-flight engine flies MPPI with: ``jit`` where Numba imports, else ``array``."""
    return auto_backend("cpu", log=lambda m: None)


def default_jobs() -> int:
    """The machine's cores (those this process may use)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def result_row(res, case, settings: DetectorSettings) -> dict:
    """The campaign row metrics of a :class:`~mppi_guidance_ros.core.runner.RunResult` (what
    :func:`~mppi_guidance_ros.core.campaign.engine.fly_batch` reports for a flight, detectors included)."""
    s = res.series
    n = len(s["t"])
    werr = float(math.hypot(s["wind_est_x"][-1] - s["wind_x"][-1], s["wind_est_y"][-1] - s["wind_y"][-1])) if n else 0.0
    ess = np.asarray(res.ess if res.ess is not None else [], dtype=float)
    row = {"cost_sum": res.cost_sum, "completed": res.completed, "time_to_complete": res.time_to_complete,
           "max_cross_track_error": res.max_cross_track_error, "mean_cross_track_error": res.mean_cross_track_error,
           "max_abs_accel": res.max_abs_accel, "min_ess": float(ess.min()) if ess.size else None,
           "final_wind_error": werr, **res.smoothness}
    scn = case.scenario
    traj = decimate(s, scn.path, stride(settings, scn.sim_dt))
    row.update(detect(traj, scn.path, scn.airspeed, scn.look_ahead, res.time_to_complete, settings))
    return row


def fly_case(case, backend: str, settings: DetectorSettings) -> dict:
    """One flight alone: its row metrics."""
    res = run_closed_loop(case.scenario, case.run, device="cpu", seed=case.seed, backend=backend, keep_predictions=0)
    return result_row(res, case, settings)


def init_worker(spec, backend, settings):
    """A pool worker's set-up: the campaign, the runner's backend and the detectors' settings."""
    # a pool worker dies of SIGTERM (the pool's terminate), whatever handler its parent had
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C goes to the parent, which stops the pool
    # one jit thread per worker: the pool's processes already use the cores (the result does not depend on it)
    os.environ.setdefault("MPPI_JIT_THREADS", "1")
    _WORKER.update(spec=spec, backend=backend, settings=settings)


def _fly(key):
    v, pa, ri, pi = key
    case = flight_case(_WORKER["spec"], v, ri, pi, path=pa)
    return fly_case(case, _WORKER["backend"], _WORKER["settings"])


def _fly_batch(keys):
    from .engine import CpuBatchedMPPI, fly_batch  # noqa: PLC0415

    spec = _WORKER["spec"]
    cases = []
    for v, pa, ri, pi, flight in keys:
        c = flight_case(spec, v, ri, pi, path=pa)
        c.flight = flight
        cases.append(c)
    return fly_batch(cases, solver_factory=CpuBatchedMPPI if cases[0].run.controller == "mppi" else None,
                     detectors=_WORKER["settings"])


def batch_pool(spec, batches, jobs: int):
    """``(pool, results)``: the batches (lists of :class:`~.spec.FlightCase`) flown by the batched CPU engine
    (:func:`~.engine.fly_batch`) in a pool of up to ``jobs`` processes, started now; ``results.get()`` waits for
    their rows (a list per batch, in order); the caller closes the pool."""
    keys = [[(c.variation.index, c.path_index, c.run_index, c.sweep_index, c.flight) for c in b] for b in batches]
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    pool = mp.get_context(method).Pool(min(jobs, len(keys)), initializer=init_worker,
                                       initargs=(spec, runner_backend(), spec.detectors))
    return pool, pool.map_async(_fly_batch, keys, chunksize=1)


def fly_cases(spec, cases, jobs: int = 1, backend: str | None = None, progress=None) -> list:
    """Row metrics of ``cases`` (in their order), flown with ``jobs`` processes (1: in this one)."""
    backend = backend or runner_backend()
    settings = spec.detectors
    out = []
    if jobs <= 1 or len(cases) <= 1:
        for i, c in enumerate(cases):
            out.append(fly_case(c, backend, settings))
            if progress is not None:
                progress(i + 1, len(cases))
        return out
    keys = [(c.variation.index, c.path_index, c.run_index, c.sweep_index) for c in cases]
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    with mp.get_context(method).Pool(min(jobs, len(cases)), initializer=init_worker,
                                     initargs=(spec, backend, settings)) as pool:
        for i, row in enumerate(pool.imap(_fly, keys, chunksize=1)):
            out.append(row)
            if progress is not None:
                progress(i + 1, len(cases))
    return out
