"""The fused kernel's CUDA source as package data, and the core's import graph (CPU, no GPU needed).

* ``core/kernels/mppi_fused.cu`` is found through :mod:`importlib.resources` in the source tree
  and in a built copy of the package (``setup.py build_py``: what every install copies), and its
  ``struct Prm`` matches the host's parameter block;
* the source still compiles as plain C++ (the host emulation its header promises) where g++ is;
* the core's module imports (lazy ones included) form no cycle: the kernel's hosts (``mppi_fused``,
  ``fused_params``) sit below ``mppi``.
"""

from __future__ import annotations

import ast
import math
import os
import shutil
import subprocess
import sys

import pytest

from mppi_guidance_ros.core import fused_params
from mppi_guidance_ros.core.terms import TERMS, term
from mppi_guidance_ros.core.backend import DeviceError
from mppi_guidance_ros.core.vehicle import G0

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORE = os.path.join(ROOT, "mppi_guidance_ros", "core")


def test_kernel_source_is_read_from_the_package_and_matches_the_host_struct():
    src = fused_params.kernel_source()
    assert "__global__ void __launch_bounds__(MPPI_LB_THREADS, MPPI_MIN_BLOCKS) mppi_iter(" in src
    assert "mppi_group(" in src and 'extern "C" __global__ void gen_noise(' in src
    fields = fused_params.prm_struct_fields(src)
    assert [n for _, n in fields] == [n for n, _ in fused_params.PRM_FIELDS]
    assert {t for t, _ in fields} == {"int", "unsigned int", "float"}
    # the file sits in the package (not a string in Python any more)
    assert os.path.isfile(os.path.join(CORE, "kernels", fused_params.KERNEL_FILE))


def test_a_struct_that_drifts_from_the_host_layout_is_refused_naming_both():
    src = fused_params.kernel_source()
    drifted = src.replace("  float sigma;\n", "  float sigma;\n  float extra;\n", 1)
    assert drifted != src
    with pytest.raises(DeviceError, match=r"struct Prm in x\.cu .*'extra'.*PRM_FIELDS"):
        fused_params.check_kernel_source(drifted, "x.cu")
    swapped = src.replace("  float dtV;\n  float Vdt;\n", "  float Vdt;\n  float dtV;\n", 1)
    assert swapped != src
    with pytest.raises(DeviceError, match="struct Prm"):
        fused_params.check_kernel_source(swapped)


def test_compile_options_carry_the_host_constants():
    opts = fused_params.compile_options(False)
    assert f"-DMPPI_TCH={fused_params.TCH}" in opts and f"-DMPPI_MAX_BLOCK={fused_params.MAX_BLOCK}" in opts
    assert "-DMPPI_FAST" not in opts and "-DMPPI_FAST" in fused_params.compile_options(True)
    # the source's own defaults (the host builds of the tests) are the host's values too
    from mppi_guidance_ros.core.path import LEG_WINDOW, NEAR_TIE_ABS, NEAR_TIE_REL  # noqa: PLC0415

    src = fused_params.kernel_source()
    for name, value in (("MPPI_LEG_WINDOW", LEG_WINDOW), ("MPPI_NEAR_TIE_REL", NEAR_TIE_REL),
                        ("MPPI_NEAR_TIE_ABS", NEAR_TIE_ABS)):
        assert f"-D{name}={value!r}f" in opts
        assert float(src.split(f"#define {name} ")[1].split()[0].rstrip("f")) == value, name


