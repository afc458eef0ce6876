"""benchmarks/fleet_flight.py: its scoring on made-up poses, and a real-time fleet of two vehicles on two fleet
controller processes (CPU, K 64, N 10 at 20 Hz) flown by it to completion."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
BENCH = os.path.join(HERE, "..", "benchmarks", "fleet_flight.py")
sys.path.insert(0, os.path.join(HERE, "..", "benchmarks"))
import fleet_flight as ff  # noqa: E402


def _setup(tmp_path, **kw):
    a = argparse.Namespace(
        scenario="trapezoid_pursuit", run="", install="", device="cpu", backend="", samples=64, horizon=10,
        control_dt=0.05, set=[], seconds=10.0, starts=4, offset=3.0, heading=30.0, spacing=30.0, stack="process",
        stack_executor="events", startup_timeout=60.0)
    for k, v in kw.items():
        setattr(a, k, v)
    return ff.Setup(a)


def test_the_starts_go_from_the_path_to_the_offset_right_of_the_first_leg_alternating_the_heading(tmp_path):
    s = _setup(tmp_path)
    st = [s.start(j) for j in range(4)]
    assert [round(x["offset_m"], 9) for x in st] == [0.0, 1.0, 2.0, 3.0]
    assert [round(x["y"], 9) for x in st] == [0.0, -1.0, -2.0, -3.0]   # right of the first leg, which runs east
    assert [round(x["heading_offset_deg"], 9) for x in st] == [0.0, -10.0, 20.0, -30.0]


def test_score_of_a_flight_along_the_translated_path_offset_by_half_a_metre(tmp_path):
    s = _setup(tmp_path)
    dy = 60.0
    wp = np.array(s.waypoints(dy)).reshape(-1, 2)
    pts = []
    for (x0, y0), (x1, y1) in zip(wp[:-1], wp[1:]):
        n = int(math.hypot(x1 - x0, y1 - y0) / 0.1)
        h = math.atan2(y1 - y0, x1 - x0)
        for k in range(n):   # 0.1 m a step (10 m/s at 0.01 s), 0.5 m to the right of each leg
            f = k / n
            pts.append((x0 + f * (x1 - x0) + 0.5 * math.sin(h), y0 + f * (y1 - y0) - 0.5 * math.cos(h), h))
    poses = np.array([(1e9 + 1e7 * k, x, y, h, 0.0) for k, (x, y, h) in enumerate(pts)])
    r = ff.score(s, poses, dy)
    assert r["completed_replay"]
    assert 6.0 < r["t_complete"] < 7.3   # 72.4 m at 10 m/s, complete within the look-ahead of the end
    assert r["sim_rate_hz"] == pytest.approx(100.0)
    assert 0.5 <= r["max_tracking_error"] < 0.75   # the corners' outside a little further
    assert 0.5 <= r["xte_max"] < 0.75


def test_two_vehicles_on_two_fleet_nodes_fly_to_completion_in_real_time(tmp_path):
    env = dict(os.environ)
    cmd = [sys.executable, BENCH, "--vehicles", "2", "--nodes", "2", "--device", "cpu", "--samples", "64",
           "--horizon", "10", "--control_dt", "0.05", "--starts", "2", "--seconds", "12", "--startup-timeout", "60",
           "--out", str(tmp_path)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=150)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    with open(tmp_path / "fleet_flight.json", encoding="utf-8") as fh:
        out = json.load(fh)
    (row,) = out["rows"]
    assert row["aborted"] is None and not row["nonzero_exits"]
    assert [n["node"] for n in row["nodes"]] == ["/mppi_controller_0", "/mppi_controller_1"]
    for n in row["nodes"]:
        assert n["vehicles"] == 1 and n["ticks"] > 50 and n["tick_solve_ms"]["p50"] is not None
    for v in row["vehicles"]:
        assert v["completed"] and v["completed_replay"], v
        assert 5.5 < v["t_complete"] < 9.0, v        # the trapezoid (72.4 m) at 10 m/s
        assert v["max_tracking_error"] is not None and v["max_tracking_error"] < 6.0, v
        assert v["xte_max"] < 8.0, v
        assert v["commands"] > 100 and v["node_latency_ms"]["p50"] is not None, v
        # the simulator flies a command once it has one: its record is never later than this process's receipt
        # (where this process has the flight's first pose: its odometry subscription may match after it)
        assert v["unguided_s"] is not None and v["unguided_s"] >= 0.0, v
        if v["first_command_rx_s"] is not None:
            assert v["unguided_s"] <= v["first_command_rx_s"] + 0.05, v
    assert row["vehicles"][1]["offset_m"] == 3.0
    assert row["cpu_per_stack_median"] is not None
