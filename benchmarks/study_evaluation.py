"""What a study's search evaluation costs per family, with and without the fast paths.

A benchmark, never a test. A right-hand side of the model-exchange master asks each drive's
gear law for ``(N_g, dN_g/dtheta2)``, each set-point generator for its angle and rate at one
instant and the beam for its accelerations, thousands of times per simulation. Each has a
fast path: Horner's rule on the PCHIP's own pieces
(:meth:`slewgear.gears.FreeformGear.ratio_and_slope`, ``law``) and ``math`` for one instant
(:meth:`slewgear.setpoint.SetpointProfile.evaluate` at a float, ``setpoint``), where the
general paths call scipy or numpy on one point, and the single beam's accelerations in
closed form (:meth:`slewgear.beam.SingleBeam.accelerations`, ``beam``), where the general
path builds the mass matrix and calls ``numpy.linalg.solve``. This evaluates designs of a
published study's fronts through the optimiser's own path (``make_task`` and ``evaluate``,
the study's search evaluation), each with the fast paths and with the ones named by
``--general`` switched off (the general paths restored in this process; the in-process FMUs
run this process's ``slewgear``), side by side, and prints the mean wall time per family and
the ratio::

    python benchmarks/study_evaluation.py scenarios/two_beam_study.json docs/study/two_beam_warm
    python benchmarks/study_evaluation.py scenarios/single_beam_study.json docs/study/single_beam \\
        --designs 4 --repeat 2 --general beam
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


PATHS = ("law", "setpoint", "beam")
"""The fast paths ``--general`` can switch off."""


@contextlib.contextmanager
def _general_paths(which=PATHS):
    """The fast paths ``which`` switched off: the base class's scalar law, the set-point's
    array path, the base class's matrix solve."""
    import numpy as np

    from slewgear.beam import SingleBeam, Structure
    from slewgear.gears import FreeformGear, GearLaw
    from slewgear.setpoint import SetpointProfile

    fast_setpoint = SetpointProfile.evaluate
    general = {"law": (FreeformGear, "ratio_and_slope", GearLaw.ratio_and_slope),
               "setpoint": (SetpointProfile, "evaluate",
                            lambda self, t: fast_setpoint(self, np.asarray(t, dtype=float))),
               "beam": (SingleBeam, "accelerations", Structure.accelerations)}
    kept = {name: getattr(cls, attr) for name, (cls, attr, _) in general.items()}
    for name in which:
        cls, attr, path = general[name]
        setattr(cls, attr, path)
    try:
        yield
    finally:
        for name, (cls, attr, _) in general.items():
            setattr(cls, attr, kept[name])


def _tasks(scenario: Path, fronts: Path, designs: int):
    """Family -> the search-evaluation tasks of up to ``designs`` of its published designs."""
    from orchestrator.design.evaluation import make_task
    from orchestrator.design.optimizer import fmu_hashes
    from orchestrator.scenario import load_scenario
    from orchestrator.study.section import study_spec

    rows = list(csv.DictReader(fronts.read_text().splitlines()))
    out = {}
    for fam in study_spec(load_scenario(scenario)).families:
        mine = [r for r in rows if r["family"] == fam.name]
        if not mine:
            continue
        step = max(1, len(mine) // designs)
        problem, hashes = fam.problem, fmu_hashes(fam.problem.evaluation)
        out[fam.name] = [make_task(problem, problem.parameters(
            {v.name: float(r[v.name]) for v in problem.variables}), hashes)
            for r in mine[::step][:designs]]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", type=Path, help="a study file, e.g. scenarios/two_beam_study.json")
    p.add_argument("published", type=Path, help="its published directory (with fronts.csv)")
    p.add_argument("--designs", type=int, default=3, help="designs per family (default 3)")
    p.add_argument("--repeat", type=int, default=1, help="runs of each design and path")
    p.add_argument("--general", nargs="+", choices=PATHS, default=list(PATHS),
                   help="the fast paths switched off in the general runs (default all)")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from orchestrator.design.evaluation import evaluate

    tasks = _tasks(args.scenario, args.published / "fronts.csv", args.designs)
    print(f"{args.scenario.name}: search evaluations of {args.published / 'fronts.csv'}, "
          f"{args.designs} designs per family, general: {', '.join(args.general)}, "
          f"{os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.2f}")
    print(f"{'family':24s} {'fast [s]':>9s} {'general [s]':>12s} {'general / fast':>15s}  "
          f"objectives differ by")
    for name, batch in tasks.items():
        evaluate(batch[0])  # instances and imports warm
        fast, general, worst = [], [], 0.0
        for task in batch:
            for _ in range(args.repeat):  # the two paths alternate: a load change hits both
                t0 = time.perf_counter()
                a = evaluate(task)
                fast.append(time.perf_counter() - t0)
                with _general_paths(args.general):
                    t0 = time.perf_counter()
                    b = evaluate(task)
                    general.append(time.perf_counter() - t0)
                for term, value in a["terms"].items():
                    other = b["terms"][term]
                    worst = max(worst, abs(value - other) / max(abs(other), 1e-300))
        f, g = statistics.mean(fast), statistics.mean(general)
        print(f"{name:24s} {f:9.3f} {g:12.3f} {g / f:15.2f}  {worst:.1e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
