"""Ctrl-C and SIGTERM as a request to stop cleanly, between steps or evaluations.

Raising :class:`KeyboardInterrupt` at once could land inside an FMU's Python code, which
pythonfmu turns into an fmi2Fatal (a valid step logged as failed). Instead the handler sets a
flag that the long loops (the master's steps, the optimiser's evaluations) check between
units of work; they then stop, write what they have marked incomplete, and the command exits
with 130 (SIGINT) or 143 (SIGTERM). A second signal stops at once.
"""

from __future__ import annotations

import signal
import sys

from .errors import EXIT_INTERRUPTED, EXIT_TERMINATED

__all__ = ["StopRequest"]


class StopRequest:
    """A flag set by SIGINT or SIGTERM while installed; call it to ask "stop now?".

    Parameters
    ----------
    what : str
        What stops, for the one line printed at the first signal ("after the step in flight").
    prog : str
        The command's name, at the start of that line.
    """

    def __init__(self, what: str, prog: str):
        self.what, self.prog = what, prog
        self.requested = False
        self.signal = None
        self.previous = {}

    def __call__(self) -> bool:
        """True once a signal asked to stop."""
        return self.requested

    @property
    def exit_code(self) -> int:
        """130 after SIGINT, 143 after SIGTERM."""
        return EXIT_TERMINATED if self.signal == signal.SIGTERM else EXIT_INTERRUPTED

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested, self.signal = True, signum
        print(f"\n{self.prog}: stopping {self.what} (again to stop now)", file=sys.stderr)

    def install(self) -> None:
        """Handle SIGINT and SIGTERM (main thread only; elsewhere nothing changes)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.previous[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: leave the signals alone
                return

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        self.previous = {}
