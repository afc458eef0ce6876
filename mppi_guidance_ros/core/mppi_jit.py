"""Fused, parallel CPU MPPI iteration with Numba: ``backend="jit"`` on ``device="cpu"`` (docs/PERFORMANCE.md).

One compiled function per MPPI iteration does what the fused CUDA kernel does, in float64:

1. noise: the kernel's counter-based Philox4x32-10 + Box-Muller stream keyed on
   ``(seed, iteration, sample, step)`` (:mod:`mppi_guidance_ros.core.philox`), so results do not
   depend on the thread count and CPU and GPU runs of one seed see the same noise (samples 0 and 1
   are ``+-2 a_max`` with ``saturated_samples``, and the prefix pairs of ``saturated_prefixes``
   follow, as in the kernel: ``mppi.saturated_columns``);
2. the N-step rollout: exact-arc kinematics with the wind estimate held, the virtual target with
   segment switches (:func:`~mppi_guidance_ros.core.path.advance_target`), every
   :class:`~mppi_guidance_ros.core.costs.CostModel` term, the in-rollout completion mask, the
   terminal weight and the eq. 8 control terms -> ``S_k``;
3. min-baseline weights and the update as an online softmax over blocks of samples: each block
   keeps its ``min S``, ``sum e``, ``sum e^2``, ``sum S`` and ``P_b[t] = sum_k e_k du_k[t]``; a
   serial combine in block order rescales them to the global minimum (the result is the same for
   any number of threads).

Samples are processed in blocks of ``LANES``, chunks of blocks on ``threads`` threads (the caller's
one included, :class:`~.jit.pool._Pool`; ``MPPI_JIT_THREADS``, default: the CPUs); inside a block every
time step is a loop over the lanes with branch-free arithmetic (own polynomial ``sincos`` /
``atan2``, accurate to ~1 ulp, because LLVM cannot vectorise calls into libm), which LLVM turns
into AVX2/AVX-512 code. The only ``(N, lanes)`` temporaries are a block's noise and ``du``.

Compilation: ``cache=True`` into ``NUMBA_CACHE_DIR``, which defaults to
``$XDG_CACHE_HOME/mppi_guidance_ros/numba`` (``~/.cache/...``), or a per-user temporary directory
where that is not writable, so a read-only install still caches. ``JitMPPI.__init__`` (hence
``MPPI.__init__``) compiles or loads the function before the first pose.

The code is in :mod:`mppi_guidance_ros.core.jit`: numba's import and cache (``numba_env``), the lane
math (``lanemath``), the parameter vectors' table and packer (``params``), the kernels (``rollout``),
the threads (``pool``) and the backend object (``solver``). This module names what the rest of the
package, the tests and the benchmarks use.
"""

from .jit.lanemath import atan2, log_u24, philox4x32_10, sincos, sincospi, wrap_angle  # noqa: F401
from .jit.numba_env import NUMBA_OK, NUMBA_REASON, _default_cache_dir, numba_status  # noqa: F401
from .jit.params import FP_SLOT, IP_SLOT, build_parameters  # noqa: F401
from .jit.pool import default_threads, run_iteration  # noqa: F401
from .jit.rollout import LANES, _blocks, _combine, compile_kernel  # noqa: F401
from .jit.solver import JitMPPI  # noqa: F401
