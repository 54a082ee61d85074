"""SSP export: libcosim runs the package and matches ``orchestrate run``; run accepts .ssp."""

import json
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from orchestrator.results import read_csv
from orchestrator.ssp import NS

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def jacobi_scenario(tmp_path, built_fmus, monkeypatch):
    """single_beam_general with the DC-motor drive and Jacobi at 1 ms (libcosim's algorithm)."""
    import orchestrator.build

    monkeypatch.setattr(orchestrator.build, "ensure_built",
                        lambda model, out_dir=None: built_fmus[model])
    raw = json.loads((ROOT / "scenarios" / "single_beam_general.json").read_text())
    raw["experiment"].update(stop=0.3, step=1e-3)
    raw["coupling"] = {"algorithm": "jacobi"}
    raw["instances"]["drive"]["parameters"] = {"gear_law": 1}
    raw["output_dir"] = str(tmp_path / "json_run")
    path = tmp_path / "jacobi.json"
    path.write_text(json.dumps(raw))
    return path


def test_export_writes_a_well_formed_ssd_with_the_fmus(tmp_path, jacobi_scenario):
    ssp = tmp_path / "system.ssp"
    assert main(["export-ssp", str(jacobi_scenario), str(ssp)]) == 0
    with zipfile.ZipFile(ssp) as z:
        names = z.namelist()
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    assert sum(n.startswith("resources/") and n.endswith(".fmu") for n in names) == 3
    comps = root.findall(f".//{{{NS['ssd']}}}Component")
    assert {c.get("name") for c in comps} == {"beam", "controller", "drive"}
    assert len(root.findall(f".//{{{NS['ssd']}}}Connection")) == 13
    assert root.find(f".//{{{NS['ssv']}}}Parameter[@name='gear_law']") is not None
    exp = root.find(f"{{{NS['ssd']}}}DefaultExperiment")
    assert float(exp.get("stopTime")) == pytest.approx(0.3)


def test_libcosim_runs_the_ssp_and_matches_orchestrate_run(tmp_path, jacobi_scenario):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    ssp = tmp_path / "system.ssp"
    assert main(["export-ssp", str(jacobi_scenario), str(ssp)]) == 0
    out = tmp_path / "ssp_run"
    assert main(["run", str(ssp), "--out", str(out), "--no-plot"]) == 0
    t, ours = read_csv(out / "results.csv")
    _, from_json = (main(["run", str(jacobi_scenario), "--no-plot"]),
                    read_csv(tmp_path / "json_run" / "results.csv")[1])
    for name, values in ours.items():  # .ssp and .json give the same run
        np.testing.assert_array_equal(values, from_json[name])

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(ssp))
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    vrs = {n: {v.name.decode(): v.reference for v in ex.slave_variables(i)}
           for n, i in index.items()}
    last = CosimObserver.create_last_value()
    ex.add_observer(last)
    worst = 0.0
    for k in range(1, t.size):
        assert ex.step(step_count=1)
        for ref in ("beam.theta", "beam.q[1]", "beam.theta_dot", "drive.tau", "controller.E"):
            inst, var = ref.split(".", 1)
            theirs = last.last_real_values(index[inst], [vrs[inst][var]])[0]
            worst = max(worst, abs(theirs - ours[ref][k]) / np.max(np.abs(ours[ref])))
    assert worst <= 1e-9


def test_run_refuses_a_file_that_is_not_an_ssp(tmp_path, capsys):
    bad = tmp_path / "nothing.ssp"
    bad.write_text("not a zip")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "nothing.ssp" in err and "SSP" in err and "Traceback" not in err
