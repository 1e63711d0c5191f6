"""Open each committed recording in the real Rerun viewer, headless, and check the screenshot.

    python scripts/check_recordings.py [FILE.rrd ...] [--out FOLDER] [--attempts 5]

For each recording (default: recordings/*.rrd and demos/results/*.rrd) this
  1. reads it back (tfibre.record.inspect_recording: a complete tfibre recording);
  2. checks that its default blueprint is inside and holds the expected views
     (the 3-D view tracking /sphere, one time series per metric, the text views; for a
     monolayer also the face-on 2-D view of its plane, shown first, and the mode series);
  3. opens it in the stock viewer, offscreen (a CPU Vulkan driver is enough: Debian's
     mesa-vulkan-drivers):
         rerun --headless --renderer vulkan --window-size 1280x800 \
               --bind 127.0.0.1 --port P --hide-welcome-screen
     then, through the viewer's control API (rerun.experimental.ViewerClient), opens the
     file as `rerun FILE.rrd` would, waits until the viewer reports nothing still loading,
     and saves a screenshot of the window (`--screenshot-to` took its picture before a
     monolayer recording of 1-4 MB had arrived), and
  4. checks the screenshot: the 3-D panel (a monolayer's 2-D panel) (left 3/5 of the window; the
     summary and scene are tabs beside it) is not empty (fibres: enough
     pixels off its background; the sphere: enough blue pixels), and each
     metric panel (right column, top to bottom) shows its series colour.
A failed image check is retried a little later (--attempts: the first frames may still be
drawing). Screenshots are kept in --out.
Exit status 0 when every recording passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from tfibre import record  # noqa: E402

WINDOW = (1280, 800)
BACKGROUND = np.array([20, 22, 28])        # the 3-D view's background (record.default_blueprint)
MIN_FIBRE_FRACTION = 0.02                  # of the 3-D panel's pixels off the background
MIN_SPHERE_PIXELS = 40                     # of the 3-D panel clearly blue (per 1280 x 800: a sigma = 0.4 L
                                           # sphere in a monolayer's whole plane is some 150)
MIN_SERIES_PIXELS = 40                     # per metric panel, near the series colour (per 1280 x 800)
# panel boxes as fractions of the window (x0, x1, y0, y1); the right column's four rows
# share the height between the top bar and the time panel equally. Only the left part of
# the plots is used: the viewer's start-up notifications cover the top right corner.
PANEL_3D = (0.02, 0.57, 0.10, 0.93)
SERIES_X = (0.61, 0.73)


def _rerun() -> str:
    return shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")


def series_of(monolayer: bool) -> list:
    """(name, (label, colour)) of the metric panels the default blueprint shows, top to bottom."""
    return [(name, spec) for name, spec in record.METRICS.items()
            if monolayer or name not in record.PLANE_ONLY_METRICS]


def check_blueprint(path: str, monolayer: bool = False) -> list[str]:
    """Problems with the recording's default blueprint (empty when it has every expected view):
    a monolayer's also has the face-on 2-D view of /plane and the sphere-mode series."""
    import rerun.chunk as rc

    reader = rc.RrdReader(path)
    stores = reader.blueprints()
    if not stores:
        return ["no blueprint in the file"]
    views, tracking = [], []
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            kinds = batch.column("ViewBlueprint:class_identifier").to_pylist()
            names = batch.column("ViewBlueprint:display_name").to_pylist()
            views += [(kind[0], name[0]) for kind, name in zip(kinds, names) if kind and name]
        if "EyeControls3D:tracking_entity" in batch.schema.names:
            tracking += [v[0] for v in batch.column("EyeControls3D:tracking_entity").to_pylist() if v]
    expected = [("3D", None)] + [("TimeSeries", label) for _, (label, _) in series_of(monolayer)] \
        + [("TextDocument", "summary"), ("TextDocument", "scene")] + ([("2D", None)] if monolayer else [])
    problems = [f"blueprint: no {kind} view" + (f" {name!r}" if name else "")
                for kind, name in expected
                if not any(k == kind and (name is None or n == name) for k, n in views)]
    if "/sphere" not in tracking:
        problems.append("blueprint: the 3-D view does not track /sphere")
    return problems


def _box(image: np.ndarray, box) -> np.ndarray:
    height, width = image.shape[:2]
    x0, x1, y0, y1 = box
    return image[int(y0 * height):int(y1 * height), int(x0 * width):int(x1 * width)].astype(int)


