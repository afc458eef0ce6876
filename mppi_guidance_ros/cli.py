"""``mppi_guidance_demo``: fly the paper's case studies and write tables, data and plots.

Examples::

    mppi_guidance_demo --list
    mppi_guidance_demo --scenario wind --output results/wind          # both wind scenarios
    mppi_guidance_demo --scenario trapezoid_pursuit --device cuda --preset paper
    mppi_guidance_demo --scenario-file my.yaml --engine core --seed 3

Exit codes: 0 success, 2 bad arguments or input (one line naming the field and value).
Everything is checked before the first run flies: the scenario files (read once each), the
runs named, the device's memory for every MPPI run's K x N, and that the output folder can be
written. Output folders are named after the sanitised scenario names (letters, digits, ``_``,
``-``, ``.``), never after the path given.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import tempfile
import time

from .cli_types import integer
from .core.backend import DeviceError, resolve_device
from .core.validation import ConfigError
from .core.mppi import resolve_backend
from .core.limits import LIMITS, check_mppi_memory
from .core.runner import COLUMNS, run_scenario
from .core.scenario import PRESETS, STUDIES, is_path, list_scenarios, load_scenario, parse_scenario, read_scenario_data

ENGINES = ("ros", "core")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no traceback
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="mppi_guidance_demo",
                description="Fly the paper's MPPI path-following case studies and compare with pursuit guidance.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", help="a shipped scenario or case study (see --list)")
    src.add_argument("--scenario-file", metavar="PATH", help="a scenario YAML file")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios and case studies, then exit")
    p.add_argument("--output", metavar="DIR", help="output folder (default: results/<scenario>)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="compute device for MPPI (default: auto = CUDA when usable, else CPU)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the MPPI noise (default 0)")
    p.add_argument("--preset", choices=("auto",) + PRESETS, default="auto",
                   help="MPPI sizes: paper (K=4096, N=100, 0.01 s) or fast (K=1024, N=20, 0.05 s); "
                        "auto = paper on CUDA and with the CPU JIT backend, fast on the NumPy array path")
    p.add_argument("--engine", choices=ENGINES, default="ros",
                   help="ros: the rclpy nodes over topics in one process (default); core: the ROS-free runner")
    p.add_argument("--backend", choices=("auto", "array", "kernel", "jit"), default="auto",
                   help="MPPI backend: array (NumPy/CuPy code path), kernel (fused CUDA) or jit (fused CPU, numba); "
                        "auto = kernel on CUDA, jit on the CPU when numba imports, else array")
    p.add_argument("--runs", metavar="NAMES", help="comma-separated subset of the scenario's runs")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--verbose", action="store_true", help="show the ROS nodes' INFO log lines (engine ros)")
    p.add_argument("--record", metavar="FILE.mcap", help="engine ros: record every topic of each run into MCAP "
                   "(ROS 2 encoding, as ros2 bag; FILE_<run>.mcap when there are several runs)")
    return p


_seed = integer("--seed", *LIMITS["seed"][:2])  # the controller node's seed range


def safe_name(name: str, limit: int = 64) -> str:
    """A folder name from a scenario name: letters, digits, ``_``, ``-``, ``.`` (others become
    ``_``), no leading dot, at most ``limit`` characters; ``scenario`` if nothing is left."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:limit].lstrip(".")
    return out or "scenario"


