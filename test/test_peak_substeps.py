"""The peak between samples (``cost_to_go.peak_substeps``; core/cost_to_go.py, "The peak between samples").

The path distance of a polyline has a kink on the bisector inside a corner. A step that crosses it has
its largest distance between its two samples. Analytic values on a right-angle corner: the chord from
(7, 1.5) to (9, 4) crosses the bisector y = 10 - x at a third of the way, (23/3, 7/3), where the
distance is 7/3 m; at its ends it is 1.5 and 1 m. The jit's costs are the array path's with the
substeps on (the CUDA kernel's: test_kernel_package.py on the host, test_gpu_backend.py on a GPU). And the wind envelope's worst case up to 0.7 V: measured at the samples
alone the optimiser picks a corner cut whose kink falls between them.
"""

import math
import os
import sys

import numpy as np
import pytest

from mppi_guidance_ros.core import mppi_jit
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig, rollout_peak
from mppi_guidance_ros.core.path import Path, TargetState

V, A, R_LA = 10.0, 30.0, 5.0
CORNER = Path([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
NUMBA_OK, NUMBA_REASON = mppi_jit.numba_status()


def _peak(n, done=None):
    pa = CORNER.arrays(np)
    px, py = np.array([[9.0]]), np.array([[4.0]])
    d = np.zeros((1, 1), dtype=bool) if done is None else done
    return float(rollout_peak(pa, (7.0, 1.5), px, py, d, n)[0])


def test_the_peak_of_a_step_across_the_corners_bisector_is_found_between_its_samples():
    assert _peak(1) == pytest.approx(1.0)           # the step's end alone (the start is the present state)
    assert _peak(3) == pytest.approx(7.0 / 3.0)     # f = 1/3 is the crossing itself
    assert _peak(4) == pytest.approx(2.125)         # f = 1/4: (7.5, 2.125), leg 1's distance there
    # more points close in on the kink: within the spacing (the distance is 1-Lipschitz)
    spacing = math.hypot(2.0, 2.5) / 16
    assert 7.0 / 3.0 - spacing <= _peak(16) <= 7.0 / 3.0 + 1e-12


def test_the_peak_counts_the_completing_step_and_nothing_after_it():
    pa = CORNER.arrays(np)
    # two steps: across the bisector, then far off; the rollout completes at the first
    px, py = np.array([[9.0], [20.0]]), np.array([[4.0], [4.0]])
    done = np.array([[True], [True]])
    assert float(rollout_peak(pa, (7.0, 1.5), px, py, done, 3)[0]) == pytest.approx(7.0 / 3.0)
    done[0, 0] = False   # completing at the second step: its chord (out to 10 m off) counts
    assert float(rollout_peak(pa, (7.0, 1.5), px, py, done, 3)[0]) == pytest.approx(10.0)


@pytest.mark.parametrize("bad", [0, 17, 2.5, True, "4", -1])
def test_bad_peak_substeps_are_refused_naming_the_field_and_the_value(bad):
    why = r"is outside \[1, 16\]" if isinstance(bad, int) and not isinstance(bad, bool) else "expected an integer"
    with pytest.raises(ConfigError, match=rf"cost.cost_to_go.peak_substeps: .*{why}"):
        cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 1.0, "peak_substeps": bad}}, V, R_LA, 1.0)


def _mppi(backend, n):
    cm = cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0, "peak_substeps": n}}, V, R_LA, 1.0)
    cfg = MPPIConfig(samples=67, horizon=11, control_dt=0.2, lambda_=1.0)   # long steps: kinks between samples
    return MPPI(cfg, cm, CORNER, V, R_LA, backend=backend)


