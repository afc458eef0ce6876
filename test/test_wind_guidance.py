"""Strong wind: course-referenced heading error, progress term, the robust preset, backend
dispatch for terms a kernel lacks, the L1 and NPFG baselines and the stall watchdog."""

import copy
import math

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import ROBUST_PRESET, cost_from_config
from mppi_guidance_ros.core.l1_guidance import L1Config, L1Guidance, l1_acceleration
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig, missing_features
from mppi_guidance_ros.core.npfg import NPFG, NPFGConfig, bearing_feasibility, feasibility_cutoff
from mppi_guidance_ros.core.path import Path, TargetState
from mppi_guidance_ros.core.stall_watchdog import ERROR, OK, WARN, StallConfig, StallWatchdog, arc_position
from mppi_guidance_ros.core.runner import run_closed_loop
from mppi_guidance_ros.core.scenario import parse_scenario

TRAP = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
V = 10.0
CRAB = math.asin(0.9)  # heading that holds an east track in a 9 m/s wind from the south


def _stage(cm, x, y, psi, tx, ty, seg, wind, a=0.0):
    f = np.float64
    return float(cm.stage(TRAP.arrays(np), f(x), f(y), f(psi), f(tx), f(ty), np.int64(seg), f(a), wind=wind))


def test_course_heading_error_is_zero_when_crabbing_along_the_track():
    course = cost_from_config({"cost": "weights", "heading_error": {"reference": "course"}}, V, 5.0, 2.0)
    heading = cost_from_config({"cost": "weights", "heading_error": {"reference": "path"}}, V, 5.0, 2.0)
    # Crab -64 deg into a 9 m/s wind from the south: ground velocity (4.36, 0) along segment 0.
    assert _stage(course, 3, 0, -CRAB, 8, 0, 0, (0.0, 9.0)) == pytest.approx(0.0, abs=1e-12)
    assert _stage(heading, 3, 0, -CRAB, 8, 0, 0, (0.0, 9.0)) == pytest.approx(CRAB, rel=1e-12)
    # Heading along the path in that wind: course atan2(9, 10) off the path.
    assert _stage(course, 3, 0, 0.0, 8, 0, 0, (0.0, 9.0)) == pytest.approx(math.atan2(9, 10), rel=1e-12)
    # No wind: course = heading, same as the path reference; squared form on segment 1.
    sq = cost_from_config({"cost": "weights", "heading_error": {"reference": "course", "form": "squared"}},
                          V, 5.0, 2.0)
    assert _stage(sq, 25, 10, 1.5, 27, 14, 1, (0.0, 0.0)) == pytest.approx((1.5 - math.atan2(20, 10)) ** 2)


def test_track_reference_is_the_course_against_the_nearest_segment_not_the_targets():
    """Near the (20, 0) corner with the virtual target already on leg 2 (towards (30, 20), 63.4 deg): the
    ``course`` error is measured against leg 2's direction, ``track`` against leg 1's, the segment the
    vehicle is nearest to; past the corner (nearest leg 2) both agree. Outside the corner, where both legs
    are at the waypoint's distance, the later leg is the track."""
    wind = (0.0, 0.0)
    leg2 = math.atan2(20.0, 10.0)
    course = cost_from_config({"heading_error": {"weight": 1.0, "reference": "course"}}, V, 5.0, 2.0)
    track = cost_from_config({"heading_error": {"weight": 1.0, "reference": "track"}}, V, 5.0, 2.0)
    assert track.features() == {"heading_error:track"}
    # flying east on leg 1, 2 m before the corner, target on leg 2
    assert _stage(course, 18.0, 0.0, 0.0, 21.0, 2.0, 1, wind) == pytest.approx(leg2)
    assert _stage(track, 18.0, 0.0, 0.0, 21.0, 2.0, 1, wind) == pytest.approx(0.0)
    # on leg 2, heading along it
    assert _stage(track, 25.0, 10.0, leg2, 27.0, 14.0, 1, wind) == pytest.approx(0.0)
    # the outer wedge of the corner (beyond leg 1's end, before leg 2's start): leg 2 is the track
    assert _stage(track, 21.0, -1.0, leg2, 23.0, 6.0, 1, wind) == pytest.approx(0.0)


def test_progress_term_along_track_and_towards_the_target():
    path_ref = cost_from_config({"cost": "weights", "progress": 2.0}, V, 5.0, 2.0)
    tgt_ref = cost_from_config({"cost": "weights", "progress": {"weight": 1.0, "reference": "target"}},
                               V, 5.0, 2.0)
    # Crabbing: along-track ground speed sqrt(100 - 81) = 4.36 m/s -> 2 * (1 - 0.436).
    assert _stage(path_ref, 3, 0, -CRAB, 8, 0, 0, (0.0, 9.0)) == pytest.approx(2 * (1 - math.sqrt(19) / 10))
    # Tail wind: ground speed above the airspeed, no penalty (clipped at 0); head wind 0.9 V: 0.9.
    assert _stage(path_ref, 3, 0, 0.0, 8, 0, 0, (5.0, 0.0)) == 0.0
    assert _stage(path_ref, 3, 0, 0.0, 8, 0, 0, (-9.0, 0.0)) == pytest.approx(2 * 0.9)
    # Flying back along the path: 1 - (-10)/10 = 2, weighted 2.
    assert _stage(path_ref, 3, 0, math.pi, 8, 0, 0, (0.0, 0.0)) == pytest.approx(4.0)
    # Towards the target: target at 45 deg, heading east in no wind -> 1 - cos(45 deg).
    assert _stage(tgt_ref, 0, 0, 0.0, 3, 3, 0, (0.0, 0.0)) == pytest.approx(1 - math.sqrt(0.5))
    # On segment 0, target behind (the target waits): full penalty and more.
    assert _stage(tgt_ref, 10, 0, 0.0, 5, 0, 0, (0.0, 0.0)) == pytest.approx(2.0)


