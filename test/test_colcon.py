"""Packaging for ROS users: colcon build (plain and --symlink-install) with the venv's colcon,
every executable resolved the way ``ros2 run`` resolves it, started, seen on the graph,
stopped with SIGINT; and the line scenario flown in lockstep by one process per node from
the install with the shipped params files, checked against the in-process engine.
"""

from __future__ import annotations

import os
import subprocess
import time

import pytest
import yaml

from ros_fixtures import (EXECUTABLES, PACKAGE, VENV, RosHarness, colcon_build, ros2_run_path,  # noqa: I001
                          sourced_env, start, stop, wait_for_the_guidance_graph)

from mppi_guidance_ros.core import load_scenario  # noqa: E402
from mppi_guidance_ros.ros_engine import (TopicRecorder, max_position_difference, node_parameters,  # noqa: E402
                                          run_scenario_ros)

pytestmark = pytest.mark.skipif(not os.path.isfile(os.path.join(VENV, "bin", "colcon")),
                                reason="colcon is not installed in this interpreter's venv")


@pytest.fixture(scope="session", params=["install", "symlink-install"])
def install(request, tmp_path_factory):
    """A colcon install of the package (built once per session and layout)."""
    tmp = tmp_path_factory.mktemp(request.param)
    return colcon_build(str(tmp), symlink=request.param == "symlink-install")


@pytest.fixture(scope="session")
def plain_install(tmp_path_factory):
    return colcon_build(str(tmp_path_factory.mktemp("mp-install")))


def test_layout_executables_config_and_index(install):
    prefix = os.path.join(install, PACKAGE)
    for exe in EXECUTABLES + ("mppi_guidance_demo",):
        assert ros2_run_path(install, exe).startswith(prefix)
    share = os.path.join(prefix, "share", PACKAGE)
    for name in EXECUTABLES:
        assert os.path.isfile(os.path.join(share, "config", f"{name}.yaml")), name
    assert os.path.isfile(os.path.join(share, "config", "scenarios", "line_wind.yaml"))
    assert os.path.isfile(os.path.join(share, "package.xml"))
    # the fused kernel's CUDA source is package data, found through importlib.resources in the install
    code = ("import mppi_guidance_ros.core.fused_params as m, importlib.resources as r; "
            "print(r.files(m.KERNEL_PACKAGE).joinpath(m.KERNEL_FILE)); m.kernel_source()")
    out = subprocess.run([os.path.join(VENV, "bin", "python"), "-c", code], env=sourced_env(install), check=True,
                         capture_output=True, text=True, timeout=120, cwd=install).stdout.strip()
    assert out.endswith(os.path.join("core", "kernels", "mppi_fused.cu")) and os.path.isfile(out), out


def test_every_executable_starts_shows_on_the_graph_and_stops_cleanly_on_sigint(install, tmp_path):
    env = sourced_env(install)
    share = os.path.join(install, PACKAGE, "share", PACKAGE, "config")
    procs = {}
    tag = f"colcon_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    with RosHarness() as h:
        try:
            for exe in EXECUTABLES:
                ns = f"/{tag}_{exe}"  # one namespace each: the nodes must not fly together here
                cmd = [ros2_run_path(install, exe), "--ros-args", "--params-file", os.path.join(share, f"{exe}.yaml"),
                       "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock", "-r", f"/diagnostics:={ns}/diagnostics"]
                if exe == "mppi_controller":
                    cmd += ["-p", "device:=cpu"]
                procs[exe] = (ns,) + start(cmd, env, str(tmp_path / f"{exe}.log"))
            want = {(exe, ns) for exe, (ns, _, _) in procs.items()}

            def seen():
                for exe, (_, p, _) in procs.items():
                    if p.poll() is not None:
                        raise AssertionError(f"{exe} exited early ({p.returncode}): "
                                             f"{(tmp_path / f'{exe}.log').read_text()[-2000:]}")
                return want <= set(h.probe.get_node_names_and_namespaces())

            h.spin_until(seen, timeout=30.0, what="all five nodes on the graph")
        finally:
            codes = {exe: stop(p) for exe, (_, p, _) in procs.items()}
            for _, _, log in procs.values():
                log.close()
    assert codes == {exe: 0 for exe in EXECUTABLES}, {e: (tmp_path / f"{e}.log").read_text()[-1500:] for e in codes}


