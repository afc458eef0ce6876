"""Wind models: the velocity of the air mass in ``map`` (ENU) [m/s] as a function of time.

All models are pure functions of time (the gust model is seeded), so a run is
reproducible and the truth simulator can sample any instant (mid-step included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

WIND_MODELS = ("none", "constant", "sinusoid", "gust")


class WindModel:
    """Base class: ``__call__(t) -> (wx, wy)`` in m/s."""

    name = "none"

    def __call__(self, t: float) -> tuple[float, float]:
        return 0.0, 0.0

    def describe(self) -> dict:
        return {"model": self.name}


@dataclass
class NoWind(WindModel):
    name = "none"


@dataclass
class ConstantWind(WindModel):
    """A steady wind ``(x, y)`` [m/s]."""

    x: float = 0.0
    y: float = 0.0
    name = "constant"

    def __call__(self, t):
        return float(self.x), float(self.y)

    def describe(self):
        return {"model": self.name, "x": self.x, "y": self.y}


@dataclass
class SinusoidWind(WindModel):
    """Per axis ``mean + amplitude * sin(2 pi f t + phase)``.

    The paper's case 4.3 is ``mean=(-4, 0), amplitude=(1, 0), frequency=(0.1, 0)``
    i.e. ``v_wx = -4 + sin(0.2 pi t)``, ``v_wy = 0``.
    """

    mean: tuple = (0.0, 0.0)
    amplitude: tuple = (0.0, 0.0)
    frequency: tuple = (0.0, 0.0)   # [Hz]
    phase: tuple = (0.0, 0.0)       # [rad]
    name = "sinusoid"

    def __call__(self, t):
        (mx, my), (ax, ay), (fx, fy), (px, py) = self.mean, self.amplitude, self.frequency, self.phase
        return (float(mx + ax * math.sin(2.0 * math.pi * fx * t + px)),
                float(my + ay * math.sin(2.0 * math.pi * fy * t + py)))

    def describe(self):
        return {"model": self.name, "mean": list(self.mean), "amplitude": list(self.amplitude),
                "frequency": list(self.frequency), "phase": list(self.phase)}


@dataclass
class GustWind(WindModel):
    """Seeded random gusts on top of a mean wind.

    A sum of ``components`` sinusoids per axis with random phases and frequencies
    drawn log-uniformly in ``[f_min, f_max]`` Hz, amplitudes falling as ``f^-5/6``
    (a von Karman-like spectrum), scaled so that each axis has standard deviation
    ``intensity`` [m/s]. Deterministic in ``t`` for a given ``seed``.
    """

    mean: tuple = (0.0, 0.0)
    intensity: float = 1.0
    f_min: float = 0.02
    f_max: float = 2.0
    components: int = 16
    seed: int = 0
    name = "gust"
    _freq: np.ndarray = field(init=False, repr=False)
    _amp: np.ndarray = field(init=False, repr=False)
    _phase: np.ndarray = field(init=False, repr=False)
    _omega: np.ndarray = field(init=False, repr=False)   # 2 pi _freq [rad/s]

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        n = int(self.components)
        self._freq = np.exp(rng.uniform(np.log(self.f_min), np.log(self.f_max), size=(2, n)))
        amp = self._freq ** (-5.0 / 6.0)
        # Variance of sum a_i sin(.) is sum a_i^2 / 2.
        amp *= self.intensity / np.sqrt(0.5 * np.sum(amp ** 2, axis=1, keepdims=True))
        self._amp = amp
        self._phase = rng.uniform(0.0, 2.0 * np.pi, size=(2, n))
        self._omega = 2.0 * np.pi * self._freq

    def __call__(self, t):
        g = np.sum(self._amp * np.sin(self._omega * t + self._phase), axis=1)
        return float(self.mean[0] + g[0]), float(self.mean[1] + g[1])

    def describe(self):
        return {"model": self.name, "mean": list(self.mean), "intensity": self.intensity,
                "f_min": self.f_min, "f_max": self.f_max, "components": self.components,
                "seed": self.seed}


_FIELDS = {
    "none": set(),
    "constant": {"x", "y"},
    "sinusoid": {"mean", "amplitude", "frequency", "phase"},
    "gust": {"mean", "intensity", "f_min", "f_max", "components", "seed"},
}


def wind_from_config(cfg: dict | None, where: str = "wind") -> WindModel:
    """Build a wind model from a mapping like ``{model: sinusoid, mean: [-4, 0], ...}``.

    Raises :class:`~mppi_guidance_ros.core.validation.ConfigError` naming the field.
    """
    from .validation import ConfigError, check_keys, finite, pair, positive  # noqa: PLC0415

    if cfg is None:
        return NoWind()
    if not isinstance(cfg, dict):
        raise ConfigError(f"{where}: expected a mapping, got {cfg!r}")
    model = cfg.get("model", "none")
    if model not in _FIELDS:
        raise ConfigError(f"{where}.model: unknown wind model {model!r} (expected one of {', '.join(WIND_MODELS)})")
    check_keys(cfg, _FIELDS[model] | {"model"}, where)
    if model == "none":
        return NoWind()
    if model == "constant":
        return ConstantWind(finite(cfg.get("x", 0.0), f"{where}.x"), finite(cfg.get("y", 0.0), f"{where}.y"))
    if model == "sinusoid":
        return SinusoidWind(pair(cfg.get("mean", [0, 0]), f"{where}.mean"),
                            pair(cfg.get("amplitude", [0, 0]), f"{where}.amplitude"),
                            pair(cfg.get("frequency", [0, 0]), f"{where}.frequency"),
                            pair(cfg.get("phase", [0, 0]), f"{where}.phase"))
    f_min = positive(cfg.get("f_min", 0.02), f"{where}.f_min")
    f_max = positive(cfg.get("f_max", 2.0), f"{where}.f_max")
    if f_max <= f_min:
        raise ConfigError(f"{where}.f_max: {f_max} must exceed f_min {f_min}")
    comps = cfg.get("components", 16)
    if not isinstance(comps, int) or isinstance(comps, bool) or comps < 1:
        raise ConfigError(f"{where}.components: expected an integer >= 1, got {comps!r}")
    seed = cfg.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"{where}.seed: expected an integer >= 0, got {seed!r}")
    intensity = finite(cfg.get("intensity", 1.0), f"{where}.intensity")
    if intensity < 0:
        raise ConfigError(f"{where}.intensity: must be >= 0, got {intensity}")
    return GustWind(pair(cfg.get("mean", [0, 0]), f"{where}.mean"), intensity, f_min, f_max, comps, seed)
