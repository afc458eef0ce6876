"""GPU MPPI backends (docs/PERFORMANCE.md, "GPU MPPI"): the fused CUDA kernel and the CuPy array backend against NumPy.

The CUDA tests skip with the reason from ``cuda_status()`` where CuPy or a CUDA device is
absent (CI). The device-selection tests at the top run everywhere.

Tolerances: the kernel is float32, the reference float64. Rollout costs agree to ~1e-7
relative (median; up to ~1e-5 for LOS-based costs next to the final waypoint, where the
target is close to the UAV); the virtual-target rule has comparisons and a square root,
so a float32/float64 near-tie can flip a segment switch on a rare sample: the cost
comparison allows at most 0.2 % of samples outside 5e-5 relative, and the update
comparisons feed both sides the same costs where the update alone is tested. Every
comparison runs for both kernel layouts (one thread per sample, G lanes per sample).
"""

import math
import zlib

import numpy as np
import pytest

from mppi_guidance_ros.core import backend
from mppi_guidance_ros.core.backend import DeviceError, cuda_status, resolve_device
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.dynamics import rollout
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState, VirtualTarget, advance_target
from mppi_guidance_ros.core.terms import TERMS

CUDA_OK, CUDA_REASON = cuda_status()
needs_cuda = pytest.mark.skipif(not CUDA_OK, reason=f"CUDA backend unavailable: {CUDA_REASON}")

V, R_LA, GAIN = 10.0, 5.0, 2.0
TRAP = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
ZIG = Path([[0, 0], [6, 0], [9, 5], [14, 5], [16, 0], [24, 2], [27, 6]])
FAR = Path(TRAP.waypoints + np.array([1000.0, -2000.0]))
HAIRPIN = Path([[0.0, 0.0], [30.0, 0.0], [30.0, 3.0], [0.0, 3.0]])

COSTS = {
    "pursuit": {"cost": "pursuit"},
    "pursuit_terminal": {"cost": "pursuit", "terminal_weight": 5.0},
    # completion "hold" (the completing step's cost repeats): the G-lane layout hands it across lanes
    "pursuit_terminal_hold": {"cost": "pursuit", "terminal_weight": 5.0, "completion": "hold"},
    "complex": {"cost": "complex"},
    "heading_los_squared": {"cost": "weights", "path_distance": 0.5,
                            "heading_error": {"weight": 2.0, "reference": "los", "form": "squared"}},
    "heading_los_abs": {"cost": "weights", "pursuit_effort": 0.5,
                        "heading_error": {"weight": 1.0, "reference": "los", "form": "abs"}},
    "heading_path_squared": {"cost": "weights", "target_distance": 0.3,
                             "heading_error": {"weight": 1.0, "reference": "path", "form": "squared"}},
    "weights_all": {"cost": "weights", "path_distance": 1.0, "target_distance": 0.2, "pursuit_effort": 0.1,
                    "control_effort": 0.01, "terminal_weight": 2.0,
                    "heading_error": {"weight": 0.5, "reference": "path", "form": "abs"},
                    "keep_out": {"penalty": 500.0, "zones": [[10, 1, 2.0], [25, 12, 3.0], [8, 4, 1.5]]}},
}
# Every row of the cost-term table (core/terms.py) on its own, on this engine if it claims the row: a new
# term is tested here the moment it is added. (The cost-to-go term, which needs its grid, has its own tests.)
COSTS.update({"term_" + t.feature.replace(":", "_"): t.example for t in TERMS
              if "kernel" in t.engines and "value_grid" not in t.needs})
# (path, state): a corner ahead (segment switches), the end of the path ahead (completion
# inside the horizon), a zigzag of short segments (several switches), map coordinates far
# from the origin (float32 must not lose the geometry).
SCENES = {
    "corner": (TRAP, (12.0, 0.3, 0.05)),
    "final": (TRAP, (10.0, 20.5, math.pi - 0.05)),
    "zigzag": (ZIG, (1.0, 0.2, 0.0)),
    "far": (FAR, (1012.0, -1999.7, 0.05 + 2 * math.pi)),
    # a start off the path, 10.6 m from waypoint 1, heading for the first leg ahead of it: the target
    # waits on waypoint 1 until a rollout's circle meets the leg ahead of it
    "approach": (TRAP, (8.0, -7.0, 1.2)),
    # an out-and-back whose return leg runs 3 m beside the first: the vehicle 2.2 m off the first leg, 0.8 m
    # off the return leg, the target on the first leg; the nearest-leg terms see the first leg only
    "hairpin": (HAIRPIN, (10.0, 2.2, 0.0)),
}
# the scenes' targets where they are not the rule's from the nearest point of the path
SCENE_TARGETS = {SCENES["approach"][1]: TargetState(0, 0.0),   # the mission's start: still on waypoint 1
                 SCENES["hairpin"][1]: TargetState(0, 10.0 + math.sqrt(25.0 - 2.2 ** 2))}