def test_a_built_package_ships_the_cu_and_finds_it_with_importlib_resources(tmp_path):
    lib = tmp_path / "lib"
    subprocess.run([sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)], cwd=ROOT, check=True,
                   capture_output=True, timeout=120)
    shipped = lib / "mppi_guidance_ros" / "core" / "kernels" / fused_params.KERNEL_FILE
    assert shipped.is_file()
    code = ("import mppi_guidance_ros.core.fused_params as m, importlib.resources as r; "
            "print(r.files(m.KERNEL_PACKAGE).joinpath(m.KERNEL_FILE)); print(len(m.kernel_source()))")
    env = dict(os.environ, PYTHONPATH=str(lib))
    out = subprocess.run([sys.executable, "-c", code], cwd=str(tmp_path), env=env, check=True, capture_output=True,
                         text=True, timeout=120).stdout.split()
    assert os.path.realpath(out[0]) == os.path.realpath(str(shipped))  # the built copy, not the source tree
    assert int(out[1]) == len(shipped.read_text(encoding="utf-8"))


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
def test_the_kernel_source_compiles_as_plain_cpp(tmp_path):
    src = os.path.join(CORE, "kernels", fused_params.KERNEL_FILE)
    res = subprocess.run(["g++", "-std=c++17", "-fsyntax-only", "-Wno-unknown-pragmas", "-x", "c++", src],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]


