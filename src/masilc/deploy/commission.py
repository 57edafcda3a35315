"""Commissioning: the design-time choices that need every agent's data, as explicit messages to a coordinator.

A choice that reads all agents at once (law ``auto``'s: its forecasts of
I − G K P couple the agents through P) cannot be made on one agent.  Each
agent sends what the choice needs as one **request**; the coordinator
gathers the M requests of the same number ``seq``, runs the choice and
sends one **reply** to all.  The coordinator computes choices only: it
never computes an agent's update (each agent learns with the law the reply
names, on its own data).

Keys (one chunk each; ``<seq>`` counts an agent's requests from 0, and
every agent makes the same requests in the same order)::

    masilc/<run-id>/commission/<seq>/<j>    agent j's request
    masilc/<run-id>/chosen/<seq>/all        the coordinator's reply
    masilc/<run-id>/commission/done/<j>     agent j has finished

A message is bytes::

    MAGIC  header (UTF-8 JSON, one line)  "\\n"  payload (float64, little-endian)

with the header ``{"run", "seq", "agent", "kind", "meta", "arrays"}``:
``meta`` a JSON table (the reply's law and decisions, a request's
iteration), ``arrays`` the names and shapes of the numbers in the payload,
in order.  An agent sends its request again after :data:`RESEND` seconds,
then less and less often (up to :data:`RESEND_MAX`), until the reply comes (a request put before the coordinator's session was
reachable is not delivered); the coordinator counts a request it already
has as a duplicate and sends its reply again.  A restarted agent replays
the replies it received from its checkpoint (:class:`CommissionClient`),
so a choice is made once per run.
"""

from __future__ import annotations

import json
import re
import threading
import time

import numpy as np
import zenoh

from masilc.errors import MasilcError

__all__ = ["CommissionClient", "Coordinator", "encode", "decode", "CommissionError", "RESEND"]

MAGIC = b"masilc-commission-1\n"
#: Seconds before a request without a reply is sent again (doubling each time, up to RESEND_MAX).
RESEND = 0.25
RESEND_MAX = 2.0
_RUN_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}\Z")
_NAME = re.compile(r"[a-z_][a-z0-9_]{0,31}\Z")
_MAX_HEADER = 1 << 20


class CommissionError(MasilcError):
    """A commissioning message that does not parse."""


def encode(run: str, seq: int, agent, kind: str, meta: dict, arrays: dict | None = None) -> bytes:
    """The bytes of one request (``agent`` its sender) or reply (``agent`` None)."""
    arrays = {} if arrays is None else arrays
    parts = [np.ascontiguousarray(a, dtype="<f8") for a in arrays.values()]
    header = {"run": run, "seq": int(seq), "agent": None if agent is None else int(agent), "kind": kind,
              "meta": meta, "arrays": [[name, list(p.shape)] for name, p in zip(arrays, parts)]}
    text = json.dumps(header, separators=(",", ":"), allow_nan=False).encode()
    return MAGIC + text + b"\n" + b"".join(p.tobytes() for p in parts)


