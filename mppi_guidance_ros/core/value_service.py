"""Cost-to-go grids in real time on the GPU: one thread of the process computes every provider's requests, batched.

A real-time :class:`~.value_provider.ValueProvider` in ``device`` mode hands its requests to a
:class:`DeviceGridHandle`, which has the interface of :class:`~.value_worker.SupervisedWorker` (``submit``, ``poll``,
``result``, ``health``, ``close``). Every handle of the process shares one :class:`DeviceGridService`: a daemon thread
that takes all the requests waiting, computes them in one call of
:func:`~.value_batch.value_grids_cuda` (the grids of the CPU to the last bit) on a stream of its own at the lowest
priority (a control step's kernels on a stream of higher priority go first at every block boundary), and hands each
its grid. Where a process flies many vehicles (the fleet node), their grids compute on the GPU in tens of
milliseconds, where a worker process per vehicle would load the CPU's cores with seconds of sweeps per grid and
starve the simulators and the node's own threads.

The thread holds the GIL only to launch the sweeps and to prepare each grid's tables; the control loop's calls
(:meth:`DeviceGridHandle.poll`) never wait for it. A request that raises (a grid over ``max_cells``) is refused as
the CPU refuses it (its :class:`~.validation.ConfigError`); a device error fails that call's grids with the reason
(the term flies the peak alone meanwhile, as after a failed worker), and the next request tries again.
"""

from __future__ import annotations

import threading
import time

from .validation import ConfigError
from .value_worker import WorkerLimits

_SERVICE = {}
_SERVICE_LOCK = threading.Lock()


class DeviceGridService:
    """The process's grid thread (:func:`service`): :meth:`submit` queues a request and returns its ticket."""

    def __init__(self, compute=None):
        self._compute = compute          # (tests) what computes a list of jobs; default value_grids_cuda
        self._queue = []
        self._cv = threading.Condition()
        self.calls, self.grids = 0, 0    # value_grids_cuda calls made, grids computed
        self._thread = threading.Thread(target=self._run, name="cost_to_go_gpu", daemon=True)
        self._thread.start()

    def submit(self, job) -> "_Ticket":
        t = _Ticket(job)
        with self._cv:
            self._queue.append(t)
            self._cv.notify()
        return t

    def _run(self) -> None:
        stream = None
        while True:
            with self._cv:
                while not self._queue:
                    self._cv.wait()
                batch, self._queue = [t for t in self._queue if not t.cancelled], []
            if not batch:
                continue
            try:
                if self._compute is not None:
                    out = self._compute([t.job for t in batch])
                else:
                    import cupy as cp  # noqa: PLC0415

                    from .backend import priority_stream  # noqa: PLC0415
                    from .value_batch import value_grids_cuda  # noqa: PLC0415

                    if stream is None:   # the least priority: a control step's kernels go first
                        stream = priority_stream(cp, high=False)
                    with stream:
                        out = value_grids_cuda([t.job for t in batch])
            except Exception as exc:  # noqa: BLE001 - a device error fails this call's grids, not the thread
                out = [ConfigError(f"cost_to_go: the GPU grid computation failed ({type(exc).__name__}: {exc})")
                       for _ in batch]
            self.calls += 1
            self.grids += len(batch)
            for t, g in zip(batch, out):
                t.value = g
                t.done.set()


def service() -> DeviceGridService:
    """The process's one :class:`DeviceGridService` (started at the first use)."""
    with _SERVICE_LOCK:
        if "s" not in _SERVICE:
            _SERVICE["s"] = DeviceGridService()
        return _SERVICE["s"]


class _Ticket:
    def __init__(self, job):
        self.job, self.value, self.cancelled = job, None, False
        self.done = threading.Event()
        self.since = time.monotonic()


class DeviceGridHandle:
    """A provider's requests to the process's grid thread, with :class:`~.value_worker.SupervisedWorker`'s interface:
    one job at a time, :meth:`poll` True when none is in flight, :meth:`result` the finished one's grid (or raises
    its :class:`~.validation.ConfigError`), :meth:`health` ``slow`` past ``limits.job_warn``. ``svc``: the service
    (default: the process's)."""

    respawns = 0   # (no process to replace)

    def __init__(self, limits: WorkerLimits | None = None, svc: DeviceGridService | None = None):
        self.limits = limits or WorkerLimits()
        self._svc = svc
        self._ticket = None
        self._result = None

    def submit(self, fn, *args):
        from .cost_to_go import _solve_job  # noqa: PLC0415

        if fn is not _solve_job:
            raise ValueError(f"DeviceGridHandle: computes cost-to-go grids only (_solve_job), got {fn!r}")
        if self._ticket is not None:
            raise RuntimeError("DeviceGridHandle: a job is already running")
        self._result = None
        self._ticket = (self._svc or service()).submit(args)

    @property
    def busy(self) -> bool:
        return self._ticket is not None

    def poll(self) -> bool:
        t = self._ticket
        if t is not None and t.done.is_set():
            self._result, self._ticket = t.value, None
        return self._ticket is None

    def result(self):
        g = self._result
        if isinstance(g, Exception):
            raise g if isinstance(g, ConfigError) else ConfigError(str(g))
        return g

    def health(self) -> tuple[str, str]:
        t = self._ticket
        if t is not None:
            ran = time.monotonic() - t.since
            if ran > self.limits.job_warn:
                return "slow", (f"cost-to-go: the GPU grid has been waited for {ran:.1f} s, more than job_warn "
                                f"{self.limits.job_warn:g} s")
        return "ok", ""

    def close(self) -> None:
        """Drop the job in flight (the thread skips it if it has not started)."""
        if self._ticket is not None:
            self._ticket.cancelled = True
            self._ticket = None