def _imports(path: str) -> set:
    """Core modules a core module imports (relative imports, lazy ones inside functions too)."""
    tree = ast.parse(open(path, encoding="utf-8").read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
    return out


def test_the_core_import_graph_has_no_cycle():
    mods = {f[:-3] for f in os.listdir(CORE) if f.endswith(".py") and f != "__init__.py"}
    graph = {m: _imports(os.path.join(CORE, m + ".py")) & mods for m in mods}
    assert "mppi" not in graph["mppi_fused"] | graph["fused_params"]   # (the host returns numbers; MPPI the result)
    assert graph["mppi_result"] <= {"backend", "dynamics"}
    state = {}

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError(f"import cycle: {' -> '.join(stack + [m, d])}")
            if d not in state:
                visit(d, stack + [m])
        state[m] = 2

    for m in sorted(mods):
        if m not in state:
            visit(m, [])


# -- the per-sample arithmetic on the host (the source compiled as plain C++) ----------------------
_HARNESS = r"""
#include <cstdio>
#include <vector>
#include KERNEL
// stdin: Prm bytes | int ngeo | ngeo doubles | Inp bytes | N floats U | N*K floats noise (time-major)
//        | int nvg | nvg floats (the cost-to-go grid)
int main() {
  Prm P; Inp I; int ngeo;
  if (fread(&P, sizeof P, 1, stdin) != 1 || fread(&ngeo, 4, 1, stdin) != 1) return 2;
  std::vector<double> gd(ngeo);
  if (fread(gd.data(), 8, ngeo, stdin) != (size_t)ngeo || fread(&I, sizeof I, 1, stdin) != 1) return 2;
  std::vector<float> U(P.N), noise((size_t)P.N * P.K);
  if (fread(U.data(), 4, P.N, stdin) != (size_t)P.N || fread(noise.data(), 4, noise.size(), stdin) != noise.size())
    return 2;
  int nvg;
  if (fread(&nvg, 4, 1, stdin) != 1) return 2;
  std::vector<float> vg(nvg > 0 ? nvg : 1);
  if (nvg > 0 && fread(vg.data(), 4, nvg, stdin) != (size_t)nvg) return 2;
  const int M = P.M, NZ = P.NZ;
  std::vector<float> g(6 * M + 3 * NZ + 4);  // load_geometry's layout, relative to (x0, y0)
  for (int j = 0; j < M; ++j) {
    g[j] = (float)(gd[j] - I.x0); g[M + j] = (float)(gd[M + j] - I.y0);
    for (int r = 2; r < 6; ++r) g[r * M + j] = (float)gd[r * M + j];
  }
  for (int j = 0; j < NZ; ++j) {
    g[6 * M + j] = (float)(gd[6 * M + j] - I.x0); g[6 * M + NZ + j] = (float)(gd[6 * M + NZ + j] - I.y0);
    g[6 * M + 2 * NZ + j] = (float)gd[6 * M + 2 * NZ + j];
  }
  g[6 * M + 3 * NZ] = (float)(gd[6 * M + 3 * NZ] - I.x0); g[6 * M + 3 * NZ + 1] = (float)(gd[6 * M + 3 * NZ + 1] - I.y0);
  g[6 * M + 3 * NZ + 2] = (float)(gd[6 * M + 3 * NZ + 2] - I.x0); g[6 * M + 3 * NZ + 3] = (float)(gd[6 * M + 3 * NZ + 3] - I.y0);
  Geo geo; geo.bind(g.data(), M, NZ);
  for (int k = 0; k < P.K; ++k) {
    NoiseArray na{noise.data(), P.K, P.N, k, true};
    printf("%.9g\n", rollout_sample(P, geo, U.data(), I.psi0, I.wx, I.wy, I.seg0, I.s0, na, (float*)0, k, (float*)0, 0,
                                    vg.data(), I.phi0, I.u_prev));
  }
  return 0;
}
"""


_FORMS = (("default", []), ("segreg0", ["-DMPPI_SEGREG=0"]), ("rot0", ["-DMPPI_ROT=0", "-DMPPI_SEGREG=0"]))


@pytest.fixture(scope="module")
def host_kernels(tmp_path_factory):
    """The harness compiled once per form of the source (the costs are data, not code)."""
    d = tmp_path_factory.mktemp("host_kernel")
    src = os.path.join(CORE, "kernels", fused_params.KERNEL_FILE)
    (d / "h.cpp").write_text(_HARNESS.replace("KERNEL", f'"{src}"'))
    exes = {}
    for name, flags in _FORMS:
        exes[name] = d / name
        subprocess.run(["g++", "-O2", "-std=c++17", "-Wno-unknown-pragmas", *flags, "-o", str(exes[name]),
                        str(d / "h.cpp")], check=True, capture_output=True, timeout=120)
    return exes


# every row of the cost-term table (core/terms.py) that the kernel claims, on its own (the grid's term above)
_TERM_COSTS = ["term:" + t.feature for t in TERMS if "kernel" in t.engines and "value_grid" not in t.needs]


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
@pytest.mark.parametrize("cost", ["pursuit", "complex", "robust", "track_only", "robust_final", "stop_final",
                                  "ctg", "ctg_peak", "ctg_final", "robust_margin", "robust_approach", "robust_hairpin",
                                  "roll", "roll_bank", "roll_rate"]
                         + _TERM_COSTS)
def test_host_rollout_variants_match_numpy_and_each_other(host_kernels, cost):
    """The rollout of mppi_fused.cu compiled on the host, in its three forms -- the heading as a unit
    vector turned by angle addition (MPPI_ROT=1) with the target's segment in registers (MPPI_SEGREG=1;
    the source's defaults), the segment read every step (MPPI_SEGREG=0), and sincos of the heading
    every step with the segment read every step (MPPI_ROT=0 MPPI_SEGREG=0, the earlier kernel) --
    against the float64 NumPy rollout costs on the same noise; the segment cache changes no bit.
    ``*_final``: the last leg's end inside the horizon, so most rollouts complete the task (the robust
    preset's completion "hold", and "stop"). ``ctg*``: robust with the cost_to_go term on a coarse grid of the
    path in the wind (``ctg_peak``: before a grid, the peak alone; ``ctg_final``: most rollouts complete).
    ``robust_margin``: ``plan_margin`` 0.2 with a plan partly beyond a_max (the samples clip to a_plan for the
    control cost, the kinematics to a_max).
    ``robust_approach``: a start off the path 10.6 m from waypoint 1, the target still on it, heading for the
    first leg ahead of it (the target is taken along where a rollout's circle meets the leg). ``robust_hairpin``:
    an out-and-back with its return leg 3 m beside the first, the vehicle between them, nearer the return leg,
    the target on the first (the nearest-leg window leaves the return leg out).
    ``roll``: the rollouts' roll model (0.5 s, 60 deg/s) from 12 m/s^2 flown now; ``roll_bank``: a 30-deg bank
    limit and no rate limit from -8 m/s^2; ``roll_rate``: the command-rate term with the roll model, from a last
    command of 5 m/s^2 (both carried in the inputs: the bank angle, the previous command).
    Positions are 10 km from the origin, so the grid's origin is made relative like the geometry."""
    import numpy as np

    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.core.costs import cost_from_config
    from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
    from mppi_guidance_ros.core.path import TargetState

    scn = load_scenario("trapezoid_pursuit", preset="paper")
    cfg = MPPIConfig(samples=3000, horizon=100, control_dt=0.01, lambda_=1000.0, noise_sigma=10.0, nu=1000.0,
                     control_weight=0.01, a_max=30.0)
    spec = ({"cost": "weights", "heading_error": {"weight": 1.0, "reference": "track"}} if cost == "track_only"
            else {"cost": "wind_track"} if cost == "robust_final" else {"cost": "wind_track", "completion": "stop"}
            if cost == "stop_final" else {"cost": "wind_track", "cost_to_go": {"weight": 3.0}} if cost.startswith("ctg")
            else {"cost": "wind_track"} if cost in ("robust_margin", "robust_approach", "robust_hairpin", "roll",
                                                    "roll_bank")
            else {"cost": "wind_track", "command_rate": 0.05} if cost == "roll_rate"
            else term(cost[5:]).example
            if cost.startswith("term:") else {"cost": cost})   # track_only: the nearest
    # segment for the heading alone
    if cost == "robust_margin":
        cfg = MPPIConfig(**{**vars(cfg), "plan_margin": 0.2})
    roll = {"roll": dict(roll_time_constant=0.5, roll_rate_max_deg=60.0), "roll_rate": dict(roll_time_constant=0.5),
            "roll_bank": dict(roll_time_constant=0.3, roll_max_deg=30.0)}.get(cost)
    if roll:
        cfg = MPPIConfig(**{**vars(cfg), **roll})
    a0 = {"roll": 12.0, "roll_bank": -8.0, "roll_rate": 3.0}.get(cost, 0.0)
    cm = cost_from_config(spec, scn.airspeed, scn.look_ahead, 2.0)
    cm.terminal_weight = 2.0
    ref = MPPI(cfg, cm, scn.path, scn.airspeed, scn.look_ahead, device="cpu", seed=0, backend="array")
    rng = np.random.default_rng(4)
    state, target, wind = (26.0, 12.0, 2.0344), TargetState(1, 16.0), (0.5, -0.3)
    if cost.endswith("_final"):  # 9 m before the final waypoint (0, 20), the target on the last leg's end
        state, target = (9.0, 20.4, math.pi - 0.05), TargetState(2, scn.path.length[2])
    if cost == "robust_approach":
        state, target = (8.0, -7.0, 1.2), TargetState(0, 0.0)
    if cost == "robust_hairpin":
        from mppi_guidance_ros.core.path import Path  # noqa: PLC0415

        ref = MPPI(cfg, cm, Path([[0.0, 0.0], [30.0, 0.0], [30.0, 3.0], [0.0, 3.0]]), scn.airspeed, scn.look_ahead,
                   device="cpu", seed=0, backend="array")
        state, target = (10.0, 2.2, 0.0), TargetState(0, 10.0 + math.sqrt(25.0 - 2.2 ** 2))
    u = rng.normal(0.0, 5.0, cfg.horizon).astype(np.float32).astype(np.float64)
    if cost == "robust_margin":
        u = np.clip(rng.normal(0.0, 30.0, cfg.horizon), -cfg.a_plan, cfg.a_plan).astype(np.float32).astype(np.float64)
        assert np.sum(np.abs(u) > cfg.a_max) >= 10
    noise = rng.normal(0.0, 10.0, (cfg.horizon, cfg.samples)).astype(np.float32).astype(np.float64)
    if cost.startswith("ctg"):
        from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid  # noqa: PLC0415
        from mppi_guidance_ros.core.path import Path  # noqa: PLC0415

        shift = np.array([1e4, -1e4])   # far from the origin: float32 positions only after the shift
        path = Path(scn.path.waypoints + shift)
        ref = MPPI(cfg, cm, path, scn.airspeed, scn.look_ahead, device="cpu", seed=0, backend="array")
        state = (state[0] + shift[0], state[1] + shift[1], state[2])
        if cost == "ctg_final":
            state, target = (9.0 + shift[0], 20.4 + shift[1], math.pi - 0.05), TargetState(2, path.length[2])
        ref.value_grid = PEAK_ONLY if cost == "ctg_peak" else value_grid(
            path, wind, scn.airspeed, cfg.a_max, scn.look_ahead, CostToGoSettings(cell=1.0, heading_cell=30.0,
                                                                                 margin=4.0))
    if cost == "roll_rate":
        ref.last_command = 5.0
    S_ref, _ = ref.rollout_costs(state, target, wind, u, noise, a0)
    prm, geo = fused_params.build_parameters(ref)
    assert int(prm[0]["roll"]) == bool(roll) and (float(prm[0]["w_rate"]) > 0) == (cost in ("roll_rate",
                                                                                            "term:command_rate"))
    holds = cost in ("robust", "robust_final", "robust_margin", "robust_approach", "robust_hairpin", "roll", "roll_bank",
                     "roll_rate") \
        or cost.startswith("ctg")
    assert cost.startswith("term:") or int(prm[0]["hold"]) == holds
    assert float(prm[0]["a_plan"]) == pytest.approx(cfg.a_plan)
    assert (float(prm[0]["w_ctg"]) == 3.0) == cost.startswith("ctg")
    assert (int(prm[0]["g_nx"]) > 0) == (cost in ("ctg", "ctg_final"))
    vg = fused_params.value_grid_array(ref)
    vg = np.zeros(0, np.float32) if vg is None else vg
    inp = np.zeros(1, fused_params.INP_DTYPE)
    inp[0] = (state[0], state[1], state[2], target.s, wind[0], wind[1], target.seg, 0, 0, math.atan(a0 / G0),
              ref.last_command, 0)
    blob = (prm.tobytes() + np.int32(geo.size).tobytes() + geo.astype(np.float64).tobytes() + inp.tobytes()
            + u.astype(np.float32).tobytes() + noise.astype(np.float32).tobytes()
            + np.int32(vg.size).tobytes() + vg.tobytes())
    out = {}
    for name, _ in _FORMS:
        res = subprocess.run([str(host_kernels[name])], input=blob, capture_output=True, check=True, timeout=120)
        out[name] = np.array(res.stdout.split(), dtype=np.float64)
    assert out["default"].shape == S_ref.shape
    np.testing.assert_array_equal(out["segreg0"], out["default"])
    scale = np.abs(S_ref) + 1e-3 * np.mean(np.abs(S_ref))
    for name in ("default", "rot0"):
        rel = np.abs(out[name] - S_ref) / scale
        assert np.median(rel) < 1e-5 and rel.max() < 5e-4, (name, np.median(rel), rel.max())
    rel = np.abs(out["default"] - out["rot0"]) / scale
    assert np.median(rel) < 1e-5, np.median(rel)


_NOISE_HARNESS = r"""
#include <cstdio>
#include KERNEL
#include <vector>
// stdin: Prm bytes. stdout: the noise (time-major, N x K) of NoisePhilox as the kernels construct it and use it
// (sample_noise: gen_noise's, smoothed with P.nz_c).
int main() {
  Prm P;
  if (fread(&P, sizeof P, 1, stdin) != 1) return 2;
  std::vector<float> out((size_t)P.N * P.K);
  for (int k = 0; k < P.K; ++k) {
    NoisePhilox nph{(unsigned)k, 5u, 0u, P.seed_lo, P.seed_hi, P.sigma, saturated_noise(P, k), saturated_steps(P, k)};
    sample_noise(P, nph, out.data() + k, (unsigned long long)P.K);
  }
  for (float v : out) printf("%.9g\n", v);
  return 0;
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
@pytest.mark.parametrize("saturated, prefixes, margin, corr", [(False, 0, 0.0, 0.0), (True, 0, 0.0, 0.0),
                                                           (True, 2, 0.0, 0.0), (False, 1, 0.0, 0.0),
                                                           (True, 2, 0.2, 0.0), (False, 0, 0.0, 0.8), (True, 1, 0.0, 0.6)])
def test_host_kernel_noise_is_the_philox_stream_with_the_saturated_samples_in_front(tmp_path, saturated, prefixes,
                                                                                    margin, corr):
    """mppi_fused.cu's noise source on the host: the Philox stream of core.philox for every sample, except
    that with ``saturated_samples`` samples 0 and 1 are +-2 a_max at every step and with ``saturated_prefixes``
    the next pairs are +-2 a_max for their first j N // (P + 1) steps and 0 after them
    (core.mppi.saturated_columns), what the jit and array backends draw too; with ``plan_margin`` +-2 a_plan.
    With ``noise_correlation`` the Gaussian samples are smoothed along time (array_engine.correlate), the
    saturated ones are not."""
    import numpy as np

    from mppi_guidance_ros.core import load_scenario
    from mppi_guidance_ros.core.costs import cost_from_config
    from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig, saturated_columns
    from mppi_guidance_ros.core.philox import noise_np

    scn = load_scenario("trapezoid_pursuit", preset="fast")
    from mppi_guidance_ros.core.array_engine import correlate

    cfg = MPPIConfig(samples=9, horizon=10, noise_sigma=3.0, a_max=25.0, saturated_samples=saturated,
                     saturated_prefixes=prefixes, plan_margin=margin, noise_correlation=corr)
    full = 2.0 * cfg.a_plan   # 50 without a margin
    cm = cost_from_config({"cost": "wind_track"}, scn.airspeed, scn.look_ahead, 2.0)
    m = MPPI(cfg, cm, scn.path, scn.airspeed, scn.look_ahead, device="cpu", seed=123, backend="array")
    prm, _ = fused_params.build_parameters(m)
    assert int(prm[0]["n_sat"]) == (2 if saturated else 0) and int(prm[0]["n_pre"]) == prefixes
    src = os.path.join(CORE, "kernels", fused_params.KERNEL_FILE)
    (tmp_path / "n.cpp").write_text(_NOISE_HARNESS.replace("KERNEL", f'"{src}"'))
    subprocess.run(["g++", "-O2", "-std=c++17", "-Wno-unknown-pragmas", "-o", str(tmp_path / "n"),
                    str(tmp_path / "n.cpp")], check=True, capture_output=True, timeout=120)
    res = subprocess.run([str(tmp_path / "n")], input=prm.tobytes(), capture_output=True, check=True, timeout=60)
    got = np.array(res.stdout.split(), dtype=np.float64).reshape(cfg.horizon, cfg.samples)
    want = noise_np(123, 5, cfg.samples, cfg.horizon, cfg.noise_sigma)
    if corr:
        correlate(want, corr)
    n = cfg.n_saturated
    want[:, :n] = saturated_columns(cfg)
    if saturated:
        np.testing.assert_array_equal(got[:, :2], np.broadcast_to([full, -full], (cfg.horizon, 2)))
    if prefixes:   # the first pair: 10 // (P + 1) steps of the full turn, then nothing (the nominal)
        steps = 10 // (prefixes + 1)
        k = 2 if saturated else 0
        np.testing.assert_array_equal(got[:, k], [full] * steps + [0.0] * (10 - steps))
        np.testing.assert_array_equal(got[:, k + 1], [-full] * steps + [0.0] * (10 - steps))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def _nvrtc():
    """libnvrtc (the CUDA toolkit's or the nvidia-cuda-nvrtc wheel's), or None."""
    import ctypes  # noqa: PLC0415
    import ctypes.util  # noqa: PLC0415
    import glob  # noqa: PLC0415
    import site  # noqa: PLC0415

    names = [ctypes.util.find_library("nvrtc")] + sorted(
        p for d in site.getsitepackages() + [site.getusersitepackages()]
        for p in glob.glob(os.path.join(d, "nvidia", "cuda_nvrtc", "lib", "libnvrtc.so*")))
    for n in names:
        if n:
            try:
                return ctypes.CDLL(n)
            except OSError:
                continue
    return None


@pytest.mark.skipif(_nvrtc() is None, reason="NVRTC not found (the CUDA toolkit or pip nvidia-cuda-nvrtc-cu12)")
@pytest.mark.parametrize("fast_math", [False, True])
@pytest.mark.parametrize("module", ["single", "batched"])
def test_the_shipped_kernels_compile_with_nvrtc_without_a_gpu(module, fast_math):
    """NVRTC compiles without a device: both modules, every kernel the host instantiates, the host's
    options, for sm_90 (H100/H200), with no warning. (Catches a CUDA-only compile error in code the
    plain-C++ build cannot see, e.g. the warp reductions, before a GPU run.)"""
    import ctypes  # noqa: PLC0415

    from mppi_guidance_ros.core.campaign import batched_cuda  # noqa: PLC0415

    lib = _nvrtc()
    if module == "single":
        src = fused_params.kernel_source()
        names = ([f"mppi_iter<{m}>" for m in range(5)] + ["gen_noise"]
                 + [f"mppi_group<{g},{m}>" for g in fused_params.GROUPS[1:] for m in (0, 2, 3)])
    else:
        src = fused_params.kernel_source() + "\n" + batched_cuda.batched_source()
        names = ["mppi_batched<0>", "mppi_batched<1>"]
    prog = ctypes.c_void_p()
    assert lib.nvrtcCreateProgram(ctypes.byref(prog), src.encode(), b"mppi.cu", 0, None, None) == 0
    for n in names:
        assert lib.nvrtcAddNameExpression(prog, n.encode()) == 0
    opts = [b"--gpu-architecture=compute_90"] + [o.encode() for o in fused_params.compile_options(fast_math)]
    rc = lib.nvrtcCompileProgram(prog, len(opts), (ctypes.c_char_p * len(opts))(*opts))
    size = ctypes.c_size_t()
    lib.nvrtcGetProgramLogSize(prog, ctypes.byref(size))
    buf = ctypes.create_string_buffer(size.value)
    lib.nvrtcGetProgramLog(prog, buf)
    log = buf.value.decode(errors="replace")
    lib.nvrtcDestroyProgram(ctypes.byref(prog))
    assert rc == 0, log[:4000]
    assert "warning" not in log, log[:4000]


def test_preparing_the_kernel_backend_compiles_the_module_not_only_makes_it(monkeypatch):
    """CuPy compiles a RawModule at its first use, not when it is made: a node prepares its backend before it
    subscribes (nodes/mppi_controller.py), so ``prepare_backend`` must use the module; else the first start on a
    machine compiles it at the first path, with the vehicle already flying."""
    from mppi_guidance_ros.core import fused_params, mppi

    used = []

    class Module:
        def get_function(self, name):
            used.append(name)
            return object()

    def made(fast_math, defines=()):
        used.append(("made", fast_math, tuple(defines)))
        return Module()

    monkeypatch.setattr(fused_params, "compiled_module", made)
    mppi.prepare_backend("kernel")
    assert used == [("made", False, ()), "gen_noise"]
