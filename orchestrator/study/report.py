"""``report.md`` and ``study.json`` of a study: what it finds, in numbers."""

from __future__ import annotations

import math

from .answer import (
    CIRCULAR,
    CONVEX,
    ORDER_WORDS,
    moved,
    peak_order,
    robust_verdict,
    settled_draws,
)
from .bounds import PROBE_STEP, VERDICTS, at_bounds, probe_summary
from .fronts import COLUMNS
from .robust_answer import worst_settling
from .search import compared_change, compared_peaks, feasible_front, search_label

__all__ = ["REPORT_TITLE", "bounds_section", "report_markdown", "summary_json"]

REPORT_TITLE = "# Design study: "

_HEAD = {"tip_peak": "peak \\|tip defl.\\| [m]", "tip_settling_time": "tip settling [s]",
         "hub_settling_time": "hub settling [s]", "residual_vibration": "residual [m]",
         "q1_peak": "peak \\|q1\\| [m]", "peak_torque": "peak torque [N.m]"}


def _f(v, digits=4) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        f"{v:.{digits}g}"


def _terms(rec) -> dict:
    terms = rec.get("terms") or {}
    return {name: terms.get(name) for name, _ in COLUMNS}


def summary_json(spec, runs, fronts, pairs, knees, seeds, robustness, kinds,
                 bounds=None) -> dict:
    """The numbers of the report, for scripts.

    Parameters
    ----------
    runs : dict
        Family -> :class:`~orchestrator.study.search.FamilyRun` (the search, and its
        restarts: the counts of evaluations and statuses are over all of them).
    fronts : dict
        Family -> the re-simulated front (records of the accurate simulations).
    pairs : dict
        Family -> (search record, accurate record) of every re-simulated design.
    knees, seeds, robustness, kinds : dict
        Family -> knee, case -> accurate record, subject -> draw summary, family -> kind.
    bounds : dict, optional
        Family -> its variables on a bound, probed past it
        (:func:`~orchestrator.study.bounds.probe_bounds`); by default listed only
        (:func:`~orchestrator.study.bounds.at_bounds`).
    """
    out = {"scenario": str(spec.scenario.source), "search": spec.search,
           "reference": list(spec.reference), "accurate": spec.accurate, "families": {},
           "seed_cases": {}, "robustness": robustness}
    for name, rec in seeds.items():
        out["seed_cases"][name] = {**_terms(rec), "feasible": bool(rec.get("feasible")),
                                   "status": rec.get("status")}
    for fam in spec.families:
        run = runs[fam.name]
        recs = {r["key"]: r for r in run.pooled}
        k = knees.get(fam.name)
        entry = {"kind": kinds[fam.name], "evaluations": len(recs),
                 "generations": run.generations, "converged": run.converged,
                 "log_ended": run.log_ended, "warm_start": run.warm_start,
                 "hypervolume": run.history, "seed": run.seed,
                 "restarts": [{"seed": r.seed, "generations": r.generations,
                               "converged": r.converged, "log_ended": r.log_ended,
                               "evaluations": len({x["key"] for x in r.records}),
                               "hypervolume": r.history} for r in run.restarts],
                 "pooled_compared": (compared_peaks(feasible_front(run.pooled), spec.comparison)
                                     if run.restarts else None),
                 "feasible": sum(bool(r.get("feasible")) for r in recs.values()),
                 "statuses": {st: sum(r.get("status") == st for r in recs.values())
                              for st in ("ok", "infeasible", "failed", "diverged")},
                 "search_front": len(pairs[fam.name]), "front_size": len(fronts[fam.name]),
                 "resimulation": moved(pairs[fam.name]),
                 "at_bounds": (bounds[fam.name] if bounds is not None
                               else at_bounds(fam, fronts[fam.name]))}
        if k is not None:
            entry["knee"] = {**_terms(k["record"]), "convexity_margin": k["convexity_margin"],
                             "design": k["record"]["design"], "key": k["record"]["key"]}
        out["families"][fam.name] = entry
    return out


