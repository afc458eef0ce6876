// Fused MPPI iteration: the device side of mppi_guidance_ros/core/mppi_fused.py (CuPy RawModule,
// compiled by NVRTC at first use). The host side, the launch layouts and the math they implement
// are described in that module's docstring and in docs/PERFORMANCE.md ("GPU MPPI").
//
// Also compiles as plain C++ without __CUDACC__ (host emulation of the per-sample rollout, used to
// check the arithmetic without a GPU).
//
// Compile-time constants (the host passes them as -D options; the defaults here are the same):
//   MPPI_TCH        time steps per shared-memory chunk of the in-block reduction (mppi_iter)
//   MPPI_MAX_BLOCK  __launch_bounds__ of both layouts
//   MPPI_LB_THREADS, MPPI_MIN_BLOCKS  __launch_bounds__ of the one-thread-per-sample kernels (default
//                   MPPI_MAX_BLOCK, 1; a register cap for A/B variants: blocks must not exceed LB_THREADS)
//   MPPI_FAST       hardware sincos in the rollout (fast_math)
//   MPPI_ROT        1: the rollout carries the heading as a unit vector, turned by angle addition
//                   each step (no sincos of the heading; LOS angles as atan2 of the heading frame;
//                   the default: 24 % less batched step time on an H100, docs/PERFORMANCE.md);
//                   0: sincos of the arc's mid heading every step (the earlier kernel, for A/B)
//   MPPI_SEGREG     1: the rollout holds the target's segment (start, direction, length) in registers,
//                   reloaded from shared memory on a switch only (default); 0: read every step
//   MPPI_UNROLL4    1: the rollout loop unrolled by the four steps of one noise draw (A/B)
//   MPPI_TERMS      bit mask of the cost terms compiled in (MPPI_T_* below; default: all); a term
//                   outside the mask is never evaluated, whatever its weight
//   MPPI_SAVGOL     1: the single-flight kernels can smooth the plan (mppi.savgol_window; default);
//                   0: compiled out (A/B)
//   MPPI_SAVGOL_MAX the widest filter they take (settings.MAX_SAVGOL_WINDOW)
#ifndef MPPI_ROT
#define MPPI_ROT 1
#endif
#ifndef MPPI_SEGREG
#define MPPI_SEGREG 1
#endif
#ifndef MPPI_UNROLL4
#define MPPI_UNROLL4 0
#endif
#define MPPI_T_PATH 1
#define MPPI_T_TARGET 2
#define MPPI_T_HEAD 4
#define MPPI_T_PURS 8
#define MPPI_T_CTRL 16
#define MPPI_T_PROG 32
#define MPPI_T_KO 64
#define MPPI_T_CTG 128
#define MPPI_T_CORR 256
#define MPPI_T_RATE 512
// The nearest segment's tie rule (core.path.NEAR_TIE_REL / NEAR_TIE_ABS; the host passes its values).
#ifndef MPPI_NEAR_TIE_REL
#define MPPI_NEAR_TIE_REL 1e-4f
#endif
#ifndef MPPI_NEAR_TIE_ABS
#define MPPI_NEAR_TIE_ABS 1e-6f
#endif
// The nearest-leg window's reach behind the target, in look-ahead distances (core.path.LEG_WINDOW; the host passes it).
#ifndef MPPI_LEG_WINDOW
#define MPPI_LEG_WINDOW 2.0f
#endif
#ifndef MPPI_TERMS
#define MPPI_TERMS 1023
#endif
// Standard gravity (core.vehicle.G0): the roll model's a = g tan(phi).
#define MPPI_G0 9.80665f
#define MPPI_HAS(bit) ((MPPI_TERMS & (bit)) != 0)
#ifndef MPPI_TCH
#define MPPI_TCH 32
#endif
#ifndef MPPI_MAX_BLOCK
#define MPPI_MAX_BLOCK 512
#endif
#ifndef MPPI_MIN_BLOCKS
#define MPPI_MIN_BLOCKS 1
#endif
#ifndef MPPI_LB_THREADS
#define MPPI_LB_THREADS MPPI_MAX_BLOCK
#endif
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

// Parameter block: all 4-byte fields, the layout of mppi_fused.PRM_FIELDS (checked on import).
struct Prm {
  int K;
  int N;
  int M;
  int NZ;
  unsigned int seed_lo;
  unsigned int seed_hi;
  float dt;
  float dtV;
  float Vdt;
  float R2;
  float a_max;
  float sigma;
  float inv_lambda;
  float ctrl_w;
  float nu_c;
  float w_path;
  float w_target;
  float w_head;
  int head_los;
  int head_sq;
  float w_purs;
  float purs_scale;
  float w_ctrl;
  float w_term;
  float ko_pen;
  int head_course;
  float w_prog;
  int prog_target;
  float cost_V;
  int n_sat;
  int head_track;  // with head_course: the course against the nearest segment's direction, not seg's
  int hold;        // completion "hold": after the task completes the completing step's cost repeats
  int n_pre;       // saturated prefix pairs after the n_sat full turns (mppi.saturated_columns)
  float w_ctg;     // cost_to_go: w_ctg N max(peak path distance, J(x_N)) (0: off)
  float g_inv;     // its grid (cost_to_go.ValueGrid): 1 / cell [1/m], the cap, heading cells P, x and y cells;
  float g_cap;     //   g_nx = 0: no grid yet, J = 0 (the peak alone, cost_to_go.PEAK_ONLY)
  int g_P;
  int g_nx;
  int g_ny;
  float a_plan;    // the plan's bound (MPPIConfig.a_plan): samples clip to it, the kinematics to a_max
  int g_sub;       // cost_to_go.peak_substeps: the peak at this many points of every step's chord (mppi.rollout_peak)
  float w_corr;    // corridor: w_corr max(0, d - corr_d0)^2, d the path distance (0: off)
  float corr_d0;
  float w_rate;    // command_rate: w_rate (a_t - a_(t-1))^2 per step, a_(-1) = Inp.u_prev (0: off)
  int roll;        // the rollouts' vehicle (MPPIConfig.rollout_vehicle): 1 flies the command through the roll
  float roll_k;    //   model from Inp.phi0: the lag's factor over a step 1 - exp(-dt / tau) (1: no lag),
  float roll_rate; //   the bank change one step may make [rad] (inf: none) and the bank limit [rad] (inf: none)
  float roll_max;
  float nz_c;      // smoothed sampling (MPPIConfig.noise_correlation): the Philox noise e_t = nz_c e_(t-1) + nz_b n_t
  float nz_b;      //   (0: white noise)
};


struct Inp {
  double x0, y0;
  float psi0, s0, wx, wy;
  int seg0;
  unsigned it_lo, it_hi;
  float phi0;    // the bank angle flown now, atan(a0 / g) (the roll model's start)
  float u_prev;  // the command given last (the command_rate term's a_(-1))
  unsigned pad;
};

#define TCH MPPI_TCH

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

