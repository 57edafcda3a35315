"""From a scenario to a run: the one assembly every command uses.

``masilc run``, ``sweep`` (each point), ``compare``, ``robustness`` and
``reproduce`` all turn a scenario (:class:`~masilc.scenario.Scenario`)
into a run here, so that one scenario gives one run whichever command
asks for it.  An :class:`Experiment` holds what a run is made of:

- the law for the K iterations actually run: the scenario's ``[law]``
  (the paper's law, eq. 3.14, when there is none) or a law given by the
  caller; a scenario's ``auto`` law plans for that K (a law given by the
  caller is used as it was built);
- the law wrapped for the online refinement the ``[identification]``
  table asks for (``refine``; :func:`masilc.laws.adaptive.refined_law`);
- the identification design, by one rule: **a law that reads no model
  (``needs = "none"``, e.g. ``p-type``) runs no identification**; the
  ``[identification]`` table serves the laws that need a model.  Such a
  law spends no plant trial on a model it never reads, in every command
  alike;
- the safeguards of ``[safety]``, the supervisor of ``[supervision]``
  (:mod:`masilc.running.supervision`; on unless the table or the caller
  turns it off), the network of ``[faults]``, the plant with its noise seed
  and the run's metadata.

:meth:`Experiment.run` drives it through :func:`masilc.running.runner.run`;
:meth:`Experiment.campaign` gives the :class:`~masilc.running.campaign.Campaign`
for callers that feed trials themselves.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from masilc._validation import positive_int
from masilc.errors import MasilcError
from masilc.identification.design import NoDesign, NStepDesign
from masilc.identification.spec import IdentificationSpec
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.problem import Safeguards
from masilc.running.arguments import check_law
from masilc.running.options import RunOptions
from masilc.running.supervision import Supervision, as_supervision

__all__ = ["Experiment", "experiment", "paper_experiment", "scenario_law", "design_for"]


def scenario_law(scenario, iterations: int):
    """The scenario's ``[law]`` for K = ``iterations`` learning updates.

    ``auto`` plans for the K actually run (at least 1), which may differ
    from the file's ``iterations`` (``--iterations``, a swept value).
    None stands for the paper's law.
    """
    law = scenario.law
    if getattr(law, "name", None) == "auto" and law.iterations != max(iterations, 1):
        law = dataclasses.replace(law, iterations=max(iterations, 1))
    return law


def design_for(law, spec: IdentificationSpec | None):
    """The identification design a run of ``law`` uses under ``spec`` (module doc: the one rule).

    Returns :class:`~masilc.identification.design.NoDesign` for a law that
    reads no model (``needs = "none"``), else ``spec.design`` (None without
    a spec: the paper's N-step design with the scenario's δ and Q).
    """
    if law is not None and getattr(law, "needs", "iocp") == "none":
        return NoDesign()
    return None if spec is None else spec.design


@dataclass(frozen=True)
class Experiment:
    """A scenario assembled into a run (:func:`experiment` makes it).

    Attributes
    ----------
    scenario : Scenario
    law : Law
        As it runs: planned for ``iterations`` and wrapped for the refinement.
    design : object
        The identification design (:mod:`masilc.identification.design`).
    iterations : int
        K >= 0 learning updates.
    seed : int or None
        The noise seed of the plant (None: the plant's own default).
    metadata : dict
        What the run's history records about where it came from.
    supervision : Supervision
        The supervisor's settings (``[supervision]``, or the caller's).
    """

    scenario: object
    law: object
    design: object
    iterations: int
    seed: int | None
    metadata: dict
    supervision: Supervision = Supervision()

    @property
    def problem(self):
        """The :class:`~masilc.problem.ILCProblem` (reference, topology, u0)."""
        return self.scenario.problem()

    @property
    def safeguards(self) -> Safeguards:
        """The ``[safety]`` limits."""
        return self.scenario.safeguards

    def plant(self):
        """A fresh simulated plant with the run's noise seed (and the ``[faults]`` plant faults)."""
        return self.scenario.plant(self.seed)

    def network(self):
        """A fresh ``[faults]`` network (None: ξ = P e exactly)."""
        return self.scenario.network()

    def run(self, *, stop_at_tolerance: bool = True, analysis: bool = True, callback=None, keep="all",
            allow_large: bool = False, stream=None, retries: int = 0, plant=None, model=None, law=None):
        """Run it on a fresh plant (or ``plant``) and return the :class:`~masilc.running.history.History`.

        Parameters
        ----------
        stop_at_tolerance : bool
            Stop once the measured max|e| reaches the scenario's ``tolerance``
            (``masilc run``, a sweep's point); False runs all K updates
            (``compare`` and ``robustness`` measure trials to tolerance instead).
        analysis, callback, keep, allow_large, stream, retries
            As for :func:`masilc.running.runner.run`.
        plant : Plant, optional
            Instead of :meth:`plant` (e.g. the noise-free agents).
        model : IdentificationResult, optional
            An identification to reuse instead of running the design (``check --predict``'s
            forecast runs on stand-in plants from the model identified once).
        law : Law, optional
            Instead of :attr:`law` (the same law with its ``init`` done once, for such forecasts).
        """
        from masilc.running.runner import run   # start-up: check reads design_for (0.11 s saved)

        return run(self.plant() if plant is None else plant, self.problem, law=self.law if law is None else law,
                   identification=self.identification() if model is None else model, options=self.options(
                       stop_at_tolerance=stop_at_tolerance, analysis=analysis, keep=keep, stream=stream,
                       allow_large=allow_large, retries=retries),
                   safeguards=self.safeguards, network=self.network(), supervision=self.supervision,
                   callback=callback)

    def identification(self) -> IdentificationSpec:
        """The identification of the run: its design (the paper's N-step one with the scenario's
        δ and Q when the scenario names none); the refinement is already in :attr:`law`."""
        sc = self.scenario
        return IdentificationSpec(design=NStepDesign(delta=sc.delta, repeats=sc.repeats) if self.design is None
                                  else self.design)

    def options(self, *, stop_at_tolerance: bool = True, **options) -> RunOptions:
        """The :class:`~masilc.running.options.RunOptions` of the run: K, the scenario's tolerance
        (None unless ``stop_at_tolerance``), the metadata, and ``options`` (analysis, keep, ...)."""
        tolerance = self.scenario.tolerance if stop_at_tolerance else None
        return RunOptions(iterations=self.iterations, tolerance=tolerance, metadata=self.metadata, **options)

    def campaign(self, *, stop_at_tolerance: bool = True, analysis: bool = True, checkpoint=None,
                 network=None, **options):
        """The :class:`~masilc.running.campaign.Campaign` of this run, for a caller that feeds it trials.

        ``checkpoint`` is the Campaign's; ``network`` replaces the ``[faults]`` one (e.g. the
        replay of a deployed run's); ``options`` (``keep``, ``stream``, ...) go to its
        :class:`~masilc.running.options.RunOptions`.
        """
        from masilc.running.campaign import Campaign   # start-up: check reads design_for (0.11 s saved)

        return Campaign(self.problem, law=self.law, identification=self.identification(),
                        options=self.options(stop_at_tolerance=stop_at_tolerance, analysis=analysis, **options),
                        safeguards=self.safeguards, network=self.network() if network is None else network,
                        supervision=self.supervision, checkpoint=checkpoint)


