"""Co-simulation speed, measured side by side in one run (a benchmark, not a test).

1. single_beam_circular: monolithic reference vs co-simulation with the documented coupling
   (implicit + step doubling) vs explicit Gauss-Seidel at a step that reaches similar accuracy;
   wall time and worst signal error relative to its reference peak, over a horizon;
2. libcosim vs our master: the same FMUs, connections and algorithm (Jacobi, fixed step, the
   DC-motor drive so that Jacobi is stable at 1 ms);
3. FMI overhead: Gauss-Seidel through the FMUs vs the same loop on the components in-process.

    python benchmarks/cosim_speed.py [--horizon 1.0]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from orchestrator.cosim.comparison import compare, reference_for, worst
from orchestrator.cosim.master import Master
from orchestrator.scenario import load_scenario
from slewgear import seed_loop
from slewgear.reference import simulate

ROOT = Path(__file__).resolve().parents[1]


def scenario_variant(name, horizon, coupling=None, step=None, drive_params=None):
    raw = json.loads((ROOT / "scenarios" / f"{name}.json").read_text())
    raw["experiment"]["stop"] = horizon
    if step is not None:
        raw["experiment"]["step"] = step
    if coupling is not None:
        raw["coupling"] = coupling
    if drive_params is not None:
        raw["instances"]["drive"]["parameters"] = drive_params
    path = Path(tempfile.mkdtemp()) / f"{name}.json"
    path.write_text(json.dumps(raw))
    return load_scenario(path)


def timed_cosim(sc):
    t0 = time.perf_counter()
    res = Master(sc).run()
    wall = time.perf_counter() - t0
    ref = reference_for(sc)
    table = compare(res.t, res.data, ref.t, ref.data)
    name, err = worst(table)
    return wall, err, name, res


def libcosim_jacobi(sc):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    t0 = time.perf_counter()
    ex = CosimExecution.from_step_size(step_size=int(round(sc.coupling.step * 1e9)))
    index, vrs = {}, {}
    for name, inst in sc.instances.items():
        index[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(inst.fmu),
                                                         instance_name=name))
        vrs[name] = {v.name.decode(): v.reference for v in ex.slave_variables(index[name])}
        for pname, value in inst.parameters.items():
            if pname == "gear_law":
                ex.integer_initial_value(index[name], vrs[name][pname], int(value))
            else:
                ex.real_initial_value(index[name], vrs[name][pname], float(value))
    for c in sc.connections:
        ex.connect_real_variables(index[c.source], vrs[c.source][c.source_var],
                                  index[c.target], vrs[c.target][c.target_var])
    ex.step(step_count=sc.n_steps)
    return time.perf_counter() - t0


def component_gauss_seidel(H, horizon):
    sys.path.insert(0, str(ROOT))
    from tests.test_cosim_split import cosim

    t0 = time.perf_counter()
    cosim(H, horizon)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--horizon", type=float, default=1.0, help="simulated time [s]")
    args = p.parse_args(argv)
    T = args.horizon
    print(f"horizon {T} s, single_beam_circular (ideal drive) unless noted\n")

    t0 = time.perf_counter()
    simulate(seed_loop("single", "circular"), t_end=T)
    t_ref = time.perf_counter() - t0
    print(f"{'run':58s} {'wall [s]':>9s} {'x ref':>7s} {'worst error':>12s}")
    print(f"{'monolithic reference (Radau, rtol 1e-9)':58s} {t_ref:9.2f} {1.0:7.1f} {'-':>12s}")
    rows = [("co-sim, documented: implicit + step doubling 0.2 %, H 1 ms",
             scenario_variant("single_beam_circular", T)),
            ("co-sim, Gauss-Seidel (explicit), H 0.1 ms",
             scenario_variant("single_beam_circular", T, {"algorithm": "gauss-seidel"}, 1e-4)),
            ("co-sim, Gauss-Seidel (explicit), H 20 us",
             scenario_variant("single_beam_circular", T, {"algorithm": "gauss-seidel"}, 2e-5))]
    for label, sc in rows:
        wall, err, worst, _ = timed_cosim(sc)
        print(f"{label:58s} {wall:9.2f} {wall / t_ref:7.1f} {err:11.2%}  ({worst})", flush=True)

    print("\nsame FMUs and connections, Jacobi at 1 ms, DC-motor drive (Jacobi-stable):")
    sc = scenario_variant("single_beam_circular", T, {"algorithm": "jacobi"}, 1e-3,
                          {"gear_law": 0})
    t0 = time.perf_counter()
    Master(sc).run()
    ours = time.perf_counter() - t0
    theirs = libcosim_jacobi(sc)
    print(f"  our master {ours:.2f} s, libcosim {theirs:.2f} s, ours/libcosim = "
          f"{ours / theirs:.2f}")

    print("\nFMI overhead, Gauss-Seidel at 0.1 ms, ideal drive:")
    sc = scenario_variant("single_beam_circular", T, {"algorithm": "gauss-seidel"}, 1e-4)
    t0 = time.perf_counter()
    Master(sc).run()
    via_fmi = time.perf_counter() - t0
    direct = component_gauss_seidel(1e-4, T)
    n = sc.n_steps
    print(f"  through the FMUs {via_fmi / n * 1e6:.0f} us/step, components in-process "
          f"{direct / n * 1e6:.0f} us/step, ratio {via_fmi / direct:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
