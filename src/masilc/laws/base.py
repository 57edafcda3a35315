"""The learning-law protocol, gain schedules and the registry of laws by name.

Every law in :mod:`masilc.laws` is a small frozen dataclass of parameters
(serialisable with :meth:`Law.to_dict` / :func:`law_from_dict`, so that a
checkpoint can rebuild it) with

``name``
    registry key, also the ``kind`` of a scenario's ``[law]`` table;
``needs``
    what identification it needs: ``"none"`` (model-free), ``"iocp"`` (the
    identified ĝ_j(t) = c_j(t+1) b_j(t) only) or ``"lifted"`` (the whole
    identified lifted matrix Ĝ_j of eq. 3.1);
``init(problem, model, *, safeguards=None) -> state``
    precompute what the law needs (gains, factorisations) from the
    :class:`~masilc.problem.ILCProblem` and the identification
    result ``model`` (None for a model-free law);
``step(state, k, u, y, xi) -> (u_next, state)``
    one update of all agents: u_k, y_k and the consensus error ξ_k = P e_k
    (eq. 3.18, *computed by the caller*: the campaign, or a network that
    decides what each agent received) give u_{k+1}, all ``(M, N)``;
``agent_state(state, j)`` and ``agent_step(agent_state, k, u_j, y_j, xi_j) -> (u_next_j, agent_state)``
    the same update for agent j alone, from its own data (its own ĝ_j or
    Ĝ_j, its own u_j, y_j and ξ_j); the numbers equal the vectorised path;
``operator(state, k)``
    the learning operators K_j of the linear update Δu_j = K_j ξ_j at
    iteration k, for :mod:`masilc.analysis.convergence`: ``(M, N)`` when
    every K_j is diagonal, ``(M, N, N)`` when dense, None for a nonlinear
    law (projection, memory of past trials).

Signals follow masilc's convention (``u[j, t]``, t = 0..N−1, and
``xi[j, t] = ξ_j(t+1)``), so a diagonal K_j acts index by index.
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from masilc._validation import finite_real
from masilc.errors import MasilcError
from masilc.identification.model import IdentifiedModel

__all__ = ["NEEDS", "BUILTIN_LAWS", "Law", "Schedule", "register_law", "law_class", "make_law", "law_from_dict", "available_laws",
           "model_part"]

#: What a law may need from identification, from least to most.
NEEDS = ("none", "iocp", "lifted")

_REGISTRY: dict[str, type] = {}

#: The shipped laws by name and the module that defines and registers each; a module is
#: imported when its law is first asked for, so that loading a scenario imports only its law.
BUILTIN_LAWS = {
    "paper": "masilc.laws.reciprocal",
    "p-type": "masilc.laws.pd",
    "pd-type": "masilc.laws.pd",
    "gradient": "masilc.laws.optimal",
    "norm-optimal": "masilc.laws.optimal",
    "constrained": "masilc.laws.constrained",
    "momentum": "masilc.laws.momentum",
    "polynomial": "masilc.laws.polynomial",
    "averaged": "masilc.laws.averaged",
    "gated": "masilc.laws.gated",
    "auto": "masilc.tuning.auto_law",   # the law that chooses a law: the tuning layer above laws/
    "adaptive": "masilc.laws.adaptive",
    "max-norm": "masilc.laws.maxnorm",
}


# --------------------------------------------------------------------------- schedules

@dataclass(frozen=True)
class Schedule:
    """A gain schedule: the factor φ_k multiplying a law's gain at update k.

    ``kind`` is one of

    * ``"constant"``: φ_k = 1;
    * ``"decreasing"``: φ_k = 1 / (1 + k/k0)^power, the stochastic-ILC
      choice (Σ φ_k = ∞ with φ_k → 0 for 0 < power <= 1) that averages the
      measurement noise out instead of leaving the floor of Theorem 4;
    * ``"list"``: φ_k = values[k], one value per learning update.

    Parameters
    ----------
    kind : str
    k0 : float
        > 0, the number of updates over which the decreasing gain halves
        (for power = 1).
    power : float
        > 0.
    values : tuple of float
        The explicit schedule (kind "list"), each >= 0.

    Examples
    --------
    >>> Schedule("decreasing", k0=30.0).factor(30)
    0.5
    >>> Schedule("list", values=(1.0, 0.5)).factor(1)
    0.5
    """

    kind: str = "constant"
    k0: float = 1.0
    power: float = 1.0
    values: tuple = ()

    KINDS: ClassVar[tuple[str, ...]] = ("constant", "decreasing", "list")

    def __post_init__(self):
        if self.kind not in self.KINDS:
            raise MasilcError(f"schedule: unknown kind {self.kind!r} (expected one of {', '.join(self.KINDS)})")
        object.__setattr__(self, "k0", finite_real(self.k0, "schedule k0", positive=True))
        object.__setattr__(self, "power", finite_real(self.power, "schedule power", positive=True))
        values = tuple(finite_real(v, f"schedule[{i}]", nonnegative=True) for i, v in enumerate(self.values))
        object.__setattr__(self, "values", values)
        if self.kind == "list" and not values:
            raise MasilcError("schedule: a list schedule needs at least one value")
        if self.kind != "list" and values:
            raise MasilcError(f"schedule: values are only used by a list schedule, not {self.kind!r}")

    def factor(self, k: int) -> float:
        """φ_k for update k = 0, 1, ..."""
        if self.kind == "constant":
            return 1.0
        if self.kind == "decreasing":
            return float(1.0 / (1.0 + k / self.k0) ** self.power)
        if k >= len(self.values):
            raise MasilcError(f"schedule: update k = {k} but the list schedule has {len(self.values)} values")
        return self.values[k]

    @property
    def constant(self) -> bool:
        return self.kind == "constant"

    def check_updates(self, updates: int) -> None:
        """Refuse a list schedule shorter than the number of learning updates."""
        if self.kind == "list" and len(self.values) < updates:
            raise MasilcError(f"schedule: {len(self.values)} values for {updates} learning updates; "
                              "give one value per update")

    def to_dict(self) -> dict:
        if self.kind == "constant":
            return {"kind": "constant"}
        if self.kind == "decreasing":
            return {"kind": "decreasing", "k0": self.k0, "power": self.power}
        return {"kind": "list", "values": list(self.values)}

    @classmethod
    def from_dict(cls, data) -> "Schedule":
        if isinstance(data, Schedule):
            return data
        if not isinstance(data, dict):
            raise MasilcError(f"schedule: expected a table, got {type(data).__name__}")
        data = dict(data)
        if "values" in data:
            data["values"] = tuple(data["values"])
        try:
            return cls(**data)
        except TypeError as exc:
            raise MasilcError(f"schedule: {exc}") from None


# --------------------------------------------------------------------------- the protocol

@dataclass(frozen=True)
class Law:
    """Base class of masilc's learning laws (see the module doc for the protocol).

    Subclasses are frozen dataclasses whose fields are the law's parameters
    (numbers, strings, tuples, a :class:`Schedule` or another law); they
    set the class attributes ``name``, ``needs`` and ``linear`` and
    implement :meth:`init`, :meth:`step`, :meth:`agent_state`,
    :meth:`agent_step` and :meth:`operator`.
    """

    name: ClassVar[str] = ""
    needs: ClassVar[str] = "none"
    #: True when Δu = K_k ξ with :meth:`operator` giving K_k.
    linear: ClassVar[bool] = True

    def init(self, problem, model, *, safeguards=None):  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, state, k: int, u, y, xi):  # pragma: no cover - interface
        raise NotImplementedError

    def agent_state(self, state, j: int):  # pragma: no cover - interface
        raise NotImplementedError

    def agent_step(self, agent_state, k: int, u_j, y_j, xi_j):  # pragma: no cover - interface
        raise NotImplementedError

    def operator(self, state, k: int):  # pragma: no cover - interface
        raise NotImplementedError

    def analysis_operator(self, state, k: int):
        """K_j for the analysis: :meth:`operator`, or for a nonlinear law the linear
        law it equals where no nonlinearity acts (None if there is none)."""
        return self.operator(state, k)

    def check_updates(self, updates: int) -> None:
        """Refuse settings that cannot serve ``updates`` learning updates (a short list schedule)."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (Schedule, Law)):
                value.check_updates(updates)

    def describe(self) -> str:
        """One line: the kind and its parameters."""
        params = ", ".join(f"{k} = {_short(v)}" for k, v in self.to_dict().items()
                           if k != "kind" and v is not None)     # None: not set, the default applies
        return self.name + (f" ({params})" if params else "")

    # -- serialisation ---------------------------------------------------
    def to_dict(self) -> dict:
        """The law's parameters as JSON-able data, ``{"kind": name, ...}``."""
        out: dict[str, Any] = {"kind": self.name}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (Schedule, Law)):
                value = value.to_dict()
            elif isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, np.generic):
                value = value.item()
            out[f.name] = value
        return out

    @classmethod
    def from_params(cls, params: dict) -> "Law":
        """Build the law from the parameters of :meth:`to_dict` (without ``kind``)."""
        kwargs = {}
        names = {f.name: f for f in dataclasses.fields(cls)}
        for key, value in params.items():
            if key not in names:
                allowed = ", ".join(sorted(names)) or "none"
                raise MasilcError(f"law {cls.name!r}: unknown parameter {key!r} (allowed: {allowed})")
            if key == "schedule":
                value = Schedule.from_dict(value)
            elif isinstance(value, dict) and "kind" in value:
                value = law_from_dict(value)
            elif isinstance(value, list):
                value = tuple(value)
            kwargs[key] = value
        try:
            return cls(**kwargs)
        except TypeError as exc:   # a value of the wrong kind (a number for a list, ...)
            raise MasilcError(f"law {cls.name!r}: a parameter has the wrong type ({exc})") from None


