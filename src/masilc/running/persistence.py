"""What a campaign keeps on disk: its checkpoint folder, and what resuming reads back.

A checkpoint is a folder (:mod:`masilc.running.checkpoint`): the setup,
written once, and one sealed file per recorded trial, so a record costs
one small file however long the campaign is; failed attempts
(:mod:`masilc.running.failures`) and a simulator's noise-free outputs
sit beside the trials.  :class:`Checkpoint` writes them as a campaign
goes; :func:`campaign_setup` is the setup it writes, and
:func:`read_setup` rebuilds from a folder the arguments of the campaign
that wrote it, whose trials :meth:`~masilc.running.campaign.Campaign.resume`
then replays.  A streamed run's signals (``stream``) are written by the
store of the iterations (:mod:`masilc.running.store`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from masilc._validation import per_agent_time
from masilc.errors import MasilcError
from masilc.identification.design import design_from_dict
from masilc.identification.spec import IdentificationSpec
from masilc.laws.base import law_class, law_from_dict
from masilc.laws.reciprocal import ReciprocalIOCPLaw
from masilc.problem import ILCProblem, Safeguards
from masilc.running import failures as _failures
from masilc.running.checkpoint import CheckpointFolder
from masilc.running.options import RunOptions
from masilc.running.supervision import Supervision
from masilc.system.network import network_from_dict, network_to_dict
from masilc.system.topology import Topology

__all__ = ["Checkpoint", "Setup", "campaign_setup", "read_setup", "rebuildable"]


def rebuildable(law) -> bool:
    """Whether ``law`` comes back equal from its ``to_dict`` through the registry."""
    try:
        return law_from_dict(law.to_dict()) == law
    except (AttributeError, MasilcError, TypeError):
        return False


def campaign_setup(problem: ILCProblem, law, design, options: RunOptions, guard: Safeguards,
                   supervision: Supervision, network) -> tuple[dict, dict]:
    """The setup of a checkpoint folder: its JSON part and its arrays (the on-disk format of
    :mod:`masilc.running.checkpoint`, unchanged since folders were first written)."""
    spec = design.to_dict()
    meta = {"law": law.to_dict(), "design": spec, "repeats": spec.get("repeats", 1),
            "iterations": options.iterations, "tolerance": options.tolerance, "safeguards": guard.to_dict(),
            "analysis": options.analysis, "metadata": dict(options.metadata),
            "supervision": supervision.to_dict()}
    if network is not None:
        try:
            meta["network"] = network_to_dict(network)
        except MasilcError:
            raise MasilcError("checkpoint: only a FaultyNetwork can be saved with a campaign "
                              f"(got {type(network).__name__})") from None
    delta = per_agent_time(getattr(design, "delta", 1.0), problem.n_agents, problem.horizon, "delta")
    arrays = {"reference": problem.reference, "laplacian": problem.topology.laplacian,
              "pinning": problem.topology.pinning, "u0": problem.u0, "delta": delta}
    return meta, arrays


@dataclass(frozen=True)
class Setup:
    """The arguments of the campaign a checkpoint folder holds (:func:`read_setup`)."""

    problem: ILCProblem
    law: object
    identification: IdentificationSpec
    options: RunOptions
    safeguards: Safeguards
    network: object
    supervision: object


def read_setup(ckpt: CheckpointFolder, problem: ILCProblem | None = None) -> Setup:
    """The campaign arguments sealed in ``ckpt``'s setup.

    With ``problem``, a folder that holds another problem is refused.

    Raises
    ------
    KeyError, TypeError
        A sealed setup that lacks a setting (another version).
    """
    meta, arrays = ckpt.meta, ckpt.arrays
    stored = ILCProblem(arrays["reference"], Topology(arrays["laplacian"], arrays["pinning"]), arrays["u0"])
    if problem is not None:
        _failures.check_same_problem(ckpt.folder, stored, problem)
    law = meta["law"]
    if isinstance(law, str):  # the first format stored the name of the paper's law
        law = ReciprocalIOCPLaw() if law == "reciprocal-iocp" else law_class(law)()
    else:
        law = law_from_dict(law)
    design = design_from_dict(meta.get("design", {"method": "n-step", "repeats": meta["repeats"]}), arrays["delta"])
    options = RunOptions(iterations=meta["iterations"], tolerance=meta["tolerance"], analysis=meta["analysis"],
                         metadata=meta["metadata"])
    network = meta.get("network")
    return Setup(problem=stored, law=law, identification=IdentificationSpec(design=design), options=options,
                 safeguards=Safeguards(**meta["safeguards"]),
                 network=None if network is None else network_from_dict(network),
                 supervision=meta.get("supervision", False))   # a folder from before supervision ran without


class Checkpoint:
    """A campaign's checkpoint folder as the campaign writes it.

    Recorded trials are buffered by :meth:`add` and sealed by :meth:`flush`
    (after every record, and before a failure propagates), so the folder
    always holds whole trials, in order.

    Parameters
    ----------
    folder : CheckpointFolder
    saved : int
        Trials already in the folder (a resumed campaign's).
    """

    def __init__(self, folder: CheckpointFolder, saved: int = 0):
        self.folder = folder
        self.saved = saved
        self._unsaved: list[np.ndarray] = []

    @classmethod
    def create(cls, path, setup: tuple[dict, dict]) -> "Checkpoint":
        """A new checkpoint in ``path`` (a new or empty folder) with ``setup`` (:func:`campaign_setup`)."""
        return cls(CheckpointFolder.create(Path(path), *setup))

    @property
    def path(self) -> Path:
        return self.folder.folder

    def add(self, y: np.ndarray) -> None:
        """Buffer one recorded trial's outputs ``(M, N)``."""
        self._unsaved.append(y)

    def flush(self, *, done: bool) -> None:
        """Seal the buffered trials; release the folder when the campaign is ``done``."""
        for y in self._unsaved:
            self.folder.write_trial(self.saved, y)
            self.saved += 1
        self._unsaved.clear()
        if done:
            self.folder.close()

    def write_noise_free(self, index: int, y: np.ndarray) -> None:
        self.folder.write_noise_free(index, y)

    def write_failure(self, record: dict, outputs=None) -> None:
        _failures.write_failure(self.path, record, outputs)

    def close(self) -> None:
        self.folder.close()
