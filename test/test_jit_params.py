"""The jit backend's parameter vectors (``core/jit/params.py``): the table is the packer's and the kernels' layout.

The kernels read every field through a constant generated from the table (``FP_LAM``, ``IP_K``, ...), the
packer writes every field at the table's slot, each from its source: the config, the cost, the path, the
seed, the iteration's inputs or the cost-to-go grid. Numba is not needed here (the packer is NumPy).
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from mppi_guidance_ros.core import philox
from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, value_grid
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.jit import params
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path, TargetState

V, R_LA, GAIN = 11.0, 4.0, 1.5
ZIG = Path([[0, 0], [6, 0], [9, 5], [14, 5], [16, 0], [24, 2], [27, 6]])
ZONES = [[10.0, 1.0, 2.0], [25.0, 12.0, 3.0]]
COST = {"cost": "weights", "path_distance": 1.25, "target_distance": 0.375, "pursuit_effort": 0.0625,
        "control_effort": 0.03125, "command_rate": 0.1875, "terminal_weight": 2.5, "completion": "hold",
        "heading_error": {"weight": 0.875, "reference": "track", "form": "squared"},
        "progress": {"weight": 1.75, "reference": "target"}, "corridor": {"weight": 6.5, "width": 0.625},
        "keep_out": {"penalty": 500.0, "zones": ZONES},
        "cost_to_go": {"weight": 3.5, "cell": 1.0, "heading_cell": 30.0, "margin": 4.0, "peak_substeps": 3}}
STATE, TARGET, WIND, ITERATION = (1.5, -2.5, 0.75), TargetState(3, 1.25), (0.5, -1.25), 2 ** 32 + 9


def _mppi():
    cfg = MPPIConfig(samples=57, horizon=13, control_dt=0.03, lambda_=7.5, noise_sigma=4.5, nu=250.0,
                     control_weight=0.002, a_max=21.0, plan_margin=0.25, saturated_samples=True,
                     saturated_prefixes=2, noise_correlation=0.5, roll_time_constant=0.4, roll_rate_max_deg=45.0, roll_max_deg=50.0)
    return MPPI(cfg, cost_from_config(COST, V, R_LA, GAIN), ZIG, V, R_LA, device="cpu", seed=2 ** 33 + 7,
                backend="array")


def _expected(m, grid):
    """Every field's value, from the config, the cost, the path, the seed, the inputs and the grid."""
    c, cm = m.config, m.cost
    key0, key1 = philox.split64(m.seed)
    it_lo, it_hi = philox.split64(ITERATION)
    floats = dict(x0=1.5, y0=-2.5, psi0=0.75, s0=1.25, wx=0.5, wy=-1.25, dt=0.03, dtV=0.03 / V, Vdt=V * 0.03,
                  R2=R_LA ** 2, a_max=21.0, a_plan=21.0 * 1.25, sigma=4.5, lam=7.5, ctrl_w=0.002,
                  nu_c=0.5 * (1.0 - 1.0 / 250.0), w_path=1.25, w_target=0.375, w_head=0.875,
                  w_purs=0.0625 / cm.t_go, purs_scale=cm.pursuit_scale, w_ctrl=0.03125, w_term=2.5, ko_pen=500.0,
                  w_prog=1.75, cost_V=V, w_corr=6.5, corr_d0=0.625,
                  w_ctg=3.5, g_x0=grid.x0, g_y0=grid.y0, g_inv=1.0 / grid.cell, g_cap=grid.cap,
                  a0=2.5, u_prev=-3.25, w_rate=0.1875, roll_k=-math.expm1(-0.03 / 0.4),
                  roll_rate=math.radians(45.0) * 0.03, roll_max=math.radians(50.0), nz_c=0.5, nz_b=math.sqrt(0.75))
    ints = dict(K=57, N=13, M=ZIG.n_segments, NZ=len(ZONES), seg0=3, key0=key0, key1=key1, it_lo=it_lo,
                it_hi=it_hi, head_los=0, head_sq=1, taylor=int(21.0 * 0.03 / V <= 1.0), ext_noise=1, store_noise=0,
                store_roll=1, head_course=1, prog_target=1, prof=0, n_sat=2, head_track=1, hold=1,
                g_P=grid.shape[0], g_nx=grid.shape[1], g_ny=grid.shape[2], n_pre=2, g_sub=3, roll=1)
    assert c.a_plan == floats["a_plan"] and cm.cost_to_go_settings.peak_substeps == ints["g_sub"]
    return floats, ints


@pytest.fixture(scope="module")
def grid():
    return value_grid(ZIG, WIND, V, 21.0, R_LA, CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0))


def test_the_slot_constants_are_the_tables_slots():
    assert params.FP_SLOT == {n: i for i, n in enumerate(params.FLOAT_FIELDS)}
    assert params.IP_SLOT == {n: i for i, n in enumerate(params.INT_FIELDS)}
    assert len(params.SLOT_CONSTANTS) == len(params.FLOAT_FIELDS) + len(params.INT_FIELDS)
    for n, i in params.FP_SLOT.items():
        assert getattr(params, f"FP_{n.upper()}") == i
    for n, i in params.IP_SLOT.items():
        assert getattr(params, f"IP_{n.upper()}") == i
    assert params.FP_LAM == params.FLOAT_FIELDS.index("lam") and params.IP_K == 0
    assert set(params.STEP_FIELDS) | set(params.GRID_FIELDS) <= set(params.FLOAT_FIELDS) | set(params.INT_FIELDS)


