"""Run a campaign (or one shard of it): plan the flights, fly them in batches, label the rows.

Flights are numbered ``flight = ((variation * n_paths + path) * n_runs + run) * n_points + point``
(``n_points`` the sweep's grid size, ``n_paths`` the campaign's paths or 1; a pursuit, L1 or NPFG run
flies point 0 only and its other numbers stay unused), so
the number of a flight does not depend on the shard that flies it. ``--shard i/n`` takes the
variations ``i, i + n, i + 2n, ...`` (every run and sweep point of a variation stays in one
shard, so comparisons pair up inside a part).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..validation import ConfigError
from .engine import FLIGHT_METRICS, CpuBatchedMPPI, fly_batch
from .perflight import batch_pool, default_jobs, fly_cases, runner_backend
from .replay import case_of_flight
from .spec import MAX_FLIGHTS, CampaignSpec, batched_refusal, draw_variation, flight_case

SOLVERS = ("auto", "cpu", "cuda", "runner")
CPU_BATCH_SAMPLES = 1 << 22     # K x N x flights per CPU batch (memory: ~10 float64 arrays of it)
CUDA_BATCH_FLIGHTS = 20000
GUIDANCE_BATCH_FLIGHTS = 8192   # pursuit, L1 or NPFG flights per batch (each keeps its sampled trajectory)
LABELS = ("flight", "variation", "path", "run", "controller", "point", "seed", "lambda", "noise_sigma", "nu", "samples",
          "dx", "dy", "dheading_deg", "wind_model", "wind_speed", "wind_direction_deg", "wind_amplitude",
          "wind_frequency", "wind_intensity", "family", "path_length", "n_legs", "wind_ratio", "start_x", "start_y",
          "start_heading_deg", "duration")
COLUMNS = LABELS + FLIGHT_METRICS


def parse_shard(text, flights: int | None = None) -> tuple:
    """``"i/n"`` (ASCII digits) or ``(i, n)`` -> ``(i, n)`` with ``0 <= i < n <= flights`` (the campaign's
    variations; without ``flights``, at most :data:`~.spec.MAX_FLIGHTS`)."""
    top = MAX_FLIGHTS if flights is None else flights
    form = f"shard: expected 'i/n' with integers 0 <= i < n <= flights ({top}), got "
    if isinstance(text, (tuple, list)):
        if len(text) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in text):
            raise ConfigError(form + repr(tuple(text))[:80])
        i, n = int(text[0]), int(text[1])
    else:
        parts = str(text).split("/")
        if len(parts) != 2 or not all(p.isascii() and p.isdigit() and len(p) <= 20 for p in parts):
            raise ConfigError(form + repr(str(text)[:40]))
        i, n = int(parts[0]), int(parts[1])
    if not (1 <= n <= top and 0 <= i < n):
        raise ConfigError(form + (repr(str(text)[:40]) if isinstance(text, str) else f"{i}/{n}"))
    return i, n


def shard_variations(spec: CampaignSpec, shard=(0, 1)) -> range:
    i, n = parse_shard(shard, spec.flights)
    return range(i, spec.flights, n)


def plan(spec: CampaignSpec, shard=(0, 1)) -> list:
    """The :class:`~mppi_guidance_ros.core.campaign.spec.FlightCase` s of a shard, with flight numbers."""
    pts = spec.sweep_points()
    nr, npt, npa = len(spec.runs), len(pts), len(spec.path_names())
    out = []
    for v in shard_variations(spec, shard):
        var = draw_variation(spec, v)
        for pa in range(npa):
            for ri, r in enumerate(spec.runs):
                for pi in (range(npt) if r.controller == "mppi" else range(1)):
                    case = flight_case(spec, v, ri, pi, var=var, path=pa)
                    case.flight = ((v * npa + pa) * nr + ri) * npt + pi
                    out.append(case)
    return out


def labels(case) -> dict:
    var, run = case.variation, case.run
    wp = var.wind_params
    cfg = run.mppi
    return {"flight": case.flight, "variation": var.index, "path": case.path_name, "run": run.name, "controller": run.controller,
            "point": case.sweep_index, "seed": case.seed,
            "lambda": cfg.lambda_ if cfg else None, "noise_sigma": cfg.noise_sigma if cfg else None,
            "nu": cfg.nu if cfg else None, "samples": cfg.samples if cfg else None,
            "dx": var.dx, "dy": var.dy, "dheading_deg": var.dheading_deg,
            "wind_model": run.wind.name, "wind_speed": wp.get("speed"), "wind_direction_deg": wp.get("direction_deg"),
            "wind_amplitude": wp.get("amplitude"), "wind_frequency": wp.get("frequency"),
            "wind_intensity": wp.get("intensity"), "family": var.mission.family if var.mission else None,
            "path_length": case.scenario.path.total_length, "n_legs": case.scenario.path.n_segments,
            "wind_ratio": var.mission.wind_ratio if var.mission else None,
            "start_x": case.scenario.initial_state[0], "start_y": case.scenario.initial_state[1],
            "start_heading_deg": math.degrees(case.scenario.initial_state[2]), "duration": case.scenario.duration}


def resolve_solver(solver: str, device: str) -> str:
    """The solver ``solver`` means on ``device``: ``auto`` is the batched one of the device (a run it
    cannot fly goes to the per-flight engine, :func:`run_solvers`)."""
    if solver not in SOLVERS:
        raise ConfigError(f"solver: unknown value {solver!r} (expected one of {', '.join(SOLVERS)})")
    if solver == "auto":
        return "cuda" if device == "cuda" else "cpu"
    if solver == "cuda" and device != "cuda":
        raise ConfigError("solver: 'cuda' needs device 'cuda'")
    return solver


def run_solvers(spec: CampaignSpec, solver: str, device: str) -> tuple:
    """``({run: solver}, {run: why})``: the engine of each run and, where ``auto`` sent a run to the
    per-flight engine (``runner``), the reason. ``cpu`` / ``cuda`` refuse a run the batched engine
    cannot fly, by name and with the reason."""
    batched = resolve_solver(solver, device)
    out, notes = {}, {}
    for r in spec.runs:
        why = batched_refusal(r, "batched_cuda" if batched == "cuda" else "batched_cpu")
        if solver == "runner":
            out[r.name] = "runner"
        elif solver != "auto":
            if why:
                raise ConfigError(f"solver: {solver!r} cannot fly {why}; use solver 'runner' (or 'auto')")
            out[r.name] = batched
        elif why:
            out[r.name], notes[r.name] = "runner", why
        elif spec.missions is not None and batched == "cpu" and r.controller == "mppi":
            out[r.name] = "runner"
            notes[r.name] = ("random missions on the CPU: every flight on its own path, where the per-flight jit "
                             "engine is faster than the batched array engine")
        else:
            out[r.name] = batched
    return out, notes


def batches(cases, solver: str, parts: int = 1):
    """Cases grouped into batches: one run each (and one K on the CPU), bounded in size; a group the CPU flies
    (every run on the CPU, the guidance laws on CUDA) in at least ``parts`` batches where it has as many flights
    (a pool's processes). Random missions (a path per flight) batch together, in the order of their paths'
    segments (a CPU batch measures every flight against its longest path's number of segments)."""
    groups = {}
    for c in cases:
        k = (c.path_index, c.run_index) + ((c.run.mppi.samples,) if (solver == "cpu" and c.run.mppi) else ())
        groups.setdefault(k, []).append(c)
    for key in sorted(groups):
        g = groups[key]
        if g[0].variation.mission is not None:
            g = sorted(g, key=lambda c: (c.scenario.path.n_segments, c.flight))
        r = g[0].run
        if solver == "cuda" and r.mppi is not None:
            size = CUDA_BATCH_FLIGHTS
        else:
            size = max(1, CPU_BATCH_SAMPLES // (r.mppi.samples * r.mppi.horizon)) if r.mppi else GUIDANCE_BATCH_FLIGHTS
            size = min(size, max(1, -(-len(g) // max(1, parts))))
        for i in range(0, len(g), size):
            yield g[i:i + size]


def run_campaign(spec: CampaignSpec, device: str = "cpu", shard=(0, 1), solver: str = "auto", progress=None,
                 block: int | None = None, jobs: int | None = None, only=None) -> dict:
    """Fly a campaign's shard. Returns ``{"rows": [...], "meta": {...}}`` (rows ordered by flight).

    ``device`` is ``cpu`` or ``cuda`` (resolved); ``solver`` ``auto`` | ``cpu`` | ``cuda`` | ``runner``
    picks the engine (:func:`run_solvers`; ``runner``: the per-flight engine, :mod:`.perflight`, with
    ``jobs`` processes, default the machine's cores; the batched engine's CPU batches -- every run on the CPU, the
    guidance laws on CUDA -- fly in as many processes, while this one drives the CUDA batches; the rows do not
    depend on ``jobs``). ``progress(done_flight_steps, total_flight_steps)``
    reports progress. ``only``: fly just these flight numbers (a replay; the shard is then ignored).
    """
    per_run, notes = run_solvers(spec, solver, device)
    solver = resolve_solver(solver, device) if solver != "runner" else "runner"
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ConfigError(f"jobs: must be >= 1, got {jobs!r}")
    shard = parse_shard(shard, spec.flights)
    t0 = time.perf_counter()
    cases = plan(spec, shard) if only is None else [case_of_flight(spec, f) for f in only]
    alone = [c for c in cases if per_run[c.run.name] == "runner"]
    cases = [c for c in cases if per_run[c.run.name] != "runner"]
    factory = None
    if solver == "cuda":
        from .batched_cuda import CudaBatchedMPPI  # noqa: PLC0415

        def factory(*a):
            return CudaBatchedMPPI(*a, block=block)
    else:
        factory = CpuBatchedMPPI
    n_steps = max(1, int(round(spec.scenario.duration / spec.scenario.sim_dt)))
    total = (len(cases) + len(alone)) * n_steps
    done = [0]
    rows = []
    backend = runner_backend() if alone else None
    if alone:
        def cb1(k, n):
            if progress is not None:
                progress(k * n_steps, total)

        for c, r in zip(alone, fly_cases(spec, alone, jobs, backend, progress=cb1)):
            row = labels(c)
            row.update(r)
            rows.append(row)
        done[0] = len(alone) * n_steps
    todo = list(batches(cases, solver if solver != "runner" else "cpu", jobs))
    on_gpu = [b for b in todo if solver == "cuda" and b[0].run.controller == "mppi"]
    on_cpu = [b for b in todo if not (solver == "cuda" and b[0].run.controller == "mppi")]
    pool = None
    if jobs > 1 and len(on_cpu) > 1:   # the CPU's batches in processes, while this one drives the GPU's
        pool, pooled = batch_pool(spec, on_cpu, jobs)
        here = on_gpu
    else:
        here = on_gpu + on_cpu
    try:
        for batch in here:
            base = done[0]

            def cb(k, n, base=base, m=len(batch)):
                if progress is not None:
                    progress(base + k * m, total)

            res = fly_batch(batch, solver_factory=factory if batch[0].run.controller == "mppi" else None,
                            progress=cb, detectors=spec.detectors)
            done[0] = base + len(batch) * n_steps
            rows.extend(_labelled(batch, res))
        if pool is not None:
            for batch, res in zip(on_cpu, pooled.get()):
                rows.extend(_labelled(batch, res))
            if progress is not None:
                progress(total, total)
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    rows.sort(key=lambda r: r["flight"])
    meta = {"campaign": spec.name, "digest": spec.digest, "scenario": spec.scenario.name, "preset": spec.preset,
            "flights": spec.flights, "shard": list(shard), "variations": list(shard_variations(spec, shard)),
            "runs": [r.name for r in spec.runs], "paths": spec.path_names(), "baseline": spec.baseline, "sweep": {k: list(v) for k, v in
                                                                                   spec.sweep.items()},
            "device": device, "solver": ",".join(dict.fromkeys(per_run.values())), "run_solvers": per_run,
            "solver_notes": notes, "jobs": jobs if (alone or pool is not None) else None, "runner_backend": backend,
            "source": spec.source or None, "wall_time_s": time.perf_counter() - t0, "n_flights": len(rows)}
    return {"rows": rows, "meta": meta}


def _labelled(batch, results) -> list:
    out = []
    for c, r in zip(batch, results):
        row = labels(c)
        row.update(r)
        out.append(row)
    return out


def finite_or_none(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def rows_array(rows, key, dtype=float):
    return np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=dtype)
