"""What a Rerun recording costs: file size, wall time and CPU, with and without --record.

    python benchmarks/recording.py [SCENE ...] [--repeats N] [--set KEY=VALUE ...]

Runs `tfibre run SCENE --quiet` and `tfibre run SCENE --quiet --record
FILE.rrd` alternately, REPEATS times each (after one warm-up run), each in a
fresh process, and prints one table row per scene (medians over the repeats):

  wall         the whole `tfibre run` process (start-up, set-up, run, outputs)
  loop         the run's `wall_seconds` (the event loop with its observers,
               including the wait for the recording writer at the end)
  recorder     CPU time the Recorder's observer calls take in the simulation's
               thread, and its share of the plain run's loop
  end wait     wall time `finish` waits for the writer to write the rest
  writer CPU   CPU time of the recording writer, a child process that makes
               the Rerun calls while the simulation runs (mostly importing the
               Rerun SDK, about 0.5 s)

The two variants are interleaved so drifting machine load hits both. With a
core to spare for the writer, recording costs the run about "recorder" plus
"end wait"; where every core is busy it also pays for the writer's CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
RUNNER = """
import json, resource, sys, time
from tfibre import record

timing = {"observer_cpu": 0.0, "finish_wait": 0.0}


class TimedRecorder(record.Recorder):
    def start(self, *args):
        began = time.thread_time()
        super().start(*args)
        timing["observer_cpu"] += time.thread_time() - began

    def step(self, *args):
        began = time.thread_time()
        super().step(*args)
        timing["observer_cpu"] += time.thread_time() - began

    def finish(self, *args):
        began = time.perf_counter()
        super().finish(*args)
        timing["finish_wait"] = time.perf_counter() - began


record.Recorder = TimedRecorder
from tfibre.cli import main
code = main(sys.argv[1:])
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
sys.stderr.write(json.dumps({"code": code, "sim_cpu": me.ru_utime + me.ru_stime,
                             "writer_cpu": kids.ru_utime + kids.ru_stime, **timing}) + "\\n")
"""

def _run(scene: str, sets: list, folder: str, record: bool) -> dict:
    summary = os.path.join(folder, "summary.json")
    recording = os.path.join(folder, "run.rrd")
    command = [sys.executable, "-c", RUNNER, "run", scene, "--quiet", "--summary", summary]
    for item in sets:
        command += ["--set", item]
    if record:
        command += ["--record", recording]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    start = time.perf_counter()
    done = subprocess.run(command, env=env, cwd=folder, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    usage = json.loads(done.stderr.strip().splitlines()[-1])
    if usage["code"] not in (0, 3):
        raise SystemExit(f"tfibre run failed: {done.stderr.strip()}")
    with open(summary) as stream:
        result = json.load(stream)
    row = {"wall": wall, "loop": result["wall_seconds"], "sim_cpu": usage["sim_cpu"],
           "writer_cpu": usage["writer_cpu"], "observer_cpu": usage["observer_cpu"],
           "finish_wait": usage["finish_wait"], "size": 0, "frames": 0}
    if record:
        from tfibre.record import inspect_recording
        row["size"] = os.path.getsize(recording)
        row["frames"] = inspect_recording(recording)["frames"]
        os.remove(recording)
    return row


def measure(scene: str, sets: list, repeats: int) -> dict:
    plain, recorded = [], []
    with tempfile.TemporaryDirectory() as folder:
        _run(scene, sets, folder, True)                  # warm the caches (Taichi kernels, .pyc)
        for _ in range(repeats):
            plain.append(_run(scene, sets, folder, False))
            recorded.append(_run(scene, sets, folder, True))
    result = {"scene": " ".join([scene, *sets])}
    for key in plain[0]:
        result[key] = statistics.median(r[key] for r in plain)
        result[key + "_record"] = statistics.median(r[key] for r in recorded)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", default=["default"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start; medians of "
          f"{args.repeats} runs each")
    print("| scene | frames | .rrd size | wall [s] | with --record | cost | loop [s] | "
          "with --record | cost | recorder in the loop | end wait [s] | writer CPU [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene in args.scenes:
        r = measure(scene, args.set, args.repeats)

        def cost(key):
            return f"{100 * (r[key + '_record'] / r[key] - 1):+.0f} %"
        print(f"| {r['scene']} | {r['frames_record']:.0f} | {r['size_record'] / 1e6:.2f} MB | "
              f"{r['wall']:.2f} | {r['wall_record']:.2f} | {cost('wall')} | "
              f"{r['loop']:.2f} | {r['loop_record']:.2f} | {cost('loop')} | "
              f"{r['observer_cpu_record']:.3f} s CPU ({100 * r['observer_cpu_record'] / r['loop']:.1f} %) | "
              f"{r['finish_wait_record']:.3f} | {r['writer_cpu_record']:.2f} |", flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
