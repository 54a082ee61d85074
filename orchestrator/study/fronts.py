"""Pareto fronts of the study: non-dominated feasible designs, knees, fronts.csv, fronts.png.

A design is on its family's front when it is feasible (every constraint holds) and no other
feasible design of the family has a peak tip deflection and a tip settling time both at most
its own and one of them smaller. The knee of a front is the design nearest (Euclidean) to the
front's utopia point once both objectives are scaled to [0, 1] over the front: the design
that gives up least of either objective relative to the front's own range.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from .search import objectives_of

__all__ = ["COLUMNS", "TERM_COLUMNS", "dominates", "front", "knee", "fronts_csv", "plot_fronts",
           "plot_hypervolume", "save_axes"]


def dominates(a, b) -> bool:
    """Whether the point ``a`` = (peak, settling time) dominates ``b`` (both minimised).

    Examples
    --------
    >>> dominates((0.02, 3.0), (0.03, 3.0)), dominates((0.02, 3.0), (0.02, 3.0))
    (True, False)
    """
    return a[0] <= b[0] and a[1] <= b[1] and (a[0] < b[0] or a[1] < b[1])


def front(records) -> list[dict]:
    """The non-dominated feasible records (each design once), sorted by settling time."""
    seen, pts = set(), []
    for rec in records:
        if rec.get("feasible") and rec["key"] not in seen:
            seen.add(rec["key"])
            pts.append(rec)
    out = []
    for rec in pts:
        point = objectives_of(rec)
        if not any(dominates(objectives_of(o), point) for o in pts):
            out.append(rec)
    out.sort(key=lambda r: (objectives_of(r)[1], objectives_of(r)[0]))
    unique, last = [], None  # equal objectives (different designs): keep the first
    for rec in out:
        if objectives_of(rec) != last:
            unique.append(rec)
        last = objectives_of(rec)
    return unique


def knee(records) -> dict | None:
    """The knee of a front (see the module docstring), or None for an empty front."""
    if not records:
        return None
    F = np.array([objectives_of(r) for r in records], dtype=float)
    lo, hi = F.min(axis=0), F.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    d = np.hypot(*((F - lo) / span).T)
    return records[int(np.argmin(d))]


COLUMNS = (("tip_peak", "m"), ("tip_settling_time", "s"), ("hub_settling_time", "s"),
           ("residual_vibration", "m"), ("q1_peak", "m"), ("peak_torque", "N.m"))
"""The terms of a record in fronts.csv and the report's tables, with their units."""

TERM_COLUMNS = {name: f"{name} [{unit}]" for name, unit in COLUMNS}
"""Each term's column in fronts.csv (name and unit), which ``--warm-start`` reads back."""


def fronts_csv(fronts: dict) -> str:
    """``fronts.csv``: family, the :data:`COLUMNS`, every constraint, the design variables."""
    cons, design = [], []
    for recs in fronts.values():
        for rec in recs:
            cons += [c for c in rec.get("constraints", {}) if c not in cons]
            design += [d for d in rec.get("design", {}) if d not in design]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["family"] + list(TERM_COLUMNS.values())
               + [f"constraint {c}" for c in cons] + design)
    for family, recs in fronts.items():
        for rec in recs:
            terms = rec.get("terms", {})
            w.writerow([family] + [repr(float(terms.get(name, math.nan))) for name, _ in COLUMNS]
                       + [repr(float(rec["constraints"][c])) if c in rec["constraints"] else ""
                          for c in cons]
                       + [repr(float(rec["design"][d])) if d in rec["design"] else ""
                          for d in design])
    return buf.getvalue()


def plot_fronts(fronts: dict, knees: dict, seeds: dict, path) -> None:
    """``fronts.png``: every family's front, its knee, and the seed's cases marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    for i, (family, recs) in enumerate(fronts.items()):
        if not recs:
            continue
        F = np.array([objectives_of(r) for r in recs])
        color = f"C{i}"
        ax.plot(F[:, 1], F[:, 0] * 1e3, "o-", color=color, ms=4, lw=1, label=family)
        k = knees.get(family)
        if k is not None:
            p, s = objectives_of(k)
            ax.plot([s], [p * 1e3], "*", color=color, ms=14, mec="k", mew=0.6)
    for j, (name, rec) in enumerate(seeds.items()):
        if rec is None or not rec.get("terms"):
            continue
        p, s = objectives_of(rec)
        ax.plot([s], [p * 1e3], linestyle="none", marker="PX^sD"[j % 5], color="k", ms=9,
                mfc="none", mew=1.5,
                label=f"seed: {name}" + ("" if rec.get("feasible") else " (infeasible)"))
    save_axes(fig, ax, path, "Pareto fronts per design family, re-simulated (stars: knees)")


def plot_hypervolume(histories: dict, path) -> None:
    """``hypervolume.png``: every family's hypervolume per generation (its convergence)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    for i, (family, history) in enumerate(histories.items()):
        if history:
            ax.plot([h["generation"] for h in history], [h["hypervolume"] for h in history],
                    "o-", color=f"C{i}", ms=3, lw=1, label=family)
    save_axes(fig, ax, path, "Convergence of the search: hypervolume of each family's front",
              "generation", "hypervolume [1] (fraction of the reference box)")


def save_axes(fig, ax, path, title: str, xlabel: str = "settling time of the tip angle [s]",
              ylabel: str = "peak |tip deflection| [mm]") -> None:
    """Label, grid and legend ``ax``, save ``fig`` to ``path`` and close it."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
