"""tfibre: a dense sphere settling through a suspension of rigid slender fibres in Stokes flow.

The Python API (see the README, "Python API"; every name is documented where it is defined):

    load_scene(source, overrides)    a validated Scene from a built-in name, a TOML file or a dict
    run(scene, observers=..., callback=..., record=...)    one realization -> Summary
    simulation(...), finish(sim)     the same in two steps (an engine.Simulation to run)
    resume(checkpoint)               continue a run saved with run(..., checkpoint=PATH)
    Summary                          the summary JSON as a typed object (to_dict())
    read_recording(path)             a .rrd read back as arrays (RecordingData)
    inspect_recording, render_recording, render_sources, initial_frame, run_sweep, read_table,
    scenes, live_url
    View, Snapshots, Video           the headless renderer's view and observers
    theory                           the paper's asymptotic small-sphere theory (a module)

Importing tfibre is cheap: the names load their modules on first use, and
Taichi initializes only when a kernel first runs.
"""

__version__ = "0.1.0"

_API = ("Scene", "SceneError", "Summary", "RecordingData", "Callback", "load_scene", "run",
        "simulation", "finish", "resume", "resumed_simulation", "read_recording", "inspect_recording", "render_recording",
        "render_sources", "initial_frame", "run_sweep", "read_table", "scenes", "live_url", "View", "Snapshots", "Video")

__all__ = list(_API) + ["theory", "__version__"]


def __getattr__(name):
    import importlib

    if name in _API:
        return getattr(importlib.import_module("tfibre.api"), name)
    if name == "theory":
        return importlib.import_module("tfibre.theory")
    raise AttributeError(f"module 'tfibre' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