# -- device selection (runs in CI too) ------------------------------------------------------------
def test_resolve_device_cuda_raises_device_error_without_cuda(monkeypatch):
    monkeypatch.setattr(backend, "cuda_status", lambda: (False, "no CUDA device (simulated)"))
    with pytest.raises(DeviceError, match="'cuda' requested but no CUDA device"):
        resolve_device("cuda")
    lines = []
    assert resolve_device("auto", log=lines.append) == "cpu"
    assert len(lines) == 1 and "cpu" in lines[0]
    assert resolve_device("cpu") == "cpu"
    with pytest.raises(DeviceError, match="unknown value"):
        resolve_device("gpu")


def test_resolve_device_matches_cuda_status():
    if CUDA_OK:
        assert resolve_device("cuda") == "cuda"
    else:
        with pytest.raises(DeviceError):
            resolve_device("cuda")


def test_kernel_backend_refuses_the_cpu_device():
    cfg = MPPIConfig(samples=64, horizon=8)
    with pytest.raises(DeviceError, match="needs device 'cuda'"):
        MPPI(cfg, cost_from_config("pursuit", V, R_LA, GAIN), TRAP, V, R_LA, device="cpu", backend="kernel")


# -- helpers --------------------------------------------------------------------------------------
def _config(**kw):
    base = dict(samples=2048, horizon=60, control_dt=0.02, lambda_=1000.0, noise_sigma=10.0, nu=1000.0,
                control_weight=0.01, a_max=30.0)
    base.update(kw)
    return MPPIConfig(**base)


def _pair(cost, path, cfg, seed=0, **kernel_kw):
    """Reference MPPI (NumPy, float64) and kernel MPPI with the same settings."""
    cm = cost_from_config(cost, V, R_LA, GAIN)
    ref = MPPI(cfg, cm, path, V, R_LA, device="cpu", seed=seed)
    ker = MPPI(cfg, cm, path, V, R_LA, device="cuda", seed=seed, backend="kernel")
    if kernel_kw:
        from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel

        ker._kernel = FusedMPPIKernel(ker, **kernel_kw)
        ker._kernel.reset()
    return ref, ker


def _f32(a):
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def _target(path, state):
    """The virtual target of a UAV at ``state`` that has been following the path: from the
    projection of the position onto the path, advanced by the rule (as in the truth loop)."""
    if state in SCENE_TARGETS:
        return SCENE_TARGETS[state]
    vt = VirtualTarget(path, R_LA)
    seg, s = path.locate(state[0], state[1], tol=1e-12)  # the nearest segment
    vt.state = TargetState(seg, s)
    return vt.update(state[0], state[1])


def _inputs(path, state, cfg, rng, u_scale=5.0):
    target = _target(path, state)
    u = _f32(rng.normal(0.0, u_scale, cfg.horizon))
    noise = _f32(rng.normal(0.0, cfg.noise_sigma, (cfg.horizon, cfg.samples)))
    return target, u, noise


def _coverage(path, state, target, wind, u, noise, cfg):
    """Fractions of the samples whose target switched segment, switched twice or more, and whose
    task completed inside the horizon (in the reference)."""
    v = np.clip(noise + u[:, None], -cfg.a_max, cfg.a_max)
    px, py, _ = rollout(state[0], state[1], state[2], v, wind[0], wind[1], V, cfg.control_dt)
    pa = path.arrays(np)
    seg = np.full(cfg.samples, target.seg)
    s = np.full(cfg.samples, target.s)
    done = np.zeros(cfg.samples, bool)
    m = path.n_segments
    for t in range(cfg.horizon):
        seg, s = advance_target(pa, px[t], py[t], seg, s, R_LA)
        fx, fy = path.waypoints[-1]
        done |= (seg == m - 1) & (s >= path.length[-1]) & ((px[t] - fx) ** 2 + (py[t] - fy) ** 2 <= R_LA ** 2)
    return float(np.mean(seg > target.seg)), float(np.mean(seg > target.seg + 1)), float(np.mean(done))