def test_robust_preset_and_the_paper_presets():
    r = cost_from_config("wind_track", V, 5.0, 2.0)
    assert (r.path_distance, r.target_distance, r.heading_error, r.heading_reference, r.progress,
            r.progress_reference, r.cost_to_go) == (1.0, 0.5, 1.0, "track", 2.0, "target", 0.0)
    assert r.name == "wind_track"
    s = cost_from_config("robust", V, 5.0, 2.0)   # the shipped controller's terms
    assert (s.path_distance, s.target_distance, s.heading_error, s.heading_reference, s.progress,
            s.progress_reference, s.cost_to_go, s.completion) == (
        1.0, ROBUST_PRESET["target_distance"], 1.0, "track", ROBUST_PRESET["progress"]["weight"], "path", 3.0, "hold")
    over = cost_from_config({"cost": "wind_track", "progress": {"weight": 3.0}, "heading_error": {"form": "squared"}},
                            V, 5.0, 2.0)
    assert (over.progress, over.progress_reference, over.heading_form, over.heading_reference) == (
        3.0, "target", "squared", "track")
    # The paper's presets are untouched: no wind terms, and no overrides accepted.
    c = cost_from_config("complex", V, 5.0, 2.0)
    assert (c.path_distance, c.target_distance, c.heading_error, c.heading_reference, c.progress) == (
        1.0, 0.1, 1.0, "path", 0.0)
    with pytest.raises(ConfigError, match=r"^cost: unknown key"):
        cost_from_config({"cost": "complex", "progress": 1.0}, V, 5.0, 2.0)
    with pytest.raises(ConfigError, match=r"^cost.progress.reference"):
        cost_from_config({"cost": "wind_track", "progress": {"reference": "north"}}, V, 5.0, 2.0)
    with pytest.raises(ConfigError, match=r"^cost.heading_error.reference"):
        cost_from_config({"cost": "weights", "heading_error": {"reference": "rail"}}, V, 5.0, 2.0)


def test_backend_dispatch_never_drops_a_term(monkeypatch):
    from mppi_guidance_ros.core import mppi as mppi_mod  # noqa: PLC0415

    robust = cost_from_config("wind_track", V, 5.0, 2.0)
    assert missing_features(robust, "kernel") == [] and missing_features(robust, "jit") == []
    # A kernel without the wind terms (as the CUDA kernel was before them):
    old = mppi_mod.KERNEL_FEATURES["kernel"] - {"heading_error:course", "heading_error:track", "progress",
                                                "progress:target"}
    monkeypatch.setitem(mppi_mod.KERNEL_FEATURES, "kernel", old)
    assert missing_features(robust, "kernel") == ["heading_error:track", "progress:target"]
    assert missing_features(cost_from_config("complex", V, 5.0, 2.0), "kernel") == []
    cfg = MPPIConfig(samples=64, horizon=10)
    # Named explicitly, a backend without the terms is refused, naming them (before any CUDA check).
    with pytest.raises(ConfigError, match=r"^backend: 'kernel' does not implement the cost terms "
                                          r"heading_error:track, progress:target"):
        MPPI(cfg, robust, TRAP, V, 5.0, device="cpu", backend="kernel")
    # The array path evaluates every term: a rollout cost equals the stage costs summed by hand.
    m = MPPI(cfg, robust, TRAP, V, 5.0, device="cpu", backend="array")
    S, _ = m.rollout_costs((0.0, 0.0, -CRAB), TargetState(0, 5.0), (0.0, 9.0), np.zeros(10), np.zeros((10, 64)))
    # Crabbing along segment 0 at 4.36 m/s: course error 0, path distance 0, target 5 m ahead
    # until the UAV reaches the circle, progress 1 - 0.436 per step.
    assert np.all(S == S[0])
    assert S[0] > 10 * (1 - math.sqrt(19) / 10) - 1e-9


