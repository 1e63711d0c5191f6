"""The `tfibre` command line: thin wrappers over scene, engine and record.

Exit status: 0 the run completed; 2 bad input (one line on stderr naming the
problem); 3 the run stopped before the sphere reached the column bottom
(no progress, the event limit, the wall-time budget): the summary is written
with its status, and no drag coefficient is reported; 130 (SIGINT) or 143
(SIGTERM): the run was stopped cleanly, status "interrupted", its summary and
recording written and, with --checkpoint, a checkpoint to `tfibre resume`. `tfibre sweep`: 0 every realization has a
result (whatever its status), 2 a bad sweep file, 3 some realizations failed
and are missing (a rerun retries them), 130 interrupted. `tfibre inspect` and
`tfibre render`: 2 for a recording that is missing, not a tfibre recording, or
truncated, and for a bad scene source. 141: the output pipe closed (e.g. `tfibre scenes | head -1`).
Every command goes through the Python API (tfibre.api); this module parses
arguments and prints.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3
EXIT_BROKEN_PIPE = 141    # 128 + SIGPIPE, as a shell reports a command killed by a closed pipe
EXIT_INTERRUPTED = 130    # 128 + SIGINT


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        sys.stderr.write(f"tfibre: error: {message} (see tfibre --help)\n")
        sys.exit(EXIT_BAD_INPUT)


def _fail(message: str) -> int:
    sys.stderr.write(f"tfibre: error: {message}\n")
    return EXIT_BAD_INPUT


def _os_error(error: OSError) -> str:
    """One line for an OSError: the path and what is wrong with it."""
    reason = {20: "not a folder on the way", 21: "is a folder", 17: "not a folder on the way"}.get(
        error.errno, error.strerror or str(error))
    return f"{error.filename or ''}: {reason}".strip(": ")


def _command_scenes(args) -> int:
    from . import api

    scenes = api.scenes()
    width = max(len(name) for name in scenes)
    for name, description in scenes.items():
        print(f"{name:<{width}}  {description}")
    return 0


def _view(args):
    """The render View from --plane/--direction/--follow/--size (ValueError if bad)."""
    from .render import view_from_options

    return view_from_options(args.plane, args.direction, args.follow, args.size)


def _render_observers(args) -> list:
    """Factories scene -> observer for --snapshots and --video, validated before the run."""
    from . import api
    from .render import parse_times, video_unavailable_reason

    makers = []
    if args.snapshots is not None or args.video:
        view = _view(args)
    if args.snapshots is not None:
        times = parse_times(args.snapshots, "--snapshots")
        makers.append(lambda scene: api.Snapshots(
            times, args.snapshot_out or f"{scene.scene.name}.snapshots.png", view))
    if args.video:
        reason = video_unavailable_reason()
        if reason:
            raise ValueError(reason)
        makers.append(lambda scene: api.Video(args.video, scene.output.frame_interval, view))
    return makers


def _live_url(address):
    """--live [ADDRESS] -> a gRPC URL with a viewer listening (ValueError if none), or None."""
    if address is None:
        return None
    from . import api

    return api.live_url(address or None)      # RecordingError is a ValueError


def _command_inspect(args) -> int:
    from . import api
    from .record import RecordingError, format_inspection

    try:
        info = api.inspect_recording(args.recording)
    except (RecordingError, OSError) as error:
        return _fail(f"{args.recording}: {getattr(error, 'strerror', None) or error}")
    print(json.dumps(info, indent=2) if args.json else format_inspection(info))
    return 0


def _command_run(args) -> int:
    from . import api
    from .scene import SceneError

    if args.live and args.scene is None and ":" not in args.live and not args.live.isdigit():
        args.scene, args.live = args.live, ""       # `tfibre run --live SCENE`
    try:
        render_observers = _render_observers(args)
        live = _live_url(args.live)
    except ValueError as error:
        return _fail(str(error))
    from .checkpoint import CheckpointError

    if args.checkpoint and render_observers:
        return _fail("--checkpoint: snapshots and videos are not continued by `tfibre resume`; "
                     "render them from the recording afterwards (tfibre render)")
    try:
        scene = api.load_scene(args.scene, args.set or ())
        record_path = args.record or scene.output.recording
        summary_path = args.summary or scene.output.summary or f"{scene.scene.name}.summary.json"
        from .files import check_writable
        check_writable(summary_path)
        observers = [make(scene) for make in render_observers]
        simulation = api.simulation(scene, observers=observers, record=record_path, live=live,
                                    progress=not args.quiet, checkpoint=args.checkpoint)
    except (SceneError, CheckpointError) as error:
        return _fail(str(error))
    except OSError as error:
        return _fail(_os_error(error))
    return _finish_run(args, simulation, summary_path, record_path)


def _finish_run(args, simulation, summary_path: str, record_path: str) -> int:
    """Run a built (or continued) Simulation, print its summary; the exit status."""
    from . import api

    try:
        summary = api.finish(simulation, summary_path=summary_path)
    except OSError as error:       # the summary could not be written after all
        return _fail(_os_error(error))
    if not args.quiet:
        _print_summary(summary.to_dict(), summary_path, record_path)
        for observer in simulation.observers:
            if getattr(observer, "written", None):
                print(f"  {observer.written}")
    if summary.status == "interrupted":
        where = simulation.checkpoint.path if simulation.checkpoint is not None else None
        sys.stderr.write(f"tfibre: run interrupted: {summary.message}; "
                         + (f"continue it with `tfibre resume {where}`\n" if where else
                            "no checkpoint was asked for (--checkpoint FILE), so it cannot be continued\n"))
        return 128 + int(simulation.stop_request)
    if not summary.completed:
        sys.stderr.write(f"tfibre: run incomplete ({summary.status}): {summary.message}"
                         + (f"; continue it with `tfibre resume {simulation.checkpoint.path}`"
                            if summary.status == "wall_limit" and simulation.checkpoint is not None else "")
                         + "\n")
        return EXIT_INCOMPLETE
    return 0


def _command_resume(args) -> int:
    from . import api
    from .checkpoint import CheckpointError

    try:
        simulation, header = api.resumed_simulation(args.checkpoint, progress=not args.quiet)
        summary_path = (args.summary or header["summary_path"]
                        or f"{simulation.scene.scene.name}.summary.json")
        from .files import check_writable
        check_writable(summary_path)
    except CheckpointError as error:
        return _fail(str(error))
    except OSError as error:
        return _fail(f"{args.checkpoint}: {_os_error(error)}")
    except RuntimeError as error:     # the recording lacks frames the checkpoint has seen
        return _fail(f"{args.checkpoint}: cannot continue its recording: {error}")
    if not args.quiet:
        print(f"continuing {simulation.scene.scene.name!r} from t = {header['time']:.4f} "
              f"({header['steps']} steps done)")
    return _finish_run(args, simulation, summary_path, header["recording"])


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


def _add_view_options(parser) -> None:
    parser.add_argument("--plane", choices=("xz", "yz", "xy"), default=None,
                        help="orthographic view plane of the images (default xz)")
    parser.add_argument("--direction", metavar="DX,DY,DZ",
                        help="view along this direction instead of a plane")
    parser.add_argument("--follow", metavar="WINDOW", type=float,
                        help="a window WINDOW L high that follows the sphere (default: the column)")
    parser.add_argument("--size", metavar="WxH", help="pixels per panel (default 480x800)")


def _command_render(args) -> int:
    from . import api
    from .render import parse_times

    try:
        times = parse_times(args.time, "--time") if args.time else []
        view = _view(args)
    except ValueError as error:
        return _fail(str(error))
    recordings = [source for source in args.sources if api.is_recording_source(source)]
    for recording in recordings:
        if not os.path.isfile(recording):
            return _fail(f"{recording}: no such file")
    if args.set and len(recordings) == len(args.sources):
        return _fail("--set: no scene among the sources (it overrides the keys of scenes drawn at their start)")
    out = args.out or os.path.splitext(os.path.basename(args.sources[0]))[0] + ".png"
    try:
        frames = api.render_sources(args.sources, times, out, view, args.set or ())
    except ValueError as error:           # SceneError, RecordingError, a scene asked for t > 0
        return _fail(str(error))
    except OSError as error:
        return _fail(f"{out}: {_os_error(error).split(': ', 1)[-1]}")
    print(f"{len(frames)} panel(s) at t = {', '.join(f'{f.time:g}' for f in frames)} -> {out}")
    return 0


def _command_sweep(args) -> int:
    from . import api
    from .scene import SceneError

    if args.workers is not None and args.workers < 1:
        return _fail(f"--workers {args.workers}: at least one worker is needed (valid: an integer >= 1)")
    try:
        report = api.run_sweep(args.sweep_file, scheduler=args.scheduler, workers=args.workers,
                               progress=not args.quiet)
        sweep = report.sweep
    except SceneError as error:
        return _fail(str(error))
    except OSError as error:
        return _fail(f"{error.filename or ''}: {error.strerror or error}".strip(": "))
    if not args.quiet:
        print(f"sweep {args.sweep_file}: {len(sweep.points)} point(s) x {sweep.realizations} "
              f"realization(s): {report.ran} run now, {report.skipped} already finished")
        print(f"  {report.completed} completed, {report.incomplete} incomplete "
              f"(excluded from the means), {report.missing} missing")
        print(f"  tables -> {report.tables['results']}, {report.tables['points']}, "
              f"{report.tables['profiles']}")
    for name, message in list(report.failures.items())[:5]:
        sys.stderr.write(f"tfibre: realization {name} failed: {message}\n")
    if report.interrupted:
        sys.stderr.write("tfibre: sweep interrupted; run it again to continue\n")
        return 128 + (report.stop_signal or 2)       # 130 SIGINT, 143 SIGTERM
    if report.missing:
        sys.stderr.write(f"tfibre: sweep unfinished: {report.missing} realization(s) missing "
                         f"({len(report.failures)} failed); run it again to retry them\n")
        return EXIT_INCOMPLETE
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tfibre", description="A dense sphere settling through a suspension "
                     "of rigid slender fibres (Harlen, Sundararajakumar & Koch 1999).")
    from . import __version__
    parser.add_argument("--version", action="version", version=f"tfibre {__version__}")
    parser.add_argument("--verbose", action="store_true",
                        help="let library messages through (the Taichi banner, dependency warnings)")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    common = argparse.ArgumentParser(add_help=False)     # options every command takes too
    common.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS,
                        help="let library messages through (the Taichi banner, dependency warnings)")

    run = commands.add_parser("run", parents=[common],
                              help="run one scene (default: the embedded default scene)")
    run.add_argument("scene", nargs="?", default=None,
                     help="a TOML scene file or a built-in name (see `tfibre scenes`)")
    run.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help="override one scene key (repeatable)")
    run.add_argument("--summary", metavar="PATH", help="summary JSON path "
                     "(default: output.summary, else NAME.summary.json)")
    run.add_argument("--record", metavar="PATH", help="write a Rerun recording (.rrd)")
    run.add_argument("--live", nargs="?", const="", default=None, metavar="ADDRESS",
                     help="stream the recording to a running Rerun viewer: on this machine "
                     "(rerun+http://127.0.0.1:9876/proxy), or at ADDRESS (HOST:PORT or a "
                     "rerun+http:// URL)")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    run.add_argument("--snapshots", metavar="T1,T2,...", help="at the end, write one PNG with a "
                     "panel at each of these sim times (the first step at or after each)")
    run.add_argument("--snapshot-out", metavar="PATH",
                     help="the snapshots PNG (default NAME.snapshots.png)")
    run.add_argument("--video", metavar="FILE.mp4", help="an MP4 with a frame every "
                     "output.frame_interval (needs imageio's ffmpeg plugin)")
    run.add_argument("--checkpoint", metavar="FILE", help="save the run in FILE every "
                     "output.checkpoint_interval of sim time and when SIGINT or SIGTERM stops it "
                     "(continue it with `tfibre resume FILE`; removed when the run completes)")
    _add_view_options(run)
    run.set_defaults(handler=_command_run)

    resume = commands.add_parser("resume", parents=[common], help="continue a run from its checkpoint "
                                 "(same summary and recording as a run never stopped)")
    resume.add_argument("checkpoint", metavar="FILE", help="a checkpoint written by `tfibre run --checkpoint`")
    resume.add_argument("--summary", metavar="PATH", help="summary JSON path (default: the original run's)")
    resume.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    resume.set_defaults(handler=_command_resume)

    render = commands.add_parser("render", parents=[common], help="draw recordings' states at given times, or "
                                 "scenes' initial configurations, into a PNG of side-by-side panels, headless")
    render.add_argument("sources", nargs="+", metavar="SOURCE",
                        help="a tfibre recording (FILE.rrd), or a scene (a TOML file or a built-in name) drawn "
                        "at its start without running it; several give panels side by side, in order")
    render.add_argument("--time", action="append", metavar="T",
                        help="sim time of a panel of each recording (repeatable; T1,T2 also accepted; "
                        "needed for a recording; a scene has only 0)")
    render.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        help="override one key of every scene source (repeatable)")
    render.add_argument("--out", metavar="FILE.png", help="output PNG (default: the first source's name with .png, in this folder)")
    _add_view_options(render)
    render.set_defaults(handler=_command_render)

    sweep = commands.add_parser("sweep", parents=[common], help="run many realizations over a grid of scene keys, "
                                "locally or on a Dask cluster; resumable")
    sweep.add_argument("sweep_file", metavar="SWEEP.toml", help="a sweep file (see README, Sweeps)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", help="run on the running dask.distributed "
                       "scheduler at ADDRESS (e.g. tcp://host:8786) instead of local processes")
    sweep.add_argument("--workers", metavar="N", type=int,
                       help="local worker processes (default: sweep.workers, else the CPU count)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    sweep.set_defaults(handler=_command_sweep)

    inspect = commands.add_parser("inspect", parents=[common], help="print a recording's scene, duration, "
                                  "frame count and summary")
    inspect.add_argument("recording", metavar="FILE.rrd", help="a tfibre recording")
    inspect.add_argument("--json", action="store_true", help="print everything as JSON")
    inspect.set_defaults(handler=_command_inspect)

    scenes = commands.add_parser("scenes", parents=[common], help="list the built-in scenes")
    scenes.set_defaults(handler=_command_scenes)
    return parser


def main(argv=None) -> int:
    """Run the command line; returns the exit status (see the module docstring)."""
    args = build_parser().parse_args(argv)
    verbose_before = os.environ.get("TFIBRE_VERBOSE")
    if args.verbose:
        os.environ["TFIBRE_VERBOSE"] = "1"
    with warnings.catch_warnings():
        if not args.verbose and not sys.warnoptions:   # dependencies' warnings stay quiet
            warnings.simplefilter("ignore")             # (-W or PYTHONWARNINGS still rule)
        try:
            code = args.handler(args)
            sys.stdout.flush()
        except BrokenPipeError:   # `tfibre ... | head`: the reader left; stop quietly
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return EXIT_BROKEN_PIPE
        except KeyboardInterrupt:
            sys.stderr.write("tfibre: interrupted\n")
            return EXIT_INTERRUPTED
        finally:
            if args.verbose:
                if verbose_before is None:
                    os.environ.pop("TFIBRE_VERBOSE", None)
                else:
                    os.environ["TFIBRE_VERBOSE"] = verbose_before
    return code


if __name__ == "__main__":
    sys.exit(main())
