"""The messages deployed agents exchange, and their key expressions.

Each learning iteration k, agent j publishes its measured output
y_{j,k} ``(N,)`` (what its out-neighbours need for ξ, eq. 3.12) under the
key ``masilc/<run-id>/<k>/<j>`` (j 0-based, as arrays are).  A message is
bytes::

    MAGIC  header (UTF-8 JSON, one line)  "\\n"  payload (N float64, little-endian)

with the header ``{"run": run id, "k": k, "agent": j, "kind": "output" | "stop" | "done",
"n": N}``.  ``kind = "shared"`` (header with a ``"tag"`` more, key
``masilc/<run-id>/shared/<k>.<tag>/<j>``) carries n numbers of a
supervisor's shared computation at iteration k (:mod:`masilc.deploy.shared`:
a round of a max-consensus flooded along the graph, tag ``<call>.<round>``,
or a neighbour exchange, tag ``<call>.x``); a max-consensus shared run-wide,
tag ``<call>.all``, has the run's own key space,
``masilc/<run-id>/all/<k>.<call>/<j>``, to which every agent of the run
subscribes.  ``kind = "stop"`` (payload empty, key ``masilc/<run-id>/stop/<j>``)
says that agent j stopped after iteration k (its safeguards, or a stop it
received) and will send no output from iteration k + 1 on; ``kind = "done"``
(key ``masilc/<run-id>/done/<j>``) that agent j has finished and needs
nothing more from its in-neighbours; ``kind = "fail"`` (key
``masilc/<run-id>/fail/<j>``, payload empty, header with a ``"why"`` more:
one line of at most 400 characters) that the run stopped with an error,
the first agent's own (e.g. its identification refused Assumption 2),
passed on by every agent that hears it.  :func:`decode` refuses anything else by
raising :class:`WireError`; a receiver counts and ignores what it refuses.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import numpy as np

from masilc.errors import MasilcError

__all__ = ["Message", "WireError", "encode", "decode", "output_key", "stop_key", "shared_key", "run_wide_keys",
           "message_key", "run_keys",
           "check_run_id", "KINDS"]

MAGIC = b"masilc-msg-1\n"
KINDS = ("output", "stop", "done", "shared", "fail")
#: The longest reason a "fail" message carries.
MAX_WHY = 400
#: A shared message's tag: the call within its iteration, then the round ("x" for an exchange, "all" run-wide).
_TAG = re.compile(r"[0-9]{1,6}\.(?:[0-9]{1,6}|x|all)\Z")
#: A run id: what may stand in one chunk of a key expression.
_RUN_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}\Z")
_MAX_HEADER = 2048
_FIELDS = frozenset(("run", "k", "agent", "kind", "n"))
_EXTRA = frozenset(("tag", "why"))
#: Payloads of at most this many numbers are checked without numpy.
_FEW = 16


class WireError(MasilcError):
    """A message that does not parse as a masilc message."""


@dataclass(frozen=True)
class Message:
    """One agent's message of one iteration.

    Attributes
    ----------
    run : str
    k : int
        The learning iteration (0 = the base trial u0).
    agent : int
        The sender, 0-based.
    kind : str
        "output", "stop" or "done".
    values : ndarray, shape (n,)
        y_{agent,k} (N numbers; empty for a stop or done; a shared message's numbers).
    tag : str
        A shared message's tag ("" for the other kinds).
    why : str
        A "fail" message's reason ("" for the other kinds).
    """

    run: str
    k: int
    agent: int
    kind: str
    values: np.ndarray
    tag: str = ""
    why: str = ""


def check_run_id(run_id) -> str:
    """A run id usable as one chunk of a Zenoh key: 1..64 of ``A-Z a-z 0-9 _ . -``."""
    if not isinstance(run_id, str) or not _RUN_ID.match(run_id):
        raise MasilcError(f"--run-id: expected 1 to 64 letters, digits, '_', '.' or '-', got {run_id!r}")
    return run_id


def output_key(run_id: str, k: int, agent: int) -> str:
    """``masilc/<run-id>/<k>/<agent>``."""
    return f"masilc/{run_id}/{int(k)}/{int(agent)}"


def stop_key(run_id: str, agent: int) -> str:
    """``masilc/<run-id>/stop/<agent>``."""
    return f"masilc/{run_id}/stop/{int(agent)}"


def shared_key(run_id: str, k: int, tag: str, agent: int) -> str:
    """``masilc/<run-id>/shared/<k>.<tag>/<agent>``; ``masilc/<run-id>/all/<k>.<call>/<agent>`` for a
    run-wide tag ``<call>.all``."""
    call, _, what = tag.partition(".")
    if what == "all":
        return f"masilc/{run_id}/all/{int(k)}.{call}/{int(agent)}"
    return f"masilc/{run_id}/shared/{int(k)}.{tag}/{int(agent)}"


def run_wide_keys(run_id: str) -> str:
    """The key expression of every run-wide shared message of a run (what each of its agents subscribes to)."""
    return f"masilc/{run_id}/all/*/*"


def message_key(message: "Message") -> str:
    """The key ``message`` is published under."""
    if message.kind == "shared":
        return shared_key(message.run, message.k, message.tag, message.agent)
    if message.kind in ("stop", "done", "fail"):
        return f"masilc/{message.run}/{message.kind}/{int(message.agent)}"
    return output_key(message.run, message.k, message.agent)


def run_keys(run_id: str, agent: int | None = None) -> str:
    """The key expression of every message of a run (of one sender with ``agent``)."""
    return f"masilc/{run_id}/*/{'*' if agent is None else int(agent)}"


def encode(message: Message) -> bytes:
    """The bytes of ``message``."""
    values = np.ascontiguousarray(message.values, dtype="<f8")
    header = {"run": message.run, "k": int(message.k), "agent": int(message.agent), "kind": message.kind,
              "n": int(values.size)}
    if message.kind == "shared":
        header["tag"] = message.tag
    if message.kind == "fail":
        header["why"] = message.why
    return MAGIC + json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode() + b"\n" + values.tobytes()


def decode(data: bytes, key: str | None = None) -> Message:
    """The message in ``data``; ``key``, if given, must be the message's own key.

    Raises
    ------
    WireError
        Bad magic, header or payload, non-finite values (NaN in a shared message, whose numbers may be
        ±inf), or a key that does not match.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError(f"message: expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(MAGIC):
        raise WireError("message: not a masilc message (bad magic)")
    end = data.find(b"\n", len(MAGIC), len(MAGIC) + _MAX_HEADER)
    if end < 0:
        raise WireError("message: header missing or too long")
    try:
        header = json.loads(data[len(MAGIC):end].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise WireError("message: the header is not JSON") from None
    if (not isinstance(header, dict) or header.keys() - _EXTRA != _FIELDS
            or ("tag" in header) != (header.get("kind") == "shared") or ("why" in header) != (header.get("kind") == "fail")):
        raise WireError("message: the header lacks or adds fields")
    why = header.get("why", "")
    if not (isinstance(why, str) and len(why) <= MAX_WHY and why.isprintable()):
        raise WireError(f"message: a fail message's reason is not one line of at most {MAX_WHY} characters")
    run, k, agent, kind, n = header["run"], header["k"], header["agent"], header["kind"], header["n"]
    tag = header.get("tag", "")
    if kind == "shared" and not (isinstance(tag, str) and _TAG.match(tag)):
        raise WireError("message: a shared message's tag is not <call>.<round>, <call>.x or <call>.all")
    ints_ok = all(type(v) is int and 0 <= v < 2**31 for v in (k, agent, n))
    if not (isinstance(run, str) and _RUN_ID.match(run) and ints_ok and kind in KINDS):
        raise WireError("message: a header field has the wrong type or range")
    payload = data[end + 1:]
    if len(payload) != 8 * n or (kind in ("stop", "done", "fail") and n):
        raise WireError(f"message: {len(payload)} payload bytes for n = {n}")
    values = np.frombuffer(payload, dtype="<f8").astype(float)
    if n <= _FEW:          # a few numbers: checked one by one (cheaper than numpy's calls on a tiny array)
        few = values.tolist()
        bad = any(v != v for v in few) if kind == "shared" else not all(-math.inf < v < math.inf for v in few)
    else:
        bad = not np.all(~np.isnan(values) if kind == "shared" else np.isfinite(values))
    if bad:                # a shared max may be inf
        raise WireError("message: non-finite values")
    msg = Message(run, k, agent, kind, values, tag, why)
    if key is not None and key != message_key(msg):
        raise WireError(f"message: sent under {key!r} but says {message_key(msg)!r}")
    return msg
