"""Cost model (eqs. 12-13) and the MPPI iteration (eqs. 6-8)."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState

TRAP = Path([[0, 0], [20, 0], [30, 20], [0, 20]])


def _stage(cm, path, x, y, psi, tx, ty, seg, a=0.0):
    pa = path.arrays(np)
    f = np.float64
    return float(cm.stage(pa, f(x), f(y), f(psi), f(tx), f(ty), np.int64(seg), f(a)))


def test_pursuit_cost_is_eq12():
    cm = cost_from_config({"cost": "pursuit"}, airspeed=10.0, look_ahead=5.0, pursuit_gain=2.0)
    # sigma - psi = 0.3 rad: (1 / t_go) (k V / t_go * 0.3)^2 = 2 * (40 * 0.3)^2.
    c = _stage(cm, TRAP, 0, 0, 0.0, 5 * math.cos(0.3), 5 * math.sin(0.3), 0)
    assert math.isclose(c, 2.0 * (40.0 * 0.3) ** 2, rel_tol=1e-12)


def test_complex_cost_is_eq13_with_the_path_direction_as_heading_reference():
    cm = cost_from_config("complex", airspeed=10.0, look_ahead=5.0, pursuit_gain=2.0)
    # UAV 2 m left of segment 1 heading 0.2 rad, target at (7, 0): 2 + 0.1 * hypot(5, 2) + 0.2.
    c = _stage(cm, TRAP, 2.0, 2.0, 0.2, 7.0, 0.0, 0)
    assert math.isclose(c, 2.0 + 0.1 * math.hypot(5.0, 2.0) + 0.2, rel_tol=1e-12)
    # On segment 2 the reference is that segment's angle atan2(20, 10).
    c2 = _stage(cm, TRAP, 25.0, 10.0, 1.0, 27.0, 14.0, 1)
    assert math.isclose(c2, 0.1 * math.hypot(2, 4) + abs(1.0 - math.atan2(20, 10)), rel_tol=1e-12)


def test_weighted_terms_los_squared_control_and_keep_out():
    cfg = {"cost": "weights", "heading_error": {"weight": 2.0, "reference": "los", "form": "squared"},
           "control_effort": 0.5, "keep_out": {"penalty": 1000.0, "zones": [[1.0, 1.0, 0.5]]}}
    cm = cost_from_config(cfg, 10.0, 5.0, 2.0)
    c = _stage(cm, TRAP, 0.0, 0.0, 0.0, 3.0, 3.0, 0, a=4.0)
    assert math.isclose(c, 2.0 * (math.pi / 4) ** 2 + 0.5 * 16.0, rel_tol=1e-12)
    inside = _stage(cm, TRAP, 1.2, 1.0, 0.0, 4.2, 1.0, 0)
    assert math.isclose(inside, 1000.0, rel_tol=1e-12)


@pytest.mark.parametrize("cfg,field", [
    ({"cost": "fancy"}, "cost.cost"),
    ({"cost": "weights"}, "cost: all weights are zero"),
    ({"cost": "weights", "path_distance": -1}, "cost.path_distance"),
    ({"cost": "weights", "heading_error": {"reference": "north"}}, "cost.heading_error.reference"),
    ({"cost": "pursuit", "bogus": 1}, "cost: unknown key"),
    ({"cost": "weights", "keep_out": {"zones": [[0, 0, -1]]}}, "cost.keep_out.zones[0]"),
    ({"cost": "wind_track", "completion": "pause"}, "cost.completion"),
])
def test_bad_cost_config(cfg, field):
    with pytest.raises(ConfigError) as e:
        cost_from_config(cfg, 10.0, 5.0, 2.0)
    assert str(e.value).startswith(field)


def test_completion_stop_ends_the_costs_and_hold_repeats_the_completing_step():
    """Three samples, five steps: sample 0 completes at step 2, sample 1 at step 4, sample 2 never."""
    q = np.array([[1.0, 10.0, 100.0], [2.0, 20.0, 200.0], [3.0, 30.0, 300.0], [4.0, 40.0, 400.0],
                  [5.0, 50.0, 500.0]])
    done = np.zeros_like(q, dtype=bool)
    done[2:, 0] = True          # stays inside: done from its completing step on
    done[4, 1] = True
    stop = cost_from_config({"cost": "wind_track", "completion": "stop"}, 10.0, 5.0, 2.0).complete_mask(q, done)
    hold = cost_from_config({"cost": "wind_track"}, 10.0, 5.0, 2.0).complete_mask(q, done)
    np.testing.assert_array_equal(stop[:, 0], [1, 2, 0, 0, 0])
    np.testing.assert_array_equal(hold[:, 0], [1, 2, 3, 3, 3])
    np.testing.assert_array_equal(stop[:, 1], [10, 20, 30, 40, 0])
    np.testing.assert_array_equal(hold[:, 1], [10, 20, 30, 40, 50])
    np.testing.assert_array_equal(stop[:, 2], q[:, 2])
    np.testing.assert_array_equal(hold[:, 2], q[:, 2])
    # a step that leaves the circle again after completing is still done (the first completion counts)
    done[3, 0] = False
    np.testing.assert_array_equal(hold[:, 0], cost_from_config({"cost": "wind_track"}, 10.0, 5.0, 2.0)
                                  .complete_mask(q, done)[:, 0])
    # the presets: the paper's stop, robust holds; describe() names a rule that is not the preset's
    for kind, rule in (("pursuit", "stop"), ("complex", "stop"), ("robust", "hold")):
        cm = cost_from_config(kind, 10.0, 5.0, 2.0)
        assert cm.completion == rule and "completion" not in cm.describe()
        assert ("completion:hold" in cm.features()) == (rule == "hold")
    held = cost_from_config({"cost": "complex", "completion": "hold"}, 10.0, 5.0, 2.0)
    assert held.describe()["completion"] == "hold"


def test_completion_hold_charges_a_sideways_entry_into_the_final_circle():
    """The end of the mission (RESULTS.md): two rollouts reach the final waypoint's R_la circle, one
    along the last leg after 10 steps, one at once, sideways, 4 m off the line on a course 60 degrees
    off the leg's. With stop the sideways one costs nothing (its costs end at its first step); with
    hold it pays its off-line state for the whole horizon and the one on the line wins."""
    path = Path([[0.0, 0.0], [20.0, 0.0]])
    pa = path.arrays(np)
    n = 20
    t = np.arange(n)
    # on the line: x from 10 at 0.5 m per step, done once within 5 m of (20, 0)
    x_on, y_on = 10.0 + 0.5 * (t + 1), np.zeros(n)
    # sideways: inside the circle from its first step, 4 m left of the line
    x_sw, y_sw = 16.6 + 0.5 * (t + 1), np.full(n, 4.0)
    px, py = np.stack([x_on, x_sw], 1), np.stack([y_on, y_sw], 1)
    psi = np.stack([np.zeros(n), np.full(n, math.radians(-60.0))], 1)
    seg, tx, ty = np.zeros((n, 2), np.int64), np.full((n, 2), 20.0), np.zeros((n, 2))
    done = (px - 20.0) ** 2 + py ** 2 <= 25.0
    assert np.argmax(done[:, 1]) == 0 and np.argmax(done[:, 0]) == 9
    totals = {}
    for rule in ("stop", "hold"):
        cm = cost_from_config({"cost": "wind_track", "completion": rule}, 10.0, 5.0, 2.0)
        q = cm.stage(pa, px, py, psi, tx, ty, seg, np.zeros((n, 2)))
        totals[rule] = cm.complete_mask(q, done).sum(axis=0)
    assert totals["stop"][1] < totals["stop"][0]
    assert totals["hold"][0] < totals["hold"][1]


def _mppi(cost="pursuit", K=256, N=30, seed=0, **kw):
    cfg = MPPIConfig(samples=K, horizon=N, control_dt=0.05, lambda_=kw.pop("lam", 100.0),
                     noise_sigma=10.0, nu=1000.0, control_weight=kw.pop("R", 0.01), a_max=30.0)
    cm = cost_from_config(cost, 10.0, 5.0, 2.0)
    return MPPI(cfg, cm, TRAP, 10.0, 5.0, seed=seed, **kw)


def test_zero_noise_reproduces_the_nominal_rollout():
    m = _mppi("complex")
    u = np.linspace(-5, 5, m.config.horizon)
    state, ts = (1.0, 0.5, 0.1), TargetState(0, 0.0)
    S, du = m.rollout_costs(state, ts, (-1.0, 0.5), u, np.zeros((m.config.horizon, m.config.samples)))
    assert np.all(du == 0.0) and np.all(S == S[0])
    # The same cost, computed by hand along the predicted nominal trajectory.
    traj = m.predict(state, (-1.0, 0.5), u)
    from mppi_guidance_ros.core.path import VirtualTarget
    vt = VirtualTarget(TRAP, 5.0)
    total = 0.0
    for k in range(1, m.config.horizon + 1):
        st = vt.update(traj[k, 0], traj[k, 1])
        tx, ty = vt.point
        total += _stage(m.cost, TRAP, traj[k, 0], traj[k, 1], traj[k, 2], tx, ty, st.seg, u[k - 1])
    r = m.config.control_weight
    assert math.isclose(S[0], total + 0.5 * r * float(u @ u), rel_tol=1e-10)
    u_new, w = m.update_sequence(u, du, S)
    np.testing.assert_array_equal(u_new, u)


def test_weights_sum_to_one_and_favour_low_cost():
    m = _mppi()
    S = np.array([5.0, 1.0, 3.0, 1.0 + 100.0 * math.log(2.0)])
    w = m.weights(S)
    assert math.isclose(w.sum(), 1.0, rel_tol=1e-12)
    assert w.argmax() == 1 and math.isclose(w[1] / w[3], 2.0, rel_tol=1e-12)  # lambda = 100
    big = m.weights(np.array([1e6, 1e6 + 1.0]))  # min-cost baseline: no underflow
    assert np.all(np.isfinite(big)) and math.isclose(big.sum(), 1.0)


def test_update_is_the_weighted_mean_of_perturbations_and_respects_limits():
    m = _mppi()
    rng = np.random.default_rng(3)
    u = np.zeros(m.config.horizon)
    noise = rng.normal(0, 40.0, (m.config.horizon, m.config.samples))
    S, du = m.rollout_costs((0.0, 0.0, 0.0), TargetState(), (0, 0), u, noise)
    assert np.all(np.abs(u[:, None] + du) <= 30.0 + 1e-12)  # sampled controls saturated
    u_new, w = m.update_sequence(u, du, S)
    np.testing.assert_allclose(u_new, (du * w).sum(axis=1), atol=1e-12)
    assert np.all(np.abs(u_new) <= 30.0 + 1e-12)


def test_fixed_seed_gives_identical_output_and_ess_in_range():
    def run(seed):
        m = _mppi(seed=seed)
        out = []
        for _ in range(5):
            r = m.command((0.0, 1.0, 0.2), TargetState(0, 2.0))
            out.append((r.accel, r.min_cost, r.mean_cost, r.ess))
            assert 1.0 <= r.ess <= m.config.samples
            assert r.optimal_trajectory.shape == (m.config.horizon + 1, 3)
            assert r.min_cost <= r.mean_cost
        return out
    assert run(5) == run(5)
    assert run(5) != run(6)


def test_mppi_turns_toward_the_target_and_anticipates_the_corner():
    m = _mppi("pursuit", K=1024, N=20)
    # Target to the left: first command turns left.
    r = m.command((0.0, 0.0, -0.5), TargetState(0, 5.0))
    assert r.accel > 0
    # Near the sharp corner at (30, 20) heading NE, MPPI commands a left turn
    # before the target switches segment (pursuit guidance would command ~0 there).
    m = _mppi("pursuit", K=1024, N=20)
    sx, sy = 27.0, 14.0
    seg, s = TRAP.locate(28.5, 17.0)
    heading = TRAP.heading[1]
    for _ in range(5):
        r = m.command((sx, sy, heading), TargetState(seg, s))
    assert r.accel > 5.0


def test_config_validation_and_runtime_update():
    with pytest.raises(ConfigError, match="mppi.samples"):
        MPPIConfig(samples=0).validated()
    with pytest.raises(ConfigError, match="mppi.lambda"):
        MPPIConfig(lambda_=-1.0).validated()
    with pytest.raises(ConfigError, match="mppi.noise_sigma"):
        MPPIConfig.from_dict({"noise_sigma": 0.0})
    with pytest.raises(ConfigError, match="unknown key"):
        MPPIConfig.from_dict({"temperature": 1.0})
    m = _mppi()
    from dataclasses import replace
    m.update_config(replace(m.config, lambda_=5.0, a_max=10.0))
    assert m.config.lambda_ == 5.0
    with pytest.raises(ConfigError, match="structural"):
        m.update_config(replace(m.config, samples=8))
    assert m.config.samples == 256


def test_candidate_trajectories_are_the_sampled_rollouts():
    m = _mppi(K=64, N=10)
    assert m.candidate_trajectories(8) is None  # not kept unless asked for
    m.keep_rollouts = True
    noise = np.random.default_rng(0).normal(0, 10.0, (10, 64))
    m.rollout_costs((1.0, 2.0, 0.3), TargetState(), (0.5, 0.0), m.u, noise)
    c = m.candidate_trajectories(8)
    assert c.shape == (8, 11, 2) and np.all(c[:, 0] == (1.0, 2.0))
    # Sample 0 is the rollout of its perturbed (saturated) controls.
    v = np.clip(noise[:, 0], -30.0, 30.0)
    traj = m.predict((1.0, 2.0, 0.3), (0.5, 0.0), v)
    np.testing.assert_allclose(c[0], traj[:, :2], atol=1e-12)
