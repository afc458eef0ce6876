"""The solve worker thread of real time: one job at a time, each result handed back on the executor thread
through an rclpy guard condition (the worker only computes; every publish happens on the executor thread)."""

from __future__ import annotations

import threading
from collections import deque
from typing import Callable

SWITCH_INTERVAL = 0.0005  # [s] sys.setswitchinterval while a worker runs (the GIL hand-over to the executor thread)


class SolveWorker:
    """One worker thread that runs submitted jobs one at a time; each result is handed back on the
    executor thread through a guard condition (``on_done(result)`` is called there).

    ``submit(job)`` returns False when a job is still running (the caller keeps the newest input
    and submits it when the running one is done). Exceptions of a job are handed back as the
    result (an ``Exception`` instance) so the node decides what to do on its own thread.
    """

    def __init__(self, node, on_done: Callable[[object], None], name: str = "mppi_solve"):
        self._on_done = on_done
        self._cv = threading.Condition()
        self._job = None
        self._results = deque()
        self._busy = False
        self._stop = False
        self._gc = node.create_guard_condition(self._deliver)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        return self._busy

    def on_worker_thread(self) -> bool:
        """Whether the caller runs on the worker's thread (a job calling back into its owner)."""
        return threading.current_thread() is self._thread

    def submit(self, job: Callable[[], object]) -> bool:
        with self._cv:
            if self._busy or self._stop:
                return False
            self._busy = True
            self._job = job
            self._cv.notify()
        return True

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job, self._job = self._job, None
            try:
                result = job()
            except Exception as exc:  # noqa: BLE001 - handed back to the node's thread
                result = exc
            with self._cv:
                self._results.append(result)
            try:
                self._gc.trigger()
            except Exception:  # noqa: BLE001 - the node is being destroyed
                return

    def poll(self) -> None:
        """Executor thread: hand back any finished result now. The guard condition normally has (this is the
        fallback should a trigger not wake the executor: a result left waiting would leave the worker busy,
        and every later tick would be skipped)."""
        self._deliver()

    def _deliver(self) -> None:
        while True:
            with self._cv:
                if not self._results:
                    return
                result = self._results.popleft()
                self._busy = False
            self._on_done(result)

    def stop(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)
