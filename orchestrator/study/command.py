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
from ..design.evaluation_log import EvaluationLog
from ..design.optimizer import Evaluator
from ..errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, EvaluationError, LogError
from ..files import atomic_write_text, json_default
from ..scenario import ScenarioError, load_scenario
from ..stopping import StopRequest
from .fronts import front, fronts_csv, knee, plot_fronts
from .knees import write_knee
from .report import REPORT_TITLE, equal_settling, report_markdown, summary_json
from .robustness import plot_robustness, run_robustness, summary
from .search import run_family
from .section import family_raw, study_spec

__all__ = ["study_main"]

_PROG = "orchestrate study"
_EPILOG = """\
files in DIR:
  evaluations.jsonl  every completed evaluation (all families, the seed's cases, robustness)
  study.json         fingerprint of the study (--resume refuses a log of another) and results
  fronts.csv         non-dominated feasible designs: family, q1_peak, settling_time, ...
  fronts.png         every family's front, knees (stars), the seed's cases
  knees/<family>.json, knees/<family>_gear/   knee scenarios and their gears
  robustness.png     with --robustness N (or study.robustness.draws)
  report.md          what the study finds, in numbers

resuming: after a crash or kill -9 run the same command with --resume: NSGA-II replays the
designs it asked for from the log and simulates only the rest.
"""


class _Refused(Exception):
    """Bad input found before anything ran (exit 2)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=_PROG, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design study: NSGA-II Pareto fronts of peak |q[1]| against the 2 % "
                    "settling time for each design family of the scenario's 'study' section, "
                    "evaluated by co-simulation on Dask.")
    p.add_argument("scenario", help="scenario JSON file with a 'study' section")
    p.add_argument("--out", metavar="DIR", help="output directory (default: output_dir)")
    p.add_argument("--resume", action="store_true",
                   help="continue from DIR/evaluations.jsonl")
    p.add_argument("--robustness", type=int, metavar="N",
                   help="re-simulate each knee under N seeded parameter draws "
                        "(default: study.robustness.draws)")
    p.add_argument("--population", type=int, metavar="N", help="override search.population")
    p.add_argument("--generations", type=int, metavar="N",
                   help="override search.generations")
    p.add_argument("--seed", type=int, metavar="N", help="override search.seed")
    p.add_argument("--families", metavar="A,B", help="run only these families")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local cluster size (default one per core); 0 in this process")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _spec(args):
    try:
        scenario = load_scenario(args.scenario)
        spec = study_spec(scenario)
    except ScenarioError as exc:
        raise _Refused(str(exc)) from None
    for name, value in (("population", args.population), ("generations", args.generations),
                        ("seed", args.seed)):
        if value is not None:
            minimum = {"population": 4, "generations": 1, "seed": 0}[name]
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
        object.__setattr__(spec, "families",
                           tuple(f for f in spec.families if f.name in wanted))
    return spec


def _fingerprint(spec) -> str:
    """What makes a log this study's (its ``robustness`` settings excluded).

    The section, the search settings, the families and their evaluations. Robustness runs
    after the search, each draw an evaluation cached under its own key, so ``--resume
    --robustness N`` may add them to a finished study.
    """
    section = {k: v for k, v in spec.scenario.raw["study"].items() if k != "robustness"}
    blob = json.dumps({"study": section, "search": spec.search,
                       "families": [f.name for f in spec.families],
                       "evaluation": [f.problem.evaluation.raw for f in spec.families]},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _check_resume(out: Path, spec, resume: bool) -> None:
    log = out / "evaluations.jsonl"
    if not resume or not log.exists() or not log.read_bytes().strip():
        return
    try:
        theirs = json.loads((out / "study.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise _Refused(f"{_PROG}: {out}: --resume: study.json is missing or unreadable, so "
                       f"the log there cannot be verified to be this study's; choose another "
                       f"--out") from None
    if theirs.get("fingerprint") != _fingerprint(spec):
        raise _Refused(f"{_PROG}: {out}: --resume: the log there belongs to another study "
                       f"(or other search settings); choose another --out")
    report = out / "report.md"
    if report.exists() and not report.read_text(errors="replace").startswith(REPORT_TITLE):
        raise _Refused(f"{report} was not written by '{_PROG}'; choose another --out")


def _seed_records(spec, client, log) -> dict:
    """The scenario's cases (the seed's designs), evaluated like the families' designs."""
    from ..design.problem import design_problem
    from ..scenario import parse_scenario
    from .section import study_objective

    study = spec.scenario.raw["study"]
    out = {}
    common = list(study.get("constraints", []))
    for name, case in spec.seed_cases.items():
        raw = family_raw(spec.scenario.raw, {}, case)
        ctrl = (spec.scenario.reference or {}).get("controller")
        if ctrl is None:
            return {}
        raw["optimize"] = {"variables": [{"name": f"{ctrl}.E_max", "lower": 0.0,
                                          "upper": 1.0, "start": 0.0}],
                           "objective": study_objective(study), "constraints": common,
                           "algorithm": {"method": "differential_evolution"}}
        if "evaluation" in study:
            raw["optimize"]["evaluation"] = study["evaluation"]
        problem = design_problem(parse_scenario(raw, spec.scenario.source,
                                                resolve_fmu=spec.resolve_fmu))
        out[name] = Evaluator(problem, client, log).records([problem.x0()])[0]
    return out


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
        _close(client)
        raise
    return client


