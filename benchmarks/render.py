"""Benchmark: headless render time of the initial state of a scene (Taichi rasterizer, CPU).

    python benchmarks/render.py [--scenes default,paper-n12] [--sizes 480x800,1280x800] [--repeats 5]

For each scene and panel size prints the first render in this process (it
includes Taichi's kernel load or compile: about 0.3 s from the offline cache,
more on a fresh machine) and the median of the following renders, plus the
PNG encode time. Target: the 24,576-fibre paper-n12 scene at 1280x800 in
well under a few seconds on the 2-core machine.
"""

import argparse
import io
import statistics
import time

import imageio.v3 as iio

from tfibre.engine import Simulation
from tfibre.render import View, frame_from_state, parse_size, render_panels
from tfibre.scene import load_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="default,paper-n12")
    parser.add_argument("--sizes", default="480x800,1280x800")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    for name in args.scenes.split(","):
        simulation = Simulation(load_scene(name))
        frame = frame_from_state(simulation.model, simulation.state)
        for size in args.sizes.split(","):
            width, height = parse_size(size)
            view = View(width=width, height=height)
            start = time.perf_counter()
            image = render_panels([frame], view)
            first = time.perf_counter() - start
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                image = render_panels([frame], view)
                times.append(time.perf_counter() - start)
            start = time.perf_counter()
            iio.imwrite(io.BytesIO(), image, extension=".png")
            encode = time.perf_counter() - start
            print(f"{name:<10} {simulation.model.fibre_count:>6} fibres  {size:>9}: "
                  f"first {first:.3f} s, then median {statistics.median(times):.3f} s; "
                  f"PNG encode {encode:.3f} s")


if __name__ == "__main__":
    main()
