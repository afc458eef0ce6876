"""Latency compensation and the warm start across dropped poses (real time; the single controller and the
fleet): the pose predicted forward by the recent latency, the control ticks between two poses, a sequence
shifted over them. ROS-free."""

from __future__ import annotations

import math

from .stats import RollingStats


def predict_pose(state, held: float, wind, airspeed: float, a_max: float, delay: float):
    """The pose ``delay`` [s] after ``state = (x, y, psi)`` under the command in effect ``held``
    (saturated at ``a_max``) and the wind estimate: the exact-arc step of the rollouts
    (:func:`~mppi_guidance_ros.core.dynamics.step`). Latency compensation solves from it."""
    import numpy as np  # noqa: PLC0415

    from ..core.dynamics import step  # noqa: PLC0415

    a = max(-a_max, min(a_max, float(held)))
    w = (0.0, 0.0) if wind is None else wind
    x, y, psi = step(state[0], state[1], state[2], np.float64(a), float(w[0]), float(w[1]), airspeed, delay)
    return np.array([float(x), float(y), math.remainder(float(psi), 2.0 * math.pi)])


def ticks_after(ns: int, prev_ns: int, ctrl_ns: int) -> int:
    """Control periods from the pose ``prev_ns`` to the pose ``ns`` (rounded)."""
    return int(round((ns - prev_ns) / ctrl_ns))


def shift_sequence(seq, n: int):
    """A warm-start sequence ``n`` steps on: its first ``n`` elements dropped, the last repeated."""
    import numpy as np  # noqa: PLC0415

    seq = np.asarray(seq, dtype=float)
    n = min(int(n), seq.shape[0])
    return np.concatenate([seq[n:], np.repeat(seq[-1:], n)]) if n > 0 else seq


def median_latency(stats: RollingStats, params) -> float:
    """[s] The latency compensation of the next solve from the recent solved commands' latencies:
    their median, at most ``max_command_age``; 0 when ``latency_compensation`` is off or fewer than 3."""
    if not params["latency_compensation"] or len(stats) < 3:
        return 0.0
    return min(stats.percentile(50), params["max_command_age"])
