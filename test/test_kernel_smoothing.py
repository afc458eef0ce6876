"""The plan's Savitzky-Golay filter (``mppi.savgol_*``) inside the single-flight CUDA kernel (mppi_fused.cu,
``combine_step``; host side core/mppi_fused.py, ``FusedMPPIKernel.smooths``).

On the CPU: the host's layout of the filter buffer (core/fused_params.py) and the device arithmetic compiled as
plain C++ (the history moved on by the command given last, the filter's value at each plan element) against
:class:`~mppi_guidance_ros.core.smoothing.PlanSmoother`, over a flight's worth of steps with a reset and commands
that are not the plan's first element.

On a GPU (skipped with the reason without one): closed-loop flights with config/vehicle.yaml's smoothing, where
every step's smoothed plan, command and warm start equal the host filter (float64) of the same kernel's update
before the filter to float32 tolerance, and the device's history of commands is the host's, float32 for float64;
the step stays the lean CUDA graph (nothing uploaded); with the filter off, a flight is bit for bit that of the
kernels compiled without the filter (``MPPI_SAVGOL=0``, whose PTX is the earlier kernels' but for the two extra
parameters).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from mppi_guidance_ros.core import fused_params
from mppi_guidance_ros.core.backend import cuda_status
from mppi_guidance_ros.core.settings import MAX_SAVGOL_WINDOW
from mppi_guidance_ros.core.smoothing import PlanSmoother, savgol_weights

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC = os.path.join(ROOT, "mppi_guidance_ros", "core", "kernels", fused_params.KERNEL_FILE)
A_MAX = 30.0
TOL = 4e-6 * A_MAX   # float32 filter (and float32 history) against the float64 host filter


def _vehicle_settings() -> dict:
    """config/vehicle.yaml's controller settings: the roll model, smoothed sampling and the plan's filter."""
    import yaml  # noqa: PLC0415

    with open(os.path.join(ROOT, "config", "vehicle.yaml"), encoding="utf-8") as fh:
        p = yaml.safe_load(fh)["/**/mppi_controller"]["ros__parameters"]
    keys = ("roll_time_constant", "roll_rate_max_deg", "roll_max_deg", "noise_correlation", "savgol_window")
    return {k: p[k] for k in keys}


# -- CPU: the host's side of the buffer ---------------------------------------------------------------------------
def test_the_filter_buffer_holds_the_weights_an_empty_history_and_fresh():
    for w, o in ((3, 1), (9, 2), (15, 2), (MAX_SAVGOL_WINDOW, 4)):
        head = fused_params.savgol_start(w, o)
        hist, fresh, raw = fused_params.savgol_offsets(w)
        assert head.dtype == np.float32 and head.size == raw == fresh + 1
        np.testing.assert_array_equal(head[:hist], savgol_weights(w, o).astype(np.float32))
        np.testing.assert_array_equal(head[hist:fresh], np.zeros(w // 2))
        assert head[fresh] == 1.0
        assert raw + 20 <= fused_params.savgol_buffer_size(20)   # the update (N) fits
    for bad in (1, 4, MAX_SAVGOL_WINDOW + 2):
        with pytest.raises(ValueError, match="savgol window"):
            fused_params.savgol_start(bad, 0)


def test_the_device_takes_every_valid_window():
    src = fused_params.kernel_source()
    assert fused_params.SAVGOL_MAX == MAX_SAVGOL_WINDOW
    assert f"-DMPPI_SAVGOL_MAX={MAX_SAVGOL_WINDOW}" in fused_params.compile_options(False)
    assert int(src.split("#define MPPI_SAVGOL_MAX ")[1].split()[0]) == MAX_SAVGOL_WINDOW
    assert "HD int savgol_raw_offset(int W) { return W + W / 2 + 1; }" in src   # savgol_offsets' raw


# -- CPU: the device arithmetic as plain C++ ------------------------------------------------------------------------
_HARNESS = r"""
#include <cstdio>
#include <vector>
#include KERNEL
// stdin: int W, N, steps | W floats weights | per step: int fresh, float u_prev, N floats plan
// stdout: per step the N filtered values (the history as the kernel moves it on: savgol_history, then savgol_at)
int main() {
  int W, N, steps;
  if (scanf("%d %d %d", &W, &N, &steps) != 3) return 2;
  const int h = W / 2;
  std::vector<float> w(W), hist(h, 0.0f), nh(h), u(N);
  for (float& v : w) if (scanf("%f", &v) != 1) return 2;
  for (int s = 0; s < steps; ++s) {
    int fresh;
    float up;
    if (scanf("%d %f", &fresh, &up) != 2) return 2;
    for (float& v : u) if (scanf("%f", &v) != 1) return 2;
    if (fresh) for (float& v : hist) v = 0.0f;
    for (int j = 0; j < h; ++j) nh[j] = savgol_history(hist.data(), h, j, up, fresh != 0);
    hist = nh;
    for (int i = 0; i < N; ++i) printf("%.9g\n", savgol_at(w.data(), W, hist.data(), u.data(), N, i));
  }
  return 0;
}
"""


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
@pytest.mark.parametrize("window, order, horizon", [(15, 2, 20), (9, 2, 100), (5, 1, 3), (MAX_SAVGOL_WINDOW, 4, 12)])
def test_the_device_filter_and_its_history_are_the_host_plan_smoothers(tmp_path, window, order, horizon):
    """Steps of a flight: each step the history moves on by the command given last (the clipped first element of
    the last smoothed plan, or now and then a command that is not: the cost-to-go policy's), except the step after a
    reset (``fresh``: the host's new filter has an empty history); the plan filtered with it equals
    ``PlanSmoother.smooth`` with the ``given`` commands to float32 tolerance. Windows wider than the plan included."""
    (tmp_path / "h.cpp").write_text(_HARNESS.replace("KERNEL", f'"{SRC}"'))
    subprocess.run(["g++", "-O2", "-std=c++17", "-Wno-unknown-pragmas", "-o", str(tmp_path / "h"),
                    str(tmp_path / "h.cpp")], check=True, capture_output=True, timeout=120)
    rng = np.random.default_rng(window * 1000 + horizon)
    steps = 60
    plans = np.clip(np.cumsum(rng.normal(0.0, 4.0, (steps, horizon)), axis=1) + rng.normal(0.0, 10.0, (steps, 1)),
                    -1.2 * A_MAX, 1.2 * A_MAX).astype(np.float32).astype(np.float64)
    ref = PlanSmoother(window, order)
    want, lines, last = [], [f"{window} {horizon} {steps}",
                             " ".join(repr(float(v)) for v in savgol_weights(window, order).astype(np.float32))], 0.0
    for s in range(steps):
        fresh = s in (0, 37)
        if fresh:
            ref.reset()   # (MPPI.reset: the command given last is 0 there; _make_smoother: it need not be)
        lines.append(f"{int(fresh)} {float(np.float32(last))!r} " + " ".join(repr(float(v)) for v in plans[s]))
        out = ref.smooth(plans[s])
        want.append(out)
        last = float(np.clip(out[0], -A_MAX, A_MAX)) if s % 7 else float(rng.uniform(-A_MAX, A_MAX))
        ref.given(np.float32(last))   # (the kernel's u_prev is float32)
    res = subprocess.run([str(tmp_path / "h")], input="\n".join(lines), capture_output=True, text=True, check=True,
                         timeout=60)
    got = np.array(res.stdout.split(), dtype=np.float64).reshape(steps, horizon)
    np.testing.assert_allclose(got, np.array(want), rtol=0, atol=TOL)


# -- GPU ------------------------------------------------------------------------------------------------------------
CUDA_OK, CUDA_REASON = cuda_status()
needs_cuda = pytest.mark.skipif(not CUDA_OK, reason=f"CUDA backend unavailable: {CUDA_REASON}")


# A staircase of 40-m legs across the strong-wind trapezoid's 9 m/s north wind (crabbing at 4.4 m/s over the ground)
# and 20-m legs down it, 90-deg corners: over a minute of flight, far more control steps than the trapezoid's ~150.
STAIRS = [(0, 0), (40, 0), (40, 20), (0, 20), (0, 40), (40, 40), (40, 60), (0, 60), (0, 80), (40, 80)]


def _scene(run_name="mppi_wind_track", **mppi):
    """The strong-wind trapezoid's runs and wind on the staircase, flown by a vehicle with roll dynamics."""
    from mppi_guidance_ros.core import load_scenario  # noqa: PLC0415
    from mppi_guidance_ros.core.path import Path  # noqa: PLC0415
    from mppi_guidance_ros.core.vehicle import REALISTIC  # noqa: PLC0415

    scn = replace(load_scenario("trapezoid_strong_wind", preset="fast"), vehicle=REALISTIC,
                  path=Path(np.array(STAIRS, dtype=float)))
    run = scn.run(run_name)
    return scn, replace(run, mppi=replace(run.mppi, **mppi))


def _controller(scn, run, seed=3, **kernel):
    from mppi_guidance_ros.core.mppi import MPPI  # noqa: PLC0415
    from mppi_guidance_ros.core.mppi_fused import FusedMPPIKernel  # noqa: PLC0415

    m = MPPI(run.mppi, run.cost, scn.path, scn.airspeed, scn.look_ahead, device="cuda", seed=seed, backend="kernel")
    if kernel:
        m._kernel = FusedMPPIKernel(m, **kernel)
        m._kernel.reset()
    return m


def _fly(m, scn, run, steps, before=None, after=None):
    """A closed loop (the runner's order, the true wind as the estimate): ``steps`` control steps or until the task
    completes; ``before(i)`` ahead of control step i, ``after(i, result)`` after it. Returns the commands."""
    from mppi_guidance_ros.core.path import VirtualTarget  # noqa: PLC0415
    from mppi_guidance_ros.core.simulator import Simulator  # noqa: PLC0415

    sim = Simulator(scn.airspeed, scn.sim_dt, scn.initial_state, run.wind, scn.a_max, scn.vehicle)
    target = VirtualTarget(scn.path, scn.look_ahead)
    period = max(1, int(round(run.mppi.control_dt / scn.sim_dt)))
    out, accel, k = [], 0.0, 0
    while len(out) < steps:
        state = sim.state.copy()
        ts = target.update(state[0], state[1])
        if target.complete(state[0], state[1]):
            break
        if k % period == 0:
            i = len(out)
            if before is not None:
                before(i)
            r = m.command((state[0], state[1], state[2], sim.accel), ts, run.wind(sim.t))
            if after is not None:
                after(i, r)
            accel = r.accel
            out.append(accel)
        sim.step(sim.saturate(accel))
        k += 1
    return np.array(out)


class _HostFilterCheck:
    """Each step of an MPPI on the kernel that filters on the device: its smoothed plan (the result, the command,
    the warm start) against the host filter of the kernel's own update before the filter, with the history the host
    held before the step; the device's history against the host's."""

    def __init__(self, m):
        self.m, self.checked, self.worst = m, 0, 0.0

    def before(self, i):
        s = self.m.smoother
        self.history = None if s is None else s.history.copy()

    def after(self, i, r):
        m = self.m
        if self.history is None:
            return
        assert m._kernel.smooths
        c = m.config
        hist, raw = m._kernel.filter_state()
        np.testing.assert_array_equal(hist, self.history.astype(np.float32))   # the commands given, float32
        ref = PlanSmoother(c.savgol_window, c.savgol_order)
        ref.history = self.history
        want = ref.smooth(raw)
        fly = np.clip(want, -c.a_max, c.a_max)
        np.testing.assert_allclose(r.control_sequence, fly, rtol=0, atol=TOL, err_msg=f"step {i}")
        np.testing.assert_allclose(m.sequence(), np.r_[want[1:], want[-1]], rtol=0, atol=TOL, err_msg=f"step {i}")
        if r.override is None:
            assert r.accel == pytest.approx(fly[0], abs=TOL)
        self.worst = max(self.worst, float(np.abs(r.control_sequence - fly).max()))
        self.checked += 1


@needs_cuda
@pytest.mark.parametrize("zero_copy", ["results", "none"])
def test_a_flight_with_the_vehicle_files_smoothing_is_the_host_filter_of_the_kernels_update(zero_copy):
    """config/vehicle.yaml's controller (the roll model, smoothed sampling: one thread per sample; the 15-value
    filter) over 500 control steps of the staircase in the strong wind on a vehicle with roll dynamics; the result
    written straight into mapped host memory (the default) or into device memory and copied by the graph."""
    v = _vehicle_settings()
    assert v["savgol_window"] >= 3
    scn, run = _scene(**v)
    m = _controller(scn, run, zero_copy=zero_copy)
    assert m._kernel.group == 1
    chk = _HostFilterCheck(m)
    acc = _fly(m, scn, run, 500, chk.before, chk.after)
    assert chk.checked == len(acc) == 500
    assert np.abs(acc).max() > 5.0   # (it turned)
    k = m._kernel
    assert k._graphs and all(not upload for _, upload in k._graphs)   # the lean graph: no warm start uploaded
    assert not k._host_plan


@needs_cuda
def test_the_filter_on_the_g_lane_layout_and_through_changes_and_resets_is_the_hosts():
    """Without the serial features the G-lane kernel filters; a new window mid-flight, the filter off and on again
    and a reset each start the device's history where the host's starts (empty), whatever was given before."""
    scn, run = _scene(savgol_window=9, savgol_order=2)
    m = _controller(scn, run)
    assert m._kernel.group > 1
    chk = _HostFilterCheck(m)

    def before(i):
        c = m.config
        if i == 60:
            m.update_config(replace(c, savgol_window=15, savgol_order=3))
        elif i == 120:
            m.update_config(replace(c, savgol_window=0))
        elif i == 150:
            m.update_config(replace(c, savgol_window=7, savgol_order=2))
        elif i == 200:
            m.reset()
        chk.before(i)

    acc = _fly(m, scn, run, 260, before, chk.after)
    assert len(acc) == 260 and chk.checked == 260 - 30


@needs_cuda
def test_a_command_that_is_not_the_plans_enters_the_devices_history():
    """The shipped controller (cost robust: the cost-to-go grid and its policy) with the vehicle file's smoothing;
    for a stretch the grid's policy commands a full turn in place of the plan (MPPI.command's override): the
    device's history holds what was given (the step's u_prev), as the host's."""
    scn, run = _scene("mppi_robust", **_vehicle_settings())
    m = _controller(scn, run)
    assert m.cost_to_go is not None
    chk = _HostFilterCheck(m)
    real = m.cost_to_go.policy
    forced = []

    def policy(state, wind, now):
        if 40 <= m.steps < 55:
            forced.append(m.steps)
            return -m.config.a_max
        return real(state, wind, now)

    m.cost_to_go.policy = policy
    _fly(m, scn, run, 150, chk.before, chk.after)
    assert len(forced) == 15 and chk.checked >= 100


@needs_cuda
def test_host_and_device_filtering_give_the_same_step():
    """The first steps with the filter on the host (the batched engine's way, one more copy node) and on the device
    agree to float32 tolerance; only the host's graph uploads the warm start."""
    scn, run = _scene(**_vehicle_settings())
    dev, host = _controller(scn, run), _controller(scn, run, smoothing="host")
    assert dev._kernel.smooths and not host._kernel.smooths
    a = _fly(dev, scn, run, 3)
    b = _fly(host, scn, run, 3)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-3)
    np.testing.assert_allclose(dev.sequence(), host.sequence(), rtol=0, atol=1e-3)
    assert any(upload for _, upload in host._kernel._graphs) and not any(up for _, up in dev._kernel._graphs)


@needs_cuda
@pytest.mark.parametrize("group", [1, None])
def test_with_the_filter_off_a_flight_is_the_kernels_without_it_bit_for_bit(group):
    """savgol_window 0: the commands and plans of 300 control steps equal, bit for bit, those of the kernels
    compiled with MPPI_SAVGOL=0 (no filter in the source)."""
    scn, run = _scene(savgol_window=0, noise_correlation=0.0)
    kw = {"group": group} if group else {}
    plans = {}
    for name, defines in (("default", ()), ("without", ("MPPI_SAVGOL=0",))):
        m = _controller(scn, run, defines=defines, **kw)
        seqs = []
        acc = _fly(m, scn, run, 300, after=lambda i, r, seqs=seqs: seqs.append(r.control_sequence.copy()))
        plans[name] = (acc, np.array(seqs))
        assert not m._kernel.smooths and m._kernel._sgw == 0
    assert len(plans["default"][0]) == 300
    np.testing.assert_array_equal(plans["default"][0], plans["without"][0])
    np.testing.assert_array_equal(plans["default"][1], plans["without"][1])
    assert math.isfinite(float(plans["default"][1].sum()))
