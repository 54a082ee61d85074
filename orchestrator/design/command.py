"""``orchestrate optimize``: the integrated design loop from the command line.

Exit codes: 0 a feasible design was found (``DIR/optimized.json`` written), 1 none was found or
an evaluation could not be attempted (environment fault), 2 bad input (scenario problems, an
existing log without ``--resume``), 130 / 143 stopped by Ctrl-C / SIGTERM (the log keeps every
completed evaluation; ``--resume`` continues). A stop during the report's case simulations
drops the cases in flight at once and writes no report file; ``--resume`` then replays the
search from the log and writes the report.

Decisions
---------
* ``--resume`` appends to a log only when ``DIR/problem.json`` proves it is this problem's: a
  non-empty log beside a missing or unreadable ``problem.json`` is refused (exit 2), as is a
  fingerprint of another problem.
* ``DIR`` is ours to write when it holds no ``report.md`` or one of ``orchestrate optimize``
  (it starts with ``# Integrated design:``); another command's ``report.md`` is refused (exit
  2) before anything runs, never overwritten.
* ``--no-report`` writes ``optimized.json`` and ``result.json`` only (no cases, no
  ``report.md``, no PNG); report files of an earlier run in DIR are left as they are.
* The report cases (minutes of simulation) are kept in ``DIR/report_cases.json`` under a key
  of the problem's fingerprint, the start design's and the best design's evaluation keys
  (which include the FMU hashes): a ``--resume`` that changed nothing reuses them. Only a set
  of cases that all reached the end of the experiment is kept, and only such a set is reused.
* An unusable ``--scheduler`` (not an address, nobody answering) is one line and exit 2; a
  file that cannot be written (a full disk) one line and exit 1.
* A worker of ``--scheduler`` that runs another slewgear (or none) is one line naming it and
  exit 1, before anything is written (:func:`orchestrator.design.cluster.check_workers`); an
  evaluation that does not come back (a lost worker, a missing FMU) stops the run with exit 1
  and is not logged. The FMUs are shipped to the workers (``docs/cluster.md``).
* A local cluster listens on 127.0.0.1 only; ``--dashboard HOST:PORT`` moves its dashboard.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time
from asyncio import CancelledError
from pathlib import Path

from ..errors import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    EvaluationError,
    LogError,
    RegulatorDesignError,
)
from ..files import atomic_write_text, json_default
from ..scenario import ScenarioError, load_scenario
from ..stopping import StopRequest
from . import cluster, optimizer
from .evaluation import unkeyed
from .evaluation_log import EvaluationLog
from .problem import design_problem, resolved_raw
from .report import optimized_scenario, simulate_case, write_report

__all__ = ["optimize_main"]

_PROG = "orchestrate optimize"
"""The command's name: argparse's ``prog`` and how every refusal begins, as ``orchestrate
study``'s do."""
_EPILOG = """\
files in DIR:
  evaluations.jsonl  every completed evaluation, one JSON line each (design, parameters,
                     objective, constraints, status, message, wall time, worker), durable
                     before the optimiser sees it
  problem.json       fingerprint of the problem; --resume refuses a log of another problem,
                     and a log whose problem.json is missing
  optimized.json     the best feasible design as a scenario for 'orchestrate run'
  report.md          result, design variables, constraints, cases table, plots
  result.json        the same numbers for scripts
  cases.csv          cases (the scenario's, the start, the optimised) over the experiment
  fig6_slew.png / fig7_slew.png, history.png
  report_cases.json  the simulated report cases, reused by a --resume that changed nothing

resuming: after a crash or kill -9 run the same command with --resume. The optimiser replays
the points it visited from the log (no re-simulation) and continues; evaluations that were in
flight are run again, completed ones are never duplicated.

examples:
  orchestrate optimize scenarios/single_beam_optimize.json --out out/opt1
  orchestrate optimize scenarios/single_beam_optimize.json --out out/opt1 --resume
  orchestrate optimize scenarios/two_beam_optimize.json --scheduler tcp://10.0.0.5:8786

on a cluster (SLURM, Kubernetes, an SSH tunnel to a scheduler): docs/cluster.md
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=_PROG,
        description="Tune FMU parameters (gear law, regulator gains or LQR weights) by "
                    "co-simulation: the scenario's 'optimize' section names the design "
                    "variables, the objective and the constraints. Evaluations run in "
                    "parallel on Dask distributed.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="scenario JSON file with an 'optimize' section")
    p.add_argument("--out", metavar="DIR",
                   help="output directory (default: the scenario's output_dir)")
    p.add_argument("--resume", action="store_true",
                   help="continue from DIR/evaluations.jsonl instead of refusing to touch it")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use a running Dask scheduler instead of a local cluster; its workers "
                        "need this slewgear installed (checked when connecting) but none of "
                        "this machine's files: the FMUs are sent to each worker once")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local cluster size (default: one worker per core); 0 evaluates in "
                        "this process without Dask")
    p.add_argument("--dashboard", metavar="HOST:PORT",
                   help="where the local cluster's Dask dashboard listens (default "
                        f"{optimizer.LOCAL_DASHBOARD}: a free port on this machine only; "
                        "'off' for none); its address is printed")
    p.add_argument("--method", choices=["SLSQP", "trust-constr", "differential_evolution"],
                   help="override optimize.algorithm.method")
    p.add_argument("--max-evaluations", type=int, metavar="N",
                   help="override optimize.algorithm.max_evaluations (distinct designs)")
    p.add_argument("--no-report", action="store_true",
                   help="skip the case simulations, plots and report (optimized.json and "
                        "result.json are still written)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _fingerprint(problem, legacy: bool = False) -> dict:
    """What makes a log this problem's (``problem.json``).

    Its evaluation scenario, variables, objective, constraints and regulator, but not the
    scenario's name, description or output directory
    (:data:`~orchestrator.design.evaluation.UNKEYED`, which the evaluations' keys leave out
    too); ``legacy`` is the fingerprint of the logs written before 2026-12-24, which held
    them (``--resume`` accepts either).
    """
    evaluation = problem.evaluation.raw if legacy else unkeyed(problem.evaluation.raw)
    blob = json.dumps({"evaluation": evaluation,
                       "variables": [dataclasses.asdict(v) for v in problem.variables],
                       "objective": list(problem.objective),
                       "constraints": list(problem.constraints),
                       "regulator": problem.regulator}, sort_keys=True)
    return {"scenario": str(problem.scenario.source),
            "sha256": hashlib.sha256(blob.encode()).hexdigest()}


def _log_is_empty(log_path: Path) -> bool:
    try:
        return not log_path.read_bytes().strip()
    except FileNotFoundError:
        return True
    except OSError:
        return False


def _fingerprint_mismatch(out: Path, problem) -> str | None:
    """Why the log in ``out`` may not be continued for ``problem`` (None if it may).

    A log with records needs a readable ``problem.json`` with this problem's fingerprint; an
    empty (or absent) log needs nothing.
    """
    path = out / "problem.json"
    log_path = out / "evaluations.jsonl"
    if _log_is_empty(log_path):
        return None
    try:
        theirs = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return (f"{out}: --resume: {path.name} is missing, so the log there cannot be verified "
                f"to be this problem's (nothing is appended to it); choose another --out, or "
                f"restore {path.name}")
    except (OSError, ValueError) as exc:
        return (f"{out}: --resume: {path.name} cannot be read ({exc}), so the log there "
                f"cannot be verified to be this problem's; choose another --out")
    known = {_fingerprint(problem)["sha256"], _fingerprint(problem, legacy=True)["sha256"]}
    if not isinstance(theirs, dict) or theirs.get("sha256") not in known:
        scenario = theirs.get("scenario") if isinstance(theirs, dict) else "?"
        return (f"{out}: --resume: the log there belongs to another problem "
                f"({scenario}); choose another --out")
    return None


_REPORT_TITLE = "# Integrated design: "


def _foreign_report(out: Path) -> str | None:
    """Why ``out`` holds a ``report.md`` this command must not overwrite (None if it may)."""
    path = out / "report.md"
    if not path.exists():
        return None
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            first = fh.readline()
    except OSError as exc:
        return f"{path}: cannot be read ({exc.strerror or exc})"
    if first.startswith(_REPORT_TITLE):
        return None
    return (f"{path} was not written by '{_PROG}' (it would be overwritten); "
            f"choose another --out")


def _write_fingerprint(out: Path, problem) -> None:

    atomic_write_text(out / "problem.json", json.dumps(_fingerprint(problem), indent=2) + "\n")


def _failed_case(exc) -> dict:
    return {"status": "failed", "message": f"{type(exc).__name__}: {exc}", "t": [],
            "data": {}, "peaks": {}, "final": {}, "terms": {}}


def _simulate_cases(client, problem, result, progress: bool, stop) -> dict:
    """Every report case simulated (in this process or on the cluster), by name.

    ``stop`` (the command's :class:`~orchestrator.stopping.StopRequest`) is asked after every
    step of a case run here and every 0.2 s while the cluster's cases run; once it is
    set the cases in flight are dropped and :class:`KeyboardInterrupt` is raised: a case cut
    short is never returned.
    """
    sc = problem.scenario
    scenario_raw, fmu_files = resolved_raw(sc)
    scenario_raw.pop("cases", None)
    raw = {"scenario": scenario_raw, "fmu_files": fmu_files,
           "objective": list(problem.objective)}
    cases = dict(sc.cases)
    try:
        cases["start"] = problem.parameters(problem.design(problem.x0()))
    except RegulatorDesignError as exc:  # the search's record of it says so too
        print(f"{_PROG}: report: the start design is not simulated: {exc}", file=sys.stderr)
    if result.best is not None:
        cases["optimized"] = result.best["parameters"]
    src = str(sc.source)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cases), desc="report: cases over the experiment", unit="case")
    out = {}
    try:
        if client is None:
            for name, ov in cases.items():
                if stop():
                    raise KeyboardInterrupt
                out[name] = _case_or_failure(lambda ov=ov: simulate_case(raw, src, ov, stop))
                if bar is not None:
                    bar.update(1)
        else:
            _cluster_cases(client, sc, raw, src, cases, out, bar, stop)
    finally:
        if bar is not None:
            bar.close()
    if stop():  # the signal came after the last case: still a stop
        raise KeyboardInterrupt
    return {name: out[name] for name in cases}


def _case_or_failure(get) -> dict:
    """``get()``, or the record of a failed case; a stop (KeyboardInterrupt) goes through."""
    try:
        return get()
    except (Exception, CancelledError) as exc:  # noqa: BLE001 - one failed case must not
        return _failed_case(exc)  # lose the rest


def _cluster_cases(client, sc, raw, src, cases: dict, out: dict, bar, stop) -> None:
    """The report cases on the cluster, into ``out``; polls ``stop`` while they run."""
    shipment = cluster.ship(client, cluster.fmu_paths(sc))  # sent already: nothing again
    shipped, shipped_src = cluster.portable_case(raw, src, shipment)
    futures = {client.submit(cluster.simulate_case_shipped, shipped, shipped_src, ov,
                             pure=False): name for name, ov in cases.items()}
    pending = set(futures)
    try:
        while pending:
            if stop():
                raise KeyboardInterrupt
            done = [f for f in pending if f.done()]
            if not done:
                time.sleep(_POLL)
            for f in done:
                pending.discard(f)
                out[futures[f]] = _case_or_failure(f.result)
                if bar is not None:
                    bar.update(1)
    except BaseException:
        for f in pending:
            f.cancel()
        raise


_POLL = 0.2
"""Seconds between two looks at the stop request while the cluster runs report cases."""


class _Refused(Exception):
    """A user error: its text goes to stderr as it is, exit code 2, nothing written."""


def _problem_from(args):
    """The design problem of the scenario, with the command line's overrides."""
    try:
        problem = design_problem(load_scenario(args.scenario))
    except ScenarioError as exc:
        raise _Refused(str(exc)) from None
    changes = {}
    if args.method:
        changes["method"] = args.method
    if args.max_evaluations is not None:
        if args.max_evaluations < 1:
            raise _Refused(f"{_PROG}: --max-evaluations: expected a whole number >= 1 "
                           f"but found {args.max_evaluations}")
        changes["max_evaluations"] = args.max_evaluations
    if args.workers is not None and args.workers < 0:
        raise _Refused(f"{_PROG}: --workers: expected a whole number >= 0 but found "
                       f"{args.workers}")
    _check_dashboard(args)
    return dataclasses.replace(problem, **changes) if changes else problem


def _check_dashboard(args) -> None:
    """``--dashboard`` is ``HOST:PORT`` or ``off``, and only for a local cluster."""
    if args.dashboard is None:
        return
    if args.scheduler or args.workers == 0:
        raise _Refused(f"{_PROG}: --dashboard: expected a local cluster but found "
                       + ("--scheduler (its dashboard is set where it starts: dask scheduler "
                          "--dashboard-address)" if args.scheduler else "--workers 0"))
    if args.dashboard == "off":
        return
    host, sep, port = args.dashboard.rpartition(":")
    if not (sep and port.isdigit() and int(port) <= 65535 and " " not in host):
        raise _Refused(f"{_PROG}: --dashboard: expected HOST:PORT (such as "
                       f"127.0.0.1:8787; port 0: a free one) or off but found {args.dashboard!r}")


def _output_of(args, problem) -> tuple[Path, Path]:
    """``DIR`` and its evaluation log; refuses to start over an existing log unasked."""
    out = Path(args.out) if args.out else problem.scenario.output_dir
    log_path = out / "evaluations.jsonl"
    if log_path.exists() and not args.resume:
        raise _Refused(f"{_PROG}: {log_path} exists: pass --resume to continue "
                       f"that optimisation, or choose another --out (nothing was overwritten)")
    mismatch = _fingerprint_mismatch(out, problem) if args.resume else None
    if mismatch:
        raise _Refused(f"{_PROG}: {mismatch}")
    foreign = _foreign_report(out)
    if foreign:
        raise _Refused(f"{_PROG}: --out {out}: {foreign}")
    return out, log_path


def _connect(args):
    """The Dask client (None in-process), its workers checked, before anything is written.

    Raises
    ------
    EvaluationError
        A worker runs another slewgear, or none (the client is closed).
    """
    if args.workers == 0:
        return None
    kw = {}
    if args.dashboard is not None:
        kw["dashboard"] = None if args.dashboard == "off" else args.dashboard
    try:
        client = optimizer.start_client(args.scheduler, args.workers, **kw)
    except ValueError as exc:
        raise _Refused(f"{_PROG}: --scheduler: {exc}") from None
    except OSError as exc:
        where = (f"--scheduler {args.scheduler}: cannot connect" if args.scheduler
                 else "cannot start a local Dask cluster")
        raise _Refused(f"{_PROG}: {where} ({exc})") from None
    try:
        cluster.check_workers(client)
    except BaseException:
        optimizer.close_client(client)
        raise
    if kw.get("dashboard"):
        print(f"dask dashboard: {client.dashboard_link}", file=sys.stderr)
    return client


def _search(args, problem, client, log, stop):
    """Run the optimiser over the log, with a progress bar unless ``--no-progress``."""
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=problem.max_evaluations, desc="evaluations", unit="eval",
                   mininterval=0.5)
    try:
        evaluator = optimizer.Evaluator(problem, client, log, bar, problem.max_evaluations,
                                        should_stop=stop)
        if log.records:
            print(f"resuming: {len(log.records)} evaluation(s) in {log.path}", file=sys.stderr)
        if log.ignored:
            print(f"resuming: {log.ignored} record(s) of evaluations that never ran (a lost "
                  f"worker, logged by an earlier slewgear) are simulated again", file=sys.stderr)
        return optimizer.optimize(problem, evaluator)
    finally:
        if bar is not None:
            bar.close()


