"""Result files: ``results.csv`` (FMI cross-check CSV rules) and ``results.json`` (provenance).

CSV: first column ``time``, then one column per recorded ``instance.variable``, comma
separated, names quoted only where needed, full precision (``%.17g``). The JSON sidecar has
units, the scenario, SHA-256 of every FMU, tool versions, master settings, wall time, status
and the energy audit. Every file is written to a temporary name in the target directory and
renamed into place, so an interrupted run never leaves a file that looks complete; a run that
ends early is written with ``"status": "incomplete"``.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import sys
from pathlib import Path

import numpy as np

import slewgear

from ..files import atomic_write_text, json_default

__all__ = ["write_csv", "write_results", "read_csv", "versions"]


def write_csv(path: Path, t, data: dict) -> Path:
    """Write ``time`` and the columns of ``data`` (name -> array) as a cross-check CSV."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(data)
    w.writerow(["time", *names])
    cols = [np.asarray(t, dtype=float)] + [np.asarray(data[n], dtype=float) for n in names]
    for row in zip(*cols, strict=True):
        w.writerow([f"{v:.17g}" for v in row])
    return atomic_write_text(path, buf.getvalue())


def read_csv(path: Path) -> tuple[np.ndarray, dict]:
    """Read a file written by :func:`write_csv`: ``(time, {name: array})``."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return body[:, 0], {name: body[:, i] for i, name in enumerate(header) if i > 0}


def versions() -> dict:
    """Versions of the tools that produced a result."""
    import fmpy
    import scipy


    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "numpy": np.__version__, "scipy": scipy.__version__, "fmpy": fmpy.__version__,
           "slewgear": slewgear.__version__}
    try:
        import pythonfmu

        out["pythonfmu"] = pythonfmu.__version__
    except ImportError:  # pragma: no cover - pythonfmu is a dependency
        pass
    return out


def write_results(out_dir: Path, result, scenario, units: dict, fmu_hashes: dict,
                  extra: dict | None = None) -> dict[str, Path]:
    """Write ``results.csv`` and ``results.json`` for one run.

    Parameters
    ----------
    out_dir : Path
        Target directory (created).
    result : CoSimResult
        The run.
    scenario : Scenario
        What was run.
    units : dict
        ``"instance.variable" -> unit``.
    fmu_hashes : dict
        ``instance -> {"fmu": path, "sha256": hex}``.
    extra : dict, optional
        More sidecar entries (e.g. a comparison with the reference).

    Returns
    -------
    dict
        ``{"csv": path, "json": path}``.
    """
    out_dir = Path(out_dir)
    csv_path = write_csv(out_dir / "results.csv", result.t, result.data)
    c = scenario.coupling
    sidecar = {
        "status": result.status,
        "message": result.message,
        "scenario": {"name": scenario.name, "file": str(scenario.source),
                     "content": scenario.raw},
        "units": {"time": "s", **units},
        "fmus": fmu_hashes,
        "tools": versions(),
        "master": {"algorithm": c.algorithm, "step": c.step, "start": scenario.start,
                   "stop": scenario.stop, "init_sweeps": c.init_sweeps,
                   "implicit": {"method": c.method, "tolerance": c.tolerance,
                                "max_iterations": c.max_iterations,
                                "reuse_jacobian": c.reuse_jacobian}},
        "stats": result.stats,
        "energy_audit": result.energy,
        "implicit_trace": _trace_summary(result.trace),
    }
    if extra:
        sidecar.update(extra)
    json_path = atomic_write_text(out_dir / "results.json",
                                  json.dumps(sidecar, indent=2, default=json_default) + "\n")
    return {"csv": csv_path, "json": json_path}


def _trace_summary(trace: list) -> dict:
    if not trace:
        return {}
    its = np.array([r["iterations"] for r in trace])
    res = np.array([r["residual"] for r in trace])
    return {"steps": len(trace), "iterations_mean": float(its.mean()),
            "iterations_max": int(its.max()), "residual_max": float(res.max()),
            "jacobians": int(sum(r["jacobians"] for r in trace))}
