"""A stopping node process ends within a bound, even when the middleware's teardown hangs.

Fast DDS's deletion of a participant was seen to hang, rarely, on a loaded machine when every node of a
flight stopped at once (eProsima/Fast-DDS issues of this kind are known). Such a hang may sit in a call
that holds the GIL, where no Python thread (a ``threading.Timer`` calling ``os._exit``) can run any more.
:func:`guard_teardown` arms three things, in this order of expiry:

1. a Python timer (``seconds``): one WARN line naming the node, then ``os._exit(code)``;
2. ``faulthandler.dump_traceback_later`` (``seconds + 0.5``): every thread's stack to stderr, without
   the GIL (the log then shows where the teardown hung);
3. a POSIX timer (``seconds + 1``, Linux) whose expiry calls ``_exit(code)`` in a thread of its own
   (``SIGEV_THREAD``), which needs no GIL either. Where POSIX timers are not available, the
   faulthandler watchdog exits instead (``exit=True``: code 1).

:meth:`TeardownGuard.done` disarms the first two once the teardown returned; the third stays armed to the
process's end (the interpreter's own finalization is bounded too) unless ``keep_exit=False``.
"""

from __future__ import annotations

import ctypes
import faulthandler
import os
import sys
import threading

_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1


class _SigevThread(ctypes.Structure):
    _fields_ = [("function", ctypes.c_void_p), ("attribute", ctypes.c_void_p)]


class _SigevUnion(ctypes.Union):
    _fields_ = [("pad", ctypes.c_int * 12), ("thread", _SigevThread)]


class _Sigevent(ctypes.Structure):   # struct sigevent (glibc, 64-bit Linux): 64 bytes
    _fields_ = [("value", ctypes.c_void_p), ("signo", ctypes.c_int), ("notify", ctypes.c_int),
                ("un", _SigevUnion)]


class _Timespec(ctypes.Structure):
    _fields_ = [("sec", ctypes.c_long), ("nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("interval", _Timespec), ("value", _Timespec)]


def arm_native_exit(seconds: float, code: int):
    """A POSIX timer that calls ``_exit(code)`` after ``seconds`` in a thread the C library starts (no GIL
    needed). Returns its timer id, or ``None`` where that is not available (not Linux, no ``timer_create``)."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8:
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        create, settime, exit_fn = libc.timer_create, libc.timer_settime, libc._exit
    except (OSError, AttributeError):
        return None
    ev = _Sigevent()
    ev.value = int(code) & 0xFF
    ev.notify = _SIGEV_THREAD
    ev.un.thread.function = ctypes.cast(exit_fn, ctypes.c_void_p).value
    tid = ctypes.c_void_p()
    if create(_CLOCK_MONOTONIC, ctypes.byref(ev), ctypes.byref(tid)) != 0:
        return None
    whole = int(seconds)
    spec = _Itimerspec(_Timespec(0, 0), _Timespec(whole, max(1, int((seconds - whole) * 1e9))))
    if settime(tid, 0, ctypes.byref(spec), None) != 0:
        return None
    return tid


def disarm_native_exit(tid) -> None:
    """Delete a timer of :func:`arm_native_exit` (``None``: nothing armed)."""
    if tid is not None:
        ctypes.CDLL(None).timer_delete(tid)


class TeardownGuard:
    """The three watchdogs of the module docstring, armed at construction for the node ``name``, which
    exits with ``code`` if its teardown has not returned within ``seconds``."""

    def __init__(self, name: str, code: int, seconds: float):
        self.name, self.code, self.seconds = name, int(code), float(seconds)
        self._timer = threading.Timer(self.seconds, self._expired)
        self._timer.daemon = True
        self._timer.start()
        self._stacks = sys.stderr is not None
        self._native = arm_native_exit(self.seconds + 1.0, self.code)
        if self._stacks:
            faulthandler.dump_traceback_later(self.seconds + 0.5, exit=self._native is None)

    def _expired(self) -> None:
        print(f"[WARN] {self.name}: the middleware did not release the node within {self.seconds:g} s of the "
              f"stop; exiting with code {self.code}", file=sys.stderr, flush=True)
        os._exit(self.code)

    def done(self, keep_exit: bool = True) -> None:
        """The teardown returned: disarm the Python timer and the stack dump; with ``keep_exit`` the native
        exit stays armed (the interpreter's finalization that follows is bounded too)."""
        self._timer.cancel()
        if self._stacks:
            faulthandler.cancel_dump_traceback_later()
        if not keep_exit:
            disarm_native_exit(self._native)
            self._native = None
