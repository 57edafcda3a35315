"""Sizes refused before memory runs out (class 2): running/budget.py estimates, refusals, the override.

The machine's figure is lowered with MASILC_MEMORY_LIMIT, and the memory cases that would really
allocate gigabytes run the real command under an address-space cap (``ulimit -v``), so a refusal
that came only after allocating would fail them.
"""

import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import masilc
from masilc import MasilcError
from masilc.running import budget

from conftest import pair_scenario
from harden_cli import judge
from harden_counts import record

def write(tmp_path, N=10, K=3, count=2, Q=1, name="s.toml"):
    p = tmp_path / name
    p.write_text(pair_scenario("sized", N, K, 'expr = "sin(t/5)"', f"\n[identification]\nrepeats = {Q}\n", count=count))
    return p


def test_estimate_counts_trials_and_grows_with_each_size():
    e = budget.estimate_run(4, 80, 100, 40)
    assert e.trials == 100 * 81 + 40
    base = e.peak_bytes
    for kw in ({"M": 8}, {"N": 160}, {"Q": 200}, {"K": 80}):
        args = dict(M=4, N=80, Q=100, K=40) | kw
        assert budget.estimate_run(args["M"], args["N"], args["Q"], args["K"]).peak_bytes > base
    # the learning history alone: u, y, xi, noise-free y and one temporary of (K+1) M N floats
    e1, e2 = budget.estimate_run(4, 80, 1, 1000), budget.estimate_run(4, 80, 1, 2000)
    assert e2.parts["learning history"] - e1.parts["learning history"] == 5 * 1000 * 4 * 80 * 8 + 4 * 1000 * 4 * 8
    record("2 sizes", 2, 2)


def test_refusals_name_the_estimate_and_the_machine(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MASILC_MEMORY_LIMIT", str(300 * 2**20))      # this "machine" has 300 MiB
    cases = [
        (["run", write(tmp_path, N=3000, name="h.toml"), "--out", tmp_path / "o"], "needs an estimated"),
        (["run", write(tmp_path, K=10**8, name="k.toml"), "--out", tmp_path / "o"], "needs an estimated"),
        (["run", write(tmp_path, Q=10**6, N=50, name="q.toml"), "--out", tmp_path / "o"], "needs an estimated"),
        (["check", write(tmp_path, K=10**9, name="p.toml"), "--predict"], "needs an estimated"),
        (["run", write(tmp_path, K=2 * 10**9, name="t.toml"), "--out", tmp_path / "o"], "plant trials"),
    ]
    outcomes = []
    for argv, expect in cases:
        ok, detail = judge(argv, capsys, watch=tmp_path, expect=expect)
        ok = ok and ("MASILC_MEMORY_LIMIT" in detail or "plant trials" in detail) and "--allow-large" in detail
        outcomes.append((ok, detail))
    record("2 sizes", len(outcomes), sum(o[0] for o in outcomes))
    assert all(o[0] for o in outcomes), [o for o in outcomes if not o[0]]


def test_the_override_goes_on(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MASILC_MEMORY_LIMIT", str(50 * 2**20))       # below even the interpreter baseline
    p = write(tmp_path)
    ok1, _ = judge(["run", p, "--out", tmp_path / "a"], capsys, watch=tmp_path, expect="needs an estimated")
    from masilc.cli import main

    ok2 = main(["run", str(p), "--out", str(tmp_path / "b"), "--allow-large"]) == 0
    plant = masilc.MultiAgentSystem([masilc.LTVAgent([[0.5]], [1.0], [1.0])] * 2, horizon=10)
    problem = masilc.ILCProblem(np.ones(10), masilc.Topology([[0.0, 0.0], [-0.5, 0.5]], [0.8, 0.0]), 0.0)
    with pytest.raises(MasilcError, match="allow_large=True"):
        masilc.run(plant, problem, options=masilc.RunOptions(iterations=3))
    ok3 = masilc.run(plant, problem, options=masilc.RunOptions(iterations=3, allow_large=True)).iterations == 3
    record("2 sizes", 3, ok1 + ok2 + ok3)
    assert ok1 and ok2 and ok3


def _capped(argv, cap_bytes, cwd):
    exe = Path(sys.executable).with_name("masilc")

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (cap_bytes, cap_bytes))

    return subprocess.run([str(exe), *map(str, argv)], capture_output=True, text=True, timeout=120, cwd=cwd,
                          preexec_fn=limit)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["horizon", "count", "repeats", "iterations", "predict"])
def test_memory_bombs_under_an_address_space_cap(tmp_path, kind):
    """The issue's sizes, run by the real command under ulimit -v 3 GiB: refused before allocating."""
    if not Path(sys.executable).with_name("masilc").exists():
        pytest.skip("the masilc executable is not installed beside python")
    p = {"horizon": write(tmp_path, N=20000), "count": write(tmp_path, N=10, count=10**7),
         "repeats": write(tmp_path, Q=10**9), "iterations": write(tmp_path, K=10**9),
         "predict": write(tmp_path, K=10**9)}[kind]
    argv = ["check", p, "--predict"] if kind == "predict" else ["run", p, "--out", tmp_path / "out"]
    r = _capped(argv, 3 * 2**30, tmp_path)
    lines = r.stderr.splitlines()
    ok = (r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr and not (tmp_path / "out").exists()
          and any(w in r.stderr for w in ("needs an estimated", "plant trials", "topology.laplacian")))
    record("2 sizes", 1, ok)
    assert ok, (r.returncode, r.stderr[-500:])
