"""The fused CPU MPPI backend (``backend="jit"``, Numba; docs/PERFORMANCE.md "CPU MPPI").

Same function as the NumPy array path: for the same noise the costs agree to 1e-9 relative
(float64; in practice ~1e-14) for every cost term, with wind, keep-out zones, completion inside
the horizon and segment switches; the update, min/mean/ESS and whole control steps (warm-up
iterations, the shift) likewise. Its own noise is the CUDA kernel's Philox4x32-10 + Box-Muller
stream (``core/philox.py``), independent of the thread count. The last test compares it with the
CUDA kernel (skips without CUDA). Sizes are small (K not a multiple of the block of 32, N not a
multiple of 4) and every test uses the one compiled signature (compile time counts in CI).
"""

import logging
import math
import zlib

import numpy as np
import pytest

from mppi_guidance_ros.core import mppi as mppi_mod
from mppi_guidance_ros.core import mppi_jit, philox
from mppi_guidance_ros.core.array_engine import correlate
from mppi_guidance_ros.core.backend import cuda_status
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.dynamics import rollout
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState, VirtualTarget, advance_target, nearest_segment, window_start
from mppi_guidance_ros.core.terms import TERMS

NUMBA_OK, NUMBA_REASON = mppi_jit.numba_status()
pytestmark = pytest.mark.skipif(not NUMBA_OK, reason=f"JIT backend unavailable: {NUMBA_REASON}")
CUDA_OK, CUDA_REASON = cuda_status()

V, R_LA, GAIN = 10.0, 5.0, 2.0
TRAP = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
ZIG = Path([[0, 0], [6, 0], [9, 5], [14, 5], [16, 0], [24, 2], [27, 6]])
FAR = Path(TRAP.waypoints + np.array([1000.0, -2000.0]))
HAIRPIN = Path([[0.0, 0.0], [30.0, 0.0], [30.0, 3.0], [0.0, 3.0]])
COSTS = {
    "pursuit": {"cost": "pursuit"},
    "pursuit_terminal": {"cost": "pursuit", "terminal_weight": 5.0},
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
# Cost terms that are not in the paper (the wind envelope's), where this checkout's cost model has them.
_EXTRA = {
    "robust": {"cost": "wind_track"},
    "course_squared_progress": {"cost": "weights", "progress": 2.0,
                                "heading_error": {"weight": 1.0, "reference": "course", "form": "squared"}},
    "progress_target": {"cost": "weights", "target_distance": 0.1,
                        "progress": {"weight": 1.5, "reference": "target"}},
    # the corridor wall alone (no path_distance: the distance is computed for it) and with it
    "corridor_only": {"cost": "weights", "target_distance": 0.1, "corridor": {"weight": 20.0, "width": 0.25}},
    "robust_corridor": {"cost": "wind_track", "corridor": {"weight": 5.0, "width": 0.5}},
    # the completion rule: robust holds the completing step's cost by default; stop and hold elsewhere
    "robust_stop": {"cost": "wind_track", "completion": "stop"},
    "complex_hold_terminal": {"cost": "complex", "completion": "hold", "terminal_weight": 3.0},
}
for _name, _cfg in _EXTRA.items():
    try:
        cost_from_config(_cfg, V, R_LA, GAIN)
        COSTS[_name] = _cfg
    except ConfigError:
        pass
# Every row of the cost-term table (core/terms.py) on its own, on this engine if it claims the row: a new
# term is tested here the moment it is added. (The cost-to-go term, which needs its grid, has its own tests.)
COSTS.update({"term_" + t.feature.replace(":", "_"): t.example for t in TERMS
              if "jit" in t.engines and "value_grid" not in t.needs})
# (path, state): a corner ahead (segment switches), the end of the path ahead (completion inside
# the horizon), a zigzag of short segments (several switches in one step), far map coordinates.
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
WIND = (1.0, -0.5)


def _config(**kw):
    base = dict(samples=257, horizon=61, control_dt=0.02, lambda_=100.0, noise_sigma=10.0, nu=1000.0,
                control_weight=0.01, a_max=30.0)
    base.update(kw)
    return MPPIConfig(**base)


def _pair(cost, path, cfg, seed=0):
    cm = cost_from_config(cost, V, R_LA, GAIN)
    return (MPPI(cfg, cm, path, V, R_LA, device="cpu", seed=seed, backend="array"),
            MPPI(cfg, cm, path, V, R_LA, device="cpu", seed=seed, backend="jit"))


def _target(path, state):
    if state in SCENE_TARGETS:
        return SCENE_TARGETS[state]
    vt = VirtualTarget(path, R_LA)
    vt.state = TargetState(*path.locate(state[0], state[1], tol=1e-12))
    return vt.update(state[0], state[1])


def _inputs(path, state, cfg, rng):
    return _target(path, state), rng.normal(0.0, 5.0, cfg.horizon), rng.normal(0.0, cfg.noise_sigma,
                                                                              (cfg.horizon, cfg.samples))


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b) / np.maximum(np.abs(b), 1e-12)))


