"""Monte-Carlo campaigns (core/campaign, mppi_guidance_campaign).

CPU (CI): flight i of a batched campaign equals ``run_closed_loop`` of the same scenario, run,
seed and variation (array backend) to 1e-9 relative; variations are drawn from (master seed,
index) alone; shards merge into the unsharded result; completed flights leave the batch; the
campaign file is validated field by field; the CLI writes rows, summary and figures and exits 2
with one line on bad input; the statistics match closed forms.
CUDA (skipped without a device): the batched kernel's step for flight f equals the single-flight
fused kernel (group 1) bit for bit, and a GPU campaign's flights equal sequential GPU runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np
import pytest

from mppi_guidance_ros import campaign_cli
from mppi_guidance_ros.core.backend import cuda_status
from mppi_guidance_ros.core.campaign import (draw_variation, flight_case, merge_parts, parse_campaign, plan,
                                             run_campaign)
from mppi_guidance_ros.core.campaign import engine as eng
from mppi_guidance_ros.core.campaign import planner
from mppi_guidance_ros.core.campaign import report
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.runner import run_closed_loop

CUDA_OK, CUDA_REASON = cuda_status()
needs_cuda = pytest.mark.skipif(not CUDA_OK, reason=f"CUDA backend unavailable: {CUDA_REASON}")
METRICS = ("cost_sum", "max_cross_track_error", "mean_cross_track_error", "max_abs_accel")

WIND_CAMPAIGN = {
    "scenario": "trapezoid_wind", "preset": "fast", "flights": 3, "master_seed": 5, "duration": 2.5,
    "runs": ["mppi_with_ndo", "mppi_without_ndo"], "baseline": "mppi_without_ndo",
    "vary": {"wind": {"model": "sinusoid", "speed": [1.0, 5.0], "direction_deg": [0, 360], "amplitude": [0, 1],
                      "frequency": [0.05, 0.2]},
             "initial_state": {"x": [-1, 1], "y": [-1, 1], "heading_deg": [-10, 10]},
             "mppi": {"lambda": {"log_uniform": [0.1, 1.0]}, "noise_sigma": [8.0, 12.0], "samples": 256}},
}
# short so that some flights complete inside the duration (the pursuit runs finish the line)
LINE_CAMPAIGN = {
    "scenario": "line_pursuit", "preset": "fast", "flights": 4, "master_seed": 9, "duration": 7.5,
    "runs": ["mppi_lambda_1000", "pursuit"], "baseline": "pursuit",
    "vary": {"wind": {"model": "gust", "speed": [0.0, 2.0], "direction_deg": [0, 360], "intensity": [0.0, 0.8]},
             "initial_state": {"heading_deg": [-20, 20]}, "mppi": {"samples": 256}},
    "sweep": {"lambda": [300.0, 3000.0]},
}


def _close(a, b, rtol=1e-9, atol=1e-9):
    return abs(a - b) <= atol + rtol * abs(b)


def _assert_equals_sequential(spec, rows, **kw):
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"], r["point"])
        ref = run_closed_loop(c.scenario, c.run, seed=c.seed, keep_predictions=0, **kw)
        assert r["completed"] == ref.completed, r
        if ref.completed:
            assert _close(r["time_to_complete"], ref.time_to_complete, 0, 1e-9)
        for m in METRICS:
            assert _close(r[m], getattr(ref, m)), (r["flight"], m, r[m], getattr(ref, m))


@pytest.fixture(scope="module")
def line_result():
    spec = parse_campaign(LINE_CAMPAIGN)
    return spec, run_campaign(spec)


def test_flights_of_a_wind_campaign_equal_run_closed_loop_to_1e9():
    spec = parse_campaign(WIND_CAMPAIGN)
    res = run_campaign(spec)
    rows = res["rows"]
    assert len(rows) == 6 and [r["flight"] for r in rows] == list(range(6))
    # the variations really differ: winds, starts, lambdas
    assert len({round(r["wind_speed"], 6) for r in rows}) == 3 and len({r["lambda"] for r in rows}) == 3
    _assert_equals_sequential(spec, rows, backend="array")


def test_a_campaign_with_saturated_samples_equals_run_closed_loop_to_1e9():
    """The strong-wind scenario's wind_track run draws the two saturated samples (mppi.saturated_samples); the
    batched CPU engine draws them too, and its paper-cost run does not."""
    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "flights": 2, "master_seed": 3, "duration": 2.0,
                           "runs": ["mppi_wind_track", "mppi_paper_cost"], "baseline": "mppi_paper_cost",
                           "vary": {"initial_state": {"heading_deg": [-30, 30]}, "mppi": {"samples": 128}}})
    assert [flight_case(spec, 0, r, 0).run.mppi.saturated_samples for r in ("mppi_wind_track", "mppi_paper_cost")] == [
        True, False]
    rows = run_campaign(spec)["rows"]
    assert len(rows) == 4
    _assert_equals_sequential(spec, rows, backend="array")


def test_the_cpu_batch_draws_the_saturated_prefixes_like_the_single_flight_array_path():
    """Two flights of one batch with saturated samples and prefixes (mppi.saturated_columns) command exactly what
    two single MPPI array-path controllers of the same seeds command, step after step (one engine,
    core/array_engine.py): the same commands, effective sample sizes and warm starts, bit for bit."""
    import dataclasses  # noqa: PLC0415

    from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.engine import CpuBatchedMPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi import MPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.path import TargetState  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind", preset="fast")
    run = scn.run("mppi_wind_track")
    cfgs = [dataclasses.replace(run.mppi, samples=96, saturated_samples=True, saturated_prefixes=3, lambda_=lam)
            for lam in (0.2, 1.0)]
    seeds = [4, 9]
    b = CpuBatchedMPPI(cfgs, seeds, run.cost, scn.path, scn.airspeed, scn.look_ahead)
    singles = [MPPI(c, run.cost, scn.path, scn.airspeed, scn.look_ahead, device="cpu", seed=sd, backend="array")
               for c, sd in zip(cfgs, seeds)]
    states = np.array([[3.0, 1.0, 0.3], [28.0, 18.0, 1.2]])
    targets = [TargetState(0, 8.0), TargetState(1, 20.0)]
    wind = np.array([[0.0, 9.0], [-6.0, 0.0]])
    for step in range(3):
        st = states + 0.2 * step
        acc, ess = b.command(np.array([0, 1]), st, np.array([t.seg for t in targets]),
                             np.array([t.s for t in targets]), wind, first=step == 0)
        for f in (0, 1):
            r = singles[f].command(tuple(st[f]), targets[f], tuple(wind[f]))
            assert (acc[f], ess[f]) == (r.accel, r.ess), (step, f, acc[f], r.accel)
            assert np.array_equal(b.U[f], singles[f].sequence()), (step, f)


def test_line_campaign_with_sweep_pursuit_and_completions_equals_run_closed_loop(line_result):
    spec, res = line_result
    rows = res["rows"]
    # 4 variations x (2 sweep points of MPPI + 1 pursuit)
    assert len(rows) == 12 and {r["run"] for r in rows} == {"mppi_lambda_1000", "pursuit"}
    assert {r["lambda"] for r in rows if r["controller"] == "mppi"} == {300.0, 3000.0}
    assert any(r["completed"] for r in rows) and not all(r["completed"] for r in rows)
    _assert_equals_sequential(spec, rows, backend="array")


def test_a_campaign_over_several_paths_flies_every_variation_on_each_and_equals_run_closed_loop():
    spec = parse_campaign({"scenario": "trapezoid_pursuit", "preset": "fast", "flights": 2, "master_seed": 3,
                           "duration": 2.0, "runs": ["mppi_lambda_1000", "pursuit"], "baseline": "pursuit",
                           "vary": {"initial_state": {"heading_deg": [-10, 10]}, "mppi": {"samples": 256}},
                           "paths": {"turn_60": [[0, 0], [15, 0], [22.5, 13.0]],
                                     "turn_150": [[0, 0], [15, 0], [6.34, 5.0]]}})
    res = run_campaign(spec)
    rows = res["rows"]
    assert [r["flight"] for r in rows] == list(range(8))
    assert [(r["variation"], r["path"], r["run"]) for r in rows[:4]] == [
        (0, "turn_60", "mppi_lambda_1000"), (0, "turn_60", "pursuit"), (0, "turn_150", "mppi_lambda_1000"),
        (0, "turn_150", "pursuit")]
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"], r["point"], path=r["path"])
        assert c.scenario.path is dict(spec.paths)[r["path"]]
        ref = run_closed_loop(c.scenario, c.run, seed=c.seed, keep_predictions=0, backend="array")
        for m in METRICS:
            assert _close(r[m], getattr(ref, m)), (r["flight"], m)
    s = report.aggregate(rows, res["meta"])
    assert [(c["path"], c["run"]) for c in s["comparisons"]] == [("turn_60", "mppi_lambda_1000"),
                                                                  ("turn_150", "mppi_lambda_1000")]
    with pytest.raises(ConfigError, match=r"paths.bad\[1\]: zero-length segment"):
        parse_campaign(dict(spec.raw, paths={"bad": [[0, 0], [0, 0]]}))


def test_completed_flights_leave_the_batch():
    spec = parse_campaign(dict(LINE_CAMPAIGN, runs=["mppi_lambda_1000"], baseline=None, sweep={"lambda": [300.0]},
                               duration=9.0))
    seen = []

    class Recording(eng.CpuBatchedMPPI):
        def command(self, idx, *a, **kw):
            seen.append(len(idx))
            return super().command(idx, *a, **kw)

    cases = plan(spec)
    rows = eng.fly_batch(cases, solver_factory=Recording)
    assert all(r["completed"] for r in rows), "the line must be completed inside 9 s"
    dt = spec.scenario.sim_dt
    period = round(spec.runs[0].mppi.control_dt / dt)
    k_done = np.array([round(r["time_to_complete"] / dt) for r in rows])
    assert len(set(k_done)) > 1
    # a control tick k solves exactly the flights whose task is not complete at k
    assert len(seen) == math.ceil(k_done.max() / period)
    assert seen == [int(np.sum(k_done > j * period)) for j in range(len(seen))]
    assert seen[-1] < len(cases)


def test_a_variation_depends_on_master_seed_and_index_alone():
    spec10 = parse_campaign(dict(WIND_CAMPAIGN, flights=10))
    spec3 = parse_campaign(WIND_CAMPAIGN)
    a, b = draw_variation(spec10, 2), draw_variation(spec3, 2)
    assert (a.seed, a.dx, a.dy, a.dheading_deg, a.mppi, a.wind_params) == (b.seed, b.dx, b.dy, b.dheading_deg,
                                                                          b.mppi, b.wind_params)
    c = draw_variation(parse_campaign(dict(WIND_CAMPAIGN, master_seed=6)), 2)
    assert c.seed != a.seed and c.wind_params != a.wind_params
    # values stay in their ranges
    for v in (draw_variation(spec10, i) for i in range(10)):
        assert 1.0 <= v.wind_params["speed"] <= 5.0 and -1 <= v.dx <= 1 and 0.1 <= v.mppi["lambda"] <= 1.0
    with pytest.raises(ConfigError, match=r"variation: index must be an integer in \[0, 3\)"):
        draw_variation(spec3, 3)


def test_shards_merge_into_the_unsharded_result(line_result, tmp_path):
    spec, whole = line_result
    parts = []
    for i in range(3):
        res = run_campaign(spec, shard=(i, 3))
        assert {r["variation"] for r in res["rows"]} == set(range(i, spec.flights, 3))
        report.write_part(res, str(tmp_path / f"p{i}"))
        parts.append(report.read_part(str(tmp_path / f"p{i}")))
    merged = merge_parts(parts[::-1])
    assert [r["flight"] for r in merged["rows"]] == [r["flight"] for r in whole["rows"]]
    for a, b in zip(merged["rows"], whole["rows"]):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(b[k], float):
                assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-12), k
            else:
                assert a[k] == b[k], k
    s1 = report.aggregate(merged["rows"], merged["meta"])
    s2 = report.aggregate(whole["rows"], whole["meta"])
    assert s1["comparisons"] == s2["comparisons"] and s1["runs"] == s2["runs"]
    with pytest.raises(ConfigError, match=r"merge: shard\(s\) 1/3 missing"):
        merge_parts([parts[0], parts[2]])
    with pytest.raises(ConfigError, match="merge: shard 0/3 given twice"):
        merge_parts([parts[0], parts[0], parts[1], parts[2]])
    other = run_campaign(parse_campaign(dict(LINE_CAMPAIGN, master_seed=10, flights=1, duration=0.05)))
    with pytest.raises(ConfigError, match="does not belong"):
        merge_parts([parts[0], other])


@pytest.mark.parametrize("change, match", [
    ({"flights": 0}, r"flights: must be > 0, got 0"),
    ({"bogus": 1}, r"campaign: unknown key\(s\) 'bogus'"),
    ({"runs": ["nope"]}, r"runs\[0\]: run: unknown run 'nope'"),
    ({"baseline": "pursuit"}, r"baseline: 'pursuit' is not one of the runs"),
    ({"vary": {"wind": {"model": "tornado"}}}, r"vary.wind.model: unknown value 'tornado'"),
    ({"vary": {"wind": {"model": "constant", "intensity": 1.0}}},
     r"vary.wind.intensity: not used by wind model 'constant'"),
    ({"vary": {"wind": {"model": "constant", "speed": [3.0, 1.0]}}}, r"vary.wind.speed: hi 1.0 must be >= lo 3.0"),
    ({"vary": {"wind": {"model": "constant", "speed": [-1.0, 1.0]}}}, r"vary.wind.speed: must be >= 0"),
    ({"vary": {"initial_state": {"z": 1.0}}}, r"vary.initial_state: unknown key\(s\) 'z'"),
    ({"vary": {"mppi": {"lambda": {"log_uniform": [0.0, 1.0]}}}}, r"vary.mppi.lambda.log_uniform\[0\]: must be > 0, got 0.0"),
    ({"vary": {"mppi": {"samples": [100, 200]}}}, r"vary.mppi.samples: an integer setting takes"),
    ({"sweep": {"lambda": [1.0]}}, r"sweep.lambda: also under vary.mppi; sweep it or vary it, not both"),
    ({"vary": {}, "sweep": {"lambda": []}}, r"sweep.lambda: expected a non-empty list"),
    ({"vary": {}, "sweep": {"lambda": [1.0, 1.0]}}, r"sweep.lambda: repeated values"),
    ({"sweep": {"nu": [float("nan")]}}, r"sweep.nu\[0\]: must be finite"),
    ({"vary": {}, "sweep": {"samples": [1 << 25]}}, r"sweep.samples: must be <= 16777216"),
    ({"master_seed": -1}, r"master_seed: expected an integer in \[0, 2\^63\)"),
    ({"duration": "long"}, r"duration: expected a number, got 'long'"),
])
def test_campaign_validation_names_field_and_value(change, match):
    with pytest.raises(ConfigError, match=match):
        parse_campaign(dict(WIND_CAMPAIGN, **change))


def test_a_controller_the_batched_engine_does_not_fly_is_refused_by_the_batched_solver_alone():
    # every scenario controller is batched (test_campaign_baselines.py); a run of any other controller is refused
    # by name by solver cpu, and auto sends it to the per-flight engine with the reason
    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "flights": 1, "runs": ["npfg"], "duration": 0.05})
    spec.runs = [dataclasses.replace(spec.runs[0], name="other", controller="other")]
    why = "run 'other' uses controller 'other'; the batched engine flies mppi, pursuit, l1, npfg"
    with pytest.raises(ConfigError, match=f"solver: 'cpu' cannot fly {why}; use solver 'runner'"):
        run_campaign(spec, solver="cpu")
    assert planner.run_solvers(spec, "auto", "cpu") == ({"other": "runner"}, {"other": why})


def test_cli_unwritable_output_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    rc = campaign_cli.main(["--scenario", "line_pursuit", "--runs", "pursuit", "--flights", "1", "--device", "cpu",
                            "--output", str(tmp_path / "f" / "sub"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("mppi_guidance_campaign: error:") and err.count("\n") == 1, err


def test_wilson_and_median_intervals_match_closed_forms():
    p, lo, hi = report.wilson(50, 100)
    assert p == 0.5 and lo == pytest.approx(0.40383, abs=1e-4) and hi == pytest.approx(0.59617, abs=1e-4)
    p, lo, hi = report.wilson(0, 20)
    assert p == 0.0 and lo == 0.0 and hi == pytest.approx(1.96 ** 2 / (20 + 1.96 ** 2), abs=1e-4)
    med, lo, hi = report.median_ci(np.arange(101.0))
    assert med == 50.0 and lo == 40.0 and hi == 61.0


def test_summary_pairs_flights_by_variation(line_result):
    spec, res = line_result
    s = report.aggregate(res["rows"], res["meta"])
    assert [c["point"] for c in s["comparisons"]] == [0, 1]
    base = {r["variation"]: r["cost_sum"] for r in res["rows"] if r["run"] == "pursuit"}
    mine = [r for r in res["rows"] if r["run"] == "mppi_lambda_1000" and r["point"] == 1]
    wins = sum(r["cost_sum"] < base[r["variation"]] for r in mine)
    c = s["comparisons"][1]
    assert c["n"] == 4 and c["win_rate"] == wins / 4
    ratios = sorted(r["cost_sum"] / base[r["variation"]] for r in mine)
    assert c["cost_ratio_median"] == pytest.approx(0.5 * (ratios[1] + ratios[2]))
    sw = s["sweeps"][0]
    assert sw["parameter"] == "lambda" and sw["recommended"] in (300.0, 3000.0)
    assert sw["recommended"] == min(sw["curve"], key=lambda e: e["median_cost"])["value"]


def test_cli_writes_rows_summary_and_figures(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    import yaml

    f.write_text(yaml.safe_dump(dict(LINE_CAMPAIGN, flights=2, duration=1.0)))
    out = tmp_path / "out"
    rc = campaign_cli.main(["--campaign-file", str(f), "--device", "cpu", "--output", str(out), "--quiet"])
    assert rc == 0
    rows = report.read_csv(str(out / "flights.csv"))
    assert len(rows) == 6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_flights"] == 6 and len(summary["comparisons"]) == 2
    figs = sorted(os.listdir(out / "figures"))
    assert figs == ["cost_ratio_cdf.png", "sweep_lambda_mppi_lambda_1000.png", "win_rate.png", "win_rate_vs_wind.png",
                    "xte_vs_wind.png"]
    assert all((out / "figures" / p).stat().st_size > 5000 for p in figs)
    assert "win rate" in capsys.readouterr().out
    # shards + merge through the CLI give the same rows
    for i in range(2):
        assert campaign_cli.main(["--campaign-file", str(f), "--device", "cpu", "--shard", f"{i}/2", "--output",
                                  str(tmp_path / f"s{i}"), "--quiet"]) == 0
    assert campaign_cli.main(["merge", str(tmp_path / "s0"), str(tmp_path / "s1"), "--output", str(tmp_path / "m"),
                              "--no-figures"]) == 0
    merged = report.read_csv(str(tmp_path / "m" / "flights.csv"))
    assert [(r["flight"], r["cost_sum"]) for r in merged] == [(r["flight"], r["cost_sum"]) for r in rows]


@pytest.mark.parametrize("args, match", [
    (["--scenario", "nope", "--flights", "2"], "scenario: unknown scenario 'nope'"),
    (["--scenario", "line_pursuit"], "--flights: required with --scenario"),
    (["--scenario", "line_pursuit", "--flights", "2", "--sweep", "gamma=1"], "--sweep: unknown parameter 'gamma'"),
    (["--scenario", "line_pursuit", "--flights", "2", "--sweep", "lambda=1,x"], "--sweep lambda: expected numbers"),
    (["--scenario", "line_pursuit", "--flights", "2", "--shard", "2/2"], "shard: expected 'i/n'"),
    (["--scenario", "line_pursuit", "--flights", "2", "--runs", "pursuit", "--sweep", "lambda=1,2"],
     "sweep: none of the runs is an MPPI run"),
    (["--campaign-file", "/nonexistent.yaml"], "campaign file: cannot read"),
    (["--campaign-file", "no_such_campaign"], "campaign file: no shipped campaign 'no_such_campaign' (available: "),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, match, tmp_path, capsys):
    rc = campaign_cli.main(args + ["--device", "cpu", "--output", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and err.count("\n") == 1, err


def test_cli_flag_errors_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as ei:
        campaign_cli.main(["--scenario", "line_pursuit", "--flights", "0", "--output", str(tmp_path)])
    assert ei.value.code == 2 and "--flights" in capsys.readouterr().err


def test_cli_lists_the_shipped_campaigns_and_takes_them_by_name(capsys):
    assert campaign_cli.main(["--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == sorted(line.split()[0] for line in out) and len(out) >= 6
    assert any(line.startswith("wind_ndo_mc ") for line in out)
    from mppi_guidance_ros.core.campaign import load_campaign

    assert load_campaign("wind_ndo_mc").name == "wind_ndo_mc"


def test_shipped_campaign_files_validate():
    d = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "campaigns")
    names = sorted(f for f in os.listdir(d) if f.endswith(".yaml"))
    assert len(names) >= 4
    from mppi_guidance_ros.core.campaign import load_campaign

    for n in names:
        spec = load_campaign(os.path.join(d, n))
        assert spec.flights == (200 if n.startswith("missions") else 1000) and spec.baseline in [r.name for r in spec.runs]


# -- CUDA ------------------------------------------------------------------------------------------
@needs_cuda
@pytest.mark.parametrize("saturated, prefixes", [(False, 0), (True, 0), (True, 3)])
def test_batched_kernel_step_equals_the_single_flight_kernel_bit_for_bit(saturated, prefixes):
    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.core.campaign.batched_cuda import CudaBatchedMPPI
    from mppi_guidance_ros.core.mppi import MPPI
    from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel
    from mppi_guidance_ros.core.path import TargetState
    from mppi_guidance_ros.core.campaign.spec import mppi_config

    scn = load_scenario("trapezoid_pursuit", preset="paper")
    run = scn.run("mppi_lambda_1000")
    cfgs = [mppi_config(run.mppi, {"lambda": lam, "noise_sigma": sg, "samples": k})
            for lam, sg, k in ((1000.0, 10.0, 4096), (100.0, 6.0, 3000), (5000.0, 14.0, 4096))]
    cfgs = [dataclasses.replace(c, saturated_samples=saturated, saturated_prefixes=prefixes) for c in cfgs]
    seeds = [11, 12, 13]
    states = np.array([[12.0, 0.3, 0.05], [26.0, 12.0, 1.1], [25.0, 20.5, 3.1]])
    targets = [TargetState(0, 16.0), TargetState(1, 16.0), TargetState(2, 4.0)]
    wind = np.array([[0.5, -0.3], [0.0, 0.0], [-2.0, 1.0]])
    b = CudaBatchedMPPI(cfgs, seeds, run.cost, scn.path, scn.airspeed, scn.look_ahead)
    singles = []
    for c, s in zip(cfgs, seeds):
        m = MPPI(c, run.cost, scn.path, scn.airspeed, scn.look_ahead, device="cuda", seed=s, backend="kernel")
        m._kernel = FusedMPPIKernel(m, group=1, block=128)
        m._kernel.reset()
        singles.append(m)
    for step in range(4):
        idx = np.array([0, 1, 2]) if step < 2 else np.array([0, 2])   # flight 1 "completed"
        st = states[idx] + 0.1 * step
        acc, ess = b.command(idx, st, np.array([targets[i].seg for i in idx]),
                             np.array([targets[i].s for i in idx]), wind[idx], first=step == 0)
        for j, f in enumerate(idx):
            r = singles[f].command(tuple(st[j]), targets[f], tuple(wind[f]))
            assert acc[j] == r.accel and ess[j] == np.float64(np.float32(r.ess)), (step, f)
    np.testing.assert_array_equal(b.U[0], singles[0]._kernel.u)


@needs_cuda
def test_batched_kernel_update_forms_and_term_mask_agree():
    """du kept in shared memory vs the noise regenerated for the update, and a kernel compiled with the
    cost's terms only (specialize): the same noise, so the same sequences up to float32 rounding of
    the update's sums; the term mask changes nothing the cost has on."""
    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.core.campaign.batched_cuda import CudaBatchedMPPI
    from mppi_guidance_ros.core.campaign.spec import mppi_config

    scn = load_scenario("trapezoid_pursuit", preset="paper")
    run = scn.run("mppi_lambda_1000")
    cfgs = [mppi_config(run.mppi, {"lambda": lam, "samples": k}) for lam, k in ((1000.0, 4096), (100.0, 3000))]
    st = np.array([[26.0, 12.0, 1.1], [12.0, 0.3, 0.05]])
    seg, s, w = np.array([1, 0]), np.array([16.0, 16.0]), np.array([[0.0, 0.0], [0.5, -0.3]])
    out = {}
    for name, kw in (("kept", dict(keep=True, specialize=False)), ("regen", dict(keep=False, specialize=False)),
                     ("mask", dict(keep=True, specialize=True))):
        b = CudaBatchedMPPI(cfgs, [5, 6], run.cost, scn.path, scn.airspeed, scn.look_ahead, block=128, **kw)
        assert b.keep == kw["keep"]
        for step in range(3):
            b.command(np.arange(2), st + 0.1 * step, seg, s, w, first=step == 0)
        out[name] = b.U
    assert "MPPI_TERMS=8" in " ".join(b.defines)  # eq. 12: the pursuit term alone
    sigma = cfgs[0].noise_sigma
    np.testing.assert_allclose(out["regen"], out["kept"], rtol=0, atol=2e-3 * sigma)
    np.testing.assert_allclose(out["mask"], out["kept"], rtol=0, atol=2e-3 * sigma)
    assert np.abs(out["kept"]).max() > 0.1  # the sequences moved


