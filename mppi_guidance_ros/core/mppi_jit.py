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
one included, :class:`_Pool`; ``MPPI_JIT_THREADS``, default: the CPUs); inside a block every
time step is a loop over the lanes with branch-free arithmetic (own polynomial ``sincos`` /
``atan2``, accurate to ~1 ulp, because LLVM cannot vectorise calls into libm), which LLVM turns
into AVX2/AVX-512 code. The only ``(N, lanes)`` temporaries are a block's noise and ``du``.

Compilation: ``cache=True`` into ``NUMBA_CACHE_DIR``, which defaults to
``$XDG_CACHE_HOME/mppi_guidance_ros/numba`` (``~/.cache/...``), or a per-user temporary directory
where that is not writable, so a read-only install still caches. ``JitMPPI.__init__`` (hence
``MPPI.__init__``) compiles or loads the function before the first pose.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import tempfile
import threading
import time

import numpy as np

from .cost_to_go import PEAK_ONLY
from .path import NEAR_TIE_ABS, NEAR_TIE_REL
from .philox import INV24, M0, M1, MASK32, W0, W1, split64

_LOG = logging.getLogger(__name__)
LANES = 32  # samples per block
MIN_CHUNK_STEPS = 8192  # sample-steps per chunk of blocks handed to a thread, at least


def _default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    for d in (os.path.join(base, "mppi_guidance_ros", "numba"),
              os.path.join(tempfile.gettempdir(), f"mppi_guidance_ros-numba-{os.getuid() if hasattr(os, 'getuid') else 0}")):
        try:
            os.makedirs(d, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=d):
                pass
            return d
        except OSError:
            continue
    return ""


if not os.environ.get("NUMBA_CACHE_DIR"):
    _cd = _default_cache_dir()
    if _cd:
        os.environ["NUMBA_CACHE_DIR"] = _cd

try:
    import numba
    from numba import njit

    if not numba.config.CACHE_DIR and os.environ.get("NUMBA_CACHE_DIR"):  # numba imported earlier
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
    NUMBA_OK, NUMBA_REASON = True, f"numba {numba.__version__}"
except Exception as exc:  # ImportError, or a broken llvmlite
    NUMBA_OK, NUMBA_REASON = False, f"numba is not importable ({type(exc).__name__}: {exc})"


def numba_status() -> tuple[bool, str]:
    """``(available, reason)`` of the JIT backend, without raising."""
    return NUMBA_OK, NUMBA_REASON


# The parameter vectors: one float64 and one int64 array (one compiled signature for everything). This table
# is their layout (a field's slot is its position); the kernels read the fields through the constants
# FP_<FIELD> / IP_<FIELD> generated from it (compile-time constants for numba), build_parameters packs them.
FLOAT_FIELDS = (
    "x0", "y0", "psi0", "s0", "wx", "wy",   # the iteration's state, target arc length, wind (write_step)
    "dt", "dtV", "Vdt", "R2", "a_max", "sigma", "lam", "ctrl_w", "nu_c",   # MPPIConfig, airspeed, look-ahead
    "w_path", "w_target", "w_head", "w_purs", "purs_scale", "w_ctrl", "w_term", "ko_pen", "w_prog", "cost_V",
    "w_corr", "corr_d0",   # the CostModel's terms
    "w_ctg", "g_x0", "g_y0", "g_inv", "g_cap",   # the cost-to-go term and its grid (write_grid)
    "a_plan")
INT_FIELDS = (
    "K", "N", "M", "NZ",   # samples, horizon, path segments, keep-out zones
    "seg0", "key0", "key1", "it_lo", "it_hi",   # the target's segment, the seed, the iteration (Philox key, counter)
    "head_los", "head_sq", "taylor",
    "ext_noise", "store_noise", "store_roll",   # noise passed in, noise and rollouts kept (write_step)
    "head_course", "prog_target", "prof", "n_sat", "head_track", "hold",
    "g_P", "g_nx", "g_ny",   # the cost-to-go grid's shape (write_grid; g_nx = 0: no grid)
    "n_pre", "g_sub")
FP_SLOT = {n: i for i, n in enumerate(FLOAT_FIELDS)}
IP_SLOT = {n: i for i, n in enumerate(INT_FIELDS)}
SLOT_CONSTANTS = {**{f"FP_{n.upper()}": i for n, i in FP_SLOT.items()},
                  **{f"IP_{n.upper()}": i for n, i in IP_SLOT.items()}}
if len(FP_SLOT) != len(FLOAT_FIELDS) or len(IP_SLOT) != len(INT_FIELDS) \
        or len(SLOT_CONSTANTS) != len(FLOAT_FIELDS) + len(INT_FIELDS):  # pragma: no cover - a table edit
    raise ImportError("mppi_jit: the parameter table names a field twice")
globals().update(SLOT_CONSTANTS)
# The fields that write_step and write_grid set on every call; build_parameters packs the others from the config.
STEP_FIELDS = ("x0", "y0", "psi0", "s0", "wx", "wy", "seg0", "it_lo", "it_hi", "ext_noise", "store_noise",
               "store_roll")
GRID_FIELDS = ("w_ctg", "g_x0", "g_y0", "g_inv", "g_cap", "g_P", "g_nx", "g_ny")

