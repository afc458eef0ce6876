"""``guidance_stack``: every node a scenario run needs, in one process, on real topics.

::

    ros2 run mppi_guidance_ros guidance_stack --scenario trapezoid_wind
    ros2 run mppi_guidance_ros guidance_stack --scenario line_wind --run mppi_with_ndo --record run.mcap
    ros2 run mppi_guidance_ros guidance_stack --mode lockstep --ros-args -r __ns:=/uav1
    ros2 run mppi_guidance_ros guidance_stack --keep-running --ros-args -p on_complete:=loiter

The launch-free "whole stack": ``virtual_target``, ``ndo_estimator`` (runs with an NDO),
``mppi_controller``, ``pursuit_guidance``, ``l1_guidance`` or ``npfg_guidance`` and ``uav_simulator`` (publishing ``/clock``;
every node on ``use_sim_time``) are started on one executor in this process, with the
parameters of the scenario run (:class:`~mppi_guidance_ros.ros_engine.InProcessStack`).
Unlike the demo's engine they use the real names (``/odom``, ``/path``, ``/clock``,
``/mppi_controller/optimal_path`` ...; ``--ros-args -r __ns:=/uav1`` and other remappings
apply to every node as with ``ros2 run``), so RViz, Foxglove, ``ros2 topic echo`` and
``ros2 bag record`` in other processes see them. ``-p name:=value`` and ``--params-file``
in ``--ros-args`` reach every node; where they name a parameter the scenario sets, the
scenario's value wins.

Time: ``--mode realtime`` (default) steps the simulator on a wall timer, ``--rate-factor``
sim seconds per wall second; ``--mode lockstep`` steps as fast as the loop answers
(deterministic). The run ends at completion or after the scenario's duration; the process
prints the run's scores and exits 0. ``--keep-running``: the simulator flies on after
completion (the controllers' ``on_complete`` behaviour, by default a loiter around the last
waypoint) until SIGINT. ``--record FILE.mcap``: every topic of the run into MCAP (ROS 2
encoding; ``ros2 bag info``/``play`` and Foxglove open it).

Exit codes: 0 done or interrupted (SIGINT, SIGTERM); 1 the run stalled, a node failed or the
recording could not be written (one line naming the file and the OS error, and no "recorded"
line: the run stops at the failed write; the file keeps its complete chunks); 2 bad arguments or
input (one line naming the field and value).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

from .core.backend import DeviceError, resolve_device
from .core.mppi import BACKENDS, resolve_backend
from .core.validation import ConfigError
from .cli_types import integer, number
from .core.limits import LIMITS
from .core.scenario import PRESETS, load_scenario

PROG = "guidance_stack"
MODES = ("realtime", "lockstep")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        self.exit(2, f"{self.prog}: error: {message}\n")


_rate = number("--rate-factor", 0.01, 100.0)
_seed = integer("--seed", *LIMITS["seed"][:2])  # the controller node's seed range


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Every node of a scenario run in one process, on real ROS topics.",
                epilog="ROS arguments go after --ros-args (remappings, -r __ns:=/uav1, -p, --params-file).")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default=None, help="a shipped scenario (default trapezoid_wind)")
    src.add_argument("--scenario-file", metavar="PATH", help="a scenario YAML file")
    p.add_argument("--run", metavar="NAME", help="the scenario's run to fly (default: its first run)")
    p.add_argument("--mode", choices=MODES, default="realtime",
                   help="realtime: wall-clock steps (default); lockstep: as fast as the loop answers")
    p.add_argument("--rate-factor", type=_rate, default=1.0, metavar="F",
                   help="realtime: sim seconds per wall second, in [0.01, 100] (default 1)")
    p.add_argument("--record", metavar="FILE.mcap", help="record every topic of the run into MCAP (ROS 2 encoding)")
    p.add_argument("--keep-running", action="store_true",
                   help="after completion keep flying (on_complete behaviour) until SIGINT")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="MPPI device (default auto)")
    p.add_argument("--backend", choices=BACKENDS, default="auto",
                   help="MPPI backend (auto: kernel on CUDA; on the CPU jit where numba imports, else array)")
    p.add_argument("--preset", choices=("auto",) + PRESETS, default="auto",
                   help="MPPI sizes: paper or fast; auto = paper on CUDA, fast on the CPU")
    p.add_argument("--seed", type=_seed, default=0, help="MPPI noise seed (default 0)")
    return p


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """``(our arguments, ['--ros-args', ...])``: everything from the first ``--ros-args`` on is ROS's."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return list(argv), []


def _fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr, flush=True)
    return 2