def _short(value) -> str:
    """A parameter as a reader writes it: names joined with /, long number lists as a count and range."""
    if isinstance(value, dict):
        inner = ", ".join(_short(v) if k == "values" else f"{k} {_short(v)}" for k, v in value.items()
                          if k != "kind" and v is not None)
        head = str(value.get("kind", ""))
        return f"{head} ({inner})" if head and inner else head or inner
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return " / ".join(value) if value else "none"
        if len(value) > 4:
            nums = [float(v) for v in value]
            return f"{len(value)} values in [{min(nums):.4g}, {max(nums):.4g}]"
        return ", ".join(_short(v) for v in value)
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


# --------------------------------------------------------------------------- registry

def register_law(cls: type) -> type:
    """Class decorator: make ``cls`` available by its ``name``."""
    if not cls.name or not (isinstance(cls.needs, property) or cls.needs in NEEDS):
        raise TypeError(f"{cls.__name__}: a law needs a name and needs in {NEEDS}")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise TypeError(f"law name {cls.name!r} is already registered by {_REGISTRY[cls.name].__name__}")
    if cls.name in BUILTIN_LAWS and cls.__module__ != BUILTIN_LAWS[cls.name]:
        raise TypeError(f"law name {cls.name!r} is the shipped law of {BUILTIN_LAWS[cls.name]}")
    _REGISTRY[cls.name] = cls
    return cls