def test_corridor_term_is_a_quadratic_wall_outside_the_width():
    c = cost_from_config({"cost": "weights", "corridor": {"weight": 2.0, "width": 1.0}}, V, 5.0, 2.0)
    assert c.term_names() == ["corridor"] and c.describe()["corridor"] == {"weight": 2.0, "width": 1.0}
    assert _stage(c, 3, 0.5, 0.0, 8, 0, 0, (0.0, 0.0)) == 0.0                     # inside: free
    assert _stage(c, 3, -2.5, 0.0, 8, 0, 0, (0.0, 0.0)) == pytest.approx(2 * 1.5 ** 2)
    # outside the corner at (30, 20): the distance is to the vertex, 3 m -> 2 * 2^2
    assert _stage(c, 33, 20, 0.0, 25, 20, 2, (0.0, 0.0)) == pytest.approx(8.0)
    # on top of the robust preset it only adds: robust + 5 max(0, d - 0.5)^2 at d = 2 m
    rc = cost_from_config({"cost": "wind_track", "corridor": {"weight": 5.0, "width": 0.5}}, V, 5.0, 2.0)
    r = cost_from_config("wind_track", V, 5.0, 2.0)
    args = (12, 2.0, 0.1, 15, 0, 0, (0.0, 3.0))
    assert _stage(rc, *args) - _stage(r, *args) == pytest.approx(5.0 * 1.5 ** 2, rel=1e-12)
    with pytest.raises(ConfigError, match=r"^cost.corridor.width"):
        cost_from_config({"cost": "weights", "corridor": {"weight": 1.0, "width": -1}}, V, 5.0, 2.0)
    with pytest.raises(ConfigError, match=r"^cost.corridor: unknown key"):
        cost_from_config({"cost": "weights", "corridor": {"weigth": 1.0}}, V, 5.0, 2.0)
    with pytest.raises(ConfigError, match=r"^cost: unknown key"):       # the paper presets take none
        cost_from_config({"cost": "complex", "corridor": 1.0}, V, 5.0, 2.0)
    # Every engine flies it (test_jit_backend and test_gpu_backend check jit == NumPy and kernel == NumPy
    # for it, as for every row of core/terms.py).
    assert "corridor" in rc.features()
    assert missing_features(rc, "kernel") == [] and missing_features(rc, "jit") == []


def test_l1_is_2_v2_over_l1_sin_eta_with_the_ground_velocity():
    for eta in (0.0, 0.3, -0.7, 1.2):
        a = L1Guidance(V).command(0.0, 0.0, 0.0, 5 * math.cos(eta), 5 * math.sin(eta))
        assert a == pytest.approx(2 * V * V / 5 * math.sin(eta), rel=1e-12)
    # In wind the law uses the ground velocity: heading -CRAB in 9 m/s from the south flies east at
    # 4.36 m/s, so a target straight east needs nothing; one at 30 deg: 2 * 19 / 5 * sin(30 deg).
    g = L1Guidance(V)
    assert g.command(0, 0, -CRAB, 5, 0, (0.0, 9.0)) == pytest.approx(0.0, abs=1e-9)
    assert g.command(0, 0, -CRAB, 5 * math.cos(0.5236), 5 * math.sin(0.5236), (0.0, 9.0)) == pytest.approx(
        2 * 19 / 5 * math.sin(0.5236), rel=1e-4)
    # Behind (eta > 90 deg): full rate, saturated at a_max; the gain scales the law.
    assert L1Guidance(V, a_max=30.0).command(0, 0, 0.0, -5, 0.1) == 30.0
    assert l1_acceleration(10, 0, 5 * math.cos(0.2), 5 * math.sin(0.2), gain=0.5) == pytest.approx(
        0.5 * 2 * 100 / 5 * math.sin(0.2))
    with pytest.raises(ConfigError, match=r"^l1.gain"):
        L1Config.from_dict({"gain": -1})


def test_npfg_bearing_feasibility_in_wind_above_the_airspeed():
    lam = 1.5
    assert bearing_feasibility(0.0, lam) == 1.0                  # downwind: always feasible
    assert bearing_feasibility(math.pi, lam) == 0.0              # upwind: not at lambda >= 1
    assert bearing_feasibility(0.5 * math.pi, lam) == 0.0        # across: cross wind > airspeed
    cut = math.asin(1 / lam)                                     # lambda_co(beta) = 1 / sin(beta)
    assert feasibility_cutoff(cut) == pytest.approx(lam, rel=1e-12)
    assert bearing_feasibility(cut, lam) == 0.0
    # Lower barrier lambda_lb = 1 + (lambda_co - 2) d_lambda, cos^2 blend up to the cut-off:
    # at beta = 30 deg, lambda_co = 2, lambda_lb = 1: half way (lambda 1.5) cos^2(pi/4) = 0.5.
    assert bearing_feasibility(math.radians(30), 1.5, buffer=0.1) == pytest.approx(0.5, abs=1e-12)
    assert bearing_feasibility(math.radians(30), 1.0, buffer=0.1) == 1.0
    # Head-wind half and across: lambda_co = 1, lambda_lb = 1 - d_lambda = 0.9; lambda 0.95 -> 0.5;
    # lambda 0.925 -> cos^2(pi/8).
    for beta in (0.5 * math.pi, 2.0, math.pi, -2.5):
        assert bearing_feasibility(beta, 0.95, 0.1) == pytest.approx(0.5, abs=1e-12)
        assert bearing_feasibility(beta, 0.925, 0.1) == pytest.approx(math.cos(math.pi / 8) ** 2, abs=1e-12)
    # Below lambda = 1 - d_lambda every bearing is feasible; the cut-off is linearised (finite)
    # below 0.02 rad and continuous there.
    assert all(bearing_feasibility(x, 0.9, 0.1) == 1.0 for x in np.linspace(-math.pi, math.pi, 13))
    assert math.isfinite(feasibility_cutoff(0.0)) and feasibility_cutoff(0.0) > feasibility_cutoff(0.02)
    assert feasibility_cutoff(0.02 - 1e-9) == pytest.approx(1 / math.sin(0.02), rel=1e-6)
    # An infeasible bearing (path straight upwind, wind 1.5 V): heading reference into the wind.
    npfg = NPFG(Path([[0, 0], [100, 0]]), V)
    out = npfg.update(10.0, 0.0, 0.3, 0, wind=(-15.0, 0.0))
    assert out.feasibility == 0.0 and out.heading_ref == pytest.approx(0.0, abs=1e-12)
    # Cross wind 1.5 V from the south over an east track: the run-away mitigation
    # v_ref ~ sqrt(|w|^2 - V^2) b_hat - w = (11.18, -15): heading -53.3 deg, not straight into the wind.
    out = npfg.update(10.0, 0.0, 0.0, 0, wind=(0.0, 15.0))
    assert out.feasibility == 0.0
    assert out.heading_ref == pytest.approx(math.atan2(-15.0, math.sqrt(125.0)), rel=1e-12)


