"""Online refinement of the identified model from the learning trials themselves.

Every learning trial is one more experiment on the plant: with the lifted
model of eq. 3.1 (eq. 4.2 with noise), trial k gives

    y_k = a + G_j (u_k − u0) + ω_k,   and between trials   Δy = G_j Δu + Δω,

so the identified Ĝ_j (and ĝ_j, its diagonal) can be refined at no extra
plant cost, as model-free adaptive ILC refines its pseudo-partial
derivatives.  Two refinements, each with or without forgetting:

``"rls"``
    recursive least squares on the banded model of
    :class:`~masilc.identification.banded.BandedLeastSquares`, continued
    from the identification's own normal equations: after every trial the
    estimate is the least-squares fit of *all* trials so far
    (identification and learning).  Without noise and with a band that
    covers the plant's lag it stays exact; with noise its variance falls
    like 1/(number of trials) instead of staying at the identification's
    2χ²/(Qδ²).
``"broyden"``
    the rank-one (Broyden / projection) update of the pseudo-Jacobian used
    by model-free adaptive ILC, on consecutive trials,

        Ĝ ← Ĝ + (Δy − Ĝ Δu) Δuᵀ / (μ + ΔuᵀΔu)

    row by row, with Δu restricted to the row's band (causality: row t
    sees Δu(s) for s <= t only).  It makes
    Ĝ reproduce the last measured Δy exactly (for μ = 0), and without noise
    the error of Ĝ never grows in the Frobenius norm, but it converges to G
    only in the directions the inputs have explored.

**Forgetting** λ ∈ (0, 1) (a plant that drifts from trial to trial).  Each
row t of each agent is then fitted by exponentially weighted least squares
with *stabilised* forgetting: before a trial is added, its normal
equations A_t θ_t = b_t become

    A_t ← λ A_t + (1 − λ) F_t,    b_t ← λ b_t + (1 − λ) F_t θ̂_t,

(the information λ forgets is replaced by a floor F_t centred on the
current estimate; Kulhavý & Zarrop 1993), then the trial's equation
(x xᵀ, x y) is added and θ̂_t solved
(:meth:`~masilc.identification.banded.BandedLeastSquares.forget_toward`).
A trial k − i back weighs λ^i: the fit follows a plant that moves, with a
memory of about 1/(1 − λ) trials, and where the recent trials do not
determine every parameter it makes the least change (in the F_t-metric)
to the current estimate that fits them, as the Broyden update does for
the last pair alone.  F_t is diagonal: the identification's information
per parameter divided by its trials (one average identification trial),
so A_t ⪰ F_t after any number of trials: the covariance A_t⁻¹ stays below
F_t⁻¹ in every direction, whatever the inputs excite (no wind-up; plain
exponential forgetting, A_t ← λ A_t, lets the information of a direction
that learning no longer excites decay to zero and the estimate there
wind up on the noise), and such a direction keeps its estimate.

* ``"rls"`` with forgetting fits the levels y_k = a + G(u_k − u0) (a and G
  together follow the plant at the inputs learning sends);
* ``"broyden"`` with forgetting fits the secant pairs of consecutive trials,
  Δy_k = c + G Δu_k, where c (one number per agent and sample) is the change
  of the output between trials at an unchanged input: the drift itself, which
  a secant update without it would take for a response to Δu.  It starts
  from the identification's information on G, with c = 0 worth one trial.

Each update solves the rows' normal equations (O(M N w³)), as ``"rls"``
without forgetting does.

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
    floor : ndarray, shape (M, N, w+1), or None
        With forgetting λ < 1: the diagonal of the information floor F_t per agent and row.
    theta : ndarray, shape (M, N, w+1), or None
        With forgetting λ < 1: the current estimate θ̂_t = [a or c, the band of Ĝ's row t].
    """

    mode: str
    model: object
    estimator: BandedLeastSquares | None
    forgetting: float = 1.0
    last: tuple | None = None
    updates: int = 0
    mu: float = 0.0
    bandwidth: int = 0
    floor: np.ndarray | None = None
    theta: np.ndarray | None = None

    @classmethod
    def start(cls, model, u0, mode: str = "rls", *, forgetting: float = 1.0, mu: float = 0.0) -> "OnlineRefiner":
        """Begin refining ``model`` (an identification result) for base input u0 ``(M, N)``."""
        if mode not in REFINE_MODES:
            raise MasilcError(f"refine: expected one of {', '.join(REFINE_MODES)}, got {mode!r}")
        forgetting = finite_real(forgetting, "forgetting", positive=True)
        if forgetting > 1:
            raise MasilcError(f"forgetting: must be in (0, 1], got {forgetting}")
        u0 = np.asarray(u0, dtype=float)
        est = estimator_for(model, u0)
        floor = est.information_floor() if forgetting < 1 else None
        if mode == "broyden":
            last = (u0.copy(), np.asarray(model.base_outputs, dtype=float)[0])
            mu = finite_real(mu, "mu", nonnegative=True)
            if forgetting == 1:
                return cls(mode=mode, model=model, estimator=None, last=last, mu=mu, forgetting=forgetting,
                           bandwidth=est.bandwidth)
            # the secant model Δy = c + G Δu: the identification's information on G; c = 0, worth one trial
            est.A[..., 0, :] = 0.0
            est.A[..., :, 0] = 0.0
            est.A[..., 0, 0] = floor[..., 0]
            theta = est.pack(np.asarray(model.lifted, dtype=float), np.zeros(u0.shape))
            est.b = np.einsum("jtpq,jtq->jtp", est.A, theta)
            est.yy = np.einsum("jtp,jtp->jt", theta, est.b)
            return cls(mode=mode, model=model, estimator=est, last=last, mu=mu, forgetting=forgetting,
                       bandwidth=est.bandwidth, floor=floor, theta=theta)
        theta = None if floor is None else est.solve(what="online refinement")
        return cls(mode=mode, model=model, estimator=est, forgetting=forgetting, bandwidth=est.bandwidth,
                   floor=floor, theta=theta)

    def update(self, u, y) -> "OnlineRefiner":
        """The refiner after one more measured trial: inputs u and outputs y ``(M, N)``."""
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        if self.forgetting < 1:   # stabilised forgetting (module doc): levels (rls) or secant pairs (broyden)
            est = self.estimator.copy()
            est.forget_toward(self.forgetting, self.floor, self.theta)
            if self.mode == "rls":
                est.add(u, y)
            else:
                est.add(est.u0 + (u - self.last[0]), y - self.last[1])
            theta = est.solve_regular()
            lifted, first = est.unpack(theta)
            if self.mode == "rls":
                model = _refined(self.model, lifted, first, self.updates + 1)
            else:
                model = _refined(self.model, lifted, None, self.updates + 1, drift=first)
            return replace(self, estimator=est, model=model, theta=theta, updates=self.updates + 1,
                           last=(u, y) if self.mode == "broyden" else None)
        if self.mode == "rls":
            est = self.estimator.copy()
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


def _refined(model, lifted, base, updates: int, drift=None):
    N = lifted.shape[1]
    iocp = lifted[:, np.arange(N), np.arange(N)].copy()
    details = dict(model.details or {})
    details["refined_with_learning_trials"] = updates
    if drift is not None:   # c of the secant fit with forgetting: the output's change per trial at a fixed input
        details["drift_per_trial"] = float(np.abs(drift).max())
    return DesignResult(iocp=iocp, variance=None, experiments=iocp[None], lifted=lifted,
                        base_outputs=model.base_outputs, delta=model.delta, repeats=model.repeats,
                        trials=model.trials, method=model.method,
                        bandwidth=N if model.bandwidth is None else model.bandwidth, noise_std=model.noise_std,
                        base_estimate=base if base is not None else model.base_estimate, details=details)
