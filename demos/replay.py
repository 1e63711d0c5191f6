"""Replay a committed recording offline, with no simulation: into the Rerun viewer or into PNGs.

    python demos/replay.py [recordings/default.rrd] [--viewer] [--times T1,T2,...] [--out FILE.png]

Default: read the recording's state at a few times (tfibre.record.read_frames)
and draw them as side-by-side panels with tfibre.render into one PNG
(NAME.replay.png in the current folder; `--plane`, `--follow` and `--size`
as for `tfibre render`). `--viewer`: open the file in the Rerun viewer on
this machine: a viewer already listening on 127.0.0.1:PORT (default 9876)
gets the data, else a new viewer is started, bound to 127.0.0.1 only.
"""

import argparse
import os
import shutil
import subprocess
import sys

import numpy as np

from tfibre.record import RecordingError, inspect_recording, read_frames

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rerun() -> str:
    return shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", nargs="?", default=os.path.join(ROOT, "recordings", "default.rrd"))
    parser.add_argument("--viewer", action="store_true", help="open it in the Rerun viewer instead")
    parser.add_argument("--port", type=int, default=9876, help="the viewer's port on 127.0.0.1")
    parser.add_argument("--times", help="sim times of the panels (default: 4 spread over the run)")
    parser.add_argument("--out", help="output PNG (default NAME.replay.png)")
    parser.add_argument("--plane", default=None, choices=("xz", "yz", "xy"))
    parser.add_argument("--follow", type=float, default=None, metavar="WINDOW")
    parser.add_argument("--size", default=None, metavar="WxH")
    args = parser.parse_args(argv)
    try:
        info = inspect_recording(args.recording)
    except RecordingError as error:
        print(f"replay: {args.recording}: {error}", file=sys.stderr)
        return 2
    if args.viewer:
        # `rerun FILE` streams to a viewer already on the port, or starts one bound to localhost
        command = [_rerun(), "--bind", "127.0.0.1", "--port", str(args.port), args.recording]
        print(" ".join(command))
        return subprocess.call(command)
    from tfibre.render import parse_times, render_panels, view_from_options, write_png

    times = (parse_times(args.times, "--times") if args.times
             else list(np.linspace(0.0, info["duration"], 4)))
    frames = read_frames(args.recording, times)
    out = args.out or os.path.splitext(os.path.basename(args.recording))[0] + ".replay.png"
    write_png(out, render_panels(frames, view_from_options(args.plane, None, args.follow, args.size)))
    print(f"{info['scene_name']}: {len(frames)} panels at t = "
          f"{', '.join(f'{f.time:.2f}' for f in frames)} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