def _close(client) -> None:
    if client is not None:
        c = client.cluster
        client.close()
        if c is not None:
            c.close()


def _run(args, spec, out: Path, client, log, stop) -> int:
    start = time.perf_counter()
    progress = not args.no_progress
    seeds = _seed_records(spec, client, log)
    runs = {}
    for fam in spec.families:
        ev = Evaluator(fam.problem, client, log, should_stop=stop)
        runs[fam.name] = run_family(fam, ev, spec.search, progress)
    fronts = {name: front(run.records) for name, run in runs.items()}
    knees = {}
    for fam in spec.families:
        k = knee(fronts[fam.name])
        if k is None:
            continue
        written = write_knee(spec, fam, k, out / "knees")
        knees[fam.name] = {"record": k, "raw": json.loads(written["scenario"].read_text()),
                           "convexity_margin": written["convexity_margin"]}
    atomic_write_text(out / "fronts.csv", fronts_csv(fronts))
    plot_fronts(fronts, {f: k["record"] for f, k in knees.items()}, seeds, out / "fronts.png")
    rob = {}
    draws = int(spec.robustness["draws"])
    if draws > 0 and knees:
        results = run_robustness(spec, knees, client, log, draws, progress)
        rob = {f: summary(r) for f, r in results.items()}
        plot_robustness(results, knees, out / "robustness.png")
        spec.robustness["draws_run"] = draws
    result = summary_json(spec, runs, fronts, knees, seeds, rob)
    settle = sorted({round(k["settling_time"], 1) for k in
                     (e["knee"] for e in result["families"].values() if e.get("knee"))})
    result["equal_settling"] = equal_settling(fronts, settle)
    result["wall_time"] = time.perf_counter() - start
    new = sum(1 for _ in log.records)
    result["evaluations_in_log"] = new
    atomic_write_text(out / "study.json", json.dumps(
        {"fingerprint": _fingerprint(spec), **result}, indent=2, default=json_default) + "\n")
    atomic_write_text(out / "report.md", report_markdown(spec, result, result["wall_time"]))
    print(f"{_PROG}: {out / 'report.md'}", file=sys.stderr)
    return EXIT_OK


def study_main(argv=None) -> int:
    """Run ``orchestrate study``; see ``--help``."""
    args = _parser().parse_args(argv)
    client = log = None
    stop = StopRequest("after the evaluation(s) in flight", _PROG)
    try:
        spec = _spec(args)
        out = Path(args.out or spec.scenario.output_dir or "out/study")
        _check_resume(out, spec, args.resume)
        stop.install()
        client = _connect(args)
        out.mkdir(parents=True, exist_ok=True)
        try:
            log = EvaluationLog.open(out / "evaluations.jsonl", args.resume)
        except LogError as exc:
            raise _Refused(f"{_PROG}: {exc}") from None
        atomic_write_text(out / "study.json", json.dumps(
            {"fingerprint": _fingerprint(spec), "scenario": str(spec.scenario.source)},
            indent=2) + "\n")
        return _run(args, spec, out, client, log, stop)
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
        kept = 0 if log is None else len(log.records)
        print(f"\n{_PROG}: interrupted; {kept} evaluation(s) are in the log: run again with "
              f"--resume to continue", file=sys.stderr)
        return stop.exit_code
    finally:
        stop.restore()
        if log is not None:
            log.close()
        _close(client)
