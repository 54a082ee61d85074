"""The optimiser's evaluation log: one JSON line per completed evaluation, crash-safe.

Only the client process writes it. Each record is written as one line and flushed to disk
(``fsync``) before the optimiser uses its value, so a crash -- even ``kill -9`` -- loses at most
the evaluations still in flight. :meth:`EvaluationLog.open` reads what is there, drops a
half-written last line (and cuts it from the file), and hands the records back so that a
resumed run replays the optimiser from the cache and appends only new evaluations: every
completed evaluation is in the file exactly once.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import LogError
from ..files import finite_json, from_finite_json, lock_file

__all__ = ["EvaluationLog"]


class EvaluationLog:
    """Append-only JSON-lines log of evaluations.

    Parameters
    ----------
    path : Path
        ``DIR/evaluations.jsonl``.
    records : list of dict
        Records already in the file (from :meth:`open`).
    """

    def __init__(self, path: Path, records: list[dict], fh):
        self.path = Path(path)
        self.records = records
        self._fh = fh

    @classmethod
    def open(cls, path: Path, resume: bool) -> EvaluationLog:
        """Open ``path`` for appending; with ``resume`` read the records already there.

        Raises
        ------
        LogError
            If ``path`` exists and ``resume`` is False (nothing is overwritten), another
            process holds the file (its lock is held until :meth:`close`), or a line other
            than the last cannot be read.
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
                except json.JSONDecodeError:
                    if last:  # half-written by a crash: drop it
                        break
                    raise LogError(f"{path}: line {i + 1} is not a JSON record") from None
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
        for rec in records:
            rec["objective"] = from_finite_json(rec.get("objective"))
            rec["constraints"] = {k: from_finite_json(v)
                                  for k, v in rec.get("constraints", {}).items()}
        return cls(path, records, fh)

    def append(self, record: dict) -> None:
        """Write one record as a line and make it durable before returning."""
        self._fh.write(json.dumps(finite_json(record), sort_keys=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records.append(record)

    def close(self) -> None:
        """Close the file."""
        self._fh.close()
