"""Model Predictive Path Integral control (paper eqs. 5-8, Algorithm 1).

One iteration, for K sampled control sequences of N steps of ``control_dt``:

1. ``du ~ N(0, sigma^2)``; perturbed controls ``v = clip(u + du, -a_max, a_max)``;
   the effective perturbation is ``du = v - u`` (saturation is part of the sample; with
   ``plan_margin`` m, not in the paper, the sample clips to ``a_plan = a_max (1 + m)`` for ``du`` and
   the kinematics fly it clipped to ``a_max``: see :meth:`MPPI.rollout_costs`); with
   ``saturated_samples`` (not in the paper) samples 0 and 1 are the constant full turns
   ``v = +-a_max`` instead (:func:`saturated_noise`), and with ``saturated_prefixes`` P the next
   2 P samples are full turns for the first ``j N // (P + 1)`` steps, then the nominal sequence
   (:func:`saturated_columns`);
2. roll out eqs. 1-3 with the wind estimate held over the horizon, advance the
   virtual target along the path inside every rollout (segment switches included);
3. modified cost-to-go (eqs. 7-8)::

     S_k = phi(x_N) + sum_t [ q(x_t) + 1/2 u_t R u_t + (1 - 1/nu)/2 du_t R du_t + u_t R du_t ]

4. weights ``w_k = exp(-(S_k - min S) / lambda) / sum`` (min-cost baseline), update
   ``u <- u + sum_k w_k du_k`` (eq. 6), apply ``u_0``, shift ``u`` for the warm start.

The array backend's arithmetic (NumPy, also on CuPy arrays: ``backend='array'`` on ``cuda``) is
:mod:`mppi_guidance_ros.core.array_engine`, for one flight here and for many in the campaign's CPU engine; the
fused CUDA kernel backend lives in :mod:`mppi_guidance_ros.core.mppi_fused`, the fused
parallel CPU backend (Numba, ``backend='jit'``) in :mod:`mppi_guidance_ros.core.mppi_jit`.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import replace

import numpy as np

from . import array_engine as ae
from .array_engine import rollout_peak  # noqa: F401  (re-exported)
from .backend import array_module, get_array_module, to_numpy
from .validation import ConfigError, check_keys, positive
from .value_provider import ValueProvider
from .costs import CostModel
from .mppi_result import MPPIResult, predict_trajectory  # noqa: F401  (MPPIResult: re-exported)
from .mppi_steps import WarmUpRule
from .path import Path, TargetState
from .settings import (MAX_HORIZON, MAX_PREFIXES, MAX_SAMPLES, refused_values, rows, table_dataclass,  # noqa: F401
                       validate)
from .smoothing import PlanSmoother
from .terms import engine_features
from .vehicle import RollDynamics

# Cost features (:meth:`CostModel.features`) each fused-kernel backend implements, from the table of
# cost terms (core/terms.py). A cost that uses anything else runs on the array path (backend ``auto``)
# or is refused (backend named explicitly); it is never evaluated with a term silently dropped.
KERNEL_FEATURES = {"kernel": engine_features("kernel"), "jit": engine_features("jit")}
BACKENDS = ("auto", "array", "kernel", "jit")
_LOG = logging.getLogger(__name__)
_AUTO_LOGGED = set()


def auto_backend(device: str, log=None) -> str:
    """What ``backend='auto'`` means on a resolved ``device``: ``kernel`` on cuda; on cpu ``jit``
    when Numba imports, else ``array`` (the choice and its reason logged once per process)."""
    if device == "cuda":
        return "kernel"
    from .mppi_jit import numba_status  # noqa: PLC0415

    ok, why = numba_status()
    chosen = "jit" if ok else "array"
    msg = f"backend auto on cpu -> {chosen}" + ("" if ok else f" ({why}; the NumPy array path)")
    if msg not in _AUTO_LOGGED:
        _AUTO_LOGGED.add(msg)
        (log or _LOG.info)(msg)
    return chosen


def resolve_backend(backend: str, device: str, log=None) -> str:
    """The backend ``MPPI`` runs for ``backend`` on a resolved ``device`` (before any cost is known:
    ``MPPI`` may still fall back to ``array`` for a cost term the fused backend lacks).

    ``auto`` -> :func:`auto_backend`; ``kernel`` needs cuda, ``jit`` the CPU and Numba; other
    names raise :class:`ConfigError` naming the value.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend: unknown value {backend!r} (expected one of {', '.join(BACKENDS)})")
    if backend == "auto":
        return auto_backend(device, log)
    if backend == "kernel" and device != "cuda":
        raise ConfigError(f"backend: 'kernel' needs device cuda (resolved to {device})")
    if backend == "jit":
        if device != "cpu":
            raise ConfigError(f"backend: 'jit' needs device cpu (resolved to {device})")
        from .mppi_jit import numba_status  # noqa: PLC0415

        ok, why = numba_status()
        if not ok:
            raise ConfigError(f"backend: 'jit' needs numba ({why})")
    return backend


