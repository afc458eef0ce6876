"""The vehicle's roll dynamics (core/vehicle.py): analytic responses, the paper's vehicle unchanged bit for bit,
the same vehicle in the core runner, the campaign engine and the uav_simulator node's parameters."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.simulator import Simulator
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.vehicle import G0, IDEAL, REALISTIC, RollDynamics, vehicle_from_config

DT = 0.01


def test_the_paper_vehicle_flies_the_command_itself():
    assert not IDEAL.active and IDEAL.achieved(3.0, -17.25, DT) == -17.25
    a = np.array([1.0, -2.0])
    assert IDEAL.achieved(np.zeros(2), a, DT) is a


def test_a_first_order_lag_in_the_bank_angle():
    v = RollDynamics(time_constant=0.5)
    a_cmd = G0 * math.tan(math.radians(30.0))
    a, t = 0.0, 0.0
    while t < 0.5 - 1e-9:   # one time constant: 1 - 1/e of the way in bank angle
        a = v.achieved(a, a_cmd, DT)
        t += DT
    assert math.degrees(math.atan(a / G0)) == pytest.approx(30.0 * (1.0 - math.exp(-1.0)), rel=1e-9)


def test_the_rate_and_bank_limits():
    v = RollDynamics(rate_max_deg=60.0, roll_max_deg=45.0)   # no lag: the bank follows at 60 deg/s
    a = 0.0
    for k in range(50):   # 0.5 s: 30 deg
        a = v.achieved(a, 30.0, DT)
    assert math.degrees(math.atan(a / G0)) == pytest.approx(30.0, rel=1e-9)
    for k in range(100):  # then held at 45 deg: a = g
        a = v.achieved(a, 30.0, DT)
    assert a == pytest.approx(G0, rel=1e-12)
    assert REALISTIC == RollDynamics(0.5, 60.0)   # the bank limited by a_max alone


@pytest.mark.parametrize("bad, match", [({"roll_time_constant": -0.1}, "vehicle.roll_time_constant"),
                                        ({"roll_max_deg": 90.0}, "vehicle.roll_max_deg"),
                                        ({"roll_rate_max_deg": float("nan")}, "vehicle.roll_rate_max_deg"),
                                        ({"tau": 0.5}, "tau"), ("sporty", "sporty")])
def test_bad_vehicles_are_refused_naming_the_field(bad, match):
    with pytest.raises(ConfigError, match=match):
        vehicle_from_config(bad)


def test_the_simulator_flies_the_acceleration_the_roll_loop_reaches():
    ideal = Simulator(10.0, DT, a_max=30.0)
    slow = Simulator(10.0, DT, a_max=30.0, roll=RollDynamics(0.5, 60.0, 45.0))
    for _ in range(100):
        ideal.step(30.0)
        slow.step(30.0)
    # 1 s: the ideal vehicle turned at 30 m/s^2 (3 rad); the realistic one banks towards its 45 deg
    # limit (at most 60 deg/s, 1 - exp(-2) of the way after two time constants)
    assert ideal.accel == 30.0 and ideal.state[2] == pytest.approx(math.remainder(3.0, 2 * math.pi), abs=1e-12)
    assert 30.0 < math.degrees(math.atan(slow.accel / G0)) < 45.0 * (1.0 - math.exp(-2.0)) + 1e-9
    assert 0.0 < slow.state[2] < 1.0
    for _ in range(200):
        slow.step(30.0)
    assert slow.accel == pytest.approx(G0, rel=0.01) and slow.accel < G0


def _scenario(vehicle):
    from mppi_guidance_ros.core.scenario import load_scenario, parse_scenario, read_scenario_data  # noqa: PLC0415

    data, _ = read_scenario_data("trapezoid_pursuit")
    if vehicle is not None:
        data = {**data, "vehicle": vehicle}
    return parse_scenario(data, "fast") if vehicle is not None else load_scenario("trapezoid_pursuit", "fast")


def test_a_scenario_flies_its_vehicle_and_the_ideal_one_is_the_paper_bit_for_bit():
    from mppi_guidance_ros.core.runner import run_closed_loop  # noqa: PLC0415

    base = run_closed_loop(_scenario(None), _scenario(None).run("pursuit"))
    ideal = run_closed_loop(_scenario("ideal"), _scenario("ideal").run("pursuit"))
    np.testing.assert_array_equal(base.series["x"], ideal.series["x"])
    assert _scenario("realistic").vehicle == REALISTIC
    lag = _scenario({"roll_time_constant": 0.3})
    slow = run_closed_loop(lag, lag.run("pursuit"))
    # the same law flies wider corners through the roll loop: a larger cross-track error
    assert slow.completed and slow.max_cross_track_error > base.max_cross_track_error + 0.5


def test_the_campaign_engine_flies_the_scenarios_vehicle_as_the_runner_does():
    from mppi_guidance_ros.core.campaign.detectors import DetectorSettings  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.engine import fly_batch  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.perflight import fly_case  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.spec import flight_case, parse_campaign  # noqa: PLC0415

    vehicle = {"roll_time_constant": 0.4, "roll_rate_max_deg": 80.0}
    spec = parse_campaign({"scenario": "trapezoid_pursuit", "preset": "fast", "flights": 2, "runs": ["pursuit"],
                           "vehicle": vehicle})
    cases = [flight_case(spec, i) for i in range(2)]
    assert cases[0].scenario.vehicle == RollDynamics(0.4, 80.0)
    batched = fly_batch(cases)
    ideal = fly_batch([flight_case(parse_campaign({"scenario": "trapezoid_pursuit", "preset": "fast", "flights": 2,
                                                   "runs": ["pursuit"]}), 0)])[0]
    for i, c in enumerate(cases):
        alone = fly_case(c, "array", DetectorSettings())
        for k in ("time_to_complete", "max_cross_track_error", "rms_command", "sign_changes_per_s"):
            assert batched[i][k] == (None if alone[k] is None else pytest.approx(alone[k], rel=1e-9, abs=1e-9)), \
                (i, k)
    assert batched[0]["max_cross_track_error"] > ideal["max_cross_track_error"] + 0.3


def test_the_simulator_node_declares_the_vehicle_with_units_and_ranges():
    from mppi_guidance_ros.core.limits import LIMITS  # noqa: PLC0415
    from mppi_guidance_ros.nodes.uav_simulator import simulator_specs  # noqa: PLC0415
    from mppi_guidance_ros.ros_engine.parameters import simulator_parameters  # noqa: PLC0415

    specs = {s.name: s for s in simulator_specs()}
    for name, lim in (("vehicle.roll_time_constant", "roll_time_constant"),
                      ("vehicle.roll_rate_max_deg", "roll_rate_max"), ("vehicle.roll_max_deg", "roll_max")):
        s = specs[name]
        assert s.default == 0.0 and (s.lo, s.hi) == LIMITS[lim][:2] and s.unit == LIMITS[lim][2]
    scn = _scenario("realistic")
    p = simulator_parameters(scn, scn.run("pursuit"))
    assert (p["vehicle.roll_time_constant"], p["vehicle.roll_rate_max_deg"], p["vehicle.roll_max_deg"]) == \
        (0.5, 60.0, 0.0)


def test_a_campaigns_vehicle_overrides_the_scenarios_and_its_replays_fly_it_again():
    from mppi_guidance_ros.campaign_cli import build_parser, replay_args  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.replay import scenario_data  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.spec import flight_case, load_campaign  # noqa: PLC0415

    spec = load_campaign("missions", flights=3, vehicle="realistic")
    assert spec.scenario.vehicle == REALISTIC and load_campaign("missions", flights=3).scenario.vehicle == IDEAL
    data = scenario_data(spec, flight_case(spec, 1))
    assert vehicle_from_config(data["vehicle"]) == REALISTIC   # a flight's scenario file flies the same vehicle
    a = build_parser().parse_args(["--campaign-file", "missions", "--flights", "3", "--vehicle", "realistic",
                                   "--output", "x"])
    assert replay_args(a, spec)[-2:] == ["--vehicle", "realistic"]


@pytest.mark.parametrize("veh", [REALISTIC, RollDynamics(0.3, 0.0, 30.0), RollDynamics(0.0, 45.0, 0.0)])
def test_one_plans_flown_sequence_in_numbers_equals_the_array_form(veh):
    """A prediction's one plan is flown with plain floats (the bank angle carried); the array form recomputes the
    bank from the acceleration at every step: the same to rounding, and numbers through achieved too."""
    import numpy as np  # noqa: PLC0415

    u = np.random.default_rng(3).normal(0.0, 15.0, 80)
    many = veh.flown_sequence(np.full(3, 4.0), np.repeat(u[:, None], 3, axis=1), 0.02)   # (N, 3): the array form
    for one in (veh.flown_sequence(4.0, u, 0.02), veh.flown_sequence(4.0, u[:, None], 0.02)[:, 0]):
        np.testing.assert_allclose(one, many[:, 0], rtol=0, atol=1e-12)
    a, seq = 4.0, []
    for c in u:
        a = veh.achieved(a, float(c), 0.02)
        seq.append(a)
    assert isinstance(a, float)
    np.testing.assert_allclose(seq, many[:, 1], rtol=0, atol=1e-12)