def test_npfg_air_velocity_reference_is_continuous_across_the_cut_off():
    npfg = NPFG(Path([[0, 0], [100, 0]]), V)
    for w_dir in (math.radians(20), math.radians(60), math.radians(100), math.radians(170)):
        # wind speed at the cut-off for an east bearing: |w| sin(beta) = V (tail half), |w| = V (head half)
        cut = V / math.sin(w_dir) if math.cos(w_dir) > 0 else V
        refs = []
        for wn in (cut * (1 - 1e-7), cut * (1 + 1e-7)):
            (rx, ry), _ = npfg.air_velocity_reference(1.0, 0.0, (wn * math.cos(w_dir), wn * math.sin(w_dir)))
            assert math.hypot(rx, ry) == pytest.approx(V, rel=1e-9)
            refs.append(math.atan2(ry, rx))
        assert refs[0] == pytest.approx(refs[1], abs=1e-3), w_dir


def test_npfg_track_error_bound_and_the_linearised_period_and_damping():
    c = NPFGConfig()                                   # T 1.5 s, zeta 0.7: T_b = zeta T = 1.05 s
    assert c.time_constant == pytest.approx(1.05) and c.p_gain == pytest.approx(4 * math.pi * 0.7 / 1.5)
    assert c.track_error_bound(10.0) == pytest.approx(10.5)
    assert c.track_error_bound(0.5) == pytest.approx(0.5 * 1.05 * (0.25 + 1.0))      # below v_f = 1 m/s
    assert c.track_error_bound(0.0) == pytest.approx(0.525)
    assert NPFGConfig(approach_time=0.5).track_error_bound(10.0) == pytest.approx(5.0)
    # Look-ahead angle pi/2 (e_bar - 1)^2: at e = 0.3 e_b the bearing is pi/2 (2 e_bar - e_bar^2)
    # off the tangent, towards the path.
    line = Path([[0, 0], [200, 0]])
    b, e, e_b = NPFG(line, V).bearing(0, 10.0, 0.3 * 10.5, 10.0)
    assert math.atan2(b[1], b[0]) == pytest.approx(-0.5 * math.pi * (0.6 - 0.09), rel=1e-12)
    # Closed loop about the track (no wind, no saturation): e'' + k_p e' + (pi k_p / T_b) e = 0, which
    # with T_b = zeta T has period T and damping zeta: the overshoot of a 5 cm offset released
    # parallel to the track is exp(-pi zeta / sqrt(1 - zeta^2)) = 4.6 % at t = T / (2 sqrt(1 - zeta^2)).
    from mppi_guidance_ros.core.dynamics import step  # noqa: PLC0415

    def overshoot(cfg):
        g = NPFG(line, V, a_max=1e3, config=cfg)
        x, y, psi, dt, ys = 0.0, 0.05, 0.0, 1e-3, []
        for _ in range(3000):
            x, y, psi = step(x, y, psi, g.command(x, y, psi, 0), 0.0, 0.0, V, dt)
            ys.append(y)
        k = int(np.argmin(ys))
        return -ys[k] / 0.05, (k + 1) * dt
    z = 0.7
    ratio, t_min = overshoot(NPFGConfig())
    assert ratio == pytest.approx(math.exp(-math.pi * z / math.sqrt(1 - z * z)), rel=0.05)
    assert t_min == pytest.approx(1.5 / (2 * math.sqrt(1 - z * z)), rel=0.02)
    # The bound that PX4 couples to T and zeta matters: T_b = 0.5 s leaves damping 0.48 (18 % overshoot).
    ratio05, _ = overshoot(NPFGConfig(approach_time=0.5))
    zeta05 = (4 * math.pi * z / 1.5) / (2 * math.sqrt(math.pi * (4 * math.pi * z / 1.5) / 0.5))
    assert ratio05 == pytest.approx(math.exp(-math.pi * zeta05 / math.sqrt(1 - zeta05 ** 2)), rel=0.05)


