"""The fused CUDA kernel's wind terms (course-referenced heading error, course or track, progress) against the
float64 NumPy array path; skipped without CUDA."""

import math
import zlib

import numpy as np
import pytest

from test_gpu_backend import SCENES, _assert_costs_close, _config, _inputs, needs_cuda  # noqa: I001

from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI

V, R_LA, GAIN = 10.0, 5.0, 2.0
COSTS = {
    "robust": {"cost": "wind_track"},
    "course_squared_progress_path": {"cost": "weights", "path_distance": 1.0, "progress": 3.0,
                                     "heading_error": {"weight": 2.0, "reference": "course", "form": "squared"}},
    "progress_target_only": {"cost": "weights", "progress": {"weight": 1.0, "reference": "target"}},
    # the track reference without the path-distance term: the kernel finds the nearest segment for it alone
    "track_only": {"cost": "weights", "heading_error": {"weight": 1.0, "reference": "track"}},
    # the completion rule (the "final" scene completes inside the horizon): robust holds by default
    "robust_stop": {"cost": "wind_track", "completion": "stop"},
    "complex_hold_terminal": {"cost": "complex", "completion": "hold", "terminal_weight": 3.0},
}


@needs_cuda
@pytest.mark.parametrize("group", [1, 8])
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("cost", sorted(COSTS))
def test_kernel_wind_terms_match_numpy(cost, scene, group):
    from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel  # noqa: PLC0415

    path, state = SCENES[scene]
    cfg = _config(control_weight=0.01)
    cm = cost_from_config(COSTS[cost], V, R_LA, GAIN)
    ref = MPPI(cfg, cm, path, V, R_LA, device="cpu", backend="array")
    ker = MPPI(cfg, cm, path, V, R_LA, device="cuda", backend="auto")
    assert ker.backend == "kernel" and ker.fallback_reason is None   # no fallback: the kernel has the terms
    ker._kernel = FusedMPPIKernel(ker, group=group)
    ker._kernel.reset()
    rng = np.random.default_rng(zlib.crc32(f"wind/{cost}/{scene}".encode()))
    target, u, noise = _inputs(path, state, cfg, rng)
    for wind in ((0.0, 0.0), (-7.0, 4.0), (0.0, 9.0)):
        S_ref, _ = ref.rollout_costs(state, target, wind, u, noise)
        S_ker = ker._kernel.rollout_costs(state, target, wind, u, noise)
        _assert_costs_close(S_ker, S_ref)


@needs_cuda
def test_kernel_robust_cost_completes_the_trapezoid_in_a_strong_cross_wind():
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind")
    res = run_closed_loop(scn, scn.run("mppi_robust"), device="cuda", backend="auto")
    assert res.completed and res.time_to_complete < 60.0 and math.isfinite(res.max_cross_track_error)
