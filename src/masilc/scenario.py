"""Scenario files: a whole ILC task as TOML (read with :mod:`tomllib`).

Every field is validated; an error names the file, the field and what was
expected, and unknown keys are refused.  Formula strings (numbers, ``t``,
``pi``, ``e``, ``+ - * / **`` and a few functions) go through the safe
evaluator of :mod:`masilc.formula`, never :func:`eval`.

Layout (see the README for a full example)::

    name, horizon, iterations, [tolerance], [description]
    [reference]        expr = "..." | values = [...]             (t = 1..N)
    [topology]         laplacian = [[...]] | adjacency = [[...]];  pinning = [...]
    [[agents]]         A, b, c (entries: numbers or formulas in t), x0, u0, count
                       | continuous = {A, B, C, dt, method}
                       | nonlinear = {x | dx, y, dt, substeps, params}  (formulas in t, x1..xn, u, ...)
    [noise]            kind, std, bound, seed
    [identification]   method, delta, repeats, ... (see masilc.identification.spec)
    [safety]           input_limit, error_limit
    [faults]           packet loss, switching graphs, dropout, ... (see :mod:`masilc.scenario_faults`)
"""

from __future__ import annotations

import os
import stat
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from masilc._validation import MAX_COUNT, MAX_MAGNITUDE, describe, finite_real, positive_int, printable
from masilc.system.agents import LTVAgent
from masilc.errors import AssumptionError, MasilcError
from masilc.formula import FormulaError, evaluate_entry
from masilc.identification.spec import IdentificationSpec, parse_identification
from masilc.laws.spec import parse_law
from masilc.problem import ILCProblem, Safeguards
from masilc.system.noise import NoiseModel, make_noise
from masilc.running.budget import check, estimate_scenario
from masilc.running.supervision import Supervision
from masilc.scenario_faults import FaultSpec, parse_faults
from masilc.system.nonlinear import NonlinearAgent
from masilc.system.nonlinear_formula import FormulaDynamics
from masilc.system.simulator import MultiAgentSystem
from masilc.system.topology import Topology

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_scenario", "read_toml", "builtin_scenarios",
           "builtin_scenario_path", "builtin_scenario_descriptions"]

_TOP = {"name", "description", "horizon", "iterations", "tolerance", "reference", "topology", "agents",
        "noise", "identification", "safety", "faults", "law", "supervision"}
_REFERENCE = {"expr", "values"}
_TOPOLOGY = {"laplacian", "adjacency", "pinning"}
_AGENT = {"A", "b", "c", "x0", "u0", "count", "continuous", "nonlinear"}
_CONTINUOUS = {"A", "B", "C", "dt", "method"}
_NONLINEAR = {"x", "dx", "y", "dt", "substeps", "params"}
_NOISE = {"kind", "std", "bound", "seed"}
_SAFETY = {"input_limit", "error_limit"}
_SUPERVISION = {"enabled", "rise", "floor", "miss", "false_alarm", "max_halvings", "actions", "stop_ratio",
                "conservative_gain", "max_escalations", "max_reidentifications",
                "precheck", "envelope", "model_error"}
#: Largest scenario file read (a reference of 100,000 values takes about 2 MiB).
MAX_SCENARIO_BYTES = 16 * 2**20


class ScenarioError(MasilcError):
    """A scenario file is malformed; the message names the file and the field."""


