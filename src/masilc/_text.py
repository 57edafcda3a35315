"""Text for messages: one line of printable characters (no numpy, so the CLI can import it first)."""

from __future__ import annotations

import os
import signal
import sys


def printable(text, limit: int = 200) -> str:
    """``text`` on one line: control and other non-printable characters escaped, shortened."""
    out = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in str(text))
    return out if len(out) <= limit else out[:limit] + "..."


def quiet_startup_interrupts() -> None:
    """For the ``masilc`` command only: Ctrl-C or SIGTERM while it is still importing prints one line.

    Installed before anything else is imported; :func:`masilc.cli.main`
    replaces these handlers with its own as soon as it starts.
    """
    def stop(signum, frame):
        name = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
        sys.stderr.write(f"masilc: error: {name} while starting; nothing was written\n")
        sys.stderr.flush()
        os._exit(143 if signum == signal.SIGTERM else 130)

    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, stop)
    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, stop)