// The noise of sample k if it is one of the deterministic samples (mppi.saturated_columns), else 0: the
// P.n_sat full turns (+2 a_plan for sample 0, -2 a_plan for sample 1: the constant full turns after the
// clip), then P.n_pre pairs of prefixes (+2 a_plan for the even one, -2 a_plan for the odd one).
HD float saturated_noise(const Prm& P, int k) {
  if (k < P.n_sat) return (k == 0 ? 2.0f : -2.0f) * P.a_plan;
  const int i = k - P.n_sat;
  return i < 2 * P.n_pre ? ((i & 1) ? -2.0f : 2.0f) * P.a_plan : 0.0f;
}
// For how many steps sample k holds saturated_noise (then its noise is 0: the nominal): N for the full
// turns, j N / (n_pre + 1) for the prefix pair j = 1 .. n_pre (mppi.saturated_prefix_length), else 0.
HD int saturated_steps(const Prm& P, int k) {
  if (k < P.n_sat) return P.N;
  const int i = k - P.n_sat;
  return i < 2 * P.n_pre ? (((i >> 1) + 1) * P.N) / (P.n_pre + 1) : 0;
}

// Noise of sample k, time steps t0..t0+3 (t0 % 4 == 0), already scaled by sigma (or `fixed`, the
// saturated samples' constant, where that is not 0, for the first `fixed_n` steps and 0 after them).
struct NoisePhilox {
  unsigned k, it_lo, it_hi, key0, key1;
  float sigma, fixed;
  int fixed_n;
  HD void get4(int t0, float n[4]) const {
    if (fixed != 0.0f) {
#pragma unroll
      for (int j = 0; j < 4; ++j) n[j] = t0 + j < fixed_n ? fixed : 0.0f;
      return;
    }
    unsigned o0, o1, o2, o3;
    philox4x32_10((unsigned)(t0 >> 2), k, it_lo, it_hi, key0, key1, o0, o1, o2, o3);
    float z0, z1, z2, z3;
    box_muller(o0, o1, z0, z1);
    box_muller(o2, o3, z2, z3);
    n[0] = sigma * z0; n[1] = sigma * z1; n[2] = sigma * z2; n[3] = sigma * z3;
  }
  // Whether the consumer filters these values into the smoothed noise (P.nz_c): the Gaussian draws, not the
  // saturated samples' constants (the jit and the array path set those after the filter).
  HD bool filtered() const { return fixed == 0.0f; }
};

// Smoothed sampling (array_engine.correlate): the noise value of step t from the draw nt, the previous step's
// value e (updated): e_0 = n_0, e_t = nz_c e_(t-1) + nz_b n_t.
HD float correlated(const Prm& P, int t, float nt, float& e) {
  e = t == 0 ? nt : P.nz_c * e + P.nz_b * nt;
  return e;
}

// The N noise values of sample nph.k as the rollout uses them (smoothed with P.nz_c), into out[t * stride].
HD void sample_noise(const Prm& P, const NoisePhilox& nph, float* out, unsigned long long stride) {
  const bool smooth = P.nz_c != 0.0f && nph.filtered();
  float ez = 0.0f;
  for (int t0 = 0; t0 < P.N; t0 += 4) {
    float n[4];
    nph.get4(t0, n);
    for (int j = 0; j < 4 && t0 + j < P.N; ++j)
      out[(unsigned long long)(t0 + j) * stride] = smooth ? correlated(P, t0 + j, n[j], ez) : n[j];
  }
}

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
  HD bool filtered() const { return false; }  // (passed in as it is drawn)
};

// The 64-bit iteration counter (lo, hi) of the noise stream for iteration it_off of this call.
HD void iteration_key(const Inp& I, int it_off, unsigned& lo, unsigned& hi) {
  lo = I.it_lo + (unsigned)it_off;
  hi = I.it_hi + (lo < I.it_lo ? 1u : 0u);
}

HD float wrap_angle(float a) {
  return a - 6.28318530717958648f * floorf((a + 3.14159265358979324f) * 0.159154943091895336f);
}

// Geometry in shared memory, relative to the UAV's start position:
// Ax[M] Ay[M] Dx[M] Dy[M] L[M] H[M] Zx[NZ] Zy[NZ] Zr2[NZ] fx fy gx gy  (gx, gy: the cost-to-go grid's origin)
struct Geo {
  const float *Ax, *Ay, *Dx, *Dy, *L, *H, *Zx, *Zy, *Zr2;
  float fx, fy, gx, gy;
  HD void bind(const float* g, int M, int NZ) {
    Ax = g; Ay = g + M; Dx = g + 2 * M; Dy = g + 3 * M; L = g + 4 * M; H = g + 5 * M;
    Zx = g + 6 * M; Zy = Zx + NZ; Zr2 = Zy + NZ;
    fx = Zr2[NZ]; fy = Zr2[NZ + 1]; gx = Zr2[NZ + 2]; gy = Zr2[NZ + 3];
  }
};

// The cost-to-go grid J (g_P heading planes of g_nx x g_ny, float32) at (x, y, psi), positions relative
// to the start like the geometry: bilinear in x, y, linear in psi, g_cap outside the grid
// (cost_to_go.ValueGrid.lookup).
HD float value_at(const Prm& P, const Geo& g, const float* __restrict__ vg, float x, float y, float psi) {
  const int nx = P.g_nx, ny = P.g_ny, NP = P.g_P;
  float fi = (x - g.gx) * P.g_inv, fj = (y - g.gy) * P.g_inv;
  if (!(fi >= 0.0f && fi <= (float)(nx - 1) && fj >= 0.0f && fj <= (float)(ny - 1))) return P.g_cap;
  fi = fminf(fi, (float)(nx - 1) - 1e-4f);
  fj = fminf(fj, (float)(ny - 1) - 1e-4f);
  const int i = (int)fi, j = (int)fj;
  const float a = fi - (float)i, b = fj - (float)j;
  float fk = (psi - 6.28318530717958648f * floorf(psi * 0.159154943091895336f)) * ((float)NP * 0.159154943091895336f);
  int k0 = (int)floorf(fk);
  const float c = fk - (float)k0;
  k0 = ((k0 % NP) + NP) % NP;
  const int k1 = (k0 + 1) % NP;
  const int base = i * ny + j;
  const float* p0 = vg + (size_t)k0 * nx * ny + base;
  const float* p1 = vg + (size_t)k1 * nx * ny + base;
  const float v0 = (1.0f - a) * (1.0f - b) * p0[0] + a * (1.0f - b) * p0[ny] + (1.0f - a) * b * p0[1] + a * b * p0[ny + 1];
  const float v1 = (1.0f - a) * (1.0f - b) * p1[0] + a * (1.0f - b) * p1[ny] + (1.0f - a) * b * p1[1] + a * b * p1[ny + 1];
  return (1.0f - c) * v0 + c * v1;
}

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
  const float disc = b * b - c;
  const float root = sqrtf(fmaxf(disc, 0.0f));
  const float s_exit = b + root;
  const float L = g.L[seg];
  if (!(disc > 0.0f && s_exit > s && b - root <= L)) return;  // the circle misses the segment ahead: the target waits
  s = fminf(fmaxf(s_exit, s), L);
  if (!(s_exit > L && seg < M - 1)) return;
  seg += 1;
  s = 0.0f;
  advance_continue(g, M, R2, px, py, seg, s);
}

