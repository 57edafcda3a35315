"""The compiled kernel's on-disk cache: a second process loads what the first compiled.

numba keys its cache index by the function's bytecode and, for a closure,
by a pickle of its cells, which for a cell holding another jitted function
carries a per-process uuid: such a kernel misses the cache in every new
process, recompiles (~1-2 s per function) and adds another version to the
cache folder.  The kernel's jitted functions are therefore module-level
functions of system/_kernel_numba.py (no closure cells).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("numba")

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from masilc.system import _kernel

    rng = np.random.default_rng(0)
    for m, N in ((4, 50), (2000, 120)):   # one trial on one thread, then above PARALLEL_MIN_WORK
        coef = np.ascontiguousarray(rng.normal(scale=0.3, size=(m, N, 15)))
        _kernel.simulate(coef, np.zeros((m, 3)), np.ascontiguousarray(rng.normal(size=(1, m, N))))
    stats = {name: {"hits": sum(_kernel._STATE[name].stats.cache_hits.values()),
                    "misses": sum(_kernel._STATE[name].stats.cache_misses.values())}
             for name in ("serial", "parallel")}
    print(json.dumps(stats))
""")


def _fresh_process(cache_dir):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    env.pop("MASILC_NO_NUMBA", None)
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300,
                         check=True)
    files = sorted(p.name for p in cache_dir.rglob("*.nbc"))
    return json.loads(out.stdout.strip().splitlines()[-1]), files


def test_a_second_process_loads_the_kernel_from_the_cache(tmp_path):
    first, files = _fresh_process(tmp_path)
    assert first["serial"]["misses"] == 1 and first["parallel"]["misses"] == 1
    second, files_after = _fresh_process(tmp_path)
    assert second == {"serial": {"hits": 1, "misses": 0}, "parallel": {"hits": 1, "misses": 0}}
    assert files_after == files, "the second process added versions to the cache"
