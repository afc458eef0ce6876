"""Fleet mode's warm-start sequences (:mod:`.fleet`): each vehicle's, read, written and shifted on in one array
operation where the batched solves keep them (the CPU engine's ``U``, the CUDA solver's device buffer), or through each
vehicle's own MPPI on the per-vehicle jit."""

from __future__ import annotations

import numpy as np

from .latency import shift_sequence


class FleetSequences:
    """The warm starts of a :class:`~.fleet.FleetControl` (a base class of it: it reads the fleet's own state)."""

    def sequence_of(self, v):
        """Vehicle ``v``'s warm-start sequence (NumPy, a copy)."""
        if self.jit:
            return self.jit_vehicles.mppi(v.index).sequence()
        if self.device == "cpu":
            return np.array(self._shared[0][v.index], dtype=float)
        N = self.node.config.horizon
        return np.asarray(self._shared[v.index * N:(v.index + 1) * N].get(), dtype=float)

    def set_sequence_of(self, v, seq) -> None:
        if self.jit:
            self.jit_vehicles.mppi(v.index).set_sequence(seq)
        elif self.device == "cpu":
            self._shared[0][v.index] = seq
        else:
            N = self.node.config.horizon
            import cupy as cp  # noqa: PLC0415

            self._shared[v.index * N:(v.index + 1) * N] = cp.asarray(seq, dtype=self._shared.dtype)

    def shift_sequences(self, shifts) -> None:
        """Every vehicle's warm start of ``shifts`` ``[(vehicle, n)]`` ``n`` control ticks on (the first ``n`` values
        dropped, the last repeated: ``latency.shift_sequence``), in one array operation on the batched solves'
        sequences (on CUDA one gather on the device, no copy to the host)."""
        shifts = [(v, int(n)) for v, n in shifts if n > 0]
        if not shifts:
            return
        if self.jit or self._shared is None:
            for v, n in shifts:
                self.set_sequence_of(v, shift_sequence(self.sequence_of(v), n))
            return
        N = self.node.config.horizon
        rows = np.array([v.index for v, _ in shifts])
        cols = np.minimum(np.arange(N)[None, :] + np.array([n for _, n in shifts])[:, None], N - 1)
        if self.device == "cpu":
            U = self._shared[0]
            U[rows] = U[rows[:, None], cols]
        else:
            import cupy as cp  # noqa: PLC0415

            U = self._shared.reshape(-1, N)
            r, c = cp.asarray(rows), cp.asarray(cols)
            U[r] = U[r[:, None], c]
