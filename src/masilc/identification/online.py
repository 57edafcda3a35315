"""Online refinement of the identified model from the learning trials themselves.

Every learning trial is one more experiment on the plant: with the lifted
model of eq. 3.1 (eq. 4.2 with noise), trial k gives

    y_k = a + G_j (u_k − u0) + ω_k,   and between trials   Δy = G_j Δu + Δω,

so the identified Ĝ_j (and ĝ_j, its diagonal) can be refined at no extra
plant cost, as model-free adaptive ILC refines its pseudo-partial
derivatives.  Two refinements:

``"rls"``
    recursive least squares on the banded model of
    :class:`~masilc.identification.banded.BandedLeastSquares`, continued
    from the identification's own normal equations: after every trial the
    estimate is the least-squares fit of *all* trials so far
    (identification and learning), optionally with exponential forgetting
    λ ∈ (0, 1].  Without noise and with a band that covers the plant's lag
    it stays exact; with noise its variance falls like 1/(number of trials)
    instead of staying at the identification's 2χ²/(Qδ²).
``"broyden"``
    the rank-one (Broyden / projection) update of the pseudo-Jacobian used
    by model-free adaptive ILC, on consecutive trials,

        Ĝ ← Ĝ + (Δy − Ĝ Δu) Δuᵀ / (μ + ΔuᵀΔu)

    row by row, with Δu restricted to the row's band (causality: row t
    sees Δu(s) for s <= t only).  It makes
    Ĝ reproduce the last measured Δy exactly (for μ = 0), and without noise
    the error of Ĝ never grows in the Frobenius norm, but it converges to G
    only in the directions the inputs have explored.

The refiner works per agent on the agent's own u_j and y_j only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.identification.banded import BandedLeastSquares
from masilc.identification.model import DesignResult

__all__ = ["OnlineRefiner", "REFINE_MODES", "estimator_for"]

REFINE_MODES = ("rls", "broyden")


def estimator_for(model, u0: np.ndarray) -> BandedLeastSquares:
    """Normal equations equivalent to ``model``'s identification.

    A design of :mod:`masilc.identification.comb` or ``auto`` carries its own;
    for the paper's N-step result the N-step trials are rebuilt from its
    estimates (base output and Ĝ, Q experiments), which reproduces the same
    least-squares information exactly.
    """
    if model.estimator is not None:
        return model.estimator.copy()
    lifted = model.lifted
    if lifted is None:
        raise MasilcError("online refinement needs an identified lifted matrix (method 'none' has none)")
    M, N = u0.shape
    delta = np.asarray(model.delta, dtype=float)
    Q = int(model.repeats or 1)
    base = np.asarray(model.base_outputs, dtype=float).mean(axis=0)
    est = BandedLeastSquares(u0, N)
    U = np.broadcast_to(u0, (N + 1, M, N)).copy()
    t = np.arange(N)
    U[1 + t, :, t] += delta.T
    # outputs consistent with the estimate: y_s = base + δ_s Ĝ[:, :, s]
    Y = np.broadcast_to(base, (N + 1, M, N)).copy()
    Y[1:] += (lifted * delta[:, None, :]).transpose(2, 0, 1)
    est.add(U, Y, weight=float(Q))
    est.count = Q * (N + 1)
    return est


@dataclass(frozen=True)
class OnlineRefiner:
    """The state of an online refinement (immutable: :meth:`update` returns a new one).

    Attributes
    ----------
    mode : str
        "rls" or "broyden".
    model : DesignResult
        The current model (``lifted``, ``iocp``), an IdentificationResult.
    estimator : BandedLeastSquares or None
        The normal equations (rls).
    forgetting : float
    last : tuple or None
        (u, y) of the last trial (broyden).
    updates : int
        Learning trials used so far.
    mu : float
        μ >= 0 of the Broyden update.
    bandwidth : int
        w: Markov parameters per row that are refined.
    """

    mode: str
    model: object
    estimator: BandedLeastSquares | None
    forgetting: float = 1.0
    last: tuple | None = None
    updates: int = 0
    mu: float = 0.0
    bandwidth: int = 0

    @classmethod
    def start(cls, model, u0, mode: str = "rls", *, forgetting: float = 1.0, mu: float = 0.0) -> "OnlineRefiner":
        """Begin refining ``model`` (an identification result) for base input u0 ``(M, N)``."""
        if mode not in REFINE_MODES:
            raise MasilcError(f"refine: expected one of {', '.join(REFINE_MODES)}, got {mode!r}")
        forgetting = finite_real(forgetting, "forgetting", positive=True)
        if forgetting > 1:
            raise MasilcError(f"forgetting: must be in (0, 1], got {forgetting}")
        if forgetting < 1 and mode == "broyden":
            raise MasilcError("forgetting: applies to refine = 'rls' (a weighted least-squares fit of all trials); the Broyden update fits the last trial only, with no weighted past to forget")
        u0 = np.asarray(u0, dtype=float)
        est = estimator_for(model, u0)
        if mode == "broyden":
            last = (u0.copy(), np.asarray(model.base_outputs, dtype=float)[0])
            return cls(mode=mode, model=model, estimator=None, last=last, mu=finite_real(mu, "mu", nonnegative=True),
                       forgetting=forgetting, bandwidth=est.bandwidth)
        return cls(mode=mode, model=model, estimator=est, forgetting=forgetting, bandwidth=est.bandwidth)

    def update(self, u, y) -> "OnlineRefiner":
        """The refiner after one more measured trial: inputs u and outputs y ``(M, N)``."""
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        if self.mode == "rls":
            est = self.estimator.copy()
            if self.forgetting < 1:
                est.forget(self.forgetting)
            est.add(u, y)
            theta = est.solve(what="online refinement")
            lifted, base = est.unpack(theta)
            model = _refined(self.model, lifted, base, self.updates + 1)
            return replace(self, estimator=est, model=model, updates=self.updates + 1)
        u_prev, y_prev = self.last
        du, dy = u - u_prev, y - y_prev
        G = np.asarray(self.model.lifted, dtype=float)
        N = G.shape[1]
        t, s = np.indices((N, N))
        mask = ((t >= s) & (t - s < self.bandwidth)).astype(float)
        resid = dy - np.einsum("jts,js->jt", G, du)
        # row t's regressor is Δu restricted to its band: the update interpolates each row's new datum
        X = mask[None] * du[:, None, :]                       # (M, N, N)
        denom = self.mu + np.einsum("jts,jts->jt", X, X)
        gain = np.divide(resid, denom, out=np.zeros_like(resid), where=denom > 0)
        G = G + gain[:, :, None] * X
        model = _refined(self.model, G, None, self.updates + 1)
        return replace(self, model=model, last=(u, y), updates=self.updates + 1)


def _refined(model, lifted, base, updates: int):
    N = lifted.shape[1]
    iocp = lifted[:, np.arange(N), np.arange(N)].copy()
    details = dict(model.details or {})
    details["refined_with_learning_trials"] = updates
    return DesignResult(iocp=iocp, variance=None, experiments=iocp[None], lifted=lifted,
                        base_outputs=model.base_outputs, delta=model.delta, repeats=model.repeats,
                        trials=model.trials, method=model.method,
                        bandwidth=N if model.bandwidth is None else model.bandwidth, noise_std=model.noise_std,
                        base_estimate=base if base is not None else model.base_estimate, details=details)
