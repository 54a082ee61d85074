"""FMI cross-check files: layout, FMPy's own validators, agreement with the components, CLI.

FMPy 0.3.32 has no validator for a single directory of cross-check files; its validators live
in ``fmpy.cross_check.validate_vendor_repo`` and read the position of a directory inside a
vendor repository (``fmus/<FMI version>/<type>/<platform>/<tool>/<tool version>/<Model>`` and
``results/<FMI version>/<type>/<platform>/<importer>/<version>/<exporter>/<version>/<Model>``).
So the tests build that structure in ``tmp_path``: ``write_crosscheck`` writes straight into
``fmus/2.0/cs/<platform>/slewgear/<version>/``, and an independent in-process run of the same
``slewgear.components`` component, driven by the ``_in.csv``, is written with
``fmpy.util.write_csv`` as the importer's ``<Model>_out.csv``, with a ``passed`` file, under
``results/2.0/cs/<platform>/FMPy/<fmpy version>/slewgear/<version>/<Model>``.
``validate_repo`` then runs ``validate_test_fmu`` (model description schema, FMI version and
type, ``read_ref_opt_file`` on the ``_ref.opt``, the ``_in.csv`` and ``_ref.csv`` read with their
variable names checked against the FMU, file sizes) and ``validate_cross_check_result`` (the
result against the reference with FMPy's epsilon band).
"""

import csv
import shutil

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.cross_check.validate_vendor_repo import (
    validate_cross_check_result,
    validate_repo,
    validate_test_fmu,
)
from fmpy.util import read_csv, read_ref_opt_file, write_csv

import slewgear
from orchestrator.fmu.crosscheck import EXPERIMENTS, main, write_crosscheck
from slewgear.components import COMPONENTS

MODELS = list(COMPONENTS)
TOOL = ("slewgear", slewgear.__version__)
IMPORTER = ("FMPy", fmpy.__version__)
# fmpy.cross_check.validate_result imports from the deprecated scipy.ndimage.filters namespace
_SCIPY_FILTERS = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")


def _fmu_root(repo):
    return repo.joinpath("fmus", "2.0", "cs", fmpy.platform, *TOOL)


def _result_dir(repo, model):
    return repo.joinpath("results", "2.0", "cs", fmpy.platform, *IMPORTER, *TOOL, model)


def _component_run(model, in_csv, opt):
    """Run the component in-process as a fixed-step importer would, from the _in.csv."""
    comp = COMPONENTS[model]()
    inputs = [p.name for p in comp.ports if p.causality == "input"]
    signals = read_csv(in_csv) if inputs else None  # no inputs: no _in.csv
    t_in = signals["time"] if inputs else None
    outputs = [p.name for p in comp.ports if p.causality == "output"]
    start, stop, step = opt["StartTime"], opt["StopTime"], opt["StepSize"]

    def apply(t):
        for name in inputs:
            comp.set(name, np.interp(t, t_in, signals[name]))

    apply(start)
    comp.initialize(start)
    times, rows = [start], [comp.outputs()]
    t = start
    for k in range(round((stop - start) / step)):
        apply(t)
        t_next = start + (k + 1) * step  # the communication points fmpy uses
        comp.step(t, t_next - t)
        t = t_next
        times.append(t)
        rows.append(comp.outputs())
    return np.array(times), {n: np.array([r[n] for r in rows]) for n in outputs}


@pytest.fixture(scope="module")
def vendor_repo(built_fmus, tmp_path_factory):
    """A vendor repository with every model's cross-check files and an in-process result."""
    repo = tmp_path_factory.mktemp("xc")
    written = {m: write_crosscheck(m, built_fmus[m], _fmu_root(repo)) for m in MODELS}
    for model in MODELS:
        d = _fmu_root(repo) / model
        t, data = _component_run(model, d / f"{model}_in.csv",
                                 read_ref_opt_file(d / f"{model}_ref.opt"))
        out = _result_dir(repo, model)
        out.mkdir(parents=True)
        result = np.empty(len(t), dtype=[("time", float)] + [(n, float) for n in data])
        result["time"] = t
        for name, values in data.items():
            result[name] = values
        write_csv(out / f"{model}_out.csv", result)  # as an FMPy importer writes it
        (out / "passed").touch()
    return repo, written


