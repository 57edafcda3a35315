"""The ``masilc`` command line: it parses arguments and calls the library.

Exit status: 0 on success, 2 on a bad file, a bad argument or a problem
found while running (one line on stderr, no traceback), 130 after Ctrl-C
and 143 after SIGTERM (temporary files removed, results as they were).
Every message is one line of printable characters on stderr.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import warnings
from pathlib import Path

from masilc import __version__
from masilc._text import printable
from masilc.errors import AssumptionError, ConvergenceWarning, MasilcError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors exit 2 with one line too
        sub = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        self.exit(2, f"masilc: error: {printable(sub + message, 500)}\n")


class _Terminated(BaseException):
    """Raised by the SIGTERM handler, so that cleanup runs as after Ctrl-C."""


_signalled: list[int] = []   # signals received by this command


def _on_sigterm(signum, frame):
    _signalled.append(signum)
    raise _Terminated()


def _on_sigint(signum, frame):
    _signalled.append(signum)
    raise KeyboardInterrupt


def _raise_if_signalled() -> None:
    """At a safe point: a signal whose exception a library swallowed (e.g. in a ``__del__``) stops here."""
    if _signalled:
        raise _Terminated() if _signalled[0] == signal.SIGTERM else KeyboardInterrupt


def _quiet_unraisable(previous):
    def hook(unraisable):
        if isinstance(unraisable.exc_value, (KeyboardInterrupt, _Terminated)):
            return   # the signal is acted on at the next safe point
        previous(unraisable)
    return hook


def _say(kind: str, message) -> None:
    print(f"masilc: {kind}: {printable(message, 500)}", file=sys.stderr)


_warned: set[str] = set()   # warning messages already shown by this command


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """A Python warning (ours, numpy's, matplotlib's, ...) as one ``masilc: warning:`` line, each text once."""
    text = str(message).strip() or category.__name__
    if text not in _warned:
        _warned.add(text)
        _say("warning", text)


def build_parser() -> argparse.ArgumentParser:
    """The parser of the ``masilc`` command, with every subcommand (the CLI reference is generated from it)."""
    p = _Parser(prog="masilc", description="Distributed data-driven ILC of multi-agent systems "
                                           "with unknown input-output coupled parameters.")
    p.add_argument("--version", action="version", version=f"masilc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    r = sub.add_parser("run", help="identify the IOCPs and learn, from a scenario file",
                       description="Run identification, then learning, and write summary.json, "
                                   "history.npz and PNG figures into DIR.")
    r.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file (or the name of a built-in one)")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    r.add_argument("--seed", type=int, metavar="S", help="seed of every random draw: noise and [faults] (overrides the file)")
    r.add_argument("--keep", default="all", metavar="POLICY",
                   help="full signals kept in history.npz: all (default), last, or an integer k "
                        "(every k-th iteration and the last); per-iteration summaries are always kept")
    r.add_argument("--allow-large", action="store_true",
                   help="run even if the estimated memory exceeds what this machine has")

    c = sub.add_parser("check", help="validate a scenario file and print its convergence figures",
                       description="Validate SCENARIO; print M, N, rho, the spectral radius and whether "
                                   "Assumption 1 and the paper's condition hold. Exit 0 if valid, 2 if not.")
    c.add_argument("scenario", metavar="SCENARIO")
    c.add_argument("--predict", action="store_true",
                   help="also identify the scenario's simulated agents as the run will, run the law's first "
                        "step on them as a validation trial, and predict the learning: asymptotic rate, ||T||_2 "
                        "and the true error after K iterations as a band over plants within the model error")
    c.add_argument("--probes", type=int, metavar="N",
                   help="with --predict: plant trials at most that the forecast spends along the path the run "
                        "takes, to fit its stand-in plants (default 4; 0: none, the band is then on linear plants "
                        "drawn within the model error)")
    c.add_argument("--allow-large", action="store_true",
                   help="go on even if the estimated memory exceeds what this machine has")

    cp = sub.add_parser("compare", help="run several learning laws on the same plant and compare their cost",
                        description="Run each law of --laws on SCENARIO's plant with the same noise seed and "
                                    "write comparison.json, comparison.md and comparison.png into DIR.")
    cp.add_argument("scenario", metavar="SCENARIO")
    cp.add_argument("--laws", required=True, metavar="LIST",
                    help="comma-separated law kinds, each optionally with :name=value, e.g. paper,p-type:gain=2,auto")
    cp.add_argument("--out", required=True, metavar="DIR")
    cp.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    cp.add_argument("--seed", type=int, metavar="S", help="seed of every random draw: noise and [faults] (overrides the file)")
    cp.add_argument("--tolerance", type=float, metavar="TOL",
                    help="for 'total trials to tolerance' (default: the file's tolerance, else 1e-3)")

    sw = sub.add_parser("sweep", help="run a study: a base scenario and a grid of overrides, on Dask",
                        description="Run every point of STUDY (a base scenario plus a [grid] of dotted-key "
                                    "overrides) on Dask distributed; write DIR/results.parquet, results.csv "
                                    "and figure.png. Points already in the table are not run again.")
    sw.add_argument("study", metavar="STUDY", help="study TOML file")
    sw.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if it holds a table)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="address of a running Dask scheduler "
                                                             "(default: an embedded LocalCluster)")
    sw.add_argument("--workers", type=int, metavar="N", help="workers of the embedded cluster (default: cores; at most 4 per core)")
    sw.add_argument("--retry-failed", action="store_true", help="run the points recorded as failed again")
    rb = sub.add_parser("robustness", help="sweep a fault intensity for each law: final error and trials to tolerance",
                        description="For packet loss on every link (0, 10, 20, 30 %) and an initial-state shift "
                                    "(std 0, 0.01, 0.05), run each law of --laws on SCENARIO and write "
                                    "robustness.json, robustness.md and robustness.png into DIR.")
    rb.add_argument("scenario", metavar="SCENARIO")
    rb.add_argument("--out", required=True, metavar="DIR")
    rb.add_argument("--laws", default="paper", metavar="LIST",
                    help="comma-separated law kinds as for compare (default: paper)")
    rb.add_argument("--faults", metavar="LIST",
                    help="faults to sweep, optionally with levels: packet_loss=0:0.1:0.2,initial_shift "
                         "(default: both, with the levels above)")
    rb.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    rb.add_argument("--seed", type=int, metavar="S", help="seed of every random draw: noise and [faults] (overrides the file)")
    rb.add_argument("--tolerance", type=float, metavar="TOL", help="default: the file's tolerance, else 1e-3")

    ag = sub.add_parser("agent", help="run one agent of a scenario as its own process, over Zenoh (masilc[deploy])",
                        description="Run agent J alone: its plant, identification, law and checkpoint; it "
                                    "exchanges outputs with its neighbours over Zenoh.")
    ag.add_argument("scenario", metavar="SCENARIO")
    ag.add_argument("--agent", required=True, type=int, metavar="J", help="the agent, 1..M")
    ag.add_argument("--out", required=True, metavar="DIR", help="its folder (checkpoint and results); "
                    "an existing one is resumed")
    ag.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447+J-1, loopback only)")
    ag.add_argument("--connect", action="append", metavar="ENDPOINT",
                    help="endpoint of a neighbour or router (default: the neighbours' default endpoints)")
    ag.add_argument("--plant", metavar="MODULE:FUNCTION",
                    help="the agent's own plant, a function u_j (N,) -> y_j (N,) (default: its simulator)")
    ag.add_argument("--run-id", metavar="ID", help="the run's id, the same for every agent "
                    "(default: from the scenario, seed and K)")
    ag.add_argument("--config", metavar="ZENOH_CONFIG", help="Zenoh JSON5 configuration (TLS, "
                    "authentication, router, access control)")
    ag.add_argument("--deadline", type=float, metavar="SECONDS", help="wait at most this long for the "
                    "neighbours' outputs of an iteration; a later one counts as lost ([faults] policy)")
    ag.add_argument("--timeout", type=float, default=600.0, metavar="SECONDS",
                    help="without --deadline, give up after waiting this long (default 600)")
    ag.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    ag.add_argument("--seed", type=int, metavar="S", help="seed of every random draw: noise and [faults] (overrides the file)")
    ag.add_argument("--no-sync", action="store_true", help="do not force checkpoint files to the disk (a killed "
                    "agent still resumes; a power cut may lose them)")
    ag.add_argument("--share", metavar="HOW", help="how the supervisor's max-consensus travels, the same for every "
                    "agent: broadcast (one round on the run-wide key space; every agent must reach every other) or "
                    "flood (along the graph, diameter rounds, neighbours only; the default)")
    co = sub.add_parser("coordinate", help="serve law auto's commissioning to agents started with masilc agent "
                        "(masilc[deploy])", description="Gather what the agents' choice needs (law auto), make "
                        "it as masilc run makes it and reply to every agent; it never computes an agent's update.")
    co.add_argument("scenario", metavar="SCENARIO")
    co.add_argument("--out", required=True, metavar="DIR", help="its folder (coordinator.json)")
    co.add_argument("--listen", action="append", metavar="ENDPOINT",
                    help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7446, loopback only); each agent "
                    "gives it as one of its --connect")
    co.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint of an agent or router")
    co.add_argument("--run-id", metavar="ID", help="the agents' run id (default: from the scenario, seed and K)")
    co.add_argument("--config", metavar="ZENOH_CONFIG", help="Zenoh JSON5 configuration (as for masilc agent)")
    co.add_argument("--timeout", type=float, default=600.0, metavar="SECONDS",
                    help="give up when the agents have not all finished after this long (default 600)")
    co.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    co.add_argument("--seed", type=int, metavar="S", help="as the agents' --seed")
    dp = sub.add_parser("deploy", help="run every agent as its own process on this machine, over Zenoh, "
                        "and merge their results", description="Launch the M agents of a scenario as "
                        "processes (Zenoh peers on loopback) and write the usual result set.")
    dp.add_argument("scenario", metavar="SCENARIO")
    dp.add_argument("--out", required=True, metavar="DIR")
    dp.add_argument("--iterations", type=int, metavar="K", help="learning iterations (overrides the file)")
    dp.add_argument("--seed", type=int, metavar="S", help="seed of every random draw: noise and [faults] (overrides the file)")
    dp.add_argument("--deadline", type=float, metavar="SECONDS",
                    help="each agent's wait for its neighbours per iteration (default: wait)")
    dp.add_argument("--timeout", type=float, default=600.0, metavar="SECONDS",
                    help="without --deadline, an agent gives up after waiting this long (default 600)")
    dp.add_argument("--restarts", type=int, default=3, metavar="R",
                    help="agents killed by a signal are restarted from their checkpoint, R times in all")
    dp.add_argument("--no-sync", action="store_true", help="the agents do not force checkpoint files to the disk")
    dp.add_argument("--share", metavar="HOW", help="how the supervisor's max-consensus travels: broadcast "
                    "(one round; every agent connects to every other) or flood (along the graph; the default)")
    dp.add_argument("--gather", nargs="+", metavar="AGENT_DIR",
                    help="start nothing: merge the folders of agents that ran elsewhere (masilc agent --out)")
    rp = sub.add_parser("reproduce", help="reproduce the paper's Examples 1-3 (figures and report)",
                        description="Run the paper's three examples from the shipped scenarios and write "
                                    "Figures 2-10 and report.md into DIR.")
    rp.add_argument("--out", required=True, metavar="DIR")

    sub.add_parser("scenarios", help="list the shipped scenarios, one line each",
                   description="List the scenario files shipped with masilc (usable by name wherever a "
                               "SCENARIO is asked for), each with its description.")
    return p


_build_parser = build_parser


def _scenario_path(arg: str) -> Path:
    """A scenario file, or the shipped scenario of that name; a name that is neither gets a suggestion."""
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.scenario import ScenarioError, builtin_scenario_path, builtin_scenarios

    path = Path(arg)
    if path.exists() or path.is_symlink():
        return path
    shipped = builtin_scenarios()
    if arg in shipped:
        return builtin_scenario_path(arg)

    import difflib   # start-up: ~0.03 s, only for a name that is neither a file nor a shipped scenario

    close = difflib.get_close_matches(path.stem if path.suffix == ".toml" else arg, shipped, n=2, cutoff=0.6)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    raise ScenarioError(f"{arg}: no such file, and no shipped scenario of that name{hint} "
                        "(masilc scenarios lists them)")


def _cmd_scenarios(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.scenario import builtin_scenario_descriptions

    shipped = builtin_scenario_descriptions()
    width = max(map(len, shipped))
    for name, text in shipped.items():
        print(f"{name:<{width}}  {printable(text, 200)}")
    return 0


def _progress(total: int, desc: str, identification: int = 0):
    """A tqdm bar of plant trials on a terminal, nothing otherwise; returns (callback, close).

    ``total`` learning iterations follow ``identification`` trials.  The bar
    names the phase; it moves after each batch of trials the run sends (the
    identification's trials go in few large batches: splitting them would
    change the numbers' rounding), and per iteration while learning.
    """
    if not sys.stderr.isatty():
        return None, lambda: None
    from tqdm import tqdm   # start-up: tqdm (~0.08 s) is loaded where a progress bar is shown

    phase = f"{desc}: identification, {identification:,} plant trials" if identification else f"{desc}: learning"
    bar = tqdm(total=identification + total, desc=phase, unit="trial", file=sys.stderr, leave=False)

    def callback(k, emax):
        bar.n = min(identification + k + 1, bar.total)
        if k == 0 and identification:
            bar.set_description(f"{desc}: learning", refresh=False)
        bar.set_postfix(error=f"{float(emax.max()):.3g}", refresh=False)
        bar.refresh()

    return callback, bar.close


def _status(text: str) -> None:
    """One progress line on stderr, on a terminal only."""
    if sys.stderr.isatty():
        print(f"masilc: {printable(text, 300)}", file=sys.stderr, flush=True)


def _html_available() -> bool:
    """Whether report.html can be written; if not, say why on stderr."""
    # start-up: the reports load jinja2 and plotly (optional) where a page is written
    from masilc.reports import html_available

    if html_available():
        return True
    print("masilc: note: report.html not written: plotly and jinja2 are needed (pip install 'masilc[html]')",
          file=sys.stderr)
    return False


def _cmd_run(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.experiment import experiment
    from masilc.reports import write_run_report
    from masilc.results import write_run_outputs
    from masilc.scenario import load_scenario

    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc._validation import positive_int
    from masilc.running.budget import check, estimate_run

    K = None if args.iterations is None else positive_int(args.iterations, "--iterations", minimum=0)
    if args.seed is not None:
        positive_int(args.seed, "--seed", minimum=0, maximum=2**63 - 1)
    scenario = load_scenario(_scenario_path(args.scenario), allow_large=args.allow_large)
    K = scenario.iterations if K is None else K
    keep = _keep_policy(args.keep)
    check(estimate_run(scenario.n_agents, scenario.horizon, scenario.repeats, K,
                       state=max(a.state_size for a in scenario.agents), keep=keep,
                       needs=getattr(getattr(scenario, "law", None), "needs", "iocp")),
          allow_large=args.allow_large, option="--allow-large")
    from masilc._io import ResultSet   # start-up: a command imports only what it runs (tests/package/test_startup.py)

    out = Path(args.out)
    rs = ResultSet(out, option="--out").claim()   # writable, and ours, before computing
    try:
        exp = experiment(scenario, iterations=K, seed=args.seed)
        callback, close = _progress(K + 1, scenario.name, identification=exp.design.n_trials(scenario.horizon))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            try:
                history = exp.run(
                    callback=callback, keep=keep, allow_large=args.allow_large)
            finally:
                close()
            html = _html_available()

            def also(folder, summary):
                if html:
                    write_run_report(history, folder / "report.html", name=scenario.name, summary=summary)
                _raise_if_signalled()   # last safe point before the set is published

            summary = write_run_outputs(history, out, name=scenario.name, result_set=rs, also=also)
    finally:
        rs.release()
    for w in caught:
        _show_warning(w.message, w.category, w.filename, w.lineno)
    meta = history.metadata
    if meta["stop_reason"] in ("input_limit", "error_limit", "non_finite_input", "diverging", "supervision"):
        print(f"masilc: warning: learning stopped after iteration {history.iterations}: {meta['stop_detail']}",
              file=sys.stderr)
    final = max((v if v is not None else float("inf")) for v in summary["final_error_max"])
    print(f"{scenario.name}: M = {summary['agents']}, N = {summary['horizon']}, K = {summary['iterations']}, "
          f"{summary['identification_trials']} identification + {summary['learning_trials']} learning trials; "
          f"final max |e| = {final:.4g}; results in {out}")
    return 0


def _keep_policy(text: str):
    """--keep: "all", "last" or an integer k >= 1."""
    if text in ("all", "last"):
        return text
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise MasilcError(f"--keep: expected all, last or an integer k >= 1, got {text!r}")
    return k


def _cmd_check(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.scenario import load_scenario

    if args.probes is not None and (not args.predict or args.probes < 0):
        raise MasilcError(f"--probes: expected an integer >= 0 with --predict, got {args.probes}"
                          + ("" if args.predict else " without --predict"))
    scenario = load_scenario(_scenario_path(args.scenario), check_reachable=False, allow_large=args.allow_large)
    if args.predict:   # sized before anything is printed or allocated
        # start-up: a command imports only what it runs (tests/package/test_startup.py)
        from masilc.running.budget import check, estimate_prediction

        check(estimate_prediction(scenario.n_agents, scenario.horizon, scenario.iterations,
                                  state=max(a.state_size for a in scenario.agents)),
              allow_large=args.allow_large, option="--allow-large")
    topo = scenario.topology
    missing = topo.unreachable()
    rho, srad = topo.rho, topo.spectral_radius
    print(f"scenario: {scenario.name} ({printable(scenario.source)})")
    print(f"agents M = {scenario.n_agents}, horizon N = {scenario.horizon}, iterations K = {scenario.iterations}")
    nonlinear = sum(not hasattr(a, "lifted") for a in scenario.agents)
    if nonlinear:
        print(f"nonlinear agents: {nonlinear} of {scenario.n_agents}; no true model to check against: identification "
              "measures the linearisation of the trials around the base input")
        print(_first_markov_line(scenario))
    print(f"noise: {_noise_text(scenario)}")
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.experiment import design_for

    design = design_for(scenario.law, scenario.identification)
    if design.method == "none":
        why = "" if scenario.identification.method == "none" else f" (law {scenario.law.name} reads no model)"
        print(f"identification: method none, 0 plant trials{why}")
    else:
        bound = "at most " if design.method == "auto" else ""
        print(f"identification: method {design.method}, delta in [{scenario.delta.min():g}, {scenario.delta.max():g}], "
              f"Q = {scenario.repeats}, {bound}{design.n_trials(scenario.horizon)} plant trials")
    print(f"law: {scenario.law.describe()}")
    print(f"rho = ||I - P||_2 = {rho:.4f}")
    print(f"spectral radius of I - P = {srad:.4f}")
    if missing:
        print("Assumption 1 (leader reaches every agent): violated, unreachable agent(s) "
              + ", ".join(str(j + 1) for j in missing))
    else:
        print("Assumption 1 (leader reaches every agent): holds")
    print(f"paper's condition rho < 1: {'holds' if rho < 1 else 'fails'}")
    print(f"asymptotic condition spectral radius < 1 (exact IOCPs): {'holds' if srad < 1 else 'fails'}")
    if missing:
        raise AssumptionError("Assumption 1 violated: the leader cannot reach agent(s) "
                              + ", ".join(str(j + 1) for j in missing))
    if scenario.faults is not None:
        # start-up: a command imports only what it runs (tests/package/test_startup.py)
        from masilc.scenario_faults import check_report, identification_report

        for line in check_report(scenario):
            print(line)
        trials = 0 if design.method == "none" else design.n_trials(scenario.horizon)
        for line in identification_report(scenario, trials):
            print(line)
    if args.predict:
        _print_prediction(scenario, args.probes)
        if scenario.identification.design.method == "auto":
            _print_auto_identification(scenario)
    return 0


#: Most agent-steps M·N·(N+1) of the noise-free N-step identification ``masilc check`` runs on nonlinear agents.
CHECK_MARKOV_MAX_WORK = 20_000_000


def _first_markov_line(scenario) -> str:
    """The first Markov parameters ∂y(t+1)/∂u(t) of the file's agents around u0, measured by the N-step
    design (eq. 3.6) on the agents without noise or faults, in one line; an
    :class:`~masilc.errors.IdentificationError` naming the agent and t when one is zero (a relative degree
    of 2 or more: Assumption 2 fails, and the run would stop after its identification trials)."""
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.errors import IdentificationError
    from masilc.identification import identify          # start-up: check of a linear file does not need it
    from masilc.system.simulator import MultiAgentSystem

    M, N = scenario.n_agents, scenario.horizon
    if M * N * (N + 1) > CHECK_MARKOV_MAX_WORK:
        return (f"first Markov parameters: not measured here (M*N*(N+1) = {M * N * (N + 1):,} agent-steps, more than "
                f"{CHECK_MARKOV_MAX_WORK:,}); the run's identification checks them")
    plant = MultiAgentSystem(scenario.agents, N, backend="numpy")
    try:
        g = identify(plant, scenario.u0, scenario.delta).iocp
    except IdentificationError as exc:
        raise IdentificationError(f"{exc}; measured by check on the noise-free agents around u0, before any "
                                  "run") from None
    j, t = divmod(int(abs(g).argmin()), N)
    return (f"first Markov parameters dy(t+1)/du(t) around u0 (noise-free, {N + 1} simulated trials): "
            f"min |g| = {abs(g[j, t]):.3g} (agent {j + 1}, t = {t}), max |g| = {abs(g).max():.3g}")


def _noise_text(scenario) -> str:
    """The noise model in words: "none", or its kind and figures with the seed ("drawn afresh" without one)."""
    params = dict(scenario.noise.params())
    kind = params.pop("kind")
    if kind == "none":
        return "none"
    figures = ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in params.items())
    seed = f"seed {scenario.seed}" if scenario.seed is not None else "no seed (drawn afresh at every run)"
    return f"{kind}, {figures}, {seed}" if figures else f"{kind}, {seed}"


def _print_prediction(scenario, probes: int | None = None) -> None:
    """The scenario's identification on its simulated agents (its noise and seed), then the law's analysis and
    forecast band, with the law's first step run on them as the validation trial."""
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.experiment import experiment
    from masilc.identification.design import NStepDesign, run_design
    from masilc.tuning.prediction import PROBE_TRIALS, prediction_lines

    design = scenario.identification.design if scenario.identification is not None else None
    if design is None or getattr(scenario.law, "needs", "iocp") == "none":
        design = NStepDesign(delta=scenario.delta, repeats=scenario.repeats)
    bound = "up to " if design.method == "auto" else ""
    _status(f"predicting: the identification on the simulated agents ({bound}{design.n_trials(scenario.horizon):,} "
            "trials), one validation trial and the probe trials, then the forecast")
    plant = scenario.plant()
    ident = run_design(design, plant, scenario.u0)
    linearised = "; nonlinear agents: their linearisation around u0" if not getattr(plant, "linear", True) else ""
    n_probes = PROBE_TRIALS if probes is None else probes
    print(f"prediction (the scenario's identification on its simulated agents, noise seed {scenario.seed}: "
          f"{ident.trials} trials, one validation trial and at most {n_probes} probe trial"
          f"{'' if n_probes == 1 else 's'} along the run's path{linearised}):")
    run = experiment(scenario)      # the law, limits and supervision of `masilc run`

    def runner(stand_in, law):
        return run.run(plant=stand_in, model=ident, law=law, stop_at_tolerance=False, analysis=False)

    for line in prediction_lines(run.law, scenario.problem(), ident, scenario.iterations,
                                 safeguards=scenario.safeguards, tolerance=scenario.tolerance, plant=plant,
                                 runner=runner, **({} if probes is None else {"probes": probes})):
        print(line)


def _print_auto_identification(scenario) -> None:
    """What ``method = "auto"`` will choose on the scenario's simulated plant (its own noise and seed)."""
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.identification.design import run_design

    ident = run_design(scenario.identification.design, scenario.plant(), scenario.u0)
    d = ident.details
    seed = "no noise" if scenario.noise.params()["kind"] == "none" else \
        f"noise seed {scenario.seed}" if scenario.seed is not None else "noise drawn afresh"
    full = scenario.horizon + 1
    cost = f"instead of N + 1 = {full}" if ident.trials < full else "(N + 1, as the paper's design)"
    print(f"identification auto (on the simulated agents, {seed}): {d['design']}, "
          f"{ident.trials} plant trials {cost}, band w = {d['bandwidth']}, online refinement: {d['refine']}")
    print(f"  why: {d['reason']}")


def _scenario_and_iterations(args):
    """The scenario of a compare/robustness command and its K, with --iterations, --seed and --tolerance checked."""
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.scenario import load_scenario

    scenario = load_scenario(_scenario_path(args.scenario))
    K = scenario.iterations if args.iterations is None else args.iterations
    if K < 0:
        raise MasilcError(f"--iterations: must be >= 0, got {K}")
    if args.seed is not None and args.seed < 0:
        raise MasilcError(f"--seed: must be >= 0, got {args.seed}")
    if args.tolerance is not None and not (math.isfinite(args.tolerance) and args.tolerance > 0):
        raise MasilcError(f"--tolerance: must be a finite number > 0, got {args.tolerance}")
    return scenario, K


def _g(x) -> str:
    """A result number for a summary line (None: beyond the float range)."""
    return "beyond the float range" if x is None else f"{x:.3g}"


def _publish_study(out: Path, compute, write_report):
    """Claim ``--out``, run ``compute(folder, progress)`` into its staging folder, add report.html when
    plotly is installed (``write_report(path, result)``), and publish the files as one set.

    Returns ``(result, html_written)``.
    """
    from masilc._io import ResultSet   # start-up: a command imports only what it runs (tests/package/test_startup.py)

    progress = (lambda text: print(f"masilc: running {text}", file=sys.stderr)) if sys.stderr.isatty() else None
    rs = ResultSet(out, option="--out").claim()   # the files are published together
    try:
        try:
            result = compute(rs.path(""), progress)
            html = _html_available()
            if html:
                write_report(rs.path("report.html"), result)
        except OSError as exc:
            raise rs.translate(exc) from None
        _raise_if_signalled()
        rs.publish()
    finally:
        rs.release()
    return result, html


def _cmd_robustness(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.compare import parse_law_list
    from masilc.robustness import parse_sweeps, robustness

    scenario, K = _scenario_and_iterations(args)
    sweeps = parse_sweeps(args.faults)
    laws = parse_law_list(args.laws, iterations=max(K, 1), tolerance=args.tolerance or scenario.tolerance)
    out = Path(args.out)

    def report(path, result):
        # start-up: the reports load jinja2 and plotly (optional) where a page is written
        from masilc.reports import write_robustness_report

        write_robustness_report(path, result)

    result, html = _publish_study(out, lambda folder, progress: robustness(
        scenario, laws, folder, sweeps=sweeps, iterations=K, seed=args.seed, tolerance=args.tolerance,
        progress=progress), report)
    print(f"robustness of {scenario.name}: {len(result['rows'])} runs; robustness.json, robustness.md"
          + (", robustness.png and report.html" if html else " and robustness.png") + f" in {out}")
    for r in result["rows"]:
        if r.get("error"):
            print(f"  {r['fault']} = {r['level']:g}, {r['law']}: failed: {r['error']}")
            continue
        print(f"  {r['fault']} = {r['level']:g}, {r['law']}: final true max|e| = {_g(r['error_max_final_true'])}, "
              f"trials to tolerance: {r['trials_to_tolerance'] if r['trials_to_tolerance'] is not None else 'never'}")
    return 0


def _cmd_compare(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.compare import compare, parse_law_list

    scenario, K = _scenario_and_iterations(args)
    laws = parse_law_list(args.laws, iterations=max(K, 1), tolerance=args.tolerance or scenario.tolerance)
    out = Path(args.out)

    def report(path, result):
        # start-up: the reports load jinja2 and plotly (optional) where a page is written
        from masilc.reports import write_compare_report

        write_compare_report(path, result)

    result, html = _publish_study(out, lambda folder, progress: compare(
        scenario, laws, folder, iterations=K, seed=args.seed, tolerance=args.tolerance, progress=progress), report)
    print(f"compared {len(result['laws'])} laws on {scenario.name}: comparison.json, comparison.md"
          + (", comparison.png and report.html" if html else " and comparison.png") + f" in {out}")
    for r in result["laws"]:
        if "failed" in r:
            print(f"  {r['law']}: failed: {r['failed']}")
            continue
        reach = r["trials_to_tolerance"]
        print(f"  {r['law']}: {r['identification_trials']} identification + {r['learning_trials']} learning trials; "
              f"tolerance {result['tolerance']:g} " + (f"after {reach} trials" if reach is not None else "not reached")
              + f"; true max|e| at K {_g(r['error_max_final_true'])}; {r['stop_reason']}")
    return 0


def _cmd_sweep(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.study.spec import load_study
    from masilc.study.sweep import TABLE, check_options, sweep

    check_options(args.scheduler, args.workers)
    study = load_study(args.study)
    _interrupt_note[:] = [f"the points finished so far are kept in {Path(args.out) / TABLE}; "
                          "run the same sweep again to resume"]
    res = sweep(study, args.out, scheduler=args.scheduler, workers=args.workers, retry_failed=args.retry_failed)
    stale = f", {res.stale} stale (run from another base) run again" if res.stale else ""
    print(f"{study.name}: {study.n_points} points, {res.ran} run now in {res.seconds:.1f} s "
          f"({res.failed} failed{stale}), {res.skipped} already in the table; results in {res.table} and {res.csv}"
          + (f", figure {res.figure}" if res.figure else ""))
    if res.all_failed:
        first = next(r for r in res.rows if r.get("status") != "ok" and r.get("error"))
        raise MasilcError(f"every point of the study failed; the reasons are in {res.table} "
                          f"(first: {first['error']})")
    return 0


def _deploy_launch():
    """masilc.deploy.launch, or a clear error when eclipse-zenoh (the deploy extra) is not installed."""
    try:
        import zenoh  # noqa: F401   optional: eclipse-zenoh, the deploy extra
    except ImportError:
        raise MasilcError("this command runs agents over Zenoh and needs eclipse-zenoh "
                          "(pip install 'masilc[deploy]')") from None
    import masilc.deploy.launch as launch   # start-up: a command imports only what it runs (tests/package/test_startup.py)
    return launch


def _cmd_agent(args) -> int:
    run_agent = _deploy_launch().run_agent

    facts = run_agent(_scenario_path(args.scenario), args.agent, args.out, listen=args.listen,
                      connect=args.connect, plant=args.plant, run_id=args.run_id, config=args.config,
                      deadline=args.deadline, timeout=args.timeout, iterations=args.iterations, seed=args.seed,
                      sync=not args.no_sync, **({} if args.share is None else {"share": args.share}))
    m = facts["messages"]
    print(f"agent {args.agent}: {facts['iterations']} iterations ({facts['stop_reason']}), "
          f"{facts['plant_trials']} plant trials; messages sent {m['sent']}, received {m['received']}, "
          f"ignored {sum(m['ignored'].values())}; results in {args.out}")
    return 0


def _cmd_coordinate(args) -> int:
    run_coordinator = _deploy_launch().run_coordinator

    facts = run_coordinator(_scenario_path(args.scenario), args.out, listen=args.listen, connect=args.connect,
                            run_id=args.run_id, config=args.config, timeout=args.timeout,
                            iterations=args.iterations, seed=args.seed)
    sent = sum(d["bytes_sent"] for d in facts["by_kind"].values())
    got = sum(d["bytes_received"] for d in facts["by_kind"].values())
    final = facts["final"] or {}
    print(f"coordinator of {facts['run_id']}: {facts['rounds']} commissioning rounds, {got} bytes received, "
          f"{sent} bytes sent; law in charge at the end: {(final.get('law') or {}).get('kind')}; "
          f"record in {args.out}")
    return 0


def _cmd_deploy(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc._io import ResultSet   # start-up: a command imports only what it runs (tests/package/test_startup.py)
    launch = _deploy_launch()
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.deploy.merge import commissioning_facts, deploy_facts, merge_history, read_agent
    from masilc.reports import write_run_report
    from masilc.results import write_run_outputs

    COORDINATOR, deploy, gather = launch.COORDINATOR, launch.deploy, launch.gather

    if args.restarts < 0:
        raise MasilcError(f"--restarts: must be >= 0, got {args.restarts}")
    out = Path(args.out)
    path = _scenario_path(args.scenario)
    rs = ResultSet(out, option="--out").claim()
    try:
        if args.gather:
            exp, folders = gather(path, args.gather, iterations=args.iterations, seed=args.seed)
            restarts = 0
        else:
            exp, folders, restarts = deploy(path, rs.path("agents"), iterations=args.iterations, seed=args.seed,
                                            deadline=args.deadline, timeout=args.timeout, restarts=args.restarts,
                                            sync=not args.no_sync, **({} if args.share is None else {"share": args.share}))
        scenario = exp.scenario
        agents = [read_agent(f) for f in folders]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            history, check = merge_history(exp, agents)
        history.metadata["deploy"] = {**deploy_facts(agents, check), "restarts": restarts}
        commissioned = rs.path("agents") / COORDINATOR
        if not args.gather and commissioned.exists():   # law auto's choice, commissioned by the coordinator
            history.metadata["deploy"]["commissioning"] = commissioning_facts(
                json.loads(commissioned.read_text()), agents, history)
        html = _html_available()

        def also(folder, summary):
            if html:
                write_run_report(history, folder / "report.html", name=scenario.name, summary=summary)
            _raise_if_signalled()

        summary = write_run_outputs(history, out, name=scenario.name, result_set=rs, also=also)
    finally:
        rs.release()
    for message in dict.fromkeys(str(w.message) for w in caught):
        _say("warning", message)
    d = history.metadata["deploy"]
    if "would have acted" in d.get("supervision", ""):
        _say("warning", "the deployed agents learn unsupervised; masilc run's supervisor would have acted on "
                        "these trials, so the numbers differ from masilc run's (see docs/deploy.rst)")
    meta = history.metadata
    if meta["stop_reason"] in ("input_limit", "error_limit", "non_finite_input"):
        _say("warning", f"learning stopped after iteration {history.iterations}: {meta['stop_detail']}")
    final = max(summary["final_error_max"])
    print(f"{scenario.name}: deployed as {summary['agents']} processes, K = {summary['iterations']}, "
          f"{summary['identification_trials']} identification + {summary['learning_trials']} learning trials; "
          f"messages sent {d['messages_sent']}, received {d['messages_received']}, "
          f"ignored {sum(d['ignored'].values())}; restarts {restarts}; final max |e| = {final:.4g}; "
          f"results in {out}")
    return 0


def _cmd_reproduce(args) -> int:
    # start-up: a command imports only what it runs (tests/package/test_startup.py)
    from masilc.reproduce import reproduce

    from masilc._io import ResultSet   # start-up: a command imports only what it runs (tests/package/test_startup.py)

    out = Path(args.out)
    rs = ResultSet(out, option="--out").claim()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # the report states them
            report = reproduce(out, progress=sys.stderr.isatty(), result_set=rs, before_publish=_raise_if_signalled)
    finally:
        rs.release()
    html = " and report.html" if _html_available() else ""
    print(f"reproduced Examples 1-3: {len(report['figures'])} figures, report.md{html} in {out}")
    for claim in report["claims"]:
        print(f"  [{claim['verdict']}] {claim['claim']}: {claim['measured']}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``masilc``; returns the exit status."""
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
        previous_int = signal.signal(signal.SIGINT, _on_sigint)
    except ValueError:  # not the main thread: signals stay as they are
        previous = previous_int = None
    _signalled.clear()
    _warned.clear()
    _interrupt_note.clear()
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_unraisable(previous_hook)
    previous_show = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help, --version, or argparse's one-line error
            return exc.code if isinstance(exc.code, int) else 2
        if args.command is None:
            _say("error", "a command is required: run, check, compare, robustness, sweep, reproduce, scenarios, "
                          "agent, coordinate or deploy (see masilc --help)")
            return 2
        handler = {"run": _cmd_run, "check": _cmd_check, "reproduce": _cmd_reproduce,
                   "compare": _cmd_compare, "sweep": _cmd_sweep,
                   "robustness": _cmd_robustness, "scenarios": _cmd_scenarios,
                   "agent": _cmd_agent, "coordinate": _cmd_coordinate, "deploy": _cmd_deploy}[args.command]
        return handler(args)
    except BaseException as exc:
        if _signalled:   # a library may turn the interrupt into an error of its own: the cause is the signal
            return _interrupted(_signalled[0])
        if isinstance(exc, (KeyboardInterrupt, _Terminated)):
            return _interrupted(signal.SIGTERM if isinstance(exc, _Terminated) else signal.SIGINT)
        if isinstance(exc, MasilcError):
            _say("error", exc)
            return 2
        if isinstance(exc, OSError):
            where = f"{exc.filename}: " if exc.filename else ""
            _say("error", f"{where}{exc.strerror or exc}")
            return 2
        if isinstance(exc, MemoryError):
            _say("error", "out of memory (the run is larger than the estimate; lower its size)")
            return 2
        raise
    finally:
        sys.unraisablehook = previous_hook
        warnings.showwarning = previous_show
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
            signal.signal(signal.SIGINT, previous_int)


_interrupt_note: list[str] = []   # what an interrupted command leaves, when not "no partial results"


def _interrupted(signum: int) -> int:
    left = _interrupt_note[0] if _interrupt_note else "no partial results are left"
    if signum == signal.SIGTERM:
        _say("error", f"terminated (SIGTERM); {left}")
        return 143
    _say("error", f"interrupted; {left}")
    return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
