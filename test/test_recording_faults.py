"""MCAP recordings that cannot be written, and recordings that are damaged or unfinished.

Writing: a failed write (``/dev/full``, a file size limit) stops ``guidance_stack`` and
``mppi_guidance_demo --record`` with exit code 1 and one line naming the file and the OS error, no
"recorded" line; the file keeps every complete chunk, byte for byte the start of the recording
it would have been. Reading (``python -m mppi_guidance_ros.recording info|plot``): a damaged file
(empty, not MCAP, any flipped bit of a closed file) is one line and exit code 2; an unfinished
one (truncated, cut before its summary, the file of a SIGKILLed ``guidance_stack``) shows what its
complete chunks hold, with one warning line saying how much that was.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from ros_fixtures import REPO, VENV  # noqa: F401 - also sets the ROS environment  # noqa: I001

from mppi_guidance_ros import recording
from mppi_guidance_ros.core import load_scenario
from mppi_guidance_ros.recording import McapFile, RecordingError, summary
from mppi_guidance_ros.ros_engine import InProcessStack

PY = os.path.join(VENV, "bin", "python")
ENV = dict(os.environ, PYTHONWARNINGS="ignore")


@pytest.fixture(scope="module")
def run_mcap(tmp_path_factory):
    """A real recording: the 661-step lockstep pursuit run of line_pursuit, every topic."""
    path = str(tmp_path_factory.mktemp("rec") / "run.mcap")
    scn = load_scenario("line_pursuit", preset="fast")
    with InProcessStack(scn, scn.run("pursuit"), record=path, executor="single") as st:
        st.run()
    return path


def _info(path, capsys):
    rc = recording.main(["info", str(path)])
    cap = capsys.readouterr()
    return rc, cap.out, [ln for ln in cap.err.splitlines() if ln.strip()]


def _table(out):
    return {ln.split()[0]: int(ln.split()[-1]) for ln in out.splitlines() if ln.strip()}


def _variant(run_mcap, tmp_path, name, change):
    data = open(run_mcap, "rb").read()
    p = tmp_path / f"{name}.mcap"
    p.write_bytes(change(data))
    return p


def _summary_start(data: bytes) -> int:
    return struct.unpack("<BQQQI", data[-37:-8])[2]


def _flip(pos_of):
    def change(data):
        b = bytearray(data)
        b[pos_of(data)] ^= 0x10
        return bytes(b)
    return change


# --------------------------------------------------------------------------- reading
def test_a_closed_recording_reads_whole_and_agrees_with_its_summary(run_mcap, capsys):
    rec = recording.Recording(run_mcap).scan()
    assert rec.complete and rec.note is None
    topics = rec.topics()
    assert topics["/odom"] == ("nav_msgs/msg/Odometry", 662) and rec.n_messages > 3000
    assert summary(run_mcap) == topics
    rc, out, err = _info(run_mcap, capsys)
    assert rc == 0 and err == [] and _table(out) == {t: n for t, (_, n) in topics.items()}


DAMAGED = [
    ("empty", lambda d: b"", "empty file, not an MCAP recording"),
    ("random", lambda d: np.random.default_rng(1).bytes(5000), "not an MCAP file"),
    ("magic-only-7", lambda d: d[:7], "not an MCAP file"),
    ("flip-header", _flip(lambda d: 20), "damaged recording"),
    ("flip-first-chunk", _flip(lambda d: 3000), "damaged recording"),
    ("flip-last-chunk", _flip(lambda d: _summary_start(d) - 400), "damaged recording"),
    ("flip-summary", _flip(lambda d: _summary_start(d) + 30), "the summary section"),
    ("flip-footer-crc", _flip(lambda d: len(d) - 10), "the summary section"),
    ("flip-footer-opcode", _flip(lambda d: len(d) - 37), "no footer record"),
]


@pytest.mark.parametrize("name, change, words", DAMAGED, ids=[c[0] for c in DAMAGED])
def test_a_damaged_file_is_one_line_and_exit_2(run_mcap, tmp_path, capsys, name, change, words):
    p = _variant(run_mcap, tmp_path, name, change)
    rc, out, err = _info(p, capsys)
    assert rc == 2 and out == "", (out, err)
    assert len(err) == 1 and err[0].startswith(f"recording: error: {p}: ") and words in err[0], err
    with pytest.raises(RecordingError, match="damaged|empty|not an MCAP"):
        summary(str(p))


def test_plotting_a_damaged_file_is_one_line_and_exit_2(run_mcap, tmp_path, capsys):
    p = _variant(run_mcap, tmp_path, "flip", _flip(lambda d: 3000))
    rc = recording.main(["plot", str(p), str(tmp_path / "x.png")])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 2 and len(err) == 1 and "damaged recording" in err[0], err
    assert not (tmp_path / "x.png").exists()


UNFINISHED = [
    ("last-100-bytes", lambda d: d[:-100], True),           # into the summary: every message is there
    ("before-summary", lambda d: d[:_summary_start(d)], True),
    ("closing-magic-flipped", _flip(lambda d: len(d) - 3), True),
    ("half", lambda d: d[:len(d) // 2], False),            # the complete chunks of the first half
    ("header-only", lambda d: d[:60], False),
]


@pytest.mark.parametrize("name, change, whole", UNFINISHED, ids=[c[0] for c in UNFINISHED])
def test_an_unfinished_recording_shows_what_it_holds(run_mcap, tmp_path, capsys, name, change, whole):
    full = summary(run_mcap)
    p = _variant(run_mcap, tmp_path, name, change)
    rc, out, err = _info(p, capsys)
    assert rc == 0, err
    assert len(err) == 1 and err[0].startswith(f"recording: warning: {p}: unfinished recording"), err
    got = _table(out)
    n = sum(got.values())
    assert f"read {n} messages" in err[0]
    if whole:
        assert got == {t: c for t, (_, c) in full.items()}
    else:
        assert all(got[t] <= full[t][1] for t in got)
        assert n < sum(c for _, c in full.values())
    if name == "half":
        assert got["/odom"] > 100  # 128 KiB chunks: a cut loses about one second of the run
    with pytest.raises(RecordingError, match="unfinished recording"):
        summary(str(p))
    # what is read is the start of the run, message for message
    whole_odom = [msg.pose.pose.position.x for _, msg, _ in recording.read_messages(run_mcap, ["/odom"])]
    part_odom = [msg.pose.pose.position.x for _, msg, _ in recording.read_messages(str(p), ["/odom"])]
    assert part_odom == whole_odom[:len(part_odom)]


def _small_recording(path, n=10, chunk_size=120):
    """A closed recording of ``n`` short text messages, a few to a chunk."""
    from rclpy.serialization import serialize_message  # noqa: PLC0415
    from std_msgs.msg import String  # noqa: PLC0415

    f = McapFile(str(path), chunk_size=chunk_size)
    cid = f.channel("/text", "std_msgs/msg/String")
    for k in range(n):
        f.write("/text", cid, serialize_message(String(data=f"message {k}")), k * 1_000_000)
    f.close()
    return open(path, "rb").read()


def test_no_single_flipped_bit_or_cut_passes_for_a_good_recording(tmp_path):
    data = _small_recording(tmp_path / "small.mcap")
    rec = recording.Recording(str(tmp_path / "small.mcap"))
    raw = [m for _, m, _ in rec.messages(decode=False)]
    assert len(raw) == 10 and rec.complete and len(_chunk_ends(data)) >= 3
    p = tmp_path / "bad.mcap"
    for pos in range(len(data)):  # every byte, one bit of each
        b = bytearray(data)
        b[pos] ^= 1 << (pos % 8)
        p.write_bytes(bytes(b))
        rec = recording.Recording(str(p))
        try:
            rec.scan()
        except RecordingError:
            continue
        assert not rec.complete and rec.note, f"a flipped bit at byte {pos} of {len(data)} passed"
    for cut in range(len(data)):
        p.write_bytes(data[:cut])
        rec = recording.Recording(str(p))
        try:
            got = [m for _, m, _ in rec.messages(decode=False)]
        except RecordingError as exc:
            assert cut < 8 and ("empty" in str(exc) or "not an MCAP" in str(exc)), (cut, exc)
            continue
        assert not rec.complete and got == raw[:len(got)], cut


def test_the_file_of_a_killed_guidance_stack_shows_what_it_holds(tmp_path, capsys):
    path = tmp_path / "killed.mcap"
    ns = f"/killed{os.getpid()}"
    proc = subprocess.Popen([PY, "-m", "mppi_guidance_ros.stack", "--scenario", "line_pursuit", "--run", "pursuit",
                             "--mode", "lockstep", "--keep-running", "--record", str(path), "--ros-args", "-r",
                             f"__ns:={ns}", "-r", f"/clock:={ns}/clock"],
                            cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while not (path.exists() and path.stat().st_size > 30000):  # a few 128 KiB chunks
            assert proc.poll() is None and time.monotonic() < deadline, proc.returncode
            time.sleep(0.05)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    rc, out, err = _info(path, capsys)
    assert rc == 0 and len(err) == 1 and "unfinished recording" in err[0], err
    got = _table(out)
    assert got[f"{ns}/odom"] > 100 and f"read {sum(got.values())} messages" in err[0]
    png = tmp_path / "killed.png"
    rc = recording.main(["plot", str(path), str(png), "--ns", ns])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert rc == 0 and png.stat().st_size > 5000
    assert len(err) == 1 and err[0].startswith("recording: warning:") and "unfinished recording" in err[0], err


# --------------------------------------------------------------------------- writing
_CAPPED = r"""
import json, resource, signal, sys
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from mppi_guidance_ros.recording import McapFile, RecordingError