def _header(spec, summary) -> list[str]:
    name = spec.scenario.raw.get("name", spec.scenario.source.stem)
    s, runs = spec.search, summary["runs"]
    each = ", ".join(f"{r['wall_time']:.0f} s" for r in runs)
    conv = s["convergence"]
    acc = spec.accurate["coupling"]
    acc_text = acc["algorithm"] + (f" (rtol {acc['model_exchange']['rtol']:g})"
                                   if acc.get("model_exchange") else "")
    return [f"{REPORT_TITLE}{name}", "",
            f"Scenario `{spec.scenario.source}`. Objectives: the peak tip deflection (all "
            f"modes) and the {100 * _band(spec):g} % settling time of the tip angle (hub angle "
            f"+ tip deflection / L); NSGA-II, population {s['population']}, at most "
            f"{s['generations']} generations, stopped when the hypervolume changes by less "
            f"than {100 * conv['tolerance']:g} % over {conv['window']} generations"
            + (f" and so does each compared settling time's smallest peak, by less than "
               f"{100 * conv['compared']:g} %" if conv.get("compared") is not None else "")
            + (f"; seed {s['seed']}" if int(s.get("restarts", 1)) == 1 else
               f"; {s['restarts']} independent searches per family, seeds {s['seed']} to "
               f"{int(s['seed']) + int(s['restarts']) - 1}, pooled")
            + ". Every front point, knee, seed case and robustness draw below "
            f"is re-simulated with the accurate master ({acc_text}).", "",
            f"Wall time: {summary['total_wall_time']:.0f} s over {len(runs)} run(s) "
            f"({each}); "
            f"{summary['evaluations_in_log']} evaluations in the log.", ""]


def _band(spec) -> float:
    return float(spec.scenario.raw["study"]["objectives"].get("band", 0.02))


def _row(label, rec_terms, extra=()) -> str:
    return "| " + " | ".join([label] + [_f(rec_terms.get(n)) for n, _ in COLUMNS]
                             + list(extra)) + " |"


def _table_head(first: str, extra=()) -> list[str]:
    cols = [first] + [_HEAD[n] for n, _ in COLUMNS] + list(extra)
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def _compared_moved(history, window: int, times) -> str:
    """The compared peaks' largest change over the window, and where: '11.9 % (4 s)'."""
    change, j = compared_change(history, window)
    if math.isnan(change):
        return "-"
    if j is None:
        return "0 %"
    where = f"{times[j]:g} s"
    return f"first settled by {where}" if math.isinf(change) else f"{100 * change:.1f} % ({where})"


def _convergence(fams, spec) -> list[str]:
    window = int(spec.search["convergence"]["window"])
    lines = ["## Convergence of the search", "",
             "Hypervolume of each family's front (search evaluations), a fraction of the box "
             "from 0 to the reference point; `hypervolume.png`. The last column is how far "
             f"the front's smallest peak at a compared settling time moved over the last "
             f"{window} generations, at the time where it moved most: the numbers the answer "
             "below compares can still move while the hypervolume, an area over the whole "
             "box, has settled.", "",
             "| family | generations | converged | evaluations | hypervolume, last 4 "
             f"generations | compared peaks moved, last {window} generations |",
             "|---|---|---|---|---|---|"]
    for fam, e in fams.items():
        several = bool(e.get("restarts"))
        for r in _searches(e):
            label = search_label(fam, r["seed"], several)
            hv = ", ".join(f"{h['hypervolume']:.4f}" for h in r["hypervolume"][-4:])
            conv = (f"yes (generation {r['converged']})" if r["converged"] else
                    "**no** (the log ends there: --replay-only)" if r.get("log_ended") else
                    "**no** (generation cap)")
            moved = _compared_moved(r["hypervolume"], window, spec.comparison)
            lines.append(f"| {label} | {r['generations']} | {conv} | {r['evaluations']} | "
                         f"{hv} | {moved} |")
    return (lines + [""] + _restarts(fams, spec) + _robust_searches(fams) + _warm(fams)
            + _earlier(fams))