def _assert_costs_close(S_ker, S_ref, rtol=5e-5, max_outliers=0.002):
    S_ker = np.asarray(S_ker, dtype=np.float64)
    assert S_ker.shape == S_ref.shape
    assert np.all(np.isfinite(S_ker))
    scale = np.abs(S_ref) + 1e-3 * np.mean(np.abs(S_ref))
    rel = np.abs(S_ker - S_ref) / scale
    assert np.median(rel) < 1e-5, np.median(rel)
    assert np.mean(rel > rtol) <= max_outliers, (np.mean(rel > rtol), rel.max())


# -- the fused kernel against NumPy ---------------------------------------------------------------
@needs_cuda
@pytest.mark.parametrize("group", [1, 8, 32])
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("cost", sorted(COSTS))
def test_kernel_rollout_costs_and_update_match_numpy(cost, scene, group):
    """Both kernel layouts: one thread per sample (group 1) and G lanes per sample."""
    path, state = SCENES[scene]
    cfg = _config(control_weight=0.0 if cost == "complex" else 0.01)
    ref, ker = _pair(COSTS[cost], path, cfg, group=group)
    rng = np.random.default_rng(zlib.crc32(f"{cost}/{scene}".encode()))
    target, u, noise = _inputs(path, state, cfg, rng)
    wind = (1.0, -0.5)
    S_ref, du = ref.rollout_costs(state, target, wind, u, noise)
    S_ker = ker._kernel.rollout_costs(state, target, wind, u, noise)
    _assert_costs_close(S_ker, S_ref)
    # The update alone, on the same costs: float32 reduction vs float64.
    u_ref, w = ref.update_sequence(u, du, S_ref)
    u_ker = ker._kernel.update_sequence(u, noise, S_ref)
    np.testing.assert_allclose(u_ker, u_ref, rtol=0, atol=2e-4 * cfg.noise_sigma)
    # The fused iteration (its own float32 costs): same update as NumPy given those costs.
    S_f, u_f, (mn, mean, ess) = ker._kernel.iterate(state, target, wind, u, noise)
    S_f = np.asarray(S_f, dtype=np.float64)
    u_ref_f, w_f = ref.update_sequence(u, du, S_f)
    np.testing.assert_allclose(u_f, u_ref_f, rtol=0, atol=2e-4 * cfg.noise_sigma)
    assert math.isclose(mn, S_f.min(), rel_tol=1e-6)
    assert math.isclose(mean, S_f.mean(), rel_tol=1e-4)
    assert math.isclose(ess, 1.0 / np.sum(w_f ** 2), rel_tol=1e-3)


@needs_cuda
@pytest.mark.parametrize("variant", [{"group": 1}, {"group": 8}, {"group": 32}, {"noise": "stored"},
                                     {"noise": "kept"}])
def test_kernel_plan_margin_matches_numpy(variant):
    """mppi.plan_margin 0.25 with a plan partly beyond a_max: the samples clip to a_plan (the update),
    the kinematics to a_max; the saturated columns are +-2 a_plan in the kernel's stream; a whole step
    equals NumPy's on that stream, and its command and flown sequence are within a_max."""
    from mppi_guidance_ros.core.mppi import saturated_columns

    path, state = SCENES["corner"]
    cfg = _config(plan_margin=0.25)
    ref, ker = _pair("wind_track", path, cfg, **({"group": variant["group"]} if "group" in variant else {}))
    rng = np.random.default_rng(zlib.crc32(b"margin"))
    target, _, noise = _inputs(path, state, cfg, rng)
    u = _f32(np.clip(rng.normal(0.0, 30.0, cfg.horizon), -cfg.a_plan, cfg.a_plan))
    assert np.any(np.abs(u) > cfg.a_max)
    wind = (1.0, -0.5)
    S_ref, du = ref.rollout_costs(state, target, wind, u, noise)
    _assert_costs_close(ker._kernel.rollout_costs(state, target, wind, u, noise), S_ref)
    u_ref, _ = ref.update_sequence(u, du, S_ref)
    np.testing.assert_allclose(ker._kernel.update_sequence(u, noise, S_ref), u_ref, rtol=0, atol=2e-4 * cfg.noise_sigma)
    sat = _config(plan_margin=0.25, samples=3000, horizon=20, saturated_samples=True, saturated_prefixes=3,
                  warmup_iterations=2, lambda_=10.0)
    ref, ker = _pair("wind_track", path, sat, seed=5, **variant)
    nz = [ker._kernel.sample_noise(j).get().astype(np.float64) for j in range(2)]
    np.testing.assert_array_equal(nz[0][:, :sat.n_saturated], saturated_columns(sat))
    assert nz[0][0, 0] == 2 * sat.a_plan
    u0 = u[:20].copy()
    ker._kernel._U.set(u0.astype(np.float32))   # (a synchronous copy from pageable memory)
    u_ref = u0
    for z in nz:
        S_ref, du = ref.rollout_costs(state, target, wind, u_ref, z)
        u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
    res = ker.command(state, target, wind)
    np.testing.assert_allclose(res.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0, atol=2e-3 * cfg.noise_sigma)
    assert abs(res.accel) <= 30.0


