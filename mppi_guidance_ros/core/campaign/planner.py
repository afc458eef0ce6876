"""Run a campaign (or one shard of it): plan the flights, fly them in batches, label the rows.

Flights are numbered ``flight = ((variation * n_paths + path) * n_runs + run) * n_points + point``
(``n_points`` the sweep's grid size, ``n_paths`` the campaign's paths or 1; a pursuit run flies point
0 only and its other numbers stay unused), so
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
from .spec import MAX_FLIGHTS, CampaignSpec, draw_variation, flight_case

SOLVERS = ("auto", "cpu", "cuda")
CPU_BATCH_SAMPLES = 1 << 22     # K x N x flights per CPU batch (memory: ~10 float64 arrays of it)
CUDA_BATCH_FLIGHTS = 20000
LABELS = ("flight", "variation", "path", "run", "controller", "point", "seed", "lambda", "noise_sigma", "nu", "samples",
          "dx", "dy", "dheading_deg", "wind_model", "wind_speed", "wind_direction_deg", "wind_amplitude",
          "wind_frequency", "wind_intensity")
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
            "wind_intensity": wp.get("intensity")}


def resolve_solver(solver: str, device: str) -> str:
    if solver not in SOLVERS:
        raise ConfigError(f"solver: unknown value {solver!r} (expected one of {', '.join(SOLVERS)})")
    if solver == "auto":
        return "cuda" if device == "cuda" else "cpu"
    if solver == "cuda" and device != "cuda":
        raise ConfigError("solver: 'cuda' needs device 'cuda'")
    return solver


def batches(cases, solver: str):
    """Cases grouped into batches: one run each (and one K on the CPU), bounded in size."""
    groups = {}
    for c in cases:
        k = (c.path_index, c.run_index) + ((c.run.mppi.samples,) if (solver == "cpu" and c.run.mppi) else ())
        groups.setdefault(k, []).append(c)
    for key in sorted(groups):
        g = groups[key]
        r = g[0].run
        if solver == "cuda":
            size = CUDA_BATCH_FLIGHTS
        elif r.mppi is not None:
            size = max(1, CPU_BATCH_SAMPLES // (r.mppi.samples * r.mppi.horizon))
        else:
            size = 100000
        for i in range(0, len(g), size):
            yield g[i:i + size]


def run_campaign(spec: CampaignSpec, device: str = "cpu", shard=(0, 1), solver: str = "auto", progress=None,
                 block: int | None = None) -> dict:
    """Fly a campaign's shard. Returns ``{"rows": [...], "meta": {...}}`` (rows ordered by flight).

    ``device`` is ``cpu`` or ``cuda`` (resolved); ``solver`` ``auto`` | ``cpu`` | ``cuda`` picks the
    batched MPPI solver. ``progress(done_flight_steps, total_flight_steps)`` reports progress.
    """
    solver = resolve_solver(solver, device)
    shard = parse_shard(shard, spec.flights)
    t0 = time.perf_counter()
    cases = plan(spec, shard)
    factory = None
    if solver == "cuda":
        from .batched_cuda import CudaBatchedMPPI  # noqa: PLC0415

        def factory(*a):
            return CudaBatchedMPPI(*a, block=block)
    else:
        factory = CpuBatchedMPPI
    n_steps = max(1, int(round(spec.scenario.duration / spec.scenario.sim_dt)))
    total = len(cases) * n_steps
    done = [0]
    rows = []
    for batch in batches(cases, solver):
        base = done[0]

        def cb(k, n, base=base, m=len(batch)):
            if progress is not None:
                progress(base + k * m, total)

        res = fly_batch(batch, solver_factory=factory if batch[0].run.controller == "mppi" else None, progress=cb)
        done[0] = base + len(batch) * n_steps
        for c, r in zip(batch, res):
            row = labels(c)
            row.update(r)
            rows.append(row)
    rows.sort(key=lambda r: r["flight"])
    meta = {"campaign": spec.name, "digest": spec.digest, "scenario": spec.scenario.name, "preset": spec.preset,
            "flights": spec.flights, "shard": list(shard), "variations": list(shard_variations(spec, shard)),
            "runs": [r.name for r in spec.runs], "paths": spec.path_names(), "baseline": spec.baseline, "sweep": {k: list(v) for k, v in
                                                                                   spec.sweep.items()},
            "device": device, "solver": solver, "wall_time_s": time.perf_counter() - t0,
            "n_flights": len(rows)}
    return {"rows": rows, "meta": meta}


def finite_or_none(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def rows_array(rows, key, dtype=float):
    return np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=dtype)
