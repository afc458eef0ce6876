"""Branch-free scalar math for the jit backend's lane loops: LLVM vectorises a loop only without calls into
libm and without nested branches, so these are fdlibm's polynomials with flat selects (accurate to ~1 ulp):
``sincos``, ``sincospi``, ``atan2``, ``wrap_angle``, ``log_u24`` (the Box-Muller radius), and Philox4x32-10
on uint64 scalars (:mod:`~mppi_guidance_ros.core.philox`, the CUDA kernel's stream).

They are inlined into the kernels (:data:`inline`): the kernels' numba cache does not see an edit here, so
:mod:`.rollout` stamps its compiled code with this file's source (``rollout.SOURCES_STAMP``).
"""

from __future__ import annotations

import math

import numpy as np

from ..philox import INV24, M0, M1, MASK32, W0, W1
from .numba_env import njit

inline = njit(inline="always", cache=True, error_model="numpy")   # the kernels' building blocks: inlined in numba IR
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


@inline
def _kernel_sincos(r):
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    return s, c


@inline
def _quadrant(q, s, c):
    # (sin, cos) of r + q pi/2: q = 0 (s, c), 1 (c, -s), 2 (-s, -c), 3 (-c, s). Flat selects only
    # (nested conditionals become branches and stop LLVM from vectorising the lane loops).
    swap = (q & 1) != 0
    sn = c if swap else s
    cs = s if swap else c
    sn = -sn if (q & 2) != 0 else sn
    cs = -cs if ((q + 1) & 2) != 0 else cs
    return sn, cs


@inline
def sincos(x):
    """``(sin x, cos x)``, branch-free (Cody-Waite reduction, |x| < ~1e5)."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _P1) - k * _P2) - k * _P3
    s, c = _kernel_sincos(r)
    return _quadrant(np.int64(k) & 3, s, c)


@inline
def sincospi(x):
    """``(sin pi x, cos pi x)`` for x >= 0, exact reduction."""
    k = np.floor(2.0 * x + 0.5)
    s, c = _kernel_sincos((x - 0.5 * k) * _PI)
    return _quadrant(np.int64(k) & 3, s, c)


@inline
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


@inline
def wrap_angle(a):
    return a - _TWO_PI * np.floor((a + _PI) * _HALF_OVER_PI)


@inline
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


@inline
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
