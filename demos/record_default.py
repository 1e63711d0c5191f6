"""Record the default scene to recordings/default.rrd (about 0.3 MB) and print what is inside.

    python demos/record_default.py [--out recordings/default.rrd] [--set KEY=VALUE ...]

The same as `tfibre run --record recordings/default.rrd`, from Python: a
Simulation with a tfibre.record.Recorder observer. Open the result with
`rerun recordings/default.rrd`, replay it offline with demos/replay.py, or
draw it with `tfibre render recordings/default.rrd --time 5 --time 15`.
"""

import argparse
import os
import sys

from tfibre.engine import Simulation
from tfibre.record import Recorder, format_inspection, inspect_recording
from tfibre.scene import load_scene

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "recordings", "default.rrd"))
    parser.add_argument("--scene", default=None, help="a scene file or built-in name (default: default)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = parser.parse_args(argv)
    scene = load_scene(args.scene, args.set)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    recorder = Recorder(args.out, scene.output.frame_interval)
    simulation = Simulation(scene, observers=[recorder])
    summary = simulation.run()
    if recorder.error:
        print(f"recording failed: {recorder.error}", file=sys.stderr)
        return 1
    print(format_inspection(inspect_recording(args.out)).split("\nscene:")[0])
    return 0 if summary["status"] == "completed" else 3


if __name__ == "__main__":
    sys.exit(main())
