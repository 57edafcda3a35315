"""The ``[faults]`` table of a scenario file: network and plant faults.

::

    [faults]
    seed = 5                    # default: the [noise] seed
    packet_loss = 0.2           # every link i -> j, every iteration; or an M x M matrix, row j = receiver
    leader_loss = 0.2           # y_d to a pinned agent; a number or M numbers (default: packet_loss)
    policy = "hold"             # "hold" (last received trajectory) or "drop"
    renormalise = false         # with drop: rescale the weights that are left
    dropout = 0.0               # an agent misses a trial; a number or M numbers
    delay = 0                   # whole trials; an integer or an M x M matrix of integers

    initial_shift = { std = 0.01 }          # or { bound = 0.01 }: x_j(0) + Δ per trial, every state
    saturation = { limit = 5.0 }            # or { lower = -1, upper = 4 }: the actuators clip u
    disturbance = { std = 0.01, repeating = "0.05*sin(pi*t/40)", where = "output" }   # or "input"

    [faults.switching]          # a switching graph
    rule = "cyclic"             # "cyclic" | "random" (with probabilities) | "sequence" (with sequence)
    probabilities = [0.5, 0.5]
    sequence = [0, 1, 1]        # 0-based graph indices, repeated
    [[faults.switching.graphs]] # each like [topology]: laplacian or adjacency, and pinning
    laplacian = [[...]]
    pinning = [...]

Validation names the field; a bad table is one :class:`~masilc.scenario.ScenarioError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from masilc.errors import AssumptionError, MasilcError
from masilc.system.topology import Topology

if TYPE_CHECKING:   # the fault models are imported where a [faults] table is read or applied
    from masilc.system.network import FaultyNetwork, Switching

__all__ = ["FaultSpec", "parse_faults", "check_report", "identification_report"]

_FAULTS = {"seed", "packet_loss", "leader_loss", "policy", "renormalise", "dropout", "delay", "switching",
           "initial_shift", "saturation", "disturbance"}
_SHIFT = {"std", "bound"}
_SATURATION = {"limit", "lower", "upper"}
_DISTURBANCE = {"repeating", "std", "where"}
_SWITCHING = {"rule", "probabilities", "sequence", "graphs"}
_GRAPH = {"laplacian", "adjacency", "pinning"}


@dataclass(frozen=True)
class FaultSpec:
    """The faults of a scenario, as validated data.

    Attributes
    ----------
    seed : int or None
    network : dict
        Keyword arguments of :class:`~masilc.system.network.FaultyNetwork`
        (without the graph and the seed).
    switching : Switching or None
    plant : dict
        Keyword arguments of :class:`~masilc.system.faults.FaultyPlant`
        (``initial_shift``, ``saturation``, ``disturbance``).
    """

    seed: int | None = None
    network: dict = field(default_factory=dict)
    switching: Switching | None = None
    plant: dict = field(default_factory=dict)

    def wrap_plant(self, plant, seed: int | None = None):
        """``plant`` with the table's plant faults (itself when there are none)."""
        if not self.plant:
            return plant
        from masilc.system.faults import FaultyPlant   # start-up: a [faults] table loads only the fault models it names

        return FaultyPlant(plant, seed=self.seed if seed is None else seed, **self.plant)

    @property
    def has_network_faults(self) -> bool:
        return bool(self.network) or self.switching is not None

    def make_network(self, topology: Topology, seed: int | None = None) -> FaultyNetwork | None:
        """The network of the scenario (None when no network fault is set)."""
        if not self.has_network_faults:
            return None
        # start-up: a [faults] table loads only the fault models it names
        from masilc.system.network import FaultyNetwork

        graph = self.switching if self.switching is not None else topology
        return FaultyNetwork(graph, seed=self.seed if seed is None else seed, **self.network)


def _probabilities(f, value, field_name: str, shape: tuple) -> object:
    if isinstance(value, list):
        if len(shape) == 2:
            rows = f.matrix(value, field_name, shape[0], shape[1])
            arr = np.stack([f.numbers(r, f"{field_name}[{i}]") for i, r in enumerate(rows)])
        else:
            arr = f.numbers(value, field_name, shape[0])
        bad = arr[(arr < 0) | (arr > 1)]
        if bad.size:
            raise f.error(field_name, f"a probability must lie in [0, 1], got {bad[0]:g}")
        return arr
    p = f.number(value, field_name)
    if not 0 <= p <= 1:
        raise f.error(field_name, f"a probability must lie in [0, 1], got {p:g}")
    return p