# -- same function as the NumPy path --------------------------------------------------------------
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("cost", sorted(COSTS))
def test_jit_costs_and_update_equal_numpy_for_the_same_noise(cost, scene):
    path, state = SCENES[scene]
    cfg = _config(control_weight=0.0 if cost == "complex" else 0.01)
    ref, jit = _pair(COSTS[cost], path, cfg)
    assert jit.backend == "jit" and ref.backend == "array"
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(zlib.crc32(f"{cost}/{scene}".encode())))
    S_ref, du = ref.rollout_costs(state, target, WIND, u, noise)
    S, u_new, (mn, mean, ess) = jit._jit.iterate(state, target, WIND, u, noise)
    assert np.all(np.isfinite(S)) and _rel(S, S_ref) < 1e-9
    u_ref, w = ref.update_sequence(u, du, S_ref)
    np.testing.assert_allclose(u_new, u_ref, rtol=0, atol=1e-9 * cfg.noise_sigma)
    assert math.isclose(mn, S_ref.min(), rel_tol=1e-9)
    assert math.isclose(mean, S_ref.mean(), rel_tol=1e-9)
    assert math.isclose(ess, 1.0 / np.sum(w ** 2), rel_tol=1e-9)


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_jit_cost_to_go_term_equals_numpy_for_the_same_noise_and_grid(scene):
    """The cost_to_go term (the rollout's peak distance up to completion, or the grid's value at its
    last state) on a coarse grid of the scene's path in the wind, and the peak alone before a grid
    (PEAK_ONLY): the jit's costs are the NumPy path's; the term moves the costs (it is on)."""
    from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid  # noqa: PLC0415

    path, state = SCENES[scene]
    cfg = _config()
    ref, jit = _pair({"cost": "wind_track", "cost_to_go": {"weight": 2.0}}, path, cfg)
    assert jit.backend == "jit"
    grid = value_grid(path, WIND, V, cfg.a_max, R_LA, CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0))
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(zlib.crc32(scene.encode())))
    S_off = jit._jit.iterate(state, target, WIND, u, noise)[0]
    ref.value_grid = jit.value_grid = grid
    S_ref, _ = ref.rollout_costs(state, target, WIND, u, noise)
    S = jit._jit.iterate(state, target, WIND, u, noise)[0]
    assert _rel(S, S_ref) < 1e-9
    assert np.all(S > S_off)
    # before the path's first grid: the peak alone (J = 0), the same in both
    ref.value_grid = jit.value_grid = PEAK_ONLY
    S_ref, _ = ref.rollout_costs(state, target, WIND, u, noise)
    S_peak = jit._jit.iterate(state, target, WIND, u, noise)[0]
    assert _rel(S_peak, S_ref) < 1e-9
    assert np.all(S_peak >= S_off) and np.any(S_peak > S_off) and np.all(S_peak <= S)


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_the_scenes_switch_segments_and_complete_inside_the_horizon(scene):
    """What the comparison above covers (NumPy reference): switches, double switches, completion."""
    path, state = SCENES[scene]
    cfg = _config()
    target, u, noise = _inputs(path, state, cfg, np.random.default_rng(7))
    v = np.clip(noise + u[:, None], -cfg.a_max, cfg.a_max)
    px, py, _ = rollout(state[0], state[1], state[2], v, WIND[0], WIND[1], V, cfg.control_dt)
    pa, m = path.arrays(np), path.n_segments
    seg, s = np.full(cfg.samples, target.seg), np.full(cfg.samples, target.s)
    done = np.zeros(cfg.samples, bool)
    twice = np.zeros(cfg.samples, bool)
    for t in range(cfg.horizon):
        before = seg.copy()
        seg, s = advance_target(pa, px[t], py[t], seg, s, R_LA)
        twice |= seg > before + 1
        fx, fy = path.waypoints[-1]
        done |= (seg == m - 1) & (s >= path.length[-1]) & ((px[t] - fx) ** 2 + (py[t] - fy) ** 2 <= R_LA ** 2)
    if scene in ("corner", "far"):
        assert np.mean(seg > target.seg) > 0.3
    if scene == "zigzag":
        assert np.mean(seg > target.seg) > 0.5 and np.mean(seg > target.seg + 1) > 0.05 and twice.any()
    if scene == "final":
        assert target.seg == m - 1 and np.mean(done) > 0.3
    if scene == "hairpin":    # the window leaves the return leg out where it is the nearest
        segs, ss = seg, s
        lo = window_start(pa, segs, ss, 2.0 * R_LA)
        whole = nearest_segment(pa, px[0], py[0], index=False)[0]   # the first step (the target on leg 1)
        window = nearest_segment(pa, px[0], py[0], index=False, lo=np.zeros_like(lo), hi=np.zeros_like(segs))[0]
        assert (target.seg, np.max(segs)) == (0, 0) and np.all(lo == 0)
        assert np.mean(window > whole + 0.5) > 0.9
    if scene == "approach":   # targets taken along from the first leg, never near waypoint 1
        near = np.min(np.hypot(px - path.waypoints[0][0], py - path.waypoints[0][1]), axis=0) <= R_LA
        assert (target.seg, target.s) == (0, 0.0) and np.mean(((seg > 0) | (s > 0)) & ~near) > 0.3


