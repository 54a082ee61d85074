"""``orchestrate gear``: export the pitch curves of a gear law for manufacture and review.

The gear law comes from a scenario's MotorGear instance (the file read and validated by
:func:`orchestrator.scenario.load_scenario`, as ``orchestrate run`` reads it), from the
hyperbolic parameters on the command line, or from a table of points (a general law,
cubic-spline interpolated by :class:`slewgear.gears.TabulatedGear`). The geometry is
entirely slewgear's: :func:`slewgear.gears.pitch_curves` gives the points,
:func:`slewgear.gears.convexity` the verdict and :func:`slewgear.figures.plot_gear` the figure.
This module only writes them out:

``pitch_curves.csv``
    Both curves point by point, with units in the header row, full precision (``%.17g``).
``driver.svg``, ``driven.svg``
    The closed outline (centre, pitch curve, back to the centre) of each curve in mm.
``driver.dxf``, ``driven.dxf``
    DXF R2010 drawings in metres: the curve as an LWPOLYLINE, the two radial edges as LINEs
    and the centre as a POINT.
``fig3_gear.png``
    The seed's Fig 3 analogue.
``report.md``, ``report.json``
    Convexity of each curve, minimum radius of curvature, band wrap lengths, input-angle and
    ratio ranges, the law and its parameters.

Every file is first written to a temporary file in the output directory and then moved into
place with :func:`os.replace`; the files are only written once the law has been accepted, so
an impossible law (or a non-convex one under ``--strict``) leaves nothing behind.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from slewgear.components import MotorGearComponent
from slewgear.figures import law_label, plot_gear
from slewgear.gears import (
    DEFAULT_CENTRE_DISTANCE,
    DEFAULT_MIN_RATIO,
    FREEFORM_LAW,
    GEAR_LAWS,
    SLEW_RANGE,
    ConvexityReport,
    CurveConvexity,
    GearLaw,
    TabulatedGear,
    convexity,
    gear_from_parameters,
    pitch_curves,
    wrap_length,
)
from slewgear.params import ParameterError

from ..errors import GearInputError, NonConvexGearError, ScenarioError
from ..files import stage_file
from ..scenario import load_scenario
from ..scenario.checks import absolute_path, path_length_problem

__all__ = [
    "CSV_COLUMNS",
    "CURVES",
    "DEFAULT_OUT",
    "DEFAULT_SAMPLES",
    "MAX_SAMPLES",
    "CONVEXITY_SAMPLES",
    "FILES",
    "GearExport",
    "LawSpec",
    "motor_gear_defaults",
    "build_law",
    "law_from_scenario",
    "read_points",
    "law_from_points",
    "gear_report",
    "convexity_warnings",
    "report_markdown",
    "pitch_curves_csv",
    "outline_svg",
    "outline_dxf",
    "export_gear",
    "main",
]

DEFAULT_OUT = Path("out/gear")
"""Default output directory (relative to the working directory)."""

DEFAULT_SAMPLES = 721
"""Default number of exported points per curve (every 1/8 degree of a 90 degree slew)."""

MAX_SAMPLES = 100_000
"""Most exported points per curve (every 0.0009 degree of a 90 degree slew): more would only
fill memory (the convexity check and the report sample at least as finely)."""

CONVEXITY_SAMPLES = 4001
"""Smallest number of driven angles on which convexity is judged (as in :func:`plot_gear`)."""

CSV_COLUMNS = ("theta2 [rad]", "theta1 [rad]", "r1 [m]", "x1 [m]", "y1 [m]",
               "r2 [m]", "x2 [m]", "y2 [m]")
"""Header row of ``pitch_curves.csv``."""

FILES = ("pitch_curves.csv", "driver.svg", "driven.svg", "driver.dxf", "driven.dxf",
         "fig3_gear.png", "report.md", "report.json")
"""The files written into the output directory, in writing order."""

CURVES = {
    "driver": {"label": "r1(theta1)", "angle": "theta1", "r": "r1", "x": "x1",
               "y": "y1", "cylinder": "driving (input) cylinder"},
    "driven": {"label": "r2(theta2)", "angle": "theta2", "r": "r2", "x": "x2",
               "y": "y2", "cylinder": "driven (output, beam root) cylinder"},
}
"""Per curve: label, own rotation angle and the keys of :func:`pitch_curves` it uses."""

_FORMULAS = {
    "circular": "N_g = 1",
    "hyperbolic": "N_g = c2/(c1 + theta2)",
    "tabulated": "N_g(theta2) = cubic spline (not-a-knot) through the given points",
    "freeform": "log N_g(theta2) = monotone cubic (PCHIP) through knot[1..n] at equally spaced "
                "theta2 on [0, theta_max]",
}
_UNITS = {"c1": "rad", "c2": "rad", "C": "m", "min_ratio": "1", "theta_max": "rad",
          "gear_law": "1"}
_PROG = "orchestrate gear"


@dataclass
class LawSpec:
    """A gear law with a description of where it came from.

    Attributes
    ----------
    law : GearLaw
        The validated law.
    kind : {"circular", "hyperbolic", "tabulated", "freeform"}
        Which law.
    parameters : dict
        The law's parameters by name (SI units, see ``_UNITS``).
    source : dict
        Where the parameters came from (``{"input": "scenario", "file": ..., ...}``).
    """

    law: GearLaw
    kind: str
    parameters: dict
    source: dict = field(default_factory=dict)


@dataclass
class GearExport:
    """Result of :func:`export_gear`.

    Attributes
    ----------
    out : Path
        Output directory.
    paths : dict of Path
        File name -> path written.
    report : dict
        The content of ``report.json``.
    warnings : list of str
        One WARNING line per non-convex curve (empty when both are convex).
    """

    out: Path
    paths: dict
    report: dict
    warnings: list


# ---------------------------------------------------------------------------------------------
# Laws


def motor_gear_defaults() -> dict:
    """Start values of the MotorGear gear parameters (``slewgear.components``).

    Returns
    -------
    dict
        ``gear_law``, ``c1``, ``c2``, ``C``, ``min_ratio``, ``theta_max``.
    """
    starts = {p.name: p.start for p in MotorGearComponent.ports}
    return {k: starts[k] for k in ("gear_law", "c1", "c2", "C", "min_ratio", "theta_max")}


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(name, f"a finite number [{_UNITS.get(name, '1')}]", value)
    return float(value)


def build_law(gear_law: int = 1, c1: float = 0.153083, c2: float = 1.81478,
              C: float = DEFAULT_CENTRE_DISTANCE, min_ratio: float = DEFAULT_MIN_RATIO,
              theta_max: float = SLEW_RANGE, knots=None) -> LawSpec:
    """Build and validate a MotorGear-style law (0 circular 1:1, 1 hyperbolic, 2 free-form).

    Parameters
    ----------
    gear_law : {0, 1, 2}
        0 for the circular 1:1 pair, 1 for the hyperbolic ``c2/(c1 + theta2)``, 2 for the
        free-form law through ``knots``.
    c1, c2 : float
        Hyperbolic offset and scale [rad] (ignored by the circular law).
    C : float
        Centre distance [m].
    min_ratio : float
        Smallest admissible ratio over the slew range [1].
    theta_max : float
        End of the slew range [rad].
    knots : sequence of float, optional
        The free-form law's ratios at equally spaced knots (``knot[1..n_knots]``).

    Returns
    -------
    LawSpec
        The law, ``kind`` and its parameters.

    Raises
    ------
    ParameterError
        Naming the parameter when the law is impossible.
    """
    if isinstance(gear_law, bool) or gear_law not in (*GEAR_LAWS, FREEFORM_LAW):
        raise ParameterError("gear_law", "0 (circular), 1 (hyperbolic) or 2 (free-form)",
                             gear_law)
    C = _number("C", C)
    min_ratio = _number("min_ratio", min_ratio)
    theta_max = _number("theta_max", theta_max)
    common = {"C": C, "min_ratio": min_ratio, "theta_max": theta_max}
    if int(gear_law) == FREEFORM_LAW:
        if knots is None:
            raise ParameterError("knot", "the free-form law's ratios knot[1..n_knots]", None)
        knots = [_number(f"knot[{k}]", x) for k, x in enumerate(knots, start=1)]
        return LawSpec(gear_from_parameters(FREEFORM_LAW, C=C, theta_max=theta_max,
                                            min_ratio=min_ratio, knots=knots), "freeform",
                       {"gear_law": FREEFORM_LAW, "knots": knots, **common})
    if int(gear_law) == 0:
        return LawSpec(gear_from_parameters(0, C=C, theta_max=theta_max, min_ratio=min_ratio),
                       "circular", {"gear_law": 0, **common})
    c1, c2 = _number("c1", c1), _number("c2", c2)
    return LawSpec(gear_from_parameters(1, c1, c2, C, theta_max, min_ratio), "hyperbolic",
                   {"gear_law": 1, "c1": c1, "c2": c2, **common})


def law_from_scenario(path, instance: str | None = None,
                      resolve_fmu: Callable[[str], Path] | None = None) -> LawSpec:
    """The gear law of a MotorGear instance of a scenario JSON file.

    The file is read and validated exactly as ``orchestrate run`` reads it
    (:func:`orchestrator.scenario.load_scenario`: duplicate keys, NaN, the schema, every
    parameter against the FMU's description and the gear itself). The parameters
    ``gear_law``, ``c1``, ``c2``, ``C``, ``min_ratio`` and ``theta_max`` are then taken from the
    instance's validated parameters; absent ones take the MotorGear defaults.

    Parameters
    ----------
    path : str or Path
        Scenario JSON file.
    instance : str, optional
        Instance name; may be omitted when the scenario has exactly one MotorGear instance.
    resolve_fmu : callable, optional
        As in :func:`orchestrator.scenario.load_scenario` (default: build the FMUs if stale).

    Returns
    -------
    LawSpec
        The law, with ``source`` naming the file and instance.

    Raises
    ------
    ScenarioError
        If the scenario has problems (every one of them, at its JSON path).
    GearInputError
        If it has no such MotorGear instance.
    ParameterError
        If the instance's gear law is impossible.
    """
    path = Path(path)
    scenario = load_scenario(path, resolve_fmu)
    instances = scenario.instances
    gears = [name for name, inst in instances.items() if _is_motor_gear(inst)]
    if instance is None:
        if len(gears) != 1:
            raise GearInputError(f"{path}: --instance: expected one of {gears} (the scenario "
                                 f"has {len(gears)} MotorGear instances)")
        instance = gears[0]
    if instance not in instances:
        raise GearInputError(f"{path}: --instance: no instance {instance!r}; MotorGear "
                             f"instances are {gears}")
    if instance not in gears:
        inst = instances[instance]
        raise GearInputError(f"{path}: --instance: {instance!r} is a "
                             f"{inst.builtin or inst.fmu.name!r} instance, not a MotorGear; "
                             f"MotorGear instances are {gears}")
    given = instances[instance].parameters
    values = motor_gear_defaults()
    taken = {k: given[k] for k in values if k in given}
    values.update(taken)
    knots = None
    if int(values["gear_law"]) == FREEFORM_LAW:
        starts = {p.name: p.start for p in MotorGearComponent.ports}
        n = int(given.get("n_knots", starts["n_knots"]))
        names = [f"knot[{k}]" for k in range(1, n + 1)]
        knots = [given.get(name, starts[name]) for name in names]
        taken.update({name: given[name] for name in ["n_knots", *names] if name in given})
    spec = build_law(**values, knots=knots)
    spec.source = {"input": "scenario", "file": str(path), "instance": instance,
                   "from_scenario": sorted(taken),
                   "defaults": sorted(set(values) - set(taken))}
    return spec


def _is_motor_gear(inst) -> bool:
    return inst.builtin == "MotorGear" or (inst.builtin is None and inst.fmu.stem == "MotorGear")


def read_points(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a table ``theta2 [rad], ratio [1]`` (CSV; an optional header row, ``#`` comments).

    Columns may be separated by commas, semicolons or white space.

    Parameters
    ----------
    path : str or Path
        The table.

    Returns
    -------
    theta2, ratio : ndarray
        The two columns.

    Raises
    ------
    GearInputError
        If the file cannot be read or a row is not two numbers.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise GearInputError(f"{path}: cannot read the points ({exc.strerror or exc})") from exc
    rows, first = [], True
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = [c for c in re.split(r"[,;\s]+", stripped) if c]
        try:
            if len(cells) != 2:
                raise ValueError
            row = (float(cells[0]), float(cells[1]))
        except ValueError:
            if first:  # a header row
                first = False
                continue
            raise GearInputError(f"{path}:{lineno}: expected two numbers 'theta2 [rad], ratio' "
                                 f"but found {_short(stripped)!r}") from None
        first = False
        if not all(map(math.isfinite, row)):
            raise GearInputError(f"{path}:{lineno}: expected two finite numbers 'theta2 [rad], "
                                 f"ratio' but found {_short(stripped)!r}")
        rows.append(row)
    if not rows:
        raise GearInputError(f"{path}: no points (expected rows 'theta2 [rad], ratio')")
    table = np.array(rows, dtype=float)
    return table[:, 0], table[:, 1]


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[:limit - 3] + "..."


def law_from_points(path, centre_distance: float = DEFAULT_CENTRE_DISTANCE,
                    min_ratio: float = DEFAULT_MIN_RATIO) -> LawSpec:
    """A general law (:class:`TabulatedGear`) from a table of points (see :func:`read_points`).

    Parameters
    ----------
    path : str or Path
        The table; the slew range ends at its last ``theta2``.
    centre_distance : float
        Centre distance C [m].
    min_ratio : float
        Smallest admissible ratio [1].

    Returns
    -------
    LawSpec
        The law.

    Raises
    ------
    GearInputError, ParameterError
        For an unreadable table or an impossible law.
    """
    theta2, ratio = read_points(path)
    C = _number("C", centre_distance)
    min_ratio = _number("min_ratio", min_ratio)
    law = TabulatedGear(theta2, ratio, C, min_ratio)
    return LawSpec(law, "tabulated",
                   {"C": C, "min_ratio": min_ratio, "theta_max": law.theta_max,
                    "points": int(theta2.size), "theta2": theta2.tolist(),
                    "ratio": ratio.tolist()},
                   {"input": "points", "file": str(path)})


# ---------------------------------------------------------------------------------------------
# Measurements


def _nonfinite(tree, where=""):
    """The first key (``r1``, ``ratio.max``) of ``tree`` holding a non-finite number, or ""."""
    if isinstance(tree, dict):
        for key, value in tree.items():
            found = _nonfinite(value, f"{where}.{key}" if where else str(key))
            if found:
                return found
        return ""
    if isinstance(tree, (list, tuple)):
        return next((f for f in (_nonfinite(v, where) for v in tree) if f), "")
    if isinstance(tree, float | np.ndarray | np.floating) and not np.all(np.isfinite(tree)):
        return where or "a value"
    return ""


def _check_finite(spec: LawSpec, tree) -> None:
    """Raise ParameterError if the computed geometry overflowed (e.g. ``--c1 1e308``)."""
    bad = _nonfinite(tree)
    if not bad:
        return
    scalars = {k: v for k, v in spec.parameters.items() if isinstance(v, int | float)
               and not isinstance(v, bool) and k != "gear_law" and k != "points"}
    huge = {k: v for k, v in scalars.items() if abs(v) >= 1e10} or scalars
    raise ParameterError(", ".join(huge), f"values whose pitch curves are finite numbers ({bad} "
                                          f"is not)", tuple(huge.values()))


def _theta2_at_theta1(law: GearLaw, theta1, grid: int = CONVEXITY_SAMPLES):
    th2 = np.linspace(0.0, law.theta_max, grid)
    th1 = np.asarray(law.input_angle(th2), dtype=float)
    return np.interp(theta1, th1, th2)


def _finite(value):
    return float(value) if math.isfinite(value) else None


def _curve_entry(name: str, law: GearLaw, cc: CurveConvexity, curves: dict) -> dict:
    meta = CURVES[name]
    entry = {
        "curve": meta["label"],
        "cylinder": meta["cylinder"],
        "angle": meta["angle"],
        "convex": bool(cc.convex),
        "margin": float(cc.margin),
        "margin_angle": float(cc.margin_angle),
        "min_radius_of_curvature": _finite(cc.min_radius_of_curvature),
        "concave_intervals": [[float(a), float(b)] for a, b in cc.concave_intervals],
        "radius_min": float(np.min(curves[meta["r"]])),
        "radius_max": float(np.max(curves[meta["r"]])),
        "wrap_length": wrap_length(curves[meta["x"]], curves[meta["y"]]),
    }
    if name == "driver":
        entry["margin_theta2"] = float(_theta2_at_theta1(law, cc.margin_angle))
        entry["concave_intervals_theta2"] = [
            [float(v) for v in _theta2_at_theta1(law, np.array(iv))]
            for iv in entry["concave_intervals"]]
    else:
        entry["margin_theta2"] = entry["margin_angle"]
        entry["concave_intervals_theta2"] = [list(iv) for iv in entry["concave_intervals"]]
    return entry


def convexity_warnings(report: dict) -> list[str]:
    """One ``WARNING:`` line per non-convex curve: which curve, where and the margin.

    Parameters
    ----------
    report : dict
        As returned by :func:`gear_report`.

    Returns
    -------
    list of str
        Empty when both curves are convex.
    """
    lines = []
    for name in CURVES:
        c = report["convexity"][name]
        if c["convex"]:
            continue
        ang = c["angle"]
        where = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in c["concave_intervals"])
        text = f"WARNING: {name} pitch curve {c['curve']} is NOT convex on {ang} in {where} rad"
        if ang != "theta2":
            text += " (theta2 in " + ", ".join(
                f"[{a:.6g}, {b:.6g}]" for a, b in c["concave_intervals_theta2"]) + " rad)"
        text += (f"; margin {c['margin']:.6g} (must be > 0) at {ang} = "
                 f"{c['margin_angle']:.6g} rad")
        lines.append(text)
    return lines


def gear_report(spec: LawSpec, samples: int = DEFAULT_SAMPLES, curves: dict | None = None,
                convexity_report: ConvexityReport | None = None) -> dict:
    """Everything ``report.json`` says about a gear (JSON-ready, SI units).

    Parameters
    ----------
    spec : LawSpec
        The law.
    samples : int
        Number of exported points per curve.
    curves : dict, optional
        ``pitch_curves(spec.law, samples)`` if already computed.
    convexity_report : ConvexityReport, optional
        ``convexity(spec.law, max(samples, CONVEXITY_SAMPLES))`` if already computed.

    Returns
    -------
    dict
        ``law``, ``samples``, ``convex``, ``margin``, ``convexity`` (per curve: verdict, margin
        and where, concave intervals in the curve's own angle and in theta2, minimum radius of
        curvature, radius range, wrap length), ``wrap_length``, ``input_angle``, ``ratio``,
        ``slew_range``, ``units``, ``warnings``, ``notes``, ``files``.
    """
    law = spec.law
    curves = pitch_curves(law, samples) if curves is None else curves
    n_conv = max(int(samples), CONVEXITY_SAMPLES)
    rep = convexity(law, n_conv) if convexity_report is None else convexity_report
    grid = np.union1d(np.linspace(0.0, law.theta_max, n_conv), curves["theta2"])
    ratio = np.broadcast_to(np.asarray(law.ratio(grid), dtype=float), grid.shape)
    th1_end = float(np.asarray(law.input_angle(law.theta_max)))
    th1_0 = float(np.asarray(law.input_angle(0.0)))
    per_curve = {name: _curve_entry(name, law, getattr(rep, name), curves) for name in CURVES}
    report = {
        "law": {"kind": spec.kind, "formula": _FORMULAS[spec.kind], "repr": repr(law),
                "parameters": spec.parameters,
                "units": {k: _UNITS[k] for k in spec.parameters if k in _UNITS},
                "source": spec.source},
        "samples": int(samples),
        "convex": bool(rep.convex),
        "margin": float(rep.margin),
        "convexity": {"samples": n_conv,
                      "criterion": "r**2 + 2 r'**2 - r r'' > 0 along each curve, ' = d/d(own "
                                   "angle); margin = that over r**2 + r'**2 (1 for a circle)",
                      **per_curve},
        "wrap_length": {"driver": per_curve["driver"]["wrap_length"],
                        "driven": per_curve["driven"]["wrap_length"],
                        "method": "chords between the exported points, each replaced by the "
                                  "arc of the circle through neighbouring points (exact for a "
                                  "circle)"},
        "input_angle": {"theta1_at_0": th1_0, "theta1_at_theta_max": th1_end,
                        "range": th1_end - th1_0},
        "slew_range": {"theta2_at_0": 0.0, "theta_max": float(law.theta_max),
                       "range": float(law.theta_max)},
        "ratio": {"min": float(np.min(ratio)), "max": float(np.max(ratio)),
                  "at_0": float(np.asarray(law.ratio(0.0))),
                  "at_theta_max": float(np.asarray(law.ratio(law.theta_max)))},
        "units": {"angles": "rad", "lengths": "m", "ratio": "1 (theta2_dot/theta1_dot)",
                  "margin": "1", "svg": "mm", "dxf": "m"},
        "notes": ["Each curve is r(phi) against its own cylinder's rotation angle phi, x axis "
                  "towards the other cylinder at phi = 0; the cylinders turn in opposite "
                  "senses, so as manufactured one profile is the mirror image (convexity, "
                  "radii and lengths are unaffected)."],
        "files": list(FILES),
    }
    if th1_end - th1_0 > 2 * math.pi:
        report["notes"].append("The driver turns more than one revolution over the slew "
                               "range: its outline overlaps itself.")
    report["warnings"] = convexity_warnings(report)
    return report


# ---------------------------------------------------------------------------------------------
# Renderings


def pitch_curves_csv(curves: dict) -> str:
    """``pitch_curves.csv``: a header row with units, then one row per point (``%.17g``)."""
    keys = [c.split(" ")[0] for c in CSV_COLUMNS]
    table = np.column_stack([np.broadcast_to(curves[k], curves["theta2"].shape) for k in keys])
    lines = [",".join(CSV_COLUMNS)]
    lines += [",".join(f"{v:.17g}" for v in row) for row in table]
    return "\n".join(lines) + "\n"


def _title(name: str, report: dict) -> str:
    c = report["convexity"][name]
    verdict = "convex" if c["convex"] else "NOT convex"
    return (f"{name} pitch curve {c['curve']} of the {c['cylinder']}, {report['law']['repr']}: "
            f"{verdict}, margin {c['margin']:.4g}")


def outline_svg(x, y, title: str) -> str:
    """The closed outline centre -> curve -> centre as an SVG document, in mm.

    Parameters
    ----------
    x, y : array_like
        Curve points [m], in the cylinder's frame (centre at the origin).
    title : str
        Document title (also drawn as text).

    Returns
    -------
    str
        SVG 1.1 with 1 user unit = 1 mm and y pointing up (SVG y = -y).
    """
    xs = np.asarray(x, dtype=float) * 1e3
    ys = -np.asarray(y, dtype=float) * 1e3 + 0.0  # no "-0.000000"
    lo_x, hi_x = min(0.0, xs.min()), max(0.0, xs.max())
    lo_y, hi_y = min(0.0, ys.min()), max(0.0, ys.max())
    size = max(hi_x - lo_x, hi_y - lo_y, 1e-3)
    pad = 0.08 * size
    font = 0.035 * size
    vx, vy = lo_x - pad, lo_y - pad - 2.5 * font
    vw, vh = hi_x - lo_x + 2 * pad, hi_y - lo_y + 2 * pad + 2.5 * font
    stroke = 0.004 * size
    mark = 0.03 * size
    d = "M 0 0 " + " ".join(f"L {a:.6f} {b:.6f}" for a, b in zip(xs, ys, strict=True)) + " Z"
    t = escape(title)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{vw:.6f}mm" '
        f'height="{vh:.6f}mm" viewBox="{vx:.6f} {vy:.6f} {vw:.6f} {vh:.6f}">\n'
        f"  <title>{t}</title>\n"
        "  <desc>Pitch curve outline (centre, curve over the slew range, back to the centre) "
        "in mm; the centre is the origin, y up.</desc>\n"
        f'  <path id="pitch-curve" d="{d}" fill="none" stroke="black" '
        f'stroke-width="{stroke:.6f}" stroke-linejoin="round"/>\n'
        f'  <g id="centre" stroke="red" stroke-width="{stroke:.6f}">\n'
        f'    <line x1="{-mark:.6f}" y1="0" x2="{mark:.6f}" y2="0"/>\n'
        f'    <line x1="0" y1="{-mark:.6f}" x2="0" y2="{mark:.6f}"/>\n'
        f'    <circle cx="0" cy="0" r="{0.3 * mark:.6f}" fill="none"/>\n'
        "  </g>\n"
        f'  <text x="{vx + 0.5 * pad:.6f}" y="{vy + 1.5 * font:.6f}" font-family="sans-serif" '
        f'font-size="{font:.6f}">{t}</text>\n'
        "</svg>\n"
    )


def outline_dxf(x, y, title: str):
    """A DXF R2010 drawing of one pitch curve, in metres.

    Layers: ``PITCH_CURVE`` (LWPOLYLINE through the points), ``OUTLINE`` (LINEs from the
    centre to the two ends, closing the outline), ``CENTRE`` (POINT at the origin).

    Parameters
    ----------
    x, y : array_like
        Curve points [m].
    title : str
        Drawn as a TEXT on layer ``TITLE`` above the curve.

    Returns
    -------
    ezdxf.document.Drawing
        The document (not yet saved).
    """
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010")
    doc.units = units.M
    doc.header["$MEASUREMENT"] = 1  # metric
    for name, color in (("PITCH_CURVE", 7), ("OUTLINE", 8), ("CENTRE", 1), ("TITLE", 3)):
        doc.layers.add(name, color=color)
    msp = doc.modelspace()
    pts = [(float(a), float(b)) for a, b in zip(x, y, strict=True)]
    msp.add_lwpolyline(pts, format="xy", dxfattribs={"layer": "PITCH_CURVE"})
    msp.add_line((0.0, 0.0), pts[0], dxfattribs={"layer": "OUTLINE"})
    msp.add_line(pts[-1], (0.0, 0.0), dxfattribs={"layer": "OUTLINE"})
    msp.add_point((0.0, 0.0), dxfattribs={"layer": "CENTRE"})
    size = max(max(abs(a), abs(b)) for a, b in pts) or 1.0
    msp.add_text(title, height=0.02 * size,
                 dxfattribs={"layer": "TITLE", "insert": (-size, 1.1 * size)})
    return doc


def _fmt(v, digits: int = 6) -> str:
    return "inf" if v is None else f"{v:.{digits}g}"


def report_markdown(report: dict) -> str:
    """``report.md``: the content of :func:`gear_report` for people."""
    law = report["law"]
    lines = ["# Gear export", ""]
    for w in report["warnings"]:
        lines += [f"> **{w}**", ">"]
    if report["warnings"]:
        lines += ["> The non-convex curve cannot be band-wrapped as designed: choose another "
                  "law or parameters.", ""]
    lines += ["## Law", "", f"- law: **{law['kind']}**, `{law['formula']}`",
              f"- `{law['repr']}`"]
    src = law["source"]
    if src:
        lines.append("- source: " + ", ".join(f"{k} `{v}`" for k, v in src.items()
                                               if v not in ([], None)))
    lines += ["", "| parameter | value | unit |", "|---|---|---|"]
    for k, v in law["parameters"].items():
        if k in ("theta2", "ratio"):
            continue
        lines.append(f"| {k} | {v!r} | {law['units'].get(k, '')} |")
    r, ia, sr = report["ratio"], report["input_angle"], report["slew_range"]
    lines += [
        "", "## Ranges", "",
        "| quantity | at theta2 = 0 | at theta2 = theta_max | min | max | unit |",
        "|---|---|---|---|---|---|",
        f"| driven angle theta2 | 0 | {sr['theta_max']:.9g} | | | rad |",
        f"| input angle theta1 | {ia['theta1_at_0']:.9g} | {ia['theta1_at_theta_max']:.9g} "
        f"| | | rad |",
        f"| gear ratio N_g | {r['at_0']:.9g} | {r['at_theta_max']:.9g} | {r['min']:.9g} | "
        f"{r['max']:.9g} | 1 |",
    ]
    for name in CURVES:
        c = report["convexity"][name]
        lines.append(f"| pitch radius {CURVES[name]['r']} | | | {c['radius_min']:.9g} | "
                     f"{c['radius_max']:.9g} | m |")
    lines += ["", "## Convexity", "",
              f"Criterion: {report['convexity']['criterion']}; judged on "
              f"{report['convexity']['samples']} driven angles.", "",
              "| curve | verdict | margin | at (own angle) [rad] | at theta2 [rad] | "
              "concave on (own angle) [rad] | concave on theta2 [rad] | "
              "min radius of curvature [m] |",
              "|---|---|---|---|---|---|---|---|"]
    for name in CURVES:
        c = report["convexity"][name]
        where, where2 = (", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in c[key]) or "-"
                         for key in ("concave_intervals", "concave_intervals_theta2"))
        verdict = "convex" if c["convex"] else "**NOT convex**"
        lines.append(f"| {name} {c['curve']} | {verdict} | {c['margin']:.6g} | "
                     f"{c['angle']} = {c['margin_angle']:.6g} | {c['margin_theta2']:.6g} | "
                     f"{where} | {where2} | {_fmt(c['min_radius_of_curvature'])} |")
    w = report["wrap_length"]
    lines += ["", "## Band wrap lengths", "",
              f"Arc length of each pitch curve over the slew range, from the "
              f"{report['samples']} exported points ({w['method']}):", "",
              f"- driver r1(theta1): {w['driver']:.12g} m",
              f"- driven r2(theta2): {w['driven']:.12g} m", "",
              "The pitch curves roll on each other without slip, so the two lengths agree to "
              "the sampling error.", "", "## Notes", ""]
    lines += [f"- {n}" for n in report["notes"]]
    lines += ["", "## Files", ""] + [f"- `{f}`" for f in report["files"]]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Writing


def export_gear(spec: LawSpec, out=DEFAULT_OUT, samples: int = DEFAULT_SAMPLES,
                strict: bool = False) -> GearExport:
    """Write the pitch curves, outlines, figure and report of a gear into ``out``.

    Everything is computed first; then each file is written to a temporary file in ``out`` and
    all are moved into place with :func:`os.replace`. On any failure the temporary files are
    removed (and ``out`` too, if this call created it and it is empty).

    Parameters
    ----------
    spec : LawSpec
        The law (see :func:`build_law`, :func:`law_from_scenario`, :func:`law_from_points`).
    out : str or Path
        Output directory, created if needed.
    samples : int
        Points per curve (>= 2).
    strict : bool
        Refuse a non-convex gear (nothing is written).

    Returns
    -------
    GearExport
        Paths written, the report and the convexity warnings.

    Raises
    ------
    NonConvexGearError
        With ``strict`` and a non-convex curve.
    ParameterError
        For a number of samples out of range, or a law whose curves are not finite numbers
        (parameters so large that the geometry overflows).
    """
    if isinstance(samples, bool) or not isinstance(samples, int | np.integer) or not (
            2 <= samples <= MAX_SAMPLES):
        raise ParameterError("samples", f"a whole number of points per curve from 2 to "
                                        f"{MAX_SAMPLES}", samples)
    samples = int(samples)
    law = spec.law
    with np.errstate(all="ignore"):  # an overflow is reported below, naming the parameters
        curves = pitch_curves(law, samples)
        rep = convexity(law, max(samples, CONVEXITY_SAMPLES))
        _check_finite(spec, curves)
        report = gear_report(spec, samples, curves, rep)
        _check_finite(spec, report)
    if strict and report["warnings"]:
        raise NonConvexGearError(report["warnings"])
    texts = {
        "pitch_curves.csv": pitch_curves_csv(curves),
        "report.md": report_markdown(report),
        "report.json": json.dumps(report, indent=2, allow_nan=False) + "\n",
    }
    for name in CURVES:
        meta = CURVES[name]
        texts[f"{name}.svg"] = outline_svg(curves[meta["x"]], curves[meta["y"]],
                                           _title(name, report))
    docs = {f"{name}.dxf": outline_dxf(curves[CURVES[name]["x"]], curves[CURVES[name]["y"]],
                                       _title(name, report)) for name in CURVES}

    def writer(name: str) -> Callable[[Path], object]:
        if name in texts:
            return lambda p: p.write_text(texts[name], encoding="utf-8", newline="\n")
        if name in docs:
            return lambda p: docs[name].saveas(p)

        verdict = "convex" if report["convex"] else "NOT convex"
        return lambda p: plot_gear(law, p, f"{law_label(law)}: {verdict}")

    out = Path(out)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    staged: dict[str, Path] = {}
    try:
        for name in FILES:
            staged[name] = stage_file(out / name, writer(name), keep_suffix=True)
        paths = {}
        for name in FILES:
            os.replace(staged.pop(name), out / name)
            paths[name] = out / name
    except BaseException:
        for tmp in staged.values():
            tmp.unlink(missing_ok=True)
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    return GearExport(out, paths, report, report["warnings"])


# ---------------------------------------------------------------------------------------------
# Command line


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=_PROG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Export the pitch curves of a band-wrapped noncircular gear pair for manufacture "
            "and review.\n\n"
            "The gear law is one of:\n"
            "  --scenario FILE [--instance NAME]  a MotorGear instance of a scenario (gear_law,\n"
            "                                     c1, c2, C, min_ratio, theta_max; MotorGear\n"
            "                                     defaults where absent), the file checked\n"
            "                                     as 'orchestrate run' checks it\n"
            "  --c1 X --c2 Y                      the hyperbolic law N_g = c2/(c1 + theta2)\n"
            "  --points FILE.csv                  a general law: rows 'theta2 [rad], ratio'\n"
            "                                     from theta2 = 0 to the end of the slew range\n"
            "                                     (cubic spline; optional header row)\n"
            "  --circular                         the 1:1 circular pair\n\n"
            "Writes into --out: pitch_curves.csv (theta2, theta1, r1, x1, y1, r2, x2, y2 in\n"
            "rad and m), driver.svg / driven.svg (closed outlines in mm), driver.dxf /\n"
            "driven.dxf (DXF R2010, metres), fig3_gear.png, report.md and report.json\n"
            "(convexity and margin of each curve, minimum radius of curvature, band wrap\n"
            "lengths, input-angle and ratio ranges, the law). Files are replaced atomically."),
        epilog=(
            "exit status:\n"
            "  0  exported (a non-convex curve gives a WARNING line on stderr and in report.md)\n"
            "  1  refused: a non-convex curve under --strict, or a file could not be written\n"
            "  2  bad usage or an impossible law (the offending parameter is named)\n"
            "  nothing is written for a refused or impossible law\n\n"
            "examples:\n"
            "  orchestrate gear --c1 0.153083 --c2 1.81478\n"
            "  orchestrate gear --scenario scenarios/single_beam_optimal.json --instance drive\n"
            "  orchestrate gear --points law.csv --C 0.12 --out out/gear_wavy --strict"))
    src = p.add_argument_group("gear law (choose one)")
    mode = src.add_mutually_exclusive_group(required=True)
    mode.add_argument("--scenario", type=Path, metavar="FILE",
                      help="scenario JSON file with a MotorGear instance")
    mode.add_argument("--c1", type=float, metavar="X", help="hyperbolic offset c1 [rad]")
    mode.add_argument("--points", type=Path, metavar="FILE.csv",
                      help="table 'theta2 [rad], ratio' of a general law")
    mode.add_argument("--circular", action="store_true", help="the 1:1 circular pair")
    src.add_argument("--instance", metavar="NAME",
                     help="the MotorGear instance of --scenario (optional if it has only one)")
    src.add_argument("--c2", type=float, metavar="Y", help="hyperbolic scale c2 [rad] (with --c1)")
    geo = p.add_argument_group("geometry (not with --scenario, which sets them)")
    geo.add_argument("--C", type=float, default=None, metavar="M",
                     help=f"centre distance [m] (default {DEFAULT_CENTRE_DISTANCE:g})")
    geo.add_argument("--min-ratio", type=float, default=None, metavar="R",
                     help=f"smallest admissible ratio [1] (default {DEFAULT_MIN_RATIO:g})")
    geo.add_argument("--theta-max", type=float, default=None, metavar="RAD",
                     help="end of the slew range [rad] (default pi/2; with --points it is the "
                          "last theta2)")
    o = p.add_argument_group("output")
    o.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                   help=f"output directory (default {DEFAULT_OUT})")
    o.add_argument("--samples", type=_samples, default=DEFAULT_SAMPLES, metavar="N",
                   help=f"points per curve, 2 to {MAX_SAMPLES} (default {DEFAULT_SAMPLES})")
    o.add_argument("--strict", action="store_true",
                   help="refuse (exit 1, write nothing) if either pitch curve is not convex")
    return p


def _samples(text: str) -> int:
    """``--samples``: a whole number from 2 to :data:`MAX_SAMPLES` (``1e3`` is accepted)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value.is_integer() and 2 <= value <= MAX_SAMPLES):
        raise argparse.ArgumentTypeError(f"expected a whole number of points per curve from 2 "
                                         f"to {MAX_SAMPLES} but found {_short(text)!r}")
    return int(value)


