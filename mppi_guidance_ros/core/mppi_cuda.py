"""Fused CUDA MPPI iteration (issue 3): one kernel launch per MPPI iteration, float32.

The whole iteration of :class:`mppi_guidance_ros.core.mppi.MPPI` runs in ONE kernel:

1. noise: counter-based Philox4x32-10 + Box-Muller, keyed by ``(seed, iteration)``,
   counter ``(t // 4, k, iteration)`` -- generated in registers, never stored (the
   ``stored`` variant writes it once and reads it back, for comparison);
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

* ``mppi_iter`` (G = 1), one thread per sample, for large K: the noise is regenerated
  for the update pass, so ``du`` never touches memory;
* ``mppi_group<G>`` (G = 2 ... 32 lanes per sample), for small K: lanes take G
  consecutive time steps -- noise, kinematics (segmented warp scans), the first pass
  of the target rule and the costs run in parallel over time, and only the target's
  ``(segment, s)`` is carried step by step; ``du`` stays in shared memory.

Per control step the host writes the state/target/wind/iteration (48 bytes, pinned,
one copy node) and the last kernel writes the ``N + 3`` result floats straight into
mapped pinned host memory; the step (copy, ``iterations`` kernels) is replayed as one
CUDA graph. The predicted optimal trajectory is computed on the host from those N
controls with :meth:`MPPI.predict` (the CPU code, so it is the reference's own).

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
from .config import ConfigError
from .mppi import MPPIResult

_LOG = logging.getLogger(__name__)

TCH = 32          # time steps per shared-memory chunk of the in-block reduction
MAX_BLOCK = 512   # __launch_bounds__ of mppi_iter
NOISE_MODES = ("regen", "stored")
GROUPS = (1, 2, 4, 8, 16, 32)  # lanes per sample (1: one thread per sample)
ZERO_COPY = ("results", "none", "all")  # what the kernels access in mapped pinned host memory

# Parameter block (one struct, all 4-byte fields: the C layout equals this dtype's).
PRM_FIELDS = (
    ("K", "i4"), ("N", "i4"), ("M", "i4"), ("NZ", "i4"), ("seed_lo", "u4"), ("seed_hi", "u4"),
    ("dt", "f4"), ("dtV", "f4"), ("Vdt", "f4"), ("R2", "f4"), ("a_max", "f4"), ("sigma", "f4"),
    ("inv_lambda", "f4"), ("ctrl_w", "f4"), ("nu_c", "f4"),
    ("w_path", "f4"), ("w_target", "f4"), ("w_head", "f4"), ("head_los", "i4"), ("head_sq", "i4"),
    ("w_purs", "f4"), ("purs_scale", "f4"), ("w_ctrl", "f4"), ("w_term", "f4"), ("ko_pen", "f4"),
)
PRM_DTYPE = np.dtype([(n, t) for n, t in PRM_FIELDS])
# Per-call inputs: position in float64 (the kernel subtracts it from the geometry in float64).
INP_DTYPE = np.dtype([("x0", "f8"), ("y0", "f8"), ("psi0", "f4"), ("s0", "f4"), ("wx", "f4"), ("wy", "f4"),
                      ("seg0", "i4"), ("it_lo", "u4"), ("it_hi", "u4"), ("pad", "u4")])
assert INP_DTYPE.itemsize == 48

_CTYPE = {"i4": "int", "u4": "unsigned int", "f4": "float"}
_PRM_STRUCT = "struct Prm {\n" + "".join(f"  {_CTYPE[t]} {n};\n" for n, t in PRM_FIELDS) + "};\n"

CUDA_SOURCE = r"""
// ---------------------------------------------------------------------------------------------
// Fused MPPI iteration. Also compiles as plain C++ without __CUDACC__ (host emulation of the
// per-sample rollout, used to check the arithmetic without a GPU).
// ---------------------------------------------------------------------------------------------
#if defined(__CUDACC__)
#define HD __device__ __forceinline__
#define MPPI_INF __int_as_float(0x7f800000)
#define MPPI_LOGF(x) __logf(x)
#else
#include <cmath>
#define HD inline
#define MPPI_INF INFINITY
#define MPPI_LOGF(x) logf(x)
static inline unsigned __umulhi(unsigned a, unsigned b) { return (unsigned)(((unsigned long long)a * b) >> 32); }
static inline void sincospif(float x, float* s, float* c) { *s = sinf(3.14159265358979f * x); *c = cosf(3.14159265358979f * x); }
#endif

#ifdef MPPI_FAST
#define MPPI_SINCOS(x, s, c) __sincosf((x), (s), (c))
#else
#define MPPI_SINCOS(x, s, c) sincosf((x), (s), (c))
#endif

@PRM_STRUCT@

struct Inp {
  double x0, y0;
  float psi0, s0, wx, wy;
  int seg0;
  unsigned it_lo, it_hi, pad;
};

#define TCH @TCH@

// Philox4x32-10 (Salmon et al. 2011), counter c, key k.
HD void philox4x32_10(unsigned c0, unsigned c1, unsigned c2, unsigned c3, unsigned k0, unsigned k1,
                      unsigned& o0, unsigned& o1, unsigned& o2, unsigned& o3) {
#pragma unroll
  for (int i = 0; i < 10; ++i) {
    const unsigned hi0 = __umulhi(0xD2511F53u, c0), lo0 = 0xD2511F53u * c0;
    const unsigned hi1 = __umulhi(0xCD9E8D57u, c2), lo1 = 0xCD9E8D57u * c2;
    c0 = hi1 ^ c1 ^ k0; c1 = lo1; c2 = hi0 ^ c3 ^ k1; c3 = lo0;
    k0 += 0x9E3779B9u; k1 += 0xBB67AE85u;
  }
  o0 = c0; o1 = c1; o2 = c2; o3 = c3;
}

