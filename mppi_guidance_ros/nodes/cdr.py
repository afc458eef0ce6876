"""The fields the controller reads of serialized (CDR) ``nav_msgs/Odometry``, ``geometry_msgs/PointStamped`` and
``geometry_msgs/Vector3Stamped``, without building the ROS message objects.

A message taken raw from the middleware is a 4-byte encapsulation header (``00 01``: classic CDR little endian,
``00 00``: big endian; ``00 07`` / ``00 06``: XCDR2 plain, little / big endian) and the body, whose fields are
aligned to their size relative to the body's start (byte 4; XCDR2 aligns 8-byte values to 4 only). A string is a
uint32 length that counts the terminating NUL, then its bytes. :func:`odometry`, :func:`point_stamped` and
:func:`vector3_stamped` return objects with the attribute paths of the ROS messages for the fields they read
(``msg.header.stamp.sec``, ``msg.header.frame_id``, ``msg.pose.pose.position.x``, ...; the covariances are not
read), and raise :class:`CdrError`, naming what is wrong, for bytes that are not such a message (truncated, an
unknown encapsulation, a string running past the end).
"""

from __future__ import annotations

import struct

__all__ = ["CdrError", "odometry", "point_stamped", "vector3_stamped"]


class CdrError(ValueError):
    """Bytes that are not a serialized message of the expected type."""


class Stamp:
    __slots__ = ("sec", "nanosec")

    def __init__(self, sec: int, nanosec: int):
        self.sec, self.nanosec = sec, nanosec


class Header:
    __slots__ = ("stamp", "frame_id")

    def __init__(self, stamp: Stamp, frame_id: str):
        self.stamp, self.frame_id = stamp, frame_id


class Vector3:
    """A ``Point`` or ``Vector3``."""

    __slots__ = ("x", "y", "z")

    def __init__(self, x: float, y: float, z: float):
        self.x, self.y, self.z = x, y, z


class Quaternion:
    __slots__ = ("x", "y", "z", "w")

    def __init__(self, x: float, y: float, z: float, w: float):
        self.x, self.y, self.z, self.w = x, y, z, w


class Pose:
    __slots__ = ("position", "orientation")

    def __init__(self, position: Vector3, orientation: Quaternion):
        self.position, self.orientation = position, orientation


class Twist:
    __slots__ = ("linear", "angular")

    def __init__(self, linear: Vector3, angular: Vector3):
        self.linear, self.angular = linear, angular


class PoseWithCovariance:
    __slots__ = ("pose",)

    def __init__(self, pose: Pose):
        self.pose = pose


class TwistWithCovariance:
    __slots__ = ("twist",)

    def __init__(self, twist: Twist):
        self.twist = twist


class Odometry:
    __slots__ = ("header", "child_frame_id", "pose", "twist")

    def __init__(self, header, child_frame_id, pose, twist):
        self.header, self.child_frame_id, self.pose, self.twist = header, child_frame_id, pose, twist


class PointStamped:
    __slots__ = ("header", "point")

    def __init__(self, header: Header, point: Vector3):
        self.header, self.point = header, point


class Vector3Stamped:
    __slots__ = ("header", "vector")

    def __init__(self, header: Header, vector: Vector3):
        self.header, self.vector = header, vector


# encapsulation id (bytes 0-1) -> (struct byte order, alignment of 8-byte values)
_ENCAPSULATIONS = {b"\x00\x01": ("<", 8), b"\x00\x00": (">", 8), b"\x00\x07": ("<", 4), b"\x00\x06": (">", 4)}
_BODY = 4                       # the body starts after the encapsulation header; alignment counts from here
_COVARIANCE = 36 * 8            # float64[36], not read
_S = {o: (struct.Struct(o + "iII"), struct.Struct(o + "I"), struct.Struct(o + "7d"), struct.Struct(o + "6d"),
          struct.Struct(o + "3d")) for o in "<>"}


def _begin(buf) -> tuple:
    """The byte order and 8-byte alignment of ``buf``'s encapsulation, its header ``(stamp, frame_id)`` and the
    offset after the frame id."""
    if len(buf) < _BODY + 12:
        raise CdrError(f"truncated: {len(buf)} bytes, a header needs {_BODY + 12}")
    enc = _ENCAPSULATIONS.get(bytes(buf[0:2]))
    if enc is None:
        raise CdrError(f"encapsulation {bytes(buf[0:2]).hex()} is not plain CDR")
    order, align8 = enc
    s = _S[order]
    sec, nanosec, n = s[0].unpack_from(buf, _BODY)
    frame, off = _string(buf, _BODY + 12, n, "header.frame_id")
    return s, align8, Header(Stamp(sec, nanosec), frame), off


def _string(buf, start: int, n: int, what: str) -> tuple[str, int]:
    """The string of ``n`` bytes (its NUL included) at ``start``, and the offset after it."""
    end = start + n
    if end > len(buf):
        raise CdrError(f"truncated: {what} of {n} bytes at byte {start} runs past the end ({len(buf)} bytes)")
    if n == 0:
        return "", end
    raw = bytes(buf[start:end - 1] if buf[end - 1] == 0 else buf[start:end])
    try:
        return raw.decode("utf-8"), end
    except UnicodeDecodeError as exc:
        raise CdrError(f"{what} is not UTF-8 ({exc.reason} at byte {start + exc.start})") from None


def _align(off: int, n: int) -> int:
    return _BODY + ((off - _BODY + n - 1) & -n)


def _need(buf, end: int) -> None:
    if end > len(buf):
        raise CdrError(f"truncated: {len(buf)} bytes, the message needs {end}")


def odometry(buf) -> Odometry:
    """The header, child frame, pose and twist of a serialized ``nav_msgs/Odometry`` (not the covariances)."""
    try:
        s, align8, header, off = _begin(buf)
        off = _align(off, 4)
        _need(buf, off + 4)
        n = s[1].unpack_from(buf, off)[0]
        child, off = _string(buf, off + 4, n, "child_frame_id")
        off = _align(off, align8)
        end = off + 56 + _COVARIANCE + 48 + _COVARIANCE
        _need(buf, end)
        px, py, pz, qx, qy, qz, qw = s[2].unpack_from(buf, off)
        lx, ly, lz, ax, ay, az = s[3].unpack_from(buf, off + 56 + _COVARIANCE)
    except struct.error as exc:  # pragma: no cover - the lengths are checked first
        raise CdrError(f"truncated: {exc}") from None
    return Odometry(header, child, PoseWithCovariance(Pose(Vector3(px, py, pz), Quaternion(qx, qy, qz, qw))),
                    TwistWithCovariance(Twist(Vector3(lx, ly, lz), Vector3(ax, ay, az))))


def _stamped_xyz(buf) -> tuple[Header, Vector3]:
    try:
        s, align8, header, off = _begin(buf)
        off = _align(off, align8)
        _need(buf, off + 24)
        x, y, z = s[4].unpack_from(buf, off)
    except struct.error as exc:  # pragma: no cover - the lengths are checked first
        raise CdrError(f"truncated: {exc}") from None
    return header, Vector3(x, y, z)


def point_stamped(buf) -> PointStamped:
    """The header and point of a serialized ``geometry_msgs/PointStamped``."""
    return PointStamped(*_stamped_xyz(buf))


def vector3_stamped(buf) -> Vector3Stamped:
    """The header and vector of a serialized ``geometry_msgs/Vector3Stamped``."""
    return Vector3Stamped(*_stamped_xyz(buf))