def test_jit_sinc_fallback_for_large_turns_per_step_equals_numpy():
    """a_max dt / V > 1: the rollout's sinc is no longer the Taylor series (both backends)."""
    cfg = _config(control_dt=0.5, a_max=30.0, noise_sigma=20.0, horizon=13)
    ref, jit = _pair(COSTS["complex"], TRAP, cfg)
    target, u, noise = _inputs(TRAP, (5.0, 1.0, 0.1), cfg, np.random.default_rng(1))
    S_ref, _ = ref.rollout_costs((5.0, 1.0, 0.1), target, WIND, u, noise)
    assert _rel(jit._jit.rollout_costs((5.0, 1.0, 0.1), target, WIND, u, noise), S_ref) < 1e-9


def test_polynomial_sincos_atan2_log_are_accurate():
    """The branch-free math the kernel vectorises, against libm, with edge cases."""
    from numba import njit

    @njit(cache=False)
    def ev(x, y, m, out):
        for i in range(x.shape[0]):
            s, c = mppi_jit.sincos(x[i])
            out[0, i], out[1, i] = s, c
            out[2, i] = mppi_jit.atan2(y[i], x[i])
            out[3, i] = mppi_jit.log_u24(m[i])
            sp, cp = mppi_jit.sincospi(abs(y[i]) % 2.0)
            out[4, i], out[5, i] = sp, cp

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 30, 4000), [0.0, -0.0, 1e-300, np.pi, -np.pi / 2, 1e4]])
    y = np.concatenate([rng.normal(0, 3, 4000), [0.0, 1.0, -1e-300, 0.0, 2.0, -1.0]])
    m = np.concatenate([rng.integers(1, 1 << 24, 4000), [1, 2, 3, 1 << 24, (1 << 23) + 1, 5]]).astype(np.int64)
    out = np.empty((6, x.size))
    ev(x, y, m, out)
    assert np.max(np.abs(out[0] - np.sin(x))) < 1e-15
    assert np.max(np.abs(out[1] - np.cos(x))) < 1e-15
    ang = np.arctan2(y, x)
    # the sign of an angle of exactly +-pi depends on the sign of zero; the wrap treats both alike
    err = np.abs(out[2] - ang)
    err = np.minimum(err, np.abs(err - 2 * np.pi))
    assert np.max(err) < 1e-15
    np.testing.assert_allclose(out[3], np.log(m / 2.0 ** 24), rtol=3e-16, atol=1e-300)
    yy = np.pi * (np.abs(y) % 2.0)
    assert np.max(np.abs(out[4] - np.sin(yy))) < 1e-15 and np.max(np.abs(out[5] - np.cos(yy))) < 1e-15