def _check_output(path: str) -> None:
    """Create the output folder and prove it writable, before any work."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except FileExistsError:
        raise ConfigError(f"--output: {path!r} exists and is not a folder") from None
    except OSError as exc:
        raise ConfigError(f"--output: cannot write to {path!r} ({exc.strerror or exc})") from None


def _progress_printer(quiet: bool, after_s: float = 2.0):
    """Progress lines on stderr for runs that take longer than ``after_s`` seconds."""
    if quiet:
        return None
    tty = sys.stderr.isatty()
    start, last = {}, {}

    def cb(name, frac):
        now = time.perf_counter()
        if name not in start or frac < last.get((name, "frac"), 0.0):  # a new run of that name
            start[name] = now
            last.pop(name, None)
        last[(name, "frac")] = frac
        if now - start[name] < after_s:
            return
        mark = int(frac * 10 + 1e-9)
        if last.get(name) == mark:
            return
        last[name] = mark
        end = "\n" if (frac >= 1.0 or not tty) else ""
        sys.stderr.write(("\r" if tty else "") + f"  {name:<24s} {frac * 100:5.1f} %" + end)
        sys.stderr.flush()

    return cb


def format_table(scenario: str, results, description: str = "") -> str:
    head = (f"{'run':<22s} {'controller':<10s} {'cost sum':>14s} {'done':>5s} {'t_done[s]':>9s} "
            f"{'max XTE[m]':>10s} {'mean XTE[m]':>11s} {'max|a|':>7s} {'ms/iter':>8s}")
    lines = [f"== {scenario}" + (f": {description}" if description else ""), head, "-" * len(head)]
    for r in results:
        t_done = f"{r.time_to_complete:.2f}" if r.time_to_complete is not None else "-"
        ms = f"{r.mppi_ms_per_iteration:.2f}" if r.mppi_ms_per_iteration is not None else "-"
        lines.append(f"{r.name:<22s} {r.controller:<10s} {r.cost_sum:14,.1f} {('yes' if r.completed else 'no'):>5s} "
                     f"{t_done:>9s} {r.max_cross_track_error:10.3f} {r.mean_cross_track_error:11.3f} "
                     f"{r.max_abs_accel:7.1f} {ms:>8s}")
    return "\n".join(lines)


def write_outputs(scn, results, out_dir, engine, device, seed, preset, plots=True) -> dict:
    os.makedirs(out_dir, exist_ok=True)
    summary = {"scenario": scn.name, "engine": engine, "device": device, "seed": seed, "preset": preset,
               "runs": [r.summary() for r in results]}
    with open(os.path.join(out_dir, "summary.json"), "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    for r in results:
        with open(os.path.join(out_dir, f"{r.name}.csv"), "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS)
            cols = [r.series[c] for c in COLUMNS]
            for row in zip(*cols):
                w.writerow([repr(float(v)) for v in row])
    if plots:
        from .plotting import plot_scenario  # noqa: PLC0415

        plot_scenario(scn, results, out_dir)
    return summary


def _engine_runner(engine: str, verbose: bool = False):
    if engine == "core":
        return run_scenario
    try:
        from .ros_engine import run_scenario_ros  # noqa: PLC0415
        import rclpy.logging  # noqa: PLC0415
    except ImportError as exc:
        raise ConfigError(f"--engine: 'ros' needs rclpy and the ROS 2 messages ({exc}); "
                          f"install ROS 2 Jazzy (see README) or pass --engine core") from None
    if verbose:
        return run_scenario_ros

    def quiet_run(*args, **kwargs):
        """The nodes' INFO lines are for operators, not for the demo's table: WARN and up
        while the demo flies, then the process's logging level as it was."""
        before = rclpy.logging.get_logger_level("")
        rclpy.logging.set_logger_level("", rclpy.logging.LoggingSeverity.WARN)
        try:
            return run_scenario_ros(*args, **kwargs)
        finally:
            rclpy.logging.set_logger_level("", before)

    return quiet_run


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.list:
        print("Scenarios:")
        for name in list_scenarios():
            try:
                desc = load_scenario(name).description
            except ConfigError as exc:
                desc = f"(invalid: {exc})"
            print(f"  {name:<20s} {desc}")
        print("Case studies (groups of scenarios):")
        for k, v in STUDIES.items():
            print(f"  {k:<20s} {', '.join(v)}")
        return 0
    if not args.scenario and not args.scenario_file:
        build_parser().error("one of --scenario or --scenario-file is required (or --list)")
    record_errors = ()
    try:
        if args.backend == "kernel" and args.device == "cpu":
            raise ConfigError("--backend: 'kernel' needs --device cuda")
        if args.record is not None and args.engine != "ros":
            raise ConfigError("--record: needs --engine ros (the core engine publishes no topics)")
        if args.record is not None and not os.path.isdir(os.path.dirname(os.path.abspath(args.record))):
            raise ConfigError(f"--record: the folder of {args.record[:200]!r} does not exist")
        if args.scenario_file:
            names, single = [args.scenario_file], True
        elif args.scenario in STUDIES:
            names, single = list(STUDIES[args.scenario]), False
        else:
            names, single = [args.scenario], True
        if args.scenario and args.scenario not in STUDIES and is_path(args.scenario):
            raise ConfigError(f"--scenario: {args.scenario[:200]!r} looks like a file path; "
                              "pass a file with --scenario-file")
        if args.output is not None and not args.output.strip():
            raise ConfigError("--output: expected a folder, got an empty string")
        # Validate every input before any work (and before the device is probed); each file is read once.
        runs = None
        if args.runs is not None:
            runs = [r.strip() for r in args.runs.split(",")]
            if not any(runs) or not all(runs):
                raise ConfigError(f"--runs: expected comma-separated run names, got {args.runs[:200]!r}")
        datas = [read_scenario_data(n) for n in names]
        guess = "paper" if args.preset == "auto" else args.preset
        checked = []
        for data, src in datas:
            scn = parse_scenario(data, guess)
            scn.source = src
            for r in runs or ():
                scn.run(r)  # raises ConfigError naming the unknown run
            checked.append(scn)
        runner = _engine_runner(args.engine, args.verbose)
        device = resolve_device(args.device, log=lambda m: print(m, file=sys.stderr))
        if args.backend == "kernel" and device != "cuda":
            raise ConfigError("--backend: 'kernel' needs --device cuda")
        try:
            backend = resolve_backend(args.backend, device, log=lambda m: print(m, file=sys.stderr))
        except ConfigError as exc:
            raise ConfigError(f"--{exc}") from None
        # the paper's sizes hold 100 Hz with the fused kernels (docs/PERFORMANCE.md), not on the array path
        preset = args.preset if args.preset != "auto" else ("paper" if backend in ("kernel", "jit") else "fast")
        if backend == "kernel" and device != "cuda":
            raise ConfigError("--backend: 'kernel' needs --device cuda")
        scenarios = checked
        if preset != guess:
            scenarios = []
            for data, src in datas:
                scn = parse_scenario(data, preset)
                scn.source = src
                scenarios.append(scn)
        for scn in scenarios:
            for w in scn.warnings:
                print(f"mppi_guidance_demo: warning: {scn.name[:60]}: {w}", file=sys.stderr)
            for r in scn.runs:
                if r.mppi is not None and (not runs or r.name in runs):
                    check_mppi_memory(r.mppi.samples, r.mppi.horizon, device, backend, where=f"{r.name}.mppi")
        label = args.scenario if args.scenario in STUDIES else safe_name(scenarios[0].name)
        out_root = args.output or os.path.join("results", label)
        dirs = [out_root] if single else [os.path.join(out_root, safe_name(s.name)) for s in scenarios]
        for d in dirs:
            _check_output(d)
        print(f"mppi_guidance_demo: {label} | engine {args.engine} | device {device} ({backend}) | "
              f"preset {preset} | seed {args.seed}")
        index = []
        progress = _progress_printer(args.quiet)
        if args.record:
            from .recording import RecordingError  # noqa: PLC0415 - rclpy only with --engine ros

            record_errors = (RecordingError,)
        for scn, out_dir in zip(scenarios, dirs):
            t0 = time.perf_counter()
            rec = {}
            if args.record:  # engine ros: one MCAP file per run (ros_engine.record_paths)
                from .ros_engine import record_paths  # noqa: PLC0415

                paths = record_paths(args.record, [r.name for r in scn.runs if not runs or r.name in runs],
                                     None if single else scn.name)
                rec = {"record": paths.get}
            results = runner(scn, device=device, seed=args.seed, backend=backend, progress=progress, runs=runs,
                             **rec)
            if rec:
                print(f"   recorded {', '.join(paths.values())}")
            write_outputs(scn, results, out_dir, args.engine, device, args.seed, preset, plots=not args.no_plots)
            print(format_table(scn.name, results, scn.description))
            print(f"   {time.perf_counter() - t0:.1f} s wall; wrote {out_dir}/summary.json, "
                  f"{len(results)} CSV files" + ("" if args.no_plots else " and PNG plots"))
            index.append({"scenario": scn.name, "dir": os.path.relpath(out_dir, out_root)})
        if not single:
            with open(os.path.join(out_root, "index.json"), "w", encoding="utf-8") as fh:
                json.dump({"study": args.scenario, "scenarios": index}, fh, indent=2)
                fh.write("\n")
    except (ConfigError, DeviceError) as exc:
        msg = " ".join(str(exc).splitlines())
        print(f"mppi_guidance_demo: error: {msg[:600]}", file=sys.stderr)
        return 2
    except record_errors as exc:  # a recording that could not be written (a full disk)
        print(f"mppi_guidance_demo: error: {' '.join(str(exc).splitlines())[:600]}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mppi_guidance_demo: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
