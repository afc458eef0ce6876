"""The cost-to-go grid's worker process and its supervision (the nodes' :class:`~.value_provider.ValueProvider`).

:class:`GridWorker` is one ``python -c`` child that runs one job at a time; jobs and results are pickled
over a socket pair. :class:`SupervisedWorker` keeps one alive for the provider: it reaps a worker that
died (its exit is noticed at the next :meth:`~SupervisedWorker.poll`, busy or idle) and starts another
after a back-off, resubmitting the job it held; it reports a job that runs longer than
:attr:`WorkerLimits.job_warn` and takes a worker whose job runs longer than
:attr:`WorkerLimits.job_timeout` for hung (a stopped process, a deadlock): it is killed, reaped and
replaced the same way. After :attr:`WorkerLimits.respawns` replacements in a row without a finished job
it gives the job up (:class:`WorkerFailed`); the next job starts one more worker. Nothing here blocks
for long: :meth:`~SupervisedWorker.poll` runs in the control loop (a killed worker that has not exited
yet is reaped by a later poll).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from .validation import ConfigError

STARTUP_WAIT = 10.0   # [s] close() waits this long at most for a worker that is still starting
STOP_WAIT = 5.0       # [s] close() waits this long for a terminated worker to exit before it kills it
EXIT_WAIT = 0.5       # [s] a worker whose socket closed is given this long to report its exit status


@dataclass(frozen=True)
class WorkerLimits:
    """How :class:`SupervisedWorker` watches its worker (units in brackets). The largest grid
    (``max_cells`` 1e6) takes about 3 s on one core of a 2-core machine with the fused sweep, the shipped
    trapezoid's 0.1-0.5 s (docs/PERFORMANCE.md)."""

    job_warn: float = 15.0      # [s] a job still running after this long is reported (status "slow": WARN)
    job_timeout: float = 120.0  # [s] after this long the worker is taken for hung: killed and replaced (ERROR)
    respawns: int = 3           # replacements in a row (no job finished in between) before a job is given up
    backoff: float = 0.5        # [s] the n-th replacement in a row starts backoff * 2 ** (n - 1) after the failure

    def __post_init__(self):
        if not 0 < self.job_warn <= self.job_timeout:
            raise ConfigError(f"WorkerLimits: need 0 < job_warn <= job_timeout [s], got {self.job_warn!r}, "
                              f"{self.job_timeout!r}")
        if self.respawns < 0 or self.backoff < 0:
            raise ConfigError(f"WorkerLimits: respawns and backoff must be >= 0, got {self.respawns!r}, "
                              f"{self.backoff!r}")


class WorkerFailed(ConfigError):
    """A job given up because its workers kept failing (not the job's own error)."""


def _worker_main(fd: int):
    """The worker process of :class:`GridWorker` (``python -c``, ``start_new_session``): says it is ready, then
    computes one job per message until its parent closes the socket (a parent that died without
    :meth:`GridWorker.close` ends it too). It yields the CPU to the control loop (``nice`` 10: the grid
    may be late; a solve may not) and ignores SIGINT (Ctrl-C is its parent's to handle)."""
    import signal  # noqa: PLC0415
    from multiprocessing.connection import Connection  # noqa: PLC0415

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(10)
    except (AttributeError, OSError):  # pragma: no cover - not POSIX, or not allowed
        pass
    conn = Connection(fd)
    try:
        conn.send(("ready", None))
        while True:
            fn, args = conn.recv()
            try:
                out = ("ok", fn(*args))
            except ConfigError as exc:
                out = ("config", str(exc))
            except Exception as exc:  # noqa: BLE001 - reported to the parent, which keeps flying
                out = ("error", f"{type(exc).__name__}: {exc}")
            conn.send(out)
    except (EOFError, OSError):
        pass   # the parent closed the socket or went away: stop quietly


def _stop_process(proc):
    """Terminate a worker process and reap it (SIGKILL after ``STOP_WAIT`` seconds); a stopped one is
    continued, so that the SIGTERM takes effect at once."""
    import signal  # noqa: PLC0415
    import subprocess  # noqa: PLC0415

    if proc.poll() is None:
        proc.terminate()
        try:
            proc.send_signal(signal.SIGCONT)
        except ProcessLookupError:  # pragma: no cover - exited in between
            pass
        try:
            proc.wait(STOP_WAIT)
        except subprocess.TimeoutExpired:  # pragma: no cover - a worker that ignores SIGTERM
            proc.kill()
            proc.wait(STOP_WAIT)