def _ros_args_error(ros_args: list[str]) -> str | None:
    """Why rcl refuses the ``--ros-args`` (its own log line silenced: one line is ours), or ``None``."""
    import rclpy  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    if not ros_args:
        return None
    ctx = rclpy.Context()
    sys.stderr.flush()
    saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        rclpy.init(args=[PROG] + ros_args, context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl's parse errors
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return msg.split(", at /")[0]
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    rclpy.try_shutdown(context=ctx)
    return None


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, ros_args = split_ros_args(argv)
    args = build_parser().parse_args(ours)
    try:
        if args.backend == "kernel" and args.device == "cpu":
            raise ConfigError("--backend: 'kernel' needs --device cuda")
        source = args.scenario_file or args.scenario or "trapezoid_wind"
        scn = load_scenario(source, preset="paper" if args.preset == "auto" else args.preset)
        run = scn.run(args.run) if args.run else scn.runs[0]
        if args.record:
            folder = os.path.dirname(os.path.abspath(args.record))
            if not os.path.isdir(folder):
                raise ConfigError(f"--record: folder {folder!r} does not exist")
        device = resolve_device(args.device, log=lambda m: print(f"{PROG}: {m}", flush=True))
        preset = args.preset if args.preset != "auto" else ("paper" if device == "cuda" else "fast")
        if args.backend == "kernel" and device != "cuda":
            raise ConfigError("--backend: 'kernel' needs --device cuda")
        try:   # auto: the kernel on CUDA; on the CPU the jit where numba imports, else the array path
            backend = resolve_backend(args.backend, device, log=lambda m: print(f"{PROG}: {m}", flush=True))
        except ConfigError as exc:
            raise ConfigError(f"--{exc}") from None
        scn = load_scenario(source, preset=preset)
        run = scn.run(run.name)
    except (ConfigError, DeviceError) as exc:
        return _fail(str(exc))
    try:
        import rclpy  # noqa: F401, PLC0415

        from .recording import RecordingError  # noqa: PLC0415
        from .ros_engine import InProcessStack  # noqa: PLC0415
    except ImportError as exc:
        return _fail(f"needs rclpy and the ROS 2 messages ({exc}); install ROS 2 Jazzy (see README)")

    why = _ros_args_error(ros_args)
    if why:
        return _fail(f"--ros-args: {why}")
    extra = {}
    if args.keep_running:
        extra["uav_simulator"] = {"stop_on_complete": False, "duration": 0.0}
    stack = InProcessStack(scn, run, device=device, seed=args.seed, backend=backend, namespace="/",
                           isolate=False, args=ros_args, mode=args.mode, real_time_factor=args.rate_factor,
                           record=args.record, lean=False, extra_parameters=extra, executor="single")
    rc = 0

    def request_stop(*_):
        # Only a flag: the spin loop ends at its next poll (50 ms), between callbacks. An exception
        # raised here could land inside rclpy's C code (message conversion) as a RuntimeError.
        stack.stop_requested = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)  # a supervisor, `timeout`: like SIGINT
    started, reported = False, None
    try:
        try:
            stack.start()
        except (RecordingError, ConfigError, ValueError) as exc:
            return _fail(str(exc).splitlines()[0])
        except Exception as exc:  # noqa: BLE001 - rclpy's errors for unparsable --ros-args, refused parameters
            return _fail(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}")
        started = True
        sim = stack.nodes["uav_simulator"]
        names = sorted({n for node in stack.nodes.values() for n in (p.topic_name for p in node.publishers)
                        if not n.endswith(("/rosout", "/parameter_events"))})
        print(f"{PROG}: {scn.name} / {run.name} | {args.mode}"
              + (f" x{args.rate_factor:g}" if args.mode == "realtime" else "")
              + f" | device {device} ({backend}) | preset {preset} | namespace {sim.get_namespace()}", flush=True)
        print(f"{PROG}: publishing {', '.join(names)}", flush=True)
        t0 = time.perf_counter()
        result = stack.run()
        s = result.summary()
        t_done = f"{result.time_to_complete:.2f} s" if result.time_to_complete is not None else "not completed"
        print(f"{PROG}: {run.name}: {t_done}, cost sum {s['cost_sum']:.1f}, max cross-track error "
              f"{result.max_cross_track_error:.3f} m, {time.perf_counter() - t0:.1f} s wall", flush=True)
        if args.keep_running:
            print(f"{PROG}: flying on after completion (on_complete); Ctrl-C to stop", flush=True)
            stack.spin_until(lambda: False)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
    except RecordingError as exc:  # a write to the MCAP file failed (a full disk): the run stops
        reported = str(exc)
        print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
        rc = 1
    except Exception as exc:  # noqa: BLE001 - a stalled run (RuntimeError), a node that failed
        from rclpy.executors import ExternalShutdownException  # noqa: PLC0415

        if isinstance(exc, ExternalShutdownException):
            print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
        else:
            print(f"{PROG}: error: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            if os.environ.get("GUIDANCE_STACK_TRACEBACK"):
                import traceback  # noqa: PLC0415

                traceback.print_exc()
            rc = 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not break the clean-up
        mc = stack.mcap
        try:
            stack.close()
        except RecordingError as exc:  # the summary could not be written (or an earlier write failed)
            if str(exc) != reported:
                print(f"{PROG}: error: {exc}", file=sys.stderr, flush=True)
            rc = 1
        if started and mc is not None and mc.file.error is None:
            counts = mc.file.counts
            print(f"{PROG}: recorded {sum(counts.values())} messages on {len(counts)} topics to {args.record}",
                  flush=True)
    return rc


def entry_point():
    sys.exit(main())


if __name__ == "__main__":
    entry_point()