def test_every_model_has_an_experiment():
    assert list(EXPERIMENTS) == MODELS


@pytest.mark.parametrize("model", MODELS)
def test_files_are_written_for_every_model(vendor_repo, built_fmus, model):
    repo, written = vendor_repo
    d = _fmu_root(repo) / model
    has_inputs = any(p.causality == "input" for p in COMPONENTS[model].ports)
    names = [f"{model}.fmu", *([f"{model}_in.csv"] if has_inputs else []), f"{model}_ref.csv",
             f"{model}_ref.opt", "README.md"]
    assert written[model] == [d / n for n in names]
    assert all(p.is_file() for p in written[model])
    assert not list(d.glob("*.part"))  # atomic writes leave no temporaries
    assert (d / f"{model}.fmu").read_bytes() == built_fmus[model].read_bytes()


@pytest.mark.parametrize("model", MODELS)
def test_csv_files_follow_the_cross_check_rules(vendor_repo, model):
    repo, _ = vendor_repo
    d = _fmu_root(repo) / model
    md = read_model_description(str(d / f"{model}.fmu"))
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    exp = EXPERIMENTS[model]
    for suffix, names in (("_in.csv", inputs), ("_ref.csv", outputs)):
        path = d / f"{model}{suffix}"
        if not names:  # an FMU without inputs has no _in.csv (the rules make it optional)
            assert not path.exists()
            continue
        assert path.stat().st_size < 1e6
        lines = path.read_text().splitlines()
        # header: every name quoted, exactly the model description's names, time first
        assert lines[0] == ",".join(f'"{n}"' for n in ["time", *names])
        rows = list(csv.reader(lines[1:]))
        assert all(len(r) == len(names) + 1 and "" not in r for r in rows)  # no trailing sep
        assert all('"' not in line for line in lines[1:])  # numbers unquoted
        t = np.array([float(r[0]) for r in rows])
        assert np.all(np.diff(t) > 0)
        assert t[0] == exp.start and t[-1] == exp.stop  # StartTime and StopTime included
    ref = read_csv(d / f"{model}_ref.csv")
    assert len(ref) == round((exp.stop - exp.start) / exp.step) + 1
    for name in outputs:
        assert np.all(np.isfinite(ref[name])), name


@pytest.mark.parametrize("model", MODELS)
def test_opt_file_holds_the_experiment(vendor_repo, model):
    repo, _ = vendor_repo
    exp = EXPERIMENTS[model]
    opt = read_ref_opt_file(_fmu_root(repo) / model / f"{model}_ref.opt")
    assert opt == {"StartTime": exp.start, "StopTime": exp.stop, "StepSize": exp.step,
                   "RelTol": exp.rel_tol, "OutputIntervalLength": exp.step}


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_test_fmu_finds_no_problem(vendor_repo, model):
    repo, _ = vendor_repo
    assert validate_test_fmu(str(_fmu_root(repo) / model)) == []


@_SCIPY_FILTERS
def test_fmpy_validate_vendor_repo_finds_no_problem(vendor_repo):
    repo, _ = vendor_repo
    fmu_count, result_count, problems = validate_repo(str(repo))
    assert problems == []
    assert (fmu_count, result_count) == (len(MODELS), len(MODELS))


