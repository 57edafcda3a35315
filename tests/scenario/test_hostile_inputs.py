"""Scenario inputs a hostile user may give: numbers the loader cannot hold (class 1), inputs that
are not regular files of bounded size (class 3), and the messages about them (class 9).

Every CLI case is judged by ``harden_cli.judge``: exit 2, one printable line on stderr naming the
problem, no traceback, the folder around ``--out`` unchanged.
"""

import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import masilc
from masilc import ILCProblem, LTVAgent, MasilcError, Safeguards, Topology
from masilc.scenario import MAX_SCENARIO_BYTES, ScenarioError, load_scenario

from harden_cli import judge, snapshot
from harden_counts import record

FULL = textwrap.dedent("""
    name = "full"
    horizon = 6
    iterations = 2
    tolerance = 1e-9

    [reference]
    values = [1, 2, 3, 4, 5, 6]

    [topology]
    laplacian = [[0.5, -0.5], [-0.5, 0.5]]
    pinning = [0.5, 0]

    [[agents]]
    A = [[0.5]]
    b = [1]
    c = [1]
    x0 = [0]
    u0 = 0.1
    count = 1

    [[agents]]
    continuous = { A = [[-1]], B = [1], C = [2], dt = 0.1 }
    u0 = [0, 0, 0, 0, 0, 0]

    [noise]
    kind = "truncated-gaussian"
    std = 0.01
    bound = 0.05
    seed = 1

    [identification]
    delta = 1.0
    repeats = 2

    [safety]
    input_limit = 100.0
    error_limit = 100.0
    """)

HUGE = "9" * 400

# (text to replace, field named in the message); each is tried with several bad values
NUMBER_FIELDS = [
    ("tolerance = 1e-9", "tolerance = {}", "tolerance"),
    ("values = [1, 2, 3, 4, 5, 6]", "values = [1, 2, {}, 4, 5, 6]", "reference.values[2]"),
    ("laplacian = [[0.5, -0.5], [-0.5, 0.5]]", "laplacian = [[{}, -0.5], [-0.5, 0.5]]", "topology.laplacian[0][0]"),
    ("pinning = [0.5, 0]", "pinning = [{}, 0]", "topology.pinning[0]"),
    ("A = [[0.5]]", "A = [[{}]]", "agents[0].A[0][0]"),
    ("b = [1]", "b = [{}]", "agents[0].b[0]"),
    ("c = [1]", "c = [{}]", "agents[0].c[0]"),
    ("x0 = [0]", "x0 = [{}]", "agents[0].x0[0]"),
    ("u0 = 0.1", "u0 = {}", "agents[0].u0"),
    ("u0 = [0, 0, 0, 0, 0, 0]", "u0 = [0, 0, {}, 0, 0, 0]", "agents[1].u0[2]"),
    ("dt = 0.1", "dt = {}", "agents[1].continuous.dt"),
    ("continuous = { A = [[-1]]", "continuous = {{ A = [[{}]]", "agents[1].continuous.A[0][0]"),
    ("std = 0.01", "std = {}", "noise.std"),
    ("bound = 0.05", "bound = {}", "noise.bound"),
    ("delta = 1.0", "delta = {}", "identification.delta"),
    ("input_limit = 100.0", "input_limit = {}", "safety.input_limit"),
    ("error_limit = 100.0", "error_limit = {}", "safety.error_limit"),
]
BAD_NUMBERS = [HUGE, "-" + HUGE, "1e300", "-1e300", "1e101"]

COUNTS = [HUGE, str(2**63), str(2**31), str(10**9)]
COUNT_FIELDS = [
    ("horizon = 6", "horizon = {}", ("horizon", "memory"), COUNTS),
    ("iterations = 2", "iterations = {}", ("iterations", "memory"), COUNTS),
    ("count = 1", "count = {}", ("count", "agents", "topology.laplacian"), COUNTS),
    ("repeats = 2", "repeats = {}", ("repeats", "memory", "trials"), COUNTS),
    ("seed = 1", "seed = {}", ("noise.seed",), [HUGE, str(2**63), "-1"]),
]


def write(folder: Path, text: str, name="s.toml") -> Path:
    p = folder / name
    p.write_text(text)
    return p


