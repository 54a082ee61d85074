"""``python -m orchestrator`` is ``orchestrate``."""

from .cli import entry

entry()