def _params_file(path, node_params: dict) -> None:
    """A params file ``/**/<node>: ros__parameters: {...}`` with nested keys for dotted names."""
    out = {}
    for node, flat in node_params.items():
        body = {}
        for key, value in flat.items():
            d = body
            *parents, leaf = key.split(".")
            for p in parents:
                d = d.setdefault(p, {})
            d[leaf] = value
        body["use_sim_time"] = True
        out[f"/**/{node}"] = {"ros__parameters": body}
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(out, fh)


def test_multi_process_lockstep_line_scenario_equals_in_process_run(plain_install, tmp_path):
    scn = load_scenario("line_wind", preset="fast")
    run = scn.run("mppi_with_ndo")
    nodes = ("virtual_target", "ndo_estimator", "mppi_controller", "uav_simulator")
    # The shipped files first, then the scenario's values (a later file wins).
    over = node_parameters(scn, run, device="cpu", seed=0, start_subscribers=4, command_timeout=5.0)
    _params_file(tmp_path / "scenario.yaml", over)
    env = sourced_env(plain_install)
    share = os.path.join(plain_install, PACKAGE, "share", PACKAGE, "config")
    ns = f"/mp_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    procs = {}
    with RosHarness(ns=ns) as h:
        rec = h.add(TopicRecorder, scn=scn, run=run)
        try:
            def check_alive():
                for exe, (p, _) in procs.items():
                    if p.poll() is not None:
                        raise AssertionError(f"{exe} exited ({p.returncode}): "
                                             f"{(tmp_path / f'{exe}.log').read_text()[-2000:]}")

            for exe in nodes:
                cmd = [ros2_run_path(plain_install, exe), "--ros-args",
                       "--params-file", os.path.join(share, f"{exe}.yaml"),
                       "--params-file", str(tmp_path / "scenario.yaml"),
                       "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock", "-r", f"/diagnostics:={ns}/diagnostics"]
                if exe == "uav_simulator":
                    # The recorder is outside the lockstep handshake: let it discover every
                    # publisher it records before the first state goes out (the simulator
                    # itself waits for the 4 odom subscribers).
                    wait_for_the_guidance_graph(h, ns, check_alive)
                procs[exe] = start(cmd, env, str(tmp_path / f"{exe}.log"))

            def done():
                for exe, (p, _) in procs.items():
                    if p.poll() is not None:
                        raise AssertionError(f"{exe} exited ({p.returncode}): "
                                             f"{(tmp_path / f'{exe}.log').read_text()[-2000:]}")
                return rec.done

            t0 = time.monotonic()
            try:
                h.spin_until(done, timeout=90.0, what="the multi-process run")
            except AssertionError as exc:
                raise AssertionError(f"{exc}; recorder still missing {rec.missing()[:8]}") from None
            wall = time.monotonic() - t0
            multi = rec.result(wall)
            print(f"multi-process run: {len(multi.series['t'])} steps in {wall:.2f} s wall")
        finally:
            codes = {exe: stop(p) for exe, (p, _) in procs.items()}
            for _, log in procs.values():
                log.close()
    assert codes == {exe: 0 for exe in nodes}
    inproc = run_scenario_ros(scn, device="cpu", seed=0, runs=[run.name])[0]
    assert multi.completed and multi.time_to_complete == inproc.time_to_complete
    assert max_position_difference(multi, inproc) < 1e-6
    assert multi.cost_sum == pytest.approx(inproc.cost_sum, rel=1e-12)
