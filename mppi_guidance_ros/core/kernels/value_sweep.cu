// The cost-to-go's value iteration for many grids at once: the device side of
// mppi_guidance_ros/core/value_batch.py (CuPy RawModule, compiled by NVRTC at first use).
//
// One launch of vi_sweep is one sweep of every grid still iterating (blockIdx.y: the grid; each thread
// a stride of its cells (heading k, x i, y j)): the same float64 operations in the same order as the
// CPU sweep (core/jit/value_sweep.py): products and sums rounded one by one (__dmul_rn, __dadd_rn: no
// contraction into fused multiply-adds), the controls' minimum in table order, so each grid equals the
// CPU's to the last bit. A read outside the grid is BIG, as the CPU's padding is. vi_finish then decides,
// per grid, what the CPU loop decides after its sweep: converged (largest change below tol), at the
// iteration limit, or on. Grids ping-pong between two buffers: iteration it reads A and writes B when it
// is odd, the other way when even, so a grid's result lies in the buffer its last iteration wrote.
//
// Also compiles as plain C++ without __CUDACC__ (host emulation: vi_cell and vi_decide are the per-cell
// and per-grid arithmetic; the test suite compiles them with g++ -ffp-contract=off against the CPU sweep).

#ifdef __CUDACC__
#define VI_DEV __device__ __forceinline__
#define VI_MUL(a, b) __dmul_rn((a), (b))
#define VI_ADD(a, b) __dadd_rn((a), (b))
#define VI_SUB(a, b) __dsub_rn((a), (b))
#else
#include <cmath>
#define VI_DEV inline
#define VI_MUL(a, b) ((a) * (b))
#define VI_ADD(a, b) ((a) + (b))
#define VI_SUB(a, b) ((a) - (b))
#endif

// One grid of a batch (value_batch.GRID_DTYPE: the same fields, the same order).
struct VIGrid {
    long long off;   // its first cell (k, i, j) in the value buffers
    long long off2;  // its first point (i, j) in the distance and exit buffers
    int P, nx, ny;   // heading cells, x and y points
    int tab;         // its first (control, heading) entry of the move tables (C * P of them)
    int eps;         // its first heading entry of the distance charge (P of them)
    int max_it;      // the iteration limit
    int state;       // 0 iterating, 1 converged, 2 stopped at max_it
    int iters;       // the iteration it stopped at
    int seg, nseg;   // its path's first segment in the segment buffers, and how many
    int xo, yo;      // its first x and y point in the axis buffers
};

struct VITables {   // the move tables of every grid, (control, heading) entries
    const int* i0;
    const int* j0;
    const double* w00;
    const double* w10;
    const double* w01;
    const double* w11;
    const int* shift;   // (C,) heading cells each control turns
    int C;
};

VI_DEV double vi_at(const double* plane, int a, int b, int nx, int ny, double big) {
    return (a >= 0 && a < nx && b >= 0 && b < ny) ? plane[(long long)a * ny + b] : big;
}

// The new value of cell (k, i, j) of grid G from the previous values src (the grid's own cells) and the
// change |new - old| through *change.
VI_DEV double vi_cell(const VIGrid& G, const VITables& t, const double* src, const double* dg,
                      const unsigned char* ex, const double* eps, int k, int i, int j, double big,
                      double* change) {
    const int nx = G.nx, ny = G.ny, P = G.P;
    const long long plane = (long long)nx * ny;
    double best = big;
    for (int c = 0; c < t.C; ++c) {
        int kk = (k + t.shift[c]) % P;
        if (kk < 0) kk += P;
        const double* pl = src + (long long)kk * plane;
        const int e = G.tab + c * P + k;
        const int a = t.i0[e] + i, b = t.j0[e] + j;
        double v = VI_MUL(t.w00[e], vi_at(pl, a, b, nx, ny, big));
        v = VI_ADD(v, VI_MUL(t.w10[e], vi_at(pl, a + 1, b, nx, ny, big)));
        v = VI_ADD(v, VI_MUL(t.w01[e], vi_at(pl, a, b + 1, nx, ny, big)));
        v = VI_ADD(v, VI_MUL(t.w11[e], vi_at(pl, a + 1, b + 1, nx, ny, big)));
        if (v < best) best = v;
    }
    const long long q2 = (long long)i * ny + j;
    const double d = dg[q2];
    double x = d > best ? d : best;
    x = VI_ADD(x, eps[G.eps + k]);
    if (ex[q2]) x = d;
    if (x > big) x = big;
    const double old = src[(long long)k * plane + q2];
    *change = fabs(VI_SUB(x, old));
    return x;
}

// The path distance and the exit set at the grid point (x, y): the CPU's Path.distance (each segment's
// squared distance from the projection clipped to the segment, the least, its square root) and
// final_circle's test (within r of the final waypoint (fx, fy); r2 = r r), in their operations.
VI_DEV void vi_point(const double* sx, const double* sy, const double* dx, const double* dy, const double* len,
                     int nseg, double x, double y, double fx, double fy, double r2, double* d,
                     unsigned char* e) {
    double best = 0.0;
    for (int s = 0; s < nseg; ++s) {
        const double rx = VI_SUB(x, sx[s]), ry = VI_SUB(y, sy[s]);
        double t = VI_ADD(VI_MUL(rx, dx[s]), VI_MUL(ry, dy[s]));
        t = t < 0.0 ? 0.0 : t;
        t = t > len[s] ? len[s] : t;
        const double ux = VI_SUB(rx, VI_MUL(t, dx[s])), uy = VI_SUB(ry, VI_MUL(t, dy[s]));
        const double d2 = VI_ADD(VI_MUL(ux, ux), VI_MUL(uy, uy));
        if (s == 0 || d2 < best) best = d2;
    }
    *d = sqrt(best);
    const double ax = VI_SUB(x, fx), ay = VI_SUB(y, fy);
    *e = VI_ADD(VI_MUL(ax, ax), VI_MUL(ay, ay)) <= r2 ? 1 : 0;
}