def test_npfg_holds_the_track_with_the_crab_angle_and_turns_towards_the_path():
    line = Path([[0, 0], [100, 0]])
    npfg = NPFG(line, V, a_max=30.0)
    out = npfg.update(10.0, 0.0, 0.0, 0, wind=(0.0, 9.0))        # on track: bearing along the path
    assert out.bearing == pytest.approx(0.0, abs=1e-12)
    assert out.heading_ref == pytest.approx(-CRAB, rel=1e-12)   # air velocity cancels the cross wind
    assert out.feasibility == 1.0
    assert out.accel == pytest.approx(-30.0)                    # k_p V sin(-64 deg) saturates
    # Beyond the track-error boundary the bearing points straight at the path.
    far = npfg.update(10.0, 50.0, 0.0, 0)
    assert far.bearing == pytest.approx(-0.5 * math.pi) and far.track_error == pytest.approx(-50.0)
    # Past a target that waits (farther than R_la), the leg ends at the target: the bearing leads back.
    wait = NPFG(line, V, a_max=30.0, look_ahead=5.0)
    held = wait.update(80.0, 3.0, 0.0, 0, s_target=50.0)
    assert held.bearing == pytest.approx(math.atan2(-3.0, -30.0)) and abs(held.track_error) == pytest.approx(
        math.hypot(30.0, 3.0))
    assert wait.update(52.0, 3.0, 0.0, 0, s_target=50.0).track_error == pytest.approx(-3.0)  # within R_la
    assert wait.update(20.0, 3.0, 0.0, 0, s_target=50.0).track_error == pytest.approx(-3.0)  # behind: the line
    # Track keeping: the advisory airspeed for a forward ground speed of 2 m/s into 11 m/s of wind.
    tk = NPFG(line, V, config=NPFGConfig(min_ground_speed=2.0, airspeed_max=20.0))
    assert tk.update(10.0, 0.0, 0.0, 0, wind=(-11.0, 0.0)).airspeed_ref == pytest.approx(13.0)
    # Excess-wind regulation without a minimum ground speed: a head wind of 12 m/s (feasible only
    # above V) -> hold the wind speed (zero ground speed); 25 m/s (beyond V_max) -> V_max; 5 m/s -> V.
    ex = NPFG(line, V, config=NPFGConfig(airspeed_max=20.0))
    assert ex.update(10.0, 0.0, 0.0, 0, wind=(-12.0, 0.0)).airspeed_ref == pytest.approx(12.0)
    assert ex.update(10.0, 0.0, 0.0, 0, wind=(-25.0, 0.0)).airspeed_ref == pytest.approx(20.0)
    assert ex.update(10.0, 0.0, 0.0, 0, wind=(-5.0, 0.0)).airspeed_ref == pytest.approx(10.0)
    # Track keeping only where the bearing is infeasible: (1 - kappa) v_tk e_bar.
    kp = NPFG(line, V, config=NPFGConfig(track_keeping_speed=5.0, airspeed_max=30.0))
    assert kp.update(10.0, 0.0, 0.0, 0, wind=(0.0, 5.0)).airspeed_ref == pytest.approx(10.0)   # feasible
    far_tk = kp.update(10.0, -30.0, 0.5 * math.pi, 0, wind=(-15.0, 0.0))     # beyond e_b: bearing north
    assert far_tk.feasibility == 0.0 and far_tk.airspeed_ref == pytest.approx(math.hypot(5.0, 15.0))
    with pytest.raises(ConfigError, match=r"^npfg.period"):
        NPFGConfig.from_dict({"period": 0})
    with pytest.raises(ConfigError, match=r"^npfg: unknown key"):
        NPFGConfig.from_dict({"periode": 1})


LINE_CROSS = {
    "name": "line_cross", "duration": 20.0, "sim_dt": 0.01, "airspeed": 10.0, "look_ahead": 5.0,
    "a_max": 30.0, "waypoints": [[0, 0], [40, 0]], "initial_state": {"x": 0, "y": 0, "heading_deg": 0},
    "wind": {"model": "constant", "x": 0.0, "y": 8.0},        # 0.8 V from the south, across the line
    "mppi": {"samples": 256, "horizon": 20, "control_dt": 0.05, "lambda": 1.0, "noise_sigma": 10.0,
             "control_weight": 0.0001},
    "runs": [{"name": "l1", "controller": "l1", "wind_estimate": "truth"},
             {"name": "npfg", "controller": "npfg", "wind_estimate": "truth", "npfg": {"period": 1.5}},
             {"name": "robust", "controller": "mppi", "wind_estimate": "truth", "mppi": {"cost": {"cost": "wind_track"}}},
             {"name": "pursuit", "controller": "pursuit", "wind_estimate": "truth"}],
}


def test_closed_loop_in_a_strong_cross_wind():
    scn = parse_scenario(copy.deepcopy(LINE_CROSS), "paper")
    res = {r.name: run_closed_loop(scn, r, backend="array") for r in scn.runs}
    for name in ("l1", "npfg", "robust"):
        assert res[name].completed, name
        # 35 m (to within R_la of the end) at sqrt(100 - 64) = 6 m/s along the track: 5.8 s.
        assert res[name].time_to_complete < 7.0, (name, res[name].time_to_complete)
    assert res["npfg"].max_cross_track_error < 2.5
    assert res["robust"].max_cross_track_error < 2.5
    # Pursuit guidance has no wind model: it drifts downwind of the line much farther.
    assert res["pursuit"].max_cross_track_error > 2 * res["robust"].max_cross_track_error


def test_scenario_controllers_and_their_settings():
    d = copy.deepcopy(LINE_CROSS)
    d["npfg"] = {"period": 2.0, "damping": 0.8}
    d["runs"] = [{"name": "n", "controller": "npfg", "npfg": {"period": 1.0}}, {"name": "l", "controller": "l1",
                                                                               "l1": {"gain": 0.8}}]
    scn = parse_scenario(d)
    assert (scn.runs[0].npfg.period, scn.runs[0].npfg.damping) == (1.0, 0.8)
    assert scn.runs[1].l1.gain == 0.8
    d["runs"] = [{"name": "n", "controller": "npfg", "npfg": {"damping": "high"}}]
    with pytest.raises(ConfigError, match=r"^runs\[0\]\.npfg\.damping"):
        parse_scenario(d)
    d["runs"] = [{"name": "n", "controller": "npfg", "npfg": [1]}]
    with pytest.raises(ConfigError, match=r"^runs\[0\]\.npfg: expected a mapping"):
        parse_scenario(d)


