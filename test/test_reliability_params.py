"""Reliability (docs/RELIABILITY.md), parameters, devices and the security surface, through the real nodes.

* every parameter of every node has a range, a set of choices, a pattern or a fixed type;
* out-of-range, wrong-type and inconsistent values are refused at start naming the
  parameter (in-process: an exception; as a process: exit code 1 and a FATAL line) and at
  run time with a reason, the node keeping its old values and objects;
* ``device: cuda`` without CUDA refuses to start; ``auto`` falls back to the CPU and says
  so; a solver exception mid-run (a CUDA error, simulated) moves the controller to the CPU
  or, on the CPU, holds a zero command, without killing the node;
* no YAML tag in a scenario or params file runs code.
"""

from __future__ import annotations

import ast
import os

import pytest

from ros_fixtures import (PAPER_MPPI, REPO, ControllerRig, RosHarness, diag_level, diag_message, diag_status,  # noqa: I001
                          diag_values, make_odom, make_point, params)

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from mppi_guidance_ros.core.backend import cuda_status  # noqa: E402
from mppi_guidance_ros.core.validation import ConfigError  # noqa: E402
from mppi_guidance_ros.nodes.base import run_node  # noqa: E402
from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode, mppi_specs  # noqa: E402
from mppi_guidance_ros.nodes.ndo_estimator import NdoEstimatorNode, ndo_specs  # noqa: E402
from mppi_guidance_ros.nodes.pursuit_guidance import PursuitGuidanceNode, pursuit_specs  # noqa: E402
from mppi_guidance_ros.nodes.uav_simulator import UavSimulatorNode, simulator_specs  # noqa: E402
from mppi_guidance_ros.nodes.virtual_target import VirtualTargetNode, target_specs  # noqa: E402

