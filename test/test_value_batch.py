"""The cost-to-go grids computed many at once on the GPU (core/value_batch.py, core/kernels/value_sweep.cu) are the
CPU's grids to the last bit.

* Everywhere g++ is: the kernel's per-point, per-cell and per-grid arithmetic (``vi_point``, ``vi_cell``,
  ``vi_decide``) compiled on the host with ``-ffp-contract=off`` (as the device build's ``--fmad=false``), iterated as
  the kernel iterates (two buffers, the decision after each sweep), equals the CPU's path distances and exit set and
  :func:`minimax_value`'s values and iteration count bit for bit.
* On a CUDA device: :func:`value_grids_cuda` equals :func:`value_grid` grid by grid (values, iterations, convergence,
  refusals), however the requests are split into calls and however often the loop looks at its grids; a
  :class:`GridMemo` on the GPU hands out the CPU memo's grids.
"""

from __future__ import annotations

import shutil
import subprocess
from importlib import resources

import numpy as np
import pytest

from mppi_guidance_ros.core.cost_to_go import GRID_TOL, CostToGoSettings, final_circle, value_grid
from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.value_iteration import BIG, minimax_value, sweep_problem

SRC = str(resources.files("mppi_guidance_ros.core.kernels").joinpath("value_sweep.cu"))
AIRSPEED, A_MAX, LOOK = 15.0, 9.81, 3.0
TRAPEZOID = [[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]]
ZIGZAG = [[0.0, 0.0], [25.0, 10.0], [0.0, 20.0], [25.0, 30.0]]
LAP = [[0.0, 0.0], [30.0, 0.0], [30.0, 30.0], [0.0, 30.0], [0.0, 2.0]]

# (waypoints, wind, settings overrides): tail, cross and head winds, no distance charge, an iteration limit
CASES = [(TRAPEZOID, (7.0, 0.0), {}),
         (ZIGZAG, (0.0, 10.0), {}),
         (LAP, (-5.0, 4.0), {"distance_weight": 0.0}),
         (TRAPEZOID, (3.0, -3.0), {"max_time": 5.0, "heading_cell": 30.0, "cell": 1.0})]

_HARNESS = r"""
#include <cstdio>
#include <vector>
#include KERNEL
int main() {
  int P, nx, ny, C, max_it, M; double tol, big, fx, fy, r2;
  if (scanf("%d %d %d %d %d %d %lf %lf %lf %lf %lf", &P, &nx, &ny, &C, &max_it, &M, &tol, &big, &fx, &fy, &r2) != 11)
    return 1;
  const int n2 = nx * ny, n = P * n2, CP = C * P;
  std::vector<double> xs(nx), ys(ny), sx(M), sy(M), dx(M), dy(M), len(M);
  for (auto* a : {&xs, &ys, &sx, &sy, &dx, &dy, &len}) for (auto& v : *a) scanf("%lf", &v);
  std::vector<double> dg(n2), eps(P), w00(CP), w10(CP), w01(CP), w11(CP);
  std::vector<unsigned char> ex(n2); std::vector<int> i0(CP), j0(CP), shift(C);
  for (int i = 0; i < nx; ++i) for (int j = 0; j < ny; ++j)
    vi_point(sx.data(), sy.data(), dx.data(), dy.data(), len.data(), M, xs[i], ys[j], fx, fy, r2, &dg[i * ny + j],
             &ex[i * ny + j]);
  for (auto& v : eps) scanf("%lf", &v);
  for (auto& v : i0) scanf("%d", &v);
  for (auto& v : j0) scanf("%d", &v);
  for (auto* w : {&w00, &w10, &w01, &w11}) for (auto& v : *w) scanf("%lf", &v);
  for (auto& v : shift) scanf("%d", &v);
  VIGrid G = {0, 0, P, nx, ny, 0, 0, max_it, max_it > 0 ? 0 : 2, 0, 0, M, 0, 0};
  VITables t = {i0.data(), j0.data(), w00.data(), w10.data(), w01.data(), w11.data(), shift.data(), C};
  std::vector<double> A(n), B(n);
  for (int q = 0; q < n; ++q) A[q] = ex[q % n2] ? dg[q % n2] : big;
  for (int it = 1; G.state == 0; ++it) {
    const double* src = (it & 1) ? A.data() : B.data();
    double* dst = (it & 1) ? B.data() : A.data();
    double cmax = 0.0;
    for (int k = 0; k < P; ++k) for (int i = 0; i < nx; ++i) for (int j = 0; j < ny; ++j) {
      double ch;
      dst[(k * nx + i) * ny + j] = vi_cell(G, t, src, dg.data(), ex.data(), eps.data(), k, i, j, big, &ch);
      if (ch > cmax) cmax = ch;
    }
    vi_decide(G, cmax, tol, it);
  }
  const std::vector<double>& J = (G.iters & 1) ? B : A;
  printf("%d %d\n", G.iters, G.state);
  for (int q = 0; q < n2; ++q) printf("%a %d\n", dg[q], (int)ex[q]);
  for (int q = 0; q < n; ++q) printf("%a\n", J[q]);
  return 0;
}
"""