# -- the noise: the CUDA kernel's counter-based stream --------------------------------------------
def test_philox_known_answers():
    """Random123's known-answer vectors for Philox4x32-10."""
    kat = [((0, 0, 0, 0, 0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
           ((0xFFFFFFFF,) * 6, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
           ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344, 0xA4093822, 0x299F31D0),
            (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1))]
    for args, want in kat:
        assert tuple(int(v) for v in philox.philox4x32_10_np(*args)) == want


@pytest.mark.parametrize("seed,iteration", [(0, 0), (7, 3), (2 ** 33 + 5, 2 ** 32 + 1)])
def test_jit_noise_is_the_kernel_formula(seed, iteration):
    cfg = _config(samples=70, horizon=23, noise_sigma=7.0)
    _, jit = _pair("pursuit", TRAP, cfg, seed=seed)
    jit._jit._iter = iteration
    got = jit._jit.sample_noise(0)
    want = philox.noise_np(seed, iteration, cfg.samples, cfg.horizon, cfg.noise_sigma)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * cfg.noise_sigma)
    assert not np.array_equal(got, jit._jit.sample_noise(1))


def test_noise_formula_is_standard_gaussian():
    z = philox.noise_np(5, 0, 4096, 64)
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs(np.mean(z ** 4) - 3.0) < 0.05  # Gaussian kurtosis
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 0.05 and abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.5


@pytest.mark.parametrize("scene", ["corner", "zigzag"])
def test_jit_plan_margin_equals_numpy_for_the_same_noise(scene):
    """mppi.plan_margin: samples clip to a_plan (the update), the kinematics to a_max, with a plan partly
    beyond a_max; then whole control steps on the jit's own noise (the saturated columns at +-2 a_plan)."""
    path, state = SCENES[scene]
    cfg = _config(plan_margin=0.25)
    ref, jit = _pair("wind_track", path, cfg)
    rng = np.random.default_rng(zlib.crc32(f"margin/{scene}".encode()))
    target, _, noise = _inputs(path, state, cfg, rng)
    u = np.clip(rng.normal(0.0, 30.0, cfg.horizon), -cfg.a_plan, cfg.a_plan)
    assert np.any(np.abs(u) > cfg.a_max)
    S_ref, du = ref.rollout_costs(state, target, WIND, u, noise)
    S, u_new, _ = jit._jit.iterate(state, target, WIND, u, noise)
    assert _rel(S, S_ref) < 1e-9
    u_ref, _ = ref.update_sequence(u, du, S_ref)
    np.testing.assert_allclose(u_new, u_ref, rtol=0, atol=1e-9 * cfg.noise_sigma)
    sat = dict(saturated_samples=True, saturated_prefixes=2, warmup_iterations=2)
    ref, jit = _pair("wind_track", path, _config(plan_margin=0.25, **sat), seed=4)
    assert np.any(u + 2 * cfg.a_max < cfg.a_plan)   # (a full turn of +2 a_max would not reach the bound here)
    jit.u, u_ref = u.copy(), u.copy()
    for it in range(2):
        nz = philox.noise_np(4, it, cfg.samples, cfg.horizon, cfg.noise_sigma)
        nz[:, :ref.config.n_saturated] = mppi_mod.saturated_columns(ref.config)
        S_ref, du = ref.rollout_costs(state, target, WIND, u_ref, nz)
        u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
    res = jit.command(state, target, WIND)
    np.testing.assert_allclose(res.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0, atol=1e-9 * cfg.noise_sigma)


ROLL_MODELS = {"lag": dict(roll_time_constant=0.5),
               "lag_rate_bank": dict(roll_time_constant=0.4, roll_rate_max_deg=60.0, roll_max_deg=45.0),
               "rate": dict(roll_rate_max_deg=30.0)}


