"""Which integration method a study's search evaluations should use: the stragglers (issue 25).

A study behind the shipped files, never a test. An NSGA-II generation waits for its slowest
design, and with LSODA a few designs take 10 to 40 times the median: a stiff closed loop (a
large gain, for example a circular pair of a 10:1 ratio) sends LSODA into its stiff mode with
dense finite-difference Jacobians, where Radau and BDF use the master's grouped Jacobian.

This re-evaluates designs a study has logged, each with every method of :data:`METHODS` at
the study's own rtol/atol, through the optimiser's own path (``make_task`` and ``evaluate``),
side by side in one process: the ``--slowest`` designs of the log (by their logged wall time)
and ``--sample`` designs drawn at random from it (an unbiased picture of the typical design).
It prints, per method, the mean and largest wall time on each set, and the largest change of
the two objectives (peak tip deflection, tip settling time) from the study's own method::

    python benchmarks/evaluation_method.py scenarios/single_beam_study.json out/study \\
        shaping_ratio --slowest 4 --sample 12
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

METHODS = ("LSODA", "BDF", "Radau")
"""Methods compared; the first one that the study file names is the baseline."""


def _problem(scenario: Path, family: str, method: str):
    """``family``'s design problem, its search evaluation integrated with ``method``."""
    from orchestrator.scenario import load_scenario
    from orchestrator.study.section import study_spec

    raw = json.loads(scenario.read_text())
    raw["study"]["evaluation"]["coupling"].setdefault("model_exchange", {})["method"] = method
    path = Path(tempfile.mkdtemp(prefix="slewgear-method-")) / scenario.name
    path.write_text(json.dumps(raw))  # the shipped studies name their FMUs, no relative paths
    return next(f.problem for f in study_spec(load_scenario(path)).families if f.name == family)


def _designs(log: Path, names: set[str], step: float, slowest: int, sample: int, seed: int):
    """``(slowest, sampled)`` search designs of the family whose variables are ``names``.

    Search evaluations are told from the accurate re-simulations by their output step.
    """
    recs = []
    with log.open() as fh:
        for line in fh:
            r = json.loads(line)
            if (r.get("status") == "ok" and r.get("wall_time")
                    and set(r.get("design") or ()) == names
                    and (r.get("master") or {}).get("step") == step):
                recs.append(r)
    recs.sort(key=lambda r: -r["wall_time"])
    rng = np.random.default_rng(seed)
    rest = recs[slowest:]
    picked = rng.choice(len(rest), size=min(sample, len(rest)), replace=False) if rest else []
    return recs[:slowest], [rest[i] for i in picked]


def _run(problem, hashes: dict, design: dict) -> tuple[float, dict]:
    """Wall time [s] and record of one evaluation of ``design`` through ``evaluate``."""
    from orchestrator.design.evaluation import evaluate, make_task

    task = make_task(problem, problem.parameters(design), hashes)
    t0 = time.perf_counter()
    rec = evaluate(task)
    return time.perf_counter() - t0, rec


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", type=Path, help="the study's scenario file")
    p.add_argument("out", type=Path, help="the study's output directory (its evaluations.jsonl)")
    p.add_argument("family")
    p.add_argument("--slowest", type=int, default=4, help="slowest logged designs (default 4)")
    p.add_argument("--sample", type=int, default=12, help="random logged designs (default 12)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)

    raw = json.loads(args.scenario.read_text())
    me = raw["study"]["evaluation"]["coupling"].get("model_exchange", {})
    base = me.get("method", "LSODA")
    methods = [base] + [m for m in METHODS if m != base]
    from orchestrator.design.optimizer import fmu_hashes
    from orchestrator.study.search import objectives_of

    problems = {m: _problem(args.scenario, args.family, m) for m in methods}
    hashes = {m: fmu_hashes(p.evaluation) for m, p in problems.items()}  # once, not per run
    names = set(problems[base].names)
    slow, sampled = _designs(args.out / "evaluations.jsonl", names,
                             raw["study"]["evaluation"].get("step"), args.slowest, args.sample,
                             args.seed)
    print(f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}, load average "
          f"{os.getloadavg()[0]:.1f}; {args.family} of {args.scenario.name}: rtol "
          f"{me.get('rtol')}, atol {me.get('atol')}, outputs every "
          f"{raw['study']['evaluation'].get('step')} s; {len(slow)} slowest and {len(sampled)} "
          f"random logged designs, each method side by side per design")
    walls = {m: {"slowest": [], "sample": []} for m in methods}
    change = {m: [0.0, 0.0] for m in methods}
    for group, recs in (("slowest", slow), ("sample", sampled)):
        for r in recs:
            design = r["design"]
            ref = None
            for m in methods:
                _run(problems[m], hashes[m], design)  # warm: instances and scenario cached
                wall, rec = _run(problems[m], hashes[m], design)
                walls[m][group].append(wall)
                obj = objectives_of(rec)
                if ref is None:
                    ref = obj
                else:
                    change[m][0] = max(change[m][0], abs(obj[0] / ref[0] - 1) if ref[0] else 0)
                    change[m][1] = max(change[m][1], abs(obj[1] - ref[1]))
            sys.stdout.flush()
    print(f"\n{'method':6s}  {'slowest: mean':>14s}  {'max':>7s}  {'random: mean':>13s}  "
          f"{'max':>7s}  {'vs ' + base + ': peak':>14s}  {'settling':>9s}")
    for m in methods:
        s, r = walls[m]["slowest"], walls[m]["sample"]
        print(f"{m:6s}  {np.mean(s) if s else np.nan:12.2f} s  {max(s, default=np.nan):5.2f} s"
              f"  {np.mean(r) if r else np.nan:11.2f} s  {max(r, default=np.nan):5.2f} s"
              f"  {change[m][0]:13.2e}  {change[m][1]:7.3f} s")
    for m in methods[1:]:
        rs = np.mean(walls[m]["sample"]) / np.mean(walls[base]["sample"]) if sampled else np.nan
        ss = np.mean(walls[m]["slowest"]) / np.mean(walls[base]["slowest"]) if slow else np.nan
        print(f"{m} / {base}: random designs {rs:.2f}x, slowest designs {ss:.2f}x")
    return 0


if __name__ == "__main__":
    code = main()
    os._exit(code)  # pythonfmu 0.7: skip interpreter finalisation (see orchestrator.cli.entry)