def check_image(image: np.ndarray, monolayer: bool = False) -> tuple[list[str], dict]:
    """Problems with a screenshot of the default blueprint, and the measured numbers (the left
    panel is the 3-D view, or a monolayer's 2-D view of its plane)."""
    image = image[..., :3]
    problems, numbers = [], {}
    panel = _box(image, PANEL_3D)
    off = np.abs(panel - BACKGROUND).sum(axis=2) > 120
    blue = (panel[..., 2] > 150) & (panel[..., 2] > panel[..., 0] + 80) & (panel[..., 2] > panel[..., 1] + 30)
    numbers["3d_off_background"] = float(off.mean())
    scale = image.shape[0] * image.shape[1] / (WINDOW[0] * WINDOW[1])   # pixels per window point^2
    numbers["3d_blue_pixels"] = int(blue.sum())
    if off.mean() < MIN_FIBRE_FRACTION:
        problems.append(f"3-D view looks empty ({100 * off.mean():.2f} % of its pixels drawn)")
    if blue.sum() < MIN_SPHERE_PIXELS * scale:
        problems.append(f"3-D view: no sphere ({int(blue.sum())} blue pixels)")
    top, bottom = 0.05, 0.955                       # below the top bar, above the time panel
    series = series_of(monolayer)
    edges = np.linspace(top, bottom, len(series) + 1)
    for row, (name, (label, colour)) in enumerate(series):
        box = (*SERIES_X, edges[row], edges[row + 1])
        pixels = _box(image, box)
        near = np.abs(pixels - np.array(colour)).sum(axis=2) < 90
        numbers[f"series_{name}"] = int(near.sum())
        if near.sum() < MIN_SERIES_PIXELS * scale:
            problems.append(f"panel {row + 1} ({label}): its series is not drawn "
                            f"({int(near.sum())} pixels of its colour)")
    return problems, numbers


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Viewer:
    """The stock viewer, headless, driven through its control API (rerun.experimental.ViewerClient):

        rerun --headless --renderer vulkan --window-size 1280x800 --bind 127.0.0.1 --port P

    then `open` the recording, wait until the viewer reports that nothing is still loading,
    and save screenshots. (`--screenshot-to` takes its picture a few frames after start,
    before a recording of a few MB has arrived: a monolayer's 2-D and 3-D copies of every
    frame did not, on this machine.)"""

    def __init__(self, timeout: float = 60.0):
        from rerun.experimental import ViewerClient

        self.port = _free_port()
        command = [_rerun(), "--headless", "--renderer", "vulkan", "--window-size", f"{WINDOW[0]}x{WINDOW[1]}",
                   "--bind", "127.0.0.1", "--port", str(self.port), "--hide-welcome-screen"]
        self.process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                        start_new_session=True)
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                self.client.get_state()
                return
            except Exception as error:          # not listening yet
                if self.process.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"the viewer did not start: {error}") from None
                time.sleep(0.25)

    def load(self, path: str, timeout: float = 180.0) -> str | None:
        """Open `path` and wait for it to arrive; an error message, or None."""
        self.client.open(os.path.abspath(path))
        deadline = time.monotonic() + timeout
        while self.client.get_state().loading:
            if time.monotonic() > deadline:
                return f"the viewer had not loaded the recording after {timeout:.0f} s"
            time.sleep(0.25)
        return None

    def screenshot(self, out: str, settle: float) -> str | None:
        """Save the whole window to `out` after `settle` s of drawing; an error message, or None."""
        if os.path.exists(out):
            os.remove(out)
        time.sleep(settle)
        self.client.save_screenshot(os.path.abspath(out))
        return None if os.path.exists(out) else "the viewer wrote no screenshot"

    def close(self) -> None:
        try:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def check(path: str, folder: str, attempts: int) -> list[str]:
    import imageio.v3 as iio

    try:
        info = record.inspect_recording(path)
    except record.RecordingError as error:
        return [f"not readable: {error}"]
    if info["size_bytes"] > 20e6:
        return [f"{info['size_bytes'] / 1e6:.1f} MB: over the 20 MB limit for committed recordings"]
    monolayer = 'kind = "monolayer"' in (info.get("scene") or "")
    problems = check_blueprint(path, monolayer)
    if problems:
        return problems
    out = os.path.join(folder, os.path.splitext(os.path.basename(path))[0] + ".png")
    try:
        viewer = Viewer()
    except RuntimeError as error:
        return [str(error)]
    try:
        error = viewer.load(path)
        if error:
            return [error]
        for attempt in range(1, attempts + 1):    # each a little later: the first frames are still drawn
            error = viewer.screenshot(out, settle=1.0 * attempt)
            if error:
                problems = [error]
                continue
            problems, numbers = check_image(iio.imread(out), monolayer)
            print(f"    attempt {attempt}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                   for k, v in numbers.items()))
            if not problems:
                break
        return problems
    finally:
        viewer.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="*")
    parser.add_argument("--out", default=os.path.join(tempfile.gettempdir(), "tfibre-screenshots"),
                        help="folder for the screenshots (default: tfibre-screenshots in the temp folder)")
    parser.add_argument("--attempts", type=int, default=5)
    args = parser.parse_args(argv)
    paths = args.recordings or sorted(glob.glob(os.path.join(ROOT, "recordings", "*.rrd"))
                                      + glob.glob(os.path.join(ROOT, "demos", "results", "*.rrd")))
    if not paths:
        print("check_recordings: no recordings found")
        return 1
    os.makedirs(args.out, exist_ok=True)
    failed = 0
    for path in paths:
        print(f"{path}:")
        problems = check(path, args.out, args.attempts)
        for problem in problems:
            print(f"    FAIL {problem}")
        print("    ok" if not problems else "    failed")
        failed += bool(problems)
    print(f"check_recordings: {len(paths) - failed} of {len(paths)} recordings pass "
          f"(screenshots in {args.out})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
