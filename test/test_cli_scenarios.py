"""Scenario files and the mppi_guidance_demo CLI, end to end (core engine)."""

import copy
import csv
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from mppi_guidance_ros.cli import main
from mppi_guidance_ros.core import ConfigError, list_scenarios, load_scenario, parse_scenario
from mppi_guidance_ros.core.runner import COLUMNS
from mppi_guidance_ros.core.scenario import STUDIES, scenario_dir
from mppi_guidance_ros.core.smoothness import SMOOTHNESS_METRICS

SUMMARY_RUN_KEYS = {"name", "controller", "cost_sum", "completed", "time_to_complete", "max_cross_track_error",
                    "mean_cross_track_error", "max_abs_accel", "wall_time_s", "mppi_ms_per_iteration",
                    *SMOOTHNESS_METRICS}


def test_shipped_scenarios_load_in_both_presets_and_keep_the_papers_sizes():
    names = list_scenarios()
    assert set(n for v in STUDIES.values() for n in v) <= set(names)
    papers = {n for v in STUDIES.values() for n in v}
    for n in names:
        paper, fast = load_scenario(n, "paper"), load_scenario(n, "fast")
        if n not in papers:  # e.g. trapezoid_strong_wind (not in the paper): loads, but has its own sizes
            continue
        assert paper.sim_dt == 0.01 and paper.duration == 10.0
        for r in paper.runs:
            if r.controller == "mppi":
                assert (r.mppi.samples, r.mppi.horizon, r.mppi.control_dt) == (4096, 100, 0.01)
        for r in fast.runs:
            if r.controller == "mppi":
                assert (r.mppi.samples, r.mppi.horizon, r.mppi.control_dt) == (1024, 20, 0.05)


def test_cli_end_to_end_writes_summary_csv_and_plots(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["--scenario", "trapezoid_complex", "--engine", "core", "--device", "cpu", "--output", str(out),
               "--seed", "1", "--runs", "mppi_lambda_1,pursuit", "--quiet", "--preset", "fast"])  # (CI-sized)
    assert rc == 0
    text = capsys.readouterr().out
    assert "trapezoid_complex" in text and "mppi_lambda_1" in text and "cost sum" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "trapezoid_complex" and summary["engine"] == "core"
    assert summary["device"] == "cpu" and summary["seed"] == 1
    assert [r["name"] for r in summary["runs"]] == ["mppi_lambda_1", "pursuit"]
    for r in summary["runs"]:
        assert set(r) == SUMMARY_RUN_KEYS and r["completed"] is True
    assert summary["runs"][0]["cost_sum"] < summary["runs"][1]["cost_sum"]  # Table 4
    with open(out / "pursuit.csv") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == COLUMNS and len(rows) > 500
    assert float(rows[-1][0]) == pytest.approx(summary["runs"][1]["time_to_complete"] - 0.01)
    for png in ("trajectory.png", "time_series.png"):
        assert (out / png).stat().st_size > 10_000