def _spec_from_args(p: argparse.ArgumentParser, args) -> LawSpec:
    geometry = {"--C": args.C, "--min-ratio": args.min_ratio, "--theta-max": args.theta_max}
    if args.instance is not None and args.scenario is None:
        p.error("--instance needs --scenario")
    if args.c2 is not None and args.c1 is None:
        p.error("--c2 needs --c1")
    if args.scenario is not None:
        given = [k for k, v in geometry.items() if v is not None]
        if given:
            p.error(f"{', '.join(given)}: not with --scenario (the scenario sets them)")
        return law_from_scenario(args.scenario, args.instance)
    C = DEFAULT_CENTRE_DISTANCE if args.C is None else args.C
    min_ratio = DEFAULT_MIN_RATIO if args.min_ratio is None else args.min_ratio
    if args.points is not None:
        if args.theta_max is not None:
            p.error("--theta-max: not with --points (the slew range ends at the last theta2)")
        return law_from_points(args.points, C, min_ratio)
    theta_max = SLEW_RANGE if args.theta_max is None else args.theta_max
    if args.circular:
        spec = build_law(0, C=C, min_ratio=min_ratio, theta_max=theta_max)
        spec.source = {"input": "command line"}
        return spec
    if args.c2 is None:
        p.error("--c1 needs --c2")
    spec = build_law(1, args.c1, args.c2, C, min_ratio, theta_max)
    spec.source = {"input": "command line"}
    return spec


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _impossible(exc: ParameterError) -> int:
    print(f"{_PROG}: error: impossible gear law: parameter {exc.name}: expected "
          f"{_one_line(exc.expected)} but found {_one_line(repr(exc.found))}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run ``orchestrate gear``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; ``sys.argv[1:]`` when None.

    Returns
    -------
    int
        0 exported, 1 refused (non-convex under ``--strict``) or not written, 2 bad usage or
        an impossible law.
    """
    p = _parser()
    try:
        args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
        spec = _spec_from_args(p, args)
    except SystemExit as exc:  # --help (0) or bad usage (2)
        return int(exc.code or 0)
    except ParameterError as exc:
        return _impossible(exc)
    except GearInputError as exc:
        print(f"{_PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except ScenarioError as exc:
        for problem in exc.problems:
            print(f"{_PROG}: error: {exc.source}: {problem.path}: {_one_line(problem.message)}",
                  file=sys.stderr)
        return 2
    too_long = path_length_problem(absolute_path(args.out))
    if too_long:
        print(f"{_PROG}: error: --out: {too_long}", file=sys.stderr)
        return 2
    try:
        result = export_gear(spec, args.out, args.samples, args.strict)
    except ParameterError as exc:
        return _impossible(exc)
    except NonConvexGearError as exc:
        for w in exc.warnings:
            print(f"{_PROG}: error (--strict): {w}", file=sys.stderr)
        print(f"{_PROG}: error: the gear is not convex; nothing written (--strict)",
              file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{_PROG}: error: cannot write into {args.out}: {_one_line(exc)}",
              file=sys.stderr)
        return 1
    for w in result.warnings:
        print(w, file=sys.stderr)
    rep = result.report
    verdict = "convex" if rep["convex"] else "NOT convex"
    print(f"{spec.law!r}: {verdict} (margin {rep['margin']:.4g}); theta1 "
          f"{rep['input_angle']['theta1_at_0']:.6g} .. "
          f"{rep['input_angle']['theta1_at_theta_max']:.6g} rad; N_g "
          f"{rep['ratio']['min']:.6g} .. {rep['ratio']['max']:.6g}; wrap "
          f"{rep['wrap_length']['driver']:.6g} m (driver), "
          f"{rep['wrap_length']['driven']:.6g} m (driven)")
    print(f"wrote {len(result.paths)} files to {result.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
