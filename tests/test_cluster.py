"""Dask workers that share no files with the client (project issue 14).

The module's cluster is a ``dask scheduler`` and a ``dask worker`` started as processes of
their own on 127.0.0.1 (random ports). The worker runs from another virtual environment
(slewgear installed from a wheel of a copy of the checkout, not editable; the dependencies
from the test environment's site-packages through a ``.pth`` line, which does not run the
editable install's hook), in its own working directory, with an empty ``SLEWGEAR_FMU_DIR``
and its own ``HOME`` / ``XDG_CACHE_HOME``. Where ``unshare`` can make a private mount
namespace, the client's FMU directory and the checkout's packages are hidden from the worker
under empty tmpfs mounts.

Setting the cluster up takes about 12 s on 2 shared cores (the wheel 3 to 6 s, installing it
1 to 2 s, the venv itself under 0.1 s, scheduler and worker about 5 s); with the session's FMU
build the module takes about 35 s. No test here asserts on time.
"""

import hashlib
import json
import logging
import os
import pickle
import shutil
import subprocess
import sys
import sysconfig
import time
import venv
from pathlib import Path
from urllib.parse import urlparse

import pytest

import orchestrator.design.cluster as cluster
import orchestrator.design.optimizer as optimizer
import orchestrator.fmu.build
from orchestrator.cli import main
from orchestrator.design.evaluation import make_task
from orchestrator.design.evaluation_log import EvaluationLog
from orchestrator.design.problem import design_problem
from orchestrator.errors import EvaluationError
from orchestrator.scenario import load_scenario
from tests.machine_env import numerics_env
from tests.session_fmus import session_fmus

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "scenarios" / "single_beam_optimize.json"
MODELS = ("MotorGear", "FlexBeam", "Controller")  # the single beam's FMUs
SAME = ("key", "status", "message", "objective", "terms", "constraints", "feasible", "design",
        "parameters", "x")  # what an evaluation is, whoever ran it
IGNORED_IN_COPY = shutil.ignore_patterns(".git", ".venv", ".ci-venv", "build", "out", "dist",
                                         "__pycache__", "*.egg-info", ".pytest_cache",
                                         ".ruff_cache", "*.fmu")


def tiny_raw(out_dir):
    """The shipped problem cut down: 0.05 s at 1 ms, two gains, three evaluations."""
    raw = json.loads(SHIPPED.read_text())
    raw["experiment"]["stop"] = 0.05
    raw["output_dir"] = str(out_dir)
    raw["cases"] = {"circular": raw["cases"]["circular"]}
    opt = raw["optimize"]
    opt["variables"] = [
        {"name": "controller.G[1,1]", "lower": -2.0, "upper": -0.2, "start": -0.5},
        {"name": "controller.G[1,5]", "lower": -2.0, "upper": -0.2, "start": -1.6}]
    opt["objective"][0]["time"] = 0.05
    opt["constraints"] = [{"type": "min_ratio", "drive": "drive", "minimum": 0.1}]
    opt["evaluation"] = {"step": 0.001, "coupling": {"algorithm": "gauss-seidel"}}
    opt["algorithm"] = {"method": "SLSQP", "max_evaluations": 3, "options": {"maxiter": 5}}
    return raw


def records(out):
    return [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]


def sha256(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _run(cmd, **kw):
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def _worker_venv(root: Path) -> Path:
    """A venv with slewgear installed from a wheel; its dependencies those of this venv."""
    src = root / "src"
    shutil.copytree(ROOT, src, ignore=IGNORED_IN_COPY)  # the build writes into its source
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir",
          str(root / "dist"), str(src)])
    env_dir = root / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    wheel = next((root / "dist").glob("slewgear-*.whl"))
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
          "--no-deps", str(wheel)])
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    (Path(site.stdout.strip()) / "_test_dependencies.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n")  # a path line: the editable hook is not run
    return python


def _can_hide_directories() -> bool:
    try:
        return subprocess.run(["unshare", "--mount", "--map-root-user", "true"],
                              capture_output=True).returncode == 0
    except OSError:
        return False


_HIDE = 'set -e; for d in $SLEWGEAR_TEST_HIDE; do mount -t tmpfs tmpfs "$d"; done; exec "$@"'


def _wait_for_file(path: Path, proc, timeout=60.0):
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"dask scheduler did not start: {proc.stderr.read()}")
        time.sleep(0.1)
    time.sleep(0.2)  # written whole
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def client_fmus(built_fmus, tmp_path_factory):
    """The client's own copies of the single beam's FMUs (a directory the worker never sees)."""
    where = tmp_path_factory.mktemp("client_fmus")
    return {m: Path(shutil.copy(built_fmus[m], where / built_fmus[m].name)) for m in MODELS}


