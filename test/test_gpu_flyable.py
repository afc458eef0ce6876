"""The fused CUDA kernel's flyable-command settings against the float64 array path: the rollouts' roll model
(``mppi.roll_*``), the command-rate term, smoothed sampling (``mppi.noise_correlation``) and the plan's
Savitzky-Golay smoothing (``mppi.savgol_*``; its own tests are in test_smoothing.py), and the layout the kernel
flies them in (the roll model: one thread per sample, whatever the sizes would pick; the rate term and smoothed
sampling: either layout).

The CUDA tests skip with the reason from ``cuda_status()`` where CuPy or a CUDA device is absent (CI); the
arithmetic of the rollout is also checked on the host, compiled as plain C++ (test_kernel_package.py).
Tolerances as test_gpu_backend.py's: the kernel is float32, the reference float64.
"""

import math
import zlib

import numpy as np
import pytest

from mppi_guidance_ros.core import philox
from mppi_guidance_ros.core.array_engine import correlate
from mppi_guidance_ros.core.backend import cuda_status
from mppi_guidance_ros.core.fused_params import default_group
from mppi_guidance_ros.core.mppi import saturated_columns
from test_gpu_backend import TRAP, _assert_costs_close, _config, _f32, _pair, _target   # (the kernel tests' helpers)

CUDA_OK, CUDA_REASON = cuda_status()
pytestmark = pytest.mark.skipif(not CUDA_OK, reason=f"CUDA backend unavailable: {CUDA_REASON}")

SCENES = {"corner": (TRAP, (12.0, 0.3, 0.05)), "final": (TRAP, (10.0, 20.5, math.pi - 0.05))}
ROLL_MODELS = {"lag": dict(roll_time_constant=0.5),
               "lag_rate_bank": dict(roll_time_constant=0.4, roll_rate_max_deg=60.0, roll_max_deg=45.0),
               "rate": dict(roll_rate_max_deg=30.0)}
WIND = (1.0, -0.5)


@pytest.mark.parametrize("group", [1, 8])
@pytest.mark.parametrize("model", sorted(ROLL_MODELS))
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_kernel_rollouts_with_the_roll_model_equal_numpy(scene, model, group):
    """The commands flown through the roll model from the flown acceleration a0 (the bank angle in the
    inputs); asked for 8 lanes per sample the kernel flies one thread per sample (the model is a recurrence)."""
    path, state = SCENES[scene]
    cfg = _config(**ROLL_MODELS[model])
    ref, ker = _pair("wind_track", path, cfg, group=group)
    assert ker._kernel.group == 1
    rng = np.random.default_rng(zlib.crc32(f"roll/{scene}/{model}".encode()))
    target = _target(path, state)
    u = _f32(rng.normal(0.0, 5.0, cfg.horizon))
    noise = _f32(rng.normal(0.0, cfg.noise_sigma, (cfg.horizon, cfg.samples)))
    for a0 in (0.0, 12.5, -30.0):
        S_ref, du = ref.rollout_costs(state, target, WIND, u, noise, a0)
        S, u_new, _ = ker._kernel.iterate(state, target, WIND, u, noise, a0)
        _assert_costs_close(S, S_ref)
        u_ref, _ = ref.update_sequence(u, du, np.asarray(S, dtype=np.float64))
        np.testing.assert_allclose(u_new, u_ref, rtol=0, atol=2e-4 * cfg.noise_sigma)
    ideal, _ = _pair("wind_track", path, _config())
    assert np.median(np.abs(ideal.rollout_costs(state, target, WIND, u, noise)[0] - S_ref) / np.abs(S_ref)) > 1e-3


@pytest.mark.parametrize("layout", ["one thread, roll model", "8 lanes"])
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_kernel_command_rate_term_from_the_last_command_equals_numpy(scene, layout):
    """The rate term from the command given last, in both layouts: one thread per sample (with the roll model)
    and 8 lanes per sample (each lane's previous command from the lane before or the previous chunk)."""
    path, state = SCENES[scene]
    lanes = 8 if layout == "8 lanes" else 1
    cfg = _config(roll_time_constant=0.3 if lanes == 1 else 0.0)
    ref, ker = _pair({"cost": "wind_track", "command_rate": 0.05}, path, cfg, group=lanes)
    assert ker._kernel.group == lanes
    rng = np.random.default_rng(zlib.crc32(f"rate/{scene}".encode()))
    target = _target(path, state)
    u = _f32(rng.normal(0.0, 5.0, cfg.horizon))
    noise = _f32(rng.normal(0.0, cfg.noise_sigma, (cfg.horizon, cfg.samples)))
    costs = []
    for last in (0.0, 17.0):
        ref.last_command = ker.last_command = last
        S_ref, _ = ref.rollout_costs(state, target, WIND, u, noise, 3.0)
        _assert_costs_close(ker._kernel.rollout_costs(state, target, WIND, u, noise, 3.0), S_ref)
        costs.append(S_ref)
    assert np.median(np.abs(costs[1] - costs[0]) / np.abs(costs[0])) > 1e-4


