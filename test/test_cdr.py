"""nodes/cdr.py: the fields read from serialized Odometry, PointStamped and Vector3Stamped equal those of rclpy's
deserialize_message, for messages serialized by the middleware (random frame ids, values, stamps); bytes that are
not such a message raise CdrError."""

from __future__ import annotations

import math
import random
import struct

import pytest
from geometry_msgs.msg import PointStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message

from mppi_guidance_ros.nodes import cdr

SPECIAL = (math.nan, math.inf, -math.inf, 0.0, -0.0, 5e-324, 1.7976931348623157e308, -1e-300)
CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_/-. éü漢"


def _value(rng) -> float:
    r = rng.random()
    if r < 0.25:
        return rng.choice(SPECIAL)
    if r < 0.5:
        return struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]   # any bit pattern, NaNs too
    return rng.uniform(-1e7, 1e7)


def _text(rng) -> str:
    return "".join(rng.choice(CHARS) for _ in range(rng.randint(0, 40)))


def _stamp(rng, stamp) -> None:
    stamp.sec = rng.choice((rng.randint(-2**31, 2**31 - 1), rng.randint(-5, 5), -2**31, 2**31 - 1))
    stamp.nanosec = rng.choice((rng.randint(0, 2**32 - 1), rng.randint(0, 999_999_999), 0))


def _same(a, b, path) -> None:
    if isinstance(b, float):
        assert isinstance(a, float), path
        assert struct.pack("<d", a) == struct.pack("<d", b) or (math.isnan(a) and math.isnan(b)), (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def _check(parsed, full, paths) -> None:
    for path in paths:
        a, b = parsed, full
        for name in path.split("."):
            a, b = getattr(a, name), getattr(b, name)
        _same(a, b, path)


HEADER = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id")
ODOM = HEADER + ("child_frame_id",) + tuple(
    f"pose.pose.{f}.{c}" for f, cs in (("position", "xyz"), ("orientation", "xyzw")) for c in cs) + tuple(
    f"twist.twist.{f}.{c}" for f in ("linear", "angular") for c in "xyz")


def _odometry(rng) -> Odometry:
    m = Odometry()
    _stamp(rng, m.header.stamp)
    m.header.frame_id, m.child_frame_id = _text(rng), _text(rng)
    for obj, cs in ((m.pose.pose.position, "xyz"), (m.pose.pose.orientation, "xyzw"), (m.twist.twist.linear, "xyz"),
                    (m.twist.twist.angular, "xyz")):
        for c in cs:
            setattr(obj, c, _value(rng))
    m.pose.covariance = [_value(rng) for _ in range(36)]
    m.twist.covariance = [_value(rng) for _ in range(36)]
    return m


def _stamped(cls, field, rng):
    m = cls()
    _stamp(rng, m.header.stamp)
    m.header.frame_id = _text(rng)
    for c in "xyz":
        setattr(getattr(m, field), c, _value(rng))
    return m


CASES = [(Odometry, cdr.odometry, _odometry, ODOM),
         (PointStamped, cdr.point_stamped, lambda rng: _stamped(PointStamped, "point", rng),
          HEADER + ("point.x", "point.y", "point.z")),
         (Vector3Stamped, cdr.vector3_stamped, lambda rng: _stamped(Vector3Stamped, "vector", rng),
          HEADER + ("vector.x", "vector.y", "vector.z"))]


@pytest.mark.parametrize("msg_type, parse, make, paths", CASES, ids=[c[0].__name__ for c in CASES])
def test_the_fields_read_from_the_bytes_equal_deserialize_message(msg_type, parse, make, paths):
    rng = random.Random(f"cdr {msg_type.__name__}")
    for _ in range(600):
        raw = serialize_message(make(rng))
        _check(parse(raw), deserialize_message(raw, msg_type), paths)
    for n in range(41):   # every frame-id length 0..40: every alignment after the string
        m = make(rng)
        m.header.frame_id = "f" * n
        raw = serialize_message(m)
        _check(parse(raw), deserialize_message(raw, msg_type), paths)


def _big_endian_xcdr1(raw: bytes, doubles_at: list[int]) -> bytes:
    """``raw`` (little-endian PointStamped / Vector3Stamped) re-encoded big endian: the same fields."""
    out = bytearray(raw)
    out[0:2] = b"\x00\x00"
    for off, fmt in ((4, "i"), (8, "I"), (12, "I")):
        out[off:off + 4] = struct.pack(">" + fmt, struct.unpack_from("<" + fmt, raw, off)[0])
    for off in doubles_at:
        out[off:off + 8] = struct.pack(">d", struct.unpack_from("<d", raw, off)[0])
    return bytes(out)


def test_big_endian_and_xcdr2_alignment_are_read():
    rng = random.Random("cdr encodings")
    for _ in range(50):
        m = _stamped(PointStamped, "point", rng)
        raw = serialize_message(m)
        n = struct.unpack_from("<I", raw, 12)[0]
        at = 4 + ((12 + n + 7) & -8)   # the point, 8-aligned in the body
        be = cdr.point_stamped(_big_endian_xcdr1(raw, [at, at + 8, at + 16]))
        _check(be, m, HEADER + ("point.x", "point.y", "point.z"))
        # XCDR2: 8-byte values aligned to 4
        at2 = 4 + ((12 + n + 3) & -4)
        x2 = bytearray(b"\x00\x07\x00\x00") + raw[4:16 + n] + bytes(at2 - (16 + n))
        x2 += struct.pack("<3d", m.point.x, m.point.y, m.point.z)
        _check(cdr.point_stamped(bytes(x2)), m, HEADER + ("point.x", "point.y", "point.z"))


@pytest.mark.parametrize("msg_type, parse, make, paths", CASES, ids=[c[0].__name__ for c in CASES])
def test_truncated_and_garbage_bytes_raise_cdr_error(msg_type, parse, make, paths):
    rng = random.Random(f"cdr bad {msg_type.__name__}")
    m = make(rng)
    m.header.frame_id = "map"
    raw = serialize_message(m)
    parse(raw)
    need = len(raw)
    for cut in range(need):
        with pytest.raises(cdr.CdrError):
            parse(raw[:cut])
    with pytest.raises(cdr.CdrError, match="encapsulation"):
        parse(b"\x00\x02" + raw[2:])          # a parameter list, not plain CDR
    with pytest.raises(cdr.CdrError, match="frame_id"):
        parse(raw[:12] + struct.pack("<I", 10**6) + raw[16:])   # a string past the end
    with pytest.raises(cdr.CdrError, match="UTF-8"):
        parse(raw[:16] + b"\xff\xfe\x00\x00" + raw[20:])        # not text
    for _ in range(2000):   # random bytes: a CdrError or a message, never another exception
        junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 2 * need)))
        if rng.random() < 0.5 and len(junk) >= 2:
            junk = b"\x00\x01" + junk[2:]
        try:
            parse(junk)
        except cdr.CdrError:
            pass