ref, capped, cap = sys.argv[1], sys.argv[2], int(sys.argv[3])
data = [serialize_message(String(data=f"message {k:04d} " + "abcdefgh" * (k % 7))) for k in range(300)]

def record(path):
    f = McapFile(path, chunk_size=1024)
    cid = f.channel("/text", "std_msgs/msg/String")
    written, errors = 0, []
    for k, d in enumerate(data):
        try:
            f.write("/text", cid, d, k * 1000000)
        except RecordingError as exc:
            errors.append(str(exc))
            break
        written += 1
    try:
        f.close()
    except RecordingError as exc:
        errors.append(str(exc))
    return {"written": written, "errors": errors}

record(ref)
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
resource.setrlimit(resource.RLIMIT_FSIZE, (cap, cap))
print(json.dumps(record(capped)))
"""


def _chunk_ends(data: bytes) -> list:
    """``(end offset, messages)`` of every chunk record of a closed file (mcap's own parsers)."""
    from mcap.data_stream import ReadDataStream  # noqa: PLC0415
    from mcap.records import Chunk, Message  # noqa: PLC0415
    from mcap.stream_reader import breakup_chunk  # noqa: PLC0415
    import io  # noqa: PLC0415

    out, pos = [], 8
    while pos < len(data) - 8:
        opcode, length = struct.unpack("<BQ", data[pos:pos + 9])
        if opcode == 0x06:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
            out.append((pos + 9 + length, sum(isinstance(r, Message) for r in breakup_chunk(chunk))))
        pos += 9 + length
        if opcode == 0x0F:
            break
    return out


@pytest.mark.parametrize("where", ["mid-run", "in-the-summary"])
def test_a_write_past_a_file_size_limit_keeps_the_complete_chunks(tmp_path, where):
    ref, capped = tmp_path / "ref.mcap", tmp_path / "capped.mcap"
    if where == "mid-run":
        cap = 2500
    else:  # the data section fits, the summary does not
        subprocess.run([PY, "-c", _CAPPED, str(ref), str(tmp_path / "probe.mcap"), str(10 ** 9)], cwd=REPO,
                       env=ENV, check=True, capture_output=True, timeout=120)
        cap = os.path.getsize(ref) - 20
    r = subprocess.run([PY, "-c", _CAPPED, str(ref), str(capped), str(cap)], cwd=REPO, env=ENV,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    full, cut = ref.read_bytes(), capped.read_bytes()
    assert len(cut) == cap and cut == full[:cap]  # the start of the recording, byte for byte
    assert res["errors"] and all(e == f"record: writing {str(capped)!r} failed: File too large"
                                 for e in res["errors"]), res
    rec = recording.Recording(str(capped))
    texts = [m.data for _, m, _ in rec.messages()]
    assert not rec.complete and "unfinished recording" in rec.note
    want = sum(n for end, n in _chunk_ends(full) if end <= cap)
    assert len(texts) == want and texts == [m.data for _, m, _ in recording.read_messages(str(ref))][:want]
    if where == "mid-run":
        assert res["written"] < 300 and len(res["errors"]) == 2  # the failed write, then close
        assert 0 < want <= res["written"]
    else:
        assert res["written"] == 300 and len(res["errors"]) == 1 and want == 300  # close: the summary


def _stack(*args):
    r = subprocess.run([PY, "-m", "mppi_guidance_ros.stack", "--scenario", "line_pursuit", "--run", "pursuit",
                        "--mode", "lockstep", *args], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=180)
    ours = [ln for ln in r.stderr.splitlines() if ln.startswith("guidance_stack:")]
    return r, ours


@pytest.mark.parametrize("extra", [[], ["--keep-running"]], ids=["run", "keep-running"])
def test_guidance_stack_recording_to_a_full_disk_exits_1_with_one_line(extra):
    ns = f"/full{os.getpid()}{len(extra)}"
    r, ours = _stack("--record", "/dev/full", *extra, "--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock")
    assert r.returncode == 1, (r.returncode, r.stdout[-1000:], r.stderr[-2000:])
    assert ours == ["guidance_stack: error: record: writing '/dev/full' failed: No space left on device"], r.stderr
    assert "recorded" not in r.stdout and "Traceback" not in r.stderr and "Exception ignored" not in r.stderr


def test_the_demo_recording_to_a_full_disk_exits_1_with_one_line(tmp_path, capsys):
    from mppi_guidance_ros.cli import main  # noqa: PLC0415

    rc = main(["--scenario", "line_pursuit", "--runs", "pursuit", "--preset", "fast", "--device", "cpu",
               "--backend", "array", "--engine", "ros", "--output", str(tmp_path / "out"), "--no-plots", "--quiet",
               "--record", "/dev/full"])
    cap = capsys.readouterr()
    err = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert rc == 1 and err == ["mppi_guidance_demo: error: record: writing '/dev/full' failed: No space left on "
                               "device"], cap.err
    assert "recorded" not in cap.out


def test_the_stack_raises_a_summary_that_cannot_be_written_on_close_unless_it_is_failing_already():
    scn = load_scenario("line_pursuit", preset="fast")
    st = InProcessStack(scn, scn.run("pursuit"), record="/dev/full", executor="single").start()
    with pytest.raises(RecordingError, match="record: writing '/dev/full' failed: No space left on device"):
        st.close()  # nothing but the file's header was written: the summary fails
    with pytest.raises(ValueError, match="the run's own error"):
        with InProcessStack(scn, scn.run("pursuit"), record="/dev/full", executor="single"):
            raise ValueError("the run's own error")


@pytest.mark.parametrize("target, words", [("dir", "Is a directory"), ("/proc/x.mcap", "/proc/x.mcap")],
                         ids=["a-directory", "proc"])
def test_guidance_stack_refuses_a_record_path_it_cannot_open_before_the_run(tmp_path, target, words):
    path = str(tmp_path) if target == "dir" else target
    r, ours = _stack("--record", path)
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(ours) == 1 and ours[0].startswith("guidance_stack: error: record: cannot write") and words in ours[0]
    assert "publishing" not in r.stdout and "Traceback" not in r.stderr
