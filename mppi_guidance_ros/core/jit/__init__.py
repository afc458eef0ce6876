"""The fused CPU MPPI backend (``backend="jit"``, Numba), module by module; :mod:`~mppi_guidance_ros.core.mppi_jit`
describes it and names what the rest of the package uses.

* :mod:`.numba_env`: numba's import (``NUMBA_OK``: without it the backend is unavailable) and its compile cache;
* :mod:`.lanemath`: the branch-free ``sincos`` / ``atan2`` / ``log`` and Philox that the lane loops vectorise;
* :mod:`.params`: the parameter vectors' table, its slot constants and the packer;
* :mod:`.rollout`: the kernels (the blocks of one fused iteration, the combine) and their compilation;
* :mod:`.pool`: the threads that run the blocks;
* :mod:`.solver`: :class:`~.solver.JitMPPI`, the backend object of :class:`~mppi_guidance_ros.core.mppi.MPPI`.
"""