@pytest.mark.parametrize("scene", ["corner", "final", "zigzag", "far", "approach", "hairpin"])
def test_test_scenes_exercise_segment_switches_and_completion(scene):
    """The scenes above cover what they claim (NumPy only: runs in CI too)."""
    path, state = SCENES[scene]
    cfg = _config()
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(7))
    switched, twice, completed = _coverage(path, state, target, (1.0, -0.5), u, noise, cfg)
    if scene in ("corner", "far"):
        assert switched > 0.3
    if scene == "zigzag":
        assert switched > 0.5 and twice > 0.05
    if scene == "final":
        assert target.seg == path.n_segments - 1 and completed > 0.3
    if scene == "hairpin":    # the rollouts beside the return leg, their targets on the first leg
        assert (target.seg, switched) == (0, 0.0)
    if scene == "approach":   # targets taken along from the first leg ahead of waypoint 1
        assert (target.seg, target.s) == (0, 0.0) and _approach_taken(path, state, target, u, noise, cfg) > 0.3


def _approach_taken(path, state, target, u, noise, cfg, wind=(1.0, -0.5)):
    """The fraction of samples whose target left waypoint 1 though they never came within R_la of it."""
    v = np.clip(noise + u[:, None], -cfg.a_max, cfg.a_max)
    px, py, _ = rollout(state[0], state[1], state[2], v, wind[0], wind[1], V, cfg.control_dt)
    pa = path.arrays(np)
    seg, s = np.full(cfg.samples, target.seg), np.full(cfg.samples, target.s)
    for t in range(cfg.horizon):
        seg, s = advance_target(pa, px[t], py[t], seg, s, R_LA)
    near = np.min(np.hypot(px - path.waypoints[0][0], py - path.waypoints[0][1]), axis=0) <= R_LA
    return float(np.mean(((seg > 0) | (s > 0)) & ~near))


@needs_cuda
@pytest.mark.parametrize("group", [1, 4, 32])
def test_kernel_on_cupy_inputs_returns_cupy(group):
    import cupy as cp

    path, state = SCENES["corner"]
    cfg = _config(samples=500, horizon=13)  # sizes that are not multiples of the block, of 4 or of G
    ref, ker = _pair("pursuit", path, cfg, group=group)
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(3))
    S = ker._kernel.rollout_costs(state, target, (0.0, 0.0), cp.asarray(u), cp.asarray(noise))
    assert isinstance(S, cp.ndarray) and S.shape == (cfg.samples,)
    S_ref, _ = ref.rollout_costs(state, target, (0.0, 0.0), u, noise)
    _assert_costs_close(S.get(), S_ref)


@needs_cuda
@pytest.mark.parametrize("variant", [{}, {"graph": False}, {"zero_copy": "none"}, {"zero_copy": "all"},
                                     {"graph": False, "zero_copy": "none"},
                                     {"noise": "stored"}, {"block": 256, "group": 1},
                                     {"fast_math": True}, {"group": 1}, {"group": 4}, {"group": 32},
                                     {"noise": "kept"}, {"noise": "kept", "block": 256},
                                     {"noise": "regen", "group": 1},
                                     {"group": 1, "defines": ("MPPI_ROT=0", "MPPI_SEGREG=0")},
                                     {"defines": ("MPPI_ROT=0", "MPPI_SEGREG=0")}])
