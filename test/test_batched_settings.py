"""The CPU batched engine flies every MPPI setting: the shipped controller (``cost: robust``: the cost-to-go
term, the re-warm, the plan's margin, the saturated samples and prefixes) and the vehicle file's smoothing (the
roll model, smoothed sampling, the plan's filter, the command-rate term).

A batch's flight commands exactly what a single MPPI on the array backend with its seed commands, step after
step (one array engine, core/array_engine.py, and one set of per-step rules, core/mppi_steps.py), and a
campaign's flights equal ``run_closed_loop`` of the same case. On CUDA the same holds against the single-flight
kernel, random missions (a path per flight in one launch) included.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from mppi_guidance_ros.core import load_scenario
from mppi_guidance_ros.core.campaign import flight_case, parse_campaign, run_campaign
from mppi_guidance_ros.core.campaign.engine import CpuBatchedMPPI
from mppi_guidance_ros.core.campaign.planner import run_solvers
from mppi_guidance_ros.core.campaign.spec import batched_refusal
from mppi_guidance_ros.core.mppi import MPPI
from mppi_guidance_ros.core.mppi_steps import GridMemo
from mppi_guidance_ros.core.path import TargetState
from mppi_guidance_ros.core.runner import run_closed_loop
from mppi_guidance_ros.core.scenario import scenario_dir

SMOOTH = dict(roll_time_constant=0.5, roll_rate_max_deg=60.0, noise_correlation=0.9, savgol_window=9,
              savgol_order=2)


def _robust():
    scn = load_scenario("trapezoid_strong_wind", preset="fast")
    return scn, scn.run("mppi_robust")


def _pair(run_mppi, cost, scn, seeds=(4, 9), lams=None):
    cfgs = [run_mppi if lams is None else dataclasses.replace(run_mppi, lambda_=lam) for lam in (lams or seeds)]
    b = CpuBatchedMPPI(cfgs, list(seeds), cost, scn.path, scn.airspeed, scn.look_ahead)
    singles = [MPPI(c, cost, scn.path, scn.airspeed, scn.look_ahead, device="cpu", seed=sd, backend="array")
               for c, sd in zip(cfgs, seeds)]
    return b, singles


def _fly_both(b, singles, winds, steps=6, a0=None):
    """Both flights of ``b`` and the single controllers from the same states, step after step; returns the
    batch's commands (steps, 2)."""
    states = np.array([[3.0, 1.0, 0.3], [28.0, 18.0, 1.2]])
    targets = [TargetState(0, 8.0), TargetState(1, 20.0)]
    out = []
    for step in range(steps):
        st = states + 0.1 * step
        wind = winds(step)
        a = None if a0 is None else np.array([a0(step, f) for f in (0, 1)])
        acc, ess = b.command(np.array([0, 1]), st, np.array([t.seg for t in targets]),
                             np.array([t.s for t in targets]), wind, a0=a)
        for f in (0, 1):
            s = tuple(st[f]) if a is None else (*st[f], a[f])
            r = singles[f].command(s, targets[f], tuple(wind[f]))
            assert (acc[f], ess[f]) == (r.accel, r.ess), (step, f, acc[f], r.accel)
            assert np.array_equal(b.U[f], singles[f].sequence()), (step, f)
        out.append(acc)
    return np.array(out)


def test_the_shipped_controller_in_a_batch_is_the_single_controller_bit_for_bit():
    """``cost: robust`` with its grid (each flight its own, for its own wind estimate), the re-warm when one
    flight's estimate jumps (only that flight runs the warm-up again) and the plan's margin."""
    scn, run = _robust()
    cfg = dataclasses.replace(run.mppi, samples=96)
    assert run.cost.cost_to_go and cfg.rewarm_wind > 0 and cfg.plan_margin > 0 and cfg.n_saturated
    b, singles = _pair(cfg, run.cost, scn)

    def winds(step):   # flight 1's estimate jumps by 3 m/s at step 3: a re-warm for it alone
        return np.array([[0.0, 6.0], [-5.0, 0.0 if step < 3 else 3.0]])

    _fly_both(b, singles, winds, steps=30)   # (the grids are handed out cost_to_go.delay = 1 s after the request)
    assert list(b.steps.rewarms) == [singles[0].rewarms, singles[1].rewarms] == [0, 1]
    grids = [p.grid for p in b.steps.providers]
    assert all(g is not None for g in grids) and grids[0].wind != grids[1].wind


def test_the_vehicle_files_smoothing_in_a_batch_is_the_single_controller_bit_for_bit():
    """The roll model from the accelerations the vehicles fly (given, as the simulator's), correlated noise,
    the plan's filter with each flight's own history, and the command-rate term from each flight's last command."""
    scn, run = _robust()
    cfg = dataclasses.replace(run.mppi, samples=96, **SMOOTH)
    cost = dataclasses.replace(run.cost, cost_to_go=0.0, command_rate=0.02)
    b, singles = _pair(cfg, cost, scn)
    acc = _fly_both(b, singles, lambda step: np.array([[0.0, 6.0], [-5.0, 1.0]]),
                    a0=lambda step, f: (-1.0) ** f * 2.0 * step)
    assert np.abs(np.diff(acc, axis=0)).max() > 0   # (it flies)


