"""Polyline path and look-ahead virtual target (section 2.2)."""

import math

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.path import Path, VirtualTarget, advance_target, nearest_segment, window_start

L_PATH = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]


def test_target_starts_on_waypoint_1_and_waits_for_the_uav():
    vt = VirtualTarget(Path(L_PATH), 3.0)
    assert vt.point == (0.0, 0.0)
    vt.update(-10.0, 0.0)  # far away: the target waits on waypoint 1
    assert vt.point == (0.0, 0.0) and vt.state.seg == 0


def test_target_sits_on_the_look_ahead_circle_on_the_first_segment():
    vt = VirtualTarget(Path(L_PATH), 3.0)
    vt.update(2.0, 1.0)
    tx, ty = vt.point
    assert vt.state.seg == 0 and ty == 0.0
    assert math.isclose(math.hypot(tx - 2.0, ty - 1.0), 3.0, rel_tol=1e-12)
    assert math.isclose(tx, 2.0 + math.sqrt(9.0 - 1.0), rel_tol=1e-12)


def test_segment_switch_at_the_waypoint_geometry():
    vt = VirtualTarget(Path(L_PATH), 3.0)
    for x in (0.0, 3.0, 6.0):  # the UAV flies along segment 1; the target keeps R_la ahead
        vt.update(x, 0.0)
        assert vt.state.seg == 0 and math.isclose(vt.point[0], x + 3.0)
    # UAV at (8, 0): the corner (10, 0) is inside the circle, so the target goes round it
    # onto segment 2 where |T - p| = 3: T = (10, sqrt(9 - 4)).
    vt.update(8.0, 0.0)
    assert vt.state.seg == 1
    tx, ty = vt.point
    assert tx == 10.0 and math.isclose(ty, math.sqrt(5.0), rel_tol=1e-12)


def test_target_never_moves_backwards():
    vt = VirtualTarget(Path(L_PATH), 3.0)
    for x in (0.0, 3.0, 6.0, 8.0):
        vt.update(x, 0.0)
    before = (vt.state.seg, vt.state.s)
    vt.update(0.0, 0.0)       # UAV far behind: the target stays
    assert (vt.state.seg, vt.state.s) == before
    vt.update(10.0, -1.0)     # close, but the forward exit is where it already is
    assert vt.state.seg == 1 and vt.state.s >= before[1]


def test_several_switches_in_one_update_and_completion():
    p = Path([[0, 0], [1, 0], [1, 1], [2, 1], [2, 2], [8, 2]])
    vt = VirtualTarget(p, 2.5)
    vt.update(1.0, 0.5)  # the three short segments are all inside the circle
    assert vt.state.seg == 4
    assert math.isclose(math.hypot(vt.point[0] - 1.0, vt.point[1] - 0.5), 2.5, rel_tol=1e-12)
    vt.update(4.0, 2.0)
    assert vt.state.seg == 4 and math.isclose(vt.point[0], 6.5)
    vt.update(6.0, 2.0)
    assert vt.at_final_waypoint and vt.point == (8.0, 2.0)
    assert vt.complete(6.0, 2.0)
    assert not VirtualTarget(p, 2.5).complete(8.0, 2.0)  # target still at waypoint 1


def test_batched_update_matches_scalar_updates():
    p = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
    pa = p.arrays(np)
    rng = np.random.default_rng(0)
    px, py = rng.uniform(-5, 35, 500), rng.uniform(-5, 25, 500)
    seg = rng.integers(0, 3, 500)
    s = rng.uniform(0, 1, 500) * p.length[seg]
    bseg, bs = advance_target(pa, px, py, seg, s, 5.0)
    for i in range(0, 500, 7):
        vt = VirtualTarget(p, 5.0)
        vt.state.seg, vt.state.s = int(seg[i]), float(s[i])
        st = vt.update(px[i], py[i])
        assert (st.seg, st.s) == (bseg[i], bs[i])
        # Invariants: on the path, never behind the old target, on the circle when it moved.
        assert (st.seg, st.s) >= (int(seg[i]), float(s[i]))
        if (st.seg, st.s) != (int(seg[i]), float(s[i])) and not vt.at_final_waypoint:
            assert math.isclose(math.hypot(vt.point[0] - px[i], vt.point[1] - py[i]), 5.0, rel_tol=1e-9)


def test_locate_recovers_the_target_state():
    p = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
    assert p.locate(25.0, 10.0, hint=0) == (1, pytest.approx(math.hypot(5, 10)))
    seg, s = p.locate(20.0, 0.0, hint=1)  # the shared waypoint with a forward hint
    assert seg == 1 and s == 0.0


def test_path_distance():
    p = Path(L_PATH)
    np.testing.assert_allclose(p.distance(np.array([5.0, 12.0, -3.0]), np.array([2.0, 5.0, -4.0])),
                               [2.0, 2.0, 5.0])


@pytest.mark.parametrize("wps,msg", [
    ([[0, 0]], "need at least 2 waypoints"),
    ([[0, 0], [1, float("nan")]], "waypoints[1][1]: must be finite"),
    ([[0, 0], [1, 1], [1, 1]], "waypoints[2]: zero-length segment"),
    ([[0, 0, 0], [1, 1, 1]], "expected a list of [x, y] pairs"),
    ("abc", "expected a list of [x, y] pairs"),
])
def test_bad_waypoints_are_refused(wps, msg):
    with pytest.raises(ConfigError) as e:
        Path(wps)
    assert msg in str(e.value)