CPU = params(**PAPER_MPPI, device="cpu")
FAST = params(**PAPER_MPPI, samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu")
NODES = [(UavSimulatorNode, simulator_specs, []), (NdoEstimatorNode, ndo_specs, []),
         (VirtualTargetNode, target_specs, []), (MppiControllerNode, mppi_specs, CPU),
         (PursuitGuidanceNode, pursuit_specs, [])]
IDS = [c[0].NODE_NAME for c in NODES]
NO_CUDA = not cuda_status()[0]


@pytest.fixture
def h():
    with RosHarness() as harness:
        yield harness


@pytest.mark.parametrize("cls,specs,extra", NODES, ids=IDS)
def test_every_parameter_has_a_range_choices_pattern_or_fixed_type(cls, specs, extra):
    for s in specs():
        t = s.type_().name
        if t in ("DOUBLE", "INTEGER", "DOUBLE_ARRAY", "INTEGER_ARRAY"):
            assert s.lo is not None and s.hi is not None and s.lo <= s.hi, s.name
        elif t == "STRING":
            assert s.choices or s.pattern, s.name
        else:
            assert t == "BOOL", s.name
        assert s.description, s.name


def _bad_values(spec):
    """Out-of-range and wrong-type values for a spec (each must be refused)."""
    t = spec.type_().name
    if t == "DOUBLE":
        return [spec.hi * 10 + 1, spec.lo - abs(spec.lo) - 1, float("nan"), "ten", True]
    if t == "INTEGER":
        return [int(spec.hi) + 1, int(spec.lo) - 1, 1.5, "ten"]
    if t == "STRING":
        return ["not a choice or a frame !"] if spec.choices or spec.pattern else []
    if t == "BOOL":
        return ["yes", 1]
    if t == "DOUBLE_ARRAY":
        return [[spec.hi * 10 + 1] * max(2, abs(spec.length or 2)), "ten"]
    return []


def _cases():
    for cls, specs, extra in NODES:
        for s in specs():
            for i, v in enumerate(_bad_values(s)):
                yield pytest.param(cls, extra, s.name, v, id=f"{cls.NODE_NAME}.{s.name}.{i}")


@pytest.mark.parametrize("cls,extra,name,value", list(_cases()))
def test_a_bad_value_is_refused_at_start_naming_the_parameter(h, cls, extra, name, value):
    with pytest.raises(Exception, match=name.replace(".", r"\.")):
        h.add(cls, node_name=f"bad_{abs(hash((name, repr(value)))) % 10**6}",
              parameter_overrides=extra + [Parameter(name, value=value)])


@pytest.mark.parametrize("cls,specs,extra", NODES, ids=IDS)
def test_bad_values_at_run_time_are_refused_with_a_reason_and_the_old_values_kept(h, cls, specs, extra):
    node = h.add(cls, parameter_overrides=extra)
    before = dict(node.params.values)
    refused = 0
    for s in specs():
        for v in _bad_values(s):
            res = node.set_parameters([Parameter(s.name, value=v)])[0]
            assert not res.successful and res.reason, (s.name, v)
            refused += 1
    assert refused > 5
    assert node.params.values == before
    for s in specs():  # the declared values did not move either
        if not node.has_parameter(s.name) or node.get_parameter_or(s.name, None) is None:
            continue
        try:
            got = node.get_parameter(s.name).value
        except Exception:  # noqa: BLE001 - an empty typed array stays uninitialised in rclpy
            assert before[s.name] == [], s.name
            continue
        got = list(got) if hasattr(got, "tolist") or isinstance(got, (list, tuple)) else got
        assert (got if got is not None else []) == before[s.name], s.name


INCONSISTENT = [
    (UavSimulatorNode, [], {"wind.f_min": 3.0, "wind.f_max": 2.0}, "wind.f_max"),
    (UavSimulatorNode, [], {"duration": 0.005}, "duration"),
    (MppiControllerNode, FAST, {"candidates_count": 100}, "candidates_count"),
    (MppiControllerNode, FAST, {"cost.type": "weights", "cost.path_distance": 0.0, "cost.target_distance": 0.0,
                                "cost.heading_error": 0.0, "cost.progress": 0.0, "cost.cost_to_go": 0.0}, "zero"),
    (MppiControllerNode, FAST, {"cost.type": "weights", "cost.path_distance": 1.0,
                                "cost.keep_out.zones": [1.0, 2.0]}, "cost.keep_out.zones"),
    (MppiControllerNode, CPU, {"backend": "kernel"}, "backend"),
    (VirtualTargetNode, [], {"waypoints": [0.0, 0.0, 0.0, 0.0]}, "zero-length"),
    (NdoEstimatorNode, [], {"stamp_period": 1e-10}, "stamp_period"),
    (NdoEstimatorNode, [], {"stamp_period": 9.99e-7}, "stamp_period"),
    (VirtualTargetNode, [], {"waypoints": [0.0, 0.0, 1.0]}, "waypoints"),
]


@pytest.mark.parametrize("cls,extra,values,text", INCONSISTENT, ids=[f"{c[0].NODE_NAME}-{c[3]}" for c in INCONSISTENT])
def test_inconsistent_sets_are_refused_at_start_and_at_run_time(h, cls, extra, values, text):
    over = extra + [Parameter(k, value=v) for k, v in values.items()]
    with pytest.raises((ConfigError, ValueError, Exception), match=text):
        h.add(cls, node_name="inconsistent", parameter_overrides=over)
    node = h.add(cls, parameter_overrides=extra)
    before = dict(node.params.values)
    settable = [Parameter(k, value=v) for k, v in values.items() if not node.describe_parameter(k).read_only]
    if settable:
        res = node.set_parameters_atomically(settable)
        assert not res.successful and text in res.reason
        assert node.params.values == before


@pytest.mark.parametrize("args,text", [
    (["-p", "airspeed:=-1.0"], "airspeed"),
    (["-p", "airspeed:=fast"], "airspeed"),
    (["-p", "wind.model:=hurricane"], "wind.model"),
    (["-p", "map_frame:="], "map_frame"),
])
def test_a_process_refuses_to_start_with_exit_code_1_and_a_fatal_line_naming_the_parameter(capfd, args, text):
    assert run_node(UavSimulatorNode, ["--ros-args"] + args) == 1
    err = capfd.readouterr().err
    assert "FATAL" in err and text in err


def test_ndo_stamp_snapping_uses_integer_ticks_down_to_the_smallest_period(h):
    """A period that rounds to 0 ns used to divide by zero in the odometry callback."""
    node = h.add(NdoEstimatorNode, parameter_overrides=params(stamp_period=1e-6))
    assert node._time(1_234_567_890) == 1_234_568 * 1e-6
    assert node.set_parameters([Parameter("stamp_period", value=0.01)])[0].successful
    for k in (0, 1, 7, 99, 100, 12345):  # whole steps give steps * sim_dt bit for bit
        assert node._time(k * 10_000_000 + 3) == k * 0.01
    assert not node.set_parameters([Parameter("stamp_period", value=5e-10)])[0].successful
    assert node.params["stamp_period"] == 0.01


def test_a_misspelt_parameter_is_reported(h, capfd):
    node = h.add(NdoEstimatorNode, parameter_overrides=params(gain_z=3.0))
    assert node.counters.counts["parameter_unknown"] == 1
    assert "'gain_z' is not a parameter of this node" in capfd.readouterr().err


# --------------------------------------------------------------------------- device
@pytest.mark.skipif(not NO_CUDA, reason="CUDA is usable here")
def test_device_cuda_without_cuda_refuses_to_start_with_a_clear_message(capfd):
    assert run_node(MppiControllerNode, ["--ros-args", "-p", "device:=cuda", "-p", "samples:=64"]) == 1
    err = capfd.readouterr().err
    assert "device: 'cuda' requested but" in err and "FATAL" in err


@pytest.mark.skipif(not NO_CUDA, reason="CUDA is usable here")
def test_device_auto_falls_back_to_the_cpu_says_so_and_picks_the_cpu_backend(h, capfd):
    from mppi_guidance_ros.core.mppi_jit import numba_status  # noqa: PLC0415

    cpu_backend = "jit" if numba_status()[0] else "array"  # the fused CPU kernel where Numba imports
    ctrl = h.add(MppiControllerNode, parameter_overrides=params(samples=64, horizon=10, device="auto",
                                                                diagnostics_period=0.01))
    assert (ctrl.device, ctrl.backend) == ("cpu", cpu_backend)
    assert "device auto -> cpu" in ctrl.device_note
    assert "falling back to the CPU" in capfd.readouterr().err
    diags = h.listen(DiagnosticArray, "/diagnostics")
    h.spin_until(lambda: ctrl.diag_pub.get_subscription_count(), what="diagnostics subscription")
    ctrl.publish_diagnostics(None)
    h.spin_until(lambda: diag_status(diags, "mppi_controller") is not None, what="diagnostics")
    v = diag_values(diag_status(diags, "mppi_controller"))
    assert v["device"] == "cpu" and v["backend"] == cpu_backend and "device auto -> cpu" in v["device_note"]


def _flying_controller(h, extra=()):
    r = ControllerRig(h, MppiControllerNode, FAST + params(diagnostics_period=0.01) + list(extra))
    ctrl, cmds, diags, po, pt = r.node, r.cmds, r.diags, r.po, r.pt

    def fly(k):
        n = len(cmds)
        ns = k * 50_000_000  # every pose a control tick (control_dt 0.05)
        po.publish(make_odom(ns, 0.5 * k, 0.0, 0.3))
        pt.publish(make_point(ns, 0.5 * k + 4.0, 3.0))
        h.spin_until(lambda: len(cmds) == n + 1, what=f"command {k}")
        return cmds[-1].accel.linear.y

    return ctrl, cmds, diags, fly


def _raise_cuda(*_a, **_k):
    raise RuntimeError("cudaErrorIllegalAddress: an illegal memory access was encountered (simulated)")


def test_solver_error_on_the_cpu_holds_zero_diagnostics_error_and_recovers(h, capfd):
    ctrl, cmds, diags, fly = _flying_controller(h)
    assert fly(0) != 0.0
    if ctrl.rt.realtime:  # the start-up timing probe solves too: let it finish before the solver breaks
        h.spin_until(lambda: ctrl.rt.t_iter_full is not None, what="the start-up timing probe")
    good = ctrl.mppi.command
    ctrl.mppi.command = _raise_cuda
    assert fly(1) == 0.0 and fly(2) == 0.0  # zero command, the node lives on
    assert ctrl.counters.counts["solver_error"] == 2
    h.spin_until(lambda: diag_level(diag_status(diags, "mppi_controller")) == 2, what="ERROR")
    assert "solver error" in diag_message(diag_status(diags, "mppi_controller"))
    assert "illegal memory access" in capfd.readouterr().err
    ctrl.mppi.command = good
    assert fly(3) != 0.0  # the next control tick solves again
    h.spin_until(lambda: diag_level(diag_status(diags, "mppi_controller")) < 2, what="no longer ERROR")


def test_cuda_error_mid_run_moves_the_controller_to_the_cpu_backend(h, capfd):
    ctrl, cmds, diags, fly = _flying_controller(h)
    assert fly(0) != 0.0
    # Pretend the controller runs on CUDA with the fused kernel, and the kernel fails.
    ctrl.device, ctrl.backend = "cuda", "kernel"
    broken = ctrl.mppi
    broken.command = _raise_cuda
    a = fly(1)
    assert ctrl.mppi is not broken and (ctrl.device, ctrl.backend) == ("cpu", "array")
    assert ctrl.mppi.device == "cpu" and a != 0.0  # solved on the CPU in the same step
    assert fly(2) != 0.0 and ctrl.solves == 3
    err = capfd.readouterr().err
    assert "switching to the CPU" in err and "illegal memory access" in err
    h.spin_until(lambda: "running on the CPU after a CUDA error" in diag_message(diag_status(diags, "mppi_controller")),
                 what="diagnostics WARN")
    v = diag_values(diag_status(diags, "mppi_controller"))
    assert v["device"] == "cpu" and "illegal memory access" in v["fallback_reason"]


def test_candidate_trajectories_are_the_real_rollouts_of_the_solver(h):
    from visualization_msgs.msg import MarkerArray  # noqa: PLC0415

    ctrl, cmds, diags, fly = _flying_controller(h, params(publish_candidates=True, candidates_count=7))
    cand = h.listen(MarkerArray, "mppi_controller/candidate_trajectories")
    h.spin_until(lambda: ctrl.cand_pub.get_subscription_count(), what="candidates subscription")
    fly(0)
    h.spin_until(lambda: cand, what="candidates")
    expected = ctrl.mppi.candidate_trajectories(7)
    got = [[(p.x, p.y) for p in mk.points] for mk in cand[0].markers]
    assert len(got) == 7 and [list(map(tuple, t)) for t in expected.tolist()] == got
    assert ctrl.mppi.keep_rollouts  # on while published and subscribed
    ctrl.set_parameters([Parameter("publish_candidates", value=False)])
    fly(1)
    assert not ctrl.mppi.keep_rollouts
    # A backend that keeps no rollouts (the fused kernel): nothing published, said once
    ctrl.set_parameters([Parameter("publish_candidates", value=True)])
    ctrl.mppi.candidate_trajectories = lambda count: None
    n = len(cand)
    fly(2)
    fly(3)
    assert len(cand) == n and "keeps no sampled rollouts" in ctrl._candidates_note
    h.spin_until(lambda: "candidates" in diag_values(diag_status(diags, "mppi_controller")), what="diagnostics")


# --------------------------------------------------------------------------- security surface
EVIL_SCENARIO = """\
name: evil
waypoints: !!python/object/apply:os.system ["touch {marker}"]
"""
EVIL_PARAMS = """\
/**/ndo_estimator:
  ros__parameters:
    gain_x: !!python/object/apply:os.system ["touch {marker}"]
"""


def test_a_malicious_yaml_tag_in_a_scenario_file_is_refused_and_runs_nothing(tmp_path):
    from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415

    marker = tmp_path / "pwned"
    path = tmp_path / "evil.yaml"
    path.write_text(EVIL_SCENARIO.format(marker=marker))
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(str(path))
    assert not marker.exists()


def test_a_malicious_yaml_tag_in_a_params_file_is_refused_and_runs_nothing(tmp_path, capfd):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil_params.yaml"
    path.write_text(EVIL_PARAMS.format(marker=marker))
    assert run_node(NdoEstimatorNode, ["--ros-args", "--params-file", str(path)]) == 1
    assert "gain_x" in capfd.readouterr().err  # rcl's parser takes the tag's argument as plain data: wrong type
    assert not marker.exists()


def test_no_code_in_the_package_evaluates_input_or_opens_paths_it_is_not_given():
    """Static check of the package: no eval/exec/pickle/unsafe YAML/shell; the nodes open no files."""
    banned_calls = {"eval", "exec", "compile", "__import__"}
    banned_attrs = {("yaml", "load"), ("yaml", "unsafe_load"), ("yaml", "full_load"), ("os", "system"),
                    ("os", "popen"), ("pickle", "load"), ("pickle", "loads"), ("marshal", "loads")}
    pkg = os.path.join(REPO, "mppi_guidance_ros")
    for root, _, files in os.walk(pkg):
        for f in files:
            if not f.endswith(".py"):
                continue
            path = os.path.join(root, f)
            tree = ast.parse(open(path, encoding="utf-8").read(), path)
            for node in ast.walk(tree):
                if isinstance(node, ast.Import) or isinstance(node, ast.ImportFrom):
                    names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                    banned = {"pickle", "marshal", "subprocess", "shelve"}
                    if path.endswith(os.path.join("core", "value_worker.py")):
                        banned.discard("subprocess")   # the grid worker: checked below
                    assert not banned & set(names), (path, names)
                if isinstance(node, ast.Call):
                    fn = node.func
                    if isinstance(fn, ast.Name):
                        assert fn.id not in banned_calls, (path, fn.id, node.lineno)
                        if "nodes" in path or os.path.join("mppi_guidance_ros", "ros_engine", "") in path:
                            assert fn.id != "open", (path, node.lineno)
                    if isinstance(fn, ast.Attribute) and isinstance(fn.value, ast.Name):
                        assert (fn.value.id, fn.attr) not in banned_attrs, (path, fn.attr, node.lineno)
    # The one process the package starts, the cost-to-go worker: this interpreter running a fixed line of
    # code (argv a literal list: sys.executable, "-c", a string built from literals), never a shell. Its jobs
    # come back pickled (multiprocessing.connection) over a socket pair that only it and the node hold.
    tree = ast.parse(open(os.path.join(pkg, "core", "value_worker.py"), encoding="utf-8").read())
    popens = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
              and isinstance(n.func.value, ast.Name) and n.func.value.id == "subprocess"
              and n.func.attr not in ("TimeoutExpired", "DEVNULL")]
    assert [n.func.attr for n in popens] == ["Popen"]
    argv = popens[0].args[0]
    assert isinstance(argv, ast.List) and ast.unparse(argv.elts[0]) == "sys.executable"
    assert ast.unparse(argv.elts[1]) == "'-c'" and isinstance(argv.elts[2], ast.Name)
    assert all(k.arg != "shell" for k in popens[0].keywords)
    init = next(f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef) and popens[0] in ast.walk(f))
    code = [n for n in ast.walk(init) if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "code"]
    assert len(code) == 1 and isinstance(code[0].value, ast.JoinedStr)
    assert all(isinstance(v, ast.Constant) or ast.unparse(v.value) == "theirs.fileno()" for v in code[0].value.values)
    # no node parameter can carry a path or a command: every string is a fixed choice or a frame
    # name (letters, digits, '_' and inner '/': no '.', no spaces), and there are no string arrays
    from mppi_guidance_ros.nodes.params import FRAME_PATTERN  # noqa: PLC0415

    for _, specs, _ in NODES:
        for s in specs():
            t = s.type_().name
            assert t != "STRING_ARRAY", s.name
            if t == "STRING":
                assert s.choices or s.pattern == FRAME_PATTERN, s.name