@dataclass(frozen=True, repr=False)
class Scenario:
    """A validated scenario: agents, graph, task, noise and identification settings.

    Attributes
    ----------
    name : str
    horizon : int
        N.
    iterations : int
        K.
    reference : ndarray, shape (N,)
    topology : Topology
    agents : tuple of LTVAgent or NonlinearAgent
    u0 : ndarray, shape (M, N)
    noise : NoiseModel
    seed : int or None
        Seed of the measurement noise.
    delta : ndarray, shape (N,)
    repeats : int
        Q.
    tolerance : float or None
    safeguards : Safeguards
        Input and error limits of the ``[safety]`` table (none by default).
    identification : IdentificationSpec
        The ``[identification]`` table: design and online refinement
        (:mod:`masilc.identification.spec`).
    law : Law
        The ``[law]`` table (:mod:`masilc.laws.spec`); the paper's law by default.
    supervision : Supervision
        The ``[supervision]`` table (:mod:`masilc.running.supervision`): on with
        its defaults unless ``enabled = false``.
    source : str
        Where the scenario came from.
    """

    name: str
    horizon: int
    iterations: int
    reference: np.ndarray
    topology: Topology
    agents: tuple
    u0: np.ndarray
    noise: NoiseModel
    seed: int | None
    delta: np.ndarray
    repeats: int
    tolerance: float | None
    source: str
    safeguards: Safeguards = Safeguards()
    description: str = ""
    faults: FaultSpec | None = None
    identification: IdentificationSpec | None = None
    law: object = None
    supervision: Supervision = Supervision()

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    def __repr__(self) -> str:
        return (f"<Scenario {self.name!r}: M = {self.n_agents}, N = {self.horizon}, K = {self.iterations}, "
                f"law {getattr(self.law, 'name', 'paper')}, noise {self.noise.params()['kind']}>")

    def _repr_html_(self) -> str:
        design = self.identification.design if self.identification is not None else None
        rows: list[tuple[str, object]] = [
            ("description", self.description or "-"),
            ("agents M, horizon N, iterations K", f"{self.n_agents}, {self.horizon}, {self.iterations}"),
            ("noise", ", ".join(f"{k} {v}" for k, v in self.noise.params().items())),
            ("identification", "-" if design is None else f"{design.method}, "
                                                           f"{design.n_trials(self.horizon)} plant trials"),
            ("law", self.law.describe() if hasattr(self.law, "describe") else "paper"),
            ("tolerance", self.tolerance),
            ("faults", "none" if self.faults is None else "yes ([faults] table)"),
            ("source", self.source),
        ]
        from masilc._html import html_table   # start-up: html and its entities are not needed to read or check a file

        return html_table(f"masilc Scenario {self.name}", rows)

    def plant(self, seed: int | None = None) -> MultiAgentSystem:
        """The simulated plant; ``seed`` overrides the file's noise seed.

        With plant faults in ``[faults]`` it is wrapped in a
        :class:`~masilc.system.faults.FaultyPlant` (drawn from the faults' seed)."""
        plant = MultiAgentSystem(self.agents, self.horizon, noise=self.noise,
                                 rng=self.seed if seed is None else seed)
        return plant if self.faults is None else self.faults.wrap_plant(plant)

    def problem(self) -> ILCProblem:
        return ILCProblem(self.reference, self.topology, self.u0)

    def network(self, seed: int | None = None):
        """The ``[faults]`` network (:class:`~masilc.system.network.FaultyNetwork`), or None
        for a perfect one; ``seed`` overrides the faults' seed."""
        return None if self.faults is None else self.faults.make_network(self.topology, seed)


def builtin_scenarios() -> list[str]:
    """Names of the scenario files shipped with masilc."""
    return sorted(p.name[:-5] for p in resources.files("masilc").joinpath("scenarios").iterdir()
                  if p.name.endswith(".toml"))


def builtin_scenario_descriptions() -> dict[str, str]:
    """``name -> description`` of every shipped scenario (its ``description`` key, else its ``name``)."""
    out = {}
    for name in builtin_scenarios():
        with open(builtin_scenario_path(name), "rb") as fh:
            data = tomllib.load(fh)
        out[name] = str(data.get("description") or data.get("name") or name)
    return out


def builtin_scenario_path(name: str) -> Path:
    """Path of a shipped scenario, e.g. ``"example1"``."""
    if name not in builtin_scenarios():
        raise ScenarioError(f"no built-in scenario {name!r}; available: {', '.join(builtin_scenarios())}")
    return Path(str(resources.files("masilc").joinpath("scenarios", f"{name}.toml")))


