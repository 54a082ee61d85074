"""What a looser convergence rule would have saved a finished study, and what it would have lost.

A study of the budget, never a test. ``orchestrate study`` stops a family when the
hypervolume of its front changed by less than ``convergence.tolerance`` over the last
``convergence.window`` generations, and, with ``convergence.compared``, so did its compared
peaks (:func:`orchestrator.study.search.converged_at`). The rule reads only the recorded
history, so a finished study's ``study.json``
tells, for any rule that would have stopped a family no later than the one it ran with, the
generation it would have stopped at, the search evaluations that saves, and how far below
its final value the front's hypervolume would have been. A rule that stops later than the
study's own cannot be judged from its record ("not reached")::

    python benchmarks/stopping_rule.py /work/runs/sbcold/out
    python benchmarks/stopping_rule.py OUT --window 2 3 4 5 --tolerance 0.005 0.01
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def stop_generation(history, tolerance: float, window: int,
                    compared: float | None = None) -> int | None:
    """The first generation (1-based) at which the rule is met, or None within ``history``."""
    from orchestrator.study.search import converged_at

    for k in range(1, len(history) + 1):
        if converged_at(history[:k], tolerance, window, compared):
            return k
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path, help="a study's output directory (with study.json)")
    p.add_argument("--window", type=int, nargs="+", default=[3, 4, 5],
                   help="windows to judge [generations] (default 3 4 5)")
    p.add_argument("--tolerance", type=float, nargs="+", default=[0.005],
                   help="relative hypervolume changes to judge (default 0.005)")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    study = json.loads((args.out / "study.json").read_text())
    rule = study["search"].get("convergence", {})
    compared = rule.get("compared")  # the study's own; judged rules keep it
    print(f"{args.out / 'study.json'}: searched with tolerance {rule.get('tolerance')}, "
          f"window {rule.get('window')}, compared {compared}, population "
          f"{study['search'].get('population')}")
    print(f"{'family':24s} {'rule':>14s} {'stops at':>9s} {'of':>4s} {'evaluations saved':>18s} "
          f"{'hypervolume below final':>24s}")
    for tol in args.tolerance:
        for window in args.window:
            saved = total = 0
            worst = 0.0
            for name, fam in study["families"].items():
                history = fam.get("hypervolume") or []
                if not history:
                    continue
                total += history[-1]["evaluations"]
                g = stop_generation(history, tol, window, compared)
                label = f"{tol:g} over {window}"
                if g is None:
                    print(f"{name:24s} {label:>14s} {'-':>9s} {len(history):4d} "
                          f"{'not reached':>18s}")
                    continue
                final, then = history[-1]["hypervolume"], history[g - 1]["hypervolume"]
                lost = (final - then) / final if final > 0 else 0.0
                worst = max(worst, lost)
                n = history[-1]["evaluations"] - history[g - 1]["evaluations"]
                saved += n
                print(f"{name:24s} {label:>14s} {g:9d} {len(history):4d} {n:18d} "
                      f"{100 * lost:23.2f}%")
            print(f"{'all families':24s} {f'{tol:g} over {window}':>14s} {'':9s} {'':4s} "
                  f"{saved:11d} of {total:<5d} {100 * worst:17.2f}% at most\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
