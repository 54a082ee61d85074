"""Knee designs as files: ``knees/<family>.json`` (a scenario) and its gears.

The scenario is the study file's, with the family's instances, connections and parameters and
the knee's FMU parameters (the LQR gains as computed for it) set on the instances, without
``study``, ``optimize`` and ``cases``, and with the coupling and step of the study's accurate
simulations (by default the model-exchange master): ``orchestrate run knees/<family>.json``
reproduces the knee as the report gives it, in seconds. Each drive's gear is written by the gear
export of ``orchestrate gear`` (:func:`orchestrator.export.gear.export_gear`), into
``knees/<family>_gear/`` (one drive) or ``knees/<family>_gear_<drive>/`` (several).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

from slewgear.gears import FREEFORM_LAW, MAX_KNOTS

from ..export.gear import LawSpec, build_law, export_gear, motor_gear_defaults
from ..files import atomic_write_text
from .section import family_raw

__all__ = ["knee_scenario", "knee_gear", "write_knee"]


def knee_scenario(spec, family, rec, out: Path, accurate: bool = True) -> dict:
    """The knee of ``family`` as scenario JSON (FMU names kept as in the study file).

    ``accurate=False`` keeps the scenario's own coupling and step (the search's master, which
    a robust search's draws run on) instead of the study's accurate ones. The description is
    the same either way: it is part of every draw's evaluation key.
    """
    raw = family_raw(spec.scenario.raw, family.spec, rec["parameters"])
    raw["name"] = f"{spec.scenario.raw.get('name', 'study')}_knee_{family.name}"
    terms = rec["terms"]
    raw["description"] = (f"Knee design of the {family.name} family of the study "
                          f"{spec.scenario.source.name} (evaluation {rec['key'][:12]}...): "
                          f"peak tip deflection {terms.get('tip_peak', float('nan')):.6g} m, "
                          f"settling time of the tip angle "
                          f"{terms.get('tip_settling_time', float('nan')):.6g} s, with the "
                          f"study's accurate coupling.")
    if accurate:
        raw["coupling"] = copy.deepcopy(spec.accurate["coupling"])
        if "step" in spec.accurate:
            raw["experiment"] = dict(raw["experiment"], step=spec.accurate["step"])
    raw["output_dir"] = str(out / f"{family.name}_run")
    for inst in raw["instances"].values():  # file FMUs: absolute, the knee lives elsewhere
        fmu = inst.get("fmu", "")
        if fmu.endswith(".fmu") and not Path(fmu).is_absolute():
            inst["fmu"] = str((spec.scenario.source.parent / fmu).resolve())
    return raw


def _drive_values(raw: dict, drive: str) -> dict:
    values = motor_gear_defaults()
    values.update({"n_knots": 4, **{f"knot[{k}]": 1.0 for k in range(1, MAX_KNOTS + 1)}})
    values.update(raw["instances"][drive].get("parameters", {}))
    return values


def knee_gear(raw: dict, drive: str) -> LawSpec:
    """The gear law of the knee's MotorGear instance ``drive``, ready for the gear export."""
    v = _drive_values(raw, drive)
    knots = None
    if int(v["gear_law"]) == FREEFORM_LAW:
        knots = [float(v[f"knot[{k}]"]) for k in range(1, int(v["n_knots"]) + 1)]
    spec = build_law(**{k: v[k] for k in motor_gear_defaults()}, knots=knots)
    spec.source = {"input": "study knee", "instance": drive}
    return spec


def write_knee(spec, family, rec, out: Path) -> dict:
    """Write ``out/<family>.json`` and ``out/<family>_gear/``; returns what was written.

    One gear directory per drive: ``<family>_gear/`` for a single drive, else
    ``<family>_gear_<drive>/`` for each (the two-beam structure's two joints).

    Returns
    -------
    dict
        ``scenario`` (path), ``gear`` (the first drive's directory, or None),
        ``gears`` (drive -> directory), ``convexity_margin`` (the smallest over every
        drive's two pitch curves; None without a drive), ``warnings``.
    """
    out.mkdir(parents=True, exist_ok=True)
    raw = knee_scenario(spec, family, rec, out)
    path = out / f"{family.name}.json"
    atomic_write_text(path, json.dumps(raw, indent=2) + "\n")
    drives = (spec.scenario.reference or {}).get("drives", [])
    gears, margins, warnings = {}, [], []
    for drive in drives:
        name = f"{family.name}_gear" if len(drives) == 1 else f"{family.name}_gear_{drive}"
        gear = export_gear(knee_gear(raw, drive), out / name)
        gears[drive] = gear.out
        margins.append(float(gear.report["margin"]))
        warnings += [f"{drive}: {w}" if len(drives) > 1 else w for w in gear.warnings]
    return {"scenario": path, "gear": next(iter(gears.values()), None), "gears": gears,
            "convexity_margin": min(margins, default=None), "warnings": warnings}