_CASES_CACHE = "report_cases.json"


def _cases_key(problem, result) -> str:
    """Key of the report cases: the problem's fingerprint, the start and the best design."""
    blob = json.dumps({"problem": _fingerprint(problem)["sha256"],
                       "start": result.start.get("key"),
                       "best": None if result.best is None else result.best.get("key")},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _cached_cases(out: Path, key: str) -> dict | None:
    """The report cases kept in ``out`` under ``key``.

    None if absent, stale, unreadable, or holding a case that did not reach the end of the
    experiment (a file of an older slewgear could keep a case cut short by a stop).
    """
    try:
        kept = json.loads((out / _CASES_CACHE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(kept, dict) or kept.get("key") != key:
        return None
    cases = kept.get("cases")
    if not isinstance(cases, dict) or not all(_complete(c) for c in cases.values()):
        return None
    return cases


def _complete(case) -> bool:
    """True for a report case that ran to the end of the experiment."""
    return isinstance(case, dict) and case.get("status") == "complete"


def _report_cases(args, problem, result, client, out: Path, stop) -> dict:
    """The report cases, from ``report_cases.json`` when the key matches, else simulated.

    Only a set of cases that all ran to the end is kept for a later ``--resume``.
    """
    key = _cases_key(problem, result)
    cases = _cached_cases(out, key)
    if cases is not None:
        print(f"report: {len(cases)} case(s) from {out / _CASES_CACHE} (problem and best "
              f"design unchanged)", file=sys.stderr)
        return cases
    cases = _simulate_cases(client, problem, result, not args.no_progress, stop)
    if all(_complete(c) for c in cases.values()):
        atomic_write_text(out / _CASES_CACHE, json.dumps(
            {"key": key, "cases": cases}, default=json_default, allow_nan=True) + "\n")
    return cases


def _report(args, problem, result, client, out: Path, stop) -> int:
    """``optimized.json``, the report cases and files, and the closing line.

    A stop (Ctrl-C, SIGTERM) during the report cases raises :class:`KeyboardInterrupt`
    before any report file is written.
    """
    optimized = None
    if not args.no_report:
        stop.what = "the report: the cases in flight are dropped and no report is written"
    try:
        if result.best is not None:
            optimized = optimized_scenario(problem, result.best["parameters"], out)
        cases = {} if args.no_report else _report_cases(args, problem, result, client, out,
                                                        stop)
        if stop():
            raise KeyboardInterrupt
        extra = {"workers": "in-process" if client is None else
                 len(client.scheduler_info().get("workers", {}))}
        write_report(out, problem, result, cases, optimized, extra,
                     report=not args.no_report)
    except ScenarioError as exc:  # e.g. an FMU file deleted since the search
        print(f"{_PROG}: the optimised scenario does not load: {exc}; the log "
              f"keeps every evaluation: run again with --resume", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"{_PROG}: cannot write{where}: {exc.strerror or exc}",
              file=sys.stderr)
        return EXIT_FAILURE
    best = "none" if result.best is None else f"{result.best['objective']:.6g}"
    print(f"{problem.scenario.name}: {result.method} {result.status} ({result.message}); "
          f"objective {result.start.get('objective')!s:.10} -> {best}; "
          f"{result.evaluations} designs ({result.new} simulated, {result.cached} cached) "
          f"in {result.wall_time:.1f} s; wrote {out}")
    return EXIT_OK if result.best is not None else EXIT_FAILURE


def optimize_main(argv=None) -> int:
    """Run ``orchestrate optimize``; see ``--help``."""
    args = _parser().parse_args(argv)
    client = log = log_path = None
    reporting = False
    stop = StopRequest("after the evaluation(s) in flight", _PROG)
    try:
        problem = _problem_from(args)
        out, log_path = _output_of(args, problem)
        stop.install()
        client = _connect(args)
        out.mkdir(parents=True, exist_ok=True)
        try:
            log = EvaluationLog.open(log_path, args.resume)
        except LogError as exc:
            raise _Refused(f"{_PROG}: {exc}") from None
        _write_fingerprint(out, problem)
        result = _search(args, problem, client, log, stop)
        reporting = True
        return _report(args, problem, result, client, out, stop)
    except EvaluationError as exc:  # an environment fault: no record of it was written
        print(f"{_PROG}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except _Refused as exc:
        print(exc, file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        code = stop.exit_code if stop() else EXIT_INTERRUPTED
        if log_path is None:
            print(f"\n{_PROG}: interrupted before it started", file=sys.stderr)
            return code
        kept = 0 if log is None else len(log.records)
        what = ("during the report (no report file was written)" if reporting else "")
        print(f"\n{_PROG}: interrupted{' ' + what if what else ''}; {kept} "
              f"evaluation(s) are in {log_path}: run again with --resume to "
              f"{'write the report' if reporting else 'continue'}", file=sys.stderr)
        return code
    finally:
        stop.restore()
        if log is not None:
            log.close()
        optimizer.close_client(client)
