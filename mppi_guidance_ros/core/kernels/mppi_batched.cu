// Batched fused MPPI iteration: many closed-loop flights, M x K samples in ONE launch.
//
// Compiled after mppi_fused.cu (the host concatenates the two sources): it reuses that file's
// Prm/Inp structs, Philox noise, rollout_sample (kinematics, virtual target, costs, completion
// mask), block reductions and the last-block combine. Host side:
// mppi_guidance_ros/core/campaign/batched_cuda.py.
//
// Grid: (blocks per flight, active flights). Block (bx, j) takes samples bx * blockDim.x + tid of
// flight f = active[j]; each flight has its own inputs (state, target, wind estimate, iteration
// counter: inp[f]), its own parameters (K_f <= the launch's K, noise key, sigma, 1/lambda, nu:
// fprm[f]), nominal sequence U[f], partial rows, ticket counter and result row. The per-sample
// arithmetic and the noise stream are those of mppi_iter<0> (one thread per sample) with the
// flight's seed, so flight f's step equals a single-flight FusedMPPIKernel step (group 1) with
// the same inputs, bit for bit (KEEP = 1: mppi_iter<4>, du kept in shared memory; KEEP = 0:
// mppi_iter<0>, noise regenerated for the update; pass 2 is the one function both kernels call).
// Dynamic shared memory: as mppi_iter<4> (KEEP) or mppi_iter<0>.
//
// The cost-to-go term (grids = 1): each flight its own grid, vg_all + fgrid[f].off (g_P x g_nx x g_ny
// float32, as the single-flight kernel's vg), with its own weight (0: the term off for that flight), origin
// and sizes (g_nx = 0: no grid yet, the peak alone); they replace the Prm's grid fields and the geometry's
// origin, so that flight f reads what the single-flight kernel reads with that flight's grid.
//
// Each flight flies its own path: fprm[f].M segments at geo + fprm[f].geo_off (flights of one path share it). The
// shared memory holds the batch's longest path (gsz floats).

struct FlightPrm {
  int K;
  unsigned int seed_lo;
  unsigned int seed_hi;
  float sigma;
  float inv_lambda;
  float nu_c;
  int M;        // its path's segments
  int geo_off;  // its path's geometry: geo + geo_off (the single-flight layout with this M)
};

struct FlightGrid {
  double gx, gy;   // the grid's origin (absolute, as the geometry)
  float w_ctg;
  float g_inv;
  float g_cap;
  int g_P;
  int g_nx;
  int g_ny;
  unsigned long long off;   // its first value in vg_all
};

template <int KEEP>
__global__ void __launch_bounds__(MPPI_LB_THREADS, MPPI_MIN_BLOCKS) mppi_batched(
    const Prm* __restrict__ prm, const FlightPrm* __restrict__ fprm, const double* __restrict__ geo,
    const Inp* __restrict__ inp_all, const int* __restrict__ active, float* U_all, float* part_all,
    unsigned* counter_all, float* __restrict__ res_all, int gsz, int it_off, int final_iter,
    const FlightGrid* __restrict__ fgrid, const float* __restrict__ vg_all, int grids) {
  const int f = active[blockIdx.y];
  const Inp* __restrict__ inp_g = inp_all + f;
  extern __shared__ float smem[];
  __shared__ Prm P;
  __shared__ float red[96];
  __shared__ int flag;
  __shared__ Inp I;
  __shared__ unsigned long long voff;
  __shared__ float gorig[2];
  __shared__ int goff;
  const Inp* inp = &I;
  const int tid = threadIdx.x, nthr = blockDim.x;
  if (tid == 0) {
    P = *prm;
    I = *inp_g;
    const FlightPrm F = fprm[f];
    P.K = F.K;
    P.seed_lo = F.seed_lo;
    P.seed_hi = F.seed_hi;
    P.sigma = F.sigma;
    P.inv_lambda = F.inv_lambda;
    P.nu_c = F.nu_c;
    P.M = F.M;
    goff = F.geo_off;
    if (grids) {
      const FlightGrid G = fgrid[f];
      P.w_ctg = G.w_ctg;
      P.g_inv = G.g_inv;
      P.g_cap = G.g_cap;
      P.g_P = G.g_P;
      P.g_nx = G.g_nx;
      P.g_ny = G.g_ny;
      voff = G.off;
      gorig[0] = (float)(G.gx - I.x0);   // relative to the start, as load_geometry's
      gorig[1] = (float)(G.gy - I.y0);
    }
  }
  __syncthreads();
  const int K = P.K, N = P.N, M = P.M, NZ = P.NZ;
  load_geometry(P, geo + goff, inp, smem);
  const int ld = nthr + 1;
  float* wred = smem + gsz;
  float* dus = smem + gsz;
  float* es = dus + ld * N;
  float* acc = KEEP ? es + 2 * nthr : wred + 32 * TCH;
  __syncthreads();
  Geo g;
  g.bind(smem, M, NZ);
  const float* vg = 0;
  if (grids) {
    g.gx = gorig[0];
    g.gy = gorig[1];
    vg = vg_all + voff;
  }
  float* U = U_all + (unsigned long long)f * N;
  float* part = part_all + (unsigned long long)f * gridDim.x * (N + 4);
  unsigned* counter = counter_all + f;
  float* res = res_all + (unsigned long long)f * (N + 4);

  const int k = blockIdx.x * nthr + tid;
  const bool valid = k < K;
  unsigned it_lo, it_hi;
  iteration_key(*inp, it_off, it_lo, it_hi);
  NoisePhilox nph{(unsigned)k, it_lo, it_hi, P.seed_lo, P.seed_hi, P.sigma, saturated_noise(P, k),
                  saturated_steps(P, k)};

  // ---- pass 1: rollout cost -------------------------------------------------------------
  float S = MPPI_INF;
  if (valid) {
    S = rollout_sample(P, g, U, inp->psi0, inp->wx, inp->wy, inp->seg0, inp->s0, nph, (float*)0, k,
                       KEEP ? dus + tid : (float*)0, ld, vg, inp->phi0, inp->u_prev);
  } else if (KEEP) {
    for (int t = 0; t < N; ++t) dus[t * ld + tid] = 0.0f;
  }

  // ---- block softmax statistics (baseline: the block's min) -----------------------------
  const float mb = block_min(S, red);
  const float e = valid ? __expf(-(S - mb) * P.inv_lambda) : 0.0f;
  float Zb = e, Z2b = e * e, Sb = valid ? S : 0.0f;
  if (KEEP) es[tid] = e;
  block_sum3(Zb, Z2b, Sb, red);

  // ---- pass 2: P_b[t] = sum_k e_k du_k[t] (mppi_fused.cu's update_row_*) -----------------
  float* prow = part + (unsigned long long)blockIdx.x * (N + 4);
  if (KEEP) update_row_kept(dus, ld, es, es + nthr, N, prow);
  else update_row_regen(P, U, nph, e, wred, prow);
  if (tid == 0) { prow[0] = mb; prow[1] = Zb; prow[2] = Z2b; prow[3] = Sb; }
  if (last_block(counter, &flag)) combine(P, part, counter, U, res, acc, acc + N + (N & 1), red, final_iter);
}