def parse_faults(f, value, *, n_agents: int, horizon: int, default_seed: int | None) -> FaultSpec | None:
    """Validate a ``[faults]`` table (``value``: the dict, or None when absent).

    Parameters
    ----------
    f : scenario field helper (names the file in messages)
    value : dict or None
    n_agents, horizon : int
        M and N of the scenario.
    default_seed : int or None
        The scenario's noise seed, used when the table has no ``seed``.
    """
    if value is None:
        return None
    # start-up: a [faults] table loads only the fault models it names
    from masilc.system.network import POLICIES, FaultyNetwork

    spec = f.table(value, "faults", _FAULTS)
    M, n_horizon = n_agents, horizon
    seed = default_seed if "seed" not in spec else f.integer(spec["seed"], "faults.seed", 0)
    net: dict = {}
    for key, shape in (("packet_loss", (M, M)), ("leader_loss", (M,)), ("dropout", (M,))):
        if key in spec:
            net[key] = _probabilities(f, spec[key], f"faults.{key}", shape)
    if "policy" in spec:
        if spec["policy"] not in POLICIES:
            raise f.error("faults.policy", f"expected one of {', '.join(repr(p) for p in POLICIES)}, got {spec['policy']!r}")
        net["policy"] = spec["policy"]
    if "renormalise" in spec:
        if not isinstance(spec["renormalise"], bool):
            raise f.error("faults.renormalise", f"expected true or false, got {spec['renormalise']!r}")
        net["renormalise"] = spec["renormalise"]
    if "delay" in spec:
        d = spec["delay"]
        if isinstance(d, list):
            rows = f.matrix(d, "faults.delay", M, M)
            d = np.array([[f.integer(v, f"faults.delay[{i}][{j}]", 0) for j, v in enumerate(r)] for i, r in enumerate(rows)])
        else:
            d = f.integer(d, "faults.delay", 0)
        net["delay"] = d
    plant = _plant_faults(f, spec, N=n_horizon)
    switching = None
    if "switching" in spec:
        switching = _switching(f, spec["switching"], M)
    try:
        # build once so that every cross-field problem is reported here, with the file's name
        if net or switching is not None:
            probe = switching if switching is not None else Topology(np.zeros((M, M)), np.ones(M))
            FaultyNetwork(probe, seed=seed, **net)
    except MasilcError as exc:
        raise f.error("faults", str(exc)) from None
    return FaultSpec(seed=seed, network=net, switching=switching, plant=plant)


def _switching(f, value, M: int) -> Switching:
    # start-up: a [faults] table loads only the fault models it names
    from masilc.system.network import SWITCHING_RULES, Switching

    sw = f.table(value, "faults.switching", _SWITCHING)
    rule = sw.get("rule", "cyclic")
    if rule not in SWITCHING_RULES:
        raise f.error("faults.switching.rule", f"expected one of {', '.join(repr(r) for r in SWITCHING_RULES)}, got {rule!r}")
    graphs_raw = sw.get("graphs")
    if not isinstance(graphs_raw, list) or not graphs_raw:
        raise f.error("faults.switching.graphs", "expected one or more [[faults.switching.graphs]] tables "
                                                  "(each like [topology]), got none")
    graphs = [_graph(f, g, M, f"faults.switching.graphs[{i}]") for i, g in enumerate(graphs_raw)]
    probabilities = None
    if "probabilities" in sw:
        probabilities = f.numbers(sw["probabilities"], "faults.switching.probabilities", len(graphs))
    sequence = None
    if "sequence" in sw:
        seq = sw["sequence"]
        if not isinstance(seq, list) or not seq:
            raise f.error("faults.switching.sequence", "expected a non-empty list of graph indices")
        sequence = [f.integer(v, f"faults.switching.sequence[{i}]", 0) for i, v in enumerate(seq)]
        for i, v in enumerate(sequence):
            if v >= len(graphs):
                raise f.error(f"faults.switching.sequence[{i}]", f"graph index {v} out of range 0..{len(graphs) - 1}")
    try:
        return Switching(graphs, rule, probabilities=probabilities, sequence=sequence)
    except AssumptionError as exc:
        raise f.error("faults.switching", str(exc)) from None
    except MasilcError as exc:
        raise f.error("faults.switching", str(exc).removeprefix("switching: ")) from None