def _searches(e) -> list[dict]:
    """Each search of a family's study.json entry: the first, then its restarts.

    Each with ``seed``, ``generations``, ``converged``, ``log_ended``, ``evaluations`` (the
    first's own, not the pool's) and ``hypervolume`` (the history).
    """
    restarts = e.get("restarts") or []
    first = {**e, "evaluations": (e["hypervolume"][-1]["evaluations"]
                                  if restarts and e["hypervolume"] else e["evaluations"])}
    return [first] + restarts


def _restarts(fams, spec) -> list[str]:
    """Each independent search's smallest peak at the compared times against the pool."""
    used = {f: e for f, e in fams.items() if e.get("restarts")}
    if not used:
        return []
    times = list(spec.comparison)
    lines = ["### Independent searches", "",
             "Each family was searched more than once (`search.restarts`: the next seeds, "
             "each from a random first generation and to its own stopping rule), and its "
             "front pools them. The smallest peak tip deflection [m] of each search's own "
             "front (search values) among designs settled by each compared time, and the "
             "pool's; the last column is how far above the pool a search's front lies at "
             "worst: what one search alone would have reported.", "",
             "| family | search | " + " | ".join(f"{t:g} s" for t in times)
             + " | most above the pool |", "|" + "---|" * (len(times) + 3)]
    for fam, e in used.items():
        pool = e["pooled_compared"]
        for r in _searches(e):
            history = r["hypervolume"]
            own = history[-1]["compared"] if history else [None] * len(times)
            worst, at = _most_above(own, pool, times)
            lines.append(f"| {fam} | seed {r['seed']} | " + " | ".join(_f(v) for v in own)
                         + f" | {worst if at is None else f'{worst} ({at:g} s)'} |")
        lines.append(f"| {fam} | pooled | " + " | ".join(_f(v) for v in pool) + " | - |")
    return lines + [""]


def _most_above(own, pool, times) -> tuple[str, float | None]:
    """The largest excess of ``own`` over ``pool`` at a compared time: ('+12 %', 9.0)."""
    worst, at = 0.0, None
    for t, a, b in zip(times, own, pool, strict=True):
        if b is None:
            continue
        if a is None:
            return "none settled", float(t)
        if a / b - 1.0 > worst:
            worst, at = a / b - 1.0, float(t)
    return (f"{100 * worst:+.0f} %" if at is not None else "0 %"), at


def _corners(corners) -> str:
    """``[{"beam.EI": "low", "beam.rho": "high"}]`` -> ``"beam.EI low, beam.rho high"``."""
    return "; ".join(", ".join(f"{ref} {end}" for ref, end in c.items())
                     for c in corners) or "none"


def _robust_searches(fams) -> list[str]:
    """The families searched for robust settling, and what their search was told."""
    used = {f: e["robust_settling"] for f, e in fams.items() if e.get("robust_settling")}
    if not used:
        return []
    lines = ["Searched for robust settling (`robust_settling`): NSGA-II was told each "
             "design's nominal peak and its latest tip settling time over the nominal plant and "
             "its own seeded draws of the plant and its corner plants, if any (the search's "
             "master), and a design with an infeasible draw is infeasible; the hypervolume above "
             "is of that front. Its designs non-dominated on those told values, each "
             "re-simulated nominally, are the family's candidates in the settled-in-every-draw "
             "answer, whose random draws (another seed) check them out of sample; the tables of "
             "nominal values show their nominal front.", "",
             "| family | draws per design | seed | corner plants | draws run | candidates |",
             "|---|---|---|---|---|---|"]
    for fam, r in used.items():
        corners = r.get("corners") or []
        told = f"{r['draws']}" + (f" + {len(corners)}" if corners else "")
        lines.append(f"| {fam} | {told} | {r['seed']} | {_corners(corners)} | "
                     f"{r['draws_run']} | {r['candidates']} |")
    times = list(next(iter(used.values())).get("told_at", {}))
    if times:
        lines += ["", "What the search was told: the smallest nominal peak [m] among its designs "
                  "that settle by then on the nominal plant and in every one of its draws "
                  "(search values, before the re-simulation; the settled-in-every-draw answer "
                  "checks them under the report's draws).", "",
                  "| family | " + " | ".join(f"{t} s" for t in times) + " |",
                  "|---|" + "---|" * len(times)]
        for fam, r in used.items():
            lines.append(f"| {fam} | " + " | ".join(
                _f((r.get("told_at") or {}).get(t)) for t in times) + " |")
    return lines + [""]