@pytest.mark.parametrize("variant", [{}, {"noise": "regen"}, {"noise": "kept"}, {"noise": "stored"}, {"group": 8}])
@pytest.mark.parametrize("corr", [0.6, 0.95])
def test_kernel_smoothed_sampling_equals_numpy_on_its_own_noise(corr, variant):
    """The kernel's Philox noise smoothed along time as the array path's (array_engine.correlate), the
    saturated columns not; the update pass regenerates, keeps or stores it (one thread per sample), or the 8
    lanes of a sample smooth it as a scan over their chunk of time steps; two warm-up iterations and a second
    control step."""
    path, state = SCENES["corner"]
    cfg = _config(noise_correlation=corr, saturated_samples=True, saturated_prefixes=1, warmup_iterations=2,
                  samples=3000)
    ref, ker = _pair("wind_track", path, cfg, seed=5, **variant)
    k = ker._kernel
    target = _target(path, state)
    u_ref = np.zeros(cfg.horizon)
    it = 0
    for step in range(2):
        iters = 2 if step == 0 else 1
        for j in range(iters):
            nz = k.sample_noise(j).get().astype(np.float64)
            want = correlate(philox.noise_np(5, it + j, cfg.samples, cfg.horizon, cfg.noise_sigma), corr)
            want[:, :cfg.n_saturated] = saturated_columns(cfg)
            np.testing.assert_allclose(nz, want, rtol=1e-4, atol=1e-4)
            S_ref, du = ref.rollout_costs(state, target, WIND, u_ref, nz)
            u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
        it += iters
        res = ker.command(state, target, WIND)
        np.testing.assert_allclose(res.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0,
                                   atol=2e-3 * cfg.noise_sigma)
        u_ref = np.r_[res.control_sequence[1:], res.control_sequence[-1]]   # follow the kernel
    lanes = default_group(cfg.samples, cfg.horizon)   # (16 here: the lanes' scan is flown)
    assert k.group == (1 if variant.get("noise") in ("kept", "stored") else variant.get("group", lanes)) and lanes > 1


def test_the_layout_follows_the_settings_at_run_time():
    """A kernel sized for 8 lanes per sample runs one thread per sample while the roll model is on, and its
    lanes again once it is off; each step equals the array path's on the kernel's own noise."""
    path, state = SCENES["corner"]
    cfg = _config(samples=1024, horizon=40)
    ref, ker = _pair("wind_track", path, cfg, seed=2)
    k = ker._kernel
    target = _target(path, state)
    groups = []
    u_ref = np.zeros(cfg.horizon)
    for step, roll in enumerate((0.0, 0.5, 0.5, 0.0)):
        c = _config(samples=1024, horizon=40, roll_time_constant=roll)
        ker.update_config(c)
        ref.update_config(c)
        nz = k.sample_noise(0).get().astype(np.float64)
        a0 = ker.flown
        S_ref, du = ref.rollout_costs(state, target, WIND, u_ref, nz, a0)
        u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
        res = ker.command(state, target, WIND)
        groups.append(k.group)
        np.testing.assert_allclose(res.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0,
                                   atol=2e-3 * cfg.noise_sigma)
        u_ref = np.r_[res.control_sequence[1:], res.control_sequence[-1]]
    assert groups[1:3] == [1, 1] and groups[0] == groups[3] > 1


def test_the_vehicle_preset_flies_in_closed_loop_on_the_kernel_as_on_the_jit():
    """config/vehicle.yaml's controller (the roll model, smoothed sampling, the plan's smoothing) on the realistic
    vehicle, the trapezoid in strong wind (fast preset): the kernel completes as the jit does, as close to the
    path (float32 against float64 over a whole flight: within 25 %), and its command as smooth."""
    from dataclasses import replace  # noqa: PLC0415

    from mppi_guidance_ros.core import mppi_jit  # noqa: PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415
    from mppi_guidance_ros.core.vehicle import REALISTIC  # noqa: PLC0415

    if not mppi_jit.numba_status()[0]:
        pytest.skip("numba")
    scn = replace(load_scenario("trapezoid_strong_wind", preset="fast"), vehicle=REALISTIC, duration=25.0)
    run = next(r for r in scn.runs if r.name == "mppi_wind_track")
    run = replace(run, mppi=replace(run.mppi, roll_time_constant=0.5, roll_rate_max_deg=60.0, noise_correlation=0.8,
                                    savgol_window=9))
    out = {b: run_closed_loop(scn, run, device="cuda" if b == "kernel" else "cpu", backend=b, keep_predictions=0)
           for b in ("jit", "kernel")}
    assert out["kernel"].completed and out["jit"].completed
    assert out["kernel"].max_cross_track_error <= 1.25 * out["jit"].max_cross_track_error + 0.05
    assert out["kernel"].time_to_complete <= 1.05 * out["jit"].time_to_complete
    rate = {b: r.smoothness["rms_command_rate"] for b, r in out.items()}
    assert rate["kernel"] <= 1.25 * rate["jit"], rate
