"""Start-up time of the masilc command: ``masilc --version`` and ``masilc check`` (target: under 0.3 s).

Each command (``check`` of every shipped scenario) runs in N fresh processes
(default 9), after one run that is not timed; the table gives the median,
the fastest and the slowest wall time, beside the interpreter alone and
``import numpy`` (also with a one-thread OpenBLAS, whose thread pool starts when
numpy is imported), and the load average before and after, since the machine
may be shared.  ``--imports`` adds where the import time of ``check example1``
goes (``python -X importtime``, the self time summed per top-level package).
With ``PYTHONDONTWRITEBYTECODE`` set, masilc's modules are compiled from source
in every process; ``--cached-bytecode`` times them as a normal install runs
them, with the bytecode cached (in a temporary ``PYTHONPYCACHEPREFIX``).

Run it by hand: ``python benchmarks/bench_startup.py [--repeat 9] [--imports] [--cached-bytecode]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

TARGET = 0.3


def command() -> list[str]:
    """The installed console script beside this interpreter, else ``python -m masilc``."""
    script = Path(sys.executable).with_name("masilc")
    if script.exists():
        return [str(script)]
    found = shutil.which("masilc")
    return [found] if found else [sys.executable, "-m", "masilc"]


def wall_times(argv: list[str], repeat: int, env: dict | None = None) -> list[float]:
    out = []
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, timeout=300)   # warm-up
    for _ in range(repeat):
        start = time.perf_counter()
        res = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, timeout=300)
        out.append(time.perf_counter() - start)
        if res.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} failed: {res.stderr.decode()[-500:]}")
    return out


def import_breakdown(argv: list[str], env: dict) -> dict[str, float]:
    """Self import time (s) per top-level package of one run of ``argv`` under ``-X importtime``."""
    env = dict(env, PYTHONPROFILEIMPORTTIME="1")
    res = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, text=True, timeout=300)
    totals: dict[str, float] = defaultdict(float)
    for line in res.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _, name = line[len("import time:"):].split("|")
        top = name.strip().split(".")[0]
        totals[top if top in ("numpy", "scipy", "masilc", "threadpoolctl") else "other (stdlib)"] += int(self_us) / 1e6
    return dict(sorted(totals.items(), key=lambda kv: -kv[1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9, help="fresh processes per command (default 9)")
    parser.add_argument("--imports", action="store_true", help="also the import-time breakdown of check example1")
    parser.add_argument("--cached-bytecode", action="store_true",
                        help="cache the bytecode (as a normal install does) even if PYTHONDONTWRITEBYTECODE is set")
    args = parser.parse_args()
    from masilc.scenario import builtin_scenarios

    masilc = command()
    env = dict(os.environ)
    if args.cached_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = tempfile.mkdtemp(prefix="masilc-pyc-")
    bytecode = "cached" if "PYTHONDONTWRITEBYTECODE" not in env else "compiled in every process (PYTHONDONTWRITEBYTECODE)"
    load0 = os.getloadavg()
    cases = [
        ("python -c pass", [sys.executable, "-c", "pass"], env, None),
        ("python -c 'import numpy'", [sys.executable, "-c", "import numpy"], env, None),
        ("  the same, OPENBLAS_NUM_THREADS=1", [sys.executable, "-c", "import numpy"],
         dict(env, OPENBLAS_NUM_THREADS="1"), None),
        ("masilc --version", [*masilc, "--version"], env, TARGET),
        *((f"masilc check {name}", [*masilc, "check", name], env, TARGET) for name in builtin_scenarios()),
    ]
    print(f"masilc start-up; {args.repeat} fresh processes each; bytecode {bytecode}; load average before "
          f"{load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; {os.cpu_count()} cores")
    print(f"{'command':40s} {'median':>8s} {'min':>8s} {'max':>8s}  target")
    for label, argv, env, target in cases:
        t = wall_times(argv, args.repeat, env)
        verdict = "" if target is None else f"< {target} s: {'met' if statistics.median(t) < target else 'NOT met'}"
        print(f"{label:40s} {statistics.median(t):8.3f} {min(t):8.3f} {max(t):8.3f}  {verdict}")
    load1 = os.getloadavg()
    print(f"load average after {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    if args.imports:
        print("\nimport time of `masilc check example1` (self time per package, one run under -X importtime):")
        for name, seconds in import_breakdown([*masilc, "check", "example1"], env).items():
            print(f"  {name:20s} {seconds:7.3f} s")


if __name__ == "__main__":
    main()
