"""Shared fixtures for the masilc core tests.

Everything here is written from the paper's text (Example 1, eqs. 5.1-5.4;
Example 3, eqs. 5.9-5.10) and from eq. 2.1/3.1 directly, independently of
masilc's own code paths, so that tests can compare masilc against it.
"""

from __future__ import annotations

import os
import shutil
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from masilc import ILCProblem, LTVAgent, MultiAgentSystem, Topology
from masilc.system.nonlinear_formula import FormulaDynamics

# --------------------------------------------------------------------------
# pyproject's addopts ask pytest-xdist for two workers (-n 2 --dist loadfile --no-loadscope-reorder)


def pytest_addoption(parser):
    """Where pytest-xdist is missing (an environment without the test extra's latest additions),
    accept its two options from pyproject's addopts and run the tests in this one process."""
    try:
        import xdist  # noqa: F401
    except ImportError:
        group = parser.getgroup("xdist", "pytest-xdist is not installed: one process")
        # pytest keeps lower-case short options for plugins; _addoption is how pytest-xdist adds -n too
        group._addoption("-n", "--numprocesses", dest="numprocesses", default=None,
                         help="ignored: pytest-xdist is not installed")
        group._addoption("--dist", dest="dist", default="no", help="ignored: pytest-xdist is not installed")
        group._addoption("--no-loadscope-reorder", dest="loadscopereorder", action="store_false", default=True,
                         help="ignored: pytest-xdist is not installed")


def pytest_collection_modifyitems(config, items):
    """The files that hold a ``slow`` case first, the others after them in their folders' order.

    pyproject's addopts hand out whole files (``--dist loadfile``) in collection order
    (``--no-loadscope-reorder``; pytest-xdist would otherwise start the files with the most tests first,
    which leaves the long files of few tests, a wheel build or a Sphinx build, for the end, one worker
    running them while the other waits).  A long file started first runs beside the many short ones.
    """
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)     # stable: each file's own order is kept


# --------------------------------------------------------------------------
# Example 1 (eqs. 5.1-5.4), written out from the paper


def ex1_A(t):
    """A(t) of eqs. 5.1-5.4 (the same for all four agents), t = sample index."""
    return np.array([
        [1.0, 0.009, 0.0],
        [0.0, 1.0, 0.009],
        [-0.0540, -0.2711, 0.237 - 0.27 * np.exp(-2.0 * t)],
    ])


EX1_B = np.array([0.0, 0.0, 0.009])


def ex1_c(j, t):
    """c_j(t) of eqs. 5.1-5.4, j = 0..3 (agent j+1)."""
    e = np.exp(-2.0 * t)
    return np.array([
        [6.0, 30.0, 84.0 + 30.0 * e],
        [6.0, 30.0, 55.0 + 30.0 * e],
        [6.0, 30.0, 75.0 + 20.0 * e],
        [6.0, 25.0, 60.0 + 30.0 * e],
    ][j])


EX1_L = np.array([
    [0.4, -0.4, 0.0, 0.0],
    [-0.2, 0.7, -0.5, 0.0],
    [0.0, -0.2, 0.7, -0.5],
    [0.0, 0.0, -0.2, 0.2],
])
EX1_S = np.array([0.2, 0.0, 0.0, 0.2])


def ex1_reference(N=80, period=20.0):
    t = np.arange(1, N + 1)
    return 1.1 * np.sin(np.pi * t / period) + 0.25 * np.cos(np.pi * t / period)


# --------------------------------------------------------------------------
# Independent implementations of eq. 2.1 and eq. 3.1


#: A two-agent scenario of 6 samples, to which a test appends its own tables ([law], ...).
SMALL_SCENARIO = """
name = "small"
horizon = 6
iterations = 4
[reference]
values = [1, 1, 1, 1, 1, 1]
[topology]
laplacian = [[0, 0], [-0.5, 0.5]]
pinning = [0.8, 0]
[[agents]]
A = [[0.3]]
b = [1.0]
c = [1.0]
u0 = 0.0
count = 2
"""