def _settings(over):
    return CostToGoSettings(**over)


def _problem(wp, wind, over):
    st = _settings(over)
    path = Path(np.array(wp, dtype=float))
    return path, st, sweep_problem(path, wind, AIRSPEED, A_MAX, final_circle(path, LOOK), st.cell, st.heading_cell,
                                   st.margin, st.distance_weight, st.max_time)


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
@pytest.mark.parametrize("case", range(len(CASES)))
def test_the_kernels_arithmetic_compiled_on_the_host_is_the_cpu_value_iteration_bit_for_bit(tmp_path, case):
    wp, wind, over = CASES[case]
    path, st, pb = _problem(wp, wind, over)
    ref = minimax_value(path, wind, AIRSPEED, A_MAX, final_circle(path, LOOK), st.cell, st.heading_cell, st.margin,
                        st.distance_weight, st.max_time, tol=GRID_TOL)
    (tmp_path / "h.cpp").write_text(_HARNESS.replace("KERNEL", f'"{SRC}"'))
    subprocess.run(["g++", "-O2", "-ffp-contract=off", "-std=c++17", "-o", str(tmp_path / "h"),
                    str(tmp_path / "h.cpp")], check=True, capture_output=True, timeout=120)
    eps, i0, j0, w00, w10, w01, w11, shift = pb.tables()
    nx, ny = pb.d.shape

    def line(a, fmt=repr):
        return " ".join(fmt(v) for v in np.asarray(a).ravel().tolist())

    fx, fy = (float(v) for v in path.waypoints[-1])
    text = "\n".join([f"{pb.P} {nx} {ny} {len(shift)} {pb.max_it} {path.n_segments} {GRID_TOL!r} {BIG!r} {fx!r} "
                      f"{fy!r} {LOOK * LOOK!r}", line(pb.xs), line(pb.ys), line(path.start[:, 0]),
                      line(path.start[:, 1]), line(path.direction[:, 0]), line(path.direction[:, 1]),
                      line(path.length), line(eps), line(i0, str), line(j0, str),
                      line(w00), line(w10), line(w01), line(w11), line(shift, str)])
    res = subprocess.run([str(tmp_path / "h")], input=text, capture_output=True, text=True, check=True, timeout=300)
    head, *vals = res.stdout.split("\n")
    iters, state = (int(v) for v in head.split())
    pts = [v.split() for v in vals[:nx * ny]]
    assert np.array_equal(np.array([float.fromhex(a) for a, _ in pts]).reshape(nx, ny), pb.d)   # Path.distance
    assert np.array_equal(np.array([int(b) for _, b in pts], dtype=bool).reshape(nx, ny), pb.ex)   # final_circle
    J = np.array([float.fromhex(v) for v in vals[nx * ny:] if v], dtype=np.float64).reshape(pb.P, nx, ny)
    assert iters == ref.iterations and (state == 1) == ref.converged
    assert np.array_equal(J, np.asarray(ref.J))
    if case == 3:
        assert not ref.converged and iters == pb.max_it   # the iteration limit is what stopped it


