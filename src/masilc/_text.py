"""Text for messages: one line of printable characters (no numpy, so the CLI can import it first)."""

from __future__ import annotations


def printable(text, limit: int = 200) -> str:
    """``text`` on one line: control and other non-printable characters escaped, shortened."""
    out = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in str(text))
    return out if len(out) <= limit else out[:limit] + "..."
