"""The optimiser's evaluation log: one JSON line per completed evaluation, crash-safe.

Only the client process writes it. Each record is written as one line and flushed to disk
(``fsync``) before the optimiser uses its value, so a crash -- even ``kill -9`` -- loses at most
the evaluations still in flight. :meth:`EvaluationLog.open` reads what is there, drops a
half-written last line (and cuts it from the file), and hands the records back so that a
resumed run replays the optimiser from the cache and appends only new evaluations: every
completed evaluation is in the file exactly once.

What :meth:`EvaluationLog.open` refuses (:class:`~orchestrator.errors.LogError`, naming the
file and the line): a line that is not JSON anywhere but at the end; a line that is JSON but
not an evaluation record (``[1, 2]``, ``5``, ``{}``: a record is an object with a non-empty
string ``"key"``, an ``"objective"`` that is a number, ``null``, ``"inf"`` or ``"-inf"``, and
``"constraints"`` as an object); and a second record with a key already in the file. This
program writes each key once, so a duplicate means the file was edited or two logs were
concatenated: the log is refused rather than one of the two silently preferred (which one
the optimiser should trust cannot be known); remove the line named to continue.

A record of an evaluation that never ran, which slewgear wrote before it told environment
faults from designs (``"status": "failed"``, a message starting ``worker failed:``, for a
worker lost or without the FMU files), is not a result: :meth:`EvaluationLog.open` leaves it
out of the records (``ignored`` counts them), so the design is simulated again, and the record
that replaces it may repeat its key.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import LogError
from ..files import finite_json, from_finite_json, lock_file

__all__ = ["EvaluationLog", "check_record", "never_ran"]

_OLD_FAULT = "worker failed: "  # how earlier versions logged a lost worker as a design


def never_ran(rec: dict) -> bool:
    """True for a record an earlier slewgear wrote for an evaluation that never ran."""
    return rec.get("status") == "failed" and str(rec.get("message", "")).startswith(_OLD_FAULT)


def _shown(line: bytes) -> str:
    text = line.decode("utf-8", "replace").strip()
    return text if len(text) <= 60 else text[:57] + "..."


def check_record(rec) -> str:
    """Why ``rec`` (a parsed log line) is not an evaluation record ("" if it is)."""
    if not isinstance(rec, dict):
        return f"expected an evaluation record (a JSON object) but found {type(rec).__name__}"
    if not isinstance(rec.get("key"), str) or not rec["key"]:
        return "expected an evaluation record with a 'key' (a non-empty string)"
    objective = rec.get("objective")
    if not (objective is None or objective in ("inf", "-inf")
            or (isinstance(objective, int | float) and not isinstance(objective, bool))):
        return f"expected 'objective' to be a number or null but found {objective!r}"
    if not isinstance(rec.get("constraints", {}), dict):
        return "expected 'constraints' to be an object (name -> value)"
    return ""


class EvaluationLog:
    """Append-only JSON-lines log of evaluations.

    Parameters
    ----------
    path : Path
        ``DIR/evaluations.jsonl``.
    records : list of dict
        Records already in the file (from :meth:`open`), without those of :func:`never_ran`.
    ignored : int
        Records of :func:`never_ran` in the file.
    """

    def __init__(self, path: Path, records: list[dict], fh, ignored: int = 0):
        self.path = Path(path)
        self.records = records
        self.ignored = ignored
        self._fh = fh

    @classmethod
    def open(cls, path: Path, resume: bool) -> EvaluationLog:
        """Open ``path`` for appending; with ``resume`` read the records already there.

        Raises
        ------
        LogError
            If ``path`` exists and ``resume`` is False (nothing is overwritten), another
            process holds the file (its lock is held until :meth:`close`), a line other
            than the last cannot be read, a line is not an evaluation record, or a key is
            in the file twice (see the module docstring). The file is not changed then.
        """
        path = Path(path)
        records = []
        existed = path.exists()
        if existed and not resume:
            raise LogError(f"{path} exists: pass --resume to continue that optimisation, "
                           f"or choose another --out (nothing was overwritten)")
        fh = open(path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        try:
            lock_file(fh, blocking=False)
        except OSError:
            fh.close()
            raise LogError(f"{path} is being written by another 'orchestrate optimize' "
                           f"(it holds the file lock); wait for it or choose another --out") \
                from None
        if existed:
            try:
                records = _read(path, fh)
            except BaseException:
                fh.close()
                raise
        for rec in records:
            rec["objective"] = from_finite_json(rec.get("objective"))
            rec["constraints"] = {k: from_finite_json(v)
                                  for k, v in rec.get("constraints", {}).items()}
        kept = [rec for rec in records if not never_ran(rec)]
        return cls(path, kept, fh, ignored=len(records) - len(kept))

    def append(self, record: dict) -> None:
        """Write one record as a line and make it durable before returning."""
        self._fh.write(json.dumps(finite_json(record), sort_keys=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records.append(record)

    def close(self) -> None:
        """Close the file."""
        self._fh.close()


def _read(path: Path, fh) -> list[dict]:
    """The records of the locked log ``path``; a torn last line is cut from the file."""
    records, seen = [], {}  # key -> (line, record) of its last line
    data = path.read_bytes()
    lines = data.split(b"\n")
    good = 0  # bytes of complete, readable lines
    for i, line in enumerate(lines):
        if not line.strip():
            good += len(line) + 1
            continue
        last = i == len(lines) - 1 or all(not x.strip() for x in lines[i + 1:])
        try:
            rec = json.loads(line)
        except ValueError:  # not JSON, or not UTF-8
            if last:  # half-written by a crash: drop it
                break
            raise LogError(f"{path}: line {i + 1} is not a JSON record: "
                           f"{_shown(line)}") from None
        problem = check_record(rec)
        if problem:
            raise LogError(f"{path}: line {i + 1}: {problem}: {_shown(line)} (remove "
                           f"or repair the line, or choose another --out)")
        earlier = seen.get(rec["key"])
        if earlier is not None and not never_ran(earlier[1]):  # a result, not a lost worker
            raise LogError(
                f"{path}: line {i + 1}: the evaluation {rec['key'][:16]}... is already "
                f"on line {earlier[0]} (a log holds each evaluation once: "
                f"remove one of the two lines, or choose another --out)")
        seen[rec["key"]] = (i + 1, rec)
        if i == len(lines) - 1:  # complete JSON but no newline: keep, add the newline
            records.append(rec)
            good = len(data)
            break
        records.append(rec)
        good += len(line) + 1
    if good < len(data):
        os.ftruncate(fh.fileno(), good)
    elif data and not data.endswith(b"\n"):
        fh.write("\n")
        fh.flush()
    return records