def decode(data: bytes) -> tuple[dict, dict]:
    """(header, arrays) of a message; :class:`CommissionError` for anything else."""
    data = bytes(data)
    if not data.startswith(MAGIC):
        raise CommissionError("commissioning message: bad magic")
    end = data.find(b"\n", len(MAGIC), len(MAGIC) + _MAX_HEADER)
    if end < 0:
        raise CommissionError("commissioning message: header missing or too long")
    try:
        header = json.loads(data[len(MAGIC):end].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CommissionError("commissioning message: the header is not JSON") from None
    if not isinstance(header, dict) or set(header) != {"run", "seq", "agent", "kind", "meta", "arrays"}:
        raise CommissionError("commissioning message: the header lacks or adds fields")
    seq, agent, kind = header["seq"], header["agent"], header["kind"]
    if not (isinstance(header["run"], str) and _RUN_ID.match(header["run"])
            and isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq < 2**31
            and (agent is None or (isinstance(agent, int) and not isinstance(agent, bool) and 0 <= agent < 2**31))
            and isinstance(kind, str) and _NAME.match(kind) and isinstance(header["meta"], dict)
            and isinstance(header["arrays"], list)):
        raise CommissionError("commissioning message: a header field has the wrong type or range")
    arrays, at, payload = {}, end + 1, data
    for item in header["arrays"]:
        if not (isinstance(item, list) and len(item) == 2 and isinstance(item[0], str) and _NAME.match(item[0])
                and isinstance(item[1], list) and all(isinstance(n, int) and n >= 0 for n in item[1])):
            raise CommissionError("commissioning message: a bad array entry")
        size = int(np.prod(item[1], dtype=np.int64)) * 8
        if at + size > len(payload):
            raise CommissionError("commissioning message: the payload is shorter than its arrays")
        arrays[item[0]] = np.frombuffer(payload[at:at + size], dtype="<f8").astype(float).reshape(item[1])
        at += size
    if at != len(payload):
        raise CommissionError("commissioning message: the payload is longer than its arrays")
    return header, arrays


def request_key(run: str, seq: int, agent: int) -> str:
    return f"masilc/{run}/commission/{int(seq)}/{int(agent)}"


def reply_key(run: str, seq: int) -> str:
    return f"masilc/{run}/chosen/{int(seq)}/all"


class CommissionClient:
    """Agent j's side: send a request, wait for the reply (a restarted agent reads it from its checkpoint).

    Parameters
    ----------
    session : zenoh.Session
        The agent's session (:attr:`masilc.deploy.transport.AgentLink.session`).
    run_id : str
    agent : int
        j, 0-based.
    ledger : Ledger
        The agent's checkpoint records (:class:`masilc.deploy.shared.Ledger`): every reply is written
        there (its length, then its bytes) before the agent goes on.
    timeout : float
        The longest wait for a reply, in seconds.
    """

    def __init__(self, session, run_id: str, agent: int, ledger, timeout: float):
        self.session, self.run, self.agent = session, run_id, int(agent)
        self.ledger, self.timeout = ledger, float(timeout)
        self.seq = 0
        self._cond = threading.Condition()
        self._replies: dict[int, bytes] = {}
        self.sent = self.received = self.bytes_sent = self.bytes_received = 0
        self.seconds = 0.0
        self._sub = session.declare_subscriber(f"masilc/{run_id}/chosen/*/all", self._on_reply)

    def _on_reply(self, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            header, _ = decode(data)
        except Exception:   # never let a bad message reach Zenoh's thread
            return
        if header["run"] == self.run and header["agent"] is None:
            with self._cond:
                self._replies.setdefault(header["seq"], data)
                self._cond.notify_all()

    def ask(self, kind: str, meta: dict, arrays: dict) -> dict:
        """The reply's ``meta`` to this agent's next request (:class:`MasilcError` if it says ``error``)."""
        seq = self.seq
        self.seq += 1
        if self.ledger.replaying:
            n = int(self.ledger.read((1,))[0])
            data = np.asarray(self.ledger.read((n,)), dtype=np.uint8).tobytes()
        else:
            began = time.perf_counter()
            data = self._wait(seq, encode(self.run, seq, self.agent, kind, meta, arrays))
            self.seconds += time.perf_counter() - began
            self.ledger.write(np.array([float(len(data))]))
            self.ledger.write(np.frombuffer(data, dtype=np.uint8).astype(float))
        header, _ = decode(data)
        if header["kind"] != kind:
            raise MasilcError(f"agent {self.agent + 1}: commissioning request {seq} was a {kind!r}, the reply "
                              f"answers a {header['kind']!r} (the agents' requests differ)")
        reply = header["meta"]
        if "error" in reply:
            raise MasilcError(f"commissioning ({kind}): {reply['error']}")
        return reply

    def _wait(self, seq: int, request: bytes) -> bytes:
        key = request_key(self.run, seq, self.agent)
        end = time.monotonic() + self.timeout
        pause = RESEND
        with self._cond:
            while seq not in self._replies:
                now = time.monotonic()
                if now > end:
                    raise MasilcError(f"agent {self.agent + 1}: no reply from the coordinator to commissioning "
                                      f"request {seq} within {self.timeout:g} s (is a coordinator running and "
                                      "reachable? masilc deploy starts one; see docs/deploy.rst)")
                self._cond.release()
                try:
                    self.session.put(key, request)
                finally:
                    self._cond.acquire()
                self.sent += 1
                self.bytes_sent += len(request)
                self._cond.wait(timeout=min(pause, max(end - now, 0.0)))
                pause = min(2 * pause, RESEND_MAX)   # a choice may take seconds: ask again less and less often
            data = self._replies.pop(seq)
        self.received += 1
        self.bytes_received += len(data)
        return data

    def finish(self) -> None:
        """Tell the coordinator this agent needs nothing more (best effort)."""
        try:
            self.session.put(f"masilc/{self.run}/commission/done/{self.agent}",
                             encode(self.run, 0, self.agent, "done", {}))
        except Exception:   # the session may be closing; the coordinator also stops with its launcher
            pass

    def counts(self) -> dict:
        return {"requests": self.seq, "sent": self.sent, "received": self.received,
                "bytes_sent": self.bytes_sent, "bytes_received": self.bytes_received,
                "wait_seconds_total": self.seconds}

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


class Coordinator:
    """The coordinator of a run's commissioning: gathers the M requests of each ``seq`` and answers them.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    n_agents : int
    handler : callable
        ``handler(kind, metas, arrays) -> (meta, record)`` with the M requests' ``meta`` and ``arrays`` in agent
        order: the reply's ``meta`` and one JSON-able line for the record (what the request carried and what
        was decided).  A :class:`MasilcError` it raises is sent to every agent as the reply's ``error``.

    The handler runs on the coordinator's own thread, one ``seq`` at a time, in order.
    """

    @classmethod
    def open(cls, config, run_id: str, n_agents: int, handler) -> "Coordinator":
        """A coordinator on its own Zenoh session (``config``: :func:`masilc.deploy.endpoints.session_config`)."""
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise MasilcError(f"coordinator: cannot open the Zenoh session ({str(exc).splitlines()[0]})") from None
        out = cls(session, run_id, n_agents, handler)
        out._own = True
        return out

    def __init__(self, session, run_id: str, n_agents: int, handler):
        self.session, self.run, self.M, self.handler = session, run_id, int(n_agents), handler
        self._own = False
        self._cond = threading.Condition()
        self._requests: dict[int, dict[int, bytes]] = {}
        self._replies: dict[int, bytes] = {}
        self._done: set[int] = set()
        self.records: list[dict] = []
        self.ignored = {"duplicate": 0, "unparseable": 0, "other_run": 0}
        self.failure: str | None = None
        self._closing = False
        self._subs = [session.declare_subscriber(f"masilc/{run_id}/commission/*/*", self._on_request)]
        self._thread = threading.Thread(target=self._serve, name="masilc-coordinator", daemon=True)
        self._thread.start()

    def _on_request(self, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            header, _ = decode(data)
        except Exception:
            with self._cond:
                self.ignored["unparseable"] += 1
            return
        agent, seq = header["agent"], header["seq"]
        with self._cond:
            if header["run"] != self.run:
                self.ignored["other_run"] += 1
                return
            if agent is None or not 0 <= agent < self.M:
                self.ignored["unparseable"] += 1
                return
            if header["kind"] == "done":
                self._done.add(agent)
                self._cond.notify_all()
                return
            if seq in self._replies:
                self.ignored["duplicate"] += 1
                again = self._replies[seq]
            else:
                have = self._requests.setdefault(seq, {})
                if agent in have:
                    self.ignored["duplicate"] += 1
                have[agent] = data
                self._cond.notify_all()
                return
        self.session.put(reply_key(self.run, seq), again)

    def _serve(self) -> None:
        seq = 0
        while True:
            with self._cond:
                while not self._closing and len(self._requests.get(seq, ())) < self.M:
                    self._cond.wait(0.5)
                if self._closing:
                    return
                got = self._requests.pop(seq)
            reply = self._answer(seq, [got[j] for j in range(self.M)])
            with self._cond:
                self._replies[seq] = reply
            self.session.put(reply_key(self.run, seq), reply)
            seq += 1

    def _answer(self, seq: int, requests: list[bytes]) -> bytes:
        decoded = [decode(r) for r in requests]
        kinds = {h["kind"] for h, _ in decoded}
        kind = decoded[0][0]["kind"]
        record = {"seq": seq, "kind": kind, "bytes_received": sum(len(r) for r in requests)}
        began = time.perf_counter()
        try:
            if len(kinds) != 1:
                raise MasilcError(f"request {seq}: the agents asked different things ({', '.join(sorted(kinds))})")
            meta, line = self.handler(kind, [h["meta"] for h, _ in decoded], [a for _, a in decoded])
            record.update(line)
        except Exception as exc:   # every agent is told, instead of waiting for a reply that never comes
            text = str(exc) if isinstance(exc, MasilcError) else f"the coordinator failed: {type(exc).__name__}: {exc}"
            meta = {"error": text}
            record["error"] = text
            self.failure = self.failure or text
        record["seconds"] = time.perf_counter() - began
        data = encode(self.run, seq, None, kind, meta)
        record["bytes_sent"] = len(data)
        self.records.append(record)
        return data

    def wait_done(self, timeout: float) -> bool:
        """Until every agent said it is done (True), or ``timeout`` seconds (False)."""
        end = time.monotonic() + timeout
        with self._cond:
            while len(self._done) < self.M:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.5))
        return True

    def facts(self) -> dict:
        """What the commissioning sent and decided, for the run's summary."""
        by_kind: dict[str, dict] = {}
        for r in self.records:
            d = by_kind.setdefault(r["kind"], {"requests": 0, "messages_received": 0, "bytes_received": 0,
                                               "replies": 0, "bytes_sent": 0})
            d["requests"] += 1
            d["messages_received"] += self.M
            d["bytes_received"] += r["bytes_received"]
            d["replies"] += 1
            d["bytes_sent"] += r["bytes_sent"]
        return {"agents": self.M, "rounds": len(self.records), "by_kind": by_kind, "ignored": dict(self.ignored),
                "messages": [r for r in self.records if r["kind"] != "observe" or r.get("decided")],
                "failure": self.failure}

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=5)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self._own:
            self.session.close()
