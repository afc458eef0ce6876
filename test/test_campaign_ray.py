"""Campaigns on Ray (``--executor ray``, mppi_guidance_ros/campaign_ray.py), on a local Ray instance on the CPU:
the merged result equals the single process's bit for bit, a worker killed mid-run changes nothing, and a bad
spec fails at once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

from mppi_guidance_ros.campaign_ray import KILL_ONCE_ENV, ray_status

RAY_OK, RAY_REASON = ray_status()
pytestmark = pytest.mark.skipif(not RAY_OK, reason=RAY_REASON)

ARGS = ["--scenario", "line_pursuit", "--flights", "5", "--preset", "fast", "--device", "cpu", "--no-figures",
        "--quiet"]


def _campaign(out, *extra, env=None):
    cmd = [sys.executable, "-m", "mppi_guidance_ros.campaign_cli", *ARGS, "--output", str(out), *extra]
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env={**os.environ, **(env or {})})
    return res, time.monotonic() - t0


def _summary(out) -> dict:
    with open(os.path.join(out, "summary.json"), encoding="utf-8") as fh:
        s = json.load(fh)
    s.pop("wall_time_s", None)   # (the only field that is the run's, not the flights')
    return s


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    res, _ = _campaign(out)
    assert res.returncode == 0, res.stderr
    return out


def test_ray_with_two_workers_equals_the_single_process_bit_for_bit_even_when_a_worker_is_killed(local, tmp_path):
    """Two workers, 5 flights in 5 shards; the first shard to start kills its own worker process (SIGKILL), Ray runs
    that shard again: every row and the summary equal the single process's."""
    marker = tmp_path / "marker"
    marker.mkdir()
    out = tmp_path / "ray"
    res, _ = _campaign(out, "--executor", "ray", "--workers", "2", env={KILL_ONCE_ENV: str(marker)})
    assert res.returncode == 0, res.stderr
    assert (marker / "killed").exists()   # a worker was killed during the run
    with open(local / "flights.csv", "rb") as a, open(out / "flights.csv", "rb") as b:
        assert a.read() == b.read()
    assert _summary(out) == _summary(local)


def test_a_bad_spec_fails_at_once_with_one_line_before_ray_starts(tmp_path):
    res, took = _campaign(tmp_path / "x", "--executor", "ray", "--workers", "2", "--sweep", "lambda=abc")
    assert res.returncode == 2 and took < 5.0, (res.returncode, took)
    assert res.stderr.strip().count("\n") == 0 and "--sweep lambda: expected numbers" in res.stderr
    res, _ = _campaign(tmp_path / "y", "--executor", "ray", "--shard", "0/2")
    assert res.returncode == 2 and "--executor ray: flies the whole campaign in its own shards" in res.stderr
    res, _ = _campaign(tmp_path / "z", "--workers", "2")
    assert res.returncode == 2 and "--workers/--address: go with --executor ray" in res.stderr