@pytest.mark.skipif(not NUMBA_OK, reason=f"JIT backend unavailable: {NUMBA_REASON}")
def test_the_jits_costs_are_the_array_paths_with_the_substeps_and_they_move_the_costs():
    grid = value_grid(CORNER, (0.0, 4.0), V, A, R_LA, CostToGoSettings(cell=0.5, heading_cell=15.0, margin=3.0))
    rng = np.random.default_rng(7)
    state, target, wind = (6.5, 0.8, 0.6), TargetState(0, 9.0), (0.0, 4.0)   # cutting into the corner
    u = np.clip(rng.normal(0.0, 10.0, 11), -30.0, 30.0)
    noise = rng.normal(0.0, 15.0, (11, 67))
    out = {}
    for n in (1, 3):
        ref, jit = _mppi("array", n), _mppi("jit", n)
        assert jit.backend == "jit"
        for g in (grid, PEAK_ONLY):   # the grid's value at the end, and before a grid the peak alone
            ref.value_grid = jit.value_grid = g
            S_ref, _ = ref.rollout_costs(state, target, wind, u, noise)
            S = jit._jit.iterate(state, target, wind, u, noise)[0]
            assert np.max(np.abs(S - S_ref) / np.abs(S_ref)) < 1e-9
        out[n] = S_ref
    # the peak alone (w N peak, w N = 33): the points between the samples raise it where a step crosses the kink
    assert np.all(out[3] >= out[1] - 1e-9) and np.any(out[3] > out[1] + 1.0)


@pytest.mark.skipif(not NUMBA_OK, reason=f"JIT backend unavailable: {NUMBA_REASON} (the seeds' flights are the jit's)")
def test_the_envelopes_worst_case_up_to_0_7_v_stays_below_2_m_once_the_peak_is_measured_between_samples():
    """The wind envelope's trapezoid at 0.7 V towards 90 deg, seeds 1 and 7, MPPI robust as the study flies it
    (the jit, the study's backend on the CPU): with the peak at the samples alone it cuts the (30, 20) corner 2.10
    and 2.15 m deep; measured at 4 points of every step, 1.93 and 1.91 m (the best possible there is 1.88 m;
    docs/RESULTS.md, "The peak between samples")."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import wind_envelope as we  # noqa: PLC0415

    scn = we.case_scenario(we.find_case("trapezoid", 0.7, 90), ["mppi_robust"])
    run = scn.runs[0]
    assert run.cost.cost_to_go_settings.peak_substeps == 4
    for seed in (1, 7):
        out = {}
        for n in (1, 4):
            r, _ = we.fly(scn, we.with_cost_to_go(run, peak_substeps=n), seed=seed, backend="jit")
            assert r.completed
            out[n] = r.max_cross_track_error
        assert out[4] < 1.95 and out[1] > 2.05, (seed, out)


def test_the_array_path_skips_only_chords_that_cannot_raise_the_peak():
    """On NumPy the chord points are evaluated only where the nearest segment changes along the step (as the
    jit and the kernel do): the peak equals the one over every chord, with and without the nearest-leg window."""
    from mppi_guidance_ros.core.path import Path, nearest_segment, window_start  # noqa: PLC0415

    path = Path([[0, 0], [6, 0], [9, 5], [14, 5], [16, 0], [24, 2], [27, 6]])
    pa = path.arrays(np)
    rng = np.random.default_rng(5)
    n, k, dt = 30, 400, 0.05
    psi = 0.3 + np.cumsum(rng.normal(0.0, 0.4, (n, k)), axis=0)
    px = 0.5 + np.cumsum(10.0 * dt * np.cos(psi), axis=0)
    py = 0.2 + np.cumsum(10.0 * dt * np.sin(psi), axis=0)
    done = np.zeros((n, k), bool)
    done[20:, :50] = True
    seg = np.minimum(np.arange(n)[:, None] // 5 + np.zeros((1, k), np.int64), path.n_segments - 1)
    s = np.full((n, k), 1.0)
    for lo, hi in ((None, None), (window_start(pa, seg, s, 10.0), seg)):
        got = rollout_peak(pa, (0.5, 0.2), px, py, done, 4, lo, hi)
        before = (np.cumsum(done, axis=0) - done) == 0
        qx, qy = np.vstack([np.full((1, k), 0.5), px[:-1]]), np.vstack([np.full((1, k), 0.2), py[:-1]])
        want = (nearest_segment(pa, px, py, index=False, lo=lo, hi=hi)[0] * before).max(axis=0)
        for i in range(1, 4):
            f = i / 4
            d = nearest_segment(pa, qx + f * (px - qx), qy + f * (py - qy), index=False, lo=lo, hi=hi)[0]
            want = np.maximum(want, (d * before).max(axis=0))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