@pytest.mark.parametrize("iterations", [1, 2])
def test_kernel_command_equals_numpy_on_the_kernels_own_noise(variant, iterations):
    """command(): Philox noise, fused update, warm-start shift, warm-up iterations on the first
    step, diagnostics and the prediction; every variant draws the same noise stream."""
    path, state = SCENES["corner"]
    cfg = _config(iterations=iterations, warmup_iterations=3, samples=3000)
    ref, ker = _pair("pursuit", path, cfg, seed=11, **variant)
    k = ker._kernel
    target = _target(path, state)
    wind = (0.5, 0.25)
    u_ref = np.zeros(cfg.horizon)
    for step in range(3):
        iters = cfg.warmup_iterations if step == 0 else iterations
        noises = [k.sample_noise(j).get().astype(np.float64) for j in range(iters)]
        for nz in noises:
            S_ref, du = ref.rollout_costs(state, target, wind, u_ref, nz)
            u_ref, w = ref.update_sequence(u_ref, du, S_ref)
        res = ker.command(state, target, wind)
        tol = 5e-3 * cfg.noise_sigma if variant.get("fast_math") else 2e-3 * cfg.noise_sigma
        np.testing.assert_allclose(res.control_sequence, u_ref, rtol=0, atol=tol)
        assert res.accel == res.control_sequence[0]
        assert math.isclose(res.min_cost, S_ref.min(), rel_tol=1e-3)
        assert math.isclose(res.mean_cost, S_ref.mean(), rel_tol=1e-3)
        assert math.isclose(res.ess, 1.0 / np.sum(w ** 2), rel_tol=2e-2)
        assert res.optimal_trajectory.shape == (cfg.horizon + 1, 3)
        np.testing.assert_allclose(res.optimal_trajectory, ref.predict(state, wind, res.control_sequence))
        np.testing.assert_allclose(k.u, np.concatenate([res.control_sequence[1:], res.control_sequence[-1:]]),
                                   atol=1e-6)
        u_ref = np.concatenate([res.control_sequence[1:], res.control_sequence[-1:]])  # follow the kernel
        state = tuple(res.optimal_trajectory[5])
        target = _target(path, state)


@needs_cuda
@pytest.mark.parametrize("group", [1, 8, 32])
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("grid", ["grid", "peak_only"])
@pytest.mark.parametrize("sub", [1, 4])
def test_kernel_cost_to_go_term_matches_numpy(grid, scene, group, sub):
    """The cost_to_go term in both kernel layouts against the float64 array path on the same noise: with a
    coarse grid of the scene's path in the wind (the peak up to completion, or J at the last state) and before
    a grid (PEAK_ONLY: the peak alone); the term is on (the costs move). ``sub``: ``peak_substeps`` (the peak at
    the samples alone, and at 4 points of every step's chord: in the G-lane layout the previous step's state
    comes from the lane before, or from the previous chunk)."""
    from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid

    path, state = SCENES[scene]
    cfg = _config()
    spec = {"cost": "wind_track", "cost_to_go": {"weight": 2.0, "peak_substeps": sub}}
    ref, ker = _pair(spec, path, cfg, group=group)
    rng = np.random.default_rng(zlib.crc32(f"ctg/{scene}".encode()))
    target, u, noise = _inputs(path, state, cfg, rng)
    wind = (1.0, -0.5)
    S_off = np.asarray(ker._kernel.rollout_costs(state, target, wind, u, noise), dtype=np.float64)
    g = PEAK_ONLY if grid == "peak_only" else value_grid(path, wind, V, cfg.a_max, R_LA,
                                                          CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0))
    ref.value_grid = ker.value_grid = g
    S_ref, _ = ref.rollout_costs(state, target, wind, u, noise)
    S_ker = ker._kernel.rollout_costs(state, target, wind, u, noise)
    _assert_costs_close(S_ker, S_ref)
    assert np.mean(np.asarray(S_ker) > S_off + 1e-3) > 0.5


@needs_cuda
def test_auto_on_cuda_flies_the_cost_to_go_term_in_the_kernel():
    from mppi_guidance_ros.core.backend import cuda_status

    assert cuda_status()[0]
    cm = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0}}, V, R_LA, GAIN)
    path, state = SCENES["corner"]
    m = MPPI(_config(samples=256), cm, path, V, R_LA, device="cuda", backend="auto")
    assert m.backend == "kernel" and m.fallback_reason is None
    res = m.command(state, _target(path, state), (1.0, 0.0))
    assert np.isfinite(res.accel) and m.value_grid is not None   # PEAK_ONLY until the grid (lockstep delay)


