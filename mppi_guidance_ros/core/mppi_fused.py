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

Per control step the host writes the state/target/wind/iteration (48 bytes, pinned,
one copy node) and the last kernel writes the ``N + 3`` result floats straight into
mapped pinned host memory; the step (copy, ``iterations`` kernels) is replayed as one
CUDA graph. The predicted optimal trajectory is computed on the host from those N
controls with :func:`~mppi_guidance_ros.core.mppi_result.predict_trajectory` (the CPU code, so it
is the reference's own).

The device code is the CUDA file ``core/kernels/mppi_fused.cu`` (package data, read with
:func:`kernel_source`); this module holds the host side only: the parameter block (its
``struct Prm`` layout is checked against :data:`PRM_FIELDS` when the source is read),
buffers, launches and CUDA graphs.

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
from .validation import ConfigError
from .cost_to_go import PEAK_ONLY
from .mppi_result import MPPIResult, predict_trajectory
from .path import LEG_WINDOW, NEAR_TIE_ABS, NEAR_TIE_REL
from .terms import kernel_fields, term_bits

_LOG = logging.getLogger(__name__)

TCH = 32          # time steps per shared-memory chunk of the in-block reduction
MAX_BLOCK = 512   # __launch_bounds__ of mppi_iter
NOISE_MODES = ("auto", "regen", "stored", "kept")
_MODE_OF = {"regen": 0, "stored": 1, "kept": 4}  # mppi_iter<MODE>
# "auto" keeps du in shared memory where a block needs at most this much of it (the kept update: -24 %
# batched step time against regenerating the noise on an H100, bench_kernel_variants.py,
# docs/PERFORMANCE.md). MPPI_CUDA_KEPT_SMEM overrides it (bytes; 0: always regenerate).
KEPT_SMEM_MAX = int(os.environ.get("MPPI_CUDA_KEPT_SMEM", str(160 * 1024)) or 0)
GROUPS = (1, 2, 4, 8, 16, 32)  # lanes per sample (1: one thread per sample)
ZERO_COPY = ("results", "none", "all")  # what the kernels access in mapped pinned host memory

# Parameter block (one struct, all 4-byte fields: the C layout equals this dtype's).
PRM_FIELDS = (
    ("K", "i4"), ("N", "i4"), ("M", "i4"), ("NZ", "i4"), ("seed_lo", "u4"), ("seed_hi", "u4"),
    ("dt", "f4"), ("dtV", "f4"), ("Vdt", "f4"), ("R2", "f4"), ("a_max", "f4"), ("sigma", "f4"),
    ("inv_lambda", "f4"), ("ctrl_w", "f4"), ("nu_c", "f4"),
    ("w_path", "f4"), ("w_target", "f4"), ("w_head", "f4"), ("head_los", "i4"), ("head_sq", "i4"),
    ("w_purs", "f4"), ("purs_scale", "f4"), ("w_ctrl", "f4"), ("w_term", "f4"), ("ko_pen", "f4"),
    ("head_course", "i4"), ("w_prog", "f4"), ("prog_target", "i4"), ("cost_V", "f4"), ("n_sat", "i4"),
    ("head_track", "i4"), ("hold", "i4"), ("n_pre", "i4"),
    ("w_ctg", "f4"), ("g_inv", "f4"), ("g_cap", "f4"), ("g_P", "i4"), ("g_nx", "i4"), ("g_ny", "i4"),
    ("a_plan", "f4"), ("g_sub", "i4"), ("w_corr", "f4"), ("corr_d0", "f4"),
)
PRM_DTYPE = np.dtype([(n, t) for n, t in PRM_FIELDS])
# Per-call inputs: position in float64 (the kernel subtracts it from the geometry in float64).
INP_DTYPE = np.dtype([("x0", "f8"), ("y0", "f8"), ("psi0", "f4"), ("s0", "f4"), ("wx", "f4"), ("wy", "f4"),
                      ("seg0", "i4"), ("it_lo", "u4"), ("it_hi", "u4"), ("pad", "u4")])
assert INP_DTYPE.itemsize == 48

_CTYPE = {"i4": "int", "u4": "unsigned int", "f4": "float"}
KERNEL_PACKAGE = "mppi_guidance_ros.core.kernels"
KERNEL_FILE = "mppi_fused.cu"


def kernel_source() -> str:
    """The CUDA source of the fused iteration (package data ``core/kernels/mppi_fused.cu``).

    Found with :mod:`importlib.resources`, so it works from the source tree, a wheel, a
    ``pip install`` and a colcon install alike. Raises :class:`DeviceError` when it is
    missing (a broken install) or its parameter struct no longer matches :data:`PRM_FIELDS`.
    """
    from importlib import resources  # noqa: PLC0415

    try:
        src = resources.files(KERNEL_PACKAGE).joinpath(KERNEL_FILE).read_text(encoding="utf-8")
    except (FileNotFoundError, ModuleNotFoundError, OSError) as exc:
        raise DeviceError(f"kernel source: {KERNEL_PACKAGE}/{KERNEL_FILE} not found in the installed package "
                          f"({type(exc).__name__}: {exc}); reinstall mppi_guidance_ros") from None
    return check_kernel_source(src)


def check_kernel_source(src: str, name: str = KERNEL_FILE) -> str:
    """``src`` unchanged if its ``struct Prm`` is the host's :data:`PRM_FIELDS`, else :class:`DeviceError`."""
    fields = prm_struct_fields(src)
    expected = [(_CTYPE[t], n) for n, t in PRM_FIELDS]
    if fields != expected:
        raise DeviceError(f"kernel source: struct Prm in {name} is {fields}, but the host writes "
                          f"{expected} (PRM_FIELDS): edit both together")
    return src


def prm_struct_fields(src: str) -> list:
    """``[(C type, name), ...]`` of ``struct Prm`` in a CUDA source (comments stripped)."""
    import re  # noqa: PLC0415

    m = re.search(r"struct\s+Prm\s*\{(.*?)\};", src, re.S)
    if m is None:
        return []
    body = re.sub(r"//[^\n]*", "", m.group(1))
    out = []
    for decl in body.split(";"):
        words = decl.split()
        if words:
            out.append((" ".join(words[:-1]), words[-1]))
    return out


def compile_options(fast_math: bool, defines: tuple = ()) -> tuple:
    """NVRTC options: the compile-time constants the host sizes its buffers with; ``defines``:
    further ``NAME=VALUE`` macros of the source (benchmarks' A/B variants, e.g. ``MPPI_ROT=0``)."""
    return ("--std=c++17", "--maxrregcount=128", f"-DMPPI_TCH={TCH}", f"-DMPPI_MAX_BLOCK={MAX_BLOCK}",
            f"-DMPPI_NEAR_TIE_REL={NEAR_TIE_REL!r}f", f"-DMPPI_NEAR_TIE_ABS={NEAR_TIE_ABS!r}f",
            f"-DMPPI_LEG_WINDOW={LEG_WINDOW!r}f") + (
        ("-DMPPI_FAST",) if fast_math else ()) + tuple(f"-D{d}" for d in defines)


_MODULES = {}


def _module(fast_math: bool, defines: tuple = ()):
    """Compile (once per process; CuPy caches the binary on disk) the kernel module."""
    import cupy as cp  # noqa: PLC0415

    key = (bool(fast_math), tuple(defines))
    if key not in _MODULES:
        opts = compile_options(fast_math, defines)
        names = ([f"mppi_iter<{m}>" for m in range(5)] + ["gen_noise"]
                 + [f"mppi_group<{g},{m}>" for g in GROUPS[1:] for m in (0, 2, 3)])
        _MODULES[key] = cp.RawModule(code=kernel_source(), options=opts, name_expressions=names)
    return _MODULES[key]


def smem_bytes(gsz: int, horizon: int, block: int, group: int, mode: int) -> int:
    """Dynamic shared memory of one block [bytes] (the layouts in mppi_fused.cu)."""
    N = horizon
    tail = N + (N & 1) + (block // 32) * 128  # acc | cred of the combine
    if group > 1:
        spb = block // group
        return 4 * (gsz + spb * N + spb + (spb & 1) + tail)
    if mode == 4:
        return 4 * (gsz + (block + 1) * N + 2 * block + tail)
    return 4 * (gsz + 32 * TCH + tail)


# Bits of the source's MPPI_TERMS mask (mppi_fused.cu: MPPI_T_*), by the parameter that turns each on
# (core/terms.py, each term's ``bit``).
TERM_BITS = term_bits()


def terms_mask(prm) -> int:
    """The ``MPPI_TERMS`` mask of the cost terms a parameter block (:func:`build_parameters`) has on:
    a kernel compiled with it evaluates those terms only (the others have weight 0 anyway)."""
    p = prm[0]
    return sum(bit for name, bit in TERM_BITS if float(p[name]) != 0.0)


def default_group(samples: int, horizon: int) -> int:
    """Lanes per sample G: the largest power of two <= min(32, N) with K G <= 2^15 (N <= 32) or
    2^16 (longer horizons) -- the best or within 5 % of the best measured on H100 over
    K = 128 ... 65536, N = 20 and 100 (docs/PERFORMANCE.md). One thread per sample from K = 65536."""
    budget = 32768 if horizon <= 32 else 65536
    g = 1
    while g < 32 and 2 * g <= horizon and 2 * g * samples <= budget:
        g *= 2
    return g


def default_block(samples: int, group: int) -> int:
    """Threads per block (measured, docs/PERFORMANCE.md)."""
    if group > 1:
        return 256
    return 128 if samples < 65536 else 512


def _wrap(a: float) -> float:
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def build_parameters(m):
    """The kernel's parameter struct (``PRM_DTYPE``, shape (1,)) and float64 geometry of an ``MPPI``.

    Geometry layout: start x, start y, direction x, direction y, length, heading (M each),
    keep-out x, y, r^2 (NZ each), final waypoint x, y, the cost-to-go grid's origin x, y (0, 0 without
    a grid). The grid itself (``m.value_grid``) is the kernels' ``vg`` argument (:func:`value_grid_array`).
    """
    c, cm, path = m.config, m.cost, m.path
    zones = list(cm.keep_out_zones) if cm.keep_out_penalty else []
    prm = np.zeros(1, PRM_DTYPE)
    p = prm[0]
    seed = int(m.seed) & 0xFFFFFFFFFFFFFFFF
    vals = dict(K=c.samples, N=c.horizon, M=path.n_segments, NZ=len(zones), seed_lo=seed & 0xFFFFFFFF,
                seed_hi=seed >> 32, dt=c.control_dt, dtV=c.control_dt / m.airspeed,
                Vdt=m.airspeed * c.control_dt, R2=m.look_ahead ** 2, a_max=c.a_max, a_plan=c.a_plan,
                sigma=c.noise_sigma, inv_lambda=1.0 / c.lambda_, ctrl_w=c.control_weight, nu_c=0.5 * (1.0 - 1.0 / c.nu),
                n_sat=2 if c.saturated_samples else 0, n_pre=c.saturated_prefixes,
                g_sub=cm.cost_to_go_settings.peak_substeps, **kernel_fields(cm))
    g = m.value_grid if cm.cost_to_go else None
    origin = (0.0, 0.0)
    if g is not None:
        vals["w_ctg"] = cm.cost_to_go   # PEAK_ONLY: g_nx = 0, the peak alone
    if g is not None and g is not PEAK_ONLY:
        P_, nx, ny = g.shape
        vals.update(g_inv=1.0 / g.cell, g_cap=g.cap, g_P=P_, g_nx=nx, g_ny=ny)
        origin = (g.x0, g.y0)
    for k, v in vals.items():
        p[k] = v
    z = np.asarray(zones, dtype=np.float64).reshape(-1, 3)
    geo = np.concatenate([path.start[:, 0], path.start[:, 1], path.direction[:, 0], path.direction[:, 1],
                          path.length, path.heading, z[:, 0], z[:, 1], z[:, 2] ** 2,
                          path.waypoints[-1], origin]).astype(np.float64)
    return prm, geo


def value_grid_array(m):
    """The float32 cost-to-go grid (heading, x, y) the kernels read (``vg``), as NumPy; ``None`` without one."""
    g = m.value_grid if m.cost.cost_to_go else None
    if g is None or g is PEAK_ONLY:
        return None
    return g.flat(np, np.float32)


class FusedMPPIKernel:
    """The fused CUDA backend of :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend='kernel'``).

    ``MPPI`` uses it through :meth:`reset`, :meth:`set_path` and :meth:`command`. Run-time
    changes of ``mppi.config`` / ``mppi.cost`` / ``mppi.path`` are picked up at the next call
    (object identity plus the cost's fields are compared, a few microseconds).

    Options (benchmarks): ``group`` lanes per sample, 1 (one thread per sample) to 32 (env
    ``MPPI_CUDA_GROUP``); ``block`` threads per block (env ``MPPI_CUDA_BLOCK``); ``graph`` (replay
    each control step as a CUDA graph); ``zero_copy`` ``results`` | ``none`` | ``all`` (what the
    kernels access in mapped pinned host memory); ``noise`` ``regen`` | ``stored``
    | ``kept`` | ``auto`` (group 1 only; ``auto``: ``kept`` -- du in shared memory for the update
    pass -- where it needs at most :data:`KEPT_SMEM_MAX` per block, else ``regen``; other groups
    keep du in shared memory anyway); ``fast_math`` (hardware ``sincos`` in the rollout);
    ``defines`` (extra source macros, benchmarks' A/B variants).
    """

    def __init__(self, mppi, block: int | None = None, graph: bool = True, noise: str = "auto",
                 fast_math: bool = False, group: int | None = None, zero_copy: str = "results",
                 defines: tuple = ()):
        if mppi.device != "cuda":
            raise DeviceError(f"backend 'kernel' needs device 'cuda', got device {mppi.device!r}")
        import cupy as cp  # noqa: PLC0415

        if noise not in NOISE_MODES:
            raise ConfigError(f"noise: unknown value {noise!r} (expected one of {', '.join(NOISE_MODES)})")
        self.cp = cp
        self.mppi = mppi
        self.K, self.N = int(mppi.config.samples), int(mppi.config.horizon)
        env_g = int(os.environ.get("MPPI_CUDA_GROUP", "0") or 0)
        self.group = int(group or env_g or (1 if noise in ("stored", "kept") else default_group(self.K, self.N)))
        if self.group not in GROUPS:
            raise ConfigError(f"group: must be one of {GROUPS}, got {self.group}")
        if noise in ("stored", "kept") and self.group != 1:
            raise ConfigError(f"noise: {noise!r} needs group 1 (one thread per sample)")
        env_b = int(os.environ.get("MPPI_CUDA_BLOCK", "0") or 0)
        self.block = int(block or env_b or default_block(self.K, self.group))
        if self.block % 32 or not 32 <= self.block <= MAX_BLOCK:
            raise ConfigError(f"block: must be a multiple of 32 in [32, {MAX_BLOCK}], got {self.block}")
        self.spb = self.block // self.group  # samples per block
        self.grid = -(-self.K // self.spb)
        if self.grid * self.N >= 2 ** 31:
            raise ConfigError(f"samples x horizon too large for the kernel backend ({self.K} x {self.N})")
        self.use_graph = bool(graph)
        if zero_copy not in ZERO_COPY:
            raise ConfigError(f"zero_copy: unknown value {zero_copy!r} (expected one of {', '.join(ZERO_COPY)})")
        self.zero_copy = zero_copy
        self.noise = noise
        self.mode = _MODE_OF.get(noise, 0)  # "auto": settled by _sync_config
        self.fast_math = bool(fast_math)
        mod = _module(self.fast_math, tuple(defines))
        if self.group == 1:
            self._fn = {m: mod.get_function(f"mppi_iter<{m}>") for m in range(5)}
        else:
            self._fn = {m: mod.get_function(f"mppi_group<{self.group},{m}>") for m in (0, 2, 3)}
        self._fn_noise = mod.get_function("gen_noise")
        self._stream = cp.cuda.Stream(non_blocking=True)
        K, N = self.K, self.N
        with self._stream:
            self._prm = cp.zeros(PRM_DTYPE.itemsize // 4, dtype=cp.uint32)
            self._inp = cp.zeros(INP_DTYPE.itemsize // 4, dtype=cp.uint32)
            self._U = cp.zeros(N, dtype=cp.float32)
            self._S = cp.zeros(K, dtype=cp.float32)
            self._part = cp.zeros(self.grid * (N + 4), dtype=cp.float32)
            self._counter = cp.zeros(1, dtype=cp.uint32)
            self._res = cp.zeros(N + 4, dtype=cp.float32)
            self._noise_buf = cp.zeros(N * K, dtype=cp.float32) if self.mode == 1 else self._S
        self._inp_mem = cp.cuda.alloc_pinned_memory(INP_DTYPE.itemsize)
        self._inp_host = np.frombuffer(self._inp_mem, INP_DTYPE, 1)
        self._res_mem = cp.cuda.alloc_pinned_memory((N + 4) * 4)
        self._res_host = np.frombuffer(self._res_mem, np.float32, N + 4)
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
    @staticmethod
    def _signature(m):
        c = m.cost
        return (c.path_distance, c.target_distance, c.heading_error, c.heading_reference, c.heading_form,
                c.progress, c.progress_reference, c.pursuit_effort, c.control_effort, c.terminal_weight,
                c.completion, c.keep_out_penalty,
                tuple(tuple(z) for z in c.keep_out_zones), c.airspeed, c.look_ahead, c.pursuit_gain,
                c.cost_to_go, m.airspeed, m.look_ahead, m.seed)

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
        prm, geo = build_parameters(m)
        geo_zones = int(prm[0]['NZ'])
        gsz = geo.size + (geo.size & 1)
        mode = self.mode
        if self.noise == "auto" and self.group == 1:
            mode = 4 if smem_bytes(gsz, self.N, self.block, 1, 4) <= KEPT_SMEM_MAX else 0
        smem = smem_bytes(gsz, self.N, self.block, self.group, mode)
        if smem > 200 * 1024:
            raise ConfigError(f"path/keep-out/horizon too large for the kernel backend "
                              f"({path.n_segments} segments, {geo_zones} zones, horizon {self.N})")
        vg = value_grid_array(m)
        with self._stream:
            self._prm.set(prm.view(np.uint32))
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
                        self._counter, res, np.int32(self._gsz), np.int32(it_off), np.int32(final)),
                       shared_mem=self._smem)

    def step_pointers(self):
        """(inputs, result) arguments of a control step's kernels: host-mapped or device buffers."""
        inp = np.uint64(self._inp_mem.ptr) if self.zero_copy == "all" else self._inp
        res = self._res if self.zero_copy == "none" else np.uint64(self._res_mem.ptr)
        return inp, res

    def _enqueue_step(self, iters):
        """One control step on self._stream: the inputs copied in (48 bytes), ``iters`` kernels, the
        last of which writes the result straight into mapped pinned host memory (``zero_copy``
        'results'; 'none': a copy node instead; 'all': the kernels also read the inputs there)."""
        rt = self.cp.cuda.runtime
        s = self._stream.ptr
        inp, res = self.step_pointers()
        if self.zero_copy != "all":
            rt.memcpyAsync(self._inp.data.ptr, self._inp_mem.ptr, INP_DTYPE.itemsize, rt.memcpyHostToDevice, s)
        for j in range(iters):
            self._launch(self.mode, self._U, self._noise_buf, self._S, self._S, res, j, int(j == iters - 1), inp)
        if self.zero_copy == "none":
            rt.memcpyAsync(self._res_mem.ptr, self._res.data.ptr, (self.N + 4) * 4, rt.memcpyDeviceToHost, s)

    def _capture(self, iters):
        st = self._stream
        try:
            with st:
                st.begin_capture()
                try:
                    self._enqueue_step(iters)
                finally:
                    graph = st.end_capture()
            self._graphs[iters] = graph
            return graph
        except Exception as exc:  # pragma: no cover - depends on the CUDA/CuPy build
            _LOG.warning("CUDA graph capture failed (%s); launching kernels directly", exc)
            self.use_graph = False
            return None

    def _write_inputs(self, state, target, wind, it):
        self._inp_host[0] = (float(state[0]), float(state[1]), _wrap(float(state[2])), float(target.s),
                             float(wind[0]), float(wind[1]), int(target.seg), it & 0xFFFFFFFF,
                             (it >> 32) & 0xFFFFFFFF, 0)

    # -- the MPPI interface --------------------------------------------------------------------
    def reset(self):
        """Zero the nominal sequence and restart the noise stream."""
        with self._stream:
            self._U.fill(0)
        self._stream.synchronize()
        self._iter = 0

    def set_path(self, path):
        self._sync_config()

    def launch_step(self, state, target, wind=(0.0, 0.0)):
        """Enqueue one control step (no wait). :meth:`finish_step` waits and reads the result."""
        self._sync_config()
        c = self._cfg
        iters = c.warmup_iterations if getattr(self.mppi, "warm_step", False) else c.iterations
        self._write_inputs(state, target, wind, self._iter)
        self._iter += iters
        graph = self._graphs.get(iters) if self.use_graph else None
        if self.use_graph and graph is None:
            graph = self._capture(iters)
        if graph is not None:
            graph.launch(self._stream)
        else:
            with self._stream:
                self._enqueue_step(iters)

    def finish_step(self):
        self._stream.synchronize()
        r = self._res_host
        seq = r[:self.N].astype(np.float64)
        return seq, float(r[self.N]), float(r[self.N + 1]), float(r[self.N + 2])

    def command(self, state, target, wind=(0.0, 0.0)) -> MPPIResult:
        """One control step: ``iterations`` fused MPPI iterations (``warmup_iterations`` on a warm-up step,
        ``MPPI.warm_step``, as ``MPPI.command``), then the warm-start shift."""
        self.launch_step(state, target, wind)
        seq, mn, mean, ess = self.finish_step()
        seq = self.mppi.flyable(seq)   # (the plan may exceed a_max by its margin)
        traj = predict_trajectory(state, wind, seq, self.mppi.airspeed, self.mppi.config.control_dt)
        return MPPIResult(float(seq[0]), mn, mean, ess, traj, seq, 0.0)

    @property
    def u(self) -> np.ndarray:
        """The nominal (already shifted) control sequence on the device, as float64 NumPy."""
        self._stream.synchronize()
        return self._U.get(stream=self._stream).astype(np.float64)

    def set_sequence(self, seq) -> None:
        """Replace the nominal control sequence on the device by ``seq`` (N,) (the next step starts from it)."""
        with self._stream:
            self._U[...] = self.cp.asarray(seq, dtype=self._U.dtype)
        self._stream.synchronize()

    # -- test interfaces (noise passed in) -------------------------------------------------------
    def _prepare(self, state, target, wind, u, noise):
        cp = self.cp
        self._sync_config()
        self._write_inputs(state, target, wind, 0)
        with self._stream:
            self._inp.set(self._inp_host.view(np.uint32))
            U = cp.asarray(u, dtype=cp.float32).reshape(self.N).copy()
            nz = cp.ascontiguousarray(cp.asarray(noise, dtype=cp.float32)).reshape(self.N, self.K)
            S = cp.empty(self.K, dtype=cp.float32)
            res = cp.empty(self.N + 4, dtype=cp.float32)
        return U, nz, S, res

    def _out(self, a, like):
        return a if type(like).__module__.startswith("cupy") else self.cp.asnumpy(a, stream=self._stream)

    def iterate(self, state, target, wind, u, noise):
        """The fused iteration on external noise ``(N, K)``: ``(S, u_new, (min, mean, ess))``."""
        U, nz, S, res = self._prepare(state, target, wind, u, noise)
        with self._stream:
            self._launch(2, U, nz, S, S, res, 0, 0)
        self._stream.synchronize()
        r = res.get(stream=self._stream)
        return self._out(S, noise), self._out(res[:self.N], noise), (float(r[self.N]), float(r[self.N + 1]),
                                                                     float(r[self.N + 2]))

    def rollout_costs(self, state, target, wind, u, noise):
        """Modified costs ``S`` (K,) of ``MPPI.rollout_costs`` for external noise ``(N, K)``."""
        return self.iterate(state, target, wind, u, noise)[0]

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
        """The noise ``(N, K)`` (CuPy) that the next control step's iteration ``it_off`` draws.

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