@pytest.fixture
def client_env(client_fmus, monkeypatch):
    """Built-in model names resolve to the client's copies, in this process only."""
    monkeypatch.setenv("SLEWGEAR_FMU_DIR", str(next(iter(client_fmus.values())).parent))
    monkeypatch.setattr(orchestrator.fmu.build, "ensure_built",
                        session_fmus(client_fmus))
    return client_fmus


@pytest.fixture(scope="module")
def remote(tmp_path_factory, client_fmus):
    """``(client, address, worker directory, hidden)``: a scheduler and an isolated worker."""
    from distributed import Client

    root = tmp_path_factory.mktemp("cluster")
    python = _worker_venv(root)
    wdir = root / "worker"
    for sub in ("home", "cache", "fmus", "tmp", "scratch"):
        (wdir / sub).mkdir(parents=True)
    where = _run([str(python), "-c", "import orchestrator, slewgear; "
                  "print(orchestrator.__file__); print(slewgear.__file__)"], cwd=wdir)
    assert all(line.startswith(str(root / "venv")) for line in where.stdout.split())

    sched_file = root / "scheduler.json"
    sched = subprocess.Popen(
        [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
         "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)],
        cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    procs = [sched]
    client = None
    try:
        address = _wait_for_file(sched_file, sched)["address"]
        env = {"PATH": os.environ["PATH"], "LANG": "C.UTF-8", "HOME": str(wdir / "home"),
               "XDG_CACHE_HOME": str(wdir / "cache"), "SLEWGEAR_FMU_DIR": str(wdir / "fmus"),
               "TMPDIR": str(wdir / "tmp"),
               **numerics_env()}  # isolated from the checkout's files, not the machine's BLAS
        cmd = [str(python), "-m", "dask", "worker", address, "--host", "127.0.0.1",
               "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--name", "isolated",
               "--local-directory", str(wdir / "scratch"), "--death-timeout", "60"]
        hidden = []
        if _can_hide_directories():
            hidden = [next(iter(client_fmus.values())).parent] + [
                ROOT / d for d in ("slewgear", "orchestrator", "fmus", "build")
                if (ROOT / d).is_dir()]
            env["SLEWGEAR_TEST_HIDE"] = " ".join(str(d) for d in hidden)
            cmd = ["unshare", "--mount", "--map-root-user", "sh", "-c", _HIDE, "sh", *cmd]
        procs.append(subprocess.Popen(cmd, cwd=wdir, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        client = Client(address, timeout=20)
        client.wait_for_workers(1, timeout=60)
        yield client, address, wdir, hidden
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _scenario_file(tmp_path, name="tiny.json"):
    path = tmp_path / name
    path.write_text(json.dumps(tiny_raw(tmp_path / "default_out")))
    return path


def _shipped_copies(wdir: Path) -> dict:
    """sha256 named -> sha256 of the bytes, of every FMU copy in the worker's directory."""
    out = {}
    for p in (wdir / "scratch").rglob(cluster.shipped_name("*")):
        out[p.name.removeprefix("slewgear-fmu-").removesuffix(".fmu")] = sha256(p)
    return out


# -- items 1 and 3: the FMUs travel with the work --------------------------------------------
def test_an_isolated_worker_gives_the_evaluations_of_an_in_process_run(client_env, remote,
                                                                       tmp_path):
    client, address, wdir, hidden = remote
    path = _scenario_file(tmp_path)
    local, far = tmp_path / "local", tmp_path / "remote"
    common = ["optimize", str(path), "--no-progress"]
    assert main([*common, "--out", str(local), "--workers", "0", "--no-report"]) == 0
    assert main([*common, "--out", str(far), "--scheduler", address]) == 0
    mine, theirs = records(local), records(far)
    assert len(theirs) == 3
    # the same FMU bytes and the same code on the same machine: bit for bit the same numbers
    assert [{k: r[k] for k in SAME} for r in theirs] == [{k: r[k] for k in SAME} for r in mine]
    worker_pid = next(iter(client.run(os.getpid).values()))
    assert {r["worker"].rpartition(":")[2] for r in theirs} == {str(worker_pid)}
    assert {r["worker"].rpartition(":")[2] for r in mine} == {str(os.getpid())}
    # the report cases ran on the worker too (a failed case would not be kept)
    cases = json.loads((far / "report_cases.json").read_text())["cases"]
    assert set(cases) == {"circular", "start", "optimized"}
    # what the worker loaded: the shipped bytes in its own directory, nothing it built
    assert _shipped_copies(wdir) == {sha256(p): sha256(p) for p in client_env.values()}
    assert not any((wdir / "fmus").iterdir()) and not any((wdir / "cache").iterdir())
    if hidden:  # and it could not have read the client's copies had it tried
        listing = client.run(lambda d: sorted(os.listdir(d)), str(hidden[0]))
        assert list(listing.values()) == [[]]


def test_a_task_names_fmus_by_content_and_no_client_path(client_env, tmp_path):
    problem = design_problem(load_scenario(_scenario_file(tmp_path)))
    paths = cluster.fmu_paths(problem.evaluation)
    shipment = cluster.Shipment({p: sha256(p) for p in paths}, cluster.code_fingerprint())
    task = make_task(problem, problem.parameters(problem.design(problem.x0())), {})
    portable = cluster.portable_task(task, shipment)
    text = pickle.dumps(portable).decode("latin-1")
    for where in (str(tmp_path), str(next(iter(client_env.values())).parent), str(ROOT)):
        assert where not in text
    assert set(portable["fmu_files"].values()) == {"sha256:" + sha256(p) for p in paths}
    assert portable["key"] == task["key"]  # the cache does not depend on where the files are


def test_every_worker_is_checked_at_connect_time(client_env, remote, tmp_path, monkeypatch,
                                                 capsys):
    """The client compares its code with the worker's: here the client's copy has one edit."""
    client, address, _, _ = remote
    other = tmp_path / "other"
    for package in cluster._PACKAGES:
        shutil.copytree(package, other / package.name, ignore=IGNORED_IN_COPY)
    with open(other / "slewgear" / "paper.py", "a") as fh:
        fh.write("# one edit\n")
    monkeypatch.setattr(cluster, "_PACKAGES", (other / "slewgear", other / "orchestrator"))
    out = tmp_path / "o"
    code = main(["optimize", str(_scenario_file(tmp_path)), "--out", str(out), "--scheduler",
                 address, "--no-progress"])
    err = capsys.readouterr().err
    worker = next(iter(client.scheduler_info()["workers"]))
    assert code == 1 and not out.exists()
    assert err.count("\n") == 1 and f"worker {worker} runs slewgear" in err
    assert "docs/cluster.md" in err and "Traceback" not in err
    # a worker that joins later is refused by its first task: still nothing logged
    problem = design_problem(load_scenario(_scenario_file(tmp_path)))
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    try:
        ev = optimizer.Evaluator(problem, client, log)
        with pytest.raises(EvaluationError, match=f"worker {worker} runs slewgear"):
            ev.records([problem.x0()])
    finally:
        log.close()
    assert (tmp_path / "e.jsonl").read_text() == ""


# -- item 2: environment faults are not design results ---------------------------------------
def test_a_worker_without_the_shipped_fmus_stops_the_run_and_logs_nothing(client_env, remote,
                                                                          tmp_path, capsys):
    client, address, wdir, _ = remote
    path = _scenario_file(tmp_path)
    out = tmp_path / "o"
    args = ["optimize", str(path), "--out", str(out), "--scheduler", address,
            "--no-progress", "--no-report"]
    assert main(args) == 0  # the worker has its copies
    kept = tmp_path / "kept"
    kept.mkdir()
    copies = list((wdir / "scratch").rglob(cluster.shipped_name("*")))
    for p in copies:  # its scratch directory cleaned under it
        shutil.move(p, kept / f"{p.parent.name}-{p.name}")
    try:
        again = tmp_path / "again"
        code = main([*args[:3], str(again), *args[4:]])
        err = capsys.readouterr().err
        assert code == 1 and "was not shipped here" in err and "Traceback" not in err
        assert (again / "evaluations.jsonl").read_text() == ""
    finally:
        for p in copies:
            shutil.move(kept / f"{p.parent.name}-{p.name}", p)
    assert main([*args[:3], str(again), *args[4:], "--resume"]) == 0  # nothing stale served
    assert [r["key"] for r in records(again)] == [r["key"] for r in records(out)]


@pytest.fixture
def thread_cluster():
    from distributed import Client, LocalCluster

    lc = LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=logging.ERROR)
    client = Client(lc)
    yield client
    client.close()
    lc.close()


def _lost_worker(task):
    from types import SimpleNamespace

    from distributed.scheduler import KilledWorker

    raise KilledWorker(task["key"], SimpleNamespace(address="tcp://127.0.0.1:40404"), 3)


def _closed_comm(task):
    from distributed.comm import CommClosedError

    raise CommClosedError("in <TCP (closed) ConnectionPool.gather local=tcp://127.0.0.1:1>")


@pytest.mark.parametrize("fault, name", [(_lost_worker, "KilledWorker"),
                                         (_closed_comm, "CommClosedError")])
def test_a_lost_worker_or_connection_stops_the_run_and_logs_nothing(client_env, tmp_path,
                                                                    thread_cluster, monkeypatch,
                                                                    fault, name):
    problem = design_problem(load_scenario(_scenario_file(tmp_path)))
    monkeypatch.setattr(cluster, "evaluate_shipped", fault)
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    try:
        ev = optimizer.Evaluator(problem, thread_cluster, log)
        with pytest.raises(EvaluationError, match=f"{name}.*nothing was logged"):
            ev.records([problem.x0()])
    finally:
        log.close()
    assert (tmp_path / "e.jsonl").read_text() == "" and not ev.cache


def test_an_fmu_that_cannot_be_instantiated_here_is_not_a_design_result(client_env, tmp_path,
                                                                       monkeypatch):
    """fmi2Instantiate fails before any parameter is set: the machine's fault, not the design's
    (a worker whose image lacks the FMU's runtime)."""
    import fmpy.fmi2

    import orchestrator.design.evaluation as evaluation

    def broken(self, *args, **kwargs):
        raise Exception("Failed to instantiate FMU")  # what fmpy raises for a NULL instance

    monkeypatch.setattr(fmpy.fmi2.FMU2Slave, "instantiate", broken)
    monkeypatch.setitem(evaluation._WORKER, "pool", None)  # no instance to recycle
    problem = design_problem(load_scenario(_scenario_file(tmp_path)))
    log = EvaluationLog.open(tmp_path / "e.jsonl", resume=False)
    try:
        with pytest.raises(EvaluationError, match="fmi2Instantiate failed.*environment fault"):
            optimizer.Evaluator(problem, None, log).records([problem.x0()])
    finally:
        log.close()
    assert (tmp_path / "e.jsonl").read_text() == ""


def test_a_lost_worker_logged_by_an_earlier_version_is_simulated_again(tmp_path):
    """Before issue 14 a lost worker was logged as a failed design; --resume must not serve it."""
    path = tmp_path / "evaluations.jsonl"
    ok = {"key": "a", "status": "ok", "objective": 1.0, "constraints": {}, "message": ""}
    lost = {"key": "b", "status": "failed", "objective": None, "constraints": {},
            "message": "worker failed: ScenarioError: expected the built-in FMU FlexBeam at "
                       "/elsewhere/build/fmus/FlexBeam.fmu but found no file"}
    diverged = {"key": "c", "status": "failed", "objective": None, "constraints": {},
                "message": "instance 'beam': fmi2DoStep returned fmi2Discard at t = 0.1 s"}
    path.write_text("".join(json.dumps(r) + "\n" for r in (ok, lost, diverged)))
    log = EvaluationLog.open(path, resume=True)
    assert [r["key"] for r in log.records] == ["a", "c"] and log.ignored == 1
    log.append(dict(lost, status="ok", objective=2.0, message=""))  # simulated this time
    log.close()
    log = EvaluationLog.open(path, resume=True)  # the repeated key is the replacement
    log.close()
    assert [(r["key"], r["status"]) for r in log.records] == [("a", "ok"), ("c", "failed"),
                                                               ("b", "ok")]


# -- item 5: what orchestrate listens on -----------------------------------------------------
def _listening(pids) -> set:
    import psutil

    out = set()
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except psutil.Error:
            continue
        out |= {(pid, c.laddr.ip, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN}
    return out


def _tree() -> list[int]:
    import psutil

    me = psutil.Process()
    return [me.pid] + [p.pid for p in me.children(recursive=True)]


def test_the_local_cluster_listens_on_localhost_only():
    before = _listening(_tree())
    client = optimizer.start_client(workers=1)
    try:
        opened = _listening(_tree()) - before
        dashboard = urlparse(client.dashboard_link).port
    finally:
        cluster_ = client.cluster
        client.close()
        cluster_.close()
    # the scheduler, its dashboard, the nanny and the worker
    assert len(opened) >= 4 and dashboard in {port for _, _, port in opened}
    assert {ip for _, ip, _ in opened} == {"127.0.0.1"}


@pytest.mark.parametrize("more, expect", [
    (["--dashboard", "8787"], "expected HOST:PORT"),
    (["--dashboard", "127.0.0.1:99999"], "expected HOST:PORT"),
    (["--dashboard", ":0", "--workers", "0"], "--workers 0"),
    (["--dashboard", ":0", "--scheduler", "tcp://127.0.0.1:9"], "dask scheduler"),
    (["--workers", "-1"], "--workers: expected a whole number >= 0 but found -1"),
    (["--max-evaluations", "0"], "--max-evaluations: expected a whole number >= 1"),
])
def test_a_bad_option_is_one_line_and_exit_2(client_env, tmp_path, capsys, more, expect):
    """One line that names the command, as argparse's and ``orchestrate study``'s do."""
    out = tmp_path / "o"
    code = main(["optimize", str(_scenario_file(tmp_path)), "--out", str(out), "--no-progress",
                 *more])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert err.count("\n") == 1 and err.startswith(f"orchestrate optimize: {more[0]}: ")
    assert expect in err

