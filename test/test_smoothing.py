"""The plan's Savitzky-Golay smoothing (core/smoothing.py, ``mppi.savgol_*``): the filter's analytic weights,
polynomials kept, the history of commands given, and every engine that flies it smoothing the same plan."""

import numpy as np
import pytest

from mppi_guidance_ros.core import mppi_jit
from mppi_guidance_ros.core.backend import cuda_status
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState
from mppi_guidance_ros.core.smoothing import PlanSmoother, savgol_weights
from mppi_guidance_ros.core.validation import ConfigError

V, R_LA = 10.0, 5.0
PATH = Path([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0]])
NUMBA_OK = mppi_jit.numba_status()[0]


def test_the_weights_are_savitzky_golays():
    np.testing.assert_allclose(savgol_weights(5, 2) * 35.0, [-3.0, 12.0, 17.0, 12.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(savgol_weights(7, 3) * 21.0, [-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0], atol=1e-12)
    np.testing.assert_allclose(savgol_weights(9, 0), np.full(9, 1.0 / 9.0), atol=1e-15)   # a moving mean
    for w, o in ((5, 2), (9, 2), (15, 4)):
        assert savgol_weights(w, o).sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("window, order", [(9, 2), (15, 3), (5, 1)])
def test_a_polynomial_of_the_filters_degree_is_kept_and_noise_is_damped(window, order):
    s = PlanSmoother(window, order)
    h = window // 2
    t = np.arange(-h, 30, dtype=float)
    p = np.polynomial.polynomial.polyval(t, np.arange(1.0, order + 2.0) * 0.1)
    s.history = p[:h].copy()
    out = s.smooth(p[h:])
    np.testing.assert_allclose(out[:30 - h], p[h:30], rtol=0, atol=1e-9 * np.abs(p).max())   # (the end is held)
    noise = np.random.default_rng(0).normal(0.0, 10.0, 200)
    s.reset()
    assert np.std(np.diff(s.smooth(noise))) < 0.6 * np.std(np.diff(noise))


def test_the_history_holds_the_last_commands_given():
    s = PlanSmoother(7, 2)
    np.testing.assert_array_equal(s.history, np.zeros(3))
    for c in (1.0, 2.0, 3.0, 4.0):
        s.given(c)
    np.testing.assert_array_equal(s.history, [2.0, 3.0, 4.0])
    s.reset()
    np.testing.assert_array_equal(s.history, np.zeros(3))


def _mppi(backend, **kw):
    cfg = MPPIConfig(samples=96, horizon=12, warmup_iterations=2, **kw)
    return MPPI(cfg, cost_from_config({"cost": "wind_track"}, V, R_LA, 2.0), PATH, V, R_LA, backend=backend,
                device="cuda" if backend == "kernel" else "cpu")


@pytest.mark.parametrize("backend", ["array", "jit", "kernel"])
def test_the_smoothed_plan_flies_and_is_the_warm_start(backend):
    """The same noise with and without the filter: the smoothed plan is the filter of the plain one (the first
    step), its first element is the command, the next step starts from it, and the history is the commands; a
    second step flies from that warm start. The kernel filters on the device, in float32 (test_kernel_smoothing.py)."""
    if backend == "jit" and not NUMBA_OK:
        pytest.skip("numba")
    if backend == "kernel" and not cuda_status()[0]:
        pytest.skip(f"CUDA backend unavailable: {cuda_status()[1]}")
    plain, smooth = _mppi(backend), _mppi(backend, savgol_window=7, savgol_order=2)
    state, ts = (5.0, 2.0, 0.2), TargetState(0, 8.0)
    r0, r1 = plain.command(state, ts, (1.0, -2.0)), smooth.command(state, ts, (1.0, -2.0))
    want = np.clip(PlanSmoother(7, 2).smooth(r0.control_sequence), -30.0, 30.0)
    tol = 1e-5 * 30.0 if backend == "kernel" else 1e-12
    np.testing.assert_allclose(r1.control_sequence, want, rtol=0, atol=tol)
    assert r1.accel == pytest.approx(want[0], abs=tol) and smooth.last_command == r1.accel
    np.testing.assert_array_equal(smooth.smoother.history, [0.0, 0.0, r1.accel])
    np.testing.assert_allclose(smooth.sequence(), np.r_[want[1:], want[-1]], atol=tol)   # the warm start
    # the next step starts from the smoothed warm start: the same as a plain instance handed that plan
    plain.set_sequence(smooth.sequence())
    plain.last_command = smooth.last_command
    r2, r3 = plain.command(state, ts, (1.0, -2.0)), smooth.command(state, ts, (1.0, -2.0))
    history = np.array([0.0, 0.0, r1.accel])
    want2 = np.clip(_smoothed(history, r2), -30.0, 30.0)
    np.testing.assert_allclose(r3.control_sequence, want2, rtol=0, atol=tol)
    smooth.reset()
    np.testing.assert_array_equal(smooth.smoother.history, np.zeros(3))


def _smoothed(history, res):
    s = PlanSmoother(7, 2)
    s.history = history.copy()
    return s.smooth(res.control_sequence)


def test_bad_filters_are_refused_by_name_and_every_engine_flies_a_good_one():
    with pytest.raises(ConfigError, match=r"mppi\.savgol_window: must be 0 \(off\) or odd and >= 3, got 8"):
        MPPIConfig(savgol_window=8).validated()
    with pytest.raises(ConfigError, match=r"mppi\.savgol_order: must be below savgol_window \(5\), got 5"):
        MPPIConfig.from_dict({"savgol_window": 5, "savgol_order": 5})
    from mppi_guidance_ros.core.settings import refused_values  # noqa: PLC0415

    for engine in ("jit", "kernel", "batched_cpu", "batched_cuda"):
        assert refused_values(MPPIConfig(savgol_window=5), engine) == {}
