"""Scenario files and the mppi_guidance_demo CLI, end to end (core engine)."""

import copy
import csv
import json
import os
import subprocess
import sys

import pytest
import yaml

from mppi_guidance_ros.cli import main
from mppi_guidance_ros.core import ConfigError, list_scenarios, load_scenario, parse_scenario
from mppi_guidance_ros.core.runner import COLUMNS
from mppi_guidance_ros.core.scenario import STUDIES, scenario_dir

SUMMARY_RUN_KEYS = {"name", "controller", "cost_sum", "completed", "time_to_complete", "max_cross_track_error",
                    "mean_cross_track_error", "max_abs_accel", "wall_time_s", "mppi_ms_per_iteration"}


def test_shipped_scenarios_load_in_both_presets_and_keep_the_papers_sizes():
    names = list_scenarios()
    assert set(n for v in STUDIES.values() for n in v) <= set(names)
    for n in names:
        paper, fast = load_scenario(n, "paper"), load_scenario(n, "fast")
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
               "--seed", "1", "--runs", "mppi_lambda_1,pursuit", "--quiet"])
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
    (("mppi", "samples"), 0, "runs[0].mppi.samples: must be > 0, got 0"),
    (("mppi", "horizon"), -5, "runs[0].mppi.horizon: must be > 0, got -5"),
    (("mppi", "noise_sigma"), 0.0, "runs[0].mppi.noise_sigma: must be > 0, got 0.0"),
    (("runs", 0, "mppi", "lambda"), 0.0, "runs[0].mppi.lambda: must be > 0, got 0.0"),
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
                     "--runs", "mppi_with_ndo", "--no-plots", "--quiet"]) == 0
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
