"""Smoothing the optimal control sequence: a Savitzky-Golay filter over the commands given and the plan.

MPPI's update adds the weighted mean of fresh noise to the plan at every control step; where few samples carry
the weight, the first element (the command) jumps by about the noise's sigma from one step to the next. As
Nav2's MPPI controller does, the plan is replaced after the update by its Savitzky-Golay smoothing: over a window
of ``2 h + 1`` values the least-squares polynomial of degree ``order`` is evaluated at the window's centre, the
window running over the last ``h`` commands given followed by the plan (held at its last value past its end). The
smoothed plan flies (its first element is the command) and is the next step's warm start.
"""

from __future__ import annotations

import numpy as np


def savgol_weights(window: int, order: int) -> np.ndarray:
    """The weights ``(window,)`` of the Savitzky-Golay filter: the centre value of the degree-``order``
    least-squares polynomial through ``window`` (odd) equally spaced values is ``weights @ values``."""
    h = window // 2
    t = np.arange(-h, h + 1, dtype=np.float64)
    A = np.vander(t, order + 1, increasing=True)   # columns t^0 .. t^order
    return np.linalg.pinv(A)[0]                    # the constant coefficient's row: the fit at t = 0


class PlanSmoother:
    """The filter of one controller: ``window`` (odd, >= 3) and ``order`` (< window), and the history of the
    commands given (:meth:`given`; zeros after :meth:`reset`)."""

    def __init__(self, window: int, order: int):
        self.window, self.order = int(window), int(order)
        self.weights = savgol_weights(self.window, self.order)
        self.reset()

    def reset(self) -> None:
        self.history = np.zeros(self.window // 2)
        self._kernel = self.weights[::-1].copy()
        self._x = None   # the filter's input: history | plan | its last value held

    def smooth(self, plan) -> np.ndarray:
        """The smoothed plan ``(N,)`` (float64 NumPy) of ``plan`` (N,)."""
        h = self.window // 2
        u = np.asarray(plan, dtype=np.float64)
        n = u.shape[0]
        if self._x is None or self._x.shape[0] != n + 2 * h:
            self._x = np.empty(n + 2 * h)
        x = self._x
        x[:h] = self.history
        x[h:h + n] = u
        x[h + n:] = u[-1]
        # correlate with the weights: out[i] = sum_j w[j] x[i + j], the window centred on plan element i
        return np.convolve(x, self._kernel, mode="valid")

    def given(self, command: float) -> None:
        """The command the controller gave (the history's newest)."""
        if self.history.size:
            self.history[:-1] = self.history[1:]
            self.history[-1] = float(command)
