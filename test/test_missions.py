"""Random missions, the campaign engines and the failure detectors (core/campaign).

The generator is reproducible from (master seed, variation) and covers its families and ranges; on the
per-flight engine a mission's rows are the same flown with 1 or 2 jobs and in shards, and equal
``run_closed_loop`` of the scenario file written for the flight; the batched CPU engine flies missions of
different paths, winds and durations in one batch, each flight as ``run_closed_loop`` flies it alone on the
array backend (l1, npfg, pursuit and the shipped MPPI, cost to go on); the detectors count extra turns,
stalls, turn-arounds and excursions over a limit on synthetic trajectories and fire on a flight that loops, alike in
both engines.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import yaml

from mppi_guidance_ros.core.campaign import draw_variation, flight_case, parse_campaign, run_campaign
from mppi_guidance_ros.core.campaign.detectors import DetectorSettings, detect, leg_headings, parse_detectors
from mppi_guidance_ros.core.campaign.missions import FAMILIES, draw_mission, parse_random, turn_angles
from mppi_guidance_ros.core.campaign.perflight import result_row
from mppi_guidance_ros.core.campaign.planner import run_solvers
from mppi_guidance_ros.core.campaign.replay import case_of_flight, write_scenario
from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.core.runner import run_closed_loop
from mppi_guidance_ros.core.scenario import load_scenario, scenario_dir
from mppi_guidance_ros.core.validation import ConfigError

BASE = os.path.join(scenario_dir(), "missions_base.yaml")
# short missions in a steady wind: few cost-to-go grids, a few seconds of flight each
SHORT = {"scenario": BASE, "preset": "fast", "flights": 2, "master_seed": 4, "duration": 6.0,
         "runs": ["mppi_shipped", "npfg"], "vary": {"mppi": {"samples": 256}},
         "paths": {"random": {"path_length": [40.0, 60.0], "wind_ratio": [0.2, 0.5], "models": ["constant"]}}}


def test_the_generator_is_reproducible_and_covers_its_families_and_ranges():
    ms = parse_random({})
    fam, lengths, legs, turns, poly_turns, ratios, models, offsets, headings = (set(), [], [], [], [], [], set(), [],
                                                                                 [])
    for i in range(400):
        m = draw_mission(ms, np.random.default_rng([7, i]), 10.0, 0.01, 180.0)
        again = draw_mission(ms, np.random.default_rng([7, i]), 10.0, 0.01, 180.0)
        assert np.array_equal(m.waypoints, again.waypoints) and m.start == again.start
        assert m.wind.describe() == again.wind.describe() and m.duration == again.duration
        fam.add(m.family)
        lengths.append(m.length)
        legs += list(np.hypot(*np.diff(m.waypoints, axis=0).T))
        t = np.degrees(np.abs(turn_angles(m.waypoints))) if m.n_legs > 1 else np.zeros(0)
        turns += list(t)
        if m.family == "polyline":
            poly_turns += list(t)
        ratios.append(m.wind_ratio)
        models.add(m.wind.name)
        if m.family in ("lap", "orbit"):
            assert np.allclose(m.waypoints[0], m.waypoints[-1])          # a closed lap
        d = (m.waypoints[1] - m.waypoints[0]) / np.hypot(*(m.waypoints[1] - m.waypoints[0]))
        rel = np.array(m.start[:2]) - m.waypoints[0]
        offsets.append(abs(rel[0] * d[1] - rel[1] * d[0]))               # off the first leg's line
        headings.append(abs(math.remainder(math.radians(m.start[2]) - math.atan2(d[1], d[0]), 2 * math.pi)))
        assert 0 < m.duration <= 180.0
    assert fam == set(FAMILIES) and models == {"constant", "sinusoid", "gust"}
    assert 40.0 <= min(lengths) and max(lengths) <= 300.0 and max(lengths) > 250 and min(lengths) < 60
    assert 5.0 - 1e-9 <= min(legs) and max(legs) <= 200.0 + 1e-9
    assert max(turns) <= 170.0 + 1e-9 and max(poly_turns) > 120 and min(poly_turns) < 30
    assert 0.0 <= min(ratios) < 0.1 and 0.8 < max(ratios) <= 0.9
    assert min(offsets) >= 3.0 - 1e-9 and max(offsets) <= 15.0 + 1e-9
    assert min(headings) >= math.radians(20) - 1e-9 and max(headings) > math.radians(150)
    spec = parse_campaign(SHORT)
    a, b = draw_variation(spec, 1), draw_variation(spec, 1)
    assert np.array_equal(a.mission.waypoints, b.mission.waypoints) and a.seed == b.seed
    assert not np.array_equal(draw_variation(spec, 0).mission.waypoints, a.mission.waypoints)


@pytest.mark.parametrize("random, match", [
    ({"colour": 1}, r"paths.random: unknown key\(s\) 'colour'"),
    ({"families": ["lap", "spiral"]}, r"paths.random.families\[1\]: unknown value 'spiral'"),
    ({"wind_ratio": [0.0, 1.2]}, r"paths.random.wind_ratio\[1\]: must be in \[0, 0.95\], got 1.2"),
    ({"leg_length": [50.0, 10.0]}, r"paths.random.leg_length: hi 10.0 must be >= lo 50.0"),
    ({"lap_sides": [3, 8.5]}, r"paths.random.lap_sides\[1\]: expected an integer, got 8.5"),
    ({"path_length": [40, 45], "leg_length": [30, 40], "families": ["polyline"]}, r"paths.random: no polyline mission"),
])
def test_bad_random_missions_are_refused_naming_the_field_and_value(random, match):
    with pytest.raises(ConfigError, match=match):
        parse_campaign(dict(SHORT, paths={"random": random}))


def test_random_missions_refuse_a_second_wind_and_other_paths():
    with pytest.raises(ConfigError, match=r"paths.random.wind_ratio: the campaign also varies the wind"):
        parse_campaign(dict(SHORT, vary={"wind": {"model": "constant", "speed": [0, 3]}}))
    with pytest.raises(ConfigError, match=r"paths: random missions fly alone, got other paths too \('line'\)"):
        parse_campaign(dict(SHORT, paths={"random": {}, "line": [[0, 0], [50, 0]]}))


def test_a_missions_rows_equal_for_any_jobs_and_shards_and_the_replayed_scenario_file(tmp_path):
    spec = parse_campaign(SHORT)
    one = run_campaign(spec, solver="runner", jobs=1)
    two = run_campaign(spec, solver="runner", jobs=2)
    assert one["rows"] == two["rows"] and len(one["rows"]) == 4
    assert one["meta"]["run_solvers"] == {"mppi_shipped": "runner", "npfg": "runner"}
    parts = [run_campaign(spec, shard=(i, 2), solver="runner", jobs=1)["rows"] for i in (0, 1)]
    assert sorted(parts[0] + parts[1], key=lambda r: r["flight"]) == one["rows"]
    r = one["rows"][2]
    assert (r["run"], r["variation"]) == ("mppi_shipped", 1) and r["family"] in FAMILIES and r["n_legs"] >= 2
    assert 40.0 <= r["path_length"] <= 60.0 and 0.2 <= r["wind_ratio"] <= 0.5
    case = case_of_flight(spec, r["flight"])
    cmd = write_scenario(spec, case, str(tmp_path / "f.yaml"))
    assert "--scenario-file" in cmd and f"--seed {case.seed}" in cmd and "--runs mppi_shipped" in cmd
    scn = load_scenario(str(tmp_path / "f.yaml"), preset="paper")    # the demo flies jit with preset paper
    assert scn.initial_state == case.scenario.initial_state and scn.run("mppi_shipped").mppi == case.run.mppi
    ref = run_closed_loop(scn, scn.run("mppi_shipped"), seed=case.seed, backend="jit", keep_predictions=0)
    assert (ref.cost_sum, ref.completed, ref.max_cross_track_error) == (
        r["cost_sum"], r["completed"], r["max_cross_track_error"])


# missions of 2 to 8 legs in steady, sinusoid and gusty winds, each its own duration
MIXED = dict(SHORT, flights=4, master_seed=11, duration=12.0, runs=["mppi_shipped", "npfg", "l1", "pursuit"],
             paths={"random": {"path_length": [40.0, 200.0], "wind_ratio": [0.2, 0.9],
                               "models": ["constant", "sinusoid", "gust"],
                               "time_factor": 1.0, "time_margin": 0.0}})   # some end on time


def _row_of_flight_alone(spec, flight, backend, device="cpu"):
    case = case_of_flight(spec, flight)
    res = run_closed_loop(case.scenario, case.run, device=device, seed=case.seed, backend=backend, keep_predictions=0)
    return result_row(res, case, spec.detectors)


def test_missions_fly_batched_each_on_its_own_path_as_each_flies_alone():
    spec = parse_campaign(MIXED)
    auto = run_solvers(spec, "auto", "cpu")   # on the CPU the per-flight jit engine flies MPPI's missions faster
    assert auto[0] == {"mppi_shipped": "runner", "npfg": "cpu", "l1": "cpu", "pursuit": "cpu"}
    assert "per-flight jit" in auto[1]["mppi_shipped"]
    res = run_campaign(spec, solver="cpu", jobs=1)
    assert set(res["meta"]["run_solvers"].values()) == {"cpu"} and not res["meta"]["solver_notes"]
    rows = res["rows"]
    legs = {r["n_legs"] for r in rows}
    assert len(rows) == 16 and len(legs) >= 3 and len({r["duration"] for r in rows}) >= 2   # one batch, mixed paths
    for r in rows:
        # the batched CPU engine is MPPI's array backend with a flight axis: each flight as the runner flies it
        ref = _row_of_flight_alone(spec, r["flight"], "array")
        for k, v in ref.items():
            if isinstance(v, float):
                assert r[k] == pytest.approx(v, rel=1e-9, abs=1e-12), (r["flight"], r["run"], k)
            else:
                assert r[k] == v, (r["flight"], r["run"], k)
    parts = [run_campaign(spec, shard=(i, 2), solver="cpu", jobs=1)["rows"] for i in (0, 1)]
    assert sorted(parts[0] + parts[1], key=lambda r: r["flight"]) == rows
    pooled = run_campaign(spec, solver="cpu", jobs=2)   # every run in two batches, in two processes
    assert pooled["meta"]["jobs"] == 2 and pooled["rows"] == rows


def test_all_controllers_with_the_cost_to_go_fly_on_the_batched_engine():
    data = {"scenario": "trapezoid_strong_wind", "preset": "fast", "flights": 1, "duration": 2.0,
            "runs": ["mppi_robust", "npfg", "l1", "pursuit"], "vary": {"mppi": {"samples": 128}}}
    spec = parse_campaign(data)
    assert spec.runs[0].cost.cost_to_go and spec.runs[0].mppi.rewarm_wind and spec.runs[0].mppi.plan_margin
    res = run_campaign(spec, jobs=1)
    assert res["meta"]["run_solvers"] == {"mppi_robust": "cpu", "npfg": "cpu", "l1": "cpu", "pursuit": "cpu"}
    assert not res["meta"]["solver_notes"]
    assert [r["controller"] for r in res["rows"]] == ["mppi", "npfg", "l1", "pursuit"]
    assert all(r["max_excursion"] is not None and r["loops"] == 0 for r in res["rows"])


# -- detectors on synthetic trajectories --------------------------------------------------------------
LINE = Path([[0.0, 0.0], [200.0, 0.0]])
CORNER = Path([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]])
DT = 0.1


def _traj(x, y, heading, arc):
    n = len(x)
    return {"t": np.arange(n) * DT, "x": np.asarray(x, float), "y": np.asarray(y, float),
            "heading": np.remainder(np.asarray(heading, float) + math.pi, 2 * math.pi) - math.pi,
            "arc": np.asarray(arc, float), "wind_x": np.zeros(n), "wind_y": np.zeros(n)}


def _straight(t0, t1, x0=0.0, y=1.0, v=10.0):
    t = np.arange(int(round((t1 - t0) / DT))) * DT
    return list(x0 + v * t), [y] * t.size, [0.0] * t.size


def _loops(n_loops, r=3.3):
    """Straight to x = 50, ``n_loops`` left circles of radius r (the target waits), straight on."""
    x, y, h = _straight(0, 5)
    arc = [xi + 5.0 for xi in x]
    w = 10.0 / r
    for k in range(int(round(n_loops * 2 * math.pi / w / DT))):
        a = w * k * DT
        x.append(50.0 + r * math.sin(a))
        y.append(1.0 + r * (1 - math.cos(a)))
        h.append(a)
        arc.append(55.0)
    x2, y2, h2 = _straight(0, 5, 50.0)
    return _traj(x + x2, y + y2, h + [2 * math.pi * n_loops] * len(h2), arc + [xi + 5.0 for xi in x2])


def test_a_clean_flight_fires_nothing_and_its_time_over_ideal_is_exact():
    x, y, h = _straight(0, 19.6)
    out = detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, 19.6)
    assert out == {"loops": 0, "stalled": False, "stall_time": 0.0, "turned_around": False, "against_time": 0.0,
                   "time_over_ideal": pytest.approx(19.6 / 20.0), "max_excursion": pytest.approx(1.0),
                   "excursion_exceeded": False, "acquired": True, "max_tracking_error": pytest.approx(1.0)}


def test_the_tracking_error_leaves_out_the_approach_and_a_flight_that_never_acquires_says_so():
    x, y, h = _straight(0, 19.6)
    y = [1.0 + max(0.0, 8.0 - 10.0 * k * DT) for k in range(len(x))]   # from 9 m off, onto the 1-m line
    out = detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, 19.6)
    assert out["acquired"] and out["max_excursion"] >= 7.9 and out["max_tracking_error"] == pytest.approx(1.0)
    still = detect(_traj(x, y, h, [5.0] * len(x)), LINE, 10.0, 5.0, None)
    assert not still["acquired"] and still["max_tracking_error"] is None


def test_the_tracking_error_starts_where_a_steep_approach_reaches_the_path_and_counts_its_overshoot():
    x, _, h = _straight(0, 19.6)
    # 7 m/s across onto the line from 8.4 m off: a sample 0.7 m off, the next on the path; it then holds 0.2 m off
    y = [max(0.2, 8.4 - 7.0 * k * DT) for k in range(len(x))]
    out = detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, 19.6)
    assert y[11] == pytest.approx(0.7) and out["max_tracking_error"] == pytest.approx(0.2)
    y[150] = 0.5   # a later overshoot counts
    assert detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, 19.6)["max_tracking_error"] == \
        pytest.approx(0.5)


@pytest.mark.parametrize("n", [1, 2])
def test_extra_full_turns_are_counted(n):
    out = detect(_loops(n), LINE, 10.0, 5.0, None)
    assert out["loops"] == n and out["time_over_ideal"] is None


def test_a_corner_flown_clean_counts_no_turn_and_the_long_way_round_one():
    for sign, want in ((1, 0), (-1, 1)):
        x, y, h = _straight(0, 4.5)
        arc = [xi + 5 for xi in x]
        turn = np.linspace(0, sign * (math.pi / 2 if sign > 0 else 1.5 * math.pi), 20)
        x += [45.0 + 3 * math.sin(abs(a)) for a in turn]
        y += [1.0 + 3 * (1 - math.cos(a)) for a in turn]
        h += list(turn)
        arc += [55.0 + 0.5 * k for k in range(20)]
        x += [48.0] * 30
        y += list(5.0 + np.arange(30))
        h += [turn[-1]] * 30
        arc += list(65.0 + np.arange(30))
        assert detect(_traj(x, y, h, arc), CORNER, 10.0, 5.0, None)["loops"] == want, sign


def test_a_hairpin_taken_either_way_round_is_no_loop_and_a_further_circle_is_one():
    """A 169-deg left hairpin: its long way round, a 191-deg right teardrop, turns 22 deg more than the short way
    (within the overshoot the loop count allows), so neither is a loop; either one with a further full circle is."""
    pin = Path([[0.0, 0.0], [50.0, 0.0], [0.0, 10.0]])
    short = math.atan2(10.0, -50.0)
    assert math.degrees(short) == pytest.approx(168.7, abs=0.1) and math.degrees(short) >= 135.0
    for end, want in ((short, 0), (short - 2 * math.pi, 0), (short + 2 * math.pi, 1), (short - 4 * math.pi, 1)):
        x, y, h = _straight(0, 4.5)
        arc = [xi + 5 for xi in x]
        swing = math.copysign(math.radians(40.0), -end)       # out the other way first, then round
        turn = list(np.linspace(0.0, swing, 8)) + list(np.linspace(swing, end, 30))
        x += [47.0] * len(turn)
        y += [2.0] * len(turn)
        h += turn
        arc += list(np.linspace(55.0, 60.0, len(turn)))
        back = np.arange(1, 31)
        x += list(47.0 + 10.0 * DT * back * math.cos(short))
        y += list(2.0 + 10.0 * DT * back * math.sin(short))
        h += [end] * back.size
        arc += list(60.0 + back)
        assert detect(_traj(x, y, h, arc), pin, 10.0, 5.0, None)["loops"] == want, math.degrees(end)


def test_a_start_behind_the_path_turning_towards_its_start_first_is_no_loop():
    """A start 10 m beside the line's start, heading 87 deg away from it: straight onto the leg's heading is an
    87-deg right turn, but the way the aircraft flies, towards the target there (a 168-deg left turn to its
    bearing) and then onto the leg (105 deg left), is 273 deg left; neither is a loop, a further circle is."""
    bearing = math.radians(-105.0)
    x0, y0 = -10.0 * math.cos(bearing), -10.0 * math.sin(bearing)
    h0 = math.radians(87.0)
    for total, want in ((-h0, 0), (2 * math.pi - h0, 0), (4 * math.pi - h0, 1), (-h0 - 2 * math.pi, 1)):
        turn = h0 + np.linspace(0.0, total, 40)
        x, y, h = [x0] * 40, [y0] * 40, list(turn)
        arc = [0.0] * 40                                      # the target waits on the path's start
        x2, y2, h2 = _straight(0, 3, 0.0, y=0.0)
        out = detect(_traj(x + x2, y + y2, h + [h0 + total] * len(h2), arc + [xi + 5.5 for xi in x2]), LINE,
                     10.0, 5.0, None)
        assert out["loops"] == want, math.degrees(total)


def test_a_stall_is_timed_after_the_window():
    x, y, h = _straight(0, 3)
    arc = [xi + 5 for xi in x]
    x += [30.0] * 50                # 5 s: the target waits
    y += [1.0] * 50
    h += [0.0] * 50
    arc += [35.0] * 50
    x2, y2, h2 = _straight(0, 3, 30.0)
    out = detect(_traj(x + x2, y + y2, h + h2, arc + [xi + 5 for xi in x2]), LINE, 10.0, 5.0, None)
    assert out["stalled"] and out["stall_time"] == pytest.approx(2.1, abs=0.25) and out["loops"] == 0


def test_a_turn_around_and_an_excursion_over_the_limit_fire():
    x, y, h = _straight(0, 5)
    arc = [xi + 5 for xi in x]
    back = 50.0 - 10.0 * np.arange(1, 41) * DT            # 4 s back along the leg
    x += list(back)
    y += [1.0] * 40
    h += [math.pi] * 40
    arc += [55.0] * 40
    out = detect(_traj(x, y, h, arc), LINE, 10.0, 5.0, None, parse_detectors({"stall_window": 100.0}))
    assert out["turned_around"] and out["against_time"] == pytest.approx(4.0, abs=0.25) and out["loops"] == 0
    assert not out["stalled"]
    x, y, h = _straight(0, 5, y=12.0)
    out = detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, None)
    assert out["excursion_exceeded"] and out["max_excursion"] == pytest.approx(12.0)
    assert not detect(_traj(x, y, h, [xi + 5 for xi in x]), LINE, 10.0, 5.0, None,
                      DetectorSettings(excursion_limit=15.0))["excursion_exceeded"]


def test_the_detectors_fire_on_a_flight_that_loops_alike_in_both_engines():
    base = {"scenario": BASE, "preset": "fast", "flights": 20, "master_seed": 0, "runs": ["l1", "pursuit"],
            "paths": {"random": {}}}
    spec = parse_campaign(base)
    assert flight_case(spec, 19, "l1").variation.mission.family == "lap"
    looped = run_campaign(spec, only=[19 * 2])["rows"][0]       # l1 on mission 19 (config/campaigns/missions.yaml)
    assert looped["loops"] >= 1 and looped["excursion_exceeded"]
    spec = parse_campaign(dict(base, runs=["pursuit"]))                 # the same missions
    cpu = run_campaign(spec, solver="cpu", only=[19])["rows"][0]
    alone = run_campaign(spec, solver="runner", only=[19])["rows"][0]
    assert cpu["family"] == "lap" and cpu["path_length"] == looped["path_length"]
    for k in ("loops", "stalled", "stall_time", "turned_around", "against_time", "excursion_exceeded", "completed"):
        assert cpu[k] == alone[k], k
    for k in ("cost_sum", "max_excursion", "max_cross_track_error"):
        assert cpu[k] == pytest.approx(alone[k], rel=1e-9), k


def _group_members(pgid: int) -> list:
    """The live processes of a process group (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", encoding="utf-8") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            out.append(int(d))
    return out


@pytest.mark.skipif(not os.path.isdir("/proc") or os.name != "posix", reason="needs /proc (Linux)")
def test_sigterm_stops_the_campaign_and_its_per_flight_processes(tmp_path):
    """SIGTERM to mppi_guidance_campaign flying on the per-flight engine with two processes: it exits 143 and
    leaves no pool process behind."""
    import signal  # noqa: PLC0415
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415
    import time  # noqa: PLC0415

    proc = subprocess.Popen([sys.executable, "-m", "mppi_guidance_ros.campaign_cli", "--campaign-file", "missions",
                             "--flights", "4", "--jobs", "2", "--solver", "runner", "--quiet", "--no-figures",
                             "--output", str(tmp_path)],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60.0
        while len(_group_members(proc.pid)) < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert len(_group_members(proc.pid)) >= 3, "the pool's two processes did not start"
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30.0)
        assert proc.returncode == 143, err.decode()[-400:]
        assert b"terminated" in err
        deadline = time.monotonic() + 10.0
        while _group_members(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _group_members(proc.pid) == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for pid in _group_members(proc.pid):
            os.kill(pid, signal.SIGKILL)


def test_a_corner_turned_the_short_way_of_the_heading_in_a_strong_cross_wind_is_no_loop():
    """The trapezoid's 117-deg left corner in a 0.9 V wind towards the north-west: the heading that holds leg 2
    (course 63 deg) is ~2 deg, leg 3's (course 180 deg) ~214 deg, so the shorter heading turn is ~148 deg to the
    right or ~212 deg to the left, in the course's direction: either is no loop; a further full circle is one."""
    tri = Path([[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]])
    wind = (-6.96, 5.66)
    h2, h3 = (float(v) for v in leg_headings(tri, [wind[0]], [wind[1]], 10.0)[0, 1:])
    assert math.degrees(h2) == pytest.approx(2.3, abs=0.1) and math.degrees(h3) == pytest.approx(214.5, abs=0.1)
    short = math.remainder(h3 - h2, 2 * math.pi)
    assert math.degrees(short) == pytest.approx(-147.8, abs=0.1)
    a2 = float(tri.arc_start[2])
    over = math.radians(-70.0)   # the heading swings 70 deg past leg 3's while the vehicle crabs into the wind
    for extra, want in ((0.0, 0), (2 * math.pi, 0), (-2 * math.pi, 1), (4 * math.pi, 1)):
        n1, n2 = 20, 30
        end = h2 + short + extra
        heading = [h2 - math.radians(8.0)] * n1 + list(h2 + np.linspace(0.0, short + extra + over, n2)) + \
            list(np.linspace(end + over, end, n1)) + [end] * n1
        arc = list(np.linspace(a2 - 10.0, a2, n1)) + [a2 + 0.2 * k for k in range(n2)] + \
            list(a2 + 6.0 + np.arange(2 * n1))
        n = len(heading)
        traj = {"t": np.arange(n) * DT, "x": np.full(n, 30.0), "y": np.full(n, 20.0), "heading": _wrap_h(heading),
                "arc": np.array(arc), "wind_x": np.full(n, wind[0]), "wind_y": np.full(n, wind[1])}
        assert detect(traj, tri, 10.0, 5.0, None)["loops"] == want, extra


def _wrap_h(h):
    return np.remainder(np.asarray(h, float) + math.pi, 2 * math.pi) - math.pi