@_SCIPY_FILTERS
def test_fmpy_validators_are_not_vacuous(vendor_repo, tmp_path):
    """The same validators reject a wrong result, a wrong name and a broken .opt file."""
    src, _ = vendor_repo
    repo = tmp_path / "xc"
    shutil.copytree(src, repo)
    model = "FlexBeam"
    out = _result_dir(repo, model) / f"{model}_out.csv"
    lines = out.read_text().splitlines()
    header = lines[0].split(",")
    i = header.index('"theta"')
    bad = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[i] = repr(2 * float(cells[i]) + 1.0)
        bad.append(",".join(cells))
    out.write_text("\n".join(bad) + "\n")
    problems = validate_cross_check_result(str(out.parent))
    assert len(problems) == 1 and '"theta"' in problems[0]

    d = _fmu_root(repo) / model
    ref = d / f"{model}_ref.csv"
    ref.write_text(ref.read_text().replace('"theta"', '"phi"', 1))
    opt = d / f"{model}_ref.opt"
    opt.write_text(opt.read_text().replace("StopTime,1.0", "StopTime,0.0"))
    problems = validate_test_fmu(str(d))
    assert len(problems) == 2
    assert any("'phi' does not exist" in p for p in problems)
    assert any("StartTime must be < StopTime" in p for p in problems)


@pytest.mark.parametrize("model", MODELS)
def test_reference_agrees_with_an_in_process_component_run(vendor_repo, model):
    repo, _ = vendor_repo
    d = _fmu_root(repo) / model
    t, expected = _component_run(model, d / f"{model}_in.csv",
                                 read_ref_opt_file(d / f"{model}_ref.opt"))
    ref = read_csv(d / f"{model}_ref.csv")
    assert list(ref.dtype.names[1:]) == list(expected)  # every output, in FMU order
    np.testing.assert_allclose(ref["time"], t, rtol=0, atol=1e-12)
    for name, values in expected.items():
        scale = max(1.0, float(np.max(np.abs(values))))
        np.testing.assert_allclose(ref[name], values, rtol=1e-9, atol=1e-9 * scale,
                                   err_msg=name)
    # and the experiment is not trivial: every model's outputs move
    assert any(np.ptp(v) > 0 for v in expected.values())


def test_inputs_in_csv_are_the_experiment(vendor_repo):
    repo, _ = vendor_repo
    for model, exp in EXPERIMENTS.items():
        if not exp.inputs:
            continue
        sig = read_csv(_fmu_root(repo) / model / f"{model}_in.csv")
        assert tuple(sig["time"]) == exp.times
        for name, values in exp.inputs.items():
            assert tuple(sig[name]) == values, (model, name)


def test_write_crosscheck_rejects_a_wrong_fmu_or_model(built_fmus, tmp_path):
    with pytest.raises(ValueError, match="model identifier 'MotorGear'"):
        write_crosscheck("MotorGear", built_fmus["FlexBeam"], tmp_path)
    with pytest.raises(KeyError, match="no cross-check experiment"):
        write_crosscheck("Nope", built_fmus["FlexBeam"], tmp_path)
    assert not list(tmp_path.iterdir())


def test_main_writes_to_out_and_returns_0(built_fmus, tmp_path, capsys):
    fmu_dir = built_fmus["MotorGear"].parent
    out = _fmu_root(tmp_path)  # --out straight into a vendor repository's layout
    rc = main(["--out", str(out), "--fmu-dir", str(fmu_dir), "MotorGear", "Controller"])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["Controller", "MotorGear"]
    for model in ("MotorGear", "Controller"):
        assert validate_test_fmu(str(out / model)) == []
        assert (out / model / f"{model}_ref.csv").is_file()
    assert "MotorGear: wrote 5 files" in capsys.readouterr().out


def test_main_unknown_model_exits_2_with_a_clear_message(tmp_path, capsys):
    rc = main(["--out", str(tmp_path / "xc"), "MotorGear", "NoSuchModel"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "orchestrate crosscheck: error: unknown model(s) ['NoSuchModel']" in err
    assert all(m in err for m in MODELS)
    assert not (tmp_path / "xc").exists()  # nothing written, nothing built
