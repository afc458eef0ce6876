"""The GPU grid thread of real-time providers (core/value_service.py): a provider in ``device`` mode gets the grid a
lockstep provider computes, the requests that wait are computed in one call, a refused or failed request says why,
a dropped one is not computed. The thread's logic runs here with the CPU's grid computation standing in for the GPU's
(the service's ``compute``); the GPU's own grids are checked on a CUDA machine."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from mppi_guidance_ros.core import value_service
from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings, _solve_job, value_grid
from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.value_provider import ValueProvider
from mppi_guidance_ros.core.value_service import DeviceGridHandle, DeviceGridService

V, A, R_LA = 10.0, 30.0, 5.0
SMALL = CostToGoSettings(cell=1.0, heading_cell=30.0, margin=4.0, delay=1.0, settle=0.0)
TRAP = [[0.0, 0.0], [20.0, 0.0], [30.0, 20.0], [0.0, 20.0]]


def _cpu(jobs):
    out = []
    for job in jobs:
        try:
            out.append(_solve_job(*job))
        except ConfigError as exc:
            out.append(exc)
    return out


class _Gate:
    """A stand-in computation that holds its first call until released (the next requests queue meanwhile)."""

    def __init__(self):
        self.entered, self.release, self.sizes = threading.Event(), threading.Event(), []

    def __call__(self, jobs):
        self.sizes.append(len(jobs))
        self.entered.set()
        self.release.wait(30.0)
        return _cpu(jobs)


def _job(wind=(0.0, 4.0), settings=SMALL, wp=TRAP):
    return (np.array(wp, dtype=float), wind, V, A, R_LA, settings)


def _busy(limits=None):
    """A service whose first call (one request's) holds until ``gate.release``: ``(gate, service, that handle)``."""
    gate = _Gate()
    svc = DeviceGridService(compute=gate)
    first = DeviceGridHandle(limits, svc=svc)
    first.submit(_solve_job, *_job())
    gate.entered.wait(30.0)
    return gate, svc, first


def _wait(pred, timeout=60.0):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.01)


def test_a_device_provider_flies_the_lockstep_grid(monkeypatch):
    monkeypatch.setitem(value_service._SERVICE, "s", DeviceGridService(compute=_cpu))
    p = ValueProvider(SMALL, V, A, R_LA, mode="device")
    assert isinstance(p.worker, DeviceGridHandle)
    t0, k = time.monotonic(), 0
    g = p.update(TRAP, (0.0, 4.0), 0.0, 5.0)
    assert g is PEAK_ONLY and p.status()[0] == "computing"   # the peak alone until the grid is handed out
    while g is PEAK_ONLY:   # (the provider's clock 1 ms a look: the target's progress is not judged meanwhile)
        assert time.monotonic() - t0 < 60.0
        time.sleep(0.01)
        k += 1
        g = p.update(TRAP, (0.0, 4.0), 1e-3 * k, 5.0 + 1e-3 * k)
    ref = value_grid(Path(TRAP), (0.0, 4.0), V, A, R_LA, SMALL)
    assert np.array_equal(np.asarray(g.J), np.asarray(ref.J)) and (g.x0, g.y0, g.wind) == (ref.x0, ref.y0, ref.wind)
    assert p.status()[0] == "ok" and p.requests == 1
    p.close()


def test_the_requests_that_wait_are_computed_in_one_call():
    gate, svc, first = _busy()
    rest = [DeviceGridHandle(svc=svc) for _ in range(5)]
    for k, h in enumerate(rest):                       # queued while the first call computes
        h.submit(_solve_job, *_job(wind=(0.5 * k, 4.0)))
    assert not first.poll() and all(not h.poll() and h.busy for h in rest)
    gate.release.set()
    _wait(lambda: first.poll() and all(h.poll() for h in rest))
    assert gate.sizes == [1, 5] and svc.calls == 2 and svc.grids == 6
    for k, h in enumerate(rest):
        ref = value_grid(Path(TRAP), (0.5 * k, 4.0), V, A, R_LA, SMALL)
        assert np.array_equal(np.asarray(h.result().J), np.asarray(ref.J)), k
    with pytest.raises(RuntimeError, match="already running"):
        h = DeviceGridHandle(svc=svc)
        gate.release.clear()
        h.submit(_solve_job, *_job())
        h.submit(_solve_job, *_job())
    gate.release.set()