class GridWorker:
    """One worker process that runs one job at a time; jobs and results are pickled over a socket pair
    (``multiprocessing.connection.Connection``).

    The worker is a ``python -c`` child started with ``start_new_session`` (outside the node's process
    group): a Ctrl-C, or a SIGINT to the node's process group, reaches the node alone, which then stops
    the worker with :meth:`close` (or, at its exit, a finalizer does). No ``concurrent.futures`` executor and no ``multiprocessing``
    child: both printed tracebacks from the worker when a SIGINT reached it during start-up or at the
    interpreter's exit (docs/RELIABILITY.md). :attr:`dead` says why the process is gone, once it is."""

    def __init__(self):
        import socket  # noqa: PLC0415
        import subprocess  # noqa: PLC0415
        import sys  # noqa: PLC0415
        import weakref  # noqa: PLC0415
        from multiprocessing.connection import Connection  # noqa: PLC0415

        ours, theirs = socket.socketpair()
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        code = f"from mppi_guidance_ros.core.value_worker import _worker_main; _worker_main({theirs.fileno()})"
        try:
            self.process = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                                            pass_fds=(theirs.fileno(),), start_new_session=True, env=env)
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._finalizer = weakref.finalize(self, _stop_process, self.process)
        self.ready = False
        self.dead = None      # why the process is gone (its exit, a broken socket), once it is
        self._busy = False
        self._result = None   # the finished job's ("ok" | "config" | "error", value)

    @property
    def busy(self) -> bool:
        return self._busy

    def _receive(self, timeout: float = 0.0) -> bool:
        """Read what the worker sent within ``timeout`` seconds; False when nothing came (or it is gone)."""
        if self.dead is not None:
            return False
        try:
            if not self._conn.poll(timeout):
                if self.process.poll() is not None:
                    raise EOFError
                return False
            kind, value = self._conn.recv()
        except (EOFError, OSError):
            try:   # its socket closes as it exits: its exit status follows within moments
                code = self.process.wait(EXIT_WAIT)
            except Exception:  # noqa: BLE001 - still running with its socket closed: say so
                code = None
            kind, value = "error", f"the worker process exited (code {code})"
            self.dead, self.ready = value, True
        if kind == "ready":
            self.ready = True
        elif self._busy or self.dead is None:
            self._result, self._busy = (kind, value), False
        return True

    def check(self) -> None:
        """Read what came without waiting: the start-up's ``ready``, a result, or the process's exit."""
        while self._receive():
            pass

    def submit(self, fn, *args):
        """Start ``fn(*args)`` in the worker (one job at a time)."""
        if self._busy:
            raise RuntimeError("GridWorker: a job is already running")
        self._busy, self._result = True, None
        try:
            self._conn.send((fn, args))
        except (OSError, ValueError) as exc:
            self.dead = f"the worker is gone ({exc})"
            self._busy, self._result = False, ("error", self.dead)

    def done(self) -> bool:
        """Whether the job submitted last has finished (its result is then :meth:`result`'s)."""
        while self._busy and self._receive():
            pass
        return not self._busy

    @property
    def outcome(self):
        """The finished job's ``(kind, value)``: ``ok`` (its value), ``config`` or ``error`` (a message)."""
        return self._result

    def result(self):
        """The finished job's value; raises :class:`ConfigError` (the job's own, or one that says how the
        worker failed)."""
        kind, value = self._result
        if kind == "ok":
            return value
        raise ConfigError(value if kind == "config" else f"cost_to_go: the worker failed ({value})")

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the worker's start-up (its imports) to finish."""
        deadline = time.monotonic() + timeout
        while not self.ready and time.monotonic() < deadline:
            self._receive(min(0.1, max(0.0, deadline - time.monotonic())))
        return self.ready

    def kill(self) -> bool:
        """SIGKILL the process now (a stopped one too) and close the socket, without waiting; True when it
        is reaped already (else :meth:`reaped` says when)."""
        if self.process.poll() is None:
            try:
                self.process.kill()
            except ProcessLookupError:  # pragma: no cover - exited in between
                pass
        self.dead = self.dead or "killed"
        self._conn.close()
        return self.reaped()

    def reaped(self) -> bool:
        """Whether the process has exited and been reaped (no zombie left)."""
        return self.process.poll() is not None

    def close(self):
        """Stop the worker now (a job still running is dropped). A worker still starting is given up to
        ``STARTUP_WAIT`` seconds to finish its imports first (a process killed mid-start-up is noise in the
        node's log at best)."""
        if not self.ready and self.process.poll() is None:
            self.wait_ready(STARTUP_WAIT)
        self._finalizer()      # terminate and reap, once
        self._conn.close()


