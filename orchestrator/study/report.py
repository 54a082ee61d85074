"""``report.md`` and ``study.json`` of a study: what it finds, in numbers."""

from __future__ import annotations

import math

from .search import objectives_of

__all__ = ["REPORT_TITLE", "report_markdown", "summary_json", "equal_settling"]

REPORT_TITLE = "# Design study: "


def _f(v, digits=4) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        f"{v:.{digits}g}"


def summary_json(spec, runs, fronts, knees, seeds, robustness) -> dict:
    """The numbers of the report, for scripts."""
    out = {"scenario": str(spec.scenario.source), "search": spec.search, "families": {},
           "seed_cases": {}}
    for name, rec in seeds.items():
        p, s = objectives_of(rec)
        out["seed_cases"][name] = {"q1_peak": p, "settling_time": s,
                                   "feasible": bool(rec.get("feasible")),
                                   "status": rec.get("status")}
    for fam in spec.families:
        run = runs[fam.name]
        recs = {r["key"]: r for r in run.records}
        k = knees.get(fam.name)
        entry = {"evaluations": len(recs), "generations": run.generations,
                 "feasible": sum(bool(r.get("feasible")) for r in recs.values()),
                 "front_size": len(fronts[fam.name]),
                 "statuses": {st: sum(r.get("status") == st for r in recs.values())
                              for st in ("ok", "infeasible", "failed", "diverged")}}
        if k is not None:
            p, s = objectives_of(k["record"])
            entry["knee"] = {"q1_peak": p, "settling_time": s,
                             "peak_torque": k["record"]["terms"].get("peak_torque"),
                             "convexity_margin": k["convexity_margin"],
                             "design": k["record"]["design"], "key": k["record"]["key"]}
        if fam.name in robustness:
            entry["robustness"] = robustness[fam.name]
        out["families"][fam.name] = entry
    return out


def _best_at(fronts, limit):
    """Family -> smallest peak on its front with settling time <= limit (None if none)."""
    out = {}
    for fam, recs in fronts.items():
        vals = [objectives_of(r)[0] for r in recs if objectives_of(r)[1] <= limit]
        out[fam] = min(vals) if vals else None
    return out


def report_markdown(spec, summary: dict, wall_time: float) -> str:
    """The report: seed cases, fronts, knees, comparisons at equal settling time, robustness."""
    name = spec.scenario.raw.get("name", spec.scenario.source.stem)
    lines = [f"{REPORT_TITLE}{name}", "",
             f"Scenario `{spec.scenario.source}`. Objectives: peak |q[1]| over the run and "
             f"the 2 % settling time of the slew; NSGA-II, population "
             f"{spec.search['population']}, {spec.search['generations']} generations, seed "
             f"{spec.search['seed']}; {wall_time:.0f} s wall time.", ""]
    fams = summary["families"]
    lines += ["## Knee designs", "",
              "| family | evaluations | feasible | front | peak \\|q1\\| [m] | settling time "
              "[s] | peak torque [N.m] | convexity margin |", "|---|---|---|---|---|---|---|---|"]
    for fam, e in fams.items():
        k = e.get("knee") or {}
        lines.append(f"| {fam} | {e['evaluations']} | {e['feasible']} | {e['front_size']} | "
                     f"{_f(k.get('q1_peak'))} | {_f(k.get('settling_time'))} | "
                     f"{_f(k.get('peak_torque'))} | {_f(k.get('convexity_margin'))} |")
    lines += ["", "Convexity margin: the smaller of the two pitch curves' margins (1 for a "
              "circle, < 0 where a curve is concave); circular gears have 1.", ""]
    lines += ["## The seed's cases (same evaluation)", "",
              "| case | peak \\|q1\\| [m] | settling time [s] | feasible |", "|---|---|---|---|"]
    for case, e in summary["seed_cases"].items():
        lines.append(f"| {case} | {_f(e['q1_peak'])} | {_f(e['settling_time'])} | "
                     f"{'yes' if e['feasible'] else 'no (' + str(e['status']) + ')'} |")
    lines += ["", "## What the study finds", ""]
    knees = {f: e["knee"] for f, e in fams.items() if e.get("knee")}
    if knees:
        low_peak = min(knees, key=lambda f: knees[f]["q1_peak"])
        fast = min(knees, key=lambda f: knees[f]["settling_time"])
        lines.append(f"- Smallest knee peak: **{low_peak}** ({_f(knees[low_peak]['q1_peak'])} "
                     f"m at {_f(knees[low_peak]['settling_time'])} s); fastest knee: "
                     f"**{fast}** ({_f(knees[fast]['settling_time'])} s, peak "
                     f"{_f(knees[fast]['q1_peak'])} m).")
        ref = knees.get("regulator")
        if ref:
            for f, k in knees.items():
                if f == "regulator":
                    continue
                lines.append(f"- {f} knee against the regulator knee: peak "
                             f"{100 * (k['q1_peak'] / ref['q1_peak'] - 1):+.1f} %, settling "
                             f"time {k['settling_time'] - ref['settling_time']:+.2f} s.")
    for limit, best in summary.get("equal_settling", {}).items():
        shown = ", ".join(f"{f} {_f(v)}" for f, v in best.items())
        lines.append(f"- Smallest peak [m] on each front with settling time <= {limit} s: "
                     f"{shown}.")
    empty = [f for f, e in fams.items() if not e.get("knee")]
    if empty:
        lines.append(f"- No feasible design found for: {', '.join(empty)} (within the budget).")
    rob = {f: e["robustness"] for f, e in fams.items() if "robustness" in e}
    if rob:
        lines += ["", "## Robustness", "",
                  f"Each knee under {spec.robustness.get('draws_run', '?')} draws of "
                  f"{', '.join(spec.robustness['parameters'])} within +/- "
                  f"{100 * spec.robustness['spread']:.0f} % (seed {spec.robustness['seed']}); "
                  f"`robustness.png`.", "",
                  "| family | feasible draws | peak mean [m] | peak 5-95 % [m] | settling mean "
                  "[s] | settling 5-95 % [s] |", "|---|---|---|---|---|---|"]
        for f, r in rob.items():
            p, s = r["q1_peak"], r["settling_time"]
            lines.append(f"| {f} | {r['feasible']}/{r['draws']} | {_f(p['mean'])} | "
                         f"{_f(p['p5'])} - {_f(p['p95'])} | {_f(s['mean'])} | "
                         f"{_f(s['p5'])} - {_f(s['p95'])} |")
    lines += ["", "## Files", "",
              "- `fronts.csv`, `fronts.png`: the non-dominated feasible designs per family",
              "- `knees/<family>.json` (for `orchestrate run`), `knees/<family>_gear/` "
              "(pitch curves: CSV, SVG, DXF)",
              "- `evaluations.jsonl`: every evaluation; `study.json`: these numbers", ""]
    return "\n".join(lines)


def equal_settling(fronts: dict, limits) -> dict:
    """Settling-time limit -> family -> smallest front peak within that limit."""
    return {f"{lim:g}": _best_at(fronts, lim) for lim in limits}