def load_scenario(path, *, check_reachable: bool = True, allow_large: bool = False) -> Scenario:
    """Read and validate a scenario TOML file.

    The file must be a regular file of at most ``MAX_SCENARIO_BYTES``; the
    arrays it describes are sized (:mod:`masilc.running.budget`) before
    they are built, and refused if they cannot fit unless ``allow_large``.

    Raises
    ------
    ScenarioError
        For an unreadable file, bad TOML or any invalid field.
    """
    path = Path(path)
    data = read_toml(path)
    return parse_scenario(data, source=str(path), check_reachable=check_reachable, allow_large=allow_large)


def read_toml(path, error: type[MasilcError] | None = None) -> dict:
    """The content of a TOML file read as a scenario file is (study files too).

    A regular file of at most ``MAX_SCENARIO_BYTES`` in UTF-8; TOML nested
    too deeply for the parser, or holding a value Python cannot hold (an
    integer of more than 4300 digits), is refused like any bad TOML.

    Raises
    ------
    ScenarioError, or ``error`` when given (a subclass of MasilcError)
        Naming the file.
    """
    path = Path(path)
    try:
        text = _read_text(path)
    except ScenarioError as exc:
        if error is None:
            raise
        raise error(str(exc)) from None
    error = ScenarioError if error is None else error
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{path}: invalid TOML: arrays or tables nested too deeply") from None
    except ValueError as exc:  # e.g. an integer literal of more than 4300 digits
        raise error(f"{path}: invalid TOML: a value cannot be held ({printable(exc, 80)})") from None


def _read_text(path: Path) -> str:
    """The text of a scenario file: a regular file of at most MAX_SCENARIO_BYTES, in UTF-8.

    The file is opened without blocking (a FIFO gives no data) and checked
    with ``fstat`` before anything is read, so a device (``/dev/zero``), a
    FIFO or a socket is refused rather than read without end.
    """
    rule = f"a scenario is a regular TOML file of at most {MAX_SCENARIO_BYTES // 2**20} MiB"
    try:
        # O_NONBLOCK and O_CLOEXEC are POSIX, O_BINARY Windows: each where it exists
        flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such file") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ScenarioError(f"{path}: is a directory, expected a TOML file")
        if not stat.S_ISREG(st.st_mode):
            what = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                    or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file")
            raise ScenarioError(f"{path}: is {what}, not a regular file; {rule}")
        if st.st_size > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{path}: {st.st_size} bytes is too large; {rule}")
        chunks, size = [], 0
        while size <= MAX_SCENARIO_BYTES:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{path}: grew beyond {MAX_SCENARIO_BYTES} bytes while read; {rule}")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        return b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: not UTF-8 text (byte {exc.start})") from None


