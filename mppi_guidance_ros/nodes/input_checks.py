"""Input checks: is a message usable (frame, finite and sane fields) and is its stamp new, repeated, old or too far ahead."""

from __future__ import annotations

import math
from collections import deque

from .conversions import quaternion_error


def stamp_verdict(ns: int, last_ns: int | None, max_jump_ns: int, now_ns: int = 0) -> str:
    """``new``, ``repeat`` (same stamp), ``old`` (before the last accepted one) or ``ahead``
    (more than ``max_jump_ns`` after the last accepted stamp, or after the node clock when
    that is running)."""
    if last_ns is not None:
        if ns == last_ns:
            return "repeat"
        if ns < last_ns:
            return "old"
        if ns - last_ns > max_jump_ns:
            return "ahead"
    if now_ns > 0 and ns - now_ns > max_jump_ns:
        return "ahead"
    return "new"


TIME_BASE_ADOPT_COUNT = 5  # rejected stamps in a row, consistent among themselves, that make a new time base


class StampRun:
    """A run of rejected stamps that agree with each other: strictly increasing, each within
    ``max_jump_ns`` of the one before. A stream whose source restarted, or whose first message
    was an outlier, produces such a run; random corruption does not."""

    __slots__ = ("first_ns", "last_ns", "count")

    def __init__(self, ns: int):
        self.first_ns = self.last_ns = ns
        self.count = 1

    def extend(self, ns: int, max_jump_ns: int) -> bool:
        """Add ``ns`` if it continues the run; ``False`` (run unchanged) if it does not."""
        if self.last_ns < ns <= self.last_ns + max_jump_ns:
            self.last_ns = ns
            self.count += 1
            return True
        return False


def time_base_change(ns: int, last_ns: int | None, max_jump_ns: int, now_ns: int, run: StampRun | None,
                     adopt_count: int = TIME_BASE_ADOPT_COUNT) -> tuple[StampRun | None, str | None]:
    """For a stamp that :func:`stamp_verdict` rejected (``old`` or ``ahead``): the updated run of
    rejected stamps, and why the stream's time base should now move to ``ns`` (or ``None``).

    * ``clock``: the node clock runs, ``ns`` is within ``max_jump_ns`` of it and the last
      accepted stamp is not (that one was the outlier: adopt at once);
    * ``sustained``: ``adopt_count`` rejected stamps in a row agree with each other (a restarted
      source, a clock that jumped) and are not ahead of the node clock.

    A lone outlier is rejected and forgotten: it starts a run that the next good stamp ends.
    """
    if now_ns > 0 and ns - now_ns > max_jump_ns:
        return run, None  # ahead of the node clock: never a time base
    if now_ns > 0 and abs(ns - now_ns) <= max_jump_ns and (last_ns is None or abs(last_ns - now_ns) > max_jump_ns):
        return None, "clock"
    if run is None or not run.extend(ns, max_jump_ns):
        run = StampRun(ns)
    if run.count >= adopt_count:
        return None, "sustained"
    return run, None


LEAD_TOLERANCE = 0.5  # [s] how far an input may lead the node clock beyond the lead its stream has shown
LIVE_TIME = 1.0       # [s, steady] a stream that had a stamp accepted this recently is live
LEAD_WINDOW = 32      # accepted stamps whose lead over the node clock makes a stream's lead (their minimum)


class _Stream:
    """What the stamp rules remember of one input stream."""

    __slots__ = ("leads", "rx_steady", "run")

    def __init__(self):
        self.leads = deque(maxlen=LEAD_WINDOW)  # [ns] stamp - node clock at receipt, accepted stamps
        self.rx_steady = None                   # [s, steady] receipt of the newest accepted stamp
        self.run = None                         # StampRun of rejected, mutually consistent stamps


