"""Robustness of the law auto on plants that are not their identified model (issue 15's targets; run by hand).

    python benchmarks/bench_robust.py                      # every case, seeds 0 1 2
    python benchmarks/bench_robust.py --only saturating,bilinear --seeds 0
    python benchmarks/bench_robust.py --only linear        # the linear results that must stay
    python benchmarks/bench_robust.py --list

Every case is a multi-agent plant seen only through trials, a reference,
a graph, an identification design and a budget of plant trials in all
(identification included).  ``auto`` and every fixed law at a few gains
run on identical plants, noise seeds and budgets; a model-free law spends
no identification trial and learns for the whole budget.  For each run
the true (noise-free) max_{j,t}|e| is recorded at every iteration; a run
that raises (e.g. a plant output that overflowed) counts as failed.

Targets (issue 15), checked per case:

* ``safe``: auto's true max|e| never rises above 1.05 x the initial plus
  the noise band q·χ (q = √(2 ln 2MN), χ the plant's noise std), and it
  never sends a non-finite input, on every seed;
* ``tol``: where a fixed law reaches the tolerance (true max|e|, on every
  seed), auto reaches it in <= 1.5 x that law's total trials;
* ``final``: elsewhere, auto's final true max|e| (mean over seeds) is
  <= 1.1 x the best fixed law's.

``auto`` runs after the case's identification design (the paper's N-step
design unless the case says otherwise), as the fixed laws that read a
model do; ``auto, method auto`` runs after the identification
``method = "auto"`` chooses (:class:`~masilc.identification.auto.AutoDesign`:
a probe, then a comb of a few trials where the Markov parameters die out,
else the N-step design), within the same budget of trials in all (run
once to learn how many trials the design takes, then again, same seed,
with the iterations that fit the budget, so that a law planning its
averaging for K iterations gets the K it plans for): the
whole automatic pipeline a user gets with ``method = "auto"`` and
``law = "auto"``.  Its targets are printed beside auto's
(``method auto: ...``).  A model-free fixed law spends no trial on an
identification, so where it reaches the tolerance within the 81 trials of
the N-step design, auto after that design cannot, whatever it chooses.

The nonlinear plants are written here from textbook models (``Agents``:
x(t+1) = f(t, x, u), y = h(x), vectorised over trials and agents):
robot arms with gravity and viscous and Coulomb friction, a saturating
actuator and a bilinear input term on the paper's Example 1 agents,
kinematic (unicycle) vehicles steered by their turn rate, tanks
drained through an orifice (Torricelli), and forced Van der Pol
oscillators under noise (a case added after auto's choice was last
changed, not tuned on).  The model-error cases are the
paper's N-step identification with Q = 1 under noise, strong noise on a
tight budget, a lightly damped long horizon with an input limit, and
non-minimum-phase agents; one plant drifts (its output gains grow by 1 %
every 10 trials).  The P-type gains are set relative to the median |ĝ| and
the norm-optimal weights relative to the median ‖Ĝ_j‖₂² of an
identification that is not counted (it only fixes the laws' scale).
Figures are measured, never tuned.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import masilc
from masilc import ILCProblem, Safeguards, Topology
from masilc.identification.auto import AutoDesign
from masilc.identification.design import NoDesign
from masilc.laws import (ConstrainedLaw, GradientLaw, MaxNormLaw, NormOptimalLaw, PTypeLaw, ReciprocalIOCPLaw)
from masilc.scenario import builtin_scenario_path, load_scenario
from masilc.tuning import AutoLaw

# --------------------------------------------------------------------------- plants


class Agents:
    """M agents x(t+1) = f(t, x, u, k), y = h(x) (vectorised over trials and agents), measured with noise.

    ``f(t, x, u, k)``: x ``(B, M, n)``, u ``(B, M)``, k ``(B,)`` the plant's trial index (for drift).
    """

    def __init__(self, f, h, x0, horizon, noise_std=0.0, seed=0):
        self.f, self.h = f, h
        self.x0 = np.asarray(x0, dtype=float)
        self._m, self._n = self.x0.shape[0], int(horizon)
        self.noise_std = float(noise_std)
        self.rng = np.random.default_rng(seed)
        self.trials = 0
        self._last = None

    @property
    def n_agents(self):
        return self._m

    @property
    def horizon(self):
        return self._n

    def _simulate(self, U, first):
        U = np.asarray(U, dtype=float)
        B = U.shape[0]
        k = first + np.arange(B)
        x = np.broadcast_to(self.x0, (B, *self.x0.shape)).copy()
        Y = np.empty(U.shape)
        with np.errstate(all="ignore"):
            for t in range(self._n):
                x = self.f(t, x, U[:, :, t], k)
                Y[:, :, t] = self.h(x)
        return Y

    def run_trials(self, U):
        Y = self._simulate(U, self.trials)
        self._last = (np.array(U, dtype=float), Y.copy())
        self.trials += Y.shape[0]
        if self.noise_std > 0:
            Y = Y + self.noise_std * self.rng.standard_normal(Y.shape)
        return Y

    def noise_free_outputs(self, U):
        if self._last is not None and np.array_equal(self._last[0], U):
            return self._last[1].copy()
        return self._simulate(U, max(self.trials - 1, 0))


class Ex1Plant(Agents):
    """Example 1's agents (eqs. 5.1-5.4, N = 80) with an actuator nonlinearity, a bilinear input term or drift."""

    def __init__(self, noise_std=0.0, seed=0, actuator=None, bilinear=0.0, drift=0.0):
        c3 = np.array([84.0, 55.0, 75.0, 60.0])
        c3e = np.array([30.0, 30.0, 20.0, 30.0])
        c2 = np.array([30.0, 30.0, 30.0, 25.0])
        self._t = 0

        def f(t, x, u, k):
            a33 = 0.237 - 0.27 * np.exp(-2.0 * t)
            v = u if actuator is None else actuator(u)
            x1 = x[..., 0] + 0.009 * x[..., 1]
            x2 = x[..., 1] + 0.009 * x[..., 2]
            x3 = (-0.0540 * x[..., 0] - 0.2711 * x[..., 1] + a33 * x[..., 2] + 0.009 * v
                  + 2.0 * bilinear * x[..., 1] * u)
            self._t = t + 1
            self._k = k
            return np.stack([x1, x2, x3], axis=-1)

        def h(x):
            t = self._t
            scale = (1.0 + drift * (self._k // 10))[:, None]    # output gains grow by `drift` every 10 trials
            return scale * (6.0 * x[..., 0] + c2 * x[..., 1] + (c3 + c3e * np.exp(-2.0 * t)) * x[..., 2])

        super().__init__(f, h, np.zeros((4, 3)), 80, noise_std, seed)


def robot_arms(noise_std=0.0, seed=0, N=50, dt=0.02):
    """Four single-link arms I θ'' = u − m g l sin θ − b θ' − f_c tanh(θ'/0.01) (semi-implicit Euler, dt), y = θ."""
    m = np.array([1.0, 1.2, 0.8, 1.1])
    length = np.array([0.5, 0.45, 0.55, 0.5])
    inertia = m * length ** 2
    visc = np.array([0.1, 0.15, 0.08, 0.12])
    coul = np.array([0.2, 0.25, 0.15, 0.2])

    def f(t, x, u, k):
        th, om = x[..., 0], x[..., 1]
        acc = (u - m * 9.81 * length * np.sin(th) - visc * om - coul * np.tanh(om / 0.01)) / inertia
        om_next = om + dt * acc
        return np.stack([th + dt * om_next, om_next], axis=-1)

    return Agents(f, lambda x: x[..., 0], np.zeros((4, 2)), N, noise_std, seed)


def vehicles(noise_std=0.0, seed=0, N=60, dt=0.05, speed=1.0):
    """Four unicycles at constant speed steered by their turn rate u: p' = v cos θ, q' = v sin θ, θ' = u; y = q
    (semi-implicit Euler: the heading is updated first)."""
    v = speed * np.array([1.0, 0.9, 1.1, 1.05])

    def f(t, x, u, k):
        p, q, th = x[..., 0], x[..., 1], x[..., 2]
        th_next = th + dt * u
        return np.stack([p + dt * v * np.cos(th_next), q + dt * v * np.sin(th_next), th_next], axis=-1)

    return Agents(f, lambda x: x[..., 1], np.zeros((4, 3)), N, noise_std, seed)


def tanks(noise_std=0.0, seed=0, N=60, dt=0.5):
    """Four tanks A h' = q·u − a √(2 g h) (Torricelli; the pump may also drain), y = h; from h = 0.2."""
    area = np.array([1.0, 1.2, 0.9, 1.1])
    orifice = np.array([0.02, 0.025, 0.018, 0.022])
    pump = np.array([0.1, 0.12, 0.09, 0.11])

    def f(t, x, u, k):
        h = x[..., 0]
        out = orifice * np.sqrt(2 * 9.81 * np.maximum(h, 0.0))
        return (h + dt * (pump * u - out) / area)[..., None]

    return Agents(f, lambda x: x[..., 0], np.full((4, 1), 0.2), N, noise_std, seed)


def van_der_pol(noise_std=0.0, seed=0, N=60, dt=0.05):
    """Four forced Van der Pol oscillators x'' = μ (1 − x²) x' − x + u, μ = 0.5..1 (negative damping inside |x| < 1,
    the textbook self-excited oscillator), from rest, semi-implicit Euler at dt; y = x."""
    mu = np.array([0.5, 0.7, 1.0, 0.8])

    def f(t, x, u, k):
        p, v = x[..., 0], x[..., 1]
        v_next = v + dt * (mu * (1.0 - p * p) * v - p + u)
        return np.stack([p + dt * v_next, v_next], axis=-1)

    return Agents(f, lambda x: x[..., 0], np.zeros((4, 2)), N, noise_std, seed)


def resonant(noise_std=0.0, seed=0, N=200):
    """Four lightly damped second-order agents, poles r e^{±iω} with r = 0.99..0.997, y = x1."""
    r = np.array([0.99, 0.993, 0.995, 0.997])
    w = np.array([0.12, 0.1, 0.08, 0.11])
    a1, a2 = 2 * r * np.cos(w), -r ** 2

    def f(t, x, u, k):
        return np.stack([a1 * x[..., 0] + a2 * x[..., 1] + 0.05 * u, x[..., 0]], axis=-1)

    return Agents(f, lambda x: x[..., 0], np.zeros((4, 2)), N, noise_std, seed)


def nonminimum_phase(noise_std=0.0, seed=0, M=10, N=40):
    """M second-order LTV agents y(t+1) = a1 y(t) + a2 y(t−1) + b0 u(t) + b1(t) u(t−1); every third has |b1| > |b0|
    (a zero outside the unit circle)."""
    j = np.arange(M)
    a1 = 1.2 - 0.02 * j
    a2 = -0.5 + 0.01 * j
    b0 = 1.0 + 0.05 * j
    b1_0 = np.where(j % 3 == 0, -1.6, 0.4)

    def f(t, x, u, k):
        y, y_prev, u_prev = x[..., 0], x[..., 1], x[..., 2]
        b1 = b1_0 * (1.0 + 0.1 * np.sin(0.2 * t))
        y_next = a1 * y + a2 * y_prev + b0 * u + b1 * u_prev
        return np.stack([y_next, y, u], axis=-1)

    return Agents(f, lambda x: x[..., 0], np.zeros((M, 3)), N, noise_std, seed)


# --------------------------------------------------------------------------- cases

EX1_L = np.array([[0.4, -0.4, 0, 0], [-0.2, 0.7, -0.5, 0], [0, -0.2, 0.7, -0.5], [0, 0, -0.2, 0.2]])
EX1_S = np.array([0.2, 0, 0, 0.2])


def ex1_topology():
    return Topology(EX1_L, EX1_S)


def chain(M):
    """A path graph 1 - 2 - ... - M with agents 1 and M pinned."""
    L = np.zeros((M, M))
    for i in range(M - 1):
        L[i, i + 1] = L[i + 1, i] = -0.5
    L[np.diag_indices(M)] = -L.sum(axis=1)
    S = np.zeros(M)
    S[0] = S[-1] = 0.5
    return Topology(L, S)


def ex1_reference(N=80):
    t = np.arange(1, N + 1)
    return 1.1 * np.sin(np.pi * t / 20) + 0.25 * np.cos(np.pi * t / 20)


@dataclass
class Case:
    name: str
    plant: object                  # seed -> Plant
    problem: ILCProblem
    budget: int                    # plant trials in all
    noise_std: float = 0.0
    delta: float = 1.0
    repeats: int = 1
    design: object = None          # None: the paper's N-step design
    tolerance: float | None = None
    input_limit: float | None = None
    note: str = ""
    fixed: list = field(default_factory=list)


def fixed_laws(limit=None, max_norm=False):
    out = [("paper g=1", ReciprocalIOCPLaw()), ("paper g=0.5", ReciprocalIOCPLaw(gain=0.5)),
           ("p-type g=0.5/g", "p-type 0.5"), ("p-type g=1/g", "p-type 1"),
           ("gradient g=1", GradientLaw()), ("gradient g=0.5", GradientLaw(gain=0.5)),
           ("norm-optimal r=1e-4", "norm-optimal 1e-4"), ("norm-optimal r=1e-2", "norm-optimal 1e-2")]
    if limit is not None:
        out.append(("constrained r=1e-4", "constrained 1e-4"))
        if max_norm:
            out.append(("max-norm", MaxNormLaw()))
    return out


def concrete(spec, ident, problem):
    """Laws whose parameter is relative to the identified model: P-type gains over |ĝ|, weights over ‖Ĝ‖²."""
    if not isinstance(spec, str):
        return spec
    kind, value = spec.rsplit(" ", 1)
    value = float(value)
    if kind == "p-type":
        g = np.abs(np.asarray(ident.iocp)) if ident is not None else np.ones(1)
        return PTypeLaw(gain=value / float(np.median(g[g > 0])))
    G = np.asarray(ident.lifted)
    s2 = float(np.median(np.linalg.norm(G, 2, axis=(1, 2)) ** 2))
    base = NormOptimalLaw(weight=value * s2)
    return ConstrainedLaw(base=base) if kind == "constrained" else base


def cases() -> dict:
    ex1_problem = ILCProblem(ex1_reference(), ex1_topology(), 0.1)
    out = {}
    out["saturating"] = Case(
        "saturating", lambda s: Ex1Plant(seed=s, actuator=lambda u: 2.0 * np.tanh(u / 2.0)), ex1_problem,
        budget=260, tolerance=1e-3, note="Example 1, actuator 2 tanh(u/2), noise-free, N-step (81 trials)")
    out["bilinear"] = Case(
        "bilinear", lambda s: Ex1Plant(seed=s, bilinear=1.0), ex1_problem, budget=260, tolerance=1e-3,
        note="Example 1, x3 gains 2 x2 u, noise-free, N-step")
    arm_ref = 0.6 * np.sin(np.pi * np.arange(1, 51) / 25.0) ** 2
    out["robot-arms"] = Case(
        "robot-arms", lambda s: robot_arms(seed=s), ILCProblem(arm_ref, ex1_topology(), 0.0), budget=200,
        delta=0.5, tolerance=1e-3, note="4 single-link arms, gravity, viscous and Coulomb friction, Example 1's graph")
    veh_ref = 0.5 * np.sin(np.pi * np.arange(1, 61) / 30.0)
    out["vehicles"] = Case(
        "vehicles", lambda s: vehicles(seed=s), ILCProblem(veh_ref, ex1_topology(), 0.0), budget=200, delta=0.2,
        tolerance=1e-3, note="4 unicycles steered by turn rate (y = v sin θ integrated), Example 1's graph")
    tank_ref = 0.2 + 0.15 * np.sin(np.pi * np.arange(1, 61) / 60.0)
    out["tanks"] = Case(
        "tanks", lambda s: tanks(seed=s), ILCProblem(tank_ref, ex1_topology(), 0.9), budget=200, delta=0.2,
        tolerance=1e-3, note="4 tanks drained through an orifice (sqrt), pump input, Example 1's graph")
    vdp_ref = 0.9 * np.sin(np.pi * np.arange(1, 61) / 30.0)
    out["van-der-pol"] = Case(
        "van-der-pol", lambda s: van_der_pol(noise_std=0.005, seed=s), ILCProblem(vdp_ref, ex1_topology(), 0.0),
        budget=200, noise_std=0.005, delta=0.5, tolerance=1e-2,
        note="4 forced Van der Pol oscillators (mu 0.5-1), noise 0.005, N-step Q = 1, Example 1's graph")
    ex2 = load_scenario(builtin_scenario_path("example2"))
    out["ex2-q1"] = Case(
        "ex2-q1", lambda s: ex2.plant(s), ex2.problem(), budget=200, noise_std=0.01, delta=10.0, repeats=1,
        note="Example 2, N-step identification Q = 1, 200 trials in all")
    out["strong-noise"] = Case(
        "strong-noise", lambda s: Ex1Plant(noise_std=0.05, seed=s), ex1_problem, budget=150, noise_std=0.05,
        delta=1.0, note="Example 1's agents, noise std 0.05, 150 trials, N-step")
    t = np.arange(1, 201)
    out["resonant"] = Case(
        "resonant", lambda s: resonant(seed=s), ILCProblem(np.sin(np.pi * t / 100.0) ** 2, ex1_topology(), 0.0),
        budget=400, delta=1.0, input_limit=6.0, note="poles 0.99-0.997, N = 200, input limit 6")
    nmp = chain(10)
    t = np.arange(1, 41)
    out["nonminimum-phase"] = Case(
        "nonminimum-phase", lambda s: nonminimum_phase(noise_std=0.01, seed=s),
        ILCProblem(np.sin(np.pi * t / 20.0), nmp, 0.0), budget=121, noise_std=0.01, delta=1.0,
        note="10 LTV agents on a path, every third non-minimum-phase, noise 0.01, N-step Q = 1")
    out["drift"] = Case(
        "drift", lambda s: Ex1Plant(noise_std=0.001, seed=s, drift=0.01), ex1_problem, budget=240,
        noise_std=0.001, note="Example 1, output gains +1 % every 10 trials, noise 0.001")
    # the nonlinear agents of scenario files ([[agents]] nonlinear): the shipped robot arms, and three of
    # benchmarks/cases (the car platoon with quadratic drag was added after auto's choice was last changed)
    here = Path(__file__).parent / "cases"
    for name, path, budget in (("robot-arms-file", builtin_scenario_path("robot_arms"), 200),
                               ("duffing-file", here / "duffing.toml", 200),
                               ("uav-saturating-file", here / "uav_saturating.toml", 150),
                               ("vehicles-drag-file", here / "vehicles_drag.toml", 200)):
        if Path(path).exists():
            out[name] = scenario_case(name, path, budget)
    for c in out.values():
        c.fixed = fixed_laws(c.input_limit, max_norm=c.problem.horizon <= 100)
    return out


def scenario_case(name, path, budget) -> Case:
    """A case from a scenario file: its plant (noise, seed offset), problem, identification, limit and tolerance."""
    sc = load_scenario(path)
    noise = getattr(sc.noise, "std", 0.0) or 0.0
    seed0 = sc.seed or 0
    return Case(name, lambda s, sc=sc, seed0=seed0: sc.plant(seed0 + s), sc.problem(), budget=budget,
                noise_std=float(noise), delta=float(np.max(sc.delta)), repeats=sc.repeats, tolerance=sc.tolerance,
                input_limit=sc.safeguards.input_limit, note=f"{Path(path).name}: {sc.description}")


# --------------------------------------------------------------------------- running

#: The row of auto with the identification it would choose itself (``method = "auto"``), beside the case's design.
AUTO_DESIGN = "auto, method auto"


def run_one(case: Case, law, seed: int, design=None, charged: int = 0):
    """One run within the case's budget; (true max|e| per iteration, total trials, stop reason, max|u|) or an error.

    ``design`` replaces the case's identification design (e.g. ``method = "auto"``).  ``charged`` plant trials were
    spent before the run on what set the law's parameter (the identification behind a P-type gain over |ĝ|): they
    count in the budget and in the trials to the tolerance, as the run's own identification does.
    """
    plant = case.plant(seed)
    M, N = case.problem.n_agents, case.problem.horizon
    model_free = getattr(law, "needs", "iocp") == "none"
    design = case.design if design is None else design
    if model_free:
        ident_trials = 0
    elif design is not None:
        ident_trials = None
    else:
        ident_trials = case.repeats * (N + 1)
    K = case.budget - 1 - charged - (ident_trials or 0) if ident_trials is not None else None
    safeguards = Safeguards(input_limit=case.input_limit) if case.input_limit else None
    if K is None:   # an adaptive design: plan for the budget, stop at it
        K = case.budget - 1
    try:
        design = design if not model_free else NoDesign()
        spec = (masilc.IdentificationSpec(delta=case.delta, repeats=case.repeats) if design is None
                else masilc.IdentificationSpec(design=design))
        h = masilc.run(plant, case.problem, law=law, identification=spec,
                       options=masilc.RunOptions(iterations=max(K, 1), analysis=False), safeguards=safeguards)
        extra = case.budget - (h.identification_trials + h.learning_trials)
        if ident_trials is None and not model_free and extra < 0:
            # an adaptive design's trials are known after the run: the same seed again with the iterations that fit
            # the budget (a law that plans its averaging or gain schedule for K must be told the K it gets)
            K = max(K + extra, 1)
            if isinstance(law, AutoLaw):
                law = dataclasses.replace(law, iterations=K)
            h = masilc.run(case.plant(seed), case.problem, law=law, identification=spec,
                           options=masilc.RunOptions(iterations=K, analysis=False), safeguards=safeguards)
    except masilc.IdentificationError as exc:   # the identification refused the plant: no learning trial was run
        return {"refused": str(exc)}
    except Exception as exc:   # a plant that overflowed, a refused input: the run failed
        return {"error": f"{type(exc).__name__}: {str(exc)[:120]}"}
    te = np.asarray(h.true_error_max, dtype=float).max(axis=1)
    ident = h.identification_trials + charged
    total = ident + h.learning_trials
    if total > case.budget:   # an adaptive design planned for the whole budget: the iterations within it count
        keep = case.budget - ident + (0 if ident else -1)
        te = te[:max(keep, 0) + 1]
        total = case.budget
    return {"true": te, "total": total, "ident": ident, "stop": h.metadata.get("stop_reason"),
            "umax": float(np.abs(h.inputs).max()), "choice": (h.metadata.get("law_choice") or {}).get("law")}


def trials_to(te, tolerance, ident):
    hit = np.flatnonzero(te <= tolerance)
    # iteration k's trial is the k-th learning trial after the identification (iteration 0 reuses its base trial
    # for the N-step design): total trials up to and including iteration k = ident + k (+1 without identification)
    return None if not hit.size else int(ident + hit[0] + (1 if ident == 0 else 0))


def evaluate(case: Case, seeds, verbose=True):
    M, N = case.problem.n_agents, case.problem.horizon
    band = np.sqrt(2 * np.log(2 * M * N)) * case.noise_std
    rows = {}
    laws = [("auto", AutoLaw(iterations=max(case.budget - 1 - case.repeats * (N + 1), 1), tolerance=case.tolerance)),
            (AUTO_DESIGN, AutoLaw(iterations=max(case.budget - 1, 1), tolerance=case.tolerance))]
    t0 = time.perf_counter()
    for label, spec in laws + case.fixed:
        per_seed = []
        for seed in seeds:
            law = spec
            if isinstance(spec, str):
                try:
                    ident = masilc.identify(case.plant(seed), case.problem.u0, case.delta, case.repeats)
                except masilc.IdentificationError as exc:
                    per_seed.append({"refused": str(exc)})
                    continue
                except masilc.MasilcError as exc:
                    per_seed.append({"error": f"{type(exc).__name__}: {str(exc)[:120]}"})
                    continue
                law = concrete(spec, ident, case.problem)
            # a model-free law whose gain was set from ĝ pays for the identification that measured ĝ
            charged = ident.trials if getattr(law, "needs", "iocp") == "none" and isinstance(spec, str) else 0
            per_seed.append(run_one(case, law, seed, AutoDesign(delta=case.delta) if label == AUTO_DESIGN else None,
                                    charged=charged))
        rows[label] = per_seed
    elapsed = time.perf_counter() - t0

    def summary(runs):
        if any("refused" in r for r in runs):
            return {"refused": next(r["refused"] for r in runs if "refused" in r)}
        if any("error" in r for r in runs):
            return {"failed": next(r["error"] for r in runs if "error" in r)}
        finals = [float(r["true"][-1]) for r in runs]
        hits = [trials_to(r["true"], case.tolerance, r["ident"]) if case.tolerance else None for r in runs]
        return {"final": float(np.mean(finals)), "peak": max(float(r["true"].max() / r["true"][0]) for r in runs),
                "trials": (max(hits) if case.tolerance and all(h is not None for h in hits) else None),
                "total": max(r["total"] for r in runs), "umax": max(r["umax"] for r in runs),
                "nonfinite": any(r["stop"] == "non_finite_input" for r in runs),
                "rise_ok": all(float(r["true"].max()) <= 1.05 * float(r["true"][0]) + band for r in runs)}

    table = {label: summary(runs) for label, runs in rows.items()}
    fixed = {k: v for k, v in table.items() if not k.startswith("auto") and "failed" not in v and "refused" not in v}
    verdict = {}
    for label, prefix in (("auto", ""), (AUTO_DESIGN, "method auto: ")):
        auto = table[label]
        if "refused" in auto:   # the identification refused the plant: no learning input was sent
            verdict[prefix + "safe"] = (True, "refused by the identification, no learning trial")
            verdict[prefix + "final"] = ((not fixed), "not applicable: every law's identification refuses the plant"
                                         if not fixed else f"refused where {', '.join(fixed)} ran")
            continue
        verdict[prefix + "safe"] = "failed" not in auto and auto["rise_ok"] and not auto["nonfinite"]
        reaching = {k: v["trials"] for k, v in fixed.items() if v.get("trials") is not None}
        if reaching:
            best_k, best_t = min(reaching.items(), key=lambda kv: kv[1])
            ok = "failed" not in auto and auto.get("trials") is not None and auto["trials"] <= 1.5 * best_t
            spent = min((r["ident"] for r in rows[label] if "true" in r), default=0)
            # a model-free law that reaches the tolerance within about the identification's own trials leaves the
            # law auto, which learns only after that identification, nothing to meet the target with
            unreachable = (f"; unreachable after this identification: it alone takes {spent} of the "
                           f"{1.5 * best_t:.0f} trials allowed" if spent + 1 > 1.5 * best_t else "")
            verdict[prefix + "tol"] = (ok, f"best fixed {best_k}: {best_t} trials; {label} {auto.get('trials')}"
                                           + unreachable)
        elif fixed:
            best_k = min(fixed, key=lambda k: fixed[k]["final"])
            ok = "failed" not in auto and auto["final"] <= 1.1 * fixed[best_k]["final"]
            verdict[prefix + "final"] = (ok, f"best fixed {best_k}: {fixed[best_k]['final']:.4g}; {label} "
                                             f"{auto.get('final', float('nan')):.4g}")
    if verbose:
        print(f"\n== {case.name}: {case.note}; budget {case.budget} trials; seeds {list(seeds)}; "
              f"{elapsed:.0f} s")
        shown = set()
        for label, v in table.items():
            if "failed" in v:
                print(f"  {label:22s} FAILED: {v['failed']}")
                continue
            if "refused" in v:
                print(f"  {label:22s} REFUSED by the identification: "
                      + ("the same refusal as above" if v["refused"] in shown else v["refused"]))
                shown.add(v["refused"])
                continue
            print(f"  {label:22s} final true max|e| {v['final']:.4g}  peak/initial {v['peak']:.3g}  "
                  f"trials to tol {v['trials'] if v['trials'] is not None else '-':>4}  max|u| {v['umax']:.3g}"
                  + ("  NON-FINITE" if v["nonfinite"] else "") + ("" if v["rise_ok"] else "  ROSE"))
        for label in ("auto", AUTO_DESIGN):
            choices = {str(r.get("choice", {}).get("kind") if isinstance(r.get("choice"), dict) else r.get("choice"))
                       for r in rows[label] if "true" in r}
            print(f"  {label} chose: {', '.join(sorted(choices))}")
        print("  targets: " + "; ".join(f"{k} " + ("met" if (v if isinstance(v, bool) else v[0]) else "MISSED")
                                        + ("" if isinstance(v, bool) else f" ({v[1]})") for k, v in verdict.items()))
    return table, verdict


# --------------------------------------------------------------------------- the linear results


def linear_results(seeds):
    print("\n== linear results that must stay")
    ex1 = load_scenario(builtin_scenario_path("example1"))
    h = masilc.run(ex1.plant(), ex1.problem(), law=AutoLaw(iterations=40, tolerance=1e-3),
                   identification=masilc.IdentificationSpec(design=AutoDesign(delta=1.0)),
                   options=masilc.RunOptions(iterations=40, tolerance=1e-3, analysis=False))
    print(f"  Example 1, method auto, auto, tolerance 1e-3: {h.identification_trials} + {h.learning_trials} = "
          f"{h.identification_trials + h.learning_trials} trials (target <= 11)")
    ex2 = load_scenario(builtin_scenario_path("example2"))
    finals = []
    for s in seeds:
        K = 190
        for _ in range(2):   # the design's trials are known after a run: the second run uses the whole budget
            h = masilc.run(ex2.plant(s), ex2.problem(), law=AutoLaw(iterations=K),
                           identification=masilc.IdentificationSpec(design=AutoDesign(delta=10.0)),
                           options=masilc.RunOptions(iterations=K, analysis=False))
            extra = 200 - (h.identification_trials + h.learning_trials)
            if extra <= 0:
                break
            K += extra
        finals.append(float(np.asarray(h.true_error_max).max(axis=1)[-1]))
        print(f"    seed {s}: {h.identification_trials} + {h.learning_trials} trials, true max|e| {finals[-1]:.4g}"
              + (f" ({extra} of 200 unused)" if extra > 0 else ""))
    print(f"  Example 2, method auto, auto, 200 trials: mean true max|e| {np.mean(finals):.4g} (target <= 0.0025)")
    ex3 = load_scenario(builtin_scenario_path("example3"))
    for label, law in (("auto", AutoLaw(iterations=60)),
                       ("max-norm, averaged 30..60", masilc.laws.AveragedLaw(base=MaxNormLaw(), start=30, final=60)),
                       ("auto with max-norm", AutoLaw(iterations=60, families=(*masilc.tuning.recommendation.DEFAULT_FAMILIES, "max-norm")))):
        finals = []
        t0 = time.perf_counter()
        for s in seeds:
            h = masilc.run(ex3.plant(s + 3), ex3.problem(), law=law, safeguards=Safeguards(input_limit=20.0),
                           identification=masilc.IdentificationSpec(delta=ex3.delta, repeats=ex3.repeats),
                           options=masilc.RunOptions(iterations=60, analysis=False))
            finals.append(float(np.asarray(h.true_error_max).max(axis=1)[-1]))
        print(f"  Example 3, input_limit 20, {label}: true max|e| at k = 60, mean {np.mean(finals):.4g} "
              f"(seeds {[s + 3 for s in seeds]}: {', '.join(f'{x:.4g}' for x in finals)}; "
              f"{time.perf_counter() - t0:.0f} s)")
    print("  targets: Example 3 at k = 60 <= 0.31 (auto); max-norm <= 0.23 (minimax limit 0.2146)")


PREDICT_FILES = ("example2", "example2_q1", "example1_saturating", "robot_arms", "duffing", "uav_saturating",
                 "vehicles_drag", "example1_bilinear")


def predict_results(seeds, names=PREDICT_FILES):
    """check --predict's band against the run's final true max|e|: Example 2 and every nonlinear scenario file.

    The forecast is the one ``masilc check --predict`` prints (the identification, a validation trial and the
    probe trials on the scenario's simulated agents, then the runs on stand-in plants with the run's law and
    supervision); the run is ``masilc run``'s for all K iterations.  CPU seconds of each beside the other.
    """
    import re

    from masilc.experiment import experiment
    from masilc.identification.design import NStepDesign, run_design
    from masilc.tuning.prediction import prediction_lines

    print("\n== check --predict against the run (target: median within a factor 1.5 of the run's final true max|e|)")
    here = Path(__file__).parent / "cases"
    files = [here / f"{n}.toml" if (here / f"{n}.toml").exists() else builtin_scenario_path(n) for n in names]
    for path in files:
        sc = load_scenario(path)
        for law_name, given in (("scenario's law", None),
                                ("auto", AutoLaw(iterations=sc.iterations, tolerance=sc.tolerance))):
            ex = experiment(sc, given)
            c0 = time.process_time()
            plant = sc.plant()
            design = sc.identification.design if sc.identification is not None else NStepDesign(sc.delta, sc.repeats)
            ident = run_design(design, plant, sc.u0)

            def runner(stand_in, law, ex=ex, ident=ident):
                return ex.run(plant=stand_in, model=ident, law=law, stop_at_tolerance=False, analysis=False)

            text = "\n".join(prediction_lines(ex.law, sc.problem(), ident, sc.iterations, safeguards=sc.safeguards,
                                              tolerance=sc.tolerance, plant=plant, runner=runner))
            took = time.process_time() - c0
            c0 = time.process_time()
            h = ex.run(stop_at_tolerance=False, analysis=False)
            ran = time.process_time() - c0
            final = float(np.asarray(h.true_error_max).max(axis=1)[-1])
            m = re.search(r"median (\S+), 10-90 % (?:band )?\[(\S+), (\S+)\]", text)
            spent = re.search(r"spent beyond the identification: (\d+) \(1 validation, (\d+) along", text)
            trials = f"{spent.group(1)} trials ({spent.group(2)} probes)" if spent else "? trials"
            verdict = "NOT TO BE TRUSTED, " if "not to be trusted" in text else ""
            name = sc.name
            if m is None:
                print(f"  {name}, {law_name}: no band ({text.splitlines()[-1][:100]}); run {final:.4g}")
                continue
            med, lo, hi = (float(x) for x in m.groups())
            ratio = med / final if final > 0 else float("inf")
            inside = "inside" if lo <= final <= hi else "outside"
            print(f"  {name}, {law_name}: {verdict}band median {med:.4g} [{lo:.4g}, {hi:.4g}] (CPU {took:.1f} s, "
                  f"{trials}); run's final true max|e| {final:.4g} ({h.metadata.get('stop_reason')}, CPU {ran:.1f} s), "
                  f"{inside} the band; ratio {ratio:.3g} " + ("within 1.5" if 1 / 1.5 <= ratio <= 1.5 else "OUTSIDE 1.5"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", default="", help="comma-separated case names (or 'linear', 'predict')")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated noise seeds")
    parser.add_argument("--predict-files", default=",".join(PREDICT_FILES),
                        help="comma-separated scenarios of 'predict' (shipped ones or benchmarks/cases/*.toml)")
    parser.add_argument("--list", action="store_true")
    sys.stdout.reconfigure(line_buffering=True)
    args = parser.parse_args(argv)
    all_cases = cases()
    if args.list:
        for c in all_cases.values():
            print(f"{c.name:18s} {c.note}")
        print(f"{'linear':18s} Example 1/2/3 results that must stay")
        print(f"{'predict':18s} check --predict's band against the run (Example 2 and the nonlinear scenario files)")
        return 0
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    names = [n for n in args.only.split(",") if n] or [*all_cases, "linear", "predict"]
    unknown = [n for n in names if n not in all_cases and n not in ("linear", "predict")]
    if unknown:
        print(f"unknown case {unknown[0]!r} (--list)", file=sys.stderr)
        return 2
    verdicts = {}
    for n in names:
        if n == "linear":
            linear_results(seeds)
        elif n == "predict":
            predict_results(seeds, [n for n in args.predict_files.split(",") if n])
        else:
            verdicts[n] = evaluate(all_cases[n], seeds)[1]
    if verdicts:
        print("\n== targets")
        for n, v in verdicts.items():
            print(f"  {n:18s} " + "; ".join(f"{k} " + ("met" if (x if isinstance(x, bool) else x[0]) else "MISSED")
                                            for k, x in v.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