if NUMBA_OK:
    _inline = njit(inline="always", cache=True, error_model="numpy")
    _U = np.uint64
    _M0, _M1, _W0, _W1, _MASK, _S32, _S8, _ONE = _U(M0), _U(M1), _U(W0), _U(W1), _U(MASK32), _U(32), _U(8), _U(1)

    # fdlibm's kernel polynomials (|r| <= pi/4) and the Cody-Waite split of pi/2.
    _S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
    _S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
    _C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
    _C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
    _P1, _P2, _P3 = 1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21
    _TWO_OVER_PI = 6.36619772367581382433e-01
    _AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
           -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
           6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
           -3.65315727442169155270e-02, 1.62858201153657823623e-02)
    _AT0, _AT1, _AT2, _AT3, _AT4, _AT5, _AT6, _AT7, _AT8, _AT9, _AT10 = _AT
    _ATAN_HALF_HI, _ATAN_HALF_LO = 4.63647609000806093515e-01, 2.26987774529616870924e-17
    _ATAN_ONE_HI, _ATAN_ONE_LO = 7.85398163397448278999e-01, 3.06161699786838301793e-17
    _PI, _PI_2, _TWO_PI, _HALF_OVER_PI = math.pi, 0.5 * math.pi, 2.0 * math.pi, 0.5 / math.pi

    @_inline
    def _kernel_sincos(r):
        z = r * r
        s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
        return s, c

    @_inline
    def _quadrant(q, s, c):
        # (sin, cos) of r + q pi/2: q = 0 (s, c), 1 (c, -s), 2 (-s, -c), 3 (-c, s). Flat selects only
        # (nested conditionals become branches and stop LLVM from vectorising the lane loops).
        swap = (q & 1) != 0
        sn = c if swap else s
        cs = s if swap else c
        sn = -sn if (q & 2) != 0 else sn
        cs = -cs if ((q + 1) & 2) != 0 else cs
        return sn, cs

    @_inline
    def sincos(x):
        """``(sin x, cos x)``, branch-free (Cody-Waite reduction, |x| < ~1e5)."""
        k = np.floor(x * _TWO_OVER_PI + 0.5)
        r = ((x - k * _P1) - k * _P2) - k * _P3
        s, c = _kernel_sincos(r)
        return _quadrant(np.int64(k) & 3, s, c)

    @_inline
    def sincospi(x):
        """``(sin pi x, cos pi x)`` for x >= 0, exact reduction."""
        k = np.floor(2.0 * x + 0.5)
        s, c = _kernel_sincos((x - 0.5 * k) * _PI)
        return _quadrant(np.int64(k) & 3, s, c)

    @_inline
    def atan2(y, x):
        """``atan2(y, x)`` branch-free (fdlibm's atan polynomial; 0 at the origin)."""
        ax, ay = abs(x), abs(y)
        mx, mn = max(ax, ay), min(ax, ay)
        a = mn / mx if mx > 0.0 else 0.0  # in [0, 1]
        mid = a >= 0.4375
        hi_ = a >= 0.6875
        xr = (a - 1.0) / (a + 1.0) if hi_ else ((2.0 * a - 1.0) / (2.0 + a) if mid else a)
        z = xr * xr
        w = z * z
        s1 = z * (_AT0 + w * (_AT2 + w * (_AT4 + w * (_AT6 + w * (_AT8 + w * _AT10)))))
        s2 = w * (_AT1 + w * (_AT3 + w * (_AT5 + w * (_AT7 + w * _AT9))))
        hi = _ATAN_ONE_HI if hi_ else _ATAN_HALF_HI
        lo = _ATAN_ONE_LO if hi_ else _ATAN_HALF_LO
        r = (hi - ((xr * (s1 + s2) - lo) - xr)) if mid else (xr - xr * (s1 + s2))
        r = _PI_2 - r if ay > ax else r
        r = _PI - r if x < 0.0 else r
        return -r if y < 0.0 else r

    @_inline
    def wrap_angle(a):
        return a - _TWO_PI * np.floor((a + _PI) * _HALF_OVER_PI)

    @_inline
    def philox4x32_10(c0, c1, c2, c3, k0, k1):
        """Philox4x32-10 on uint64 scalars holding 32-bit values; returns four such scalars."""
        for _ in range(10):
            p0 = _M0 * c0
            p1 = _M1 * c2
            n0 = (p1 >> _S32) ^ c1 ^ k0
            n2 = (p0 >> _S32) ^ c3 ^ k1
            c1 = p1 & _MASK
            c3 = p0 & _MASK
            c0 = n0
            c2 = n2
            k0 = (k0 + _W0) & _MASK
            k1 = (k1 + _W1) & _MASK
        return c0, c1, c2, c3

    # fdlibm's log kernel (e_log.c).
    _LG1, _LG2, _LG3 = 6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01
    _LG4, _LG5, _LG6 = 2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01
    _LG7 = 1.479819860511658591e-01
    _LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
    _SQRT2 = 1.41421356237309504880
    _I16, _I8, _I4, _I2, _I1 = np.int64(1 << 16), np.int64(1 << 8), np.int64(1 << 4), np.int64(1 << 2), np.int64(2)

    @_inline
    def log_u24(m):
        """``ln(m / 2^24)`` for an integer ``1 <= m <= 2^24``, branch-free (~1 ulp)."""
        e = np.int64(0)
        x = m
        b = x >= _I16
        e = e + (16 if b else 0)
        x = (x >> 16) if b else x
        b = x >= _I8
        e = e + (8 if b else 0)
        x = (x >> 8) if b else x
        b = x >= _I4
        e = e + (4 if b else 0)
        x = (x >> 4) if b else x
        b = x >= _I2
        e = e + (2 if b else 0)
        x = (x >> 2) if b else x
        b = x >= _I1
        e = e + (1 if b else 0)  # e = floor(log2 m) in [0, 24]
        r = np.float64(m) * (np.float64(np.int64(1) << (24 - e)) * INV24)  # m / 2^e in [1, 2), exact
        big = r > _SQRT2
        r = 0.5 * r if big else r
        k = np.float64(e - 24 + (1 if big else 0))
        f = r - 1.0
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
        t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
        R = t2 + t1
        hfsq = 0.5 * f * f
        return k * _LN2_HI - ((hfsq - (s * (hfsq + R) + k * _LN2_LO)) - f)

    # Rows of a block's scratch vector (each LANES long); the noise and du follow.
    (_X, _Y, _HS, _SS, _SDU2, _SUDU, _ACC, _QL, _PX, _PY, _PS, _VV, _Q, _BEST, _DX, _DY, _LOS, _VGX, _VGY,
     _FIN, _SW, _E, _R0, _R1, _QH, _PK, _QX, _QY) = range(28)
    _NROWS = 28

    @_inline
    def value_at(vg, x, y, psi, gx0, gy0, ginv, P, nx, ny, cap):
        """The cost-to-go grid at one state (``cost_to_go.ValueGrid.lookup``)."""
        fi = (x - gx0) * ginv
        fj = (y - gy0) * ginv
        if not (fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1):
            return cap
        fi = min(fi, nx - 1.000001)
        fj = min(fj, ny - 1.000001)
        i = np.int64(fi)
        j = np.int64(fj)
        a = fi - i
        b = fj - j
        tp = 2.0 * math.pi
        fk = (psi - tp * math.floor(psi / tp)) * (P / tp)
        kf = math.floor(fk)
        c = fk - kf
        k = np.int64(kf) % P
        v = 0.0
        for h in range(2):
            kk = (k + h) % P
            base = kk * (nx * ny) + i * ny + j
            pl = ((1 - a) * (1 - b) * vg[base] + a * (1 - b) * vg[base + ny] + (1 - a) * b * vg[base + 1]
                  + a * b * vg[base + ny + 1])
            v += (1.0 - c) * pl if h == 0 else c * pl
        return v

    @_inline
    def kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, taylor):
        """One rollout step of the block's lanes (``dynamics.rollout``): each sample ``ut + noise`` clipped to
        the plan's bound (its ``du`` into ``dub[do:]`` and the lane's control sums), flown clipped to ``a_max``
        along the exact arc with the wind's drift ``(offx, offy)``; the chord factor ``sin(h/2) / (h/2)`` is its
        Taylor series with ``taylor`` (``|h| <= 1``; a constant at each call, so that the loop is branch-free)."""
        for j in range(LANES):
            v = min(max(nzb[no + j] + ut, -a_plan), a_plan)
            du = v - ut
            v = min(max(v, -a_max), a_max)
            dub[do + j] = du
            w[_SDU2 * LANES + j] += du * du
            w[_SUDU * LANES + j] += ut * du
            h = v * dtV
            hsum = w[_HS * LANES + j] + h
            w[_HS * LANES + j] = hsum
            psi = hsum + psi0
            if taylor:
                x2 = (0.5 * h) * (0.5 * h)
                sc = 1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0))))
            else:
                sh, _ch = sincos(0.5 * h)
                sc = sh / (0.5 * h) if h != 0.0 else 1.0
            sc *= Vdt
            sn, cs = sincos(psi - 0.5 * h)
            xs = w[_X * LANES + j] + sc * cs
            ys = w[_Y * LANES + j] + sc * sn
            w[_X * LANES + j] = xs
            w[_Y * LANES + j] = ys
            w[_PX * LANES + j] = xs + offx
            w[_PY * LANES + j] = ys + offy
            w[_PS * LANES + j] = psi
            w[_VV * LANES + j] = v

    @njit(nogil=True, cache=True, error_model="numpy")
    def _blocks(fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y, b_first, b_end):
        """Blocks ``b_first .. b_end - 1`` of one fused MPPI iteration: writes their samples' S and
        their rows of the block partials ``part`` (nblk, N + 4). Releases the GIL."""
        K, N, M, NZ = ip[IP_K], ip[IP_N], ip[IP_M], ip[IP_NZ]
        seg0 = ip[IP_SEG0]
        key0, key1, c2, c3 = _U(ip[IP_KEY0]), _U(ip[IP_KEY1]), _U(ip[IP_IT_LO]), _U(ip[IP_IT_HI])
        head_los, head_sq, taylor = ip[IP_HEAD_LOS] != 0, ip[IP_HEAD_SQ] != 0, ip[IP_TAYLOR] != 0
        ext_noise, store_noise, store_roll = ip[IP_EXT_NOISE] != 0, ip[IP_STORE_NOISE] != 0, ip[IP_STORE_ROLL] != 0
        head_course, prog_target = ip[IP_HEAD_COURSE] != 0, ip[IP_PROG_TARGET] != 0
        do_target, do_update = (ip[IP_PROF] & 1) == 0, (ip[IP_PROF] & 2) == 0  # profiling switches (benchmarks)
        n_sat, n_pre = ip[IP_N_SAT], ip[IP_N_PRE]   # the saturated samples: full turns, prefix pairs
        head_track = ip[IP_HEAD_TRACK] != 0 and fp[FP_W_HEAD] != 0.0   # with head_course: the nearest leg's direction
        hold = ip[IP_HOLD] != 0  # completion "hold": the completing step's cost repeats (else costs stop)
        x0, y0, psi0, s0 = fp[FP_X0], fp[FP_Y0], fp[FP_PSI0], fp[FP_S0]
        wx, wy, dt, dtV, Vdt = fp[FP_WX], fp[FP_WY], fp[FP_DT], fp[FP_DTV], fp[FP_VDT]
        R2, a_max, sigma, lam = fp[FP_R2], fp[FP_A_MAX], fp[FP_SIGMA], fp[FP_LAM]
        ctrl_w, nu_c, w_path, w_target = fp[FP_CTRL_W], fp[FP_NU_C], fp[FP_W_PATH], fp[FP_W_TARGET]
        w_head = fp[FP_W_HEAD]
        w_purs, purs_scale, w_ctrl = fp[FP_W_PURS], fp[FP_PURS_SCALE], fp[FP_W_CTRL]
        w_term, ko_pen, w_prog, cost_V = fp[FP_W_TERM], fp[FP_KO_PEN], fp[FP_W_PROG], fp[FP_COST_V]
        w_corr, corr_d0 = fp[FP_W_CORR], fp[FP_CORR_D0]
        w_ctg, gx0, gy0, ginv, gcap = fp[FP_W_CTG], fp[FP_G_X0], fp[FP_G_Y0], fp[FP_G_INV], fp[FP_G_CAP]
        a_plan = fp[FP_A_PLAN]   # the plan's bound (MPPIConfig.a_plan): samples clip to it, the kinematics to a_max
        gP, gnx, gny = ip[IP_G_P], ip[IP_G_NX], ip[IP_G_NY]
        g_sub = ip[IP_G_SUB]   # cost_to_go.peak_substeps: the peak at this many points of every step's chord
        ctg = w_ctg != 0.0   # the cost-to-go term: w N max(peak d, J(x_N)); no grid (g_nx = 0): J = 0
        Ax, Ay, Dx, Dy, Lg, Hd = geo[0:M], geo[M:2 * M], geo[2 * M:3 * M], geo[3 * M:4 * M], geo[4 * M:5 * M], \
            geo[5 * M:6 * M]
        Zx, Zy, Zr2 = geo[6 * M:6 * M + NZ], geo[6 * M + NZ:6 * M + 2 * NZ], geo[6 * M + 2 * NZ:6 * M + 3 * NZ]
        fx, fy = geo[6 * M + 3 * NZ], geo[6 * M + 3 * NZ + 1]
        Lend = Lg[M - 1]
        uu = 0.0
        for t in range(N):
            uu += u[t] * u[t]
        n4 = (N + 3) // 4
        nblk = (K + LANES - 1) // LANES
        need_los = (w_head != 0.0 and not head_course) or w_purs != 0.0
        need_vg = (w_head != 0.0 and head_course) or w_prog != 0.0
        for b in range(b_first, min(b_end, nblk)):
            k0 = b * LANES
            nb = min(LANES, K - k0)
            w = np.zeros(_NROWS * LANES)   # lane state, rows at constant offsets
            nzb = np.empty(4 * n4 * LANES)  # the block's noise, time-major
            dub = np.empty(N * LANES)       # and du
            sg = np.full(LANES, seg0)
            near = np.zeros(LANES, dtype=np.int64)   # the nearest segment (reference track)
            nseg = np.zeros(LANES, dtype=np.int64)   # the nearest segment (lowest index on a tie) and the previous
            pseg = np.full(LANES, -1, dtype=np.int64)   # state's (-1: the start's, not computed)
            for j in range(LANES):
                w[_SS * LANES + j] = s0
                w[_QX * LANES + j] = x0   # the previous state (the chord of the peak's substeps)
                w[_QY * LANES + j] = y0
            # ---- noise (N rows), lanes >= nb get zeros ------------------------------------
            if ext_noise:
                for t in range(N):
                    for j in range(nb):
                        nzb[t * LANES + j] = ext[t, k0 + j]
            else:
                for t4 in range(n4):
                    ct = _U(t4)
                    o = 4 * t4 * LANES
                    for j in range(LANES):  # Philox words -> the two radii and angles of the pairs
                        o0, o1, o2, o3 = philox4x32_10(ct, _U(k0 + j), c2, c3, key0, key1)
                        nzb[o + j] = sigma * math.sqrt(-2.0 * log_u24(np.int64(o0 >> _S8) + 1))
                        nzb[o + LANES + j] = np.float64(np.int64(o1 >> _S8)) * (2.0 * INV24)
                        nzb[o + 2 * LANES + j] = sigma * math.sqrt(-2.0 * log_u24(np.int64(o2 >> _S8) + 1))
                        nzb[o + 3 * LANES + j] = np.float64(np.int64(o3 >> _S8)) * (2.0 * INV24)
                    for j in range(LANES):
                        ra, xa = nzb[o + j], nzb[o + LANES + j]
                        rb, xb = nzb[o + 2 * LANES + j], nzb[o + 3 * LANES + j]
                        sa, ca = sincospi(xa)
                        sb, cb = sincospi(xb)
                        nzb[o + j] = ra * ca
                        nzb[o + LANES + j] = ra * sa
                        nzb[o + 2 * LANES + j] = rb * cb
                        nzb[o + 3 * LANES + j] = rb * sb
                for t in range(N):
                    for j in range(nb, LANES):
                        nzb[t * LANES + j] = 0.0
                for j in range(min(n_sat + 2 * n_pre - k0, nb)):  # the saturated samples (mppi.saturated_columns)
                    kk = k0 + j
                    if kk < n_sat:
                        fixed, length = (2.0 * a_plan if kk == 0 else -2.0 * a_plan), N
                    else:
                        i = kk - n_sat
                        fixed = 2.0 * a_plan if i % 2 == 0 else -2.0 * a_plan
                        length = ((i // 2 + 1) * N) // (n_pre + 1)   # mppi.saturated_prefix_length
                    for t in range(N):
                        nzb[t * LANES + j] = fixed if t < length else 0.0
                if store_noise:
                    for t in range(N):
                        for j in range(nb):
                            noise_out[t, k0 + j] = nzb[t * LANES + j]
            for t in range(N):
                ut = u[t]
                offx = x0 + (wx * dt) * (t + 1.0)
                offy = y0 + (wy * dt) * (t + 1.0)
                no = t * LANES
                do = t * LANES
                # ---- kinematics (dynamics.rollout)
                if taylor:
                    kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, True)
                else:
                    kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, False)
                # ---- the first pass of the target rule (path.advance_target) --------------------
                nsw = 0
                if do_target:
                    for j in range(LANES):
                        g = sg[j]
                        s = w[_SS * LANES + j]
                        rx = w[_PX * LANES + j] - Ax[g]
                        ry = w[_PY * LANES + j] - Ay[g]
                        bb = rx * Dx[g] + ry * Dy[g]
                        cc = rx * rx + ry * ry - R2
                        inside = s * (s - 2.0 * bb) + cc < 0.0
                        se = bb + math.sqrt(max(bb * bb - cc, 0.0))
                        L = Lg[g]
                        w[_SS * LANES + j] = min(max(se, s), L) if inside else s
                        sw = inside & (se > L) & (g < M - 1)  # (no short-circuit: branch-free)
                        w[_SW * LANES + j] = 1.0 if sw else 0.0
                        nsw += 1 if sw else 0
                if nsw:  # segment switches: the further passes, lane by lane
                    for j in range(LANES):
                        if w[_SW * LANES + j] != 0.0:
                            px = w[_PX * LANES + j]
                            py = w[_PY * LANES + j]
                            g = sg[j] + 1
                            s = 0.0
                            for _p in range(1, M):
                                rx = px - Ax[g]
                                ry = py - Ay[g]
                                bb = rx * Dx[g] + ry * Dy[g]
                                cc = rx * rx + ry * ry - R2
                                se = bb + math.sqrt(max(bb * bb - cc, 0.0))
                                L = Lg[g]
                                s = min(max(se, s), L)
                                if not (se > L and g < M - 1):
                                    break
                                g += 1
                                s = 0.0
                            sg[j] = g
                            w[_SS * LANES + j] = s
                # ---- stage costs (CostModel.stage), term by term in its order ------------------
                for j in range(LANES):
                    g = sg[j]
                    s = w[_SS * LANES + j]
                    w[_DX * LANES + j] = (Ax[g] + s * Dx[g]) - w[_PX * LANES + j]
                    w[_DY * LANES + j] = (Ay[g] + s * Dy[g]) - w[_PY * LANES + j]
                    w[_Q * LANES + j] = 0.0
                if w_path != 0.0 or w_corr != 0.0 or head_track or ctg:
                    for j in range(LANES):
                        w[_BEST * LANES + j] = np.inf
                    for i in range(M):
                        ax, ay, dx_, dy_, li = Ax[i], Ay[i], Dx[i], Dy[i], Lg[i]
                        for j in range(LANES):
                            rx = w[_PX * LANES + j] - ax
                            ry = w[_PY * LANES + j] - ay
                            sp = min(max(rx * dx_ + ry * dy_, 0.0), li)
                            ex = rx - sp * dx_
                            ey = ry - sp * dy_
                            d2 = ex * ex + ey * ey
                            if head_track and d2 <= w[_BEST * LANES + j] * (1.0 + NEAR_TIE_REL) + NEAR_TIE_ABS:
                                near[j] = i   # the nearest segment, the later on a tie (path.nearest_segment)
                            if d2 < w[_BEST * LANES + j]:
                                nseg[j] = i
                            w[_BEST * LANES + j] = min(w[_BEST * LANES + j], d2)
                    if w_path != 0.0:
                        for j in range(LANES):
                            w[_Q * LANES + j] = w[_Q * LANES + j] + w_path * math.sqrt(w[_BEST * LANES + j])
                    if w_corr != 0.0:  # the corridor wall: w max(0, d - d0)^2
                        for j in range(LANES):
                            out = max(math.sqrt(w[_BEST * LANES + j]) - corr_d0, 0.0)
                            w[_Q * LANES + j] = w[_Q * LANES + j] + w_corr * (out * out)
                if w_target != 0.0:
                    for j in range(LANES):
                        dx = w[_DX * LANES + j]
                        dy = w[_DY * LANES + j]
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_target * math.sqrt(dx * dx + dy * dy)
                if need_los:
                    for j in range(LANES):
                        w[_LOS * LANES + j] = atan2(w[_DY * LANES + j], w[_DX * LANES + j])
                if need_vg:  # eqs. 1-2: the predicted ground velocity
                    for j in range(LANES):
                        sp_, cp_ = sincos(w[_PS * LANES + j])
                        w[_VGX * LANES + j] = cost_V * cp_ + wx
                        w[_VGY * LANES + j] = cost_V * sp_ + wy
                if w_head != 0.0:
                    for j in range(LANES):
                        if head_course:
                            ref = near[j] if head_track else sg[j]
                            err = wrap_angle(atan2(w[_VGY * LANES + j], w[_VGX * LANES + j]) - Hd[ref])
                        elif head_los:
                            err = wrap_angle(w[_PS * LANES + j] - w[_LOS * LANES + j])
                        else:
                            err = wrap_angle(w[_PS * LANES + j] - Hd[sg[j]])
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_head * (err * err if head_sq else abs(err))
                if w_purs != 0.0:
                    for j in range(LANES):
                        pu = purs_scale * wrap_angle(w[_LOS * LANES + j] - w[_PS * LANES + j])
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_purs * pu * pu
                if w_ctrl != 0.0:
                    for j in range(LANES):
                        v = w[_VV * LANES + j]
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_ctrl * v * v
                if w_prog != 0.0:
                    if prog_target:  # progress towards the target
                        for j in range(LANES):
                            dx = w[_DX * LANES + j]
                            dy = w[_DY * LANES + j]
                            inv = 1.0 / max(math.sqrt(dx * dx + dy * dy), 1e-9)
                            along = (w[_VGX * LANES + j] * dx + w[_VGY * LANES + j] * dy) * inv
                            w[_Q * LANES + j] = w[_Q * LANES + j] + w_prog * max(1.0 - along / cost_V, 0.0)
                    else:  # along the target's segment
                        for j in range(LANES):
                            g = sg[j]
                            along = w[_VGX * LANES + j] * Dx[g] + w[_VGY * LANES + j] * Dy[g]
                            w[_Q * LANES + j] = w[_Q * LANES + j] + w_prog * max(1.0 - along / cost_V, 0.0)
                if ko_pen != 0.0:
                    for z in range(NZ):
                        zx, zy, zr2 = Zx[z], Zy[z], Zr2[z]
                        for j in range(LANES):
                            ex = w[_PX * LANES + j] - zx
                            ey = w[_PY * LANES + j] - zy
                            w[_Q * LANES + j] = w[_Q * LANES + j] + (ko_pen if ex * ex + ey * ey < zr2 else 0.0)
                # ---- completion inside the rollout: from the first completed step the costs stop
                # (or, with hold, the completing step's cost repeats) -----------------------------
                for j in range(LANES):
                    ex = w[_PX * LANES + j] - fx
                    ey = w[_PY * LANES + j] - fy
                    done = (sg[j] == M - 1) & (w[_SS * LANES + j] >= Lend) & (ex * ex + ey * ey <= R2)
                    if ctg and w[_FIN * LANES + j] == 0.0:  # the peak, up to the completing step
                        pk = max(w[_PK * LANES + j], math.sqrt(w[_BEST * LANES + j]))
                        qx, qy = w[_QX * LANES + j], w[_QY * LANES + j]
                        cx, cy = w[_PX * LANES + j] - qx, w[_PY * LANES + j] - qy
                        # the chord's inner points (mppi.rollout_peak) where the nearest segment changes along it:
                        # with one segment i nearest at both ends, d <= d_i <= max of its ends (d_i is convex)
                        n_in = g_sub if nseg[j] != pseg[j] else 1
                        for i_s in range(1, n_in):
                            f = i_s / g_sub
                            bx, by = qx + f * cx, qy + f * cy
                            b2 = np.inf
                            for i in range(M):
                                rx = bx - Ax[i]
                                ry = by - Ay[i]
                                sp = min(max(rx * Dx[i] + ry * Dy[i], 0.0), Lg[i])
                                ex_ = rx - sp * Dx[i]
                                ey_ = ry - sp * Dy[i]
                                b2 = min(b2, ex_ * ex_ + ey_ * ey_)
                            pk = max(pk, math.sqrt(b2))
                        w[_PK * LANES + j] = pk
                        pseg[j] = nseg[j]
                    w[_QX * LANES + j] = w[_PX * LANES + j]
                    w[_QY * LANES + j] = w[_PY * LANES + j]
                    if w[_FIN * LANES + j] != 0.0:
                        q = w[_QH * LANES + j]
                    elif done:
                        w[_FIN * LANES + j] = 1.0
                        q = w[_Q * LANES + j] if hold else 0.0
                        w[_QH * LANES + j] = q
                    else:
                        q = w[_Q * LANES + j]
                    w[_ACC * LANES + j] += q
                    w[_QL * LANES + j] = q
                if store_roll:
                    for j in range(nb):
                        roll_x[t, k0 + j] = w[_PX * LANES + j]
                        roll_y[t, k0 + j] = w[_PY * LANES + j]
            # ---- costs, block statistics and P_b[t] -------------------------------------------
            mb = np.inf
            for j in range(nb):
                Sj = w[_ACC * LANES + j]
                if w_term != 0.0:
                    Sj = Sj + w_term * w[_QL * LANES + j]
                if ctrl_w != 0.0:
                    Sj = Sj + ctrl_w * (0.5 * uu + nu_c * w[_SDU2 * LANES + j] + w[_SUDU * LANES + j])
                if ctg:
                    pk = w[_PK * LANES + j]
                    if w[_FIN * LANES + j] == 0.0 and gnx > 0:
                        pk = max(pk, value_at(vg, w[_PX * LANES + j], w[_PY * LANES + j], w[_PS * LANES + j],
                                              gx0, gy0, ginv, gP, gnx, gny, gcap))
                    Sj = Sj + (w_ctg * N) * pk
                w[_ACC * LANES + j] = Sj
                S[k0 + j] = Sj
                mb = min(mb, Sj)
            zb = 0.0
            z2b = 0.0
            sb = 0.0
            for j in range(nb):
                e = math.exp(-(w[_ACC * LANES + j] - mb) / lam)
                w[_E * LANES + j] = e
                zb += e
                z2b += e * e
                sb += w[_ACC * LANES + j]
            row = part[b]
            row[0] = mb
            row[1] = zb
            row[2] = z2b
            row[3] = sb
            for t in range(N if do_update else 0):
                a = 0.0
                do = t * LANES
                for j in range(nb):
                    a += w[_E * LANES + j] * dub[do + j]
                row[4 + t] = a

    @njit(cache=True, error_model="numpy")
    def _combine(part, u, lam, K, u_new, stats):
        """Serial combine of the block partials (block order: independent of the thread count)."""
        nblk, N = part.shape[0], u.shape[0]
        m = np.inf
        for b in range(nblk):
            m = min(m, part[b, 0])
        Z = 0.0
        Z2 = 0.0
        Ss = 0.0
        for t in range(N):
            u_new[t] = 0.0
        for b in range(nblk):
            sc = math.exp(-(part[b, 0] - m) / lam)
            Z += sc * part[b, 1]
            Z2 += sc * sc * part[b, 2]
            Ss += part[b, 3]
            for t in range(N):
                u_new[t] += sc * part[b, 4 + t]
        for t in range(N):
            u_new[t] = u[t] + u_new[t] / Z
        stats[0] = m
        stats[1] = Ss / K
        stats[2] = Z * Z / Z2


