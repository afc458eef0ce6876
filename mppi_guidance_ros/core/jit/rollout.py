"""The jit backend's kernels: the blocks of one fused MPPI iteration (:func:`_blocks`: noise, rollout, costs,
block partials) and their serial combine (:func:`_combine`); :func:`compile_kernel` compiles or loads them.

Numba's cache checks the source of this file alone, not that of the lane math it inlines
(:mod:`.lanemath`) or the constants it reads (the parameter table of :mod:`.params`, Philox's and the
path's): :data:`SOURCES_STAMP` digests those, the compiled :func:`_compiled_stamp` returns the digest it was
compiled with, and :func:`compile_kernel` compiles afresh where a cached kernel was built from others.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time

import numpy as np

from ..path import LEG_WINDOW, NEAR_TIE_ABS, NEAR_TIE_REL
from ..philox import INV24, M0, M1, MASK32, W0, W1
from ..vehicle import G0
from . import lanemath
from .lanemath import atan2, inline, log_u24, philox4x32_10, sincos, sincospi, wrap_angle
from .numba_env import NUMBA_OK, NUMBA_REASON, njit
from .params import (  # the parameter vectors' slots (compile-time constants)
    FP_A_MAX, FP_A_PLAN, FP_CORR_D0, FP_COST_V, FP_CTRL_W, FP_DT, FP_DTV, FP_G_CAP, FP_G_INV, FP_G_X0, FP_G_Y0,
    FP_KO_PEN, FP_LAM, FP_NU_C, FP_PSI0, FP_PURS_SCALE, FP_R2, FP_S0, FP_SIGMA, FP_VDT, FP_WX, FP_WY, FP_W_CORR,
    FP_W_CTG, FP_W_CTRL, FP_W_HEAD, FP_W_PATH, FP_W_PROG, FP_W_PURS, FP_W_TARGET, FP_W_TERM, FP_X0, FP_Y0,
    IP_EXT_NOISE, IP_G_NX, IP_G_NY, IP_G_P, IP_G_SUB, IP_HEAD_COURSE, IP_HEAD_LOS, IP_HEAD_SQ, IP_HEAD_TRACK,
    IP_HOLD, IP_IT_HI, IP_IT_LO, IP_K, IP_KEY0, IP_KEY1, IP_M, IP_N, IP_NZ, IP_N_PRE, IP_N_SAT, IP_PROF,
    IP_PROG_TARGET, IP_SEG0, IP_STORE_NOISE, IP_STORE_ROLL, IP_TAYLOR, FP_A0, FP_ROLL_K, FP_ROLL_RATE,
    FP_ROLL_MAX, IP_ROLL, FP_W_RATE, FP_U_PREV, FP_NZ_C, FP_NZ_B,
    FLOAT_FIELDS, INT_FIELDS, NO_GRID)

_LOG = logging.getLogger(__name__)
LANES = 32  # samples per block
_U = np.uint64
_S8 = _U(8)

# Rows of a block's scratch vector (each LANES long); the noise and du follow.
(_X, _Y, _HS, _SS, _SDU2, _SUDU, _ACC, _QL, _PX, _PY, _PS, _VV, _Q, _BEST, _DX, _DY, _LOS, _VGX, _VGY,
 _FIN, _SW, _E, _R0, _R1, _QH, _PK, _QX, _QY, _AF, _VP) = range(30)
_NROWS = 30


@inline
def value_at(vg, x, y, psi, gx0, gy0, ginv, P, nx, ny, cap):
    """The cost-to-go grid at one state (``cost_to_go.ValueGrid.lookup``)."""
    fi = (x - gx0) * ginv
    fj = (y - gy0) * ginv
    if not (fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1):
        return cap
    fi = min(fi, nx - 1.000001)
    fj = min(fj, ny - 1.000001)
    i = np.int64(fi)
    j = np.int64(fj)
    a = fi - i
    b = fj - j
    tp = 2.0 * math.pi
    fk = (psi - tp * math.floor(psi / tp)) * (P / tp)
    kf = math.floor(fk)
    c = fk - kf
    k = np.int64(kf) % P
    v = 0.0
    for h in range(2):
        kk = (k + h) % P
        base = kk * (nx * ny) + i * ny + j
        pl = ((1 - a) * (1 - b) * vg[base] + a * (1 - b) * vg[base + ny] + (1 - a) * b * vg[base + 1]
              + a * b * vg[base + ny + 1])
        v += (1.0 - c) * pl if h == 0 else c * pl
    return v


@inline
def kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, taylor, roll, roll_k, roll_rate,
               roll_max):
    """One rollout step of the block's lanes (``dynamics.rollout``): each sample ``ut + noise`` clipped to
    the plan's bound (its ``du`` into ``dub[do:]`` and the lane's control sums), flown clipped to ``a_max``
    along the exact arc with the wind's drift ``(offx, offy)``; the chord factor ``sin(h/2) / (h/2)`` is its
    Taylor series with ``taylor`` (``|h| <= 1``; a constant at each call, so that the loop is branch-free).
    With ``roll`` the command is flown through the roll model from the lane's bank angle (``vehicle.RollDynamics
    .achieved``, which recovers the bank from the acceleration: the same to rounding; ``roll_k`` the lag's factor
    over a step, ``roll_rate`` the bank change a step may make, ``roll_max`` the bank limit [rad]), with the lane
    math's atan2 and sincos; the cost terms price the command."""
    for j in range(LANES):
        v = min(max(nzb[no + j] + ut, -a_plan), a_plan)
        du = v - ut
        v = min(max(v, -a_max), a_max)
        dub[do + j] = du
        w[_SDU2 * LANES + j] += du * du
        w[_SUDU * LANES + j] += ut * du
        w[_VV * LANES + j] = v
        if roll:   # the lane's bank angle phi (row _AF): a = g tan(phi)
            phi = w[_AF * LANES + j]
            d = (min(max(atan2(v, G0), -roll_max), roll_max) - phi) * roll_k
            phi = phi + min(max(d, -roll_rate), roll_rate)
            w[_AF * LANES + j] = phi
            sp, cp = sincos(phi)
            v = G0 * (sp / cp)
        h = v * dtV
        hsum = w[_HS * LANES + j] + h
        w[_HS * LANES + j] = hsum
        psi = hsum + psi0
        if taylor:
            x2 = (0.5 * h) * (0.5 * h)
            sc = 1.0 + x2 * (-1.0 / 6.0 + x2 * (1.0 / 120.0 + x2 * (-1.0 / 5040.0 + x2 * (1.0 / 362880.0))))
        else:
            sh, _ch = sincos(0.5 * h)
            sc = sh / (0.5 * h) if h != 0.0 else 1.0
        sc *= Vdt
        sn, cs = sincos(psi - 0.5 * h)
        xs = w[_X * LANES + j] + sc * cs
        ys = w[_Y * LANES + j] + sc * sn
        w[_X * LANES + j] = xs
        w[_Y * LANES + j] = ys
        w[_PX * LANES + j] = xs + offx
        w[_PY * LANES + j] = ys + offy
        w[_PS * LANES + j] = psi


