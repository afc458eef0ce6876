"""Counter-based Gaussian noise: Philox4x32-10 + Box-Muller, the stream of the fused CUDA kernel.

The CUDA kernel (``core/mppi_fused.py``) draws the perturbation of sample ``k`` at time step ``t``
of MPPI iteration ``it`` (counted from the last reset) with seed ``seed`` as::

    (o0, o1, o2, o3) = philox4x32_10(counter=(t // 4, k, it_lo, it_hi), key=(seed_lo, seed_hi))
    z(t % 4 = 0, 1) = box_muller(o0, o1)      z(t % 4 = 2, 3) = box_muller(o2, o3)
    box_muller(a, b) = sqrt(-2 ln u1) * (cos(2 pi u2), sin(2 pi u2)),
                       u1 = ((a >> 8) + 1) / 2^24 in (0, 1],  u2 = (b >> 8) / 2^24 in [0, 1)
    noise = sigma * z

The 32-bit words are exact (the same on every device and thread count); ``u1`` and ``u2``
are exact in float32 and float64; only ``ln``, ``sqrt`` and the ``sincospi`` round. This
module evaluates that formula in NumPy: the reference the tests hold the CPU JIT backend
(``core/jit/lanemath.py``, which inlines the same arithmetic) and the CUDA kernel to.
"""

from __future__ import annotations

import numpy as np

M0, M1 = 0xD2511F53, 0xCD9E8D57
W0, W1 = 0x9E3779B9, 0xBB67AE85
MASK32 = 0xFFFFFFFF
INV24 = 5.9604644775390625e-08  # 2^-24


def split64(x: int) -> tuple[int, int]:
    """``(lo, hi)`` 32-bit words of a non-negative integer taken modulo 2^64."""
    x = int(x) & 0xFFFFFFFFFFFFFFFF
    return x & MASK32, x >> 32


def philox4x32_10_np(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 on arrays (broadcast) of 32-bit counters and a key; returns four uint32 arrays."""
    u = np.uint64
    c0, c1, c2, c3 = (np.asarray(v, dtype=u) & u(MASK32) for v in (c0, c1, c2, c3))
    k0, k1 = u(int(k0) & MASK32), u(int(k1) & MASK32)
    c0, c1, c2, c3 = np.broadcast_arrays(c0, c1, c2, c3)
    for _ in range(10):
        p0 = u(M0) * c0
        p1 = u(M1) * c2
        hi0, lo0 = p0 >> u(32), p0 & u(MASK32)
        hi1, lo1 = p1 >> u(32), p1 & u(MASK32)
        c0, c1, c2, c3 = hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0
        k0 = (k0 + u(W0)) & u(MASK32)
        k1 = (k1 + u(W1)) & u(MASK32)
    return tuple(np.asarray(v, dtype=np.uint32) for v in (c0, c1, c2, c3))


def box_muller_np(a, b):
    """Two standard normals (float64) from two arrays of 32-bit words (the kernel's formula)."""
    u1 = ((np.asarray(a, dtype=np.uint64) >> np.uint64(8)) + np.uint64(1)).astype(np.float64) * INV24
    u2 = (np.asarray(b, dtype=np.uint64) >> np.uint64(8)).astype(np.float64) * INV24
    r = np.sqrt(-2.0 * np.log(u1))
    ang = np.pi * (2.0 * u2)
    return r * np.cos(ang), r * np.sin(ang)


def noise_np(seed: int, iteration: int, samples: int, horizon: int, sigma: float = 1.0) -> np.ndarray:
    """The noise ``(N, K)`` (time first, float64) of MPPI iteration ``iteration`` of the stream."""
    k0, k1 = split64(seed)
    it_lo, it_hi = split64(iteration)
    n4 = -(-horizon // 4)
    t4 = np.arange(n4, dtype=np.uint64)[:, None]
    k = np.arange(samples, dtype=np.uint64)[None, :]
    o0, o1, o2, o3 = philox4x32_10_np(t4, k, it_lo, it_hi, k0, k1)
    z0, z1 = box_muller_np(o0, o1)
    z2, z3 = box_muller_np(o2, o3)
    out = np.stack([z0, z1, z2, z3], axis=1).reshape(4 * n4, samples)[:horizon]
    return sigma * out
