"""The fused CUDA kernels' host contract: the device source (``core/kernels/mppi_fused.cu``) and its compile
options, the parameter block (``struct Prm``: :data:`PRM_FIELDS`, checked against the source when it is read),
the per-call inputs (``struct Inp``: :data:`INP_DTYPE`), the packing of an ``MPPI`` into them
(:func:`build_parameters`), and the launch layouts' sizes (lanes per sample, threads per block, shared memory).

The single-flight host (:mod:`.mppi_fused`) and the batched one (:mod:`.campaign.batched_cuda`) both build on it.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .array_engine import model_fields
from .backend import DeviceError
from .cost_to_go import PEAK_ONLY
from .path import LEG_WINDOW, NEAR_TIE_ABS, NEAR_TIE_REL
from .settings import MAX_SAVGOL_WINDOW
from .smoothing import savgol_weights
from .terms import kernel_fields, term_bits

TCH = 32          # time steps per shared-memory chunk of the in-block reduction
MAX_BLOCK = 512   # __launch_bounds__ of mppi_iter
NOISE_MODES = ("auto", "regen", "stored", "kept")
MODE_OF_NOISE = {"regen": 0, "stored": 1, "kept": 4}  # mppi_iter<MODE>
# "auto" keeps du in shared memory where a block needs at most this much of it (the kept update: -24 %
# batched step time against regenerating the noise on an H100, bench_kernel_variants.py,
# docs/PERFORMANCE.md). MPPI_CUDA_KEPT_SMEM overrides it (bytes; 0: always regenerate).
KEPT_SMEM_MAX = int(os.environ.get("MPPI_CUDA_KEPT_SMEM", str(160 * 1024)) or 0)
GROUPS = (1, 2, 4, 8, 16, 32)  # lanes per sample (1: one thread per sample)
ZERO_COPY = ("results", "none", "all")  # what the kernels access in mapped pinned host memory
SMOOTHING = ("device", "host")  # where the single-flight kernel's plan is filtered (mppi.savgol_*)
SAVGOL_MAX = MAX_SAVGOL_WINDOW   # the widest filter the kernels take on the device (MPPI_SAVGOL_MAX): every valid one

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
    ("w_rate", "f4"), ("roll", "i4"), ("roll_k", "f4"), ("roll_rate", "f4"), ("roll_max", "f4"),
    ("nz_c", "f4"), ("nz_b", "f4"),
)
PRM_DTYPE = np.dtype([(n, t) for n, t in PRM_FIELDS])
# Per-call inputs: position in float64 (the kernel subtracts it from the geometry in float64); phi0 the bank
# angle flown now (the roll model's start), u_prev the command given last (the command-rate term's).
INP_DTYPE = np.dtype([("x0", "f8"), ("y0", "f8"), ("psi0", "f4"), ("s0", "f4"), ("wx", "f4"), ("wy", "f4"),
                      ("seg0", "i4"), ("it_lo", "u4"), ("it_hi", "u4"), ("phi0", "f4"), ("u_prev", "f4"),
                      ("pad", "u4")])
assert INP_DTYPE.itemsize == 56

_CTYPE = {"i4": "int", "u4": "unsigned int", "f4": "float"}
KERNEL_PACKAGE = "mppi_guidance_ros.core.kernels"
KERNEL_FILE = "mppi_fused.cu"


def kernel_source() -> str:
    """The CUDA source of the fused iteration (package data ``core/kernels/mppi_fused.cu``).

    Found with :mod:`importlib.resources`, so it works from the source tree, a wheel, a
    ``pip install`` and a colcon install alike. Raises :class:`DeviceError` when it is
    missing (a broken install) or its parameter struct no longer matches :data:`PRM_FIELDS`.
    """
    return check_kernel_source(package_source(KERNEL_FILE))


def package_source(name: str) -> str:
    """The CUDA source ``name`` of :data:`KERNEL_PACKAGE` (package data), or :class:`DeviceError` when it is missing."""
    from importlib import resources  # noqa: PLC0415

    try:
        return resources.files(KERNEL_PACKAGE).joinpath(name).read_text(encoding="utf-8")
    except (FileNotFoundError, ModuleNotFoundError, OSError) as exc:
        raise DeviceError(f"kernel source: {KERNEL_PACKAGE}/{name} not found in the installed package "
                          f"({type(exc).__name__}: {exc}); reinstall mppi_guidance_ros") from None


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
            f"-DMPPI_LEG_WINDOW={LEG_WINDOW!r}f", f"-DMPPI_SAVGOL_MAX={SAVGOL_MAX}") + (
        ("-DMPPI_FAST",) if fast_math else ()) + tuple(f"-D{d}" for d in defines)


_MODULES = {}


def compiled_module(fast_math: bool, defines: tuple = ()):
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


def savgol_buffer_size(horizon: int) -> int:
    """Floats of the single-flight kernel's filter buffer ``sg`` (mppi_fused.cu, ``combine_step``), for any window up
    to :data:`SAVGOL_MAX`: the weights, the history, the ``fresh`` mark and the update before the filter (N)."""
    return SAVGOL_MAX + SAVGOL_MAX // 2 + 1 + int(horizon)


def savgol_offsets(window: int) -> tuple:
    """``(history, fresh, raw)``: where the history of the last ``window // 2`` commands given (oldest first), the
    ``fresh`` mark and the update before the filter (N plan values) start in ``sg`` (the
    weights at 0); the source's ``savgol_raw_offset``."""
    w = int(window)
    return w, w + w // 2, w + w // 2 + 1