_DUMMY2 = np.zeros((1, 1))
_DUMMY1 = np.zeros(1)


def _zones(cm) -> list:
    """The keep-out zones the kernel prices (none without a penalty)."""
    return list(cm.keep_out_zones) if cm.keep_out_penalty else []


def config_fields(m) -> tuple[dict, dict]:
    """The fields of an ``MPPI`` that follow its config, cost, path, seed, airspeed and look-ahead (all but
    :data:`STEP_FIELDS` and :data:`GRID_FIELDS`): ``({float field: value}, {int field: value})``."""
    c, cm, path = m.config, m.cost, m.path
    zones = _zones(cm)
    seed_lo, seed_hi = split64(m.seed)
    floats = dict(dt=c.control_dt, dtV=c.control_dt / m.airspeed,
                  Vdt=m.airspeed * c.control_dt, R2=m.look_ahead ** 2, a_max=c.a_max, a_plan=c.a_plan,
                  sigma=c.noise_sigma, lam=c.lambda_, ctrl_w=c.control_weight, nu_c=0.5 * (1.0 - 1.0 / c.nu),
                  w_path=cm.path_distance, w_target=cm.target_distance, w_head=cm.heading_error,
                  w_purs=cm.pursuit_effort / cm.t_go if cm.pursuit_effort else 0.0, purs_scale=cm.pursuit_scale,
                  w_ctrl=cm.control_effort, w_term=cm.terminal_weight, ko_pen=cm.keep_out_penalty if zones else 0.0,
                  w_prog=getattr(cm, "progress", 0.0), cost_V=cm.airspeed,
                  w_corr=getattr(cm, "corridor", 0.0), corr_d0=getattr(cm, "corridor_width", 1.0))
    ints = dict(K=c.samples, N=c.horizon, M=path.n_segments, NZ=len(zones), key0=seed_lo, key1=seed_hi,
                head_los=int(cm.heading_reference == "los"), head_sq=int(cm.heading_form == "squared"),
                taylor=int(c.a_max * c.control_dt / m.airspeed <= 1.0),
                head_course=int(cm.heading_reference in ("course", "track")),
                head_track=int(cm.heading_reference == "track"),
                prog_target=int(getattr(cm, "progress_reference", "path") == "target"), prof=0,
                n_sat=2 if c.saturated_samples else 0, n_pre=c.saturated_prefixes, hold=int(cm.completion == "hold"),
                g_sub=cm.cost_to_go_settings.peak_substeps)
    return floats, ints