def test_a_uav_that_reaches_the_first_leg_away_from_waypoint_1_takes_the_target_along():
    # Start off the path: the UAV meets segment 1 at (6, 1), 6.1 m from waypoint 1, never within
    # R_la = 3 of it. The circle crosses the leg at x = 6 -/+ sqrt(8): the target moves to the exit.
    vt = VirtualTarget(Path(L_PATH), 3.0)
    vt.update(6.0, 1.0)
    assert vt.state.seg == 0 and math.isclose(vt.state.s, 6.0 + math.sqrt(8.0), rel_tol=1e-12)
    # ... and onwards round the corner as before
    vt.update(8.0, 0.0)
    assert vt.state.seg == 1 and math.isclose(vt.point[1], math.sqrt(5.0), rel_tol=1e-12)


@pytest.mark.parametrize("uav", [(-4.0, 1.0),    # behind waypoint 1: the crossings lie before the target
                                 (5.0, 3.5),     # beside the leg, the circle misses its line
                                 (14.0, -1.0),   # the line's crossings lie beyond the segment's end
                                 ])
def test_a_target_outside_the_circle_waits_unless_the_circle_meets_its_segment_ahead(uav):
    vt = VirtualTarget(Path(L_PATH), 3.0)
    vt.update(*uav)
    assert (vt.state.seg, vt.state.s) == (0, 0.0)


def test_the_target_never_jumps_to_a_later_segment_the_uav_passes_near():
    # An out-and-back: the UAV flies beside the return leg first; the target stays on leg 1
    # wherever the circle meets only the other leg.
    p = Path([[0.0, 0.0], [20.0, 0.0], [20.0, 4.0], [0.0, 4.0]])
    vt = VirtualTarget(p, 3.0)
    vt.update(10.0, 6.5)     # 2.5 m from the return leg, 6.5 m from the first one
    assert (vt.state.seg, vt.state.s) == (0, 0.0)


def test_the_nearest_leg_window_walks_back_two_look_aheads_from_the_target():
    p = Path([[0, 0], [10, 0], [13, 0], [14, 0], [30, 0]])   # segments of 10, 3, 1 and 16 m
    pa = p.arrays(np)
    seg = np.array([3, 3, 3, 2, 0])
    s = np.array([12.0, 5.0, 0.5, 1.0, 4.0])
    # 12 m into the last segment: only it; 5 m: back over 1 and 3 m (9 m < 10) into the 10-m one;
    # 0.5 m: the same; 1 m into the 1-m segment: its start is 1 m back, the 3-m one's 4 m, the 10-m one's
    lo = window_start(pa, seg, s, 10.0)
    np.testing.assert_array_equal(lo, [3, 0, 0, 0, 0])
    # 4.5 m back: 5 m into the last segment stays there; 0.5 m reaches back 0.5 + 1 + 3 = 4.5 m (not shorter:
    # the 10-m segment is out); 1 m into the 1-m segment reaches the 10-m one (1 + 3 < 4.5)
    np.testing.assert_array_equal(window_start(pa, seg, s, 4.5), [3, 3, 1, 0, 0])


def test_the_nearest_leg_terms_measure_against_the_window_only():
    # an out-and-back: 3 m between the legs; the UAV 0.8 m from the return leg, 2.2 m from the first
    p = Path([[0.0, 0.0], [30.0, 0.0], [30.0, 3.0], [0.0, 3.0]])
    pa = p.arrays(np)
    x, y = np.array([10.0]), np.array([2.2])
    d, near = nearest_segment(pa, x, y)
    assert near[0] == 2 and d[0] == pytest.approx(0.8)
    d, near = nearest_segment(pa, x, y, lo=np.array([0]), hi=np.array([0]))
    assert near[0] == 0 and d[0] == pytest.approx(2.2)
    d, near = nearest_segment(pa, x, y, lo=np.array([0]), hi=np.array([2]))   # the window reaches it
    assert near[0] == 2 and d[0] == pytest.approx(0.8)


def test_the_one_position_target_update_is_the_array_update_bit_for_bit():
    """advance_target_one (Python floats: the truth loop, the target node, the controllers' tracker) against
    advance_target on arrays, over random positions and states on a path with short and long segments, corners
    past 90 degrees and a return to its start (several switches in one update)."""
    from mppi_guidance_ros.core.path import advance_target, advance_target_one  # noqa: PLC0415

    path = Path([(0, 0), (30, 0), (30.5, 0.2), (31, 20), (10, 5), (2, 1), (0, 0)])
    rng = np.random.default_rng(3)
    n = 20000
    seg = rng.integers(0, path.n_segments, n)
    s = rng.uniform(0, 1, n) * path.length[seg]
    ahead = np.minimum(seg + rng.integers(0, 3, n), path.n_segments - 1)   # positions near the path ahead
    px, py = path.point(ahead, rng.uniform(0, 1, n) * path.length[ahead])
    px, py = px + rng.normal(0, 3, n), py + rng.normal(0, 3, n)
    moved = switched = multi = 0
    for look in (0.3, 5.0, 40.0):
        want_seg, want_s = advance_target(path.arrays(np), px, py, seg, s, look)
        segs = path.segments()
        got = [advance_target_one(segs, float(px[i]), float(py[i]), int(seg[i]), float(s[i]), look) for i in range(n)]
        assert [g[0] for g in got] == want_seg.tolist()
        assert np.array_equal(np.array([g[1] for g in got]), want_s)
        moved, switched = moved + (want_s != s).sum(), switched + (want_seg != seg).sum()
        multi += (want_seg - seg > 1).sum()
    assert moved > 1000 and switched > 100 and multi > 0, (moved, switched, multi)
