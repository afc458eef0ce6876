"""The threads of the jit backend: the blocks of one iteration in chunks, on ``threads`` threads, the caller's
included (``MPPI_JIT_THREADS``, default: the CPUs this process may use). The result does not depend on the
thread count: every block writes its own row of the partials, and the combine is serial.
"""

from __future__ import annotations

import os
import queue
import threading

from .params import IP_K, IP_N
from .rollout import LANES, _blocks

MIN_CHUNK_STEPS = 8192  # sample-steps per chunk of blocks handed to a thread, at least


def default_threads() -> int:
    """Threads of the JIT backend: ``MPPI_JIT_THREADS`` if set, else the CPUs this process may use."""
    env = os.environ.get("MPPI_JIT_THREADS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            from ..validation import ConfigError  # noqa: PLC0415

            raise ConfigError(f"MPPI_JIT_THREADS: expected an integer >= 1, got {env!r}")
        return n
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _Job:
    """One iteration's blocks, handed out in chunks to whoever asks (the caller included)."""

    __slots__ = ("args", "nchunks", "chunk", "next", "inflight", "cond", "error")

    def __init__(self, args, nchunks, chunk):
        self.args, self.nchunks, self.chunk = args, nchunks, chunk
        self.next = 0
        self.inflight = 0
        self.cond = threading.Condition()
        self.error = None

    def work(self):
        while True:
            with self.cond:
                c = self.next
                if c >= self.nchunks:
                    return
                self.next = c + 1
                self.inflight += 1
            try:
                _blocks(*self.args, c * self.chunk, (c + 1) * self.chunk)
            except BaseException as exc:  # pragma: no cover - a bug; re-raised in the caller
                self.error = exc
            finally:
                with self.cond:
                    self.inflight -= 1
                    if self.inflight == 0:
                        self.cond.notify_all()


class _Pool:
    """Worker threads for the block loop. The calling thread works too and waits only for chunks
    that a worker has actually started: a worker that the OS has not scheduled yet (a busy
    2-core machine) costs nothing, so an iteration never waits a scheduler time slice for a
    thread (``numba.prange``'s barrier does: 8 ms per iteration measured here under load)."""

    def __init__(self, workers: int):
        self._queues = []
        for i in range(workers):
            q = queue.SimpleQueue()
            threading.Thread(target=self._run, args=(q,), name=f"mppi-jit-{i}", daemon=True).start()
            self._queues.append(q)

    @staticmethod
    def _run(q):
        while True:
            job = q.get()
            job.work()

    def run(self, args, nblk: int, horizon: int):
        workers = len(self._queues)
        # chunks of >= MIN_CHUNK_STEPS sample-steps (~0.2 ms: a chunk costs ~5 us of Python and
        # locking), about 4 per thread for the balance
        chunk = max(-(-MIN_CHUNK_STEPS // (LANES * max(horizon, 1))), -(-nblk // (4 * (workers + 1))))
        nchunks = -(-nblk // chunk)
        if workers == 0 or nchunks < 2:
            _blocks(*args, 0, nblk)
            return
        job = _Job(args, nchunks, chunk)
        for q in self._queues[:nchunks - 1]:
            q.put(job)
        job.work()
        with job.cond:
            while job.inflight:
                job.cond.wait()
        if job.error is not None:  # pragma: no cover
            raise job.error


_POOLS = {}
_POOLS_LOCK = threading.Lock()


def _pool(threads: int) -> _Pool:
    with _POOLS_LOCK:
        if threads not in _POOLS:
            _POOLS[threads] = _Pool(threads - 1)
        return _POOLS[threads]


def run_iteration(fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y, threads: int | None = None):
    """The fused iteration's block loop on ``threads`` threads (the caller's included); the result
    does not depend on the thread count (each block writes its own row, the combine is serial)."""
    nblk = (int(ip[IP_K]) + LANES - 1) // LANES
    _pool(threads or default_threads()).run((fp, ip, geo, vg, u, ext, S, part, noise_out, roll_x, roll_y), nblk,
                                            int(ip[IP_N]))
