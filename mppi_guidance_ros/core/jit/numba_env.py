"""Numba for the jit backend: its import, and where it caches what it compiles.

``NUMBA_OK`` is false where numba does not import (or its llvmlite is broken); the backend is then
unavailable (``numba_status`` says why, ``MPPI`` with ``backend="auto"`` flies the array path) and
:func:`njit` leaves the kernels' functions plain Python, never called.

The compile cache: ``NUMBA_CACHE_DIR``, which defaults to ``$XDG_CACHE_HOME/mppi_guidance_ros/numba``
(``~/.cache/...``), or a per-user temporary directory where that is not writable, so that a read-only
install still caches. It is set here, before numba is imported: every module of the backend imports this
one first.
"""

from __future__ import annotations

import os
import tempfile


def _default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    uid = os.getuid() if hasattr(os, "getuid") else 0
    for d in (os.path.join(base, "mppi_guidance_ros", "numba"),
              os.path.join(tempfile.gettempdir(), f"mppi_guidance_ros-numba-{uid}")):
        try:
            os.makedirs(d, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=d):
                pass
            return d
        except OSError:
            continue
    return ""


if not os.environ.get("NUMBA_CACHE_DIR"):
    _cd = _default_cache_dir()
    if _cd:
        os.environ["NUMBA_CACHE_DIR"] = _cd

try:
    import numba
    from numba import njit

    if not numba.config.CACHE_DIR and os.environ.get("NUMBA_CACHE_DIR"):  # numba imported earlier
        numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
    NUMBA_OK, NUMBA_REASON = True, f"numba {numba.__version__}"
except Exception as exc:  # ImportError, or a broken llvmlite
    NUMBA_OK, NUMBA_REASON = False, f"numba is not importable ({type(exc).__name__}: {exc})"

    def njit(*args, **options):
        """Without numba: the function itself (the backend refuses to run, so it is never called)."""
        if len(args) == 1 and callable(args[0]) and not options:
            return args[0]
        return lambda f: f


def numba_status() -> tuple[bool, str]:
    """``(available, reason)`` of the JIT backend, without raising."""
    return NUMBA_OK, NUMBA_REASON
