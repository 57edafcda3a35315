"""Case counts of the hardening suites (the test files that import ``record``), per class of defect.

``record(cls, cases, clean)`` appends one line to the file named by the
environment variable ``MASILC_HARDEN_COUNTS`` (nothing happens without it);
``benchmarks/harden_cases.py`` runs the suites with it set and prints the
totals per class.  ``clean`` is counted from the outcomes before the test
asserts on them, so a failing case shows in the totals too.
"""

import json
import os


def record(cls: str, cases: int, clean: int) -> None:
    path = os.environ.get("MASILC_HARDEN_COUNTS")
    if path:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"class": cls, "cases": int(cases), "clean": int(clean)}) + "\n")
