"""A family's first generation started from the fronts of earlier studies (``--warm-start``).

NSGA-II's first generation is random: a second seed searches the family again from nothing,
and a family whose box was widened starts again too, although the designs that the narrower
box found are inside the wider one. ``--warm-start fronts.csv`` puts a study's reported
designs into the first generation instead: the family's rows of the file (its name in the
``family`` column, a value for each of its variables and none else, inside its current box;
and the rows of a family it ``contains``, at that family's values of the variables it does
not vary: ``shaping``'s designs in ``shaping_ratio`` at the 1:1 step-down ratio), every one
of them that no other row dominates by the file's peak and settling columns. A
first generation of fewer than a population is filled at random; one of more is simulated
whole, and NSGA-II's survival (rank, then crowding) keeps a population of it for the next. So
every design of the files' fronts is simulated again, and the family's front is at least as
good as theirs wherever the evaluations agree (the files' values are re-simulated, and may be
those of another evaluation master). Choosing a subset before they are simulated would not
do: a design best at one settling time may fall between the chosen ones.

A warm start is a part of a search: the first generation it made is kept in
``warm_start/<family>_seed<N>.json`` beside the log, and a resumed run of that family and seed
starts from it again (so that it asks for the same designs and finds them in the log).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..files import atomic_write_text
from .fronts import TERM_COLUMNS
from .search import to_unit_cube
from .section import TIP_PEAK, TIP_SETTLING

__all__ = ["WarmStartError", "read_fronts", "first_generation", "filled", "value_in_box",
           "stored_start", "load_or_make", "save", "PEAK_COLUMN", "SETTLING_COLUMN"]

PEAK_COLUMN = TERM_COLUMNS[TIP_PEAK]
SETTLING_COLUMN = TERM_COLUMNS[TIP_SETTLING]
"""The columns of ``fronts.csv`` that rank a warm start's designs."""


class WarmStartError(ValueError):
    """A warm-start file that cannot be read (its path and line in the message)."""


