"""``python -m mppi_guidance_ros.recording info|plot FILE``: inspect or plot a recording."""

from __future__ import annotations

import sys

from .errors import RecordingError
from .plot import plot_recording
from .reader import Recording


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