def test_stall_watchdog_warns_then_errors_and_recovers():
    wd = StallWatchdog(StallConfig(min_rate=1.0, window=1.0, warn_after=2.0, error_after=5.0))
    dt, s, levels = 0.1, 0.0, {}
    for k in range(200):
        t = k * dt
        s += (5.0 if t < 3.0 or t >= 15.0 else 0.2) * dt     # 5 m/s, stall at 0.2 m/s from 3 s to 15 s
        levels[round(t, 1)] = wd.update(t, s)
    assert levels[0.5].level == OK and levels[0.5].rate is None          # first window: unknown
    assert levels[2.5].level == OK and levels[2.5].rate == pytest.approx(5.0)
    # The window average drops below 1 m/s about 0.8 s after the slowdown (5 -> 0.2 m/s).
    first_slow = min(t for t, st in levels.items() if st.rate is not None and st.rate < 1.0)
    assert 3.5 <= first_slow <= 4.0
    assert levels[round(first_slow + 1.9, 1)].level == OK
    assert levels[round(first_slow + 2.1, 1)].level == WARN
    assert levels[round(first_slow + 5.1, 1)].level == ERROR
    assert "below 1 m/s" in levels[12.0].message and levels[12.0].stalled_for > 5.0
    assert levels[16.5].level == OK and levels[16.5].stalled_for == 0.0
    # Completion is OK however slow; time going backwards restarts; NaN is refused.
    assert wd.update(20.1, s, complete=True).level == OK
    assert wd.update(1.0, 0.0).rate is None
    with pytest.raises(ValueError, match="finite"):
        wd.update(float("nan"), 0.0)
    with pytest.raises(ConfigError, match=r"^stall.error_after"):
        StallWatchdog(StallConfig(warn_after=5.0, error_after=1.0))
    assert arc_position(TRAP, TargetState(2, 4.0)) == pytest.approx(20 + math.hypot(10, 20) + 4)


def test_the_demo_strong_wind_scenario_flies_the_robust_cost_and_the_paper_scenarios_do_not():
    from mppi_guidance_ros.core.scenario import STUDIES, load_scenario  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind")
    runs = {r.name: r for r in scn.runs}
    assert runs["mppi_robust"].cost.name == "robust" and scn.score.name == "wind_track"
    assert runs["mppi_wind_track"].cost.name == "wind_track" and runs["mppi_wind_track"].cost.cost_to_go == 0.0
    assert runs["mppi_paper_cost"].cost.name == "complex"
    assert {r.controller for r in scn.runs} == {"mppi", "npfg", "l1", "pursuit"}
    assert all(r.wind_estimate == "ndo" for r in scn.runs if r.controller != "pursuit")
    for name in (n for v in STUDIES.values() for n in v):   # the paper's case studies: eq. 12 / 13 only
        for r in load_scenario(name).runs:
            assert r.cost is None or r.cost.name in ("pursuit", "complex"), (name, r.name)


# -- saturated samples (mppi.saturated_samples) ---------------------------------------------------------
def _sat_mppi(backend, saturated, **kw):
    cfg = MPPIConfig(**{**dict(samples=64, horizon=20, control_dt=0.05, lambda_=0.01, noise_sigma=1.0,
                               control_weight=0.0, a_max=30.0, saturated_samples=saturated), **kw})
    cm = cost_from_config({"cost": "wind_track"}, V, 5.0, 2.0)
    return MPPI(cfg, cm, TRAP, V, 5.0, device="cpu", seed=3, backend=backend)


def test_saturated_samples_are_the_constant_full_turns():
    from mppi_guidance_ros.core.mppi import saturated_noise  # noqa: PLC0415

    m = _sat_mppi("array", True)
    noise = m.sample_noise()
    np.testing.assert_array_equal(noise[:, :2], np.broadcast_to(saturated_noise(30.0), (20, 2)))
    assert np.all(np.abs(noise[:, 2:]) < 10.0)   # the others stay Gaussian (sigma 1)
    u = np.linspace(-30.0, 30.0, 20)             # any nominal within the limit
    _, du = m.rollout_costs((5.0, 1.0, 0.2), TargetState(0, 6.0), (1.0, -2.0), u, noise)
    np.testing.assert_allclose(du[:, 0] + u, 30.0)
    np.testing.assert_allclose(du[:, 1] + u, -30.0)
    assert np.abs(_sat_mppi("array", False).sample_noise()[:, :2]).max() < 10.0   # off: all Gaussian


def test_saturated_samples_find_the_full_turn_that_a_narrow_gaussian_misses():
    """Heading west at the start of an eastbound leg: only a full turn brings the vehicle back. Sampling
    with sigma 1 m/s^2 around the zero warm start cannot reach it in one update; with the saturated samples
    and a small temperature the update takes the full turn (the jit backend too, which draws the same
    two sequences in its Philox stream)."""
    state, target = (5.0, 0.0, math.pi - 0.3), TargetState(0, 10.0)   # 17 deg off straight west, tilted left
    for backend in ("array", "jit"):
        if backend == "jit":
            pytest.importorskip("numba")
        plain = _sat_mppi(backend, False).command(state, target, (0.0, 0.0))
        sat = _sat_mppi(backend, True).command(state, target, (0.0, 0.0))
        assert abs(plain.accel) < 5.0, (backend, plain.accel)
        assert sat.accel < -25.0, (backend, sat.accel)   # the right (clockwise) turn: the shorter way round