def test_scenario_names_do_not_escape_the_scenario_directory():
    from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415

    for name in ("..", "...", "%2e%2e", "~root"):
        with pytest.raises(ConfigError, match="unknown scenario"):
            load_scenario(name)


def test_counters_log_at_several_severities_from_one_node(h, capfd):
    """rclpy raises ``Logger severity cannot be changed between calls`` when one source line logs at
    two severities; the counters' warning and error bumps must both reach the log."""
    node = h.add(NdoEstimatorNode)
    node.counters.bump("a", "first, a warning")
    node.counters.bump("b", "then an error", level="error")
    node.counters.bump("c", "then info", level="info")
    err = capfd.readouterr().err
    assert "first, a warning" in err and "then an error" in err


def test_a_node_that_refuses_to_start_leaves_nothing_on_the_graph(h):
    """Its endpoints go at once, not whenever the garbage collector gets to them (which once hung a
    CI run inside Fast DDS's participant teardown)."""
    with pytest.raises(Exception, match="airspeed") as info:
        h.add(UavSimulatorNode, node_name="refused_sim", parameter_overrides=params(airspeed=-1.0))
    assert info.value is not None  # the traceback still holds the half-built node
    h.spin_until(lambda: "refused_sim" not in h.probe.get_node_names(), timeout=2.0, what="the node gone")
    assert "refused_sim" not in h.probe.get_node_names()