def write_scenario(tmp_path, text) -> str:
    """Write a scenario's text to ``tmp_path / "s.toml"``; its path as a string."""
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def pair_scenario(name, horizon, iterations, reference, tables="", *, count=2) -> str:
    """A scenario's text: ``count`` agents x(t+1) = 0.5 x(t) + u(t), y = x, on one symmetric edge.

    The graph is ``laplacian = [[0.5, -0.5], [-0.5, 0.5]]`` with agent 1 pinned at 0.5 (for
    ``count = 2``).  ``reference`` is the body of the [reference] table (``values = [...]`` or
    ``expr = "..."``); ``tables`` is appended as written ([noise], [identification], ...), so
    that what a test is about stays in the test.
    """
    return f"""
name = "{name}"
horizon = {horizon}
iterations = {iterations}

[reference]
{reference}

[topology]
laplacian = [[0.5, -0.5], [-0.5, 0.5]]
pinning = [0.5, 0]

[[agents]]
A = [[0.5]]
b = [1]
c = [1]
count = {count}
""" + tables


#: Two agents and 5 samples, the smallest whole file (test_scenario, test_cli).
MINIMAL = pair_scenario("mini", 5, 3, "values = [1, 2, 3, 4, 5]")


def assert_check_and_run_refuse(tmp_path, capsys, text, message):
    """``masilc check`` and ``masilc run`` on the scenario ``text`` exit 2 with one stderr line holding
    ``message``, and the run writes no summary."""
    from masilc.cli import main

    path = write_scenario(tmp_path, text)
    assert main(["check", path]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert main(["run", path, "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out" / "summary.json").exists()


def write_toml(tmp_path, text, name="s.toml"):
    """Write ``text`` (dedented) to ``tmp_path / name``; the path."""
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


#: Two nonlinear agents (formulas) on a chain from the leader: the base of the nonlinear scenario tests.
NONLINEAR_SCENARIO = """
name = "nl"
horizon = 20
iterations = 3
[reference]
expr = "0.5*sin(pi*t/10)"
[topology]
adjacency = [[0, 0], [1, 0]]
pinning = [1, 0]
[[agents]]
count = 2
x0 = [0.0, 0.0]
nonlinear = { x = ["0.9*x1 + 0.1*x2", "0.8*x2 + 2*tanh(u/2)"], y = "x1 + k*x2", params = { k = 0.5 } }
"""


#: Two continuous formula kinds that the compiled-kernel tests share (numba compiles a kernel per formula text, once
#: per process, and keeps it on disk for the other test processes).  ARM: a robot-arm joint, Coulomb friction
#: smoothed by tanh and gravity by sin.  MIXED: nested libm calls, functions of t, powers; v drifts x1 past sin's
#: reduction range, w makes x3 overflow.
ARM = FormulaDynamics("x1", dx=["x2", "(u - b*x2 - fc*tanh(x2/0.01) - m*9.81*l*sin(x1))/(m*l**2 + Jm)"],
                      param_names=["m", "l", "Jm", "b", "fc"], dt=0.01, substeps=4)
MIXED = FormulaDynamics(     # v: a drift that takes x1 past sin's reduction range; w: x3 overflows
    "x1 + exp(-t/7)*x2 - 0.1*sin(x2)",
    dx=["x2 + 0.2*tan(0.1*x1) + v",
        "k*tanh(u) - c*x2*abs(x2) - exp(-t/50)*tanh(3*sin(x1) + cos(x2)) + log(1 + x1**2) - sqrt(abs(x3)) + u",
        "-x3 + x2**3 / (1 + x2**2) + w*x3*x3"],
    param_names=["k", "c", "v", "w"], dt=0.05, substeps=3)


#: Three agents on a chain pinned at agent 1, with a noise seed: the base of the [faults] tests.
FAULTY_SCENARIO = """
name = "faulty"
horizon = 5
iterations = 3

[reference]
values = [1, 2, 3, 4, 5]

[topology]
laplacian = [[0.0, 0.0, 0.0], [-0.5, 0.5, 0.0], [0.0, -0.5, 0.5]]
pinning = [0.5, 0, 0]

[[agents]]
A = [[0.5]]
b = [1]
c = [1]
count = 3

[noise]
seed = 4
"""


def stack_matrices(A_of_t, b_of_t, c_of_t, N):
    """Stack A(t), b(t) for t = 0..N-1 and c(t) for t = 1..N (eq. 2.1's T and T+)."""
    A = np.array([np.asarray(A_of_t(t), float) for t in range(N)])
    b = np.array([np.asarray(b_of_t(t), float).reshape(-1) for t in range(N)])
    c = np.array([np.asarray(c_of_t(t), float).reshape(-1) for t in range(1, N + 1)])
    return A, b, c


def lifted_by_products(A, b, c):
    """G of eq. 3.1 as products of A's: G[i, s] = c(i+1) A(i) A(i-1) ... A(s+1) b(s).

    ``A[t] = A(t)``, ``b[t] = b(t)`` for t = 0..N-1 and ``c[i] = c(i+1)``.
    """
    N, n = b.shape
    G = np.zeros((N, N))
    for i in range(N):
        for s in range(i + 1):
            Phi = np.eye(n)
            for p in range(s + 1, i + 1):  # Φ(i+1, s+1) = A(i) ... A(s+1), eq. 3.16
                Phi = A[p] @ Phi
            G[i, s] = c[i] @ Phi @ b[s]
    return G


def loop_simulate(A, b, c, x0, u):
    """Plain Python loop of eq. 2.1 for one agent and one trial: y[i] = y(i+1)."""
    N = len(u)
    x = np.array(x0, dtype=float).copy()
    y = np.empty(N)
    for t in range(N):
        x = A[t] @ x + b[t] * u[t]
        y[t] = c[t] @ x
    return y


def loop_simulate_all(mats, x0s, U):
    """U (B, M, N) -> Y (B, M, N) by looping over trials and agents."""
    U = np.asarray(U, float)
    Y = np.empty_like(U)
    for k in range(U.shape[0]):
        for j, ((A, b, c), x0) in enumerate(zip(mats, x0s)):
            Y[k, j] = loop_simulate(A, b, c, x0, U[k, j])
    return Y


def hand_error_map(G, h, P):
    """T = I - blkdiag(G_j diag(h_j)) (P kron I_N), built with explicit blocks."""
    M, N = h.shape
    blk = np.zeros((M * N, M * N))
    for j in range(M):
        blk[j * N:(j + 1) * N, j * N:(j + 1) * N] = G[j] @ np.diag(h[j])
    return np.eye(M * N) - blk @ np.kron(P, np.eye(N))


def assert_per_agent_equals_vectorised(law, state, plant, reference, topology, u0, iterations, *, rtol, atol):
    """Run ``law`` both ways on ``plant`` for ``iterations`` trials and compare the inputs each trial.

    The per-agent side gives agent j only its own state, input and output and ξ_j written out as
    eq. 3.12 (neighbours' output differences plus the pinned leader's error), independently of
    the library's consensus_error; the vectorised side is ``law.step`` with P e.
    """
    from masilc.laws.reciprocal import consensus_error

    M, N = plant.n_agents, plant.horizon
    agents = [law.agent_state(state, j) for j in range(M)]
    u = np.full((M, N), u0, dtype=float)
    u_ag = u.copy()
    for k in range(iterations):
        y = plant.run_trials(u[None])[0]
        u, state = law.step(state, k, u, y, consensus_error(y, reference, topology))
        y_ag = plant.run_trials(u_ag[None])[0]
        new = np.empty_like(u_ag)
        for j in range(M):
            idx, w = topology.neighbours(j)
            xi_j = w @ (y_ag[idx] - y_ag[j]) + topology.pinning[j] * (reference - y_ag[j])
            new[j], agents[j] = law.agent_step(agents[j], k, u_ag[j], y_ag[j], xi_j)
        u_ag = new
        np.testing.assert_allclose(u_ag, u, rtol=rtol, atol=atol)


def model_free_law(name, update):
    """A test law that needs no model (``needs = "none"``, not linear): u_{k+1} = ``update(k, u, ξ)``."""
    from masilc.laws.base import Law

    def step(self, state, k, u, y, xi):
        return update(k, u, xi), state

    return type(name, (Law,), {"name": name, "needs": "none", "linear": False, "step": step,
                               "init": lambda self, problem, model, *, safeguards=None: None})()


def run_model_free(plant, problem, law, iterations, **kwargs):
    """``masilc.run`` of a model-free ``law`` with no identification trials, no analysis."""
    from masilc import IdentificationSpec, RunOptions, run
    from masilc.identification.design import NoDesign

    return run(plant, problem, law=law, identification=IdentificationSpec(design=NoDesign()),
               options=RunOptions(iterations=iterations, analysis=False), **kwargs)


def drive(camp, respond, until=None):
    """Answer each input ``camp`` asks for with ``respond(trial, u)`` (trial: the campaign's trials so far)
    until it is done or has run ``until`` trials."""
    while not camp.done and (until is None or camp.trials < until):
        camp.record(respond(camp.trials, camp.next_input()))


def assert_resume_is_exact(make, respond, folder, cut, at_cut=None):
    """A campaign ``make(checkpoint)`` driven whole, and again cut after ``cut`` trials (a number, or a function
    of the whole run's history), closed and resumed from its checkpoint: the same inputs, outputs and supervision
    record to the bit.  ``at_cut(campaign)`` checks the cut campaign before it is closed.  (whole, resumed)."""
    from masilc.running.campaign import Campaign

    whole = make(folder / "a")
    drive(whole, respond)
    part = make(folder / "b")
    drive(part, respond, until=cut(whole.history()) if callable(cut) else cut)
    if at_cut is not None:
        at_cut(part)
    part.close()
    resumed = Campaign.resume(folder / "b")
    drive(resumed, respond)
    a, b = whole.history(), resumed.history()
    assert a.inputs.tobytes() == b.inputs.tobytes() and a.outputs.tobytes() == b.outputs.tobytes()
    assert a.metadata["supervision"] == b.metadata["supervision"]
    return a, b


@pytest.fixture(scope="session")
def helpers():
    """The independent reference implementations, as a namespace."""
    return SimpleNamespace(
        stack_matrices=stack_matrices,
        lifted_by_products=lifted_by_products,
        loop_simulate=loop_simulate,
        loop_simulate_all=loop_simulate_all,
        hand_error_map=hand_error_map,
        ex1_A=ex1_A,
        ex1_c=ex1_c,
        ex1_reference=ex1_reference,
    )


@pytest.fixture(scope="session")
def ex1():
    """Example 1 of the paper: 4 agents, N = 80, the Figure 1 topology, y_d, u0 = 0.1, x0 = 0."""
    N = 80
    mats = [stack_matrices(ex1_A, lambda t: EX1_B, lambda t, j=j: ex1_c(j, t), N) for j in range(4)]
    agents = [LTVAgent(A=ex1_A, b=EX1_B, c=(lambda t, j=j: ex1_c(j, t))) for j in range(4)]
    G = np.array([lifted_by_products(*m) for m in mats])
    iocp = np.array([[m[2][t] @ m[1][t] for t in range(N)] for m in mats])  # c(t+1) b(t)
    return SimpleNamespace(
        N=N, M=4, mats=mats, agents=agents, G=G, iocp=iocp,
        L=EX1_L.copy(), S=EX1_S.copy(), P=EX1_L + np.diag(EX1_S),
        topology=Topology(EX1_L, EX1_S),
        reference=ex1_reference(N), u0=0.1, x0s=[np.zeros(3)] * 4,
    )


@pytest.fixture
def ex1_plant(ex1):
    return MultiAgentSystem(ex1.agents, ex1.N)


# --------------------------------------------------------------------------
# Example 3: the Parrot AR yaw model (eqs. 5.7-5.10)


@pytest.fixture(scope="session")
def uav():
    """Example 3: continuous model of eq. 5.9, its ZOH at Ts = 0.05 (via expm), N = 20."""
    k, wn, zeta, Ts = 106.3128, 15.0994, 1.1002, 0.05
    Ac = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -wn ** 2, -2.0 * zeta * wn]])
    Bc = np.array([0.0, 0.0, k * wn ** 2])
    Cc = np.array([1.0, 0.0, 0.0])
    aug = np.zeros((4, 4))
    aug[:3, :3] = Ac
    aug[:3, 3] = Bc
    E = expm(aug * Ts)
    Ad, Bd = E[:3, :3], E[:3, 3]
    N = 20
    G = lifted_by_products(np.array([Ad] * N), np.array([Bd] * N), np.array([Cc] * N))
    return SimpleNamespace(
        k=k, wn=wn, zeta=zeta, Ts=Ts, Ac=Ac, Bc=Bc, Cc=Cc, Ad=Ad, Bd=Bd, N=N, M=4,
        G1=G, iocp=float(Cc @ Bd),
        agent=LTVAgent.from_continuous(Ac, Bc, Cc, Ts),
        topology=Topology(EX1_L, EX1_S),
        reference=ex1_reference(N, period=10.0), u0=0.03, noise_std=0.02,
    )