class StampGate:
    """The time-base rules of one source of inputs (a node's inputs, or one fleet vehicle's):
    which stamps are used, which are rejected, and when rejected stamps make a new time base.

    On top of :func:`stamp_verdict` and :func:`time_base_change`, while the node clock runs:

    * a stamp that leads the node clock by more than ``LEAD_TOLERANCE`` beyond the smallest
      lead of the stream's last ``LEAD_WINDOW`` accepted stamps is ``lead`` (rejected): a stream
      on the node clock (sim time, or wall-clock stamps) cannot jump ahead of it, so one stamp
      from the future can no longer move the stream's last stamp and make its good stamps old;
    * while a stream is *live* (a stamp accepted within ``LIVE_TIME`` of steady time) and
      tracks the node clock (its newest lead within ``max_stamp_jump``), rejected stamps never
      make a new time base: a burst from another source is rejected, however consistent;
    * while the stream's topic has a second publisher (``contested``), the same holds for any
      live stream, tracked or not: the newcomer is distrusted, not adopted;
    * consistent rejected stamps (``sustained``) replace a stream only once it went quiet: a
      restarted source on another base is adopted ``LIVE_TIME`` after the old stream's last
      stamp (at its first rejected stamp from then on, once ``TIME_BASE_ADOPT_COUNT`` agreed),
      never while the old stream goes on. A stamp near the clock still replaces, at once, a live
      stream that is far from it (``clock``: the first pose was an outlier)."""

    def __init__(self):
        self._streams: dict[str, _Stream] = {}

    def reset(self) -> None:
        """A new time base: forget every stream."""
        self._streams.clear()

    def check(self, name: str, ns: int, last_ns: int | None, jump_ns: int, now_ns: int, steady: float,
              clock_running: bool, allow_old: bool = False, contested: bool = False) -> tuple[str, str | None]:
        """``(verdict, adopt)``: ``verdict`` is ``new``, ``repeat``, ``old`` (used only with
        ``allow_old``), or a rejection ``old``/``ahead``/``lead``; ``adopt`` is ``None`` or why
        the time base should move to ``ns`` (``clock``/``sustained``, see :func:`time_base_change`).
        An accepted stamp (``new``, ``repeat``, allowed ``old``) is recorded."""
        st = self._streams.get(name)
        if st is None:
            st = self._streams[name] = _Stream()
        ref = now_ns if clock_running else 0
        v = stamp_verdict(ns, last_ns, jump_ns, ref)
        if v == "new" and clock_running and st.leads and ns - now_ns > max(0, min(st.leads)) + LEAD_NS:
            v = "lead"
        if v in ("new", "repeat") or (v == "old" and allow_old):
            st.rx_steady = steady
            if v == "new":
                st.run = None  # the time base is alive: forget rejected runs
                if clock_running:
                    st.leads.append(ns - now_ns)
            return v, None
        live = st.rx_steady is not None and steady - st.rx_steady <= LIVE_TIME
        tracked = clock_running and bool(st.leads) and abs(st.leads[-1]) <= jump_ns
        if live and (tracked or contested):
            if st.run is None or not st.run.extend(ns, jump_ns):
                st.run = StampRun(ns)
            return v, None
        st.run, why = time_base_change(ns, last_ns, jump_ns, ref, st.run)
        if why == "sustained" and live:
            return v, None  # consistent stamps replace a stream only once it went quiet (the run is kept)
        return v, why  # with a reason, the caller moves the time base: it resets this gate and its own state


LEAD_NS = int(LEAD_TOLERANCE * 1e9)


def _finite_fields(prefix: str, obj, names) -> str | None:
    for n in names:
        v = getattr(obj, n)
        if not math.isfinite(v):
            return f"{prefix}.{n}={v!r} is not finite"
    return None


MAX_POSITION = 1e7  # [m] |x|, |y| of any position we take (the waypoint range; far beyond any flight)


def _position_error(prefix: str, p) -> str | None:
    err = _finite_fields(prefix, p, ("x", "y"))
    if err:
        return err
    for n in ("x", "y"):
        v = getattr(p, n)
        if abs(v) > MAX_POSITION:
            return f"{prefix}.{n}={v!r} is beyond {MAX_POSITION:g} m"
    return None


def odom_error(msg, frame: str, where: str = "odom") -> str | None:
    """Why an Odometry message is unusable (frame, non-finite or absurd position, non-finite
    velocity, bad quaternion), or ``None``."""
    if msg.header.frame_id != frame:
        return f"{where}: header.frame_id {msg.header.frame_id!r} is not {frame!r}"
    err = _position_error(f"{where}: pose.pose.position", msg.pose.pose.position)
    if err:
        return err
    err = quaternion_error(msg.pose.pose.orientation)
    if err:
        return f"{where}: pose.pose.{err}"
    t = msg.twist.twist
    return (_finite_fields(f"{where}: twist.twist.linear", t.linear, ("x", "y", "z"))
            or _finite_fields(f"{where}: twist.twist.angular", t.angular, ("x", "y", "z")))


def xy_error(where: str, field: str, v, frame_id: str, frame: str, max_norm: float | None = None) -> str | None:
    """Why a stamped 2-D point/vector (``v.x, v.y``) is unusable, or ``None``."""
    if frame_id != frame:
        return f"{where}: header.frame_id {frame_id!r} is not {frame!r}"
    err = _finite_fields(f"{where}: {field}", v, ("x", "y")) if max_norm is not None else \
        _position_error(f"{where}: {field}", v)
    if err:
        return err
    if max_norm is not None and math.hypot(v.x, v.y) > max_norm:
        return f"{where}: |{field}| = {math.hypot(v.x, v.y):.6g} m/s is above {max_norm:.6g} m/s"
    return None