def prepare_backend(backend: str) -> float:
    """Compile (or load from the on-disk caches) what a resolved ``backend`` runs, before any
    pose: the JIT functions (``jit``, ~10 s on a first start, then 0.2-0.7 s) or the CUDA module
    (``kernel``). A node calls this before it subscribes, so that nothing waits on a compile once
    it is on the graph. Returns the seconds it took (0 where there is nothing to build)."""
    t0 = time.perf_counter()
    if backend == "jit":
        from .mppi_jit import compile_kernel  # noqa: PLC0415

        compile_kernel()
    elif backend == "kernel":
        from .fused_params import compiled_module  # noqa: PLC0415

        # MPPI's kernel runs without fast math; CuPy compiles a RawModule at its first use, not when it is made
        compiled_module(False).get_function("gen_noise")
    return time.perf_counter() - t0


def saturated_noise(a_max: float, xp=np, dtype=np.float64):
    """The noise of the two saturated samples, ``(2,)``: ``+2 a_max`` and ``-2 a_max`` (``a_max``: the
    plan's bound, ``MPPIConfig.a_plan``, which is ``a_max`` without a ``plan_margin``).

    With ``v = clip(u + noise, -a_max, a_max)`` and ``|u| <= a_max`` (the update is a weighted mean
    of clipped samples) they are exactly the constant full-left and full-right turn over the whole
    horizon, whatever the nominal sequence, so ``du = +-a_max - u``. Every backend draws them in
    place of the Gaussian noise of samples 0 and 1 (``MPPIConfig.saturated_samples``): the extreme
    turns are always among the candidates, which a Gaussian around the warm start rarely reaches
    (the turn-direction decision at the trapezoid's 117-degree corner in a strong wind: docs/RESULTS.md,
    "Saturated samples and the track reference").
    They are weighted like any other sample (eq. 6, with their control cost)."""
    return xp.asarray([2.0 * a_max, -2.0 * a_max], dtype=dtype)


def saturated_prefix_length(j: int, prefixes: int, horizon: int) -> int:
    """Steps of full turn of the ``j``-th (1-based) pair of ``prefixes`` saturated prefixes:
    ``j N // (P + 1)`` (N = 20, P = 3: 5, 10 and 15 steps)."""
    return (j * horizon) // (prefixes + 1)


@functools.lru_cache(maxsize=64)
def _vehicle(tau: float, rate: float, bank: float) -> RollDynamics:
    return RollDynamics(tau, rate, bank)