class SupervisedWorker:
    """One :class:`GridWorker` kept alive for one job at a time (module docstring): :meth:`submit`, then
    :meth:`poll` every control step until it says the job is finished, then :meth:`result`.
    :meth:`health` says how it stands (read-only: safe from another thread)."""

    def __init__(self, limits: WorkerLimits | None = None):
        self.limits = WorkerLimits() if limits is None else limits
        self._worker = GridWorker()   # spawned now, so that its imports are done before the first job
        self._dying = []              # killed processes not reaped yet
        self._job = None              # (fn, args) of the job in flight
        self._since = None            # when it went to the current worker [s, time.monotonic]
        self._result = None           # the finished job's (kind, value)
        self._respawn_at = None       # when the next replacement starts [s, time.monotonic]
        self.failures = 0             # worker failures in a row (a finished job resets it)
        self.respawns = 0             # replacements started, in all
        self.failure = None           # the last failure, until a replacement is ready (idle) or finishes a job
        self.gave_up = False          # the last job was given up (WorkerFailed)

    @property
    def process(self):
        """The current worker's ``subprocess.Popen`` (``None`` between a failure and its replacement)."""
        return None if self._worker is None else self._worker.process

    @property
    def pid(self):
        return None if self._worker is None else self._worker.process.pid

    @property
    def busy(self) -> bool:
        """Whether the current worker holds the job (sent, not finished)."""
        return self._worker is not None and self._worker.busy

    def wait_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the current worker's start-up."""
        return self._worker is not None and self._worker.wait_ready(timeout)

    def submit(self, fn, *args):
        """Start ``fn(*args)`` (one job at a time): now, or when the replacement under way starts; a worker
        given up on is started again first."""
        if self._job is not None:
            raise RuntimeError("SupervisedWorker: a job is already running")
        self._job, self._result, self.gave_up = (fn, args), None, False
        if self._worker is None and self._respawn_at is None:
            self._respawn_at = time.monotonic()
        self.poll()

    def _send(self):
        fn, args = self._job
        self._worker.submit(fn, *args)
        self._since = time.monotonic()

    def poll(self) -> bool:
        """Advance without waiting: reap, read results, notice a dead or hung worker, start a replacement
        that is due (and resubmit the job to it). True when no job is in flight (the last one's result is
        then :meth:`result`'s)."""
        now = time.monotonic()
        self._dying = [w for w in self._dying if not w.reaped()]
        w = self._worker
        if w is None:
            if self._respawn_at is not None and now >= self._respawn_at:
                self._respawn(now)
            return self._job is None
        if w.busy:
            w.done()
        else:
            w.check()
        if w.dead is not None:
            self._failed(w.dead, now)
        elif self._job is not None and not w.busy:
            if self._since is None:
                self._send()              # a replacement's first poll
            else:
                self._finish(w.outcome)
        elif self._job is not None and now - self._since > self.limits.job_timeout:
            self._failed(f"its job ran {now - self._since:.1f} s, more than job_timeout "
                         f"{self.limits.job_timeout:g} s (hung?)", now)
        elif self._job is None and self.failure is not None and w.ready:
            self.failure = None           # the replacement is up
        return self._job is None

    def _respawn(self, now):
        self._respawn_at = None
        self.respawns += 1
        try:
            self._worker = GridWorker()
        except OSError as exc:
            self._failed(f"it could not be started ({exc})", now)
            return
        self._since = None
        if self._job is not None:
            self._send()

    def _finish(self, outcome):
        self._result, self._job, self._since = outcome, None, None
        self.failures, self.failure = 0, None

    def _failed(self, why: str, now: float):
        w, self._worker, self._since = self._worker, None, None
        if w is not None and not w.kill():
            self._dying.append(w)
        self.failures += 1
        self.failure = why
        if self.failures > self.limits.respawns:
            self._respawn_at = None
            if self._job is not None:
                self._job, self.gave_up = None, True
                self._result = ("failed", f"cost_to_go: the worker failed ({why}); given up after "
                                          f"{self.limits.respawns} replacements in a row")
        else:
            self._respawn_at = now + self.limits.backoff * 2 ** (self.failures - 1)

    def result(self):
        """The finished job's value; raises :class:`ConfigError` (the job's own, or how the worker failed)
        or :class:`WorkerFailed` (given up)."""
        kind, value = self._result
        if kind == "ok":
            return value
        if kind == "failed":
            raise WorkerFailed(value)
        raise ConfigError(value if kind == "config" else f"cost_to_go: the worker failed ({value})")

    def health(self) -> tuple[str, str]:
        """``("ok" | "slow" | "failed", message)``: ``slow`` while the job has run longer than ``job_warn``;
        ``failed`` from a worker's failure until its replacement is up or has finished the job, or when
        the job was given up."""
        lim, failure, result = self.limits, self.failure, self._result
        if self.gave_up and result is not None:
            return "failed", result[1] + ": flying without the term"
        if failure is not None:
            if self._worker is None and self._respawn_at is None:
                return "failed", (f"cost-to-go: the worker failed ({failure}) after {lim.respawns} replacements "
                                  "in a row; the next grid starts another")
            return "failed", (f"cost-to-go: the worker failed ({failure}); replaced ({self.respawns} so far, "
                              f"{self.failures} in a row); the term prices the peak alone or the last grid meanwhile")
        since = self._since
        if self._job is not None and since is not None:
            ran = time.monotonic() - since
            if ran > lim.job_timeout:
                return "failed", f"cost-to-go: the grid has computed for {ran:.1f} s (hung?); replacing the worker"
            if ran > lim.job_warn:
                return "slow", (f"cost-to-go: the grid has been computing for {ran:.1f} s, more than job_warn "
                                f"{lim.job_warn:g} s (the worker is replaced after {lim.job_timeout:g} s)")
        return "ok", ""

    def close(self):
        """Stop the worker now (a job still running is dropped) and reap every killed one."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
        for w in self._dying:
            try:
                w.process.wait(STOP_WAIT)
            except Exception:  # noqa: BLE001 - SIGKILLed already: nothing more to do
                pass
        self._dying = []
        self._job = self._respawn_at = None