def test_the_full_template_is_valid(tmp_path):
    sc = load_scenario(write(tmp_path, FULL))
    assert sc.n_agents == 2 and sc.repeats == 2


@pytest.mark.parametrize("old, new, field", NUMBER_FIELDS, ids=[f[2] for f in NUMBER_FIELDS])
def test_numbers_the_loader_cannot_hold(tmp_path, capsys, old, new, field):
    assert old in FULL
    results = []
    for value in BAD_NUMBERS:
        path = write(tmp_path, FULL.replace(old, new.format(value), 1))
        ok, detail = judge(["check", path], capsys, watch=tmp_path, expect=field)
        ok = ok and HUGE not in detail            # the message never echoes the 400 digits
        results.append((value[:12], ok, detail))
    record("1 numbers", len(results), sum(ok for _, ok, _ in results))
    assert all(ok for _, ok, _ in results), [r for r in results if not r[1]]


@pytest.mark.parametrize("old, new, fields, values", COUNT_FIELDS, ids=[f[0].split()[0] for f in COUNT_FIELDS])
def test_counts_the_loader_cannot_hold(tmp_path, capsys, old, new, fields, values):
    results = []
    for value in values:
        path = write(tmp_path, FULL.replace(old, new.format(value), 1))
        commands = [["run", path, "--out", tmp_path / "out"]]
        if old.split()[0] not in ("iterations", "repeats") or int(value) > 2**31 - 1:
            commands.append(["check", path])   # check does not size a run, only the file
        for argv in commands:
            ok, detail = judge(argv, capsys, watch=tmp_path)
            ok = ok and any(f in detail for f in fields) and HUGE not in detail
            results.append((value[:12], argv[0], ok, detail))
    record("1 numbers", len(results), sum(r[2] for r in results))
    assert all(r[2] for r in results), [r for r in results if not r[2]]


@pytest.mark.parametrize("argv, expect", [
    (["--iterations", HUGE], "--iterations"),
    (["--iterations", str(10**12)], "--iterations"),
    (["--iterations", "-1"], "--iterations"),
    (["--seed", str(2**64)], "--seed"),
    (["--seed", "-3"], "--seed"),
])
def test_command_line_numbers(tmp_path, capsys, argv, expect):
    path = write(tmp_path, FULL)
    ok, detail = judge(["run", path, "--out", tmp_path / "out", *argv], capsys, watch=tmp_path, expect=expect)
    record("1 numbers", 1, ok)
    assert ok, detail


def test_api_numbers_the_loader_cannot_hold():
    huge = int(HUGE)
    topo = Topology([[0.0]], [1.0])
    cases = [
        lambda: ILCProblem([1.0, huge], topo, 0.0),
        lambda: ILCProblem([1.0, 2.0], topo, huge),
        lambda: ILCProblem(np.array([1.0, 2.0 + 1j]), topo, 0.0),
        lambda: ILCProblem(["1", "2"], topo, 0.0),
        lambda: ILCProblem([True, False], topo, 0.0),
        lambda: ILCProblem([[1.0], [1.0, 2.0]], topo, 0.0),
        lambda: Topology([[huge]], [1.0]),
        lambda: Topology([[0.0]], [huge]),
        lambda: Safeguards(input_limit=huge),
        lambda: Safeguards(error_limit=float("nan")),
        lambda: LTVAgent([[huge]], [1.0], [1.0]),
        lambda: LTVAgent([[0.5]], [1.0], [1.0], x0=[huge]),
        lambda: masilc.GaussianNoise(huge),
        lambda: masilc.plan_identification(0.0, huge, 1, n_agents=1, horizon=2),
        lambda: masilc.plan_identification(0.0, 1.0, huge, n_agents=1, horizon=2),
    ]
    outcomes = []
    for case in cases:
        try:
            case()
            outcomes.append(False)
        except MasilcError as exc:
            outcomes.append("\n" not in str(exc) and HUGE not in str(exc))
        except Exception:
            outcomes.append(False)
    record("1 numbers", len(outcomes), sum(outcomes))
    assert all(outcomes), outcomes


# -- class 3: a scenario is a regular file of bounded size -------------------------------------

def _alarm(seconds):
    def fail(signum, frame):
        raise TimeoutError("blocked")
    signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)


