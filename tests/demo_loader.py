"""Loading a script of demos/ as a module for the tests that check it (its sibling scripts
importable while it loads, as when it runs from demos/)."""

import importlib.util
import pathlib
import sys

DEMOS = pathlib.Path(__file__).resolve().parents[1] / "demos"


def demo_module(name: str):
    """demos/NAME.py, loaded afresh."""
    sys.path.insert(0, str(DEMOS))
    try:
        spec = importlib.util.spec_from_file_location(f"{name}_demo", DEMOS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(DEMOS))
    return module
