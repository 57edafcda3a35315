"""Study files: ``base`` scenario, ``[grid]`` of dotted-key overrides, optional ``[figure]``.

::

    base = "example2"                 # a shipped scenario name, or a path (relative to the study file)
    [grid]
    "noise.std" = [0.005, 0.01, 0.02]
    "identification.repeats" = [1, 10, 100]
    seed = { range = [1, 50] }        # 1, 2, ..., 50 (both ends included)
    [figure]                          # optional
    y = "final_error_max"             # a summary figure of the results table
    x = "noise.std"                   # a swept key (default: the first one that is not seed)

A dotted key names a field of the scenario file (``noise.std``,
``identification.delta``, ``law.kind``, ``agents.0.u0`` with a list index);
``seed`` is the run's seed (``masilc run --seed``) and ``iterations`` the
number of learning iterations.  The grid is the Cartesian product of the
lists, in the order of the file.  Every point's scenario is validated
before anything runs: an unknown key, an empty list or a value of the
wrong type is an error of the study file.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from masilc.errors import MasilcError
from masilc.scenario import ScenarioError, builtin_scenario_path, builtin_scenarios, parse_scenario, read_toml

__all__ = ["Study", "StudyError", "load_study", "parse_study", "apply_overrides", "SUMMARY_FIGURES", "MAX_POINTS"]

_TOP = {"name", "base", "grid", "figure"}
_FIGURE = {"x", "y"}
#: Run settings that are not fields of the scenario file.
RUN_KEYS = ("seed",)
#: Most points one study may have.
MAX_POINTS = 1_000_000
#: Grid checks beyond which validation shows a progress bar on a terminal.
PROGRESS_AFTER = 200
#: The summary figures of a point (columns of the results table besides the settings).
SUMMARY_FIGURES = ("final_error_max", "final_true_error_max", "initial_error_max", "best_error_max",
                   "iocp_max_abs_error", "rho", "spectral_radius", "asymptotic_rate", "monotonic_norm",
                   "iterations", "iterations_run", "identification_trials", "learning_trials", "seconds")


class StudyError(MasilcError):
    """A study file is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Study:
    """A validated study.

    Attributes
    ----------
    name : str
    base_path : Path
        The base scenario file.
    base_data : dict
        Its TOML content.
    keys : tuple of str
        The swept keys, in file order.
    values : tuple of tuple
        Their values.
    figure_x, figure_y : str
    source : str
    """

    name: str
    base_path: Path
    base_data: dict
    keys: tuple
    values: tuple
    figure_x: str
    figure_y: str
    source: str

    @property
    def n_points(self) -> int:
        n = 1
        for v in self.values:
            n *= len(v)
        return n

    @property
    def fingerprint(self) -> str:
        """sha256 of the base scenario's content (its TOML as canonical JSON): the rows of a results
        table computed from another base carry another fingerprint and are stale."""
        text = json.dumps(self.base_data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def points(self):
        """Each point as a dict {key: value}, in grid order."""
        for combo in itertools.product(*self.values):
            yield dict(zip(self.keys, combo))


def point_id(point: dict) -> str:
    """A stable identifier of a point: its settings as sorted JSON."""
    return json.dumps(point, sort_keys=True, separators=(",", ":"))


def _kind(v) -> str:
    return {dict: "a table", list: "a list", str: "a string", bool: "a boolean", int: "an integer",
            float: "a number"}.get(type(v), type(v).__name__)


def _expand(err, key: str, value) -> tuple:
    if isinstance(value, dict):
        if set(value) != {"range"}:
            raise err(f"grid.{key}", f"expected a list or {{ range = [first, last] }}, got a table with "
                                     f"{', '.join(sorted(value)) or 'no keys'}")
        r = value["range"]
        if (not isinstance(r, list) or len(r) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) for x in r)):
            raise err(f"grid.{key}.range", "expected two integers [first, last]")
        if r[1] < r[0]:
            raise err(f"grid.{key}.range", f"is empty: last {r[1]} < first {r[0]}")
        if r[1] - r[0] + 1 > MAX_POINTS:
            raise err(f"grid.{key}.range", f"has {r[1] - r[0] + 1} values, more than {MAX_POINTS}")
        return tuple(range(r[0], r[1] + 1))
    if not isinstance(value, list):
        raise err(f"grid.{key}", f"expected a list of values or {{ range = [first, last] }}, got {_kind(value)}")
    if not value:
        raise err(f"grid.{key}", "is empty: give at least one value")
    for i, v in enumerate(value):
        if isinstance(v, dict):
            raise err(f"grid.{key}[{i}]", "expected a number, string, boolean or list, got a table")
    return tuple(value)