def test_inputs_that_are_not_files(tmp_path, capsys):
    cases = []
    cases.append((tmp_path, "is a directory"))
    cases.append((tmp_path / "missing.toml", "no such file"))
    cases.append((Path("/dev/zero"), "not a regular file"))
    cases.append((Path("/dev/urandom"), "not a regular file"))
    cases.append((Path("/dev/null"), "not a regular file"))
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    cases.append((fifo, "is a FIFO"))
    link = tmp_path / "link.toml"
    link.symlink_to("/dev/zero")
    cases.append((link, "not a regular file"))
    sock_path = tmp_path / "sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    cases.append((sock_path, "cannot read"))
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(MAX_SCENARIO_BYTES + 1)        # sparse: no disk used
    cases.append((big, "too large"))
    text_big = tmp_path / "textbig.toml"
    text_big.write_text(FULL + "# " + "x" * MAX_SCENARIO_BYTES + "\n")
    cases.append((text_big, "too large"))
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    cases.append((deep, "nested too deeply"))
    deep_table = tmp_path / "deeptable.toml"
    deep_table.write_text("x = " + "{a = " * 50_000 + "1" + "}" * 50_000 + "\n")
    cases.append((deep_table, "nested too deeply"))
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 10)
    cases.append((binary, "not UTF-8"))
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    cases.append((empty, "required key is missing"))
    long_int = tmp_path / "longint.toml"
    long_int.write_text(FULL.replace("horizon = 6", "horizon = " + "9" * 5000))
    cases.append((long_int, "invalid TOML"))
    unreadable = tmp_path / "unreadable.toml"
    unreadable.write_text(FULL)
    unreadable.chmod(0)
    if os.geteuid() != 0:
        cases.append((unreadable, "Permission denied"))
    results = []
    try:
        for path, expect in cases:
            _alarm(20)
            try:
                ok, detail = judge(["check", path], capsys, watch=tmp_path / "nothing", expect=expect)
            finally:
                signal.alarm(0)
            results.append((path.name, ok, detail))
    finally:
        sock.close()
    record("3 files", len(results), sum(r[1] for r in results))
    assert all(r[1] for r in results), [r for r in results if not r[1]]


def test_api_refuses_non_files_too(tmp_path):
    os.mkfifo(tmp_path / "f")
    for path in ("/dev/zero", tmp_path / "f"):
        with pytest.raises(ScenarioError, match="not a regular file"):
            load_scenario(path)
    record("3 files", 2, 2)


# -- class 9: messages ------------------------------------------------------------------------

def test_messages_are_one_printable_line(tmp_path, capsys):
    cases = []
    weird = tmp_path / "bad\nname\x1b[31m.toml"
    cases.append((["check", weird], "no such file"))
    weird_ok = tmp_path / "new\nline.toml"
    weird_ok.write_text(FULL.replace("horizon = 6", "horizon = 0"))
    cases.append((["check", weird_ok], "horizon"))
    ctrl = write(tmp_path, FULL.replace('name = "full"', 'name = "evil\\u001b[2J\\u0007\\u0000"'), "ctrl.toml")
    cases.append((["check", ctrl], "name"))
    cases.append((["run", ctrl, "--out", tmp_path / "o"], "name"))
    cases.append((["check", write(tmp_path, FULL.replace('name = "full"', 'name = "a\\nb"'), "nl.toml")], "name"))
    cases.append(([], "a command is required"))
    cases.append((["frobnicate"], "invalid choice"))
    cases.append((["run", write(tmp_path, FULL)], "--out"))
    results = []
    for argv, expect in cases:
        ok, detail = judge(argv, capsys, watch=tmp_path, expect=expect)
        results.append((argv, ok, detail))
    record("9 messages", len(results), sum(r[1] for r in results))
    assert all(r[1] for r in results), [r for r in results if not r[1]]


def test_the_installed_command_with_no_arguments(tmp_path):
    exe = Path(sys.executable).with_name("masilc")
    if not exe.exists():
        pytest.skip("the masilc executable is not installed beside python")
    p = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    ok = p.returncode == 2 and p.stdout == "" and len(p.stderr.splitlines()) == 1 and "Traceback" not in p.stderr
    record("9 messages", 1, ok)
    assert ok, (p.returncode, p.stdout, p.stderr)
