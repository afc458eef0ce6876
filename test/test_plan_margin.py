"""``mppi.plan_margin``: the plan (the nominal sequence) may exceed ``a_max`` by a fraction of it, while
the rollouts and the command are clipped to ``a_max``.

Without it the update is a weighted mean of clipped samples, so a plan at the limit lies just inside it
(the wind envelope's line start-up flew 29.5-29.95 m/s^2 where NPFG flew 30, RESULTS.md "The plan margin").
The CPU backends here; the kernel's equality with NumPy is in test_gpu_backend.py (CUDA) and on the host in
test_kernel_package.py; the refusals of the batched engines in test_wind_guidance.py and test_fleet.py.
"""

import dataclasses
import math

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig, saturated_columns
from mppi_guidance_ros.core.mppi_jit import numba_status
from mppi_guidance_ros.core.path import Path, TargetState

V, R_LA = 10.0, 5.0
LINE = Path([[0.0, 0.0], [60.0, 0.0]])
# 4 m left of the line, heading 60 deg away from it: the best first move is the full right turn
AWAY = (10.0, 4.0, math.pi / 3)
JIT = pytest.mark.skipif(not numba_status()[0], reason=f"JIT backend unavailable: {numba_status()[1]}")


def _mppi(margin, backend="array", **kw):
    cfg = MPPIConfig(**{**dict(samples=512, horizon=20, control_dt=0.05, lambda_=1.0, noise_sigma=10.0,
                               control_weight=1e-4, warmup_iterations=10, saturated_samples=True,
                               saturated_prefixes=3, plan_margin=margin), **kw})
    return MPPI(cfg, cost_from_config("wind_track", V, R_LA, 1.0), LINE, V, R_LA, backend=backend, seed=3)


def test_plan_margin_is_validated_by_name():
    for bad, why in ((-0.1, r"-0.1 is outside \[0, 1\]"), (1.5, r"1.5 is outside \[0, 1\]"),
                     (float("nan"), "must be finite, got nan"), (True, "expected a number, got True"),
                     ("0.1", "expected a number, got '0.1'")):
        with pytest.raises(ConfigError, match=r"mppi.plan_margin: " + why):
            MPPIConfig.from_dict({"plan_margin": bad})
    c = MPPIConfig.from_dict({"plan_margin": 0.25, "a_max": 20.0})
    assert c.a_plan == 25.0 and MPPIConfig().a_plan == MPPIConfig().a_max


def test_saturated_samples_stay_the_full_turns_with_a_margin():
    """The saturated columns are +-2 a_plan: clipped to the plan's bound, then to a_max, they are exactly the
    full turns whatever the plan within +-a_plan (also a plan at the far bound)."""
    cfg = MPPIConfig(horizon=20, saturated_samples=True, saturated_prefixes=3, plan_margin=0.3)
    cols = saturated_columns(cfg)
    for u in (np.full(20, -cfg.a_plan), np.full(20, cfg.a_plan), np.linspace(-cfg.a_plan, cfg.a_plan, 20)):
        v = np.clip(np.clip(u[:, None] + cols, -cfg.a_plan, cfg.a_plan), -cfg.a_max, cfg.a_max)
        np.testing.assert_array_equal(v[:, 0], cfg.a_max)
        np.testing.assert_array_equal(v[:, 1], -cfg.a_max)
        np.testing.assert_array_equal(v[:5, 2], cfg.a_max)     # the first prefix pair: 5 steps
        np.testing.assert_array_equal(v[5:, 2], np.clip(u[5:], -cfg.a_max, cfg.a_max))   # then the plan, flown


@pytest.mark.parametrize("backend", ["array", pytest.param("jit", marks=JIT)])
def test_a_plan_at_the_limit_flies_the_limit_with_a_margin_and_just_inside_it_without(backend):
    """Heading away from the line, every good sample turns right at the limit. Without a margin the
    weighted mean of the clipped samples is strictly inside the limit; with one the plan goes beyond it and
    the command is the limit itself. The plan stays within a_plan, the command, the flown sequence and the
    prediction within a_max (the prediction is the flown sequence's)."""
    a_max = 30.0
    without = _mppi(0.0, backend).command(AWAY, TargetState(0, 5.0))
    assert -a_max < without.accel < -a_max + 2.0, without.accel
    m = _mppi(0.1, backend)
    plans, shift = [], m.shift
    m.shift = lambda: (plans.append(np.array(m.u)), shift())   # the plan before the warm-start shift
    res = m.command(AWAY, TargetState(0, 5.0))
    assert res.accel == -a_max
    plan = plans[0]
    assert plan[0] < -a_max and np.all(np.abs(m.u) <= m.config.a_plan + 1e-9)
    assert np.all(np.abs(res.control_sequence) <= a_max)
    np.testing.assert_array_equal(res.control_sequence, np.clip(plan, -a_max, a_max))
    np.testing.assert_array_equal(res.optimal_trajectory, m.predict(AWAY, (0.0, 0.0), res.control_sequence))
    for _ in range(30):     # the plan never leaves +-a_plan, the command never +-a_max
        res = m.command(tuple(res.optimal_trajectory[1]), TargetState(0, 5.0))
        assert abs(res.accel) <= a_max and np.all(np.abs(m.u) <= m.config.a_plan + 1e-9)


def test_update_config_clips_the_plan_to_the_new_bound():
    m = _mppi(0.2)
    m.command(AWAY, TargetState(0, 5.0))
    assert m.u.min() < -30.0
    m.update_config(dataclasses.replace(m.config, plan_margin=0.0))
    assert m.u.min() == -30.0 and m.config.a_plan == 30.0