// The target's current segment in registers (the rollout's MPPI_SEGREG form of advance_target):
// the same arithmetic on the same values, without the shared-memory reads of every step.
struct SegReg {
  float ax, ay, dx, dy, L;
  HD void load(const Geo& g, int seg) { ax = g.Ax[seg]; ay = g.Ay[seg]; dx = g.Dx[seg]; dy = g.Dy[seg]; L = g.L[seg]; }
};
HD void advance_target_reg(const Geo& g, int M, float R2, float px, float py, int& seg, float& s, SegReg& c) {
  const float rx = px - c.ax, ry = py - c.ay;
  const float b = rx * c.dx + ry * c.dy;
  const float cc = rx * rx + ry * ry - R2;
  const float disc = b * b - cc;
  const float root = sqrtf(fmaxf(disc, 0.0f));
  const float s_exit = b + root;
  if (!(disc > 0.0f && s_exit > s && b - root <= c.L)) return;  // the circle misses the segment ahead: the target waits
  s = fminf(fmaxf(s_exit, s), c.L);
  if (!(s_exit > c.L && seg < M - 1)) return;
  seg += 1;
  s = 0.0f;
  advance_continue(g, M, R2, px, py, seg, s);
  c.load(g, seg);
}

// The first segment of the nearest-leg window of the target (seg, s) (core.path.window_start): seg walked
// back while the path from the segment's start to the target is shorter than `back`.
HD int window_lo(const Geo& g, float back, int seg, float s) {
  float rem = s;
  while (seg > 0 && rem < back) {
    seg -= 1;
    rem += g.L[seg];
  }
  return seg;
}

// The path distance at (px, py) to segments lo..hi (core.path.nearest_segment with the nearest-leg window).
HD float path_distance(const Geo& g, float px, float py, int lo, int hi) {
  float best = MPPI_INF;
  for (int j = lo; j <= hi; ++j) {
    const float rx = px - g.Ax[j], ry = py - g.Ay[j];
    const float sp = fminf(fmaxf(rx * g.Dx[j] + ry * g.Dy[j], 0.0f), g.L[j]);
    const float ex = rx - sp * g.Dx[j], ey = ry - sp * g.Dy[j];
    best = fminf(best, ex * ex + ey * ey);
  }
  return sqrtf(best);
}

// The cost_to_go term's peak between two states: the largest path distance at the chord's inner points
// f = 1/n .. (n-1)/n from (qx, qy) to (px, py), n = P.g_sub (mppi.rollout_peak; 0 where n <= 1). Only where
// the nearest segment changes along it (qseg != pseg): with one segment nearest at both ends the distance to
// it is convex along the chord, so nothing between the ends is above them (the jit's rule too).
// The inner points measure against the window lo..hi of the step's end (as its state does).
HD float chord_peak(const Prm& P, const Geo& g, float qx, float qy, int qseg, float px, float py, int pseg, int lo,
                    int hi) {
  float pk = 0.0f;
  if (qseg == pseg) return pk;
  for (int i = 1; i < P.g_sub; ++i) {
    const float f = (float)i / (float)P.g_sub;
    pk = fmaxf(pk, path_distance(g, qx + f * (px - qx), qy + f * (py - qy), lo, hi));
  }
  return pk;
}

// Stage cost q (CostModel.stage) at (px, py, psi) with the target (tx, ty) on segment seg, the nearest-leg
// window lo..seg, and the wind estimate (wx, wy) held over the horizon (course-referenced heading error, progress).
// ROT: (cpsi, spsi) is the heading's unit vector (cos psi, sin psi), and the line-of-sight angle
// relative to the heading, wrap(los - psi), is atan2 of the target offset in the heading frame --
// one atan2 and no wrap. (It differs from atan2(dy, dx) - psi only where the offset is exactly
// zero, where the line of sight is undefined: there it is 0 instead of wrap(-psi).)
template <bool ROT>
HD float stage_cost(const Prm& P, const Geo& g, float px, float py, float psi, float cpsi, float spsi, float tx,
                    float ty, int seg, int lo, float v, float wx, float wy, float* dpath = 0, int* dseg = 0) {
  float q = 0.0f;
  const bool track = MPPI_HAS(MPPI_T_HEAD) && P.w_head != 0.0f && P.head_track;
  int near = 0;  // the nearest segment (the later on a tie: core.path.nearest_segment, NEAR_TIE_*)
  const bool corr = MPPI_HAS(MPPI_T_CORR) && P.w_corr != 0.0f;
  if ((MPPI_HAS(MPPI_T_PATH) && P.w_path != 0.0f) || corr || track || dpath) {
    float best = MPPI_INF;
    near = lo;
    for (int j = lo; j <= seg; ++j) {
      const float rx = px - g.Ax[j], ry = py - g.Ay[j];
      const float sp = fminf(fmaxf(rx * g.Dx[j] + ry * g.Dy[j], 0.0f), g.L[j]);
      const float ex = rx - sp * g.Dx[j], ey = ry - sp * g.Dy[j];
      const float d2 = ex * ex + ey * ey;
      if (track && d2 <= best * (1.0f + MPPI_NEAR_TIE_REL) + MPPI_NEAR_TIE_ABS) near = j;
      if (dseg && d2 < best) *dseg = j;  // the nearest segment, the lowest on a tie (the peak's chords)
      best = fminf(best, d2);
    }
    if (MPPI_HAS(MPPI_T_PATH) && P.w_path != 0.0f) q += P.w_path * sqrtf(best);
    if (corr) {  // the corridor wall (CostModel.stage: corridor)
      const float e = fmaxf(sqrtf(best) - P.corr_d0, 0.0f);
      q += P.w_corr * e * e;
    }
    if (dpath) *dpath = sqrtf(best);  // the path distance (the cost_to_go term's peak)
  }
  const float dx = tx - px, dy = ty - py;
  if (MPPI_HAS(MPPI_T_TARGET) && P.w_target != 0.0f) q += P.w_target * sqrtf(dx * dx + dy * dy);
  float vgx = 0.0f, vgy = 0.0f;  // ground velocity (eqs. 1-2) for the course and the progress term
  if ((MPPI_HAS(MPPI_T_HEAD) && P.w_head != 0.0f && P.head_course) || (MPPI_HAS(MPPI_T_PROG) && P.w_prog != 0.0f)) {
    vgx = P.cost_V * (ROT ? cpsi : cosf(psi)) + wx;
    vgy = P.cost_V * (ROT ? spsi : sinf(psi)) + wy;
  }
  if ((MPPI_HAS(MPPI_T_HEAD) && P.w_head != 0.0f) || (MPPI_HAS(MPPI_T_PURS) && P.w_purs != 0.0f)) {
    // ROT: rel = wrap(los - psi) directly; else the line-of-sight angle los itself
    const float los = ROT ? atan2f(dy * cpsi - dx * spsi, dx * cpsi + dy * spsi) : atan2f(dy, dx);
    if (MPPI_HAS(MPPI_T_HEAD) && P.w_head != 0.0f) {
      float err;
      if (P.head_course) err = wrap_angle(atan2f(vgy, vgx) - g.H[track ? near : seg]);
      else if (ROT && P.head_los) err = -los;
      else err = wrap_angle(psi - (P.head_los ? los : g.H[seg]));
      q += P.w_head * (P.head_sq ? err * err : fabsf(err));
    }
    if (MPPI_HAS(MPPI_T_PURS) && P.w_purs != 0.0f) {
      const float u = P.purs_scale * (ROT ? los : wrap_angle(los - psi));
      q += P.w_purs * u * u;
    }
  }
  if (MPPI_HAS(MPPI_T_CTRL) && P.w_ctrl != 0.0f) q += P.w_ctrl * v * v;
  if (MPPI_HAS(MPPI_T_PROG) && P.w_prog != 0.0f) {
    float along;
    if (P.prog_target) {
      along = (vgx * dx + vgy * dy) / fmaxf(sqrtf(dx * dx + dy * dy), 1e-9f);
    } else {
      along = vgx * g.Dx[seg] + vgy * g.Dy[seg];
    }
    q += P.w_prog * fmaxf(1.0f - along / P.cost_V, 0.0f);
  }
  if (MPPI_HAS(MPPI_T_KO) && P.ko_pen != 0.0f) {
    for (int z = 0; z < P.NZ; ++z) {
      const float ex = px - g.Zx[z], ey = py - g.Zy[z];
      if (ex * ex + ey * ey < g.Zr2[z]) q += P.ko_pen;
    }
  }
  return q;
}

