"""The batched CUDA solver of the campaign engine: one fused launch over M flights x K samples.

Host side of ``core/kernels/mppi_batched.cu`` (compiled together with ``mppi_fused.cu``, whose
device functions it reuses). Drop-in for :class:`~mppi_guidance_ros.core.campaign.engine.CpuBatchedMPPI`
(the same ``command`` interface): per control step the host writes the active flights' inputs
(56 bytes each, pinned) and, with the cost-to-go term, their grids' descriptors, launches each flight's
iterations (``warmup_iterations`` on its warm-up and re-warm steps, one group of launches per count) over a
``(blocks per flight, flights)`` grid and reads back the flights' ``N + 3`` result floats. Flights that
completed are not in the launch. The per-step rules (warm-up, the roll model's flown acceleration, the
command-rate term's last command, the plan's filter, the cost-to-go grids and their policy) are those of
:class:`~mppi_guidance_ros.core.mppi_steps.FlightSteps`. Flight f's step equals a single-flight
:class:`~mppi_guidance_ros.core.mppi_fused.FusedMPPIKernel` step (group 1, the same seed and
inputs) bit for bit: the same per-sample code, Philox stream and update pass (``keep``: du kept in
shared memory as the single-flight ``noise='kept'``, or the noise regenerated as ``'regen'``).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from ..backend import DeviceError
from ..cost_to_go import PEAK_ONLY
from ..validation import ConfigError
from ..fused_params import (INP_DTYPE, KEPT_SMEM_MAX, MAX_BLOCK, build_parameters, compile_options, geometry,
                            kernel_source, smem_bytes, terms_mask)
from ..mppi_steps import FlightSteps
from ..path import PathBatch
from ..vehicle import G0

BATCHED_FILE = "mppi_batched.cu"
FPRM_DTYPE = np.dtype([("K", "i4"), ("seed_lo", "u4"), ("seed_hi", "u4"), ("sigma", "f4"), ("inv_lambda", "f4"),
                       ("nu_c", "f4"), ("M", "i4"), ("geo_off", "i4")])   # struct FlightPrm
FGRID_DTYPE = np.dtype([("gx", "f8"), ("gy", "f8"), ("w_ctg", "f4"), ("g_inv", "f4"), ("g_cap", "f4"),
                        ("g_P", "i4"), ("g_nx", "i4"), ("g_ny", "i4"), ("off", "u8")])   # struct FlightGrid
assert FGRID_DTYPE.itemsize == 48
MAX_GRID_Y = 65535
_MODULE = {}


def batched_source() -> str:
    from ..fused_params import package_source  # noqa: PLC0415

    return package_source(BATCHED_FILE)


def _module(defines: tuple = (), fast_math: bool = False):
    import cupy as cp  # noqa: PLC0415

    key = (tuple(defines), bool(fast_math))
    if key not in _MODULE:
        _MODULE[key] = cp.RawModule(code=kernel_source() + "\n" + batched_source(),
                                    options=compile_options(fast_math, key[0]),
                                    name_expressions=["mppi_batched<0>", "mppi_batched<1>"])
    return _MODULE[key]


def prepare(config, cost, airspeed: float, look_ahead: float, block: int = 128, value_grids: bool = False) -> float:
    """Compile (or load from CuPy's on-disk cache) the batched kernel for ``cost``'s terms and, with ``value_grids``,
    the cost-to-go sweep (:mod:`~mppi_guidance_ros.core.value_batch`), before any pose: CuPy compiles a RawModule at
    its first use, which on a machine's first start held a real-time fleet's first batch for about half a second with
    the vehicles flying. The seconds it took."""
    from ..path import Path  # noqa: PLC0415

    t0 = time.perf_counter()
    CudaBatchedMPPI([config], [0], cost, Path([(0.0, 0.0), (100.0, 0.0)]), airspeed, look_ahead, block=block).close()
    if value_grids:
        from ..value_batch import _module as value_module  # noqa: PLC0415

        value_module().get_function("vi_sweep")
    return time.perf_counter() - t0


def _wrap(a):
    return a - 2.0 * math.pi * np.floor((a + math.pi) / (2.0 * math.pi))


class CudaBatchedMPPI:
    """M flights' MPPI on one CUDA device (float32), the interface of ``CpuBatchedMPPI``.

    ``configs`` may differ in ``lambda``, ``noise_sigma``, ``nu`` and ``samples`` (each flight's
    K up to the batch's largest); the horizon, control step, iterations, ``a_max`` and control
    weight are the batch's. ``block`` threads per block (default: as the single-flight kernel).
    ``keep``: du kept in shared memory for the update pass (None: where it needs at most
    ``KEPT_SMEM_MAX`` bytes per block, as the single-flight kernel's ``noise='auto'``).
    ``specialize`` (default): compile the kernel with only the cost's terms (``MPPI_TERMS``; one
    compile per set of terms; -12 % step time for eq. 12's cost on an H100). ``defines``,
    ``fast_math``: benchmarks' A/B variants of the source (``mppi_fused.cu``). ``grids``: where the cost-to-go
    grids compute in lockstep (``cuda``: batched on this device, :mod:`~mppi_guidance_ros.core.value_batch`;
    ``cpu``: on threads; the same grids).
    """

    def __init__(self, configs, seeds, cost, path, airspeed: float, look_ahead: float, block: int | None = None,
                 keep: bool | None = None, defines: tuple = (), fast_math: bool = False,
                 specialize: bool = True, cost_to_go_mode: str = "lockstep", grids: str = "cuda"):
        import cupy as cp  # noqa: PLC0415

        from ..backend import cuda_status, priority_stream  # noqa: PLC0415

        ok, reason = cuda_status()
        if not ok:
            raise DeviceError(f"campaign: the CUDA solver needs a usable device ({reason})")
        c0 = configs[0]
        for c in configs:
            if replace(c, lambda_=c0.lambda_, noise_sigma=c0.noise_sigma, nu=c0.nu, samples=c0.samples) != c0:
                raise ConfigError("campaign batch: flights of one batch differ only in lambda, noise_sigma, nu and "
                                  "samples")
        from .. import mppi as _mppi  # noqa: PLC0415

        if hasattr(_mppi, "missing_features") and _mppi.missing_features(cost, "kernel"):
            raise ConfigError(f"campaign: the CUDA solver does not implement the cost terms "
                              f"{', '.join(_mppi.missing_features(cost, 'kernel'))} (use --solver cpu)")
        self.cp = cp
        self.cost, self.path = cost, path
        F = len(configs)
        self.F, self.N = F, int(c0.horizon)
        self.K = max(int(c.samples) for c in configs)
        self.cfg = c0
        self.block = int(block or (128 if self.K < 65536 else 512))
        if self.block % 32 or not 32 <= self.block <= MAX_BLOCK:
            raise ConfigError(f"block: must be a multiple of 32 in [32, {MAX_BLOCK}], got {self.block}")
        self.bx = -(-self.K // self.block)
        paths = path.paths if isinstance(path, PathBatch) else [path] * F
        longest = max(paths, key=lambda p: p.n_segments)
        like = SimpleNamespace(config=replace(c0, samples=self.K), cost=cost, path=longest, seed=0,
                               airspeed=float(airspeed), look_ahead=float(look_ahead),
                               value_grid=PEAK_ONLY if cost.cost_to_go else None)   # (each flight's: fgrid)
        prm, geo = build_parameters(like)
        gsz = geo.size + (geo.size & 1)   # the longest path's geometry in shared memory
        geo, segs, offs = self._geometries(paths, cost)
        N = self.N
        if keep is None:
            keep = smem_bytes(gsz, N, self.block, 1, 4) <= KEPT_SMEM_MAX
        self.keep = bool(keep)
        self._smem = smem_bytes(gsz, N, self.block, 1, 4 if self.keep else 0)
        if self._smem > 200 * 1024:
            raise ConfigError(f"path/keep-out/horizon too large for the kernel backend (horizon {N})")
        self._gsz = gsz
        fp = np.zeros(F, FPRM_DTYPE)
        for i, (c, s) in enumerate(zip(configs, seeds)):
            seed = int(s) & 0xFFFFFFFFFFFFFFFF
            fp[i] = (int(c.samples), seed & 0xFFFFFFFF, seed >> 32, c.noise_sigma, 1.0 / c.lambda_,
                     0.5 * (1.0 - 1.0 / c.nu), segs[i], offs[i])
        defines = tuple(defines) + ((f"MPPI_TERMS={terms_mask(prm)}",) if specialize else ())
        self.defines = defines
        self._fn = _module(defines, fast_math).get_function(f"mppi_batched<{int(self.keep)}>")
        if self._smem > 48 * 1024:
            self._fn.max_dynamic_shared_size_bytes = self._smem
        # the greatest priority: a real-time fleet's steps go before the GPU grid thread's sweeps (core/value_service.py)
        self._stream = priority_stream(cp, high=True)
        with self._stream:
            self._prm = cp.asarray(prm.view(np.uint32))
            self._geo = cp.asarray(geo)
            self._fprm = cp.asarray(fp.view(np.uint32))
            self._U = cp.zeros(F * N, dtype=cp.float32)
            self._part = cp.zeros(F * self.bx * (N + 4), dtype=cp.float32)
            self._counter = cp.zeros(F, dtype=cp.uint32)
            self._res = cp.zeros(F * (N + 4), dtype=cp.float32)
            self._inp = cp.zeros(F * INP_DTYPE.itemsize // 4, dtype=cp.uint32)
            self._act = cp.zeros(F, dtype=cp.int32)
        self._inp_mem = cp.cuda.alloc_pinned_memory(F * INP_DTYPE.itemsize)
        self._inp_host = np.frombuffer(self._inp_mem, INP_DTYPE, F)
        self._inp_host[:] = np.zeros(F, INP_DTYPE)
        self._res_mem = cp.cuda.alloc_pinned_memory(F * (N + 4) * 4)
        self._res_host = np.frombuffer(self._res_mem, np.float32, F * (N + 4)).reshape(F, N + 4)
        self._act_mem = cp.cuda.alloc_pinned_memory(F * 4)
        self._act_host = np.frombuffer(self._act_mem, np.int32, F)
        self.steps = FlightSteps(F, c0, cost, airspeed, look_ahead, cost_to_go_mode, grids)
        self._fg_mem = cp.cuda.alloc_pinned_memory(F * FGRID_DTYPE.itemsize)
        self._fg_host = np.frombuffer(self._fg_mem, FGRID_DTYPE, F)
        self._fg_host[:] = np.zeros(F, FGRID_DTYPE)
        self._fg_gen = np.full(F, -1, dtype=np.int64)   # the term (FlightSteps.held.gen) each descriptor is of
        self._fg_idx = None                              # the flights of the last descriptors written
        self._fg_held = None                             # the FlightSteps.held they are of
        with self._stream:
            self._fg = cp.zeros(F * FGRID_DTYPE.itemsize // 4, dtype=cp.uint32)
        self._pool = GridPool(cp, self._stream)
        self.launches = 0
        self.split = None   # [s] the last command's host steps before the launch, the device (copies, launches, the
        #                     wait for them), the host steps after (wall, perf_counter)
        self.time_kernels = False   # True: CUDA events around each step's kernels (benchmarks)
        self.kernel_ms = []
        self._ev = (cp.cuda.Event(), cp.cuda.Event())
        self._stream.synchronize()

    @staticmethod
    def _geometries(paths, cost):
        """``(geo, segments (F,), offsets (F,))``: the geometry of every distinct path of ``paths`` (one per flight)
        in one float64 array (:func:`~mppi_guidance_ros.core.fused_params.geometry`), each flight's segments and the
        offset of its path's."""
        zones = list(cost.keep_out_zones) if cost.keep_out_penalty else []
        at, parts, n = {}, [], 0
        segs, offs = np.empty(len(paths), np.int32), np.empty(len(paths), np.int32)
        for i, p in enumerate(paths):
            if id(p) not in at:
                g = geometry(p, zones)
                at[id(p)] = n
                parts.append(g)
                n += g.size
            segs[i], offs[i] = p.n_segments, at[id(p)]
        if n >= 2 ** 31:
            raise ConfigError(f"campaign batch: the paths' geometry ({n} values) exceeds the kernel's int offsets")
        return np.concatenate(parts), segs, offs

    def command(self, idx, state, seg, s, wind, first: bool = False, a0=None, now=None):
        """Commands ``(A,)`` and ESS ``(A,)`` of the flights ``idx`` (``CpuBatchedMPPI.command``'s arguments); the
        sequences shift on the device (with the plan's filter, the filtered plans are copied back)."""
        cp = self.cp
        rt = cp.cuda.runtime
        st = self._stream
        c, fs = self.cfg, self.steps
        t0 = time.perf_counter()
        idx = np.asarray(idx)
        iters, grids, a0, u_prev = fs.begin(idx, state, seg, s, wind, self.path, a0, now, first)
        A = idx.size
        h = self._inp_host
        it = fs.iters[idx]
        h["x0"][idx] = state[:, 0]
        h["y0"][idx] = state[:, 1]
        h["psi0"][idx] = _wrap(state[:, 2])
        h["s0"][idx] = s
        h["wx"][idx] = wind[:, 0]
        h["wy"][idx] = wind[:, 1]
        h["seg0"][idx] = seg
        h["it_lo"][idx] = it & 0xFFFFFFFF
        h["it_hi"][idx] = (it >> 32) & 0xFFFFFFFF
        h["phi0"][idx] = np.arctan(a0 / G0)
        h["u_prev"][idx] = u_prev
        fs.iters[idx] += iters
        order = np.argsort(iters, kind="stable")   # one group of launches per iteration count
        self._act_host[:A] = idx[order]
        N = self.N
        t1 = time.perf_counter()
        rt.memcpyAsync(self._inp.data.ptr, self._inp_mem.ptr, self.F * INP_DTYPE.itemsize, rt.memcpyHostToDevice,
                       st.ptr)
        rt.memcpyAsync(self._act.data.ptr, self._act_mem.ptr, A * 4, rt.memcpyHostToDevice, st.ptr)
        if grids is not None:
            self._write_grids(idx, grids)
            rt.memcpyAsync(self._fg.data.ptr, self._fg_mem.ptr, self.F * FGRID_DTYPE.itemsize,
                           rt.memcpyHostToDevice, st.ptr)
        fg, vg, use = self._fg, self._pool.buffer, np.int32(grids is not None)
        if self.time_kernels:
            self._ev[0].record(st)
        counts, starts = np.unique(iters[order], return_index=True)
        with st:
            for n_it, g0, g1 in zip(counts, starts, list(starts[1:]) + [A]):
                for j in range(int(n_it)):
                    for a_0 in range(g0, g1, MAX_GRID_Y):
                        a_1 = min(g1, a_0 + MAX_GRID_Y)
                        self._fn((self.bx, a_1 - a_0), (self.block,),
                                 (self._prm, self._fprm, self._geo, self._inp, self._act[a_0:a_1], self._U, self._part,
                                  self._counter, self._res, np.int32(self._gsz), np.int32(j),
                                  np.int32(j == n_it - 1), fg, vg, use), shared_mem=self._smem)
                        self.launches += 1
        if self.time_kernels:
            self._ev[1].record(st)
        rt.memcpyAsync(self._res_mem.ptr, self._res.data.ptr, self.F * (N + 4) * 4, rt.memcpyDeviceToHost, st.ptr)
        st.synchronize()
        t2 = time.perf_counter()
        if self.time_kernels:
            self.kernel_ms.append(cp.cuda.get_elapsed_time(*self._ev))
        r = self._res_host[idx]
        plans = r[:, :N].astype(np.float64)
        if fs.smoothers is not None:   # the filtered plan flies and is the warm start (FusedMPPIKernel.set_next_plan)
            fs.smooth(idx, plans)
            nxt = np.concatenate([plans[:, 1:], plans[:, -1:]], axis=1).astype(np.float32)
            with st:
                self._U.reshape(self.F, N)[cp.asarray(idx)] = cp.asarray(nxt)
            st.synchronize()
        accel = fs.finish(idx, np.clip(plans[:, 0], -c.a_max, c.a_max), state, wind, a0, now)
        self.split = (t1 - t0, t2 - t1, time.perf_counter() - t2)
        return accel, r[:, N + 2].astype(np.float64)

    def _write_grids(self, idx, grids) -> None:
        """The descriptors (``struct FlightGrid``) of the flights ``idx``'s grids (``None``: the term off; PEAK_ONLY:
        the peak alone), their values in the device pool: written where a flight's term changed
        (:attr:`FlightSteps.held` ``.gen``), and all again where the pool moved its grids; with the same flights and
        no term changed, nothing is written (the pool's live grids are the same too). A flight not in ``idx`` (a
        real-time fleet's batch holds the vehicles whose poses came) when the pool compacts gets its descriptor
        written again when it next comes."""
        h, w = self._fg_host, float(self.cost.cost_to_go)
        held = self.steps.held
        if held is not self._fg_held:   # new providers (FlightSteps.update_config): their terms count afresh
            self._fg_held, self._fg_idx = held, None
            self._fg_gen[:] = -1
        gen = held.gen[idx]
        todo = gen != self._fg_gen[idx]
        same = self._fg_idx is not None and np.array_equal(self._fg_idx, idx)
        if same and not todo.any():
            return
        moved = self._pool.compactions
        self._pool.collect([g for g in grids if g is not None and g is not PEAK_ONLY])
        if self._pool.compactions != moved:   # the pool moved or dropped the grids: every flight's descriptor is
            self._fg_gen[:] = -1              # written again at its next batch (its grid uploaded again if dropped)
            todo[:] = True
        self._fg_gen[idx] = gen
        self._fg_idx = idx.copy()
        for j in np.flatnonzero(todo):
            f, g = idx[j], grids[j]
            if g is None:
                h[f] = (0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0)
            elif g is PEAK_ONLY:
                h[f] = (0.0, 0.0, w, 0.0, 0.0, 0, 0, 0, 0)
            else:
                P_, nx, ny = g.shape
                h[f] = (g.x0, g.y0, w, 1.0 / g.cell, g.cap, P_, nx, ny, self._pool.offset(g))

    @property
    def U(self) -> np.ndarray:
        """The nominal (already shifted) sequences ``(M, N)`` as float64 NumPy."""
        self._stream.synchronize()
        return self._U.get(stream=self._stream).reshape(self.F, self.N).astype(np.float64)

    @property
    def device_sequences(self):
        """The nominal sequences on the device: one float32 buffer ``(M N,)``, flight ``i``'s at
        ``[i N, (i + 1) N)`` (:attr:`U` reads them as NumPy)."""
        return self._U

    def use_sequences(self, buf) -> None:
        """Solve from, and update, the sequences in ``buf`` (another solver's :attr:`device_sequences`, of the
        same M and N): solvers of several paths then keep one warm start per flight."""
        if buf.shape != self._U.shape or buf.dtype != self._U.dtype:
            raise ValueError(f"sequences: expected a {self._U.dtype} buffer of shape {self._U.shape}, "
                             f"got {buf.dtype} {buf.shape}")
        self._U = buf

    def close(self) -> None:
        self.steps.close()


class GridPool:
    """The cost-to-go grids of a batch on the device, one float32 buffer: each distinct grid (its ``J``) once, at
    an offset (:meth:`offset` uploads a new one, growing the buffer by doubling); :meth:`collect` compacts the
    buffer when grids no longer in use fill more than half of it."""

    def __init__(self, cp, stream):
        self.cp, self.stream = cp, stream
        self.buffer = cp.zeros(1, dtype=cp.float32)
        self.used = 0
        self._at = {}    # id(J) -> (offset, size, J)
        self.compactions = 0   # how often collect moved the grids

    def offset(self, g) -> int:
        hit = self._at.get(id(g.J))
        if hit is not None and hit[2] is g.J:
            return hit[0]
        vals = g.flat(np, np.float32)
        n = vals.size
        with self.stream:   # (every allocation, fill and copy on the solver's stream: a non-blocking stream does not
            if self.used + n > self.buffer.size:   # wait for the null stream, whose memset could land after the copy)
                big = self.cp.zeros(max(2 * self.buffer.size, self.used + n), dtype=self.cp.float32)
                big[:self.used] = self.buffer[:self.used]
                self.buffer = big
            self.buffer[self.used:self.used + n] = self.cp.asarray(vals)
        self._at[id(g.J)] = (self.used, n, g.J)
        self.used += n
        return self._at[id(g.J)][0]

    def collect(self, live) -> None:
        """Forget the grids not in ``live``; compact when they held more than half of the buffer (offsets move:
        the caller writes its descriptors after this, through :meth:`offset`)."""
        keep = {id(g.J) for g in live}
        dead = sum(n for k, (_, n, _) in self._at.items() if k not in keep)
        if dead * 2 <= self.used:
            return
        old, at = self.buffer, self._at
        self.compactions += 1
        with self.stream:
            self.buffer, self.used, self._at = self.cp.zeros(max(1, self.used - dead), dtype=self.cp.float32), 0, {}
            for k, (o, n, J) in at.items():
                if k in keep:
                    self.buffer[self.used:self.used + n] = old[o:o + n]
                    self._at[k] = (self.used, n, J)
                    self.used += n