def saturated_columns(config: "MPPIConfig", xp=np, dtype=np.float64):
    """The noise ``(N, n)`` of the ``n = config.n_saturated`` deterministic samples, which every
    backend draws in place of the Gaussian noise of samples ``0 .. n - 1``:

    * ``saturated_samples``: samples 0 and 1, :func:`saturated_noise` at every step (the constant
      full-left and full-right turn);
    * ``saturated_prefixes`` P: the next 2 P samples, pairs ``j = 1 .. P``: ``+2 a_max`` (left, the
      even one) or ``-2 a_max`` for the first :func:`saturated_prefix_length` steps and 0 after
      them: a full turn *now*, then the current plan. The clip makes the prefix exactly
      ``+-a_max`` whatever the nominal.

    A Gaussian around a warm start that hesitates between the two turns (a strong tail wind at a
    sharp corner: the weighted mean of left and right turns flies neither, RESULTS.md "Saturated
    prefixes") almost never holds a full turn for a part of the horizon and then lets go; these
    samples put the committed turns among the candidates, weighted like every other sample."""
    N, n = config.horizon, config.n_saturated
    out = np.zeros((N, n))
    k = 0
    if config.saturated_samples:
        out[:, :2] = saturated_noise(config.a_plan)
        k = 2
    P = config.saturated_prefixes
    for j in range(1, P + 1):
        m = saturated_prefix_length(j, P, N)
        out[:m, k] = 2.0 * config.a_plan
        out[:m, k + 1] = -2.0 * config.a_plan
        k += 2
    return xp.asarray(out, dtype=dtype)


def missing_features(cost: CostModel, backend: str) -> list:
    """Features of ``cost`` that the fused backend ``backend`` does not implement (sorted)."""
    return sorted(cost.features() - KERNEL_FEATURES.get(backend, frozenset()))


@table_dataclass("mppi")
class MPPIConfig:
    """MPPI hyper-parameters: one field per ``mppi`` row of :mod:`~mppi_guidance_ros.core.settings`
    (its default, type, bounds and unit; ``lambda_`` holds the YAML key ``lambda``)."""

    @property
    def a_plan(self) -> float:
        """The bound of the plan (the nominal sequence): ``a_max (1 + plan_margin)`` [m/s^2]. The
        rollouts and the command clip to ``a_max``; see :meth:`MPPI.rollout_costs`."""
        return self.a_max * (1.0 + self.plan_margin)

    @property
    def rollout_vehicle(self) -> RollDynamics:
        """The vehicle the rollouts fly (``roll_*``; :data:`~mppi_guidance_ros.core.vehicle.IDEAL`: the paper's); one
        object per set of values (every control step reads it)."""
        return _vehicle(self.roll_time_constant, self.roll_rate_max_deg, self.roll_max_deg)

    @property
    def n_saturated(self) -> int:
        """How many of the K samples are deterministic (:func:`saturated_columns`): 2 with
        ``saturated_samples``, plus 2 per saturated prefix."""
        return (2 if self.saturated_samples else 0) + 2 * self.saturated_prefixes

    def validated(self, where: str = "mppi") -> "MPPIConfig":
        """``self`` if every field is within its row's type and bounds and the saturated samples fit; else
        :class:`ConfigError` naming ``where``, the field and the value."""
        w = where
        validate(self, "mppi", w)
        sp = self.saturated_prefixes
        if sp and self.horizon < sp + 1:
            raise ConfigError(f"{w}.saturated_prefixes: {sp} prefixes need horizon >= {sp + 1} (each at least "
                              f"one step, all different), got horizon {self.horizon}")
        win = self.savgol_window
        if win and (win < 3 or win % 2 == 0):
            raise ConfigError(f"{w}.savgol_window: must be 0 (off) or odd and >= 3, got {win}")
        if win and self.savgol_order >= win:
            raise ConfigError(f"{w}.savgol_order: must be below savgol_window ({win}), got {self.savgol_order}")
        if self.n_saturated and self.samples < self.n_saturated + 1:
            which = "saturated_samples" if not sp else "saturated_prefixes"
            raise ConfigError(f"{w}.{which}: needs samples >= {self.n_saturated + 1} ({self.n_saturated} of them "
                              f"are the saturated sequences), got samples {self.samples}")
        return self

    @classmethod
    def from_dict(cls, d: dict, base: "MPPIConfig | None" = None, where: str = "mppi") -> "MPPIConfig":
        """From YAML keys (``lambda`` instead of ``lambda_``); unknown keys are errors."""
        attr = {s.name: s.attr for s in rows("mppi")}
        check_keys(d, set(attr) | {"cost"}, where)
        kw = {attr[k]: v for k, v in d.items() if k != "cost"}
        try:
            cfg = replace(base or cls(), **kw)
        except TypeError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        return cfg.validated(where)

    def to_dict(self) -> dict:
        """The settings by their YAML keys (``lambda``)."""
        return {s.name: getattr(self, s.attr) for s in rows("mppi")}