class _Fields:
    """Validation helpers that prefix every message with the file and field."""

    def __init__(self, source: str):
        self.source = source

    def error(self, field: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {field}: {message}")

    def table(self, value, field: str, allowed: set[str]) -> dict:
        if not isinstance(value, dict):
            raise self.error(field, f"expected a table, got {_kind(value)}")
        unknown = sorted(set(value) - allowed)
        if unknown:
            raise self.error(f"{field}.{unknown[0]}" if field else unknown[0],
                             f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return value

    def integer(self, value, field: str, minimum: int, maximum: int = MAX_COUNT) -> int:
        try:
            return positive_int(value, field, minimum=minimum, maximum=maximum)
        except MasilcError as exc:
            raise ScenarioError(f"{self.source}: {exc}") from None

    def number(self, value, field: str, *, positive: bool = False, nonnegative: bool = False) -> float:
        """Every number of a scenario comes through here: real, finite, |x| <= MAX_MAGNITUDE, in range."""
        try:
            return finite_real(value, field, positive=positive, nonnegative=nonnegative,
                               max_magnitude=MAX_MAGNITUDE)
        except MasilcError as exc:
            raise ScenarioError(f"{self.source}: {exc}") from None

    def numbers(self, value, field: str, length: int | None = None) -> np.ndarray:
        if not isinstance(value, list):
            raise self.error(field, f"expected a list of numbers, got {_kind(value)}")
        out = np.array([self.number(v, f"{field}[{i}]") for i, v in enumerate(value)], dtype=float)
        if length is not None and out.shape[0] != length:
            raise self.error(field, f"expected {length} numbers, got {out.shape[0]}")
        return out

    def matrix(self, value, field: str, rows: int | None = None, cols: int | None = None) -> list[list]:
        if not isinstance(value, list) or not value or not all(isinstance(r, list) for r in value):
            raise self.error(field, f"expected a matrix (a list of rows), got {_kind(value)}")
        width = len(value[0])
        for i, r in enumerate(value):
            if len(r) != width:
                raise self.error(f"{field}[{i}]", f"expected {width} entries like row 0, got {len(r)}")
        if rows is not None and len(value) != rows:
            raise self.error(field, f"expected {rows} rows, got {len(value)}")
        if cols is not None and width != cols:
            raise self.error(field, f"expected {cols} columns, got {width}")
        return value

    def entries(self, value, field: str, times: np.ndarray) -> np.ndarray:
        """A vector or matrix of numbers/formulas evaluated at ``times``: shape (len(times), *shape)."""
        shape = _shape(value)
        arr = np.empty((len(times), *shape))
        for idx in np.ndindex(*shape):
            entry = value
            for i in idx:
                entry = entry[i]
            where = f"{field}" + "".join(f"[{i}]" for i in idx)
            if not isinstance(entry, str):
                entry = self.number(entry, where)
            try:
                values = evaluate_entry(entry, times, where=where)
            except FormulaError as exc:
                raise ScenarioError(f"{self.source}: {printable(exc)}") from None
            peak = np.abs(values).max(initial=0.0)
            if peak > MAX_MAGNITUDE:
                raise self.error(where, f"reaches |{peak:.3g}|, beyond {MAX_MAGNITUDE:g}, "
                                        "the largest magnitude masilc accepts")
            arr[(slice(None), *idx)] = values
        return arr


def _shape(value) -> tuple[int, ...]:
    if isinstance(value, list) and value and isinstance(value[0], list):
        return (len(value), len(value[0]))
    return (len(value),)


def _kind(value) -> str:
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean"}.get(type(value)) or describe(value)


def parse_scenario(data: dict, *, source: str = "<scenario>", check_reachable: bool = True,
                   allow_large: bool = False) -> Scenario:
    """Validate a scenario given as a dict (as :mod:`tomllib` returns it)."""
    f = _Fields(source)
    f.table(data, "", _TOP)
    for key in ("name", "horizon", "iterations", "reference", "topology", "agents"):
        if key not in data:
            raise f.error(key, "required key is missing")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise f.error("name", f"expected a non-empty string, got {_kind(name)}")
    if not name.isprintable() or len(name) > 200:
        raise f.error("name", f"expected at most 200 printable characters (no control characters), "
                              f"got {describe(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise f.error("description", f"expected a string, got {_kind(description)}")
    N = f.integer(data["horizon"], "horizon", 1)
    K = f.integer(data["iterations"], "iterations", 0)
    tolerance = None if "tolerance" not in data else f.number(data["tolerance"], "tolerance", nonnegative=True)

    _size_before_building(f, data, N, allow_large)
    reference = _reference(f, data["reference"], N)
    agents, u0 = _agents(f, data["agents"], N)
    M = len(agents)
    topology = _topology(f, data["topology"], M, check_reachable)
    noise, seed = _noise(f, data.get("noise", {}))
    ident = parse_identification(data.get("identification", {}), N, f.error, number=f.number, integer=f.integer)
    delta, repeats = ident.delta, ident.repeats
    safety = f.table(data.get("safety", {}), "safety", _SAFETY)
    limits = {k: f.number(v, f"safety.{k}", positive=True) for k, v in safety.items()}
    faults = parse_faults(f, data.get("faults"), n_agents=M, horizon=N, default_seed=seed)
    law = parse_law(data.get("law"), iterations=K, tolerance=tolerance, error=f.error, number=f.number,
                    identification_method=ident.method)
    supervision = _supervision(f, data.get("supervision", {}))
    return Scenario(supervision=supervision, faults=faults, safeguards=Safeguards(**limits), name=name, horizon=N, iterations=K, reference=reference, topology=topology,
                    agents=tuple(agents), u0=u0, noise=noise, seed=seed, delta=delta, repeats=repeats,
                    tolerance=tolerance, source=source, description=description, identification=ident,
                    law=law)


def _supervision(f: _Fields, value) -> Supervision:
    table = dict(f.table(value, "supervision", _SUPERVISION))
    for key in ("enabled", "precheck"):
        if key in table and not isinstance(table[key], bool):
            raise f.error(f"supervision.{key}", f"expected true or false, got {_kind(table[key])}")
    for key in ("rise", "floor", "miss", "false_alarm", "stop_ratio", "conservative_gain", "envelope", "model_error"):
        if key in table:
            table[key] = f.number(table[key], f"supervision.{key}")
    for key, most in (("max_halvings", 60), ("max_escalations", 60), ("max_reidentifications", 1000)):
        if key in table:
            table[key] = f.integer(table[key], f"supervision.{key}", 0, most)
    if "actions" in table:
        actions = table["actions"]
        if not isinstance(actions, list) or not all(isinstance(a, str) for a in actions):
            raise f.error("supervision.actions", f"expected a list of strings, got {_kind(actions)}")
        table["actions"] = tuple(actions)
    try:
        return Supervision(**table)
    except MasilcError as exc:   # the settings' own checks name the key: "supervision <key>: ..."
        message = str(exc)
        key = message.split(":", 1)[0].replace("supervision ", "")
        raise f.error(f"supervision.{key}", message.split(":", 1)[1].strip()) from None


def _size_before_building(f: _Fields, data: dict, N: int, allow_large: bool) -> None:
    """Count the agents and their state sizes, match them to the graph, and size the arrays: before any is built."""
    groups, M = [], 0
    value = data["agents"]
    if not isinstance(value, list) or not value:
        raise f.error("agents", "expected one or more [[agents]] tables")
    for g, spec in enumerate(value):
        where = f"agents[{g}]"
        spec = f.table(spec, where, _AGENT)
        M += f.integer(spec.get("count", 1), f"{where}.count", 1)
        raw = spec.get("A")
        if "continuous" in spec:
            raw = f.table(spec["continuous"], f"{where}.continuous", _CONTINUOUS).get("A")
        if "nonlinear" in spec:
            nl = f.table(spec["nonlinear"], f"{where}.nonlinear", _NONLINEAR)
            raw = nl.get("x", nl.get("dx"))
        groups.append(len(raw) if isinstance(raw, list) else 1)
    if M > MAX_COUNT:
        raise f.error("agents", f"{describe(M)} agents in all, more than {MAX_COUNT}")
    topo = data["topology"]
    if isinstance(topo, dict):
        for key in ("laplacian", "adjacency"):
            if isinstance(topo.get(key), list) and len(topo[key]) != M:
                raise f.error(f"topology.{key}", f"expected {M} rows (one per agent), got {len(topo[key])}")
    try:
        check(estimate_scenario(M, N, groups), allow_large=allow_large, option="--allow-large")
    except MasilcError as exc:
        raise ScenarioError(f"{f.source}: {exc}") from None


def _reference(f: _Fields, value, N: int) -> np.ndarray:
    ref = f.table(value, "reference", _REFERENCE)
    if ("expr" in ref) == ("values" in ref):
        raise f.error("reference", "give exactly one of expr or values")
    if "values" in ref:
        return f.numbers(ref["values"], "reference.values", N)
    if not isinstance(ref["expr"], str):
        raise f.error("reference.expr", f"expected a formula string, got {_kind(ref['expr'])}")
    return f.entries([ref["expr"]], "reference.expr", np.arange(1, N + 1))[:, 0]


def _agents(f: _Fields, value, N: int):
    if not isinstance(value, list) or not value:
        raise f.error("agents", "expected one or more [[agents]] tables")
    agents, u0_rows = [], []
    for g, spec in enumerate(value):
        where = f"agents[{g}]"
        spec = f.table(spec, where, _AGENT)
        count = f.integer(spec.get("count", 1), f"{where}.count", 1)
        if "nonlinear" in spec:
            extra = sorted({"A", "b", "c", "continuous"} & set(spec))
            if extra:
                raise f.error(f"{where}.{extra[0]}", "give one of A, b, c, continuous or nonlinear, not several")
            agent = _nonlinear(f, spec["nonlinear"], f"{where}.nonlinear", spec.get("x0"))
        elif "continuous" in spec:
            extra = sorted({"A", "b", "c"} & set(spec))
            if extra:
                raise f.error(f"{where}.{extra[0]}", "give either A, b, c or continuous, not both")
            agent = _continuous(f, spec["continuous"], f"{where}.continuous", spec.get("x0"))
        else:
            for key in ("A", "b", "c"):
                if key not in spec:
                    raise f.error(f"{where}.{key}", "required key is missing (or give continuous or nonlinear)")
            A_raw = f.matrix(spec["A"], f"{where}.A")
            n = len(A_raw)
            f.matrix(spec["A"], f"{where}.A", n, n)
            for key in ("b", "c"):
                if not isinstance(spec[key], list) or len(spec[key]) != n or any(isinstance(v, list) for v in spec[key]):
                    raise f.error(f"{where}.{key}", f"expected a list of {n} numbers or formulas (n = {n} from A)")
            A = f.entries(A_raw, f"{where}.A", np.arange(N))
            b = f.entries(spec["b"], f"{where}.b", np.arange(N))
            c = f.entries(spec["c"], f"{where}.c", np.arange(1, N + 1))
            x0 = None if "x0" not in spec else f.numbers(spec["x0"], f"{where}.x0", n)
            agent = LTVAgent(A, b, c, x0=x0)
        u0 = spec.get("u0", 0.0)
        if isinstance(u0, list):
            u0 = f.numbers(u0, f"{where}.u0", N)
        else:
            u0 = np.full(N, f.number(u0, f"{where}.u0"))
        agents += [agent] * count
        u0_rows += [u0] * count
    return agents, np.stack(u0_rows)


def _continuous(f: _Fields, value, where: str, x0):
    spec = f.table(value, where, _CONTINUOUS)
    for key in ("A", "B", "C", "dt"):
        if key not in spec:
            raise f.error(f"{where}.{key}", "required key is missing")
    A_raw = f.matrix(spec["A"], f"{where}.A")
    n = len(A_raw)
    f.matrix(spec["A"], f"{where}.A", n, n)
    probe = np.array([0.0, 1.0])
    mats = {}
    for key, raw in (("A", A_raw), ("B", spec["B"]), ("C", spec["C"])):
        if key != "A" and (not isinstance(raw, list) or len(raw) != n or any(isinstance(v, list) for v in raw)):
            raise f.error(f"{where}.{key}", f"expected a list of {n} numbers or formulas (n = {n} from A)")
        vals = f.entries(raw, f"{where}.{key}", probe)
        if not np.array_equal(vals[0], vals[1]):
            raise f.error(f"{where}.{key}", "a continuous-time LTI matrix is constant: its formulas must not depend on t")
        mats[key] = vals[0]
    dt = f.number(spec["dt"], f"{where}.dt", positive=True)
    method = spec.get("method", "zoh")
    allowed = ("zoh", "foh", "bilinear", "euler", "backward_diff", "impulse")
    if method not in allowed:
        raise f.error(f"{where}.method", f"expected one of {', '.join(allowed)}, got {method!r}")
    x0 = None if x0 is None else f.numbers(x0, where.replace(".continuous", ".x0"), n)
    return LTVAgent.from_continuous(mats["A"], mats["B"], mats["C"], dt, x0=x0, method=method)


def _nonlinear(f: _Fields, value, where: str, x0):
    """A :class:`~masilc.system.nonlinear.NonlinearAgent` from formulas (:mod:`masilc.system.nonlinear_formula`)."""
    spec = f.table(value, where, _NONLINEAR)
    if ("x" in spec) == ("dx" in spec):
        raise f.error(where, "give exactly one of x (discrete update x(t+1)) or dx (continuous derivative dx/dt)")
    key = "x" if "x" in spec else "dx"
    rows = spec[key]
    if isinstance(rows, str):
        rows = [rows]
    if not isinstance(rows, list) or not rows or not all(isinstance(r, str) for r in rows):
        raise f.error(f"{where}.{key}", f"expected a list of formula strings, one per state, got {_kind(rows)}")
    if "y" not in spec:
        raise f.error(f"{where}.y", "required key is missing (the output formula, e.g. y = \"x1\")")
    if not isinstance(spec["y"], str):
        raise f.error(f"{where}.y", f"expected a formula string, got {_kind(spec['y'])}")
    dt = None if "dt" not in spec else f.number(spec["dt"], f"{where}.dt", positive=True)
    if key == "dx" and dt is None:
        raise f.error(f"{where}.dt", "required key is missing (dx is integrated over the sample time dt)")
    if "substeps" in spec and key == "x":
        raise f.error(f"{where}.substeps", "only for dx (the integrator's steps per sample)")
    substeps = f.integer(spec.get("substeps", 4), f"{where}.substeps", 1, 1000)
    params_raw = f.table(spec.get("params", {}), f"{where}.params", set(spec.get("params", {})))
    params = {name: f.number(v, f"{where}.params.{name}") for name, v in params_raw.items()}
    n = len(rows)
    x0 = np.zeros(n) if x0 is None else f.numbers(x0, where.replace(".nonlinear", ".x0"), n)
    try:
        kind = FormulaDynamics(spec["y"], **{key: rows}, param_names=tuple(params), dt=dt, substeps=substeps)
        return NonlinearAgent.from_dynamics(kind, x0, params)
    except MasilcError as exc:
        raise f.error(where, printable(str(exc).removeprefix("nonlinear: "))) from None


def _topology(f: _Fields, value, M: int, check_reachable: bool) -> Topology:
    topo = f.table(value, "topology", _TOPOLOGY)
    if ("laplacian" in topo) == ("adjacency" in topo):
        raise f.error("topology", "give exactly one of laplacian or adjacency")
    if "pinning" not in topo:
        raise f.error("topology.pinning", "required key is missing")
    key = "laplacian" if "laplacian" in topo else "adjacency"
    rows = f.matrix(topo[key], f"topology.{key}", M, M)
    mat = np.stack([f.numbers(r, f"topology.{key}[{i}]") for i, r in enumerate(rows)])
    pinning = f.numbers(topo["pinning"], "topology.pinning", M)
    try:
        if key == "laplacian":
            return Topology(mat, pinning, check_reachable=check_reachable)
        return Topology.from_adjacency(mat, pinning, check_reachable=check_reachable)
    except AssumptionError as exc:
        raise ScenarioError(f"{f.source}: topology: {exc}") from None
    except MasilcError as exc:
        raise f.error("topology", str(exc)) from None


def _noise(f: _Fields, value) -> tuple[NoiseModel, int | None]:
    spec = f.table(value, "noise", _NOISE)
    kind = spec.get("kind", "none")
    if not isinstance(kind, str):
        raise f.error("noise.kind", f"expected a string, got {_kind(kind)}")
    std = None if "std" not in spec else f.number(spec["std"], "noise.std", nonnegative=True)
    bound = None if "bound" not in spec else f.number(spec["bound"], "noise.bound", positive=True)
    seed = None if "seed" not in spec else f.integer(spec["seed"], "noise.seed", 0, 2**63 - 1)
    try:
        return make_noise(kind, std=std, bound=bound), seed
    except MasilcError as exc:
        raise f.error("noise", str(exc)) from None