def _pack(fields, slots, values, dtype):
    want = set(fields) - set(STEP_FIELDS) - set(GRID_FIELDS)
    if values.keys() != want:
        raise RuntimeError(f"mppi_jit: config_fields and the parameter table disagree: missing "
                           f"{sorted(want - values.keys())}, not in the table {sorted(values.keys() - want)}")
    out = np.zeros(len(fields), dtype=dtype)
    for k, v in values.items():
        out[slots[k]] = v
    return out


def write_step(fp, ip, state, target, wind, iteration: int, ext_noise=False, store_noise=False, store_roll=False):
    """The fields of one iteration's inputs (:data:`STEP_FIELDS`), in place."""
    fp[FP_X0], fp[FP_Y0], fp[FP_PSI0] = float(state[0]), float(state[1]), float(state[2])
    fp[FP_S0], fp[FP_WX], fp[FP_WY] = float(target.s), float(wind[0]), float(wind[1])
    it_lo, it_hi = split64(iteration)
    ip[IP_SEG0], ip[IP_IT_LO], ip[IP_IT_HI] = int(target.seg), it_lo, it_hi
    ip[IP_EXT_NOISE], ip[IP_STORE_NOISE], ip[IP_STORE_ROLL] = int(ext_noise), int(store_noise), int(store_roll)


