"""``mppi_guidance_campaign``: Monte-Carlo campaigns of batched closed-loop flights (no ROS).

    mppi_guidance_campaign --campaign-file config/campaigns/trapezoid_mc.yaml --output results/mc
    mppi_guidance_campaign --scenario trapezoid_pursuit --flights 200 --sweep lambda=100,1000,10000 \
        --preset fast --device auto --output results/sweep
    mppi_guidance_campaign --campaign-file F --shard 0/4 --output parts/0      # one of four parts
    mppi_guidance_campaign merge parts/0 parts/1 parts/2 parts/3 --output results/mc
    mppi_guidance_campaign --campaign-file missions --solver runner --jobs 2 --output results/missions
    mppi_guidance_campaign --campaign-file missions --flight 17 --output replay_17   # one flight again
    mppi_guidance_campaign --campaign-file missions --executor ray --workers 8 --output results/missions
    mppi_guidance_campaign --campaign-file missions --executor ray --address auto --workers 16 --output r   # a cluster

Writes ``flights.csv`` (one row per flight), ``part.json`` (what was flown: the campaign's
digest, the shard, the device) and, for a whole campaign or a merge, ``summary.json`` (win rates
with 95 % intervals, cost ratios, percentiles, sweep recommendations) and figures under
``figures/``. ``--flight N`` flies flight N alone: its row (``flights.csv``), its scenario file
(``scenario.yaml``) and the ``mppi_guidance_demo`` command that flies that file. Bad input of any
kind: one line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time

import numpy as np

from .core.backend import DEVICES, DeviceError, resolve_device
from .core.campaign import report
from .core.campaign.perflight import default_jobs
from .core.campaign.planner import SOLVERS, parse_shard, run_campaign
from .core.campaign.replay import case_of_flight, write_scenario
from .core.campaign.spec import MPPI_KEYS, campaign_from_scenario, list_campaigns, load_campaign
from .core.vehicle import VEHICLES
from .core.validation import ConfigError
from .cli_types import integer
from .core.scenario import PRESETS

PROG = "mppi_guidance_campaign"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no traceback
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Batched Monte-Carlo campaigns of closed-loop flights "
                                       "(merge shard parts with: mppi_guidance_campaign merge DIR... --output DIR)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--campaign-file", help="campaign YAML, or the name of a shipped one (see --list; "
                                             "docs/RESULTS.md, 'Campaigns')")
    src.add_argument("--list", action="store_true", help="list the shipped campaign files, then exit")
    src.add_argument("--scenario", help="a shipped scenario name or a scenario file: seeds only, no variations")
    p.add_argument("--flights", type=_count, help="number of variations (overrides the file's)")
    p.add_argument("--runs", help="comma-separated runs of the scenario (with --scenario; default: all)")
    p.add_argument("--sweep", action="append", default=[], metavar="PARAM=V1,V2,...",
                   help=f"sweep an MPPI parameter ({', '.join(MPPI_KEYS)}); with --scenario")
    p.add_argument("--preset", choices=PRESETS, help="MPPI preset (default: the file's, else paper)")
    p.add_argument("--vehicle", choices=tuple(VEHICLES), help="the vehicle's roll dynamics (core/vehicle.py; with "
                   "--campaign-file; default: the file's, else the scenario's)")
    p.add_argument("--master-seed", type=_count0, default=0, help="with --scenario (default 0)")
    p.add_argument("--device", choices=DEVICES, default="auto")
    p.add_argument("--solver", choices=SOLVERS, default="auto",
                   help="auto (the batched engine of the device, CUDA on a CUDA device; the per-flight engine for "
                        "runs it cannot fly), cpu, cuda (batched) or runner (every flight "
                        "alone, the scenario runner, all controllers and MPPI settings)")
    p.add_argument("--jobs", type=_jobs, help=f"processes of the per-flight engine and of the batched engine's CPU batches (default: the cores, "
                                              f"{default_jobs()} here)")
    p.add_argument("--flight", type=_count0f, help="fly this flight number alone: its row, scenario.yaml and "
                                                   "the mppi_guidance_demo command")
    p.add_argument("--shard", default="0/1", help="fly variations i, i+n, ... of the campaign (i/n)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local (this process and its --jobs) or ray (the campaign's shards as Ray tasks, one GPU or "
                        "CPU each, merged as 'merge' does: the same result; pip install ray)")
    p.add_argument("--workers", type=_workers, help="ray: the shards' parallel workers (a local Ray instance gets this "
                                                   "many CPUs; default: the GPUs on CUDA, else the cores)")
    p.add_argument("--address", help="ray: a running cluster's head (host:port, or auto); default: a local instance "
                                     "for this run")
    p.add_argument("--output", help="output directory (required unless --list)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def build_merge_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=f"{PROG} merge", description="merge the shard parts of one campaign")
    p.add_argument("parts", nargs="+", help="part directories (each with flights.csv and part.json)")
    p.add_argument("--output", required=True)
    p.add_argument("--no-figures", action="store_true")
    return p


_count = integer("--flights", 1)
_count0 = integer("--master-seed", 0, 2**63 - 1, "2^63)")
_count0f = integer("--flight", 0)
_jobs = integer("--jobs", 1, 4096)
_workers = integer("--workers", 1, 4096)


def parse_sweep(items) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"--sweep: expected PARAM=V1,V2,..., got {it!r}")
        k, vals = it.split("=", 1)
        k = k.strip()
        if k not in MPPI_KEYS:
            raise ConfigError(f"--sweep: unknown parameter {k!r} (expected one of {', '.join(MPPI_KEYS)})")
        if k in out:
            raise ConfigError(f"--sweep: {k!r} given twice")
        parsed = []
        for v in vals.split(","):
            v = v.strip()
            try:
                parsed.append(int(v) if k == "samples" else float(v))
            except ValueError:
                raise ConfigError(f"--sweep {k}: expected numbers, got {v!r}") from None
        out[k] = parsed
    return out


class Progress:
    """A progress bar on stderr (a line every 10 % when stderr is not a terminal)."""

    def __init__(self, label: str, quiet: bool = False):
        self.label, self.quiet = label, quiet
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = -1

    def __call__(self, done, total):
        if self.quiet or total <= 0:
            return
        frac = min(1.0, done / total)
        step = int(frac * (100 if self.tty else 10))
        if step == self.last:
            return
        self.last = step
        bar = "#" * int(frac * 30)
        el = time.perf_counter() - self.t0
        msg = f"{self.label} [{bar:<30s}] {frac * 100:5.1f} %  {el:6.1f} s"
        sys.stderr.write(("\r" + msg + ("\n" if frac >= 1.0 else "")) if self.tty else msg + "\n")
        sys.stderr.flush()


def write_outputs(result: dict, outdir: str, figures: bool = True) -> dict:
    report.write_part(result, outdir)
    summary = report.aggregate(result["rows"], result["meta"])
    with open(os.path.join(outdir, "summary.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=1)
    if figures:
        plot_campaign(result["rows"], summary, result["meta"], os.path.join(outdir, "figures"))
    return summary


def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def plot_campaign(rows, summary, meta, outdir: str) -> list:
    """Cost-ratio CDF, win rates with 95 % intervals, cross-track error vs wind speed, sweeps."""
    plt = _plt()
    os.makedirs(outdir, exist_ok=True)
    paths = []
    title = f"{meta['campaign']} ({meta['scenario']}, {meta['preset']} preset, {meta['flights']} variations)"

    multi_path = len(meta.get("paths") or [""]) > 1

    def label(c):
        pt = [e for e in summary["runs"] if e["run"] == c["run"] and e["point"] == c["point"]
              and e["path"] == c["path"]][0]
        sw = ", ".join(f"{k}={pt[k]:g}" for k in (meta.get("sweep") or {}))
        return (f"{c['path']}: " if multi_path else "") + c["run"] + (f" ({sw})" if sw else "")

    comps = summary["comparisons"]
    if comps:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        base = {(r["variation"], r["path"]): r["cost_sum"] for r in rows if r["run"] == meta["baseline"]}
        for c in comps:
            ratio = np.sort([r["cost_sum"] / base[(r["variation"], r["path"])] for r in rows
                             if r["run"] == c["run"] and r["point"] == c["point"] and r["path"] == c["path"]
                             and base.get((r["variation"], r["path"]), 0) > 0])
            ax.step(ratio, np.arange(1, ratio.size + 1) / ratio.size, where="post", label=label(c))
        ax.axvline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel(f"cost ratio run / {meta['baseline']} (per variation)")
        ax.set_ylabel("fraction of variations")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        paths.append(_save(plt, fig, outdir, "cost_ratio_cdf.png"))
        fig, ax = plt.subplots(figsize=(7, 0.6 + 0.45 * len(comps)))
        y = np.arange(len(comps))
        p = np.array([c["win_rate"] for c in comps])
        lo = np.array([c["win_rate_ci95"][0] for c in comps])
        hi = np.array([c["win_rate_ci95"][1] for c in comps])
        ax.barh(y, p, color="tab:blue", alpha=0.6)
        ax.errorbar(p, y, xerr=[np.maximum(p - lo, 0), np.maximum(hi - p, 0)], fmt="none", ecolor="k", capsize=3)
        ax.set_yticks(y, [label(c) for c in comps], fontsize=7)
        ax.axvline(0.5, color="k", lw=0.8, ls="--")
        ax.set_xlim(0, 1)
        ax.set_xlabel(f"win rate against {meta['baseline']} (lower cost sum), 95 % Wilson interval")
        ax.set_title(title, fontsize=9)
        paths.append(_save(plt, fig, outdir, "win_rate.png"))
    speeds = [r["wind_speed"] for r in rows if r["wind_speed"] is not None]
    if speeds and max(speeds) > min(speeds):
        bins = np.linspace(min(speeds), max(speeds) + 1e-9, 9)
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for run in meta["runs"]:
            b = report.by_bins(rows, run, "wind_speed", "max_cross_track_error", bins)
            if not b:
                continue
            x, p5, p50, p95 = (np.array([r[i] for r in b]) for i in range(4))
            ax.plot(x, p50, "o-", label=f"{run} (median)")
            ax.fill_between(x, p5, p95, alpha=0.2)
        ax.set_xlabel("mean wind speed [m/s]")
        ax.set_ylabel("max cross-track error [m] (median, 5-95 %)")
        ax.set_title(title, fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "fewer than 3 flights per wind-speed bin", ha="center", transform=ax.transAxes)
        ax.grid(alpha=0.3)
        paths.append(_save(plt, fig, outdir, "xte_vs_wind.png"))
        if comps:
            fig, ax = plt.subplots(figsize=(7, 4.5))
            for c in comps:
                b = report.win_rate_bins(rows, c["run"], c["point"], meta["baseline"], "wind_speed", bins)
                if b:
                    x, p, lo, hi = (np.array([r[i] for r in b]) for i in range(4))
                    ax.errorbar(x, p, yerr=[np.maximum(p - lo, 0), np.maximum(hi - p, 0)], fmt="o-", capsize=3,
                                label=label(c))
            ax.axhline(0.5, color="k", lw=0.8, ls="--")
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("mean wind speed [m/s]")
            ax.set_ylabel(f"win rate against {meta['baseline']} (95 % Wilson)")
            ax.set_title(title, fontsize=9)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
            paths.append(_save(plt, fig, outdir, "win_rate_vs_wind.png"))
    for sw in summary["sweeps"]:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        c = sw["curve"]
        x = np.array([e["value"] for e in c], dtype=float)
        ax.plot(x, [e["median_cost"] for e in c], "o-", label=(f"{sw['path']}: " if multi_path else "")
                + f"{sw['run']}: median cost")
        ax.fill_between(x, [e["p25"] for e in c], [e["p75"] for e in c], alpha=0.25, label="interquartile range")
        ax.axvline(sw["recommended"], color="tab:green", ls="--", label=f"recommended {sw['parameter']} = "
                                                                         f"{sw['recommended']:g}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(sw["parameter"])
        ax.set_ylabel("cost sum")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        tag = f"_{sw['path']}" if multi_path else ""
        paths.append(_save(plt, fig, outdir, f"sweep_{sw['parameter']}_{sw['run']}{tag}.png"))
    return paths


def _save(plt, fig, outdir, name):
    fig.tight_layout()
    p = os.path.join(outdir, name)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _print_summary(summary, out=None):
    out = out or sys.stdout
    print(f"campaign {summary['campaign']}: {summary['n_flights']} flights "
          f"({summary['variations']} variations), {summary['wall_time_s']:.1f} s", file=out)
    for e in summary["runs"]:
        c = e["cost"]
        print(f"  {(e['path'] + ' ') if e['path'] else ''}{e['run']:<22s} pt {e['point']}: cost median {c['p50']:.4g} (5-95 %: {c['p5']:.4g}-{c['p95']:.4g}), "
              f"completed {e['completion_rate'] * 100:.1f} %", file=out)
    for c in summary["comparisons"]:
        lo, hi = c["win_rate_ci95"]
        print(f"  {(c['path'] + ' ') if c['path'] else ''}{c['run']} pt {c['point']} vs {c['baseline']}: win rate {c['win_rate'] * 100:.1f} % "
              f"[{lo * 100:.1f}, {hi * 100:.1f}], cost ratio median {c['cost_ratio_median']:.3g}", file=out)
    for s in summary["sweeps"]:
        print(f"  sweep {s['parameter']} ({s['run']}): recommended {s['recommended']:g}", file=out)
    for e in summary["runs"]:
        d = e.get("detectors")
        if d:
            toi = d["time_over_ideal"]["p50"]
            print(f"  {(e['path'] + ' ') if e['path'] else ''}{e['run']:<22s} pt {e['point']}: of {d['n']}: "
                  f"not completed {d['not_completed']}, looped {d['loops']} ({d['extra_turns']} extra turns), "
                  f"stalled {d['stalled']}, turned around {d['turned_around']}, excursion over its limit "
                  f"{d['excursion_exceeded']}; time over ideal median {'-' if toi is None else f'{toi:.3g}'}", file=out)
    worst = [w for w in summary.get("worst_flights", []) if w["fired"]]
    if worst:
        print("  worst flights (fly one again alone with its command):", file=out)
        for w in worst:
            print(f"    {w['run']} flight {w['flight']} ({w['family'] or 'variation ' + str(w['variation'])}): "
                  f"{', '.join(w['fired'])}" + (f"\n      {w['command']}" if w["command"] else ""), file=out)


def replay_args(a, spec) -> list:
    """The arguments that name this campaign (a flight's replay command adds ``--flight N``)."""
    if a.campaign_file:
        out = ["--campaign-file", a.campaign_file]
    else:
        out = ["--scenario", a.scenario, "--master-seed", str(a.master_seed)] + (["--runs", a.runs] if a.runs else [])
        out += [f"--sweep={s}" for s in a.sweep]
    out += ["--flights", str(spec.flights)] + (["--preset", a.preset] if a.preset else [])
    out += ["--vehicle", a.vehicle] if getattr(a, "vehicle", None) else []
    return out + (["--solver", a.solver] if a.solver != "auto" else [])


def _replay(spec, a, device) -> int:
    """``--flight N``: the flight alone, its row, its scenario file and the demo command."""
    res = run_campaign(spec, device=device, solver=a.solver, jobs=1, only=[a.flight])
    os.makedirs(a.output, exist_ok=True)
    report.write_csv(res["rows"], os.path.join(a.output, "flights.csv"))
    case = case_of_flight(spec, a.flight)
    cmd = write_scenario(spec, case, os.path.join(a.output, "scenario.yaml"))
    r = res["rows"][0]
    fired = report.fired_detectors(r)
    print(f"flight {a.flight} ({r['run']}, variation {r['variation']}, {res['meta']['solver']}): cost {r['cost_sum']:.4g}, "
          f"completed {r['completed']}, time {r['time_to_complete']}, {', '.join(fired) or 'no detector fired'}")
    print(f"wrote {a.output}/flights.csv and {a.output}/scenario.yaml; fly the scenario alone with:\n  {cmd}")
    return 0


class _Terminated(Exception):
    """SIGTERM: unwinds like an interrupt, so that the per-flight engine's process pool is stopped with it."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _gpu_count() -> int:
    import cupy as cp  # noqa: PLC0415

    return int(cp.cuda.runtime.getDeviceCount())


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    try:
        return _main(argv)
    except _Terminated:
        print(f"{PROG}: terminated", file=sys.stderr)
        return 143
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)


def _main(argv) -> int:
    try:
        if argv and argv[0] == "merge":
            a = build_merge_parser().parse_args(argv[1:])
            out = os.path.realpath(a.output)
            if any(os.path.realpath(d) == out for d in a.parts):
                raise ConfigError(f"--output: {a.output[:200]!r} is one of the parts being merged; "
                                  "write the merge to another directory")
            merged = report.merge_parts([report.read_part(d) for d in a.parts])
            os.makedirs(a.output, exist_ok=True)
            summary = write_outputs(merged, a.output, figures=not a.no_figures)
            _print_summary(summary)
            return 0
        a = build_parser().parse_args(argv)
        if a.list:
            for name in list_campaigns():
                spec = load_campaign(name)
                print(f"{name:<24s} {spec.description or spec.scenario.name}")
            return 0
        if not a.output:
            raise ConfigError("--output: required (the directory the results go to)")
        shard = parse_shard(a.shard)
        if a.vehicle and not a.campaign_file:
            raise ConfigError("--vehicle: goes with --campaign-file (a scenario names its own vehicle)")
        if a.campaign_file:
            if a.runs or a.sweep:
                raise ConfigError("--runs/--sweep: go with --scenario; a campaign file names its runs and sweep")
            spec = load_campaign(a.campaign_file, preset=a.preset, flights=a.flights, vehicle=a.vehicle)
        else:
            if a.flights is None:
                raise ConfigError("--flights: required with --scenario")
            runs = [r.strip() for r in a.runs.split(",")] if a.runs else None
            spec = campaign_from_scenario(a.scenario, a.flights, preset=a.preset or "paper",
                                          sweep=parse_sweep(a.sweep), master_seed=a.master_seed, runs=runs)
        shard = parse_shard(a.shard, spec.flights)
        if a.executor == "ray" and (shard != (0, 1) or a.flight is not None):
            raise ConfigError("--executor ray: flies the whole campaign in its own shards; leave out --shard and "
                              "--flight")
        if a.executor != "ray" and (a.workers or a.address):
            raise ConfigError("--workers/--address: go with --executor ray")
        if a.flight is not None:
            case_of_flight(spec, a.flight)   # a number the campaign does not fly: refused before any work
            if shard != (0, 1):
                raise ConfigError("--flight: flies one flight; leave out --shard")
        if os.path.exists(a.output) and not os.path.isdir(a.output):
            raise ConfigError(f"--output: {a.output!r} exists and is not a directory")
        device = resolve_device(a.device, log=lambda m: print(f"{PROG}: {m}", file=sys.stderr))
        os.makedirs(a.output, exist_ok=True)
        if a.flight is not None:
            return _replay(spec, a, device)
        prog = Progress(f"{spec.name[:30]} {shard[0]}/{shard[1]}", quiet=a.quiet)
        if a.executor == "ray":
            from .campaign_ray import run_on_ray  # noqa: PLC0415

            workers = a.workers or (_gpu_count() if device == "cuda" else default_jobs())
            prog.label = f"{spec.name[:30]} on ray ({workers} workers)"
            result = run_on_ray(spec, device, a.solver, workers, a.address, a.jobs, progress=prog)
        else:
            result = run_campaign(spec, device=device, shard=shard, solver=a.solver, progress=prog, jobs=a.jobs)
        result["meta"]["replay_args"] = replay_args(a, spec)
        if shard[1] > 1:
            report.write_part(result, a.output)
            print(f"{PROG}: wrote part {shard[0]}/{shard[1]} ({len(result['rows'])} flights) to {a.output}; "
                  f"merge the parts with '{PROG} merge'")
            return 0
        summary = write_outputs(result, a.output, figures=not a.no_figures)
        _print_summary(summary)
        return 0
    except (ConfigError, DeviceError) as exc:
        print(f"{PROG}: error: {str(exc)[:600]}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output directory that cannot be written
        print(f"{PROG}: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
