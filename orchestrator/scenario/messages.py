"""How scenario problems are worded: JSON paths, values as found, suggestions.

Every message says what was expected and what was found, at a JSON path such as
``$.connections[2][1]`` (FMPy style); these helpers keep that wording in one place.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from collections.abc import Mapping

__all__ = ["JsonPath", "format_key", "format_path", "number_text", "found_text", "did_you_mean",
           "name_list", "with_article"]

JsonPath = tuple
"""A JSON path as a tuple of keys (str) and indices (int)."""

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def format_key(key) -> str:
    """One step of a JSON path: ``.name``, ``[3]`` or ``["a.b"]``."""
    if isinstance(key, int):
        return f"[{key}]"
    if isinstance(key, str) and _IDENT.match(key):
        return f".{key}"
    return f"[{json.dumps(str(key), ensure_ascii=False)}]"


def format_path(path: JsonPath) -> str:
    """A JSON path as text, ``$.instances.beam``."""
    return "$" + "".join(format_key(p) for p in path)


def number_text(x) -> str:
    """A number as a user wrote it (``1``, ``0.001``, ``NaN``)."""
    if isinstance(x, float) and not math.isfinite(x):
        return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:.12g}" if isinstance(x, float) else str(x)


def found_text(x) -> str:
    """A JSON value as "found" text (``true``, ``'abc'``, ``a list of 3 items``)."""
    if isinstance(x, bool):
        return "true" if x else "false"
    if x is None:
        return "null"
    if isinstance(x, str):
        return repr(x if len(x) <= 60 else x[:57] + "...")
    if isinstance(x, (int, float)):
        return number_text(x)
    if isinstance(x, Mapping):
        return "an object" if x else "an empty object"
    if isinstance(x, (list, tuple)):
        n = len(x)
        return f"a list of {n} item{'' if n == 1 else 's'}" if n else "an empty list"
    return repr(x)


def did_you_mean(word, candidates) -> str:
    """``"; did you mean 'x'?"`` for close candidates, else ""."""
    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, list(candidates), n=3, cutoff=0.6)
    if not close:
        return ""
    if len(close) == 1:
        return f"; did you mean {close[0]!r}?"
    return "; did you mean " + ", ".join(map(repr, close[:-1])) + f" or {close[-1]!r}?"


def name_list(items, limit=12) -> str:
    """Comma-separated names, cut after ``limit``."""
    items = list(items)
    text = ", ".join(items[:limit])
    return text + (f", ... ({len(items)} in all)" if len(items) > limit else "")



def with_article(word: str) -> str:
    """``word`` with "a" or "an"."""
    return ("an " if word[:1].lower() in "aeiou" else "a ") + word