class MPPI:
    """MPPI guidance controller for the planar UAV.

    Parameters are an :class:`MPPIConfig`, a :class:`CostModel`, the :class:`Path`,
    the airspeed [m/s] and look-ahead distance [m] of the virtual target.
    ``device`` is ``cpu`` or ``cuda`` (resolved already); ``backend`` is ``auto`` (the
    kernel on ``cuda``; on ``cpu`` the JIT backend when Numba imports, else the array code
    path: :func:`auto_backend`; where the fused backend lacks a term of the cost, the JIT
    backend on the CPU if it has them, else the array path, with :attr:`fallback_reason`),
    ``array`` (the NumPy/CuPy code path), ``kernel`` (fused CUDA kernel, cuda only) or ``jit`` (fused parallel CPU kernel, Numba, cpu only; it is
    compiled, or loaded from the cache, here).

    With the ``cost_to_go`` term, :attr:`cost_to_go` (a
    :class:`~mppi_guidance_ros.core.value_provider.ValueProvider`) keeps its grid for the path and
    the wind estimate of each :meth:`command`; ``cost_to_go_mode`` is ``lockstep`` (the grid is
    used ``delay`` seconds of ``now`` after its request; the scenario runner) or ``worker`` (a
    worker process computes it; the nodes).
    """

    def __init__(self, config: MPPIConfig, cost: CostModel, path: Path, airspeed: float,
                 look_ahead: float, device: str = "cpu", seed: int = 0, backend: str = "auto",
                 dtype=np.float64, cost_to_go_mode: str = "lockstep"):
        self.config = config.validated()
        self.cost = cost
        self.path = path
        self.airspeed = positive(airspeed, "airspeed")
        self.look_ahead = positive(look_ahead, "look_ahead")
        self.device = device
        self.fallback_reason = None  # why ``auto`` chose the array path over a kernel, if it did
        if backend not in BACKENDS:
            raise ConfigError(f"backend: unknown value {backend!r} (expected one of {', '.join(BACKENDS)})")
        auto = backend == "auto"
        if auto:
            backend = auto_backend(device)
            if backend != "array" and missing_features(cost, backend):
                why = f"cost terms {', '.join(missing_features(cost, backend))} are not in the {backend} backend"
                from .mppi_jit import numba_status  # noqa: PLC0415

                if backend == "kernel" and not missing_features(cost, "jit") and numba_status()[0]:
                    # the fused CPU backend has them: faster than the array path's many small GPU kernels
                    self.fallback_reason = why + "; using the CPU jit backend"
                    backend, device = "jit", "cpu"
                else:
                    self.fallback_reason = why + "; using the array path"
                    backend = "array"
                _LOG.info("MPPI: %s", self.fallback_reason)
        elif backend in KERNEL_FEATURES and missing_features(cost, backend):
            raise ConfigError(f"backend: {backend!r} does not implement the cost terms "
                              f"{', '.join(missing_features(cost, backend))} (use backend 'auto' or 'array')")
        refused = refused_values(self.config, backend) if backend != "array" else {}
        if refused and self.fallback_reason is None and auto:
            from .mppi_jit import numba_status  # noqa: PLC0415

            why = "; ".join(f"{k} ({v})" for k, v in refused.items())
            if backend == "kernel" and numba_status()[0] and not missing_features(cost, "jit") \
                    and not refused_values(self.config, "jit"):
                self.fallback_reason = f"the kernel backend does not fly {why}; using the CPU jit backend"
                backend, device = "jit", "cpu"
            else:
                self.fallback_reason = f"the {backend} backend does not fly {why}; using the array path"
                backend = "array"
            _LOG.info("MPPI: %s", self.fallback_reason)
        elif refused:
            k, v = next(iter(refused.items()))
            raise ConfigError(f"mppi.{k}: backend {backend!r} does not fly it ({v}), got {getattr(self.config, k)!r} "
                              "(use backend 'auto', 'jit' or 'array')")
        self.backend = backend
        self.device = device
        self.xp = array_module(device)
        self.dtype = dtype
        self.seed = int(seed)
        self.keep_rollouts = False  # set True to keep the last iteration's sampled trajectories
        self._last_rollout = None
        self.cost_to_go_mode = cost_to_go_mode
        self.cost_to_go = None   # the ValueProvider of the cost_to_go term (None without the term)
        self.value_grid = None   # the grid the next iteration uses (set by command from cost_to_go)
        self._make_provider()
        self._kernel = None
        self._jit = None
        if backend == "kernel":
            from .mppi_fused import FusedMPPIKernel  # noqa: PLC0415

            self._kernel = FusedMPPIKernel(self)
        elif backend == "jit":
            from .mppi_jit import JitMPPI  # noqa: PLC0415

            self._jit = JitMPPI(self)  # compiles (or loads from the cache) before the first pose
        self.reset()

    def _make_provider(self):
        cm = self.cost
        want = cm.cost_to_go_settings if cm.cost_to_go else None
        have = self.cost_to_go.settings if self.cost_to_go is not None else None
        if want == have and (want is None or (self.cost_to_go.a_max, self.cost_to_go.airspeed) ==
                             (self.config.a_max, self.airspeed)):
            return
        if self.cost_to_go is not None:
            self.cost_to_go.close()
        self.cost_to_go = None if want is None else ValueProvider(want, self.airspeed, self.config.a_max,
                                                                  self.look_ahead, self.cost_to_go_mode)
        self.value_grid = None

    def close(self):
        """Stop the cost-to-go worker, if there is one."""
        if self.cost_to_go is not None:
            self.cost_to_go.close()

    # -- state -----------------------------------------------------------------
    def reset(self):
        """Zero the nominal sequence, reseed the noise generator and restart the cost-to-go's stall detector."""
        self.u = self.xp.zeros(self.config.horizon, dtype=self.dtype)
        self.rng = self.xp.random.default_rng(self.seed)
        self.steps = 0  # control steps since the reset
        self.warm_step = True     # this step runs warmup_iterations (the first after a reset; see rewarm_wind)
        self._warm = WarmUpRule()
        self.flown = 0.0          # [m/s^2] the acceleration the rollouts' vehicle flies now, by its model
        self.last_command = 0.0   # [m/s^2] the command given last (the command-rate term's a_-1)
        self._make_smoother()
        if getattr(self, "cost_to_go", None) is not None:
            self.cost_to_go.restart()   # the stall detector's history belongs to the run before the reset
        if self._kernel is not None:
            self._kernel.reset()
        if self._jit is not None:
            self._jit.reset()

    def _make_smoother(self):
        """The plan's Savitzky-Golay filter of ``savgol_*`` (``None``: off), its history empty."""
        c = self.config
        self.smoother = PlanSmoother(c.savgol_window, c.savgol_order) if c.savgol_window else None

    def set_path(self, path: Path):
        self.path = path
        if self._kernel is not None:
            self._kernel.set_path(path)

    def sequence(self) -> np.ndarray:
        """The nominal (warm-start) control sequence (N,) as float64 NumPy, a copy (every backend)."""
        if self._kernel is not None:
            return self._kernel.u
        return to_numpy(self.u).astype(float)

    def set_sequence(self, seq) -> None:
        """Start the next step from the nominal sequence ``seq`` (N,) (every backend): another instance's
        :meth:`sequence` carries its warm start over; a shifted one skips control ticks."""
        if self._kernel is not None:
            self._kernel.set_sequence(seq)
        else:  # the array path and the JIT backend keep it in ``u``
            self.u = self.xp.asarray(seq, dtype=self.dtype)

    def update_config(self, config: MPPIConfig, cost: CostModel | None = None):
        """Apply new tunables at run time. Structural sizes (K, N) cannot change."""
        config = config.validated()
        if (config.samples, config.horizon) != (self.config.samples, self.config.horizon):
            raise ConfigError("samples/horizon: structural sizes are fixed after construction")
        refused = refused_values(config, self.backend) if self.backend != "array" else {}
        if refused:
            k, why = next(iter(refused.items()))
            raise ConfigError(f"mppi.{k}: backend {self.backend!r} does not fly it ({why}), got {getattr(config, k)!r}")
        smoothing = (config.savgol_window, config.savgol_order) != (self.config.savgol_window,
                                                                     self.config.savgol_order)
        self.config = config
        if smoothing:
            self._make_smoother()
        if cost is not None:
            if self._kernel is not None and missing_features(cost, self.backend):
                # The kernel would ignore these terms: continue on the array path instead.
                self.fallback_reason = (f"cost terms {', '.join(missing_features(cost, self.backend))} are not "
                                        f"in the {self.backend} backend; using the array path")
                warm = getattr(self._kernel, "_U", None)  # the kernel's warm-start sequence
                self._kernel = None
                self.backend = "array"
                if warm is not None:
                    self.u = self.xp.asarray(warm, dtype=self.dtype)
                self.rng = self.xp.random.default_rng(self.seed + self.steps)
            if self._jit is not None and missing_features(cost, self.backend):
                self.fallback_reason = (f"cost terms {', '.join(missing_features(cost, self.backend))} are not "
                                        f"in the {self.backend} backend; using the array path")
                self._jit = None
                self.backend = "array"
                self.rng = self.xp.random.default_rng(self.seed + self.steps)
                _LOG.warning("MPPI: %s", self.fallback_reason)
            self.cost = cost
        self._make_provider()
        self.u = self.xp.clip(self.u, -config.a_plan, config.a_plan)

    # -- the pieces of one iteration (pure functions of their inputs) -----------
    def sample_noise(self):
        """Gaussian perturbations, shape ``(N, K)`` (time first, samples contiguous); with
        ``saturated_samples`` / ``saturated_prefixes`` the first ``n_saturated`` columns are
        :func:`saturated_columns` instead (:func:`~mppi_guidance_ros.core.array_engine.draw_noise`), with
        ``noise_correlation`` correlated along time (smoothed sampling, :func:`~.array_engine.correlate`)."""
        c = self.config
        sat = saturated_columns(c, self.xp, self.dtype) if c.n_saturated else None
        return ae.draw_noise([self.rng], c.noise_sigma, (c.horizon, c.samples), sat, self.dtype,
                             c.noise_correlation)[:, 0]

    def rollout_costs(self, state, target: TargetState, wind, u, noise, a0: float = 0.0):
        """Modified costs ``S`` (K,) and effective perturbations ``du`` (N, K) for ``noise`` (N, K): the array
        engine's (:func:`~mppi_guidance_ros.core.array_engine.rollout_costs`) for one flight.

        ``plan_margin`` (not in the paper): the samples clip to the plan's bound ``a_plan``, which gives
        ``du`` (the update, eq. 6, and the control cost), and the rollout flies them clipped to ``a_max``.
        Without it the updated plan is a weighted mean of samples within ``+-a_max``, so where the best
        control is the limit the plan lies just inside it: on the wind envelope's line start-up MPPI
        commanded 29.5-29.95 m/s^2 where NPFG flew the 30 m/s^2 limit (RESULTS.md, "The plan margin").
        With it the plan can reach past the limit, and the command (:meth:`flyable`) is the limit."""
        x0, y0, psi0 = (float(s) for s in state)
        S, du, px, py = ae.rollout_costs(
            u[None], noise[:, None], (x0, y0, psi0), (int(target.seg), float(target.s)),
            (float(wind[0]), float(wind[1])), self.config.nu, self.config, self.cost,
            self.path.arrays(get_array_module(noise), self.dtype), self.airspeed, self.look_ahead, self.value_grid,
            a0=a0, u_prev=self.last_command)
        if self.keep_rollouts:
            self._last_rollout = (x0, y0, px[:, 0], py[:, 0])
        return S[0], du[:, 0]

    def weights(self, S):
        """The weights (K,) of costs ``S`` (K,) (:func:`~mppi_guidance_ros.core.array_engine.weights`)."""
        return ae.weights(S, self.config.lambda_)

    def update_sequence(self, u, du, S):
        """Eq. 6 with the min-cost baseline: returns ``(u_new, weights)``."""
        u_new, w = ae.update(u[None], du[:, None], S[None], self.config.lambda_)
        return u_new[0], w[0]

    def predict(self, state, wind, u, a0: float = 0.0):
        """Trajectory (N+1, 3) predicted from ``state`` under the sequence ``u`` (flown by the rollouts' vehicle
        from the acceleration ``a0``)."""
        return predict_trajectory(state[:3], wind, u, self.airspeed, self.config.control_dt,
                                  self.config.rollout_vehicle, a0)

    def _predictor(self, state, wind, u, a0: float):
        """What predicts :meth:`predict`'s trajectory when it is read (``MPPIResult.optimal_trajectory``), with this
        step's state, wind, plan and settings."""
        return functools.partial(predict_trajectory, tuple(float(v) for v in state[:3]),
                                 (float(wind[0]), float(wind[1])), u, self.airspeed, self.config.control_dt,
                                 self.config.rollout_vehicle, a0)

    def candidate_trajectories(self, count: int):
        """Up to ``count`` sampled trajectories of the last iteration, evenly downsampled.

        Returns an array ``(count, N+1, 2)`` of positions (NumPy), or ``None`` when
        :attr:`keep_rollouts` was off or the backend does not keep its rollouts (the
        fused kernel never stores them).
        """
        if self._last_rollout is None or count <= 0:
            return None
        x0, y0, px, py = self._last_rollout
        k = px.shape[1]
        idx = self.xp.linspace(0, k - 1, min(int(count), k)).astype(self.xp.int64)
        out = np.empty((idx.shape[0], px.shape[0] + 1, 2))
        out[:, 0] = (x0, y0)
        out[:, 1:, 0] = to_numpy(px[:, idx]).T
        out[:, 1:, 1] = to_numpy(py[:, idx]).T
        return out

    # -- the control step ------------------------------------------------------
    def command(self, state, target: TargetState, wind=(0.0, 0.0), now: float | None = None) -> MPPIResult:
        """One control step of Algorithm 1 from ``state = (x, y, psi)``; ``now`` [s] is the clock of the
        cost-to-go grid's delay (by default the control steps times ``control_dt``)."""
        t0 = time.perf_counter()
        state, a0 = self._split_state(state)
        self._decide_warm_up(wind)
        if self.cost_to_go is not None:
            now = self.steps * self.config.control_dt if now is None else now
            arc = float(self.path.arc_start[int(target.seg)]) + float(target.s)
            self.value_grid = self.cost_to_go.update(self.path.waypoints, wind, now, arc)
        if self._kernel is not None:   # (the kernel shifts its plan on the device, and filters it there: smooths)
            seq, mn, mean, ess = self._kernel.solve(state, target, wind, a0, self.last_command)
            if self.smoother is not None and not self._kernel.smooths:
                seq = self.smoother.smooth(seq)
                self._kernel.set_next_plan(seq)
            fly = self.flyable(seq)
            res = MPPIResult(float(fly[0]), mn, mean, ess, self._predictor(state, wind, fly, a0), fly, 0.0)
        elif self._jit is not None:
            seq, mn, mean, ess = self._jit.command(state, target, wind, a0)
            if self.smoother is not None:
                seq = self.smoother.smooth(seq)
            self.u = seq
            fly = self.flyable(seq)
            res = MPPIResult(float(fly[0]), mn, mean, ess, self._predictor(state, wind, fly, a0), fly, 0.0)
            self.shift()
        else:
            iters = self.config.warmup_iterations if self.warm_step else self.config.iterations
            for _ in range(iters):
                noise = self.sample_noise()
                S, du = self.rollout_costs(state, target, wind, self.u, noise, a0)
                self.u, w = self.update_sequence(self.u, du, S)
            ess = float(ae.effective_sample_size(w))
            if self.smoother is not None:
                self.u = self.xp.asarray(self.smoother.smooth(to_numpy(self.u)), dtype=self.dtype)
            seq = self.flyable(to_numpy(self.u).astype(float))
            res = MPPIResult(float(seq[0]), float(S.min()), float(S.mean()), ess,
                             self._predictor(state, wind, seq, a0), seq, 0.0)
            self.shift()
        if self.cost_to_go is not None:
            a = self.cost_to_go.policy(state, wind, now)
            if a is not None:   # stalled: the grid's policy flies its manoeuvre (ValueProvider.policy)
                res.accel, res.override = a, "cost_to_go policy"
        veh = self.config.rollout_vehicle
        self.flown = veh.achieved(a0, res.accel, self.config.control_dt) if veh.active else float(res.accel)
        self.last_command = float(res.accel)
        if self.smoother is not None:
            self.smoother.given(res.accel)
        res.solve_time_s = time.perf_counter() - t0
        self.steps += 1
        return res

    def _split_state(self, state):
        """``((x, y, psi), a0)`` of a state ``(x, y, psi)`` or ``(x, y, psi, a)``: ``a`` [m/s^2] the lateral
        acceleration the vehicle flies now (the roll state of the rollouts' vehicle, ``roll_*``: from the yaw
        rate, ``a = V psi_dot``); without it, :attr:`flown`, the model's own prediction of it from the
        commands it gave. Clipped to ``+-a_max``, as the vehicle flies."""
        if len(state) > 3:
            a0 = float(state[3])
            state = state[:3]
        else:
            a0 = self.flown
        return state, min(max(a0, -self.config.a_max), self.config.a_max)

    def flyable(self, seq: np.ndarray) -> np.ndarray:
        """A copy of the plan ``seq`` (N,) as the vehicle flies it: clipped to ``a_max`` (the plan itself may
        exceed it by ``plan_margin``)."""
        return ae.flyable(seq, self.config.a_max)

    def _decide_warm_up(self, wind):
        """Whether this step runs ``warmup_iterations`` (:attr:`warm_step`, which every backend reads):
        :class:`~mppi_guidance_ros.core.mppi_steps.WarmUpRule`."""
        self.warm_step = self._warm.decide(self.steps, wind, self.config.rewarm_wind)

    @property
    def rewarms(self) -> int:
        """Warm-ups after the first (``rewarm_wind``) since the reset."""
        return self._warm.rewarms

    def shift(self):
        """Warm start: drop the applied command, repeat the last one."""
        self.u = ae.shift(self.u)