def write_grid(fp, ip, m):
    """The cost-to-go fields (:data:`GRID_FIELDS`) of the ``MPPI``'s current grid, in place; returns the grid's
    values for the kernel (flat). Without a grid (no term, or :data:`~.cost_to_go.PEAK_ONLY` while the path's
    first grid is computed: ``J = 0``) ``g_nx`` is 0 and the grid's other fields are not read."""
    g = m.value_grid if m.cost.cost_to_go else None
    if g is None or g is PEAK_ONLY:
        fp[FP_W_CTG] = 0.0 if g is None else m.cost.cost_to_go
        ip[IP_G_NX] = 0
        return _DUMMY1
    fp[FP_W_CTG], fp[FP_G_X0], fp[FP_G_Y0] = m.cost.cost_to_go, g.x0, g.y0
    fp[FP_G_INV], fp[FP_G_CAP] = 1.0 / g.cell, g.cap
    ip[IP_G_P], ip[IP_G_NX], ip[IP_G_NY] = g.shape
    return g.flat(np, np.float64)


def build_parameters(m, state, target, wind, iteration: int, ext_noise=False, store_noise=False,
                     store_roll=False):
    """The float64 / int64 parameter vectors and the geometry of an ``MPPI`` for one iteration."""
    floats, ints = config_fields(m)
    fp = _pack(FLOAT_FIELDS, FP_SLOT, floats, np.float64)
    ip = _pack(INT_FIELDS, IP_SLOT, ints, np.int64)
    write_step(fp, ip, state, target, wind, iteration, ext_noise, store_noise, store_roll)
    write_grid(fp, ip, m)
    cm, path = m.cost, m.path
    z = np.asarray(_zones(cm), dtype=np.float64).reshape(-1, 3)
    geo = np.concatenate([path.start[:, 0], path.start[:, 1], path.direction[:, 0], path.direction[:, 1],
                          path.length, path.heading, z[:, 0], z[:, 1], z[:, 2] * z[:, 2],
                          path.waypoints[-1]]).astype(np.float64)
    return fp, ip, geo


