"""Stability / accuracy study of the coupling for the shipped scenarios (not a test).

For each scenario and each (algorithm, step, adaptive tolerance) it runs the co-simulation over
a horizon, the monolithic reference on the same grid, and prints the worst signal's max error
relative to its reference peak, the wall time, and whether the run stayed bounded. Numbers go
to docs/performance.md.

    python benchmarks/step_study.py [--horizon 1.0] [--scenarios single_beam_circular ...]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrator.cosim.comparison import compare, reference_for, worst
from orchestrator.cosim.master import Master
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = [
    ("gauss-seidel", 1e-4, None),
    ("gauss-seidel", 4e-4, None),
    ("implicit", 1e-3, None),
    ("implicit", 5e-3, None),
    ("implicit", 1e-3, 1e-2),
    ("implicit", 1e-3, 5e-3),
]


def variant(path: Path, horizon: float, algorithm: str, step: float, tol) -> Path:
    raw = json.loads(path.read_text())
    raw["experiment"]["stop"] = horizon
    raw["experiment"]["step"] = step
    raw["coupling"] = {"algorithm": algorithm,
                       "adaptive": None if tol is None else
                       {"tolerance": tol, "min_step": step / 32, "max_step": step}}
    out = Path(tempfile.mkdtemp()) / path.name
    out.write_text(json.dumps(raw))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--horizon", type=float, default=1.0)
    p.add_argument("--scenarios", nargs="*", default=None)
    args = p.parse_args(argv)
    names = args.scenarios or sorted(f.stem for f in (ROOT / "scenarios").glob("*_beam_*.json")
                                     if "optimize" not in f.stem)
    print(f"{'scenario':22s} {'algorithm':13s} {'H [s]':>8s} {'adapt tol':>9s} "
          f"{'worst max/peak':>14s} {'worst signal':22s} {'wall [s]':>8s}")
    for name in names:
        for algorithm, step, tol in SETTINGS:
            sc = load_scenario(variant(ROOT / "scenarios" / f"{name}.json", args.horizon,
                                       algorithm, step, tol))
            t0 = time.perf_counter()
            res = Master(sc).run()
            wall = time.perf_counter() - t0
            if not res.complete or not all(np.all(np.isfinite(v)) for v in res.data.values()):
                print(f"{name:22s} {algorithm:13s} {step:8.1e} {tol or '-':>9} "
                      f"{'failed':>14s} {res.message[:22]:22s} {wall:8.2f}")
                continue
            ref = reference_for(sc)
            table = compare(res.t, res.data, ref.t, ref.data)
            name_w, rel = worst(table)
            shown = "unstable" if not math.isfinite(rel) or rel > 10 else f"{rel:.4%}"
            print(f"{name:22s} {algorithm:13s} {step:8.1e} {tol or '-':>9} {shown:>14s} "
                  f"{name_w:22s} {wall:8.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