@pytest.mark.parametrize("model", sorted(ROLL_MODELS))
@pytest.mark.parametrize("scene", ["corner", "zigzag", "final"])
def test_jit_rollouts_with_the_roll_model_equal_numpy_for_the_same_noise(scene, model):
    """mppi.roll_*: the commands flown through the roll model (vehicle.RollDynamics.achieved) from the flown
    acceleration a0, on both engines; the costs differ from the paper's vehicle, and a0 matters."""
    path, state = SCENES[scene]
    cfg = _config(**ROLL_MODELS[model])
    ref, jit = _pair("wind_track", path, cfg)
    rng = np.random.default_rng(zlib.crc32(f"roll/{scene}/{model}".encode()))
    target, u, noise = _inputs(path, state, cfg, rng)
    for a0 in (0.0, 12.5, -30.0):
        S_ref, du = ref.rollout_costs(state, target, WIND, u, noise, a0)
        S, u_new, _ = jit._jit.iterate(state, target, WIND, u, noise, a0=a0)
        assert _rel(S, S_ref) < 1e-9, (a0, _rel(S, S_ref))
        u_ref, _ = ref.update_sequence(u, du, S_ref)
        np.testing.assert_allclose(u_new, u_ref, rtol=0, atol=1e-9 * cfg.noise_sigma)
    ideal, _ = _pair("wind_track", path, _config())
    S_ideal, _ = ideal.rollout_costs(state, target, WIND, u, noise)
    assert _rel(S_ref, S_ideal) > 1e-3       # the model changes the rollouts
    assert _rel(ref.rollout_costs(state, target, WIND, u, noise, 0.0)[0], S_ref) > 1e-6   # and a0 does
    # whole control steps: the measured a0 in the state's fourth entry, the prediction flown by the model
    ref, jit = _pair("wind_track", path, _config(warmup_iterations=2, **ROLL_MODELS[model]), seed=3)
    st = tuple(state) + (7.0,)
    res_j = jit.command(st, target, WIND)
    u_ref = np.zeros(cfg.horizon)
    for it in range(2):
        nz = philox.noise_np(3, it, cfg.samples, cfg.horizon, cfg.noise_sigma)
        S_r, du = ref.rollout_costs(state, target, WIND, u_ref, nz, 7.0)
        u_ref, _ = ref.update_sequence(u_ref, du, S_r)
    np.testing.assert_allclose(res_j.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0,
                               atol=1e-9 * cfg.noise_sigma)
    flown = ref.config.rollout_vehicle.flown_sequence(7.0, res_j.control_sequence[:, None], cfg.control_dt)[:, 0]
    x, y, _ = rollout(state[0], state[1], state[2], flown[:, None], WIND[0], WIND[1], V, cfg.control_dt)
    np.testing.assert_allclose(res_j.optimal_trajectory[1:, :2], np.c_[x[:, 0], y[:, 0]], atol=1e-9)


@pytest.mark.parametrize("scene", ["corner", "final"])
def test_jit_command_rate_term_from_the_last_command_equals_numpy(scene):
    """cost.command_rate: (a_t - a_{t-1})^2 with a_{-1} the command given last (MPPI.last_command), on both
    engines; the last command changes the costs."""
    path, state = SCENES[scene]
    cfg = _config(roll_time_constant=0.3)
    ref, jit = _pair({"cost": "wind_track", "command_rate": 0.05}, path, cfg)
    rng = np.random.default_rng(zlib.crc32(f"rate/{scene}".encode()))
    target, u, noise = _inputs(path, state, cfg, rng)
    costs = []
    for last in (0.0, 17.0):
        ref.last_command = jit.last_command = last
        S_ref, _ = ref.rollout_costs(state, target, WIND, u, noise, 3.0)
        S = jit._jit.rollout_costs(state, target, WIND, u, noise, a0=3.0)
        assert _rel(S, S_ref) < 1e-9
        costs.append(S_ref)
    assert _rel(costs[1], costs[0]) > 1e-4


