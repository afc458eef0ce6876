"""A stopping node process ends within its bound whatever its teardown does (nodes/exit_guard.py)."""

import os
import subprocess
import sys
import textwrap
import time

import pytest

from mppi_guidance_ros.nodes.exit_guard import arm_native_exit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(body: str, timeout: float = 30.0):
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {ROOT!r})
        from mppi_guidance_ros.nodes.exit_guard import TeardownGuard
        {body}
        print("returned", flush=True)
    """)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr, time.monotonic() - t0


def test_a_teardown_that_holds_the_gil_still_exits_with_the_code_and_the_stacks():
    """``sum(range(...))`` is one C call that never releases the GIL (as the middleware's hang did): no Python
    timer can run, the native timer exits with the node's code, after the stacks are dumped."""
    if not sys.platform.startswith("linux"):
        pytest.skip("POSIX timers with SIGEV_THREAD: Linux only (elsewhere faulthandler exits with 1)")
    rc, out, err, took = _run("""
        g = TeardownGuard("stuck_node", 3, 1.0)
        sum(range(10 ** 12))   # holds the GIL for minutes
    """)
    assert rc == 3, (rc, out, err)
    assert "returned" not in out
    assert "most recent call first" in err and "<module>" in err, err   # faulthandler's dump, before the exit
    assert 1.9 <= took < 15.0, took


def test_a_teardown_that_waits_without_the_gil_exits_at_the_bound_with_one_warning():
    rc, out, err, took = _run("""
        g = TeardownGuard("slow_node", 0, 1.0)
        time.sleep(60)   # releases the GIL: the Python timer fires first
    """)
    assert rc == 0, (rc, out, err)
    assert "returned" not in out
    assert err.count("[WARN] slow_node: the middleware did not release the node within 1 s") == 1, err
    assert "most recent call first" not in err   # it exited before the stack dump
    assert 0.9 <= took < 10.0, took


def test_a_teardown_that_returns_disarms_the_warning_and_the_dump():
    """``done()``: no warning, no stacks; the native exit stays armed for the interpreter's finalization (a
    process that hangs after the teardown still ends, with the node's code), unless ``keep_exit=False``."""
    rc, out, err, took = _run("""
        g = TeardownGuard("quick_node", 5, 1.0)
        g.done()
        time.sleep(60)   # a hang after the teardown
    """)
    assert (rc, out, err) == (5, "", ""), (rc, out, err)
    assert 1.9 <= took < 15.0, took
    rc, out, err, _ = _run("""
        g = TeardownGuard("quick_node", 5, 0.5)
        g.done(keep_exit=False)
        time.sleep(2.0)   # all three disarmed
    """)
    assert (rc, out.strip(), err) == (0, "returned", ""), (rc, out, err)


def test_the_native_exit_is_available_here():
    """The POSIX timer arms on this platform (else the guard falls back to faulthandler's exit, code 1)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("Linux only")
    from mppi_guidance_ros.nodes.exit_guard import disarm_native_exit  # noqa: PLC0415

    tid = arm_native_exit(3600.0, 0)
    assert tid is not None
    disarm_native_exit(tid)