@njit(nogil=True, cache=True, error_model="numpy")
def _blocks(fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y, b_first, b_end):
    """Blocks ``b_first .. b_end - 1`` of one fused MPPI iteration: writes their samples' S and
    their rows of the block partials ``part`` (nblk, N + 4). Releases the GIL."""
    K, N, M, NZ = ip[IP_K], ip[IP_N], ip[IP_M], ip[IP_NZ]
    seg0 = ip[IP_SEG0]
    key0, key1, c2, c3 = _U(ip[IP_KEY0]), _U(ip[IP_KEY1]), _U(ip[IP_IT_LO]), _U(ip[IP_IT_HI])
    head_los, head_sq, taylor = ip[IP_HEAD_LOS] != 0, ip[IP_HEAD_SQ] != 0, ip[IP_TAYLOR] != 0
    ext_noise, store_noise, store_roll = ip[IP_EXT_NOISE] != 0, ip[IP_STORE_NOISE] != 0, ip[IP_STORE_ROLL] != 0
    head_course, prog_target = ip[IP_HEAD_COURSE] != 0, ip[IP_PROG_TARGET] != 0
    do_target, do_update = (ip[IP_PROF] & 1) == 0, (ip[IP_PROF] & 2) == 0  # profiling switches (benchmarks)
    n_sat, n_pre = ip[IP_N_SAT], ip[IP_N_PRE]   # the saturated samples: full turns, prefix pairs
    head_track = ip[IP_HEAD_TRACK] != 0 and fp[FP_W_HEAD] != 0.0   # with head_course: the nearest leg's direction
    hold = ip[IP_HOLD] != 0  # completion "hold": the completing step's cost repeats (else costs stop)
    x0, y0, psi0, s0 = fp[FP_X0], fp[FP_Y0], fp[FP_PSI0], fp[FP_S0]
    wx, wy, dt, dtV, Vdt = fp[FP_WX], fp[FP_WY], fp[FP_DT], fp[FP_DTV], fp[FP_VDT]
    R2, a_max, sigma, lam = fp[FP_R2], fp[FP_A_MAX], fp[FP_SIGMA], fp[FP_LAM]
    back = LEG_WINDOW * math.sqrt(R2)   # [m] the nearest-leg window's reach behind the target
    ctrl_w, nu_c, w_path, w_target = fp[FP_CTRL_W], fp[FP_NU_C], fp[FP_W_PATH], fp[FP_W_TARGET]
    w_head = fp[FP_W_HEAD]
    w_purs, purs_scale, w_ctrl = fp[FP_W_PURS], fp[FP_PURS_SCALE], fp[FP_W_CTRL]
    w_term, ko_pen, w_prog, cost_V = fp[FP_W_TERM], fp[FP_KO_PEN], fp[FP_W_PROG], fp[FP_COST_V]
    w_corr, corr_d0 = fp[FP_W_CORR], fp[FP_CORR_D0]
    w_ctg, gx0, gy0, ginv, gcap = fp[FP_W_CTG], fp[FP_G_X0], fp[FP_G_Y0], fp[FP_G_INV], fp[FP_G_CAP]
    a_plan = fp[FP_A_PLAN]   # the plan's bound (MPPIConfig.a_plan): samples clip to it, the kinematics to a_max
    roll = ip[IP_ROLL] != 0   # the rollouts' vehicle: its roll model, from the bank of the acceleration flown now
    phi0 = math.atan(fp[FP_A0] / G0)
    roll_k, roll_rate, roll_max = fp[FP_ROLL_K], fp[FP_ROLL_RATE], fp[FP_ROLL_MAX]
    w_rate, u_prev = fp[FP_W_RATE], fp[FP_U_PREV]   # the command-rate term, the command given last
    nz_c, nz_b = fp[FP_NZ_C], fp[FP_NZ_B]   # smoothed sampling
    gP, gnx, gny = ip[IP_G_P], ip[IP_G_NX], ip[IP_G_NY]
    g_sub = ip[IP_G_SUB]   # cost_to_go.peak_substeps: the peak at this many points of every step's chord
    ctg = w_ctg != 0.0   # the cost-to-go term: w N max(peak d, J(x_N)); no grid (g_nx = 0): J = 0
    Ax, Ay, Dx, Dy, Lg, Hd = geo[0:M], geo[M:2 * M], geo[2 * M:3 * M], geo[3 * M:4 * M], geo[4 * M:5 * M], \
        geo[5 * M:6 * M]
    Zx, Zy, Zr2 = geo[6 * M:6 * M + NZ], geo[6 * M + NZ:6 * M + 2 * NZ], geo[6 * M + 2 * NZ:6 * M + 3 * NZ]
    fx, fy = geo[6 * M + 3 * NZ], geo[6 * M + 3 * NZ + 1]
    Lend = Lg[M - 1]
    uu = 0.0
    for t in range(N):
        uu += u[t] * u[t]
    n4 = (N + 3) // 4
    nblk = (K + LANES - 1) // LANES
    need_los = (w_head != 0.0 and not head_course) or w_purs != 0.0
    need_vg = (w_head != 0.0 and head_course) or w_prog != 0.0
    for b in range(b_first, min(b_end, nblk)):
        k0 = b * LANES
        nb = min(LANES, K - k0)
        w = np.zeros(_NROWS * LANES)   # lane state, rows at constant offsets
        nzb = np.empty(4 * n4 * LANES)  # the block's noise, time-major
        dub = np.empty(N * LANES)       # and du
        sg = np.full(LANES, seg0)
        near = np.zeros(LANES, dtype=np.int64)   # the nearest segment (reference track)
        nseg = np.zeros(LANES, dtype=np.int64)   # the nearest segment (lowest index on a tie) and the previous
        pseg = np.full(LANES, -1, dtype=np.int64)   # state's (-1: the start's, not computed)
        wlo = np.zeros(LANES, dtype=np.int64)   # the first segment of the nearest-leg window (path.window_start)
        for j in range(LANES):
            w[_SS * LANES + j] = s0
            w[_QX * LANES + j] = x0   # the previous state (the chord of the peak's substeps)
            w[_QY * LANES + j] = y0
            w[_AF * LANES + j] = phi0
            w[_VP * LANES + j] = u_prev
        # ---- noise (N rows), lanes >= nb get zeros ------------------------------------
        if ext_noise:
            for t in range(N):
                for j in range(nb):
                    nzb[t * LANES + j] = ext[t, k0 + j]
        else:
            for t4 in range(n4):
                ct = _U(t4)
                o = 4 * t4 * LANES
                for j in range(LANES):  # Philox words -> the two radii and angles of the pairs
                    o0, o1, o2, o3 = philox4x32_10(ct, _U(k0 + j), c2, c3, key0, key1)
                    nzb[o + j] = sigma * math.sqrt(-2.0 * log_u24(np.int64(o0 >> _S8) + 1))
                    nzb[o + LANES + j] = np.float64(np.int64(o1 >> _S8)) * (2.0 * INV24)
                    nzb[o + 2 * LANES + j] = sigma * math.sqrt(-2.0 * log_u24(np.int64(o2 >> _S8) + 1))
                    nzb[o + 3 * LANES + j] = np.float64(np.int64(o3 >> _S8)) * (2.0 * INV24)
                for j in range(LANES):
                    ra, xa = nzb[o + j], nzb[o + LANES + j]
                    rb, xb = nzb[o + 2 * LANES + j], nzb[o + 3 * LANES + j]
                    sa, ca = sincospi(xa)
                    sb, cb = sincospi(xb)
                    n0, n1, n2, n3 = ra * ca, ra * sa, rb * cb, rb * sb
                    if nz_c != 0.0:   # smoothed sampling (array_engine.correlate): e_t = nz_c e_(t-1) + nz_b n_t
                        if t4 > 0:
                            n0 = nz_c * nzb[o - LANES + j] + nz_b * n0
                        n1 = nz_c * n0 + nz_b * n1
                        n2 = nz_c * n1 + nz_b * n2
                        n3 = nz_c * n2 + nz_b * n3
                    nzb[o + j] = n0
                    nzb[o + LANES + j] = n1
                    nzb[o + 2 * LANES + j] = n2
                    nzb[o + 3 * LANES + j] = n3
            for t in range(N):
                for j in range(nb, LANES):
                    nzb[t * LANES + j] = 0.0
            for j in range(min(n_sat + 2 * n_pre - k0, nb)):  # the saturated samples (mppi.saturated_columns)
                kk = k0 + j
                if kk < n_sat:
                    fixed, length = (2.0 * a_plan if kk == 0 else -2.0 * a_plan), N
                else:
                    i = kk - n_sat
                    fixed = 2.0 * a_plan if i % 2 == 0 else -2.0 * a_plan
                    length = ((i // 2 + 1) * N) // (n_pre + 1)   # mppi.saturated_prefix_length
                for t in range(N):
                    nzb[t * LANES + j] = fixed if t < length else 0.0
            if store_noise:
                for t in range(N):
                    for j in range(nb):
                        noise_out[t, k0 + j] = nzb[t * LANES + j]
        for t in range(N):
            ut = u[t]
            offx = x0 + (wx * dt) * (t + 1.0)
            offy = y0 + (wy * dt) * (t + 1.0)
            no = t * LANES
            do = t * LANES
            # ---- kinematics (dynamics.rollout)
            if roll and taylor:
                kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, True, True,
                           roll_k, roll_rate, roll_max)
            elif roll:
                kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, False, True,
                           roll_k, roll_rate, roll_max)
            elif taylor:
                kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, True, False,
                           roll_k, roll_rate, roll_max)
            else:
                kinematics(w, dub, nzb, no, do, ut, offx, offy, psi0, dtV, Vdt, a_plan, a_max, False, False,
                           roll_k, roll_rate, roll_max)
            # ---- the first pass of the target rule (path.advance_target) --------------------
            nsw = 0
            if do_target:
                for j in range(LANES):
                    g = sg[j]
                    s = w[_SS * LANES + j]
                    rx = w[_PX * LANES + j] - Ax[g]
                    ry = w[_PY * LANES + j] - Ay[g]
                    bb = rx * Dx[g] + ry * Dy[g]
                    cc = rx * rx + ry * ry - R2
                    disc = bb * bb - cc
                    root = math.sqrt(max(disc, 0.0))
                    se = bb + root
                    L = Lg[g]
                    inside = (disc > 0.0) & (se > s) & (bb - root <= L)  # the circle meets the segment ahead
                    w[_SS * LANES + j] = min(max(se, s), L) if inside else s
                    sw = inside & (se > L) & (g < M - 1)  # (no short-circuit: branch-free)
                    w[_SW * LANES + j] = 1.0 if sw else 0.0
                    nsw += 1 if sw else 0
            if nsw:  # segment switches: the further passes, lane by lane
                for j in range(LANES):
                    if w[_SW * LANES + j] != 0.0:
                        px = w[_PX * LANES + j]
                        py = w[_PY * LANES + j]
                        g = sg[j] + 1
                        s = 0.0
                        for _p in range(1, M):
                            rx = px - Ax[g]
                            ry = py - Ay[g]
                            bb = rx * Dx[g] + ry * Dy[g]
                            cc = rx * rx + ry * ry - R2
                            se = bb + math.sqrt(max(bb * bb - cc, 0.0))
                            L = Lg[g]
                            s = min(max(se, s), L)
                            if not (se > L and g < M - 1):
                                break
                            g += 1
                            s = 0.0
                        sg[j] = g
                        w[_SS * LANES + j] = s
            # ---- stage costs (CostModel.stage), term by term in its order ------------------
            for j in range(LANES):
                g = sg[j]
                s = w[_SS * LANES + j]
                w[_DX * LANES + j] = (Ax[g] + s * Dx[g]) - w[_PX * LANES + j]
                w[_DY * LANES + j] = (Ay[g] + s * Dy[g]) - w[_PY * LANES + j]
                w[_Q * LANES + j] = 0.0
            if w_path != 0.0 or w_corr != 0.0 or head_track or ctg:
                ilo = M
                ihi = 0
                for j in range(LANES):   # the nearest-leg window: segments wlo .. sg (path.window_start)
                    w[_BEST * LANES + j] = np.inf
                    g = sg[j]
                    rem = w[_SS * LANES + j]
                    while g > 0 and rem < back:
                        g -= 1
                        rem += Lg[g]
                    wlo[j] = g
                    ilo = min(ilo, g)
                    ihi = max(ihi, sg[j])
                for i in range(ilo, ihi + 1):
                    ax, ay, dx_, dy_, li = Ax[i], Ay[i], Dx[i], Dy[i], Lg[i]
                    for j in range(LANES):
                        rx = w[_PX * LANES + j] - ax
                        ry = w[_PY * LANES + j] - ay
                        sp = min(max(rx * dx_ + ry * dy_, 0.0), li)
                        ex = rx - sp * dx_
                        ey = ry - sp * dy_
                        d2 = ex * ex + ey * ey if (wlo[j] <= i) & (i <= sg[j]) else np.inf
                        if head_track and d2 <= w[_BEST * LANES + j] * (1.0 + NEAR_TIE_REL) + NEAR_TIE_ABS:
                            near[j] = i   # the nearest segment, the later on a tie (path.nearest_segment)
                        if d2 < w[_BEST * LANES + j]:
                            nseg[j] = i
                        w[_BEST * LANES + j] = min(w[_BEST * LANES + j], d2)
                if w_path != 0.0:
                    for j in range(LANES):
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_path * math.sqrt(w[_BEST * LANES + j])
                if w_corr != 0.0:  # the corridor wall: w max(0, d - d0)^2
                    for j in range(LANES):
                        out = max(math.sqrt(w[_BEST * LANES + j]) - corr_d0, 0.0)
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_corr * (out * out)
            if w_target != 0.0:
                for j in range(LANES):
                    dx = w[_DX * LANES + j]
                    dy = w[_DY * LANES + j]
                    w[_Q * LANES + j] = w[_Q * LANES + j] + w_target * math.sqrt(dx * dx + dy * dy)
            if need_los:
                for j in range(LANES):
                    w[_LOS * LANES + j] = atan2(w[_DY * LANES + j], w[_DX * LANES + j])
            if need_vg:  # eqs. 1-2: the predicted ground velocity
                for j in range(LANES):
                    sp_, cp_ = sincos(w[_PS * LANES + j])
                    w[_VGX * LANES + j] = cost_V * cp_ + wx
                    w[_VGY * LANES + j] = cost_V * sp_ + wy
            if w_head != 0.0:
                for j in range(LANES):
                    if head_course:
                        ref = near[j] if head_track else sg[j]
                        err = wrap_angle(atan2(w[_VGY * LANES + j], w[_VGX * LANES + j]) - Hd[ref])
                    elif head_los:
                        err = wrap_angle(w[_PS * LANES + j] - w[_LOS * LANES + j])
                    else:
                        err = wrap_angle(w[_PS * LANES + j] - Hd[sg[j]])
                    w[_Q * LANES + j] = w[_Q * LANES + j] + w_head * (err * err if head_sq else abs(err))
            if w_purs != 0.0:
                for j in range(LANES):
                    pu = purs_scale * wrap_angle(w[_LOS * LANES + j] - w[_PS * LANES + j])
                    w[_Q * LANES + j] = w[_Q * LANES + j] + w_purs * pu * pu
            if w_ctrl != 0.0:
                for j in range(LANES):
                    v = w[_VV * LANES + j]
                    w[_Q * LANES + j] = w[_Q * LANES + j] + w_ctrl * v * v
            if w_rate != 0.0:   # (a_t - a_{t-1})^2, from the command given last
                for j in range(LANES):
                    dv = w[_VV * LANES + j] - w[_VP * LANES + j]
                    w[_Q * LANES + j] = w[_Q * LANES + j] + w_rate * (dv * dv)
                    w[_VP * LANES + j] = w[_VV * LANES + j]
            if w_prog != 0.0:
                if prog_target:  # progress towards the target
                    for j in range(LANES):
                        dx = w[_DX * LANES + j]
                        dy = w[_DY * LANES + j]
                        inv = 1.0 / max(math.sqrt(dx * dx + dy * dy), 1e-9)
                        along = (w[_VGX * LANES + j] * dx + w[_VGY * LANES + j] * dy) * inv
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_prog * max(1.0 - along / cost_V, 0.0)
                else:  # along the target's segment
                    for j in range(LANES):
                        g = sg[j]
                        along = w[_VGX * LANES + j] * Dx[g] + w[_VGY * LANES + j] * Dy[g]
                        w[_Q * LANES + j] = w[_Q * LANES + j] + w_prog * max(1.0 - along / cost_V, 0.0)
            if ko_pen != 0.0:
                for z in range(NZ):
                    zx, zy, zr2 = Zx[z], Zy[z], Zr2[z]
                    for j in range(LANES):
                        ex = w[_PX * LANES + j] - zx
                        ey = w[_PY * LANES + j] - zy
                        w[_Q * LANES + j] = w[_Q * LANES + j] + (ko_pen if ex * ex + ey * ey < zr2 else 0.0)
            # ---- completion inside the rollout: from the first completed step the costs stop
            # (or, with hold, the completing step's cost repeats) -----------------------------
            for j in range(LANES):
                ex = w[_PX * LANES + j] - fx
                ey = w[_PY * LANES + j] - fy
                done = (sg[j] == M - 1) & (w[_SS * LANES + j] >= Lend) & (ex * ex + ey * ey <= R2)
                if ctg and w[_FIN * LANES + j] == 0.0:  # the peak, up to the completing step
                    pk = max(w[_PK * LANES + j], math.sqrt(w[_BEST * LANES + j]))
                    qx, qy = w[_QX * LANES + j], w[_QY * LANES + j]
                    cx, cy = w[_PX * LANES + j] - qx, w[_PY * LANES + j] - qy
                    # the chord's inner points (mppi.rollout_peak) where the nearest segment changes along it:
                    # with one segment i nearest at both ends, d <= d_i <= max of its ends (d_i is convex)
                    n_in = g_sub if nseg[j] != pseg[j] else 1
                    for i_s in range(1, n_in):
                        f = i_s / g_sub
                        bx, by = qx + f * cx, qy + f * cy
                        b2 = np.inf
                        for i in range(wlo[j], sg[j] + 1):
                            rx = bx - Ax[i]
                            ry = by - Ay[i]
                            sp = min(max(rx * Dx[i] + ry * Dy[i], 0.0), Lg[i])
                            ex_ = rx - sp * Dx[i]
                            ey_ = ry - sp * Dy[i]
                            b2 = min(b2, ex_ * ex_ + ey_ * ey_)
                        pk = max(pk, math.sqrt(b2))
                    w[_PK * LANES + j] = pk
                    pseg[j] = nseg[j]
                w[_QX * LANES + j] = w[_PX * LANES + j]
                w[_QY * LANES + j] = w[_PY * LANES + j]
                if w[_FIN * LANES + j] != 0.0:
                    q = w[_QH * LANES + j]
                elif done:
                    w[_FIN * LANES + j] = 1.0
                    q = w[_Q * LANES + j] if hold else 0.0
                    w[_QH * LANES + j] = q
                else:
                    q = w[_Q * LANES + j]
                w[_ACC * LANES + j] += q
                w[_QL * LANES + j] = q
            if store_roll:
                for j in range(nb):
                    roll_x[t, k0 + j] = w[_PX * LANES + j]
                    roll_y[t, k0 + j] = w[_PY * LANES + j]
        # ---- costs, block statistics and P_b[t] -------------------------------------------
        mb = np.inf
        for j in range(nb):
            Sj = w[_ACC * LANES + j]
            if w_term != 0.0:
                Sj = Sj + w_term * w[_QL * LANES + j]
            if ctrl_w != 0.0:
                Sj = Sj + ctrl_w * (0.5 * uu + nu_c * w[_SDU2 * LANES + j] + w[_SUDU * LANES + j])
            if ctg:
                pk = w[_PK * LANES + j]
                if w[_FIN * LANES + j] == 0.0 and gnx > 0:
                    pk = max(pk, value_at(vg, w[_PX * LANES + j], w[_PY * LANES + j], w[_PS * LANES + j],
                                          gx0, gy0, ginv, gP, gnx, gny, gcap))
                Sj = Sj + (w_ctg * N) * pk
            w[_ACC * LANES + j] = Sj
            S[k0 + j] = Sj
            mb = min(mb, Sj)
        zb = 0.0
        z2b = 0.0
        sb = 0.0
        for j in range(nb):
            e = math.exp(-(w[_ACC * LANES + j] - mb) / lam)
            w[_E * LANES + j] = e
            zb += e
            z2b += e * e
            sb += w[_ACC * LANES + j]
        row = part[b]
        row[0] = mb
        row[1] = zb
        row[2] = z2b
        row[3] = sb
        for t in range(N if do_update else 0):
            a = 0.0
            do = t * LANES
            for j in range(nb):
                a += w[_E * LANES + j] * dub[do + j]
            row[4 + t] = a


