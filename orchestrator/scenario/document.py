"""Passes 1 and 2 of the validation: the JSON document and the JSON Schema.

Pass 1 walks the parsed tree for duplicate keys and NaN / Infinity (which Python's JSON reader
accepts and JSON does not); pass 2 checks the JSON Schema (draft 2020-12) shipped beside this
module as ``scenario.schema.json`` and words each violation in our style.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from importlib import resources

from .messages import did_you_mean, found_text, name_list, number_text

__all__ = ["MAX_DEPTH", "MAX_DIGITS", "SCHEMA_FILE", "BigNumber", "JsonObject", "load_schema",
           "parse_json", "schema_problems", "syntax_message", "too_deep", "walk_tree"]

SCHEMA_FILE = "scenario.schema.json"
"""File name of the JSON Schema inside the ``orchestrator.scenario`` package."""

MAX_DEPTH = 32
"""Deepest nesting of objects and lists a scenario may have (the schema needs 6 levels)."""

MAX_DIGITS = 400
"""Longest number literal (in characters) that is converted at all; a float has 309 digits."""


class BigNumber:
    """A number literal too long or too large to use: kept as its text, a problem in pass 1.

    Parameters
    ----------
    text : str
        The literal as written (possibly thousands of digits long).
    """

    __slots__ = ("text",)

    def __init__(self, text: str):
        self.text = text

    def describe(self) -> str:
        """``a 5000-digit integer`` or ``1e400`` (short literals as written)."""
        if len(self.text) <= 30:
            return self.text
        digits = sum(ch.isdigit() for ch in self.text)
        kind = "integer" if self.text.lstrip("-").isdigit() else "number"
        return f"a {digits}-digit {kind}"


def _parse_int(text: str):
    if len(text) > MAX_DIGITS:
        return BigNumber(text)
    value = int(text)
    return BigNumber(text) if abs(value) > sys.float_info.max else value


def _parse_float(text: str):
    value = float(text)  # never raises: too large is inf, too long is fine
    return value if math.isfinite(value) else BigNumber(text)


def parse_json(text: str):
    """Parse JSON text for pass 1: objects remember duplicate keys, huge numbers stay text.

    Parameters
    ----------
    text : str
        The document.

    Returns
    -------
    object
        The tree, with :class:`JsonObject` objects and :class:`BigNumber` for numbers beyond
        the float range (or longer than :data:`MAX_DIGITS`).

    Raises
    ------
    json.JSONDecodeError
        A syntax error.
    RecursionError
        A document nested deeper than the JSON reader can follow (see :func:`too_deep`).
    """
    return json.loads(text, object_pairs_hook=JsonObject.from_pairs, parse_int=_parse_int,
                      parse_float=_parse_float)


def too_deep(text: str) -> str:
    """The message for a document the JSON reader could not follow (line and column)."""
    depth, in_string, escaped, line, col = 0, False, False, 1, 0
    for ch in text:
        col += 1
        if ch == "\n":
            line, col = line + 1, 0
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
            continue
        if ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                break
        elif ch in "]}":
            depth -= 1
    return (f"expected at most {MAX_DEPTH} levels of nested objects and lists but found more "
            f"(level {MAX_DEPTH + 1} opens at line {line}, column {col})")


def load_schema() -> dict:
    """The scenario JSON Schema (draft 2020-12) shipped in the package."""
    schema = resources.files("orchestrator.scenario").joinpath(SCHEMA_FILE)
    text = schema.read_text(encoding="utf-8")
    return json.loads(text)


def syntax_message(exc: json.JSONDecodeError) -> str:
    """A JSON syntax error in our words (line, column, what was expected and found)."""
    lines = exc.doc.splitlines()  # a file cut short after a newline ends past its last line
    line = lines[exc.lineno - 1] if exc.lineno <= len(lines) else ""
    rest = line[exc.colno - 1:].strip()
    if rest:
        found = repr(rest if len(rest) <= 30 else rest[:27] + "...")
    elif exc.pos >= len(exc.doc.rstrip()):
        found = "the end of the file"
    else:
        found = "the end of the line"
    if exc.msg.startswith("Expecting "):
        expected = exc.msg.removeprefix("Expecting ").replace(" enclosed in double quotes",
                                                              " in double quotes")
    else:  # the decoder's other messages name a fault: say what it expected there instead
        fault = exc.msg.split(" at")[0].strip()
        if fault == "Invalid control character" and exc.doc[exc.pos:exc.pos + 1] in "\r\n":
            fault = "line end in a string"  # a string the end of its line cuts short
        expected = _EXPECTED.get(fault, exc.msg[:1].lower() + exc.msg[1:])
    return (f"invalid JSON at line {exc.lineno}, column {exc.colno}: expected {expected} "
            f"but found {found}")


_EXPECTED = {
    "Unterminated string starting": "the string that starts here to end with a double quote "
                                    "on its line",
    "line end in a string": "a double quote closing the string before the end of its line",
    "Invalid control character": "a tab or a newline in a string written as \\t or \\n",
    "Invalid \\escape": "one of JSON's escapes (\\\" \\\\ \\/ \\b \\f \\n \\r \\t "
                        "\\uXXXX)",
    "Extra data": "the end of the file after the top-level object",
}
"""What json's messages that are not "Expecting ..." expected, in our words (keyed by their
text before "at")."""


class JsonObject(dict):
    """A JSON object that remembers the keys it saw twice."""

    __slots__ = ("duplicates",)

    @classmethod
    def from_pairs(cls, pairs):
        """``object_pairs_hook`` of :func:`json.loads`."""
        obj = cls()
        obj.duplicates = []
        for key, value in pairs:
            if key in obj:
                obj.duplicates.append(key)
            obj[key] = value
        return obj


def walk_tree(x, path, problems, order, nonfinite):
    """Pass 1: record duplicate keys and non-finite numbers; return the tree as plain data.

    ``order`` collects each path's position in the document (to sort problems by),
    ``nonfinite`` the paths of NaN / Infinity, of numbers beyond the float range and of
    values nested deeper than :data:`MAX_DEPTH` (whose schema errors are not repeated; such
    values become None in the returned tree).
    """
    order.setdefault(path, len(order))
    if isinstance(x, (Mapping, list, tuple)) and len(path) >= MAX_DEPTH:
        nonfinite.add(path)
        problems.append((path, f"expected at most {MAX_DEPTH} levels of nested objects and "
                               f"lists but found {found_text(x)} nested deeper"))
        return None
    if isinstance(x, BigNumber) or (isinstance(x, int) and not isinstance(x, bool)
                                    and abs(x) > sys.float_info.max):
        nonfinite.add(path)
        what = x.describe() if isinstance(x, BigNumber) else "an integer beyond the float range"
        problems.append((path, f"expected a number between -{sys.float_info.max:.4g} and "
                               f"{sys.float_info.max:.4g} but found {what}"))
        return None
    if isinstance(x, Mapping):
        for key in getattr(x, "duplicates", ()):
            problems.append((path + (key,), f"duplicate key {key!r}: expected each key once in "
                                            f"an object but found it again (JSON keeps only "
                                            f"the last value)"))
        return {k: walk_tree(v, path + (k,), problems, order, nonfinite) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [walk_tree(v, path + (i,), problems, order, nonfinite) for i, v in enumerate(x)]
    if isinstance(x, float) and not math.isfinite(x):
        nonfinite.add(path)
        problems.append((path, f"expected a finite number but found {number_text(x)} (NaN and "
                               f"Infinity are not valid JSON)"))
    return x


_TYPE_WORDS = {"object": "an object", "array": "a list", "string": "a string",
               "number": "a number", "integer": "an integer", "boolean": "true or false",
               "null": "null"}


def _deref(schema, root):
    while isinstance(schema, Mapping) and "$ref" in schema:
        ref = schema["$ref"]
        node = root
        for part in ref.lstrip("#/").split("/"):
            node = node[part]
        schema = node
    return schema


def _expected(schema, root) -> str:
    s = _deref(schema, root)
    if not isinstance(s, Mapping):
        return "a value"
    if "title" in s:
        return s["title"]
    if "const" in s:
        return found_text(s["const"])
    if "enum" in s:
        return "one of " + ", ".join(found_text(v) for v in s["enum"])
    types = s.get("type", [])
    types = [types] if isinstance(types, str) else list(types)
    if "number" in types and "integer" in types:
        types.remove("integer")
    text = " or ".join(_TYPE_WORDS.get(t, t) for t in types) or "a value"
    if types == ["string"] and s.get("minLength") == 1:
        text = "a non-empty string"
    limits = (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="),
              ("exclusiveMaximum", "<"))
    bounds = [f"{op} {number_text(s[kw])}" for kw, op in limits if kw in s]
    if bounds:
        text += " " + " and ".join(bounds)
    if "minItems" in s and s.get("maxItems") == s["minItems"]:
        text += f" of {s['minItems']} items"
    elif "minItems" in s:
        text += f" of at least {s['minItems']} item{'' if s['minItems'] == 1 else 's'}"
    return text


def _under_property_names(schema_path) -> bool:
    if "propertyNames" not in schema_path:
        return False
    k = len(schema_path) - 1 - schema_path[::-1].index("propertyNames")
    return not any(p in ("properties", "additionalProperties", "items", "prefixItems")
                   for p in schema_path[k + 1:])


def _convert(err, root):
    """(path, message) pairs of one jsonschema error."""
    base = tuple(err.absolute_path)
    s, inst, kw = err.schema, err.instance, err.validator
    if _under_property_names(list(err.absolute_schema_path)):
        yield base + (inst,), f"expected {_expected(s, root)} as a key but found {found_text(inst)}"
        return
    if kw == "required":
        for name in s["required"]:
            if isinstance(inst, Mapping) and name not in inst:
                sub = s.get("properties", {}).get(name, {})
                yield base + (name,), (f"expected {_expected(sub, root)} but found nothing "
                                       f"(a required field)")
    elif kw == "additionalProperties":
        allowed = list(s.get("properties", {}))
        for key in inst:
            if key not in allowed:
                yield base + (key,), (f"unknown field: expected one of {name_list(allowed, 20)} "
                                      f"but found {key!r}{did_you_mean(key, allowed)}")
    elif kw == "enum":
        yield base, (f"expected {_expected(s, root)} but found {found_text(inst)}"
                     f"{did_you_mean(inst, [v for v in s['enum'] if isinstance(v, str)])}")
    elif kw == "minProperties":
        n = s["minProperties"]
        yield base, f"expected at least {n} entr{'y' if n == 1 else 'ies'} but found none"
    elif kw in ("type", "const", "minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum",
                "pattern", "minLength", "maxLength", "minItems", "maxItems"):
        yield base, f"expected {_expected(s, root)} but found {found_text(inst)}"
    else:  # a keyword this schema does not use today: keep jsonschema's own words
        yield base, err.message


def schema_problems(data, root):
    """Pass 2: ``(path, message)`` for every schema violation, each once."""
    from jsonschema import Draft202012Validator

    out, seen = [], set()
    for err in Draft202012Validator(root).iter_errors(data):
        for item in _convert(err, root):
            if item not in seen:
                seen.add(item)
                out.append(item)
    return out
