"""Count the hardening cases per class of defect, and how many were handled cleanly.

Runs the hardening suites (the test files that count their cases with
``harden_counts.record``, slow cases included) with
``MASILC_HARDEN_COUNTS`` set and prints one row per class::

    python benchmarks/harden_cases.py
"""

import collections
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        counts = Path(tmp) / "counts.jsonl"
        env = dict(os.environ, MASILC_HARDEN_COUNTS=str(counts))
        tests = sorted(str(p) for p in (ROOT / "tests").rglob("test_*.py")
                       if "from harden_counts import record" in p.read_text(encoding="utf-8"))
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests],
                             cwd=ROOT, env=env)
        totals = collections.defaultdict(lambda: [0, 0])
        if counts.exists():
            for line in counts.read_text().splitlines():
                row = json.loads(line)
                totals[row["class"]][0] += row["cases"]
                totals[row["class"]][1] += row["clean"]
    print(f"\n{'class':<24}{'cases':>8}{'clean':>8}")
    for cls in sorted(totals, key=lambda c: (int(c.split()[0]), c)):
        cases, clean = totals[cls]
        print(f"{cls:<24}{cases:>8}{clean:>8}")
    cases = sum(v[0] for v in totals.values())
    clean = sum(v[1] for v in totals.values())
    print(f"{'total':<24}{cases:>8}{clean:>8}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
