"""Fused CUDA MPPI iteration, host side: one kernel launch per MPPI iteration, float32.

The whole iteration of :class:`mppi_guidance_ros.core.mppi.MPPI` runs in ONE kernel:

1. noise: counter-based Philox4x32-10 + Box-Muller, keyed by ``(seed, iteration)``,
   counter ``(t // 4, k, iteration)`` -- generated in registers, never stored in device
   memory (the ``stored`` variant writes it once and reads it back, for comparison);
2. the N-step rollout: exact-arc kinematics with the wind estimate held, the
   virtual target advancing along the polyline with segment switches (the rule of
   :func:`~mppi_guidance_ros.core.path.advance_target`), every term of
   :class:`~mppi_guidance_ros.core.costs.CostModel`, the in-rollout task-completion
   mask, the terminal weight and the eq. 8 control terms -> ``S_k``;
3. weights with the min-cost baseline and the control update, fused as an online
   softmax: each block reduces its own ``min S``, ``sum e``, ``sum e^2``, ``sum S`` and
   ``P_b[t] = sum_k e_k du_k[t]``; the last block to finish (a ticket counter)
   rescales the block partials to the global minimum, writes the new sequence, the
   warm-start shift and the diagnostics (min, mean, ESS).

Two layouts of the same function (``group`` G, chosen from K and N by :func:`default_group`):

* ``mppi_iter`` (G = 1), one thread per sample, for large K: the rollout keeps
  ``du`` in shared memory and the update pass is a matrix-vector product over the block
  (``noise='kept'``; ``'auto'`` picks it where a block's share fits :data:`KEPT_SMEM_MAX`), or
  the noise is regenerated for the update pass (``'regen'``); either way ``du`` never touches
  device memory;
* ``mppi_group<G>`` (G = 2 ... 32 lanes per sample), for small K: lanes take G
  consecutive time steps -- noise, kinematics (segmented warp scans), the first pass
  of the target rule and the costs run in parallel over time, and only the target's
  ``(segment, s)`` is carried step by step; ``du`` stays in shared memory.

The roll model of the rollouts' vehicle is a nonlinear step-by-step recurrence along the horizon: where it is on
(:func:`serial_features`) the host runs ``mppi_iter``, whatever the sizes. Smoothed sampling (a linear recurrence:
a weighted scan over a chunk's lanes) and the command-rate term (the lane before's command) fly in both layouts.

Per control step the host writes the state/target/wind/iteration, the acceleration flown now and the
command given last (56 bytes, pinned, one copy node) and the last kernel writes the ``N + 3`` result
floats straight into mapped pinned host memory; the step (copy, ``iterations`` kernels) is replayed as one
CUDA graph. With the plan's smoothing (``savgol_window``) the last block of the step's final iteration filters the
updated plan itself (``combine_step`` in the source: the weights and the history of the commands given in one small
device buffer, the history moved on by the command given last, which the inputs carry anyway), writes the smoothed
plan as the result and its shift as the warm start: the step stays the same graph, with no upload.
(``smoothing='host'``: the host filters the result with ``MPPI.smoother`` and writes the next warm start into pinned
memory, which the next step's graph copies in ahead of its kernels; the batched engine's way, kept for comparison.)
The predicted optimal trajectory is computed on the host from those N controls by
:meth:`MPPI.predict <mppi_guidance_ros.core.mppi.MPPI.predict>` (the CPU code, so it is the reference's own).

The device code is the CUDA file ``core/kernels/mppi_fused.cu``; its host contract (the source, the
parameter block and the inputs, their packing, the layouts' sizes) is :mod:`.fused_params`. This module
holds the single-flight host: buffers, launches and CUDA graphs.

Geometry is made relative to the UAV's position in float64 at the start of every
block, so float32 positions stay small whatever the map coordinates.

Interfaces for tests (noise passed in, float32 to tolerance with the float64 NumPy
backend): :meth:`FusedMPPIKernel.rollout_costs`, :meth:`FusedMPPIKernel.update_sequence`,
:meth:`FusedMPPIKernel.iterate`, :meth:`FusedMPPIKernel.sample_noise`. The same source
compiles as plain C++ without ``__CUDACC__`` (the per-sample device functions), which is
how the arithmetic can be checked on a machine without a GPU.
"""

from __future__ import annotations

import logging
import math
import os

import numpy as np

