"""One table of ranges for the quantities a scenario file and the nodes' parameters share.

``LIMITS[name] = (lo, hi, unit)``, both ends included. The scenario validator
(:mod:`~mppi_guidance_ros.core.scenario`) and the nodes' ``ParamSpec`` tables
(``mppi_guidance_ros/nodes/*.py``, ``*_specs()``) read their ranges from here, so a
scenario that loads can be flown by both engines (the ``ros`` engine hands the same
values to the nodes as parameters). The MPPI settings (the ``mppi:`` keys, the cost-to-go grid's)
have their ranges in their rows of :mod:`~mppi_guidance_ros.core.settings`, which take the shared
ones (``a_max``, ``cost_weight``, ``pursuit_gain``, ``keep_out_penalty``, ``position``) from here.

Size limits (documented in docs/RELIABILITY.md):

* the waypoints of a path: ``path.MAX_WAYPOINTS`` (checked by :class:`~mppi_guidance_ros.core.path.Path`);
* :data:`MIN_SEGMENT` [m], the shortest path segment: a shorter one has no usable
  direction (eq. 13's heading reference flips on a 1e-5 m segment);
* :data:`MAX_SCENARIO_BYTES`, :data:`MAX_YAML_NODES`, :data:`MAX_YAML_ALIASES`: the size of a
  scenario file, of its expanded YAML (aliases counted at every use) and its alias count;
* MPPI memory: :func:`mppi_bytes` estimates the working memory of K x N rollouts on a
  backend, :func:`check_mppi_memory` refuses a configuration that would not fit the device.
"""

from __future__ import annotations

import os

from .validation import ConfigError

LIMITS: dict[str, tuple] = {
    # vehicle and simulator
    "airspeed": (0.1, 1000.0, "m/s"),
    "sim_dt": (1e-5, 1.0, "s"),
    "duration": (0.0, 1e7, "s"),
    "a_max": (0.01, 1000.0, "m/s^2"),
    "position": (-1e7, 1e7, "m"),           # initial.x / initial.y, waypoints, keep-out zones
    "heading": (-10.0, 10.0, "rad"),        # initial.yaw (the scenario wraps heading_deg into [-180, 180))
    "roll_time_constant": (0.0, 10.0, "s"),   # the vehicle's roll lag (core/vehicle.py); 0: none
    "roll_rate_max": (0.0, 1000.0, "deg/s"),  # 0: no roll-rate limit
    "roll_max": (0.0, 89.0, "deg"),           # 0: no bank-angle limit (a_max alone)
    # wind
    "wind_speed": (-200.0, 200.0, "m/s"),   # constant x / y, sinusoid and gust mean, sinusoid amplitude
    "wind_frequency": (0.0, 1000.0, "Hz"),  # sinusoid frequency
    "wind_phase": (-100.0, 100.0, "rad"),
    "gust_intensity": (0.0, 100.0, "m/s"),
    "gust_frequency": (1e-6, 1000.0, "Hz"),  # f_min, f_max
    "gust_components": (1, 4096, ""),
    "gust_seed": (0, 2**31 - 1, ""),
    # guidance
    "look_ahead": (1e-3, 1e5, "m"),
    "pursuit_gain": (1e-3, 1e3, ""),        # pursuit.gain and cost.gain
    "ndo_gain": (1e-3, 1e4, "1/s"),
    # MPPI (its settings' own ranges: core/settings.py)
    "seed": (0, 2**31 - 1, ""),
    "cost_weight": (0.0, 1e9, ""),          # terminal weight and the weights of cost: weights
    "keep_out_penalty": (0.0, 1e12, ""),
    "max_wind": (0.0, 1e3, "m/s"),
}

MIN_SEGMENT = 1e-3          # [m]
MAX_SCENARIO_BYTES = 4 << 20
MAX_YAML_NODES = 200_000
MAX_YAML_ALIASES = 1000
MAX_TEXT = 1000             # characters of a scenario name; a description may have 10x that


def lo_hi(name: str) -> tuple:
    """``(lo, hi)`` of a quantity, for ``ParamSpec(..., unit, *lo_hi(name))``."""
    lo, hi, _ = LIMITS[name]
    return lo, hi


def check(name: str, value, where: str):
    """``value`` if it lies in ``LIMITS[name]``; else a :class:`ConfigError` naming ``where``."""
    lo, hi, unit = LIMITS[name]
    if not lo <= value <= hi:
        u = f" {unit}" if unit else ""
        raise ConfigError(f"{where}: {value!r} is outside [{_fmt(lo)}, {_fmt(hi)}]{u}")
    return value


def _fmt(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


# --------------------------------------------------------------------------- MPPI memory
# Bytes per sample and horizon step of one MPPI solve, measured with tracemalloc (peak of
# MPPI.command, float64 array backend, CPU; test_cli_scenarios.py checks the estimate is an
# upper bound): the perturbations, controls, three states and the cost per rollout step plus
# temporaries of the vectorised cost.
ARRAY_BYTES_PER_SAMPLE_STEP = 200
KERNEL_BYTES_PER_SAMPLE_STEP = 8     # the fused kernel keeps only the noise (float32) and U
MEMORY_FRACTION = 0.5                # of the device's memory one controller may take


def mppi_bytes(samples: int, horizon: int, backend: str = "array") -> int:
    per = KERNEL_BYTES_PER_SAMPLE_STEP if backend == "kernel" else ARRAY_BYTES_PER_SAMPLE_STEP
    return int(samples) * int(horizon) * per


def device_memory_bytes(device: str) -> int | None:
    """Total memory of ``device`` (``cpu``: physical RAM; ``cuda``: the current GPU), or None."""
    try:
        if device == "cuda":
            import cupy  # noqa: PLC0415

            return int(cupy.cuda.Device().mem_info[1])
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except Exception:  # noqa: BLE001 - unknown: no check
        return None


def check_mppi_memory(samples: int, horizon: int, device: str, backend: str = "array", where: str = "mppi",
                      total: int | None = None) -> None:
    """Refuse K x N rollouts whose working memory exceeds :data:`MEMORY_FRACTION` of the device."""
    total = device_memory_bytes(device) if total is None else total
    if total is None:
        return
    need = mppi_bytes(samples, horizon, backend)
    if need > MEMORY_FRACTION * total:
        raise ConfigError(f"{where}.samples x horizon: {samples} x {horizon} needs ~{need / 2**30:.1f} GiB on the "
                          f"{backend} backend, more than {MEMORY_FRACTION:.0%} of the {device} memory "
                          f"({total / 2**30:.1f} GiB)")