def test_cli_list_and_console_script(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mppi_guidance_ros.cli", "--list"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0
    for n in ("line_pursuit", "trapezoid_wind", "wind"):
        assert n in proc.stdout


def _write(tmp_path, data):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


def _base():
    with open(os.path.join(scenario_dir(), "line_pursuit.yaml")) as fh:
        return yaml.safe_load(fh)


def _set(d, path, value):
    d = copy.deepcopy(d)
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    return d


BAD = [
    (("waypoints",), [[0, 0]], "waypoints: need at least 2 waypoints"),
    (("waypoints",), [[0, 0], [1, float("nan")]], "waypoints[1][1]: must be finite"),
    (("waypoints",), [[0, 0], [5, 5], [5, 5]], "waypoints[2]: zero-length segment"),
    (("airspeed",), 0.0, "airspeed: must be > 0, got 0.0"),
    (("airspeed",), -3, "airspeed: must be > 0, got -3"),
    (("sim_dt",), 0, "sim_dt: must be > 0, got 0"),
    (("mppi", "samples"), 0, "runs[0].mppi.samples: 0 is outside [1, 16777216]"),
    (("mppi", "horizon"), -5, "runs[0].mppi.horizon: -5 is outside [1, 10000]"),
    (("mppi", "noise_sigma"), 0.0, "runs[0].mppi.noise_sigma: 0.0 is outside [1e-06, 10000] m/s^2"),
    (("runs", 0, "mppi", "lambda"), 0.0, "runs[0].mppi.lambda: 0.0 is outside [1e-09, 1e+12]"),
    (("runs", 0, "controller"), "lqr", "runs[0].controller: unknown value 'lqr'"),
    (("wind",), {"model": "hurricane"}, "wind.model: unknown wind model 'hurricane'"),
    (("colour",), "red", "scenario: unknown key(s) 'colour'"),
    (("runs", 1, "mppi", "tempreature"), 3, "runs[1].mppi: unknown key(s) 'tempreature'"),
    (("mppi", "control_dt"), 0.015, "runs[0].mppi.control_dt: 0.015 must be a whole multiple of sim_dt"),
]


@pytest.mark.parametrize("path,value,msg", BAD, ids=[m.split(":")[0] for _, _, m in BAD])
def test_bad_scenario_exits_2_with_one_line_naming_the_field(tmp_path, capsys, path, value, msg):
    f = _write(tmp_path, _set(_base(), path, value))
    with pytest.raises(ConfigError) as e:
        load_scenario(f)
    assert msg in str(e.value)
    rc = main(["--scenario-file", f, "--engine", "core", "--device", "cpu", "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and msg in err[0] and "Traceback" not in err[0]


@pytest.mark.parametrize("argv,msg", [
    (["--scenario", "no_such_scenario"], "scenario: unknown scenario 'no_such_scenario'"),
    (["--scenario", "line_pursuit", "--runs", "nope"], "run: unknown run 'nope'"),
    (["--scenario-file", "/nonexistent/x.yaml"], "cannot read '/nonexistent/x.yaml'"),
    (["--scenario", "line_pursuit", "--backend", "kernel", "--device", "cpu"], "--backend: 'kernel' needs"),
])
def test_bad_arguments_exit_2(capsys, argv, msg):
    rc = main(argv + ["--engine", "core"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0]


@pytest.mark.parametrize("argv,msg", [
    (["--seed", "-1"], "--seed"),
    (["--seed", "abc"], "--seed"),
    (["--device", "tpu"], "--device"),
    (["--preset", "huge"], "--preset"),
    ([], "one of --scenario or --scenario-file is required"),
])
def test_bad_cli_values_exit_2(capsys, argv, msg):
    with pytest.raises(SystemExit) as e:
        main(argv if not argv or argv[0] != "--seed" and argv[0] != "--device" and argv[0] != "--preset"
             else ["--scenario", "line_pursuit"] + argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0]


def test_not_yaml_and_not_mapping(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("runs: [unclosed\n")
    with pytest.raises(ConfigError, match="is not valid YAML"):
        load_scenario(str(p))
    with pytest.raises(ConfigError, match="expected a mapping at the top level"):
        parse_scenario([1, 2])
    # The loader is safe: a python tag is refused, not executed.
    p.write_text("!!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(str(p))


def test_cli_ros_engine_writes_the_same_data_as_the_core_engine(tmp_path):
    pytest.importorskip("rclpy")
    outs = {}
    for engine in ("core", "ros"):
        out = tmp_path / engine
        assert main(["--scenario", "line_wind", "--engine", engine, "--device", "cpu", "--output", str(out),
                     "--runs", "mppi_with_ndo", "--no-plots", "--quiet", "--preset", "fast"]) == 0  # (CI-sized)
        outs[engine] = out
    a, b = (json.loads((outs[e] / "summary.json").read_text()) for e in ("core", "ros"))
    assert a["engine"] == "core" and b["engine"] == "ros"
    for s in (a, b):
        for r in s["runs"]:
            r.pop("wall_time_s")
            r.pop("mppi_ms_per_iteration")
        s.pop("engine")
    assert a == b
    assert (outs["core"] / "mppi_with_ndo.csv").read_bytes() == (outs["ros"] / "mppi_with_ndo.csv").read_bytes()


# --------------------------------------------------------------------------- limits: one table, both engines
def _tiny(**over):
    """A small pursuit scenario (20 steps) with ``over`` merged in (dotted keys for nesting)."""
    d = {"name": "tiny", "duration": 0.2, "sim_dt": 0.01, "airspeed": 10.0, "look_ahead": 5.0, "a_max": 30.0,
         "waypoints": [[0.0, 0.0], [100.0, 0.0]], "initial_state": {"x": 0.0, "y": 0.0, "heading_deg": 0.0},
         "runs": [{"name": "p", "controller": "pursuit"}]}
    for k, v in over.items():
        cur = d
        *head, last = k.split(".")
        for h in head:
            cur = cur.setdefault(h, {}) if not h.isdigit() else cur[int(h)]
        cur[last] = v
    return d


_MPPI_RUN = [{"name": "m", "controller": "mppi", "mppi": {"samples": 8, "horizon": 5, "control_dt": 0.01,
                                                          "warmup_iterations": 2}}]
EXTREME_BUT_ACCEPTED = {
    "airspeed_and_a_max_at_the_top": _tiny(airspeed=1000.0, a_max=1000.0, waypoints=[[0.0, 0.0], [1e6, 0.0]]),
    "heading_far_beyond_a_turn": _tiny(**{"initial_state.heading_deg": 1e6}),
    "constant_wind_at_the_top": _tiny(wind={"model": "constant", "x": 200.0, "y": -200.0}),
    "sinusoid_at_the_limits": _tiny(wind={"model": "sinusoid", "mean": [200.0, -200.0], "amplitude": [200.0, 0.0],
                                          "frequency": [1000.0, 0.0], "phase": [-100.0, 100.0]}),
    "gust_at_the_limits": _tiny(wind={"model": "gust", "mean": [0.0, 0.0], "intensity": 100.0, "f_min": 1e-6,
                                      "f_max": 1000.0, "components": 4096, "seed": 2**31 - 1}),
    "positions_near_1e7": _tiny(waypoints=[[9.9999e6, 0.0], [-1e7, 0.0]],
                                initial_state={"x": 9.9999e6, "y": 0.0, "heading_deg": 180.0}),
    "sim_dt_at_the_bottom": _tiny(sim_dt=1e-5, duration=2e-4, airspeed=10.0),
    "look_ahead_at_the_bottom": _tiny(look_ahead=1e-3),
    "gains_at_the_top": _tiny(ndo={"gain_x": 1e4, "gain_y": 1e4}, pursuit={"gain": 1e3},
                              runs=[{"name": "p", "controller": "pursuit", "wind_estimate": "ndo"}]),
    "mppi_at_the_limits": _tiny(runs=[{"name": "m", "controller": "mppi", "wind_estimate": "truth",
                                       "mppi": {"samples": 8, "horizon": 5, "control_dt": 0.01, "lambda": 1e12,
                                                "noise_sigma": 1e4, "nu": 1e12, "control_weight": 1e6,
                                                "iterations": 3, "warmup_iterations": 2, "a_max": 1000.0,
                                                "cost": {"cost": "pursuit", "terminal_weight": 1e9}}}],
                                wind={"model": "constant", "x": 50.0, "y": 0.0}),
    "duration_not_a_whole_number_of_steps": _tiny(duration=0.155),
}


@pytest.mark.parametrize("name", list(EXTREME_BUT_ACCEPTED))
def test_a_scenario_that_loads_flies_on_both_engines(name):
    """Extreme but accepted values fly through the ROS nodes (their parameter ranges are the
    loader's, core.limits) and give the core engine's rows; the seed at the top of its range too."""
    pytest.importorskip("rclpy")
    import ros_fixtures  # noqa: F401, PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop, step_count  # noqa: PLC0415
    from mppi_guidance_ros.ros_engine import InProcessStack  # noqa: PLC0415

    scn = parse_scenario(copy.deepcopy(EXTREME_BUT_ACCEPTED[name]), "paper")
    run = scn.runs[0]
    seed = 2**31 - 1
    core = run_closed_loop(scn, run, seed=seed, backend="array")
    with InProcessStack(scn, run, seed=seed, backend="array", stall_timeout=20.0) as stack:
        ros = stack.run()
    n = step_count(scn.duration, scn.sim_dt)
    assert len(core.series["t"]) == len(ros.series["t"]) == n or core.completed
    assert ros.completed == core.completed
    for c in ("x", "y"):
        np.testing.assert_allclose(ros.series[c], core.series[c], rtol=1e-9, atol=1e-6)


OVER_THE_LIMIT = [  # each accepted before the loader used core.limits; each killed the ROS engine
    ({"airspeed": 1e6}, "airspeed: 1000000.0 is outside [0.1, 1000] m/s"),
    ({"wind": {"model": "constant", "x": 500.0, "y": 0.0}}, "wind.x: 500.0 is outside [-200, 200] m/s"),
    ({"wind": {"model": "sinusoid", "frequency": [-1.0, 0.0]}}, "wind.frequency[0]: -1.0 is outside [0, 1000] Hz"),
    ({"initial_state.x": 2e7}, "initial_state.x: 20000000.0 is outside [-1e+07, 1e+07] m"),
    ({"waypoints": [[0.0, 0.0], [2e7, 0.0]]}, "waypoints[1][0]: 20000000.0 is outside"),
    ({"sim_dt": 3.3e-9, "duration": 1e-8}, "sim_dt: 3.3e-09 is outside [1e-05, 1] s"),
    ({"sim_dt": 0.0100000001}, "sim_dt: 0.0100000001 is not a whole number of nanoseconds"),
    ({"look_ahead": 1e-9}, "look_ahead: 1e-09 is outside [0.001, 100000] m"),
    ({"ndo": {"gain_x": 1e6}}, "ndo.gain_x: 1000000.0 is outside [0.001, 10000] 1/s"),
    ({"pursuit": {"gain": 1e6}}, "pursuit.gain: 1000000.0 is outside [0.001, 1000]"),
    ({"a_max": 1e6}, "a_max: 1000000.0 is outside [0.01, 1000] m/s^2"),
    ({"wind": {"model": "gust", "seed": 2**40}}, "wind.seed: 1099511627776 is outside [0, 2147483647]"),
    ({"wind": {"model": "gust", "components": 10**8}}, "wind.components: 100000000 is outside [1, 4096]"),
    ({"runs": [{"name": "m", "controller": "mppi", "mppi": {"lambda": 1e13}}]},
     "runs[0].mppi.lambda: 10000000000000.0 is outside [1e-09, 1e+12]"),
    ({"duration": 0.005}, "duration: 0.005 s is shorter than one sim_dt"),
]


@pytest.mark.parametrize("over,msg", OVER_THE_LIMIT, ids=[m.split(":")[0] for _, m in OVER_THE_LIMIT])
def test_values_beyond_the_nodes_ranges_are_refused_by_the_loader(tmp_path, capsys, over, msg):
    t0 = time.perf_counter()
    f = _write(tmp_path, _tiny(**over))
    rc = main(["--scenario-file", f, "--engine", "core", "--device", "cpu", "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0], err
    assert time.perf_counter() - t0 < 5.0


def test_cli_seed_range_is_the_controller_nodes(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--scenario", "line_pursuit", "--seed", "2147483648"])
    assert e.value.code == 2 and "[0, 2147483647]" in capsys.readouterr().err


def test_node_parameter_ranges_come_from_the_one_table():
    """Every node parameter that a scenario also sets has exactly the range of core.limits."""
    pytest.importorskip("rclpy")
    from mppi_guidance_ros.core.limits import LIMITS  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi import MAX_HORIZON, MAX_SAMPLES  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mppi_controller import mppi_specs  # noqa: PLC0415
    from mppi_guidance_ros.nodes.ndo_estimator import ndo_specs  # noqa: PLC0415
    from mppi_guidance_ros.nodes.pursuit_guidance import pursuit_specs  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import simulator_specs  # noqa: PLC0415
    from mppi_guidance_ros.nodes.virtual_target import target_specs  # noqa: PLC0415

    shared = {
        simulator_specs: {"airspeed": "airspeed", "sim_dt": "sim_dt", "a_max": "a_max", "initial.x": "position",
                          "initial.y": "position", "initial.yaw": "heading", "wind.x": "wind_speed",
                          "wind.y": "wind_speed", "wind.mean": "wind_speed", "wind.amplitude": "wind_speed",
                          "wind.frequency": "wind_frequency", "wind.phase": "wind_phase",
                          "wind.intensity": "gust_intensity", "wind.f_min": "gust_frequency",
                          "wind.f_max": "gust_frequency", "wind.components": "gust_components",
                          "wind.seed": "gust_seed", "duration": "duration"},
        target_specs: {"waypoints": "position", "look_ahead": "look_ahead"},
        ndo_specs: {"gain_x": "ndo_gain", "gain_y": "ndo_gain", "airspeed": "airspeed"},
        pursuit_specs: {"gain": "pursuit_gain", "look_ahead": "look_ahead", "airspeed": "airspeed",
                        "a_max": "a_max"},
        mppi_specs: {"a_max": "a_max", "cost.gain": "pursuit_gain", "cost.terminal_weight": "cost_weight",
                     "cost.path_distance": "cost_weight", "cost.target_distance": "cost_weight",
                     "cost.heading_error": "cost_weight", "cost.pursuit_effort": "cost_weight",
                     "cost.control_effort": "cost_weight", "cost.keep_out.penalty": "keep_out_penalty",
                     "cost.keep_out.zones": "position", "airspeed": "airspeed", "look_ahead": "look_ahead",
                     "seed": "seed", "max_wind": "max_wind"},
    }
    for fn, names in shared.items():
        specs = {s.name: s for s in fn()}
        for pname, lname in names.items():
            assert (specs[pname].lo, specs[pname].hi) == LIMITS[lname][:2], (fn.__name__, pname)
    # the MPPI settings' own ranges are their rows' (core/settings.py; test_settings_table.py)
    specs = {s.name: s for s in mppi_specs()}
    assert (specs["samples"].hi, specs["horizon"].hi) == (MAX_SAMPLES, MAX_HORIZON)


def test_one_step_count_for_both_engines_and_the_simulator():
    from mppi_guidance_ros.core.runner import step_count  # noqa: PLC0415

    assert [step_count(d, 0.01) for d in (2.015, 10.005, 5.555, 10.0, 0.01)] == [202, 1001, 556, 1000, 1]
    assert step_count(2.0149999, 0.01) == 201


def test_a_duration_between_steps_flies_on_the_ros_engine_without_stalling():
    """2.015 s at 0.01 s: the recorder counted round-half-even (202), the simulator stopped at
    ``steps * dt >= duration - dt/2`` (201): the ROS engine stalled 120 s. One definition now."""
    pytest.importorskip("rclpy")
    import ros_fixtures  # noqa: F401, PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.ros_engine import InProcessStack  # noqa: PLC0415

    scn = parse_scenario(_tiny(duration=2.015, waypoints=[[0.0, 0.0], [500.0, 0.0]]), "paper")
    with InProcessStack(scn, scn.runs[0], stall_timeout=10.0) as stack:
        ros = stack.run()
        assert stack.nodes["uav_simulator"].finished
    core = run_closed_loop(scn, scn.runs[0])
    assert len(ros.series["t"]) == len(core.series["t"]) == 202


# --------------------------------------------------------------------------- files and the CLI
ALIAS_BOMB = ("name: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"n{i}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}]\n" for i in range(8)))


@pytest.mark.parametrize("text,msg", [
    (ALIAS_BOMB, "YAML nodes once aliases are expanded"),
    ("a: &x [1, *x]\n", "recursive alias"),
    ("name: a\nname: b\n", "duplicate key 'name' at line 2 (first at line 1)"),
    (yaml.safe_dump(_tiny()).replace("duration: 0.2", "duration: " + "9" * 400),
     "duration: an integer of 1329 bits is out of range"),
    (yaml.safe_dump(_tiny()).replace("duration: 0.2", "duration: " + "9" * 5000), "a value cannot be read"),
    ("[" * 100 + "]" * 100 + "\n", "nested deeper than 64 levels"),
])
def test_hostile_yaml_is_refused_in_under_a_second_with_one_short_line(tmp_path, capsys, text, msg):
    p = tmp_path / "s.yaml"
    p.write_text(text)
    t0 = time.perf_counter()
    rc = main(["--scenario-file", str(p), "--engine", "core", "--device", "cpu", "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert time.perf_counter() - t0 < 1.0
    assert rc == 2 and len(err) == 1 and msg in err[0] and len(err[0]) < 700, err


def test_non_utf8_and_oversized_files_are_refused(tmp_path, capsys):
    from mppi_guidance_ros.core.limits import MAX_SCENARIO_BYTES  # noqa: PLC0415

    p = tmp_path / "latin1.yaml"
    p.write_bytes("name: caf\u00e9\n".encode("latin-1"))
    assert main(["--scenario-file", str(p), "--engine", "core"]) == 2
    assert "is not UTF-8 text (byte 9" in capsys.readouterr().err
    p = tmp_path / "big.yaml"
    p.write_bytes(b"#" * (MAX_SCENARIO_BYTES + 1))
    assert main(["--scenario-file", str(p), "--engine", "core"]) == 2
    assert f"larger than the limit of {MAX_SCENARIO_BYTES} bytes" in capsys.readouterr().err


def test_a_long_value_in_an_error_is_shortened():
    with pytest.raises(ConfigError) as e:
        parse_scenario(_tiny(name=["x" * 100] * 1000))
    assert len(str(e.value)) <= 400 and "characters]" in str(e.value)


@pytest.mark.parametrize("kind", ["a_file", "under_a_file", "unwritable", "empty"])
def test_a_bad_output_folder_is_refused_before_any_run_flies(tmp_path, capsys, monkeypatch, kind):
    import mppi_guidance_ros.cli as cli  # noqa: PLC0415

    flown = []
    monkeypatch.setattr(cli, "run_scenario", lambda *a, **k: flown.append(1) or [])
    (tmp_path / "f").write_text("x")
    out = {"a_file": str(tmp_path / "f"), "under_a_file": str(tmp_path / "f" / "sub"),
           "unwritable": "/proc/mppi_guidance_out", "empty": ""}[kind]
    rc = main(["--scenario", "line_pursuit", "--engine", "core", "--device", "cpu", "--output", out, "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--output" in err[0] and not flown, err


def test_output_folders_are_named_after_sanitised_scenario_names_only(tmp_path, capsys, monkeypatch):
    """``--scenario ../../victim.yaml`` is refused (paths go through --scenario-file); a file's
    output goes to results/<sanitised name>, never next to (or onto) the input file; a name
    that is not mathtext (``x $\\foo{$ y``) plots."""
    monkeypatch.chdir(tmp_path)
    assert main(["--scenario", "../../victim.yaml", "--engine", "core"]) == 2
    assert "pass a file with --scenario-file" in capsys.readouterr().err
    f = tmp_path / "in.yaml"
    f.write_text(yaml.safe_dump(_tiny(name="../up/x $\\foo{$ y")))
    assert main(["--scenario-file", str(f), "--engine", "core", "--device", "cpu", "--quiet"]) == 0
    assert f.is_file()
    out = tmp_path / "results" / "_up_x___foo___y"
    assert (out / "summary.json").is_file() and (out / "p.csv").is_file() and list(out.glob("*.png"))
    assert sorted(os.listdir(tmp_path)) == ["in.yaml", "results"]


@pytest.mark.parametrize("runs", [",", "", " , ", "pursuit,"])
def test_runs_must_name_runs(capsys, runs):
    assert main(["--scenario", "line_pursuit", "--engine", "core", "--runs", runs]) == 2
    assert "--runs: expected comma-separated run names" in capsys.readouterr().err


def test_the_cli_reads_each_scenario_file_once(tmp_path, monkeypatch):
    import mppi_guidance_ros.core.scenario as scenario_mod  # noqa: PLC0415

    reads = []
    real = scenario_mod.safe_yaml_load
    monkeypatch.setattr(scenario_mod, "safe_yaml_load", lambda *a, **k: reads.append(1) or real(*a, **k))
    f = _write(tmp_path, _tiny())
    assert main(["--scenario-file", f, "--engine", "core", "--device", "cpu", "--preset", "auto",
                 "--output", str(tmp_path / "o"), "--no-plots", "--quiet"]) == 0
    assert len(reads) == 1


def test_k_times_n_beyond_the_devices_memory_is_refused_before_any_run(tmp_path, capsys):
    d = _tiny(runs=[{"name": "m", "controller": "mppi", "mppi": {"samples": 2**24, "horizon": 100}}])
    rc = main(["--scenario-file", _write(tmp_path, d), "--engine", "core", "--device", "cpu", "--preset", "paper",
               "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "m.mppi.samples x horizon: 16777216 x 100 needs ~312.5 GiB" in err


def test_the_mppi_memory_estimate_bounds_the_array_backends_peak():
    import tracemalloc  # noqa: PLC0415

    from mppi_guidance_ros.core.limits import mppi_bytes  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi import MPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.path import TargetState  # noqa: PLC0415

    for name in ("trapezoid_pursuit", "trapezoid_complex"):
        scn = load_scenario(name, "fast")
        run = scn.runs[0]
        m = MPPI(run.mppi, run.cost, scn.path, scn.airspeed, scn.look_ahead, backend="array")
        tracemalloc.start()
        try:
            m.command(np.array(scn.initial_state), TargetState(0, 0.0), (0.0, 0.0))
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert 0.3 * mppi_bytes(run.mppi.samples, run.mppi.horizon) < peak < mppi_bytes(run.mppi.samples,
                                                                                          run.mppi.horizon)


# --------------------------------------------------------------------------- paths no run can fly
def test_a_path_the_run_completes_at_t0_is_refused():
    with pytest.raises(ConfigError, match="every run would be complete at t = 0"):
        parse_scenario(_tiny(waypoints=[[0.0, 0.0], [3.0, 0.0]]))


def test_a_segment_below_the_minimum_length_is_refused_and_a_short_one_warned():
    from mppi_guidance_ros.core.limits import MIN_SEGMENT  # noqa: PLC0415

    with pytest.raises(ConfigError, match=r"waypoints\[2\]: segment 1 is 1e-05 m long, shorter than the minimum"):
        parse_scenario(_tiny(waypoints=[[0.0, 0.0], [20.0, 0.0], [20.0, 1e-5], [20.0, 20.0]]))
    assert MIN_SEGMENT == 1e-3
    scn = parse_scenario(_tiny(waypoints=[[0.0, 0.0], [20.0, 0.0], [20.0, 0.05], [20.0, 20.0]]))
    assert len(scn.warnings) == 1 and "shorter than one step of flight" in scn.warnings[0]


def test_a_flights_wall_time_separates_its_steps_from_the_set_up_and_the_scoring(monkeypatch):
    """``loop_time_s`` is the steps alone: a slow controller construction and a slow scoring count in
    ``wall_time_s`` and not in it."""
    import dataclasses  # noqa: PLC0415

    from mppi_guidance_ros.core import runner  # noqa: PLC0415

    scn = dataclasses.replace(load_scenario("trapezoid_pursuit"), duration=1.0)
    run = scn.run("pursuit")
    make = runner.make_controller

    def slow_make(*a, **kw):
        time.sleep(0.3)
        return make(*a, **kw)

    monkeypatch.setattr(runner, "make_controller", slow_make)
    res = runner.run_closed_loop(scn, run)
    assert 0.0 < res.loop_time_s < 0.3 <= res.wall_time_s - res.loop_time_s