def available_laws() -> list[str]:
    """Names of the registered laws (the shipped ones whether imported yet or not)."""
    return sorted(set(_REGISTRY) | set(BUILTIN_LAWS))


def law_class(name: str) -> type:
    """The law class registered as ``name`` (a shipped law's module is imported here on first use)."""
    if isinstance(name, str) and name not in _REGISTRY and name in BUILTIN_LAWS:
        importlib.import_module(BUILTIN_LAWS[name])
    if not isinstance(name, str) or name not in _REGISTRY:
        raise MasilcError(f"law: unknown kind {name!r} (available: {', '.join(available_laws())})")
    return _REGISTRY[name]


def make_law(kind: str, **params) -> Law:
    """The law ``kind`` with ``params``, e.g. ``make_law("paper", gain=0.5)``."""
    return law_class(kind).from_params(params)


def law_from_dict(data: dict) -> Law:
    """Inverse of :meth:`Law.to_dict`."""
    if not isinstance(data, dict) or "kind" not in data:
        raise MasilcError(f"law: expected a table with a kind, got {data!r}")
    params = {k: v for k, v in data.items() if k != "kind"}
    return law_class(data["kind"]).from_params(params)


# --------------------------------------------------------------------------- helpers for laws

def model_part(law: Law, model, problem):
    """The part of the identification ``model`` that ``law`` needs, validated.

    ``model`` has the attributes of an
    :class:`~masilc.identification.model.IdentifiedModel` (``iocp``,
    ``lifted``), or is the IOCPs ``(M, N)`` themselves for a law that needs
    no more.
    Returns None (``needs = "none"``), the IOCPs ``(M, N)`` or the lifted
    matrices ``(M, N, N)``.
    """
    M, N = problem.n_agents, problem.horizon
    if law.needs == "none":
        return None
    if model is None:
        raise MasilcError(f"law {law.name!r} needs identified {'IOCPs' if law.needs == 'iocp' else 'lifted matrices'}, "
                          "but there is no identification")
    arrays = isinstance(model, (np.ndarray, list, tuple))   # the IOCPs themselves, not a model
    design = f" ({model.method})" if isinstance(model, IdentifiedModel) else ""
    if law.needs == "iocp":
        g = model if arrays else model.iocp
        if g is None:
            raise MasilcError(f"law {law.name!r} needs identified IOCPs, but the identification{design} has none")
        g = np.asarray(g, dtype=float)
        if g.shape != (M, N):
            raise MasilcError(f"iocp: expected shape ({M}, {N}), got {g.shape}")
        return g
    G = None if arrays else model.lifted
    if G is None:
        raise MasilcError(f"law {law.name!r} needs the identified lifted matrices G_j, "
                          f"but the identification{design} did not keep them")
    G = np.asarray(G, dtype=float)
    if G.shape != (M, N, N):
        raise MasilcError(f"lifted: expected shape ({M}, {N}, {N}), got {G.shape}")
    return G