def _graph(f, value, M: int, where: str) -> Topology:
    """One switching graph, a table like ``[topology]`` (Assumption 1 is checked jointly, not here)."""
    g = f.table(value, where, _GRAPH)
    if ("laplacian" in g) == ("adjacency" in g):
        raise f.error(where, "give exactly one of laplacian or adjacency")
    if "pinning" not in g:
        raise f.error(f"{where}.pinning", "required key is missing")
    key = "laplacian" if "laplacian" in g else "adjacency"
    rows = f.matrix(g[key], f"{where}.{key}", M, M)
    mat = np.stack([f.numbers(r, f"{where}.{key}[{i}]") for i, r in enumerate(rows)])
    pinning = f.numbers(g["pinning"], f"{where}.pinning", M)
    try:
        if key == "laplacian":
            return Topology(mat, pinning, check_reachable=False)
        return Topology.from_adjacency(mat, pinning, check_reachable=False)
    except MasilcError as exc:
        raise f.error(where, str(exc)) from None


def _plant_faults(f, spec: dict, N: int) -> dict:
    # start-up: a [faults] table loads only the fault models it names
    from masilc.system.faults import Disturbance, InitialShift, Saturation

    out = {}
    if "initial_shift" in spec:
        sh = f.table(spec["initial_shift"], "faults.initial_shift", _SHIFT)
        if len(sh) != 1:
            raise f.error("faults.initial_shift", "give exactly one of std or bound")
        key = next(iter(sh))
        out["initial_shift"] = InitialShift(**{key: f.number(sh[key], f"faults.initial_shift.{key}", nonnegative=True)})
    if "saturation" in spec:
        sat = f.table(spec["saturation"], "faults.saturation", _SATURATION)
        if "limit" in sat:
            if len(sat) != 1:
                raise f.error("faults.saturation", "give either limit or lower and upper")
            out["saturation"] = Saturation.symmetric(f.number(sat["limit"], "faults.saturation.limit", positive=True))
        else:
            if set(sat) != {"lower", "upper"}:
                raise f.error("faults.saturation", "give either limit or lower and upper")
            lo = f.number(sat["lower"], "faults.saturation.lower")
            hi = f.number(sat["upper"], "faults.saturation.upper")
            if not lo < hi:
                raise f.error("faults.saturation", f"lower must be < upper, got [{lo:g}, {hi:g}]")
            out["saturation"] = Saturation(lo, hi)
    if "disturbance" in spec:
        d = f.table(spec["disturbance"], "faults.disturbance", _DISTURBANCE)
        rep = 0.0
        if "repeating" in d:
            raw = d["repeating"]
            if isinstance(raw, list):
                rep = f.numbers(raw, "faults.disturbance.repeating", N)
            elif isinstance(raw, str):
                rep = f.entries([raw], "faults.disturbance.repeating", np.arange(1, N + 1))[:, 0]
            else:
                rep = f.number(raw, "faults.disturbance.repeating")
        std = f.number(d.get("std", 0.0), "faults.disturbance.std", nonnegative=True)
        where = d.get("where", "output")
        if where not in ("output", "input"):
            raise f.error("faults.disturbance.where", f"expected 'output' or 'input', got {where!r}")
        out["disturbance"] = Disturbance(rep, std, where)
    return out


def identification_report(scenario, trials: int) -> list[str]:
    """Lines for ``masilc check``: the ``[faults]`` that act on the identification trials (none if
    ``trials`` is 0).

    The plant faults (:class:`~masilc.system.faults.FaultyPlant`) act on
    every trial, identification included, so the identified ĝ carries them
    (eq. 3.6 reads ĝ off the measured outputs): one warning line per fault
    that does, naming it.  A saturation acts only if the identification
    inputs ``u0 ± δ`` reach its limits (the run then refuses the trial, see
    :class:`~masilc.running.campaign.Campaign`).  The network faults act on the
    consensus error ξ of the learning trials only: identification reads
    each agent's own outputs, so they leave ĝ as it is (one line says so).
    """
    spec = scenario.faults
    if spec is None or trials <= 0:
        return []
    lines = []
    plant = spec.plant
    shift = plant.get("initial_shift")
    if shift is not None:
        kind = f"std {shift.std:g}" if shift.std is not None else f"bound {shift.bound:g}"
        lines.append(f"warning: faults.initial_shift ({kind}) acts on the identification trials too: every "
                     "trial starts from another state, so the identified IOCPs carry its free response")
    sat = plant.get("saturation")
    if sat is not None:
        d = float(np.max(np.abs(scenario.delta)))
        lo, hi = float(np.min(scenario.u0)) - d, float(np.max(scenario.u0)) + d
        if lo < sat.lower or hi > sat.upper:
            lines.append(f"warning: faults.saturation [{sat.lower:g}, {sat.upper:g}] clips the identification inputs "
                         f"u0 ± delta (from {lo:g} to {hi:g}): the run stops at the first clipped trial, since IOCPs "
                         "identified from inputs not applied as planned would be wrong; lower delta or u0")
    dist = plant.get("disturbance")
    if dist is not None:
        lines.append(f"warning: faults.disturbance (on the {dist.where}) acts on the identification trials too: "
                     "the identified IOCPs carry it")
    if spec.has_network_faults:
        lines.append("faults: the network faults act on the learning's consensus error only; identification reads "
                     "each agent's own trials (the identified IOCPs are not affected)")
    return lines


