"""The noise an N-step identification measured, pooled over the agents as the centralised estimate pools it.

The centralised estimate's χ̂_j (its ``diagnostics["noise_std"]``, the
supervisor's bands) comes from one noise probe of all agents
(:class:`~masilc.identification.diagnostics.NoiseProbe`): each agent's
pre-perturbation differences, but with two pooled choices.  The drift test
compares each agent's mean square from the base trial with that between
consecutive trials, below the rounding level of the *largest* base output
of all agents, and when *any* agent's ratio passes
:data:`~masilc.identification.diagnostics.DRIFT_RATIO` every agent's χ̂_j
is taken from consecutive trials (e.g. initial-state shifts that vary from
trial to trial make the base trial a poor reference for every agent).

A deployed agent's probe holds its own row only.  Its five numbers (the
two sums of squares, its largest base output and the two sums of the
drift rate, :meth:`NoiseProbe.drift_rate`) are gathered by one
max-consensus of an M × 5 array in which each agent fills its own row
(−inf elsewhere), and each agent forms the probe of all agents from it
(:meth:`NoiseProbe.stacked`), so its χ̂_j and the drift test are the
centralised ones, bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from masilc.identification.diagnostics import NoiseProbe, diagnose

__all__ = ["pooled_noise"]


def pooled_noise(model, probe: NoiseProbe, shared, index: int, n_agents: int):
    """Agent ``index``'s N-step ``model`` with the noise diagnostics of the probe of all ``n_agents`` agents.

    ``probe`` is the agent's own (one row), ``shared`` its :class:`~masilc.deploy.shared.AgentShared`.
    """
    M, j = int(n_agents), int(index)
    own = [probe.sum_squares[0], probe.consecutive_squares[0], probe.scale, probe.gain_num[0], probe.gain_den[0]]
    mine = np.full((len(own), M), -np.inf)     # a column per agent: a number may be negative (the rate's sum)
    mine[:, j] = np.asarray(own, dtype=float)
    got = np.asarray(shared.max(mine.reshape(-1)), dtype=float).reshape(len(own), M)
    rows = []
    for i in range(M):
        p = NoiseProbe(1)
        p.sum_squares, p.consecutive_squares = got[0, i:i + 1].copy(), got[1, i:i + 1].copy()
        p.scale, p.count, p.consecutive_count = float(got[2, i]), probe.count, probe.consecutive_count
        p.gain_num, p.gain_den = got[3, i:i + 1].copy(), got[4, i:i + 1].copy()
        rows.append(p)
    whole = NoiseProbe.stacked(rows)
    chi = whole.noise_std()
    diagnostics = diagnose(model.iocp, model.delta, int(model.repeats), None if chi is None else chi[[j]],
                           probe.count, warn=False)
    drift = whole.drift()
    if drift is not None:
        diagnostics["drift"] = drift
        diagnostics["notes"].append(drift["note"])
    return dataclasses.replace(model, diagnostics=diagnostics)
