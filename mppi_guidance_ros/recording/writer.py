"""Writing MCAP files with the ``ros2`` profile: :class:`McapFile`, chunked and checked by CRCs."""

from __future__ import annotations

import os

from .errors import RecordingError
from .message_types import message_definition

MCAP_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"


def _qos_yaml(reliable: bool, transient_local: bool) -> str:
    """rosbag2's ``offered_qos_profiles`` channel metadata (so ``ros2 bag play`` re-latches the path)."""
    inf = "    sec: 2147483647\n    nsec: 4294967295\n"
    return ("- history: 1\n  depth: 1\n"
            f"  reliability: {1 if reliable else 2}\n  durability: {1 if transient_local else 2}\n"
            f"  deadline:\n{inf}  lifespan:\n{inf}  liveliness: 1\n  liveliness_lease_duration:\n{inf}"
            "  avoid_ros_namespace_conventions: false\n")


# Messages are written in chunks of this many (uncompressed) bytes: a recording that is cut short
# (a killed process, a full disk) keeps every complete chunk, so this bounds what such a cut loses
# (about 1 s of a guidance_stack run).
CHUNK_SIZE = 128 * 1024


class McapFile:
    """An MCAP file with the ``ros2`` profile: schemas and channels registered on first use.

    Chunked (:data:`CHUNK_SIZE`, zstd), with CRCs over every chunk, the data section and the
    summary, so a damaged file is told from a good one (:class:`Recording`). A write that fails
    (a full disk, a file size limit) raises :class:`RecordingError` naming the file and the OS
    error; so do every later write and :meth:`close`, which then leaves the file as it is: readable
    up to its last complete chunk (an unfinished recording, see :class:`Recording`).
    """

    def __init__(self, path: str, chunk_size: int = CHUNK_SIZE):
        try:
            from mcap.writer import Writer  # noqa: PLC0415
        except ImportError as exc:
            raise RecordingError(f"recording needs the 'mcap' package ({exc}): pip install mcap "
                                 "mcap-ros2-support") from None
        d = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(d):
            raise RecordingError(f"record: folder {d!r} of {path!r} does not exist")
        try:
            self._fh = open(path, "wb")
        except OSError as exc:
            raise RecordingError(f"record: cannot write {path!r}: {exc.strerror}") from None
        self.path = path
        self.error: str | None = None  # why writing failed (then nothing more is written)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.closed = False
        self._w = Writer(self._fh, chunk_size=chunk_size, enable_data_crcs=True)
        try:
            self._guard(self._w.start, profile=MCAP_PROFILE, library="mppi_guidance_ros")
        except RecordingError:
            self.close()

    def _guard(self, fn, *args, **kwargs):
        """``fn`` (a writer call that may write to the file), with an OS error turned into :attr:`error`."""
        if self.error is not None:
            raise RecordingError(self.error)
        try:
            return fn(*args, **kwargs)
        except OSError as exc:
            self.error = f"record: writing {self.path!r} failed: {exc.strerror or exc}"
            raise RecordingError(self.error) from None

    def channel(self, topic: str, type_: str, transient_local: bool = False, reliable: bool = True) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(type_)
            if sid is None:
                data = message_definition(type_).encode()
                sid = self._guard(self._w.register_schema, name=type_, encoding=SCHEMA_ENCODING, data=data)
                self._schemas[type_] = sid
            cid = self._guard(self._w.register_channel, topic=topic, message_encoding=MESSAGE_ENCODING,
                              schema_id=sid,
                              metadata={"offered_qos_profiles": _qos_yaml(reliable, transient_local)})
            self._channels[topic] = cid
            self._seq[cid] = 0
            self.counts[topic] = 0
        return cid

    def write(self, topic: str, cid: int, data: bytes, log_time_ns: int) -> None:
        if self.closed:
            return
        seq = self._seq[cid]
        self._guard(self._w.add_message, channel_id=cid, log_time=log_time_ns, data=data,
                    publish_time=log_time_ns, sequence=seq)
        self._seq[cid] = seq + 1
        self.counts[topic] += 1

    def close(self) -> None:
        """Write the summary and close the file; :class:`RecordingError` if any write failed."""
        if self.closed:
            return
        self.closed = True
        try:
            if self.error is None:
                self._guard(self._w.finish)
                self._guard(self._fh.flush)
        except RecordingError:
            pass
        finally:
            try:
                self._fh.close()
            except OSError:  # the buffer's rest after a failed write: the error is already in self.error
                pass
        if self.error is not None:
            raise RecordingError(self.error)
