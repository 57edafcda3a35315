"""Judging a CLI case as the hardening suites require.

A refused case is clean when ``main`` returns 2, nothing escapes it (no
traceback), stderr holds exactly one line ``masilc: error: ...`` of
printable characters naming the problem, stdout is empty, and the folder
around ``--out`` is byte for byte as it was before.
"""

from pathlib import Path

from masilc.cli import main


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (names and bytes), or None if it does not exist."""
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


def judge(argv, capsys, *, watch: Path, expect: str | None = None) -> tuple[bool, str]:
    """Run ``masilc argv`` in-process; return (clean, stderr)."""
    before = snapshot(watch)
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except BaseException as exc:  # anything escaping main is a traceback
        return False, f"escaped: {type(exc).__name__}: {exc}"
    captured = capsys.readouterr()
    err = captured.err
    lines = err.splitlines()
    clean = (rc == 2 and len(lines) == 1 and lines[0].startswith("masilc: error: ") and err.endswith("\n")
             and lines[0].isprintable() and "Traceback" not in err and captured.out == ""
             and snapshot(watch) == before and (expect is None or expect in lines[0]))
    return clean, f"rc={rc} err={err!r} out={captured.out[:200]!r}"