KERNEL_VARIANTS = [{}, {"group": 1}, {"group": 4}, {"group": 32}, {"noise": "stored"}, {"noise": "kept"},
                   {"noise": "regen", "group": 1}]


def _check_saturated_stream_and_step(variant, horizon, prefixes):
    """The kernel's noise stream has mppi.saturated_columns in front of the Philox stream (every layout),
    and two steps equal NumPy's on that noise."""
    from mppi_guidance_ros.core.mppi import saturated_columns

    path, state = SCENES["corner"]
    cfg = _config(samples=3000, horizon=horizon, iterations=1, warmup_iterations=2, saturated_samples=True,
                  saturated_prefixes=prefixes, lambda_=10.0)
    n = cfg.n_saturated
    ref, ker = _pair("wind_track", path, cfg, seed=5, **variant)
    plain = _pair("wind_track", path, _config(samples=3000, horizon=horizon), seed=5)[1]
    target, wind = _target(path, state), (0.5, 0.25)
    noises = [ker._kernel.sample_noise(j).get().astype(np.float64) for j in range(2)]
    for nz in noises:
        np.testing.assert_array_equal(nz[:, :2], np.broadcast_to([60.0, -60.0], (cfg.horizon, 2)))
        np.testing.assert_array_equal(nz[:, :n], saturated_columns(cfg))
    np.testing.assert_array_equal(noises[0][:, n:], plain._kernel.sample_noise(0).get()[:, n:])
    u_ref = np.zeros(cfg.horizon)
    for nz in noises:
        S_ref, du = ref.rollout_costs(state, target, wind, u_ref, nz)
        u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
    res = ker.command(state, target, wind)
    np.testing.assert_allclose(res.control_sequence, u_ref, rtol=0, atol=2e-3 * cfg.noise_sigma)


@needs_cuda
@pytest.mark.parametrize("variant", KERNEL_VARIANTS)
def test_kernel_saturated_prefixes_are_drawn_in_every_layout_and_the_step_equals_numpy(variant):
    """saturated_prefixes 3 after the two full turns: columns 0-7 of the kernel's stream (the prefixes:
    +-2 a_max for 5, 10, 15 steps of N = 20, then 0), the Philox stream after them."""
    _check_saturated_stream_and_step(variant, horizon=20, prefixes=3)


@needs_cuda
@pytest.mark.parametrize("variant", KERNEL_VARIANTS)
def test_kernel_saturated_samples_are_the_full_turns_and_the_step_equals_numpy(variant):
    """saturated_samples: samples 0 and 1 of the kernel's stream are +-2 a_max at every step (the constant
    full turns after the clip) in every layout; the rest is the Philox stream."""
    _check_saturated_stream_and_step(variant, horizon=60, prefixes=0)


@needs_cuda
def test_kernel_noise_is_standard_gaussian_times_sigma_and_changes_every_iteration():
    cfg = _config(samples=4096, horizon=100, noise_sigma=7.0)
    _, ker = _pair("pursuit", TRAP, cfg, seed=5)
    k = ker._kernel
    a = k.sample_noise(0).get().astype(np.float64)
    b = k.sample_noise(1).get().astype(np.float64)
    n = a.size
    assert abs(a.mean()) < 5 * 7.0 / math.sqrt(n)
    assert abs(a.std() / 7.0 - 1.0) < 5 / math.sqrt(2 * n)
    assert abs(np.mean((a / 7.0) ** 4) - 3.0) < 0.05  # Gaussian kurtosis
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 5 / math.sqrt(n)
    assert abs(np.corrcoef(a[0], a[1])[0, 1]) < 5 / math.sqrt(cfg.samples)
    # Same seed -> same stream; reset() restarts it.
    _, ker2 = _pair("pursuit", TRAP, cfg, seed=5)
    np.testing.assert_array_equal(ker2._kernel.sample_noise(0).get(), a.astype(np.float32))
    _, ker3 = _pair("pursuit", TRAP, cfg, seed=6)
    assert not np.array_equal(ker3._kernel.sample_noise(0).get(), a.astype(np.float32))