from .backend import DeviceError
from .fused_params import (GROUPS, INP_DTYPE, KEPT_SMEM_MAX, MAX_BLOCK, MODE_OF_NOISE, NOISE_MODES, PRM_DTYPE,
                           SMOOTHING, ZERO_COPY, build_parameters, compiled_module, default_block, default_group,
                           savgol_buffer_size, savgol_offsets, savgol_start, serial_features, smem_bytes,
                           value_grid_array, wrap_heading)
from .validation import ConfigError
from .vehicle import G0

_LOG = logging.getLogger(__name__)

class FusedMPPIKernel:
    """The fused CUDA backend of :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend='kernel'``).

    ``MPPI`` uses it through :meth:`reset`, :meth:`set_path` and :meth:`command`. Run-time
    changes of ``mppi.config`` / ``mppi.cost`` / ``mppi.path`` are picked up at the next call
    (object identity plus the cost's fields are compared, a few microseconds).

    Options (benchmarks): ``group`` lanes per sample, 1 (one thread per sample) to 32 (env
    ``MPPI_CUDA_GROUP``; with :func:`serial_features` on, 1 whatever is asked); ``block`` threads per block (env ``MPPI_CUDA_BLOCK``); ``graph`` (replay
    each control step as a CUDA graph); ``zero_copy`` ``results`` | ``none`` | ``all`` (what the
    kernels access in mapped pinned host memory); ``noise`` ``regen`` | ``stored``
    | ``kept`` | ``auto`` (group 1 only; ``auto``: ``kept`` -- du in shared memory for the update
    pass -- where it needs at most :data:`KEPT_SMEM_MAX` per block, else ``regen``; other groups
    keep du in shared memory anyway); ``fast_math`` (hardware ``sincos`` in the rollout);
    ``defines`` (extra source macros, benchmarks' A/B variants); ``smoothing`` ``device`` | ``host`` (env
    ``MPPI_CUDA_SMOOTHING``; default ``device``): where the plan's Savitzky-Golay filter (``mppi.savgol_*``) runs,
    see :attr:`smooths`.
    """

    def __init__(self, mppi, block: int | None = None, graph: bool = True, noise: str = "auto",
                 fast_math: bool = False, group: int | None = None, zero_copy: str = "results",
                 defines: tuple = (), smoothing: str | None = None):
        if mppi.device != "cuda":
            raise DeviceError(f"backend 'kernel' needs device 'cuda', got device {mppi.device!r}")
        import cupy as cp  # noqa: PLC0415

        if noise not in NOISE_MODES:
            raise ConfigError(f"noise: unknown value {noise!r} (expected one of {', '.join(NOISE_MODES)})")
        self.cp = cp
        self.mppi = mppi
        self.K, self.N = int(mppi.config.samples), int(mppi.config.horizon)
        env_g = int(os.environ.get("MPPI_CUDA_GROUP", "0") or 0)
        self._want_group = int(group or env_g or (1 if noise in ("stored", "kept") else default_group(self.K, self.N)))
        if self._want_group not in GROUPS:
            raise ConfigError(f"group: must be one of {GROUPS}, got {self._want_group}")
        if noise in ("stored", "kept") and self._want_group != 1:
            raise ConfigError(f"noise: {noise!r} needs group 1 (one thread per sample)")
        env_b = int(os.environ.get("MPPI_CUDA_BLOCK", "0") or 0)
        self._want_block = int(block or env_b or 0)
        if self._want_block and (self._want_block % 32 or not 32 <= self._want_block <= MAX_BLOCK):
            raise ConfigError(f"block: must be a multiple of 32 in [32, {MAX_BLOCK}], got {self._want_block}")
        self.use_graph = bool(graph)
        if zero_copy not in ZERO_COPY:
            raise ConfigError(f"zero_copy: unknown value {zero_copy!r} (expected one of {', '.join(ZERO_COPY)})")
        self.zero_copy = zero_copy
        smoothing = smoothing or os.environ.get("MPPI_CUDA_SMOOTHING", "") or "device"
        if smoothing not in SMOOTHING:
            raise ConfigError(f"smoothing: unknown value {smoothing!r} (expected one of {', '.join(SMOOTHING)})")
        self.smoothing = smoothing
        self.noise = noise
        self.mode = MODE_OF_NOISE.get(noise, 0)  # "auto": settled by _sync_config
        self.fast_math = bool(fast_math)
        self._mod = compiled_module(self.fast_math, tuple(defines))
        self._fn_noise = self._mod.get_function("gen_noise")
        self._stream = cp.cuda.Stream(non_blocking=True)
        K, N = self.K, self.N
        self.group = None
        self._set_layout(1 if serial_features(mppi) else self._want_group)
        with self._stream:
            self._prm = cp.zeros(PRM_DTYPE.itemsize // 4, dtype=cp.uint32)
            self._inp = cp.zeros(INP_DTYPE.itemsize // 4, dtype=cp.uint32)
            self._U = cp.zeros(N, dtype=cp.float32)
            self._S = cp.zeros(K, dtype=cp.float32)
            self._counter = cp.zeros(1, dtype=cp.uint32)
            self._res = cp.zeros(N + 4, dtype=cp.float32)
            self._noise_buf = cp.zeros(N * K, dtype=cp.float32) if self.mode == 1 else self._S
            self._sg = cp.zeros(savgol_buffer_size(N), dtype=cp.float32)   # the device filter's weights and history
        self._sgw = 0           # the window the device filters with (0: it does not)
        self._sg_key = None     # (window, order) of the filter in _sg
        self._inp_mem = cp.cuda.alloc_pinned_memory(INP_DTYPE.itemsize)
        self._inp_host = np.frombuffer(self._inp_mem, INP_DTYPE, 1)
        self._res_mem = cp.cuda.alloc_pinned_memory((N + 4) * 4)
        self._res_host = np.frombuffer(self._res_mem, np.float32, N + 4)
        self._U_mem = cp.cuda.alloc_pinned_memory(N * 4)   # the next warm start, where the host smooths the plan
        self._U_host = np.frombuffer(self._U_mem, np.float32, N)
        self._U_host[:] = 0.0
        self._host_plan = False   # whether the last step's warm start came from the host (_U_host)
        self._iter = 0
        self._graphs = {}
        self._cfg = self._cost = self._path = self._sig = None
        self._geo = None
        self._vgrid = None    # the cost-to-go grid (or PEAK_ONLY) the buffers hold
        with self._stream:
            self._vg_dummy = cp.zeros(1, dtype=cp.float32)
        self._vg = self._vg_dummy
        self._gsz = 0
        self._smem = 0
        self._sync_config()
        self._stream.synchronize()

    # -- configuration -----------------------------------------------------------------------
    def _set_layout(self, group: int):
        """Lanes per sample ``group``, its block, grid, kernels and partial rows (a change recaptures the graphs)."""
        if group == self.group:
            return
        if self.group is not None:
            _LOG.info("MPPI kernel: %s", "one thread per sample: " + ", ".join(serial_features(self.mppi))
                      if group == 1 else f"{group} lanes per sample again")
        block = self._want_block or default_block(self.K, group)
        if block % group:
            raise ConfigError(f"block: {block} threads do not hold whole samples of {group} lanes")
        spb = block // group  # samples per block
        grid = -(-self.K // spb)
        if grid * self.N >= 2 ** 31:
            raise ConfigError(f"samples x horizon too large for the kernel backend ({self.K} x {self.N})")
        if group == 1:
            fn = {m: self._mod.get_function(f"mppi_iter<{m}>") for m in range(5)}
        else:
            fn = {m: self._mod.get_function(f"mppi_group<{group},{m}>") for m in (0, 2, 3)}
        with self._stream:
            self._part = self.cp.zeros(grid * (self.N + 4), dtype=self.cp.float32)
        self.group, self.block, self.spb, self.grid, self._fn = group, block, spb, grid, fn
        self._graphs = {}
        self._cfg = None   # the shared memory and the noise mode follow the layout: _sync_config again

    @staticmethod
    def _signature(m):
        c = m.cost
        return (c.path_distance, c.target_distance, c.heading_error, c.heading_reference, c.heading_form,
                c.progress, c.progress_reference, c.pursuit_effort, c.control_effort, c.terminal_weight,
                c.completion, c.keep_out_penalty,
                tuple(tuple(z) for z in c.keep_out_zones), c.airspeed, c.look_ahead, c.pursuit_gain,
                c.cost_to_go, c.command_rate, m.airspeed, m.look_ahead, m.seed)

    def _sync_config(self):
        m = self.mppi
        vgrid = m.value_grid if m.cost.cost_to_go else None
        if m.config is self._cfg and m.cost is self._cost and m.path is self._path:
            sig = self._signature(m)
            if sig == self._sig and vgrid is self._vgrid:
                return
        else:
            sig = self._signature(m)
        cp = self.cp
        c, path = m.config, m.path
        if (c.samples, c.horizon) != (self.K, self.N):
            raise ConfigError("samples/horizon: structural sizes are fixed after construction")
        serial = serial_features(m)
        if serial and self._want_group != 1 and self.noise in ("stored", "kept"):  # pragma: no cover - guarded above
            raise ConfigError(f"noise: {self.noise!r} with group {self._want_group}")
        self._set_layout(1 if serial else self._want_group)
        prm, geo = build_parameters(m)
        geo_zones = int(prm[0]['NZ'])
        gsz = geo.size + (geo.size & 1)
        mode = MODE_OF_NOISE.get(self.noise, 0)
        if self.noise == "auto" and self.group == 1:
            mode = 4 if smem_bytes(gsz, self.N, self.block, 1, 4) <= KEPT_SMEM_MAX else 0
        smem = smem_bytes(gsz, self.N, self.block, self.group, mode)
        if smem > 200 * 1024:
            raise ConfigError(f"path/keep-out/horizon too large for the kernel backend "
                              f"({path.n_segments} segments, {geo_zones} zones, horizon {self.N})")
        vg = value_grid_array(m)
        sg_key = (c.savgol_window, c.savgol_order) if c.savgol_window and self.smoothing == "device" else None
        with self._stream:
            self._prm.set(prm.view(np.uint32))
            if sg_key != self._sg_key:   # a new filter starts with an empty history (MPPI._make_smoother)
                self._sg_key, self._sgw = sg_key, sg_key[0] if sg_key else 0
                self._restart_filter()
            self._geo = cp.asarray(geo)
            self._vg = self._vg_dummy if vg is None else cp.asarray(vg)
            if self._cfg is not None and c.a_plan != self._cfg.a_plan:
                cp.clip(self._U, -c.a_plan, c.a_plan, out=self._U)
        if smem > 48 * 1024:
            for f in self._fn.values():
                f.max_dynamic_shared_size_bytes = smem
        self._stream.synchronize()
        self._gsz, self._smem, self.mode = gsz, smem, mode
        self._cfg, self._cost, self._path, self._sig, self._vgrid = c, m.cost, path, sig, vgrid
        self._graphs = {}  # the geometry (or grid) buffer moved: capture again

    # -- launches ----------------------------------------------------------------------------
    def _launch(self, mode, U, noise, Sin, Sout, res, it_off, final, inp=None):
        self._fn[mode]((self.grid,), (self.block,),
                       (self._prm, self._geo, self._vg, self._inp if inp is None else inp, U, noise, Sin, Sout,
                        self._part,
                        self._counter, res, np.int32(self._gsz), np.int32(it_off), np.int32(final), self._sg,
                        np.int32(self._sgw)),
                       shared_mem=self._smem)

    def step_pointers(self):
        """(inputs, result) arguments of a control step's kernels: host-mapped or device buffers."""
        inp = np.uint64(self._inp_mem.ptr) if self.zero_copy == "all" else self._inp
        res = self._res if self.zero_copy == "none" else np.uint64(self._res_mem.ptr)
        return inp, res

    def _enqueue_step(self, iters, upload=False):
        """One control step on self._stream: the inputs copied in (56 bytes; with ``upload`` the host's warm
        start too), ``iters`` kernels, the last of which writes the result straight into mapped pinned host
        memory (``zero_copy`` 'results'; 'none': a copy node instead; 'all': the kernels also read the inputs
        there)."""
        rt = self.cp.cuda.runtime
        s = self._stream.ptr
        inp, res = self.step_pointers()
        if self.zero_copy != "all":
            rt.memcpyAsync(self._inp.data.ptr, self._inp_mem.ptr, INP_DTYPE.itemsize, rt.memcpyHostToDevice, s)
        if upload:
            rt.memcpyAsync(self._U.data.ptr, self._U_mem.ptr, self.N * 4, rt.memcpyHostToDevice, s)
        for j in range(iters):
            self._launch(self.mode, self._U, self._noise_buf, self._S, self._S, res, j, int(j == iters - 1), inp)
        if self.zero_copy == "none":
            rt.memcpyAsync(self._res_mem.ptr, self._res.data.ptr, (self.N + 4) * 4, rt.memcpyDeviceToHost, s)

    def _capture(self, iters, upload):
        st = self._stream
        try:
            with st:
                st.begin_capture()
                try:
                    self._enqueue_step(iters, upload)
                finally:
                    graph = st.end_capture()
            self._graphs[iters, upload] = graph
            return graph
        except Exception as exc:  # pragma: no cover - depends on the CUDA/CuPy build
            _LOG.warning("CUDA graph capture failed (%s); launching kernels directly", exc)
            self.use_graph = False
            return None

    def _write_inputs(self, state, target, wind, it, a0: float = 0.0, u_prev: float = 0.0):
        self._inp_host[0] = (float(state[0]), float(state[1]), wrap_heading(float(state[2])), float(target.s),
                             float(wind[0]), float(wind[1]), int(target.seg), it & 0xFFFFFFFF,
                             (it >> 32) & 0xFFFFFFFF, math.atan(float(a0) / G0), float(u_prev), 0)

    @property
    def smooths(self) -> bool:
        """Whether the kernel filters the plan itself (``mppi.savgol_*`` on, ``smoothing='device'``): the result is
        the smoothed plan, the warm start its shift, and the device's history of the commands given is the
        host's ``MPPI.smoother.history`` (moved on by ``u_prev``, the command given last, at each step)."""
        return self.smoothing == "device" and getattr(self.mppi, "smoother", None) is not None

    @property
    def _smoothing(self) -> bool:
        """Whether the host smooths the plan (MPPI.smoother, ``smoothing='host'``): the warm start comes from it."""
        return self.smoothing == "host" and getattr(self.mppi, "smoother", None) is not None

    def _restart_filter(self):
        """The device filter's weights, an empty history and ``fresh`` into ``_sg`` (on the stream; nothing off)."""
        if self._sg_key is not None:
            head = savgol_start(*self._sg_key)
            self._sg[:head.size].set(head, stream=self._stream)

    def filter_state(self):
        """``(history (h,), update (N,))`` of the device filter, float64: the history of the commands given
        (oldest first) that the last step filtered with, and that step's update before the filter (for tests;
        only where :attr:`smooths`)."""
        self._stream.synchronize()
        hist, _, raw = savgol_offsets(self._sgw)
        sg = self._sg.get(stream=self._stream).astype(np.float64)
        return sg[hist:hist + self._sgw // 2], sg[raw:raw + self.N]

    # -- the MPPI interface --------------------------------------------------------------------
    def reset(self):
        """Zero the nominal sequence and restart the noise stream."""
        with self._stream:
            self._U.fill(0)
        self._restart_filter()
        self._stream.synchronize()
        self._U_host[:] = 0.0
        self._iter = 0

    def set_path(self, path):
        self._sync_config()

    def launch_step(self, state, target, wind=(0.0, 0.0), a0: float = 0.0, u_prev: float = 0.0):
        """Enqueue one control step (no wait) from ``state`` with the acceleration flown ``a0`` and the command
        given last ``u_prev``. :meth:`finish_step` waits and reads the result."""
        self._sync_config()
        c = self._cfg
        iters = c.warmup_iterations if getattr(self.mppi, "warm_step", False) else c.iterations
        upload = self._smoothing
        if upload and not self._host_plan:   # the host takes the warm start over, from the device's
            self._stream.synchronize()
            self._U_host[:] = self._U.get(stream=self._stream)
        elif self._host_plan and not upload:   # and gives it back
            self._U.set(self._U_host, stream=self._stream)
        self._host_plan = upload
        self._write_inputs(state, target, wind, self._iter, a0, u_prev)
        self._iter += iters
        graph = self._graphs.get((iters, upload)) if self.use_graph else None
        if self.use_graph and graph is None:
            graph = self._capture(iters, upload)
        if graph is not None:
            graph.launch(self._stream)
        else:
            with self._stream:
                self._enqueue_step(iters, upload)

    def finish_step(self):
        """``(plan, min S, mean S, ESS)`` of the step :meth:`launch_step` enqueued: the updated plan (N,) before
        the warm-start shift, float64."""
        self._stream.synchronize()
        r = self._res_host
        seq = r[:self.N].astype(np.float64)
        return seq, float(r[self.N]), float(r[self.N + 1]), float(r[self.N + 2])

    def solve(self, state, target, wind=(0.0, 0.0), a0: float = 0.0, u_prev: float = 0.0):
        """One control step: ``iterations`` fused MPPI iterations (``warmup_iterations`` on a warm-up step,
        ``MPPI.warm_step``, as ``MPPI.command``) and the warm-start shift on the device; returns
        :meth:`finish_step`'s tuple: with the plan's smoothing on the device (:attr:`smooths`) the smoothed plan,
        else the update, and where the host smooths the caller gives the next warm start (:meth:`set_next_plan`)."""
        self.launch_step(state, target, wind, a0, u_prev)
        return self.finish_step()

    def set_next_plan(self, seq) -> None:
        """The warm start of the next step: ``seq`` (N,) shifted, copied in by the next step's graph (no wait;
        the host's pinned copy is free once :meth:`finish_step` has returned)."""
        u = self._U_host
        u[:-1] = seq[1:]
        u[-1] = seq[-1]

    @property
    def u(self) -> np.ndarray:
        """The nominal (already shifted) control sequence the next step starts from, as float64 NumPy."""
        self._stream.synchronize()
        if self._smoothing:
            return self._U_host.astype(np.float64)
        return self._U.get(stream=self._stream).astype(np.float64)

    def set_sequence(self, seq) -> None:
        """Replace the nominal control sequence by ``seq`` (N,) (the next step starts from it)."""
        with self._stream:
            self._U[...] = self.cp.asarray(seq, dtype=self._U.dtype)
        self._stream.synchronize()
        self._U_host[:] = np.asarray(seq, dtype=np.float32)

    # -- test interfaces (noise passed in) -------------------------------------------------------
    def _prepare(self, state, target, wind, u, noise, a0: float = 0.0):
        cp = self.cp
        self._sync_config()
        self._write_inputs(state, target, wind, 0, a0, self.mppi.last_command)
        with self._stream:
            self._inp.set(self._inp_host.view(np.uint32))
            U = cp.asarray(u, dtype=cp.float32).reshape(self.N).copy()
            nz = cp.ascontiguousarray(cp.asarray(noise, dtype=cp.float32)).reshape(self.N, self.K)
            S = cp.empty(self.K, dtype=cp.float32)
            res = cp.empty(self.N + 4, dtype=cp.float32)
        return U, nz, S, res

    def _out(self, a, like):
        return a if type(like).__module__.startswith("cupy") else self.cp.asnumpy(a, stream=self._stream)

    def iterate(self, state, target, wind, u, noise, a0: float = 0.0):
        """The fused iteration on external noise ``(N, K)`` (used as it is: not smoothed again) from the flown
        acceleration ``a0`` and ``MPPI.last_command``: ``(S, u_new, (min, mean, ess))``."""
        U, nz, S, res = self._prepare(state, target, wind, u, noise, a0)
        with self._stream:
            self._launch(2, U, nz, S, S, res, 0, 0)
        self._stream.synchronize()
        r = res.get(stream=self._stream)
        return self._out(S, noise), self._out(res[:self.N], noise), (float(r[self.N]), float(r[self.N + 1]),
                                                                     float(r[self.N + 2]))

    def rollout_costs(self, state, target, wind, u, noise, a0: float = 0.0):
        """Modified costs ``S`` (K,) of ``MPPI.rollout_costs`` for external noise ``(N, K)``."""
        return self.iterate(state, target, wind, u, noise, a0)[0]

    def update_sequence(self, u, noise_or_du, S):
        """Eq. 6 with the min-cost baseline for given costs ``S``; returns the new ``u`` (N,).

        ``noise_or_du``: the raw noise or the effective perturbation ``du`` (both give the
        same ``clip(u + x) - u`` up to rounding).
        """
        dummy = (0.0, 0.0, 0.0)
        from .path import TargetState  # noqa: PLC0415

        U, nz, Sb, res = self._prepare(dummy, TargetState(), (0.0, 0.0), u, noise_or_du)
        with self._stream:
            Sin = self.cp.asarray(S, dtype=self.cp.float32).reshape(self.K)
            self._launch(3, U, nz, Sin, Sb, res, 0, 0)
        self._stream.synchronize()
        return self._out(res[:self.N], noise_or_du)

    def sample_noise(self, it_off: int = 0):
        """The noise ``(N, K)`` (CuPy) that the next control step's iteration ``it_off`` draws (smoothed along time
        with ``noise_correlation``, as the rollouts use it).

        Both kernel layouts (``group``) draw this same stream."""
        cp = self.cp
        self._sync_config()
        from .path import TargetState  # noqa: PLC0415

        self._write_inputs((0.0, 0.0, 0.0), TargetState(), (0.0, 0.0), self._iter)
        with self._stream:
            self._inp.set(self._inp_host.view(np.uint32))
            out = cp.empty((self.N, self.K), dtype=cp.float32)
            self._fn_noise((-(-self.K // 256),), (256,), (self._prm, self._inp, out, np.int32(it_off)))
        self._stream.synchronize()
        return out