@needs_cuda
def test_gpu_campaign_flights_equal_sequential_gpu_runs(monkeypatch):
    monkeypatch.setenv("MPPI_CUDA_GROUP", "1")   # the batched kernel's layout: one thread per sample
    monkeypatch.setenv("MPPI_CUDA_BLOCK", "128")
    wc = dict(WIND_CAMPAIGN, duration=2.0, preset="paper")
    wc["vary"] = dict(wc["vary"], mppi={"lambda": {"log_uniform": [0.1, 1.0]}})
    spec = parse_campaign(wc)
    res = run_campaign(spec, device="cuda")
    worst = 0.0
    for r in res["rows"]:
        c = flight_case(spec, r["variation"], r["run"], r["point"])
        ref = run_closed_loop(c.scenario, c.run, device="cuda", seed=c.seed, backend="kernel", keep_predictions=0)
        for m in METRICS:
            # the same kernel arithmetic; the host loops differ by float64 rounding only, which can
            # flip a float32 rounding of an input now and then (lambda < 1 amplifies it)
            assert r[m] == pytest.approx(getattr(ref, m), rel=1e-3, abs=1e-6), (r["flight"], m)
            worst = max(worst, abs(r[m] - getattr(ref, m)) / max(abs(getattr(ref, m)), 1e-12))
    print(f"GPU campaign vs sequential GPU runs: max relative difference {worst:.3g}")


@needs_cuda
def test_gpu_campaign_agrees_with_the_cpu_campaign_statistically():
    spec = parse_campaign(dict(LINE_CAMPAIGN, flights=8, duration=6.0))
    cpu = {r["flight"]: r for r in run_campaign(spec)["rows"]}
    gpu = run_campaign(spec, device="cuda")["rows"]
    for r in gpu:
        if r["controller"] == "pursuit":   # no GPU work: the CPU code itself
            assert r["cost_sum"] == cpu[r["flight"]]["cost_sum"]
    for pt in (0, 1):  # other noise stream (Philox vs NumPy), float32: the same flight quality
        g = np.median([r["cost_sum"] for r in gpu if r["controller"] == "mppi" and r["point"] == pt])
        c = np.median([r["cost_sum"] for r in cpu.values() if r["controller"] == "mppi" and r["point"] == pt])
        assert g == pytest.approx(c, rel=0.25), (pt, g, c)