def savgol_start(window: int, order: int) -> np.ndarray:
    """The head of ``sg`` (float32) for a filter starting again (a new filter, a reset): its weights
    (:func:`~mppi_guidance_ros.core.smoothing.savgol_weights`), an empty history (zeros, as
    :meth:`PlanSmoother.reset <mppi_guidance_ros.core.smoothing.PlanSmoother.reset>`) and ``fresh`` set (the next
    step filters with that history, not moved on by the command given before)."""
    w = int(window)
    if not 3 <= w <= SAVGOL_MAX or w % 2 == 0:
        raise ValueError(f"savgol window: odd, 3 .. {SAVGOL_MAX} on the device, got {w}")
    return np.concatenate([savgol_weights(w, int(order)), np.zeros(w // 2), [1.0]]).astype(np.float32)


# Bits of the source's MPPI_TERMS mask (mppi_fused.cu: MPPI_T_*), by the parameter that turns each on
# (core/terms.py, each term's ``bit``).
TERM_BITS = term_bits()


def terms_mask(prm) -> int:
    """The ``MPPI_TERMS`` mask of the cost terms a parameter block (:func:`build_parameters`) has on:
    a kernel compiled with it evaluates those terms only (the others have weight 0 anyway)."""
    p = prm[0]
    return sum(bit for name, bit in TERM_BITS if float(p[name]) != 0.0)


def serial_features(m) -> list:
    """What of an ``MPPI`` only the one-thread-per-sample layout flies (``mppi_iter``; the G-lane layout runs
    the time steps in parallel, with smoothed sampling as a scan and the command rate from the lane before, but
    not the roll model's nonlinear recurrence): setting names, empty where none is on."""
    return ["roll model (mppi.roll_*)"] if m.config.rollout_vehicle.active else []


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


def wrap_heading(a: float) -> float:
    """``a`` [rad] wrapped to [-pi, pi) (the kernel's heading input)."""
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
                g_sub=cm.cost_to_go_settings.peak_substeps, **model_fields(c), **kernel_fields(cm))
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
    return prm, geometry(path, zones, origin)


def geometry(path, zones=(), origin=(0.0, 0.0)) -> np.ndarray:
    """The kernels' float64 geometry of a path (:func:`build_parameters`' layout), with the keep-out ``zones``
    ``(x, y, r)`` and the cost-to-go grid's ``origin``."""
    z = np.asarray(zones, dtype=np.float64).reshape(-1, 3)
    return np.concatenate([path.start[:, 0], path.start[:, 1], path.direction[:, 0], path.direction[:, 1],
                           path.length, path.heading, z[:, 0], z[:, 1], z[:, 2] ** 2,
                           path.waypoints[-1], origin]).astype(np.float64)


def value_grid_array(m):
    """The float32 cost-to-go grid (heading, x, y) the kernels read (``vg``), as NumPy; ``None`` without one."""
    g = m.value_grid if m.cost.cost_to_go else None
    if g is None or g is PEAK_ONLY:
        return None
    return g.flat(np, np.float32)