@pytest.mark.parametrize("saturated, prefixes", [(True, 0), (True, 3), (False, 2)])
def test_saturated_samples_jit_equals_numpy_on_the_same_noise(saturated, prefixes):
    """The jit draws the saturated samples (and prefixes) in its Philox stream: its first command sequence
    is the array path's on that stream with saturated_columns in front."""
    pytest.importorskip("numba")
    from mppi_guidance_ros.core import philox  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi import saturated_columns  # noqa: PLC0415

    kw = dict(lambda_=1.0, noise_sigma=10.0, saturated_prefixes=prefixes, warmup_iterations=1)
    ref, jit = _sat_mppi("array", saturated, **kw), _sat_mppi("jit", saturated, **kw)
    state, target, wind = (12.0, 0.3, 0.05), TargetState(0, 15.0), (0.0, 5.0)
    nz = philox.noise_np(3, 0, 64, 20, 10.0)
    n = ref.config.n_saturated
    nz[:, :n] = saturated_columns(ref.config)
    S_ref, du = ref.rollout_costs(state, target, wind, np.zeros(20), nz)
    u_ref, _ = ref.update_sequence(np.zeros(20), du, S_ref)
    res = jit.command(state, target, wind)
    np.testing.assert_allclose(res.control_sequence, u_ref, rtol=0, atol=1e-8)
    assert math.isclose(res.min_cost, S_ref.min(), rel_tol=1e-9)


def test_saturated_samples_config_is_validated_by_name():
    with pytest.raises(ConfigError, match=r"mppi.saturated_samples: must be true or false, got 'yes'"):
        MPPIConfig(saturated_samples="yes").validated()
    with pytest.raises(ConfigError, match=r"mppi.saturated_samples: needs samples >= 3.*samples 2"):
        MPPIConfig(samples=2, saturated_samples=True).validated()
    assert MPPIConfig.from_dict({"saturated_samples": True}).n_saturated == 2
    assert MPPIConfig().n_saturated == 0   # off by default: the paper's Algorithm 1


# -- saturated prefixes (mppi.saturated_prefixes) ---------------------------------------------------------
def test_saturated_prefixes_are_full_turns_for_part_of_the_horizon_then_the_plan():
    """P = 3 at N = 20: after the two constant full turns, pairs (left, right) hold the full turn for
    5, 10 and 15 steps and then fly the nominal sequence, whatever it is."""
    from mppi_guidance_ros.core.mppi import saturated_columns, saturated_prefix_length  # noqa: PLC0415

    assert [saturated_prefix_length(j, 3, 20) for j in (1, 2, 3)] == [5, 10, 15]
    assert [saturated_prefix_length(j, 3, 100) for j in (1, 2, 3)] == [25, 50, 75]
    m = _sat_mppi("array", True, saturated_prefixes=3)
    assert m.config.n_saturated == 8
    cols = saturated_columns(m.config)
    noise = m.sample_noise()
    np.testing.assert_array_equal(noise[:, :8], cols)
    assert np.all(np.abs(noise[:, 8:]) < 10.0)
    u = np.linspace(-30.0, 30.0, 20)
    _, du = m.rollout_costs((5.0, 1.0, 0.2), TargetState(0, 6.0), (1.0, -2.0), u, noise)
    v = du + u[:, None]
    np.testing.assert_allclose(v[:, 0], 30.0)
    np.testing.assert_allclose(v[:, 1], -30.0)
    for j, steps in ((1, 5), (2, 10), (3, 15)):
        left, right = v[:, 2 * j], v[:, 2 * j + 1]
        np.testing.assert_allclose(left[:steps], 30.0)
        np.testing.assert_allclose(right[:steps], -30.0)
        np.testing.assert_allclose(left[steps:], u[steps:])    # then the plan
        np.testing.assert_allclose(right[steps:], u[steps:])
    # without the full turns the prefixes come first
    alone = _sat_mppi("array", False, saturated_prefixes=2)
    assert alone.config.n_saturated == 4
    np.testing.assert_array_equal(saturated_columns(alone.config)[:, 0], [60.0] * 6 + [0.0] * 14)


def test_saturated_prefixes_commit_the_turn_that_the_mean_of_left_and_right_misses():
    """The wind envelope's trapezoid at 0.9 V towards 180 deg, hovering at the (30, 20) corner into the tail
    wind of the last leg (a closed-loop failure: RESULTS.md, "Saturated prefixes"): a right turn for half the
    horizon is the cheapest rollout, but the Gaussian samples that come near it turn both ways and their
    weighted mean flies neither, from a straight plan or a plan that starts a left turn. With the prefixes the
    best sample is a right turn for half the horizon or more (the 10- or 15-step prefix) and one update commits it."""
    from mppi_guidance_ros.core.cost_to_go import value_grid  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind", "fast")
    run = scn.run("mppi_robust")
    wind = (-9.0, 0.0)
    state, target = (30.9, 19.7, math.radians(20.0)), TargetState(2, 30.0 - 24.4)
    grid = value_grid(scn.path, wind, scn.airspeed, 30.0, scn.look_ahead, run.cost.cost_to_go_settings)
    for plan in (np.zeros(20), np.r_[np.full(5, 20.0), np.zeros(15)]):
        for seed in (0, 1):
            first = {}
            for prefixes in (0, 3):
                cfg = MPPIConfig(samples=1024, horizon=20, control_dt=0.05, lambda_=0.2, noise_sigma=10.0,
                                 control_weight=1e-4, a_max=30.0, saturated_samples=True,
                                 saturated_prefixes=prefixes)
                m = MPPI(cfg, run.cost, scn.path, scn.airspeed, scn.look_ahead, device="cpu", seed=seed,
                         backend="array")
                m.value_grid = grid
                S, du = m.rollout_costs(state, target, wind, plan, m.sample_noise())
                if prefixes:
                    assert int(np.argmin(S)) in (5, 7)   # the pairs j = 2, 3 (10, 15 steps), right
                first[prefixes] = m.update_sequence(plan, du, S)[0][:5]
            assert np.all(first[3] < -29.0), first[3]           # committed: the full right turn
            assert abs(first[0].mean()) < 20.0, first[0]          # without: neither turn