def test_the_controller_refuses_k_x_n_that_cannot_fit_the_device(h):
    with pytest.raises(Exception, match=r"samples x horizon: 16777216 x 10000 needs"):
        h.add(MppiControllerNode, node_name="too_big", parameter_overrides=params(
            samples=1 << 24, horizon=10000, device="cpu", candidates_count=32))


def test_cost_parameters_the_cost_type_does_not_read_are_reported_not_silently_dropped(h, capfd):
    """``cost.cost_to_go`` is a term of the robust and weights costs: given under ``cost.type: complex`` it is
    ignored (the controller flies without it), and the node says so, naming it; under ``robust`` nothing is said."""
    from mppi_guidance_ros.nodes.mppi_controller import unread_cost_parameters  # noqa: PLC0415

    node = h.add(MppiControllerNode, parameter_overrides=params(
        samples=64, horizon=10, **{"cost.type": "complex", "cost.cost_to_go": 3.0, "cost.progress": 1.0}))
    assert node.counters.counts["parameter_unread"] == 1
    err = capfd.readouterr().err
    assert "cost.type complex does not read cost.cost_to_go, cost.progress: ignored" in err, err
    assert node.cost.cost_to_go == 0.0
    assert unread_cost_parameters({"cost.type": "robust"}, {"cost.cost_to_go", "cost.progress"}) == []
    node2 = h.add(MppiControllerNode, parameter_overrides=params(samples=64, horizon=10, **{"cost.type": "robust",
                                                                                          "cost.cost_to_go": 3.0}))
    assert not node2.counters.counts.get("parameter_unread")