def _warm(fams) -> list[str]:
    """Where a warm start put earlier fronts' designs into the first generation."""
    used = {f: e["warm_start"] for f, e in fams.items() if e.get("warm_start")}
    if not used:
        return []
    lines = ["First generation from earlier fronts: with `--warm-start`, the family's "
             "non-dominated designs of the files inside its current box (with those of the "
             "families it contains, at their values of the variables they do not vary); with "
             "`start_from`, every design of the named families' re-simulated fronts of this "
             "study that is a design of this family inside its box (a hyperbolic law as the "
             "free-form law through its ratios at the knots). Each is simulated again; the "
             "generation is filled at random up to a population.", "",
             "| family | designs in the first generation | rows (its own, of the families "
             "it contains, of the fronts it starts from) | outside the box | from |",
             "|---|---|---|---|---|"]
    for fam, w in used.items():
        files = ", ".join(f"`{s}`" for s in w["sources"])
        lines.append(f"| {fam} | {w['designs']} | {w['rows']} | {w['outside_box']} | "
                     f"{files} |")
    return lines + [""]


def _earlier(fams) -> list[str]:
    """The fronts' designs from earlier runs, and what they add to this run's front."""
    used = {f: e["earlier"] for f, e in fams.items() if (e.get("earlier") or {}).get("designs")}
    if not used:
        return []
    lines = ["### Designs of earlier runs", "",
             "Each front is drawn from this run's designs and from the family's designs that "
             "earlier runs of the study logged (another seed, a box since widened), checked to "
             "be this family's designs in its current box. Where they move the front, one "
             "search alone had not found the family's front: the gap is the search's "
             "run-to-run spread. Search values (before the re-simulation). A family searched "
             "for robust settling takes the designs an earlier run drew (every draw in the "
             "log), compared by what they told its search.", "",
             "| family | earlier designs | front points from them | this run alone -> with "
             "them, where they differ |", "|---|---|---|---|"]
    for fam, e in used.items():
        diffs = []
        for row in e["at_equal_settling"]:
            a, b = row["alone"], row["with_earlier"]
            if a == b:
                continue
            if a is None:
                diffs.append(f"{row['settling']:g} s: none -> {_f(b)} m")
            else:
                diffs.append(f"{row['settling']:g} s: {_f(a)} -> {_f(b)} m "
                             f"({100 * (b / a - 1):+.0f} %)")
        lines.append(f"| {fam} | {e['designs']} | {e['front_points']} | "
                     f"{'; '.join(diffs) if diffs else 'nowhere'} |")
    return lines + [""]


def _fronts(fams) -> list[str]:
    lines = ["## Knee designs (re-simulated)", ""] + _table_head(
        "family", ("kind", "front", "convexity margin"))
    for fam, e in fams.items():
        lines.append(_row(fam, e.get("knee") or {},
                          (e["kind"], str(e["front_size"]),
                           _f((e.get("knee") or {}).get("convexity_margin")))))
    lines += ["", "Convexity margin: the smallest of the pitch curves' margins, two per drive "
              "(1 for a circle, < 0 where a curve is concave). Residual: the peak tip "
              "deflection once the joint angles have settled.", "",
              "### What the accurate simulation changed", "",
              "| family | search front | re-simulated front | largest peak change | largest "
              "settling change [s] | verdict changed |", "|---|---|---|---|---|---|"]
    for fam, e in fams.items():
        m = e["resimulation"]
        dp = "-" if not math.isfinite(m["tip_peak"]) else f"{100 * m['tip_peak']:.2f} %"
        lines.append(f"| {fam} | {e['search_front']} | {e['front_size']} | {dp} | "
                     f"{_f(m['tip_settling_time'], 3)} | {m['changed_feasibility']} |")
    return lines + [""] + bounds_section(fams)