# --------------------------------------------------------------------------
# One `masilc reproduce` per test session, shared by the tests that read it


@pytest.fixture(scope="session")
def reproduced(tmp_path_factory):
    """(out_dir, report.json data) of one ``masilc reproduce --out DIR``.

    Under pytest-xdist the workers share one run: the first to take the lock runs it into the
    session's common temporary folder, the others wait for it and read the same folder.
    """
    import json

    from filelock import FileLock

    from masilc.cli import main

    if not os.environ.get("PYTEST_XDIST_WORKER"):     # one process: a folder of its own
        out = tmp_path_factory.mktemp("reproduce")
        assert main(["reproduce", "--out", str(out)]) == 0
    else:                                               # a worker: its basetemp's parent is this session's
        shared = tmp_path_factory.getbasetemp().parent
        out = shared / "reproduce"
        with FileLock(str(shared / "reproduce.lock")):
            if not (out / "report.json").is_file():
                out.mkdir(exist_ok=True)
                assert main(["reproduce", "--out", str(out)]) == 0
    return out, json.loads((out / "report.json").read_text())


def hidden_case(seed: int):
    """M agents with A(t) = A0 + D sin(w t) (ρ(A0) < 0.9), c(t) b(t) away from 0; a random spanning
    tree from one pinned agent plus random extra edges (Assumption 1 holds by construction)."""
    rng = np.random.default_rng(500 + seed)
    M = int(rng.integers(2, 5))
    N = int(rng.integers(12, 30))
    agents = []
    for _ in range(M):
        n = int(rng.integers(1, 4))
        A0 = rng.normal(size=(n, n))
        A0 *= rng.uniform(0.2, 0.9) / max(np.max(np.abs(np.linalg.eigvals(A0))), 1e-9)
        D = rng.normal(scale=0.05, size=(n, n))
        b, c = rng.normal(size=n), rng.normal(size=n)
        if abs(c @ b) < 0.3:
            b = b + (np.sign(c @ b) or 1.0) * 0.5 * c / (c @ c)
        w = rng.uniform(0.5, 2.0)
        agents.append(LTVAgent(lambda t, A0=A0, D=D, w=w: A0 + D * np.sin(w * t), b=b,
                               c=lambda t, c=c, w=w: c * (1 + 0.1 * np.cos(w * t))))
    order = rng.permutation(M)
    adj = np.zeros((M, M))
    pin = np.zeros(M)
    pin[order[0]] = rng.uniform(0.3, 0.8)
    for i, j in enumerate(order[1:], start=1):
        adj[j, order[rng.integers(0, i)]] = rng.uniform(0.2, 0.6)
    extra = (rng.random((M, M)) < 0.2) & ~np.eye(M, dtype=bool) & (adj == 0)
    adj[extra] = rng.uniform(0.05, 0.2, size=int(extra.sum()))
    t = np.arange(1, N + 1)
    ref = np.sin(2 * np.pi * t / N * rng.uniform(0.5, 2.0)) + 0.3 * rng.normal()
    return MultiAgentSystem(agents, N), ILCProblem(ref, Topology.from_adjacency(adj, pin), 0.0)


#: The system's Chromium (Debian's package) for the browser tests of report.html; nothing is downloaded.
CHROMIUM = os.environ.get("MASILC_CHROMIUM", "/usr/bin/chromium")
# As root Chromium needs --no-sandbox; the rest keep it off the (closed) network.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]


def require_browser():
    """Skip without playwright or Chromium; with ``CI=true`` fail instead, so CI cannot pass without them."""
    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package")
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        missing.append(f"Chromium at {CHROMIUM}")
    if missing:
        why = " and ".join(missing) + " not installed"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"browser test cannot run in CI: {why}")
        pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium for the module's tests."""
    require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()