@njit(cache=True, error_model="numpy")
def _combine(part, u, lam, K, u_new, stats):
    """Serial combine of the block partials (block order: independent of the thread count)."""
    nblk, N = part.shape[0], u.shape[0]
    m = np.inf
    for b in range(nblk):
        m = min(m, part[b, 0])
    Z = 0.0
    Z2 = 0.0
    Ss = 0.0
    for t in range(N):
        u_new[t] = 0.0
    for b in range(nblk):
        sc = math.exp(-(part[b, 0] - m) / lam)
        Z += sc * part[b, 1]
        Z2 += sc * sc * part[b, 2]
        Ss += part[b, 3]
        for t in range(N):
            u_new[t] += sc * part[b, 4 + t]
    for t in range(N):
        u_new[t] = u[t] + u_new[t] / Z
    stats[0] = m
    stats[1] = Ss / K
    stats[2] = Z * Z / Z2


def _sources_stamp() -> int:
    """A digest (63 bits) of what the kernels are built from outside this file."""
    h = hashlib.sha256()
    with open(lanemath.__file__, "rb") as f:
        h.update(f.read())
    h.update(repr((FLOAT_FIELDS, INT_FIELDS, (M0, M1, MASK32, W0, W1, INV24), (NEAR_TIE_ABS, NEAR_TIE_REL, LEG_WINDOW), G0)).encode())
    return int.from_bytes(h.digest()[:8], "little") >> 1