def read_fronts(path) -> list[dict]:
    """The rows of a study's ``fronts.csv``: ``family``, ``peak``, ``settling``, ``values``.

    Parameters
    ----------
    path : str or Path
        A ``fronts.csv`` that ``orchestrate study`` wrote (untrusted: every value is checked).

    Returns
    -------
    list of dict
        One per row; ``values`` maps every non-empty column after the objectives and
        constraints (the design variables) to its float, ``line`` is the row's line.

    Raises
    ------
    WarmStartError
        The file is unreadable, lacks the ``family`` or objective columns, or a value is not a
        finite number.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise WarmStartError(f"{path}: cannot read it ({exc})") from None
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    need = ("family", PEAK_COLUMN, SETTLING_COLUMN)
    if header is None or any(c not in header for c in need):
        raise WarmStartError(f"{path}: expected the columns {', '.join(need)} of a study's "
                             f"fronts.csv")
    # the design variables: every column but the family, the terms and the constraints
    terms = set(TERM_COLUMNS.values())
    design = [c for c in header if c != "family" and c not in terms
              and not c.startswith("constraint ")]
    out = []
    for line, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise WarmStartError(f"{path}:{line}: expected {len(header)} values but found "
                                 f"{len(row)}")
        cells = dict(zip(header, row, strict=True))
        values = {}
        for name in (PEAK_COLUMN, SETTLING_COLUMN, *design):
            if cells[name] == "" and name in design:
                continue
            try:
                v = float(cells[name])
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise WarmStartError(f"{path}:{line}: {name}: expected a finite number but "
                                     f"found {cells[name]!r}")
            values[name] = v
        out.append({"family": cells["family"], "peak": values.pop(PEAK_COLUMN),
                    "settling": values.pop(SETTLING_COLUMN), "values": values, "line": line})
    return out


def value_in_box(variable, v):
    """A value as the variable's (a categorical one's choice), or None outside its box."""
    if variable.choices:
        v = int(v) if v == int(v) else v
    return v if variable.holds(v) else None


def first_generation(family, rows, population: int, seed: int, sources) -> dict:
    """The first generation of ``family`` from the rows of earlier fronts, filled at random.

    Parameters
    ----------
    family : Family
        The family.
    rows : list of dict
        From :func:`read_fronts` (every family's; only this family's are used).
    population : int
        The generation's size.
    seed : int
        The search's seed (the random fill).
    sources : list of str
        The files the rows came from (recorded).

    Returns
    -------
    dict
        ``sources``, ``rows`` (the family's rows, and those of the families it ``contains``,
        each taken at that family's values of the variables it does not vary),
        ``outside_box`` (rows refused: a value outside the current box, a variable missing,
        or one the family lacks), ``designs``
        (the files' non-dominated ones, each once), ``X`` (the generation: those designs,
        then random points up to ``population``; variables in columns).
    """
    from pymoo.util.nds.non_dominated_sorting import find_non_dominated

    variables = family.problem.variables
    # this family's rows as they are; those of a family it contains at that family's values
    # of the variables it does not vary (shaping's rows in shaping_ratio at the 1:1 N_p)
    fixed_of = {family.name: {}, **family.contains_at}
    mine = [r for r in rows if r["family"] in fixed_of]
    kept = []
    for r in mine:
        fixed = fixed_of[r["family"]]
        if set(r["values"]) & set(fixed):
            continue  # a value the contained family does not vary: not one of its designs
        values = {**r["values"], **fixed}
        design = {}
        for v in variables:
            value = None if v.name not in values else value_in_box(v, values[v.name])
            if value is None:
                break
            design[v.name] = value
        else:
            if set(values) - set(design):
                continue  # a design with variables this family lacks is another family's
            kept.append((r["peak"], r["settling"], design))
    chosen = []
    if kept:
        F = np.array([k[:2] for k in kept], dtype=float)
        best = sorted((kept[i] for i in find_non_dominated(F)), key=lambda k: (k[1], k[0]))
        seen, unique = set(), []
        for k in best:
            key = tuple(sorted(k[2].items()))
            if key not in seen:
                seen.add(key)
                unique.append(k)
        chosen = [k[2] for k in unique]
    X = filled(family, [to_unit_cube(family, design) for design in chosen], population, seed)
    return {"sources": [str(s) for s in sources], "rows": len(mine),
            "outside_box": len(mine) - len(kept), "designs": len(chosen), "X": X.tolist()}


def filled(family, points, population: int, seed: int) -> np.ndarray:
    """A first generation: ``points`` (NSGA-II's unit cube), then the seed's random points.

    At least ``population`` rows, one column per variable of ``family``; the random fill is
    drawn from ``seed`` whatever the points, so a start replays from its seed.
    """
    n = len(family.problem.variables)
    X = np.random.default_rng(seed).random((max(population, len(points)), n))
    for i, x in enumerate(points):
        X[i] = x
    return X


def stored_start(out: Path, family, seed: int) -> Path:
    """Where the first generation of ``family`` searched with ``seed`` is kept."""
    return Path(out) / "warm_start" / f"{family.name}_seed{int(seed)}.json"


def load_or_make(out: Path, family, seed: int, population: int, rows, sources,
                 resume: bool, start_from=()) -> dict | None:
    """The warm start of ``family``: the stored one on ``--resume``, or one made from ``rows``.

    Nothing is written: :func:`save` keeps a new one (``"new"`` is True) once the study's
    directory is made, so that a refused start leaves nothing behind.

    Parameters
    ----------
    start_from : sequence of str, optional
        The labels of the family's ``start_from`` fronts
        (:func:`orchestrator.study.start_from.labels`): a stored start must end with them,
        and a new one is made (from ``rows`` alone, to be completed from those fronts) even
        without a file.

    Returns
    -------
    dict or None
        From :func:`first_generation`, or None when there is neither a stored start nor a
        file nor a ``start_from`` (a random first generation).

    Raises
    ------
    WarmStartError
        The stored start is unreadable or does not fit the family and population (the
        search could not replay it), or ``sources`` differ from those it was made from.
    """
    path = stored_start(out, family, seed)
    n = len(family.problem.variables)
    if resume and path.exists():
        try:
            start = json.loads(path.read_text(encoding="utf-8"))
            X = np.asarray(start["X"], dtype=float)
            ok = (X.ndim == 2 and X.shape[0] >= population and X.shape[1] == n
                  and bool(np.all((X >= 0) & (X <= 1)))
                  and isinstance(start.get("sources"), list)
                  and all(isinstance(x, str) for x in start["sources"])
                  and all(type(start.get(k)) is int and start[k] >= 0
                          for k in ("rows", "outside_box", "designs")))
        except (OSError, ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise WarmStartError(f"{path}: not the warm start of {family.name} with a "
                                 f"population of at least {population} and {n} variables; "
                                 f"move it away or search with another --seed")
        given, own, kept = [str(s) for s in sources], list(start_from), start["sources"]
        files = kept[:len(kept) - len(own)]
        if kept[len(files):] != own or (given and files != given):
            raise WarmStartError(f"{path}: {family.name} with seed {seed} was started from "
                                 f"{', '.join(map(str, kept)) or 'nothing'}; search with "
                                 f"another --seed to start it from "
                                 f"{', '.join(given + own)}")
        return {**start, "new": False}
    if not sources and not start_from:
        return None
    return {**first_generation(family, rows, population, seed, sources), "new": True}


def save(out: Path, family, seed: int, start: dict) -> None:
    """Keep a new warm start beside the log (see :func:`stored_start`)."""
    path = stored_start(out, family, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps({k: v for k, v in start.items() if k != "new"}) + "\n")
