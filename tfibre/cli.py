"""The `tfibre` command line: thin wrappers over scene, engine and record.

Exit status: 0 the run completed; 2 bad input (one line on stderr naming the
problem); 3 the run stopped before the sphere reached the column bottom
(no progress, or the event limit): the summary is written with its status,
and no drag coefficient is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        sys.stderr.write(f"tfibre: error: {message} (see tfibre --help)\n")
        sys.exit(EXIT_BAD_INPUT)


def _fail(message: str) -> int:
    sys.stderr.write(f"tfibre: error: {message}\n")
    return EXIT_BAD_INPUT


def write_json_atomic(path: str, data: dict) -> None:
    """Write JSON through a temporary file in the same folder, then rename."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=folder)
    with os.fdopen(handle, "w") as stream:
        json.dump(data, stream, indent=2)
        stream.write("\n")
    os.replace(temporary, path)


def _command_scenes(args) -> int:
    from .scene import builtin_scenes

    scenes = builtin_scenes()
    width = max(len(name) for name in scenes)
    for name, description in scenes.items():
        print(f"{name:<{width}}  {description}")
    return 0


def _command_run(args) -> int:
    from .scene import SceneError, load_scene

    try:
        scene = load_scene(args.scene, args.set or ())
        from .engine import Simulation
        from .record import Recorder

        observers = []
        record_path = args.record or scene.output.recording
        simulation = Simulation(scene, progress=not args.quiet)
        if record_path:
            observers.append(Recorder(record_path, scene.output.frame_interval))
        simulation.observers = observers
    except SceneError as error:
        return _fail(str(error))
    except OSError as error:
        return _fail(f"{error.filename or ''}: {error.strerror or error}".strip(": "))
    summary = simulation.run()
    summary_path = args.summary or scene.output.summary or f"{scene.scene.name}.summary.json"
    write_json_atomic(summary_path, summary)
    if not args.quiet:
        _print_summary(summary, summary_path, record_path)
    if summary["status"] != "completed":
        sys.stderr.write(f"tfibre: run incomplete ({summary['status']}): {summary['message']}\n")
        return EXIT_INCOMPLETE
    return 0


def _print_summary(summary: dict, summary_path: str, record_path: str) -> None:
    def show(value, digits=4):
        return "n/a" if value is None else f"{value:.{digits}f}"

    events = summary["events"]
    made = events["contact_made_sphere_fibre"] + events["contact_made_fibre_fibre"]
    print(f"scene {summary['scene']['scene']['name']!r}, seed {summary['seed']}, "
          f"{summary['fibre_count']} fibres: {summary['status']}")
    print(f"  drag coefficient C_d      {show(summary['drag_coefficient'])}")
    print(f"  mean contacting fibres    {show(summary['mean_contacting_fibres'], 3)}")
    print(f"  fell {summary['fall_distance']:.2f} L in {summary['sim_time']:.2f} L/U0, "
          f"{summary['steps']} steps, {made} contacts made, "
          f"{events['broken_by_force']} broken by force, {events['broken_by_sliding_off']} slid off")
    print(f"  wall time {summary['wall_seconds']:.2f} s; summary -> {summary_path}"
          + (f"; recording -> {record_path} (view: rerun {record_path})" if record_path else ""))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tfibre", description="A dense sphere settling through a suspension "
                     "of rigid slender fibres (Harlen, Sundararajakumar & Koch 1999).")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"tfibre {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = commands.add_parser("run", help="run one scene (default: the embedded default scene)")
    run.add_argument("scene", nargs="?", default=None,
                     help="a TOML scene file or a built-in name (see `tfibre scenes`)")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one scene key (repeatable)")
    run.add_argument("--summary", metavar="PATH", help="summary JSON path "
                     "(default: output.summary, else NAME.summary.json)")
    run.add_argument("--record", metavar="PATH", help="write a Rerun recording (.rrd)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    run.set_defaults(handler=_command_run)

    scenes = commands.add_parser("scenes", help="list the built-in scenes")
    scenes.set_defaults(handler=_command_scenes)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