def test_a_refused_or_failed_request_says_why_and_a_dropped_one_is_not_computed():
    gate, svc, h = _busy()
    big = DeviceGridHandle(svc=svc)
    big.submit(_solve_job, *_job(settings=CostToGoSettings(cell=1.0, heading_cell=30.0, max_cells=1000)))
    dropped = DeviceGridHandle(svc=svc)
    dropped.submit(_solve_job, *_job(wind=(3.0, 0.0)))
    dropped.close()
    assert dropped.poll() and not dropped.busy
    gate.release.set()
    _wait(lambda: h.poll() and big.poll())
    assert gate.sizes == [1, 1] and svc.grids == 2        # the dropped request was not computed
    with pytest.raises(ConfigError, match="max_cells"):
        big.result()
    with pytest.raises(ValueError, match="grids only"):
        h.submit(print, 1)

    def broken(jobs):
        raise RuntimeError("cudaErrorLaunchFailure")

    bad = DeviceGridHandle(svc=DeviceGridService(compute=broken))
    bad.submit(_solve_job, *_job())
    _wait(bad.poll)
    with pytest.raises(ConfigError, match="GPU grid computation failed .*cudaErrorLaunchFailure"):
        bad.result()


def test_a_request_waited_for_longer_than_job_warn_is_slow():
    from mppi_guidance_ros.core.value_worker import WorkerLimits  # noqa: PLC0415

    gate, _, h = _busy(WorkerLimits(job_warn=0.05, job_timeout=10.0))
    time.sleep(0.1)
    level, msg = h.health()
    assert level == "slow" and "job_warn 0.05 s" in msg
    gate.release.set()
    _wait(h.poll)
    assert h.health() == ("ok", "")


def _cuda_ok():
    from mppi_guidance_ros.core.backend import cuda_status  # noqa: PLC0415

    return cuda_status()


@pytest.mark.skipif(not _cuda_ok()[0], reason=f"CUDA backend unavailable: {_cuda_ok()[1]}")
def test_the_gpu_thread_computes_the_cpu_grids_bit_for_bit():
    svc = DeviceGridService()
    hs = [DeviceGridHandle(svc=svc) for _ in range(3)]
    winds = [(0.0, 4.0), (3.0, -2.0), (0.0, 0.0)]
    for h, w in zip(hs, winds):
        h.submit(_solve_job, *_job(wind=w))
    _wait(lambda: all(h.poll() for h in hs))
    for h, w in zip(hs, winds):
        g, ref = h.result(), value_grid(Path(TRAP), w, V, A, R_LA, SMALL)
        assert np.array_equal(np.asarray(g.J), np.asarray(ref.J)) and g.iterations == ref.iterations


def test_a_priority_stream_asks_for_the_greatest_or_least_priority_and_falls_back_without_one():
    from types import SimpleNamespace  # noqa: PLC0415

    from mppi_guidance_ros.core.backend import STREAM_HIGH, STREAM_LOW, priority_stream  # noqa: PLC0415

    class Stream:
        def __init__(self, non_blocking=False, **kw):
            self.non_blocking, self.kw = non_blocking, kw

    class OldStream:
        def __init__(self, null=False, non_blocking=False):
            self.non_blocking, self.kw = non_blocking, {}

    new, old = (SimpleNamespace(cuda=SimpleNamespace(Stream=s)) for s in (Stream, OldStream))
    hi, lo = priority_stream(new, True), priority_stream(new, False)
    assert hi.non_blocking and hi.kw == {"priority": STREAM_HIGH} and lo.kw == {"priority": STREAM_LOW}
    assert STREAM_HIGH < -5 and STREAM_LOW == 0       # beyond any device's greatest (clamped), the least
    plain = priority_stream(old, True)
    assert plain.non_blocking and plain.kw == {}
