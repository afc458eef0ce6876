"""Reading MCAP files record by record, checked as they are read: :class:`Recording`, :func:`read_messages`,
:func:`summary`."""

from __future__ import annotations

import io
import os
import struct
import zlib

from .errors import RecordingError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary CRC
_OPCODE_NAMES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message", 0x06: "Chunk",
                 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment", 0x0A: "AttachmentIndex",
                 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex", 0x0E: "SummaryOffset",
                 0x0F: "DataEnd"}


class _Stop(Exception):
    """Reading ends here: ``reason`` says why."""


class Recording:
    """A recording read record by record from its first byte (no index needed), checked as it goes.

    A *closed* file (it ends in a footer and the MCAP magic) must read whole: every record parses,
    every CRC the file carries (chunks, data section, summary) matches and the summary's message
    counts equal the messages read; anything else is a damaged file and raises
    :class:`RecordingError` (one line: the file, what is wrong, the byte). A file without that
    ending is an *unfinished* recording (its writer was killed, or the disk filled, or the file was
    cut short): :meth:`messages` yields what its complete records hold and stops at the first
    record that is incomplete or damaged; :attr:`note` then says how much was read and why it
    stopped. An empty file or one without the leading MCAP magic raises :class:`RecordingError`.

    After :meth:`messages` (or :meth:`scan`) ran to its end: :attr:`complete` (a closed file),
    :meth:`topics` (``{topic: (schema name, messages read)}``), :attr:`n_messages`, :attr:`note`.
    """

    def __init__(self, path: str):
        self.path = path
        self.complete = False
        self.note: str | None = None
        self.size = 0
        self.read_bytes = 0  # up to where the file was read
        self.schemas: dict = {}
        self.channels: dict = {}
        self.counts: dict[int, int] = {}

    @property
    def n_messages(self) -> int:
        return sum(self.counts.values())

    def topics(self) -> dict:
        """``{topic: (schema name, messages read)}`` of every channel declared in what was read."""
        out = {}
        for cid, ch in self.channels.items():
            sch = self.schemas.get(ch.schema_id)
            out[ch.topic] = (sch.name if sch is not None else "", self.counts.get(cid, 0))
        return out

    def scan(self) -> "Recording":
        """Read the whole file (counting, not decoding)."""
        for _ in self._records():
            pass
        return self

    def messages(self, topics=None, decode: bool = True):
        """``(topic, decoded message, log_time_ns)`` in file order (``topics``: only these names;
        ``decode=False``: the serialized bytes as recorded)."""
        try:
            from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415
        except ImportError as exc:
            raise RecordingError(f"reading a recording needs 'mcap-ros2-support' ({exc})") from None
        factory, decoders = DecoderFactory(), {}
        wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
        for ch, sch, msg in self._records():
            if wanted is not None and ch.topic not in wanted:
                continue
            if not decode:
                yield ch.topic, msg.data, msg.log_time
                continue
            try:
                dec = decoders.get(ch.id)
                if dec is None:
                    dec = decoders[ch.id] = factory.decoder_for(ch.message_encoding, sch)
                if dec is None:
                    raise ValueError(f"no decoder for {ch.message_encoding!r} messages")
                decoded = dec(msg.data)
            except Exception as exc:  # noqa: BLE001 - whatever the CDR decoder makes of bad bytes
                name = sch.name if sch is not None else "no schema"
                raise RecordingError(f"{self.path}: cannot decode a message on {ch.topic} ({name}): "
                                     f"{_first_line(exc)}") from None
            yield ch.topic, decoded, msg.log_time

    # -- the record loop ---------------------------------------------------------------------------
    def _damaged(self, what: str) -> RecordingError:
        return RecordingError(f"{self.path}: damaged recording: {what}")

    def _check_tail(self, fh) -> bool:
        """Whether the file ends in a footer and the magic (closed); the summary's CRC checked."""
        size = self.size
        if size < 8 + _FOOTER.size + 8:
            return False
        fh.seek(size - 8)
        if fh.read(8) != MCAP_MAGIC:
            return False
        fh.seek(size - 8 - _FOOTER.size)
        opcode, length, summary_start, _, summary_crc = _FOOTER.unpack(fh.read(_FOOTER.size))
        if opcode != 0x02 or length != _FOOTER.size - 9:
            raise self._damaged(f"no footer record before the closing magic (byte {size - 8 - _FOOTER.size})")
        if summary_start and not 8 <= summary_start <= size - 8 - _FOOTER.size:
            raise self._damaged(f"the footer's summary start {summary_start} is outside the file")
        if summary_crc:
            begin = summary_start or size - 8 - _FOOTER.size
            fh.seek(begin)
            if zlib.crc32(fh.read(size - 12 - begin)) != summary_crc:
                raise self._damaged(f"the summary section (bytes {begin}-{size - 12}) fails its CRC check")
        return True

    def _records(self):
        """``(channel, schema, message record)`` of every message, in file order (see the class)."""
        try:
            from mcap.data_stream import ReadDataStream  # noqa: PLC0415
            from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema, Statistics  # noqa: PLC0415
            from mcap.stream_reader import breakup_chunk  # noqa: PLC0415
        except ImportError as exc:
            raise RecordingError(f"reading a recording needs the 'mcap' package ({exc})") from None
        parsers = {0x01: Header.read, 0x02: Footer.read, 0x03: Schema.read, 0x04: Channel.read, 0x06: Chunk.read,
                   0x0B: Statistics.read, 0x0F: DataEnd.read}
        self.complete, self.note = False, None
        self.schemas, self.channels, self.counts = {}, {}, {}
        with open(self.path, "rb") as fh:
            self.size = size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise RecordingError(f"{self.path}: empty file, not an MCAP recording")
            if fh.read(8) != MCAP_MAGIC:
                raise RecordingError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic bytes)")
            closed = self._check_tail(fh)
            fh.seek(8)
            pos, crc, data_end, stats = 8, zlib.crc32(MCAP_MAGIC), None, None

            def take(rec):
                if isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    if rec.schema_id and rec.schema_id not in self.schemas:
                        raise ValueError(f"channel {rec.topic!r} names schema {rec.schema_id}, which no Schema "
                                         "record declares")
                    self.channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = self.channels.get(rec.channel_id)
                    if ch is None:
                        raise ValueError(f"a message on channel {rec.channel_id}, which no Channel record declares")
                    self.counts[rec.channel_id] = self.counts.get(rec.channel_id, 0) + 1
                    return ch, self.schemas.get(ch.schema_id), rec
                return None

            try:
                while True:
                    head = fh.read(9)
                    if not head:
                        raise _Stop(f"the file ends after byte {pos} without a footer")
                    if len(head) < 9:
                        raise _Stop(f"the file ends inside a record header at byte {pos}")
                    opcode, length = struct.unpack("<BQ", head)
                    name = _OPCODE_NAMES.get(opcode, f"unknown (opcode {opcode:#04x})")
                    if length > size - pos - 9:
                        raise _Stop(f"the file ends inside a {name} record at byte {pos}")
                    body = fh.read(length)
                    if data_end is None and opcode != 0x0F:
                        crc = zlib.crc32(body, zlib.crc32(head, crc))
                    out = []
                    try:
                        parse = parsers.get(opcode)
                        rec = None
                        if opcode == 0x05:
                            rec = Message.read(ReadDataStream(io.BytesIO(body)), length)
                        elif parse is not None:
                            rec = parse(ReadDataStream(io.BytesIO(body)))
                        if isinstance(rec, Chunk):
                            for r in breakup_chunk(rec, validate_crc=True):
                                m = take(r)
                                if m is not None:
                                    out.append(m)
                        elif rec is not None:
                            m = take(rec)
                            if m is not None:
                                out.append(m)
                    except Exception as exc:  # noqa: BLE001 - bad bytes make the parsers raise anything
                        raise _Stop(f"the {name} record at byte {pos} is unreadable ({_first_line(exc)})") from None
                    if isinstance(rec, DataEnd):
                        data_end = rec
                        if rec.data_section_crc and rec.data_section_crc != crc:
                            raise _Stop(f"the data section (bytes 0-{pos}) fails its CRC check")
                    elif isinstance(rec, Statistics):
                        stats = rec
                    pos += 9 + length
                    self.read_bytes = pos
                    yield from out
                    if isinstance(rec, Footer):
                        if fh.read(8) != MCAP_MAGIC or pos + 8 != size:
                            raise _Stop(f"the footer at byte {pos - 9 - length} is not followed by the closing "
                                        "MCAP magic and the end of the file")
                        break
            except _Stop as stop:
                if closed:
                    raise self._damaged(str(stop)) from None
                self.note = (f"{self.path}: unfinished recording (no summary: the file was not closed, or it was "
                             f"cut short): read {self.n_messages} messages on {len(self.channels)} topics from "
                             f"the first {self.read_bytes} of {size} bytes; {stop}")
                return
            if data_end is None:
                raise self._damaged("no DataEnd record between the messages and the summary")
            if stats is not None:
                counts = dict(stats.channel_message_counts)
                if stats.message_count != self.n_messages or any(counts.get(c, 0) != n
                                                                 for c, n in self.counts.items()):
                    raise self._damaged(f"the summary counts {stats.message_count} messages, the file holds "
                                        f"{self.n_messages}")
            self.complete = True


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0][:200]}" if text else type(exc).__name__


def read_messages(path: str, topics=None):
    """``(topic, decoded message, log_time_ns)`` of every message in a recording (file order).

    A damaged file raises :class:`RecordingError`; of an unfinished one (no summary) this yields
    what its complete chunks hold (:class:`Recording` says how much that was)."""
    yield from Recording(path).messages(topics)


def summary(path: str) -> dict:
    """``{topic: (schema name, message count)}`` of a closed recording, every message read and checked
    against the summary; :class:`RecordingError` for a damaged or unfinished one."""
    rec = Recording(path).scan()
    if not rec.complete:
        raise RecordingError(rec.note)
    return rec.topics()
