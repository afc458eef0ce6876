"""Recording a run into MCAP with ROS 2 message encoding: the storage format of ``ros2 bag`` in
Jazzy, so ``ros2 bag info/play`` and Foxglove open the file.

* :mod:`.recorder`: :class:`McapRecorder`, the rclpy node that records topics raw (their CDR bytes);
* :mod:`.writer`: :class:`McapFile`, the chunked MCAP file it writes (``ros2`` profile, CRCs);
* :mod:`.message_types`: message type names, their classes and ``ros2msg`` schema texts;
* :mod:`.reader`: :class:`Recording`, a file read and checked record by record; :func:`read_messages`,
  :func:`summary`;
* :mod:`.plot`: :func:`plot_recording`, a figure of a recorded run;
* :mod:`.cli`: ``python -m mppi_guidance_ros.recording info|plot``;
* :mod:`.errors`: :class:`RecordingError`.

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

from .cli import main
from .errors import RecordingError
from .message_types import message_class, message_definition, type_name
from .plot import plot_recording
from .reader import MCAP_MAGIC, Recording, read_messages, summary
from .recorder import EXCLUDED_SUFFIXES, IGNORED_TOPICS, McapRecorder
from .writer import CHUNK_SIZE, MCAP_PROFILE, MESSAGE_ENCODING, SCHEMA_ENCODING, McapFile

__all__ = ["main", "RecordingError", "message_class", "message_definition", "type_name", "plot_recording",
           "MCAP_MAGIC", "Recording", "read_messages", "summary", "EXCLUDED_SUFFIXES", "IGNORED_TOPICS",
           "McapRecorder", "CHUNK_SIZE", "MCAP_PROFILE", "MESSAGE_ENCODING", "SCHEMA_ENCODING", "McapFile"]