def test_a_flight_started_again_forgets_its_steps_alone():
    scn, run = _robust()
    cfg = dataclasses.replace(run.mppi, samples=64, **SMOOTH)
    b, _ = _pair(cfg, dataclasses.replace(run.cost, cost_to_go=0.0), scn)
    st = np.array([[3.0, 1.0, 0.3], [28.0, 18.0, 1.2]])
    for _ in range(3):
        b.command(np.array([0, 1]), st, np.array([0, 1]), np.array([8.0, 20.0]), np.zeros((2, 2)))
    b.command(np.array([1]), st[1:], np.array([1]), np.array([20.0]), np.zeros((1, 2)), first=True)
    assert list(b.steps.steps) == [3, 1]
    assert b.steps.smoothers[0].history.any() and b.steps.last[1] == b.steps.smoothers[1].history[-1]
    assert np.count_nonzero(b.steps.smoothers[1].history) == 1


def test_grids_of_the_same_path_and_wind_are_computed_once():
    scn, run = _robust()
    memo = GridMemo(4)
    st = run.cost.cost_to_go_settings
    g1 = memo(scn.path.waypoints, (0.0, 3.0), scn.airspeed, run.mppi.a_max, scn.look_ahead, st)
    g2 = memo(scn.path.waypoints, (0.0, 3.0), scn.airspeed, run.mppi.a_max, scn.look_ahead, st)
    g3 = memo(scn.path.waypoints, (0.0, 3.5), scn.airspeed, run.mppi.a_max, scn.look_ahead, st)
    assert (memo.hits, memo.misses) == (1, 2)
    assert g1 is not g2 and g1.J is g2.J and g3.J is not g1.J


def test_a_campaign_of_the_shipped_controller_flies_on_the_cpu_batched_engine_and_equals_run_closed_loop():
    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "preset": "fast", "flights": 2, "master_seed": 3,
                           "duration": 2.0, "runs": ["mppi_robust", "mppi_paper_cost"], "baseline": "mppi_paper_cost",
                           "vary": {"initial_state": {"heading_deg": [-30, 30]}, "mppi": {"samples": 96}}})
    run = spec.runs[0]
    assert batched_refusal(run, "batched_cpu") is None and batched_refusal(run, "batched_cuda") is None
    assert run_solvers(spec, "auto", "cpu")[0] == {"mppi_robust": "cpu", "mppi_paper_cost": "cpu"}
    rows = run_campaign(spec, solver="cpu")["rows"]
    assert len(rows) == 4
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"], r["point"])
        ref = run_closed_loop(c.scenario, c.run, seed=c.seed, keep_predictions=0, backend="array")
        assert r["completed"] == ref.completed
        for m in ("cost_sum", "max_cross_track_error", "mean_cross_track_error", "max_abs_accel"):
            assert r[m] == pytest.approx(getattr(ref, m), rel=1e-9, abs=1e-9), (r["run"], m)


# -- CUDA: the batched kernel flies them too ---------------------------------------------------------------
def _cuda_ok():
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    return cuda_status()


needs_cuda = pytest.mark.skipif(not _cuda_ok()[0], reason=f"CUDA backend unavailable: {_cuda_ok()[1]}")


def _kernel_pair(cfg, cost, scn, seeds):
    from mppi_guidance_ros.core.campaign.batched_cuda import CudaBatchedMPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel  # noqa: PLC0415

    b = CudaBatchedMPPI([cfg] * len(seeds), list(seeds), cost, scn.path, scn.airspeed, scn.look_ahead)
    singles = []
    for sd in seeds:
        m = MPPI(cfg, cost, scn.path, scn.airspeed, scn.look_ahead, device="cuda", seed=sd, backend="kernel")
        # the batched kernel's layout (one thread per sample), and its filter of the plan: on the host, float64
        m._kernel = FusedMPPIKernel(m, group=1, block=128, smoothing="host")
        m._kernel.reset()
        singles.append(m)
    return b, singles


def _fly_kernels(b, singles, winds, steps, a0=None):
    states = np.array([[3.0, 1.0, 0.3], [28.0, 18.0, 1.2], [12.0, 0.5, 0.0]])
    targets = [TargetState(0, 8.0), TargetState(1, 20.0), TargetState(0, 16.0)]
    n = len(singles)
    for step in range(steps):
        idx = np.arange(n) if step < steps // 2 else np.arange(0, n, 2)   # flight 1 "completed" half-way
        st = states[idx] + 0.1 * step
        wind = winds(step)[idx]
        a = None if a0 is None else np.array([a0(step, f) for f in idx])
        acc, ess = b.command(idx, st, np.array([targets[f].seg for f in idx]), np.array([targets[f].s for f in idx]),
                             wind, a0=a)
        for j, f in enumerate(idx):
            s = tuple(st[j]) if a is None else (*st[j], a[j])
            r = singles[f].command(s, targets[f], tuple(wind[j]))
            assert acc[j] == r.accel and ess[j] == np.float64(np.float32(r.ess)), (step, f, acc[j], r.accel)


