"""Law ``auto`` deployed: its choice commissioned by a coordinator, its learning on every agent.

:class:`~masilc.tuning.auto_law.AutoLaw` scores every law family on the
error map of all agents together (I − G K P: P couples them), so its choice
needs every agent's identified data in one place.  Nothing else does: once
chosen, every agent learns with its own data only.  The commissioning
messages (:mod:`masilc.deploy.commission`), and what each carries:

* **choice** (after the identification, and again after a supervisor's
  re-identification): each agent sends its N-step estimate (Theorems 1, 3;
  Remark 4), its row j of the arrays of the model masilc run builds, as
  far as the choice reads them: ĝ_j ``(N,)``, the N(N+1)/2 Markov
  parameters of Ĝ_j (its lower triangle: the forecasts of I − Ĝ K P),
  δ_j ``(N,)`` and the variance of its single-experiment estimates
  ``(N,)`` (Q > 1; with δ_j, the standard error of Ĝ_j's entries the
  choice scores plausible plants with), the mean output of its base trials
  ``(N,)`` (the initial error the forecasts start from), the noise probe's
  sums (5 numbers, from which the noise and drift diagnostics of all
  agents are made, the drift's rate among them), and its
  base input u_j ``(N,)``.  The coordinator stacks them into the
  centralised model (:func:`assembled_model`, bit for bit), calls
  :meth:`AutoLaw.init <masilc.tuning.auto_law.AutoLaw.init>` (the very
  function ``masilc run`` calls) and replies with the chosen law's
  specification (kind and parameters, ``Law.to_dict``) and whether its
  validation is running.  Each agent builds that law on its own
  identification (:func:`agent_law_init`); a law's design-time numbers that
  come from the graph (a polynomial schedule from P, a gated law's
  thresholds χ²χ̂²Σ_i P_ji²) from the run's P, which every agent reads.
* **validation** (every learning trial k >= 1 while it runs, as
  :meth:`AutoLaw.observe <masilc.tuning.auto_law.AutoLaw.observe>` does it
  centrally): each agent sends u_{j,k} and y_{j,k} (2N numbers); the
  coordinator applies ``observe`` to all of them stacked and replies with
  "kept", or with a new law chosen on the model re-centred at trial k (its
  specification, the iteration it starts from and the pooled noise χ̂ of
  the re-centred model), and whether validation goes on.  The agent then
  steps with the law in charge.  The coordinator waits for every agent's
  trial here: while auto validates, it is in the learning loop.

The coordinator keeps every state its replies came from, under a number
(``ref``) each agent's state carries: a supervisor that steps again from
an earlier trial asks from that trial's state, as ``masilc run``'s
supervisor steps from its kept state.

What cannot be commissioned is refused with the reason
(:func:`check_commissioned`): another identification design than n-step
(their one-agent estimates are not shown to stack into the centralised
model yet), auto inside another law, and a chosen law that cannot run
distributed.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import numpy as np

from masilc.errors import MasilcError
from masilc.identification.design import NStepDesign
from masilc.identification.diagnostics import NoiseProbe, probe_diagnostics
from masilc.identification.model import IdentificationResult
from masilc.laws.base import Law, law_from_dict
from masilc.laws.gated import wake_thresholds
from masilc.problem import ILCProblem
from masilc.tuning.auto_law import AutoLaw, RecentredModel

__all__ = ["model_request", "assembled_model", "AutoChoice", "CommissionedAuto", "agent_law_init",
           "check_commissioned", "check_chosen", "COMMISSIONED", "ProbedNStepDesign", "SessionKeeper"]

#: Laws whose design-time choice is commissioned (:mod:`masilc.deploy.commission`).
COMMISSIONED = ("auto",)


def check_commissioned(law, design) -> None:
    """Refuse (MasilcError) an auto that cannot be commissioned, with the reason."""
    if not isinstance(design, NStepDesign):
        raise MasilcError(f"law 'auto' cannot run distributed with identification method "
                          f"{getattr(design, 'method', '?')!r}: its choice is commissioned from the agents' N-step "
                          "estimates, which stack into the centralised model bit for bit; another design's are not "
                          "shown to (use method n-step)")


# --------------------------------------------------------------------------- the choice's data

class SessionKeeper:
    """The last N-step sessions an agent ran (its identification, a supervisor's re-identifications), to find
    the noise probe of the estimate a choice request sends."""

    KEEP = 8

    def __init__(self):
        self._sessions: list = []
        self._aliases: list = []

    def add(self, session) -> None:
        self._sessions = [*self._sessions[-(self.KEEP - 1):], session]

    def alias(self, model, result) -> None:
        """``model`` stands for the session result ``result`` (the same estimate with its noise pooled over the
        agents: :func:`masilc.deploy.noise.pooled_noise`)."""
        self._aliases = [*self._aliases[-(self.KEEP - 1):], (model, result)]

    def probe(self, model) -> NoiseProbe:
        for alias, result in reversed(self._aliases):
            if alias is model:
                model = result
                break
        for s in reversed(self._sessions):
            if s.done and s.result() is model:
                return s.probe
        raise MasilcError("law 'auto' deployed: the identification a choice is asked for was not run by this agent")


@dataclass(frozen=True)
class ProbedNStepDesign(NStepDesign):
    """:class:`~masilc.identification.design.NStepDesign` whose sessions are kept by ``keeper`` (the same
    design and numbers; ``dataclasses.replace`` keeps the keeper)."""

    keeper: object = field(default=None, compare=False, repr=False)

    def session(self, u0, *, zero_tolerance: float = 1e-8, **keep):
        s = super().session(u0, zero_tolerance=zero_tolerance, **keep)
        if self.keeper is not None:
            self.keeper.add(s)
        return s


def model_request(model, probe: NoiseProbe, u0: np.ndarray) -> tuple[dict, dict]:
    """(meta, arrays) of agent j's choice request: its one-agent N-step ``model``, noise ``probe`` and u_j."""
    if not isinstance(model, IdentificationResult) or model.method != "n-step" or model.lifted is None \
            or not isinstance(model.lifted, np.ndarray):
        raise MasilcError("law 'auto' deployed: needs the agent's N-step identification with its whole G_j")
    G = np.asarray(model.lifted, dtype=float)[0]
    N = G.shape[0]
    # the choice forecasts from the base trial's mean output (analysis.forecast): its mean over the base
    # trials, not each of them; the single-experiment estimates are not read by the choice
    arrays = {"iocp": model.iocp[0], "markov": G[np.tril_indices(N)], "delta": model.delta[0],
              "base_output": np.asarray(model.base_outputs, dtype=float)[:, 0].mean(axis=0),
              "u0": np.asarray(u0, dtype=float).reshape(N),
              "probe": np.array([probe.sum_squares[0], probe.consecutive_squares[0], probe.scale,
                                 probe.gain_num[0], probe.gain_den[0]])}
    if model.variance is not None:
        arrays["variance"] = model.variance[0]
    meta = {"repeats": int(model.repeats), "trials": int(model.trials), "probe_count": int(probe.count),
            "probe_consecutive": int(probe.consecutive_count)}
    return meta, arrays


def assembled_model(metas: list[dict], arrays: list[dict]) -> IdentificationResult:
    """The N-step model of all M agents, from their requests (:func:`model_request`) in agent order.

    The arrays of the centralised estimate are computed agent by agent
    (each agent's row from its own trials alone), so stacking the rows gives
    them bit for bit; the diagnostics, which pool the noise probe over the
    agents (the drift test takes the largest ratio), are made from the
    stacked probe by the same function as the centralised estimate's.
    """
    repeats = {m["repeats"] for m in metas}
    if len(repeats) != 1 or len({m["trials"] for m in metas}) != 1:
        raise MasilcError("commissioning: the agents' identifications differ in Q or trials")
    Q = repeats.pop()
    N = arrays[0]["iocp"].shape[0]
    M = len(arrays)
    lifted = np.zeros((M, N, N))
    rows, cols = np.tril_indices(N)
    for j, a in enumerate(arrays):
        lifted[j][rows, cols] = a["markov"]
    probes = []
    for m, a in zip(metas, arrays):
        p = NoiseProbe(1)
        p.sum_squares, p.consecutive_squares = a["probe"][0:1].copy(), a["probe"][1:2].copy()
        p.scale, p.count, p.consecutive_count = float(a["probe"][2]), m["probe_count"], m["probe_consecutive"]
        p.gain_num, p.gain_den = a["probe"][3:4].copy(), a["probe"][4:5].copy()   # the drift rate's sums
        probes.append(p)
    iocp = np.stack([a["iocp"] for a in arrays])
    delta = np.stack([a["delta"] for a in arrays])
    with warnings.catch_warnings():   # each agent's own identification has warned already
        warnings.simplefilter("ignore")
        diagnostics = probe_diagnostics(iocp, delta, Q, NoiseProbe.stacked(probes))
    has = [("variance" in a) for a in arrays]
    if len(set(has)) != 1:
        raise MasilcError("commissioning: the agents' identifications keep different parts")
    return IdentificationResult(
        iocp=iocp, variance=np.stack([a["variance"] for a in arrays]) if has[0] else None, experiments=None,
        lifted=lifted, base_outputs=np.stack([a["base_output"] for a in arrays])[None], delta=delta,
        repeats=Q, trials=metas[0]["trials"], diagnostics=diagnostics)


# --------------------------------------------------------------------------- the coordinator's side

class AutoChoice:
    """The coordinator's handler of auto's commissioning (:class:`~masilc.deploy.commission.Coordinator`).

    Parameters
    ----------
    law : AutoLaw
        The scenario's.
    problem : ILCProblem
        The run's (reference, graph; its u0 is replaced by the agents' base inputs).
    safeguards : Safeguards
    """

    def __init__(self, law: AutoLaw, problem: ILCProblem, safeguards):
        if not isinstance(law, AutoLaw):
            raise MasilcError("commissioning: the coordinator serves law 'auto' only")
        self.law, self.problem, self.safeguards = law, problem, safeguards
        self.states: list = []        # ref -> AutoState
        self.choices: list[dict] = []   # every choice and decision, in order

    def __call__(self, kind: str, metas: list[dict], arrays: list[dict]):
        if kind == "choice":
            return self._choice(metas, arrays)
        if kind == "observe":
            return self._observe(metas, arrays)
        raise MasilcError(f"commissioning: unknown request {kind!r}")

    def _keep(self, state) -> int:
        self.states.append(state)
        self.last = state
        return len(self.states) - 1

    def final(self) -> dict | None:
        """The law in charge after the last request and the decisions that led to it (None before a choice)."""
        last = getattr(self, "last", None)
        if last is None:
            return None
        return {"law": last.law.to_dict(), "decisions": list(last.decisions)}

    def _choice(self, metas, arrays):
        model = assembled_model(metas, arrays)
        U0 = np.stack([a["u0"] for a in arrays])
        problem = ILCProblem(self.problem.reference, self.problem.topology, U0)
        state = self.law.init(problem, model, safeguards=self.safeguards)
        ref = self._keep(state)
        rec = state.recommendation
        spec = state.law.to_dict()
        self.choices.append({"kind": "choice", "ref": ref, "law": spec, "reason": rec.reason})
        meta = {"ref": ref, "law": spec, "live": state.context is not None, "reason": rec.reason}
        line = {"carried": "per agent: its N-step model (IOCPs, the Markov parameters of G_j, delta, variances, "
                           "the base trials' mean output, noise-probe sums) and u0", "law": spec, "reason": rec.reason}
        return meta, line

    def _observe(self, metas, arrays):
        refs, ks = {m.get("ref") for m in metas}, {m.get("k") for m in metas}
        if len(refs) != 1 or len(ks) != 1:
            raise MasilcError("commissioning: the agents validate different trials "
                              f"(states {sorted(map(str, refs))}, trials {sorted(map(str, ks))})")
        ref, k = refs.pop(), ks.pop()
        if not isinstance(ref, int) or not 0 <= ref < len(self.states) or not isinstance(k, int):
            raise MasilcError(f"commissioning: validation of an unknown state {ref!r}")
        before = self.states[ref]
        U = np.stack([a["u"] for a in arrays])
        Y = np.stack([a["y"] for a in arrays])
        after = self.law.observe(before, k, U, Y)
        new_ref = self._keep(after)
        decided = list(after.decisions[len(before.decisions):])
        rechosen = after.offset != before.offset or after.law is not before.law
        meta = {"ref": new_ref, "live": after.context is not None, "rechosen": rechosen, "decisions": decided}
        line = {"carried": "per agent: u_j and y_j of trial k", "k": k}
        if rechosen:
            here = after.planned[1]
            meta.update(law=after.law.to_dict(), offset=int(after.offset), noise_std=here.noise_std)
            line.update(law=meta["law"], offset=meta["offset"])
        if decided:
            line["decided"] = decided
            self.choices.append({"kind": "observe", "ref": new_ref, "k": k, "decisions": decided,
                                 **({"law": meta["law"]} if rechosen else {})})
        return meta, line


# --------------------------------------------------------------------------- the agent's side

def _graph_laws(law: Law):
    """``law`` and the laws it wraps (through ``base``), outermost first."""
    while isinstance(law, Law):
        yield law
        law = getattr(law, "base", None)


def check_chosen(law: Law, distributed) -> None:
    """Refuse a chosen law that cannot run on one agent alone (``distributed``: the names of the laws that can)."""
    for inner in _graph_laws(law):
        if inner.name not in distributed or inner.name in ("adaptive", "auto"):
            raise MasilcError(f"law 'auto' chose {law.describe()}, whose part {inner.name!r} cannot run "
                              "distributed")
        if inner.name == "gated" and inner.noise_std is None:
            raise MasilcError(f"law 'auto' chose {law.describe()}: a gated law without its noise level would "
                              "need the pooled noise commissioned as well")


def agent_law_init(law: Law, alone: ILCProblem, whole: ILCProblem, model, index: int, safeguards=None):
    """``law``'s state on agent ``index``'s one-agent problem ``alone`` from its own ``model``.

    The numbers a law takes from the graph are computed from the run's
    ``whole`` P, as the centralised init computes agent ``index``'s: a
    ``polynomial`` schedule (step sizes 1/λ_i(P)) and a ``gated`` law's
    thresholds χ²_{N,1−α} χ̂² Σ_i P_ji², wherever they are in the law.
    """
    state = law.init(alone, model, safeguards=safeguards)
    return _regraphed(law, state, whole, index)


def _regraphed(law, state, whole: ILCProblem, j: int):
    if law.name == "polynomial":
        state = dataclasses.replace(state, schedule=law.schedule_for(whole))
    elif law.name == "gated":
        threshold = wake_thresholds(whole.topology.P, whole.horizon, law.noise_std, law.level)[[j]]
        state = dataclasses.replace(state, threshold=threshold)
    inner = getattr(law, "base", None)
    if isinstance(inner, Law) and hasattr(state, "base"):
        state = dataclasses.replace(state, base=_regraphed(inner, state.base, whole, j))
    return state


@dataclass(frozen=True)
class CommissionedState:
    """Agent j's state under a commissioned auto: the law in charge, its state, and the coordinator's ``ref``.

    ``state`` is the law's state on the one-agent problem (what :meth:`CommissionedAuto.step` steps),
    ``agent`` its per-agent state (what :meth:`CommissionedAuto.agent_step` steps), ``offset`` the
    iteration the law's choice started from, ``live`` whether its validation runs, ``model`` the agent's
    own identification the choice was made on.
    """

    law: Law
    state: object
    ref: int
    live: bool
    offset: int = 0
    agent: object = None
    model: object = field(default=None, repr=False)
    reason: str = ""


class CommissionedAuto:
    """Law ``auto`` on one deployed agent: the choice and validation asked of the coordinator.

    It stands for the scenario's :class:`~masilc.tuning.auto_law.AutoLaw` on
    the agent (a supervisor holds it as its law): ``init`` sends the choice
    request, ``step`` and ``agent_step`` send the validation request of the
    trial while validation runs, then step with the law in charge.

    Parameters
    ----------
    law : AutoLaw
    client : CommissionClient
    whole : ILCProblem
        The run's problem (its P).
    index : int
        j, 0-based.
    keeper : SessionKeeper
        The agent's N-step sessions (the noise probe of an estimate).
    distributed : tuple of str
        The laws that can run on one agent (:data:`masilc.deploy.local.DISTRIBUTED`).
    """

    name = "auto"
    needs = "lifted"
    linear = False

    def __init__(self, law: AutoLaw, client, whole: ILCProblem, index: int, keeper: SessionKeeper, distributed):
        self.auto, self.client, self.whole, self.index = law, client, whole, int(index)
        self.keeper, self.distributed = keeper, tuple(distributed)

    def describe(self) -> str:
        return self.auto.describe()

    def to_dict(self) -> dict:
        return self.auto.to_dict()

    def init(self, problem, model, *, safeguards=None) -> CommissionedState:
        meta, arrays = model_request(model, self.keeper.probe(model), np.asarray(problem.u0, dtype=float)[0])
        reply = self.client.ask("choice", meta, arrays)
        law = law_from_dict(reply["law"])
        check_chosen(law, self.distributed)
        state = agent_law_init(law, problem, self.whole, model, self.index, safeguards)
        self._guard, self._alone = safeguards, problem
        return CommissionedState(law=law, state=state, ref=int(reply["ref"]), live=bool(reply["live"]), model=model,
                                 reason=str(reply.get("reason", "")))

    def _observe(self, st: CommissionedState, k: int, u, y) -> CommissionedState:
        if not st.live:
            return st
        u = np.asarray(u, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float).reshape(-1)
        reply = self.client.ask("observe", {"ref": st.ref, "k": int(k)}, {"u": u, "y": y})
        if not reply["rechosen"]:
            return dataclasses.replace(st, ref=int(reply["ref"]), live=bool(reply["live"]))
        law = law_from_dict(reply["law"])
        check_chosen(law, self.distributed)
        own = st.model
        here = RecentredModel(iocp=np.asarray(own.iocp, dtype=float), lifted=np.asarray(own.lifted, dtype=float),
                              base_outputs=y[None, None], base_estimate=y[None],
                              delta=np.asarray(own.delta, dtype=float), repeats=int(own.repeats or 1),
                              noise_std=reply["noise_std"], diagnostics=own.diagnostics)
        moved = ILCProblem(self._alone.reference, self._alone.topology, u[None])
        state = agent_law_init(law, moved, self.whole, here, self.index, self._guard)
        return CommissionedState(law=law, state=state, ref=int(reply["ref"]), live=bool(reply["live"]),
                                 offset=int(reply["offset"]), agent=law.agent_state(state, 0), model=own)

    def step(self, st: CommissionedState, k: int, u, y, xi):
        st = self._observe(st, k, u, y)
        u_next, inner = st.law.step(st.state, k - st.offset, u, y, xi)
        return u_next, dataclasses.replace(st, state=inner)

    def agent_state(self, st: CommissionedState, j: int) -> CommissionedState:
        return dataclasses.replace(st, agent=st.law.agent_state(st.state, 0))

    def agent_step(self, st: CommissionedState, k: int, u_j, y_j, xi_j):
        st = self._observe(st, k, u_j, y_j)
        u_next, inner = st.law.agent_step(st.agent, k - st.offset, u_j, y_j, xi_j)
        return u_next, dataclasses.replace(st, agent=inner)


