"""Benchmark: wall time per monolayer realization at nL^2 = 2, 4 and 6 (section 7), with and without lubrication.

    python benchmarks/monolayer.py [--concentrations 2,4,6] [--seeds 1] [--gaps auto,0]
                                   [--column 8x32] [--budget 1800] [--out benchmarks/monolayer.md]

Each realization is `tfibre run monolayer` with fibres.concentration = nL^2 on a W x H plane
(sigma = 0.4 L, r = 20, physics.lubrication_gap as given), run in a fresh process, one at a
time. The table gives the summary's wall time (the event loop, without start-up), the steps,
the steps per second, C_d and the lubricating links. `--budget` is numerics.max_wall_seconds per run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def run_one(concentration: float, seed: int, gap: str, width: float, height: float, budget: float) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        summary = os.path.join(folder, "summary.json")
        command = [sys.executable, "-m", "tfibre", "run", "monolayer", "--quiet", "--summary", summary,
                   "--set", f"fibres.concentration={concentration:g}", "--set", f"scene.seed={seed}",
                   "--set", f"column.width={width:g}", "--set", f"column.height={height:g}",
                   "--set", f"physics.lubrication_gap={gap}",
                   "--set", f"numerics.max_wall_seconds={budget:g}"]
        subprocess.run(command, check=False, cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT})
        with open(summary, encoding="utf-8") as stream:
            return json.load(stream)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--concentrations", default="2,4,6")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--gaps", default="auto,0", help="physics.lubrication_gap values")
    parser.add_argument("--column", default="8x32", help="plane W x H [L]")
    parser.add_argument("--budget", type=float, default=1800.0, help="wall seconds per realization at most")
    parser.add_argument("--out", default=os.path.join(HERE, "monolayer.md"))
    args = parser.parse_args(argv)
    width, height = (float(v) for v in args.column.lower().split("x"))
    rows = []
    for concentration in (float(c) for c in args.concentrations.split(",")):
        for gap in args.gaps.split(","):
            for seed in range(1, args.seeds + 1):
                s = run_one(concentration, seed, gap, width, height, args.budget)
                lub = (s.get("monolayer") or {}).get("lubrication") or {}
                rows.append((concentration, gap, seed, s["status"], s["wall_seconds"], s["steps"],
                             s.get("drag_coefficient"), lub.get("started", "-"), lub.get("largest_bundle", "-")))
                print(rows[-1], file=sys.stderr)
    lines = ["# Monolayer: wall time per realization", "",
             f"`python benchmarks/monolayer.py --concentrations {args.concentrations} --seeds {args.seeds} "
             f"--gaps {args.gaps} --column {args.column}`; sigma = 0.4 L, r = 20, {args.column} L plane; "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, one realization at a time.",
             "", "| nL^2 | lubrication_gap | seed | status | wall s | steps | steps/s | C_d | links started | largest bundle |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c, gap, seed, status, wall, steps, cd, started, bundle in rows:
        cd_text = f"{cd:.4f}" if isinstance(cd, float) else "-"
        lines.append(f"| {c:g} | {gap} | {seed} | {status} | {wall:.0f} | {steps} | {steps / max(wall, 1e-9):.0f} | "
                     f"{cd_text} | {started} | {bundle} |")
    with open(args.out, "w", encoding="utf-8") as stream:
        stream.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
