"""The rollouts' vehicle (``mppi.roll_*``) and the command-rate term (``cost.command_rate``): the model the
rollouts fly is the truth simulator's, the engines that do not fly them refuse them by name, and the closed
loop with a lagging vehicle is better with the model than without it."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core import mppi_jit
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState
from mppi_guidance_ros.core.settings import refused_values
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.vehicle import REALISTIC, RollDynamics

V, R_LA = 10.0, 5.0
PATH = Path([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0]])
NUMBA_OK = mppi_jit.numba_status()[0]


def _mppi(backend="array", device="cpu", cost=None, **kw):
    cfg = MPPIConfig(samples=64, horizon=10, **kw)
    cm = cost_from_config(cost or {"cost": "wind_track"}, V, R_LA, 2.0)
    return MPPI(cfg, cm, PATH, V, R_LA, device=device, backend=backend)


def test_the_flown_sequence_is_the_simulators_step_by_step():
    v = RollDynamics(0.4, 45.0, 50.0)
    cmds = np.random.default_rng(0).uniform(-30, 30, (25, 7))
    got = v.flown_sequence(np.full(7, 4.0), cmds, 0.05)
    a = np.full(7, 4.0)
    for t in range(25):
        a = v.achieved(a, cmds[t], 0.05)
        np.testing.assert_array_equal(got[t], a)
    assert RollDynamics().flown_sequence(0.0, cmds, 0.05) is cmds   # the paper's vehicle: the commands


def test_the_config_carries_the_model_and_validates_it_by_name():
    cfg = MPPIConfig(roll_time_constant=0.5, roll_rate_max_deg=60.0)
    assert cfg.rollout_vehicle == REALISTIC and not MPPIConfig().rollout_vehicle.active
    with pytest.raises(ConfigError, match=r"mppi\.roll_time_constant: -0\.1 is outside \[0, 10\] s"):
        MPPIConfig.from_dict({"roll_time_constant": -0.1})
    with pytest.raises(ConfigError, match=r"mppi\.roll_max_deg: 95\.0 is outside \[0, 89\] deg"):
        MPPIConfig.from_dict({"roll_max_deg": 95.0})


def test_every_engine_flies_the_model_and_the_smoothing():
    from mppi_guidance_ros.core.fused_params import serial_features  # noqa: PLC0415

    cfg = MPPIConfig(roll_time_constant=0.5, noise_correlation=0.5, savgol_window=5)
    assert not any(refused_values(cfg, engine) for engine in ("kernel", "jit", "batched_cpu", "batched_cuda"))
    m = _mppi("array", cost={"cost": "wind_track", "command_rate": 0.01}, roll_time_constant=0.5)
    # the CUDA kernel flies the roll model in its one-thread-per-sample layout only; the rate term and smoothed
    # sampling in either
    assert serial_features(m) == ["roll model (mppi.roll_*)"]
    assert serial_features(_mppi("array", cost={"cost": "wind_track", "command_rate": 0.01},
                                 noise_correlation=0.8)) == []
    assert serial_features(_mppi("array")) == []


def test_a_run_time_change_to_a_refused_setting_is_refused_and_changes_nothing(monkeypatch):
    if not NUMBA_OK:
        pytest.skip("numba")
    from mppi_guidance_ros.core import mppi as mppi_mod  # noqa: PLC0415

    m = _mppi("jit")
    monkeypatch.setattr(mppi_mod, "refused_values", lambda cfg, engine: {"roll_rate_max_deg": "a refusal"}
                        if cfg.roll_rate_max_deg else {})   # (no engine of MPPI refuses a setting of the table now)
    with pytest.raises(ConfigError, match=r"mppi\.roll_rate_max_deg: backend 'jit' does not fly it \(a refusal\)"):
        m.update_config(MPPIConfig(samples=64, horizon=10, roll_rate_max_deg=60.0))
    assert not m.config.rollout_vehicle.active


def test_the_model_starts_from_the_measured_acceleration_or_its_own_prediction():
    """The fourth entry of the state is the acceleration flown now; without it, the model's prediction from
    the commands it gave (``MPPI.flown``); either is clipped to a_max."""
    m = _mppi(roll_time_constant=0.5, a_max=20.0)
    ts = TargetState(0, 0.0)
    r1 = m.command((0.0, 3.0, 0.0), ts)
    assert m.flown == pytest.approx(m.config.rollout_vehicle.achieved(0.0, r1.accel, m.config.control_dt))
    assert m.last_command == r1.accel
    assert m._split_state((1.0, 2.0, 0.3, 55.0)) == ((1.0, 2.0, 0.3), 20.0)
    assert m._split_state((1.0, 2.0, 0.3)) == ((1.0, 2.0, 0.3), m.flown)
    m.reset()
    assert (m.flown, m.last_command) == (0.0, 0.0)


def test_a_score_refuses_the_command_rate_term(tmp_path):
    import yaml  # noqa: PLC0415

    from mppi_guidance_ros.core.scenario import load_scenario, scenario_dir  # noqa: PLC0415

    with open(f"{scenario_dir()}/line_pursuit.yaml", encoding="utf-8") as fh:
        data = yaml.safe_load(fh)
    data["score"] = {"cost": "weights", "path_distance": 1.0, "command_rate": 0.1}
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"score\.command_rate: 0\.1, but the score sums stage costs"):
        load_scenario(str(f))


def test_the_batched_engines_fly_the_command_rate_term():
    from mppi_guidance_ros.core.campaign.spec import batched_refusal  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import RunSpec  # noqa: PLC0415
    from mppi_guidance_ros.core.wind import NoWind  # noqa: PLC0415

    run = RunSpec(name="m", controller="mppi", wind_estimate="truth", wind=NoWind(), mppi=MPPIConfig(),
                  cost=cost_from_config({"cost": "wind_track", "command_rate": 0.01}, V, R_LA, 2.0),
                  pursuit_gain=2.0, ndo_gain=(20.0, 20.0))
    assert batched_refusal(run, "batched_cpu") is None and batched_refusal(run, "batched_cuda") is None


@pytest.mark.skipif(not NUMBA_OK, reason="numba: the closed loop flies the jit")
def test_with_a_lagging_vehicle_the_model_tracks_better_than_the_paper_model():
    """A 60 m leg and a 90-degree corner in calm air, the realistic vehicle (0.5 s, 60 deg/s), the shipped MPPI at
    the fast preset: the rollouts that know the lag fly the corner with a smaller peak cross-track error than those
    that do not (the same seed; 12.0 against 17.5 m, and only they complete)."""
    from dataclasses import replace  # noqa: PLC0415

    from mppi_guidance_ros.core.path import Path  # noqa: PLC0415
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415
    from mppi_guidance_ros.core.scenario import load_scenario  # noqa: PLC0415
    from mppi_guidance_ros.core.wind import NoWind  # noqa: PLC0415

    scn = load_scenario("trapezoid_strong_wind", preset="fast")
    scn = replace(scn, vehicle=REALISTIC, duration=20.0, path=Path([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0]]),
                  wind=NoWind(), initial_state=(0.0, 0.0, 0.0))
    run = replace(next(r for r in scn.runs if r.controller == "mppi"), wind=NoWind())
    assert run.cost.name == "robust"
    plain = run_closed_loop(scn, run, backend="jit", keep_predictions=0)
    lag = run_closed_loop(scn, replace(run, mppi=replace(run.mppi, roll_time_constant=0.5, roll_rate_max_deg=60.0)),
                          backend="jit", keep_predictions=0)
    assert lag.max_cross_track_error < plain.max_cross_track_error, (lag.max_cross_track_error,
                                                                     plain.max_cross_track_error)


def test_the_controller_node_starts_the_roll_model_from_the_odometrys_yaw_rate():
    """mppi_controller with roll_*: the state it solves from carries V x twist.angular.z of the pose (the
    acceleration flown); without the model, the plain pose."""
    pytest.importorskip("rclpy")
    from ros_fixtures import ControllerRig, RosHarness, make_odom, make_point, params  # noqa: PLC0415

    from mppi_guidance_ros.nodes.conversions import stamp_ns  # noqa: PLC0415
    from mppi_guidance_ros.nodes.mppi_controller import MppiControllerNode  # noqa: PLC0415

    base = dict(samples=64, horizon=10, control_dt=0.05, warmup_iterations=1, device="cpu", backend="array",
                use_sim_time=False, mode="lockstep", airspeed=10.0)
    for over, want in ((dict(roll_time_constant=0.5), 4), ({}, 3)):
        with RosHarness() as h:
            rig = ControllerRig(h, MppiControllerNode, params(**base, **over))
            seen = []
            real = rig.node.mppi.command
            rig.node.mppi.command = lambda state, *a, **k: (seen.append(tuple(state)), real(state, *a, **k))[1]
            odom = make_odom(10_000_000, 1.0, 0.5, 0.3)
            odom.twist.twist.angular.z = 0.75   # [rad/s]: 7.5 m/s^2 flown at 10 m/s
            rig.po.publish(odom)
            rig.pt.publish(make_point(10_000_000, 6.0, 0.5))
            h.spin_until(lambda: any(stamp_ns(c.header.stamp) == 10_000_000 for c in rig.cmds), what="command")
            assert len(seen[0]) == want, seen
            if want == 4:
                assert seen[0][3] == pytest.approx(7.5)


def test_on_cuda_the_node_also_prepares_the_jit_that_flies_what_the_kernel_refuses(monkeypatch):
    """backend auto on CUDA with settings the kernel does not fly: the node compiles the CPU jit too before it
    subscribes, so that the first path does not wait on a compile (the device itself is stood in for, and so is
    a refusal: the kernel flies every setting of the table now)."""
    pytest.importorskip("rclpy")
    if not NUMBA_OK:
        pytest.skip("numba")
    import rclpy  # noqa: PLC0415

    from ros_fixtures import params  # noqa: PLC0415

    from mppi_guidance_ros.nodes import mppi_controller as mc  # noqa: PLC0415

    prepared = []
    monkeypatch.setattr(mc, "resolve_device", lambda *a, **k: "cuda")
    monkeypatch.setattr(mc, "resolve_backend", lambda *a, **k: "kernel")
    monkeypatch.setattr(mc, "check_mppi_memory", lambda *a, **k: None)
    monkeypatch.setattr(mc, "prepare_backend", lambda b: prepared.append(b) or 0.0)
    monkeypatch.setattr(mc.settings, "refused_values", lambda cfg, engine: {"roll_time_constant": "a refusal"}
                        if cfg.roll_time_constant else {})
    for over, want in ((dict(roll_time_constant=0.5), ["kernel", "jit"]), ({}, ["kernel"])):
        prepared.clear()
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        try:
            node = mc.MppiControllerNode(context=ctx, parameter_overrides=params(samples=64, horizon=10, **over))
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
        assert prepared == want