SOURCES_STAMP = _sources_stamp()


@njit(cache=True)
def _compiled_stamp():
    """:data:`SOURCES_STAMP` as it was when this (and the kernels beside it) compiled."""
    return SOURCES_STAMP


_COMPILE_S = None


def compile_kernel() -> float:
    """Compile (or load from the cache) the JIT functions; returns the seconds it took (once per process)."""
    global _COMPILE_S
    if _COMPILE_S is None:
        if not NUMBA_OK:
            raise RuntimeError(NUMBA_REASON)
        t0 = time.perf_counter()
        fp = np.zeros(len(FLOAT_FIELDS))
        fp[FP_LAM] = 1.0
        ip = np.zeros(len(INT_FIELDS), dtype=np.int64)
        ip[IP_K], ip[IP_N], ip[IP_M] = 1, 1, 1
        geo = np.array([0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0])
        part = np.zeros((1, 5))
        d2 = np.zeros((1, 1))
        _blocks(fp, ip, geo, NO_GRID, np.zeros(1), d2, np.zeros(1), part, d2, d2, d2, 0, 1)
        _combine(part, np.zeros(1), 1.0, 1, np.zeros(1), np.zeros(3))
        if _compiled_stamp() != SOURCES_STAMP:   # cached from another lane math or parameter table
            _LOG.info("mppi_jit: the cached kernels are of other sources (lanemath.py, the parameter table): "
                      "compiling them")
            for f in (_blocks, _combine, _compiled_stamp):
                f.recompile()
        _COMPILE_S = time.perf_counter() - t0
        _LOG.debug("mppi_jit: compiled/loaded in %.2f s (cache %s)", _COMPILE_S, os.environ.get("NUMBA_CACHE_DIR"))
    return _COMPILE_S