def bounds_section(fams: dict) -> list[str]:
    """The report's lines on the variables at a bound (``fams``: study.json's families)."""
    lines = ["### Design variables on a bound of their box", ""]
    bound = [(fam, b) for fam, e in fams.items() for b in e["at_bounds"]]
    if not bound:
        lines.append("No variable of any re-simulated front lies within 1 % of a bound.")
        return lines + [""]
    lines += ["Within 1 % of the bound (in the search coordinate). Not binding: an LQR "
              "weight so small that a thousand times less gives the same gains (it is "
              "zero in effect). Each binding bound is probed: up to 8 of the front's designs "
              f"there (its compared picks first) with that variable moved {100 * PROBE_STEP:g} % "
              "of its search range past the bound, nothing else changed, simulated again "
              "(a robust family's bounds are not probed: its draws chose its front). Verdicts: "
              + "; ".join(f"*{k}*: {v}" for k, v in VERDICTS.items()) + ".", "",
              "| family | variable | bound | value | front points | binding | probed at | "
              "feasible / tried | join the front | why infeasible | verdict |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for fam, b in bound:
        p = b.get("probe")
        probe = (["-"] * 4 if not p else
                 [_f(b["probed_value"]), f"{p['feasible']} / {p['tried']}", str(p["joined"]),
                  ", ".join(f"{n} ({c})" for n, c in p["broken"].items()) or "-"])
        lines.append(f"| {fam} | {b['variable']} | {b['bound']} | {_f(b['value'])} | "
                     f"{b['points']} | {'**yes**' if b['binding'] else 'no'} | "
                     + " | ".join(probe) + f" | {probe_summary(b)} |")
    return lines + [""]


def _answer(summary) -> list[str]:
    fams, table, rob = summary["families"], summary["equal_settling"], summary["robustness"]
    names = list(fams)
    lines = ["## Families at equal settling times", "",
             "Smallest peak tip deflection [m] on each re-simulated front among designs whose "
             "tip angle has settled by the time given (-: none settles that fast).", "",
             "| settled by [s] | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 1)]
    for lim, row in table.items():
        lines.append(f"| {lim} | " + " | ".join(_f(row.get(f)) for f in names) + " |")
    lines += _nesting(summary.get("nesting", []))
    lines += ["", "## Is a noncircular gear worth it?", "",
              f"Best manufacturable noncircular gear ({CONVEX}) against the best design with "
              f"{CIRCULAR} gears, at each settling time; under the robustness draws when they "
              f"were run.", "",
              "| settled by [s] | best circular | best convex noncircular | peak change | "
              "under the draws | draws settled by then |", "|---|---|---|---|---|---|"]
    for row in summary["answer"]:
        circ, conv = row["circular"], row["convex"]
        show = [("-" if s is None else f"{s['family']} {_f(s['tip_peak'])} m")
                for s in (circ, conv)]
        gain = "-" if row["gain"] is None else f"{100 * row['gain']:+.0f} %"
        verdict, counts = _under_draws(row, rob)
        lines.append(f"| {row['settling']:g} | {show[0]} | {show[1]} | {gain} | {verdict} | "
                     f"{counts} |")
    both = [r for r in summary["answer"] if r["gain"] is not None]
    wins = [r["settling"] for r in both if r["gain"] < 0]
    if not both:
        lines += ["", "- At none of these settling times do both kinds have a design settled "
                      "by then (within the budget): no answer."]
    elif wins:
        won = ", ".join(f"{w:g}" for w in wins)
        compared = ", ".join(f"{r['settling']:g}" for r in both)
        lines += ["", f"- A convex noncircular gear has the smaller peak when the slew must "
                      f"settle by {won} s (of {compared} s where both kinds have a design)."]
    else:
        lines += ["", "- The best circular design has the smaller peak at every settling time "
                      "where both kinds have a design."]
    if wins and any("robustness" in (r["convex"] or {}) for r in both):
        firm = [f"{r['settling']:g}" for r in both if r["gain"] < 0 and _firm(r, rob)]
        lines += [f"- Where the gear's smaller peak holds in the draws and the gear design "
                  f"settles by then in every draw: {', '.join(firm) + ' s' if firm else 'none'}."]
    return lines + [""]


def _under_draws(row, rob) -> tuple[str, str]:
    """The answer row's peak verdict under the draws, and how many draws settle by its time."""
    circ, conv = row["circular"], row["convex"]
    if circ is None or conv is None or "robustness" not in circ or "robustness" not in conv:
        return "-", "-"
    a, b = (conv, circ) if conv["tip_peak"] <= circ["tip_peak"] else (circ, conv)
    verdict = robust_verdict(rob, a["robustness"], b["robustness"]) or "-"
    counts = []
    for side in (circ, conv):
        n = settled_draws(rob[side["robustness"]], row["settling"])
        counts.append("?" if n is None else f"{side['family']} {n[0]}/{n[1]}")
    return verdict, ", ".join(counts)


def _firm(row, rob) -> bool:
    """The gear's smaller peak holds in the draws, and it settles by the row's time in all."""
    conv, circ = row["convex"], row["circular"]
    if "robustness" not in conv or "robustness" not in circ:
        return False
    return (peak_order(rob, conv["robustness"], circ["robustness"]) == "holds"
            and worst_settling(rob[conv["robustness"]]) <= row["settling"])


def _settled(summary) -> list[str]:
    """The answer between designs settled by each time in every draw (``robust_answer``)."""
    rows = summary.get("robust_answer") or []
    if not rows:
        return []
    lines = ["## Settled by then in every draw", "",
             "The same comparison between the designs an engineer could promise for the time: "
             "each kind's front design of smallest nominal peak whose every robustness draw is "
             "feasible and has settled by then (each front's designs tried in order of "
             "rising peak, a design's draws stopped at the first that settles late; nominal "
             "peaks, with the draws' 5-95 % range and latest settling). \"Designs tried\" "
             "counts the designs whose draws were asked for at that time, \"draws run\" the "
             "draws it asked for that no earlier time had (simulated, or read from the log "
             "when an earlier run had them; asked as many at a time as the cluster has "
             "workers, so this count, not the answer, depends on the cluster).", "",
             "| settled by [s] | best circular | best convex noncircular | peak change | "
             "under the draws | designs tried | draws run |",
             "|---|---|---|---|---|---|---|"]
    held = []
    for row in rows:
        cells = []
        for side in (row["circular"], row["convex"]):
            if side is None:
                cells.append("-")
                continue
            p = side["draws"]["tip_peak"]
            cells.append(f"{side['family']} {_f(side['tip_peak'])} m ({_f(p['p5'])}-"
                         f"{_f(p['p95'])} m, latest {_f(worst_settling(side['draws']))} s)")
        gain = "-" if row["gain"] is None else f"{100 * row['gain']:+.0f} %"
        verdict = "-"
        if row["circular"] is not None and row["convex"] is not None:
            rob = {"circular": row["circular"]["draws"], "convex": row["convex"]["draws"]}
            a, b = (("convex", "circular") if row["gain"] <= 0 else ("circular", "convex"))
            order = peak_order(rob, a, b)
            if row["gain"] < 0 and order == "holds":
                held.append(f"{row['settling']:g}")
            verdict = ORDER_WORDS.get(order, "-")
        lines.append(f"| {row['settling']:g} | {cells[0]} | {cells[1]} | {gain} | {verdict} | "
                     f"{row['drawn']} | {row.get('draw_runs', '-')} |")
    both = [r for r in rows if r["gain"] is not None]
    wins = [f"{r['settling']:g}" for r in both if r["gain"] < 0]
    compared = ", ".join(f"{r['settling']:g}" for r in both)
    if not both:
        lines += ["", "- At none of these times do both kinds have a design settled by then in "
                      "every draw."]
    else:
        lines += ["", f"- Settled by then in every draw, a convex noncircular gear has the "
                      f"smaller nominal peak at: {', '.join(wins) + ' s' if wins else 'none'} "
                      f"(of {compared} s); "
                      f"its peak range stays below the circular one's at: "
                      f"{', '.join(held) + ' s' if held else 'none'}."]
    ceilings = [f"{r['settling']:g} s {100 * r['ceiling']:+.0f} %" for r in rows
                if r.get("ceiling") is not None]
    if ceilings:
        lines += [f"- The most a convex gear could gain against these circular picks, whatever "
                  f"its search (its smallest nominal peak settled by then nominally, against "
                  f"the circular pick: a design settled in every draw has settled nominally, "
                  f"so a search for robust settling cannot pick a gear below its nominal "
                  f"front, only as far down as it; as converged as the fronts are): "
                  f"{', '.join(ceilings)}."]
    return lines + [""]


def _nesting(pairs) -> list[str]:
    """The check of each family against the families its box holds (``contains``)."""
    if not pairs:
        return []
    lines = ["", "### Nested families", "",
             "A family whose box holds another family's designs should have a front at or below "
             "the other's at every settling time. Where it does not, its search has not found "
             "designs its own box holds: its front is not converged there, whatever the "
             "hypervolume rule says.", "",
             "| family | holds the designs of | settling times where its front is above |",
             "|---|---|---|"]
    for pair in pairs:
        cells = []
        for b in pair["behind"]:
            if b["outer"] is None:
                cells.append(f"{b['settling']:g} s (none settled; {_f(b['inner'])} m)")
            else:
                cells.append(f"{b['settling']:g} s ({_f(b['outer'])} against "
                             f"{_f(b['inner'])} m, {100 * (b['outer'] / b['inner'] - 1):+.1f} %)")
        lines.append(f"| {pair['outer']} | {pair['inner']} | "
                     f"{'; '.join(cells) if cells else 'none (converged against it)'} |")
    return lines


def _report_corners(corners) -> str:
    """What the report's draws add for ``robustness.corners`` (nothing without them)."""
    if not corners:
        return ""
    return (f", then the {len(corners)} corner plant{'s' if len(corners) > 1 else ''} "
            f"{_corners(corners)} (each parameter at an end of the spread, the others at "
            f"their value), so that settled in every draw includes the ends of the spread")


def _robustness(spec, summary) -> list[str]:
    rob = summary["robustness"]
    if not rob:
        return []
    lines = ["## Robustness", "",
             f"Each knee (and each design the answer compares) under "
             f"{spec.robustness.get('draws_run', '?')} draws of "
             f"{', '.join(spec.robustness['parameters'])} within +/- "
             f"{100 * spec.robustness['spread']:.0f} % (seed {spec.robustness['seed']}; the same "
             f"draws for every design)" + _report_corners(spec.robustness.get("corners"))
             + "; `robustness.png`.", "",
             "| design | feasible draws | peak mean [m] | peak 5-95 % [m] | tip settling mean "
             "[s] | tip settling 5-95 % [s] |", "|---|---|---|---|---|---|"]
    for f, r in rob.items():
        p, s = r["tip_peak"], r["tip_settling_time"]
        lines.append(f"| {f} | {r['feasible']}/{r['draws']} | {_f(p['mean'])} | "
                     f"{_f(p['p5'])} - {_f(p['p95'])} | {_f(s['mean'])} | "
                     f"{_f(s['p5'])} - {_f(s['p95'])} |")
    return lines + [""]


def report_markdown(spec, summary: dict) -> str:
    """The report: convergence, knees, seed cases, the families compared, robustness."""
    fams = summary["families"]
    lines = _header(spec, summary) + _convergence(fams, spec) + _fronts(fams)
    lines += ["## The seed's cases (re-simulated)", ""] + _table_head("case", ("feasible",))
    for case, e in summary["seed_cases"].items():
        lines.append(_row(case, e, ("yes" if e["feasible"] else f"no ({e['status']})",)))
    lines += [""] + _answer(summary) + _settled(summary) + _robustness(spec, summary)
    empty = [f for f, e in fams.items() if not e.get("knee")]
    if empty:
        lines += [f"No feasible design found for: {', '.join(empty)} (within the budget).", ""]
    lines += ["## Files", "",
              "- `fronts.csv`, `fronts.png`: the re-simulated non-dominated feasible designs "
              "per family; `hypervolume.png`: the search's convergence",
              "- `knees/<family>.json` (for `orchestrate run`, with the accurate coupling), "
              "`knees/<family>_gear/` (pitch curves: CSV, SVG, DXF)",
              "- `evaluations.jsonl`: every evaluation; `study.json`: these numbers", ""]
    return "\n".join(lines)
