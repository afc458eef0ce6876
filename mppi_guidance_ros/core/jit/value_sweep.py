"""One sweep of the cost-to-go's value iteration (:func:`~mppi_guidance_ros.core.cost_to_go.minimax_value`) as a
fused CPU loop (numba): for every state, the best of the five controls' bilinear look-ups, then the max with the
path distance, the distance charge, the exit set and the cap, in the NumPy code's own float64 operations (the same
products, sums in the same order, no fast-math), so both give the same grid to the last bit
(``test/test_cost_to_go.py``). The NumPy sweep allocates a temporary per control and heading; this one allocates
nothing, and its rows are contiguous loops that LLVM vectorises. It runs on one thread (the grid worker, a niced
process, must leave the other cores to the control loop, a campaign's processes already use every core, and
numba's thread pool does not survive the fork of a process pool) without the GIL, so that the batched engines'
grids (:class:`~mppi_guidance_ros.core.mppi_steps.GridMemo`) compute on threads side by side.
"""

from __future__ import annotations

import numpy as np

from .numba_env import njit


@njit(cache=True, error_model="numpy", nogil=True)
def sweep(Jp, J, new, T, dg, exg, eps, i0, j0, w00, w10, w01, w11, shift, B, big, it):  # pragma: no cover (numba)
    """``new`` from ``Jp`` (``J`` padded by ``B`` cells of ``big``); ``T`` set to ``it`` where a value fell by more
    than 1e-4; returns the largest change. ``i0, j0`` (C, P) the controls' whole-cell moves, ``w..`` their bilinear
    weights, ``shift`` (C,) the heading cells each turns, ``eps`` (P,) the distance charge (zeros: none)."""
    P, nx, ny = J.shape
    C = i0.shape[0]
    change = np.zeros(P)
    for k in range(P):
        nk = new[k]            # the best of the controls, built in place (rows contiguous in j: vectorised)
        for i in range(nx):
            for j in range(ny):
                nk[i, j] = big
        for c in range(C):
            src = Jp[(k + shift[c]) % P]
            a0, b0 = B + i0[c, k], B + j0[c, k]
            c00, c10, c01, c11 = w00[c, k], w10[c, k], w01[c, k], w11[c, k]
            for i in range(nx):
                r0 = src[a0 + i]
                r1 = src[a0 + i + 1]
                for j in range(ny):
                    v = c00 * r0[b0 + j] + c10 * r1[b0 + j] + c01 * r0[b0 + j + 1] + c11 * r1[b0 + j + 1]
                    if v < nk[i, j]:
                        nk[i, j] = v
        ek = eps[k]
        ck = 0.0
        for i in range(nx):
            for j in range(ny):
                best = nk[i, j]
                x = dg[i, j] if dg[i, j] > best else best
                x = x + ek
                if exg[i, j]:
                    x = dg[i, j]
                if x > big:
                    x = big
                old = J[k, i, j]
                dd = abs(x - old)
                if dd > ck:
                    ck = dd
                if x < old - 1e-4:
                    T[k, i, j] = it
                nk[i, j] = x
        change[k] = ck
    return change.max()
