"""Pin contact-only results: run named cases and write or compare (C_d, steps, events, path digest).

    python scripts/pin_summaries.py write FILE.json [--quick]
    python scripts/pin_summaries.py compare FILE.json [--quick]

Cases: every built-in scene; the first realizations of each theory-check sweep
(the sweep's own derived seeds); the committed recordings' scenes. Used to
show that a refactor leaves results the same, bit for bit (exit 1 if any differs).
"""

import hashlib
import json
import sys

import numpy as np

from tfibre.engine import Simulation
from tfibre.scene import builtin_scenes, load_scene
from tfibre.sweep import derive_seed


def _toml(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, str) else repr(value)


def cases(quick: bool):
    names = sorted(builtin_scenes())
    if quick:
        names = [n for n in names if n != "paper-n12"]
    for name in names:
        yield name, name, []
    for sigma, seed in (("0.05", 401), ("0.1", 402), ("0.2", 403)):
        path = f"demos/sweeps/theory_check_sigma{sigma}.toml"
        import tomllib
        with open(path, "rb") as handle:
            table = tomllib.load(handle)
        sets = [f"{k}={_toml(v)}" for k, v in table["sweep"]["set"].items()]
        sets += [f"{k}={_toml(v[0])}" for k, v in table["grid"].items()]
        base_seed = table["sweep"]["seed"]
        for realization in range(1 if quick else 3):
            yield (f"theory-{sigma}-r{realization}", table["sweep"]["base"],
                   sets + [f"scene.seed={derive_seed(base_seed, 0, realization)}"])
    yield "dense-n3", "default", ["scene.name=dense-n3", "fibres.concentration=3", "column.width=4",
                                  "column.depth=4", "column.height=16"]
    yield "pinned-bed-n1", "pinned-bed", ["scene.name=pinned-bed-n1", "sphere.diameter=0.5",
                                         "fibres.concentration=1"]


def pin(name, source, sets):
    summary = Simulation(load_scene(source, sets)).run()
    path = np.asarray(summary["path_samples"], np.float64)
    return {"drag_coefficient": summary["drag_coefficient"], "steps": summary["steps"],
            "events": summary["events"], "status": summary["status"],
            "mean_contacting_fibres": summary["mean_contacting_fibres"],
            "max_drift_correction": summary["max_drift_correction"],
            "path_sha1": hashlib.sha1(path.tobytes()).hexdigest()}


def main(argv):
    mode, file = argv[0], argv[1]
    quick = "--quick" in argv
    got = {}
    for name, source, sets in cases(quick):
        got[name] = pin(name, source, sets)
        print(name, got[name]["drag_coefficient"], got[name]["steps"], flush=True)
    if mode == "write":
        with open(file, "w") as handle:
            json.dump(got, handle, indent=1)
        return 0
    want = json.load(open(file))
    bad = [n for n in got if got[n] != want.get(n)]
    for n in bad:
        print("DIFFERS", n, "\n  was", want.get(n), "\n  now", got[n])
    print("all same" if not bad else f"{len(bad)} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
