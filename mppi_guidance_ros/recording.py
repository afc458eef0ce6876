"""Recording a run into MCAP with ROS 2 message encoding: the storage format of ``ros2 bag`` in
Jazzy, so ``ros2 bag info/play`` and Foxglove open the file.

:class:`McapRecorder` is an rclpy node that subscribes to topics *raw* (the serialized CDR
bytes, no deserialization) and writes each message with its topic, its schema (the
``ros2msg`` text of the type with every dependency, as rosbag2 writes it) and the receive
time on the node clock (sim time under ``use_sim_time``). Topics come from an explicit list
(``topics``: name -> message class, subscribed at once, so a lockstep run loses nothing) and,
with ``discover``, from the graph: every topic under the ``scope`` prefixes that appears later
(its QoS follows the publishers': a transient-local publisher gets a transient-local
subscription, so a latched path is recorded even when it was published before the
recorder started). ``strip_prefix`` drops a namespace from the recorded names (the
in-process engine's unique namespaces become ``/odom``, ``/path``, ...).

Reading back (``mcap`` + ``mcap-ros2-support``, no ROS needed)::

    from mppi_guidance_ros.recording import read_messages
    for topic, msg, log_time_ns in read_messages("run.mcap"):
        ...

``python -m mppi_guidance_ros.recording plot run.mcap run.png`` draws a recorded run
(path, odometry trail, virtual targets, wind arrows); ``... info run.mcap`` lists the topics.
Both read the file from its first byte and check it (:class:`Recording`): a damaged file is one
line on stderr and exit code 2; of an unfinished one (no summary: the writer was killed, the disk
filled) they show what its complete chunks hold, with a warning line saying how much that was.
"""

from __future__ import annotations

import importlib
import io
import os
import struct
import sys
import zlib

MCAP_PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80


class RecordingError(RuntimeError):
    """The recording can't be written or read (the message names the file or the type)."""


# --------------------------------------------------------------------------- message definitions
def type_name(msg_class) -> str:
    """``pkg/msg/Type`` of a generated rclpy message class."""
    pkg = msg_class.__module__.split(".")[0]
    return f"{pkg}/msg/{msg_class.__name__}"


def message_class(name: str):
    """The rclpy message class of ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg":
        raise RecordingError(f"message type {name!r} is not of the form pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise RecordingError(f"message type {name!r} is not installed ({exc})") from None


def _msg_file(pkg: str, name: str) -> str:
    """The ``.msg`` file of ``pkg/Name``: first the ament prefixes, then the share folder next
    to the Python package (PyPI wheels and apt both install ``<prefix>/share/<pkg>/msg``)."""
    rel = os.path.join("share", pkg, "msg", name + ".msg")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:
        d = os.path.dirname(os.path.abspath(importlib.import_module(pkg).__file__))
        for _ in range(6):
            d = os.path.dirname(d)
            prefixes.append(d)
    except ImportError:
        pass
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        path = os.path.join(prefix, rel)
        if os.path.isfile(path):
            return path
    raise RecordingError(f"no message definition for {pkg}/{name} (looked for {rel} in {prefixes})")


def _dependencies(pkg: str, text: str) -> list[str]:
    """Complex field types (``pkg/Type``) of a ``.msg`` text, in order of appearance."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        base = ftype.split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        elif "/" not in base:
            base = f"{pkg}/{base}"
        out.append(base)
    return out