_COMPILE_S = None


def default_threads() -> int:
    """Threads of the JIT backend: ``MPPI_JIT_THREADS`` if set, else the CPUs this process may use."""
    env = os.environ.get("MPPI_JIT_THREADS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            from .config import ConfigError  # noqa: PLC0415

            raise ConfigError(f"MPPI_JIT_THREADS: expected an integer >= 1, got {env!r}")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _Job:
    """One iteration's blocks, handed out in chunks to whoever asks (the caller included)."""

    __slots__ = ("args", "nchunks", "chunk", "next", "inflight", "cond", "error")

    def __init__(self, args, nchunks, chunk):
        self.args, self.nchunks, self.chunk = args, nchunks, chunk
        self.next = 0
        self.inflight = 0
        self.cond = threading.Condition()
        self.error = None

    def work(self):
        while True:
            with self.cond:
                c = self.next
                if c >= self.nchunks:
                    return
                self.next = c + 1
                self.inflight += 1
            try:
                _blocks(*self.args, c * self.chunk, (c + 1) * self.chunk)
            except BaseException as exc:  # pragma: no cover - a bug; re-raised in the caller
                self.error = exc
            finally:
                with self.cond:
                    self.inflight -= 1
                    if self.inflight == 0:
                        self.cond.notify_all()


class _Pool:
    """Worker threads for the block loop. The calling thread works too and waits only for chunks
    that a worker has actually started: a worker that the OS has not scheduled yet (a busy
    2-core machine) costs nothing, so an iteration never waits a scheduler time slice for a
    thread (``numba.prange``'s barrier does: 8 ms per iteration measured here under load)."""

    def __init__(self, workers: int):
        self._queues = []
        for i in range(workers):
            q = queue.SimpleQueue()
            threading.Thread(target=self._run, args=(q,), name=f"mppi-jit-{i}", daemon=True).start()
            self._queues.append(q)

    @staticmethod
    def _run(q):
        while True:
            job = q.get()
            job.work()

    def run(self, args, nblk: int, horizon: int):
        workers = len(self._queues)
        # chunks of >= MIN_CHUNK_STEPS sample-steps (~0.2 ms: a chunk costs ~5 us of Python and
        # locking), about 4 per thread for the balance
        chunk = max(-(-MIN_CHUNK_STEPS // (LANES * max(horizon, 1))), -(-nblk // (4 * (workers + 1))))
        nchunks = -(-nblk // chunk)
        if workers == 0 or nchunks < 2:
            _blocks(*args, 0, nblk)
            return
        job = _Job(args, nchunks, chunk)
        for q in self._queues[:nchunks - 1]:
            q.put(job)
        job.work()
        with job.cond:
            while job.inflight:
                job.cond.wait()
        if job.error is not None:  # pragma: no cover
            raise job.error


_POOLS = {}
_POOLS_LOCK = threading.Lock()


def _pool(threads: int) -> _Pool:
    with _POOLS_LOCK:
        if threads not in _POOLS:
            _POOLS[threads] = _Pool(threads - 1)
        return _POOLS[threads]


def run_iteration(fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y, threads: int | None = None):
    """The fused iteration's block loop on ``threads`` threads (the caller's included); the result
    does not depend on the thread count (each block writes its own row, the combine is serial)."""
    nblk = (int(ip[IP_K]) + LANES - 1) // LANES
    _pool(threads or default_threads()).run((fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y), nblk,
                                            int(ip[IP_N]))


def compile_kernel() -> float:
    """Compile (or load from the cache) the JIT functions; returns the seconds it took (once per process)."""
    global _COMPILE_S
    if _COMPILE_S is None:
        if not NUMBA_OK:
            raise RuntimeError(NUMBA_REASON)
        t0 = time.perf_counter()
        fp = np.zeros(len(FLOAT_FIELDS))
        fp[FP_LAM] = 1.0
        ip = np.zeros(len(INT_FIELDS), dtype=np.int64)
        ip[IP_K], ip[IP_N], ip[IP_M] = 1, 1, 1
        geo = np.array([0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
        part = np.zeros((1, 5))
        _blocks(fp, ip, geo, _DUMMY1, np.zeros(1), _DUMMY2, np.zeros(1), part, _DUMMY2, _DUMMY2, _DUMMY2, 0, 1)
        _combine(part, np.zeros(1), 1.0, 1, np.zeros(1), np.zeros(3))
        _COMPILE_S = time.perf_counter() - t0
        _LOG.debug("mppi_jit: compiled/loaded in %.2f s (cache %s)", _COMPILE_S, os.environ.get("NUMBA_CACHE_DIR"))
    return _COMPILE_S


class JitMPPI:
    """The CPU JIT backend of :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend='jit'``).

    ``MPPI`` uses it through :meth:`reset`, :meth:`set_path` and :meth:`command`; run-time
    changes of ``mppi.config`` / ``mppi.cost`` / ``mppi.path`` take effect at the next call (the
    parameters are rebuilt every iteration, ~10 us). The nominal sequence is ``mppi.u``.
    Test interfaces (noise passed in): :meth:`rollout_costs`, :meth:`iterate`, :meth:`sample_noise`.
    """

    def __init__(self, mppi):
        if mppi.device != "cpu":
            from .backend import DeviceError  # noqa: PLC0415

            raise DeviceError(f"backend 'jit' needs device 'cpu', got device {mppi.device!r}")
        if not NUMBA_OK:
            from .config import ConfigError  # noqa: PLC0415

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

    def _params(self, state, target, wind, iteration, ext_noise=False, store_noise=False, store_roll=False):
        """:func:`build_parameters`, rebuilt only when the config, cost, path or sizes change (run-time
        changes are picked up at the next call); the per-call fields are written in place."""
        m = self.mppi
        key = (m.config, m.path, m.airspeed, m.look_ahead, m.seed, tuple(vars(m.cost).values()))
        if self._key is None or self._key[0] is not key[0] or self._key[1] is not key[1] or self._key[2:] != key[2:]:
            self._fp, self._ip, self._geo = build_parameters(m, state, target, wind, iteration)
            self._key = key
        fp, ip = self._fp, self._ip
        write_step(fp, ip, state, target, wind, iteration, ext_noise, store_noise, store_roll)
        self._vg = write_grid(fp, ip, m)
        return fp, ip, self._geo

    def set_path(self, path):
        pass

    def iterate(self, state, target, wind, u, noise=None, iteration=None, noise_out=None, rollouts=None):
        """One fused iteration from the sequence ``u``: ``(S, u_new, (min, mean, ess))``.

        ``noise`` (N, K): external (already scaled) noise instead of the Philox stream of
        ``iteration`` (default: the next one); ``noise_out`` (N, K) receives the drawn noise and
        ``rollouts`` ``(px, py)`` (N, K each) the sampled positions.
        """
        m = self.mppi
        it = self._iter if iteration is None else int(iteration)
        fp, ip, geo = self._params(state, target, wind, it, ext_noise=noise is not None,
                                   store_noise=noise_out is not None, store_roll=rollouts is not None)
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

    def rollout_costs(self, state, target, wind, u, noise):
        """Modified costs ``S`` (K,) of ``MPPI.rollout_costs`` for external noise ``(N, K)``."""
        return self.iterate(state, target, wind, u, noise)[0]

    def sample_noise(self, it_off: int = 0):
        """The noise ``(N, K)`` that the next control step's iteration ``it_off`` draws."""
        c = self.mppi.config
        out = np.empty((c.horizon, c.samples))
        from .path import TargetState  # noqa: PLC0415

        self.iterate((0.0, 0.0, 0.0), TargetState(), (0.0, 0.0), np.zeros(c.horizon),
                     iteration=self._iter + it_off, noise_out=out)
        return out

    def command(self, state, target, wind=(0.0, 0.0)):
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
            fp, ip, geo = self._params(state, target, wind, self._iter, store_roll=rollouts is not None)
            rx, ry = (_DUMMY2, _DUMMY2) if rollouts is None else rollouts
            run_iteration(fp, ip, geo, self._vg, u, _DUMMY2, self._S, self._part, _DUMMY2, rx, ry, self.threads)
            u_new = np.empty(N)
            _combine(self._part, u, c.lambda_, K, u_new, self._stats)
            u = u_new
            self._iter += 1
        if rollouts is not None:
            m._last_rollout = (float(state[0]), float(state[1])) + rollouts
        return u, float(self._stats[0]), float(self._stats[1]), float(self._stats[2])
