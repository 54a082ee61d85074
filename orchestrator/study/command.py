"""``orchestrate study``: Pareto fronts of vibration against slew time, per design family.

Exit codes: 0 the study ran (fronts written), 1 an evaluation could not be attempted
(environment fault) or a file could not be written, 2 bad input (scenario problems, an existing
log without ``--resume``, a log of another study), 130/143 interrupted (the log keeps every
completed evaluation; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from ..design import cluster, optimizer
from ..design.evaluation import unkeyed
from ..design.evaluation_log import EvaluationLog
from ..design.optimizer import Evaluator
from ..errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, EvaluationError, LogError
from ..files import atomic_write_text, json_default
from ..scenario import ScenarioError, load_scenario
from ..stopping import StopRequest
from .answer import answer, equal_settling, family_kind, nesting
from .bounds import probe_bounds
from .earlier import logged_designs, logged_told_designs, run_alone
from .fronts import front, fronts_csv, knee, plot_fronts, plot_hypervolume
from .knees import knee_scenario, write_knee
from .report import REPORT_TITLE, report_markdown, summary_json
from .robust_answer import robust_answer
from .robust_search import SearchDraws, judged_front, told_view
from .robustness import design_draws, plot_robustness, run_robustness, summary
from .search import run_family, searches
from .section import accurate_evaluation, family_raw, study_objective, study_spec
from .start_from import labels as start_labels
from .start_from import pooled_start
from .warm import WarmStartError, load_or_make, read_fronts
from .warm import save as save_warm_start

__all__ = ["study_main"]

_PROG = "orchestrate study"
_EPILOG = """\
files in DIR:
  evaluations.jsonl  every completed evaluation (all families, the seed's cases, robustness)
  study.json         fingerprint of the study (--resume refuses a log of another), the wall
                     time of every run, and the results
  fronts.csv         the re-simulated non-dominated feasible designs: family, tip_peak,
                     tip_settling_time, hub_settling_time, residual_vibration, ...
  fronts.png         every family's front, knees (stars), the seed's cases
  hypervolume.png    every family's hypervolume per generation (the convergence rule)
  knees/<family>.json, knees/<family>_gear/   knee scenarios (with the accurate coupling:
                     'orchestrate run' reproduces them in seconds) and their gears
  robustness.png     with --robustness N (or study.robustness.draws)
  report.md          what the study finds, in numbers

the search evaluates designs with study.evaluation; every front point, knee, seed case and
robustness draw is simulated again with study.accurate (the model-exchange master by default)
before it is reported or drawn. A variable on a bound of its box on a front is probed: up to
8 of the designs there, with it moved 2 % of its range past the bound, simulated again (the
report's verdict says whether a compared peak falls there, i.e. whether to widen the box).
fronts.csv, the plots and report.md are written last, together (the knee files before the draws).

resuming: after a crash or kill -9 run the same command with --resume: NSGA-II replays the
designs it asked for from the log and simulates only the rest. The budget (--population,
--generations, --restarts, search.convergence), the robustness draws and the families (a
new one, a widened box) may change on --resume: a larger --generations goes on where the first
run stopped, a larger --restarts adds searches from the next seeds, a new family is searched
while the others come from the log. --resume
--replay-only searches nothing new: it reports what the log holds (each family up to the
last generation the log completes).
"""


class _Refused(Exception):
    """Bad input found before anything ran (exit 2)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=_PROG, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design study: NSGA-II Pareto fronts of the peak tip deflection against "
                    "the 2 % settling time of the tip angle for each design family of the "
                    "scenario's 'study' section, evaluated on Dask and re-simulated with the "
                    "accurate master before they are reported.")
    p.add_argument("scenario", help="scenario JSON file with a 'study' section")
    p.add_argument("--out", metavar="DIR", help="output directory (default: output_dir)")
    p.add_argument("--resume", action="store_true",
                   help="continue from DIR/evaluations.jsonl")
    p.add_argument("--replay-only", action="store_true",
                   help="with --resume: search nothing new; each family replays its "
                        "generations from the log and stops where the log ends (reported as "
                        "not converged); the front, knees, seed cases and draws are still "
                        "simulated accurately. A report of a study stopped partway")
    p.add_argument("--robustness", type=int, metavar="N",
                   help="re-simulate each knee, and each design the answer compares, under N "
                        "seeded parameter draws (default: study.robustness.draws), then the "
                        "corner plants of study.robustness.corners")
    p.add_argument("--population", type=int, metavar="N", help="override search.population")
    p.add_argument("--generations", type=int, metavar="N",
                   help="override search.generations (the cap; the convergence rule may stop "
                        "a family earlier)")
    p.add_argument("--seed", type=int, metavar="N", help="override search.seed")
    p.add_argument("--restarts", type=int, metavar="N",
                   help="override search.restarts: N independent searches per family (seeds "
                        "seed .. seed + N - 1, each to its own stopping rule), their designs "
                        "pooled; the report shows how far each one's front lies from the "
                        "pool")
    p.add_argument("--families", metavar="A,B", help="run only these families (each once)")
    p.add_argument("--warm-start", action="append", metavar="CSV", default=[],
                   help="start each family's first generation from its designs in a study's "
                        "fronts.csv (and those of the families it contains, at the values "
                        "its contains entry states): every non-dominated one inside its "
                        "current box, simulated again, filled at random up to a population. "
                        "Repeat to pool several "
                        "files. Kept in DIR/warm_start/ so that --resume with the same --seed "
                        "replays it without the file")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local cluster size (default one per core); 0 in this process")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _spec(args):
    if args.replay_only and not args.resume:
        raise _Refused(f"{_PROG}: --replay-only: expected --resume (it reports what the log "
                       f"of a study holds)")
    if args.workers is not None and args.workers < 0:
        raise _Refused(f"{_PROG}: --workers: expected a whole number >= 0 but found "
                       f"{args.workers}")
    try:
        scenario = load_scenario(args.scenario)
        spec = study_spec(scenario)
    except ScenarioError as exc:
        raise _Refused(str(exc)) from None
    for name, value in (("population", args.population), ("generations", args.generations),
                        ("seed", args.seed), ("restarts", args.restarts)):
        if value is not None:
            minimum = {"population": 4, "generations": 1, "seed": 0, "restarts": 1}[name]
            if value < minimum:
                raise _Refused(f"{_PROG}: --{name}: expected an integer >= {minimum} but "
                               f"found {value}")
            spec.search[name] = value
    if args.robustness is not None:
        if args.robustness < 0:
            raise _Refused(f"{_PROG}: --robustness: expected N >= 0 but found "
                           f"{args.robustness}")
        spec.robustness["draws"] = args.robustness
    if args.families:
        wanted = [f.strip() for f in args.families.split(",") if f.strip()]
        known = [f.name for f in spec.families]
        bad = [f for f in wanted if f not in known]
        if bad:
            raise _Refused(f"{_PROG}: --families: expected some of {', '.join(known)} but "
                           f"found {', '.join(bad)}")
        twice = sorted({f for f in wanted if wanted.count(f) > 1})
        if twice:
            raise _Refused(f"{_PROG}: --families: expected each family once but found "
                           f"{', '.join(twice)} more than once")
        object.__setattr__(spec, "families",
                           tuple(f for f in spec.families if f.name in wanted))
    return spec


_UNFINGERPRINTED = ("search", "robustness", "comparison", "families")
"""Parts of the study section a resume may change: the budget, the draws, the report, and
the families (one may be added, or its box widened, without searching the others again)."""


def _fingerprint(spec, legacy: bool = False) -> str:
    """What makes a log this study's: the scenario and its study section, but for the budget.

    The log is a cache of evaluations keyed by everything they depend on (the FMUs' sha256,
    the evaluation scenario, the objectives and constraints, the design's parameters), so a
    resume may change what only decides which designs are asked for: the budget (population,
    generations, convergence, seed), the robustness draws (each draw cached under its own
    key), the comparison's settling times, and the families (a new family, or a family's
    changed box, asks for designs the log does not hold, which are simulated; the others'
    are served from the log). What every family shares (the scenario, objectives,
    constraints, regulator, evaluation and accurate masters) is fingerprinted; the names and
    descriptions are not (no result depends on them, nor on the evaluations' keys:
    :data:`~orchestrator.design.evaluation.UNKEYED`). ``legacy`` is the fingerprint of the
    logs written before 2026-12-24, which held them: ``--resume`` accepts either.
    """
    scenario = spec.scenario.raw if legacy else unkeyed(spec.scenario.raw)
    raw = {k: v for k, v in scenario.items() if k not in ("output_dir", "study")}
    raw["study"] = {k: v for k, v in spec.scenario.raw["study"].items()
                    if k not in _UNFINGERPRINTED and (legacy or k != "description")}
    blob = json.dumps(raw, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _check_resume(out: Path, spec, resume: bool) -> list:
    """Refuse a log that is not this study's; the previous runs' records (wall times)."""
    log = out / "evaluations.jsonl"
    if not resume or not log.exists() or not log.read_bytes().strip():
        return []
    try:
        theirs = json.loads((out / "study.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise _Refused(f"{_PROG}: {out}: --resume: study.json is missing or unreadable, so "
                       f"the log there cannot be verified to be this study's; choose another "
                       f"--out") from None
    if theirs.get("fingerprint") not in (_fingerprint(spec), _fingerprint(spec, legacy=True)):
        raise _Refused(f"{_PROG}: {out}: --resume: the log there belongs to another study "
                       f"(another scenario or study section); choose another --out")
    report = out / "report.md"
    if report.exists() and not report.read_text(errors="replace").startswith(REPORT_TITLE):
        raise _Refused(f"{report} was not written by '{_PROG}'; choose another --out")
    runs = theirs.get("runs", [])
    return [r for r in runs if isinstance(r, dict) and isinstance(r.get("wall_time"), float)]


class _Clock:
    """The wall time of this run and of the earlier ones, kept in ``study.json`` as it goes.

    Saved after every generation, so a run that is killed still counts (up to its last
    generation) in the total that the report gives.
    """

    def __init__(self, out: Path, spec, previous: list):
        self.path, self.spec, self.previous = out / "study.json", spec, list(previous)
        self.start = time.perf_counter()
        self.started = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    @property
    def elapsed(self) -> float:
        """Wall time of this run so far [s]."""
        return time.perf_counter() - self.start

    def runs(self, complete: bool = False) -> list:
        """Every run, this one last."""
        return self.previous + [{"started": self.started, "wall_time": self.elapsed,
                                 "complete": complete}]

    @property
    def total(self) -> float:
        """Wall time over every run [s]."""
        return sum(r["wall_time"] for r in self.runs())

    def save(self, *_ignored) -> None:
        """Write ``study.json`` with the fingerprint and the runs so far (no results)."""
        atomic_write_text(self.path, json.dumps(
            {"fingerprint": _fingerprint(self.spec), "scenario": str(self.spec.scenario.source),
             "runs": self.runs()}, indent=2) + "\n")


def _seed_records(spec, client, log, stop) -> dict:
    """The scenario's cases (the seed's designs), simulated like the front points (accurate)."""
    from ..design.problem import design_problem
    from ..scenario import parse_scenario

    study = spec.scenario.raw["study"]
    ctrl = (spec.scenario.reference or {}).get("controller")
    if ctrl is None:
        return {}
    out = {}
    for name, case in spec.seed_cases.items():
        raw = family_raw(spec.scenario.raw, {}, case)
        raw["optimize"] = {"variables": [{"name": f"{ctrl}.E_max", "lower": 0.0,
                                          "upper": 1.0, "start": 0.0}],
                           "objective": study_objective(study),
                           "constraints": list(study.get("constraints", [])),
                           "algorithm": {"method": "differential_evolution"},
                           "evaluation": accurate_evaluation(study)}
        problem = design_problem(parse_scenario(raw, spec.scenario.source,
                                                resolve_fmu=spec.resolve_fmu))
        out[name] = Evaluator(problem, client, log, should_stop=stop).records(
            [problem.x0()])[0]
    return out


def _resimulated_front(fam, records, client, log, stop, progress: bool):
    """The family's search front simulated again by the accurate master.

    The search front is the non-dominated set as the search judged it (a robust search's by
    its told values, :func:`~orchestrator.study.robust_search.judged_front`).

    Returns
    -------
    front : list of dict
        The accurate records' non-dominated feasible set (what the tables show).
    pairs : list of tuple
        (search record, accurate record) of each design of the search front.
    candidates : list of dict
        The designs the settled-in-every-draw answer tries: ``front`` for a nominal search;
        every feasible accurate record for a robust one (its designs were chosen for their
        draws, and the nominal front can drop them).
    """
    from tqdm import tqdm

    searched = judged_front(records)
    bar = (tqdm(total=len(searched), desc=f"{fam.name} re-simulating the front", unit="eval",
                dynamic_ncols=True) if progress and searched else None)
    ev = Evaluator(fam.accurate, client, log, progress=bar, should_stop=stop)
    try:
        accurate = ev.records([r["x"] for r in searched]) if searched else []
    finally:
        if bar is not None:
            bar.close()
    nominal_front = front(accurate)
    candidates = ([r for r in accurate if r.get("feasible")] if fam.robust is not None
                  else nominal_front)
    return nominal_front, list(zip(searched, accurate, strict=True)), candidates


def _robustness_subjects(spec, knees: dict, answers: list, fronts: dict, out: Path):
    """The designs drawn: every knee, and each design the answer compares (once each).

    Returns
    -------
    subjects : dict
        Name (the family for its knee, ``family@Ts`` for the answer's design at T) ->
        ``(family, scenario JSON)``.
    names : dict
        Design key -> its name in ``subjects``.
    """
    fams = {f.name: f for f in spec.families}
    subjects = {name: (fams[name], k["raw"]) for name, k in knees.items()}
    names = {k["record"]["key"]: name for name, k in knees.items()}
    for row in answers:
        for side in (row["circular"], row["convex"]):
            if side is None or side["key"] in names:
                continue
            family = fams[side["family"]]
            rec = next(r for r in fronts[family.name] if r["key"] == side["key"])
            name = names[side["key"]] = f"{family.name}@{row['settling']:g}s"
            subjects[name] = (family, knee_scenario(spec, family, rec, out / "knees"))
    return subjects, names


def _warm_starts(args, spec, out: Path) -> dict:
    """Family -> its first generation (stored, or from ``--warm-start``); refused if bad.

    A family with ``start_from`` and no stored start gets one ``"pending"``: it is made from
    its sources' fronts once they are searched (:func:`_start`).
    """
    files = [str(Path(p)) for p in args.warm_start]
    running = {f.name for f in spec.families}
    try:
        rows = [r for p in files for r in read_fronts(p)]
    except WarmStartError as exc:
        raise _Refused(f"{_PROG}: --warm-start: {exc}") from None
    try:
        starts = {}
        for f in spec.families:
            starts[f.name] = start = load_or_make(
                out, f, int(spec.search["seed"]), int(spec.search["population"]), rows,
                files, args.resume, start_labels(f))
            if start is not None and start["new"] and f.start_from:
                missing = [s for s in f.start_from if s not in running]
                if missing:
                    raise _Refused(
                        f"{_PROG}: {f.name} starts from the front of {', '.join(missing)} "
                        f"(study.families.{f.name}.start_from): run it in the same study "
                        f"(--families {','.join([*missing, f.name])})")
                start["pending"] = True
    except WarmStartError as exc:  # a kept first generation (warm_start/) --resume replays
        raise _Refused(f"{_PROG}: --resume: kept first generation {exc}") from None
    return {name: s for name, s in starts.items() if s is not None}


def _start(spec, fam, starts: dict, fronts: dict, out: Path):
    """``fam``'s first generation: a pending ``start_from`` one made now and kept."""
    start = starts.get(fam.name)
    if start is None or not start.get("pending"):
        return start
    fams = {f.name: f for f in spec.families}
    seed = int(spec.search["seed"])
    start = pooled_start(fam, {n: (fams[n], fronts[n]) for n in fam.start_from},
                         int(spec.search["population"]), seed, warm=start)
    save_warm_start(out, fam, seed, start)
    starts[fam.name] = start
    return start


def _run(args, spec, out: Path, client, log, stop, clock, starts) -> int:
    progress = not args.no_progress
    seeds = _seed_records(spec, client, log, stop)
    runs, fronts, pairs, earlier, candidates, told = {}, {}, {}, {}, {}, {}
    for fam in spec.families:
        ev = Evaluator(fam.problem, client, log, should_stop=stop, log_only=args.replay_only)
        draws = (None if fam.robust is None else
                 SearchDraws(spec, fam, client, log, out / "knees", should_stop=stop,
                             log_only=args.replay_only))
        runs[fam.name] = run = run_family(fam, ev, spec.search, spec.reference, progress,
                                          on_generation=clock.save,
                                          warm_start=_start(spec, fam, starts, fronts, out),
                                          draws=draws,
                                          comparison=spec.comparison)
        for k in range(1, int(spec.search["restarts"])):  # the next seeds, from random
            again = dict(spec.search, seed=int(spec.search["seed"]) + k)
            run.restarts.append(run_family(fam, ev, again, spec.reference, progress,
                                           on_generation=clock.save, draws=draws,
                                           comparison=spec.comparison))
        # a robust search's front is judged by its draws: designs logged without them
        # (another family's) cannot join it, those an earlier run drew can
        earlier[fam.name] = (logged_designs(fam, ev, run.pooled) if draws is None else
                             logged_told_designs(fam, ev, run.pooled, SearchDraws(
                                 spec, fam, client, log, out / "knees", should_stop=stop,
                                 log_only=True)))
        fronts[fam.name], pairs[fam.name], candidates[fam.name] = _resimulated_front(
            fam, run.pooled + earlier[fam.name], client, log, stop, progress)
        if draws is not None:
            judged = front([told_view(r) for r in run.pooled + earlier[fam.name]])
            told[fam.name] = {**fam.robust, "draws_run": draws.runs,
                              "candidates": len(candidates[fam.name]),
                              "told_at": {t: p[fam.name] for t, p in equal_settling(
                                  {fam.name: judged}, spec.comparison).items()}}
    knees = {}
    for fam in spec.families:
        k = knee(fronts[fam.name])
        if k is None:
            continue
        written = write_knee(spec, fam, k, out / "knees")
        knees[fam.name] = {"record": k, "raw": json.loads(written["scenario"].read_text()),
                           "convexity_margin": written["convexity_margin"]}
    kinds = {f.name: family_kind(spec, f) for f in spec.families}
    table = equal_settling(fronts, spec.comparison)
    answers = answer(fronts, kinds, spec.comparison)
    rob, names = {}, {}
    draws = int(spec.robustness["draws"])
    if draws > 0 and knees:
        subjects, names = _robustness_subjects(spec, knees, answers, fronts, out)
        results = run_robustness(spec, subjects, client, log, draws, progress,
                                 should_stop=stop)
        rob = {name: summary(r) for name, r in results.items()}
        spec.robustness["draws_run"] = draws
    for row in answers:
        for side in (row["circular"], row["convex"]):
            if side is not None and side["key"] in names:
                side["robustness"] = names[side["key"]]
    settled = []
    if draws > 0 and knees:
        settled = _settled_in_every_draw(spec, candidates, kinds, client, log, draws, out,
                                         stop, progress)
    bounds = probe_bounds(spec, fronts, client, log, should_stop=stop, progress=progress,
                          log_only=args.replay_only)
    # the fronts' files only now, with the report: a report stopped in its draws or probes
    # leaves the previous report's files together, not new fronts beside an old report.md
    atomic_write_text(out / "fronts.csv", fronts_csv(fronts))
    plot_fronts(fronts, {f: k["record"] for f, k in knees.items()}, seeds, out / "fronts.png")
    plot_hypervolume({label: r.history for f, run in runs.items()
                      for label, r in searches(f, run)}, out / "hypervolume.png")
    if rob:
        plot_robustness(results, knees, out / "robustness.png")
    result = summary_json(spec, runs, fronts, pairs, knees, seeds, rob, kinds, bounds)
    result["equal_settling"] = table
    result["nesting"] = nesting(spec.families, fronts, spec.comparison)
    for fam in spec.families:
        keys = {r["key"] for r in earlier[fam.name]}
        # compared as the search judged them (told_view keeps a nominal record as it is)
        mine = [told_view(r) for r in runs[fam.name].pooled]
        theirs = [told_view(r) for r in earlier[fam.name]]
        result["families"][fam.name]["earlier"] = {
            "designs": len(keys),
            "front_points": sum(s["key"] in keys for s, _ in pairs[fam.name]),
            "at_equal_settling": run_alone(mine, theirs, spec.comparison) if keys else []}
    for name, entry in told.items():
        result["families"][name]["robust_settling"] = entry
    result["answer"] = answers
    result["robust_answer"] = settled
    result["wall_time"] = clock.elapsed
    result["runs"] = clock.runs(complete=True)
    result["total_wall_time"] = clock.total
    result["evaluations_in_log"] = len(log.records)
    atomic_write_text(out / "study.json", json.dumps(
        {"fingerprint": _fingerprint(spec), **result}, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "report.md", report_markdown(spec, result))
    print(f"{_PROG}: {out / 'report.md'}", file=sys.stderr)
    return EXIT_OK


def _settled_in_every_draw(spec, fronts, kinds, client, log, draws, out, stop, progress):
    """The answer between designs settled by each time in every draw (see robust_answer)."""
    from tqdm import tqdm

    tried = design_draws(spec, {f.name: f for f in spec.families}, client, log, draws,
                         out / "knees", should_stop=stop)
    limits = list(spec.comparison)
    bar = tqdm(total=len(limits), desc="settled in every draw", unit="time",
               disable=not progress)
    rows = []
    try:
        for lim in limits:
            rows += robust_answer(fronts, kinds, [lim], tried)
            bar.set_postfix(designs=rows[-1]["drawn"], draws=tried.runs)
            bar.update(1)
    finally:
        bar.close()
    return rows


def _connect(args):
    if args.workers == 0:
        return None
    try:
        client = optimizer.start_client(args.scheduler, args.workers)
    except (ValueError, OSError) as exc:
        raise _Refused(f"{_PROG}: cannot start or reach the Dask cluster ({exc})") from None
    try:
        cluster.check_workers(client)
    except BaseException:
        optimizer.close_client(client)
        raise
    return client


def study_main(argv=None) -> int:
    """Run ``orchestrate study``; see ``--help``."""
    args = _parser().parse_args(argv)
    client = log = clock = None
    stop = StopRequest("after the evaluation(s) in flight", _PROG)
    try:
        spec = _spec(args)
        out = Path(args.out or spec.scenario.output_dir or "out/study")
        previous = _check_resume(out, spec, args.resume)
        starts = _warm_starts(args, spec, out)
        stop.install()
        client = _connect(args)
        if stop():
            raise KeyboardInterrupt  # a signal while the cluster started
        out.mkdir(parents=True, exist_ok=True)
        try:
            log = EvaluationLog.open(out / "evaluations.jsonl", args.resume)
        except LogError as exc:
            raise _Refused(f"{_PROG}: {exc}") from None
        for fam in spec.families:
            if starts.get(fam.name, {}).get("new") and not starts[fam.name].get("pending"):
                save_warm_start(out, fam, int(spec.search["seed"]), starts[fam.name])
        clock = _Clock(out, spec, previous)
        clock.save()
        return _run(args, spec, out, client, log, stop, clock, starts)
    except _Refused as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    except EvaluationError as exc:
        print(f"{_PROG}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:
        print(f"{_PROG}: cannot write the results ({exc})", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        if clock is not None:
            clock.save()
        kept = 0 if log is None else len(log.records)
        print(f"\n{_PROG}: interrupted; {kept} evaluation(s) are in the log: run again with "
              f"--resume to continue", file=sys.stderr)
        return stop.exit_code
    finally:
        stop.restore()
        if log is not None:
            log.close()
        optimizer.close_client(client)