@needs_cuda
def test_the_shipped_controller_in_a_kernel_batch_is_the_single_flight_kernel_bit_for_bit():
    """The cost-to-go term with each flight's own grid (handed out after the 1-s delay), the re-warm of one flight
    alone (its own launches) and the plan's margin, on the batched kernel: each flight commands what the
    single-flight kernel (one thread per sample) commands, bit for bit."""
    scn, run = _robust()
    cfg = dataclasses.replace(run.mppi, samples=1024)
    b, singles = _kernel_pair(cfg, run.cost, scn, (4, 9, 13))

    def winds(step):
        return np.array([[0.0, 6.0], [-5.0, 0.0 if step < 3 else 3.0], [2.0, -4.0]])

    _fly_kernels(b, singles, winds, steps=30)
    assert [int(r) for r in b.steps.rewarms] == [m.rewarms for m in singles] and b.steps.rewarms[1] == 1
    # flights 0 and 2 flew every step: their grids came (and were flown) at 1.25 s; flight 1 left at 0.75 s
    assert b.steps.providers[0].grid is not None and b.steps.providers[2].grid is not None
    assert b.steps.providers[1].grid is None and b.steps.memo.misses >= 3


@needs_cuda
def test_the_vehicle_files_smoothing_in_a_kernel_batch_is_the_single_flight_kernel_bit_for_bit():
    scn, run = _robust()
    cfg = dataclasses.replace(run.mppi, samples=1024, **SMOOTH)
    cost = dataclasses.replace(run.cost, cost_to_go=0.0, command_rate=0.02)
    b, singles = _kernel_pair(cfg, cost, scn, (4, 9, 13))
    _fly_kernels(b, singles, lambda step: np.array([[0.0, 6.0], [-5.0, 1.0], [1.0, 1.0]]), steps=8,
                 a0=lambda step, f: (-1.0) ** f * 2.0 * step)


@needs_cuda
def test_a_gpu_campaign_of_the_shipped_controller_equals_sequential_gpu_runs(monkeypatch):
    monkeypatch.setenv("MPPI_CUDA_GROUP", "1")   # the batched kernel's layout: one thread per sample
    monkeypatch.setenv("MPPI_CUDA_BLOCK", "128")
    spec = parse_campaign({"scenario": "trapezoid_strong_wind", "preset": "fast", "flights": 3, "master_seed": 3,
                           "duration": 3.0, "runs": ["mppi_robust", "mppi_paper_cost"],
                           "baseline": "mppi_paper_cost", "vary": {"initial_state": {"heading_deg": [-30, 30]}}})
    assert run_solvers(spec, "auto", "cuda")[0] == {"mppi_robust": "cuda", "mppi_paper_cost": "cuda"}
    rows = run_campaign(spec, device="cuda")["rows"]
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"], r["point"])
        ref = run_closed_loop(c.scenario, c.run, device="cuda", seed=c.seed, backend="kernel", keep_predictions=0)
        assert r["completed"] == ref.completed
        for m in ("cost_sum", "max_cross_track_error", "mean_cross_track_error", "max_abs_accel"):
            assert r[m] == pytest.approx(getattr(ref, m), rel=1e-3, abs=1e-6), (r["run"], m)


@needs_cuda
def test_a_gpu_campaign_of_random_missions_flies_each_flight_on_its_own_path_as_alone(monkeypatch):
    """One launch over flights of different paths (2 to 13 legs: each flight reads its own geometry), winds and
    durations: each flight as the single-flight kernel flies it alone."""
    monkeypatch.setenv("MPPI_CUDA_GROUP", "1")
    monkeypatch.setenv("MPPI_CUDA_BLOCK", "128")
    spec = parse_campaign({"scenario": os.path.join(scenario_dir(), "missions_base.yaml"), "preset": "fast", "flights": 4,
                           "master_seed": 11, "duration": 12.0, "runs": ["mppi_shipped"],
                           "vary": {"mppi": {"samples": 256}},
                           "paths": {"random": {"path_length": [40.0, 200.0], "wind_ratio": [0.2, 0.9],
                                                "models": ["constant", "sinusoid", "gust"], "time_factor": 1.0,
                                                "time_margin": 0.0}}})
    assert run_solvers(spec, "auto", "cuda")[0] == {"mppi_shipped": "cuda"}
    rows = run_campaign(spec, device="cuda")["rows"]
    assert len({r["n_legs"] for r in rows}) >= 3
    for r in rows:
        c = flight_case(spec, r["variation"], r["run"], r["point"])
        ref = run_closed_loop(c.scenario, c.run, device="cuda", seed=c.seed, backend="kernel", keep_predictions=0)
        assert r["completed"] == ref.completed, r["flight"]
        for m in ("cost_sum", "max_cross_track_error", "mean_cross_track_error", "max_abs_accel"):
            assert r[m] == pytest.approx(getattr(ref, m), rel=1e-3, abs=1e-6), (r["flight"], m)