// Box-Muller: two standard normals from two 32-bit words (|z| < 5.8).
HD void box_muller(unsigned a, unsigned b, float& z0, float& z1) {
  const float u1 = (float)((a >> 8) + 1u) * 5.9604644775390625e-08f;  // (0, 1]
  const float u2 = (float)(b >> 8) * 5.9604644775390625e-08f;         // [0, 1)
  const float r = sqrtf(-2.0f * MPPI_LOGF(u1));
  float sn, cs;
  sincospif(2.0f * u2, &sn, &cs);
  z0 = r * cs;
  z1 = r * sn;
}

// Noise of sample k, time steps t0..t0+3 (t0 % 4 == 0), already scaled by sigma.
struct NoisePhilox {
  unsigned k, it_lo, it_hi, key0, key1;
  float sigma;
  HD void get4(int t0, float n[4]) const {
    unsigned o0, o1, o2, o3;
    philox4x32_10((unsigned)(t0 >> 2), k, it_lo, it_hi, key0, key1, o0, o1, o2, o3);
    float z0, z1, z2, z3;
    box_muller(o0, o1, z0, z1);
    box_muller(o2, o3, z2, z3);
    n[0] = sigma * z0; n[1] = sigma * z1; n[2] = sigma * z2; n[3] = sigma * z3;
  }
};

// Noise read from a time-major (N, K) array.
struct NoiseArray {
  const float* p;
  int K, N, k;
  bool valid;
  HD void get4(int t0, float n[4]) const {
#pragma unroll
    for (int j = 0; j < 4; ++j) {
      const int t = t0 + j;
      n[j] = (valid && t < N) ? p[(unsigned long long)t * K + k] : 0.0f;
    }
  }
};

HD float wrap_angle(float a) {
  return a - 6.28318530717958648f * floorf((a + 3.14159265358979324f) * 0.159154943091895336f);
}

// Geometry in shared memory, relative to the UAV's start position:
// Ax[M] Ay[M] Dx[M] Dy[M] L[M] H[M] Zx[NZ] Zy[NZ] Zr2[NZ] fx fy
struct Geo {
  const float *Ax, *Ay, *Dx, *Dy, *L, *H, *Zx, *Zy, *Zr2;
  float fx, fy;
  HD void bind(const float* g, int M, int NZ) {
    Ax = g; Ay = g + M; Dx = g + 2 * M; Dy = g + 3 * M; L = g + 4 * M; H = g + 5 * M;
    Zx = g + 6 * M; Zy = Zx + NZ; Zr2 = Zy + NZ;
    fx = Zr2[NZ]; fy = Zr2[NZ + 1];
  }
};

// The target rule after a segment switch: the target sits at s = 0 of `seg` (inside the circle)
// and keeps moving; at most M - 1 further passes (path.advance_target's loop).
HD void advance_continue(const Geo& g, int M, float R2, float px, float py, int& seg, float& s) {
  for (int pass = 1; pass < M; ++pass) {
    const float rx = px - g.Ax[seg], ry = py - g.Ay[seg];
    const float b = rx * g.Dx[seg] + ry * g.Dy[seg];
    const float c = rx * rx + ry * ry - R2;
    const float s_exit = b + sqrtf(fmaxf(b * b - c, 0.0f));
    const float L = g.L[seg];
    s = fminf(fmaxf(s_exit, s), L);
    if (!(s_exit > L && seg < M - 1)) return;
    seg += 1;
    s = 0.0f;
  }
}

// One update of the virtual target (path.advance_target, per sample).
HD void advance_target(const Geo& g, int M, float R2, float px, float py, int& seg, float& s) {
  const float rx = px - g.Ax[seg], ry = py - g.Ay[seg];
  const float b = rx * g.Dx[seg] + ry * g.Dy[seg];
  const float c = rx * rx + ry * ry - R2;
  if (!(s * (s - 2.0f * b) + c < 0.0f)) return;  // outside the circle: the target waits
  const float s_exit = b + sqrtf(fmaxf(b * b - c, 0.0f));
  const float L = g.L[seg];
  s = fminf(fmaxf(s_exit, s), L);
  if (!(s_exit > L && seg < M - 1)) return;
  seg += 1;
  s = 0.0f;
  advance_continue(g, M, R2, px, py, seg, s);
}

// Stage cost q (CostModel.stage) at (px, py, psi) with the target (tx, ty) on segment seg.
HD float stage_cost(const Prm& P, const Geo& g, float px, float py, float psi, float tx, float ty, int seg,
                    float v) {
  float q = 0.0f;
  if (P.w_path != 0.0f) {
    float best = MPPI_INF;
    for (int j = 0; j < P.M; ++j) {
      const float rx = px - g.Ax[j], ry = py - g.Ay[j];
      const float sp = fminf(fmaxf(rx * g.Dx[j] + ry * g.Dy[j], 0.0f), g.L[j]);
      const float ex = rx - sp * g.Dx[j], ey = ry - sp * g.Dy[j];
      best = fminf(best, ex * ex + ey * ey);
    }
    q += P.w_path * sqrtf(best);
  }
  const float dx = tx - px, dy = ty - py;
  if (P.w_target != 0.0f) q += P.w_target * sqrtf(dx * dx + dy * dy);
  if (P.w_head != 0.0f || P.w_purs != 0.0f) {
    const float los = atan2f(dy, dx);
    if (P.w_head != 0.0f) {
      const float err = wrap_angle(psi - (P.head_los ? los : g.H[seg]));
      q += P.w_head * (P.head_sq ? err * err : fabsf(err));
    }
    if (P.w_purs != 0.0f) {
      const float u = P.purs_scale * wrap_angle(los - psi);
      q += P.w_purs * u * u;
    }
  }
  if (P.w_ctrl != 0.0f) q += P.w_ctrl * v * v;
  if (P.ko_pen != 0.0f) {
    for (int z = 0; z < P.NZ; ++z) {
      const float ex = px - g.Zx[z], ey = py - g.Zy[z];
      if (ex * ex + ey * ey < g.Zr2[z]) q += P.ko_pen;
    }
  }
  return q;
}

