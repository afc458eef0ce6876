"""The jit backend's object in :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend="jit"``): its parameters
for each call (:mod:`.params`), the fused iterations (:mod:`.rollout`, on the threads of :mod:`.pool`) and
the combine, and the interfaces the tests use (noise passed in or kept, the sampled rollouts).
"""

from __future__ import annotations

import numpy as np

from .numba_env import NUMBA_OK, NUMBA_REASON
from .params import build_parameters, write_grid, write_step
from .pool import default_threads, run_iteration
from .rollout import LANES, _combine, compile_kernel

_DUMMY2 = np.zeros((1, 1))   # the kernel's noise and rollout arguments where none is passed in or kept


class JitMPPI:
    """The CPU JIT backend of :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend='jit'``).

    ``MPPI`` uses it through :meth:`reset`, :meth:`set_path` and :meth:`command`; run-time
    changes of ``mppi.config`` / ``mppi.cost`` / ``mppi.path`` take effect at the next call (the
    parameters are rebuilt every iteration, ~10 us). The nominal sequence is ``mppi.u``.
    Test interfaces (noise passed in): :meth:`rollout_costs`, :meth:`iterate`, :meth:`sample_noise`.
    """

    def __init__(self, mppi):
        if mppi.device != "cpu":
            from ..backend import DeviceError  # noqa: PLC0415

            raise DeviceError(f"backend 'jit' needs device 'cpu', got device {mppi.device!r}")
        if not NUMBA_OK:
            from ..validation import ConfigError  # noqa: PLC0415

            raise ConfigError(f"backend: 'jit' needs numba ({NUMBA_REASON})")
        self.mppi = mppi
        self.threads = default_threads()  # (an attribute: tests and benchmarks set it)
        self.compile_s = compile_kernel()
        self._iter = 0
        K, N = mppi.config.samples, mppi.config.horizon
        self._S = np.empty(K)
        self._part = np.empty(((K + LANES - 1) // LANES, N + 4))
        self._stats = np.empty(3)
        self._key = None

    def reset(self):
        self._iter = 0

    def _params(self, state, target, wind, iteration, ext_noise=False, store_noise=False, store_roll=False,
                a0: float = 0.0):
        u_prev = self.mppi.last_command
        """:func:`build_parameters`, rebuilt only when the config, cost, path or sizes change (run-time
        changes are picked up at the next call); the per-call fields are written in place."""
        m = self.mppi
        key = (m.config, m.path, m.airspeed, m.look_ahead, m.seed, tuple(vars(m.cost).values()))
        if self._key is None or self._key[0] is not key[0] or self._key[1] is not key[1] or self._key[2:] != key[2:]:
            self._fp, self._ip, self._geo = build_parameters(m, state, target, wind, iteration, a0=a0, u_prev=u_prev)
            self._key = key
        fp, ip = self._fp, self._ip
        write_step(fp, ip, state, target, wind, iteration, ext_noise, store_noise, store_roll, a0, u_prev)
        self._vg = write_grid(fp, ip, m)
        return fp, ip, self._geo

    def set_path(self, path):
        pass

    def iterate(self, state, target, wind, u, noise=None, iteration=None, noise_out=None, rollouts=None,
                a0: float = 0.0):
        """One fused iteration from the sequence ``u``: ``(S, u_new, (min, mean, ess))``.

        ``noise`` (N, K): external (already scaled) noise instead of the Philox stream of
        ``iteration`` (default: the next one); ``noise_out`` (N, K) receives the drawn noise and
        ``rollouts`` ``(px, py)`` (N, K each) the sampled positions.
        """
        m = self.mppi
        it = self._iter if iteration is None else int(iteration)
        fp, ip, geo = self._params(state, target, wind, it, ext_noise=noise is not None,
                                   store_noise=noise_out is not None, store_roll=rollouts is not None, a0=a0)
        ext = _DUMMY2 if noise is None else np.ascontiguousarray(noise, dtype=np.float64)
        if noise is not None and ext.shape != (m.config.horizon, m.config.samples):
            raise ValueError(f"noise: expected shape {(m.config.horizon, m.config.samples)}, got {ext.shape}")
        u = np.ascontiguousarray(u, dtype=np.float64)
        rx, ry = (_DUMMY2, _DUMMY2) if rollouts is None else rollouts
        run_iteration(fp, ip, geo, self._vg, u, ext, self._S, self._part, _DUMMY2 if noise_out is None else noise_out,
                      rx, ry,
                      self.threads)
        u_new = np.empty_like(u)
        _combine(self._part, u, m.config.lambda_, m.config.samples, u_new, self._stats)
        return self._S.copy(), u_new, (float(self._stats[0]), float(self._stats[1]), float(self._stats[2]))

    def rollout_costs(self, state, target, wind, u, noise, a0: float = 0.0):
        """Modified costs ``S`` (K,) of ``MPPI.rollout_costs`` for external noise ``(N, K)``."""
        return self.iterate(state, target, wind, u, noise, a0=a0)[0]

    def sample_noise(self, it_off: int = 0):
        """The noise ``(N, K)`` that the next control step's iteration ``it_off`` draws."""
        c = self.mppi.config
        out = np.empty((c.horizon, c.samples))
        from ..path import TargetState  # noqa: PLC0415

        self.iterate((0.0, 0.0, 0.0), TargetState(), (0.0, 0.0), np.zeros(c.horizon),
                     iteration=self._iter + it_off, noise_out=out)
        return out

    def command(self, state, target, wind=(0.0, 0.0), a0: float = 0.0):
        """``iterations`` fused iterations (``warmup_iterations`` on a warm-up step, ``MPPI.warm_step``):
        returns ``(u_new, min, mean, ess)``; the caller shifts the sequence."""
        m = self.mppi
        c = m.config
        iters = c.warmup_iterations if m.warm_step else c.iterations
        u = m.u
        K, N = c.samples, c.horizon
        rollouts = None
        for j in range(iters):
            if m.keep_rollouts and j == iters - 1:
                rollouts = (np.empty((N, K)), np.empty((N, K)))
            fp, ip, geo = self._params(state, target, wind, self._iter, store_roll=rollouts is not None, a0=a0)
            rx, ry = (_DUMMY2, _DUMMY2) if rollouts is None else rollouts
            run_iteration(fp, ip, geo, self._vg, u, _DUMMY2, self._S, self._part, _DUMMY2, rx, ry, self.threads)
            u_new = np.empty(N)
            _combine(self._part, u, c.lambda_, K, u_new, self._stats)
            u = u_new
            self._iter += 1
        if rollouts is not None:
            m._last_rollout = (float(state[0]), float(state[1])) + rollouts
        return u, float(self._stats[0]), float(self._stats[1]), float(self._stats[2])