@pytest.mark.parametrize("corr", [0.6, 0.95])
def test_jit_smoothed_sampling_equals_numpy_on_its_own_noise(corr):
    """mppi.noise_correlation: the jit's Philox noise correlated along time as the array path's
    (array_engine.correlate), before the saturated columns; two warm-up iterations."""
    path, state = SCENES["corner"]
    cfg = _config(noise_correlation=corr, saturated_samples=True, saturated_prefixes=1, warmup_iterations=2)
    ref, jit = _pair("wind_track", path, cfg, seed=5)
    target = _target(path, state)
    u_ref = np.zeros(cfg.horizon)
    for it in range(2):
        nz = correlate(philox.noise_np(5, it, cfg.samples, cfg.horizon, cfg.noise_sigma), corr)
        nz[:, :ref.config.n_saturated] = mppi_mod.saturated_columns(ref.config)
        S_ref, du = ref.rollout_costs(state, target, WIND, u_ref, nz)
        u_ref, _ = ref.update_sequence(u_ref, du, S_ref)
    res = jit.command(state, target, WIND)
    np.testing.assert_allclose(res.control_sequence, np.clip(u_ref, -30.0, 30.0), rtol=0, atol=1e-9 * cfg.noise_sigma)
    out = np.empty((cfg.horizon, cfg.samples))
    jit._jit.iterate(state, target, WIND, np.zeros(cfg.horizon), iteration=0, noise_out=out)
    k = ref.config.n_saturated   # the drawn noise: lag-1 correlation c, the variance kept
    lag1 = np.mean(out[1:, k:] * out[:-1, k:]) / np.mean(out[:-1, k:] ** 2)
    assert lag1 == pytest.approx(corr, abs=0.03)
    assert np.std(out[:, k:]) == pytest.approx(cfg.noise_sigma, rel=0.05)


def test_jit_command_equals_numpy_on_its_own_noise():
    """command(): the Philox stream, warm-up iterations on the first step, the update, the shift,
    the diagnostics and the prediction, three control steps."""
    cfg = _config(iterations=2, warmup_iterations=3, samples=300, lambda_=1000.0)
    ref, jit = _pair("pursuit", TRAP, cfg, seed=11)
    state = (12.0, 0.3, 0.05)
    u_ref = np.zeros(cfg.horizon)
    it = 0
    for step in range(3):
        target = _target(TRAP, state)
        for _ in range(cfg.warmup_iterations if step == 0 else cfg.iterations):
            nz = philox.noise_np(11, it, cfg.samples, cfg.horizon, cfg.noise_sigma)
            it += 1
            S_ref, du = ref.rollout_costs(state, target, WIND, u_ref, nz)
            u_ref, w = ref.update_sequence(u_ref, du, S_ref)
        res = jit.command(state, target, WIND)
        np.testing.assert_allclose(res.control_sequence, u_ref, rtol=0, atol=1e-9 * cfg.noise_sigma)
        assert res.accel == res.control_sequence[0]
        assert math.isclose(res.min_cost, S_ref.min(), rel_tol=1e-9)
        assert math.isclose(res.mean_cost, S_ref.mean(), rel_tol=1e-9)
        assert math.isclose(res.ess, 1.0 / np.sum(w ** 2), rel_tol=1e-8)
        np.testing.assert_array_equal(res.optimal_trajectory, ref.predict(state, WIND, res.control_sequence))
        u_ref = np.concatenate([res.control_sequence[1:], res.control_sequence[-1:]])
        np.testing.assert_array_equal(jit.u, u_ref)
        state = tuple(res.optimal_trajectory[5])
    jit.reset()
    assert jit._jit._iter == 0 and not jit.u.any()


