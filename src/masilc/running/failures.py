"""Failed trial attempts of a campaign: checked outputs, records in the checkpoint folder.

A failed attempt never becomes part of a run: its outputs are not
recorded as a trial, so a campaign that retries (or is resumed after the
cause is fixed) gives the numbers of a run without the failure.  What
happened is kept beside the trials of the checkpoint folder, one file per
failed attempt, written atomically::

    failed_000012_1.json   trial 12, attempt 1: {"trial", "attempt", "kind", "detail", "agent", "time"}
    failed_000012_1.npy    what that attempt returned (when it returned numbers)

These files are informational: resuming reads them into
``Campaign.failures`` and the history's metadata, but never replays them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from masilc._io import atomic_write
from masilc.errors import MasilcError
from masilc.system.attempts import AttemptFailed, TrialFailedError, check_trial_outputs, failure_record  # noqa: F401

__all__ = ["check_batch", "write_failure", "read_failures", "failure_name"]


def failure_name(trial: int, attempt: int) -> str:
    return f"failed_{trial:06d}_{attempt}"


def check_batch(Y: np.ndarray, first_trial: int, shape: tuple[int, int], attempts_so_far) -> tuple[int, dict | None, AttemptFailed | None]:
    """The number of good trials at the head of a batch ``(B, M, N)`` and, if one is bad, its failure record.

    ``attempts_so_far(trial)`` gives how many failed attempts that trial already has.
    """
    for b, y in enumerate(Y):
        try:
            check_trial_outputs(y, shape)
        except AttemptFailed as failed:
            trial = first_trial + b
            return b, failure_record(trial, attempts_so_far(trial) + 1, failed), failed
    return len(Y), None, None


def write_failure(folder: Path, record: dict, outputs: np.ndarray | None = None) -> None:
    """Write one failed attempt into ``folder`` (atomically)."""
    name = failure_name(record["trial"], record["attempt"])
    text = json.dumps(record, indent=1, allow_nan=False)
    try:
        atomic_write(folder / f"{name}.json", lambda fh: fh.write(text.encode("utf-8")))
        if outputs is not None:
            atomic_write(folder / f"{name}.npy", lambda fh: np.save(fh, np.asarray(outputs, dtype=float)))
    except OSError as exc:
        raise MasilcError(f"{folder / name}: cannot write the failed-attempt record ({exc.strerror})") from None


def read_failures(folder: Path) -> list[dict]:
    """The failed-attempt records of a checkpoint folder, in trial and attempt order."""
    out = []
    for path in sorted(Path(folder).glob("failed_*.json")):
        try:
            rec = json.loads(path.read_text("utf-8"))
            if not isinstance(rec, dict) or not {"trial", "attempt", "kind", "detail"} <= set(rec):
                raise ValueError("missing fields")
        except (OSError, ValueError) as exc:
            raise MasilcError(f"{path}: not a failed-attempt record ({exc})") from None
        out.append(rec)
    return sorted(out, key=lambda r: (r["trial"], r["attempt"]))


def trial_error(record: dict, phase: str, iteration: int | None, *, completed: np.ndarray, index: int,
                hint: str = "") -> TrialFailedError:
    """The error a campaign raises for a trial that failed its last attempt."""
    where = f"learning iteration {iteration}" if phase == "learning" else "identification"
    who = f"agent {record['agent']} " if record.get("agent") and record["kind"] == "non-finite" else ""
    detail = record["detail"]
    if who and detail.startswith(who):
        detail = detail[len(who):]
    msg = (f"trial {record['trial']} ({where}) failed on attempt {record['attempt']}: {who}{detail}{hint}")
    return TrialFailedError(msg, trial=record["trial"], index=index, completed=completed, failures=[record])


def check_same_problem(folder, stored, given) -> None:
    """Refuse to resume ``folder`` (holding ``stored``) for a different ILCProblem ``given``."""
    parts = (("reference", stored.reference, given.reference),
             ("topology (L)", stored.topology.laplacian, given.topology.laplacian),
             ("topology (pinning)", stored.topology.pinning, given.topology.pinning),
             ("u0", stored.u0, given.u0))
    for name, a, b in parts:
        if a.shape != b.shape or not np.array_equal(a, b):
            raise MasilcError(f"{folder}: holds a different problem: {name} differs from the one given")
