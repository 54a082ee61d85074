"""Optimiser throughput, measured side by side in one run (a benchmark, not a test).

The same batch of distinct designs of ``scenarios/single_beam_optimize.json`` (Table 3's
problem, its shipped evaluation settings) is evaluated

1. in this process, one after the other (no Dask);
2. on a local Dask cluster with 1 worker;
3. on a local Dask cluster with 2 workers (one per core here);

after one warm-up evaluation per worker (FMU extraction and instantiation happen once per
worker and are not what a long optimisation pays per evaluation). The designs are the start
point and random points of the box, so no evaluation hits the cache.

    python benchmarks/optimizer_speed.py [--designs 16] [--workers 1 2]

``--legacy`` also evaluates the same designs in this process with the coupling every shipped
scenario used before issue 13 (implicit endpoint, Newton tolerance 1e-9, step doubling at
0.2 %, H = 1 ms), side by side with the problem's own, and prints the ratio: with
``--scenario scenarios/single_beam_optimize_trajectory.json`` that is the full 8 s evaluation
before and after.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

import numpy as np

from orchestrator.design.evaluation import evaluate, make_task
from orchestrator.design.optimizer import fmu_hashes, start_client
from orchestrator.design.problem import design_problem
from orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def tasks_of(problem, n: int, seed: int = 7) -> list[dict]:
    rng = np.random.default_rng(seed)
    hashes = fmu_hashes(problem.evaluation)
    xs = [problem.x0()] + [rng.uniform(0.0, 1.0, len(problem.variables)) for _ in range(n - 1)]
    return [make_task(problem, problem.parameters(problem.design(x)), hashes) for x in xs]


LEGACY = {"experiment_step": 1e-3, "coupling": {
    "algorithm": "implicit",
    "implicit": {"method": "newton", "tolerance": 1e-9, "max_iterations": 20,
                 "reuse_jacobian": True},
    "adaptive": {"tolerance": 0.002, "min_step": 7.8125e-6, "max_step": 1e-3}}}
"""The shipped scenarios' coupling before the midpoint scheme and the extrapolation estimator."""


def legacy_tasks(tasks) -> list[dict]:
    """The same tasks with the legacy coupling (their cache keys no longer matter here)."""
    out = []
    for task in tasks:
        t = copy.deepcopy(task)
        t["raw"]["coupling"] = copy.deepcopy(LEGACY["coupling"])
        t["raw"]["experiment"]["step"] = LEGACY["experiment_step"]
        out.append(t)
    return out


def in_process(tasks) -> tuple[float, list]:
    evaluate(tasks[0])  # warm-up: extract and instantiate
    t0 = time.perf_counter()
    recs = [evaluate(t) for t in tasks]
    return time.perf_counter() - t0, recs


def on_dask(tasks, workers: int) -> tuple[float, list]:
    client = start_client(workers=workers)
    try:
        names = list(client.scheduler_info()["workers"])
        warm = [client.submit(evaluate, tasks[0], workers=[w], pure=False) for w in names]
        client.gather(warm)
        t0 = time.perf_counter()
        futures = [client.submit(evaluate, t, pure=False) for t in tasks]
        recs = client.gather(futures)
        return time.perf_counter() - t0, recs
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--designs", type=int, default=16)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" /
                                                  "single_beam_optimize.json"))
    parser.add_argument("--legacy", action="store_true",
                        help="also time the pre-issue-13 coupling in this process")
    args = parser.parse_args(argv)
    problem = design_problem(load_scenario(args.scenario))
    tasks = tasks_of(problem, args.designs)
    print(f"{len(tasks)} designs of {Path(args.scenario).name}, {len(problem.variables)} "
          f"variables, evaluation to t = {problem.evaluation.stop:g} s "
          f"({problem.evaluation.coupling.algorithm}, H = {problem.evaluation.coupling.step:g} "
          f"s); {os.cpu_count()} cores")
    wall, recs = in_process(tasks)
    base = len(tasks) / wall
    statuses = sorted({r["status"] for r in recs})
    print(f"{'in-process':>12s}: {wall:7.2f} s  {base:6.3f} evals/s  (statuses {statuses})")
    if args.legacy:
        old_wall, old_recs = in_process(legacy_tasks(tasks))
        old_rate = len(tasks) / old_wall
        diff = max(abs(a["objective"] - b["objective"]) / abs(b["objective"])
                   for a, b in zip(recs, old_recs, strict=True)
                   if a["objective"] is not None and b["objective"] is not None)
        print(f"{'legacy':>12s}: {old_wall:7.2f} s  {old_rate:6.3f} evals/s  (statuses "
              f"{sorted({r['status'] for r in old_recs})}); new / legacy {base / old_rate:.2f}x, "
              f"objectives differ by at most {diff:.2%}")
    rates = {}
    for w in args.workers:
        wall, recs = on_dask(tasks, w)
        rates[w] = len(tasks) / wall
        print(f"{f'{w} worker(s)':>12s}: {wall:7.2f} s  {rates[w]:6.3f} evals/s  "
              f"({rates[w] / base:.2f}x in-process)")
    if 1 in rates:
        for w in args.workers:
            if w != 1:
                print(f"speed-up {w} workers / 1 worker: {rates[w] / rates[1]:.2f}x")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    code = main()
    os._exit(code)  # pythonfmu 0.7: skip interpreter finalisation (see orchestrator.cli.entry)
