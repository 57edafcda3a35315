"""Merge the agents' results of a deployed run into the usual :class:`~masilc.running.history.History`.

After the run (never during it) the coordinator reads every agent's
``agent.json`` and ``agent.npz`` and replays the measured outputs through
the same :class:`~masilc.running.campaign.Campaign` that ``masilc run``
uses (:meth:`masilc.experiment.Experiment.campaign`), with the ξ the agents
computed when messages were lost: the identification, the analysis,
the metadata and the summary are then those of ``masilc run``'s result
set.  The inputs the agents applied are checked against the ones the
campaign proposes; they agree bit for bit when every agent ran its law's
per-agent path exactly as the vectorised one computes it (``mismatch`` is
then 0), and the history always holds the inputs the agents applied.

Agents run the scenario's supervisor on their own rows, with the numbers
they share (:mod:`masilc.deploy.shared`); the replay runs the same
supervisor centrally, so its decisions are the agents' (each agent's list
of (k, action) is compared with it: ``decision_mismatch`` counts the agents
whose list differs, or that kept none).  Over a lossy network too: the
supervisor's measure is on the nominal ξ of the trial, for which the agents
ask again for the outputs the loss pattern took (:mod:`masilc.deploy.shared`),
as the centralised supervisor under ``[faults]`` measures it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from masilc.deploy.agent import RESULT_JSON, RESULT_NPZ
from masilc.errors import MasilcError

__all__ = ["read_agent", "merge_history", "deploy_facts", "commissioning_facts"]


def read_agent(folder) -> tuple[dict, dict]:
    """(facts, arrays) of one agent's finished run folder."""
    folder = Path(folder)
    try:
        facts = json.loads((folder / RESULT_JSON).read_text())
        with np.load(folder / RESULT_NPZ, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError as exc:
        raise MasilcError(f"{exc.filename}: missing: the agent did not finish") from None
    except (OSError, ValueError) as exc:
        raise MasilcError(f"{folder}: unreadable agent result ({exc})") from None
    return facts, arrays


class _Replay:
    """The ξ and network records the agents computed, handed to the campaign iteration by iteration."""

    def __init__(self, xi: np.ndarray, records: list, network):
        self.xi, self.records, self.net = xi, records, network
        self.n_agents = xi.shape[1]

    def consensus(self, k, outputs, reference):
        return self.xi[k], self.records[k]

    def to_dict(self):
        return self.net.to_dict()


def merge_history(exp, agents: list[tuple[dict, dict]]):
    """The History of the run ``exp`` (:class:`~masilc.experiment.Experiment`) from the agents'
    (facts, arrays), in agent order, and how far the applied inputs and the agents' ξ are from
    what the campaign computes (``input_mismatch``, ``consensus_mismatch``)."""
    M = exp.scenario.n_agents
    if len(agents) != M:
        raise MasilcError(f"merge: {len(agents)} agent results for {M} agents")
    run_ids = {f["run_id"] for f, _ in agents}
    if len(run_ids) != 1:
        raise MasilcError(f"merge: agent results of different runs ({', '.join(sorted(run_ids))})")
    for j, (facts, _) in enumerate(agents):
        if facts["agent"] != j:
            raise MasilcError(f"merge: result {j + 1} is agent {facts['agent'] + 1}'s")
    count = min(a["inputs"].shape[0] for _, a in agents)     # iterations every agent measured
    U = np.stack([a["inputs"][:count] for _, a in agents], axis=1)
    Y = np.stack([a["outputs"][:count] for _, a in agents], axis=1)
    XI = np.stack([a["consensus"][:count] for _, a in agents], axis=1)
    ident = np.stack([a["identification_outputs"] for _, a in agents], axis=1)
    true = None
    if all("true_outputs" in a for _, a in agents):
        true = np.stack([a["true_outputs"][:count] for _, a in agents], axis=1)
    replay = network = exp.network()
    if network is not None:   # the ξ as the agents computed them (losses, missed deadlines)
        records = [_merge_records([f["network_records"][k] for f, _ in agents]) for k in range(count)]
        replay = _Replay(XI, records, network)
    history, check = _replay(exp, replay, ident, U, Y, XI, true, count)
    watched = exp.supervision
    supervised = [f.get("supervision") for f, _ in agents]
    if watched.enabled:
        central = [(d["k"], d["action"]) for d in (history.metadata.get("supervision") or {}).get("decisions", [])]
        check["decision_mismatch"] = sum(1 for rec in supervised
                                         if not rec or [(d["k"], d["action"]) for d in rec["decisions"]] != central)
        check["supervision"] = ("deployed: every agent's supervisor decided on its own row with the numbers "
                                "shared by max-consensus")
    return history, check


def _replay(exp, replay, ident, U, Y, XI, true, count):
    camp = exp.campaign(network=replay)
    if ident.shape[0]:
        camp.record(ident)     # iteration 0 is the first experiment's base trial
    mismatch = 0.0
    for k in range(1 if ident.shape[0] else 0, count):
        if camp.done:
            break
        mismatch = max(mismatch, float(np.max(np.abs(camp.next_input() - U[k]))))
        camp.record(Y[k])
    done = camp.done     # it took the agents' last trial as the end of the run
    history = camp.history(true_outputs=true)
    n = history.inputs.shape[0]
    mismatch = max(mismatch, float(np.max(np.abs(history.inputs - U[:n]))))
    xi_gap = float(np.max(np.abs(history.consensus - XI[:n])))
    history = dataclasses.replace(history, inputs=U[:n].copy())
    return history, {"input_mismatch": mismatch, "consensus_mismatch": xi_gap, "iterations_measured": count,
                     "replay_done": done}


def _merge_records(per_agent: list[dict]) -> dict:
    """One iteration's network record from the receivers' own parts (links sorted by receiver, sender)."""
    out = {"k": per_agent[0]["k"], "graph": per_agent[0]["graph"], "lost": [], "held": [], "leader_lost": [],
           "dropped": []}
    for rec in per_agent:
        for key in ("lost", "held", "leader_lost", "dropped"):
            out[key].extend(rec[key])
    late = [l for rec in per_agent for l in rec.get("late", [])]
    if late:
        out["late"] = late
    return out


def deploy_facts(agents: list[tuple[dict, dict]], check: dict) -> dict:
    """Per-agent message counts, waits and trials, for the summary's ``metadata["deploy"]``."""
    per = []
    for facts, _ in agents:
        waits = np.asarray(facts["wait_seconds"], dtype=float)
        compute = np.asarray(facts["compute_seconds"], dtype=float)
        whole = np.asarray(facts.get("iteration_seconds", []), dtype=float)
        trial = np.asarray(facts.get("trial_seconds", []), dtype=float)
        saving = np.asarray(facts.get("checkpoint_seconds", []), dtype=float)
        shared = np.asarray(facts.get("shared_seconds", np.zeros(whole.size)), dtype=float)
        per.append({"agent": facts["agent"] + 1, "stop_reason": facts["stop_reason"],
                    "plant_trials": facts["plant_trials"], "identification_trials": facts["identification_trials"],
                    "learning_trials": facts["learning_trials"], "messages": facts["messages"],
                    "wait_seconds_total": float(waits.sum()), "wait_seconds_max": float(waits.max(initial=0.0)),
                    "compute_seconds_total": float(compute.sum()),
                    # per iteration: the whole of it, and what is not the plant trial or the law's step
                    # (publishing, waiting for the neighbours, the checkpoint files)
                    "iteration_seconds_mean": float(whole.mean()) if whole.size else None,
                    "overhead_seconds_mean": (float((whole - trial - compute + shared).mean()) if whole.size
                                              else None),
                    "checkpoint_seconds_mean": float(saving.mean()) if saving.size else None,
                    "iteration_cpu_seconds_mean": (float(np.mean(facts["iteration_cpu_seconds"]))
                                                   if facts.get("iteration_cpu_seconds") else None),
                    # the shared numbers' messages (inside the law step when the supervisor asks for them)
                    "shared_seconds_mean": (float(np.mean(facts["shared_seconds"]))
                                            if facts.get("shared_seconds") else None),
                    "resumed_from_record": facts["resumed_from_record"], "shared": facts.get("shared"),
                    "late": sum(len(r.get("late", [])) for r in facts["network_records"])})
    ignored: dict[str, int] = {}
    for p in per:
        for key, value in p["messages"]["ignored"].items():
            ignored[key] = ignored.get(key, 0) + value
    return {"run_id": agents[0][0]["run_id"], "agents": per, "ignored": ignored,
            "messages_sent": sum(p["messages"]["sent"] for p in per),
            "messages_received": sum(p["messages"]["received"] for p in per),
            "shared_messages_sent": sum(p["messages"].get("shared_sent", 0) for p in per),
            "shared_messages_received": sum(p["messages"].get("shared_received", 0) for p in per), **check}


def commissioning_facts(coordinator: dict, agents: list[tuple[dict, dict]], history) -> dict:
    """The commissioning of law auto's choice (:mod:`masilc.deploy.auto`) for ``metadata["deploy"]``: the
    coordinator's rounds by kind (requests, messages and bytes each way), the rounds that decided something
    (what each carried and decided), the agents' own counts, and ``choice_mismatch``: 1 when the law in
    charge at the end or its decisions differ from those of masilc run's choice on the same trials."""
    final = coordinator.get("final") or {}
    central = history.metadata.get("law_choice") or {}
    same = final.get("law") == central.get("law") and final.get("decisions", []) == central.get("decisions", [])
    return {"coordinator": {k: coordinator.get(k) for k in ("rounds", "by_kind", "ignored", "failure")},
            "messages": coordinator.get("messages", []), "choices": coordinator.get("choices", []),
            "agents": [f.get("commissioning") for f, _ in agents], "choice_mismatch": 0 if same else 1}