def check_report(scenario) -> list[str]:
    """Lines for ``masilc check``: what theory says about the scenario's faults (analysis/faults.py).

    Rates use the scenario's true IOCPs with the paper's law (g/ĝ = 1), as
    the spectral radius of ``masilc check`` does.
    """
    # start-up: a [faults] table loads only the fault models it names
    from masilc.analysis.faults import network_analysis, shift_analysis

    spec = scenario.faults
    lines = []
    net = scenario.network()
    if net is not None:
        d = net.to_dict()
        lines.append(f"faults: network: policy {d['policy']}, packet loss {d['packet_loss']}, leader loss "
                     f"{d['leader_loss']}, dropout {d['dropout']}, delay {d['delay']}, {d['graphs']} graph(s) "
                     f"({d['rule']}), seed {d['seed']}")
        a = network_analysis(net)
        if len(net.graphs) > 1:
            lines.append("  switching graphs: ||I - P_s||_2 = " + ", ".join(f"{r:.4f}" for r in a.graph_rho)
                         + "; rho(I - P_s) = " + ", ".join(f"{r:.4f}" for r in a.graph_spectral_radius))
            missing = [j for j, g in enumerate(net.graphs) if g.unreachable()]
            alone = ("every graph satisfies Assumption 1 on its own" if not missing else
                     "graph(s) " + ", ".join(str(g) for g in missing) + " leave agents unreached on their own")
            lines.append(f"  Assumption 1, joint form (union over {net.switching.window_text()}): holds; {alone}")
        for note in a.notes:
            lines.append("  " + note)
        if a.exact_rate is not None and a.exact_rate >= 1 or a.mean_rate is not None and a.mean_rate >= 1:
            lines.append("  warning: the asymptotic rate is >= 1: learning does not converge over this network")
        elif not a.sufficient and len(net.graphs) > 1 and a.exact_rate is not None:
            lines.append("  warning: the sufficient condition max ||I - P_s||_2 < 1 fails")
        if a.mean_square_rate is not None and a.mean_square_rate >= 1:
            lines.append("  warning: the mean-square rate is >= 1: the RMS error does not converge")
    shift = spec.plant.get("initial_shift")
    if shift is not None:
        # start-up: a [faults] table loads only the fault models it names
        from masilc.analysis.convergence import lifted_error_map
        from masilc.system.faults import free_response

        linear = all(hasattr(a, "lifted") for a in scenario.agents)
        if linear:
            G = np.stack([a.lifted(scenario.horizon) for a in scenario.agents])
            gains = 1.0 / np.stack([a.iocp(scenario.horizon) for a in scenario.agents])
        if not linear:
            lines.append("  initial shifts: the predicted floor needs the true LTV model; not computed for "
                         "nonlinear agents")
        elif scenario.n_agents * scenario.horizon > 2000:
            lines.append("  initial shifts: the predicted floor is not computed for M*N > 2000")
        else:
            T = lifted_error_map(G, gains, scenario.topology.P)
            # at most 2000 agent-steps: the numpy path, not the compiled kernel's import and compilation
            O = free_response(scenario.agents, scenario.horizon, backend="numpy")
            kind = f"std {shift.std:g}" if shift.std is not None else f"bound {shift.bound:g}"
            try:
                sa = shift_analysis(T, O, std=shift.std if shift.std is not None else None,
                                    bound=shift.bound)
            except MasilcError as exc:
                lines.append(f"  warning: initial shifts ({kind}): {exc}")
            else:
                lines.append(f"faults: initial shifts ({kind} per state, every trial), paper's law, exact IOCPs:")
                if sa.std_constant is not None:
                    lines.append(f"  predicted stationary std of e: max {sa.std_constant.max():.4g} (constant gain), "
                                 f"{sa.std_decreasing.max():.4g} (a decreasing gain: the free response of the "
                                 "shift alone)")
                if sa.bound_constant is not None:
                    lines.append(f"  predicted bound on max |e| after the transient (constant gain): "
                                 f"{sa.bound_constant:.4g}")
    for key in ("saturation", "disturbance"):
        if key in spec.plant:
            lines.append(f"faults: {key} {spec.plant[key].to_dict()}: no convergence figure is computed for it")
    return lines