@pytest.mark.parametrize("threads", [2, 3, 5])
def test_jit_is_bit_identical_for_any_thread_count(threads):
    cfg = _config(samples=1000, horizon=30, warmup_iterations=2)
    runs = []
    for th in (1, threads):
        _, jit = _pair("complex", TRAP, cfg, seed=3)
        jit._jit.threads = th
        out = [jit.command((12.0, 0.3, 0.05), TargetState(0, 16.0), WIND) for _ in range(3)]
        runs.append(np.array([[r.min_cost, r.mean_cost, r.ess, *r.control_sequence] for r in out]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_thread_count_from_the_environment(monkeypatch):
    monkeypatch.setenv("MPPI_JIT_THREADS", "3")
    assert mppi_jit.default_threads() == 3
    monkeypatch.setenv("MPPI_JIT_THREADS", "zero")
    with pytest.raises(ConfigError, match="MPPI_JIT_THREADS: expected an integer >= 1, got 'zero'"):
        mppi_jit.default_threads()
    monkeypatch.delenv("MPPI_JIT_THREADS")
    assert mppi_jit.default_threads() >= 1


def test_jit_keeps_the_sampled_rollouts_when_asked():
    cfg = _config(samples=100, horizon=17)
    ref, jit = _pair("pursuit", TRAP, cfg, seed=2)
    assert jit.candidate_trajectories(5) is None
    jit.keep_rollouts = True
    state = (12.0, 0.3, 0.05)
    jit.command(state, _target(TRAP, state), WIND)
    traj = jit.candidate_trajectories(cfg.samples)
    nz = philox.noise_np(2, 0, cfg.samples, cfg.horizon, cfg.noise_sigma)
    v = np.clip(nz, -cfg.a_max, cfg.a_max)
    px, py, _ = rollout(*state, v, WIND[0], WIND[1], V, cfg.control_dt, a_bound=cfg.a_max)
    assert traj.shape == (cfg.samples, cfg.horizon + 1, 2)
    np.testing.assert_array_equal(traj[:, 0], np.tile(state[:2], (cfg.samples, 1)))
    np.testing.assert_allclose(traj[:, 1:, 0], px.T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj[:, 1:, 1], py.T, rtol=0, atol=1e-9)


# -- dispatch, compilation ------------------------------------------------------------------------
def test_auto_on_cpu_picks_jit_and_logs_once(caplog, monkeypatch):
    monkeypatch.setattr(mppi_mod, "_AUTO_LOGGED", set())
    cfg = _config(samples=40, horizon=8)
    cm = cost_from_config("pursuit", V, R_LA, GAIN)
    with caplog.at_level(logging.INFO, logger=mppi_mod.__name__):
        a = MPPI(cfg, cm, TRAP, V, R_LA, device="cpu")
        b = MPPI(cfg, cm, TRAP, V, R_LA, device="cpu")
    assert a.backend == b.backend == "jit"
    assert [r.getMessage() for r in caplog.records].count("backend auto on cpu -> jit") == 1
    # compiled before the first pose: the function has its signature already
    assert mppi_jit._blocks.signatures and a._jit.compile_s >= 0.0


def test_the_compiled_kernels_are_of_the_current_lane_math_and_parameter_table(monkeypatch):
    """Numba's cache checks the kernels' own file only: the kernels carry a digest of what they inline or read
    from other modules (the lane math's source, the parameter table), and compile_kernel compiles afresh
    where a cached one carries another (a table edit would otherwise run a kernel of the old slots)."""
    from mppi_guidance_ros.core.jit import rollout  # noqa: PLC0415

    mppi_jit.compile_kernel()
    assert rollout._compiled_stamp() == rollout.SOURCES_STAMP
    monkeypatch.setattr(rollout, "FLOAT_FIELDS", rollout.FLOAT_FIELDS[::-1])
    assert rollout._sources_stamp() != rollout.SOURCES_STAMP


def test_auto_without_numba_falls_back_to_the_array_path_with_the_reason(caplog, monkeypatch):
    monkeypatch.setattr(mppi_mod, "_AUTO_LOGGED", set())
    monkeypatch.setattr(mppi_jit, "numba_status", lambda: (False, "numba is not importable (simulated)"))
    cfg = _config(samples=40, horizon=8)
    with caplog.at_level(logging.INFO, logger=mppi_mod.__name__):
        m = MPPI(cfg, cost_from_config("pursuit", V, R_LA, GAIN), TRAP, V, R_LA, device="cpu")
    assert m.backend == "array"
    assert any("-> array" in r.getMessage() and "simulated" in r.getMessage() for r in caplog.records)


def test_a_cost_term_the_jit_lacks_runs_on_the_array_path_never_silently(monkeypatch):
    cm = cost_from_config(COSTS["weights_all"], V, R_LA, GAIN)
    monkeypatch.setitem(mppi_mod.KERNEL_FEATURES, "jit", mppi_mod.KERNEL_FEATURES["jit"] - {"keep_out"})
    cfg = _config(samples=40, horizon=8)
    m = MPPI(cfg, cm, TRAP, V, R_LA, device="cpu")
    assert m.backend == "array" and "keep_out" in m.fallback_reason
    with pytest.raises(ConfigError, match="keep_out"):
        MPPI(cfg, cm, TRAP, V, R_LA, device="cpu", backend="jit")
    m = MPPI(cfg, cost_from_config("pursuit", V, R_LA, GAIN), TRAP, V, R_LA, device="cpu")
    assert m.backend == "jit"
    m.command((12.0, 0.3, 0.05), TargetState(0, 16.0))
    m.update_config(cfg, cm)  # a run-time cost change to an unsupported term
    assert m.backend == "array" and "keep_out" in m.fallback_reason
    assert np.isfinite(m.command((12.0, 0.3, 0.05), TargetState(0, 16.0)).accel)


def test_bad_backend_names_are_refused():
    cfg = _config(samples=40, horizon=8)
    cm = cost_from_config("pursuit", V, R_LA, GAIN)
    with pytest.raises(ConfigError, match="backend: unknown value 'numba'"):
        MPPI(cfg, cm, TRAP, V, R_LA, device="cpu", backend="numba")


def test_cache_dir_defaults_under_the_user_cache_and_survives_an_unwritable_home(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert mppi_jit._default_cache_dir() == str(tmp_path / "cache" / "mppi_guidance_ros" / "numba")
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    d = mppi_jit._default_cache_dir()
    assert d and not d.startswith(str(blocker))
    import os

    assert os.access(d, os.W_OK)


# -- against the CUDA kernel (skips without CUDA) -------------------------------------------------
@pytest.mark.skipif(not CUDA_OK, reason=f"CUDA backend unavailable: {CUDA_REASON}")
def test_cpu_jit_and_gpu_kernel_first_commands_agree_for_the_same_seed():
    cfg = _config(samples=2048, horizon=60, warmup_iterations=3, lambda_=1000.0)
    cm = cost_from_config("pursuit", V, R_LA, GAIN)
    jit = MPPI(cfg, cm, TRAP, V, R_LA, device="cpu", seed=21, backend="jit")
    ker = MPPI(cfg, cm, TRAP, V, R_LA, device="cuda", seed=21, backend="kernel")
    n_gpu = ker._kernel.sample_noise(0).get().astype(np.float64)
    # The same stream up to float32 rounding and CUDA's fast __logf, whose absolute error (~4e-7)
    # grows in sqrt(-2 ln u1) as u1 -> 1 (small radii): a few elements differ by up to ~1e-3 sigma.
    err = np.abs(jit._jit.sample_noise(0) - n_gpu) / cfg.noise_sigma
    assert np.quantile(err, 0.999) < 2e-6 and err.max() < 1e-2, (np.quantile(err, [0.5, 0.999]), err.max())
    state = (12.0, 0.3, 0.05)
    target = _target(TRAP, state)
    a, b = jit.command(state, target, WIND), ker.command(state, target, WIND)
    np.testing.assert_allclose(b.control_sequence, a.control_sequence, rtol=0, atol=2e-3 * cfg.noise_sigma)
    assert math.isclose(b.min_cost, a.min_cost, rel_tol=1e-3)
    assert math.isclose(b.mean_cost, a.mean_cost, rel_tol=1e-3)


def test_jit_picks_up_run_time_changes_of_config_cost_and_path():
    cfg = _config(samples=100, horizon=21)
    ref, jit = _pair("pursuit", TRAP, cfg)
    state = (12.0, 0.3, 0.05)
    target, u, noise = _inputs(TRAP, state, cfg, np.random.default_rng(4))
    jit.command(state, target, WIND)  # parameters cached
    cfg2 = MPPIConfig(**{**cfg.__dict__, "lambda_": 7.0, "a_max": 12.0, "control_weight": 0.5})
    cm2 = cost_from_config(COSTS["weights_all"], V, R_LA, GAIN)
    jit.update_config(cfg2, cm2)
    ref2 = MPPI(cfg2, cm2, TRAP, V, R_LA, device="cpu", backend="array")
    S_ref, du = ref2.rollout_costs(state, target, WIND, u, noise)
    S, u_new, _ = jit._jit.iterate(state, target, WIND, u, noise)
    assert _rel(S, S_ref) < 1e-9
    np.testing.assert_allclose(u_new, ref2.update_sequence(u, du, S_ref)[0], rtol=0, atol=1e-9)
    jit.cost.path_distance = 3.0  # an in-place change of the cost model
    ref2.cost = jit.cost
    assert _rel(jit._jit.rollout_costs(state, target, WIND, u, noise),
                ref2.rollout_costs(state, target, WIND, u, noise)[0]) < 1e-9
    jit.set_path(ZIG)
    ref2.set_path(ZIG)
    t2 = _target(ZIG, (1.0, 0.2, 0.0))
    assert _rel(jit._jit.rollout_costs((1.0, 0.2, 0.0), t2, WIND, u, noise),
                ref2.rollout_costs((1.0, 0.2, 0.0), t2, WIND, u, noise)[0]) < 1e-9
