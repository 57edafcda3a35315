"""Run every shipped scenario and ``masilc reproduce``, or compare two such result sets.

A structural change to masilc must leave every result as it was.  This script
writes one result set (each file of ``src/masilc/scenarios/`` run as shipped,
and ``masilc reproduce``) and compares two sets: every JSON file (numbers
compared exactly, as the text ``json`` wrote them) and every array of every
``.npz`` file (bit for bit; its JSON metadata compared as JSON), with the
fields that name a time, a duration or a path aside (and so the digests of
files that hold a path).

Usage::

    python benchmarks/check_results.py make OUT         # write a result set into OUT
    python benchmarks/check_results.py compare BASE NEW # exit 1 and list what differs

Run ``make`` with the code before the change and with the code after it, then
``compare`` the two folders.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

#: Fields left out of the comparison: clocks, durations, the paths of this machine and the
#: digests of files that hold a path (the result set's manifest, a history's sha256).
IGNORED = {"sha256", "source", "path", "out", "output", "created", "started", "finished", "timestamp", "date", "elapsed",
           "seconds", "wall_time", "duration", "timing", "timings", "run_id"}


def _ignored(key: str) -> bool:
    k = key.lower()
    return k in IGNORED or k.endswith(("_seconds", "_time", "_s", "_at")) or k.startswith("time")


def scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    root = Path(__file__).resolve().parents[1] / "src" / "masilc" / "scenarios"
    return sorted(p.stem for p in root.glob("*.toml"))


def make(out: Path) -> int:
    """Write one result set into ``out``; the exit status of the first command that failed, else 0."""
    out.mkdir(parents=True, exist_ok=True)
    commands = [(name, ["run", name, "--out", str(out / name)]) for name in scenarios()]
    commands.append(("reproduce", ["reproduce", "--out", str(out / "reproduce")]))
    status = 0
    for name, args in commands:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "masilc", *args], capture_output=True, text=True)
        (out / f"{name}.log").write_text(proc.stdout + proc.stderr)
        print(f"{name}: exit {proc.returncode}, {time.perf_counter() - t0:.1f} s")
        status = status or proc.returncode
    return status


def _diff_json(a, b, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if _ignored(key):
                continue
            if key not in a or key not in b:
                out.append(f"{where}/{key}: only in {'new' if key in b else 'base'}")
            else:
                _diff_json(a[key], b[key], f"{where}/{key}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: length {len(a)} != {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            _diff_json(x, y, f"{where}[{i}]", out)
    elif type(a) is not type(b) or (a != b and not (a != a and b != b)):   # NaN equals NaN here
        out.append(f"{where}: {a!r} != {b!r}")


def _diff_npz(a: Path, b: Path, where: str, out: list[str]) -> None:
    with np.load(a, allow_pickle=False) as x, np.load(b, allow_pickle=False) as y:
        for key in sorted(set(x.files) | set(y.files)):
            if _ignored(key):
                continue
            if key not in x.files or key not in y.files:
                out.append(f"{where}:{key}: only in {'new' if key in y.files else 'base'}")
                continue
            p, q = x[key], y[key]
            if key.endswith("_json") and p.dtype.kind == "U" and q.dtype.kind == "U":
                _diff_json(json.loads(str(p)), json.loads(str(q)), f"{where}:{key}", out)
            elif p.shape != q.shape or p.dtype != q.dtype:
                out.append(f"{where}:{key}: {p.dtype}{p.shape} != {q.dtype}{q.shape}")
            elif p.dtype.kind in "fc" and not np.array_equal(p, q, equal_nan=True):
                out.append(f"{where}:{key}: arrays differ (max |diff| {np.nanmax(np.abs(p - q)):.3g})")
            elif p.dtype.kind not in "fc" and not np.array_equal(p, q):
                out.append(f"{where}:{key}: arrays differ")


def _results(root: Path) -> set[Path]:
    """The JSON and npz files of a result set, without the manifests of file digests."""
    return {p.relative_to(root) for p in root.rglob("*")
            if p.suffix in (".json", ".npz") and p.name != ".masilc-results.json"}


def compare(base: Path, new: Path) -> list[str]:
    """What differs between two result sets, one line each (empty when they agree)."""
    out: list[str] = []
    files, fresh = _results(base), _results(new)
    for rel in sorted(files ^ fresh):
        out.append(f"{rel}: only in {'new' if rel in fresh else 'base'}")
    for rel in sorted(files & fresh):
        if rel.suffix == ".json":
            _diff_json(json.loads((base / rel).read_text()), json.loads((new / rel).read_text()), str(rel), out)
        else:
            _diff_npz(base / rel, new / rel, str(rel), out)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("make").add_argument("out", type=Path)
    cmp = sub.add_parser("compare")
    cmp.add_argument("base", type=Path)
    cmp.add_argument("new", type=Path)
    args = parser.parse_args(argv)
    if args.command == "make":
        return make(args.out)
    diffs = compare(args.base, args.new)
    n = len(_results(args.base))
    for line in diffs:
        print(line)
    print(f"{len(diffs)} difference(s) over {n} files")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