def apply_overrides(data: dict, point: dict) -> tuple[dict, dict]:
    """The scenario dict with a point's dotted keys set; returns (scenario data, run settings)."""
    out = copy.deepcopy(data)
    run = {}
    for key, value in point.items():
        if key in RUN_KEYS:
            run[key] = value
            continue
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            where = ".".join(parts[:i + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise MasilcError(f"{key}: {where} is a list of {len(node)}; expected an index 0..{len(node) - 1}")
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise MasilcError(f"{key}: {'.'.join(parts[:i])} is not a table")
        last = parts[-1]
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise MasilcError(f"{key}: expected an index 0..{len(node) - 1}")
            node[int(last)] = copy.deepcopy(value)
        elif isinstance(node, dict):
            node[last] = copy.deepcopy(value)
        else:
            raise MasilcError(f"{key}: {'.'.join(parts[:-1])} is not a table")
    return out, run


def _base_path(err, base, study_path: Path) -> Path:
    if not isinstance(base, str) or not base:
        raise err("base", f"expected a scenario name or path, got {_kind(base)}")
    p = Path(base)
    if not p.is_absolute():
        p = study_path.parent / p
    if p.exists():
        return p
    if base in builtin_scenarios():
        return builtin_scenario_path(base)
    raise err("base", f"no scenario file {p} and no shipped scenario {base!r} "
                      f"(shipped: {', '.join(builtin_scenarios())})")


def parse_study(data: dict, study_path: Path, *, validate: bool = True) -> Study:
    """Validate a study given as a dict (as :mod:`tomllib` returns it)."""
    src = str(study_path)

    def err(field, message):
        return StudyError(f"{src}: {field}: {message}")

    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise err(unknown[0], f"unknown key (allowed: {', '.join(sorted(_TOP))})")
    if "base" not in data:
        raise err("base", "required key is missing")
    base_path = _base_path(err, data["base"], study_path)
    try:
        base_data = read_toml(base_path)
    except MasilcError as exc:
        raise err("base", str(exc)) from None
    grid = data.get("grid")
    if not isinstance(grid, dict):
        raise err("grid", "required table is missing" if grid is None else f"expected a table, got {_kind(grid)}")
    if not grid:
        raise err("grid", "is empty: give at least one key to sweep")
    keys = tuple(grid)
    values = tuple(_expand(err, k, grid[k]) for k in keys)
    n = 1
    for v in values:
        n *= len(v)
    if n > MAX_POINTS:
        raise err("grid", f"has {n} points, more than {MAX_POINTS}")
    for k, vals in zip(keys, values):
        if k == "seed":
            for v in vals:
                if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v < 2**63:
                    raise err("grid.seed", f"expected integers >= 0, got {v!r}")
    figure = data.get("figure", {})
    if not isinstance(figure, dict):
        raise err("figure", f"expected a table, got {_kind(figure)}")
    bad = sorted(set(figure) - _FIGURE)
    if bad:
        raise err(f"figure.{bad[0]}", f"unknown key (allowed: {', '.join(sorted(_FIGURE))})")
    fx = figure.get("x", next((k for k in keys if k != "seed"), keys[0]))
    fy = figure.get("y", "final_error_max")
    if fx not in keys:
        raise err("figure.x", f"{fx!r} is not a swept key ({', '.join(keys)})")
    if fy not in SUMMARY_FIGURES:
        raise err("figure.y", f"{fy!r} is not a summary figure ({', '.join(SUMMARY_FIGURES)})")
    name = data.get("name", study_path.stem)
    if not isinstance(name, str) or not name.strip():
        raise err("name", f"expected a non-empty string, got {_kind(name)}")
    study = Study(name=name, base_path=base_path, base_data=base_data, keys=keys, values=values,
                  figure_x=fx, figure_y=fy, source=src)
    if validate:
        _validate(study, err, ranges={k for k in keys if isinstance(grid[k], dict)})
    return study


def _validate(study: Study, err, *, ranges: set) -> None:
    """Every value of every key, with the other keys at their first value (the base itself when the
    grid only holds run settings such as ``seed``): a bad key or value, or a bad base, is a study-file
    error before any point runs; runtime failures of a point are recorded in the table instead.

    A ``{ range = [first, last] }`` key is checked at its two ends: every integer field of a scenario is
    held to an interval, so the values between them pass when both ends do.  A list's values are each
    checked once.  Over :data:`PROGRESS_AFTER` checks show a progress bar on a terminal.
    """
    first = {k: v[0] for k, v in zip(study.keys, study.values)}
    checks = [] if any(k not in RUN_KEYS for k in study.keys) else [(None, None)]   # the base alone
    for k, vals in zip(study.keys, study.values):
        if k in RUN_KEYS:
            continue
        checks += [(k, v) for v in _to_check(vals, k in ranges)]
    bar = None
    if len(checks) > PROGRESS_AFTER and sys.stderr.isatty():
        from tqdm import tqdm   # start-up: tqdm (~0.08 s) is loaded where a progress bar is shown

        bar = tqdm(total=len(checks), desc="validating the grid", unit="pt", file=sys.stderr, leave=False)
    try:
        for k, v in checks:
            point = first if k is None else dict(first, **{k: v})
            where = "base" if k is None else f"grid.{k}"
            what = "the grid's run settings" if k is None else f"{k} = {v!r}"
            try:
                scen, _ = apply_overrides(study.base_data, point)
                parse_scenario(scen, source=f"{study.base_path} with {what}")
            except MasilcError as exc:
                raise err(where, str(exc)) from None
            except RecursionError:
                raise err(where, "nested too deeply") from None
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _hashable(v):
    return json.dumps(v, sort_keys=True) if isinstance(v, (list, dict)) else (type(v).__name__, v)


def _to_check(vals, is_range: bool) -> list:
    """The values of a key to check: both ends of a range, or each distinct value once, in order."""
    if is_range:
        return [vals[0]] + ([vals[-1]] if len(vals) > 1 else [])
    seen, out = set(), []
    for v in vals:
        h = _hashable(v)
        if h not in seen:
            seen.add(h)
            out.append(v)
    return out


def load_study(path, *, validate: bool = True) -> Study:
    """Read and validate a study TOML file."""
    path = Path(path)
    return parse_study(read_toml(path, StudyError), path, validate=validate)