// The N-step rollout of one sample: modified cost S (eqs. 7-8 with the completion mask).
// If `store` is non-null the (scaled) noise is written to store[t * K + k].
template <class NS>
HD float rollout_sample(const Prm& P, const Geo& g, const float* U, float psi0, float wx, float wy,
                        int seg, float s, const NS& ns, float* store, int k) {
  const int N = P.N, M = P.M;
  const float Lend = g.L[M - 1];
  const float wxdt = wx * P.dt, wydt = wy * P.dt;
  float X = 0.0f, Y = 0.0f, Hs = 0.0f, S = 0.0f, qlast = 0.0f, sdu2 = 0.0f, sudu = 0.0f, suu = 0.0f;
  bool fin = false;
  float n[4] = {0.0f, 0.0f, 0.0f, 0.0f};
#pragma unroll 1
  for (int t = 0; t < N; ++t) {
    if ((t & 3) == 0) ns.get4(t, n);
    const float nt = n[0];  // a 4-deep shift register keeps the noise in registers without unrolling
    n[0] = n[1]; n[1] = n[2]; n[2] = n[3];
    if (store) store[(unsigned long long)t * P.K + k] = nt;
    const float ut = U[t];
    const float v = fminf(fmaxf(ut + nt, -P.a_max), P.a_max);
    const float du = v - ut;
    sdu2 += du * du;
    sudu += ut * du;
    suu += ut * ut;
    // exact arc (dynamics.rollout)
    const float h = v * P.dtV;
    Hs += h;
    const float psi = psi0 + Hs;
    const float mid = psi - 0.5f * h;
    float sc;
    if (fabsf(h) <= 1.0f) {
      const float x2 = 0.25f * h * h;
      sc = 1.0f + x2 * (-1.0f / 6.0f + x2 * (1.0f / 120.0f + x2 * (-1.0f / 5040.0f + x2 * (1.0f / 362880.0f))));
    } else {
      sc = sinf(0.5f * h) / (0.5f * h);
    }
    sc *= P.Vdt;
    float sn, cs;
    MPPI_SINCOS(mid, &sn, &cs);
    X += sc * cs;
    Y += sc * sn;
    if (!fin) {
      const float px = X + wxdt * (float)(t + 1), py = Y + wydt * (float)(t + 1);
      advance_target(g, M, P.R2, px, py, seg, s);
      const float tx = g.Ax[seg] + s * g.Dx[seg], ty = g.Ay[seg] + s * g.Dy[seg];
      float q = stage_cost(P, g, px, py, psi, tx, ty, seg, v);
      const float ex = px - g.fx, ey = py - g.fy;
      if (seg == M - 1 && s >= Lend && ex * ex + ey * ey <= P.R2) {  // task complete: costs stop
        fin = true;
        q = 0.0f;
      }
      S += q;
      if (t == N - 1) qlast = q;
    }
  }
  S += P.w_term * qlast;
  if (P.ctrl_w != 0.0f) S += P.ctrl_w * (0.5f * suu + P.nu_c * sdu2 + sudu);
  return S;
}

#if defined(__CUDACC__)
// ---------------------------------------------------------------------------------------------
__device__ __forceinline__ float warp_sum(float v) {
#pragma unroll
  for (int o = 16; o > 0; o >>= 1) v += __shfl_xor_sync(0xffffffffu, v, o);
  return v;
}
__device__ __forceinline__ float warp_min(float v) {
#pragma unroll
  for (int o = 16; o > 0; o >>= 1) v = fminf(v, __shfl_xor_sync(0xffffffffu, v, o));
  return v;
}
// Block reductions; every thread gets the result. red: >= 96 floats of shared memory.
__device__ float block_min(float v, float* red) {
  const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5, nw = blockDim.x >> 5;
  v = warp_min(v);
  __syncthreads();
  if (lane == 0) red[warp] = v;
  __syncthreads();
  return warp_min(lane < nw ? red[lane] : MPPI_INF);
}
__device__ void block_sum3(float& a, float& b, float& c, float* red) {
  const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5, nw = blockDim.x >> 5;
  a = warp_sum(a); b = warp_sum(b); c = warp_sum(c);
  __syncthreads();
  if (lane == 0) { red[warp] = a; red[32 + warp] = b; red[64 + warp] = c; }
  __syncthreads();
  a = warp_sum(lane < nw ? red[lane] : 0.0f);
  b = warp_sum(lane < nw ? red[32 + lane] : 0.0f);
  c = warp_sum(lane < nw ? red[64 + lane] : 0.0f);
}