@pytest.mark.parametrize("backend", ["array", "jit", "kernel"])
def test_rewarm_wind_warms_up_again_when_the_estimate_moves_from_the_last_warm_ups(backend):
    """mppi.rewarm_wind: the first step after a reset warms up (warmup_iterations); a later step warms up
    again only when the wind estimate is more than rewarm_wind from the estimate of the last warm-up (not
    from the previous step's: a slow drift warms up once per rewarm_wind, a fast jump at once). Counted
    as the iterations each backend ran."""
    from mppi_guidance_ros.core.mppi_jit import numba_status  # noqa: PLC0415

    if backend == "jit" and not numba_status()[0]:
        pytest.skip(numba_status()[1])
    if backend == "kernel":
        from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

        if not cuda_status()[0]:
            pytest.skip(f"needs CUDA: {cuda_status()[1]}")
    cfg = MPPIConfig(samples=64, horizon=10, lambda_=1.0, iterations=1, warmup_iterations=7, rewarm_wind=0.5)
    m = MPPI(cfg, cost_from_config("wind_track", V, 5.0, 1.0), TRAP, V, 5.0, backend=backend,
             device="cuda" if backend == "kernel" else "cpu")
    fused = m._jit if backend == "jit" else m._kernel
    calls = []
    if backend == "array":
        orig = m.rollout_costs
        m.rollout_costs = lambda *a: (calls.append(1), orig(*a))[1]

    def iterations(wind):   # the fused backends count their iterations (the Philox stream's), the array path's calls
        before = fused._iter if fused is not None else len(calls)
        m.command((0.0, 0.0, 0.0), TargetState(0, 5.0), wind)
        return (fused._iter if fused is not None else len(calls)) - before, m.warm_step

    winds = [(0.0, 0.0), (0.0, 0.0), (0.0, 3.0), (0.3, 3.0), (0.45, 3.0), (0.55, 3.0), (0.55, 3.0)]
    got = [iterations(w) for w in winds]
    #        first     same      jump 3    +0.3      +0.45     +0.55 from (0, 3): again
    assert got == [(7, True), (1, False), (7, True), (1, False), (1, False), (7, True), (1, False)]
    assert m.rewarms == 2
    m.reset()
    assert iterations((9.0, 9.0)) == (7, True) and m.rewarms == 0
    off = MPPI(MPPIConfig(samples=64, horizon=10, lambda_=1.0, warmup_iterations=7), cost_from_config("wind_track", V, 5.0,
                                                                                                    1.0), TRAP, V, 5.0)
    for w in winds:
        off.command((0.0, 0.0, 0.0), TargetState(0, 5.0), w)
    assert off.rewarms == 0 and not off.warm_step


def test_rewarm_wind_is_validated_by_name():
    for bad, why in ((-0.5, r"-0.5 is outside \[0, 100\] m/s"), (float("nan"), "must be finite"),
                     (True, "expected a number, got True"), ("1", "expected a number, got '1'")):
        with pytest.raises(ConfigError, match="mppi.rewarm_wind: " + why):
            MPPIConfig.from_dict({"rewarm_wind": bad})


def test_rewarm_keeps_the_line_start_up_in_a_tail_cross_wind_at_npfgs():
    """The wind envelope's line at 0.8 V towards 135 deg (seed 0, the study's MPPI robust): the observer's
    estimate goes from 0 to 8 m/s in the first steps; with one update per step MPPI kept turning towards
    the path's direction as in no wind and flew 0.54 m off, NPFG 0.34 m; warmed up again on the jump
    (rewarm_wind 0.5 m/s) it flies at most NPFG's maximum."""
    import dataclasses  # noqa: PLC0415
    import os  # noqa: PLC0415
    import sys  # noqa: PLC0415

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    import wind_envelope as we  # noqa: PLC0415

    scn = we.case_scenario(we.find_case("line", 0.8, 135), ["mppi_robust", "npfg"])
    rob, npfg = scn.runs
    assert rob.mppi.rewarm_wind == 0.5
    out = {}
    for name, run in (("on", rob), ("off", dataclasses.replace(rob, mppi=dataclasses.replace(rob.mppi, rewarm_wind=0.0))),
                      ("npfg", npfg)):
        r = run_closed_loop(scn, run, device="cpu", seed=0, backend="auto", keep_predictions=0)
        assert r.completed
        out[name] = r.max_cross_track_error
    assert out["on"] <= out["npfg"] < out["off"] - 0.1, out