// What the CPU loop decides after the sweep of iteration it with the largest change cmax.
VI_DEV void vi_decide(VIGrid& G, double cmax, double tol, int it) {
    if (cmax < tol) {
        G.state = 1;
        G.iters = it;
    } else if (it >= G.max_it) {
        G.state = 2;
        G.iters = it;
    }
}

#ifdef __CUDACC__

// Every grid's path distances and exit set (vi_point at its points xs[xo + i], ys[yo + j]); fin: each grid's
// final waypoint and squared exit radius (x, y, r2).
extern "C" __global__ void vi_prep(double* dg, unsigned char* ex, const double* xs, const double* ys,
                                   const double* sx, const double* sy, const double* dx, const double* dy,
                                   const double* len, const double* fin, const VIGrid* grids) {
    const VIGrid G = grids[blockIdx.y];
    const double* f = fin + 3 * blockIdx.y;
    const long long n2 = (long long)G.nx * G.ny;
    for (long long q = (long long)blockIdx.x * blockDim.x + threadIdx.x; q < n2;
         q += (long long)gridDim.x * blockDim.x) {
        const int i = (int)(q / G.ny), j = (int)(q - (long long)i * G.ny);
        vi_point(sx + G.seg, sy + G.seg, dx + G.seg, dy + G.seg, len + G.seg, G.nseg, xs[G.xo + i], ys[G.yo + j],
                 f[0], f[1], f[2], dg + G.off2 + q, ex + G.off2 + q);
    }
}

// The first values: the path distance on the exit set, BIG elsewhere (into buffer A).
extern "C" __global__ void vi_init(double* A, const double* dg, const unsigned char* ex, const VIGrid* grids,
                                   double big) {
    const VIGrid G = grids[blockIdx.y];
    const long long plane = (long long)G.nx * G.ny, n = plane * G.P;
    for (long long q = (long long)blockIdx.x * blockDim.x + threadIdx.x; q < n;
         q += (long long)gridDim.x * blockDim.x) {
        const long long q2 = q % plane;
        A[G.off + q] = ex[G.off2 + q2] ? dg[G.off2 + q2] : big;
    }
}

extern "C" __global__ void vi_sweep(double* A, double* Bf, const double* dg, const unsigned char* ex,
                                    const double* eps, const int* i0, const int* j0, const double* w00,
                                    const double* w10, const double* w01, const double* w11, const int* shift,
                                    int C, const VIGrid* grids, unsigned long long* change, double big, int it) {
    const VIGrid G = grids[blockIdx.y];
    if (G.state != 0) return;
    const double* src = (it & 1) ? A : Bf;
    double* dst = (it & 1) ? Bf : A;
    const VITables t = {i0, j0, w00, w10, w01, w11, shift, C};
    const long long plane = (long long)G.nx * G.ny, n = plane * G.P;
    double cmax = 0.0;
    for (long long q = (long long)blockIdx.x * blockDim.x + threadIdx.x; q < n;
         q += (long long)gridDim.x * blockDim.x) {
        const int k = (int)(q / plane);
        const long long r = q - (long long)k * plane;
        const int i = (int)(r / G.ny), j = (int)(r - (long long)i * G.ny);
        double ch;
        dst[G.off + q] = vi_cell(G, t, src + G.off, dg + G.off2, ex + G.off2, eps, k, i, j, big, &ch);
        if (ch > cmax) cmax = ch;
    }
    // the block's largest change, then the grid's (a non-negative double orders as its bits do)
    for (int o = 16; o > 0; o >>= 1) cmax = fmax(cmax, __shfl_down_sync(0xffffffffu, cmax, o));
    __shared__ double wmax[32];
    const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
    if (lane == 0) wmax[warp] = cmax;
    __syncthreads();
    if (warp == 0) {
        cmax = lane < (int)((blockDim.x + 31) >> 5) ? wmax[lane] : 0.0;
        for (int o = 16; o > 0; o >>= 1) cmax = fmax(cmax, __shfl_down_sync(0xffffffffu, cmax, o));
        if (lane == 0) atomicMax(change + blockIdx.y, (unsigned long long)__double_as_longlong(cmax));
    }
}

// Per grid after the sweep of iteration it: stop (converged or at the limit) or go on; alive[it] counts the
// grids that go on.
extern "C" __global__ void vi_finish(VIGrid* grids, unsigned long long* change, int G, double tol, int it,
                                     int* alive) {
    const int g = blockIdx.x * blockDim.x + threadIdx.x;
    if (g >= G || grids[g].state != 0) return;
    const double cmax = __longlong_as_double((long long)change[g]);
    change[g] = 0ull;
    vi_decide(grids[g], cmax, tol, it);
    if (grids[g].state == 0) atomicAdd(alive + it, 1);
}

// The grids' results as float32 with the unreachable values at cap (the CPU's where(J >= BIG, cap, J)):
// each from the buffer its last iteration wrote.
extern "C" __global__ void vi_out(const double* A, const double* Bf, float* out, const VIGrid* grids,
                                  const double* cap, double big) {
    const VIGrid G = grids[blockIdx.y];
    const double* J = (G.iters & 1) ? Bf : A;
    const double c = cap[blockIdx.y];
    const long long n = (long long)G.nx * G.ny * G.P;
    for (long long q = (long long)blockIdx.x * blockDim.x + threadIdx.x; q < n;
         q += (long long)gridDim.x * blockDim.x) {
        const double v = J[G.off + q];
        out[G.off + q] = (float)(v >= big ? c : v);
    }
}

#endif
