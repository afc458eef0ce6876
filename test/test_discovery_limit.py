"""benchmarks/discovery_limit.py: below the host's discovery limit every process receives every other's message."""

from __future__ import annotations

import importlib.util
import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_three_processes_all_hear_one_another(tmp_path):
    spec = importlib.util.spec_from_file_location("discovery_limit", os.path.join(ROOT, "benchmarks",
                                                                                "discovery_limit.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "d.json"
    assert mod.main(["--processes", "3", "--gap", "0.2", "--wait", "6", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["missing"] == {"1": [], "2": [], "3": []}
    assert got["env"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
