"""Campaigns on Ray (``mppi_guidance_campaign ... --executor ray``): the campaign's shards as Ray tasks.

The campaign is loaded and checked here first (a bad spec fails at once, before Ray starts). Then
``min(flights, workers x SHARDS_PER_WORKER)`` shards (``--shard i/n``'s variations i, i + n, ...) become tasks, each
asking for one GPU on a CUDA device (``num_gpus=1``), else one CPU; a shard that loses its worker (the process or
its node killed) is run again by Ray (``max_retries``), and only the attempt that finishes returns rows, so no
flight is lost or counted twice. Each flight's result does not depend on the shard it is flown in, so the shards'
rows, merged by the one merge of ``mppi_guidance_campaign merge`` (:func:`~.core.campaign.report.merge_parts`),
are the single process's bit for bit, whatever the number of workers. Progress: every shard reports the fraction it
has flown to one actor, which the driver reads twice a second (a shard run again starts from zero), and the bar
shows their mean (the shards are of one size to within a flight).

Without ``--address`` a local Ray instance with ``--workers`` CPUs (and the GPUs Ray finds) starts for the run and
stops after it; with ``--address`` (``auto``, or ``host:port`` of a running cluster's head) the cluster's workers fly
the shards, each with this package installed (docs/RAY.md).

``MPPI_CAMPAIGN_RAY_KILL_ONCE=DIR`` (fault injection, for tests): the first shard to start, on finding no marker
file in DIR, writes one and kills its own worker process (SIGKILL), as an outside kill would.
"""

from __future__ import annotations

import os
import signal
import time

from .core.campaign import report
from .core.validation import ConfigError

SHARDS_PER_WORKER = 4   # shards per worker: a straggler or a retried shard holds up less of the run
MAX_RETRIES = 3          # attempts after the first, for a shard whose worker died
KILL_ONCE_ENV = "MPPI_CAMPAIGN_RAY_KILL_ONCE"


def ray_status() -> tuple[bool, str]:
    """``(available, reason)``: whether Ray imports (``pip install 'mppi_guidance_ros[ray]'`` or ``pip install ray``)."""
    try:
        import ray  # noqa: PLC0415
    except Exception as exc:  # noqa: BLE001 - ImportError, or a broken install
        return False, f"ray is not importable ({type(exc).__name__}: {exc}); pip install ray"
    return True, f"ray {ray.__version__}"


def _fly_shard(spec, device, shard, solver, jobs, counter):
    """One shard, on a Ray worker: its ``{"rows", "meta"}`` (run_campaign's), its progress to ``counter``."""
    marker_dir = os.environ.get(KILL_ONCE_ENV)
    if marker_dir:
        marker = os.path.join(marker_dir, "killed")
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            fd = None
        if fd is not None:
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
    from .core.campaign.planner import run_campaign  # noqa: PLC0415

    state = {"last": 0.0}

    def progress(done, total):
        now = time.monotonic()
        if total > 0 and (now - state["last"] >= 0.25 or done >= total):
            state["last"] = now
            counter.set.remote(shard[0], done / total)

    return run_campaign(spec, device=device, shard=shard, solver=solver, progress=progress, jobs=jobs)


def run_on_ray(spec, device: str, solver: str, workers: int, address: str | None = None, jobs: int | None = None,
               progress=None) -> dict:
    """The whole campaign ``spec`` flown as Ray tasks and merged: ``{"rows", "meta"}`` as ``run_campaign``'s."""
    ok, why = ray_status()
    if not ok:
        raise ConfigError(f"--executor ray: {why}")
    import ray  # noqa: PLC0415

    n = min(spec.flights, max(1, workers) * SHARDS_PER_WORKER)
    started = not ray.is_initialized()
    if started:
        kw = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, **kw)
    try:
        @ray.remote(num_cpus=0)
        class Counter:
            def __init__(self):
                self.done = {}

            def set(self, shard: int, fraction: float) -> None:
                self.done[shard] = fraction

            def fraction(self) -> float:
                return sum(self.done.values()) / n

        counter = Counter.remote()
        task = ray.remote(num_gpus=1 if device == "cuda" else 0, num_cpus=0 if device == "cuda" else 1,
                          max_retries=MAX_RETRIES, retry_exceptions=False)(_fly_shard)
        refs = {task.remote(spec, device, (i, n), solver, jobs or 1, counter): i for i in range(n)}
        pending, parts = list(refs), [None] * n
        while pending:
            ready, pending = ray.wait(pending, num_returns=len(pending), timeout=0.5)
            for r in ready:
                parts[refs[r]] = ray.get(r)   # (a shard that failed for a reason of its own raises here)
            if progress is not None:
                progress(min(ray.get(counter.fraction.remote()), 0.999), 1.0)
        if progress is not None:
            progress(1.0, 1.0)
        return report.merge_parts(parts)
    finally:
        if started:
            ray.shutdown()