def test_every_field_is_packed_at_its_slot_from_its_source(grid):
    m = _mppi()
    m.value_grid = grid
    want_f, want_i = _expected(m, grid)
    assert set(want_f) == set(params.FLOAT_FIELDS) and set(want_i) == set(params.INT_FIELDS)
    fp, ip, geo = params.build_parameters(m, STATE, TARGET, WIND, ITERATION, ext_noise=True, store_roll=True,
                                          a0=2.5, u_prev=-3.25)
    assert fp.dtype == np.float64 and ip.dtype == np.int64
    assert fp.shape == (len(params.FLOAT_FIELDS),) and ip.shape == (len(params.INT_FIELDS),)
    for n, v in want_f.items():
        assert fp[params.FP_SLOT[n]] == v, n
    for n, v in want_i.items():
        assert ip[params.IP_SLOT[n]] == v, n
    M, NZ = ZIG.n_segments, len(ZONES)
    assert geo.shape == (6 * M + 3 * NZ + 2,)
    np.testing.assert_array_equal(geo[:M], ZIG.start[:, 0])
    np.testing.assert_array_equal(geo[6 * M + 2 * NZ:6 * M + 3 * NZ], [4.0, 9.0])   # the zones' radii squared
    np.testing.assert_array_equal(geo[-2:], ZIG.waypoints[-1])


def test_the_per_call_writers_set_their_fields_and_no_other():
    """write_step sets the iteration's inputs, write_grid the cost-to-go fields: on arrays of a sentinel,
    exactly the fields of STEP_FIELDS and GRID_FIELDS change."""
    def written(fp, ip):
        return ({n for n, i in params.FP_SLOT.items() if not math.isnan(fp[i])}
                | {n for n, i in params.IP_SLOT.items() if ip[i] != -7})

    m = _mppi()
    fp, ip = np.full(len(params.FLOAT_FIELDS), np.nan), np.full(len(params.INT_FIELDS), -7, dtype=np.int64)
    params.write_step(fp, ip, STATE, TARGET, WIND, ITERATION)
    assert written(fp, ip) == set(params.STEP_FIELDS)
    assert (fp[params.FP_PSI0], ip[params.IP_SEG0], ip[params.IP_EXT_NOISE]) == (0.75, 3, 0)


def test_the_grid_fields_follow_the_grid(grid):
    def fresh():
        return np.full(len(params.FLOAT_FIELDS), np.nan), np.full(len(params.INT_FIELDS), -7, dtype=np.int64)

    m = _mppi()
    m.value_grid = grid
    fp, ip = fresh()
    vg = params.write_grid(fp, ip, m)
    assert {n for n in params.FLOAT_FIELDS if not math.isnan(fp[params.FP_SLOT[n]])} \
        | {n for n in params.INT_FIELDS if ip[params.IP_SLOT[n]] != -7} == set(params.GRID_FIELDS)
    np.testing.assert_array_equal(vg, np.asarray(grid.J, dtype=np.float64).ravel())
    # before the path's first grid: the peak alone (the weight, no grid); without the term: nothing
    for g, w in ((PEAK_ONLY, 3.5), (None, 0.0)):
        m.value_grid = g
        fp, ip = fresh()
        params.write_grid(fp, ip, m)
        assert fp[params.FP_W_CTG] == w and ip[params.IP_G_NX] == 0


def test_a_field_the_packer_lacks_or_the_table_lacks_is_refused(monkeypatch):
    m = _mppi()
    real = params.config_fields

    def drop_lam(mm):
        floats, ints = real(mm)
        del floats["lam"]
        return floats, {**ints, "spare": 1}

    monkeypatch.setattr(params, "config_fields", drop_lam)
    with pytest.raises(RuntimeError, match=r"missing \['lam'\]"):
        params.build_parameters(m, STATE, TARGET, WIND, 0)
    monkeypatch.setattr(params, "config_fields", lambda mm: (real(mm)[0], {**real(mm)[1], "spare": 1}))
    with pytest.raises(RuntimeError, match=r"not in the table \['spare'\]"):
        params.build_parameters(m, STATE, TARGET, WIND, 0)


def test_without_numba_the_backend_is_unavailable_and_auto_flies_the_array_path():
    """Where numba does not import, the backend's modules still import: NUMBA_OK is false with the reason,
    backend auto flies the array path, backend jit and compile_kernel are refused."""
    code = """
import sys
sys.modules["numba"] = None   # import numba raises ImportError
from mppi_guidance_ros.core import mppi_jit
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import cost_from_config
from mppi_guidance_ros.core.mppi import MPPI, MPPIConfig
from mppi_guidance_ros.core.path import Path
ok, why = mppi_jit.numba_status()
assert not ok and not mppi_jit.NUMBA_OK and why.startswith("numba is not importable ("), why
args = (MPPIConfig(samples=40, horizon=8), cost_from_config("pursuit", 10.0, 5.0, 2.0), Path([[0, 0], [20, 0]]), 10.0, 5.0)
assert MPPI(*args, device="cpu").backend == "array"
try:
    MPPI(*args, device="cpu", backend="jit")
    raise SystemExit("backend jit without numba was not refused")
except ConfigError as exc:
    assert "'jit' needs numba" in str(exc), exc
try:
    mppi_jit.compile_kernel()
    raise SystemExit("compile_kernel without numba did not raise")
except RuntimeError as exc:
    assert str(exc) == why
print("degraded")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "degraded", out.stdout + out.stderr