@needs_cuda
def test_kernel_picks_up_update_config_and_set_path():
    path, state = SCENES["corner"]
    cfg = _config()
    ref, ker = _pair("pursuit", path, cfg)
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(9))
    cfg2 = _config(lambda_=50.0, noise_sigma=4.0, control_weight=0.1, a_max=12.0)
    cost2 = cost_from_config(COSTS["weights_all"], V, R_LA, GAIN)
    for m in (ref, ker):
        m.update_config(cfg2, cost2)
    S_ref, du = ref.rollout_costs(state, target, (0.0, 0.0), u, noise)
    _assert_costs_close(ker._kernel.rollout_costs(state, target, (0.0, 0.0), u, noise), S_ref)
    u_ref, _ = ref.update_sequence(u, du, S_ref)
    np.testing.assert_allclose(ker._kernel.update_sequence(u, noise, S_ref), u_ref, atol=2e-4 * 10)
    # Mutating the cost object in place is seen too.
    cost2.target_distance = 3.0
    S_ref, _ = ref.rollout_costs(state, target, (0.0, 0.0), u, noise)
    _assert_costs_close(ker._kernel.rollout_costs(state, target, (0.0, 0.0), u, noise), S_ref)
    # A new path with another number of segments.
    for m in (ref, ker):
        m.set_path(ZIG)
    target = _target(ZIG, (1.0, 0.2))
    S_ref, _ = ref.rollout_costs((1.0, 0.2, 0.0), target, (0.0, 0.0), u, noise)
    _assert_costs_close(ker._kernel.rollout_costs((1.0, 0.2, 0.0), target, (0.0, 0.0), u, noise), S_ref)
    # reset() zeroes the sequence and restarts the noise.
    first = ker._kernel.sample_noise().get()
    ker.command((1.0, 0.2, 0.0), target, (0.0, 0.0))
    assert np.any(ker._kernel.u != 0.0)
    ker.reset()
    assert np.all(ker._kernel.u == 0.0)
    np.testing.assert_array_equal(ker._kernel.sample_noise().get(), first)


# -- the CuPy array backend (the NumPy code path on CuPy) -----------------------------------------
@needs_cuda
@pytest.mark.parametrize("cost", ["pursuit", "complex", "weights_all", "heading_los_squared"])
def test_cupy_array_backend_matches_numpy(cost):
    import cupy as cp

    path, state = SCENES["final"]
    cfg = _config(samples=512, horizon=40)
    cm = cost_from_config(COSTS[cost], V, R_LA, GAIN)
    ref = MPPI(cfg, cm, path, V, R_LA, device="cpu")
    gpu = MPPI(cfg, cm, path, V, R_LA, device="cuda", backend="array")
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(2))
    S_ref, du_ref = ref.rollout_costs(state, target, (1.0, 0.0), u, noise)
    S_gpu, du_gpu = gpu.rollout_costs(state, target, (1.0, 0.0), cp.asarray(u), cp.asarray(noise))
    np.testing.assert_allclose(S_gpu.get(), S_ref, rtol=1e-9)
    u_ref, _ = ref.update_sequence(u, du_ref, S_ref)
    u_gpu, _ = gpu.update_sequence(cp.asarray(u), du_gpu, S_gpu)
    np.testing.assert_allclose(u_gpu.get(), u_ref, rtol=1e-9, atol=1e-12)
    res = gpu.command(state, target, (1.0, 0.0))
    assert np.isfinite(res.accel) and res.optimal_trajectory.shape == (cfg.horizon + 1, 3)


# -- closed loop ----------------------------------------------------------------------------------
@needs_cuda
def test_closed_loop_with_the_kernel_completes_the_trapezoid_like_the_cpu():
    from mppi_guidance_ros.core.runner import run_closed_loop
    from mppi_guidance_ros.core.scenario import load_scenario

    scn = load_scenario("trapezoid_pursuit", preset="fast")
    run = scn.run("mppi_lambda_1000")
    cpu = run_closed_loop(scn, run, device="cpu", seed=0)
    gpu = run_closed_loop(scn, run, device="cuda", seed=0, backend="kernel")
    assert cpu.completed and gpu.completed
    assert abs(gpu.cost_sum - cpu.cost_sum) <= 0.05 * cpu.cost_sum, (gpu.cost_sum, cpu.cost_sum)
    assert abs(gpu.time_to_complete - cpu.time_to_complete) <= 0.2
    assert gpu.max_cross_track_error < 1.5 * cpu.max_cross_track_error + 0.2
