"""The jit backend's parameters: one float64 and one int64 vector per iteration (one compiled signature for
every configuration), their layout as a table, and the packer.

A field's slot is its position in :data:`FLOAT_FIELDS` / :data:`INT_FIELDS`. The kernels (:mod:`.rollout`)
read each through its constant ``FP_<FIELD>`` / ``IP_<FIELD>`` (``FP_LAM``, ``IP_K``, generated below from
the table; numba compiles a module's integer globals as constants). :func:`build_parameters` packs them:
:func:`config_fields` every field that follows the ``MPPI``'s config, cost, path and seed (by the config's
field names), :func:`write_step` the iteration's inputs and :func:`write_grid` the cost-to-go grid, the
last two also in place on every call (:meth:`JitMPPI._params <.solver.JitMPPI._params>`).
"""

from __future__ import annotations

import numpy as np

from ..cost_to_go import PEAK_ONLY
from ..philox import split64
from ..array_engine import model_fields
from ..terms import kernel_fields

# The parameter vectors: one float64 and one int64 array (one compiled signature for everything). This table
# is their layout (a field's slot is its position); the kernels read the fields through the constants
# FP_<FIELD> / IP_<FIELD> generated from it (compile-time constants for numba), build_parameters packs them.
FLOAT_FIELDS = (
    "x0", "y0", "psi0", "s0", "wx", "wy",   # the iteration's state, target arc length, wind (write_step)
    "dt", "dtV", "Vdt", "R2", "a_max", "sigma", "lam", "ctrl_w", "nu_c",   # MPPIConfig, airspeed, look-ahead
    "w_path", "w_target", "w_head", "w_purs", "purs_scale", "w_ctrl", "w_term", "ko_pen", "w_prog", "cost_V",
    "w_corr", "corr_d0",   # the cost terms' fields (core/terms.py: kernel_fields)
    "w_ctg", "g_x0", "g_y0", "g_inv", "g_cap",   # the cost-to-go term and its grid (write_grid)
    "a_plan",
    "a0", "roll_k", "roll_rate", "roll_max",   # the rollouts' vehicle: the flown acceleration now (write_step), its model
    "w_rate", "u_prev",   # the command-rate term and the command given last (write_step)
    "nz_c", "nz_b")   # smoothed sampling: the noise's autoregression e_t = nz_c e_(t-1) + nz_b n_t
INT_FIELDS = (
    "K", "N", "M", "NZ",   # samples, horizon, path segments, keep-out zones
    "seg0", "key0", "key1", "it_lo", "it_hi",   # the target's segment, the seed, the iteration (Philox key, counter)
    "head_los", "head_sq", "taylor",
    "ext_noise", "store_noise", "store_roll",   # noise passed in, noise and rollouts kept (write_step)
    "head_course", "prog_target", "prof", "n_sat", "head_track", "hold",
    "g_P", "g_nx", "g_ny",   # the cost-to-go grid's shape (write_grid; g_nx = 0: no grid)
    "n_pre", "g_sub", "roll")
FP_SLOT = {n: i for i, n in enumerate(FLOAT_FIELDS)}
IP_SLOT = {n: i for i, n in enumerate(INT_FIELDS)}
SLOT_CONSTANTS = {**{f"FP_{n.upper()}": i for n, i in FP_SLOT.items()},
                  **{f"IP_{n.upper()}": i for n, i in IP_SLOT.items()}}
if len(FP_SLOT) != len(FLOAT_FIELDS) or len(IP_SLOT) != len(INT_FIELDS) \
        or len(SLOT_CONSTANTS) != len(FLOAT_FIELDS) + len(INT_FIELDS):  # pragma: no cover - a table edit
    raise ImportError("jit.params: the table names a field twice")
globals().update(SLOT_CONSTANTS)
# The fields that write_step and write_grid set on every call; build_parameters packs the others from the config.
STEP_FIELDS = ("x0", "y0", "psi0", "s0", "wx", "wy", "seg0", "it_lo", "it_hi", "ext_noise", "store_noise",
               "store_roll", "a0", "u_prev")
GRID_FIELDS = ("w_ctg", "g_x0", "g_y0", "g_inv", "g_cap", "g_P", "g_nx", "g_ny")
NO_GRID = np.zeros(1)   # the kernel's grid argument where it has no grid (g_nx = 0)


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
                  sigma=c.noise_sigma, lam=c.lambda_, ctrl_w=c.control_weight, nu_c=0.5 * (1.0 - 1.0 / c.nu))
    ints = dict(K=c.samples, N=c.horizon, M=path.n_segments, NZ=len(zones), key0=seed_lo, key1=seed_hi,
                taylor=int(c.a_max * c.control_dt / m.airspeed <= 1.0), prof=0,
                n_sat=2 if c.saturated_samples else 0, n_pre=c.saturated_prefixes,
                g_sub=cm.cost_to_go_settings.peak_substeps)
    # the rollouts' model and the cost terms' fields (array_engine.model_fields, core/terms.py), as the CUDA kernel's
    for k, v in {**model_fields(c), **kernel_fields(cm)}.items():
        if k in FP_SLOT:
            floats[k] = v
        elif k in IP_SLOT:
            ints[k] = v
    return floats, ints


def _pack(fields, slots, values, dtype):
    want = set(fields) - set(STEP_FIELDS) - set(GRID_FIELDS)
    if values.keys() != want:
        raise RuntimeError(f"jit.params: config_fields and the table disagree: missing "
                           f"{sorted(want - values.keys())}, not in the table {sorted(values.keys() - want)}")
    out = np.zeros(len(fields), dtype=dtype)
    for k, v in values.items():
        out[slots[k]] = v
    return out


def write_step(fp, ip, state, target, wind, iteration: int, ext_noise=False, store_noise=False, store_roll=False,
               a0: float = 0.0, u_prev: float = 0.0):
    """The fields of one iteration's inputs (:data:`STEP_FIELDS`), in place."""
    fp[FP_X0], fp[FP_Y0], fp[FP_PSI0], fp[FP_A0] = float(state[0]), float(state[1]), float(state[2]), float(a0)
    fp[FP_U_PREV] = float(u_prev)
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
        return NO_GRID
    fp[FP_W_CTG], fp[FP_G_X0], fp[FP_G_Y0] = m.cost.cost_to_go, g.x0, g.y0
    fp[FP_G_INV], fp[FP_G_CAP] = 1.0 / g.cell, g.cap
    ip[IP_G_P], ip[IP_G_NX], ip[IP_G_NY] = g.shape
    return g.flat(np, np.float64)


def build_parameters(m, state, target, wind, iteration: int, ext_noise=False, store_noise=False,
                     store_roll=False, a0: float = 0.0, u_prev: float = 0.0):
    """The float64 / int64 parameter vectors and the geometry of an ``MPPI`` for one iteration."""
    floats, ints = config_fields(m)
    fp = _pack(FLOAT_FIELDS, FP_SLOT, floats, np.float64)
    ip = _pack(INT_FIELDS, IP_SLOT, ints, np.int64)
    write_step(fp, ip, state, target, wind, iteration, ext_noise, store_noise, store_roll, a0, u_prev)
    write_grid(fp, ip, m)
    cm, path = m.cost, m.path
    z = np.asarray(_zones(cm), dtype=np.float64).reshape(-1, 3)
    geo = np.concatenate([path.start[:, 0], path.start[:, 1], path.direction[:, 0], path.direction[:, 1],
                          path.length, path.heading, z[:, 0], z[:, 1], z[:, 2] * z[:, 2],
                          path.waypoints[-1]]).astype(np.float64)
    return fp, ip, geo
