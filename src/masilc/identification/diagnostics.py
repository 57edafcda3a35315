"""What the identification trials say about their own noise, and whether the estimate carries information.

The N-step design (Theorems 1 and 3) perturbs the input of trial t at time
t only, so for a causal plant (eq. 2.1) the outputs y(1..t) of trial t are
those of the base trial of its experiment: their difference is pure
measurement noise, ω_t − ω_0, of variance 2χ² (Assumption 4).  Every
experiment repeats this N(N−1)/2 times per agent, so the noise can be
estimated even from Q = 1 (where the Q experiments give no variance):

    χ̂_j² = Σ (y_{j,t}(i) − y_{j,0}(i))² / (2·n),   i <= t, over n such pairs.

A plant that drifts from trial to trial (a gain that grows, a temperature
that rises) adds to y_t(i) − y_0(i) what moved in the t trials between
them, and χ̂ would count it as noise.  Consecutive trials of an experiment
are both unperturbed before the earlier one's perturbation, so
y_t(i) − y_{t−1}(i), i < t − 1, is noise plus one trial's drift: its mean
square against that of the differences from the base trial gives a drift
ratio per agent (about 1 for a plant that stays: both have expectation
2χ²).  Above :data:`DRIFT_RATIO` the trials drift: χ̂ is then taken from
the consecutive differences, and ``diagnostics["drift"]`` gives the numbers.

From χ̂ the standard error of ĝ_j(t) is χ̂·sqrt(2/Q)/δ_{j,t} (Theorem 3 and
Remark 4), and the ratio z = |ĝ|/se says whether the data support the sign
of the estimate that the paper's Assumption 2 (ĝ ≠ 0, the learning gain
1/ĝ) needs: below :data:`Z_REFUSE` the sign is not supported and the
identification is refused; below :data:`Z_WARN` a warning gives the
numbers, and the forecast's convergence claim is qualified (the ratio
g/ĝ of true to identified IOCP may lie anywhere in 1 ± 2/z, and the rate
ρ(I − diag(g/ĝ) P) may be above 1 although the identified data say it is
below).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from masilc._threads import blas_threads
from masilc.errors import ConvergenceWarning, IdentificationError

__all__ = ["NoiseProbe", "diagnose", "probe_diagnostics", "estimated_noise", "drifting", "Z_REFUSE", "Z_WARN", "DRIFT_RATIO"]

#: |ĝ| / se below this: the sign of the estimate is not supported (refused).
Z_REFUSE = 2.0
#: |ĝ| / se below this: a warning with the numbers.
Z_WARN = 4.0
#: Mean square of the differences from the base trial over that of consecutive trials above which the trials drift
#: (both are 2χ² for a plant that stays; the base trial's own noise, shared by all its differences, moves the
#: ratio by about sqrt(2/N) per agent).
DRIFT_RATIO = 2.0
#: Differences below ROUNDING times the largest base output are rounding, not noise or drift.
ROUNDING = 1e-9


class NoiseProbe:
    """Accumulates the pre-perturbation output differences of N-step experiments (pure noise).

    Call :meth:`add` with each perturbed trial's outputs, the base trial of
    its experiment and the time s of its perturbation.
    """

    def __init__(self, n_agents: int):
        self.sum_squares = np.zeros(n_agents)
        self.count = 0
        self.consecutive_squares = np.zeros(n_agents)
        self.consecutive_count = 0
        self._previous: tuple | None = None   # (s, outputs) of the last trial added
        self.scale = 0.0                      # the largest |y| of the base trials seen
        self.gain_num = np.zeros(n_agents)    # Σ n·y_0·(y_n − y_0) and Σ n²·y_0² (the drift rate, :meth:`drift_rate`)
        self.gain_den = np.zeros(n_agents)

    def add(self, s: int, outputs: np.ndarray, base: np.ndarray) -> None:
        """Outputs y(1..s) (indices 0..s-1) of the trial perturbed at t = s equal the base trial's but for noise."""
        if s > 0:
            d = outputs[:, :s] - base[:, :s]
            self.sum_squares += np.einsum("ij,ij->i", d, d)
            self.count += s
            n = s + 1   # trials since the base trial of the experiment
            self.gain_num += n * np.einsum("ij,ij->i", base[:, :s], d)
            self.gain_den += n * n * np.einsum("ij,ij->i", base[:, :s], base[:, :s])
        self.scale = max(self.scale, float(np.max(np.abs(base))) if base.size else 0.0)
        if self._previous is not None and self._previous[0] == s - 1 and s > 1:
            d = outputs[:, :s - 1] - self._previous[1][:, :s - 1]   # both unperturbed there: noise (and drift)
            self.consecutive_squares += np.einsum("ij,ij->i", d, d)
            self.consecutive_count += s - 1
        self._previous = (s, np.array(outputs, dtype=float))

    def drift_ratio(self) -> np.ndarray | None:
        """Per agent ``(M,)``: mean square of the differences from the base over that of consecutive trials."""
        if self.count == 0 or self.consecutive_count == 0:
            return None
        base = self.sum_squares / self.count
        consecutive = self.consecutive_squares / self.consecutive_count
        rounding = (ROUNDING * self.scale) ** 2   # differences at the rounding level of the outputs: no test
        base, consecutive = np.where(base > rounding, base, 0.0), np.where(base > rounding, consecutive, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(consecutive > 0, base / consecutive, np.where(base > 0, np.inf, 1.0))

    def drift_rate(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The relative drift per trial r_j and its standard error, each ``(M,)``, or None without samples.

        The drift seen as a common gain on the output: y_n(i) ≈ (1 + r_j n) y_0(i) at the unperturbed samples
        i < s of the trial n = s + 1 trials after the base trial, so that least squares over all of them gives

            r̂_j = Σ n y_0(i) (y_n(i) − y_0(i)) / Σ n² y_0(i)²,   se(r̂_j) = √2 χ̂_j / √(Σ n² y_0(i)²),

        with χ̂_j from consecutive trials (a difference of two trials has variance 2χ̂_j²).  An agent whose base
        output is zero there shows no gain drift (rate 0, infinite standard error).
        """
        if self.count == 0:
            return None
        chi = np.sqrt(self.consecutive_squares / (2.0 * max(self.consecutive_count, 1)))
        ok = self.gain_den > 0
        rate = np.divide(self.gain_num, self.gain_den, out=np.zeros_like(self.gain_num), where=ok)
        se = np.full_like(rate, np.inf)
        se[ok] = np.sqrt(2.0) * chi[ok] / np.sqrt(self.gain_den[ok])
        return rate, se

    def noise_std(self) -> np.ndarray | None:
        """χ̂_j per agent ``(M,)``, or None without any pre-perturbation sample (N = 1).

        From the consecutive trials when the trials drift (:data:`DRIFT_RATIO`), else from the base trial.
        """
        if self.count == 0:
            return None
        ratio = self.drift_ratio()
        if ratio is not None and float(np.max(ratio)) > DRIFT_RATIO:
            return np.sqrt(self.consecutive_squares / (2.0 * self.consecutive_count))
        return np.sqrt(self.sum_squares / (2.0 * self.count))

    @classmethod
    def stacked(cls, probes) -> "NoiseProbe":
        """One probe of all agents from probes of some agents each, fed the same trials (in agent order).

        Its sums are theirs side by side and its scale the largest: what one
        probe fed the stacked outputs would hold, bit for bit.
        """
        probes = list(probes)
        counts = {(p.count, p.consecutive_count) for p in probes}
        if not probes or len(counts) != 1:
            raise ValueError("NoiseProbe.stacked: the probes were not fed the same trials")
        out = cls(0)
        out.sum_squares = np.concatenate([np.asarray(p.sum_squares, dtype=float) for p in probes])
        out.consecutive_squares = np.concatenate([np.asarray(p.consecutive_squares, dtype=float) for p in probes])
        out.gain_num = np.concatenate([np.asarray(p.gain_num, dtype=float) for p in probes])
        out.gain_den = np.concatenate([np.asarray(p.gain_den, dtype=float) for p in probes])
        out.count, out.consecutive_count = probes[0].count, probes[0].consecutive_count
        out.scale = max(float(p.scale) for p in probes)
        return out

    def drift(self) -> dict | None:
        """The drift test's numbers (JSON-able) when the trials drift, else None."""
        ratio = self.drift_ratio()
        if ratio is None or not float(np.max(ratio)) > DRIFT_RATIO:
            return None
        j = int(np.argmax(ratio))
        rate, se = self.drift_rate()
        return {"ratio": [float(r) for r in ratio], "threshold": DRIFT_RATIO,
                "rate": [float(r) for r in rate], "rate_se": [float(x) if np.isfinite(x) else None for x in se],
                "noise_std_from_base": np.sqrt(self.sum_squares / (2.0 * self.count)).tolist(),
                "note": (f"the pre-perturbation outputs differ from the base trial's {float(ratio[j]):.3g} x as much "
                         f"(in mean square) as between consecutive trials (agent {j + 1}; > {DRIFT_RATIO:g}): the "
                         "plant drifts from trial to trial; the noise std is estimated from consecutive trials")}


def probe_diagnostics(iocp: np.ndarray, delta: np.ndarray, repeats: int, probe: NoiseProbe) -> dict:
    """:func:`diagnose` on the noise ``probe`` estimates, with its drift test (``"drift"``) when the trials drift.

    What the N-step estimate records as ``diagnostics``.
    """
    diagnostics = diagnose(iocp, delta, repeats, probe.noise_std(), probe.count)
    drift = probe.drift()
    if drift is not None:
        diagnostics["drift"] = drift
        diagnostics["notes"].append(drift["note"])
    return diagnostics


def drifting(model) -> dict | None:
    """The drift the identification trials showed (``diagnostics["drift"]``, :class:`NoiseProbe`), or None."""
    return (model.diagnostics or {}).get("drift")


def estimated_noise(model) -> float | None:
    """χ̂, the measurement noise std an identification result reveals, or None.

    From a design's residual standard deviation (``noise_std``), the N-step
    single-experiment variance 2χ²/δ² of Theorem 3 (Q > 1):
    χ̂ = sqrt(mean(variance · δ² / 2)), or, with Q = 1, the pre-perturbation
    differences of the N-step trials (:class:`NoiseProbe`, the per-agent
    χ̂_j in ``diagnostics["noise_std"]``): χ̂ = sqrt(mean_j χ̂_j²).

    Parameters
    ----------
    model : IdentifiedModel

    Returns
    -------
    float or None
    """
    std = model.noise_std
    if std is not None and np.isfinite(std):
        return float(std)
    var, delta = model.variance, model.delta
    if var is not None and delta is not None:
        return float(np.sqrt(np.mean(np.asarray(var) * np.asarray(delta) ** 2 / 2.0)))
    per_agent = (model.diagnostics or {}).get("noise_std")
    if per_agent is not None:
        chi = np.asarray(per_agent, dtype=float)
        if chi.size and np.all(np.isfinite(chi)):
            return float(np.sqrt(np.mean(chi ** 2)))
    return None


@blas_threads()
def _rate(ratio_rows: np.ndarray, P: np.ndarray) -> float:
    eye = np.eye(P.shape[0])
    return float(max(np.max(np.abs(np.linalg.eigvals(eye - r[:, None] * P))) for r in ratio_rows))


def remedy(iocp_row: np.ndarray, se_row: np.ndarray, delta: float, repeats: int, j: int, t: int) -> str:
    """What would make agent j's IOCP identifiable: the δ or Q that puts |IOCP|/se at :data:`Z_WARN`.

    Theorem 3 and Remark 4 give se = χ̂·√(2/Q)/δ.  The size of the IOCP is
    estimated by the mean m of the agent's estimates over t (standard error
    s = √(Σ_t se_t²)/N), which averages N samples of the noise: where
    |m| >= 2s the IOCP is about |m|, and δ·Z_WARN·se_t/|m| (or Q·(Z_WARN·se_t/|m|)²)
    would identify it at the warning threshold; where |m| < 2s even the mean
    is within the noise, and |m| + 2s bounds the IOCP from above, so the
    same figures at |m| + 2s are the least that could do.
    """
    n = iocp_row.size
    m = float(np.mean(iocp_row))
    s = float(np.sqrt(np.sum(se_row ** 2))) / n
    se = float(se_row[t])
    clear = abs(m) >= 2.0 * s
    size = abs(m) if clear else abs(m) + 2.0 * s
    factor = Z_WARN * se / size
    need_delta, need_q = delta * factor, int(math.ceil(repeats * factor * factor))
    if clear:
        return (f"the IOCP of agent {j + 1} is about {abs(m):.3g} (the mean of its {n} estimates over t, standard "
                f"error {s:.3g}), so the data are too noisy to identify it at every t: with se = "
                f"chi*sqrt(2/Q)/delta (Theorem 3, Remark 4), delta >= {need_delta:.3g} (at Q = {repeats}) or "
                f"repeats Q >= {need_q} (at delta = {delta:.3g}) would give |IOCP|/se >= {Z_WARN:g}")
    return (f"the IOCP is not identifiable at this signal-to-noise ratio: even the mean of agent {j + 1}'s {n} "
            f"estimates over t, {m:.3g}, is within two standard errors ({s:.3g}) of zero, so its IOCP is at most "
            f"about {size:.3g}; with se = chi*sqrt(2/Q)/delta (Theorem 3, Remark 4) that needs at least "
            f"delta >= {need_delta:.3g} (at Q = {repeats}) or repeats Q >= {need_q} (at delta = {delta:.3g}) for "
            f"|IOCP|/se >= {Z_WARN:g}, more for a smaller IOCP")


def diagnose(iocp: np.ndarray, delta: np.ndarray, repeats: int, noise_std, samples: int, *,
             P: np.ndarray | None = None, warn: bool = True, refuse: bool = True) -> dict:
    """Judge an IOCP estimate against the noise the trials showed.

    Parameters
    ----------
    iocp : ndarray, shape (M, N)
        ĝ_j(t).
    delta : ndarray, shape (M, N)
        δ_{j,t} of the design.
    repeats : int
        Q.
    noise_std : ndarray, shape (M,), or None
        χ̂_j (None: the trials cannot show it).
    samples : int
        Pre-perturbation samples per agent behind ``noise_std``.
    P : ndarray, shape (M, M), optional
        L + S, to bound the asymptotic rate over the uncertainty of ĝ.
    warn, refuse : bool
        Emit a ConvergenceWarning below Z_WARN; raise IdentificationError below Z_REFUSE.

    Returns
    -------
    dict
        JSON-able: ``noise_std`` per agent, ``samples``, ``min_z`` and where,
        ``sign_changes`` along t per agent, ``rate_bound`` (the worst
        ρ(I − r P) for uniform ratios r = 1 ± 2/min_z, when P is given),
        ``informative`` (min_z >= Z_WARN) and ``notes``.
    """
    iocp = np.asarray(iocp, dtype=float)
    M, N = iocp.shape
    signs = np.sign(iocp)
    changes = [int(np.count_nonzero(np.diff(signs[j]) != 0)) for j in range(M)]
    out = {"noise_std": None, "samples": int(samples), "min_z": None, "at": None,
           "sign_changes": changes, "rate_bound": None, "informative": None, "notes": []}
    if noise_std is None:
        note = ("the noise cannot be estimated from these trials (N = 1 and Q = 1 leave no repeated samples); "
                "the size and sign of the identified IOCPs are unchecked")
        out["notes"].append(note)
        if warn and repeats == 1:
            warnings.warn(note, ConvergenceWarning, stacklevel=3)
        return out
    chi = np.asarray(noise_std, dtype=float)
    out["noise_std"] = chi.tolist()
    se = chi[:, None] * math.sqrt(2.0 / repeats) / np.asarray(delta, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(se > 0, np.abs(iocp) / se, np.inf)
    j, t = np.unravel_index(int(np.argmin(z)), z.shape)
    zmin = float(z[j, t])
    out["min_z"] = zmin if math.isfinite(zmin) else None
    out["at"] = {"agent": int(j) + 1, "t": int(t), "iocp": float(iocp[j, t]), "standard_error": float(se[j, t])}
    out["informative"] = bool(zmin >= Z_WARN)
    where = (f"agent {j + 1}, t = {t}: identified IOCP {iocp[j, t]:.3g} with standard error {se[j, t]:.3g} "
             f"(noise std {chi[j]:.3g} estimated from {samples} repeated samples, delta = {delta[j, t]:.3g}, "
             f"Q = {repeats})")
    if P is not None and math.isfinite(zmin) and zmin > 0:
        spread = min(2.0 / zmin, 10.0)
        rows = np.array([np.full(M, 1.0 - spread), np.full(M, 1.0 + spread)])
        out["rate_bound"] = _rate(rows, np.asarray(P, dtype=float))
    if zmin < Z_REFUSE:
        sign_note = f"; its sign changes {changes[j]} time(s) along t" if changes[j] else ""
        message = (f"{where}: |IOCP|/se = {zmin:.2g} < {Z_REFUSE:g}, so the data cannot support the sign of the "
                   f"estimate that Assumption 2 and the gain 1/IOCP need{sign_note}; "
                   + remedy(iocp[j], se[j], float(delta[j, t]), repeats, j, t))
        if refuse:
            raise IdentificationError(message)
        out["notes"].append(message)
    elif zmin < Z_WARN:
        bound = out["rate_bound"]
        message = (f"{where}: |IOCP|/se = {zmin:.2g}: the identified IOCPs carry little information; the forecast "
                   "assumes they are exact" + (f", and within 2 standard errors the asymptotic rate may reach "
                                                f"{bound:.3g}" if bound is not None else ""))
        out["notes"].append(message)
        if warn:
            warnings.warn(message, ConvergenceWarning, stacklevel=3)
    return out