// The N-step rollout of one sample: modified cost S (eqs. 7-8 with the completion mask).
// If `store` is non-null the (scaled) noise is written to store[t * K + k]; if `dus` is non-null
// the effective perturbation du = clip(u + noise) - u is written to dus[t * ld] (shared memory:
// the update pass then reads it instead of regenerating the noise).
// cost_to_go (vg: the grid, read where P.g_nx > 0): w_ctg N max(the path distance's peak up to the completing
// step, J(x_N) where the rollout has not completed).
// P.roll: the command flies through the roll model from the bank angle phi0 (vehicle.RollDynamics.achieved;
// the costs price the command); P.w_rate: the command-rate term from the command given last u_prev;
// P.nz_c: the noise drawn here (ns.filtered()) is smoothed along time before it is used or stored.
template <class NS>
HD float rollout_sample(const Prm& P, const Geo& g, const float* U, float psi0, float wx, float wy,
                        int seg, float s, const NS& ns, float* store, int k, float* dus = 0, int ld = 0,
                        const float* __restrict__ vg = 0, float phi0 = 0.0f, float u_prev = 0.0f) {
  const int N = P.N, M = P.M;
  const bool ctg = MPPI_HAS(MPPI_T_CTG) && P.w_ctg != 0.0f;
  float pk = 0.0f, psiN = psi0, pxN = 0.0f, pyN = 0.0f;
  float qx = 0.0f, qy = 0.0f;  // the previous state (relative to the start): the chord of the peak's substeps
  int qseg = -1;               // its nearest segment (-1: the start's, not computed)
  const float Lend = g.L[M - 1];
  const float back = MPPI_LEG_WINDOW * sqrtf(P.R2);  // the nearest-leg window's reach behind the target [m]
  const float wxdt = wx * P.dt, wydt = wy * P.dt;
  float X = 0.0f, Y = 0.0f, Hs = 0.0f, S = 0.0f, qlast = 0.0f, sdu2 = 0.0f, sudu = 0.0f, suu = 0.0f;
  float qh = 0.0f;  // the completing step's cost (completion "hold")
  bool fin = false;
  float n[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  float ch = 1.0f, sh = 0.0f;  // MPPI_ROT: the heading's unit vector (cos psi, sin psi)
  if (MPPI_ROT) MPPI_SINCOS(psi0, &sh, &ch);
  SegReg sr;
  if (MPPI_SEGREG) sr.load(g, seg);
  const bool smooth = P.nz_c != 0.0f && ns.filtered();
  float ez = 0.0f;                     // the smoothed noise's previous value
  float phi = phi0, vprev = u_prev;    // the bank angle flown; the previous step's command
  // One time step t with its noise draw nraw (the body of both loop forms below).
  auto step = [&](const int t, const float nraw) {
    const float nt = smooth ? correlated(P, t, nraw, ez) : nraw;
    if (store) store[(unsigned long long)t * P.K + k] = nt;
    const float ut = U[t];
    const float vp = fminf(fmaxf(ut + nt, -P.a_plan), P.a_plan);
    const float du = vp - ut;
    const float v = fminf(fmaxf(vp, -P.a_max), P.a_max);
    if (dus) dus[t * ld] = du;
    sdu2 += du * du;
    sudu += ut * du;
    suu += ut * ut;
    float vf = v;  // the acceleration flown
    if (P.roll) {  // the roll model (vehicle.RollDynamics.achieved, the bank carried as the jit does)
      const float d = (fminf(fmaxf(atan2f(v, MPPI_G0), -P.roll_max), P.roll_max) - phi) * P.roll_k;
      phi += fminf(fmaxf(d, -P.roll_rate), P.roll_rate);
      vf = MPPI_G0 * tanf(phi);
    }
    // exact arc (dynamics.rollout): chord V dt sinc(h/2) along the mid heading psi - h/2
    const float h = vf * P.dtV;
    Hs += h;
    const float psi = psi0 + Hs;
    float sc, sn, cs;
    if (MPPI_ROT) {
      // turn the heading by h/2 to the chord, then by h/2 again: sin and cos of the half angle
      // from their Taylor series (|h| <= 1: the terms left out are below float32 rounding)
      const float x = 0.5f * h;
      float cx;
      if (fabsf(h) <= 1.0f) {
        const float x2 = x * x;
        sc = 1.0f + x2 * (-1.0f / 6.0f + x2 * (1.0f / 120.0f + x2 * (-1.0f / 5040.0f + x2 * (1.0f / 362880.0f))));
        cx = 1.0f + x2 * (-0.5f + x2 * (1.0f / 24.0f + x2 * (-1.0f / 720.0f + x2 * (1.0f / 40320.0f))));
      } else {
        float sx;
        sincosf(x, &sx, &cx);
        sc = sx / x;
      }
      const float sx = x * sc;
      cs = ch * cx - sh * sx;
      sn = sh * cx + ch * sx;
      ch = cs * cx - sn * sx;
      sh = sn * cx + cs * sx;
    } else {
      const float mid = psi - 0.5f * h;
      if (fabsf(h) <= 1.0f) {
        const float x2 = 0.25f * h * h;
        sc = 1.0f + x2 * (-1.0f / 6.0f + x2 * (1.0f / 120.0f + x2 * (-1.0f / 5040.0f + x2 * (1.0f / 362880.0f))));
      } else {
        sc = sinf(0.5f * h) / (0.5f * h);
      }
      MPPI_SINCOS(mid, &sn, &cs);
    }
    sc *= P.Vdt;
    X += sc * cs;
    Y += sc * sn;
    if (!fin) {
      const float px = X + wxdt * (float)(t + 1), py = Y + wydt * (float)(t + 1);
      float tx, ty;
      if (MPPI_SEGREG) {
        advance_target_reg(g, M, P.R2, px, py, seg, s, sr);
        tx = sr.ax + s * sr.dx;
        ty = sr.ay + s * sr.dy;
      } else {
        advance_target(g, M, P.R2, px, py, seg, s);
        tx = g.Ax[seg] + s * g.Dx[seg];
        ty = g.Ay[seg] + s * g.Dy[seg];
      }
      float dp = 0.0f;
      int ps = 0;  // the nearest segment (the peak's chords)
      const int lo = window_lo(g, back, seg, s);
      float q = stage_cost<MPPI_ROT != 0>(P, g, px, py, psi, ch, sh, tx, ty, seg, lo, v, wx, wy, ctg ? &dp : 0,
                                          ctg ? &ps : 0);
      if (MPPI_HAS(MPPI_T_RATE) && P.w_rate != 0.0f) {  // the command rate (CostModel.stage: command_rate)
        const float dv = v - vprev;
        q += P.w_rate * dv * dv;
      }
      if (ctg) {
        pk = fmaxf(pk, dp);
        if (P.g_sub > 1) {
          pk = fmaxf(pk, chord_peak(P, g, qx, qy, qseg, px, py, ps, lo, seg));
          qseg = ps;
        }
        qx = px;
        qy = py;
      }
      const float ex = px - g.fx, ey = py - g.fy;
      if (seg == M - 1 && s >= Lend && ex * ex + ey * ey <= P.R2) {  // task complete: costs stop
        fin = true;                                                    // (or hold this step's)
        if (!P.hold) q = 0.0f;
        qh = q;
      }
      S += q;
      if (t == N - 1) { qlast = q; pxN = px; pyN = py; psiN = psi; }
    } else if (P.hold) {
      S += qh;
      if (t == N - 1) qlast = qh;
    }
    vprev = v;
  };
#if MPPI_UNROLL4
  // four steps per noise draw, unrolled: the noise stays in registers by position
#pragma unroll 1
  for (int t0 = 0; t0 < N; t0 += 4) {
    ns.get4(t0, n);
#pragma unroll
    for (int j = 0; j < 4; ++j)
      if (t0 + j < N) step(t0 + j, n[j]);
  }
#else
#pragma unroll 1
  for (int t = 0; t < N; ++t) {
    if ((t & 3) == 0) ns.get4(t, n);
    const float nt = n[0];  // a 4-deep shift register keeps the noise in registers without unrolling
    n[0] = n[1]; n[1] = n[2]; n[2] = n[3];
    step(t, nt);
  }
#endif
  S += P.w_term * qlast;
  if (P.ctrl_w != 0.0f) S += P.ctrl_w * (0.5f * suu + P.nu_c * sdu2 + sudu);
  if (ctg) {
    if (!fin && P.g_nx > 0) pk = fmaxf(pk, value_at(P, g, vg, pxN, pyN, psiN));
    S += P.w_ctg * (float)N * pk;
  }
  return S;
}

// ---- the plan's Savitzky-Golay filter (core/smoothing.py, PlanSmoother) in the single-flight kernels ----
// With mppi.savgol_window W = 2 h + 1 the last block of a control step's final iteration replaces the updated
// plan u by its smoothing, out[i] = sum_j w[j] x[i + j] with x = the last h commands given (oldest first) | u |
// u[N - 1] held, and the warm start by its shift; the host then uploads nothing. The weights and the history live
// in one small device buffer `sg` the host writes when the filter (or the flight) starts again (mppi_fused.py):
//   w[0 .. W) | hist[0 .. h) | fresh | the update before the filter (N floats; tests read it)
// The command given last is Inp.u_prev (MPPI.last_command, what PlanSmoother.given received after the previous
// step): a step moves the history on by it before it filters, except where `fresh` (the history was just zeroed:
// the host's filter starts with no command given). W <= MPPI_SAVGOL_MAX (settings.MAX_SAVGOL_WINDOW, the host
// passes it); MPPI_SAVGOL 0 compiles the filter out (A/B: the kernels as they were without it).
#ifndef MPPI_SAVGOL
#define MPPI_SAVGOL 1
#endif
#ifndef MPPI_SAVGOL_MAX
#define MPPI_SAVGOL_MAX 51
#endif
static_assert(MPPI_SAVGOL_MAX + MPPI_SAVGOL_MAX / 2 <= 128, "the filter's weights and history must fit combine's cred");
// Where the update before the filter starts in sg.
HD int savgol_raw_offset(int W) { return W + W / 2 + 1; }
// Element j of the history the step filters with: the stored one (oldest first) moved on by u_prev unless fresh.
HD float savgol_history(const float* old, int h, int j, float u_prev, bool fresh) {
  return fresh ? old[j] : (j + 1 < h ? old[j + 1] : u_prev);
}
// The filter's value at plan element i (0 <= i < N): weights w (W), history hist (W / 2), plan u (N).
HD float savgol_at(const float* w, int W, const float* hist, const float* u, int N, int i) {
  const int h = W >> 1;
  float a = 0.0f;
  for (int j = 0; j < W; ++j) {
    const int p = i + j - h;
    a = fmaf(w[j], p < 0 ? hist[p + h] : u[p < N ? p : N - 1], a);
  }
  return a;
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
    smem[6 * M + 3 * NZ + 2] = (float)(geo[6 * M + 3 * NZ + 2] - x0);
    smem[6 * M + 3 * NZ + 3] = (float)(geo[6 * M + 3 * NZ + 3] - y0);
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
// the diagnostics (diag[0..3), by default res[N..N+3)) and the nominal sequence U (shifted if final_iter).
// part rows: [min_b, Z_b, Z2_b, sumS_b, P_b[0..N)].  acc: N floats, cred: nwarp * 128 floats of
// shared memory.
__device__ void combine(const Prm& P, float* part, unsigned* counter, float* U, float* __restrict__ res,
                        float* acc, float* cred, float* red, int final_iter, float* diag = 0) {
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
    float* d = diag ? diag : res + N;
    d[0] = m;
    d[1] = Ss / (float)P.K;
    d[2] = Z * Z / Z2;
    *counter = 0u;
  }
}

// The single-flight kernels' last block (mppi_iter, mppi_group): combine, and in the final iteration of a control
// step with the plan's filter on (sgw = W > 0) the filter after it. combine then writes the update into sg's raw
// row (device memory) instead of res and the diagnostics into res; res gets the smoothed plan, U the smoothed
// plan's shift (the warm start), sg the history moved on. Off (sgw = 0, or not the final iteration): combine,
// nothing else. Each thread's first weight and history values are read before combine (their loads overlap it;
// only this block writes sg, after combine).
__device__ void combine_step(const Prm& P, float* part, unsigned* counter, float* U, float* __restrict__ res,
                             float* acc, float* cred, float* red, int final_iter, float* sg, int sgw, float u_prev) {
  const bool filter = MPPI_SAVGOL && sgw > 0 && final_iter;
  const int W = sgw, h = W >> 1, N = P.N, tid = threadIdx.x, nthr = blockDim.x;
  float w0 = 0.0f, h0 = 0.0f, h1 = 0.0f, fr = 0.0f;
  if (filter) {
    fr = sg[W + h];
    if (tid < W) w0 = sg[tid];
    if (tid < h) h0 = sg[W + tid];
    if (tid + 1 < h) h1 = sg[W + tid + 1];
  }
  float* raw = sg + savgol_raw_offset(sgw);
  combine(P, part, counter, U, filter ? raw : res, acc, cred, red, final_iter, res + N);
  if (!filter) return;
  float* ws = cred;       // (cred: nwarp * 128 >= W + h floats, free after combine)
  float* hs = cred + W;
  const bool fresh = fr != 0.0f;
  for (int j = tid; j < W; j += nthr) ws[j] = j == tid ? w0 : sg[j];
  for (int j = tid; j < h; j += nthr)
    hs[j] = j == tid ? (fresh ? h0 : (j + 1 < h ? h1 : u_prev)) : savgol_history(sg + W, h, j, u_prev, fresh);
  __syncthreads();   // (also orders combine's writes of U before the ones below)
  for (int j = tid; j < h; j += nthr) sg[W + j] = hs[j];
  for (int t = tid; t < N; t += nthr) {
    const float v = savgol_at(ws, W, hs, acc, N, t);
    res[t] = v;
    if (t > 0) U[t - 1] = v;  // warm start: drop the first, repeat the last
    if (t == N - 1) U[t] = v;
  }
  if (tid == 0) sg[W + h] = 0.0f;
}

// ---- pass 2 of the one-thread-per-sample kernels (mppi_iter, mppi_batched) -------------------
// The block's row P_b[t] = sum_k e_k du_k[t] into prow[4 .. 4 + N), one copy for both kernels.
// Regenerated: the noise is drawn again (ns: NoisePhilox or NoiseArray), du = clip(u + n) - u,
// a warp sum per time step, chunks of TCH steps summed over the warps in wred (32 * TCH floats).
template <class NS>
__device__ __forceinline__ void update_row_regen(const Prm& P, const float* U, const NS& ns, float e, float* wred,
                                                 float* prow) {
  const int tid = threadIdx.x, nthr = blockDim.x, N = P.N;
  const int lane = tid & 31, warp = tid >> 5, nwarp = nthr >> 5;
  const bool smooth = P.nz_c != 0.0f && ns.filtered();
  float ez = 0.0f;  // the smoothed noise's previous value (rollout_sample's filter, drawn again)
  for (int t0 = 0; t0 < N; t0 += 4) {
    float n[4];
    ns.get4(t0, n);
#pragma unroll
    for (int j = 0; j < 4; ++j) {
      const int t = t0 + j;
      if (t < N) {
        const float ut = U[t];
        const float nt = smooth ? correlated(P, t, n[j], ez) : n[j];
        const float vp = fminf(fmaxf(ut + nt, -P.a_plan), P.a_plan);
        const float val = warp_sum(e * (vp - ut));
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
}

// Kept: the rollout wrote du to dus[t * ld + tid] (ld = blockDim.x + 1: conflict-free both ways),
// es[tid] = e_tid, both published by the caller's barrier. A matrix-vector product over the block:
// thread (t, part) sums e_i du_i[t] over its part of the samples (nthr / N parts), then the parts
// are added (scratch: nthr floats). No noise drawn again, no shuffles.
__device__ __forceinline__ void update_row_kept(const float* dus, int ld, const float* es, float* scratch, int N,
                                                float* prow) {
  const int tid = threadIdx.x, nthr = blockDim.x;
  const int np = max(1, nthr / N);
  const int chunk = (nthr + np - 1) / np;
  for (int w = tid; w < np * N; w += nthr) {
    const int t = w % N, p = w / N;
    const int i0 = p * chunk, i1 = min(nthr, i0 + chunk);
    const float* row = dus + t * ld;
    float a = 0.0f;
#pragma unroll 4
    for (int i = i0; i < i1; ++i) a = fmaf(es[i], row[i], a);
    if (np == 1) prow[4 + t] = a; else scratch[w] = a;
  }
  if (np > 1) {
    __syncthreads();
    for (int t = tid; t < N; t += nthr) {
      float a = 0.0f;
      for (int p = 0; p < np; ++p) a += scratch[p * N + t];
      prow[4 + t] = a;
    }
  }
}

// ---- the prologue both layouts share ---------------------------------------------------------
// Parameters and per-call inputs into shared memory, read once per block (the inputs may live in
// mapped host memory), then the geometry relative to the start position into the dynamic shared
// memory. Written once, as a macro rather than a device function: as a __forceinline__ function
// (with a shared epilogue) it compiled to different code that measured 1.0-1.2 % slower per step in
// the one-thread-per-sample layout at K >= 65536 on an H200 (no change in the G-lane layout). As a
// macro, mppi_iter compiles to the very PTX of the two hand-written copies it replaced (nvcc 13.0,
// sm_90); mppi_group's differs only in where four integer ops of SPB are scheduled.
// Declares smem, P, red, flag, I, inp, tid, nthr, K, N, M, NZ; the caller binds the Geo after its
// own __syncthreads().
#define MPPI_BLOCK_PROLOGUE()                                                    \
  extern __shared__ float smem[];                                                \
  __shared__ Prm P;                                                              \
  __shared__ float red[96];                                                      \
  __shared__ int flag;                                                           \
  __shared__ Inp I;                                                              \
  const Inp* inp = &I;                                                           \
  const int tid = threadIdx.x, nthr = blockDim.x;                                \
  if (tid == 0) { P = *prm; I = *inp_g; }                                        \
  __syncthreads();                                                               \
  const int K = P.K, N = P.N, M = P.M, NZ = P.NZ;                                \
  load_geometry(P, geo, inp, smem)

// ---- one thread per sample ------------------------------------------------------------------
// MODE 0: Philox noise, regenerated for the update pass.  MODE 1: Philox noise, stored in
// `noise` by the rollout pass and read back.  MODE 2: noise read from `noise` (tests).
// MODE 3: costs read from `Sin`, noise from `noise` (tests: the update alone).
// MODE 4: Philox noise, du kept in shared memory by the rollout for the update pass.
// Dynamic shared memory: geometry (gsz floats) | 32 * TCH | N (+ pad) | nwarp * 128 floats;
// MODE 4: geometry | du ((nthr + 1) * N) | e (nthr) | scratch (nthr) | N (+ pad) | nwarp * 128.
template <int MODE>
__global__ void __launch_bounds__(MPPI_LB_THREADS, MPPI_MIN_BLOCKS) mppi_iter(
    const Prm* __restrict__ prm, const double* __restrict__ geo, const float* __restrict__ vg,
    const Inp* __restrict__ inp_g, float* U, float* noise, const float* __restrict__ Sin, float* __restrict__ Sout,
    float* part, unsigned* counter, float* __restrict__ res, int gsz, int it_off, int final_iter, float* sg,
    int sgw) {
  MPPI_BLOCK_PROLOGUE();
  const int ld = nthr + 1;
  float* wred = smem + gsz;                                    // regenerated: 32 * TCH floats
  float* dus = smem + gsz;                                     // MODE 4: ld * N floats
  float* es = dus + ld * N;                                    // MODE 4: nthr | nthr floats
  float* acc = MODE == 4 ? es + 2 * nthr : wred + 32 * TCH;
  __syncthreads();
  Geo g;
  g.bind(smem, M, NZ);

  const int k = blockIdx.x * nthr + tid;
  const bool valid = k < K;
  unsigned it_lo, it_hi;
  iteration_key(*inp, it_off, it_lo, it_hi);
  NoisePhilox nph{(unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, P.sigma, saturated_noise(P, k),
                  saturated_steps(P, k)};
  NoiseArray nar{noise, K, N, k, valid};

  // ---- pass 1: rollout cost -------------------------------------------------------------
  float S = MPPI_INF;
  if (valid) {
    if (MODE == 3) {
      S = Sin[k];
    } else if (MODE == 2) {
      S = rollout_sample(P, g, U, inp->psi0, inp->wx, inp->wy, inp->seg0, inp->s0, nar, (float*)0, k, (float*)0, 0,
                         vg, inp->phi0, inp->u_prev);
    } else {
      S = rollout_sample(P, g, U, inp->psi0, inp->wx, inp->wy, inp->seg0, inp->s0, nph,
                         MODE == 1 ? noise : (float*)0, k, MODE == 4 ? dus + tid : (float*)0, ld, vg, inp->phi0,
                         inp->u_prev);
    }
    if (MODE != 3) Sout[k] = S;
  } else if (MODE == 4) {
    for (int t = 0; t < N; ++t) dus[t * ld + tid] = 0.0f;  // e = 0 here: keep 0 * du finite
  }

  // ---- block softmax statistics (baseline: the block's min) -----------------------------
  const float mb = block_min(S, red);
  const float e = valid ? __expf(-(S - mb) * P.inv_lambda) : 0.0f;
  float Zb = e, Z2b = e * e, Sb = valid ? S : 0.0f;
  if (MODE == 4) es[tid] = e;
  block_sum3(Zb, Z2b, Sb, red);  // (its barriers also publish es and du)

  // ---- pass 2: P_b[t] = sum_k e_k du_k[t] (du kept, or the noise regenerated / re-read) ----
  float* prow = part + (unsigned long long)blockIdx.x * (N + 4);
  if (MODE == 4) update_row_kept(dus, ld, es, es + nthr, N, prow);
  else if (MODE == 0) update_row_regen(P, U, nph, e, wred, prow);
  else update_row_regen(P, U, nar, e, wred, prow);
  if (tid == 0) { prow[0] = mb; prow[1] = Zb; prow[2] = Z2b; prow[3] = Sb; }
  if (last_block(counter, &flag))
    combine_step(P, part, counter, U, res, acc, acc + N + (N & 1), red, final_iter, sg, sgw, inp->u_prev);
}

// ---- G lanes per sample (small K) -----------------------------------------------------------
// Lanes take G consecutive time steps of one sample: noise, kinematics (segmented warp scans),
// the speculative first pass of the target rule and the costs run in parallel over time; only
// the target's state (seg, s) is carried step by step, redundantly on the G lanes, with the
// full rule where a segment switch happens. du stays in shared memory for the update.
// Smoothed sampling (P.nz_c, MODE 0) is a linear recurrence along time: a lane's draw is smoothed with a weighted
// scan over the chunk (gscan_ar) and the previous chunk's last value; the command-rate term (P.w_rate) reads the
// lane before's command (the previous chunk's last, u_prev at t = 0). Not here: the roll model (a nonlinear
// step-by-step recurrence; the host runs mppi_iter where it is on, mppi_fused.serial_features).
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
// The weighted inclusive scan of a chunk: lane l gets sum_(j <= l) c^(l - j) x_j (c: the autoregression's
// coefficient; every lane of the warp calls it).
template <int G>
__device__ __forceinline__ float gscan_ar(float x, int lig, float c) {
#pragma unroll
  for (int d = 1; d < G; d <<= 1) {
    const float y = __shfl_up_sync(0xffffffffu, x, d, G);
    if (lig >= d) x = fmaf(c, y, x);
    c *= c;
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
template <int G>
__device__ __forceinline__ float gmax(float x) {
#pragma unroll
  for (int o = G >> 1; o > 0; o >>= 1) x = fmaxf(x, __shfl_xor_sync(0xffffffffu, x, o, G));
  return x;
}

template <int G, int MODE>
__global__ void __launch_bounds__(MPPI_MAX_BLOCK, 1) mppi_group(
    const Prm* __restrict__ prm, const double* __restrict__ geo, const float* __restrict__ vg,
    const Inp* __restrict__ inp_g, float* U, float* noise, const float* __restrict__ Sin, float* __restrict__ Sout,
    float* part, unsigned* counter, float* __restrict__ res, int gsz, int it_off, int final_iter, float* sg,
    int sgw) {
  MPPI_BLOCK_PROLOGUE();
  const int SPB = nthr / G;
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
  unsigned it_lo, it_hi;
  iteration_key(*inp, it_off, it_lo, it_hi);
  float* mydu = dus + grp * N;
  const float amax = P.a_max, aplan = P.a_plan;

  float S = MPPI_INF;
  if (MODE == 3) {
    for (int t = lig; t < N; t += G) {
      const float n = valid ? noise[(unsigned long long)t * K + k] : 0.0f;
      const float ut = U[t];
      mydu[t] = valid ? fminf(fmaxf(ut + n, -aplan), aplan) - ut : 0.0f;
    }
    if (valid) S = Sin[k];
  } else {
    const float psi0 = inp->psi0, wxdt = inp->wx * P.dt, wydt = inp->wy * P.dt;
    const float Lend = g.L[M - 1];
    const float back = MPPI_LEG_WINDOW * sqrtf(P.R2);  // the nearest-leg window's reach behind the target [m]
    int seg = inp->seg0;
    float s = inp->s0;
    float Hc = 0.0f, Xc = 0.0f, Yc = 0.0f;
    float qacc = 0.0f, qlast = 0.0f, sdu2 = 0.0f, sudu = 0.0f, suu = 0.0f, qh = 0.0f;
    bool fin = false;
    const bool ctg = MPPI_HAS(MPPI_T_CTG) && P.w_ctg != 0.0f;
    float pk = 0.0f, pxN = 0.0f, pyN = 0.0f, psiN = 0.0f;  // cost_to_go: this lane's peak; the last state
    float pxl = 0.0f, pyl = 0.0f;  // the previous chunk's last state (relative to the start; the peak's chords)
    int segl = -1;                 // and its nearest segment (-1: the start's, not computed)
    // smoothed sampling: the draws of a sample that is not saturated (NoisePhilox.filtered), c^(lig + 1) and the
    // previous chunk's last smoothed value
    const bool smooth = MODE == 0 && P.nz_c != 0.0f;
    const bool filt = smooth && !(k < P.n_sat + 2 * P.n_pre);
    float cpow = 1.0f, ecar = 0.0f;
    if (smooth)
      for (int j = 0; j <= lig; ++j) cpow *= P.nz_c;
    const bool rate = MPPI_HAS(MPPI_T_RATE) && P.w_rate != 0.0f;
    float vcar = inp->u_prev;  // the command-rate term: the previous chunk's last command (u_prev before t = 0)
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
        if (smooth) {   // e_0 = n_0, e_t = nz_c e_(t-1) + nz_b n_t (correlated), as a scan over the chunk
          const float e = gscan_ar<G>(t == 0 ? n : P.nz_b * n, lig, P.nz_c) + cpow * ecar;
          ecar = gget<G>(e, G - 1);
          if (filt) n = e;
        }
        if (k < P.n_sat + 2 * P.n_pre) n = t < saturated_steps(P, k) ? saturated_noise(P, k) : 0.0f;
      } else {
        n = (valid && vt) ? noise[(unsigned long long)t * K + k] : 0.0f;
      }
      const float ut = vt ? U[t] : 0.0f;
      const float vp = fminf(fmaxf(ut + n, -aplan), aplan);
      const float du = vt ? vp - ut : 0.0f;
      const float v = fminf(fmaxf(vp, -amax), amax);
      const float vsh = __shfl_up_sync(0xffffffffu, v, 1, G);
      const float vprev = lig == 0 ? vcar : vsh;   // the previous step's command (the command-rate term)
      vcar = gget<G>(v, G - 1);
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
      const float disc = b * b - c;
      const float root = sqrtf(fmaxf(disc, 0.0f));
      const float se = b + root;                                // where the segment's line leaves the circle
      const float en = disc > 0.0f ? b - root : MPPI_INF;       // where it enters (INF: the circle misses it)
      const float L0 = g.L[seg0];
      int my_seg = seg;
      float my_s = s;
      const int cnt = min(G, N - c0);
#pragma unroll 4
      for (int j = 0; j < cnt; ++j) {  // the carried target state, step by step
        const float enj = gget<G>(en, j), sej = gget<G>(se, j);
        const float pxj = gget<G>(px, j), pyj = gget<G>(py, j);
        if (seg == seg0) {
          if (sej > s && enj <= L0) {   // the circle meets the segment ahead of the target (advance_target)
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
      float q = 0.0f, dp = 0.0f;
      int ps = 0;  // the nearest segment (the peak's chords)
      bool done = false;
      const int my_lo = window_lo(g, back, my_seg, my_s);
      if (vt) {
        const float tx = g.Ax[my_seg] + my_s * g.Dx[my_seg], ty = g.Ay[my_seg] + my_s * g.Dy[my_seg];
        q = stage_cost<false>(P, g, px, py, psi, 0.0f, 0.0f, tx, ty, my_seg, my_lo, v, inp->wx, inp->wy,
                              ctg ? &dp : 0, ctg ? &ps : 0);
        if (rate) {  // the command rate (CostModel.stage: command_rate)
          const float dv = v - vprev;
          q += P.w_rate * dv * dv;
        }
        const float ex = px - g.fx, ey = py - g.fy;
        done = my_seg == M - 1 && my_s >= Lend && ex * ex + ey * ey <= P.R2;
      }
      const unsigned bal = (__ballot_sync(0xffffffffu, done) >> gbase) & gmask;
      const int first = bal ? __ffs(bal) - 1 : G;
      // completion "hold": the completing lane's cost, for the lanes after it and the later chunks
      const float qf = P.hold ? __shfl_sync(0xffffffffu, q, gbase + (bal ? first : lig)) : 0.0f;  // (P uniform)
      // the previous step's state: the lane before's, or the previous chunk's last (the peak's chords)
      const float qxs = __shfl_up_sync(0xffffffffu, px, 1, G), qys = __shfl_up_sync(0xffffffffu, py, 1, G);
      const int qss = __shfl_up_sync(0xffffffffu, ps, 1, G);
      const float qx = lig == 0 ? pxl : qxs, qy = lig == 0 ? pyl : qys;
      const int qseg = lig == 0 ? segl : qss;
      pxl = gget<G>(px, G - 1);
      pyl = gget<G>(py, G - 1);
      segl = __shfl_sync(0xffffffffu, ps, G - 1, G);
      if (ctg && vt && !fin && lig <= first) {  // up to and including the completing step
        pk = fmaxf(pk, dp);
        if (P.g_sub > 1) pk = fmaxf(pk, chord_peak(P, g, qx, qy, qseg, px, py, ps, my_lo, my_seg));
      }
      if (t == N - 1) { pxN = px; pyN = py; psiN = psi; }
      if (fin) q = P.hold ? qh : 0.0f;
      else if (lig >= first) q = P.hold ? qf : 0.0f;
      if (!vt) q = 0.0f;
      if (!fin && bal) qh = qf;
      fin = fin || bal != 0u;
      qacc += q;
      if (t == N - 1) qlast = q;
    }
    S = gsum<G>(qacc) + P.w_term * gsum<G>(qlast);
    if (P.ctrl_w != 0.0f) S += P.ctrl_w * (0.5f * gsum<G>(suu) + P.nu_c * gsum<G>(sdu2) + gsum<G>(sudu));
    if (ctg) {  // (fin is the group's: the completion ballot is shared)
      if (!fin && P.g_nx > 0 && lig == (N - 1) % G) pk = fmaxf(pk, value_at(P, g, vg, pxN, pyN, psiN));
      S += P.w_ctg * (float)N * gmax<G>(pk);
    }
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
  if (last_block(counter, &flag))
    combine_step(P, part, counter, U, res, acc, acc + N + (N & 1), red, final_iter, sg, sgw, inp->u_prev);
}

// The noise that mppi_iter<0/1> draws for iteration inp->it + it_off, as an (N, K) array (smoothed with P.nz_c).
extern "C" __global__ void gen_noise(const Prm* __restrict__ prm, const Inp* __restrict__ inp,
                                     float* __restrict__ out, int it_off) {
  const Prm P = *prm;
  const int k = blockIdx.x * blockDim.x + threadIdx.x;
  if (k >= P.K) return;
  unsigned it_lo, it_hi;
  iteration_key(*inp, it_off, it_lo, it_hi);
  NoisePhilox nph{(unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, P.sigma, saturated_noise(P, k),
                  saturated_steps(P, k)};
  sample_noise(P, nph, out + k, (unsigned long long)P.K);
}
#endif
