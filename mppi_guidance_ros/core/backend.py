"""Array-module selection: one code path for NumPy and CuPy arrays.

``cupy`` is imported lazily, so the package installs and runs without it.
"""

from __future__ import annotations

import logging

import numpy as np

_LOG = logging.getLogger(__name__)
DEVICES = ("auto", "cpu", "cuda")


class DeviceError(RuntimeError):
    """Raised when the requested compute device cannot be used."""


def cuda_status() -> tuple[bool, str]:
    """Return ``(available, reason)`` for the CUDA backend without raising."""
    try:
        import cupy  # noqa: PLC0415  (lazy on purpose)
    except Exception as exc:  # ImportError, or a broken CUDA install
        return False, f"cupy is not importable ({type(exc).__name__}: {exc}); install the 'gpu' extra"
    try:
        if not cupy.cuda.is_available():
            return False, "cupy is installed but no CUDA device is available"
        cupy.cuda.runtime.getDeviceCount()
        # A tiny allocation proves the driver and runtime actually work.
        cupy.zeros(1, dtype=cupy.float32).sum().item()
    except Exception as exc:
        return False, f"CUDA device not usable ({type(exc).__name__}: {exc})"
    return True, "ok"


def resolve_device(device: str, log=None) -> str:
    """Map ``auto | cpu | cuda`` to ``cpu`` or ``cuda``.

    ``auto`` picks CUDA when a working device is found, otherwise the CPU, and logs
    one line saying which. ``cuda`` raises :class:`DeviceError` when unavailable.
    """
    if device not in DEVICES:
        raise DeviceError(f"device: unknown value {device!r} (expected one of {', '.join(DEVICES)})")
    log = log or _LOG.info
    if device == "cpu":
        return "cpu"
    ok, reason = cuda_status()
    if device == "cuda":
        if not ok:
            raise DeviceError(f"device: 'cuda' requested but {reason}")
        return "cuda"
    chosen = "cuda" if ok else "cpu"
    log(f"device auto -> {chosen}" + ("" if ok else f" ({reason})"))
    return chosen


def array_module(device: str):
    """Return ``numpy`` for ``cpu`` and ``cupy`` for ``cuda``."""
    if device == "cpu":
        return np
    if device == "cuda":
        import cupy  # noqa: PLC0415

        return cupy
    raise DeviceError(f"device: expected 'cpu' or 'cuda' after resolution, got {device!r}")


def get_array_module(*arrays):
    """The array module (numpy or cupy) that owns ``arrays``."""
    for a in arrays:
        mod = type(a).__module__
        if mod.startswith("cupy"):
            import cupy  # noqa: PLC0415

            return cupy
    return np


def to_numpy(a):
    """Copy a NumPy or CuPy array (or scalar) to a NumPy array."""
    if hasattr(a, "get"):
        return a.get()
    return np.asarray(a)


STREAM_HIGH, STREAM_LOW = -(1 << 20), 0   # CUDA clamps a stream's priority into the device's range: its greatest, least


def priority_stream(cp, high: bool):
    """A non-blocking CuPy stream of the device's greatest priority (``high``) or its least (CUDA clamps the number
    into the device's range; lower numbers go first at block boundaries); a plain non-blocking stream where this CuPy
    takes no priority."""
    try:
        return cp.cuda.Stream(non_blocking=True, priority=STREAM_HIGH if high else STREAM_LOW)
    except TypeError:
        return cp.cuda.Stream(non_blocking=True)