def experiment(scenario, law=None, *, iterations: int | None = None, seed: int | None = None,
               identification: IdentificationSpec | None = None, supervision=None) -> Experiment:
    """Assemble the run of ``scenario`` (module doc).

    Parameters
    ----------
    scenario : Scenario
    law : Law, optional
        Run this law instead of the scenario's ``[law]`` (``compare``,
        ``robustness``); it is used as built (an ``auto`` law keeps its K).
    iterations : int, optional
        K (default: the scenario's).
    seed : int, optional
        The seed of every random draw of the run: the measurement noise and
        the ``[faults]`` (network and plant faults), as ``--seed`` on the
        command line.  Default: each follows its table (the ``[noise]`` seed,
        and the ``[faults]`` seed, which defaults to the noise seed).
    identification : IdentificationSpec, optional
        Instead of the scenario's ``[identification]`` table.
    supervision : Supervision, dict or bool, optional
        Instead of the scenario's ``[supervision]`` table (False: unwatched).

    Returns
    -------
    Experiment
    """
    K = scenario.iterations if iterations is None else positive_int(iterations, "iterations K", minimum=0)
    if law is None:
        law = scenario_law(scenario, K)
    else:
        check_law(law)
    spec = scenario.identification if identification is None else identification
    if spec is not None and not isinstance(spec, IdentificationSpec):
        raise MasilcError(f"identification: expected an IdentificationSpec, got {type(spec).__name__}")
    design = design_for(law, spec)
    # laws.adaptive (and the online refinement it imports) is loaded where a run is assembled, not by
    # check or scenario loading (start-up time, tests/package/test_startup.py)
    from masilc.laws.adaptive import refined_law

    law = refined_law(law, spec)
    if seed is not None and scenario.faults is not None:
        scenario = dataclasses.replace(scenario, faults=dataclasses.replace(scenario.faults, seed=seed))
    seed = scenario.seed if seed is None else seed
    watch = getattr(scenario, "supervision", Supervision()) if supervision is None else as_supervision(supervision)
    return Experiment(scenario=scenario, law=law, design=design, iterations=K, seed=seed,
                      metadata={"scenario": scenario.name, "source": scenario.source, "seed": seed},
                      supervision=watch)


def paper_experiment(scenario, *, iterations: int | None = None) -> Experiment:
    """The paper's method as printed, on the scenario's plant (``masilc reproduce``).

    N-step identification (eq. 3.6, Theorem 3) with the scenario's δ and Q,
    the law eq. 3.14 / 4.16 with γ = 1, no online refinement, no safeguard,
    no supervision and no fault, whatever the file's ``[law]``, ``[identification]``,
    ``[safety]``, ``[supervision]`` and ``[faults]`` say; the scenario's noise and seed.
    """
    K = scenario.iterations if iterations is None else positive_int(iterations, "iterations K", minimum=0)
    faithful = dataclasses.replace(scenario, law=None, identification=None, safeguards=Safeguards(), faults=None)
    return Experiment(scenario=faithful, law=ReciprocalIOCPLaw(), design=None, iterations=K,
                      seed=scenario.seed, metadata={"scenario": scenario.name, "seed": scenario.seed},
                      supervision=Supervision.off())