// Geometry relative to the start position (float64 difference, then rounded) into shared memory.
__device__ void load_geometry(const Prm& P, const double* __restrict__ geo, const Inp* __restrict__ inp,
                              float* smem) {
  const int M = P.M, NZ = P.NZ, tid = threadIdx.x, nthr = blockDim.x;
  const double x0 = inp->x0, y0 = inp->y0;
  for (int j = tid; j < M; j += nthr) {
    smem[j] = (float)(geo[j] - x0);
    smem[M + j] = (float)(geo[M + j] - y0);
    smem[2 * M + j] = (float)geo[2 * M + j];
    smem[3 * M + j] = (float)geo[3 * M + j];
    smem[4 * M + j] = (float)geo[4 * M + j];
    smem[5 * M + j] = (float)geo[5 * M + j];
  }
  for (int j = tid; j < NZ; j += nthr) {
    smem[6 * M + j] = (float)(geo[6 * M + j] - x0);
    smem[6 * M + NZ + j] = (float)(geo[6 * M + NZ + j] - y0);
    smem[6 * M + 2 * NZ + j] = (float)geo[6 * M + 2 * NZ + j];
  }
  if (tid == 0) {
    smem[6 * M + 3 * NZ] = (float)(geo[6 * M + 3 * NZ] - x0);
    smem[6 * M + 3 * NZ + 1] = (float)(geo[6 * M + 3 * NZ + 1] - y0);
  }
}

// Ticket: true in the last block to finish (its partial row and everyone else's are visible).
__device__ bool last_block(unsigned* counter, int* flag) {
  __threadfence();
  __syncthreads();
  if (threadIdx.x == 0) *flag = (atomicAdd(counter, 1u) == gridDim.x - 1);
  __syncthreads();
  const bool last = *flag != 0;
  if (last) __threadfence();
  return last;
}

// The last block: rescale every block's partials to the global min, write u_new (res[0..N)),
// the diagnostics (res[N..N+3)) and the nominal sequence U (shifted if final_iter).
// part rows: [min_b, Z_b, Z2_b, sumS_b, P_b[0..N)].  acc: N floats, cred: nwarp * 128 floats of
// shared memory.
__device__ void combine(const Prm& P, float* part, unsigned* counter, float* U, float* __restrict__ res,
                        float* acc, float* cred, float* red, int final_iter) {
  const int tid = threadIdx.x, nthr = blockDim.x, N = P.N, B = gridDim.x, W = N + 4;
  float m = MPPI_INF;
  for (int b = tid; b < B; b += nthr) m = fminf(m, __ldcg(part + (unsigned long long)b * W));
  m = block_min(m, red);
  float Z = 0.0f, Z2 = 0.0f, Ss = 0.0f;
  for (int b = tid; b < B; b += nthr) {
    float* row = part + (unsigned long long)b * W;
    const float sc = __expf(-(__ldcg(row) - m) * P.inv_lambda);
    Z += sc * __ldcg(row + 1);
    Z2 += sc * sc * __ldcg(row + 2);
    Ss += __ldcg(row + 3);
    row[0] = sc;  // the block's scale, read below
  }
  block_sum3(Z, Z2, Ss, red);  // (its barriers also publish row[0])
  // P[t] = sum_b scale_b P_b[t]: warps over rows, lanes over 4 columns each (128 per pass),
  // register accumulators, then a sum over the warps in shared memory (cred: nwarp * 128).
  const int lane = tid & 31, warp = tid >> 5, nwarp = nthr >> 5;
  for (int tc = 0; tc < N; tc += 128) {
    const int c0 = tc + lane, c1 = c0 + 32, c2 = c0 + 64, c3 = c0 + 96;
    float a0 = 0.0f, a1 = 0.0f, a2 = 0.0f, a3 = 0.0f;
#pragma unroll 4
    for (int b = warp; b < B; b += nwarp) {
      const float* row = part + (unsigned long long)b * W + 4;
      const float sc = __ldcg(row - 4);
      if (c0 < N) a0 += sc * __ldcg(row + c0);
      if (c1 < N) a1 += sc * __ldcg(row + c1);
      if (c2 < N) a2 += sc * __ldcg(row + c2);
      if (c3 < N) a3 += sc * __ldcg(row + c3);
    }
    cred[warp * 128 + lane] = a0;
    cred[warp * 128 + lane + 32] = a1;
    cred[warp * 128 + lane + 64] = a2;
    cred[warp * 128 + lane + 96] = a3;
    __syncthreads();
    for (int c = tid; c < 128 && tc + c < N; c += nthr) {
      float a = 0.0f;
      for (int w = 0; w < nwarp; ++w) a += cred[w * 128 + c];
      acc[tc + c] = a;
    }
    __syncthreads();
  }
  const float invZ = 1.0f / Z;
  for (int t = tid; t < N; t += nthr) acc[t] = U[t] + acc[t] * invZ;
  __syncthreads();
  for (int t = tid; t < N; t += nthr) {
    res[t] = acc[t];
    U[t] = final_iter ? acc[min(t + 1, N - 1)] : acc[t];  // warm start: drop u_0, repeat u_{N-1}
  }
  if (tid == 0) {
    res[N] = m;
    res[N + 1] = Ss / (float)P.K;
    res[N + 2] = Z * Z / Z2;
    *counter = 0u;
  }
}