def _cuda_ok():
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    return cuda_status()


needs_cuda = pytest.mark.skipif(not _cuda_ok()[0], reason=f"CUDA backend unavailable: {_cuda_ok()[1]}")


def _jobs():
    jobs = [(np.array(wp, dtype=float), wind, AIRSPEED, A_MAX, LOOK, _settings(over)) for wp, wind, over in CASES]
    jobs.append(jobs[0])                                                           # the same request twice
    jobs.append((np.array(LAP, dtype=float), (0.0, 0.0), AIRSPEED, A_MAX, LOOK,
                 _settings({"max_cells": 1000})))                                 # refused: too many cells
    jobs.append((np.array(ZIGZAG, dtype=float), (0.0, 0.0), AIRSPEED, A_MAX, LOOK,
                 _settings({"max_time": 0.1})))                                   # no iteration at all
    return jobs


def _same(g, ref):
    assert np.array_equal(np.asarray(g.J), np.asarray(ref.J)) and g.J.dtype == ref.J.dtype
    assert (g.x0, g.y0, g.cell, g.P, g.cap, g.wind) == (ref.x0, ref.y0, ref.cell, ref.P, ref.cap, ref.wind)
    assert g.iterations == ref.iterations and g.converged == ref.converged
    assert np.array_equal(g.waypoints, ref.waypoints)


@needs_cuda
@pytest.mark.parametrize("check_every, max_cells", [(8, 1 << 27), (1, 300_000), (5, 1)])
def test_grids_computed_together_on_the_gpu_are_the_cpu_grids_bit_for_bit(check_every, max_cells):
    from mppi_guidance_ros.core.value_batch import value_grids_cuda  # noqa: PLC0415

    jobs = _jobs()
    got = value_grids_cuda(jobs, check_every=check_every, max_cells=max_cells)
    assert len(got) == len(jobs)
    for job, g in zip(jobs, got):
        try:
            ref = value_grid(Path(job[0]), *job[1:])
        except ConfigError as exc:
            assert isinstance(g, ConfigError) and str(g) == str(exc)
            continue
        _same(g, ref)
    assert got[-1].iterations == 0 and not got[-1].converged
    assert all(g.seconds > 0 for g in got if not isinstance(g, ConfigError))


@needs_cuda
def test_a_gpu_grid_memo_hands_out_the_cpu_memos_grids_and_computes_a_steps_requests_in_one_batch():
    from mppi_guidance_ros.core.mppi_steps import GridMemo  # noqa: PLC0415

    gpu, cpu = GridMemo(16, 1, "cuda"), GridMemo(16, 1, "cpu")
    pending = [gpu(*job) for job in _jobs()[:5]]       # five requests, one of them a repeat: four grids
    assert gpu.misses == 4 and gpu.hits == 1 and gpu.batches == []
    for p, job in zip(pending, _jobs()[:5]):
        _same(p.result(), cpu(*job))
    assert gpu.batches == [4]
    with pytest.raises(ConfigError, match="max_cells"):
        gpu(*_jobs()[5]).result()


def test_the_hosts_grid_descriptor_is_the_kernels_struct():
    """``GRID_DTYPE`` (what the host writes) has the fields of ``struct VIGrid`` in its order and C types."""
    import re  # noqa: PLC0415

    from mppi_guidance_ros.core.value_batch import GRID_DTYPE  # noqa: PLC0415

    body = re.search(r"struct VIGrid \{(.*?)\};", open(SRC, encoding="utf-8").read(), re.S).group(1)
    fields = []
    for decl in re.findall(r"^\s*(long long|int)\s+([^;]+);", body, re.M):
        fields += [(n.strip(), decl[0]) for n in decl[1].split(",")]
    ctype = {"long long": np.dtype(np.int64), "int": np.dtype(np.int32)}
    assert [(n, ctype[t]) for n, t in fields] == [(n, GRID_DTYPE[n]) for n in GRID_DTYPE.names]
    assert GRID_DTYPE.itemsize == sum(ctype[t].itemsize for _, t in fields)