def message_definition(name: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Type``: its ``.msg`` text, then each dependency
    (depth first, once) after a line of 80 ``=`` and ``MSG: pkg/Type`` (the format rosbag2 writes)."""
    parts = name.split("/")
    pkg, base = parts[0], parts[-1]
    main = open(_msg_file(pkg, base), encoding="utf-8").read()
    seen, blocks = set(), []

    def visit(p, text):
        for dep in _dependencies(p, text):
            if dep in seen:
                continue
            seen.add(dep)
            dp, dn = dep.split("/")
            dtext = open(_msg_file(dp, dn), encoding="utf-8").read()
            blocks.append(f"{_SEPARATOR}\nMSG: {dep}\n{dtext}")
            visit(dp, dtext)

    visit(pkg, main)
    return "\n".join([main] + blocks)


def _qos_yaml(reliable: bool, transient_local: bool) -> str:
    """rosbag2's ``offered_qos_profiles`` channel metadata (so ``ros2 bag play`` re-latches the path)."""
    inf = "    sec: 2147483647\n    nsec: 4294967295\n"
    return ("- history: 1\n  depth: 1\n"
            f"  reliability: {1 if reliable else 2}\n  durability: {1 if transient_local else 2}\n"
            f"  deadline:\n{inf}  lifespan:\n{inf}  liveliness: 1\n  liveliness_lease_duration:\n{inf}"
            "  avoid_ros_namespace_conventions: false\n")


# --------------------------------------------------------------------------- writer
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


# --------------------------------------------------------------------------- the recorder node
def _node_base():
    from rclpy.node import Node  # noqa: PLC0415

    return Node


IGNORED_TOPICS = ("/rosout", "/parameter_events")
# Not recorded by default: the wind arrows are drawn from wind/* and odom (both recorded), and
# subscribing to them would make the nodes build and publish two markers per step.
EXCLUDED_SUFFIXES = ("_marker",)


class McapRecorder(_node_base()):
    """Records topics raw into an :class:`McapFile` (see the module docstring).

    ``topics``: ``{absolute name: message class}`` subscribed at once (reliable, volatile,
    deep; ``latched`` names get transient-local). ``scope``: name prefixes discovered on the
    graph every ``discover_period`` s (steady clock) with ``discover``. ``strip_prefix``: a
    namespace removed from the recorded names. Names ending in ``exclude_suffixes`` (the wind
    marker arrows) are not recorded (pass ``()`` to record them too).
    """

    def __init__(self, path: str, topics: dict | None = None, latched=(), scope=(), strip_prefix: str = "",
                 discover: bool = True, discover_period: float = 0.5, node_name: str = "mcap_recorder",
                 exclude_suffixes=EXCLUDED_SUFFIXES, **kwargs):
        super().__init__(node_name, **kwargs)
        self.exclude_suffixes = tuple(exclude_suffixes)
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        self.file = McapFile(path)
        self.strip_prefix = strip_prefix.rstrip("/")
        self.scope = tuple(scope)
        self._subs = {}
        for name, cls in (topics or {}).items():
            self._subscribe(name, cls, transient_local=name in latched)
        if discover and self.scope:
            self.create_timer(discover_period, self.discover, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def counts(self) -> dict:
        """Messages written per recorded topic name."""
        return dict(self.file.counts)

    def recorded_name(self, topic: str) -> str:
        p = self.strip_prefix
        if p and topic.startswith(p + "/"):
            return topic[len(p):]
        return topic

    def _subscribe(self, topic: str, cls, transient_local: bool = False, reliable: bool = True) -> None:
        from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: PLC0415
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415

        if topic in self._subs:
            return
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if transient_local else 2000,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local
                         else DurabilityPolicy.VOLATILE)
        name = self.recorded_name(topic)
        cid = self.file.channel(name, type_name(cls), transient_local, reliable)
        f, clock = self.file, self.get_clock()

        def cb(data, name=name, cid=cid):
            f.write(name, cid, data, clock.now().nanoseconds)

        self._subs[topic] = self.create_subscription(
            cls, topic, cb, qos, raw=True, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def subscribe_publishers(self, nodes) -> None:
        """Subscribe to every topic the given (in-process) nodes publish, with their types and
        durability: exact, and before any of them publishes (no discovery delay)."""
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: PLC0415

        for node in nodes:
            if node is self:
                continue
            for pub in list(node.publishers):
                if (pub.topic_name in IGNORED_TOPICS or pub.topic_name in self._subs
                        or pub.topic_name.endswith(self.exclude_suffixes)):
                    continue
                q = pub.qos_profile
                self._subscribe(pub.topic_name, pub.msg_type, q.durability == DurabilityPolicy.TRANSIENT_LOCAL,
                                q.reliability != ReliabilityPolicy.BEST_EFFORT)

    def discover(self) -> None:
        """Subscribe to every new topic under ``scope`` (one type; QoS as its publishers offer)."""
        from rclpy.qos import DurabilityPolicy, ReliabilityPolicy  # noqa: PLC0415

        try:
            found = self.get_topic_names_and_types()
        except Exception:  # noqa: BLE001 - graph query during shutdown
            return
        for topic, types in found:
            if (topic in self._subs or topic in IGNORED_TOPICS or len(types) != 1
                    or topic.endswith(self.exclude_suffixes)):
                continue
            if not any(topic == s or topic.startswith(s.rstrip("/") + "/") for s in self.scope):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            tl = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            rel = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            try:
                cls = message_class(types[0])
            except RecordingError as exc:
                self.get_logger().warning(f"{topic}: not recorded: {exc}")
                self._subs[topic] = None
                continue
            self._subscribe(topic, cls, transient_local=tl, reliable=rel)

    def close(self) -> None:
        self.file.close()

    def destroy_node(self):
        try:
            self.close()
        finally:
            super().destroy_node()


# --------------------------------------------------------------------------- reading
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


def plot_recording(path: str, out_png: str, ns: str = "", title: str | None = None, log=None) -> str:
    """A figure of a recorded run: the path, the odometry trail coloured by time, the virtual
    targets, and wind arrows (truth and estimate) along the trail. Of an unfinished recording it
    draws what was read and passes :attr:`Recording.note` to ``log``."""
    import math  # noqa: PLC0415

    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    p = ns.rstrip("/")
    odom, path_xy, targets, wind, est, cmds = [], None, [], [], [], []
    rec = Recording(path)
    for topic, msg, _ in rec.messages():
        if topic == f"{p}/odom":
            q = msg.pose.pose.orientation
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            odom.append((t, msg.pose.pose.position.x, msg.pose.pose.position.y, 2.0 * math.atan2(q.z, q.w)))
        elif topic == f"{p}/path":
            path_xy = [(ps.pose.position.x, ps.pose.position.y) for ps in msg.poses]
        elif topic == f"{p}/virtual_target":
            targets.append((msg.point.x, msg.point.y))
        elif topic == f"{p}/wind/true":
            wind.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.vector.x, msg.vector.y))
        elif topic == f"{p}/wind/estimate":
            est.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.vector.x, msg.vector.y))
        elif topic == f"{p}/cmd/lateral_accel":
            cmds.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, msg.accel.linear.y))
    if not odom:
        raise RecordingError(f"{path}: no {p}/odom messages"
                             + (f" ({rec.note.split(': ', 1)[1]})" if rec.note else ""))
    if rec.note and log is not None:
        log(rec.note)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.25, 1]})
    if path_xy:
        ax.plot(*zip(*path_xy), "k--", lw=1.2, label="path (/path, latched)")
    t, x, y, _ = zip(*odom)
    sc = ax.scatter(x, y, c=t, s=3, cmap="viridis", label="odometry (/odom)")
    fig.colorbar(sc, ax=ax, label="t [s]")
    if targets:
        tx, ty = zip(*targets[::10])
        ax.plot(tx, ty, ".", ms=3, color="tab:orange", label="virtual target (every 10th)")
    by_t = {round(a, 6): (b, c) for a, b, c, _ in odom}
    span = max(max(x) - min(x), max(y) - min(y), 1.0)
    scale = 0.04 * span
    # truth: wide, light; estimate: narrow, on top (they overlap once the NDO has converged)
    for series, color, width, alpha, label in ((wind, "tab:blue", 0.014, 0.35, "wind truth (1 s apart)"),
                                                (est, "darkred", 0.004, 0.9, "wind estimate (NDO)")):
        step = max(1, int(round(1.0 / max(1e-9, (series[1][0] - series[0][0]) if len(series) > 1 else 1.0))))
        pts = [(by_t[round(tt, 6)], wx, wy) for tt, wx, wy in series[::step] if round(tt, 6) in by_t]
        for i, ((px, py), wx, wy) in enumerate(pts):
            ax.arrow(px, py, scale * wx, scale * wy, width=width * span, color=color, alpha=alpha,
                     length_includes_head=True, label=label if i == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("trajectory (map frame, ENU)", fontsize=10)
    fig.suptitle(title or f"recorded run: {os.path.basename(path)}", fontsize=11)
    if wind:
        tw, wx, wy = zip(*wind)
        ax2.plot(tw, wx, color="tab:blue", label="wind truth x")
        ax2.plot(tw, wy, color="tab:blue", ls=":", label="wind truth y")
    if est:
        te, ex, ey = zip(*est)
        ax2.plot(te, ex, color="tab:red", label="estimate x")
        ax2.plot(te, ey, color="tab:red", ls=":", label="estimate y")
    if cmds:
        tc, ac = zip(*cmds)
        ax3 = ax2.twinx()
        ax3.plot(tc, ac, color="0.5", lw=0.8, label="cmd/lateral_accel")
        ax3.set_ylabel("lateral acceleration [m/s^2]")
        ax3.legend(loc="lower left", fontsize=8)
    ax2.set_xlabel("t [s] (header stamps)")
    ax2.set_ylabel("wind [m/s]")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_title("wind truth vs estimate, command")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def main(argv=None) -> int:
    import argparse  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m mppi_guidance_ros.recording",
                                 description="Inspect or plot an MCAP recording of a run.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("info", help="topics, types and counts")
    a.add_argument("file")
    b = sub.add_parser("plot", help="draw the run into a PNG")
    b.add_argument("file")
    b.add_argument("png")
    b.add_argument("--ns", default="", help="namespace of the recorded topics (e.g. /uav1)")
    b.add_argument("--title", default=None, help="title of the trajectory panel")
    args = ap.parse_args(argv)

    def warn(note):
        print(f"recording: warning: {note}", file=sys.stderr)

    try:
        if args.cmd == "info":
            rec = Recording(args.file).scan()
            for topic, (schema, n) in sorted(rec.topics().items()):
                print(f"{topic:<45s} {schema:<40s} {n}")
            if rec.note:
                warn(rec.note)
        else:
            print(plot_recording(args.file, args.png, args.ns, args.title, log=warn))
    except (RecordingError, OSError) as exc:
        print(f"recording: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