// ---- one thread per sample ------------------------------------------------------------------
// MODE 0: Philox noise, regenerated for the update pass.  MODE 1: Philox noise, stored in
// `noise` by the rollout pass and read back.  MODE 2: noise read from `noise` (tests).
// MODE 3: costs read from `Sin`, noise from `noise` (tests: the update alone).
// Dynamic shared memory: geometry (gsz floats) | 32 * TCH | N (+ pad) | nwarp * 128 floats.
template <int MODE>
__global__ void __launch_bounds__(@MAX_BLOCK@, 1) mppi_iter(
    const Prm* __restrict__ prm, const double* __restrict__ geo, const Inp* __restrict__ inp_g, float* U,
    float* noise, const float* __restrict__ Sin, float* __restrict__ Sout, float* part, unsigned* counter,
    float* __restrict__ res, int gsz, int it_off, int final_iter) {
  extern __shared__ float smem[];
  __shared__ Prm P;
  __shared__ float red[96];
  __shared__ int flag;
  __shared__ Inp I;  // per-call inputs (may live in mapped host memory: read once per block)
  const Inp* inp = &I;
  const int tid = threadIdx.x, nthr = blockDim.x;
  if (tid == 0) { P = *prm; I = *inp_g; }
  __syncthreads();
  const int K = P.K, N = P.N, M = P.M, NZ = P.NZ;
  load_geometry(P, geo, inp, smem);
  float* wred = smem + gsz;
  float* acc = wred + 32 * TCH;
  __syncthreads();
  Geo g;
  g.bind(smem, M, NZ);

  const int k = blockIdx.x * nthr + tid;
  const bool valid = k < K;
  const unsigned it_lo = inp->it_lo + (unsigned)it_off;
  const unsigned it_hi = inp->it_hi + (it_lo < inp->it_lo ? 1u : 0u);
  NoisePhilox nph{(unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, P.sigma};
  NoiseArray nar{noise, K, N, k, valid};

  // ---- pass 1: rollout cost -------------------------------------------------------------
  float S = MPPI_INF;
  if (valid) {
    if (MODE == 3) {
      S = Sin[k];
    } else if (MODE == 2) {
      S = rollout_sample(P, g, U, inp->psi0, inp->wx, inp->wy, inp->seg0, inp->s0, nar, (float*)0, k);
    } else {
      S = rollout_sample(P, g, U, inp->psi0, inp->wx, inp->wy, inp->seg0, inp->s0, nph,
                         MODE == 1 ? noise : (float*)0, k);
    }
    if (MODE != 3) Sout[k] = S;
  }

  // ---- block softmax statistics (baseline: the block's min) -----------------------------
  const float mb = block_min(S, red);
  const float e = valid ? __expf(-(S - mb) * P.inv_lambda) : 0.0f;
  float Zb = e, Z2b = e * e, Sb = valid ? S : 0.0f;
  block_sum3(Zb, Z2b, Sb, red);

  // ---- pass 2: P_b[t] = sum_k e_k du_k[t] (noise regenerated or re-read) ----------------
  float* prow = part + (unsigned long long)blockIdx.x * (N + 4);
  const int lane = tid & 31, warp = tid >> 5, nwarp = nthr >> 5;
  for (int t0 = 0; t0 < N; t0 += 4) {
    float n[4];
    if (MODE == 0) nph.get4(t0, n); else nar.get4(t0, n);
#pragma unroll
    for (int j = 0; j < 4; ++j) {
      const int t = t0 + j;
      if (t < N) {
        const float ut = U[t];
        const float v = fminf(fmaxf(ut + n[j], -P.a_max), P.a_max);
        const float val = warp_sum(e * (v - ut));
        if (lane == 0) wred[warp * TCH + (t & (TCH - 1))] = val;
      }
    }
    const int tn = t0 + 4;
    if ((tn & (TCH - 1)) == 0 || tn >= N) {
      __syncthreads();
      const int c0 = (t0 / TCH) * TCH;
      const int cl = min(TCH, N - c0);
      for (int i = tid; i < cl; i += nthr) {
        float a = 0.0f;
        for (int w = 0; w < nwarp; ++w) a += wred[w * TCH + i];
        prow[4 + c0 + i] = a;
      }
      __syncthreads();
    }
  }
  if (tid == 0) { prow[0] = mb; prow[1] = Zb; prow[2] = Z2b; prow[3] = Sb; }
  if (last_block(counter, &flag)) combine(P, part, counter, U, res, acc, acc + N + (N & 1), red, final_iter);
}

// ---- G lanes per sample (small K) -----------------------------------------------------------
// Lanes take G consecutive time steps of one sample: noise, kinematics (segmented warp scans),
// the speculative first pass of the target rule and the costs run in parallel over time; only
// the target's state (seg, s) is carried step by step, redundantly on the G lanes, with the
// full rule where a segment switch happens. du stays in shared memory for the update.
// MODE 0: Philox noise; 2: noise from `noise`; 3: costs from `Sin`, noise from `noise`.
// Dynamic shared memory: geometry (gsz) | du (SPB * N) | e (SPB, padded) | N (+ pad) | nwarp * 128.
template <int G>
__device__ __forceinline__ float gscan(float x, int lig) {
#pragma unroll
  for (int d = 1; d < G; d <<= 1) {
    const float y = __shfl_up_sync(0xffffffffu, x, d, G);
    if (lig >= d) x += y;
  }
  return x;
}
template <int G>
__device__ __forceinline__ float gsum(float x) {
#pragma unroll
  for (int o = G >> 1; o > 0; o >>= 1) x += __shfl_xor_sync(0xffffffffu, x, o, G);
  return x;
}
template <int G>
__device__ __forceinline__ float gget(float x, int j) { return __shfl_sync(0xffffffffu, x, j, G); }

template <int G, int MODE>
__global__ void __launch_bounds__(@MAX_BLOCK@, 1) mppi_group(
    const Prm* __restrict__ prm, const double* __restrict__ geo, const Inp* __restrict__ inp_g, float* U,
    float* noise, const float* __restrict__ Sin, float* __restrict__ Sout, float* part, unsigned* counter,
    float* __restrict__ res, int gsz, int it_off, int final_iter) {
  extern __shared__ float smem[];
  __shared__ Prm P;
  __shared__ float red[96];
  __shared__ int flag;
  __shared__ Inp I;  // per-call inputs (may live in mapped host memory: read once per block)
  const Inp* inp = &I;
  const int tid = threadIdx.x, nthr = blockDim.x;
  if (tid == 0) { P = *prm; I = *inp_g; }
  __syncthreads();
  const int K = P.K, N = P.N, M = P.M, NZ = P.NZ;
  const int SPB = nthr / G;
  load_geometry(P, geo, inp, smem);
  float* dus = smem + gsz;
  float* es = dus + SPB * N;
  float* acc = es + SPB + (SPB & 1);
  __syncthreads();
  Geo g;
  g.bind(smem, M, NZ);

  const int lig = tid & (G - 1), grp = tid / G;
  const int gbase = (tid & 31) & ~(G - 1);
  const unsigned gmask = (G == 32) ? 0xffffffffu : ((1u << G) - 1u);
  const int k = blockIdx.x * SPB + grp;
  const bool valid = k < K;
  const unsigned it_lo = inp->it_lo + (unsigned)it_off;
  const unsigned it_hi = inp->it_hi + (it_lo < inp->it_lo ? 1u : 0u);
  float* mydu = dus + grp * N;
  const float amax = P.a_max;

  float S = MPPI_INF;
  if (MODE == 3) {
    for (int t = lig; t < N; t += G) {
      const float n = valid ? noise[(unsigned long long)t * K + k] : 0.0f;
      const float ut = U[t];
      mydu[t] = valid ? fminf(fmaxf(ut + n, -amax), amax) - ut : 0.0f;
    }
    if (valid) S = Sin[k];
  } else {
    const float psi0 = inp->psi0, wxdt = inp->wx * P.dt, wydt = inp->wy * P.dt;
    const float Lend = g.L[M - 1];
    int seg = inp->seg0;
    float s = inp->s0;
    float Hc = 0.0f, Xc = 0.0f, Yc = 0.0f;
    float qacc = 0.0f, qlast = 0.0f, sdu2 = 0.0f, sudu = 0.0f, suu = 0.0f;
    bool fin = false;
    for (int c0 = 0; c0 < N; c0 += G) {
      const int t = c0 + lig;
      const bool vt = t < N;
      // noise, the same stream as mppi_iter: counter (t / 4, k, iteration), element t % 4
      float n;
      if (MODE == 0) {
        unsigned o0, o1, o2, o3;
        philox4x32_10((unsigned)(t >> 2), (unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, o0, o1, o2, o3);
        float z0, z1;
        box_muller((t & 2) ? o2 : o0, (t & 2) ? o3 : o1, z0, z1);
        n = P.sigma * ((t & 1) ? z1 : z0);
      } else {
        n = (valid && vt) ? noise[(unsigned long long)t * K + k] : 0.0f;
      }
      const float ut = vt ? U[t] : 0.0f;
      const float v = fminf(fmaxf(ut + n, -amax), amax);
      const float du = vt ? v - ut : 0.0f;
      if (vt) mydu[t] = valid ? du : 0.0f;
      sdu2 += du * du;
      sudu += ut * du;
      suu += ut * ut;
      // exact arc, prefix sums over the chunk
      const float h = vt ? v * P.dtV : 0.0f;
      const float Hs = gscan<G>(h, lig) + Hc;
      const float psi = psi0 + Hs;
      const float mid = psi - 0.5f * h;
      float sc;
      if (fabsf(h) <= 1.0f) {
        const float x2 = 0.25f * h * h;
        sc = 1.0f + x2 * (-1.0f / 6.0f + x2 * (1.0f / 120.0f + x2 * (-1.0f / 5040.0f + x2 * (1.0f / 362880.0f))));
      } else {
        sc = sinf(0.5f * h) / (0.5f * h);
      }
      sc *= P.Vdt;
      float sn, cs;
      MPPI_SINCOS(mid, &sn, &cs);
      const float X = gscan<G>(vt ? sc * cs : 0.0f, lig) + Xc;
      const float Y = gscan<G>(vt ? sc * sn : 0.0f, lig) + Yc;
      Hc = gget<G>(Hs, G - 1);
      Xc = gget<G>(X, G - 1);
      Yc = gget<G>(Y, G - 1);
      const float px = X + wxdt * (float)(t + 1), py = Y + wydt * (float)(t + 1);
      // the first pass of the target rule on the chunk's starting segment, for every step at once
      const int seg0 = seg;
      const float rx = px - g.Ax[seg0], ry = py - g.Ay[seg0];
      const float b = rx * g.Dx[seg0] + ry * g.Dy[seg0];
      const float c = rx * rx + ry * ry - P.R2;
      const float se = b + sqrtf(fmaxf(b * b - c, 0.0f));
      const float L0 = g.L[seg0];
      int my_seg = seg;
      float my_s = s;
      const int cnt = min(G, N - c0);
#pragma unroll 4
      for (int j = 0; j < cnt; ++j) {  // the carried target state, step by step
        const float bj = gget<G>(b, j), cj = gget<G>(c, j), sej = gget<G>(se, j);
        const float pxj = gget<G>(px, j), pyj = gget<G>(py, j);
        if (seg == seg0) {
          if (s * (s - 2.0f * bj) + cj < 0.0f) {
            s = fminf(fmaxf(sej, s), L0);
            if (sej > L0 && seg < M - 1) {
              seg += 1;
              s = 0.0f;
              advance_continue(g, M, P.R2, pxj, pyj, seg, s);
            }
          }
        } else {
          advance_target(g, M, P.R2, pxj, pyj, seg, s);
        }
        if (lig == j) { my_seg = seg; my_s = s; }
      }
      // costs and the completion mask
      float q = 0.0f;
      bool done = false;
      if (vt) {
        const float tx = g.Ax[my_seg] + my_s * g.Dx[my_seg], ty = g.Ay[my_seg] + my_s * g.Dy[my_seg];
        q = stage_cost(P, g, px, py, psi, tx, ty, my_seg, v);
        const float ex = px - g.fx, ey = py - g.fy;
        done = my_seg == M - 1 && my_s >= Lend && ex * ex + ey * ey <= P.R2;
      }
      const unsigned bal = (__ballot_sync(0xffffffffu, done) >> gbase) & gmask;
      const int first = bal ? __ffs(bal) - 1 : G;
      if (fin || lig >= first) q = 0.0f;
      fin = fin || bal != 0u;
      qacc += q;
      if (t == N - 1) qlast = q;
    }
    S = gsum<G>(qacc) + P.w_term * gsum<G>(qlast);
    if (P.ctrl_w != 0.0f) S += P.ctrl_w * (0.5f * gsum<G>(suu) + P.nu_c * gsum<G>(sdu2) + gsum<G>(sudu));
    if (!valid) S = MPPI_INF;
    if (valid && lig == 0) Sout[k] = S;
  }

  // ---- block statistics, one value per sample, then P_b[t] from the du tile --------------
  const float mb = block_min(S, red);
  const float e = valid ? __expf(-(S - mb) * P.inv_lambda) : 0.0f;
  float Zb = lig == 0 ? e : 0.0f, Z2b = lig == 0 ? e * e : 0.0f, Sb = (lig == 0 && valid) ? S : 0.0f;
  if (lig == 0) es[grp] = e;
  block_sum3(Zb, Z2b, Sb, red);  // (its barriers publish es and the du tile)
  float* prow = part + (unsigned long long)blockIdx.x * (N + 4);
  for (int t = tid; t < N; t += nthr) {
    float a = 0.0f;
    for (int i = 0; i < SPB; ++i) a += es[i] * dus[i * N + t];
    prow[4 + t] = a;
  }
  if (tid == 0) { prow[0] = mb; prow[1] = Zb; prow[2] = Z2b; prow[3] = Sb; }
  if (last_block(counter, &flag)) combine(P, part, counter, U, res, acc, acc + N + (N & 1), red, final_iter);
}

// The noise that mppi_iter<0/1> draws for iteration inp->it + it_off, as an (N, K) array.
extern "C" __global__ void gen_noise(const Prm* __restrict__ prm, const Inp* __restrict__ inp,
                                     float* __restrict__ out, int it_off) {
  const Prm P = *prm;
  const int k = blockIdx.x * blockDim.x + threadIdx.x;
  if (k >= P.K) return;
  const unsigned it_lo = inp->it_lo + (unsigned)it_off;
  const unsigned it_hi = inp->it_hi + (it_lo < inp->it_lo ? 1u : 0u);
  NoisePhilox nph{(unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, P.sigma};
  for (int t0 = 0; t0 < P.N; t0 += 4) {
    float n[4];
    nph.get4(t0, n);
#pragma unroll
    for (int j = 0; j < 4; ++j)
      if (t0 + j < P.N) out[(unsigned long long)(t0 + j) * P.K + k] = n[j];
  }
}
#endif
"""
CUDA_SOURCE = (CUDA_SOURCE.replace("@PRM_STRUCT@", _PRM_STRUCT).replace("@TCH@", str(TCH))
               .replace("@MAX_BLOCK@", str(MAX_BLOCK)))

_MODULES = {}


def _module(fast_math: bool):
    """Compile (once per process; CuPy caches the binary on disk) the kernel module."""
    import cupy as cp  # noqa: PLC0415

    if fast_math not in _MODULES:
        opts = ("--std=c++17", "--maxrregcount=128") + (("-DMPPI_FAST",) if fast_math else ())
        names = ([f"mppi_iter<{m}>" for m in range(4)] + ["gen_noise"]
                 + [f"mppi_group<{g},{m}>" for g in GROUPS[1:] for m in (0, 2, 3)])
        _MODULES[fast_math] = cp.RawModule(code=CUDA_SOURCE, options=opts, name_expressions=names)
    return _MODULES[fast_math]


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
    keep-out x, y, r^2 (NZ each), final waypoint x, y.
    """
    c, cm, path = m.config, m.cost, m.path
    zones = list(cm.keep_out_zones) if cm.keep_out_penalty else []
    prm = np.zeros(1, PRM_DTYPE)
    p = prm[0]
    seed = int(m.seed) & 0xFFFFFFFFFFFFFFFF
    vals = dict(K=c.samples, N=c.horizon, M=path.n_segments, NZ=len(zones), seed_lo=seed & 0xFFFFFFFF,
                seed_hi=seed >> 32, dt=c.control_dt, dtV=c.control_dt / m.airspeed,
                Vdt=m.airspeed * c.control_dt, R2=m.look_ahead ** 2, a_max=c.a_max, sigma=c.noise_sigma,
                inv_lambda=1.0 / c.lambda_, ctrl_w=c.control_weight, nu_c=0.5 * (1.0 - 1.0 / c.nu),
                w_path=cm.path_distance, w_target=cm.target_distance, w_head=cm.heading_error,
                head_los=int(cm.heading_reference == "los"), head_sq=int(cm.heading_form == "squared"),
                w_purs=cm.pursuit_effort / cm.t_go if cm.pursuit_effort else 0.0,
                purs_scale=cm.pursuit_scale, w_ctrl=cm.control_effort, w_term=cm.terminal_weight,
                ko_pen=cm.keep_out_penalty if zones else 0.0)
    for k, v in vals.items():
        p[k] = v
    z = np.asarray(zones, dtype=np.float64).reshape(-1, 3)
    geo = np.concatenate([path.start[:, 0], path.start[:, 1], path.direction[:, 0], path.direction[:, 1],
                          path.length, path.heading, z[:, 0], z[:, 1], z[:, 2] ** 2,
                          path.waypoints[-1]]).astype(np.float64)
    return prm, geo


class FusedMPPIKernel:
    """The fused CUDA backend of :class:`~mppi_guidance_ros.core.mppi.MPPI` (``backend='kernel'``).

    ``MPPI`` uses it through :meth:`reset`, :meth:`set_path` and :meth:`command`. Run-time
    changes of ``mppi.config`` / ``mppi.cost`` / ``mppi.path`` are picked up at the next call
    (object identity plus the cost's fields are compared, a few microseconds).

    Options (benchmarks): ``group`` lanes per sample, 1 (one thread per sample) to 32 (env
    ``MPPI_CUDA_GROUP``); ``block`` threads per block (env ``MPPI_CUDA_BLOCK``); ``graph`` (replay
    each control step as a CUDA graph); ``zero_copy`` ``results`` | ``none`` | ``all`` (what the
    kernels access in mapped pinned host memory); ``noise`` ``regen`` | ``stored``
    (group 1 only); ``fast_math`` (hardware ``sincos`` in the rollout).
    """

    def __init__(self, mppi, block: int | None = None, graph: bool = True, noise: str = "regen",
                 fast_math: bool = False, group: int | None = None, zero_copy: str = "results"):
        if mppi.device != "cuda":
            raise DeviceError(f"backend 'kernel' needs device 'cuda', got device {mppi.device!r}")
        import cupy as cp  # noqa: PLC0415

        if noise not in NOISE_MODES:
            raise ConfigError(f"noise: unknown value {noise!r} (expected one of {', '.join(NOISE_MODES)})")
        self.cp = cp
        self.mppi = mppi
        self.K, self.N = int(mppi.config.samples), int(mppi.config.horizon)
        env_g = int(os.environ.get("MPPI_CUDA_GROUP", "0") or 0)
        self.group = int(group or env_g or (1 if noise == "stored" else default_group(self.K, self.N)))
        if self.group not in GROUPS:
            raise ConfigError(f"group: must be one of {GROUPS}, got {self.group}")
        if noise == "stored" and self.group != 1:
            raise ConfigError("noise: 'stored' needs group 1 (one thread per sample)")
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
        self.mode = NOISE_MODES.index(noise)
        self.fast_math = bool(fast_math)
        mod = _module(self.fast_math)
        if self.group == 1:
            self._fn = {m: mod.get_function(f"mppi_iter<{m}>") for m in range(4)}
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
        self._gsz = 0
        self._smem = 0
        self._sync_config()
        self._stream.synchronize()

    # -- configuration -----------------------------------------------------------------------
    @staticmethod
    def _signature(m):
        c = m.cost
        return (c.path_distance, c.target_distance, c.heading_error, c.heading_reference, c.heading_form,
                c.pursuit_effort, c.control_effort, c.terminal_weight, c.keep_out_penalty,
                tuple(tuple(z) for z in c.keep_out_zones), c.airspeed, c.look_ahead, c.pursuit_gain,
                m.airspeed, m.look_ahead, m.seed)

    def _sync_config(self):
        m = self.mppi
        if m.config is self._cfg and m.cost is self._cost and m.path is self._path:
            sig = self._signature(m)
            if sig == self._sig:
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
        tail = self.N + (self.N & 1) + (self.block // 32) * 128  # acc | cred of the combine
        if self.group == 1:
            smem = 4 * (gsz + 32 * TCH + tail)
        else:
            smem = 4 * (gsz + self.spb * self.N + self.spb + (self.spb & 1) + tail)
        if smem > 200 * 1024:
            raise ConfigError(f"path/keep-out/horizon too large for the kernel backend "
                              f"({path.n_segments} segments, {geo_zones} zones, horizon {self.N})")
        with self._stream:
            self._prm.set(prm.view(np.uint32))
            self._geo = cp.asarray(geo)
            if self._cfg is not None and c.a_max != self._cfg.a_max:
                cp.clip(self._U, -c.a_max, c.a_max, out=self._U)
        if smem > 48 * 1024:
            for f in self._fn.values():
                f.max_dynamic_shared_size_bytes = smem
        self._stream.synchronize()
        self._gsz, self._smem = gsz, smem
        self._cfg, self._cost, self._path, self._sig = c, m.cost, path, sig
        self._graphs = {}  # the geometry buffer moved: capture again

    # -- launches ----------------------------------------------------------------------------
    def _launch(self, mode, U, noise, Sin, Sout, res, it_off, final, inp=None):
        self._fn[mode]((self.grid,), (self.block,),
                       (self._prm, self._geo, self._inp if inp is None else inp, U, noise, Sin, Sout, self._part,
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
        iters = c.warmup_iterations if getattr(self.mppi, "steps", 1) == 0 else c.iterations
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
        """One control step: ``iterations`` fused MPPI iterations (``warmup_iterations`` on the first
        step after a reset, as ``MPPI.command``), then the warm-start shift."""
        self.launch_step(state, target, wind)
        seq, mn, mean, ess = self.finish_step()
        traj = self.mppi.predict(state, wind, seq)
        return MPPIResult(float(seq[0]), mn, mean, ess, traj, seq, 0.0)

    @property
    def u(self) -> np.ndarray:
        """The nominal (already shifted) control sequence on the device, as float64 NumPy."""
        self._stream.synchronize()
        return self._U.get(stream=self._stream).astype(np.float64)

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
