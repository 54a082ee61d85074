"""Keep the port tables of ``docs/fmus.md`` in step with the component tables.

``python -m orchestrator.fmu.port_docs`` rewrites every ``<!-- ports:Model -->`` ...
``<!-- /ports -->`` section from :func:`slewgear.components.ports_markdown`.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from slewgear.components import COMPONENTS, ports_markdown

__all__ = ["render", "DOC", "main"]

DOC = Path(__file__).resolve().parents[2] / "docs" / "fmus.md"
_SECTION = re.compile(r"(<!-- ports:(\w+) -->\n)(.*?)(<!-- /ports -->)", re.S)


def render(text: str) -> str:
    """Return ``text`` with every port section regenerated."""

    def table(m):
        model = m.group(2)
        comp = COMPONENTS[model]
        return (f"{m.group(1)}### {model}\n\n{comp.description}\n\n{ports_markdown(comp)}\n"
                f"{m.group(4)}")

    return _SECTION.sub(table, text)


def main(argv=None) -> int:
    """Rewrite ``docs/fmus.md`` in place; returns 0."""
    DOC.write_text(render(DOC.read_text()))
    print(f"updated {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
